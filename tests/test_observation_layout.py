"""The observation contract (`mugen_gym.observation_layout`) and every user of it: the feature
functions, the env, the trainer, the PPO baseline, the policy loader, the ONNX format."""

import numpy as np
import pytest
import torch

from mugen_gym import observation_layout as layout
from mugen_gym.observation_layout import ObservationLayout
from mugen_gym.observations import projected_gravity, student_goal, student_state, teacher_state


def test_sizes_by_hand():
    assert (layout.TEACHER_FRAME_DIM, layout.STUDENT_FRAME_DIM, layout.STUDENT_GOAL_DIM) == (361, 52, 55)
    lay = ObservationLayout(teacher_history=2, student_history=5)
    assert lay.teacher_dims == (3 * 361, 361) and lay.teacher_dim == 4 * 361
    assert lay.student_dims == (6 * 52, 55) and lay.student_dim == 367
    assert lay.obs_dims() == {"teacher": 1444, "student": 367, "actions": 23, "teacher_history": 2,
                              "student_history": 5}
    assert layout.slices(layout.STUDENT_GOAL)["ref_root_ang_vel_local"] == [49, 52]
    with pytest.raises(ValueError, match="student_history must be an int >= 0, got -1"):
        ObservationLayout(0, -1)


def test_features_come_in_the_contracts_order(robot):
    """Each named segment of a computed frame holds the quantity its name says."""
    torch.manual_seed(0)
    q = torch.nn.functional.normalize(torch.randn(4, 4), dim=-1)
    jp, jv, w = torch.randn(4, 23), torch.randn(4, 23), torch.randn(4, 3)
    default = torch.as_tensor(robot.default_joint_pos, dtype=torch.float32)
    frame = student_state(jp, jv, q, w, default)
    assert frame.shape[-1] == layout.STUDENT_FRAME_DIM
    cut = {k: frame[:, a:b] for k, (a, b) in layout.slices(layout.STUDENT_FRAME).items()}
    torch.testing.assert_close(cut["projected_gravity"], projected_gravity(q))
    torch.testing.assert_close(cut["joint_pos_rel"], jp - default)
    torch.testing.assert_close(cut["joint_vel"], jv)

    from mugen_gym.kinematics import BodyState

    body = BodyState(torch.randn(4, 24, 3), torch.nn.functional.normalize(torch.randn(4, 24, 4), dim=-1),
                     torch.randn(4, 24, 3), torch.randn(4, 24, 3))
    goal = student_goal(jp, jv, body, default)
    g = {k: goal[:, a:b] for k, (a, b) in layout.slices(layout.STUDENT_GOAL).items()}
    assert goal.shape[-1] == layout.STUDENT_GOAL_DIM
    torch.testing.assert_close(g["ref_joint_vel"], jv)
    torch.testing.assert_close(g["ref_projected_gravity"], projected_gravity(body.quat[:, 0]))
    t = teacher_state(body)
    assert t.shape[-1] == layout.TEACHER_FRAME_DIM
    a, b = layout.slices(layout.TEACHER_FRAME)["root_height"]
    torch.testing.assert_close(t[:, a:b], body.pos[:, 0, 2:3])


@pytest.mark.parametrize("ht, hs", [(0, 5), (2, 0)])
def test_env_trainer_and_ppo_use_the_contract(make_env, ht, hs):
    from conftest import tiny_train_config

    from mugen_rl.config import resolve_config
    from mugen_rl.ppo import obs_dims_of
    from mugen_rl.runner import MuGenRunner

    lay = ObservationLayout(ht, hs)
    env = make_env(2, teacher_history=ht, student_history=hs)
    u = env.unwrapped
    assert u.single_observation_space["teacher"].shape == (lay.teacher_dim,)
    assert u.single_observation_space["student"].shape == (lay.student_dim,)
    obs = env.get_observations()
    assert obs["teacher"].shape == (2, lay.teacher_dim) and obs["student"].shape == (2, lay.student_dim)
    cfg = resolve_config("g1_walk", tiny_train_config(), {"env": {"teacher_history": ht, "student_history": hs}})
    runner = MuGenRunner(env, cfg)
    assert runner.obs_dims == lay.obs_dims()
    assert (runner.alg.teacher_dims, runner.alg.student_dims) == (lay.teacher_dims, lay.student_dims)
    assert obs_dims_of(cfg) == lay.obs_dims()


