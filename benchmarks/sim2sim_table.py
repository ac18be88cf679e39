"""Sim2sim of an exported policy on every clip of a task, on one or more G1 MJCFs.

    python benchmarks/sim2sim_table.py --onnx policy.onnx --task T [--sets seen unseen unseen_disjoint]
        [--model ours] [--model ../shared/robots/unitree_g1/g1_23dof.xml] [--seconds S]
        [--motion-dir DIR] [--json OUT.json]

Each clip runs once per model in `mugen_gym.deploy.sim2sim` (what ``mugen-deploy`` runs: PD at
480 Hz, the policy at 30 Hz, 1 s of interpolation from standing with the elastic band, one
robot, no domain randomization, no reset), from its first frame to its end (or ``--seconds``).
``--model ours`` (the default) is our MJCF; any other value an MJCF file. Prints a Markdown table
(steps tracked before a fall, of the clip's; SR; MJRE while up) and per model the SR over the
clips, the fraction of all frames tracked and how many clips it tracks for 15 s (the quick
check's window); the last line is ``SR: <model> X ...``. One deterministic run per clip and model
is one draw of where the robot falls, not a rate.
"""

from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from mugen_gym.deploy.sim2sim import DeployConfig, OnnxPolicy, Sim2Sim  # noqa: E402

QUICK_CHECK_STEPS = 450  # 15 s at 30 Hz: `mugen-eval --max-frames 450`


def references(task_name: str, sets: list[str], motion_dir: str | None) -> list[tuple[str, object]]:
    """(set, `Reference`) of every clip of the task's `sets` (mugen-eval's set names); a set the
    task does not have is skipped, with a line saying so."""
    from mugen_gym.deploy.reference import reference_from_library
    from mugen_gym.robot import Robot
    from mugen_gym.tasks import get_task
    from mugen_rl.evaluation import SET_SPLITS

    task, robot, out = get_task(task_name), Robot.default(), []
    for name in sets:
        if not task.motions(SET_SPLITS[name]):
            print(f"task {task_name} has no {name} set: skipped")
            continue
        lib = task.build_library(robot, motion_dir, split=SET_SPLITS[name])
        out += [(name, reference_from_library(lib, clip)) for clip in lib.names]
    return out


def summarize(rows: list[dict], model: str) -> dict:
    """SR over the clips, fraction of all frames tracked, clips tracked for `QUICK_CHECK_STEPS`."""
    mine = [r for r in rows if r["model_name"] == model]
    return {"model": model, "clips": len(mine), "SR": float(np.mean([r["SR"] for r in mine])),
            "frames_tracked": sum(r["tracked_steps"] for r in mine) / sum(r["total_steps"] for r in mine),
            "up_at_15s": sum(r["tracked_steps"] >= min(QUICK_CHECK_STEPS, r["total_steps"]) for r in mine)}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--onnx", required=True, help="a tracking policy of mugen-export")
    p.add_argument("--task", required=True)
    p.add_argument("--sets", nargs="+", default=["seen"], choices=["seen", "unseen", "unseen_disjoint"])
    p.add_argument("--model", action="append", help="'ours' or an MJCF file; repeat for several (default: ours)")
    p.add_argument("--seconds", type=float, help="track at most this long (default: whole clips)")
    p.add_argument("--motion-dir", help="folder of LAFAN1 G1 CSVs (LAFAN1 tasks; or $MUGEN_MOTION_DIR)")
    p.add_argument("--json", metavar="OUT.json", help="write every run and the summaries")
    args = p.parse_args(argv)
    policy = OnnxPolicy(args.onnx)
    if policy.command_policy:
        p.error(f"{args.onnx} is a skill policy: it follows commands (mugen-deploy --command), it tracks no clip")
    models = args.model or ["ours"]
    rows = []
    for set_name, ref in references(args.task, args.sets, args.motion_dir):
        for model in models:
            sim = Sim2Sim(policy, ref, None if model == "ours" else model, DeployConfig(seconds=args.seconds))
            r = sim.run().to_dict()
            rows.append({**r, "set": set_name, "model_name": model})
            print(f"{set_name} {ref.name} on {model}: {r['tracked_steps']}/{r['total_steps']} steps, SR {r['SR']:.0f}",
                  flush=True)
    print("\n| set | clip | frames | " + " | ".join(f"{m}: tracked / SR / MJRE" for m in models) + " |")
    print("|---|---|---|" + "---|" * len(models))
    for i in range(0, len(rows), len(models)):
        group = rows[i:i + len(models)]
        cells = [f"{r['tracked_steps']} / {r['SR']:.0f} / {'-' if r['MJRE'] is None else format(r['MJRE'], '.3f')}"
                 for r in group]
        print(f"| {group[0]['set']} | {group[0]['clip']} | {group[0]['total_steps']} | " + " | ".join(cells) + " |")
    summaries = [summarize(rows, m) for m in models]
    print()
    for s in summaries:
        print(f"{s['model']}: SR {s['SR']:.3f} over {s['clips']} clips, {s['frames_tracked']:.3f} of the frames "
              f"tracked, {s['up_at_15s']} of {s['clips']} clips tracked for 15 s")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"onnx": os.path.abspath(args.onnx), "task": args.task, "seconds": args.seconds,
                       "runs": rows, "summaries": summaries}, f, indent=2)
    print("SR: " + " ".join(f"{s['model']} {s['SR']:.3f}" for s in summaries))
    return 0


if __name__ == "__main__":
    sys.exit(main())
