"""The trainer config: typed defaults, the resolved dicts they give, each task's trainer settings."""

import dataclasses
import json
from pathlib import Path

import pytest

from mugen_gym.env_config import EnvConfig
from mugen_gym.tasks import Task, UnknownTaskError, task_names
from mugen_rl import config_types as types
from mugen_rl.config import ConfigError, default_config, resolve_config
from mugen_rl.tasks import TRAINER_OVERRIDES

MODELS = Path(__file__).resolve().parents[1] / "models"


def test_default_config_is_the_dataclasses_as_dicts():
    cfg = default_config()
    sections = {"schedule": types.ScheduleConfig, "policy": types.PolicyConfig, "world_model": types.WorldModelConfig,
                "prior": types.PriorConfig, "algorithm": types.AlgorithmConfig, "ppo": types.PpoConfig}
    for name, cls in sections.items():
        assert cfg[name] == dataclasses.asdict(cls()), name
    assert cfg["env"] == {**dataclasses.asdict(EnvConfig()), "compile": True, "final_obs": False}
    assert list(cfg) == [f.name for f in dataclasses.fields(types.TrainConfig)]
    assert json.loads(json.dumps(cfg)) == cfg  # plain JSON values: lists, not tuples
    cfg["policy"]["encoder_hidden"].append(8)
    assert default_config()["policy"]["encoder_hidden"] == [256, 256]  # a fresh copy each call


def test_resolved_configs_are_those_before_the_dataclasses():
    """The dicts `resolve_config` gave when the defaults were one nested dict (commit 02255ab):
    the config.json that code wrote for a committed run comes back key for key, in order."""
    committed = json.loads((MODELS / "g1_lafan1_ablation" / "vq_hs0" / "config.json").read_text())
    run = {k: committed[k] for k in ("seed", "run_name", "motion_dir", "teacher_from")}
    cfg = resolve_config("g1_lafan1_ablation", run, {"env": {"student_history": 0}})
    # keys added since, at their defaults (which keep the behaviour of that code)
    assert cfg["algorithm"].pop("student_decoder_init") == "random"
    assert cfg["policy"].pop("teacher_hidden") == []
    assert cfg["policy"].pop("teacher_decoder_hidden") == []
    assert cfg["schedule"].pop("adaptive_sampling_from") == 0
    assert cfg["policy"].pop("student_estimator_hidden") is None
    assert cfg["algorithm"].pop("beta_estimate") == 1.0
    assert cfg["algorithm"].pop("beta_smooth_warmup") is None
    assert cfg["algorithm"].pop("student_stages_noise_std") is None
    assert cfg["algorithm"].pop("num_student_wm_updates") == 0
    assert cfg["algorithm"].pop("beta_student_wm") == 1.0
    assert cfg["algorithm"].pop("world_model_after_ms2") is False
    assert cfg["algorithm"].pop("teacher_selection_window") == 0
    assert cfg["algorithm"].pop("teacher_selection_every") == 50
    assert cfg["algorithm"].pop("teacher_selection_envs") == 16
    assert cfg["algorithm"].pop("teacher_average_decay") == 0.0  # ms2 freezes the live teacher
    assert cfg["env"].pop("student_last_action") is False
    assert list(cfg["env"].pop("student_goal_lookahead")) == []  # the goal is m_{t+1} alone (paper)
    for k in ("student_emb_dim", "student_encoder_hidden", "student_decoder_hidden"):
        assert cfg["policy"].pop(k) is None
    for term in ("anchor_pos", "anchor_ori", "body_pos", "body_ori", "body_lin_vel", "body_ang_vel"):
        assert cfg["env"]["reward"].pop(f"weight_{term}") == 1.0
    assert cfg["env"]["reward"].pop("termination_weight") == 0.0  # BeyondMimic's reward: no fall penalty
    assert cfg["env"]["reward"].pop("weight_joint_pos") == 0.0  # nor a joint-angle term
    assert cfg["env"]["reward"].pop("sigma_joint_pos") == 0.15
    assert cfg["env"].pop("physics") == "mujoco"
    assert cfg["env"]["adaptive_sampling"].pop("min_steps_up") == 0  # every fall counts
    assert cfg["env"]["adaptive_sampling"].pop("weighting") == "falls"  # BeyondMimic's counts
    assert cfg["env"]["adaptive_sampling"].pop("prior_steps") == 1000.0
    assert cfg.pop("student_from") is None
    assert cfg.pop("skills_from") is None
    assert cfg.pop("skills") == {"episode_s": 20.0, "commands": {"lin_vel_x": [-0.3, 2.0], "lin_vel_y": [-0.3, 0.3],
                                                                 "yaw_rate": [-0.8, 0.8], "resample_s": 5.0,
                                                                 "standing_ratio": 0.0, "turning_ratio": 0.0},
                                 "reward": {"lin_vel_weight": 1.0, "yaw_rate_weight": 0.5, "sigma": 0.25,
                                            "fall_penalty": -2.0}}
    assert cfg["ppo"]["actor"].pop("network_cfg") is None
    assert cfg["ppo"].pop("finetune") == {"critic_warmup_iterations": 50, "init_std": 0.05, "learning_rate": 1e-5,
                                          "teacher_bc_learning_rate": 0.0, "teacher_bc_epochs": 1}
    assert cfg["ppo"].pop("average_from") is None
    assert json.dumps(cfg) == json.dumps(committed)
    # g1_walk has the same recipe but for the teacher's average; a few of its values by hand
    walk = resolve_config("g1_walk")
    ablation = resolve_config("g1_lafan1_ablation")
    ablation["algorithm"]["teacher_average_decay"] = 0.99
    assert walk == {**ablation, "task": "g1_walk"}
    assert (walk["max_iterations"], walk["buffer_steps"], walk["model_buffer_steps"]) == (1400, 1024, 256)
    assert walk["schedule"] == {"milestones": [500, 800, 1100], "smooth_transition": True, "adaptive_sampling_from": 0}
    a = walk["algorithm"]
    assert (a["learning_rate"], a["wm_horizon"], a["teacher_horizon"], a["student_horizon"]) == (5e-4, 8, 24, 32)
    assert (a["student_average_decay"], a["teacher_average_decay"]) == (0.99, 0.99)
    assert a["teacher_weights"] == [0.2, 0.1, 0.5 / 30, 0.5 / 30] and walk["policy"]["bottleneck"] == "vq"
    assert walk["env"]["adaptive_sampling"]["enabled"] and walk["env"]["compile"] and not walk["env"]["final_obs"]
    assert walk["ppo"]["actor"]["distribution_cfg"] == {"class_name": "GaussianDistribution", "init_std": 0.3,
                                                        "std_type": "scalar"}
    assert "distribution_cfg" not in walk["ppo"]["critic"]


