"""LAFAN1 G1 CSV reading/writing and segment names (mugen_gym.motion.csv_io)."""

from __future__ import annotations

import re
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from mugen_gym.motion.clip import MotionClip, MotionFormatError
from mugen_gym.motion.csv_io import (
    LAFAN1_G1_JOINTS,
    NUM_COLUMNS,
    load_lafan1_csv,
    load_segment,
    parse_segment,
    save_lafan1_csv,
)
from mugen_gym.robot import JOINT_NAMES

SHARED = Path(__file__).resolve().parents[2] / "shared"
MOTIONS = SHARED / "motions" / "lafan1_g1"
G1_29 = SHARED / "robots" / "unitree_g1" / "g1_29dof.xml"
HYP = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])


def need(path: Path) -> Path:
    if not path.exists():
        pytest.skip(f"{path} absent (../shared is not beside the checkout)")
    return path


def random_rows(rng, t=5) -> np.ndarray:
    data = rng.normal(size=(t, NUM_COLUMNS))
    data[:, 3:7] /= np.linalg.norm(data[:, 3:7], axis=1, keepdims=True)
    return data


def write_rows(path: Path, rows) -> Path:
    path.write_text("".join(",".join(str(c) for c in r) + "\n" for r in rows))
    return path


# ---- format and round trip ----

def test_joint_constant():
    assert len(LAFAN1_G1_JOINTS) == 29 == len(set(LAFAN1_G1_JOINTS))
    assert set(JOINT_NAMES) <= set(LAFAN1_G1_JOINTS)


@pytest.mark.shared
def test_joint_order_matches_g1_29dof_xml():
    root = ET.parse(need(G1_29)).getroot()
    names = tuple(j.get("name") for j in root.iter("joint") if j.get("type") != "free")
    assert names == LAFAN1_G1_JOINTS


def test_columns_mapped_by_name(tmp_path):
    data = random_rows(np.random.default_rng(0))
    clip = load_lafan1_csv(write_rows(tmp_path / "abc.csv", data))
    assert clip.name == "abc" and clip.fps == 30.0 and clip.num_frames == 5
    np.testing.assert_array_equal(clip.root_pos, data[:, :3])
    np.testing.assert_allclose(clip.root_quat, data[:, [6, 3, 4, 5]], atol=1e-15)  # xyzw -> wxyz
    for i, j in enumerate(JOINT_NAMES):
        np.testing.assert_array_equal(clip.joint_pos[:, i], data[:, 7 + LAFAN1_G1_JOINTS.index(j)])
    assert load_lafan1_csv(tmp_path / "abc.csv", name="x", fps=50).name == "x"


def test_round_trip(tmp_path):
    rng = np.random.default_rng(1)
    q = rng.normal(size=(7, 4))
    clip = MotionClip("c", 30.0, rng.normal(size=(7, 3)), q, rng.normal(size=(7, 23)))
    save_lafan1_csv(clip, tmp_path / "c.csv")
    back = load_lafan1_csv(tmp_path / "c.csv")
    np.testing.assert_array_equal(back.root_pos, clip.root_pos)
    np.testing.assert_array_equal(back.joint_pos, clip.joint_pos)
    np.testing.assert_allclose(back.root_quat, clip.root_quat, rtol=0, atol=1e-15)
    raw = np.loadtxt(tmp_path / "c.csv", delimiter=",")
    dropped = [i for i, j in enumerate(LAFAN1_G1_JOINTS) if j not in JOINT_NAMES]
    assert raw.shape == (7, 36) and not raw[:, 7 + np.array(dropped)].any()


finite = st.floats(-1e6, 1e6, allow_nan=False, width=64)


@HYP
@given(arrays(np.float64, st.tuples(st.integers(2, 6), st.just(NUM_COLUMNS)), elements=finite))
def test_round_trip_property(tmp_path, data):
    norms = np.linalg.norm(data[:, 3:7], axis=1)
    data[norms < 1e-3, 6] = 1.0
    path = tmp_path / "p.csv"
    np.savetxt(path, data, delimiter=",", fmt="%.17g")
    clip = load_lafan1_csv(path)
    np.testing.assert_array_equal(clip.root_pos, data[:, :3])
    columns = 7 + np.array([LAFAN1_G1_JOINTS.index(j) for j in JOINT_NAMES])
    np.testing.assert_array_equal(clip.joint_pos, data[:, columns])
    q = data[:, [6, 3, 4, 5]]
    np.testing.assert_allclose(clip.root_quat, q / np.linalg.norm(q, axis=1, keepdims=True), atol=1e-12)
    save_lafan1_csv(clip, path)
    again = load_lafan1_csv(path)
    for f in ("root_pos", "root_quat", "joint_pos"):
        np.testing.assert_allclose(getattr(again, f), getattr(clip, f), rtol=0, atol=1e-15)


