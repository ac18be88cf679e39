"""``mugen-deploy``: sim2sim of an exported ONNX policy on a G1 MJCF (`mugen_gym.deploy.sim2sim`).

    mugen-deploy --onnx policy.onnx (--motion FILE [--clip NAME] | --task T --clip NAME | --command VX,VY,YAW)
                 [--model PATH] [--seconds S] [--interp-seconds S] [--no-band]
                 [--armature motors|model] [--viewer] [--json OUT.json]
                 [--save-reference OUT.npz] [--motion-dir DIR]

``--motion`` takes a reference file (``mugen-reference-1`` ``.npz``, read with numpy
alone), a MuGen motion library ``.npz`` (with ``--clip``, default its first clip) or a
LAFAN1 G1 ``.csv``; ``--task T --clip NAME`` takes a clip of a task's train or test
motions. The last three are turned into a reference by our `MotionLibrary` (this needs
torch; ``--save-reference`` keeps the result for a robot computer without it).
``--model`` is our MJCF by default; e.g. ``../shared/robots/unitree_g1/g1_23dof.xml``
for Unitree's official one (the sim2sim gap). Prints SR, MJRE, MVE. A skill policy
(``mugen-export`` of an ``--algo skills`` checkpoint) takes ``--command VX,VY,YAW_RATE`` (m/s,
m/s, rad/s; the root's heading frame; ``--command=-0.3,0,0`` for a negative first value)
instead of a motion, starts standing and prints the time
up, the distance, the mean velocity and the command error over ``--seconds`` (default 20).
User errors: one line, exit 2.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys

from runners.common import (
    UserError,
    check_display,
    check_writable,
    code_walk,
    parse_command,
    run_cli,
    task_clip_library,
)

PROG = "mugen-deploy"


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=PROG, description="Run an exported MuGen policy in MuJoCo like on the robot.")
    p.add_argument("--onnx", required=True, help="the policy of mugen-export")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--motion", help="reference .npz, motion library .npz or LAFAN1 G1 .csv")
    src.add_argument("--task", help="take --clip from this task's motions")
    src.add_argument("--command", type=parse_command, metavar="VX,VY,YAW_RATE",
                     help="a skill policy's velocity command (m/s, m/s, rad/s), instead of a motion; a negative "
                          "first value needs '=': --command=-0.3,0,0")
    p.add_argument("--clip", help="clip name (a motion library's or a task's)")
    p.add_argument("--model", help="robot MJCF (default: ours; e.g. ../shared/robots/unitree_g1/g1_23dof.xml)")
    p.add_argument("--seconds", type=float,
                   help="track at most this long (default: the whole clip); follow --command this long (default 20 s)")
    p.add_argument("--interp-seconds", type=float, default=1.0,
                   help="standing pose -> first frame, or standing before a --command (default 1 s)")
    p.add_argument("--no-band", action="store_true", help="no elastic band holding the pelvis during interpolation")
    p.add_argument("--armature", choices=["motors", "model"], default="motors",
                   help="joint armature: the motors' where the model has none (default), or the model's")
    p.add_argument("--viewer", action="store_true", help="watch it in MuJoCo's viewer, real time (needs a display)")
    p.add_argument("--json", metavar="OUT.json", help="write the result as JSON")
    p.add_argument("--save-reference", metavar="OUT.npz", help="write the reference used (numpy-only format)")
    p.add_argument("--motion-dir", help="folder of LAFAN1 G1 CSVs (LAFAN1 tasks; or $MUGEN_MOTION_DIR)")
    return p


def load_motion(args):
    """The `Reference` the arguments name (torch only for libraries, CSVs and tasks)."""
    from mugen_gym.deploy.reference import is_reference_file, load_reference

    if args.motion and args.motion.endswith(".npz") and is_reference_file(args.motion):
        ref = load_reference(args.motion)
        if args.clip and args.clip != ref.name:
            raise UserError(f"{args.motion} holds the clip {ref.name!r}, not {args.clip!r}")
        return ref
    from mugen_gym.deploy.reference import reference_from_library

    if args.motion:
        from mugen_rl.evaluation import load_motion_files

        if not os.path.isfile(args.motion):
            raise FileNotFoundError(2, "motion file not found", args.motion)
        lib = load_motion_files([args.motion])  # a motion library .npz or a LAFAN1 G1 .csv
        clip = args.clip or lib.names[0]
    else:
        if not args.clip:
            raise UserError("--task needs --clip NAME")
        lib, clip = task_clip_library(args.task, args.clip, args.motion_dir)
    if clip not in lib.names:
        raise UserError(f"no clip {clip!r} in {args.motion}; it has: {', '.join(lib.names)}")
    return reference_from_library(lib, clip)


def run(args: argparse.Namespace) -> int:
    from mugen_gym.deploy.sim2sim import DeployConfig, OnnxPolicy, Sim2Sim, run_viewer_loop

    if args.seconds is not None and not (math.isfinite(args.seconds) and args.seconds > 0):
        raise UserError(f"--seconds must be a positive number, got {args.seconds}")
    if not (math.isfinite(args.interp_seconds) and args.interp_seconds >= 0):
        raise UserError(f"--interp-seconds must be a number >= 0, got {args.interp_seconds}")
    for flag, path in (("--json", args.json), ("--save-reference", args.save_reference)):
        if path:
            check_writable(os.path.dirname(os.path.abspath(path)), flag)
    if args.viewer:
        check_display("run without it for the numbers")
    policy = OnnxPolicy(args.onnx)
    if policy.command_policy != (args.command is not None):
        raise UserError(f"{args.onnx} is a skill policy: give --command VX,VY,YAW_RATE, not a motion"
                        if policy.command_policy else
                        f"{args.onnx} tracks a reference motion: give --motion or --task/--clip, not --command")
    if args.command and (args.clip or args.motion_dir):
        flag = "--clip" if args.clip else "--motion-dir"
        raise UserError(f"--command takes no {flag}: a skill policy tracks no motion")
    ref = None if args.command else load_motion(args)
    if args.save_reference:
        if ref is None:
            raise UserError("--save-reference needs a reference motion (--motion or --task)")
        ref.save(args.save_reference)
        print(f"{PROG}: wrote {args.save_reference}")
    cfg = DeployConfig(seconds=args.seconds, interp_seconds=args.interp_seconds, band=not args.no_band,
                       armature=args.armature)
    sim = Sim2Sim(policy, ref, args.model, cfg, command=args.command)
    what = f"command {args.command}" if ref is None else f"{ref.name} ({ref.num_frames} frames)"
    print(f"{PROG}: {what} on {sim.model_path}: PD {1 / cfg.pd_dt:.0f} Hz, "
          f"policy {1 / (cfg.pd_dt * cfg.decimation):.0f} Hz, {cfg.interp_seconds:g} s interpolation"
          + "".join(f"; {n}" for n in sim.notes), flush=True)
    result = run_viewer_loop(sim) if args.viewer else sim.run()
    fps = 1 / (cfg.pd_dt * cfg.decimation)
    phase = "tracking" if ref is not None else "following the command"
    fell = "no fall" if result.success else (f"fell after {result.tracked_steps / fps:.2f} s of {phase}"
                                            if result.tracked_steps else "fell during the interpolation")

    def f(v):
        return "-" if not math.isfinite(v) else f"{v:.4f}"

    if ref is None:
        vx, vy, yaw = result.achieved
        print(f"{PROG}: SR {result.SR:.0f} ({fell}), up {result.tracked_steps}/{result.total_steps} steps, "
              f"distance {result.distance_m:.2f} m, achieved ({f(vx)} m/s, {f(vy)} m/s, {f(yaw)} rad/s), "
              f"command error {f(result.command_error)}")
    else:
        print(f"{PROG}: SR {result.SR:.0f} ({fell}), tracked {result.tracked_steps}/{result.total_steps} steps, "
              f"MJRE {f(result.MJRE)} rad, MVE {f(result.MVE)} m/s")
    if result.codes:
        print(f"{PROG}: codes {code_walk(result.codes)}")
    if args.json:
        d = result.to_dict()
        with open(args.json, "w") as fh:
            json.dump(d, fh, indent=2)
        print(f"{PROG}: wrote {args.json}")
    return 0


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return run_cli(PROG, lambda: run(args))


if __name__ == "__main__":
    sys.exit(main())
