"""A run's learning curve by the evaluation protocol: the deployable policy of its checkpoints
against env steps and training minutes, and when it first reached a target SR.

    python benchmarks/learning_curve.py --run RUN_DIR [--every 100] [--num-envs 16] [--seed 0]
                                        [--sets seen] [--target 0.8] [--role student] [--json OUT]

Every ``--every``-th checkpoint of the run (MuGen's ``model_<iter>.pt`` or rsl-rl's) is
evaluated as ``mugen-eval`` does (`mugen_rl.evaluation.evaluate`) on ``--sets`` of the run's
task. Env steps: MuGen's own count (``Performance/total_env_steps``), else iterations x
envs x steps per env. Minutes: the run's summed ``Performance/collection_time`` and
``Performance/learning_time`` up to that iteration (compute time; pauses, resumes and
checkpoint writing do not count). Prints one row per checkpoint and the first to reach
``--target`` SR on the first set (Tab. baseline's training cost, issue "env steps and
minutes to SR 0.8").
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys


def checkpoints(run_dir: str, every: int) -> list[tuple[int, str]]:
    """(finished iterations, path) of the run's checkpoints, every `every`-th iteration, and the last."""
    from mugen_rl.checkpoints import checkpoint_index, is_rsl_rl_checkpoint, read_checkpoint_file, run_checkpoints

    found = [(checkpoint_index(path), path) for path in run_checkpoints(run_dir)] if os.path.isdir(run_dir) else []
    if not found:
        raise SystemExit(f"learning_curve.py: error: no model_<iter>.pt in {run_dir}")
    # rsl-rl names a checkpoint by its last finished iteration's index
    shift = 1 if is_rsl_rl_checkpoint(read_checkpoint_file(found[-1][1])) else 0
    # (and saves every save_interval-th index): pick by the name, report finished iterations
    picked = [(n + shift, p) for n, p in found if n % every == 0]
    if not picked or picked[-1][1] != found[-1][1]:
        picked.append((found[-1][0] + shift, found[-1][1]))
    return picked


def training_cost(scalars: dict, iterations: int, per_iteration: int) -> tuple[float, float]:
    """(env steps, compute minutes) of a run's first `iterations` iterations (logged at steps
    0 .. iterations - 1)."""
    steps, values = scalars.get("Performance/total_env_steps", ([], []))
    env_steps = dict(zip(steps, values)).get(iterations - 1, float(iterations * per_iteration))
    seconds = 0.0
    for tag in ("Performance/collection_time", "Performance/learning_time"):
        steps, values = scalars.get(tag, ([], []))
        seconds += sum(v for s, v in zip(steps, values) if s < iterations)
    return env_steps, seconds / 60.0


def first_reaching(rows: list[dict], target: float, key: str) -> dict | None:
    return next((r for r in rows if r[key] is not None and r[key] >= target), None)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="learning_curve.py", description=__doc__.split("\n\n")[0])
    p.add_argument("--run", required=True, help="a run directory of mugen-train")
    p.add_argument("--every", type=int, default=100, help="evaluate every N-th iteration's checkpoint (default 100)")
    p.add_argument("--num-envs", type=int, default=16, help="envs per clip (default 16)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--sets", nargs="+", default=["seen"], help="evaluation sets (mugen-eval --sets; default seen)")
    p.add_argument("--role", default="student", choices=["student", "teacher"])
    p.add_argument("--target", type=float, default=0.8, help="SR target on the first set (default 0.8)")
    p.add_argument("--motion-dir", help="folder of LAFAN1 G1 CSVs (LAFAN1 tasks)")
    p.add_argument("--max-frames", type=int, help="cut clips to N frames (a quick check, not the protocol)")
    p.add_argument("--json", help="write the rows as JSON")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.every < 1 or args.num_envs < 1:
        raise SystemExit("learning_curve.py: error: --every and --num-envs must be positive")
    from mugen_rl.checkpoints import load_policy
    from mugen_rl.config import env_steps_per_iteration
    from mugen_rl.evaluation import evaluate
    from mugen_rl.ppo import read_scalars
    from runners.eval import motion_sets

    with open(os.path.join(args.run, "config.json")) as f:
        cfg = json.load(f)
    per_iteration = env_steps_per_iteration(cfg)
    scalars = read_scalars(args.run)
    rows = []
    for iterations, path in checkpoints(args.run, args.every):
        policy = load_policy(path, args.role)
        sets = motion_sets(policy, args.sets, motion_dir=args.motion_dir)
        report = evaluate(policy, sets, args.num_envs, args.seed, args.max_frames)
        env_steps, minutes = training_cost(scalars, iterations, per_iteration)
        row = {"checkpoint": path, "iterations": iterations, "env_steps": env_steps, "minutes": minutes}
        for key in args.sets:
            for metric in ("SR", "MJRE", "MVE"):
                v = report[key][metric]
                row[f"{metric}_{key}"] = None if v is None or not math.isfinite(v) else v
        rows.append(row)
        cells = "  ".join(f"SR {key} {row[f'SR_{key}']:.3f}" for key in args.sets)
        print(f"learning_curve: it {iterations:5d}  env steps {env_steps:11.0f}  {minutes:6.1f} min  {cells}",
              flush=True)
    hit = first_reaching(rows, args.target, f"SR_{args.sets[0]}")
    if hit:
        print(f"learning_curve: SR {args.sets[0]} >= {args.target} first at iteration {hit['iterations']}: "
              f"{hit['env_steps']:.0f} env steps, {hit['minutes']:.1f} min of training")
    else:
        print(f"learning_curve: SR {args.sets[0]} never reached {args.target} in the checkpoints evaluated")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"run": args.run, "role": args.role, "num_envs": args.num_envs, "seed": args.seed,
                       "target": args.target, "first_reaching": hit, "rows": rows}, f, indent=2)
    return 0


if __name__ == "__main__":
    sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    sys.exit(main())