# ---- errors ----

def test_missing_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="nope.csv"):
        load_lafan1_csv(tmp_path / "nope.csv")


@pytest.mark.parametrize("text", ["", "\n\n", "  \n"])
def test_empty_file(tmp_path, text):
    (tmp_path / "e.csv").write_text(text)
    with pytest.raises(MotionFormatError, match=r"e\.csv: empty file"):
        load_lafan1_csv(tmp_path / "e.csv")


def test_too_few_frames(tmp_path):
    path = write_rows(tmp_path / "one.csv", random_rows(np.random.default_rng(2), 1))
    with pytest.raises(MotionFormatError, match=r"one\.csv: 1 frame, need at least 2$"):
        load_lafan1_csv(path)
    assert load_lafan1_csv(path, min_frames=1).num_frames == 1
    path = write_rows(tmp_path / "three.csv", random_rows(np.random.default_rng(2), 3))
    with pytest.raises(MotionFormatError, match=r"3 frames, need at least 10"):
        load_lafan1_csv(path, min_frames=10)


def test_wrong_column_count_message(tmp_path):
    lines = [",".join(map(str, r)) for r in random_rows(np.random.default_rng(3), 20)]
    lines[11] = lines[11].rsplit(",", 1)[0]
    (tmp_path / "w.csv").write_text("\n".join(lines) + "\n")
    with pytest.raises(MotionFormatError) as e:
        load_lafan1_csv(tmp_path / "w.csv")
    assert str(e.value) == f"{tmp_path / 'w.csv'}: row 12 has 35 columns, expected 36"


@pytest.mark.parametrize("cell,col,what", [("nan", 4, "nan"), ("inf", 1, "inf"), ("-inf", 36, "-inf")])
def test_nonfinite(tmp_path, cell, col, what):
    rows = random_rows(np.random.default_rng(4)).astype(object)
    rows[2, col - 1] = cell
    with pytest.raises(MotionFormatError) as e:
        load_lafan1_csv(write_rows(tmp_path / "n.csv", rows))
    msg = str(e.value)
    assert "n.csv" in msg and re.search(rf"row 3, column {col}\b", msg) and msg.endswith(f"is {what}")


def test_zero_quaternion(tmp_path):
    rows = random_rows(np.random.default_rng(5))
    rows[3, 3:7] = 0
    with pytest.raises(MotionFormatError, match=r"z\.csv: row 4 has a zero-norm root quaternion"):
        load_lafan1_csv(write_rows(tmp_path / "z.csv", rows))


def test_blank_and_binary_rows(tmp_path):
    lines = [",".join(map(str, r)) for r in random_rows(np.random.default_rng(6))]
    (tmp_path / "b.csv").write_text("\n".join(lines[:2] + [""] + lines[2:]) + "\n\n")
    with pytest.raises(MotionFormatError, match=r"b\.csv: row 3 is blank"):
        load_lafan1_csv(tmp_path / "b.csv")
    (tmp_path / "u.csv").write_bytes(("\n".join(lines[:3]) + "\n").encode() + b"\xff\xfe,1\n")
    with pytest.raises(MotionFormatError, match=r"u\.csv: row 4 is not UTF-8"):
        load_lafan1_csv(tmp_path / "u.csv")


def test_messages_are_one_line(tmp_path):
    rows = random_rows(np.random.default_rng(7)).astype(object)
    rows[1, 9] = "x\ty"
    with pytest.raises(MotionFormatError) as e:
        load_lafan1_csv(write_rows(tmp_path / "o.csv", rows))
    assert "\n" not in str(e.value) and re.search(r"row 2, column 10 \(left_hip_yaw_joint\)", str(e.value))


bad_cells = st.sampled_from(["abc", "", " ", "1.2.3", "--1", "0x10", "1_0", "#", "1,5e", "nan?", "1 2"])


@HYP
@given(t=st.integers(1, 30), data=st.data(), bad=bad_cells)
def test_corrupt_cell_reported_at_row_and_column(tmp_path, t, data, bad):
    bad = bad.replace(",", "")  # a comma would change the column count instead
    r = data.draw(st.integers(0, t - 1), label="row")
    c = data.draw(st.integers(0, NUM_COLUMNS - 1), label="col")
    rows = random_rows(np.random.default_rng(t), t).astype(object)
    rows[r, c] = bad
    path = write_rows(tmp_path / "bad.csv", rows)
    with pytest.raises(MotionFormatError) as e:
        load_lafan1_csv(path, min_frames=1)
    msg = str(e.value)
    assert msg.startswith(f"{path}: ") and "\n" not in msg
    assert re.search(rf"row {r + 1}, column {c + 1}\b", msg) and "not a number" in msg, msg


