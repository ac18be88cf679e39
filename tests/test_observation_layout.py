"""The observation contract (`mugen_gym.observation_layout`) and every user of it: the feature
functions, the env, the trainer, the PPO baseline, the policy loader, the ONNX format."""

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
