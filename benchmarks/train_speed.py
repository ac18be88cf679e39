"""Seconds per MuGen iteration by stage and part, against raw MuJoCo stepping (issue: speed).

Trains ``g1_walk``'s defaults (or ``--config``) from a fresh start at a fixed seed with the
schedule's milestones moved so that each stage (pretrain, warmup, distill) runs
``--iterations`` iterations, and prints per stage the mean seconds per iteration split into
collection, world-model, teacher, student and prior updates. The first iteration of the run
(buffer fill, normalization and codebook init, any compilation) is printed apart and left
out of the means. Then raw `mujoco.rollout` stepping of the same model and env count in the
same process (`env_throughput.raw_limit`). The last line, ``ratio: X``, is the env steps
trained per second of wall time over the pretrain and warmup iterations divided by the raw
env steps per second.

    python benchmarks/train_speed.py [--iterations 4] [--num-envs N] [--config FILE] [--device cuda]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time

import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from env_throughput import raw_limit  # noqa: E402

from mugen_rl.config import resolve_config  # noqa: E402
from mugen_rl.runner import MuGenRunner, seed_all  # noqa: E402
from runners.train import make_env  # noqa: E402

PARTS = ("collect", "world_model", "teacher", "student", "prior")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--iterations", type=int, default=4, help="iterations per stage (default 4)")
    p.add_argument("--num-envs", type=int, help="envs (default: the task's)")
    p.add_argument("--task", default="g1_walk")
    p.add_argument("--config", help="JSON overrides, as mugen-train --config")
    p.add_argument("--device", default="cpu")
    p.add_argument("--raw-steps", type=int, default=100, help="control steps of the raw rollout measurement")
    args = p.parse_args(argv)
    k = args.iterations
    overrides = {"seed": 0, "device": args.device, "schedule": {"milestones": [k + 1, 2 * k + 1, 10 * k + 1]}}
    if args.num_envs:
        overrides["num_envs"] = args.num_envs
    files = [json.load(open(args.config))] if args.config else []
    cfg = resolve_config(args.task, *files, overrides)
    seed_all(cfg["seed"])
    env = make_env(cfg)
    runner = MuGenRunner(env, cfg, device=cfg["device"])
    runner.sync_timing = True
    rows = []

    def record(summary):
        rows.append({"it": summary["it"], "stage": summary["stage"], "collect": summary["collect_time"],
                     "learn": summary["learn_time"], **runner.update_times,
                     "env_steps": summary["scalars"]["Performance/total_env_steps"]})

    runner.on_iteration = record
    print(f"train_speed: task {args.task}, {cfg['num_envs']} envs x {cfg['num_steps_per_env']} steps, "
          f"device {cfg['device']}, torch threads {torch.get_num_threads()}, "
          f"compile {cfg['algorithm']['compile']} (env {cfg['env']['compile']})",
          flush=True)
    start = time.perf_counter()
    runner.learn(3 * k + 1)
    print(f"train_speed: {3 * k + 1} iterations in {time.perf_counter() - start:.1f} s")
    env.close()
    first = rows[0]
    print(f"first iteration ({first['stage']}, init and compile): {first['collect'] + first['learn']:.2f} s")
    header = f"{'stage':<9} {'s/iter':>7} " + " ".join(f"{p:>11}" for p in PARTS)
    print(header)
    for stage in ("pretrain", "warmup", "distill"):
        its = [r for r in rows[1:] if r["stage"] == stage]
        if not its:
            continue
        total = statistics.mean(r["collect"] + r["learn"] for r in its)
        parts = [statistics.mean(r.get(p, 0.0) for r in its) for p in PARTS]
        print(f"{stage:<9} {total:7.2f} " + " ".join(f"{v:11.2f}" for v in parts))
    trained = [r for r in rows[1:] if r["stage"] in ("pretrain", "warmup")]
    steps = sum(cfg["num_envs"] * cfg["num_steps_per_env"] for _ in trained)
    wall = sum(r["collect"] + r["learn"] for r in trained)
    from mugen_gym.robot import Robot

    substeps = cfg["env"]["substeps"]
    raw = raw_limit(Robot.default(), cfg["num_envs"], args.raw_steps, substeps, os.cpu_count() or 1) / substeps
    print(f"trained: {steps / wall:.0f} env steps/s over pretrain + warmup; raw mujoco.rollout: {raw:.0f} env steps/s")
    print(f"ratio: {steps / wall / raw:.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
