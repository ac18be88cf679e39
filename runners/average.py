"""``mugen-average``: one checkpoint whose actor averages a ppo run's checkpoints (SWA).

    mugen-average --run DIR [DIR ...] --from A [--to B] [--every K] [--alpha A [--start CK]] [--out PATH]

Averages the actors of ``DIR/model_<i>.pt`` for A <= i <= B (`mugen_rl.averaging`; beyond the
paper) into ``--out`` (default ``DIR/model_swa<i>-<j>.pt``, i and j the first and last
iterations found: a name ``--resume latest`` skips), written atomically; ``--every K`` keeps
only multiples of K and each run's last (a run stopped and resumed saved one more where it
stopped). Several runs of one start (``student_from``) and network fine-tuned with other seeds average together (a model
soup) into ``--out``, which they then need; the critic, optimizer and ``iter`` are the last
run's last checkpoint's. mugen-eval, -play and -export read the result like any ppo checkpoint:
they need a run's ``config.json`` beside it, copied there (the first run's) when ``--out`` is in
another directory that has none. ``--alpha`` < 1 (fine-tunings only) writes ``alpha`` x the average
+ (1 - alpha) x the runs' common start, their ``model_0.pt`` (WiSE-FT), or ``--start CK``, the
checkpoint a run went on from by ``mugen-train --resume CK``. User errors: one line, exit 2.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys

from runners.common import UserError, check_writable, run_cli

PROG = "mugen-average"
#: config keys the runs of one soup must share: the start, the actor, the observation
SOUP_KEYS = (("student_from",), ("ppo", "actor"), ("ppo", "obs_groups"), ("env", "student_history"),
             ("env", "teacher_history"), ("env", "student_last_action"),
             ("env", "student_goal_lookahead"))


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=PROG, description="Average the actors of a ppo run's checkpoints (SWA).")
    p.add_argument("--run", required=True, nargs="+", metavar="DIR",
                   help="ppo run directories of mugen-train (model_<i>.pt, config.json)")
    p.add_argument("--from", dest="first", type=int, required=True, help="first iteration averaged")
    p.add_argument("--to", dest="last", type=int, help="last iteration averaged (default: the run's last)")
    p.add_argument("--every", type=int, metavar="K",
                   help="only iterations that are multiples of K and each run's last (leaves out the checkpoint a "
                        "stopped and resumed run saved where it stopped)")
    p.add_argument("--alpha", type=float, default=1.0,
                   help="the average's weight against the fine-tuning's start, model_0.pt (WiSE-FT; default 1: "
                        "the average alone)")
    p.add_argument("--start", metavar="CK", help="with --alpha: the start to move toward, the checkpoint the runs "
                   "went on from (mugen-train --resume CK) instead of their model_0.pt")
    p.add_argument("--out", help="the checkpoint to write (default DIR/model_swa<i>-<j>[_a<alpha>].pt)")
    return p


def _same(keys: tuple, a, b) -> bool:
    """Whether two runs agree on a `SOUP_KEYS` entry; the start (``student_from``) also where two
    paths name files of the same bytes (a run's checkpoint and its copy under models/). A key
    missing from an older run's config is its default: off or empty (False, [])."""
    unset = lambda v: v is None or v is False or v == []  # noqa: E731  (not 0: a history of 0 is set)
    if a == b or (unset(a) and unset(b)):
        return True
    if keys == ("student_from",) and a and b and os.path.isfile(a) and os.path.isfile(b):
        import filecmp

        return filecmp.cmp(a, b, shallow=False)
    return False


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)

    def run() -> int:
        from mugen_rl.averaging import write_run_average

        if args.first < 0 or (args.last is not None and args.last < args.first):
            raise UserError(f"--from {args.first} --to {args.last}: iterations must satisfy 0 <= from <= to")
        if args.every is not None and args.every < 1:
            raise UserError(f"--every {args.every}: the checkpoints' period must be a positive number of iterations")
        if not 0.0 < args.alpha <= 1.0:
            raise UserError(f"--alpha {args.alpha}: the average's weight must be in (0, 1]")
        if args.start is not None and args.alpha == 1.0:
            raise UserError(f"--start {args.start}: it is the start --alpha < 1 moves the average toward; give --alpha")
        if args.start is not None and not os.path.isfile(args.start):
            raise UserError(f"--start {args.start}: checkpoint not found")
        configs = [_run_config(run_dir) for run_dir in args.run]
        if args.alpha != 1.0 and args.start is None and not configs[0].get("student_from"):
            raise UserError(f"--alpha {args.alpha}: --run {args.run[0]} is not a fine-tuning (its config has no "
                            f"student_from), so its model_0.pt is no trained student to interpolate toward")
        for run_dir, cfg in zip(args.run[1:], configs[1:]):
            for keys in SOUP_KEYS:
                if not _same(keys, _get(cfg, keys), _get(configs[0], keys)):
                    raise UserError(f"--run {run_dir}: its config's {'.'.join(keys)} is not {args.run[0]}'s "
                                    f"(a soup averages runs of one start and network)")
        config = os.path.join(args.run[0], "config.json")
        beside = _check_config_beside(os.path.abspath(args.out), config) if args.out else None
        out, its = write_run_average(args.run, args.first, args.last, args.out, args.alpha, args.start,
                                     args.every)
        if beside is not None:
            from mugen_gym.files import atomic_path

            with atomic_path(beside) as tmp:
                shutil.copyfile(config, tmp)
        against = args.start or "the runs' model_0.pt"
        toward = f", weighted {args.alpha:g} against {against}" if args.alpha != 1.0 else ""
        print(f"{PROG}: wrote {out}: the actor averaged over {len(its)} checkpoints, iterations "
              f"{its[0]}..{its[-1]} ({' '.join(str(i) for i in its)}){toward}")
        return 0

    return run_cli(PROG, run)


def _run_config(run_dir: str) -> dict:
    path = os.path.join(run_dir, "config.json")
    if not os.path.isfile(path):
        raise UserError(f"--run {run_dir}: no config.json (not a mugen-train run directory)")
    with open(path) as f:
        try:
            return json.load(f)
        except json.JSONDecodeError as e:
            raise UserError(f"{path}: not JSON ({e})") from None


def _get(cfg: dict, keys: tuple[str, ...]):
    for k in keys:
        cfg = cfg.get(k) if isinstance(cfg, dict) else None
    return cfg


def _check_config_beside(out: str, config: str) -> str | None:
    """Where the run's `config` is to be copied for `out` (None: it is there already); a
    `UserError` if another config is."""
    out_dir = os.path.dirname(out)
    check_writable(out_dir, "--out")
    beside = os.path.join(out_dir, "config.json")
    if os.path.abspath(beside) == os.path.abspath(config):
        return None
    if os.path.exists(beside):
        with open(beside) as a, open(config) as b:
            if a.read() != b.read():
                raise UserError(f"--out {out}: {beside} is another run's config; write it elsewhere")
        return None
    return beside


if __name__ == "__main__":
    sys.exit(main())
