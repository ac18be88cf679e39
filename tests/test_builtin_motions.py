"""The built-in gait library (`mugen_gym.motion.builtin`): kinematic quality and open-loop replay.

Kinematic checks run on short clips from `generate_gait`; the library tests generate the
whole library once into a temporary cache (about 15 s on one core) and reuse it.
"""

from __future__ import annotations

import dataclasses
import os

import mujoco
import numpy as np
import pytest

from mugen_gym.motion import builtin as B
from mugen_gym.motion.clip import MotionClip
from mugen_gym.robot import FOOT_BODIES, Robot

STANCE_HEIGHT = 0.01  # a sole below this is on the ground
MAX_STANCE_SPEED = 0.05  # m/s, horizontal speed of a foot on the ground, any frame
MAX_STANCE_DRIFT = 0.01  # m, horizontal drift of a foot over one ground contact
MIN_SOLE = -0.005  # m, lowest point of the foot capsules (penetration)


@pytest.fixture(scope="module")
def robot():
    return Robot.default()


@pytest.fixture(scope="module")
def walk(robot):
    return B.generate_gait("t_walk", speed_x=0.6, duration=6.0, robot=robot)


@pytest.fixture(scope="module")
def library(robot, tmp_path_factory):
    cache = tmp_path_factory.mktemp("mugen_cache")
    return cache, B.builtin_clips(robot, cache_dir=cache)


def foot_kinematics(clip: MotionClip, robot: Robot):
    """Per frame and foot: the lowest capsule point (T, 2) and the foot's horizontal position (T, 2, 2)."""
    m = robot.model
    d = mujoco.MjData(m)
    foot_ids = [m.body(b).id for b in FOOT_BODIES]
    geoms = [[g for g in range(m.ngeom) if m.geom_bodyid[g] == b and m.geom_type[g] == mujoco.mjtGeom.mjGEOM_CAPSULE]
             for b in foot_ids]
    qpos = clip.qpos(robot)
    sole = np.zeros((len(qpos), 2))
    xy = np.zeros((len(qpos), 2, 2))
    for i, q in enumerate(qpos):
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        for f in range(2):
            low = np.inf
            for g in geoms[f]:
                half = d.geom_xmat[g].reshape(3, 3)[:, 2] * m.geom_size[g, 1]
                low = min(low, d.geom_xpos[g, 2] - abs(half[2]) - m.geom_size[g, 0])
            sole[i, f] = low
            xy[i, f] = d.xpos[foot_ids[f], :2]
    return sole, xy


def skating(clip: MotionClip, robot: Robot):
    """(max horizontal stance speed, max drift over one contact, lowest sole point)."""
    sole, xy = foot_kinematics(clip, robot)
    on = sole < STANCE_HEIGHT
    both = on[1:] & on[:-1]
    speed = np.linalg.norm(xy[1:] - xy[:-1], axis=-1) * clip.fps
    max_speed = float(speed[both].max()) if both.any() else 0.0
    drift = 0.0
    for f in range(2):
        start = None
        for i in range(len(on) + 1):
            if i < len(on) and on[i, f]:
                start = i if start is None else start
            elif start is not None:
                seg = xy[start:i, f]
                drift = max(drift, float(np.linalg.norm(seg - seg[0], axis=-1).max()))
                start = None
    return max_speed, drift, float(sole.min())


# ---------------------------------------------------------------------------- names + errors
def test_names():
    expected = {"walk_fwd_0.3", "walk_fwd_0.6", "walk_fwd_0.9", "walk_fwd_1.2", "walk_back_0.4",
                "walk_side_left_0.3", "walk_side_right_0.3", "turn_left", "turn_right",
                "crouch_walk_0.4", "stand"}
    assert set(B.BUILTIN_CLIP_NAMES) == expected
    assert len(B.BUILTIN_CLIP_NAMES) == len(expected)


def test_unknown_name_lists_valid_ones():
    with pytest.raises(KeyError) as err:
        B.builtin_clip("moonwalk")
    msg = str(err.value)
    assert "moonwalk" in msg
    for name in B.BUILTIN_CLIP_NAMES:
        assert name in msg


