"""Env steps/s and MuGen training speed against the number of envs, for one physics backend and
device (issue: scale out).

For each size: the vector env alone (random actions, observations and rewards included; its
first steps, with any compilation, untimed) and, unless ``--no-training``, ``--iterations``
pretraining iterations of MuGen on the task's defaults at that size (the first, with buffer
fill, initialization and compilation, untimed). Prints a Markdown table and, last,
``largest: N envs, X env steps/s``.

    python benchmarks/scale.py [--sizes 64 256 1024 4096] [--physics mujoco|warp] [--device cpu|cuda]
                               [--steps 50] [--iterations 2] [--no-training] [--task g1_walk]
                               [--config FILE] [--motion-lib FILE]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys

import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from env_throughput import env_rate  # noqa: E402

from mugen_gym.env_config import PHYSICS  # noqa: E402
from mugen_rl.config import resolve_config  # noqa: E402


def training_rate(cfg: dict, iterations: int) -> float:
    """Mean seconds per MuGen iteration over `iterations` iterations after the first."""
    from mugen_rl.runner import MuGenRunner, seed_all
    from runners.train import make_env

    seed_all(cfg["seed"])
    env = make_env(cfg)
    runner = MuGenRunner(env, cfg, device=cfg["device"])
    runner.sync_timing = True
    times = []
    runner.on_iteration = lambda s: times.append(s["collect_time"] + s["learn_time"])
    runner.learn(iterations + 1)
    env.close()
    return statistics.mean(times[1:])


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--sizes", type=int, nargs="+", default=[64, 256, 1024, 4096])
    p.add_argument("--physics", choices=list(PHYSICS), default="mujoco")
    p.add_argument("--device", default="cpu")
    p.add_argument("--steps", type=int, default=50, help="timed env steps per size")
    p.add_argument("--iterations", type=int, default=2, help="timed training iterations per size")
    p.add_argument("--no-training", action="store_true", help="the env only")
    p.add_argument("--task", default="g1_walk")
    p.add_argument("--config", help="JSON overrides of the trainer config, as mugen-train --config")
    p.add_argument("--motion-lib", help="a motion library .npz instead of the task's motions")
    args = p.parse_args(argv)
    if min(args.sizes) < 1 or args.steps < 1 or args.iterations < 1:
        raise SystemExit("scale.py: error: --sizes, --steps and --iterations must be positive")
    files = [json.load(open(args.config))] if args.config else []
    print(f"scale: task {args.task}, physics {args.physics}, device {args.device}, {os.cpu_count()} cores, "
          f"torch {torch.__version__}")
    print("| envs | env steps/s | physics steps/s | s / training iteration | env steps trained/s |")
    print("|---|---|---|---|---|")
    rate, k = 0.0, args.iterations  # the milestones below keep every timed iteration in pretraining
    for n in args.sizes:
        cfg = resolve_config(args.task, *files, {"num_envs": n, "device": args.device, "seed": 0,
                                                 "motion_lib": args.motion_lib,
                                                 "env": {"physics": args.physics},
                                                 "schedule": {"milestones": [k + 2, k + 3, k + 4]}})
        physics = env_rate(n, args.steps, cfg["env"]["compile"], cfg["env"]["final_obs"], args.physics,
                           args.device, args.task, cfg["motion_lib"])
        rate = physics / cfg["env"]["substeps"]
        if args.no_training:
            trained = "-", "-"
        else:
            s = training_rate(cfg, args.iterations)
            trained = f"{s:.2f}", f"{n * cfg['num_steps_per_env'] / s:.0f}"
        print(f"| {n} | {rate:.0f} | {physics:.0f} | {trained[0]} | {trained[1]} |", flush=True)
    print(f"largest: {args.sizes[-1]} envs, {rate:.0f} env steps/s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
