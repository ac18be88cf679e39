"""The motion library: reference states of every frame of a set of clips, as tensors.

For each frame it holds the joint angles and, by forward kinematics of our model, every
body's world position and orientation; linear and angular velocities come from finite
differences at the control dt (backward differences, so that ``p_t = p_{t-1} + v_t dt``,
the integration rule of the world model). Clips are resampled to the control rate.

Sampling is batched: `sample_segments(n, T_m)` returns clip ids and start frames for n
envs at once (paper Alg. 1, "Select a clip of T_m frames from D"), and `frames(idx)`
gathers reference frames by global frame index.

Processed libraries are cached as ``.npz`` files keyed by a hash of the clips, the model
and the rate (`from_clips(..., cache_dir=...)`); `save` / `load` use the same format.
"""

from __future__ import annotations

import hashlib
import os
import warnings
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from mugen_gym.files import atomic_path
from mugen_gym.kinematics import BodyState, ForwardKinematics
from mugen_gym.motion.clip import MotionClip, MotionFormatError
from mugen_gym.robot import JOINT_NAMES, Robot
from mugen_gym.rotations import angular_velocity, quat_mul, quat_normalize, quat_rotate

_FORMAT_VERSION = "mugen-motion-1"
_ARRAYS = ("joint_pos", "joint_vel", "body_pos", "body_quat", "body_lin_vel", "body_ang_vel")


def default_cache_dir() -> Path:
    return Path(os.environ.get("MUGEN_CACHE_DIR", Path.home() / ".cache" / "mugen"))


@dataclass
class RefFrames:
    """A batch of reference frames: body states plus joint angles and velocities."""

    body: BodyState
    joint_pos: Tensor  # (..., 23)
    joint_vel: Tensor  # (..., 23)


def resample(clip: MotionClip, fps: float) -> MotionClip:
    """Resample a clip to `fps` (linear for positions and angles, normalized lerp for rotations)."""
    if abs(clip.fps - fps) < 1e-9:
        return clip
    t_new = np.arange(0.0, (clip.num_frames - 1) / clip.fps + 1e-9, 1.0 / fps)
    x = t_new * clip.fps
    i0 = np.minimum(np.floor(x).astype(int), clip.num_frames - 1)
    i1 = np.minimum(i0 + 1, clip.num_frames - 1)
    a = (x - i0)[:, None]

    def lerp(arr):
        return (1 - a) * arr[i0] + a * arr[i1]

    q0, q1 = clip.root_quat[i0], clip.root_quat[i1]
    q1 = np.where((q0 * q1).sum(1, keepdims=True) < 0, -q1, q1)  # shortest path
    quat = (1 - a) * q0 + a * q1
    return MotionClip(clip.name, fps, lerp(clip.root_pos), quat / np.linalg.norm(quat, axis=1, keepdims=True),
                      lerp(clip.joint_pos))