@HYP
@given(t=st.integers(1, 30), data=st.data())
def test_wrong_column_count_property(tmp_path, t, data):
    r = data.draw(st.integers(0, t - 1), label="row")
    n = data.draw(st.integers(1, 60).filter(lambda n: n != NUM_COLUMNS), label="columns")
    lines = [",".join(map(str, row)) for row in random_rows(np.random.default_rng(t), t)]
    lines[r] = ",".join(["0.5"] * n)
    path = tmp_path / "cols.csv"
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(MotionFormatError) as e:
        load_lafan1_csv(path, min_frames=1)
    assert str(e.value) == f"{path}: row {r + 1} has {n} columns, expected {NUM_COLUMNS}"


# ---- the real data ----

@pytest.mark.shared
def test_real_clip_walk1_subject1():
    path = need(MOTIONS / "walk1_subject1.csv")
    clip = load_lafan1_csv(path)
    assert clip.name == "walk1_subject1" and clip.num_frames == 7707 and clip.fps == 30.0
    raw = np.loadtxt(path, delimiter=",")
    np.testing.assert_allclose(np.linalg.norm(raw[:, 3:7], axis=1), 1.0, atol=1e-3)
    np.testing.assert_allclose(np.linalg.norm(clip.root_quat, axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(clip.root_quat[:, 0], raw[:, 6] / np.linalg.norm(raw[:, 3:7], axis=1))
    knee = raw[:, 7 + LAFAN1_G1_JOINTS.index("left_knee_joint")]
    np.testing.assert_array_equal(clip.joint_pos[:, JOINT_NAMES.index("left_knee_joint")], knee)
    assert 0.5 < clip.root_pos[:, 2].mean() < 1.0  # pelvis height in metres, z up


@pytest.mark.shared
def test_all_shared_clips_load():
    paths = sorted(need(MOTIONS).glob("*.csv"))
    assert len(paths) == 14
    for p in paths:
        assert load_lafan1_csv(p).num_frames > 1000


# ---- segments ----

@pytest.mark.parametrize("spec,want", [
    ("walk1_subject1[100:1170]", ("walk1_subject1", 100, 1170)),
    ("walk1_subject1_100_1170", ("walk1_subject1", 100, 1170)),
    ("walk1_subject5_5740_6830", ("walk1_subject5", 5740, 6830)),
    ("walk1_subject1", ("walk1_subject1", None, None)),
    (" run2_subject4 ", ("run2_subject4", None, None)),
    ("walk1_subject1[100:]", ("walk1_subject1", 100, None)),
    ("walk1_subject1[:50]", ("walk1_subject1", None, 50)),
])
def test_parse_segment(spec, want):
    assert parse_segment(spec) == want


@pytest.mark.parametrize("spec", ["", "a[1:2", "a[x:2]", "a[5:3]", "a_5_3", "a[1:2]b"])
def test_parse_segment_rejects(spec):
    with pytest.raises(ValueError):
        parse_segment(spec)


def test_load_segment(tmp_path):
    rng = np.random.default_rng(8)
    write_rows(tmp_path / "walk9_subject1.csv", random_rows(rng, 40))
    write_rows(tmp_path / "odd_1_2.csv", random_rows(rng, 5))
    seg = load_segment(tmp_path, "walk9_subject1_10_30")
    assert seg.num_frames == 20 and seg.name == "walk9_subject1[10:30]"
    full = load_segment(tmp_path, "walk9_subject1")
    np.testing.assert_array_equal(seg.joint_pos, full.joint_pos[10:30])
    assert load_segment(tmp_path, "walk9_subject1[10:30]").name == seg.name
    assert load_segment(tmp_path, "walk9_subject1[35:]").num_frames == 5
    assert load_segment(tmp_path, "odd_1_2").num_frames == 5  # an existing file wins
    with pytest.raises(FileNotFoundError, match=r"no clip 'walk1_subject1'.*odd_1_2, walk9_subject1"):
        load_segment(tmp_path, "walk1_subject1_0_10")
    with pytest.raises(MotionFormatError, match=r"walk9_subject1: segment \[10:41\] outside the clip's 40"):
        load_segment(tmp_path, "walk9_subject1[10:41]")


@pytest.mark.shared
def test_load_paper_segment():
    need(MOTIONS)
    seg = load_segment(MOTIONS, "walk1_subject1_100_1170")
    assert seg.num_frames == 1070 and seg.name == "walk1_subject1[100:1170]"