def test_last_action_frames_by_hand():
    lay = ObservationLayout(0, 5, student_last_action=True)
    assert lay.student_frame_dim == 52 + 23 and lay.student_dims == (6 * 75, 55)
    assert [s.name for s in lay.student_frame][-1] == "last_action"
    assert lay.obs_dims()["student_last_action"] is True and "student_last_action" not in ObservationLayout().obs_dims()
    with pytest.raises(ValueError, match="student_last_action must be a bool"):
        ObservationLayout(0, 5, student_last_action=1)


def test_env_frames_carry_the_action_that_led_to_them(make_env):
    """Each student frame ends with the action of the step before it, noise-free; zero after a
    reset; the history shifts it along with the rest of the frame; the trainer reads the layout."""
    from conftest import tiny_train_config

    from mugen_rl.config import resolve_config
    from mugen_rl.runner import MuGenRunner

    lay = ObservationLayout(0, 2, student_last_action=True)
    env = make_env(3, student_history=2, student_last_action=True)
    u = env.unwrapped
    assert u.single_observation_space["student"].shape == (lay.student_dim,)
    frames = lambda o: o["student"][:, :lay.student_dims[0]].unflatten(-1, (3, lay.student_frame_dim))  # noqa: E731
    a, b = layout.slices(lay.student_frame)["last_action"]
    assert torch.equal(frames(env.get_observations())[..., a:b], torch.zeros(3, 3, 23))
    act1, act2 = 0.1 * torch.ones(3, 23), -0.2 * torch.arange(23.0).expand(3, 23)
    env.step(act1)
    obs, *_ = env.step(act2)
    f = frames(obs)
    alive = ~u.episode_length.eq(0)
    assert alive.all(), "the tiny library's robots stand for two steps"
    torch.testing.assert_close(f[:, -1, a:b], act2)  # newest frame: the action that led to it
    torch.testing.assert_close(f[:, -2, a:b], act1)
    torch.testing.assert_close(f[:, 0, a:b], torch.zeros(3, 23))  # s_0's frame
    assert torch.equal(u.student_noise().unflatten(-1, (3, -1))[..., a:b], torch.zeros(3, 3, 23))
    cfg = resolve_config("g1_walk", tiny_train_config(), {"env": {"student_history": 2, "student_last_action": True}})
    runner = MuGenRunner(env, cfg)
    assert runner.alg.student_frames == 3 and runner.obs_dims["student_last_action"] is True
    from mugen_rl.algorithm import MuGen

    mismatched = MuGen(lay.teacher_dims, lay.student_dims, 23, resolve_config("g1_walk", tiny_train_config()))
    with pytest.raises(ValueError, match=r"student state dim 225 is not a multiple of its frame's 52"):
        # where the frames are split: the sensor-noise redraw (and Eq. 3 on the student)
        mismatched.resample_student_noise(torch.zeros(1, 2, sum(lay.student_dims)), torch.zeros(1, 2, 225))
    with pytest.raises(ValueError, match="num_student_wm_updates > 0 with env.student_last_action"):
        MuGenRunner(env, resolve_config("g1_walk", tiny_train_config(), {
            "env": {"student_history": 2, "student_last_action": True},
            "algorithm": {"num_student_wm_updates": 1}}))


def test_a_last_action_student_trains_saves_and_loads(make_env, tmp_path):
    """Through every stage (the replayed noise redrawn), saved, and restored by the policy loader
    for evaluation with the layout it trained on; the export's metadata gives its frame size."""
    from conftest import tiny_train_config

    from mugen_rl.checkpoints import load_policy
    from mugen_rl.config import resolve_config
    from mugen_rl.export import policy_metadata
    from mugen_rl.runner import MuGenRunner

    env = make_env(2, student_history=1, student_last_action=True)
    cfg = resolve_config("g1_walk", tiny_train_config(), {"env": {"student_history": 1, "student_last_action": True},
                                                          "algorithm": {"resample_student_noise": True}})
    runner = MuGenRunner(env, cfg, log_dir=str(tmp_path))
    runner.learn(5)  # milestones [1, 2, 4]: pretrain, warm-up, distillation, post-training
    runner.save(str(tmp_path / "ck.pt"))
    loaded = load_policy(str(tmp_path / "ck.pt"))
    assert loaded.obs_dims["student_last_action"] is True and loaded.env_config().student_last_action
    action, _ = loaded.act(env.get_observations())
    assert action.shape == (2, 23) and torch.isfinite(action).all()
    assert policy_metadata(loaded)["inputs"]["frame"] == ["B", 75]


