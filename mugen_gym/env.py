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

Step info holds the paper's per-env metrics (``mjre``, ``mve``), the tracking errors, and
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
from mugen_gym.observation_layout import STUDENT_FRAME_DIM, TEACHER_FRAME_DIM, ObservationLayout
from mugen_gym.randomization import DomainRandomizer
from mugen_gym.robot import Robot
from mugen_gym.rotations import axis_angle_to_quat, quat_conj, quat_mul, quat_rotate, quat_rotate_inv, yaw_quat
from mugen_gym.sim import make_sim
from mugen_gym.termination import fallen
from mugen_gym.tracking import REWARD_TERMS, RewardConfig, reward_terms, tracking_errors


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
        self._fk_all = jit(lambda qpos, qvel: self.fk.from_qpos_qvel(qpos, qvel, qa, da))
        self._measure = jit(_measure)
        self._frames = jit(_frames)
        self._goals = jit(_goals)
        self._align_all = jit(align_to)  # the per-step placement of all envs' references

        self.layout = ObservationLayout(self.cfg.teacher_history, self.cfg.student_history)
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
        self._student_hist = torch.zeros(n, self.cfg.student_history + 1, STUDENT_FRAME_DIM, device=dev)
        self._student_noise_hist = torch.zeros_like(self._student_hist)  # the sensor noise in it
        rn = self.cfg.reset_noise
        self._reset_scales = (torch.tensor([rn.pos_xy, rn.pos_xy, rn.pos_z], device=dev),
                              torch.tensor([rn.roll_pitch, rn.roll_pitch, rn.yaw], device=dev))
        self._joint_limits = (torch.as_tensor(self.robot.joint_lower, dtype=torch.float32, device=dev),
                              torch.as_tensor(self.robot.joint_upper, dtype=torch.float32, device=dev))
        self._gen = torch.Generator(device=dev)
        self._dr_gen = torch.Generator(device=dev)  # Tab. domain's per-episode draws, a stream of their own
        self._dr_gen.manual_seed(_domain_seed(self._gen.initial_seed()))
        self._episode_sums = {k: torch.zeros(n, device=dev) for k in ("reward", "mjre", "mve")}
        self._episode_sums.update({f"reward/{k}": torch.zeros(n, device=dev) for k in REWARD_TERMS})
        self._renderer = None
        self._viewer = None
        self.sim_resets_total = torch.zeros((), dtype=torch.long, device=dev)
        self._goal: RefFrames | None = None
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
        ``num_envs`` names: env i at its clip's frame 0); the observations."""
        if seed is not None:
            self._gen.manual_seed(seed)
            self._dr_gen.manual_seed(_domain_seed(seed))
        ids = torch.arange(self.num_envs, device=self.device)
        self._reset_envs(ids, options)
        self._push_history(self._draw_student_noise(), reset_ids=ids, append=False)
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
        self._refresh_state()

        self.episode_length += 1
        self.ref_frame += 1
        self._goal = None
        body, jpos, _ = self._robot_state()
        err, terms, fell = self._measure(body, jpos, ref.body, ref.joint_pos, actions, self.last_action,
                                         self.cfg.reward, self._non_foot, self.cfg.termination_height,
                                         self.cfg.termination_margin)
        reward = torch.stack(list(terms.values())).sum(0)
        self.last_action.copy_(actions)
        deviated = termination.deviated(err, self.cfg.deviation) & ~fell

        terminated = (fell | deviated) & ~blown
        if self.sampler is not None:
            self.sampler.record(self.ref_clip, self.ref_frame, terminated)
        clip_end = self.ref_frame >= self.motion_lib.clip_length[self.ref_clip] - 1
        truncated = (self.episode_length >= self.cfg.max_episode_length) | blown
        if self.cfg.segment_length is None:
            truncated |= clip_end
        truncated &= ~terminated
        done = terminated | truncated
        done_ids = done.nonzero().squeeze(-1)  # read back, as mjlab's and Isaac Lab's resets do
        reward = torch.where(blown, torch.zeros_like(reward), reward)

        self._accumulate({"reward": reward, "mjre": err["joint_rot"], "mve": err["root_vel"],
                          **{f"reward/{k}": v for k, v in terms.items()}}, blown)
        info = {"mjre": err["joint_rot"], "mve": err["root_vel"], "errors": err, "sim_reset": blown,
                "time_outs": truncated, "nonfinite_action": nonfinite}
        causes = {"fell": fell & ~blown, "deviation": deviated & ~blown, "sim_reset": blown,
                  "time_out": truncated & ~blown}
        info["log"] = self._episode_log(done_ids, terminated, deviated, {**causes, "nonfinite_action": nonfinite})

        # segments that ran out continue with a new one where the robot stands (paper Alg. 1)
        if self.cfg.segment_length is not None:
            seg_over = (self.ref_frame >= self.segment_end) & ~done
            seg_ids = seg_over.nonzero().squeeze(-1)  # read back, as mjlab's command resampling does
            if len(seg_ids):
                self._new_segment(seg_ids, align=True)
        noise = self._draw_student_noise()
        if not (self.autoreset and len(done_ids)):
            self._push_history(noise)
            return self.observations(), reward, terminated, truncated, info
        # Gymnasium's SAME_STEP autoreset: the ended envs' last observation goes into the info
        # (`final_obs`), the returned one is their new episode's first
        if self.cfg.final_obs:
            self._push_history(noise)
            info["final_obs"], info["_final_obs"] = self.observations(), done
            self._reset_envs(done_ids)
            self._push_history(noise, reset_ids=done_ids, append=False)
        else:  # the others' state is as it was: one frame of s_t serves both
            self._reset_envs(done_ids)
            self._push_history(noise, reset_ids=done_ids)
        return self.observations(), reward, terminated, truncated, info

    def observations(self) -> dict[str, Tensor]:
        """Current teacher and student observations (N, dim) (history already holds s_t)."""
        body, _, _ = self._robot_state()
        goal = self.reference_goal()
        t_goal, s_goal = self._goals(goal.body, goal.joint_pos, goal.joint_vel, body, self.default_joint_pos)
        teacher = torch.cat([self._teacher_hist.flatten(1), t_goal], -1)
        student = torch.cat([self._student_hist.flatten(1), s_goal], -1)
        return {"teacher": teacher, "student": student}

    def student_noise(self) -> Tensor:
        """The sensor noise inside the student observation's state frames (N, (#HS + 1) * 52):
        the student observation minus it is the noise-free one (the trainer redraws the noise)."""
        return self._student_noise_hist.flatten(1)

    def set_adaptive_sampling(self, active: bool) -> None:
        """New segments start by the adaptive sampler (True) or uniformly (False); its fall
        statistics count either way (a trainer's schedule, e.g. `schedule.adaptive_sampling_from`)."""
        if self.sampler is None:
            raise ValueError("set_adaptive_sampling: this env has no adaptive sampler "
                             "(EnvConfig.adaptive_sampling.enabled is False)")
        self.sampler.active = bool(active)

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

    def _refresh_state(self) -> None:
        """Recompute body states by batched FK of all envs after the sim state changed, after
        resets too: at CPU batch sizes FK costs per call, not per env (profiled at 64 envs:
        ~1.8 ms a call either way), and it is the same, possibly compiled, function every time."""
        self._goal = None
        qpos = self.sim.qpos.to(self.device, torch.float32)
        qvel = self.sim.qvel.to(self.device, torch.float32)
        self._body = self._fk_all(qpos, qvel)
        self._joint_pos, self._joint_vel = qpos[:, self._qpos_adr], qvel[:, self._dof_adr]

    def _reference(self, frame: Tensor, ids: Tensor | slice = slice(None)) -> RefFrames:
        """Reference frames at `frame` of the envs `ids`, placed like their segments."""
        ref = self.motion_lib.frames(self.motion_lib.global_index(self.ref_clip[ids], frame))
        align = self._align_all if isinstance(ids, slice) else align_to  # resets: eager (their sizes vary)
        return RefFrames(align(ref.body, self.align_quat[ids], self.align_offset[ids]), ref.joint_pos,
                         ref.joint_vel)

    def _new_segment(self, ids: Tensor, align: bool) -> None:
        self._goal = None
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
        if options and "clip" in options:  # evaluation: a named clip (or one per env) from its first frame
            clip = options["clip"]
            if isinstance(clip, str):
                self.ref_clip[ids] = self.motion_lib.clip_id(clip)
            else:
                if len(clip) != n:
                    raise ValueError(f"options['clip']: {len(clip)} clip names for {n} envs")
                self.ref_clip[ids] = torch.tensor([self.motion_lib.clip_id(c) for c in clip], device=self.device)
            self.ref_frame[ids] = 0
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

    def _draw_student_noise(self) -> Tensor:
        """This step's sensor noise (Tab. domain) in the student frame's layout, (N, 52)."""
        return obs.student_frame_noise(self.randomizer.noise((self.num_envs, self.num_actions), self._gen,
                                                             self.device))

    def _push_history(self, s_noise: Tensor, reset_ids: Tensor | None = None, append: bool = True) -> None:
        """Append s_t to the teacher and student histories (`append`), and give the envs
        `reset_ids`, just reset, their s_0 throughout."""
        body, jpos, jvel = self._robot_state()
        t_frame, s_frame = self._frames(body, jpos, jvel, self.default_joint_pos, s_noise)
        hists = {"_teacher_hist": t_frame, "_student_hist": s_frame, "_student_noise_hist": s_noise}
        for name, frame in hists.items():
            hist = getattr(self, name)
            if append:
                hist = torch.cat([hist[:, 1:], frame.unsqueeze(1)], 1)
            if reset_ids is not None:
                hist = hist.index_put((reset_ids,), frame[reset_ids].unsqueeze(1).expand(-1, hist.shape[1], -1))
            setattr(self, name, hist)

    def _accumulate(self, values: dict[str, Tensor], exclude: Tensor) -> None:
        for k, v in values.items():
            self._episode_sums[k] += torch.where(exclude, torch.zeros_like(v), v)

    def _episode_log(self, done_ids: Tensor, terminated: Tensor, deviated: Tensor,
                     causes: dict[str, Tensor]) -> dict[str, Tensor]:
        """Scalars (0-d tensors, read by the loggers once per iteration) for `extras["log"]`:
        every step, the number of envs that ended by each cause (``Episode_Termination/<cause>``,
        as mjlab logs them) and the simulator resets; when episodes ended this step (`done_ids`),
        averaged over them, their length, survival, per-step means of the reward, MJRE and MVE,
        and of each reward term (``Episode_Reward/<term>``)."""
        count = lambda mask: mask.sum().float()  # noqa: E731
        self.sim_resets_total += causes["sim_reset"].sum()
        log = {"Episode/sim_resets": count(causes["sim_reset"]),
               "Episode/sim_resets_total": self.sim_resets_total.float(),
               "Episode/nonfinite_actions": count(causes["nonfinite_action"])}
        log.update({f"Episode_Termination/{k}": count(v) for k, v in causes.items() if k != "nonfinite_action"})
        if self.sampler is not None and self.sampler.active:
            log["Episode/sampling_entropy"] = self.sampler.entropy()
        if len(done_ids):
            length = self.episode_length[done_ids].clamp_min(1).float()
            log["Episode/length"] = length.mean()
            log["Episode/survival"] = (~terminated[done_ids]).float().mean()
            log["Episode/deviation_terminations"] = deviated[done_ids].float().mean()
            for k, v in self._episode_sums.items():
                tag = f"Episode_Reward/{k[7:]}" if k.startswith("reward/") else f"Episode/{k}"
                log[tag] = (v[done_ids] / length).mean()
                v[done_ids] = 0.0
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
def _measure(body: BodyState, joint_pos: Tensor, ref: BodyState, ref_joint_pos: Tensor, action: Tensor,
             last_action: Tensor, reward_cfg: RewardConfig, non_foot: Tensor, height: float, margin: float):
    """Tracking errors, the reward's terms and the fall test of s_{t+1} (`fallen`)."""
    err = tracking_errors(body, joint_pos, ref, ref_joint_pos, reward_cfg.anchor_body)
    terms = reward_terms(err, action, last_action, reward_cfg)
    return err, terms, fallen(body, ref, non_foot, height, margin)


def _frames(body: BodyState, joint_pos: Tensor, joint_vel: Tensor, default_joint_pos: Tensor,
            noise: Tensor) -> tuple[Tensor, Tensor]:
    """One teacher and one (noisy) student state frame of s_t."""
    return (obs.teacher_state(body), obs.student_state(joint_pos, joint_vel, body.quat[:, 0], body.ang_vel[:, 0],
                                                       default_joint_pos, noise))


def _goals(goal: BodyState, goal_joint_pos: Tensor, goal_joint_vel: Tensor, body: BodyState,
           default_joint_pos: Tensor) -> tuple[Tensor, Tensor]:
    """The teacher's and the student's goal features of m_{t+1}."""
    return (obs.teacher_goal(goal, body), obs.student_goal(goal_joint_pos, goal_joint_vel, goal, default_joint_pos))
