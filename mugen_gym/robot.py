"""The Unitree G1 23-DoF robot: joint and body names, default pose, gains and limits in one place.

`Robot.default()` loads MuGen's own MJCF (``mugen_gym/assets/g1_23dof.xml``);
`Robot.from_file(path)` loads any other description of the same robot, an MJCF or a
URDF (Unitree's ``g1_23dof.urdf``, say), checks that it has the 23 joints and 24 links
we expect, gives it a floating base and position servos with our gains, and compiles it
with MuJoCo. Everything else in the package asks this module for indices and constants.

Gains follow ``kp = J w^2``, ``kd = 2 zeta J w`` with the motors' reflected inertia J,
``w = 2 pi 10 Hz``, ``zeta = 2``; actions are PD targets ``default + action_scale * a``
with ``action_scale = 0.25 * effort / kp`` (BeyondMimic's parametrisation).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from importlib import resources

import mujoco
import numpy as np

#: The 23 actuated joints, in the order of Unitree's ``g1_23dof.xml`` (and of actions).
JOINT_NAMES: tuple[str, ...] = (
    "left_hip_pitch_joint", "left_hip_roll_joint", "left_hip_yaw_joint",
    "left_knee_joint", "left_ankle_pitch_joint", "left_ankle_roll_joint",
    "right_hip_pitch_joint", "right_hip_roll_joint", "right_hip_yaw_joint",
    "right_knee_joint", "right_ankle_pitch_joint", "right_ankle_roll_joint",
    "waist_yaw_joint",
    "left_shoulder_pitch_joint", "left_shoulder_roll_joint", "left_shoulder_yaw_joint",
    "left_elbow_joint", "left_wrist_roll_joint",
    "right_shoulder_pitch_joint", "right_shoulder_roll_joint", "right_shoulder_yaw_joint",
    "right_elbow_joint", "right_wrist_roll_joint",
)

#: The 24 links (pelvis first); the paper's set B of bodies in the global state.
BODY_NAMES: tuple[str, ...] = (
    "pelvis",
    "left_hip_pitch_link", "left_hip_roll_link", "left_hip_yaw_link", "left_knee_link",
    "left_ankle_pitch_link", "left_ankle_roll_link",
    "right_hip_pitch_link", "right_hip_roll_link", "right_hip_yaw_link", "right_knee_link",
    "right_ankle_pitch_link", "right_ankle_roll_link",
    "torso_link",
    "left_shoulder_pitch_link", "left_shoulder_roll_link", "left_shoulder_yaw_link",
    "left_elbow_link", "left_wrist_roll_rubber_hand",
    "right_shoulder_pitch_link", "right_shoulder_roll_link", "right_shoulder_yaw_link",
    "right_elbow_link", "right_wrist_roll_rubber_hand",
)
ROOT_BODY = "pelvis"
FOOT_BODIES: tuple[str, ...] = ("left_ankle_roll_link", "right_ankle_roll_link")
#: Links that count as feet for the paper's fall test (h_0): the ankle pitch links sit
#: 2 cm above the sole, so they count as feet too.
FOOT_LIKE_BODIES: tuple[str, ...] = FOOT_BODIES + ("left_ankle_pitch_link", "right_ankle_pitch_link")


@dataclass(frozen=True)
class Motor:
    """One G1 actuator type (Unitree's motor table; gains from the armature as in mjlab's G1 asset, mujocolab/mjlab)."""

    armature: float  # reflected rotor inertia, kg m^2
    kp: float
    kd: float
    effort: float  # N m, as in Unitree's g1_23dof description
    velocity: float  # rad/s


MOTORS = {
    "5020": Motor(0.003610, 14.25, 0.907, 25.0, 37.0),
    "7520-14": Motor(0.010178, 40.18, 2.558, 88.0, 32.0),
    # Unitree's g1_23dof gives hip roll 88 N m (the 14.5 reduction), the knee 139 N m.
    "7520-22": Motor(0.025102, 99.10, 6.309, 139.0, 20.0),
    "ankle": Motor(0.007219, 28.50, 1.814, 50.0, 37.0),
}


def motor_of(joint: str) -> Motor:
    """The motor that drives `joint`."""
    if "ankle" in joint:
        return MOTORS["ankle"]
    if "hip_roll" in joint or "knee" in joint:
        return MOTORS["7520-22"]
    if "hip_pitch" in joint or "hip_yaw" in joint or "waist" in joint:
        return MOTORS["7520-14"]
    return MOTORS["5020"]


#: Standing pose (mjlab's / unitree_rl_gym's G1 home pose: pelvis 0.78 m, hips -0.1, knees 0.3, ankles -0.2, arms bent).
DEFAULT_JOINT_POS = {
    "left_hip_pitch_joint": -0.1, "right_hip_pitch_joint": -0.1,
    "left_knee_joint": 0.3, "right_knee_joint": 0.3,
    "left_ankle_pitch_joint": -0.2, "right_ankle_pitch_joint": -0.2,
    "left_shoulder_pitch_joint": 0.35, "right_shoulder_pitch_joint": 0.35,
    "left_shoulder_roll_joint": 0.18, "right_shoulder_roll_joint": -0.18,
    "left_elbow_joint": 0.87, "right_elbow_joint": 0.87,
}
DEFAULT_ROOT_HEIGHT = 0.78


class RobotDescriptionError(ValueError):
    """A robot description that is not the G1 23-DoF we expect."""


class Robot:
    """A compiled G1 model plus every name, index and constant the package needs.

    Attributes (arrays in `JOINT_NAMES` / `BODY_NAMES` order):
        model: the `mujoco.MjModel` (floating base, 23 position actuators).
        source: the file it came from.
        body_ids: (24,) MuJoCo body ids of `BODY_NAMES`.
        foot_body_idx, non_foot_body_idx: indices into `BODY_NAMES`.
        qpos_adr, dof_adr: (23,) addresses of the joints in qpos / qvel.
        kp, kd, armature, effort_limit, velocity_limit: (23,) motor constants.
        joint_lower, joint_upper: (23,) joint ranges (rad).
        default_joint_pos: (23,), default_qpos: (nq,), action_scale: (23,).
    """

    joint_names = JOINT_NAMES
    body_names = BODY_NAMES
    num_joints = len(JOINT_NAMES)
    num_bodies = len(BODY_NAMES)

    def __init__(self, model: mujoco.MjModel, source: str):
        self.model = model
        self.source = source
        _check_names(model, source)
        self.body_ids = np.array([model.body(n).id for n in BODY_NAMES])
        self.root_body_id = int(model.body(ROOT_BODY).id)
        self.foot_body_idx = np.array([BODY_NAMES.index(n) for n in FOOT_BODIES])
        self.non_foot_body_idx = np.array([i for i, n in enumerate(BODY_NAMES) if n not in FOOT_LIKE_BODIES])
        joint_ids = [model.joint(n).id for n in JOINT_NAMES]
        self.qpos_adr = model.jnt_qposadr[joint_ids].copy()
        self.dof_adr = model.jnt_dofadr[joint_ids].copy()
        motors = [motor_of(n) for n in JOINT_NAMES]
        self.kp = np.array([m.kp for m in motors])
        self.kd = np.array([m.kd for m in motors])
        self.armature = np.array([m.armature for m in motors])
        self.velocity_limit = np.array([m.velocity for m in motors])
        frc = model.jnt_actfrcrange[joint_ids]
        limited = model.jnt_actfrclimited[joint_ids].astype(bool)
        self.effort_limit = np.where(limited, frc[:, 1], [m.effort for m in motors])
        self.joint_lower = model.jnt_range[joint_ids, 0].copy()
        self.joint_upper = model.jnt_range[joint_ids, 1].copy()
        self.default_joint_pos = np.array([DEFAULT_JOINT_POS.get(n, 0.0) for n in JOINT_NAMES])
        self.default_qpos = model.qpos0.copy()
        self.default_qpos[:3] = (0.0, 0.0, DEFAULT_ROOT_HEIGHT)
        self.default_qpos[3:7] = (1.0, 0.0, 0.0, 0.0)
        self.default_qpos[self.qpos_adr] = self.default_joint_pos
        self.action_scale = 0.25 * self.effort_limit / self.kp
        self.actuator_ids = np.array([_actuator_for(model, n) for n in JOINT_NAMES])

    # ------------------------------------------------------------------ loading
    @classmethod
    def default(cls) -> Robot:
        """MuGen's own G1 model, shipped with the package."""
        return cls.from_file(default_model_path())

    @classmethod
    def from_file(cls, path: str | os.PathLike) -> Robot:
        """Load an MJCF (``.xml``) or URDF (``.urdf``) description of the G1 23-DoF.

        Missing pieces are added so that the model simulates like ours: a free joint on
        the pelvis and one position actuator per joint with the gains of `MOTORS`
        (existing actuators are replaced, e.g. the torque motors of Unitree's MJCF).
        """
        path = os.fspath(path)
        if not os.path.isfile(path):
            raise FileNotFoundError(f"{path}: robot description not found")
        if path.endswith(".urdf"):
            _check_urdf_joints(path)
        try:
            spec = mujoco.MjSpec.from_file(path)
        except Exception as err:  # MuJoCo's parser errors are ValueErrors with a message
            raise RobotDescriptionError(f"{path}: MuJoCo cannot parse it: {err}") from None
        if path.endswith(".urdf") and spec.meshdir and all(
                m.file.startswith(spec.meshdir.rstrip("/") + "/") for m in spec.meshes):
            spec.meshdir = ""  # Unitree's URDF names meshes "meshes/x.STL" and sets meshdir="meshes"
        _check_spec_names(spec, path)
        _make_simulable(spec)
        return cls(spec.compile(), path)

    def joint_pos(self, qpos: np.ndarray) -> np.ndarray:
        """The 23 joint angles, in `JOINT_NAMES` order, from qpos (..., nq)."""
        return qpos[..., self.qpos_adr]


