"""Sim2sim: the exported ONNX policy driving a G1 MJCF the way the real robot is driven.

Written like unitree_rl_gym's ``deploy/deploy_mujoco``: a plain loop of ``mj_step`` at
the PD rate, torques ``tau = kp (q_target - q) - kd qd`` computed in numpy (clipped to
the effort limits) and written to the model's joint actuators, turned into direct torque
motors (our MJCF has position servos; Unitree's has motors already), or to
``qfrc_applied`` for a joint without one. Rates: PD at 480 Hz (``timestep = 1/480 s``),
the policy every 16 steps, exactly 30 Hz (the paper runs PD at 500 Hz, which 30 Hz does
not divide).

Everything the robot side needs comes from the ONNX metadata (`mugen_rl/export.py`): joint
order, default pose, action scale, gains, effort limits, observation layout, history
length, fall rule. Observations use what a robot senses, read from `MjData`: the pelvis
IMU quaternion (a ``framequat`` sensor on the pelvis if the model has one, else the free
joint's orientation) -> projected gravity, the pelvis gyro (a ``gyro`` sensor on the
pelvis, else the free joint's body-frame angular velocity), joint positions and
velocities. The history of frames is kept in the loop (``next_history`` fed back).

Phases (paper Sec. "Real-World Deployment"):

1. **Interpolation** (``interp_seconds``, default 1 s): PD targets move linearly from the
   measured standing pose to the first reference frame's joints; the last target is that
   frame exactly. An elastic band (like unitree_mujoco's) holds the pelvis meanwhile,
   standing in for the gantry a real G1 hangs from: with its soft servos the G1 cannot
   stand on PD alone for long. It moves the pelvis to the first frame's height and tilt.
2. **Tracking**: the band lets go; each control step the policy sees the next reference
   frame's goal; after the step the robot is compared with that frame: MJRE (mean
   absolute joint error), MVE (root linear velocity error; the reference is turned to the
   robot's heading at the start of tracking), and the fall rule (a non-foot link below
   0.2 m). SR is 1 if the robot reaches the clip's end (or ``seconds``) standing.

A skill policy (``mugen-export`` of an ``--algo skills`` checkpoint; its graph takes a velocity
command in place of the goal) runs with a ``command`` and no reference: it stands at the
default pose through the interpolation (band on), then follows the command for ``seconds``
(default 20 s); the result gives the time up, the distance (straight line in the ground plane),
the root's mean forward / leftward speed in its heading frame and yaw rate, and the command
error ``||mean - command||`` (as ``benchmarks/generation.py`` reports them). The policy is given
the command itself: ``generation.py``'s integral action (`mugen_rl.steering`) needs the root's
velocity, which a robot has only from a state estimator, so it is not part of the deployed loop.

Unitree's official MJCF has no joint armature; the motors' reflected inertia (metadata
``armature``) is added where a model has none (``armature="motors"``, the default), since
explicit PD on the armature-free wrists diverges at 480 Hz. ``armature="model"`` keeps
the file's.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import mujoco
import numpy as np

from mugen_gym import observation_layout as layout
from mugen_gym.deploy import policy_format
from mugen_gym.deploy.reference import GRAVITY, Reference, quat_conj, quat_mul, quat_rotate, quat_rotate_inv, yaw_quat


class DeployError(ValueError):
    """A policy, model or reference that does not fit (one-line message)."""


# ---------------------------------------------------------------------- policy
class OnnxPolicy:
    """An exported policy: an onnxruntime session and its metadata (JSON values)."""

    def __init__(self, path: str):
        import onnxruntime as ort

        if not os.path.isfile(path):
            raise FileNotFoundError(2, "ONNX policy not found", path)
        try:
            self.session = ort.InferenceSession(path, providers=["CPUExecutionProvider"])
        except Exception as e:  # noqa: BLE001 - onnxruntime raises its own types for bad files
            first = (str(e).strip().splitlines() or [type(e).__name__])[0]
            raise DeployError(f"{path}: not a readable ONNX model ({first})") from None
        raw = self.session.get_modelmeta().custom_metadata_map
        if raw.get("format") is None or json.loads(raw["format"]) != policy_format.FORMAT:
            raise DeployError(f"{path}: not a mugen-export policy (metadata format {policy_format.FORMAT!r} missing)")
        self.meta = {k: json.loads(v) for k, v in raw.items()}
        missing = [k for k in policy_format.METADATA_KEYS if k not in self.meta]
        if missing:
            raise DeployError(f"{path}: policy metadata without {', '.join(missing)}")
        self.path = path
        self.outputs = [o.name for o in self.session.get_outputs()]
        self.command_policy = policy_format.is_command_policy(self.meta)  # a skill policy: command, no goal
        self.target_input = "command" if self.command_policy else "goal"
        names = tuple(i.name for i in self.session.get_inputs())
        expected = policy_format.COMMAND_INPUTS if self.command_policy else policy_format.INPUTS
        if names != expected:
            raise DeployError(f"{path}: graph inputs {list(names)}, its metadata says {list(expected)}")
        m = self.meta
        self.joint_names = tuple(m["joint_names"])
        self.history_length = int(m["history_length"])
        self.frame_dim = int(m["observation"]["frame_dim"])
        # a student trained with env.student_last_action: its frame ends with the previous action
        self.last_action_in_frame = "last_action" in m["observation"]["frame"]
        built = layout.slices(layout.STUDENT_FRAME + (layout.LAST_ACTION if self.last_action_in_frame else ()))
        if m["observation"]["frame"] != built or self.frame_dim != max(b for _, b in built.values()):
            raise DeployError(f"{path}: its frame layout {m['observation']['frame']} (frame_dim {self.frame_dim}) is "
                              f"not the one this loop builds, {built}")
        # a student trained with env.student_goal_lookahead: its goal holds later reference frames too
        self.goal_lookahead = tuple(m["observation"].get("goal_lookahead", ()))
        if not self.command_policy:
            goal = layout.slices(layout.ObservationLayout(student_goal_lookahead=self.goal_lookahead).student_goal)
            if m["observation"]["goal"] != goal:
                raise DeployError(f"{path}: its goal layout {m['observation']['goal']} is not the one this loop "
                                  f"builds, {goal}")
        for key in ("default_joint_pos", "action_scale", "kp", "kd", "effort_limit", "armature"):
            setattr(self, key, np.asarray(m[key], dtype=np.float64))

    def __call__(self, frame: np.ndarray, target: np.ndarray, history: np.ndarray):
        """(action (23,), next_history (#HS, frame_dim), code or None) for one robot; `target` is
        the goal (55 per reference frame), or a skill policy's command (3,)."""
        out = self.session.run(None, {"frame": frame[None].astype(np.float32),
                                      self.target_input: target[None].astype(np.float32),
                                      "history": history[None].astype(np.float32)})
        res = dict(zip(self.outputs, out))
        code = int(res["code"][0]) if "code" in res else None
        return res["action"][0].astype(np.float64), res["next_history"][0].astype(np.float64), code


# ---------------------------------------------------------------------- config / result
@dataclass
class DeployConfig:
    pd_dt: float = 1.0 / 480.0  # PD / physics rate 480 Hz
    decimation: int = 16  # policy every 16 PD steps: 30 Hz
    interp_seconds: float = 1.0  # standing pose -> first reference frame
    seconds: float | None = None  # track at most this long (default: the whole clip; a command: 20 s)
    band: bool = True  # elastic band on the pelvis during the interpolation
    band_stiffness: tuple[float, float] = (3000.0, 600.0)  # N/m, N m/rad
    band_damping: tuple[float, float] = (600.0, 60.0)  # N s/m, N m s/rad
    armature: str = "motors"  # "motors": motor reflected inertia where the model has none; "model": as is


@dataclass
class DeployResult:
    """One run: SR 1.0 / 0.0 (fell or not); MJRE, MVE averaged over the tracked steps (up to the fall)."""

    model: str
    clip: str
    success: bool
    SR: float
    MJRE: float
    MVE: float
    tracked_steps: int
    total_steps: int
    fell_at_tick: int | None  # 30 Hz tick (interpolation included) at which it fell
    interp_targets: np.ndarray = field(repr=False)  # (n_interp, 23) PD targets of the interpolation
    codes: list[int] = field(default_factory=list, repr=False)
    notes: list[str] = field(default_factory=list)
    command: list[float] | None = None  # a skill policy's run: its command and what it achieved
    achieved: list[float] | None = None  # mean (v_x, v_y, yaw rate) over the steps up
    command_error: float | None = None  # ||achieved - command||
    distance_m: float | None = None  # straight line in the ground plane from the start of the command

    def to_dict(self) -> dict:
        """JSON-able: a non-finite number (an MJRE with no step tracked, say) becomes None."""
        d = {"model": self.model, "clip": self.clip, "success": self.success, "SR": self.SR, "MJRE": self.MJRE,
             "MVE": self.MVE, "tracked_steps": self.tracked_steps, "total_steps": self.total_steps,
             "fell_at_tick": self.fell_at_tick, "notes": self.notes}
        if self.command is not None:
            d.update(command=self.command, achieved=[_json_number(v) for v in self.achieved],
                     command_error=self.command_error, distance_m=self.distance_m)
        return {k: _json_number(v) for k, v in d.items()}


def _json_number(v):
    return None if isinstance(v, float) and not np.isfinite(v) else v


# ---------------------------------------------------------------------- the loop
class Sim2Sim:
    """One robot, one run: a tracking policy with a `reference`, or a skill policy with a
    `command` (v_x, v_y, yaw rate) and no reference (see the module docstring)."""

    def __init__(self, policy: OnnxPolicy, reference: Reference | None = None, model_path: str | None = None,
                 cfg: DeployConfig | None = None, command: tuple[float, float, float] | None = None):
        self.policy, self.ref, self.cfg = policy, reference, cfg or DeployConfig()
        self.notes: list[str] = []
        self.last_action = np.zeros(len(policy.joint_names))  # the last action sent (`observe`)
        if policy.command_policy:
            if reference is not None or command is None:
                raise DeployError(f"{policy.path}: a skill policy follows a velocity command (vx, vy, yaw_rate) and "
                                  f"takes no reference motion")
            self.command = np.asarray(command, dtype=np.float64)
            if self.command.shape != (policy_format.COMMAND_DIM,) or not np.isfinite(self.command).all():
                raise DeployError(f"the command must be three finite numbers (vx, vy, yaw_rate), got {list(command)}")
            self.notes += _outside_trained_ranges(self.command, policy.meta.get("command", {}))
        elif reference is None or command is not None:
            raise DeployError(f"{policy.path}: a tracking policy needs a reference motion and takes no command")
        rate = 1.0 / (self.cfg.pd_dt * self.cfg.decimation)
        if abs(rate - policy.meta["control_rate_hz"]) > 1e-6:
            raise DeployError(f"pd_dt x decimation gives {rate:.3f} Hz, the policy runs at "
                              f"{policy.meta['control_rate_hz']} Hz")
        if reference is not None:
            self._check_reference(reference)
        if model_path is None:
            from mugen_gym.robot import default_model_path

            model_path = default_model_path()
        if not os.path.isfile(model_path):
            raise FileNotFoundError(2, "robot model not found", model_path)
        try:
            self.model = mujoco.MjModel.from_xml_path(model_path)
        except ValueError as e:
            message = "; ".join(line.strip() for line in str(e).strip().splitlines() if line.strip())
            raise DeployError(f"{model_path}: MuJoCo cannot load it: {message}") from None  # MuJoCo's whole message
        self.model_path = model_path
        self.data = mujoco.MjData(self.model)
        self._setup_model()

    # -------------------------------------------------------------- setup
    def _check_reference(self, reference: Reference) -> None:
        p = self.policy
        if tuple(reference.joint_names) != p.joint_names:
            raise DeployError(f"reference {reference.name}: its joints {list(reference.joint_names)[:3]}... do not "
                              f"match the policy's {len(p.joint_names)} joints in order")
        if abs(reference.fps - p.meta["control_rate_hz"]) > 1e-6:
            raise DeployError(f"reference {reference.name} is at {reference.fps} fps, the policy runs at "
                              f"{p.meta['control_rate_hz']} Hz")

    def _setup_model(self) -> None:
        m, p = self.model, self.policy
        m.opt.timestep = self.cfg.pd_dt
        names = [m.joint(i).name for i in range(m.njnt)]
        missing = [j for j in p.joint_names if j not in names]
        if missing:
            raise DeployError(f"{self.model_path}: lacks {len(missing)} of the policy's joints: {', '.join(missing)}")
        jid = np.array([m.joint(j).id for j in p.joint_names])
        self.qadr, self.dadr = m.jnt_qposadr[jid], m.jnt_dofadr[jid]
        free = [j for j in range(m.njnt) if m.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE]
        if not free:
            raise DeployError(f"{self.model_path}: no free joint (floating base)")
        self.root_body = int(m.jnt_bodyid[free[0]])
        self.root_q, self.root_d = int(m.jnt_qposadr[free[0]]), int(m.jnt_dofadr[free[0]])
        # torque interface: each joint's actuator becomes a direct motor (gain 1, no bias)
        self.act = np.full(len(jid), -1)
        for a in range(m.nu):
            if m.actuator_trntype[a] == mujoco.mjtTrn.mjTRN_JOINT and m.actuator_trnid[a, 0] in jid:
                i = int(np.flatnonzero(jid == m.actuator_trnid[a, 0])[0])
                self.act[i] = a
                was_servo = m.actuator_biastype[a] != mujoco.mjtBias.mjBIAS_NONE
                m.actuator_dyntype[a] = mujoco.mjtDyn.mjDYN_NONE
                m.actuator_gaintype[a] = mujoco.mjtGain.mjGAIN_FIXED
                m.actuator_gainprm[a, :] = 0.0
                m.actuator_gainprm[a, 0] = 1.0
                m.actuator_biastype[a] = mujoco.mjtBias.mjBIAS_NONE
                m.actuator_biasprm[a, :] = 0.0
                m.actuator_gear[a, :] = 0.0
                m.actuator_gear[a, 0] = 1.0
                m.actuator_ctrllimited[a] = 0
                m.actuator_forcelimited[a] = 0
                if was_servo and "servos replaced by torque motors" not in self.notes:
                    self.notes.append("servos replaced by torque motors")
        if (self.act < 0).any():
            self.notes.append(f"{int((self.act < 0).sum())} joints without an actuator: torques via qfrc_applied")
        if self.cfg.armature == "motors":
            arm = m.dof_armature[self.dadr]
            none = arm == 0
            if none.any():
                m.dof_armature[self.dadr[none]] = p.armature[none]
                self.notes.append(f"armature from the motor table on {int(none.sum())} joints (the model has none)")
        elif self.cfg.armature != "model":
            raise DeployError(f"armature must be 'motors' or 'model', got {self.cfg.armature!r}")
        term = self.policy.meta["termination"]
        body_names = [m.body(i).name for i in range(m.nbody)]
        missing = [b for b in term["bodies"] if b not in body_names]
        if missing:
            raise DeployError(f"{self.model_path}: lacks the links {', '.join(missing)} of the fall rule")
        self.fall_bodies = np.array([m.body(b).id for b in term["bodies"]])
        self.fall_height = float(term["height"])
        self.gyro_adr = self._sensor_on_root(mujoco.mjtSensor.mjSENS_GYRO, 3)
        self.quat_adr = self._sensor_on_root(mujoco.mjtSensor.mjSENS_FRAMEQUAT, 4)
        self.notes.append(f"IMU: {'gyro sensor' if self.gyro_adr is not None else 'free-joint angular velocity'}, "
                          f"{'framequat sensor' if self.quat_adr is not None else 'free-joint orientation'}")

    def _sensor_on_root(self, kind, dim: int) -> int | None:
        """Address in sensordata of a sensor of `kind` on a site of the root body whose frame is the body's."""
        m = self.model
        for s in range(m.nsensor):
            if m.sensor_type[s] != kind or m.sensor_dim[s] != dim or m.sensor_objtype[s] != mujoco.mjtObj.mjOBJ_SITE:
                continue
            site = m.sensor_objid[s]
            if m.site_bodyid[site] == self.root_body and np.allclose(m.site_quat[site], [1, 0, 0, 0]):
                if kind == mujoco.mjtSensor.mjSENS_FRAMEQUAT and m.sensor_reftype[s] != mujoco.mjtObj.mjOBJ_UNKNOWN:
                    continue
                return int(m.sensor_adr[s])
        return None

    def standing_height(self, joint_pos: np.ndarray) -> float:
        """Root height at which the robot in `joint_pos`, upright, just touches the ground."""
        m, d = self.model, self.data
        d.qpos[:] = m.qpos0
        d.qpos[self.root_q + 3:self.root_q + 7] = (1, 0, 0, 0)
        d.qpos[self.qadr] = joint_pos
        lo, hi = 0.0, 2.0
        for _ in range(40):
            mid = 0.5 * (lo + hi)
            d.qpos[self.root_q + 2] = mid
            mujoco.mj_forward(m, d)
            if any(d.contact[i].dist < 0 and 0 in (m.geom_bodyid[d.contact[i].geom1], m.geom_bodyid[d.contact[i].geom2])
                   for i in range(d.ncon)):  # touching the ground (world body), not itself
                lo = mid
            else:
                hi = mid
        return hi

    # -------------------------------------------------------------- sensing
    def root_quat(self) -> np.ndarray:
        d = self.data
        if self.quat_adr is not None:
            return d.sensordata[self.quat_adr:self.quat_adr + 4].copy()
        return d.qpos[self.root_q + 3:self.root_q + 7].copy()

    def observe(self) -> np.ndarray:
        """The student frame (frame_dim,): gravity and gyro in the pelvis frame, joints rel. default,
        joint velocities; then, for a student trained with it, the last action sent (`last_action`)."""
        d, p = self.data, self.policy
        q = self.root_quat()
        q = q / np.linalg.norm(q)
        gyro = (d.sensordata[self.gyro_adr:self.gyro_adr + 3] if self.gyro_adr is not None
                else d.qvel[self.root_d + 3:self.root_d + 6])
        frame = [quat_rotate_inv(q, GRAVITY), gyro, d.qpos[self.qadr] - p.default_joint_pos, d.qvel[self.dadr]]
        return np.concatenate(frame + ([self.last_action] if p.last_action_in_frame else []))

    def fallen(self) -> bool:
        d = self.data
        if not (np.isfinite(d.qpos).all() and np.isfinite(d.qvel).all()):
            return True
        return bool((d.xpos[self.fall_bodies, 2] < self.fall_height).any())

    # -------------------------------------------------------------- acting
    def _pd_step(self, q_target: np.ndarray, band_target: tuple[np.ndarray, np.ndarray] | None) -> None:
        m, d, p = self.model, self.data, self.policy
        tau = p.kp * (q_target - d.qpos[self.qadr]) - p.kd * d.qvel[self.dadr]
        tau = np.clip(tau, -p.effort_limit, p.effort_limit)
        has = self.act >= 0
        d.ctrl[self.act[has]] = tau[has]
        if not has.all():
            d.qfrc_applied[self.dadr[~has]] = tau[~has]
        d.xfrc_applied[self.root_body] = 0.0
        if band_target is not None:
            pos, quat = band_target
            (kl, kr), (dl, dr) = self.cfg.band_stiffness, self.cfg.band_damping
            rq = d.qpos[self.root_q + 3:self.root_q + 7]
            err = quat_mul(quat, quat_conj(rq))
            err = err if err[0] >= 0 else -err
            s = np.linalg.norm(err[1:])
            axis_angle = err[1:] * (2 * np.arctan2(s, err[0]) / s) if s > 1e-9 else 2 * err[1:]
            omega_world = quat_rotate(rq, d.qvel[self.root_d + 3:self.root_d + 6])
            d.xfrc_applied[self.root_body, :3] = kl * (pos - d.qpos[self.root_q:self.root_q + 3]) \
                - dl * d.qvel[self.root_d:self.root_d + 3]
            d.xfrc_applied[self.root_body, 3:] = kr * axis_angle - dr * omega_world
        mujoco.mj_step(m, d)

    def _stand(self) -> None:
        """The robot at the default pose, upright at the origin facing +x, feet on the ground."""
        p, d = self.policy, self.data
        h = self.standing_height(p.default_joint_pos)
        mujoco.mj_resetData(self.model, d)
        d.qpos[self.root_q:self.root_q + 3] = (0.0, 0.0, h)
        d.qpos[self.root_q + 3:self.root_q + 7] = (1.0, 0.0, 0.0, 0.0)
        d.qpos[self.qadr] = p.default_joint_pos
        mujoco.mj_forward(self.model, d)
        self.last_action = np.zeros(len(p.joint_names))  # as after an env reset: no action sent yet

    def _act(self, frame: np.ndarray, target: np.ndarray, history: np.ndarray, tick: int):
        """(PD targets, next history, code) of the policy's action for the goal or command `target`."""
        p = self.policy
        action, history, code = p(frame, target, history)
        if not np.isfinite(action).all():
            raise DeployError(f"the policy gave a non-finite action at control tick {tick}: {self.model_path} was "
                              f"not stepped with it")
        clip = float(p.meta["action_clip"])
        self.last_action = np.clip(action, -clip, clip)  # the env's last_action: the clipped one
        return p.default_joint_pos + p.action_scale * self.last_action, history, code

    def run(self, on_tick: Callable[[Sim2Sim, int, str], None] | None = None) -> DeployResult:
        """Interpolate, then track the reference or follow the command; `on_tick(self, tick,
        phase)` after each 30 Hz step (viewer, progress)."""
        cfg, p, ref, d = self.cfg, self.policy, self.ref, self.data
        fps = p.meta["control_rate_hz"]
        n_interp = max(1, int(round(cfg.interp_seconds * fps)))
        if ref is None:  # a command: the default pose is the start, 20 s unless told
            steps = max(1, int(round((20.0 if cfg.seconds is None else cfg.seconds) * fps)))
            q_end, tilt, h_end = p.default_joint_pos, np.array([1.0, 0.0, 0.0, 0.0]), None
        else:
            steps = ref.num_frames - 1
            if cfg.seconds is not None:
                steps = max(1, min(steps, int(round(cfg.seconds * fps))))
            q_end, h_end = ref.joint_pos[0], ref.root_pos[0, 2]
            tilt = quat_mul(quat_conj(yaw_quat(ref.root_quat[0])), ref.root_quat[0])  # frame 0 without its heading
        self._stand()
        q_start = d.qpos[self.qadr].copy()
        pos_start = d.qpos[self.root_q:self.root_q + 3].copy()
        yaw0 = yaw_quat(d.qpos[self.root_q + 3:self.root_q + 7])
        pos_end = np.array([pos_start[0], pos_start[1], pos_start[2] if h_end is None else h_end])
        quat_end = quat_mul(yaw0, tilt)
        quat_end = quat_end if np.dot(quat_end, yaw0) >= 0 else -quat_end  # the short way round
        history = np.tile(self.observe(), (p.history_length, 1))
        interp_targets, codes = np.zeros((n_interp, len(p.joint_names))), []
        mjre, mve, achieved, fell_at, tracked, align, xy0, xy_up = [], [], [], None, 0, None, None, None
        for tick in range(n_interp + steps):
            frame = self.observe()
            band = None
            if tick < n_interp:
                alpha = (tick + 1) / n_interp
                q_target = q_start + alpha * (q_end - q_start)
                interp_targets[tick] = q_target
                if cfg.band:
                    quat = (1 - alpha) * yaw0 + alpha * quat_end
                    band = ((1 - alpha) * pos_start + alpha * pos_end, quat / np.linalg.norm(quat))
                history = np.concatenate([history[1:], frame[None]]) if p.history_length else history
            else:
                k = tick - n_interp  # tracking: the robot stands at reference frame k; the goal is frame k + 1
                if k == 0 and ref is not None:  # the reference turned to the robot's heading where tracking starts
                    align = quat_mul(yaw_quat(self.root_quat()), quat_conj(yaw_quat(ref.root_quat[0])))
                if k == 0 and ref is None:  # the command's start: where the distance is measured from
                    xy0 = xy_up = d.qpos[self.root_q:self.root_q + 2].copy()
                target = self.command if ref is None else ref.goal(k + 1, p.default_joint_pos, p.goal_lookahead)
                q_target, history, code = self._act(frame, target, history, tick)
                if code is not None:
                    codes.append(code)
            for _ in range(cfg.decimation):
                self._pd_step(q_target, band)
            if tick >= n_interp:
                k = tick - n_interp
                if ref is None:  # as benchmarks/generation.py: the steps up, not the one that fell
                    if not self.fallen():
                        achieved.append(self.root_velocity_command())
                        xy_up = d.qpos[self.root_q:self.root_q + 2].copy()
                else:
                    mjre.append(float(np.abs(d.qpos[self.qadr] - ref.joint_pos[k + 1]).mean()))
                    v_ref = quat_rotate(align, ref.root_lin_vel[k + 1])
                    mve.append(float(np.linalg.norm(d.qvel[self.root_d:self.root_d + 3] - v_ref)))
                tracked = k + 1
            if on_tick is not None:
                on_tick(self, tick, "interpolate" if tick < n_interp else ("track" if ref is not None else "command"))
            if self.fallen():
                fell_at = tick
                break
        d.xfrc_applied[self.root_body] = 0.0
        ok = fell_at is None
        result = DeployResult(os.path.abspath(self.model_path), ref.name if ref is not None else "command", ok,
                              float(ok), float(np.mean(mjre)) if mjre else float("nan"),
                              float(np.mean(mve)) if mve else float("nan"), tracked, steps, fell_at, interp_targets,
                              codes, list(self.notes))
        if ref is None:
            mean = np.mean(achieved, axis=0) if achieved else np.full(3, np.nan)  # NaN: down at its first step
            moved = xy_up - xy0 if xy0 is not None else np.zeros(2)
            result.command, result.achieved = self.command.tolist(), mean.tolist()
            result.command_error = float(np.linalg.norm(mean - self.command))
            result.distance_m = float(np.linalg.norm(moved))
        return result

    def root_velocity_command(self) -> np.ndarray:
        """What a velocity command sets, measured: the root's forward and leftward speed in its
        heading frame (m/s) and its yaw rate about world z (rad/s)."""
        d = self.data
        q = d.qpos[self.root_q + 3:self.root_q + 7]
        v = quat_rotate_inv(yaw_quat(q), d.qvel[self.root_d:self.root_d + 3])  # a free joint's v: world frame
        omega = quat_rotate(q, d.qvel[self.root_d + 3:self.root_d + 6])  # its angular velocity: body frame
        return np.array([v[0], v[1], omega[2]])


def _outside_trained_ranges(command: np.ndarray, meta: dict) -> list[str]:
    """Notes on the command's components outside the ranges the skill policy was trained on."""
    ranges = meta.get("trained_ranges", {})
    return [f"command {name} {v:g} outside the trained range {ranges[name]}"
            for name, v in zip(policy_format.COMMAND_RANGES, command)
            if name in ranges and not ranges[name][0] <= v <= ranges[name][1]]


def run_viewer_loop(sim: Sim2Sim) -> DeployResult:
    """`Sim2Sim.run` with MuJoCo's passive viewer, paced to real time (needs a display)."""
    from mujoco import viewer

    period = sim.cfg.pd_dt * sim.cfg.decimation
    with viewer.launch_passive(sim.model, sim.data) as v:
        start = time.perf_counter()

        def tick(s, i, phase):
            v.sync()
            wait = start + (i + 1) * period - time.perf_counter()
            if wait > 0:
                time.sleep(wait)

        return sim.run(tick)