class MotionLibrary:
    """Reference frames of a set of clips, concatenated, at the control rate.

    Attributes:
        names: clip names; clip_start, clip_length: (C,) long tensors of frame offsets.
        fps: frame rate (the control rate); dt = 1 / fps.
        joint_pos, joint_vel: (F, 23); body_pos, body_lin_vel, body_ang_vel: (F, 24, 3);
        body_quat: (F, 24, 4). F is the total number of frames.
    """

    def __init__(self, names, clip_length, fps, arrays: dict[str, np.ndarray], device="cpu",
                 source: str = "motion library"):
        _check_arrays(names, clip_length, fps, arrays, source)
        self.names = list(names)
        self.fps = float(fps)
        self.dt = 1.0 / self.fps
        self.device = torch.device(device)
        lengths = np.asarray(clip_length, dtype=np.int64)
        self.clip_length = torch.as_tensor(lengths, device=self.device)
        self.clip_start = torch.as_tensor(np.concatenate([[0], np.cumsum(lengths)[:-1]]), device=self.device)
        for k in _ARRAYS:
            setattr(self, k, torch.as_tensor(np.asarray(arrays[k]), dtype=torch.float32, device=self.device))
        # which clip each global frame belongs to
        self.frame_clip = torch.repeat_interleave(torch.arange(len(lengths), device=self.device), self.clip_length)

    def to(self, device) -> MotionLibrary:
        """This library on `device` (itself if it is there already)."""
        if torch.device(device) == self.device:
            return self
        return MotionLibrary(self.names, self.clip_length.cpu().numpy(), self.fps,
                             {k: getattr(self, k).cpu().numpy() for k in _ARRAYS}, device=device)

    # ----------------------------------------------------------------- building
    @classmethod
    def from_clips(cls, clips: list[MotionClip], robot: Robot, fps: float = 30.0, device="cpu",
                   cache_dir: str | os.PathLike | None = None) -> MotionLibrary:
        """Process clips (resample, FK, finite differences), using the cache when it has them."""
        if not clips:
            raise MotionFormatError("motion library: no clips given")
        for c in clips:
            if c.num_frames < 2:
                raise MotionFormatError(f"{c.name}: {c.num_frames} frame(s), a clip needs at least 2")
        for c in clips:
            check_plausible(c, robot)
        cache = None
        if cache_dir is not None:
            cache = Path(cache_dir) / f"motionlib-{_content_hash(clips, robot, fps)}.npz"
            if cache.is_file():
                try:
                    return cls.load(cache, device=device)
                except MotionFormatError as e:  # a crash or a full disk wrote it badly: rebuild it
                    warnings.warn(f"rebuilding the motion cache: {e}", stacklevel=2)
        clips = [resample(c, fps) for c in clips]
        arrays = {k: [] for k in _ARRAYS}
        fk = ForwardKinematics(robot, dtype=torch.float64)
        for c in clips:
            for k, v in _reference_states(c, fk, 1.0 / fps).items():
                arrays[k].append(v)
        lib = cls([c.name for c in clips], [c.num_frames for c in clips], fps,
                  {k: np.concatenate(v) for k, v in arrays.items()}, device=device)
        if cache is not None:
            lib.save(cache)
        return lib

    def save(self, path: str | os.PathLike) -> None:
        """Write the library as ``.npz`` atomically (temp file + rename)."""
        payload = {k: getattr(self, k).cpu().numpy() for k in _ARRAYS}
        with atomic_path(os.fspath(path)) as tmp, open(tmp, "wb") as f:
            np.savez(f, format=np.array(_FORMAT_VERSION), names=np.array(self.names),
                     clip_length=self.clip_length.cpu().numpy(), fps=np.array(self.fps),
                     joint_names=np.array(JOINT_NAMES), **payload)

    @classmethod
    def load(cls, path: str | os.PathLike, device="cpu") -> MotionLibrary:
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"{path}: motion library file not found")
        try:
            with np.load(path, allow_pickle=False) as z:
                if "format" not in z or str(z["format"]) != _FORMAT_VERSION:
                    raise MotionFormatError(f"{path}: not a MuGen motion library ({_FORMAT_VERSION})")
                missing = [k for k in ("names", "clip_length", "fps", "joint_names", *_ARRAYS) if k not in z]
                if missing:
                    raise MotionFormatError(f"{path}: motion library without {', '.join(missing)}")
                if tuple(str(n) for n in z["joint_names"]) != JOINT_NAMES:
                    raise MotionFormatError(f"{path}: joint order differs from the G1 23-DoF order")
                return cls([str(n) for n in z["names"]], z["clip_length"], float(z["fps"]),
                           {k: z[k] for k in _ARRAYS}, device=device, source=str(path))
        except MotionFormatError:
            raise
        except (OSError, EOFError, ValueError, KeyError, TypeError, zipfile.BadZipFile) as e:
            # truncated, random or pickled (object array) files
            raise MotionFormatError(f"{path}: not a readable motion library ({type(e).__name__}: "
                                    f"{str(e).splitlines()[0] if str(e) else ''})") from None

    # ----------------------------------------------------------------- access
    @property
    def num_clips(self) -> int:
        return len(self.names)

    @property
    def num_frames(self) -> int:
        return int(self.clip_length.sum())

    def clip_id(self, name: str) -> int:
        try:
            return self.names.index(name)
        except ValueError:
            raise KeyError(f"unknown clip {name!r}; the library has: {', '.join(self.names)}") from None

    def sample_segments(self, n: int, length: int | None, generator: torch.Generator | None = None,
                        clip_ids: Tensor | None = None) -> tuple[Tensor, Tensor]:
        """Clip ids and start frames for `n` segments of `length` frames (whole clips if None).

        Clips are drawn in proportion to their number of frames, starts uniformly over
        the frames from which a full segment fits (frame 0 if the clip is shorter).
        """
        if clip_ids is None:
            w = self.clip_length.to(torch.float64)
            clip_ids = torch.multinomial(w, n, replacement=True, generator=generator)
        clip_ids = clip_ids.to(self.device)
        if length is None:
            return clip_ids, torch.zeros_like(clip_ids)
        room = (self.clip_length[clip_ids] - length).clamp_min(0) + 1
        u = torch.rand(n, generator=generator, dtype=torch.float64, device=self.device)
        start = (u * room).long().clamp_max(room - 1)
        return clip_ids, start

    def global_index(self, clip_ids: Tensor, frame: Tensor) -> Tensor:
        """Global frame index of `frame` in each clip, clamped to the clip's last frame."""
        frame = torch.minimum(frame, self.clip_length[clip_ids] - 1).clamp_min(0)
        return self.clip_start[clip_ids] + frame

    def frames(self, idx: Tensor) -> RefFrames:
        """Reference frames at global indices `idx` (any shape)."""
        return RefFrames(BodyState(self.body_pos[idx], self.body_quat[idx], self.body_lin_vel[idx],
                                    self.body_ang_vel[idx]), self.joint_pos[idx], self.joint_vel[idx])


