"""Shared fixtures: the ../shared reference material (skip when absent) and tiny motion sets."""

from __future__ import annotations

import os
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")  # headless offscreen rendering, before mujoco loads

import numpy as np
import pytest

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