def test_goal_lookahead_by_hand():
    lay = ObservationLayout(0, 5, student_goal_lookahead=[3, 9])
    assert lay.student_goal_lookahead == (3, 9) and lay.student_dims == (6 * 52, 3 * 55) and lay.student_dim == 477
    names = [s.name for s in lay.student_goal]
    assert names[:5] == [s.name for s in layout.STUDENT_GOAL] and names[5] == "ref_joint_pos_rel_plus3"
    assert layout.slices(lay.student_goal)["ref_projected_gravity_plus9"] == [162, 165]
    assert lay.obs_dims()["student_goal_lookahead"] == [3, 9]
    assert "student_goal_lookahead" not in ObservationLayout().obs_dims()
    assert ObservationLayout.of_env({"teacher_history": 0, "student_history": 2, "student_goal_lookahead": [1]}) \
        == ObservationLayout(0, 2, student_goal_lookahead=(1,))
    for bad in ([0], [3, 3], [9, 3], "3", [1.5], [True]):
        with pytest.raises(ValueError, match="student_goal_lookahead must be a list of increasing ints >= 1"):
            ObservationLayout(student_goal_lookahead=bad)


def _turning_library(robot):
    """One clip that turns faster and faster (yaw 0.3 t^2) while a knee bends at a growing rate:
    every frame's student goal differs from the next one's."""
    from conftest import synthetic_clip

    from mugen_gym.motion.clip import MotionClip
    from mugen_gym.motion.library import MotionLibrary

    base = synthetic_clip(robot, "turn", 0.3)
    t = np.arange(len(base.root_pos)) / 30.0
    yaw = 0.3 * t ** 2
    quat = np.stack([np.cos(yaw / 2), 0 * t, 0 * t, np.sin(yaw / 2)], 1)
    joints = base.joint_pos.copy()
    joints[:, 3] += 0.4 * t ** 2 / t[-1] ** 2
    return MotionLibrary.from_clips([MotionClip("turn", 30.0, base.root_pos, quat, joints)], robot)


def test_env_goal_lookahead_is_the_next_frame_k_steps_later(robot):
    """Each look-ahead block is the goal the env shows k steps later (there through the placed
    reference: the local features do not depend on where the segment was put), clamped at the
    clip's last frame; the deploy loop's `Reference.goal` builds the same goal from the clip."""
    from mugen_gym.deploy.reference import reference_from_library
    from mugen_gym.env import MuGenG1TrackingVecEnv

    lib = _turning_library(robot)
    env = MuGenG1TrackingVecEnv(1, motion_lib=lib, robot=robot, cfg={"student_goal_lookahead": [1, 3]})
    lay = env.layout
    goal = lambda o: torch.as_tensor(o["student"][0, lay.student_state_dim:]).unflatten(0, (3, 55))  # noqa: E731
    obs, _ = env.reset(seed=0, options={"clip": "turn", "frame": 10})
    first = goal(obs)
    assert not torch.allclose(first[0], first[1], atol=1e-3) and not torch.allclose(first[1], first[2], atol=1e-3)
    ref = reference_from_library(lib, "turn")
    torch.testing.assert_close(goal(obs).flatten().double(),
                               torch.from_numpy(ref.goal(11, robot.default_joint_pos, (1, 3))), atol=1e-4, rtol=0)
    later = []
    for _ in range(3):
        obs, *_ = env.step(np.zeros((1, 23), np.float32))
        later.append(goal(obs))
    assert int(env.episode_length[0]) == 3 and int(env.ref_frame[0]) == 13
    torch.testing.assert_close(later[0][0], first[1], atol=1e-4, rtol=0)
    torch.testing.assert_close(later[2][0], first[2], atol=1e-4, rtol=0)
    obs, _ = env.reset(seed=0, options={"clip": "turn", "frame": 297})  # frames 298, 299, then 299 again
    end = goal(obs)
    torch.testing.assert_close(end[2], end[1])
    assert not torch.allclose(end[0], end[1], atol=1e-4)
    env.close()
