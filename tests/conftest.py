"""Shared fixtures: the ../shared reference material (skip when absent) and tiny motion sets."""

from __future__ import annotations

import os
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")  # headless offscreen rendering, before mujoco loads

import numpy as np
import pytest
import torch

from mugen_gym.kinematics import mujoco_body_states
from mugen_gym.motion.clip import MotionClip
from mugen_gym.motion.library import MotionLibrary
from mugen_gym.robot import Robot

SHARED = Path(__file__).resolve().parents[2] / "shared"


@pytest.fixture(scope="session")
def shared_dir() -> Path:
    if not SHARED.is_dir():
        pytest.skip(f"reference material {SHARED} is absent")
    return SHARED


@pytest.fixture(scope="module")
def root(tmp_path_factory) -> Path:
    """A shared scratch folder for the checkpoint / ONNX / library files of `evalkit`."""
    from evalkit import session_root

    return session_root(tmp_path_factory)


@pytest.fixture(scope="session")
def robot() -> Robot:
    return Robot.default()


def synthetic_clip(robot: Robot, name: str = "glide", speed: float = 0.3, frames: int = 300) -> MotionClip:
    """The default pose gliding forward at `speed` with feet on the ground (no gait): fast to build."""
    pos, _ = mujoco_body_states(robot, robot.default_qpos)
    height = robot.default_qpos[2] - (pos[robot.foot_body_idx, 2].min() - 0.035)
    t = np.arange(frames) / 30.0
    root = np.stack([speed * t, 0 * t, height + 0 * t], axis=1)
    return MotionClip(name, 30.0, root, np.tile([1.0, 0, 0, 0], (frames, 1)),
                      np.tile(robot.default_joint_pos, (frames, 1)))


@pytest.fixture(scope="session")
def tiny_library(robot) -> MotionLibrary:
    """Two synthetic clips (standing and gliding forward), 300 frames each."""
    return MotionLibrary.from_clips([synthetic_clip(robot, "stand", 0.0), synthetic_clip(robot, "glide", 0.3)], robot)


def tiny_train_config(**top) -> dict:
    """Tiny networks, short clips and one update of each kind: an iteration well under a second."""
    cfg = {
        "num_steps_per_env": 8, "buffer_steps": 64, "save_interval": 100, "seed": 0,
        "schedule": {"milestones": [1, 2, 4]},
        "policy": {"emb_dim": 16, "encoder_hidden": [32], "decoder_hidden": [32, 32], "code_dim": 8,
                   "num_codes": 16},
        "world_model": {"hidden": [32, 32]},
        "prior": {"hidden": [32]},
        "algorithm": {"wm_horizon": 4, "teacher_horizon": 4, "student_horizon": 4, "wm_batch_size": 8,
                      "teacher_batch_size": 8, "student_batch_size": 8, "prior_batch_size": 16,
                      "num_wm_updates": 1, "num_teacher_updates": 1, "num_student_updates": 1,
                      "num_prior_updates": 1, "init_samples": 64, "compile": False},
        "env": {"compile": False},  # the trainer compiles its env by default: tests stay eager
    }
    cfg.update(top)
    return cfg


#: tiny rsl-rl PPO settings for the ppo runs of the tests
TINY_PPO = {"algorithm": {"num_learning_epochs": 1, "num_mini_batches": 2}, "actor": {"hidden_dims": [32, 32]},
            "critic": {"hidden_dims": [32, 32]}}


def tiny_run_files(folder: Path, library: MotionLibrary, **env) -> tuple[Path, Path]:
    """(motion library .npz, config .json) in `folder` for tiny mugen-train runs of any algo;
    `env`: EnvConfig overrides for the config file."""
    import json

    lib = folder / "tiny_lib.npz"
    library.save(lib)
    train = tiny_train_config()
    train["env"] = {**train["env"], **env}
    cfg = folder / "tiny.json"
    cfg.write_text(json.dumps({**train, "ppo": TINY_PPO}))
    return lib, cfg


@pytest.fixture
def tiny_cli(tmp_path, tiny_library):
    """(mugen-train arguments for a tiny g1_walk run on the tiny library, its --log-dir)."""
    lib, cfg = tiny_run_files(tmp_path, tiny_library)
    logs = tmp_path / "runs"
    return ["--task", "g1_walk", "--motion-lib", str(lib), "--config", str(cfg), "--num-envs", "4",
            "--log-dir", str(logs)], logs


