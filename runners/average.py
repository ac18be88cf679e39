"""``mugen-average``: one checkpoint whose actor averages a ppo run's checkpoints (SWA).

    mugen-average --run DIR --from A [--to B] [--out PATH]

Averages the actors of ``DIR/model_<i>.pt`` for A <= i <= B (`mugen_rl.averaging`; beyond the
paper) into ``--out`` (default ``DIR/model_swa<A>-<B>.pt``, a name ``--resume latest`` skips),
written atomically. mugen-eval, -play and -export read it like any ppo checkpoint: they need the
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
    p.add_argument("--run", required=True, help="a ppo run directory of mugen-train (model_<i>.pt, config.json)")
    p.add_argument("--from", dest="first", type=int, required=True, help="first iteration averaged")
    p.add_argument("--to", dest="last", type=int, help="last iteration averaged (default: the run's last)")
    p.add_argument("--out", help="the checkpoint to write (default DIR/model_swa<A>-<B>.pt)")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)

    def run() -> int:
        import torch

        from mugen_gym.files import atomic_path
        from mugen_rl.averaging import average_checkpoints, run_checkpoints

        config = os.path.join(args.run, "config.json")
        if not os.path.isfile(config):
            raise UserError(f"--run {args.run}: no config.json (not a mugen-train run directory)")
        paths = run_checkpoints(args.run, args.first, args.last)
        averaged = average_checkpoints(paths)
        its = averaged["infos"]["averaged_iterations"]
        out = args.out or os.path.join(args.run, f"model_swa{its[0]}-{its[-1]}.pt")
        out_dir = os.path.dirname(os.path.abspath(out))
        check_writable(out_dir, "--out")
        os.makedirs(out_dir, exist_ok=True)
        beside = os.path.join(out_dir, "config.json")
        if os.path.abspath(beside) != os.path.abspath(config):
            if os.path.exists(beside):
                with open(beside) as a, open(config) as b:
                    if a.read() != b.read():
                        raise UserError(f"--out {out}: {beside} is another run's config; write it elsewhere")
            else:
                shutil.copyfile(config, beside)
        with atomic_path(out) as tmp:
            torch.save(averaged, tmp)
        print(f"{PROG}: wrote {out}: the actor averaged over {len(its)} checkpoints, iterations "
              f"{its[0]}..{its[-1]} ({' '.join(str(i) for i in its)})")
        return 0

    return run_cli(PROG, run)


if __name__ == "__main__":
    sys.exit(main())