# ---------------------------------------------------------------------------- one generated clip
def test_deterministic(robot):
    a = B.generate_gait("a", speed_x=0.3, duration=4.0, robot=robot)
    b = B.generate_gait("a", speed_x=0.3, duration=4.0, robot=robot)
    for field in ("root_pos", "root_quat", "joint_pos"):
        np.testing.assert_array_equal(getattr(a, field), getattr(b, field))


def test_clip_shape(walk):
    assert walk.fps == 30 and walk.num_frames == 180
    assert np.all(np.isfinite(walk.joint_pos))


def test_feet_do_not_skate_or_sink(walk, robot):
    max_speed, drift, lowest = skating(walk, robot)
    assert max_speed < MAX_STANCE_SPEED, max_speed
    assert drift < MAX_STANCE_DRIFT, drift
    assert lowest > MIN_SOLE, lowest


def test_stance_sole_on_the_ground(walk, robot):
    """While the plan says a foot is down, its sole is within [-2 mm, 1 cm] of the ground."""
    plan = B.plan_gait(0.6, duration=6.0)
    sole, _ = foot_kinematics(walk, robot)
    down = sole[plan.contact.T]
    assert down.min() > -0.002 and down.max() < 0.01
    assert sole[~plan.contact.T].max() > 0.05  # and the swing foot does lift (~7 cm)


def test_joint_limits(walk, robot):
    assert np.all(walk.joint_pos >= robot.joint_lower - 1e-6)
    assert np.all(walk.joint_pos <= robot.joint_upper + 1e-6)


@pytest.mark.parametrize("vx,vy,yaw", [(0.6, 0.0, 0.0), (0.0, 0.3, 0.0), (0.3, 0.0, 0.5)])
def test_commanded_speed(robot, walk, vx, vy, yaw):
    clip = walk if (vx, vy, yaw) == (0.6, 0.0, 0.0) else B.generate_gait(
        "t", vx, vy, yaw, duration=6.0, robot=robot, zmp_iterations=0)
    plan = B.plan_gait(vx, vy, yaw, 6.0)
    t0, t1 = plan.steady
    assert t1 - t0 >= 2 * B.DEFAULT_PARAMS.step_time - 1e-9  # at least one whole stride
    i0, i1 = int(round(t0 * clip.fps)), int(round(t1 * clip.fps))
    dt = (i1 - i0) / clip.fps
    heading = plan.heading[i0:i1]
    vel = np.diff(clip.root_pos[i0:i1 + 1, :2], axis=0) * clip.fps
    # velocity in the heading frame, averaged over whole strides
    local = np.stack([np.cos(heading) * vel[:, 0] + np.sin(heading) * vel[:, 1],
                      -np.sin(heading) * vel[:, 0] + np.cos(heading) * vel[:, 1]], -1).mean(0)
    nominal = np.array([vx, vy])
    assert np.linalg.norm(local - nominal) < 0.15 * np.linalg.norm(nominal), (local, nominal)
    if yaw:
        w = clip.root_quat
        yaws = np.unwrap(np.arctan2(2 * (w[:, 0] * w[:, 3] + w[:, 1] * w[:, 2]), 1 - 2 * (w[:, 2] ** 2 + w[:, 3] ** 2)))
        rate = (yaws[i1] - yaws[i0]) / dt
        assert abs(rate - yaw) < 0.15 * abs(yaw), rate


def test_plan_starts_and_ends_standing():
    plan = B.plan_gait(0.6, duration=6.0)
    assert plan.contact[:, :5].all() and plan.contact[:, -5:].all()
    assert np.allclose(plan.foot_pos[:, 0, 2], -B.SOLE_Z)


