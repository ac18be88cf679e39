"""The skill policy over a MuGen codebook (`mugen_rl.skills`): its distribution, its start at
the code prior, the command reward by hand, the env's contract, and rsl-rl's PPO on it."""

import math

import pytest
import torch
from evalkit import tiny_checkpoint

from mugen_gym.env import MuGenG1TrackingVecEnv
from mugen_gym.motion.library import MotionLibrary
from mugen_rl.checkpoints import CheckpointError, load_policy
from mugen_rl.config import ConfigError, deep_merge, default_config, validate_config
from mugen_rl.skills import (
    COMMAND_DIM,
    CategoricalDistribution,
    PriorActorNetwork,
    SkillLoadedPolicy,
    SkillVecEnv,
    command_reward,
    runner_config,
    sample_commands,
    skill_env_config,
)


@pytest.fixture(scope="module")
def policy(root):
    return load_policy(str(tiny_checkpoint(root)))


def skills_section(**overrides) -> dict:
    """A config's ``skills`` section: the defaults with `overrides` merged in."""
    return deep_merge(default_config()["skills"], overrides)


def skill_env(policy, num_envs=3, **overrides):
    cfg = skills_section(**overrides)
    lib = MotionLibrary.load(policy.config["motion_lib"])
    env = MuGenG1TrackingVecEnv(num_envs, motion_lib=lib, cfg=skill_env_config(policy, cfg["episode_s"]))
    return SkillVecEnv(env, policy, cfg, seed=0)


def test_categorical_distribution_by_hand():
    d = CategoricalDistribution(1, num_codes=4)
    logits = torch.log(torch.tensor([[0.1, 0.2, 0.3, 0.4], [0.25, 0.25, 0.25, 0.25]]))
    d.update(logits)
    sample = d.sample()
    assert sample.shape == (2, 1) and sample.dtype == torch.float32 and ((sample >= 0) & (sample <= 3)).all()
    torch.testing.assert_close(d.log_prob(torch.tensor([[2.0], [0.0]])), torch.log(torch.tensor([0.3, 0.25])))
    uniform_entropy = math.log(4)
    assert d.entropy[1].item() == pytest.approx(uniform_entropy) and d.std[1].item() == pytest.approx(4.0)
    assert torch.equal(d.deterministic_output(logits)[0], torch.tensor([3.0]))
    assert torch.equal(d.as_deterministic_output_module()(logits)[0], torch.tensor([3.0]))
    assert torch.allclose(d.kl_divergence(d.params, d.params), torch.zeros(2))
    p, q = torch.tensor([0.1, 0.2, 0.3, 0.4]), torch.full((4,), 0.25)
    kl = d.kl_divergence((logits[:1],), (logits[1:],))
    assert kl.item() == pytest.approx(float((p * (p / q).log()).sum()), rel=1e-5)
    assert d.input_dim == 4
    with pytest.raises(ValueError, match="output_dim must be 1"):
        CategoricalDistribution(2, num_codes=4)


def test_the_actor_starts_as_the_code_prior(policy):
    state_dim = policy.alg.student_dims[0]
    net = PriorActorNetwork(state_dim + COMMAND_DIM, policy.num_codes, state_dim,
                            list(policy.config["prior"]["hidden"]), policy.config["prior"]["activation"])
    net.init_from_prior(policy.prior)
    state = torch.randn(5, state_dim)
    for command in (torch.zeros(5, 3), torch.randn(5, 3)):
        torch.testing.assert_close(net(torch.cat([state, command], -1)), policy.prior(state))
    with pytest.raises(ValueError, match="expected"):
        PriorActorNetwork(state_dim, policy.num_codes, state_dim, [8])


def test_command_reward_by_hand():
    cfg = {"lin_vel_weight": 1.0, "yaw_rate_weight": 0.5, "sigma": 0.25}
    command = torch.tensor([[1.0, 0.0, 0.5], [1.0, 0.0, 0.5]])
    achieved = torch.tensor([[1.0, 0.0, 0.5], [0.5, 0.0, 0.0]])  # exact; 0.5 m/s and 0.5 rad/s short
    r = command_reward(achieved, command, cfg)
    torch.testing.assert_close(r, torch.tensor([1.5, math.exp(-0.25 / 0.25) + 0.5 * math.exp(-0.25 / 0.25)]))


