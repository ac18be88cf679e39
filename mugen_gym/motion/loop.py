"""Hand-crafted long references by looping one gait cycle (the paper's ``walk_straight``).

A cycle is frames [start, stop) of a clip, with frame ``stop`` the pose the cycle returns
to. Repetition k is the cycle moved rigidly in the ground plane (yaw about z plus an xy
translation) by k times the cycle's own displacement, so each repetition starts where
the previous one would have gone on: distance and turning accumulate, root height and
joint angles repeat unchanged.
"""

from __future__ import annotations

import numpy as np

from mugen_gym.motion.clip import MotionClip


def _yaw(q: np.ndarray) -> np.ndarray:
    """Heading angle about z of quaternions (..., 4) w, x, y, z (as `rotations.yaw_quat`)."""
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def _rot2(a: float) -> np.ndarray:
    return np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])


def _yaw_times(a: float, q: np.ndarray) -> np.ndarray:
    """Quaternions q (T, 4) rotated about world z by a: qz(a) * q."""
    c, s = np.cos(a / 2), np.sin(a / 2)
    w, x, y, z = q.T
    return np.stack([c * w - s * z, c * x - s * y, c * y + s * x, c * z + s * w], axis=-1)


def straighten_cycle(clip: MotionClip, start: int, stop: int) -> MotionClip:
    """`clip` with frames [start, stop] changed so that the cycle ends with the heading it starts
    with and goes straight ahead: frame i's root is turned about frame start's root by
    -f d_yaw and moved back by f times the sideways part of the cycle's displacement,
    f = (i - start) / (stop - start), where d_yaw is the cycle's heading change and "sideways"
    is across frame start's heading. Joint angles and root heights are untouched; the other
    frames are copied unchanged."""
    pos, quat = clip.root_pos.copy(), clip.root_quat.copy()
    yaw = _yaw(quat)
    d_yaw = yaw[stop] - yaw[start]
    d_yaw = (d_yaw + np.pi) % (2 * np.pi) - np.pi
    idx = np.arange(start, stop + 1)
    f = (idx - start) / (stop - start)
    origin = pos[start, :2].copy()
    for i, fi in zip(idx, f):
        pos[i, :2] = _rot2(-fi * d_yaw) @ (pos[i, :2] - origin) + origin
        quat[i] = _yaw_times(-fi * d_yaw, quat[i:i + 1])[0]
    heading = np.array([np.cos(yaw[start]), np.sin(yaw[start])])
    shift = pos[stop, :2] - origin
    sideways = shift - (shift @ heading) * heading
    pos[idx, :2] -= f[:, None] * sideways
    return MotionClip(clip.name, clip.fps, pos, quat, clip.joint_pos.copy())


def loop_gait_cycle(clip: MotionClip, start: int, stop: int, repeats: int,
                    name: str | None = None, straight: bool = False) -> MotionClip:
    """Repeat frames [start, stop) of `clip` `repeats` times, each moved to continue the last.

    Frame `stop` must exist: the cycle's displacement is the planar transform taking frame
    `start`'s root (xy, heading) to frame `stop`'s. The result has ``repeats * (stop - start)``
    frames; the name defaults to ``clip[start:stop]xrepeats``. `straight`: the cycle is first
    `straighten_cycle`d, so the loop neither turns nor drifts sideways.
    """
    if not 0 <= start < stop < clip.num_frames:
        raise ValueError(f"{clip.name}: cycle [{start}:{stop}] needs 0 <= start < stop < "
                         f"{clip.num_frames} (frame stop closes the cycle)")
    if repeats < 1:
        raise ValueError(f"repeats must be at least 1, got {repeats}")
    if straight:
        clip = straighten_cycle(clip, start, stop)
    yaw = _yaw(clip.root_quat)
    d_yaw = yaw[stop] - yaw[start]
    # One cycle C(p) = R(d_yaw) p + c maps frame start's root xy onto frame stop's.
    c = clip.root_pos[stop, :2] - _rot2(d_yaw) @ clip.root_pos[start, :2]
    seg = slice(start, stop)
    angle, trans = 0.0, np.zeros(2)  # T_k = C^k, as p -> R(angle) p + trans
    pos, quat = [], []
    for _ in range(repeats):
        p = clip.root_pos[seg].copy()
        p[:, :2] = p[:, :2] @ _rot2(angle).T + trans
        q = _yaw_times(angle, clip.root_quat[seg])
        if quat and np.dot(q[0], quat[-1][-1]) < 0:
            q = -q  # keep the quaternion sign continuous at the seam
        pos.append(p)
        quat.append(q)
        trans = _rot2(angle) @ c + trans  # T_{k+1} = T_k o C
        angle += d_yaw
    return MotionClip(name or f"{clip.name}[{start}:{stop}]x{repeats}", clip.fps, np.concatenate(pos),
                      np.concatenate(quat), np.tile(clip.joint_pos[seg], (repeats, 1)))


def find_gait_cycle(clip: MotionClip, start: int = 0, search: tuple[int, int] = (20, 60)) -> tuple[int, int]:
    """(start, stop) with ``stop - start`` in `search` (inclusive) whose joint pose is closest
    (L2 of `joint_pos`) to frame `start`'s; ``stop < num_frames`` so it can close a loop."""
    lo, hi = search
    hi = min(hi, clip.num_frames - 1 - start)
    if not 0 <= start < clip.num_frames or lo < 1 or hi < lo:
        raise ValueError(f"{clip.name}: no lag in {search} from frame {start} fits {clip.num_frames} frames")
    lags = np.arange(lo, hi + 1)
    dist = np.linalg.norm(clip.joint_pos[start + lags] - clip.joint_pos[start], axis=1)
    return start, start + int(lags[np.argmin(dist)])
