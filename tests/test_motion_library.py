"""The motion library: FK reference states, finite differences, batched sampling, cache."""

import numpy as np
import pytest
import torch
from conftest import synthetic_clip

from mugen_gym.kinematics import mujoco_body_states
from mugen_gym.motion.clip import MotionClip, MotionFormatError
from mugen_gym.motion.library import MotionLibrary, align_to, resample
from mugen_gym.rotations import axis_angle_to_quat


def test_reference_states_by_fk_and_finite_differences(robot):
    clip = synthetic_clip(robot, speed=0.6, frames=40)
    rng = np.random.default_rng(0)
    clip.joint_pos = clip.joint_pos + 0.1 * np.sin(np.arange(40) / 5.0)[:, None] * rng.normal(size=23)
    lib = MotionLibrary.from_clips([clip], robot)
    pos, quat = mujoco_body_states(robot, clip.qpos(robot)[17])
    np.testing.assert_allclose(lib.body_pos[17].numpy(), pos, atol=1e-5)
    # backward differences at the control dt: p_t = p_{t-1} + v_t dt
    dt = 1 / 30
    np.testing.assert_allclose(lib.body_lin_vel[17, 0].numpy(), [0.6, 0, 0], atol=1e-4)
    np.testing.assert_allclose((lib.body_pos[17] - lib.body_pos[16]).numpy() / dt, lib.body_lin_vel[17].numpy(),
                               atol=1e-3)
    np.testing.assert_allclose(lib.joint_vel[17].numpy(), (clip.joint_pos[17] - clip.joint_pos[16]) / dt, atol=1e-3)
    assert lib.body_ang_vel[:, 0].abs().max() < 1e-5  # the root does not turn


def test_turning_root_has_the_right_angular_velocity(robot):
    clip = synthetic_clip(robot, frames=30)
    yaw = 0.5 * np.arange(30) / 30.0  # 0.5 rad/s
    clip.root_quat = np.stack([np.cos(yaw / 2), 0 * yaw, 0 * yaw, np.sin(yaw / 2)], 1)
    lib = MotionLibrary.from_clips([clip], robot)
    np.testing.assert_allclose(lib.body_ang_vel[5:, 0].numpy(), np.tile([0, 0, 0.5], (25, 1)), atol=1e-4)


def test_segments_are_sampled_inside_clips(robot, tiny_library):
    gen = torch.Generator().manual_seed(0)
    clips, starts = tiny_library.sample_segments(4000, 120, gen)
    assert ((starts >= 0) & (starts + 120 <= tiny_library.clip_length[clips])).all()
    assert set(clips.tolist()) == {0, 1}
    idx = tiny_library.global_index(clips, starts + 500)  # clamped to the last frame
    assert (idx < tiny_library.clip_start[clips] + tiny_library.clip_length[clips]).all()
    frames = tiny_library.frames(idx)
    assert frames.body.pos.shape == (4000, 24, 3) and frames.joint_pos.shape == (4000, 23)


def test_resample_to_the_control_rate(robot):
    clip = synthetic_clip(robot, speed=0.6, frames=61)
    clip.fps = 60.0
    out = resample(clip, 30.0)
    assert out.num_frames == 31
    np.testing.assert_allclose(out.root_pos[-1], clip.root_pos[-1], atol=1e-9)


def test_cache_and_npz_round_trip(robot, tmp_path):
    clips = [synthetic_clip(robot, "a", 0.2, 50), synthetic_clip(robot, "b", 0.4, 60)]
    lib = MotionLibrary.from_clips(clips, robot, cache_dir=tmp_path)
    files = list(tmp_path.glob("motionlib-*.npz"))
    assert len(files) == 1 and not list(tmp_path.glob("*.tmp"))
    again = MotionLibrary.from_clips(clips, robot, cache_dir=tmp_path)
    assert again.names == ["a", "b"] and torch.equal(again.body_pos, lib.body_pos)
    clips[1].root_pos[3, 0] += 0.01  # other content, other cache entry
    MotionLibrary.from_clips(clips, robot, cache_dir=tmp_path)
    assert len(list(tmp_path.glob("motionlib-*.npz"))) == 2
    bad = tmp_path / "bad.npz"
    np.savez(bad, x=np.zeros(3))
    with pytest.raises(MotionFormatError, match="bad.npz: not a MuGen motion library"):
        MotionLibrary.load(bad)


def test_align_moves_reference_rigidly(tiny_library):
    ref = tiny_library.frames(torch.tensor([10, 20]))
    q = axis_angle_to_quat(torch.tensor([[0, 0, np.pi / 2]] * 2, dtype=torch.float32))
    moved = align_to(ref.body, q, torch.tensor([[1.0, 2.0, 0.0]] * 2))
    # 90 deg about z: (x, y) -> (-y, x), then shifted
    expect = torch.stack([-ref.body.pos[..., 1] + 1.0, ref.body.pos[..., 0] + 2.0, ref.body.pos[..., 2]], -1)
    assert torch.allclose(moved.pos, expect, atol=1e-5)


def test_bad_clips_are_rejected(robot):
    with pytest.raises(MotionFormatError, match="x: joint_pos has shape"):
        MotionClip("x", 30, np.zeros((5, 3)), np.tile([1.0, 0, 0, 0], (5, 1)), np.zeros((5, 22)))
    with pytest.raises(MotionFormatError, match="y: zero root quaternion at frame 2"):
        q = np.tile([1.0, 0, 0, 0], (5, 1))
        q[2] = 0
        MotionClip("y", 30, np.zeros((5, 3)), q, np.zeros((5, 23)))
    with pytest.raises(MotionFormatError, match="z: root_pos has NaN"):
        p = np.zeros((5, 3))
        p[1, 1] = np.nan
        MotionClip("z", 30, p, np.tile([1.0, 0, 0, 0], (5, 1)), np.zeros((5, 23)))
    short = synthetic_clip(robot, frames=1)
    with pytest.raises(MotionFormatError, match="1 frame"):
        MotionLibrary.from_clips([short], robot)
