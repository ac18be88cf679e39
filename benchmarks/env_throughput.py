"""Physics steps per second of the vector env against the machine's physical limit.

The limit is raw stepping of the same model with the same substeps and nothing else:
`mujoco.rollout` (C++ threads, GIL released) over all cores, on the same number of envs,
with random controls. The env is measured with random actions, observations and
everything included; env and raw measurements alternate (`--repeats`) and the ratio is the
median of the neighbouring pairs' ratios. Prints one line per size and, last, ``ratio: X.XX``
(env / limit at the largest size).

    python benchmarks/env_throughput.py [--sizes 64 256] [--steps 150] [--repeats 3] [--compile | --training]
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
import torch
from mujoco import rollout

from mugen_gym.env import MuGenG1TrackingVecEnv
from mugen_gym.motion.library import MotionLibrary
from mugen_gym.robot import Robot


def raw_limit(robot: Robot, num_envs: int, steps: int, substeps: int, nthread: int) -> float:
    """Physics steps/s of bare `mujoco.rollout` over `num_envs` copies, fresh states each control step."""
    import copy

    import mujoco

    model = copy.copy(robot.model)
    model.opt.timestep = (1 / 30) / substeps
    models = [copy.copy(model) for _ in range(num_envs)]
    datas = [mujoco.MjData(model) for _ in range(nthread)]
    nstate = mujoco.mj_stateSize(model, mujoco.mjtState.mjSTATE_FULLPHYSICS)
    state = np.zeros((num_envs, nstate))
    state[:, 1:1 + model.nq] = robot.default_qpos
    out = np.zeros((num_envs, substeps, nstate))
    rng = np.random.default_rng(0)
    ctrl = np.zeros((num_envs, substeps, model.nu))
    with rollout.Rollout(nthread=nthread) as pool:
        start = time.perf_counter()
        for _ in range(steps):
            ctrl[:] = robot.default_joint_pos + rng.uniform(-0.3, 0.3, (num_envs, 1, model.nu))
            pool.rollout(models, datas, state, ctrl, nstep=substeps, state=out, skip_checks=True)
            state[:] = out[:, -1]
            fallen = state[:, 3] < 0.3  # restart fallen robots standing, as the env would
            state[fallen, 1:] = 0.0
            state[fallen, 1:1 + model.nq] = robot.default_qpos
        elapsed = time.perf_counter() - start
    return steps * num_envs * substeps / elapsed


def make_env(num_envs: int, compile: bool, final_obs: bool, physics: str = "mujoco", device: str = "cpu",
             task: str = "g1_walk", motion_lib: str | None = None) -> MuGenG1TrackingVecEnv:
    """The vector env (the task's motions, or a motion library file), reset and warmed up:
    torch.compile's one-off compile (and first-call costs) are not timed."""
    lib = MotionLibrary.load(motion_lib, device=device) if motion_lib else None
    env = MuGenG1TrackingVecEnv(num_envs, task=task, motion_lib=lib, device=device,
                                cfg={"compile": compile, "final_obs": final_obs, "physics": physics})
    env.reset(seed=0)
    warmup = torch.zeros(num_envs, env.num_actions, device=device)
    for _ in range(3):
        env.step_tensors(warmup)
    return env


def time_env(env: MuGenG1TrackingVecEnv, steps: int, seed: int = 0) -> float:
    """Physics steps/s of `steps` control steps of `env` with uniform random actions."""
    gen = torch.Generator().manual_seed(seed)
    n, device = env.num_envs, env.device
    actions = [(torch.rand(n, env.num_actions, generator=gen) * 2 - 1).to(device) for _ in range(steps)]
    start = time.perf_counter()
    for a in actions:
        env.step_tensors(a)
    elapsed = time.perf_counter() - start
    return steps * n * env.cfg.substeps / elapsed


def env_rate(num_envs: int, steps: int, compile: bool, final_obs: bool, physics: str = "mujoco",
             device: str = "cpu", task: str = "g1_walk", motion_lib: str | None = None) -> float:
    """Physics steps/s of a fresh vector env (`make_env`'s arguments)."""
    env = make_env(num_envs, compile, final_obs, physics, device, task, motion_lib)
    rate = time_env(env, steps)
    env.close()
    return rate


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[64, 256])
    parser.add_argument("--steps", type=int, default=150)
    parser.add_argument("--repeats", type=int, default=3, help="alternating env / raw measurements per size")
    parser.add_argument("--compile", action="store_true",
                        help="EnvConfig.compile: torch.compile the step's tensor work")
    parser.add_argument("--training", action="store_true",
                        help="mugen-train's env configuration: compiled, no final observations")
    args = parser.parse_args()
    torch.set_num_threads(1)  # the physics threads use the cores; torch ops are small
    nthread = os.cpu_count() or 1
    robot = Robot.default()
    compile, final_obs = args.compile or args.training, not args.training
    print(f"cores: {nthread}, torch threads: {torch.get_num_threads()}, compile: {compile}, final_obs: {final_obs}")
    ratio = 0.0
    for n in args.sizes:
        env = make_env(n, compile, final_obs)
        # env and raw stepping alternate, `--repeats` times: the host's speed drifts by tens of
        # percent within minutes here, so a ratio is only fair between neighbouring measurements
        pairs = [(time_env(env, args.steps, seed=r), raw_limit(robot, n, args.steps, 6, nthread))
                 for r in range(args.repeats)]
        env.close()
        ratios = sorted(e / lim for e, lim in pairs)
        ratio = ratios[len(ratios) // 2]
        env_sps, limit = (float(np.median([p[i] for p in pairs])) for i in (0, 1))
        print(f"envs {n:5d}: env {env_sps:10.0f} physics steps/s, raw rollout limit {limit:10.0f} (medians), "
              f"ratio {ratio:.2f} (median of {' '.join(f'{r:.2f}' for r in ratios)})")
    print(f"ratio: {ratio:.2f}")


if __name__ == "__main__":
    main()
