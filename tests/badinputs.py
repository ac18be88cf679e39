"""The bad-input corpus: files and overrides that must give the project's own one-line error.

A new loader is checked against it by parametrizing a test over these lists
(tests/test_reliability.py does so for the CSV, motion-library, checkpoint and config loaders).
Each entry is (id, content, a fragment the message must hold).
"""

from __future__ import annotations

import io
import pickle

import numpy as np

GOOD_ROW = ",".join(["0", "0", "0.79", "0", "0", "0", "1"] + ["0"] * 29)


def csv_rows(n: int = 5, row: str = GOOD_ROW) -> str:
    return "\n".join([row] * n) + "\n"


def _cells(i: int, value: str) -> str:
    cells = GOOD_ROW.split(",")
    cells[i] = value
    return ",".join(cells)


CSV_CASES = [
    ("empty", "", "empty file"),
    ("one_frame", csv_rows(1), "1 frame"),
    ("35_columns", csv_rows(3, ",".join(GOOD_ROW.split(",")[:35])), "35"),
    ("text_cell", csv_rows(2) + _cells(8, "abc") + "\n", "row 3"),
    ("nan_cell", csv_rows(2) + _cells(8, "nan") + "\n", "nan"),
    ("float32_overflow", csv_rows(2) + _cells(9, "1e300") + "\n", "float32"),
    ("zero_quaternion", csv_rows(2) + _cells(6, "0") + "\n", "zero-norm"),
    ("blank_row", csv_rows(2) + "\n" + csv_rows(2), "blank"),
    ("binary", "\xff\xfe\x00garbage", "row"),
]


def _npz_bytes(**arrays) -> bytes:
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()


def library_arrays(frames: int = 4) -> dict:
    """A valid motion-library payload of one clip (what MotionLibrary.save writes)."""
    from mugen_gym.robot import JOINT_NAMES

    quat = np.zeros((frames, 24, 4), np.float32)
    quat[..., 0] = 1.0
    return {"format": np.array("mugen-motion-1"), "names": np.array(["a"]), "clip_length": np.array([frames]),
            "fps": np.array(30.0), "joint_names": np.array(JOINT_NAMES),
            "joint_pos": np.zeros((frames, 23), np.float32), "joint_vel": np.zeros((frames, 23), np.float32),
            "body_pos": np.zeros((frames, 24, 3), np.float32), "body_quat": quat,
            "body_lin_vel": np.zeros((frames, 24, 3), np.float32),
            "body_ang_vel": np.zeros((frames, 24, 3), np.float32)}


def npz_cases() -> list[tuple[str, bytes, str]]:
    good = library_arrays()
    nan = {**good, "joint_pos": np.full((4, 23), np.nan, np.float32)}
    short = {**good, "clip_length": np.array([9])}
    no_body = {k: v for k, v in good.items() if k != "body_pos"}
    objects = {**good, "names": np.array([{"a": 1}], dtype=object)}
    ints = {**good, "joint_vel": np.zeros((4, 23), np.int64)}
    whole = _npz_bytes(**good)
    return [("random_bytes", b"\x00\x01 not a zip", "not a readable motion library"),
            ("truncated", whole[: len(whole) // 2], "not a readable motion library"),
            ("nan_arrays", _npz_bytes(**nan), "not finite"),
            ("clip_length_mismatch", _npz_bytes(**short), "clip_length adds up to 9"),
            ("missing_key", _npz_bytes(**no_body), "without body_pos"),
            ("object_array", _npz_bytes(**objects), "not a readable motion library"),
            ("int_arrays", _npz_bytes(**ints), "dtype int64")]


class _Evil:
    def __reduce__(self):
        return (print, ("this ran",))


def checkpoint_cases(valid: bytes) -> list[tuple[str, bytes, str]]:
    """Bad checkpoint files, from the bytes of a valid one."""
    import torch

    def saved(obj) -> bytes:
        buf = io.BytesIO()
        torch.save(obj, buf)
        return buf.getvalue()

    good = torch.load(io.BytesIO(valid), weights_only=True)
    return [("random_bytes", b"PK\x03\x04 junk", "not a readable checkpoint"),
            ("truncated", valid[: len(valid) // 3], "not a readable checkpoint"),
            ("pickled_code", pickle.dumps(_Evil()), "not a readable checkpoint"),
            ("a_list", saved([1, 2, 3]), "not a MuGen checkpoint"),
            ("no_format", saved({"iter": 1}), "not a MuGen checkpoint"),
            ("string_iter", saved({**good, "iter": "three"}), "'iter' must be a non-negative integer"),
            ("negative_iter", saved({**good, "iter": -1}), "'iter' must be a non-negative integer"),
            ("no_algorithm", saved({k: v for k, v in good.items() if k != "algorithm"}), "without algorithm")]


CONFIG_CASES = [
    ("unknown_key", {"nope": 1}, "unknown config key 'nope'"),
    ("teacher_history", {"env": {"teacher_history": -1}}, "teacher_history"),
    ("substeps", {"env": {"substeps": 0}}, "substeps"),
    ("segment_length", {"env": {"segment_length": 0}}, "segment_length"),
    ("num_envs", {"num_envs": 0}, "num_envs"),
    ("seed_negative", {"seed": -1}, "seed"),
    ("seed_huge", {"seed": 2 ** 40}, "seed"),
    ("max_iterations", {"max_iterations": 0}, "max_iterations"),
    ("milestones", {"schedule": {"milestones": [5, 3, 1]}}, "milestones"),
    ("logger", {"logger": "neptune"}, "logger"),
    ("env_not_dict", {"env": 3}, "must be a dict"),
]
