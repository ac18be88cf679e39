"""`MuGenG1Tracking-v0`: N G1 robots tracking reference motions, as one batched `VectorEnv`.

Per control step (30 Hz, paper Tab. hyper): the action becomes PD targets
``default_pose + action_scale * a`` for MuJoCo's position servos, the physics runs 6
substeps, and the reference advances one frame. Episodes follow the paper's Alg. 1:
reference-state initialization at a random frame of a random segment of ``T_m = 120``
frames (plus reset noise); when the segment runs out a new one is drawn and placed where
the robot stands (heading and ground position); an episode ends when a non-foot link
falls below ``h_0 = 0.2 m`` (terminated; below its reference's height minus 0.1 m where the
reference itself takes the link that low, `fallen`) or after ``T = 1500`` steps (truncated). Domain
randomization follows Tab. domain (`randomization.py`).

Observations (a dict of groups, see `observations.py` for the layouts):

| group | content | size (defaults) |
|---|---|---|
| ``teacher`` | #HT + 1 global state frames, then the goal: next reference frame, robot-relative | (0 + 1) * 361 + 361 |
| ``student`` | #HS + 1 local state frames (with sensor noise), then the local goal | (5 + 1) * 52 + 55 |

With ``student_last_action`` (not in the paper) each student frame also holds the action that led
to it: (5 + 1) * (52 + 23) + 55. With ``student_goal_lookahead`` (not in the paper either) the
student's goal also holds later reference frames, 55 values each.

Step info holds the paper's per-env metrics (``mjre``, ``mve``; ``mve_heading`` the heading-frame
MVE, `tracking.tracking_errors`), the tracking errors, and
``sim_reset`` (envs reset after a simulator blow-up). Autoreset is Gymnasium's SAME_STEP: an
env that ends is reset inside the same `step`, which returns its new first observation and
puts the last one in ``info["final_obs"]`` (mask ``_final_obs``); the torch-level API (`step_tensors`,
`sim_state`, `reference_goal`, `student_noise`) gives the trainer raw states without numpy copies.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import torch
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space
from torch import Tensor

from mugen_gym import observations as obs
from mugen_gym import termination
from mugen_gym.env_config import EnvConfig
from mugen_gym.kinematics import BodyState, ForwardKinematics
from mugen_gym.motion.library import MotionLibrary, RefFrames, align_to
from mugen_gym.motion.sampling import AdaptiveSampler
from mugen_gym.observation_layout import TEACHER_FRAME_DIM, ObservationLayout
from mugen_gym.randomization import DomainRandomizer
from mugen_gym.robot import Robot
from mugen_gym.rotations import axis_angle_to_quat, quat_conj, quat_mul, quat_rotate, quat_rotate_inv, yaw_quat
from mugen_gym.sim import make_sim
from mugen_gym.termination import fallen
from mugen_gym.tracking import REWARD_TERMS, reward_terms, tracking_errors


class MuGenG1TrackingVecEnv(VectorEnv):
    """The batched tracking env (see the module docstring)."""

    metadata = {"render_modes": ["rgb_array", "human"], "render_fps": 30,
                "autoreset_mode": AutoresetMode.SAME_STEP}

    def __init__(self, num_envs: int = 1, task: str = "g1_walk", cfg: EnvConfig | dict | None = None,
                 motion_lib: MotionLibrary | None = None, robot: Robot | None = None,
                 render_mode: str | None = None, device: str = "cpu", motion_dir: str | None = None,
                 autoreset: bool = True):
        from mugen_gym.tasks import get_task

        self.cfg = cfg if isinstance(cfg, EnvConfig) else EnvConfig.from_dict(cfg)
        self.cfg.validate()
        if not isinstance(num_envs, int) or num_envs < 1:
            raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
        self.num_envs = num_envs
        self.device = torch.device(device)
        self.render_mode = render_mode
        self.autoreset = autoreset  # False: done envs wait for reset() (the single-env wrapper)
        self.robot = robot or Robot.default()
        self.task = task
        self.motion_lib = motion_lib or get_task(task).build_library(self.robot, motion_dir=motion_dir, device=device)
        if abs(self.motion_lib.dt - self.cfg.control_dt) > 1e-9:
            raise ValueError(f"motion library at {self.motion_lib.fps} fps, control at {1 / self.cfg.control_dt} Hz")
        self.sampler = (AdaptiveSampler(self.cfg.adaptive_sampling, self.motion_lib.clip_length, self.motion_lib.fps)
                        if self.cfg.adaptive_sampling.enabled else None)
        self.sim = make_sim(self.robot.model, num_envs, self.cfg, self.device)
        self.randomizer = DomainRandomizer(self.cfg.randomization, self.sim.base_model, self.robot, num_envs,
                                           self.device)
        self.fk = ForwardKinematics(self.robot, device=self.device)
        t = lambda a: torch.as_tensor(np.asarray(a), dtype=torch.float32, device=self.device)  # noqa: E731
        self.default_joint_pos = t(self.robot.default_joint_pos)
        self.action_scale = t(self.robot.action_scale)
        self._qpos_adr, self._dof_adr = self.robot.qpos_adr, self.robot.dof_adr
        self._actuator_ids = torch.as_tensor(self.robot.actuator_ids, device=self.device)
        self._default_qpos = torch.as_tensor(self.robot.default_qpos, dtype=torch.float32, device=self.device)
        self._non_foot = torch.as_tensor(self.robot.non_foot_body_idx, device=self.device)
        jit = (lambda f: torch.compile(f, dynamic=False)) if self.cfg.compile else (lambda f: f)
        # index tensors made here, outside any inference mode: a compiled FK first called inside
        # the trainer's inference mode must not convert numpy indices there
        qa = torch.as_tensor(self._qpos_adr, dtype=torch.long, device=self.device)
        da = torch.as_tensor(self._dof_adr, dtype=torch.long, device=self.device)
        fk, c, non_foot = self.fk, self.cfg, self._non_foot
        state_of = lambda qpos, qvel: (fk.from_qpos_qvel(qpos, qvel, qa, da), qpos[:, qa], qvel[:, da])  # noqa: E731
        # a control step's tensor work is three calls (fewer calls: a compiled call costs ~0.1-0.3 ms
        # at 64 envs on the CPU whatever its size): `_sense` after the physics, `_state_of` after
        # resets, `_observe` for the next observations
        self._state_of = jit(state_of)
        self._sense = jit(lambda qpos, qvel, ref, action, last_action, blown, nonfinite, episode_length, frames_left:
                          _sense(state_of(qpos, qvel), ref, action, last_action, blown, nonfinite,
                                 episode_length >= c.max_episode_length, frames_left <= 0, c, non_foot))
        self._observe = jit(_observe)
        self._goals = jit(_goals)
        self._later_goals = jit(obs.student_goal)

        self.layout = ObservationLayout.of_env(self.cfg)
        self._lookahead = torch.tensor(self.layout.student_goal_lookahead, dtype=torch.long, device=self.device)
        self.teacher_dim, self.student_dim = self.layout.teacher_dim, self.layout.student_dim
        self.num_actions = self.robot.num_joints
        self.single_observation_space = gym.spaces.Dict({
            "teacher": gym.spaces.Box(-np.inf, np.inf, (self.teacher_dim,), np.float32),
            "student": gym.spaces.Box(-np.inf, np.inf, (self.student_dim,), np.float32)})
        lim = self.cfg.action_clip
        self.single_action_space = gym.spaces.Box(-lim, lim, (self.num_actions,), np.float32)
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)

        n, dev = num_envs, self.device
        self.episode_length = torch.zeros(n, dtype=torch.long, device=dev)
        self.ref_clip = torch.zeros(n, dtype=torch.long, device=dev)
        self.ref_frame = torch.zeros(n, dtype=torch.long, device=dev)  # frame in clip matching s_t
        self.segment_end = torch.zeros(n, dtype=torch.long, device=dev)  # last frame of the segment
        self.align_quat = torch.zeros(n, 4, device=dev)
        self.align_quat[:, 0] = 1.0
        self.align_offset = torch.zeros(n, 3, device=dev)
        self.last_action = torch.zeros(n, self.num_actions, device=dev)
        self._teacher_hist = torch.zeros(n, self.cfg.teacher_history + 1, TEACHER_FRAME_DIM, device=dev)
        self._student_hist = torch.zeros(n, self.cfg.student_history + 1, self.layout.student_frame_dim, device=dev)
        self._student_noise_hist = torch.zeros_like(self._student_hist)  # the sensor noise in it
        rn = self.cfg.reset_noise
        self._reset_scales = (torch.tensor([rn.pos_xy, rn.pos_xy, rn.pos_z], device=dev),
                              torch.tensor([rn.roll_pitch, rn.roll_pitch, rn.yaw], device=dev))
        self._joint_limits = (torch.as_tensor(self.robot.joint_lower, dtype=torch.float32, device=dev),
                              torch.as_tensor(self.robot.joint_upper, dtype=torch.float32, device=dev))
        self._gen = torch.Generator(device=dev)
        self._dr_gen = torch.Generator(device=dev)  # Tab. domain's per-episode draws, a stream of their own
        self._dr_gen.manual_seed(_domain_seed(self._gen.initial_seed()))
        self._episode_sums = torch.zeros(len(_EPISODE_TAGS), n, device=dev)  # rows: _EPISODE_TAGS
        self._renderer = None
        self._viewer = None
        self.sim_resets_total = torch.zeros((), dtype=torch.long, device=dev)
        self._goal: RefFrames | None = None  # m_{t+1} placed in the world, computed once per state
        self._goal_obs: tuple[Tensor, Tensor] | None = None  # its teacher and student goal features
        self._refresh_state()

    # ------------------------------------------------------------ gymnasium API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        return self._numpy_obs(self.reset_tensors(seed=seed, options=options)), {}

    def step(self, actions):
        """numpy in, numpy out. The info follows Gymnasium's vector convention: every key ``k``
        with a mask ``_k`` (the envs it holds values for); under autoreset the envs that ended
        give ``final_obs`` (an object array of per-env observation dicts, None elsewhere) and
        ``final_info`` (their last step's info), masked by ``_final_obs`` / ``_final_info``."""
        o, r, term, trunc, info = self.step_tensors(torch.as_tensor(np.asarray(actions), dtype=torch.float32,
                                                                    device=self.device))
        every = np.ones(self.num_envs, dtype=bool)
        final_obs, ended = info.pop("final_obs", None), info.pop("_final_obs", None)
        info = _numpy_info({k: v for k, v in info.items() if k != "log"}, every)
        if final_obs is not None:
            ended = ended.cpu().numpy()
            final = self._numpy_obs(final_obs)
            info["final_obs"] = np.full(self.num_envs, None, dtype=object)
            for i in np.flatnonzero(ended):
                info["final_obs"][i] = {k: v[i] for k, v in final.items()}
            info["_final_obs"] = ended
            info["final_info"] = _numpy_info({k: v for k, v in info.items() if not k.startswith(("_", "final"))},
                                             ended)
            info["_final_info"] = ended
        return self._numpy_obs(o), r.cpu().numpy(), term.cpu().numpy(), trunc.cpu().numpy(), info

    def render(self):
        from mugen_gym.render import render_env

        return render_env(self)

    def close(self, **kwargs):
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        if self._viewer is not None:
            self._viewer.close()
            self._viewer = None
        self.sim.close()

    # ------------------------------------------------------------ torch API
    def reset_tensors(self, seed: int | None = None, options: dict | None = None) -> dict[str, Tensor]:
        """Reset every env (``options={"clip": name}``: all at that clip's frame 0; a list of
        ``num_envs`` names: env i at its clip's frame 0; with ``"frame"``, an int or one per env,
        at that frame instead); the observations."""
        if seed is not None:
            self._gen.manual_seed(seed)
            self._dr_gen.manual_seed(_domain_seed(seed))
        ids = torch.arange(self.num_envs, device=self.device)
        self._reset_envs(ids, options)
        # every env's history is s_0 throughout (appending first changes nothing: one compiled variant)
        self._push_history(self._draw_student_noise(), reset=torch.ones_like(self.episode_length, dtype=torch.bool))
        return self.observations()

    def step_tensors(self, actions: Tensor):
        """One control step for all envs on tensors: (obs dict, reward, terminated, truncated, info)."""
        if actions.shape != (self.num_envs, self.num_actions):
            raise ValueError(f"actions must have shape ({self.num_envs}, {self.num_actions}), "
                             f"got {tuple(actions.shape)}")
        # a non-finite action is never sent to the simulator: that env holds its default pose
        # this step, and it is reported per env (info["nonfinite_action"], Episode/nonfinite_actions)
        nonfinite = ~torch.isfinite(actions).all(-1)
        actions = torch.where(nonfinite[:, None], torch.zeros_like(actions), actions)
        actions = actions.clamp(-self.cfg.action_clip, self.cfg.action_clip)
        targets = self.default_joint_pos + self.action_scale * actions
        ctrl = torch.zeros((self.num_envs, self.sim.nu), device=self.device)
        ctrl[:, self._actuator_ids] = targets
        ref = self.reference_goal()  # m_{t+1}, the goal of this step's observations: s_{t+1} is measured on it
        blown = self.sim.step(ctrl).to(self.device)

        self.episode_length += 1
        self.ref_frame += 1
        qpos, qvel = self._sim_qpos_qvel()
        frames_left = self.motion_lib.clip_length[self.ref_clip] - 1 - self.ref_frame
        state, s = self._sense(qpos, qvel, ref, actions, self.last_action, blown, nonfinite, self.episode_length,
                               frames_left)
        self._set_state(*state)
        self.last_action.copy_(actions)
        terminated, truncated = s["terminated"], s["truncated"]
        if self.sampler is not None:
            self.sampler.record(self.ref_clip, self.ref_frame, terminated, self.episode_length)
        done = terminated | truncated
        done_ids = done.nonzero().squeeze(-1)  # read back, as mjlab's and Isaac Lab's resets do
        self._episode_sums += s["episode_values"]
        err = s["errors"]
        info = {"mjre": err["joint_rot"], "mve": err["root_vel"], "mve_heading": err["root_vel_heading"],
                "errors": err, "sim_reset": blown,
                "time_outs": truncated, "nonfinite_action": nonfinite,
                "log": self._episode_log(done_ids, terminated, s["deviated"], s["cause_counts"])}
        reward = s["reward"]

        # segments that ran out continue with a new one where the robot stands (paper Alg. 1)
        if self.cfg.segment_length is not None:
            seg_over = (self.ref_frame >= self.segment_end) & ~done
            seg_ids = seg_over.nonzero().squeeze(-1)  # read back, as mjlab's command resampling does
            if len(seg_ids):
                self._new_segment(seg_ids, align=True)
        noise, kept = self._draw_student_noise(), torch.zeros_like(done)
        if not (self.autoreset and len(done_ids)):
            self._push_history(noise, reset=kept)
            return self.observations(), reward, terminated, truncated, info
        # Gymnasium's SAME_STEP autoreset: the ended envs' last observation goes into the info
        # (`final_obs`), the returned one is their new episode's first
        if self.cfg.final_obs:
            self._push_history(noise, reset=kept)
            info["final_obs"], info["_final_obs"] = self.observations(), done
            self._reset_envs(done_ids)
            self._push_history(noise, reset=done, append=False)
        else:  # the others' state is as it was: one frame of s_t serves both
            self._reset_envs(done_ids)
            self._push_history(noise, reset=done)
        return self.observations(), reward, terminated, truncated, info

    def observations(self) -> dict[str, Tensor]:
        """Current teacher and student observations (N, dim) (history already holds s_t)."""
        if self._goal_obs is None:
            goal, (body, _, _) = self.reference_goal(), self._robot_state()
            self._goal_obs = self._with_lookahead(self._goals(goal.body, goal.joint_pos, goal.joint_vel, body,
                                                              self.default_joint_pos))
        t_goal, s_goal = self._goal_obs
        teacher = torch.cat([self._teacher_hist.flatten(1), t_goal], -1)
        student = torch.cat([self._student_hist.flatten(1), s_goal], -1)
        return {"teacher": teacher, "student": student}

    def student_noise(self) -> Tensor:
        """The sensor noise inside the student observation's state frames (N, (#HS + 1) * frame dim):
        the student observation minus it is the noise-free one (the trainer redraws the noise)."""
        return self._student_noise_hist.flatten(1)

    def set_adaptive_sampling(self, active: bool) -> None:
        """New segments start by the adaptive sampler (True) or uniformly (False); its fall
        statistics count either way (a trainer's schedule, e.g. `schedule.adaptive_sampling_from`)."""
        if self.sampler is None:
            raise ValueError("set_adaptive_sampling: this env has no adaptive sampler "
                             "(EnvConfig.adaptive_sampling.enabled is False)")
        self.sampler.active = bool(active)

    def sampler_state(self) -> dict | None:
        """The adaptive sampler's fall statistics, for a trainer's checkpoint (None: no sampler)."""
        return None if self.sampler is None else self.sampler.state_dict()

    def load_sampler_state(self, state: dict | None) -> str | None:
        """Restore `sampler_state`'s statistics; a line saying why not when they cannot be (none
        saved, no sampler here, another motion library, rates asked of counts alone), else None."""
        if self.sampler is None or state is None:
            return None if self.sampler is None else "no adaptive-sampling statistics saved: they start afresh"
        try:
            return self.sampler.load_state_dict(state)
        except ValueError as e:
            return f"adaptive-sampling statistics not restored ({e}): they start afresh"

    def sim_state(self) -> dict[str, Tensor]:
        """Raw state s_t of every env: world-frame body states and joint positions / velocities."""
        body, jpos, jvel = self._robot_state()
        return {"pos": body.pos, "quat": body.quat, "lin_vel": body.lin_vel, "ang_vel": body.ang_vel,
                "joint_pos": jpos, "joint_vel": jvel}

    def reference_goal(self) -> RefFrames:
        """The reference's next frame m_{t+1}, placed in the world like the robot's segment
        (computed once per env state: the observations and the trainer both ask for it)."""
        if self._goal is None:
            self._goal = self._reference(self.ref_frame + 1)
        return self._goal

    # ------------------------------------------------------------ internals
    def _robot_state(self) -> tuple[BodyState, Tensor, Tensor]:
        """Body states and joint states of s_t (kept up to date by `_refresh_state`)."""
        return self._body, self._joint_pos, self._joint_vel

    def _sim_qpos_qvel(self) -> tuple[Tensor, Tensor]:
        return self.sim.qpos.to(self.device, torch.float32), self.sim.qvel.to(self.device, torch.float32)

    def _set_state(self, body: BodyState, joint_pos: Tensor, joint_vel: Tensor) -> None:
        """s_t changed: its body and joint states, and no goal computed for it yet."""
        self._body, self._joint_pos, self._joint_vel = body, joint_pos, joint_vel
        self._forget_goal()

    def _forget_goal(self) -> None:
        self._goal, self._goal_obs = None, None

    def _refresh_state(self) -> None:
        """Recompute body states by batched FK of all envs after the sim state changed, after
        resets too: at CPU batch sizes FK costs per call, not per env (profiled at 64 envs:
        ~1.8 ms a call either way), and it is the same, possibly compiled, function every time."""
        self._set_state(*self._state_of(*self._sim_qpos_qvel()))

    def _reference(self, frame: Tensor, ids: Tensor | slice = slice(None)) -> RefFrames:
        """Reference frames at `frame` of the envs `ids`, placed like their segments."""
        ref = self.motion_lib.frames(self.motion_lib.global_index(self.ref_clip[ids], frame))
        return RefFrames(align_to(ref.body, self.align_quat[ids], self.align_offset[ids]), ref.joint_pos,
                         ref.joint_vel)

    def _new_segment(self, ids: Tensor, align: bool) -> None:
        self._forget_goal()
        lib = self.motion_lib
        if self.sampler is not None and self.sampler.active:
            clip, start = self.sampler.sample(len(ids), self._gen)
        else:
            clip, start = lib.sample_segments(len(ids), self.cfg.segment_length, self._gen)
        self.ref_clip[ids], self.ref_frame[ids] = clip, start
        length = lib.clip_length[clip]
        seg = length - 1 if self.cfg.segment_length is None else torch.minimum(start + self.cfg.segment_length,
                                                                                 length - 1)
        self.segment_end[ids] = seg
        if not align:
            self.align_quat[ids] = 0.0
            self.align_quat[ids, 0] = 1.0
            self.align_offset[ids] = 0.0
            return
        ref0 = lib.frames(lib.global_index(clip, start)).body
        root = self.sim.qpos[ids.to(self.sim.qpos.device), 0:7].to(self.device, torch.float32)
        robot_pos, robot_quat = root[:, 0:3], root[:, 3:7]
        q = quat_mul(yaw_quat(robot_quat), quat_conj(yaw_quat(ref0.quat[:, 0])))
        off = robot_pos - quat_rotate(q, ref0.pos[:, 0])
        off[:, 2] = 0.0
        self.align_quat[ids], self.align_offset[ids] = q, off

    def _reset_envs(self, ids: Tensor, options: dict | None = None) -> None:
        """Reference-state initialization (paper Alg. 1) with reset noise and new randomization."""
        n = len(ids)
        self._new_segment(ids, align=False)
        if options and "frame" in options and "clip" not in options:
            raise ValueError("options['frame'] needs options['clip'] (the clips whose frames they are)")
        if options and "clip" in options:  # evaluation: a named clip (or one per env) from its first frame
            clip = options["clip"]
            if isinstance(clip, str):
                self.ref_clip[ids] = self.motion_lib.clip_id(clip)
            else:
                if len(clip) != n:
                    raise ValueError(f"options['clip']: {len(clip)} clip names for {n} envs")
                self.ref_clip[ids] = torch.tensor([self.motion_lib.clip_id(c) for c in clip], device=self.device)
            self.ref_frame[ids] = self._start_frames(options.get("frame", 0), self.ref_clip[ids])
            self.segment_end[ids] = self.motion_lib.clip_length[self.ref_clip[ids]] - 1
        ref = self._reference(self.ref_frame[ids], ids)
        rn = self.cfg.reset_noise
        u = lambda *shape: (torch.rand(*shape, generator=self._gen, device=self.device) * 2 - 1) * rn.scale  # noqa
        pos_scale, rot_scale = self._reset_scales  # on the device since __init__: no copy per reset
        root_pos = ref.body.pos[:, 0] + u(n, 3) * pos_scale
        rot = axis_angle_to_quat(u(n, 3) * rot_scale)
        root_quat = quat_mul(rot, ref.body.quat[:, 0])
        jpos = torch.clamp(ref.joint_pos + u(n, self.num_actions) * rn.joints, *self._joint_limits)
        qpos = self._default_qpos.repeat(n, 1)
        qvel = torch.zeros((n, self.sim.nv), device=self.device)
        qpos[:, 0:3], qpos[:, 3:7] = root_pos, root_quat
        qpos[:, self._qpos_adr] = jpos
        qvel[:, 0:3] = ref.body.lin_vel[:, 0]
        qvel[:, 3:6] = quat_rotate_inv(root_quat, ref.body.ang_vel[:, 0])
        qvel[:, self._dof_adr] = ref.joint_vel
        self.sim.set_state(ids, qpos, qvel)
        self._refresh_state()
        self.randomizer.randomize(self.sim, ids, self._dr_gen)
        self.episode_length[ids] = 0
        self.last_action[ids] = 0.0

    def _start_frames(self, frame, clips: Tensor) -> Tensor:
        """``options["frame"]`` (an int, or one per env) as start frames of `clips`; ValueError
        unless each leaves a step of its clip."""
        frames = torch.as_tensor(frame, dtype=torch.long, device=self.device)
        if frames.dim() > 1 or (frames.dim() == 1 and len(frames) != len(clips)):
            raise ValueError(f"options['frame']: {tuple(frames.shape)} frames for {len(clips)} envs")
        frames = frames.expand(len(clips))
        last = self.motion_lib.clip_length[clips] - 2
        bad = (frames < 0) | (frames > last)
        if bad.any():
            i = int(bad.nonzero()[0])
            raise ValueError(f"options['frame']: frame {int(frames[i])} of clip "
                             f"{self.motion_lib.names[int(clips[i])]!r}, expected 0..{int(last[i])}")
        return frames

    def _draw_student_noise(self) -> Tensor:
        """This step's sensor noise (Tab. domain) in the student frame's layout, (N, 52 [+ 23])."""
        return obs.student_frame_noise(self.randomizer.noise((self.num_envs, self.num_actions), self._gen,
                                                             self.device), self.cfg.student_last_action)

    def _push_history(self, s_noise: Tensor, reset: Tensor, append: bool = True) -> None:
        """Append s_t to the teacher and student histories (`append`), and give the envs of the
        mask `reset`, just reset, their s_0 throughout; the goal m_{t+1} and its features are
        computed in the same call (`_observe`)."""
        body, jpos, jvel = self._robot_state()
        ref = self.motion_lib.frames(self.motion_lib.global_index(self.ref_clip, self.ref_frame + 1))
        hists = (self._teacher_hist, self._student_hist, self._student_noise_hist)
        last_action = self.last_action if self.cfg.student_last_action else None
        goal, hists, goal_obs = self._observe(body, jpos, jvel, self.default_joint_pos, s_noise, ref,
                                              self.align_quat, self.align_offset, hists, reset, append, last_action)
        self._goal_obs = self._with_lookahead(goal_obs)
        self._teacher_hist, self._student_hist, self._student_noise_hist = hists
        self._goal = RefFrames(goal, ref.joint_pos, ref.joint_vel)

    def _with_lookahead(self, goal_obs: tuple[Tensor, Tensor]) -> tuple[Tensor, Tensor]:
        """The teacher's and student's goal features of m_{t+1} with the student's look-ahead frames
        m_{t+1+k} appended (`EnvConfig.student_goal_lookahead`; clamped to the clip's last frame, as
        m_{t+1} is). Their features are local to the reference's own pelvis, so the segment's
        placement (a yaw turn and a shift) changes none of them and the library's frames serve as
        they are. Near a training segment's end they show the clip going on, as a whole clip
        (evaluation, mugen-deploy) does, where the env then draws a new segment (Alg. 1): at the
        switch the goal jumps, as m_{t+1} does."""
        if not len(self._lookahead):
            return goal_obs
        lib = self.motion_lib
        later = lib.frames(lib.global_index(self.ref_clip[:, None], self.ref_frame[:, None] + 1 + self._lookahead))
        s_later = self._later_goals(later.joint_pos, later.joint_vel, later.body, self.default_joint_pos)
        return goal_obs[0], torch.cat([goal_obs[1], s_later.flatten(1)], -1)

    def _episode_log(self, done_ids: Tensor, terminated: Tensor, deviated: Tensor,
                     cause_counts: Tensor) -> dict[str, Tensor]:
        """Scalars (0-d tensors, read by the loggers once per iteration) for `extras["log"]`:
        every step, the number of envs that ended by each cause (``Episode_Termination/<cause>``,
        as mjlab logs them; `cause_counts` in `_CAUSES` order) and the simulator resets; when
        episodes ended this step (`done_ids`), averaged over them, their length, survival, per-step
        means of the reward, MJRE and MVE, and of each reward term (``Episode_Reward/<term>``)."""
        counts = dict(zip(_CAUSES, cause_counts.unbind()))
        self.sim_resets_total += counts["sim_reset"].long()
        log = {"Episode/sim_resets": counts["sim_reset"], "Episode/sim_resets_total": self.sim_resets_total.float(),
               "Episode/nonfinite_actions": counts["nonfinite_action"]}
        log.update({f"Episode_Termination/{k}": v for k, v in counts.items() if k != "nonfinite_action"})
        if self.sampler is not None and self.sampler.active:
            log["Episode/sampling_entropy"] = self.sampler.entropy()
        if len(done_ids):
            length = self.episode_length[done_ids].clamp_min(1).float()
            log["Episode/length"] = length.mean()
            log["Episode/survival"] = (~terminated[done_ids]).float().mean()
            log["Episode/deviation_terminations"] = deviated[done_ids].float().mean()
            log["Episode/falls_at_start"] = (terminated[done_ids] & (length < _START_FALL_STEPS)).float().mean()
            log.update(zip(_EPISODE_TAGS, (self._episode_sums[:, done_ids] / length).mean(-1).unbind()))
            self._episode_sums[:, done_ids] = 0.0
        return log

    @staticmethod
    def _numpy_obs(o: dict[str, Tensor]) -> dict[str, np.ndarray]:
        return {k: v.cpu().numpy() for k, v in o.items()}


def _domain_seed(seed: int) -> int:
    """The seed of the domain-randomization stream for an env seeded `seed`: another number, so
    that its draws are not the reset noise's (both are torch generators)."""
    return (seed ^ 0x9E3779B97F4A7C15) & (2**63 - 1)


def _numpy_info(info: dict, mask: np.ndarray) -> dict:
    """`info` with tensors as numpy arrays (nested dicts too) and a ``_key`` mask for each key."""
    out = {}
    for k, v in info.items():
        if isinstance(v, dict):
            v = _numpy_info(v, mask)
        elif isinstance(v, Tensor):
            v = v.cpu().numpy()
        out[k], out[f"_{k}"] = v, mask.copy()
    return out


# ---------------------------------------------------------------- per-step tensor work
# Pure functions of tensors, so that `EnvConfig.compile` can hand them to torch.compile.

#: episode-end causes, in the order of `_sense`'s ``cause_counts``
_CAUSES = ("fell", "deviation", "sim_reset", "time_out", "nonfinite_action")
#: an episode terminated before this many control steps fell from its start state (``Episode/falls_at_start``:
#: an unrecoverable start, e.g. an infeasible reference frame; `AdaptiveSampling.min_steps_up` can leave them out)
_START_FALL_STEPS = 10
#: the per-step values summed over an episode (rows of `_sense`'s ``episode_values``), by their log tags
_EPISODE_TAGS = ("Episode/reward", "Episode/mjre", "Episode/mve", *(f"Episode_Reward/{k}" for k in REWARD_TERMS))


def _sense(state: tuple[BodyState, Tensor, Tensor], ref: RefFrames, action: Tensor, last_action: Tensor,
           blown: Tensor, nonfinite: Tensor, time_up: Tensor, clip_end: Tensor, cfg: EnvConfig, non_foot: Tensor):
    """Everything a control step measures on s_{t+1} = `state` (body states, joint positions and
    velocities) against m_{t+1} = `ref`: tracking errors, the reward and its terms, the episode's
    end (terminated: fallen or deviated; truncated: time up, a simulator blow-up, or the clip's
    end without segments), the per-step values summed over episodes and the per-cause counts.
    An env that blew up (`blown`) gets no reward and counts as a sim reset only."""
    body, joint_pos, _ = state
    err = tracking_errors(body, joint_pos, ref.body, ref.joint_pos, cfg.reward.anchor_body)
    fell = fallen(body, ref.body, non_foot, cfg.termination_height, cfg.termination_margin)
    deviated = termination.deviated(err, cfg.deviation) & ~fell
    terminated = (fell | deviated) & ~blown
    terms = reward_terms(err, action, last_action, terminated, cfg.reward)
    truncated = time_up | blown
    if cfg.segment_length is None:
        truncated = truncated | clip_end
    truncated = truncated & ~terminated
    reward = torch.where(blown, 0.0, torch.stack([terms[k] for k in REWARD_TERMS]).sum(0))
    values = torch.stack([reward, err["joint_rot"], err["root_vel"], *(terms[k] for k in REWARD_TERMS)])
    causes = torch.stack([fell & ~blown, deviated & ~blown, blown, truncated & ~blown, nonfinite])
    return state, {"errors": err, "reward": reward, "terminated": terminated, "truncated": truncated,
                   "deviated": deviated, "episode_values": torch.where(blown, 0.0, values),
                   "cause_counts": causes.sum(-1).float()}


def _observe(body: BodyState, joint_pos: Tensor, joint_vel: Tensor, default_joint_pos: Tensor, noise: Tensor,
             ref: RefFrames, align_quat: Tensor, align_offset: Tensor, hists: tuple[Tensor, Tensor, Tensor],
             reset: Tensor, append: bool, last_action: Tensor | None = None):
    """The teacher's and the (noisy) student's state frames of s_t pushed into their histories
    (`hists`: teacher, student, the student's noise; `append`: shift them by one frame; envs of
    the mask `reset` get s_t throughout), the reference's next frame m_{t+1} placed like the
    segments (`align_to`), and its teacher and student goal features. `last_action`: the action
    that led to s_t, in the student's frame (`EnvConfig.student_last_action`)."""
    goal = align_to(ref.body, align_quat, align_offset)
    t_frame = obs.teacher_state(body)
    s_frame = obs.student_state(joint_pos, joint_vel, body.quat[:, 0], body.ang_vel[:, 0], default_joint_pos, noise,
                                last_action)
    new = []
    for hist, frame in zip(hists, (t_frame, s_frame, noise)):
        frame = frame.unsqueeze(1)
        if append:
            hist = torch.cat([hist[:, 1:], frame], 1)
        new.append(torch.where(reset[:, None, None], frame, hist))
    return goal, tuple(new), _goals(goal, ref.joint_pos, ref.joint_vel, body, default_joint_pos)


def _goals(goal: BodyState, goal_joint_pos: Tensor, goal_joint_vel: Tensor, body: BodyState,
           default_joint_pos: Tensor) -> tuple[Tensor, Tensor]:
    """The teacher's and the student's goal features of m_{t+1}."""
    return (obs.teacher_goal(goal, body), obs.student_goal(goal_joint_pos, goal_joint_vel, goal, default_joint_pos))
