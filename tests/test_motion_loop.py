"""Looping one gait cycle into a long reference (mugen_gym.motion.loop)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mugen_gym.motion.clip import MotionClip
from mugen_gym.motion.csv_io import load_lafan1_csv
from mugen_gym.motion.loop import _yaw, find_gait_cycle, loop_gait_cycle

SHARED = Path(__file__).resolve().parents[2] / "shared"
PERIOD = 30


def synthetic(turn_rate=0.0, speed=1.2, frames=100, fps=30.0, wobble=0.05) -> MotionClip:
    """A walk at constant speed along its heading, yaw rate `turn_rate` (rad/s), with a
    periodic joint signal and a periodic roll/pitch wobble of the pelvis."""
    t = np.arange(frames) / fps
    phase = 2 * np.pi * np.arange(frames) / PERIOD
    yaw = turn_rate * t
    if turn_rate:
        r = speed / turn_rate
        xy = np.stack([r * np.sin(yaw), r * (1 - np.cos(yaw))], axis=1)
    else:
        xy = np.stack([speed * t, np.zeros(frames)], axis=1)
    pos = np.column_stack([xy, 0.78 + 0.02 * np.cos(2 * phase)])
    roll, pitch = wobble * np.sin(phase), wobble * np.cos(phase)
    # q = qz(yaw) * qy(pitch) * qx(roll), scalar first
    cr, sr, cp, sp, cy, sy = (f(a / 2) for a in (roll, pitch, yaw) for f in (np.cos, np.sin))
    quat = np.stack([cy * cp * cr + sy * sp * sr, cy * cp * sr - sy * sp * cr,
                     cy * sp * cr + sy * cp * sr, sy * cp * cr - cy * sp * sr], axis=1)
    joints = 0.3 * np.sin(phase[:, None] + np.linspace(0, np.pi, 23)[None])
    return MotionClip("synth", fps, pos, quat, joints)


def seam_jumps(clip: MotionClip, cycle: int) -> tuple[np.ndarray, float]:
    """Root position step at each seam and the largest step inside the repetitions."""
    step = np.linalg.norm(np.diff(clip.root_pos, axis=0), axis=1)
    seams = np.arange(cycle, clip.num_frames, cycle) - 1
    inner = np.delete(step, seams)
    return step[seams], inner.max()


def test_straight_walk_advances_linearly():
    clip = synthetic()
    out = loop_gait_cycle(clip, 10, 10 + PERIOD, repeats=6)
    assert out.num_frames == 6 * PERIOD and out.name == "synth[10:40]x6"
    dx = 1.2 / 30
    np.testing.assert_allclose(out.root_pos[:, 0], clip.root_pos[10, 0] + dx * np.arange(out.num_frames), atol=1e-12)
    np.testing.assert_allclose(out.root_pos[:, 1], 0, atol=1e-12)
    np.testing.assert_allclose(out.root_pos[:, 2], np.tile(clip.root_pos[10:40, 2], 6))
    np.testing.assert_array_equal(out.joint_pos, np.tile(clip.joint_pos[10:40], (6, 1)))
    np.testing.assert_allclose(out.root_quat, np.tile(clip.root_quat[10:40], (6, 1)), atol=1e-12)


@pytest.mark.parametrize("turn_rate", [0.4, -1.0])
def test_turning_heading_accumulates(turn_rate):
    clip = synthetic(turn_rate=turn_rate)
    out = loop_gait_cycle(clip, 5, 5 + PERIOD, repeats=8)
    # A perfectly periodic turning walk looped equals the same walk continued: compare to a longer one.
    longer = synthetic(turn_rate=turn_rate, frames=5 + 8 * PERIOD)
    np.testing.assert_allclose(out.root_pos, longer.root_pos[5:], atol=1e-9)
    dots = np.abs(np.sum(out.root_quat * longer.root_quat[5:], axis=1))
    np.testing.assert_allclose(dots, 1.0, atol=1e-9)
    heading = np.unwrap(_yaw(out.root_quat))
    np.testing.assert_allclose(heading - heading[0], turn_rate * np.arange(out.num_frames) / 30, atol=1e-9)


def test_seams_do_not_jump():
    clip = synthetic(turn_rate=0.7, wobble=0.1)
    clip.root_pos[:, :2] += np.random.default_rng(0).normal(scale=0.003, size=(clip.num_frames, 2))
    out = loop_gait_cycle(clip, 3, 3 + PERIOD + 2, repeats=5)  # a cycle that does not quite close
    jumps, inner = seam_jumps(out, PERIOD + 2)
    assert len(jumps) == 4 and jumps.max() <= 1.5 * inner
    # quaternion sign stays continuous across seams
    assert (np.sum(out.root_quat[1:] * out.root_quat[:-1], axis=1) > 0.9).all()


def test_one_repeat_is_the_segment_and_bad_args():
    clip = synthetic()
    one = loop_gait_cycle(clip, 0, 30, 1, name="w")
    assert one.name == "w"
    np.testing.assert_allclose(one.root_pos, clip.root_pos[:30])
    for args in [(0, 100, 2), (30, 30, 2), (-1, 20, 2), (0, 30, 0)]:
        with pytest.raises(ValueError):
            loop_gait_cycle(clip, *args)


def test_find_gait_cycle():
    clip = synthetic(turn_rate=0.3, frames=120)
    assert find_gait_cycle(clip, 7) == (7, 7 + PERIOD)
    assert find_gait_cycle(clip, 7, search=(40, 70)) == (7, 7 + 2 * PERIOD)
    assert find_gait_cycle(clip, 95) == (95, 119)  # lags limited by the clip's end
    with pytest.raises(ValueError):
        find_gait_cycle(clip, 110, search=(20, 60))


@pytest.mark.shared
def test_walk_straight_from_real_clip():
    path = SHARED / "motions" / "lafan1_g1" / "walk1_subject1.csv"
    if not path.exists():
        pytest.skip(f"{path} absent (../shared is not beside the checkout)")
    clip = load_lafan1_csv(path)
    start, stop = find_gait_cycle(clip, 800, search=(30, 60))  # a straight stretch
    out = loop_gait_cycle(clip, start, stop, repeats=10)
    jumps, inner = seam_jumps(out, stop - start)
    assert jumps.max() <= 1.5 * inner
    travel = np.linalg.norm(out.root_pos[-1, :2] - out.root_pos[0, :2])
    cycle = np.linalg.norm(clip.root_pos[stop, :2] - clip.root_pos[start, :2])
    assert travel > 8 * cycle  # distance accumulates over the 10 cycles


def test_straight_loop_neither_turns_nor_drifts_sideways():
    """A cycle that turns (0.3 rad/s) looped with straight=True keeps its start heading at
    every seam and goes straight ahead: its end lies on the start heading's line."""
    clip = synthetic(turn_rate=0.3, frames=100)
    looped = loop_gait_cycle(clip, 10, 10 + PERIOD, 20, straight=True)
    yaw = _yaw(looped.root_quat)
    seams = yaw[::PERIOD]
    assert np.allclose(seams, seams[0], atol=1e-9)  # same heading at every repetition's start
    heading = np.array([np.cos(yaw[0]), np.sin(yaw[0])])
    travel = looped.root_pos[::PERIOD, :2] - looped.root_pos[0, :2]
    sideways = travel[:, 0] * heading[1] - travel[:, 1] * heading[0]
    assert np.abs(sideways).max() < 1e-9 and travel[-1] @ heading > 20 * 0.9 * 1.2 * PERIOD / 30
    plain = loop_gait_cycle(clip, 10, 10 + PERIOD, 20)
    assert np.ptp(np.unwrap(_yaw(plain.root_quat))) > 5.0  # unstraightened it turns by 0.3 rad/s x 20 s
    jumps, inside = seam_jumps(looped, PERIOD)
    assert jumps.max() < 2 * inside  # still seamless
    np.testing.assert_array_equal(looped.joint_pos, plain.joint_pos)


@pytest.mark.shared
def test_walk_straight_keeps_its_heading(shared_dir, robot):
    """The task's hand-crafted walk_straight (paper Tab. dataset2): end heading within 2 degrees
    of the start (unstraightened, the cycle's drift adds up to about 124 degrees)."""
    from mugen_gym.tasks import _lafan1_motion

    clip = _lafan1_motion(str(shared_dir / "motions" / "lafan1_g1"), "walk_straight")
    yaw = np.unwrap(_yaw(clip.root_quat))
    assert clip.num_frames == 1590
    assert abs(yaw[-42:].mean() - yaw[:42].mean()) < np.radians(2)
    heading = np.array([np.cos(yaw[0]), np.sin(yaw[0])])
    travel = clip.root_pos[-1, :2] - clip.root_pos[0, :2]
    assert abs(travel[0] * heading[1] - travel[1] * heading[0]) < 0.3  # metres sideways over 53 s
    assert travel @ heading > 30.0