def default_model_path() -> str:
    return str(resources.files("mugen_gym") / "assets" / "g1_23dof.xml")


def _actuator_for(model: mujoco.MjModel, joint: str) -> int:
    jid = model.joint(joint).id
    for a in range(model.nu):
        if model.actuator_trntype[a] == mujoco.mjtTrn.mjTRN_JOINT and model.actuator_trnid[a, 0] == jid:
            return a
    raise RobotDescriptionError(f"no actuator drives joint {joint!r}")


def _missing(expected, present) -> list[str]:
    present = set(present)
    return [n for n in expected if n not in present]


def _check_urdf_joints(path: str) -> None:
    """Parse the URDF with yourdfpy and check its actuated joints before MuJoCo sees it."""
    import yourdfpy

    try:
        urdf = yourdfpy.URDF.load(path, load_meshes=False, build_scene_graph=False)
    except Exception as err:
        raise RobotDescriptionError(f"{path}: not a readable URDF: {err}") from None
    missing = _missing(JOINT_NAMES, urdf.actuated_joint_names)
    if missing:
        raise RobotDescriptionError(
            f"{path}: URDF lacks {len(missing)} of the 23 G1 joints: {', '.join(missing)}")


def _check_spec_names(spec: mujoco.MjSpec, path: str) -> None:
    joints = [j.name for j in spec.joints]
    bodies = [b.name for b in spec.bodies]
    missing_j = _missing(JOINT_NAMES, joints)
    if missing_j:
        raise RobotDescriptionError(
            f"{path}: expected the 23 G1 joints, missing {len(missing_j)}: {', '.join(missing_j)}")
    missing_b = _missing(BODY_NAMES, bodies)
    if missing_b:
        raise RobotDescriptionError(f"{path}: missing links {', '.join(missing_b)}")


def _check_names(model: mujoco.MjModel, source: str) -> None:
    names = [model.joint(i).name for i in range(model.njnt)]
    missing = _missing(JOINT_NAMES, names)
    if missing:
        raise RobotDescriptionError(f"{source}: missing joints {', '.join(missing)}")


def _make_simulable(spec: mujoco.MjSpec) -> None:
    """Floating base and position servos with MuGen's gains, in `JOINT_NAMES` order."""
    root = spec.body(ROOT_BODY)
    if not any(j.type == mujoco.mjtJoint.mjJNT_FREE for j in root.joints):
        root.add_freejoint(name="floating_base_joint")
    if all(a.name == j for a, j in zip(spec.actuators, JOINT_NAMES)) and len(spec.actuators) == len(JOINT_NAMES) \
            and all(a.biastype == mujoco.mjtBias.mjBIAS_AFFINE for a in spec.actuators):
        return  # already position servos in our order (our own MJCF)
    for act in list(spec.actuators):
        spec.delete(act)
    for name in JOINT_NAMES:
        m = motor_of(name)
        act = spec.add_actuator(name=name, target=name, trntype=mujoco.mjtTrn.mjTRN_JOINT)
        act.set_to_position(kp=m.kp, kv=m.kd)
