"""Read and write the LAFAN1 G1 CSV format, and name segments of clips.

One row per frame, comma separated, no header, 36 columns: root position x, y, z (m),
root quaternion x, y, z, w (scalar LAST), then the 29 joint angles (rad) of Unitree's
``g1_29dof.xml`` in `LAFAN1_G1_JOINTS` order. Our `MotionClip` keeps the 23 joints of
`JOINT_NAMES` and quaternions scalar first.

Errors name the file and the 1-based row (one line of the file) and column.
"""

from __future__ import annotations

import errno
import re
from pathlib import Path

import numpy as np

from mugen_gym.motion.clip import MotionClip, MotionFormatError
from mugen_gym.robot import JOINT_NAMES

#: The 29 joints of Unitree's ``g1_29dof.xml`` in document order (CSV columns 8-36).
LAFAN1_G1_JOINTS: tuple[str, ...] = (
    "left_hip_pitch_joint", "left_hip_roll_joint", "left_hip_yaw_joint",
    "left_knee_joint", "left_ankle_pitch_joint", "left_ankle_roll_joint",
    "right_hip_pitch_joint", "right_hip_roll_joint", "right_hip_yaw_joint",
    "right_knee_joint", "right_ankle_pitch_joint", "right_ankle_roll_joint",
    "waist_yaw_joint", "waist_roll_joint", "waist_pitch_joint",
    "left_shoulder_pitch_joint", "left_shoulder_roll_joint", "left_shoulder_yaw_joint",
    "left_elbow_joint", "left_wrist_roll_joint", "left_wrist_pitch_joint", "left_wrist_yaw_joint",
    "right_shoulder_pitch_joint", "right_shoulder_roll_joint", "right_shoulder_yaw_joint",
    "right_elbow_joint", "right_wrist_roll_joint", "right_wrist_pitch_joint", "right_wrist_yaw_joint",
)
NUM_COLUMNS = 7 + len(LAFAN1_G1_JOINTS)
#: Column (0-based, of the 29 joint columns) of each of our 23 joints.
_JOINT_COLUMNS = np.array([LAFAN1_G1_JOINTS.index(j) for j in JOINT_NAMES])
_COLUMN_LABELS = ("root_pos x", "root_pos y", "root_pos z",
                  "root_quat x", "root_quat y", "root_quat z", "root_quat w") + LAFAN1_G1_JOINTS


def _where(row: int, col: int) -> str:
    """'row 12, column 8 (left_hip_pitch_joint)' for 0-based row and column."""
    return f"row {row + 1}, column {col + 1} ({_COLUMN_LABELS[col]})"


def _scan(path, lines: list[str]) -> np.ndarray:
    """Slow, careful parse: raise at the first bad row/cell, else return the array."""
    data = np.empty((len(lines), NUM_COLUMNS))
    for r, line in enumerate(lines):
        cells = line.split(",")
        if len(cells) != NUM_COLUMNS:
            raise MotionFormatError(f"{path}: row {r + 1} has {len(cells)} columns, expected {NUM_COLUMNS}")
        for c, cell in enumerate(cells):
            try:
                if "_" in cell:  # float() takes '1_0'; a CSV reader should not
                    raise ValueError
                data[r, c] = float(cell)
            except ValueError:
                text = cell.strip()[:20] or "empty"
                raise MotionFormatError(f"{path}: {_where(r, c)} is not a number: {text!r}") from None
    return data


def _read_rows(path) -> np.ndarray:
    """The file's (T, 36) float array; fast numpy parse, careful scan when that fails."""
    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(errno.ENOENT, "no such motion file", str(path))
    raw = p.read_bytes()
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as e:
        row = raw[:e.start].count(b"\n") + 1
        raise MotionFormatError(f"{path}: row {row} is not UTF-8 text") from None
    lines = text.rstrip().splitlines()  # trailing blank lines are not rows
    if not lines:
        raise MotionFormatError(f"{path}: empty file, no frames")
    blank = [r for r, line in enumerate(lines) if not line.strip()]
    if blank:
        raise MotionFormatError(f"{path}: row {blank[0] + 1} is blank, expected {NUM_COLUMNS} columns")
    try:
        data = np.loadtxt(lines, delimiter=",", comments=None, dtype=np.float64, ndmin=2)
        if data.shape != (len(lines), NUM_COLUMNS):
            raise ValueError
    except ValueError:
        data = _scan(path, lines)  # raises with the exact row/column, or parses what numpy would not
    bad = np.argwhere(~np.isfinite(data))
    if len(bad):
        r, c = bad[0]
        raise MotionFormatError(f"{path}: {_where(r, c)} is {data[r, c]}")
    big = np.argwhere(np.abs(data) > np.finfo(np.float32).max)  # stored as float32: it would be inf
    if len(big):
        r, c = big[0]
        raise MotionFormatError(f"{path}: {_where(r, c)} is {data[r, c]:g}, beyond float32's range")
    return data


