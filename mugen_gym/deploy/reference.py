"""Reference motions for deployment: per-frame arrays in a small ``.npz`` (numpy only).

A file (format ``mugen-reference-1``) holds one clip at the control rate, as the
`MotionLibrary` computed it: ``joint_pos``, ``joint_vel`` (T, 23), and the pelvis'
``root_pos`` (T, 3), ``root_quat`` (T, 4, w x y z), ``root_lin_vel``, ``root_ang_vel``
(T, 3, world frame), plus ``name``, ``fps`` and ``joint_names``. `Reference.goal` builds
the student's goal (`mugen_gym.observations.student_goal`) from it in numpy.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from mugen_gym.files import atomic_path

REFERENCE_FORMAT = "mugen-reference-1"
_ARRAYS = ("joint_pos", "joint_vel", "root_pos", "root_quat", "root_lin_vel", "root_ang_vel")
GRAVITY = np.array([0.0, 0.0, -1.0])


class ReferenceFormatError(ValueError):
    """A reference file that is not what the deployment expects (one-line message)."""


def quat_conj(q: np.ndarray) -> np.ndarray:
    return np.concatenate([q[..., :1], -q[..., 1:]], -1)


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack([aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw], -1)


def quat_rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate v (..., 3) by unit quaternions q (..., 4), scalar first."""
    w, u = q[..., :1], q[..., 1:]
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def quat_rotate_inv(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """A world vector expressed in q's frame."""
    return quat_rotate(quat_conj(q), v)


def yaw_quat(q: np.ndarray) -> np.ndarray:
    w, x, y, z = np.moveaxis(q, -1, 0)
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    zero = np.zeros_like(yaw)
    return np.stack([np.cos(yaw / 2), zero, zero, np.sin(yaw / 2)], -1)


@dataclass
class Reference:
    """One reference clip at the control rate (see the module docstring)."""

    name: str
    fps: float
    joint_names: tuple[str, ...]
    joint_pos: np.ndarray
    joint_vel: np.ndarray
    root_pos: np.ndarray
    root_quat: np.ndarray
    root_lin_vel: np.ndarray
    root_ang_vel: np.ndarray

    def __post_init__(self):
        t = len(self.joint_pos)
        for k, width in zip(_ARRAYS, (len(self.joint_names), len(self.joint_names), 3, 4, 3, 3)):
            a = np.asarray(getattr(self, k), dtype=np.float64)
            if a.shape != (t, width):
                raise ReferenceFormatError(f"reference {self.name}: {k} has shape {a.shape}, expected ({t}, {width})")
            if not np.isfinite(a).all():
                raise ReferenceFormatError(f"reference {self.name}: {k} has NaN/inf values")
            setattr(self, k, a)
        if t < 2:
            raise ReferenceFormatError(f"reference {self.name}: {t} frame(s), need at least 2")
        self.joint_names = tuple(self.joint_names)
        # plausibility, as the motion library checks its clips (no G1 joint turns past 2 pi; a
        # walking or running root moves at most 12 m/s)
        big = np.abs(self.joint_pos) > 2 * np.pi
        if big.any():
            f, j = np.argwhere(big)[0]
            raise ReferenceFormatError(f"reference {self.name}: frame {f}, joint {self.joint_names[j]} at "
                                       f"{self.joint_pos[f, j]:.3g} rad: not a joint angle of a G1")
        step = np.linalg.norm(np.diff(self.root_pos, axis=0), axis=1) * self.fps if self.fps > 0 else np.zeros(1)
        if step.max() > 12.0:
            f = int(np.argmax(step))
            raise ReferenceFormatError(f"reference {self.name}: the root moves {step[f] / self.fps:.3g} m between "
                                       f"frames {f} and {f + 1} ({step[f]:.3g} m/s; at most 12 m/s is plausible)")

    @property
    def num_frames(self) -> int:
        return len(self.joint_pos)

    def goal(self, t: int, default_joint_pos: np.ndarray, lookahead: tuple[int, ...] = ()) -> np.ndarray:
        """The student's goal for reference frame t: joint positions minus default, joint
        velocities, root linear / angular velocity and gravity in the frame's pelvis frame (55,),
        then the same of frames t + k for each k of `lookahead` (the last frame past the clip's end;
        `EnvConfig.student_goal_lookahead`)."""
        frames = [t] + [min(t + k, self.num_frames - 1) for k in lookahead]
        q, gravity = self.root_quat[frames], np.broadcast_to(GRAVITY, (len(frames), 3))
        return np.concatenate([self.joint_pos[frames] - default_joint_pos, self.joint_vel[frames],
                               quat_rotate_inv(q, self.root_lin_vel[frames]),
                               quat_rotate_inv(q, self.root_ang_vel[frames]), quat_rotate_inv(q, gravity)], -1).ravel()

    def save(self, path: str | os.PathLike) -> None:
        """Write atomically (temp file + rename)."""
        with atomic_path(os.fspath(path)) as tmp, open(tmp, "wb") as f:
            np.savez(f, format=np.array(REFERENCE_FORMAT), name=np.array(self.name), fps=np.array(self.fps),
                     joint_names=np.array(self.joint_names), **{k: getattr(self, k) for k in _ARRAYS})


def is_reference_file(path: str | os.PathLike) -> bool:
    try:
        with np.load(path, allow_pickle=False) as z:
            return "format" in z and str(z["format"]) == REFERENCE_FORMAT
    except (OSError, ValueError):
        return False


def load_reference(path: str | os.PathLike) -> Reference:
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise FileNotFoundError(2, "reference file not found", path)
    try:
        with np.load(path, allow_pickle=False) as z:
            if "format" not in z or str(z["format"]) != REFERENCE_FORMAT:
                raise ReferenceFormatError(f"{path}: not a MuGen reference file ({REFERENCE_FORMAT})")
            return Reference(str(z["name"]), float(z["fps"]), tuple(z["joint_names"].tolist()),
                             **{k: z[k] for k in _ARRAYS})
    except ReferenceFormatError:
        raise
    except (OSError, ValueError, KeyError) as e:
        raise ReferenceFormatError(f"{path}: not a readable reference file ({type(e).__name__}: {e})") from None


def reference_from_library(lib, clip: str) -> Reference:
    """The frames of `clip` of a `mugen_gym.motion.library.MotionLibrary` (pelvis = body 0)."""
    from mugen_gym.robot import JOINT_NAMES

    i = lib.clip_id(clip)
    s, n = int(lib.clip_start[i]), int(lib.clip_length[i])
    sl = slice(s, s + n)

    def arr(x):
        return x[sl].detach().cpu().numpy().astype(np.float64)

    return Reference(clip, float(lib.fps), JOINT_NAMES, arr(lib.joint_pos), arr(lib.joint_vel),
                     arr(lib.body_pos[:, 0]), arr(lib.body_quat[:, 0]), arr(lib.body_lin_vel[:, 0]),
                     arr(lib.body_ang_vel[:, 0]))