def test_commands_lie_in_their_ranges():
    cfg = {"lin_vel_x": [0.5, 1.0], "lin_vel_y": [-0.1, 0.1], "yaw_rate": [0.1, 0.2], "standing_ratio": 0.0,
           "turning_ratio": 0.0}
    c = sample_commands(1000, cfg, torch.Generator().manual_seed(0))
    for i, (lo, hi) in enumerate([cfg["lin_vel_x"], cfg["lin_vel_y"], cfg["yaw_rate"]]):
        assert lo <= c[:, i].min() and c[:, i].max() <= hi and c[:, i].max() - c[:, i].min() > 0.9 * (hi - lo)


def test_standing_and_turning_shares_of_the_commands():
    """20% stand (0, 0, 0), 30% turn in place (0, 0, yaw in range), the rest move: counted over
    20000 draws (binomial std of a share ~0.003)."""
    cfg = {"lin_vel_x": [0.5, 1.0], "lin_vel_y": [0.1, 0.2], "yaw_rate": [0.1, 0.2], "standing_ratio": 0.2,
           "turning_ratio": 0.3}
    c = sample_commands(20000, cfg, torch.Generator().manual_seed(0))
    moving, yaw = c[:, :2].abs().sum(-1) > 0, c[:, 2] != 0
    assert (~moving & ~yaw).float().mean() == pytest.approx(0.2, abs=0.015)
    assert (~moving & yaw).float().mean() == pytest.approx(0.3, abs=0.015)
    assert (moving & yaw).float().mean() == pytest.approx(0.5, abs=0.015) and not (moving & ~yaw).any()
    assert c[yaw, 2].min() >= 0.1 and c[moving, 0].min() >= 0.5
    with pytest.raises(ConfigError, match="standing_ratio and turning_ratio"):
        validate_config(deep_merge(default_config(), {"skills": {"commands": {"standing_ratio": 0.6,
                                                                              "turning_ratio": 0.5}}}))


def test_skill_env_decodes_codes_rewards_commands_and_redraws_them(policy, monkeypatch):
    dt = policy.env_config().control_dt
    env = skill_env(policy, commands={"resample_s": 2 * dt})
    obs = env.reset(seed=0)
    state_dim = policy.alg.student_dims[0]
    assert obs["skill"].shape == (3, state_dim + COMMAND_DIM)
    assert obs["critic"].shape == (3, policy.alg.teacher_dims[0] + COMMAND_DIM)
    assert torch.equal(obs["skill"][:, -COMMAND_DIM:], env.command)
    codes = torch.tensor([[0.0], [1.0], [2.0]])
    expected = policy.alg.student_average.decode(obs["skill"][:, :state_dim],
                                                 policy.codebook.lookup(codes.squeeze(-1).long()))[0]
    sent = {}
    step_tensors = env.env.step_tensors

    def spy(actions):
        sent["actions"] = actions.clone()
        return step_tensors(actions)
    monkeypatch.setattr(env.env, "step_tensors", spy)
    first = env.command.clone()
    obs, reward, done, extras = env.step(codes)
    torch.testing.assert_close(sent["actions"], expected)
    assert reward.shape == (3,) and done.shape == (3,) and "Skills/command_error" in extras["log"]
    assert torch.all(reward[~done] > 0) and torch.all(reward[~done] <= 1.5)
    assert torch.equal(env.command[~done], first[~done])  # kept for resample_s (2 steps) ...
    env.step(codes)
    assert not torch.equal(env.command, first)  # ... then redrawn
    env.close()


def test_a_fall_costs_the_penalty_and_no_tracking_reward(policy, monkeypatch):
    env = skill_env(policy, reward={"fall_penalty": -7.0})
    env.reset(seed=0)
    step_tensors = env.env.step_tensors

    def fall_of_env_1(actions):
        obs, r, terminated, truncated, info = step_tensors(actions)
        return obs, r, terminated | torch.tensor([False, True, False]), truncated, info
    monkeypatch.setattr(env.env, "step_tensors", fall_of_env_1)
    _, reward, done, _ = env.step(torch.zeros(3, 1))
    assert done[1] and reward[1].item() == -7.0
    env.close()


def test_rsl_rl_ppo_trains_the_skill_policy(policy):
    from rsl_rl.runners import OnPolicyRunner

    from mugen_rl.skills import init_actor

    env = skill_env(policy, num_envs=4)
    cfg = deep_merge(default_config(), {"algo": "skills", "num_steps_per_env": 8,
                                        "ppo": {"algorithm": {"num_learning_epochs": 1, "num_mini_batches": 2},
                                                "critic": {"hidden_dims": [32]}}})
    runner = OnPolicyRunner(env, runner_config(cfg, policy), log_dir=None, device="cpu")
    init_actor(runner, policy)
    before = [p.clone() for p in runner.alg.actor.parameters()]
    runner.learn(2)
    assert any(not torch.equal(a, b) for a, b in zip(before, runner.alg.actor.parameters()))
    codes = runner.get_inference_policy()(env.get_observations())
    assert codes.shape == (4, 1) and torch.equal(codes, codes.round())
    env.close()