def test_tasks_trainer_settings_live_in_mugen_rl(monkeypatch):
    assert "runner" not in {f.name for f in dataclasses.fields(Task)}  # the gym task: motions and env only
    assert set(TRAINER_OVERRIDES) <= set(task_names())
    assert resolve_config("g1_walk")["algorithm"]["num_student_updates"] == \
        TRAINER_OVERRIDES["g1_walk"]["algorithm"]["num_student_updates"] == 32
    # the locomotion task: the Tab. baseline's recipe with the state-estimating student
    loco, ablation = resolve_config("g1_lafan1_locomotion"), resolve_config("g1_lafan1_ablation")
    assert loco["policy"]["student_estimator_hidden"] == [256, 256]
    assert ablation["policy"]["student_estimator_hidden"] is None
    assert loco["algorithm"]["student_decoder_init"] == "teacher"
    assert loco["schedule"] == ablation["schedule"] and loco["env"]["adaptive_sampling"]["enabled"]
    # a task without trainer settings trains with the defaults
    monkeypatch.delitem(TRAINER_OVERRIDES, "g1_lafan1_locomotion")
    expected = default_config()
    expected["task"], expected["policy"]["bottleneck"] = "g1_lafan1_locomotion", "vq"
    expected["env"]["adaptive_sampling"]["enabled"] = True  # the gym task's env override
    assert resolve_config("g1_lafan1_locomotion") == expected
    with pytest.raises(UnknownTaskError, match="unknown task 'g1_fly'; known tasks: g1_walk, "):
        resolve_config("g1_fly")


def test_overrides_stay_strict():
    with pytest.raises(ConfigError, match="unknown config key 'ppo.actor.hidden_dim'"):
        resolve_config("g1_walk", {"ppo": {"actor": {"hidden_dim": [8]}}})
    with pytest.raises(ConfigError, match="config key 'schedule.smooth_transition' must be a bool"):
        resolve_config("g1_walk", {"schedule": {"smooth_transition": "yes"}})
    with pytest.raises(ConfigError, match="schedule.adaptive_sampling_from must be an iteration >= 0, got -1"):
        resolve_config("g1_walk", {"schedule": {"adaptive_sampling_from": -1}})
    with pytest.raises(ConfigError, match=r"algorithm.teacher_average_decay must be a number in \[0, 1\), got 1.0"):
        resolve_config("g1_walk", {"algorithm": {"teacher_average_decay": 1.0}})
    cfg = resolve_config("g1_walk", {"ppo": {"actor": {"distribution_cfg": {"init_std": 1}}}})
    assert cfg["ppo"]["actor"]["distribution_cfg"]["init_std"] == 1
