"""Batched torch FK and rotation helpers against MuJoCo."""

import mujoco
import numpy as np
import torch

from mugen_gym import rotations as R
from mugen_gym.kinematics import ForwardKinematics


def _random_state(robot, rng):
    q = robot.default_qpos.copy()
    q[robot.qpos_adr] = rng.uniform(robot.joint_lower, robot.joint_upper)
    quat = rng.normal(size=4)
    q[3:7] = quat / np.linalg.norm(quat)
    q[:3] = rng.normal(size=3)
    return q, rng.normal(size=robot.model.nv)


def test_fk_matches_mujoco_poses_and_velocities(robot):
    fk = ForwardKinematics(robot, dtype=torch.float64)
    rng = np.random.default_rng(1)
    data = mujoco.MjData(robot.model)
    qs, vs = zip(*[_random_state(robot, rng) for _ in range(8)])
    bs = fk.from_qpos_qvel(torch.tensor(np.array(qs)), torch.tensor(np.array(vs)), robot.qpos_adr, robot.dof_adr)
    for k in range(8):
        data.qpos[:], data.qvel[:] = qs[k], vs[k]
        mujoco.mj_forward(robot.model, data)
        np.testing.assert_allclose(bs.pos[k].numpy(), data.xpos[robot.body_ids], atol=1e-10)
        quat = bs.quat[k].numpy()
        sign = np.sign((quat * data.xquat[robot.body_ids]).sum(1, keepdims=True))
        np.testing.assert_allclose(quat * sign, data.xquat[robot.body_ids], atol=1e-10)
        for i, b in enumerate(robot.body_ids):
            vel = np.zeros(6)  # [angular, linear] of the body frame, world orientation
            mujoco.mj_objectVelocity(robot.model, data, mujoco.mjtObj.mjOBJ_XBODY, b, vel, 0)
            np.testing.assert_allclose(bs.ang_vel[k, i].numpy(), vel[:3], atol=1e-10)
            np.testing.assert_allclose(bs.lin_vel[k, i].numpy(), vel[3:], atol=1e-10)


def test_joint_state_inverts_fk(robot):
    """Joint coordinates recovered from FK's body states (as the world model's predictions
    carry none): the sampled angles (within the limits, inside (-pi, pi]) and velocities, and a
    gradient that reaches the body orientations."""
    fk = ForwardKinematics(robot, dtype=torch.float64)
    rng = np.random.default_rng(2)
    qs, vs = (torch.tensor(np.array(x)) for x in zip(*[_random_state(robot, rng) for _ in range(16)]))
    body = fk.from_qpos_qvel(qs, vs, robot.qpos_adr, robot.dof_adr)
    joint_pos, joint_vel = fk.joint_state(body)
    assert joint_pos.shape == joint_vel.shape == (16, len(robot.joint_names))
    torch.testing.assert_close(joint_pos, qs[:, robot.qpos_adr], atol=1e-9, rtol=0)
    torch.testing.assert_close(joint_vel, vs[:, robot.dof_adr], atol=1e-9, rtol=0)
    # the double cover: the same rotations with every quaternion negated give the same angles
    flipped = body.map(lambda t: t)
    flipped.quat = -body.quat
    torch.testing.assert_close(fk.joint_state(flipped)[0], joint_pos, atol=1e-9, rtol=0)
    quat = body.quat.clone().requires_grad_(True)
    body.quat = quat
    fk.joint_state(body)[0].sum().backward()
    assert torch.isfinite(quat.grad).all() and quat.grad.abs().sum() > 0


def test_rotation_helpers_agree_with_mujoco():
    rng = np.random.default_rng(2)
    q = rng.normal(size=(16, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    v = rng.normal(size=(16, 3))
    tq, tv = torch.tensor(q), torch.tensor(v)
    for k in range(16):
        out = np.zeros(3)
        mujoco.mju_rotVecQuat(out, v[k], q[k])
        np.testing.assert_allclose(R.quat_rotate(tq[k], tv[k]).numpy(), out, atol=1e-12)
        mat = np.zeros(9)
        mujoco.mju_quat2Mat(mat, q[k])
        np.testing.assert_allclose(R.quat_to_matrix(tq[k]).numpy().ravel(), mat, atol=1e-12)
    # round trips: 6-D, matrix, axis-angle
    back = R.rot6d_to_quat(R.quat_to_rot6d(tq))
    assert torch.allclose(back * torch.sign((back * tq).sum(-1, keepdim=True)), tq, atol=1e-9)
    aa = R.quat_to_axis_angle(tq)
    assert torch.allclose(R.quat_angle(R.axis_angle_to_quat(aa), tq), torch.zeros(16, dtype=torch.float64), atol=1e-6)
    # yaw of a pure yaw rotation is itself; angular velocity integrates back
    yaw = R.axis_angle_to_quat(torch.tensor([[0.0, 0.0, 0.7]], dtype=torch.float64))
    assert torch.allclose(R.yaw_quat(yaw), yaw, atol=1e-12)
    w = torch.tensor([[0.3, -0.2, 0.5]], dtype=torch.float64)
    q1 = R.integrate_quat(tq[:1], w, 0.1)
    assert torch.allclose(R.angular_velocity(tq[:1], q1, 0.1), w, atol=1e-9)
