"""Run logging: named reward terms and termination causes, rsl-rl 6 tag names, the code
state in the run directory, and W&B (offline) for both runners."""

import glob
import json
import os
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import tiny_run_files
from test_env import quiet_cfg

from mugen_gym.env import MuGenG1TrackingVecEnv
from mugen_gym.env_config import EnvConfig
from mugen_gym.tracking import REWARD_TERMS, RewardConfig, reward_terms
from mugen_rl.ppo import read_scalars
from runners.train import main as train_main


def test_reward_terms_by_hand():
    err = {"anchor_pos": torch.tensor([0.0, 0.3]), "anchor_ori": torch.tensor([0.0, 0.4]),
           "body_pos_sq": torch.tensor([0.0, 0.09]), "body_ori_sq": torch.zeros(2),
           "body_lin_vel_sq": torch.zeros(2), "body_ang_vel_sq": torch.zeros(2),
           "joint_pos_sq": torch.tensor([0.0, 0.15 ** 2])}
    a, last = torch.ones(2, 3), torch.zeros(2, 3)
    terminated = torch.tensor([False, True])
    terms = reward_terms(err, a, last, terminated, RewardConfig())
    assert tuple(terms) == REWARD_TERMS
    assert torch.equal(terms["termination"], torch.zeros(2))  # off by default
    assert torch.equal(terms["joint_pos"], torch.zeros(2))  # off by default
    # at one sigma a kernel is exp(-1); the action-rate penalty is -0.1 * |a - a'|^2 = -0.3
    assert torch.allclose(terms["anchor_pos"], torch.tensor([1.0, float(np.exp(-1))]))
    assert torch.allclose(terms["body_pos"], torch.tensor([1.0, float(np.exp(-1))]))
    assert torch.allclose(terms["action_rate"], torch.tensor([-0.3, -0.3]))
    # each term's weight from the config: 2 x exp(-1) at one sigma, the others as before
    weighted = reward_terms(err, a, last, terminated,
                            RewardConfig(weight_anchor_pos=2.0, action_rate_weight=0.2, termination_weight=200.0,
                                         weight_joint_pos=0.5))
    assert torch.allclose(weighted["anchor_pos"], torch.tensor([2.0, 2 * float(np.exp(-1))]))
    assert torch.allclose(weighted["action_rate"], torch.tensor([-0.6, -0.6]))
    assert torch.equal(weighted["termination"], torch.tensor([0.0, -200.0]))  # the terminated env alone
    assert torch.allclose(weighted["joint_pos"], torch.tensor([0.5, 0.5 * float(np.exp(-1))]))  # one sigma: 0.15 rad
    assert torch.equal(weighted["body_pos"], terms["body_pos"])


def test_joint_pos_error_is_the_mean_squared_joint_angle_error():
    """The joint-angle kernel's error (`reward.weight_joint_pos`): one joint 0.3 rad off of 23 ->
    0.09 / 23; MJRE, its absolute counterpart, 0.3 / 23."""
    from mugen_gym.kinematics import BodyState
    from mugen_gym.tracking import tracking_errors

    body = BodyState(torch.zeros(1, 14, 3), torch.tensor([1.0, 0, 0, 0]).expand(1, 14, 4), torch.zeros(1, 14, 3),
                     torch.zeros(1, 14, 3))
    q, q_ref = torch.zeros(1, 23), torch.zeros(1, 23)
    q[0, 5] = 0.3
    err = tracking_errors(body, q, body, q_ref)
    assert err["joint_pos_sq"].item() == pytest.approx(0.09 / 23)
    assert err["joint_rot"].item() == pytest.approx(0.3 / 23)


def test_env_logs_reward_terms_and_termination_causes(tiny_library):
    env = MuGenG1TrackingVecEnv(3, motion_lib=tiny_library, cfg=quiet_cfg())
    env.reset(seed=0)
    rewards = []
    for _ in range(3):
        _, r, _, _, info = env.step_tensors(torch.zeros(3, 23))
        rewards.append(r[1])
        assert info["log"]["Episode_Termination/fell"] == 0.0
    env.sim.qpos[1, 2] = 0.12  # env 1 falls in the next step
    env._refresh_state()
    _, r, term, _, info = env.step_tensors(torch.zeros(3, 23))
    rewards.append(r[1])
    log = info["log"]
    assert term.tolist() == [False, True, False]
    assert log["Episode_Termination/fell"] == 1.0 and log["Episode_Termination/time_out"] == 0.0
    assert log["Episode_Termination/sim_reset"] == 0.0 and log["Episode_Termination/deviation"] == 0.0
    assert {f"Episode_Reward/{k}" for k in REWARD_TERMS} <= set(log)
    # per-step means of the ended episode: the terms add up to its mean reward
    assert np.isclose(sum(log[f"Episode_Reward/{k}"] for k in REWARD_TERMS), log["Episode/reward"], atol=1e-5)
    assert np.isclose(log["Episode/reward"], float(torch.stack(rewards).mean()), atol=1e-5)
    assert log["Episode_Reward/termination"] == 0.0
    env.close()


