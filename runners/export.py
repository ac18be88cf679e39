"""``mugen-export``: the student policy, with its history handling, as an ONNX file.

    mugen-export --checkpoint PATH --out policy.onnx [--opset N]

Any checkpoint of ``mugen-train`` (MuGen's student, a ppo run's actor, or a skills run's
command-following policy); the graph and its metadata are `mugen_rl.export`'s, the format
`mugen_gym.deploy.policy_format`'s. Writes ``--out`` (a ``.onnx`` file) and the metadata beside
it (``policy.onnx`` -> ``policy.json``). User errors: one line, exit 2.
"""

from __future__ import annotations

import argparse
import os
import sys

from runners.common import UserError, check_writable, run_cli

PROG = "mugen-export"


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=PROG, description="Export a checkpoint's student policy to ONNX.")
    p.add_argument("--checkpoint", required=True, help="a model_<iter>.pt of mugen-train (any algo, skills included)")
    p.add_argument("--out", required=True, help="the .onnx file to write (its metadata also beside it as .json)")
    p.add_argument("--opset", type=int, default=18, help="ONNX opset (default 18)")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)

    def run() -> int:
        if not args.out.endswith(".onnx"):
            raise UserError(f"--out must name a .onnx file, got {args.out}")
        check_writable(os.path.dirname(os.path.abspath(args.out)), "--out")
        from mugen_rl.export import export_onnx, sidecar_path

        meta = export_onnx(args.checkpoint, args.out, args.opset)
        print(f"{PROG}: wrote {args.out} (history {meta['history_length']} frames, "
              f"{meta['control_rate_hz']:g} Hz) and {sidecar_path(args.out)}")
        return 0

    return run_cli(PROG, run)


if __name__ == "__main__":
    sys.exit(main())