def _reference_states(clip: MotionClip, fk: ForwardKinematics, dt: float) -> dict[str, np.ndarray]:
    """FK poses and backward-difference velocities of one clip (paper App. obs space)."""
    root_pos = torch.as_tensor(clip.root_pos)
    root_quat = quat_normalize(torch.as_tensor(clip.root_quat))
    joint_pos = torch.as_tensor(clip.joint_pos)
    body = fk(root_pos, root_quat, joint_pos)

    def backward_diff(x):  # v_t = (x_t - x_{t-1}) / dt, v_0 = v_1
        d = (x[1:] - x[:-1]) / dt
        return torch.cat([d[:1], d])

    q = body.quat
    ang = angular_velocity(q[:-1], q[1:], dt)
    ang = torch.cat([ang[:1], ang])
    return {
        "joint_pos": joint_pos.numpy(),
        "joint_vel": backward_diff(joint_pos).numpy(),
        "body_pos": body.pos.numpy(),
        "body_quat": q.numpy(),
        "body_lin_vel": backward_diff(body.pos).numpy(),
        "body_ang_vel": ang.numpy(),
    }


def _content_hash(clips: list[MotionClip], robot: Robot, fps: float) -> str:
    h = hashlib.sha256(_FORMAT_VERSION.encode())
    h.update(Path(robot.source).read_bytes() if os.path.isfile(robot.source) else robot.source.encode())
    h.update(np.float64(fps).tobytes())
    for c in clips:
        h.update(c.name.encode())
        h.update(np.float64(c.fps).tobytes())
        for a in (c.root_pos, c.root_quat, c.joint_pos):
            h.update(np.ascontiguousarray(a, dtype=np.float64).tobytes())
    return h.hexdigest()[:20]


def align_to(body: BodyState, yaw_q: Tensor, offset: Tensor) -> BodyState:
    """Rigidly move reference states: rotate by the heading `yaw_q` (..., 4) about the world
    origin, then translate by `offset` (..., 3). Starts a new segment where the robot stands."""
    q = yaw_q.unsqueeze(-2).expand(*body.pos.shape[:-1], 4)
    return BodyState(quat_rotate(q, body.pos) + offset.unsqueeze(-2), quat_mul(q, body.quat),
                      quat_rotate(q, body.lin_vel), quat_rotate(q, body.ang_vel))