def test_mugen_train_skills_run_resumes_and_steers_the_generation_benchmark(root, tmp_path, capsys):
    import json

    from conftest import benchmark_module

    from runners.train import main

    ckpt = tiny_checkpoint(root)
    logs = tmp_path / "runs"
    base = ["--task", "g1_walk", "--algo", "skills", "--num-envs", "2", "--log-dir", str(logs),
            "--set", "num_steps_per_env=4"]
    assert main([*base, "--skills-from", str(ckpt), "--max-iterations", "2", "--run-name", "sk"]) == 0
    (run,) = (logs / "g1_walk").glob("*_sk")
    config = json.loads((run / "config.json").read_text())
    assert config["algo"] == "skills" and config["skills_from"] == str(ckpt)
    assert config["env"]["max_episode_length"] == skill_env_config(load_policy(str(ckpt)), 20.0).max_episode_length
    policy = load_policy(str(run / "model_1.pt"))
    assert isinstance(policy, SkillLoadedPolicy) and policy.iteration == 2
    with pytest.raises(CheckpointError, match="velocity command"):
        policy.generate(torch.zeros(1, 1))
    with pytest.raises(CheckpointError, match="--role teacher is not available"):
        load_policy(str(run / "model_1.pt"), "teacher")
    with pytest.raises(CheckpointError, match="tracks no reference"):
        policy.act({"student": torch.zeros(1, 1)})
    from mugen_rl.finetune import load_student
    with pytest.raises(CheckpointError, match="an rsl-rl checkpoint"):
        load_student(str(run / "model_1.pt"))
    shipped = tmp_path / "models" / "skills"  # a copy naming its codebook relative to itself, as models/ does
    shipped.mkdir(parents=True)
    (shipped / "model.pt").write_bytes((run / "model_1.pt").read_bytes())
    (tmp_path / "models" / "codebook.pt").write_bytes(ckpt.read_bytes())
    (shipped / "config.json").write_text(json.dumps({**config, "skills_from": "../codebook.pt"}))
    assert load_policy(str(shipped / "model.pt")).path == str(tmp_path / "models" / "codebook.pt")
    # resuming the shipped copy (a new run folder) finds its codebook from the copy's folder, not the cwd
    assert main([*base, "--resume", str(shipped / "model.pt"), "--max-iterations", "3", "--run-name", "again"]) == 0
    (again,) = (logs / "g1_walk").glob("*_again")
    assert json.loads((again / "config.json").read_text())["skills_from"] == str(tmp_path / "models" / "codebook.pt")
    (tmp_path / "models" / "codebook.pt").unlink()
    with pytest.raises(CheckpointError, match="which is not there"):
        load_policy(str(shipped / "model.pt"))
    assert main([*base, "--resume", str(run / "model_1.pt"), "--max-iterations", "3"]) == 0
    assert (run / "model_2.pt").exists()
    generation = benchmark_module("generation")
    out = tmp_path / "gen.json"
    assert generation.main(["--checkpoint", str(run / "model_2.pt"), "--num-envs", "2", "--seconds", "0.2",
                            "--command", "0.5,0,0", "--json", str(out)]) == 0
    assert json.loads(out.read_text())["command"] == [0.5, 0.0, 0.0]
    with pytest.raises(SystemExit, match="pass --command"):
        generation.main(["--checkpoint", str(run / "model_2.pt"), "--num-envs", "2", "--seconds", "0.2"])
    other = [a for a in base if a not in ("--algo", "skills")]
    assert main([*other, "--algo", "ppo", "--skills-from", str(ckpt), "--max-iterations", "1"]) == 2
    assert "skills_from needs algo 'skills'" in capsys.readouterr().err
    assert main([*base, "--max-iterations", "1"]) == 2
    assert "needs skills_from" in capsys.readouterr().err


def test_bad_skills_settings_are_config_errors():
    from mugen_rl.config import ConfigError, validate_config

    good = deep_merge(default_config(), {"algo": "skills", "skills_from": "ck.pt"})
    validate_config(good)
    for bad, match in (({"commands": {"lin_vel_x": [1.0, 0.0]}}, "skills.commands.lin_vel_x"),
                       ({"commands": {"resample_s": 0.0}}, "must be > 0"), ({"reward": {"sigma": 0.0}}, "must be > 0")):
        with pytest.raises(ConfigError, match=match):
            validate_config(deep_merge(good, {"skills": bad}))
