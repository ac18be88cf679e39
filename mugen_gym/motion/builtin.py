"""MuGen's built-in reference library for ``g1_walk``: procedurally generated G1 gaits.

Training must run on a fresh machine without downloading motion capture, so the package
ships a small gait generator and the clip list below. A clip is made in three steps:

1. **Footstep plan** (`plan_gait`). A body path is integrated from the commanded velocity
   (forward, lateral, yaw rate), ramped up from standing and back down to standing with a
   smooth profile. Steps alternate feet with a fixed step time, each step a double-support
   phase followed by single support; a swing foot lands where the path will be in the
   middle of that foot's next single support, half a step width to the side, its yaw
   following the heading. Swing feet stay flat: they lift (clearance ~7 cm, a bump with
   zero vertical speed at lift-off and touch-down), move horizontally only while clear of
   the ground, and come straight down.
2. **Centre of mass** (LIPM). The ZMP sits on the stance foot during single support and
   moves linearly between the feet in double support; the CoM solves the linear inverted
   pendulum ``c'' = w^2 (c - p)``, ``w^2 = g / z_c``, as a boundary-value problem over the
   whole clip (padded with standing), so the lateral sway is in phase with stance. The
   LIPM ignores the swinging limbs, so up to `GaitParams.zmp_iterations` times the CoM is
   shifted by the LIPM response to the gap between the planned and the whole-body ZMP of
   the solved motion (`multibody_zmp`); a correction the IK cannot reach is dropped.
3. **Whole-body IK** on our MJCF with mink, frame by frame, warm-started from the previous
   frame: the two ``*_ankle_roll_link`` frames (pose; a swing foot may tilt where the ankle
   range runs out), the whole-body CoM (horizontal), the pelvis (height and orientation:
   the heading plus a forward lean), a posture task toward the default pose, and
   `mink.ConfigurationLimit`. The pelvis is lowered where a leg would otherwise straighten
   past `GaitParams.stance_knee`. Arms counter-swing (shoulder pitch against the same-side
   leg); arms and waist are set directly.

Open-loop replay (`open_loop_survival`: ctrl = reference joints, no feedback). The servos
are soft (``kp = J w^2``: ankles 28.5 N m/rad, hip roll 99), so the body sags under gravity
(knees ~0.2 rad when bent, the stance hip roll ~0.25 rad in single support) and every phase
of the gait is unstable with an e-folding time of ~0.3 s. `stand` is a static pose whose
forward CoM offset is calibrated by bisection on the replay (`calibrate_stand`), and it
holds its whole 5 s; the walking clips survive the weight shift and first step only (about
1.2-1.4 s; ~1 s crouched), and no setting of the gait parameters we searched (a few hundred
random draws of step time, double support, width, sway, lean, clearance, height) made
``walk_fwd_0.6`` hold 3 s. Balance while walking is the tracking policy's job.

Generation takes ~1 s per clip, and `builtin_clips` caches the library as an ``.npz`` keyed
by a hash of the generator version, its parameters, the model file and the MuJoCo version.
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import json
import os
import warnings
import zipfile
from dataclasses import dataclass, field

import mujoco
import numpy as np

from mugen_gym.files import atomic_path
from mugen_gym.motion.clip import MotionClip
from mugen_gym.motion.library import default_cache_dir
from mugen_gym.robot import FOOT_BODIES, JOINT_NAMES, Robot

#: Bump when the generator changes in a way its parameters do not capture (invalidates caches).
GENERATOR_VERSION = "1"
FPS = 30.0
GRAVITY = 9.81
#: The sole (lowest point of the foot capsules) in the ``*_ankle_roll_link`` frame, flat foot.
SOLE_Z = -0.035


@dataclass(frozen=True)
class GaitParams:
    """Gait shape shared by all clips (times in s, lengths in m, angles in rad)."""

    step_time: float = 0.45  # one step; a stride (gait cycle) is two steps
    double_support: float = 0.1  # double-support part of each step
    clearance: float = 0.07  # peak sole height of the swing foot
    swing_horizontal: tuple[float, float] = (0.1, 0.9)  # part of swing with horizontal motion
    step_width: float = 0.22  # lateral distance between the feet
    zmp_offset_x: float = 0.0  # ZMP ahead of the ankle in single support
    lean: float = 0.05  # pelvis forward pitch per m/s of walking speed
    lean_base: float = 0.0  # pelvis forward pitch at any speed
    stance_knee: float | None = 0.1  # pelvis as high as a stance knee this straight allows (None: constant)
    stand_time: float = 0.3  # standing at the start, before the first weight shift
    shift_time: float = 0.4  # first weight shift onto the stance foot
    final_time: float = 0.8  # standing at the end, after the last step
    ramp_steps: float = 2.0  # speed ramp up and down, in steps (at least)
    max_accel: float = 0.6  # m/s^2, longest ramp wins
    arm_swing: float = 0.8  # shoulder pitch per metre of fore-aft foot separation
    arm_swing_max: float = 0.45
    sway_gain: float = 1.0  # scales the lateral CoM sway of the LIPM solution
    stand_sway: float = 0.0  # lateral CoM sway amplitude of `stand` (open-loop unstable: keep tiny)
    stand_sway_period: float = 4.0
    zmp_iterations: int = 2  # multibody ZMP corrections of the LIPM CoM (each one more IK pass)
    zmp_max_shift: float = 0.03  # largest CoM correction per iteration (m)
    ik_max_iters: int = 8  # per frame (the first frame gets 10x)
    ik_tol: float = 1e-6
    ik_accept: float = 5e-4  # largest foot / CoM residual (m) a ZMP correction may leave


@dataclass(frozen=True)
class ClipSpec:
    """One built-in clip: the command and the per-clip gait parameters."""

    name: str
    speed_x: float = 0.0  # m/s, heading frame
    speed_y: float = 0.0
    yaw_rate: float = 0.0  # rad/s
    duration: float = 8.0
    pelvis_height: float = 0.75
    overrides: tuple[tuple[str, float], ...] = ()  # GaitParams fields changed for this clip

    def params(self, base: GaitParams) -> GaitParams:
        return dataclasses.replace(base, **dict(self.overrides))


DEFAULT_PARAMS = GaitParams()

BUILTIN_SPECS: tuple[ClipSpec, ...] = (
    ClipSpec("walk_fwd_0.3", speed_x=0.3),
    ClipSpec("walk_fwd_0.6", speed_x=0.6),
    ClipSpec("walk_fwd_0.9", speed_x=0.9, pelvis_height=0.74,
             overrides=(("step_time", 0.42), ("double_support", 0.08))),
    # flat feet and the ankle's range (dorsiflexion -0.87 rad) limit the step length: faster
    # cadence, lower clearance (the swing leg's lift must not unload the stance foot)
    ClipSpec("walk_fwd_1.2", speed_x=1.2, pelvis_height=0.71,
             overrides=(("step_time", 0.36), ("double_support", 0.07), ("clearance", 0.06))),
    ClipSpec("walk_back_0.4", speed_x=-0.4),
    ClipSpec("walk_side_left_0.3", speed_y=0.3),
    ClipSpec("walk_side_right_0.3", speed_y=-0.3),
    ClipSpec("turn_left", speed_x=0.3, yaw_rate=0.5),
    ClipSpec("turn_right", speed_x=0.3, yaw_rate=-0.5),
    ClipSpec("crouch_walk_0.4", speed_x=0.4, pelvis_height=0.64, overrides=(("lean_base", 0.3),)),
    ClipSpec("stand", duration=5.0, pelvis_height=0.77),
)
BUILTIN_CLIP_NAMES: tuple[str, ...] = tuple(s.name for s in BUILTIN_SPECS)


# ---------------------------------------------------------------------------- plan
@dataclass
class GaitPlan:
    """Per-frame targets of one clip (T frames at `fps`).

    Attributes:
        t: (T,) frame times.
        foot_pos: (2, T, 3) ankle-roll-link positions (left, right), world.
        foot_yaw: (2, T) foot headings.
        contact: (2, T) bool, foot on the ground.
        zmp: (T, 2) ZMP reference; com: (T, 2) LIPM CoM.
        heading: (T,) body heading; pelvis_height: float; lean: (T,) pelvis pitch.
        steady: (t0, t1), an interval of whole strides at the nominal speed (empty for `stand`).
    """

    t: np.ndarray
    foot_pos: np.ndarray
    foot_yaw: np.ndarray
    contact: np.ndarray
    zmp: np.ndarray
    com: np.ndarray
    heading: np.ndarray
    pelvis_height: float
    lean: np.ndarray
    steady: tuple[float, float]
    fps: float = FPS
    arm_pitch: np.ndarray = field(default=None)  # (2, T) shoulder pitch offsets (left, right)


def _smoothstep(s):
    s = np.clip(s, 0.0, 1.0)
    return s * s * s * (10.0 - 15.0 * s + 6.0 * s * s)  # min-jerk


def _rot2(yaw):
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s], [s, c]])


def _lipm_com(zmp: np.ndarray, dt: float, omega: float, pad: int) -> np.ndarray:
    """CoM of the LIPM for a ZMP track: solve c'' = w^2 (c - p) with c = p at both padded ends."""
    p = np.concatenate([np.repeat(zmp[:1], pad, 0), zmp, np.repeat(zmp[-1:], pad, 0)])
    n = len(p)
    a = np.zeros((n, n))
    rhs = np.zeros_like(p)
    k = (omega * dt) ** 2
    idx = np.arange(1, n - 1)
    a[idx, idx - 1] = 1.0
    a[idx, idx] = -2.0 - k
    a[idx, idx + 1] = 1.0
    rhs[1:-1] = -k * p[1:-1]
    a[0, 0] = a[-1, -1] = 1.0
    rhs[0], rhs[-1] = p[0], p[-1]
    return np.linalg.solve(a, rhs)[pad:n - pad]


def plan_gait(speed_x: float = 0.0, speed_y: float = 0.0, yaw_rate: float = 0.0, duration: float = 8.0,
              pelvis_height: float = 0.75, params: GaitParams = DEFAULT_PARAMS, fps: float = FPS,
              com_height: float | None = None) -> GaitPlan:
    """Footsteps, swing trajectories, ZMP and LIPM CoM for one commanded velocity."""
    p = params
    n = int(round(duration * fps))
    dt = 1.0 / fps
    t = np.arange(n) * dt
    walking = abs(speed_x) > 1e-9 or abs(speed_y) > 1e-9 or abs(yaw_rate) > 1e-9
    half_w = 0.5 * (p.step_width + 0.5 * abs(speed_y) * p.step_time)  # room for side steps

    # ---- step schedule: step k = [start_k, start_k + ds_k) double support, then swing
    starts, ds = [], []
    if walking:
        t0 = p.stand_time
        first_ds = p.shift_time
        k_start = t0
        while True:
            d = first_ds if not starts else p.double_support
            length = d + (p.step_time - p.double_support)
            if k_start + length + p.final_time > duration - 1e-9:
                break
            starts.append(k_start)
            ds.append(d)
            k_start += length
    n_steps = len(starts)
    if walking and n_steps < 4:
        raise ValueError(f"duration {duration} s is too short for a gait (need >= 4 steps)")
    swing_t = p.step_time - p.double_support
    ss_start = [s + d for s, d in zip(starts, ds)]
    ss_end = [s + swing_t for s in ss_start]

    # ---- velocity profile and body path (heading frame velocity rotated by the heading)
    if walking:
        ramp_time = max(p.ramp_steps * p.step_time, np.hypot(speed_x, speed_y) / p.max_accel)
        acc0 = starts[0]
        acc1 = acc0 + ramp_time
        # the path stops in the middle of the second-to-last support, so the last two
        # footholds are side by side
        dec1 = ss_start[n_steps - 1] + 0.5 * swing_t
        dec0 = max(acc1, dec1 - ramp_time)
        ramp = _smoothstep((t - acc0) / (acc1 - acc0)) * (1.0 - _smoothstep((t - dec0) / max(dec1 - dec0, 1e-9)))
    else:
        ramp = np.zeros(n)
        acc1 = dec0 = 0.0
    fine = 10  # integrate the path on a finer grid
    tf = np.arange(n * fine) * dt / fine
    rf = np.interp(tf, t, ramp)
    heading_f = np.concatenate([[0.0], np.cumsum(yaw_rate * 0.5 * (rf[1:] + rf[:-1]) * dt / fine)])
    vel_f = np.stack([np.cos(heading_f) * speed_x - np.sin(heading_f) * speed_y,
                      np.sin(heading_f) * speed_x + np.cos(heading_f) * speed_y], -1) * rf[:, None]
    path_f = np.concatenate([np.zeros((1, 2)), np.cumsum(0.5 * (vel_f[1:] + vel_f[:-1]) * dt / fine, 0)])

    def path_at(time):
        return np.array([np.interp(time, tf, path_f[:, 0]), np.interp(time, tf, path_f[:, 1])])

    def heading_at(time):
        return float(np.interp(time, tf, heading_f))

    heading = heading_f[::fine][:n]
    side = np.array([1.0, -1.0])  # left, right

    def foothold(foot, time):
        h = heading_at(time)
        xy = path_at(time) + _rot2(h) @ np.array([0.0, side[foot] * half_w])
        return xy, h

    # ---- footholds: the foot swinging in step k lands for its next single support
    if speed_y > 1e-9 or (abs(speed_y) <= 1e-9 and yaw_rate > 1e-9):
        first_swing = 0  # step left first when going left
    else:
        first_swing = 1
    holds = [[foothold(0, 0.0)], [foothold(1, 0.0)]]  # per foot: list of (xy, yaw)
    swings = []  # the swing foot of each step
    for k in range(n_steps):
        foot = (first_swing + k) % 2
        t_ref = ss_start[k + 1] + 0.5 * swing_t if k + 1 < n_steps else duration
        holds[foot].append(foothold(foot, min(t_ref, duration)))
        swings.append(foot)

    foot_xy = np.zeros((2, n, 2))
    foot_z = np.zeros((2, n))
    foot_yaw = np.zeros((2, n))
    contact = np.ones((2, n), dtype=bool)
    count = [0, 0]
    for foot in (0, 1):
        foot_xy[foot] = holds[foot][0][0]
        foot_yaw[foot] = holds[foot][0][1]
    h0, h1 = p.swing_horizontal
    for k, foot in enumerate(swings):
        (xy_a, yaw_a), (xy_b, yaw_b) = holds[foot][count[foot]], holds[foot][count[foot] + 1]
        count[foot] += 1
        s = (t - ss_start[k]) / swing_t
        during = (s > 0) & (s < 1)
        after = s >= 1
        sh = _smoothstep((s - h0) / (h1 - h0))
        foot_xy[foot][during] = xy_a + sh[during, None] * (xy_b - xy_a)
        foot_yaw[foot][during] = yaw_a + sh[during] * (yaw_b - yaw_a)
        foot_xy[foot][after] = xy_b
        foot_yaw[foot][after] = yaw_b
        sc = np.clip(s, 0, 1)
        foot_z[foot][during] = p.clearance * 16.0 * sc[during] ** 2 * (1 - sc[during]) ** 2
        contact[foot][during] = False

    # ---- ZMP: stance foot in single support, linear between feet in double support
    def zmp_of(xy, yaw):
        return xy + _rot2(yaw) @ np.array([p.zmp_offset_x, 0.0])

    zmp = np.zeros((n, 2))
    if walking:
        mid0 = 0.5 * (holds[0][0][0] + holds[1][0][0])
        prev = mid0
        count = [0, 0]
        support_pts = []  # ZMP while step k's stance foot supports
        for foot in swings:
            stance = 1 - foot
            xy, yaw = holds[stance][count[stance]]
            support_pts.append(zmp_of(xy, yaw))
            count[foot] += 1
        zmp[:] = mid0
        for k in range(n_steps):
            a = prev
            b = support_pts[k]
            w = np.clip((t - starts[k]) / ds[k], 0, 1)
            sel = t >= starts[k]
            zmp[sel] = a + w[sel, None] * (b - a)
            prev = b
        end_mid = 0.5 * (holds[0][-1][0] + holds[1][-1][0])
        w = _smoothstep((t - ss_end[-1]) / max(0.5 * p.final_time, p.double_support))
        sel = t >= ss_end[-1]
        zmp[sel] = prev + w[sel, None] * (end_mid - prev)
    else:
        zmp[:] = 0.5 * (holds[0][0][0] + holds[1][0][0])
        zmp[:, 0] += p.zmp_offset_x
        zmp[:, 1] += p.stand_sway * np.sin(2 * np.pi * t / p.stand_sway_period)

    zc = com_height if com_height is not None else pelvis_height - 0.08
    com = _lipm_com(zmp, dt, np.sqrt(GRAVITY / zc), pad=int(2.0 * fps))
    if p.sway_gain != 1.0:  # scale the lateral deviation from the path, in the heading frame
        path = path_f[::fine][:n]
        c, s_ = np.cos(heading), np.sin(heading)
        rel = com - path
        lat = -s_ * rel[:, 0] + c * rel[:, 1]
        com = com + (p.sway_gain - 1.0) * lat[:, None] * np.stack([-s_, c], -1)

    foot_pos = np.concatenate([foot_xy, (foot_z - SOLE_Z)[..., None]], -1)
    speed = np.hypot(speed_x, speed_y)
    lean = np.full(n, p.lean_base) + p.lean * speed * ramp
    # arm counter-swing: left arm forward (negative pitch) when the right foot is ahead
    arm = np.zeros((2, n))
    if walking:
        rel = np.einsum("tij,tj->ti", np.stack([_rot2(-h) for h in heading]), foot_xy[0] - foot_xy[1])[:, 0]
        swing = np.clip(p.arm_swing * rel, -p.arm_swing_max, p.arm_swing_max)
        arm = np.stack([swing, -swing])
    if walking:
        stride = 2 * p.step_time
        n_str = int((dec0 - acc1) // stride)
        steady = (acc1, acc1 + n_str * stride) if n_str > 0 else (acc1, acc1)
    else:
        steady = (0.0, 0.0)
    return GaitPlan(t=t, foot_pos=foot_pos, foot_yaw=foot_yaw, contact=contact, zmp=zmp, com=com,
                    heading=heading, pelvis_height=pelvis_height, lean=lean, steady=steady, fps=fps,
                    arm_pitch=arm)


# ---------------------------------------------------------------------------- IK
def _quat_yaw_pitch(yaw: float, pitch: float) -> np.ndarray:
    """Rz(yaw) Ry(pitch) as a quaternion (w, x, y, z)."""
    qz = np.array([np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)])
    qy = np.array([np.cos(pitch / 2), 0, np.sin(pitch / 2), 0])
    out = np.zeros(4)
    mujoco.mju_mulQuat(out, qz, qy)
    return out


class _GaitIK:
    """mink IK on the robot: feet poses, CoM (horizontal), pelvis height + orientation, posture."""

    def __init__(self, robot: Robot, params: GaitParams):
        import mink

        self.mink = mink
        self.robot = robot
        self.params = params
        model = copy.copy(robot.model)
        if params.stance_knee is not None:  # keep the IK off the hyperextended-knee branch
            for side in ("left", "right"):
                jid = model.joint(f"{side}_knee_joint").id
                model.jnt_range[jid, 0] = max(model.jnt_range[jid, 0], params.stance_knee - 0.05)
        self.config = mink.Configuration(model)
        self.feet = [mink.FrameTask(b, "body", position_cost=10.0, orientation_cost=10.0) for b in FOOT_BODIES]
        self.pelvis = mink.FrameTask("pelvis", "body", position_cost=np.array([0.0, 0.0, 5.0]),
                                     orientation_cost=5.0)
        self.com = mink.ComTask(cost=np.array([5.0, 5.0, 0.0]))
        cost = np.full(model.nv, 1e-4)
        cost[:6] = 0.0  # floating base
        self.upper = np.array([i for i, j in enumerate(JOINT_NAMES) if not ("hip" in j or "knee" in j or "ankle" in j)])
        cost[robot.dof_adr[self.upper]] = 100.0  # arms and waist are set directly
        self.posture = mink.PostureTask(model, cost=cost)
        self.limits = [mink.ConfigurationLimit(model, gain=0.95)]
        self.tasks = [*self.feet, self.pelvis, self.com, self.posture]
        # leg reach: hip-roll axis to ankle-pitch axis with the stance knee at `stance_knee`
        self.hip_jnt = [model.joint(f"{s}_hip_roll_joint").id for s in ("left", "right")]
        self.ankle_jnt = [model.joint(f"{s}_ankle_pitch_joint").id for s in ("left", "right")]
        self.ankle_above_link = float(model.body("left_ankle_roll_link").pos[2])  # < 0
        self.reach = None
        if params.stance_knee is not None:
            d = mujoco.MjData(model)
            d.qpos[:] = robot.default_qpos
            d.qpos[robot.qpos_adr[:12]] = 0.0
            d.qpos[model.joint("left_knee_joint").qposadr[0]] = params.stance_knee
            mujoco.mj_kinematics(model, d)
            self.reach = float(np.linalg.norm(d.xanchor[self.hip_jnt[0]] - d.xanchor[self.ankle_jnt[0]]))

    def _reach_height(self, foot_pos, pelvis_z_max: float) -> float:
        """Highest pelvis z (<= max) at which both legs reach their feet with knees >= stance_knee."""
        data = self.config.data
        z = pelvis_z_max
        pel_z = data.xpos[self.robot.root_body_id, 2]
        for f in (0, 1):
            ankle = foot_pos[f] - np.array([0.0, 0.0, self.ankle_above_link])
            hip = data.xanchor[self.hip_jnt[f]]
            d2 = (hip[0] - ankle[0]) ** 2 + (hip[1] - ankle[1]) ** 2
            hip_z = ankle[2] + np.sqrt(max(self.reach ** 2 - d2, 0.0))
            z = min(z, pel_z + hip_z - hip[2])
        return z

    def solve(self, q0: np.ndarray, foot_pos, foot_yaw, com_xy, pelvis_z, pelvis_yaw, pelvis_pitch,
              upper_joints, iters: int, contact=(True, True)) -> np.ndarray:
        """qpos for one frame, from `q0`; sets `self.residual` (largest foot / CoM error, m)."""
        mink = self.mink
        r = self.robot
        q = q0.copy()
        q[r.qpos_adr[self.upper]] = upper_joints
        self.config.update(q)
        posture = r.default_qpos.copy()
        posture[r.qpos_adr[self.upper]] = upper_joints
        self.posture.set_target(posture)
        for f in (0, 1):
            # a swing foot may tilt where the ankle's range cannot keep it flat (deep crouch)
            self.feet[f].set_orientation_cost(10.0 if contact[f] else 0.1)
            self.feet[f].set_target(mink.SE3(np.concatenate([_quat_yaw_pitch(foot_yaw[f], 0.0), foot_pos[f]])))
        self.com.set_target(np.array([com_xy[0], com_xy[1], 0.0]))
        quat = _quat_yaw_pitch(pelvis_yaw, pelvis_pitch)
        for _ in range(iters):
            # the pelvis task only weights height: keep its horizontal target at the pelvis
            pel = self.config.data.xpos[r.root_body_id]
            z = pelvis_z if self.reach is None else self._reach_height(foot_pos, pelvis_z)
            self.z_used = z
            self.pelvis.set_target(mink.SE3(np.concatenate([quat, [pel[0], pel[1], z]])))
            err = max(np.abs(self.feet[0].compute_error(self.config)).max(),
                      np.abs(self.feet[1].compute_error(self.config)).max(),
                      np.abs(self.pelvis.compute_error(self.config)[2:]).max(),
                      np.abs(self.com.compute_error(self.config)[:2]).max())
            if err < self.params.ik_tol:
                break
            vel = mink.solve_ik(self.config, self.tasks, 1.0, "daqp", damping=1e-9, limits=self.limits)
            self.config.integrate_inplace(vel, 1.0)
            q = self.config.q.copy()
            q[r.qpos_adr[self.upper]] = upper_joints
            q[r.qpos_adr] = np.clip(q[r.qpos_adr], r.joint_lower, r.joint_upper)
            self.config.update(q)
        self.residual = max(np.linalg.norm(self.feet[0].compute_error(self.config)[:3]),
                            np.linalg.norm(self.feet[1].compute_error(self.config)[:3]),
                            np.linalg.norm(self.com.compute_error(self.config)[:2]))
        return self.config.q.copy()


def _solve_plan(plan: GaitPlan, robot: Robot, params: GaitParams,
                pelvis_z: np.ndarray | None = None) -> tuple[np.ndarray, float, np.ndarray]:
    """Solve the IK for every frame of the plan.

    Returns (T, nq) qpos, the largest foot / CoM residual (m) and the (T,) pelvis heights
    targeted (`pelvis_z`, default the plan's height, lowered where a leg is short of reach).
    """
    ik = _GaitIK(robot, params)
    n = len(plan.t)
    sp = [robot.joint_names.index(j) for j in ("left_shoulder_pitch_joint", "right_shoulder_pitch_joint")]
    upper = robot.default_joint_pos[ik.upper].copy()
    sp_upper = [list(ik.upper).index(i) for i in sp]
    q = robot.default_qpos.copy()
    q[0:2] = plan.com[0]
    q[3:7] = _quat_yaw_pitch(plan.heading[0], plan.lean[0])
    out = np.zeros((n, robot.model.nq))
    residual = 0.0
    z_used = np.zeros(n)
    if pelvis_z is None:
        pelvis_z = np.full(n, plan.pelvis_height)
    for i in range(n):
        u = upper.copy()
        u[sp_upper[0]] += plan.arm_pitch[0, i]
        u[sp_upper[1]] += plan.arm_pitch[1, i]
        iters = params.ik_max_iters * (10 if i == 0 else 1)
        q = ik.solve(q, plan.foot_pos[:, i], plan.foot_yaw[:, i], plan.com[i], pelvis_z[i],
                     plan.heading[i], plan.lean[i], u, iters, plan.contact[:, i])
        out[i] = q
        residual = max(residual, ik.residual)
        z_used[i] = ik.z_used
    return out, residual, z_used


def _smooth_below(z: np.ndarray, half: int) -> np.ndarray:
    """A smooth curve nowhere above `z`: a running minimum, then a running mean (+-half)."""
    pad = np.pad(z, half, mode="edge")
    low = np.array([pad[i:i + 2 * half + 1].min() for i in range(len(z))])
    pad = np.pad(low, half, mode="edge")
    return np.convolve(pad, np.full(2 * half + 1, 1.0 / (2 * half + 1)), mode="valid")


def _clip_from_qpos(name: str, qpos: np.ndarray, robot: Robot, fps: float) -> MotionClip:
    quat = qpos[:, 3:7].copy()
    for i in range(1, len(quat)):  # continuous hemisphere
        if np.dot(quat[i], quat[i - 1]) < 0:
            quat[i] = -quat[i]
    return MotionClip(name, fps, qpos[:, 0:3], quat, qpos[:, robot.qpos_adr])


def generate_gait(name: str, speed_x: float = 0.0, speed_y: float = 0.0, yaw_rate: float = 0.0,
                  duration: float = 8.0, pelvis_height: float = 0.75, *, params: GaitParams | None = None,
                  robot: Robot | None = None, fps: float = FPS, **overrides) -> MotionClip:
    """One walking (or standing, with all speeds 0) clip on our G1.

    Args:
        name: clip name.
        speed_x, speed_y: commanded velocity in the heading frame (m/s), reached after a
            ramp from standing and ramped back to standing before the end.
        yaw_rate: commanded turning rate (rad/s).
        duration: clip length (s).
        pelvis_height: pelvis height above the ground while walking (m).
        params: gait shape (`GaitParams`); `overrides` change single fields of it.
        robot: the model to solve IK on (default `Robot.default()`).
    """
    robot = robot or Robot.default()
    params = dataclasses.replace(params or DEFAULT_PARAMS, **overrides)
    plan = plan_gait(speed_x, speed_y, yaw_rate, duration, pelvis_height, params, fps)
    qpos, residual, z_used = _solve_plan(plan, robot, params)
    pelvis_z = None
    if params.stance_knee is not None and np.ptp(z_used) > 1e-6:
        # where the reach limit lowered the pelvis, lower it smoothly instead of abruptly
        pelvis_z = _smooth_below(z_used, half=int(round(0.1 * fps)))
        qpos, residual, _ = _solve_plan(plan, robot, params, pelvis_z)
    if speed_x or speed_y or yaw_rate:
        omega = np.sqrt(GRAVITY / float(np.mean(plan_com_height(qpos, robot))))
        for _ in range(params.zmp_iterations):
            # the LIPM ignores the legs' and arms' dynamics: shift the CoM by the LIPM
            # response to the difference between the planned and the whole-body ZMP
            err = plan.zmp - multibody_zmp(qpos, robot, fps)
            shift = _lipm_com(err, 1.0 / fps, omega, pad=int(2.0 * fps))
            norm = np.linalg.norm(shift, axis=1, keepdims=True)
            com = plan.com
            plan.com = com + shift * np.minimum(1.0, params.zmp_max_shift / np.maximum(norm, 1e-12))
            q_new, res_new, _ = _solve_plan(plan, robot, params, pelvis_z)
            if res_new > max(residual, params.ik_accept):  # the corrected CoM is out of reach: keep the last
                plan.com = com
                break
            qpos, residual = q_new, res_new
    return _clip_from_qpos(name, qpos, robot, fps)


def plan_com_height(qpos: np.ndarray, robot: Robot) -> np.ndarray:
    """(T,) whole-body CoM height of qpos frames."""
    m = robot.model
    d = mujoco.MjData(m)
    out = np.zeros(len(qpos))
    for i, q in enumerate(qpos):
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        out[i] = d.subtree_com[robot.root_body_id, 2]
    return out


def multibody_zmp(qpos: np.ndarray, robot: Robot, fps: float) -> np.ndarray:
    """(T, 2) ZMP on flat ground of a qpos trajectory, from its centroidal momentum."""
    m = robot.model
    d = mujoco.MjData(m)
    dt = 1.0 / fps
    n = len(qpos)
    qvel = np.zeros((n, m.nv))
    for i in range(n - 1):
        mujoco.mj_differentiatePos(m, qvel[i], dt, qpos[i], qpos[i + 1])
    qvel[1:-1] = 0.5 * (qvel[:-2] + qvel[1:-1])
    com = np.zeros((n, 3))
    ang = np.zeros((n, 3))
    b = robot.root_body_id
    for i in range(n):
        d.qpos[:] = qpos[i]
        d.qvel[:] = qvel[i]
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        mujoco.mj_comVel(m, d)
        mujoco.mj_subtreeVel(m, d)
        com[i] = d.subtree_com[b]
        ang[i] = d.subtree_angmom[b]
    mass = m.body_subtreemass[b]
    acc = np.zeros_like(com)  # the stencil of `_lipm_com`, so that corrections converge
    acc[1:-1] = (com[2:] - 2.0 * com[1:-1] + com[:-2]) / dt ** 2
    acc[0], acc[-1] = acc[1], acc[-2]
    dang = np.gradient(ang, dt, axis=0)
    fz = mass * (acc[:, 2] + GRAVITY)
    zmp = np.empty((n, 2))
    zmp[:, 0] = com[:, 0] - com[:, 2] * mass * acc[:, 0] / fz - dang[:, 1] / fz
    zmp[:, 1] = com[:, 1] - com[:, 2] * mass * acc[:, 1] / fz + dang[:, 0] / fz
    return zmp


# ---------------------------------------------------------------------------- replay
def reference_qvel(clip: MotionClip, robot: Robot) -> np.ndarray:
    """(T, nv) generalized velocities of a clip by finite differences (forward at frame 0)."""
    qpos = clip.qpos(robot)
    nv = robot.model.nv
    dt = 1.0 / clip.fps
    v = np.zeros((len(qpos), nv))
    for i in range(len(qpos) - 1):
        mujoco.mj_differentiatePos(robot.model, v[i], dt, qpos[i], qpos[i + 1])
    if len(qpos) > 1:
        v[1:-1] = 0.5 * (v[:-2] + v[1:-1])  # central differences inside
    return v


def open_loop_survival(clip: MotionClip, robot: Robot | None = None, max_time: float | None = None,
                       substeps: int = 6, min_pelvis_height: float = 0.5, min_link_height: float = 0.2) -> float:
    """Seconds an open-loop PD replay of `clip` stays up.

    The robot starts in the clip's frame-0 state (velocity by finite differences) and gets
    the reference joint angles as position targets every control step (``substeps``
    physics steps of the model's timestep); it has fallen when the pelvis is below
    `min_pelvis_height` or any non-foot link below `min_link_height`. Returns the time of
    the fall, or the replayed time (at most `max_time`) when it never falls.
    """
    robot = robot or Robot.default()
    m = robot.model
    d = mujoco.MjData(m)
    qpos = clip.qpos(robot)
    d.qpos[:] = qpos[0]
    d.qvel[:] = reference_qvel(clip, robot)[0]
    mujoco.mj_forward(m, d)
    n = clip.num_frames
    if max_time is not None:
        n = min(n, int(round(max_time * clip.fps)) + 1)
    ctrl_dt = substeps * m.opt.timestep
    body_ids = robot.body_ids[robot.non_foot_body_idx]
    for i in range(n - 1):
        d.ctrl[robot.actuator_ids] = clip.joint_pos[i + 1]
        for _ in range(substeps):
            mujoco.mj_step(m, d)
        if d.xpos[robot.root_body_id, 2] < min_pelvis_height or d.xpos[body_ids, 2].min() < min_link_height:
            return (i + 1) * ctrl_dt
    return (n - 1) * ctrl_dt


# ---------------------------------------------------------------------------- stand calibration
def _stand_clip(spec: ClipSpec, robot: Robot, params: GaitParams, offset: float, static: bool) -> MotionClip:
    p = dataclasses.replace(params, zmp_offset_x=params.zmp_offset_x + offset)
    if static:
        p = dataclasses.replace(p, stand_sway=0.0)
        plan = plan_gait(0, 0, 0, 2.0 / FPS, spec.pelvis_height, p, FPS)
        qpos = _solve_plan(plan, robot, p)[0][:1]
        n = int(round(spec.duration * FPS))
        return _clip_from_qpos(spec.name, np.repeat(qpos, n, 0), robot, FPS)
    plan = plan_gait(0, 0, 0, spec.duration, spec.pelvis_height, p, FPS)
    return _clip_from_qpos(spec.name, _solve_plan(plan, robot, p)[0], robot, FPS)


def calibrate_stand(spec: ClipSpec, robot: Robot, params: GaitParams, iters: int = 40) -> float:
    """Forward CoM offset (m) whose static pose an open-loop PD replay keeps balanced.

    The servos sag under gravity and the sagged pose is an unstable equilibrium in pitch;
    bisection on the direction of the fall finds the offset that balances it.
    """
    lo, hi = -0.03, 0.05

    def falls_forward(offset):
        clip = _stand_clip(spec, robot, params, offset, static=True)
        m = robot.model
        d = mujoco.MjData(m)
        d.qpos[:] = clip.qpos(robot)[0]
        d.ctrl[robot.actuator_ids] = clip.joint_pos[0]
        mujoco.mj_forward(m, d)
        x0 = d.subtree_com[robot.root_body_id, 0]
        settle = int(round(1.0 / m.opt.timestep))  # measure the drift after the sag transient
        for i in range(int(round(spec.duration / m.opt.timestep))):
            mujoco.mj_step(m, d)
            if i == settle:
                x0 = d.subtree_com[robot.root_body_id, 0]
            if d.xpos[robot.root_body_id, 2] < 0.6:
                break
        return d.subtree_com[robot.root_body_id, 0] > x0

    for _ in range(iters):
        mid = 0.5 * (lo + hi)
        if falls_forward(mid):
            hi = mid
        else:
            lo = mid
        if hi - lo < 1e-7:
            break
    return 0.5 * (lo + hi)


# ---------------------------------------------------------------------------- library + cache
def _generate_spec(spec: ClipSpec, robot: Robot, params: GaitParams) -> MotionClip:
    p = spec.params(params)
    if spec.speed_x == spec.speed_y == spec.yaw_rate == 0.0:
        offset = calibrate_stand(spec, robot, p)
        return _stand_clip(spec, robot, p, offset, static=False)
    return generate_gait(spec.name, spec.speed_x, spec.speed_y, spec.yaw_rate, spec.duration,
                         spec.pelvis_height, params=p, robot=robot)


def _cache_key(robot: Robot, specs, params: GaitParams) -> str:
    h = hashlib.sha256()
    h.update(GENERATOR_VERSION.encode())
    h.update(mujoco.__version__.encode())
    h.update(json.dumps([dataclasses.asdict(s) for s in specs], sort_keys=True).encode())
    h.update(json.dumps(dataclasses.asdict(params), sort_keys=True).encode())
    with open(robot.source, "rb") as f:
        h.update(f.read())
    return h.hexdigest()[:20]


def builtin_clips(robot: Robot | None = None, cache_dir: str | os.PathLike | None = None) -> list[MotionClip]:
    """The built-in ``g1_walk`` library (`BUILTIN_CLIP_NAMES`, 30 fps), generated once and cached.

    The cache is ``builtin_<hash>.npz`` in `cache_dir`, ``$MUGEN_CACHE_DIR`` or
    ``~/.cache/mugen``; the hash covers the generator version, its parameters, the model
    file and the MuJoCo version, so a change of any of them regenerates.
    """
    robot = robot or Robot.default()
    cache_dir = os.fspath(cache_dir) if cache_dir is not None else str(default_cache_dir())
    path = os.path.join(cache_dir, f"builtin_{_cache_key(robot, BUILTIN_SPECS, DEFAULT_PARAMS)}.npz")
    if os.path.isfile(path):
        try:
            with np.load(path) as z:
                names = [str(s) for s in z["names"]]
                if tuple(names) == BUILTIN_CLIP_NAMES:
                    return [MotionClip(nm, float(z["fps"]), z[f"{i}_root_pos"], z[f"{i}_root_quat"],
                                       z[f"{i}_joint_pos"]) for i, nm in enumerate(names)]
        except (OSError, EOFError, KeyError, ValueError, zipfile.BadZipFile) as e:
            warnings.warn(f"{path}: unreadable built-in motion cache ({type(e).__name__}), regenerating it",
                          stacklevel=2)
    clips = [_generate_spec(s, robot, DEFAULT_PARAMS) for s in BUILTIN_SPECS]
    arrays = {"names": np.array(BUILTIN_CLIP_NAMES), "fps": np.array(FPS)}
    for i, c in enumerate(clips):
        arrays[f"{i}_root_pos"] = c.root_pos
        arrays[f"{i}_root_quat"] = c.root_quat
        arrays[f"{i}_joint_pos"] = c.joint_pos
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        np.savez(f, **arrays)
    # built from the stored arrays exactly as a cache hit builds them, so both are equal
    return [MotionClip(c.name, FPS, arrays[f"{i}_root_pos"], arrays[f"{i}_root_quat"], arrays[f"{i}_joint_pos"])
            for i, c in enumerate(clips)]


def builtin_clip(name: str, robot: Robot | None = None, cache_dir: str | os.PathLike | None = None) -> MotionClip:
    """One clip of the built-in library by name (see `BUILTIN_CLIP_NAMES`)."""
    if name not in BUILTIN_CLIP_NAMES:
        raise KeyError(f"unknown built-in clip {name!r}; valid names: {', '.join(BUILTIN_CLIP_NAMES)}")
    return builtin_clips(robot, cache_dir)[BUILTIN_CLIP_NAMES.index(name)]
