"""Stretches of a task's reference motions that the robot cannot stand in: both feet in the air.

    python benchmarks/reference_feasibility.py --task g1_lafan1_locomotion [--split train] [--motion-dir DIR]
        [--foot-height 0.1] [--min-seconds 0.5]

Retargeted human motion can leave the robot's feet off the ground for long stretches (a kneel
whose shins the retargeting could not put on the floor). A tracking policy started on such a
frame (reference-state initialization) falls at once, and BeyondMimic-style adaptive sampling
then draws ever more starts there (`env.adaptive_sampling.min_steps_up` leaves such falls out).
Per clip: the stretches of at least `--min-seconds` in which the lower foot is above
`--foot-height` m (a run's flight phases last ~0.1 s), with their start second and length, and the
lowest pelvis and non-foot link heights of the clip. Last line: ``airborne: X s of Y s (Z%)``.
"""

from __future__ import annotations

import argparse

import torch
from torch import Tensor

from mugen_gym.robot import Robot
from mugen_gym.tasks import get_task


def airborne_stretches(foot_height: Tensor, fps: float, threshold: float, min_seconds: float) -> list[tuple]:
    """(start second, seconds) of each stretch of at least `min_seconds` in which `foot_height`
    (frames,), the lower foot's height, stays above `threshold`."""
    up = (foot_height > threshold).tolist() + [False]
    out, start = [], None
    for f, a in enumerate(up):
        if a and start is None:
            start = f
        elif not a and start is not None:
            if (f - start) / fps >= min_seconds:
                out.append((start / fps, (f - start) / fps))
            start = None
    return out


def main(argv=None) -> list[dict]:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--task", required=True)
    p.add_argument("--split", default="train", choices=("train", "test", "disjoint"))
    p.add_argument("--motion-dir", help="folder of LAFAN1 G1 CSVs (LAFAN1 tasks; or $MUGEN_MOTION_DIR)")
    p.add_argument("--foot-height", type=float, default=0.1, help="m: the lower foot above this is in the air")
    p.add_argument("--min-seconds", type=float, default=0.5, help="shortest stretch reported")
    args = p.parse_args(argv)

    robot = Robot.default()
    lib = get_task(args.task).build_library(robot, motion_dir=args.motion_dir, split=args.split)
    feet, others = torch.as_tensor(robot.foot_body_idx), torch.as_tensor(robot.non_foot_body_idx)
    rows, airborne, total = [], 0.0, 0.0
    print("| clip | seconds | stretches with both feet above "
          f"{args.foot_height:g} m (start s: length s) | lowest pelvis (m) | lowest non-foot link (m) |")
    print("|---|---|---|---|---|")
    for c, name in enumerate(lib.names):
        frames = slice(int(lib.clip_start[c]), int(lib.clip_start[c] + lib.clip_length[c]))
        z = lib.body_pos[frames, :, 2].cpu()
        stretches = airborne_stretches(z[:, feet].min(-1).values, lib.fps, args.foot_height, args.min_seconds)
        seconds = int(lib.clip_length[c]) / lib.fps
        rows.append({"clip": name, "seconds": seconds, "airborne": stretches})
        airborne += sum(s for _, s in stretches)
        total += seconds
        cells = ", ".join(f"{a:.1f}: {s:.1f}" for a, s in stretches) or "-"
        print(f"| {name} | {seconds:.1f} | {cells} | {float(z[:, 0].min()):.2f} | {float(z[:, others].min()):.2f} |")
    print(f"airborne: {airborne:.1f} s of {total:.1f} s ({100 * airborne / total:.1f}%)")
    return rows


if __name__ == "__main__":
    main()