def test_termination_penalty_charges_the_step_an_env_falls(tiny_library):
    """`reward.termination_weight`: the falling env's reward on its last step is its tracking
    reward minus the weight, the other envs' and the earlier steps' are those without it."""
    rewards = {}
    for weight in (0.0, 200.0):
        cfg = quiet_cfg()
        cfg.reward.termination_weight = weight
        env = MuGenG1TrackingVecEnv(3, motion_lib=tiny_library, cfg=cfg)
        env.reset(seed=0)
        steps = [env.step_tensors(torch.zeros(3, 23))[1] for _ in range(2)]
        env.sim.qpos[1, 2] = 0.12  # env 1 falls in the next step
        env._refresh_state()
        _, r, term, _, info = env.step_tensors(torch.zeros(3, 23))
        assert term.tolist() == [False, True, False]
        rewards[weight] = torch.stack([*steps, r])
        if weight:
            assert np.isclose(info["log"]["Episode_Reward/termination"], -200.0 / 3, atol=1e-4)  # per-step mean
        env.close()
    diff = rewards[200.0] - rewards[0.0]
    assert torch.allclose(diff, torch.tensor([[0.0, 0, 0], [0, 0, 0], [0, -200.0, 0]]), atol=1e-4)


def test_termination_penalty_spares_time_outs_and_refuses_a_signed_weight(tiny_library):
    """A time-out is not charged: every env's episode ends at its third step with the same reward
    as without the penalty. Isaac Lab's signed -200 is refused by name (it would pay for falls)."""
    rewards = {}
    for weight in (0.0, 200.0):
        cfg = quiet_cfg(max_episode_length=3)
        cfg.reward.termination_weight = weight
        env = MuGenG1TrackingVecEnv(2, motion_lib=tiny_library, cfg=cfg)
        env.reset(seed=0)
        out = [env.step_tensors(torch.zeros(2, 23)) for _ in range(3)]
        assert out[-1][3].all() and not out[-1][2].any()  # truncated, not terminated
        rewards[weight] = torch.stack([o[1] for o in out])
        env.close()
    assert torch.allclose(rewards[200.0], rewards[0.0])
    with pytest.raises(ValueError, match="reward.termination_weight must be a number >= 0"):
        EnvConfig.from_dict({"reward": {"termination_weight": -200.0}})


@pytest.fixture(scope="module")
def tiny_files(tmp_path_factory, tiny_library):
    root = tmp_path_factory.mktemp("logging")
    return (root, *tiny_run_files(root, tiny_library, max_episode_length=5))  # episodes end inside 2 iterations


def _train(tiny_files, algo, *extra):
    root, lib, cfg = tiny_files
    logs = root / f"runs_{algo}_{'_'.join(extra)}"
    argv = ["--task", "g1_walk", "--algo", algo, "--motion-lib", str(lib), "--config", str(cfg), "--num-envs", "4",
            "--log-dir", str(logs), *extra]
    assert train_main([*argv, "--max-iterations", "2"]) == 0
    (run,) = glob.glob(str(logs / "g1_walk" / "*"))
    return Path(run), argv


@pytest.mark.parametrize("algo", ["mugen", "ppo"])
def test_tensorboard_tags_and_code_state(tiny_files, algo):
    run, _ = _train(tiny_files, algo)
    tags = set(read_scalars(str(run)))
    assert {"Training/mean_episode_length", "Performance/steps_per_second", "Performance/collection_time",
            "Episode/survival", "Episode_Termination/fell"} <= tags, tags
    assert any(t.startswith("Episode_Reward/") for t in tags)
    assert not any(t.startswith(("Perf/", "Train/")) for t in tags)  # rsl-rl 5's names are gone
    diff = run / "git" / f"{Path(__file__).resolve().parents[1].name}.diff"
    if (Path(__file__).resolve().parents[1] / ".git").exists():
        text = diff.read_text()
        assert "--- git commit ---" in text and "--- git diff ---" in text


@pytest.mark.parametrize("algo", ["mugen", "ppo"])
def test_wandb_offline_and_resume(tiny_files, algo, monkeypatch):
    """--logger wandb in offline mode (no network): a W&B run in the run directory next to the
    TensorBoard events; --resume continues at the exact next iteration."""
    pytest.importorskip("wandb")
    monkeypatch.setenv("WANDB_MODE", "offline")
    monkeypatch.delenv("WANDB_DIR", raising=False)
    monkeypatch.setenv("WANDB_SILENT", "true")
    run, argv = _train(tiny_files, algo, "--logger", "wandb", "--wandb-project", "mugen-test")
    assert glob.glob(str(run / "wandb" / "offline-run-*")), os.listdir(run)
    assert json.loads((run / "config.json").read_text())["logger"] == "wandb"
    assert train_main([*argv, "--max-iterations", "3", "--resume", "latest"]) == 0
    steps, _ = read_scalars(str(run))["Performance/steps_per_second"]
    assert steps == [0, 1, 2]  # every iteration logged once
    last = "model_3.pt" if algo == "mugen" else "model_2.pt"  # rsl-rl names by the last index
    assert torch.load(run / last, weights_only=True)["iter"] == (3 if algo == "mugen" else 2)
