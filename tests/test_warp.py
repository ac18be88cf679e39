"""The MuJoCo Warp backend (``EnvConfig.physics = "warp"``) against ``mujoco.rollout`` on Warp's CPU
device: the same states, controls and domain randomization give the same trajectories.

Warp compiles its kernels on first use (about a minute on a 2-core CPU, cached on disk after).
Tolerances: Warp steps in float32, MuJoCo in float64; over 30 control steps (180 physics steps,
with foot contacts) the measured gap is ~1e-6 in qpos and ~1e-4 in qvel; the bounds are 100x that.
"""

import json

import numpy as np
import pytest
import torch

pytest.importorskip("mujoco_warp", reason="the [warp] extra is not installed")

from conftest import assert_model_holds_the_draws, rollout_step_reads  # noqa: E402

from mugen_gym.env import MuGenG1TrackingVecEnv  # noqa: E402
from mugen_gym.env_config import EnvConfig  # noqa: E402
from mugen_gym.sim import BatchedSim  # noqa: E402
from mugen_gym.warp_sim import WarpSim  # noqa: E402
from runners.train import main  # noqa: E402

QPOS_TOL, QVEL_TOL = 1e-4, 1e-2


def _start(robot, n: int, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    rng = np.random.default_rng(seed)
    qpos, qvel = np.tile(robot.default_qpos, (n, 1)), np.zeros((n, robot.model.nv))
    qpos[:, robot.qpos_adr] += rng.uniform(-0.05, 0.05, (n, robot.num_joints))
    qvel[:, robot.dof_adr] = rng.uniform(-0.5, 0.5, (n, robot.num_joints))
    return torch.as_tensor(qpos), torch.as_tensor(qvel)


def _hold(robot, n: int, k: int = 0) -> torch.Tensor:
    ctrl = torch.zeros(n, robot.model.nu, dtype=torch.float64)
    ctrl[:, robot.actuator_ids] = torch.as_tensor(robot.default_joint_pos + 0.1 * np.sin(0.2 * k + np.arange(23)))
    return ctrl


def test_warp_sim_steps_as_mujoco(robot):
    n = 3
    sims = BatchedSim(robot.model, n, nthread=1), WarpSim(robot.model, n)
    qpos, qvel = _start(robot, n)
    for sim in sims:
        sim.set_state(torch.arange(n), qpos, qvel)
    for k in range(30):
        blown = [sim.step(_hold(robot, n, k)) for sim in sims]
        assert not blown[0].any() and not blown[1].any()
    mj, wp = sims
    assert (mj.qpos - wp.qpos.double()).abs().max() < QPOS_TOL
    assert (mj.qvel - wp.qvel.double()).abs().max() < QVEL_TOL
    assert mj.qpos[0, 2] < robot.default_qpos[2] - 0.05  # it moved: the comparison is not of a still robot


def test_warp_sim_flags_and_resets_a_blown_up_env(robot):
    sim = WarpSim(robot.model, 3)
    qpos, qvel = _start(robot, 3)
    qvel[1, robot.dof_adr[0]] = 1e6
    sim.set_state(torch.arange(3), qpos, qvel)
    assert sim.step(_hold(robot, 3)).tolist() == [False, True, False]
    assert torch.isfinite(sim.qpos).all() and (sim.qvel[1] == 0).all()
    assert torch.equal(sim.qpos[1], torch.as_tensor(robot.model.qpos0, dtype=torch.float32))


def test_env_on_warp_matches_the_mujoco_env(tiny_library):
    """Reset (reference-state init, reset noise, domain randomization draws) and 30 steps of the
    whole env: observations, rewards and terminations agree. (Float32 against float64 physics
    can part at a contact event: of env seeds 0-3, three agree to 2e-4 over the 30 steps, and
    in seed 3 one env's trajectory parts at step 23, observations then 1.0 apart.)"""
    envs = [MuGenG1TrackingVecEnv(4, motion_lib=tiny_library, cfg=EnvConfig(physics=p)) for p in ("mujoco", "warp")]
    obs = [e.reset_tensors(seed=0) for e in envs]
    for e in range(4):
        assert_model_holds_the_draws(envs[1], e)
    assert torch.equal(envs[0].randomizer.params["friction"], envs[1].randomizer.params["friction"])
    gen = torch.Generator().manual_seed(0)
    for _ in range(30):
        for group in ("teacher", "student"):
            torch.testing.assert_close(obs[1][group], obs[0][group], atol=1e-3, rtol=1e-3)
        action = 0.3 * torch.randn(4, envs[0].num_actions, generator=gen)
        steps = [e.step_tensors(action) for e in envs]
        obs = [s[0] for s in steps]
        torch.testing.assert_close(steps[1][1], steps[0][1], atol=1e-3, rtol=1e-3)  # reward
        assert torch.equal(steps[1][2], steps[0][2])  # terminated
    for e in envs:
        e.close()


def test_a_rollout_step_on_warp_reads_back_only_the_env_ids_to_restart(make_env, monkeypatch):
    """On the Warp backend a control step of the collection loop reads back only the two index
    sets of envs to restart (segment ran out, episode ended): stepping, blow-up flags and
    domain randomization stay on Warp's device (`tests/test_runner.py` has the CPU backend)."""
    env = make_env(num_envs=8, segment_length=2, max_episode_length=3, physics="warp",
                   adaptive_sampling={"enabled": True})
    assert rollout_step_reads(env, monkeypatch) == 2


def test_mugen_train_runs_on_warp(tiny_cli):
    """Issue acceptance: `mugen-train --task g1_walk --physics warp --device cpu --num-envs 4
    --max-iterations 2` (here on the tiny library and config)."""
    args, logs = tiny_cli
    assert main([*args, "--physics", "warp", "--device", "cpu", "--max-iterations", "2"]) == 0
    (config,) = logs.glob("g1_walk/*/config.json")
    assert json.loads(config.read_text())["env"]["physics"] == "warp"
    assert list(config.parent.glob("model_*.pt"))


def test_mugen_eval_runs_a_mujoco_trained_policy_on_warp(root, tmp_path, capsys):
    """`mugen-eval --physics warp`: the same protocol on the other backend, which the report
    records; on a short clip both backends give the same SR and nearly the same MJRE."""
    from evalkit import tiny_checkpoint, tiny_library_file

    from runners.eval import main as eval_main

    ckpt, lib = tiny_checkpoint(root), tiny_library_file(root)
    reports = {}
    for physics in ("mujoco", "warp"):
        out = tmp_path / f"{physics}.json"
        assert eval_main(["--checkpoint", str(ckpt), "--motions", str(lib), "--num-envs", "2", "--max-frames", "20",
                          "--sets", "unseen", "--physics", physics, "--json", str(out)]) == 0
        reports[physics] = json.loads(out.read_text())
    assert reports["warp"]["protocol"]["physics"] == "warp" and reports["mujoco"]["protocol"]["physics"] == "mujoco"
    mj, wp = reports["mujoco"]["unseen"], reports["warp"]["unseen"]
    assert wp["SR"] == mj["SR"] and wp["alive_fraction"] == pytest.approx(mj["alive_fraction"], abs=1e-6)
    if mj["MJRE"] is not None:
        assert wp["MJRE"] == pytest.approx(mj["MJRE"], abs=1e-3)