@pytest.fixture
def make_env(robot, tiny_library):
    """make_env(num_envs=4, **env_overrides) -> RslRlVecEnv on the tiny library (closed at teardown)."""
    from mugen_gym.env import MuGenG1TrackingVecEnv
    from mugen_gym.rsl_rl_env import RslRlVecEnv

    envs = []

    def make(num_envs: int = 4, **env_cfg):
        env = RslRlVecEnv(MuGenG1TrackingVecEnv(num_envs=num_envs, motion_lib=tiny_library, robot=robot,
                                                cfg=env_cfg or None))
        envs.append(env)
        return env

    yield make
    for e in envs:
        e.close()


def assert_model_holds_the_draws(env, e: int) -> None:
    """Env e's model fields (whichever physics backend) hold its drawn Tab. domain terms."""
    p = {k: v.cpu().numpy() for k, v in env.randomizer.params.items()}
    base, field = env.sim.base_model, env.sim.model_field
    torso = base.body("torso_link").id
    assert field("body_mass", e)[torso] == pytest.approx(base.body_mass[torso] + p["torso_payload"][e], rel=1e-6)
    a = env.robot.actuator_ids[3]
    kp = base.actuator_gainprm[a, 0] * p["kp_scale"][e]
    assert field("actuator_gainprm", e)[a, 0] == pytest.approx(kp, rel=1e-6)
    assert field("actuator_biasprm", e)[a, 1] == pytest.approx(-kp, rel=1e-6)
    kd = -base.actuator_biasprm[a, 2] * p["kd_scale"][e]
    assert field("actuator_biasprm", e)[a, 2] == pytest.approx(-kd, rel=1e-6)
    assert (field("geom_friction", e)[:, 0] == pytest.approx(p["friction"][e], rel=1e-6))


def count_host_reads(monkeypatch, exempt: tuple[str, ...] = ()) -> dict:
    """Count, in ``reads["n"]``, what would make a GPU wait for the host: reading values back
    (``item``, ``tolist``, ``numpy``, ``float(t)``, ``bool(t)``, ...), ``nonzero`` and indexing
    with a bool mask (both have a data-dependent shape); not when called from a file whose
    path ends with one of `exempt`."""
    import sys

    reads = {"n": 0}

    def count(k: int) -> None:
        if k and not sys._getframe(2).f_code.co_filename.endswith(exempt or ("\0",)):
            reads["n"] += k

    for name in ("item", "tolist", "numpy", "nonzero", "__bool__", "__float__", "__int__", "__index__"):
        original = getattr(torch.Tensor, name)

        def counted(self, *args, _original=original, **kwargs):
            count(1)
            return _original(self, *args, **kwargs)

        monkeypatch.setattr(torch.Tensor, name, counted)
    for name in ("__getitem__", "__setitem__"):
        original = getattr(torch.Tensor, name)

        def masked(self, index, *args, _original=original):
            parts = index if isinstance(index, tuple) else (index,)
            count(sum(isinstance(i, torch.Tensor) and i.dtype == torch.bool for i in parts))
            return _original(self, index, *args)

        monkeypatch.setattr(torch.Tensor, name, masked)
    return reads


def rollout_step_reads(env, monkeypatch, p_teacher: float = 0.5, exempt: tuple[str, ...] = ()) -> float:
    """Host reads (`count_host_reads`) per control step of `MuGenRunner.collect` on `env`,
    steps with resets included."""
    from mugen_rl.runner import MuGenRunner

    r = MuGenRunner(env, tiny_train_config())
    r.on_iteration = lambda summary: None
    r.collect(4, p_teacher)
    r.logger.episode_scalars()
    reads = count_host_reads(monkeypatch, exempt)
    found = {}
    for steps in (2, 6):
        reads["n"] = 0
        r.collect(steps, p_teacher)
        found[steps] = reads["n"]
    monkeypatch.undo()
    ended = [int(d.sum()) for d, _, _ in r.logger._ended[-4:]]  # the 4 steps the difference counts
    assert sum(ended) > 0, ended  # ... had resets
    return (found[6] - found[2]) / 4


def benchmark_module(name: str):
    """The module of ``benchmarks/<name>.py`` (a script folder, not a package)."""
    import importlib
    import sys

    bench = str(Path(__file__).resolve().parents[1] / "benchmarks")
    sys.path.insert(0, bench)
    try:
        return importlib.import_module(name)
    finally:
        sys.path.remove(bench)
