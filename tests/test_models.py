"""The committed checkpoint under models/g1_walk: it loads safely, acts, and `--resume` continues it."""

import glob
import json
from pathlib import Path

import pytest
import torch

from mugen_gym.env import MuGenG1TrackingVecEnv
from mugen_rl.checkpoints import load_policy
from mugen_rl.evaluation import eval_env_config
from runners.train import main

MODEL_DIR = Path(__file__).resolve().parents[1] / "models" / "g1_walk"
CHECKPOINT = MODEL_DIR / "mugen_g1_walk.pt"


def test_model_card_matches_the_checkpoint():
    ckpt = torch.load(CHECKPOINT, weights_only=True)  # no pickled code in a shipped file
    config = json.loads((MODEL_DIR / "config.json").read_text())
    assert ckpt["config"] == config and ckpt["iter"] == config["max_iterations"]
    card = (MODEL_DIR / "README.md").read_text()
    assert f"iteration {ckpt['iter']}" in card and "mugen-train --task g1_walk" in card


@pytest.mark.parametrize("role", ["teacher", "student"])
def test_committed_policy_acts_on_the_env(role):
    policy = load_policy(str(CHECKPOINT), role)
    env = MuGenG1TrackingVecEnv(4, task="g1_walk", cfg=eval_env_config(policy, 300))
    obs = env.reset_tensors(seed=0, options={"clip": "walk_fwd_0.6"})
    fell = torch.zeros(4, dtype=torch.bool)
    for _ in range(90):  # 3 s: holding the default pose falls after about 2 s, open-loop replay 1.3 s
        with torch.no_grad():
            action, _ = policy.act(obs)
        assert action.shape == (4, 23) and torch.isfinite(action).all()
        obs, _, terminated, _, _ = env.step_tensors(action)
        fell |= terminated
    assert not fell.any()
    env.close()


def test_resume_continues_the_committed_checkpoint(tmp_path):
    it = torch.load(CHECKPOINT, weights_only=True)["iter"]
    logs = tmp_path / "runs"
    assert main(["--task", "g1_walk", "--resume", str(CHECKPOINT), "--num-envs", "4",
                 "--max-iterations", str(it + 1), "--log-dir", str(logs), "--run-name", "more"]) == 0
    (run,) = glob.glob(str(logs / "g1_walk" / "*_more"))
    assert torch.load(Path(run) / f"model_{it + 1}.pt", weights_only=True)["iter"] == it + 1