#: plausibility bounds of a reference (`check_plausible`): joint angles within the model's
#: range widened by this (rad; retargeted human motion slightly exceeds it); the root's speed
#: and height (m/s, m)
JOINT_RANGE_MARGIN = 0.5
MAX_ROOT_SPEED = 12.0
ROOT_HEIGHT_RANGE = (-0.5, 3.0)


def check_plausible(clip: MotionClip, robot: Robot) -> None:
    """A `MotionFormatError` naming the clip, frame and joint for a reference no G1 can follow:
    joint angles far outside the joints' range, the root moving faster than `MAX_ROOT_SPEED`
    (a jump between frames), or the root height outside `ROOT_HEIGHT_RANGE`."""
    lo, hi = robot.joint_lower - JOINT_RANGE_MARGIN, robot.joint_upper + JOINT_RANGE_MARGIN
    bad = (clip.joint_pos < lo) | (clip.joint_pos > hi)
    if bad.any():
        f, j = np.argwhere(bad)[0]
        raise MotionFormatError(f"{clip.name}: frame {f}, joint {JOINT_NAMES[j]} at {clip.joint_pos[f, j]:.3g} rad, "
                                f"outside its range [{robot.joint_lower[j]:.2f}, {robot.joint_upper[j]:.2f}] "
                                f"+- {JOINT_RANGE_MARGIN}")
    speed = np.linalg.norm(np.diff(clip.root_pos, axis=0), axis=1) * clip.fps
    if len(speed) and speed.max() > MAX_ROOT_SPEED:
        f = int(np.argmax(speed))
        raise MotionFormatError(f"{clip.name}: the root moves {speed[f] / clip.fps:.3g} m between frames {f} and "
                                f"{f + 1} ({speed[f]:.3g} m/s, at most {MAX_ROOT_SPEED} m/s is plausible)")
    z = clip.root_pos[:, 2]
    out = (z < ROOT_HEIGHT_RANGE[0]) | (z > ROOT_HEIGHT_RANGE[1])
    if out.any():
        f = int(np.argmax(out))
        raise MotionFormatError(f"{clip.name}: frame {f}, root height {z[f]:.3g} m outside {ROOT_HEIGHT_RANGE}")


def _check_arrays(names, clip_length, fps, arrays: dict[str, np.ndarray], source: str) -> None:
    """A `MotionFormatError` for library arrays that do not fit together: a clip_length that does
    not add up to the frames stored, wrong shapes, values that are not finite in float32."""
    lengths = np.asarray(clip_length)
    if lengths.ndim != 1 or len(lengths) != len(names) or not np.issubdtype(lengths.dtype, np.integer) \
            or (lengths < 2).any():
        raise MotionFormatError(f"{source}: clip_length {lengths.tolist()!r} does not give one length >= 2 "
                                f"per clip ({len(names)} clips)")
    if not float(fps) > 0:
        raise MotionFormatError(f"{source}: fps must be positive, got {fps}")
    frames = int(lengths.sum())
    shapes = {"joint_pos": (frames, len(JOINT_NAMES)), "joint_vel": (frames, len(JOINT_NAMES)),
              "body_quat": (frames, None, 4)}
    for k in _ARRAYS:
        a = np.asarray(arrays[k])
        want = shapes.get(k, (frames, None, 3))
        if a.ndim != len(want) or any(w is not None and s != w for s, w in zip(a.shape, want)):
            raise MotionFormatError(f"{source}: {k} has shape {a.shape}, expected {want} "
                                    f"(clip_length adds up to {frames} frames)")
        if not np.issubdtype(a.dtype, np.floating):
            raise MotionFormatError(f"{source}: {k} has dtype {a.dtype}, expected floats")
        with np.errstate(over="ignore", invalid="ignore"):
            finite = np.isfinite(a.astype(np.float32))
        if not finite.all():
            frame = int(np.argwhere(~finite)[0][0])
            raise MotionFormatError(f"{source}: {k} is not finite in float32 at frame {frame}")
