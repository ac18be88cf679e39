"""Physics steps per second of the vector env against the machine's physical limit.

The limit is raw stepping of the same model with the same substeps and nothing else:
`mujoco.rollout` (C++ threads, GIL released) over all cores, on the same number of envs,
with random controls. The env is measured with random actions, observations and
everything included. Prints one line per size and, last, ``ratio: X.XX`` (env / limit at
the largest size).

    python benchmarks/env_throughput.py [--sizes 64 256] [--steps 150] [--compile | --training]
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


def env_rate(num_envs: int, steps: int, compile: bool, final_obs: bool, physics: str = "mujoco",
             device: str = "cpu", task: str = "g1_walk", motion_lib: str | None = None) -> float:
    """Physics steps/s of the vector env (the task's motions, or a motion library file)."""
    lib = MotionLibrary.load(motion_lib, device=device) if motion_lib else None
    env = MuGenG1TrackingVecEnv(num_envs, task=task, motion_lib=lib, device=device,
                                cfg={"compile": compile, "final_obs": final_obs, "physics": physics})
    env.reset(seed=0)
    warmup = torch.zeros(num_envs, env.num_actions, device=device)
    for _ in range(3):  # torch.compile's one-off compile (and first-call costs) are not timed
        env.step_tensors(warmup)
    gen = torch.Generator().manual_seed(0)
    actions = [(torch.rand(num_envs, env.num_actions, generator=gen) * 2 - 1).to(device) for _ in range(steps)]
    start = time.perf_counter()
    for a in actions:
        env.step_tensors(a)
    elapsed = time.perf_counter() - start
    env.close()
    return steps * num_envs * env.cfg.substeps / elapsed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[64, 256])
    parser.add_argument("--steps", type=int, default=150)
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
        env_sps = env_rate(n, args.steps, compile, final_obs)
        limit = raw_limit(robot, n, args.steps, 6, nthread)
        ratio = env_sps / limit
        print(f"envs {n:5d}: env {env_sps:10.0f} physics steps/s, raw rollout limit {limit:10.0f}, "
              f"ratio {ratio:.2f}")
    print(f"ratio: {ratio:.2f}")


if __name__ == "__main__":
    main()
