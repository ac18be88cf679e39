"""``mugen-average``: one checkpoint whose actor averages a ppo run's checkpoints (SWA).

    mugen-average --run DIR [DIR ...] --from A [--to B] [--out PATH]

Averages the actors of ``DIR/model_<i>.pt`` for A <= i <= B (`mugen_rl.averaging`; beyond the
paper) into ``--out`` (default ``DIR/model_swa<A>-<B>.pt``, a name ``--resume latest`` skips),
written atomically. Several runs (the same start fine-tuned with other seeds: a model soup)
average together into ``--out``, which they then need; the first run's ``config.json`` is
theirs. mugen-eval, -play and -export read the result like any ppo checkpoint: they need the
run's ``config.json`` beside it, copied there when ``--out`` is in another directory that has
none. User errors: one line, exit 2.
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys

from runners.common import UserError, check_writable, run_cli

PROG = "mugen-average"


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=PROG, description="Average the actors of a ppo run's checkpoints (SWA).")
    p.add_argument("--run", required=True, nargs="+", metavar="DIR",
                   help="ppo run directories of mugen-train (model_<i>.pt, config.json)")
    p.add_argument("--from", dest="first", type=int, required=True, help="first iteration averaged")
    p.add_argument("--to", dest="last", type=int, help="last iteration averaged (default: the run's last)")
    p.add_argument("--out", help="the checkpoint to write (default DIR/model_swa<A>-<B>.pt)")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)

    def run() -> int:
        from mugen_rl.averaging import write_run_average

        for run_dir in args.run:
            if not os.path.isfile(os.path.join(run_dir, "config.json")):
                raise UserError(f"--run {run_dir}: no config.json (not a mugen-train run directory)")
        if len(args.run) > 1 and not args.out:
            raise UserError(f"--run with {len(args.run)} runs needs --out")
        config = os.path.join(args.run[0], "config.json")
        if args.out:
            _config_beside(os.path.abspath(args.out), config)
        out, its = write_run_average(args.run, args.first, args.last, args.out)
        print(f"{PROG}: wrote {out}: the actor averaged over {len(its)} checkpoints, iterations "
              f"{its[0]}..{its[-1]} ({' '.join(str(i) for i in its)})")
        return 0

    return run_cli(PROG, run)


def _config_beside(out: str, config: str) -> None:
    """The run's `config` beside `out` (copied there if none is; an error if another is)."""
    out_dir = os.path.dirname(out)
    check_writable(out_dir, "--out")
    beside = os.path.join(out_dir, "config.json")
    if os.path.abspath(beside) == os.path.abspath(config):
        return
    if os.path.exists(beside):
        with open(beside) as a, open(config) as b:
            if a.read() != b.read():
                raise UserError(f"--out {out}: {beside} is another run's config; write it elsewhere")
        return
    os.makedirs(out_dir, exist_ok=True)
    shutil.copyfile(config, beside)


if __name__ == "__main__":
    sys.exit(main())
