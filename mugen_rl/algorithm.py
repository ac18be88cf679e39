"""The MuGen algorithm: the updates of the world model, teacher, student and code prior.

One job: given minibatches of replayed clips, update the modules (paper Alg. 2), and say
which stage of the schedule an iteration is in (Sec. "Training Schedule", Alg. 1). The
runner (`mugen_rl.runner`) collects data, samples clips and logs.

Records in a clip (keys of `mugen_rl.buffer.ReplayBuffer` batches, shapes (B, L, ...)):
``state.{pos,quat,lin_vel,ang_vel}`` s_t, ``ref.*`` the reference m_{t+1} seen at t,
``action`` a_t (applied in the env), ``obs.teacher`` o^T_t, ``obs.student`` o^S_t. The
next state of record t is record t+1's state (clips never cross an episode boundary). From the
distillation stage on (or with no teacher updates configured), the teacher does not move and its
Eq. 4 targets ``target.*`` (`teacher_targets`) may come with the records instead of being
recomputed per update.

The bottleneck is a config choice ("vq": MuGen; "vae" / "none": the paper's VAE and MLP
baselines), everything else is shared.

In a distributed run (`mugen_rl.distributed`: a process group of several ranks when `MuGen` is
built) every optimizer step averages its gradients over the ranks, the codebook its EMA
statistics, and `broadcast_parameters` / `initialize` give every rank rank 0's networks.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

import torch
from torch import Tensor, nn

from mugen_gym.env_config import EnvConfig
from mugen_gym.kinematics import BodyState, ForwardKinematics
from mugen_gym.observation_layout import NUM_JOINTS, TEACHER_FRAME, TEACHER_FRAME_DIM, ObservationLayout, slices
from mugen_gym.observations import student_frame_noise, student_state, teacher_goal, teacher_state
from mugen_gym.randomization import observation_noise
from mugen_gym.robot import Robot
from mugen_rl import distributed
from mugen_rl.networks import EstimatingPolicy, LatentPolicy, PriorEncoder, VectorQuantizer
from mugen_rl.state import state_l1
from mugen_rl.world_model import WorldModel

STAGES = ("pretrain", "warmup", "distill", "post")
#: stages in which the codebook is frozen (Sec. "Skill Embeddings") and the teacher not updated
FROZEN_TEACHER_STAGES = ("distill", "post")


def stage_of(it: int, milestones) -> str:
    """Stage of iteration `it` (Sec. "Training Schedule"): pretrain it < ms1; warmup
    ms1 <= it < ms2; distill ms2 <= it < ms3; post it >= ms3."""
    ms1, ms2, ms3 = milestones
    if it < ms1:
        return "pretrain"
    if it < ms2:
        return "warmup"
    if it < ms3:
        return "distill"
    return "post"


def teacher_probability(it: int, milestones, smooth_transition: bool = True) -> float:
    """P(teacher acts) at iteration `it` (Alg. 1, TakeOver): 1 before ms2, then linearly
    1 - (it - ms2) / (ms3 - ms2) down to 0 at ms3; without the smooth transition (the
    paper's ablation) it drops to 0 at ms2."""
    _, ms2, ms3 = milestones
    if it < ms2:
        return 1.0
    if it >= ms3 or not smooth_transition:
        return 0.0
    return 1.0 - (it - ms2) / (ms3 - ms2)


class NonFiniteGradientError(RuntimeError):
    pass


def teacher_state_mask(hidden: list[str], frames: int) -> Tensor | None:
    """(frames * TEACHER_FRAME_DIM,) 1, 0 on the named `TEACHER_FRAME` segments of every state
    frame (``policy.teacher_hidden``, ``policy.teacher_decoder_hidden``); None when nothing is hidden."""
    if not hidden:
        return None
    mask, where = torch.ones(TEACHER_FRAME_DIM), slices(TEACHER_FRAME)
    for name in hidden:
        mask[slice(*where[name])] = 0.0
    return mask.repeat(frames)


def policy_sizes(p: dict) -> tuple[dict, dict]:
    """`LatentPolicy` size keywords (teacher, student) of a config's ``policy`` section: the
    student has the teacher's sizes unless ``policy.student_*`` says otherwise."""
    net = dict(emb_dim=p["emb_dim"], encoder_hidden=p["encoder_hidden"], decoder_hidden=p["decoder_hidden"],
               code_dim=p["code_dim"], num_codes=p["num_codes"], activation=p["activation"])
    student = {k: p[f"student_{k}"] for k in ("emb_dim", "encoder_hidden", "decoder_hidden")
               if p[f"student_{k}"] is not None}
    return net, {**net, **student}


def student_sizes(p: dict, teacher_state_dim: int) -> dict:
    """The student's size keywords (`policy_sizes`), with ``policy.student_estimator_hidden`` also
    those of an `EstimatingPolicy` of the teacher's state (`teacher_state_dim` values)."""
    sizes = policy_sizes(p)[1]
    if p["student_estimator_hidden"] is None:
        return sizes
    return {**sizes, "estimate_dim": int(teacher_state_dim), "estimator_hidden": list(p["student_estimator_hidden"])}


def student_class(sizes: dict) -> type[LatentPolicy]:
    """The student's network class for `student_sizes`' keywords."""
    return EstimatingPolicy if "estimator_hidden" in sizes else LatentPolicy


@contextlib.contextmanager
def eval_mode(*modules: nn.Module) -> Iterator[None]:
    """Temporarily in eval mode (the VQ codebook does not move in eval mode)."""
    previous = [m.training for m in modules]
    for m in modules:
        m.eval()
    try:
        yield
    finally:
        for m, p in zip(modules, previous):
            m.train(p)


@contextlib.contextmanager
def frozen(module: nn.Module) -> Iterator[None]:
    """Parameters without gradients (gradients still flow through the module's outputs)."""
    previous = [p.requires_grad for p in module.parameters()]
    module.requires_grad_(False)
    try:
        yield
    finally:
        for p, r in zip(module.parameters(), previous):
            p.requires_grad_(r)


@torch.no_grad()
def polyak_update(average: nn.Module, live: nn.Module, decay: float, n: int) -> None:
    """theta_avg <- d theta_avg + (1 - d) theta for the parameters, d = min(decay, (1 + n) / (10 + n))
    after n averaging steps (so early on the average follows the live network); buffers
    (normalizer statistics) are copied, the shared codebook (``bottleneck.``) is left alone."""
    d = min(decay, (1 + n) / (10 + n))
    state, params = live.state_dict(), dict(live.named_parameters())
    for name, avg in average.state_dict().items():
        if name.startswith("bottleneck."):
            continue  # the shared codebook: the same tensors
        if name in params:
            avg.lerp_(state[name], 1.0 - d)
        else:
            avg.copy_(state[name])


class MuGen:
    """World model W, teacher pi^T = {E^T, B, D^T}, student pi^S = {E^S, B, D^S}, prior.

    Args:
        teacher_dims: (state_dim, goal_dim) of the teacher obs ((#HT+1) frames, goal).
        student_dims: (state_dim, goal_dim) of the student obs.
        action_dim: number of actions.
        cfg: a resolved config (`mugen_rl.config`); uses ``policy``, ``world_model``,
            ``prior``, ``algorithm`` and ``schedule``.
    """

    def __init__(self, teacher_dims: tuple[int, int], student_dims: tuple[int, int], action_dim: int,
                 cfg: dict, device: str | torch.device = "cpu", num_bodies: int = 24):
        self.cfg, self.device = cfg, torch.device(device)
        self.a = cfg["algorithm"]
        self.teacher_dims, self.student_dims, self.action_dim = tuple(teacher_dims), tuple(student_dims), action_dim
        if teacher_dims[0] % TEACHER_FRAME_DIM:
            raise ValueError(f"teacher state dim {teacher_dims[0]} is not a multiple of {TEACHER_FRAME_DIM}")
        self.teacher_frames = teacher_dims[0] // TEACHER_FRAME_DIM  # #HT + 1
        env_cfg = EnvConfig.from_dict(cfg["env"])
        self.student_last_action = env_cfg.student_last_action  # `observation_layout.LAST_ACTION` in its frames
        self.student_frame_dim = ObservationLayout(student_last_action=self.student_last_action).student_frame_dim
        self.noise_cfg = env_cfg.randomization  # the env's sensor noise (Tab. domain)
        if self.student_last_action and self.a["num_student_wm_updates"]:
            raise ValueError("algorithm.num_student_wm_updates > 0 with env.student_last_action: the student's "
                             "frames of predicted states do not carry the action yet; set one of them off")
        p = cfg["policy"]
        kind = p["bottleneck"]
        bkw = {"vq": {"decay": p["ema_decay"], "commitment": self.a["beta_commit"],
                      "dead_threshold": p["dead_threshold"], "dead_fraction": p["dead_fraction"]},
               "vae": {"beta": p["vae_beta"]}, "none": {}}[kind]
        net, net_s = policy_sizes(p)[0], student_sizes(p, teacher_dims[0])
        masks = {"state_mask": teacher_state_mask(p["teacher_hidden"], self.teacher_frames),
                 "decoder_state_mask": teacher_state_mask(p["teacher_decoder_hidden"], self.teacher_frames)}
        self.teacher = LatentPolicy(*teacher_dims, action_dim, bottleneck=kind, bottleneck_kwargs=bkw,
                                    **masks, **net).to(self.device)
        # the teacher that is frozen at ms2 and deployed: a Polyak average of the trained one's
        # weights (`update_teacher_average`), on the shared codebook
        self.teacher_average = LatentPolicy(*teacher_dims, action_dim, bottleneck=self.teacher.bottleneck,
                                            update_codebook=False, **masks, **net).to(self.device)
        self.teacher_average.requires_grad_(False).eval()
        self.teacher_average.load_state_dict(self.teacher.state_dict())
        self.teacher_average_updates = 0
        # the student (`student_sizes`) shares the teacher's bottleneck module (the codebook) and
        # never moves it (with ``policy.student_estimator_hidden``: an `EstimatingPolicy` of the
        # teacher's state)
        self.student = student_class(net_s)(*student_dims, action_dim, bottleneck=self.teacher.bottleneck,
                                            update_codebook=False, **net_s).to(self.device)
        # the deployed student: a Polyak average of the trained one's weights (`update_student_average`)
        self.student_average = student_class(net_s)(*student_dims, action_dim, bottleneck=self.teacher.bottleneck,
                                                    update_codebook=False, **net_s).to(self.device)
        self.student_average.requires_grad_(False).eval()
        self.student_average.load_state_dict(self.student.state_dict())
        self.average_updates = 0
        w = cfg["world_model"]
        self.world_model = WorldModel(num_bodies, action_dim, w["hidden"], activation=w["activation"],
                                      in_std_floor=w["in_std_floor"], compile=self.a["compile"]).to(self.device)
        # the per-step features and losses of the rollouts through the world model, compiled
        # like its step (``algorithm.compile``): the same functions, fused
        jit = (lambda f: torch.compile(f, dynamic=False)) if self.a["compile"] else (lambda f: f)
        self._teacher_state, self._teacher_goal, self._state_l1 = jit(teacher_state), jit(teacher_goal), jit(state_l1)
        self._kinematics = None  # `ForwardKinematics` and default pose for `student_frame`
        if self.a["num_student_wm_updates"]:  # the student's proprioception of predicted states
            self._student_kinematics()  # built before its rollouts are compiled
        self._student_frame = jit(self.student_frame)
        self.prior = None
        if self.codebook is not None:
            self.prior = PriorEncoder(student_dims[0], p["num_codes"], cfg["prior"]["hidden"],
                                      cfg["prior"]["activation"]).to(self.device)
        lr = self.a["learning_rate"]
        self.modules = {"world_model": self.world_model, "teacher": self.teacher, "student": self.student}
        if self.prior is not None:
            self.modules["prior"] = self.prior
        self._fused = self.a["optimizer"] == "adam"  # fused Adam: sync-free skips of non-finite steps
        if self._fused:
            self.optimizers = {k: torch.optim.Adam(m.parameters(), lr=lr, fused=True) for k, m in self.modules.items()}
        else:
            self.optimizers = {k: torch.optim.RAdam(m.parameters(), lr=lr) for k, m in self.modules.items()}
        # world-model and teacher normalization, codebook init done; and the student's and prior's too
        self.teacher_initialized = self.initialized = False
        # skipped (non-finite) updates, total and in a row, as device tensors (no host reads per update)
        self._skips = {k: torch.zeros((), dtype=torch.long, device=self.device) for k in self.modules}
        self._consecutive = {k: torch.zeros((), dtype=torch.long, device=self.device) for k in self.modules}
        self.stage = "pretrain"
        # data-parallel training: gradients and codebook statistics averaged over the ranks
        self.distributed = distributed.is_active()
        if self.codebook is not None:
            self.codebook.synchronize = self.distributed

    # ------------------------------------------------------------------ schedule
    @property
    def codebook(self) -> VectorQuantizer | None:
        b = self.teacher.bottleneck
        return b if isinstance(b, VectorQuantizer) else None

    def stage_of(self, it: int) -> str:
        return stage_of(it, self.cfg["schedule"]["milestones"])

    def teacher_probability(self, it: int) -> float:
        s = self.cfg["schedule"]
        return teacher_probability(it, s["milestones"], s["smooth_transition"])

    def set_stage(self, stage: str) -> None:
        """From distill on, the codebook is frozen (Sec. "Skill Embeddings"); from warmup on the
        student trains (`start_student` before its first update)."""
        if stage not in STAGES:
            raise ValueError(f"unknown stage {stage!r}")
        self.stage = stage
        if self.codebook is not None:
            (self.codebook.freeze if stage in FROZEN_TEACHER_STAGES else self.codebook.unfreeze)()
        if stage in FROZEN_TEACHER_STAGES and self.a["teacher_average_decay"] > 0:
            # the frozen teacher is the average (unchanged from ms2 on, so this is done once in effect)
            self.teacher.load_state_dict(self.teacher_average.state_dict())
        if stage != "pretrain" and self.average_updates == 0:
            self.start_student()

    @torch.no_grad()
    def start_student(self) -> None:
        """Before the student's first update (also after a resume or `load_teacher_state_dict`
        that left it untrained): with ``algorithm.student_decoder_init`` "teacher", its decoder
        and action heads become copies of the teacher's (same shapes: App. "Network Structure");
        its embeddings and encoder stay its own (an `EstimatingPolicy`'s decoder state embedding
        becomes the teacher's state embedding). The average restarts from the student."""
        if self.a["student_decoder_init"] != "teacher":
            return
        for name in ("decoder", "mean_head", "log_std_head"):
            getattr(self.student, name).load_state_dict(getattr(self.teacher, name).state_dict())
        if isinstance(self.student, EstimatingPolicy):
            self.student.emb_d.load_state_dict(self.teacher.emb_s.state_dict())
        self.student_average.load_state_dict(self.student.state_dict())

    def beta_smooth(self) -> float:
        """beta_2 of Eq. 3 in the current stage: ``algorithm.beta_smooth_warmup`` in the Warm-up
        stage when set, else ``algorithm.beta_smooth`` (Tab. hyper)."""
        warmup = self.a["beta_smooth_warmup"]
        return warmup if self.stage == "warmup" and warmup is not None else self.a["beta_smooth"]

    def rollout_noise_std(self) -> float:
        """The std of the N(0, sigma) added to the env's actions in the current stage:
        ``algorithm.student_stages_noise_std`` from the Warm-up stage on when set, else
        ``algorithm.action_noise_std``."""
        student_stages = self.a["student_stages_noise_std"]
        if self.stage != "pretrain" and student_stages is not None:
            return student_stages
        return self.a["action_noise_std"]

    def updates_of(self, stage: str) -> dict[str, int]:
        """Minibatch updates per iteration by stage (Alg. 1): W and pi^T before ms2, pi^S from ms1
        (W after ms2 too with ``algorithm.world_model_after_ms2``)."""
        a = self.a
        n = {"world_model": 0, "teacher": 0, "student": 0, "student_wm": 0, "prior": 0}
        if stage in ("pretrain", "warmup"):
            n["world_model"], n["teacher"] = a["num_wm_updates"], a["num_teacher_updates"]
        elif a["world_model_after_ms2"]:
            n["world_model"] = a["num_wm_updates"]
        if stage != "pretrain":
            n["student"] = a["num_student_updates"]
            n["student_wm"] = a["num_student_wm_updates"]
            n["prior"] = a["num_prior_updates"] if self.prior is not None else 0
        return n

    # ------------------------------------------------------------------ acting
    def split_teacher(self, obs: Tensor) -> tuple[Tensor, Tensor]:
        return obs[..., :self.teacher_dims[0]], obs[..., self.teacher_dims[0]:]

    def split_student(self, obs: Tensor) -> tuple[Tensor, Tensor]:
        return obs[..., :self.student_dims[0]], obs[..., self.student_dims[0]:]

    @torch.no_grad()
    def act(self, obs_teacher: Tensor, obs_student: Tensor, p_teacher: float,
            noise_std: float | None = None) -> tuple[Tensor, Tensor]:
        """Actions for all envs: per env, the teacher with probability `p_teacher`, else the
        student (Alg. 1, TakeOver); the policy mean plus N(0, noise_std) (the stage's
        `rollout_noise_std` by default). Returns (actions (N, A), teacher_acted (N,) bool)."""
        n = obs_teacher.shape[0]
        noise_std = self.rollout_noise_std() if noise_std is None else noise_std
        use_teacher = torch.rand(n, device=obs_teacher.device) < p_teacher
        with eval_mode(self.teacher, self.student):  # branch on p, not on the draws: no read-back
            if p_teacher >= 1:
                actions = self.teacher(*self.split_teacher(obs_teacher)).mean
            elif p_teacher <= 0:
                actions = self.student(*self.split_student(obs_student)).mean
            else:
                a_t = self.teacher(*self.split_teacher(obs_teacher)).mean
                a_s = self.student(*self.split_student(obs_student)).mean
                actions = torch.where(use_teacher[:, None], a_t, a_s)
        if noise_std > 0:
            actions = actions + noise_std * torch.randn_like(actions)
        return actions, use_teacher

    # ------------------------------------------------------------------ init
    @torch.no_grad()
    def initialize(self, transitions: dict[str, Tensor]) -> None:
        """Once, from the first buffer data (clips of 2 records, (B, 2, ...)): fix the world
        model's and the policies' input normalization (ControlVAE / MoConVQ) and k-means-initialize the
        codebook from the teacher's encoder outputs on recorded teacher obs. After
        `load_teacher_state_dict` only the new student's and prior's part is done.

        Distributed: each rank fits on its own data, without synchronizing the codebook, and then
        all take rank 0's result (`broadcast_parameters`): the same statistics and codebook as a
        single-process run on rank 0's data (k-means centroids cannot be averaged across ranks)."""
        if not self.teacher_initialized:
            if self.codebook is not None:
                self.codebook.synchronize = False
            try:
                self._initialize_teacher(transitions)
            finally:
                if self.codebook is not None:
                    self.codebook.synchronize = self.distributed
            self.teacher_average.load_state_dict(self.teacher.state_dict())
        if self.cfg["policy"]["obs_normalization"]:
            floor = self.cfg["policy"]["obs_std_floor"]
            student_state, student_goal = self.split_student(transitions["obs.student"][:, 0])
            self.student.fit_normalization(student_state, student_goal, floor)
            if self.prior is not None:
                self.prior.state_norm.fit(student_state, floor)
        self.student_average.load_state_dict(self.student.state_dict())
        self.teacher_initialized = self.initialized = True
        if self.distributed:
            self.broadcast_parameters()

    def broadcast_parameters(self) -> None:
        """Distributed: every rank's networks (parameters, normalizers, codebook and its EMA
        statistics, the averaged student and teacher) become rank 0's (`mugen_rl.distributed.broadcast_module`)."""
        if not self.distributed:
            return
        distributed.broadcast_module(*self.modules.values(), self.student_average, self.teacher_average)
        if self.codebook is not None:
            self.codebook._known_initialized = False  # read the broadcast flag at the next update
            # the restart count (not in the state dict) of the unsynchronized fit: rank 0's too
            distributed.broadcast_([self.codebook.restarts])

    def _initialize_teacher(self, transitions: dict[str, Tensor]) -> None:
        states = BodyState.from_dict(transitions, "state")
        wm = self.world_model
        wm.set_normalization(states[:, 0], transitions["action"][:, 0], states[:, 1])
        # the first data holds the initial policy's near-zero actions; an action unit is a PD-target
        # offset of 0.25 effort / kp (~0.1-0.35 rad), and tracking needs O(1) actions: normalize
        # actions around 0 with a std of at least `wm_action_std_floor` so later actions stay O(1)
        n = self.action_dim
        wm.in_mean[-n:] = 0.0
        wm.in_std[-n:] = wm.in_std[-n:].clamp_min(self.a["wm_action_std_floor"])
        if self.cfg["policy"]["obs_normalization"]:
            self.teacher.fit_normalization(*self.split_teacher(transitions["obs.teacher"][:, 0]),
                                           self.cfg["policy"]["obs_std_floor"])
        if self.codebook is not None and not bool(self.codebook.initialized):
            self.teacher.train()
            self.teacher(*self.split_teacher(transitions["obs.teacher"][:, 0]))  # k-means on first training batch

    # ------------------------------------------------------------------ updates
    def update_world_model(self, batch: dict[str, Tensor]) -> dict[str, float]:
        """Eq. 2 on clips of l_W + 1 records: autoregressive l_W-step prediction from the real
        s_0 with the recorded actions, L_W = sum_t gamma^t ||W_W (s_{t+1} - s^W_{t+1})||_1."""
        states = BodyState.from_dict(batch, "state")
        actions = batch["action"][:, :-1]
        target = states[:, 1:]
        self.world_model.train()
        pred = self.world_model.rollout(states[:, 0], actions)
        loss = WorldModel.loss(pred, target, self.a["wm_weights"], self.a["gamma"], self._state_l1)
        self._step("world_model", loss)
        err = WorldModel.step_errors(pred, target)  # (T, 4)
        weighted = (err * torch.as_tensor(self.a["wm_weights"], device=err.device)).sum(-1)
        out = {"world_model": loss.detach()}
        for h in (1, 8, 24):
            if h <= weighted.shape[0]:
                out[f"wm_error_h{h}"] = weighted[h - 1]
        out["wm_error_last"] = weighted[-1]  # at the clip's horizon l_W
        out["wm_pos_error_last"] = err[-1, 0]
        return out

    def update_teacher(self, batch: dict[str, Tensor]) -> dict[str, float]:
        """Eq. 3 on clips of l_T records: from the real s_0, l_T steps through the frozen world
        model (gradients flow through it to the teacher; its parameters get none). Per step:
        obs = [teacher_state(s_t) history, teacher_goal(m_{t+1}, s_t)] recomputed from the
        predicted state, a_t = mean + N(0, sigma), s_{t+1} = W(s_t, a_t); loss
        ||W_T (s_{t+1} - m_{t+1})||_1 + latent (beta_1 commitment / KL) + beta_2 ||a_t - a_{t-1}||
        + beta_3 ||a_t||. The codebook follows the encoder outputs by EMA (training mode)."""
        # history frames of s_0 as recorded (#HT + 1 frames; the last one is teacher_state(s_0))
        hist = batch["obs.teacher"][:, 0, :self.teacher_dims[0]].unflatten(-1, (self.teacher_frames, -1))
        self.teacher.train()
        result, indices = self._track_through_world_model(
            "teacher", batch, hist, self._teacher_state, lambda t, ref, s: self._teacher_goal(ref, s))
        if indices and self.codebook is not None:
            m = self.codebook.metrics(torch.stack(indices))
            result["codebook_perplexity"], result["codebook_dead_codes"] = m["perplexity"], m["dead_codes"]
        return result

    def update_student_world_model(self, batch: dict[str, Tensor]) -> dict[str, float]:
        """Not in the paper: Eq. 3 for the student, beside its Eq. 4 (``num_student_wm_updates``
        per iteration, weight ``beta_student_wm``). From a replayed s_0 (the student's own states
        once it acts) l_T steps through the frozen world model, as the teacher's rollouts, with
        the student's obs recomputed from each predicted state: its proprioception (joint
        coordinates by `ForwardKinematics.joint_state`) plus a fresh Tab. domain sensor-noise
        draw, after s_0's recorded history; the goal is the recorded one (it depends on the
        reference only). Aimed at the states the student drives itself into, where Eq. 4's labels
        stop helping; one g1_lafan1_ablation setting was worse than Eq. 4 alone (its model card)."""
        state, goal = self.split_student(batch["obs.student"])
        hist = state[:, 0].unflatten(-1, (self.student_frames, -1))
        self.student.train()
        result, _ = self._track_through_world_model(
            "student", batch, hist, self._noisy_student_frame, lambda t, ref, s: goal[:, t],
            weight=self.a["beta_student_wm"], log_name="student_wm")
        return result

    def _noisy_student_frame(self, s: BodyState) -> Tensor:
        """The student's state frame of a (predicted) state with a fresh sensor-noise draw."""
        noise = observation_noise(self.noise_cfg, (*s.batch_shape, NUM_JOINTS), None, s.pos.device)
        return self._student_frame(s) + student_frame_noise(noise)

    def _student_kinematics(self) -> tuple[ForwardKinematics, Tensor]:
        if self._kinematics is None:
            robot = Robot.default()
            self._kinematics = (ForwardKinematics(robot, device=self.device),
                                torch.as_tensor(robot.default_joint_pos, dtype=torch.float32, device=self.device))
        return self._kinematics

    def student_frame(self, s: BodyState) -> Tensor:
        """The student's state frame of a (predicted) state, without sensor noise: its
        proprioception, joint coordinates by `ForwardKinematics.joint_state` (for Eq. 3's student
        rollouts and `mugen_rl.checkpoints.LoadedPolicy.steer`'s look-ahead; not with
        ``env.student_last_action``, whose frames also hold the last action)."""
        if self.student_last_action:
            raise ValueError("the student's frames hold its last action (env.student_last_action): a predicted "
                             "state alone does not give them")
        kinematics, default_joint_pos = self._student_kinematics()
        joint_pos, joint_vel = kinematics.joint_state(s)
        return student_state(joint_pos, joint_vel, s.quat[..., 0, :], s.ang_vel[..., 0, :], default_joint_pos)

    def _track_through_world_model(self, name: str, batch: dict[str, Tensor], hist: Tensor, frame_of, goal_of,
                                   weight: float = 1.0, log_name: str | None = None) -> tuple[dict, list]:
        """Eq. 3's rollout and step of policy `name` (its module and optimizer) on clips of l_T
        records: `hist` (B, #H + 1, frame) the recorded history of s_0, `frame_of(s)` a
        predicted state's frame, `goal_of(t, m_{t+1}, s_t)` the goal. Returns the loss (times
        `weight`) and its terms (``{log_name}``, ``{log_name}_rec`` ...; `log_name` defaults to
        `name`), and the codes chosen per step (vq)."""
        a, policy = self.a, self.modules[name]
        s = BodyState.from_dict(batch, "state")[:, 0]
        refs = BodyState.from_dict(batch, "ref")
        noise, frame = a["action_noise_std"], a["teacher_frame"]
        beta_smooth = self.beta_smooth()
        # Tab. hyper: beta_2 = 0.01 weighs the smoothness term and beta_3 = 0.001 the L2 term (Eq. 3 swaps them)
        terms = {k: torch.zeros((), device=self.device) for k in ("rec", "latent", "smooth", "l2")}
        indices, prev_action = [], None
        with frozen(self.world_model):
            for t in range(refs.pos.shape[1]):
                ref = refs[:, t]
                if t > 0:
                    hist = torch.cat([hist[:, 1:], frame_of(s).unsqueeze(1)], 1)
                out = policy(hist.flatten(1), goal_of(t, ref, s))
                action = out.mean + noise * torch.randn_like(out.mean) if noise > 0 else \
                    out.mean + out.std * torch.randn_like(out.std)
                s = self.world_model(s, action)
                g = a["gamma"] ** t
                terms["rec"] = terms["rec"] + g * self._state_l1(s, ref, a["teacher_weights"], frame).mean()
                terms["latent"] = terms["latent"] + g * out.latent_loss.mean()
                terms["l2"] = terms["l2"] + g * a["beta_l2"] * action.norm(dim=-1).mean()
                if prev_action is not None:
                    smooth = (action - prev_action).norm(dim=-1).mean()
                    terms["smooth"] = terms["smooth"] + g * beta_smooth * smooth
                prev_action = action
                if out.indices is not None:
                    indices.append(out.indices)
            loss = weight * (terms["rec"] + terms["latent"] + terms["smooth"] + terms["l2"])
            self._step(name, loss)
        with torch.no_grad():
            final_rec = state_l1(s.detach(), refs[:, -1], a["teacher_weights"], frame).mean()
        log_name = log_name or name
        result = {log_name: loss.detach(), **{f"{log_name}_{k}": v.detach() for k, v in terms.items()},
                  f"{log_name}_final_rec": final_rec}
        return result, indices

    def update_student(self, batch: dict[str, Tensor]) -> dict[str, float]:
        """Eq. 4 on clips of l_S records: sum_t gamma^t (||a^S_t - a^T_t||_2 + beta_4
        ||E^S(s_t, g_t) - E^T(s^full_t, m_t)||_2) with the teacher frozen (no gradient, eval
        mode: the codebook does not move) on the recorded obs, or its targets stored with the
        records (``target.*``, `teacher_targets`); a = policy means, E = the encoder outputs
        before the bottleneck."""
        obs_s = batch["obs.student"]
        if self.a["resample_student_noise"]:
            obs_s = self.resample_student_noise(obs_s, batch["obs.student_noise"])
        target = self._targets_of(batch)
        self.student.train()
        out = self.student(*self.split_student(obs_s))
        discount = self.a["gamma"] ** torch.arange(obs_s.shape[1], device=obs_s.device, dtype=obs_s.dtype)
        bc = ((out.mean - target["target.mean"]).norm(dim=-1).mean(0) * discount).sum()
        align = ((out.z - target["target.z"]).norm(dim=-1).mean(0) * discount).sum()
        loss = bc + self.a["beta_align"] * align
        result = {"student_bc": bc.detach(), "student_align": align.detach()}
        if isinstance(self.student, EstimatingPolicy):  # its estimate of the teacher's (normalized) state
            with torch.no_grad():
                truth = self.teacher.state_norm(self.split_teacher(batch["obs.teacher"])[0])
            error = (self.student.estimate(self.split_student(obs_s)[0]) - truth).square().mean(-1)
            estimate = (error.mean(0) * discount).sum()
            loss = loss + self.a["beta_estimate"] * estimate
            result["student_estimate"] = estimate.detach()
        self._step("student", loss)
        result["student"] = loss.detach()
        if "target.indices" in target:
            result["student_code_agreement"] = (out.indices == target["target.indices"]).float().mean()
        return result

    @torch.no_grad()
    def teacher_targets(self, obs_teacher: Tensor) -> dict[str, Tensor]:
        """What Eq. 4 and the code prior take from the teacher on its obs (..., dim): its action
        mean ``target.mean``, encoder output ``target.z`` and (vq) codes ``target.indices``; in
        eval mode, so the codebook does not move."""
        with eval_mode(self.teacher):
            out = self.teacher(*self.split_teacher(obs_teacher))
        targets = {"target.mean": out.mean, "target.z": out.z}
        if out.indices is not None:
            targets["target.indices"] = out.indices
        return targets

    def _targets_of(self, batch: dict[str, Tensor]) -> dict[str, Tensor]:
        """The batch's stored teacher targets (frozen teacher), else the teacher's on its obs."""
        if "target.mean" in batch:
            return {k: v for k, v in batch.items() if k.startswith("target.")}
        return self.teacher_targets(batch["obs.teacher"])

    @torch.no_grad()
    def update_student_average(self) -> None:
        """Once per iteration with student updates: the deployed student's Polyak average
        (`polyak_update`, decay ``student_average_decay``; 0: the average is the student).
        Not in the paper: single distilled students differ by up to 0.2 SR 100 iterations apart
        (models/g1_walk/README.md); the average is what inference, evaluation and export use."""
        polyak_update(self.student_average, self.student, self.a["student_average_decay"], self.average_updates)
        self.average_updates += 1

    @torch.no_grad()
    def update_teacher_average(self) -> None:
        """Once per iteration with teacher updates: the teacher's Polyak average (`polyak_update`,
        decay ``teacher_average_decay``; 0: the average is the teacher), which becomes the frozen
        teacher at ms2 (`set_stage`) and is the teacher that inference and evaluation use.
        Not in the paper: one Warm-up teacher's SR on a clip swings 0.03-0.94 between checkpoints
        50 iterations apart (models/g1_walk/README.md), and Alg. 1 freezes whichever is last."""
        polyak_update(self.teacher_average, self.teacher, self.a["teacher_average_decay"],
                      self.teacher_average_updates)
        self.teacher_average_updates += 1

    @torch.no_grad()
    def load_frozen_teacher(self, state: dict) -> None:
        """Make `state` (a `teacher_average` state dict, the shared codebook included) the teacher
        that ms2 freezes, in the average and in the teacher (`mugen_rl.teacher_selection`)."""
        self.teacher_average.load_state_dict(state)
        self.teacher.load_state_dict(self.teacher_average.state_dict())

    @property
    def student_frames(self) -> int:
        """#HS + 1, the frames of the student's state; checked where they are split (the noise redraw,
        Eq. 3 on the student), so a student fitted on other obs (`benchmarks/offline_bc.py`'s
        privileged control) can exist."""
        if self.student_dims[0] % self.student_frame_dim:
            raise ValueError(f"student state dim {self.student_dims[0]} is not a multiple of its frame's "
                             f"{self.student_frame_dim} (env.student_last_action={self.student_last_action})")
        return self.student_dims[0] // self.student_frame_dim

    def resample_student_noise(self, obs: Tensor, noise: Tensor) -> Tensor:
        """Student obs of clips (B, L, dim) with their recorded sensor noise (B, L, (#HS + 1) * 52)
        replaced by a fresh draw, so a replayed record never shows the student the same noise twice.
        Record t gets draws t .. t + #HS in its history slots (oldest .. newest): consecutive
        records share the draws of the frames they share, as in the env. (In an episode's first
        #HS records, whose history repeats s_0, the repeats get distinct draws.) Not in the
        paper: a record replayed ~85 times with its noise fixed lets the student fit the noise
        instead of filtering it."""
        h1 = self.student_frames
        state, goal = self.split_student(obs)
        clean = state - noise
        b, length = obs.shape[:2]
        fresh = student_frame_noise(observation_noise(self.noise_cfg, (b, length + h1 - 1, NUM_JOINTS), None,
                                                      obs.device), self.student_last_action)  # (B, L + #HS, frame)
        windows = fresh.unfold(1, h1, 1).transpose(-1, -2).flatten(-2)  # record t: frames t .. t + #HS
        return torch.cat([clean + windows, goal], dim=-1)

    def update_prior(self, batch: dict[str, Tensor]) -> dict[str, float]:
        """Code prior p(k | s) on the student's proprioception (its obs without the goal),
        cross-entropy against the teacher's code indices (Sec. "Generation Ability")."""
        if self.prior is None:
            return {}
        labels = self._targets_of(batch)["target.indices"]
        self.prior.train()
        state, _ = self.split_student(batch["obs.student"])
        loss = self.prior.loss(state, labels)
        self._step("prior", loss)
        with torch.no_grad():
            acc = (self.prior(state).argmax(-1) == labels).float().mean()
        return {"prior": loss.detach(), "prior_accuracy": acc}

    def _step(self, name: str, loss: Tensor) -> None:
        """Backward, clip to max_grad_norm, step; a non-finite loss or gradient skips the step
        (counted). With Adam this never reads a value back to the host: the fused Adam skips
        the step itself when told, by a tensor, that the gradient is not finite (as PyTorch's
        GradScaler does); `check_nonfinite` raises after ``max_nonfinite_skips`` consecutive
        skips, once per iteration. Distributed: the gradients are averaged over the ranks before
        clipping, with the share of ranks whose loss is finite, so every rank clips the same
        gradient and skips the same steps."""
        opt = self.optimizers[name]
        opt.zero_grad(set_to_none=True)
        params = [p for p in self.modules[name].parameters() if p.requires_grad]
        loss.backward()
        finite_loss = torch.isfinite(loss.detach())
        if self.distributed:
            share = finite_loss.to(params[0].dtype).reshape(1)
            distributed.all_reduce_grads(params, share)
            finite_loss = share[0] == 1.0
        norm = nn.utils.clip_grad_norm_(params, self.a["max_grad_norm"])
        bad = ~(finite_loss & torch.isfinite(norm))
        if self._fused:
            opt.found_inf = bad.float()
            opt.step()
        elif not bool(bad):  # RAdam has no fused form: it asks the host
            opt.step()
        self._skips[name] += bad.long()
        self._consecutive[name] = (self._consecutive[name] + 1) * bad.long()

    def check_nonfinite(self) -> None:
        """Raise `NonFiniteGradientError` if a module skipped ``max_nonfinite_skips`` updates
        in a row (one host read of the counters; the runner calls it once an iteration)."""
        for name, n in zip(self._consecutive, torch.stack(list(self._consecutive.values())).tolist()):
            if n >= self.a["max_nonfinite_skips"]:
                raise NonFiniteGradientError(f"{name}: {n} consecutive updates with a non-finite loss or gradient")

    @property
    def nonfinite_skips(self) -> dict[str, int]:
        """Skipped updates per module over the run (a host read)."""
        return dict(zip(self._skips, torch.stack(list(self._skips.values())).tolist()))

    # ------------------------------------------------------------------ state
    def eval_mode(self) -> None:
        for m in self.modules.values():
            m.eval()

    def state_dict(self) -> dict:
        """Module state dicts (incl. codebook EMA buffers, world-model normalization), optimizers."""
        return {"models": {k: m.state_dict() for k, m in self.modules.items()},
                "optimizers": {k: o.state_dict() for k, o in self.optimizers.items()},
                "student_average": self.student_average.state_dict(), "average_updates": self.average_updates,
                "teacher_average": self.teacher_average.state_dict(),
                "teacher_average_updates": self.teacher_average_updates,
                "initialized": self.initialized, "nonfinite_skips": self.nonfinite_skips}

    #: the modules a branched run (`load_teacher_state_dict`) takes from its checkpoint
    TEACHER_MODULES = ("world_model", "teacher")

    def load_teacher_state_dict(self, state: dict) -> None:
        """Take a checkpoint's world model, teacher and codebook (and their optimizers), and keep
        this algorithm's new student and prior: Tab. ablation's students with another #HS,
        distilled from one pretrained teacher. The student's normalization is fitted at the next
        `initialize`."""
        for k in self.TEACHER_MODULES:
            self.modules[k].load_state_dict(state["models"][k])
            self._load_optimizer(k, state["optimizers"][k])
        self._load_teacher_average(state)
        self.teacher_initialized, self.initialized = bool(state["initialized"]), False
        for k, n in state.get("nonfinite_skips", {}).items():
            if k in self.TEACHER_MODULES:
                self._skips[k].fill_(int(n))

    def _load_teacher_average(self, state: dict) -> None:
        # checkpoints from before the averaged teacher: it starts as the loaded teacher
        self.teacher_average.load_state_dict(state.get("teacher_average", state["models"]["teacher"]))
        self.teacher_average_updates = int(state.get("teacher_average_updates", 0))

    def _load_optimizer(self, name: str, state: dict) -> None:
        o = self.optimizers[name]
        o.load_state_dict(state)
        for group in o.param_groups:  # the config's rate, not the saved one: a resume may change it
            group["lr"] = self.a["learning_rate"]
            if self._fused:  # checkpoints of the unfused optimizer
                group["fused"], group["foreach"] = True, None

    def load_state_dict(self, state: dict, load_optimizers: bool = True) -> None:
        missing = set(self.modules) ^ set(state["models"])
        if missing:
            raise ValueError(f"checkpoint modules {sorted(state['models'])} differ from {sorted(self.modules)}")
        for k, m in self.modules.items():
            missing, unexpected = m.load_state_dict(state["models"][k], strict=False)
            # checkpoints from before the policies' input normalization: identity normalizers
            bad = list(unexpected) + [key for key in missing if "_norm." not in key]
            if bad:
                raise ValueError(f"checkpoint module {k!r} does not match: {', '.join(bad[:5])}")
        if load_optimizers:
            for k in self.optimizers:
                self._load_optimizer(k, state["optimizers"][k])
        # checkpoints from before the averaged student: it starts as the loaded student
        self.student_average.load_state_dict(state.get("student_average", self.student.state_dict()))
        self.average_updates = int(state.get("average_updates", 0))
        self._load_teacher_average(state)
        self.teacher_initialized = self.initialized = bool(state["initialized"])
        for k, n in state.get("nonfinite_skips", {}).items():
            if k in self._skips:
                self._skips[k].fill_(int(n))
