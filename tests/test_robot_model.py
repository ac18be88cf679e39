"""Our G1 model against Unitree's official description, and the robot module's loaders."""

import mujoco
import numpy as np
import pytest

from mugen_gym.kinematics import mujoco_body_states
from mugen_gym.robot import BODY_NAMES, JOINT_NAMES, MOTORS, Robot, RobotDescriptionError


def test_our_model_has_the_g1_layout(robot):
    m = robot.model
    assert (m.nq, m.nv, m.nu) == (30, 29, 23)
    assert [m.actuator(int(a)).name for a in robot.actuator_ids] == list(JOINT_NAMES)
    assert m.opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    assert m.opt.timestep == pytest.approx(1 / 180)  # 6 substeps per 30 Hz step
    knee = JOINT_NAMES.index("left_knee_joint")
    assert robot.kp[knee] == MOTORS["7520-22"].kp
    assert m.actuator_gainprm[robot.actuator_ids[knee], 0] == pytest.approx(99.10)
    assert m.actuator_biasprm[robot.actuator_ids[knee], 2] == pytest.approx(-6.309)
    assert m.dof_armature[robot.dof_adr[knee]] == pytest.approx(0.025102)
    # action scale = 0.25 effort / kp (mjlab's G1 asset)
    assert robot.action_scale[knee] == pytest.approx(0.25 * 139 / 99.10)
    # no meshes: every geom is a primitive
    assert not (m.geom_type == mujoco.mjtGeom.mjGEOM_MESH).any()


def test_gains_follow_the_armature_rule():
    w = 2 * np.pi * 10
    for motor in MOTORS.values():
        assert motor.kp == pytest.approx(motor.armature * w ** 2, rel=2e-3)
        assert motor.kd == pytest.approx(2 * 2 * motor.armature * w, rel=2e-3)


def test_matches_official_mass_and_kinematics(robot, shared_dir):
    official = Robot.from_file(shared_dir / "robots/unitree_g1/g1_23dof.xml")
    ours_mass, theirs_mass = robot.model.body_mass.sum(), official.model.body_mass.sum()
    assert abs(ours_mass - theirs_mass) / theirs_mass < 0.01
    rng = np.random.default_rng(0)
    worst = 0.0
    for _ in range(50):
        q = robot.default_qpos.copy()
        q[robot.qpos_adr] = rng.uniform(robot.joint_lower, robot.joint_upper)
        quat = rng.normal(size=4)
        q[3:7] = quat / np.linalg.norm(quat)
        q[:3] = rng.uniform(-1, 1, 3)
        qo = official.default_qpos.copy()
        qo[:7], qo[official.qpos_adr] = q[:7], q[robot.qpos_adr]
        p_ours, _ = mujoco_body_states(robot, q)
        p_theirs, _ = mujoco_body_states(official, qo)
        worst = max(worst, np.linalg.norm(p_ours - p_theirs, axis=1).max())
    assert worst < 0.005


def test_loads_unitree_urdf_with_a_floating_base(shared_dir):
    urdf = Robot.from_file(shared_dir / "robots/unitree_g1/g1_23dof.urdf")
    assert urdf.model.nq == 30 and urdf.model.nu == 23
    assert urdf.model.body_mass.sum() == pytest.approx(34.13, abs=0.05)


def test_wrong_joint_set_is_a_clear_error(tmp_path):
    xml = tmp_path / "arm.xml"
    xml.write_text('<mujoco><worldbody><body name="pelvis"><freejoint/>'
                   '<geom size="0.1"/><body name="link"><joint name="left_knee_joint"/>'
                   '<geom size="0.1"/></body></body></worldbody></mujoco>')
    with pytest.raises(RobotDescriptionError, match=r"arm.xml: expected the 23 G1 joints, missing 22"):
        Robot.from_file(xml)
    with pytest.raises(FileNotFoundError, match="nope.xml"):
        Robot.from_file(tmp_path / "nope.xml")


def test_urdf_without_joints_is_a_clear_error(tmp_path):
    urdf = tmp_path / "bad.urdf"
    urdf.write_text('<robot name="x"><link name="pelvis"/></robot>')
    with pytest.raises(RobotDescriptionError, match=r"bad.urdf: URDF lacks 23 of the 23 G1 joints"):
        Robot.from_file(urdf)


def test_body_and_foot_sets(robot):
    assert len(BODY_NAMES) == 24 and BODY_NAMES[0] == "pelvis"
    assert [BODY_NAMES[i] for i in robot.foot_body_idx] == ["left_ankle_roll_link", "right_ankle_roll_link"]
    assert "torso_link" in [BODY_NAMES[i] for i in robot.non_foot_body_idx]
    assert not {"left_ankle_pitch_link", "left_ankle_roll_link"} & {BODY_NAMES[i] for i in robot.non_foot_body_idx}
