"""Where a policy falls along its clips: an evaluation's falls in clusters, what the reference does
there, and a window of each to evaluate again from a fresh start.

    python benchmarks/fall_windows.py EVAL.json [--set seen] [--task T] [--motion-dir DIR]
        [--motions FILE ...] [--gap 1.0] [--min-falls 3] [--before 3.0] [--after 1.0]

`mugen-eval --json` lists the frame each failed env fell at (``fall_frames``). Many envs falling
at the same frames are one hard moment of the motion, not chance. Per clip, falls less than
``--gap`` s apart form a cluster; each cluster of at least ``--min-falls`` falls is printed with
its frames, its falls (of the clip's envs) and, over the ``--before`` s up to its last fall, the
reference's largest pelvis speed and |yaw rate|, its lowest pelvis and lowest non-foot link,
and a window ``CLIP[START:STOP]`` (frames of the clip's file, from ``--before`` s before the
first fall to ``--after`` s after the last). `mugen-eval --motions DIR/CLIP.csv[START:STOP]` then
tells the two cases apart: a window that fails from its reference state is hard motion; one
that passes fails only after long tracking (the state the policy arrives in).

The reference comes from the report's task and set (``--task``, ``--motion-dir`` as for
`mugen-eval`) or from ``--motions`` (the files the set was evaluated on). Last line:
``clustered: X of Y falls in N windows``.
"""

from __future__ import annotations

import argparse
import json

from mugen_gym.motion.csv_io import parse_segment
from mugen_gym.motion.library import MotionLibrary
from mugen_gym.robot import Robot
from mugen_gym.tasks import get_task
from mugen_rl.evaluation import SET_SPLITS, load_motion_files


def clusters(frames: list[int], gap: int) -> list[list[int]]:
    """`frames` sorted and split where two neighbours are more than `gap` frames apart."""
    out: list[list[int]] = []
    for f in sorted(frames):
        if out and f - out[-1][-1] <= gap:
            out[-1].append(f)
        else:
            out.append([f])
    return out


def reference_summary(lib: MotionLibrary, clip: int, first: int, last: int) -> dict[str, float]:
    """The reference of `clip` over its frames [first, last]: largest pelvis speed (horizontal)
    and |yaw rate|, lowest pelvis and lowest non-foot link (m)."""
    start = int(lib.clip_start[clip])
    rows = slice(start + max(first, 0), start + last + 1)
    non_foot = list(Robot.default().non_foot_body_idx)
    return {"max_speed": float(lib.body_lin_vel[rows, 0, :2].norm(dim=-1).max()),
            "max_yaw_rate": float(lib.body_ang_vel[rows, 0, 2].abs().max()),
            "min_pelvis_z": float(lib.body_pos[rows, 0, 2].min()),
            "min_non_foot_z": float(lib.body_pos[rows][:, non_foot, 2].min())}


def fall_windows(report: dict, lib: MotionLibrary, gap_s: float, min_falls: int, before_s: float,
                 after_s: float) -> list[dict]:
    """One row per cluster of at least `min_falls` falls of `report` (a set of `mugen-eval`'s
    JSON) on `lib`'s clips, most falls first."""
    fps, rows = lib.fps, []
    for c in report["clips"]:
        if c["name"] not in lib.names:
            raise SystemExit(f"fall_windows: clip {c['name']!r} of the report is not in the motions "
                             f"({', '.join(lib.names)}); pass the set's --task or --motions")
        index, frames = lib.names.index(c["name"]), int(lib.clip_length[lib.names.index(c["name"])])
        base, offset, _ = parse_segment(c["name"])
        for group in clusters(c.get("fall_frames") or [], round(gap_s * fps)):
            if len(group) < min_falls:
                continue
            first, last = group[0], min(group[-1], frames - 1)
            window = (max(0, first - round(before_s * fps)), min(frames, last + round(after_s * fps)))
            rows.append({"clip": c["name"], "frames": (group[0], group[-1]), "falls": len(group),
                         "envs": c["num_envs"],
                         "window": f"{base}[{window[0] + (offset or 0)}:{window[1] + (offset or 0)}]",
                         **reference_summary(lib, index, last - round(before_s * fps), last)})
    return sorted(rows, key=lambda r: -r["falls"])


def main(argv=None) -> list[dict]:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("report", help="a mugen-eval --json report")
    p.add_argument("--set", default="seen", choices=tuple(SET_SPLITS))
    p.add_argument("--task", help="the task whose motions the set holds (default: the report's)")
    p.add_argument("--motion-dir", help="folder of LAFAN1 G1 CSVs (LAFAN1 tasks; or $MUGEN_MOTION_DIR)")
    p.add_argument("--motions", nargs="+", metavar="FILE",
                   help="the files the set was evaluated on (mugen-eval --motions)")
    p.add_argument("--gap", type=float, default=1.0, help="s: falls closer than this form one cluster")
    p.add_argument("--min-falls", type=int, default=3, help="smallest cluster printed")
    p.add_argument("--before", type=float, default=3.0, help="s of reference before a cluster's first fall")
    p.add_argument("--after", type=float, default=1.0, help="s after its last fall in the window")
    args = p.parse_args(argv)

    with open(args.report) as f:
        full = json.load(f)
    if args.set not in full:
        raise SystemExit(f"fall_windows: {args.report} has no set {args.set!r} (it has {', '.join(full)})")
    report = full[args.set]
    if args.motions:
        lib = load_motion_files(args.motions)
    else:
        task = args.task or full.get("model", {}).get("task")
        if not task:
            raise SystemExit(f"fall_windows: {args.report} names no task: pass --task or --motions")
        lib = get_task(task).build_library(Robot.default(), motion_dir=args.motion_dir, split=SET_SPLITS[args.set])
    rows = fall_windows(report, lib, args.gap, args.min_falls, args.before, args.after)
    print("| clip | fall frames | falls | max speed (m/s) | max yaw rate (rad/s) | lowest pelvis (m) | "
          "lowest non-foot link (m) | window |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['clip']} | {r['frames'][0]}–{r['frames'][1]} | {r['falls']} of {r['envs']} | "
              f"{r['max_speed']:.2f} | {r['max_yaw_rate']:.2f} | {r['min_pelvis_z']:.3f} | "
              f"{r['min_non_foot_z']:.3f} | `{r['window']}` |")
    total = sum(c["num_envs"] - c["num_success"] for c in report["clips"])
    print(f"clustered: {sum(r['falls'] for r in rows)} of {total} falls in {len(rows)} windows")
    return rows


if __name__ == "__main__":
    main()