# ---------------------------------------------------------------------------- library + cache
def test_library(library, robot):
    _, clips = library
    assert [c.name for c in clips] == list(B.BUILTIN_CLIP_NAMES)
    for c in clips:
        assert c.fps == 30
        lo, hi = (4.5, 5.5) if c.name == "stand" else (6.0, 10.0)
        assert lo <= c.duration <= hi, (c.name, c.duration)
        assert np.all(c.joint_pos >= robot.joint_lower - 1e-6) and np.all(c.joint_pos <= robot.joint_upper + 1e-6)
        max_speed, drift, lowest = skating(c, robot)
        assert max_speed < MAX_STANCE_SPEED and drift < MAX_STANCE_DRIFT and lowest > MIN_SOLE, \
            (c.name, max_speed, drift, lowest)
    crouch = clips[B.BUILTIN_CLIP_NAMES.index("crouch_walk_0.4")]
    normal = clips[B.BUILTIN_CLIP_NAMES.index("walk_fwd_0.3")]
    assert normal.root_pos[:, 2].mean() - crouch.root_pos[:, 2].mean() > 0.08
    stand = clips[B.BUILTIN_CLIP_NAMES.index("stand")]
    assert np.ptp(stand.root_pos[:, :2], axis=0).max() < 0.02


def test_cache_hit_avoids_regeneration(library, robot, monkeypatch):
    cache, clips = library
    files = os.listdir(cache)
    assert len([f for f in files if f.endswith(".npz")]) == 1 and not [f for f in files if f.endswith(".tmp")]

    def boom(*args, **kwargs):
        raise AssertionError("regenerated despite the cache")

    monkeypatch.setattr(B, "_generate_spec", boom)
    again = B.builtin_clips(robot, cache_dir=cache)
    for a, b in zip(clips, again):
        assert a.name == b.name and a.fps == b.fps
        for field in ("root_pos", "root_quat", "joint_pos"):
            np.testing.assert_array_equal(getattr(a, field), getattr(b, field))
    one = B.builtin_clip("walk_fwd_0.6", robot, cache_dir=cache)
    np.testing.assert_array_equal(one.joint_pos, clips[1].joint_pos)


def test_cache_dir_and_key(monkeypatch, tmp_path, robot):
    monkeypatch.setenv("MUGEN_CACHE_DIR", str(tmp_path))
    assert str(B.default_cache_dir()) == str(tmp_path)
    k0 = B._cache_key(robot, B.BUILTIN_SPECS, B.DEFAULT_PARAMS)
    assert k0 == B._cache_key(robot, B.BUILTIN_SPECS, B.DEFAULT_PARAMS)
    assert k0 != B._cache_key(robot, B.BUILTIN_SPECS, dataclasses.replace(B.DEFAULT_PARAMS, clearance=0.05))
    monkeypatch.setattr(B, "GENERATOR_VERSION", "other")
    assert k0 != B._cache_key(robot, B.BUILTIN_SPECS, B.DEFAULT_PARAMS)


# ---------------------------------------------------------------------------- open-loop replay
#: Seconds an open-loop PD replay (ctrl = reference joints) must stay up. `stand` is
#: calibrated and holds its whole 5 s; walking with these soft servos (kp = J w^2) is
#: unstable in every phase (e-folding ~0.3 s), and the replay survives the weight shift
#: and the first steps only (see the module docstring of `builtin`).
OPEN_LOOP_MIN = {"stand": 3.0, "walk_fwd_0.6": 1.2}


@pytest.mark.parametrize("name", sorted(OPEN_LOOP_MIN))
def test_open_loop_replay_does_not_fall(library, robot, name):
    _, clips = library
    clip = clips[B.BUILTIN_CLIP_NAMES.index(name)]
    survived = B.open_loop_survival(clip, robot, max_time=OPEN_LOOP_MIN[name] + 0.1)
    assert survived >= OPEN_LOOP_MIN[name], f"{name}: fell after {survived:.2f} s"


def test_reference_qvel_matches_motion(walk, robot):
    qvel = B.reference_qvel(walk, robot)
    i = 60
    q = walk.qpos(robot)
    ahead = q[i].copy()
    mujoco.mj_integratePos(robot.model, ahead, qvel[i], 1.0 / walk.fps)
    # central difference: integrating one frame lands between frames i+1 and the chord
    assert np.abs(ahead[robot.qpos_adr] - q[i + 1, robot.qpos_adr]).max() < 0.05
