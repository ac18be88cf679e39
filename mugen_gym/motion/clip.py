"""`MotionClip`: one reference motion as generalized coordinates of our G1."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mugen_gym.robot import JOINT_NAMES


class MotionFormatError(ValueError):
    """A motion file or array that is not what the loader expects (message names where)."""


@dataclass
class MotionClip:
    """A reference motion: root pose and the 23 joint angles per frame.

    Attributes:
        name: clip name, e.g. ``walk1_subject1`` or ``walk1_subject1[100:1170]``.
        fps: frames per second.
        root_pos: (T, 3) pelvis position, world frame, z up (m).
        root_quat: (T, 4) pelvis orientation, scalar first (w, x, y, z).
        joint_pos: (T, 23) joint angles in `JOINT_NAMES` order (rad).
    """

    name: str
    fps: float
    root_pos: np.ndarray
    root_quat: np.ndarray
    joint_pos: np.ndarray

    def __post_init__(self):
        self.root_pos = np.asarray(self.root_pos, dtype=np.float64)
        self.root_quat = np.asarray(self.root_quat, dtype=np.float64)
        self.joint_pos = np.asarray(self.joint_pos, dtype=np.float64)
        t = len(self.root_pos)
        for field, arr, width in (("root_pos", self.root_pos, 3), ("root_quat", self.root_quat, 4),
                                  ("joint_pos", self.joint_pos, len(JOINT_NAMES))):
            if arr.ndim != 2 or arr.shape != (t, width):
                raise MotionFormatError(f"{self.name}: {field} has shape {arr.shape}, expected ({t}, {width})")
            bad = ~np.isfinite(arr).all(axis=1)
            if bad.any():
                raise MotionFormatError(f"{self.name}: {field} has NaN/inf at frame {int(np.argmax(bad))}")
        norms = np.linalg.norm(self.root_quat, axis=1)
        if (norms < 1e-6).any():
            raise MotionFormatError(f"{self.name}: zero root quaternion at frame {int(np.argmax(norms < 1e-6))}")
        self.root_quat = self.root_quat / norms[:, None]
        if not self.fps > 0:
            raise MotionFormatError(f"{self.name}: fps must be positive, got {self.fps}")

    @property
    def num_frames(self) -> int:
        return len(self.root_pos)

    @property
    def duration(self) -> float:
        return self.num_frames / self.fps

    def slice(self, start: int, stop: int) -> MotionClip:
        """Frames [start, stop), named ``name[start:stop]`` (paper Tab. dataset2 segments)."""
        if not 0 <= start < stop <= self.num_frames:
            raise MotionFormatError(
                f"{self.name}: segment [{start}:{stop}] outside the clip's {self.num_frames} frames")
        return MotionClip(f"{self.name}[{start}:{stop}]", self.fps, self.root_pos[start:stop],
                          self.root_quat[start:stop], self.joint_pos[start:stop])

    def qpos(self, robot) -> np.ndarray:
        """(T, nq) MuJoCo generalized positions of `robot` for every frame."""
        q = np.tile(robot.default_qpos, (self.num_frames, 1))
        q[:, 0:3] = self.root_pos
        q[:, 3:7] = self.root_quat
        q[:, robot.qpos_adr] = self.joint_pos
        return q