def load_lafan1_csv(path, name: str | None = None, fps: float = 30.0, min_frames: int = 2) -> MotionClip:
    """Load a LAFAN1 G1 CSV as a `MotionClip` (23 joints, quaternion w, x, y, z).

    Args:
        path: the CSV file.
        name: clip name; defaults to the file stem (``walk1_subject1``).
        fps: frame rate of the file (LAFAN1: 30).
        min_frames: fewer frames than this is an error.

    Raises:
        FileNotFoundError: no such file.
        MotionFormatError: a one-line message naming the file, row and column.
    """
    data = _read_rows(path)
    norms = np.linalg.norm(data[:, 3:7], axis=1)
    if (norms < 1e-6).any():
        raise MotionFormatError(f"{path}: row {int(np.argmax(norms < 1e-6)) + 1} has a zero-norm root "
                                "quaternion (columns 4-7)")
    if len(data) < min_frames:
        n = len(data)
        raise MotionFormatError(f"{path}: {n} frame{'s' * (n != 1)}, need at least {min_frames}")
    return MotionClip(name if name is not None else Path(path).stem, fps,
                      root_pos=data[:, 0:3], root_quat=data[:, [6, 3, 4, 5]],
                      joint_pos=data[:, 7 + _JOINT_COLUMNS])


def save_lafan1_csv(clip: MotionClip, path, fmt: str = "%.17g") -> None:
    """Write `clip` in the LAFAN1 G1 CSV format; the 6 joints we lack are written as 0.

    The default `fmt` round-trips float64 exactly.
    """
    data = np.zeros((clip.num_frames, NUM_COLUMNS))
    data[:, 0:3] = clip.root_pos
    data[:, 3:7] = clip.root_quat[:, [1, 2, 3, 0]]
    data[:, 7 + _JOINT_COLUMNS] = clip.joint_pos
    np.savetxt(path, data, delimiter=",", fmt=fmt)


_BRACKET = re.compile(r"(?P<clip>[^\[\]]+)\[(?P<start>\d*):(?P<stop>\d*)\]")
_PAPER = re.compile(r"(?P<clip>.+?)_(?P<start>\d+)_(?P<stop>\d+)")


def parse_segment(spec: str) -> tuple[str, int | None, int | None]:
    """Split a segment name into (clip, start, stop); frames [start, stop), None for open ends.

    Accepts ``walk1_subject1[100:1170]`` (also ``[100:]``, ``[:500]``), the paper's
    ``walk1_subject1_100_1170`` (Tab. dataset2), and a plain clip ``walk1_subject1``.
    """
    spec = spec.strip()
    m = _BRACKET.fullmatch(spec) or _PAPER.fullmatch(spec)
    if m is None:
        if not spec or any(ch in spec for ch in "[]:"):
            raise ValueError(f"bad segment {spec!r}: expected clip, clip[start:stop] or clip_start_stop")
        return spec, None, None
    start, stop = (int(m[k]) if m[k] else None for k in ("start", "stop"))
    if start is not None and stop is not None and not start < stop:
        raise ValueError(f"bad segment {spec!r}: start {start} must be below stop {stop}")
    return m["clip"], start, stop


def load_segment(motion_dir, spec: str, fps: float = 30.0) -> MotionClip:
    """Load ``<motion_dir>/<clip>.csv`` and slice it as `spec` says (see `parse_segment`).

    A file named exactly ``<spec>.csv`` wins over reading `spec` as a segment.
    """
    motion_dir = Path(motion_dir)
    clip_name, start, stop = (spec, None, None) if (motion_dir / f"{spec}.csv").is_file() else parse_segment(spec)
    path = motion_dir / f"{clip_name}.csv"
    if not path.is_file():
        names = sorted(p.stem for p in motion_dir.glob("*.csv")) if motion_dir.is_dir() else []
        raise FileNotFoundError(errno.ENOENT, f"no clip {clip_name!r} for segment {spec!r}; available in "
                                f"{motion_dir}: {', '.join(names) or 'none'}", str(path))
    clip = load_lafan1_csv(path, fps=fps)
    if start is None and stop is None:
        return clip
    return clip.slice(0 if start is None else start, clip.num_frames if stop is None else stop)
