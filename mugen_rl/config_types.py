"""The training settings as typed dataclasses (like mjlab's `RslRlOnPolicyRunnerCfg` and our
`mugen_gym.env_config.EnvConfig`), with their defaults and the reason for each value.

`TrainConfig` holds the shared settings, one dataclass a section (`ScheduleConfig`,
`PolicyConfig`, `WorldModelConfig`, `PriorConfig`, `AlgorithmConfig`, `PpoConfig`, `SkillsConfig`) and the env's
`EnvConfig`. The runtime reads them as a plain dict: `mugen_rl.config.default_config()` is
``dataclasses.asdict(TrainConfig())``, which `mugen_rl.config.resolve_config` merges overrides into.

Sizing. The paper's Tab. hyper (1024 envs; batch sizes 512 / 1024 / 1024 sequences;
512-wide networks) is for a GPU. The defaults below are sized for a 2-core CPU and a
training run of about an hour: see the comments next to each value. The paper's method
constants (clip lengths 24 / 24 / 32, lr 2e-4, gamma 1, W_W, W_T, beta_1..beta_4) are kept.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field

from mugen_gym.env_config import EnvConfig

#: Algorithms. "mugen", "vae", "mlp": the MuGen trainer (`mugen_rl.runner.MuGenRunner`) with
#: the policy bottleneck below; "vae" / "mlp" are the paper's ablation baselines (App.
#: "Ablation Baselines"), the same model-based algorithm with another bottleneck. "ppo": the
#: model-free baseline, rsl-rl's own `OnPolicyRunner` / `PPO` on the same env and reward
#: (`mugen_rl.ppo`), configured by the ``ppo`` section. The top-level ``num_envs``,
#: ``num_steps_per_env``, ``max_iterations``, ``save_interval``, ``seed``, ``env`` are shared, so
#: the defaults give every algorithm the same env-step budget. "skills" (beyond the paper): rsl-rl's
#: PPO trains a command-following policy over a MuGen checkpoint's codebook (`mugen_rl.skills`),
#: configured by the ``skills`` section and ``ppo.algorithm`` / ``ppo.critic``.
ALGO_BOTTLENECK = {"mugen": "vq", "vae": "vae", "mlp": "none"}
KNOWN_ALGOS = (*ALGO_BOTTLENECK, "ppo", "skills")


def _mutable(value):
    """A dataclass field whose default is a fresh copy of `value` (a list or a dict)."""
    return field(default_factory=lambda: copy.deepcopy(value))


@dataclass
class ScheduleConfig:
    """The stages of Alg. 1 and the teacher's hand-over."""

    # pretrain [0, 100): world model + teacher; warmup [100, 300): + student;
    # distill [300, 400): teacher hands over linearly; post >= 400: student only.
    # The world model is the slow learner (after 50 iterations its one-step error barely
    # beats a constant-velocity guess), so most of the budget goes to the first two stages.
    milestones: list[int] = _mutable([100, 300, 400])
    smooth_transition: bool = True  # False: teacher probability jumps to 0 at ms2 (paper's ablation)
    # the first iteration whose new segments start by the env's adaptive sampler (when
    # env.adaptive_sampling.enabled); before it they start uniformly (Alg. 1's RSI), while the
    # sampler already counts the falls. 0: from the start; e.g. ms2 keeps the teacher's own
    # stages uniform, as the shipped g1_walk teacher was trained (models/g1_walk/README.md)
    adaptive_sampling_from: int = 0


@dataclass
class PolicyConfig:
    """Teacher and student networks and their bottleneck (`mugen_rl.networks`)."""

    bottleneck: str | None = None  # None: from "algo" (ALGO_BOTTLENECK)
    # half the width of networks.LatentPolicy's defaults: the CPU does 4x fewer FLOPs per
    # layer, and the 24-step rollouts through the world model dominate the update time
    emb_dim: int = 128
    encoder_hidden: list[int] = _mutable([256, 256])
    decoder_hidden: list[int] = _mutable([256, 256])
    code_dim: int = 32
    num_codes: int = 256  # perplexity ~200 of 256 after 80 iterations on LAFAN1 walking
    activation: str = "elu"
    ema_decay: float = 0.99  # VQ-VAE App. A.1 (van den Oord et al. 2017), MoConVQ
    # a code is dead (restarted at an encoder output) below this fraction of the uniform
    # usage share; dead_threshold: the older absolute EMA count (0.5 with 128 rows per
    # update and 256 codes is the uniform share itself: 235 of 256 codes of models/g1_walk
    # were below it), kept for checkpoints trained with it
    dead_fraction: float = 0.03
    dead_threshold: float | None = None
    vae_beta: float = 0.05  # KL weight of the "vae" baseline (not given by the paper)
    # inputs of teacher, student and prior normalized by statistics fixed from the first data
    # (as the world model's, ControlVAE / MoConVQ); the raw features mix metres, rad/s and 6-D rotations
    obs_normalization: bool = True
    obs_std_floor: float = 0.1
    # segments of the teacher's state frames (`mugen_gym.observation_layout.TEACHER_FRAME` names)
    # the teacher does not see: zero after its input normalization. Not in the paper: e.g.
    # ["body_lin_vel"] keeps from the teacher the one privileged quantity a student cannot
    # estimate from its joints and IMU, so what it does stays imitable (its goal is unchanged)
    teacher_hidden: list[str] = _mutable([])
    # segments of the teacher's state frames its decoder does not see (its encoder does: they
    # reach the action only through the shared codebook). Not in the paper: with
    # ["body_lin_vel", "root_height"], what the student's sensors cannot give, the teacher's
    # decoder works from what the student can know, so a student with the teacher's codes has the
    # information to act as the teacher does; its decoder fails on the teacher's codes otherwise
    # (models/g1_lafan1_ablation/README.md, "Known weaknesses")
    teacher_decoder_hidden: list[str] = _mutable([])
    # the student's own sizes (None: the teacher's above). Not in the paper, whose two policies
    # share one architecture (App. "Network Structure"): the student infers from 6 noisy
    # proprioceptive frames what the teacher is given, so it may need more capacity than it
    student_emb_dim: int | None = None
    student_encoder_hidden: list[int] | None = None
    student_decoder_hidden: list[int] | None = None
    # hidden sizes of the student's state estimator (None: none, the paper's student). Not in
    # the paper: the student's decoder then conditions on its estimate of the teacher's state
    # (`networks.EstimatingPolicy`), learnt from the teacher's obs of each record (weight
    # algorithm.beta_estimate); with algorithm.student_decoder_init "teacher" the decoder and
    # its state embedding start as the teacher's, which on the student's codes keeps ~0.9 of
    # the teacher's SR given the true state (models/g1_lafan1_ablation/README.md)
    student_estimator_hidden: list[int] | None = None


@dataclass
class WorldModelConfig:
    """The world model (`mugen_rl.world_model`)."""

    hidden: list[int] = _mutable([256, 256, 256])  # ControlVAE / MoConVQ use 4 x 512; 3 x 256 for the CPU
    activation: str = "elu"
    in_std_floor: float = 0.1


@dataclass
class PriorConfig:
    """The code prior (Sec. "Generation Ability")."""

    hidden: list[int] = _mutable([256, 256])
    activation: str = "elu"


@dataclass
class AlgorithmConfig:
    """The updates of Eq. 2-4 and the code prior's (`mugen_rl.algorithm.MuGen`)."""

    # torch.compile the world-model step and the rollouts' per-step features and losses:
    # world-model / teacher updates 3.1x / 2.7x faster on the 2-core CPU, after a one-off
    # compile of ~2 min (cached on disk by PyTorch: seconds in later runs)
    compile: bool = True
    optimizer: str = "adam"  # "adam" or "radam" (ControlVAE / MoConVQ)
    learning_rate: float = 2e-4  # Tab. hyper
    max_grad_norm: float = 1.0  # ControlVAE / MoConVQ
    max_nonfinite_skips: int = 20  # raise after this many consecutive non-finite gradients
    gamma: float = 1.0  # Tab. hyper
    # Eq. 2: l_W = 24, W_W = [2, 1, 10, 5]. Batch sizes: Tab. hyper's 512 / 1024 / 1024
    # are GPU-sized. On 2 cores an update is overhead-bound (thousands of small ops in a
    # 24-step rollout): 128 sequences cost ~1.5x 64 (WM ~0.3 s, teacher ~0.55 s per update),
    # 256 ~2.5x. 8 WM + 4 teacher updates of 128 per 1536 new transitions: ~4.6 s; more
    # world-model updates because the world model limits the teacher early on.
    wm_horizon: int = 24
    wm_weights: list[float] = _mutable([2.0, 1.0, 10.0, 5.0])
    wm_batch_size: int = 128
    num_wm_updates: int = 8
    wm_action_std_floor: float = 1.0  # see MuGen.initialize
    # Eq. 3: l_T = 24, W_T = [2, 1, 0.5/3, 0.5/3] * 0.1
    teacher_horizon: int = 24
    teacher_weights: list[float] = _mutable([0.2, 0.1, 0.5 / 30, 0.5 / 30])
    # L_rec's frame (mugen_rl.state.state_errors): "own", each state in its own root heading
    # frame (paper App. "Global Space"), or "target", the reference's frame, which also
    # charges the root's accumulated drift at every step and never saturates
    teacher_frame: str = "own"
    teacher_batch_size: int = 128
    num_teacher_updates: int = 4
    beta_commit: float = 0.05  # beta_1
    beta_smooth: float = 0.01  # beta_2 of Tab. hyper (smoothness ||a_t - a_{t-1}||)
    # beta_2 in the Warm-up stage (the teacher's last updates, while the student starts to imitate
    # it); None: beta_smooth throughout. Not in the paper: smooths a teacher that already tracks
    beta_smooth_warmup: float | None = None
    beta_l2: float = 0.001  # beta_3 of Tab. hyper (||a_t||)
    # a = mean + N(0, 0.05) in world-model rollouts and in the env (ControlVAE); 0 in rollouts
    # samples from the policy's own std instead (the env then gets the mean)
    action_noise_std: float = 0.05
    # the env's action noise from the Warm-up stage on, while the student learns from the rollouts;
    # None: action_noise_std throughout. Not in the paper: noise injected into the rollouts the
    # student imitates (DART, Laskey et al. 2017) shows it the teacher's recoveries from nearby states
    student_stages_noise_std: float | None = None
    # Eq. 4: l_S = 32, beta_4 = 1
    student_horizon: int = 32
    student_batch_size: int = 64  # x 32 steps = 2048 samples per minibatch (~40 ms per update)
    num_student_updates: int = 16  # cheap: distill / post iterations are mostly env stepping
    beta_align: float = 1.0
    # the student's state-estimation loss (policy.student_estimator_hidden; mean squared error
    # in the teacher's normalized units, per step as Eq. 4's terms)
    beta_estimate: float = 1.0
    # the student's l_S records per sample: "uniform", drawn one by one from the whole buffer
    # (every stored record equally likely; Eq. 4 is per step), or "clips", l_S consecutive
    # records of one episode (Alg. 2's clips); "clips" is needed for gamma < 1
    student_records: str = "uniform"
    # Polyak average of the student's weights, per iteration (MuGen.update_student_average);
    # the average is the deployed student. 0: off (the deployed student is the trained one)
    student_average_decay: float = 0.0
    # Polyak average of the teacher's weights, per iteration while it trains (MuGen.update_teacher_average);
    # the average becomes the frozen teacher at ms2. 0: off (the teacher of the last update is frozen)
    teacher_average_decay: float = 0.0
    # choose the teacher that ms2 freezes among candidates scored every teacher_selection_every
    # iterations over the last teacher_selection_window before ms2 (ms2 included), by SR on the
    # training motions under the evaluation protocol, teacher_selection_envs envs per clip
    # (mugen_rl.teacher_selection). Not in the paper; 0: off (the teacher of ms2 is frozen)
    teacher_selection_window: int = 0
    teacher_selection_every: int = 50
    teacher_selection_envs: int = 16
    # redraw the student obs' sensor noise each time a record is replayed (MuGen.resample_student_noise)
    resample_student_noise: bool = False
    # the student decoder's start (MuGen.start_student): "random" (the paper's separate D^S) or
    # "teacher", a copy of D^T and its action heads at the student's first update. App. "Network
    # Structure": the two policies differ "only slightly in input dimensionality", so D^S and D^T
    # have one shape (code + state embedding -> action); the student's decoder, not its code
    # choice, is what loses SR (models/g1_lafan1_ablation/README.md)
    student_decoder_init: str = "random"
    # Eq. 3 for the student too (not in the paper): its own l_T-step rollouts from replayed states
    # through the frozen world model, its noisy proprioception recomputed from each predicted state
    # (MuGen.update_student_world_model), beside Eq. 4 from the Warm-up stage on, weighted by
    # beta_student_wm; 0 updates: the paper's student, behaviour cloning only
    num_student_wm_updates: int = 0
    beta_student_wm: float = 1.0
    # keep training the world model (Eq. 2, num_wm_updates on the newest records) after ms2, where
    # the paper freezes the teacher and codebook (Sec. "Training Strategy" says nothing of W): once
    # the student acts the records are its own states, so its Eq. 3 rollouts (num_student_wm_updates)
    # go through a model of the states it reaches. Not in the paper; False: W stops at ms2
    world_model_after_ms2: bool = False
    # code prior (Sec. "Generation Ability"), trained on the side at a low rate
    prior_batch_size: int = 256
    num_prior_updates: int = 1
    init_samples: int = 4096  # records for the world-model normalization and the k-means codebook init


@dataclass
class PpoAlgorithmConfig:
    """rsl-rl's `PPO`: 5 epochs x 4 minibatches, clip 0.2, gamma 0.99, lambda 0.95, lr 1e-3
    adaptive on KL 0.01, entropy 0.005 (BeyondMimic / mjlab). With the shared 64 envs x 24
    steps an iteration is 1536 transitions, minibatches of 384 (they use 4096 envs on a GPU)."""

    class_name: str = "PPO"
    num_learning_epochs: int = 5
    num_mini_batches: int = 4
    clip_param: float = 0.2
    gamma: float = 0.99
    lam: float = 0.95
    value_loss_coef: float = 1.0
    entropy_coef: float = 0.005
    learning_rate: float = 1e-3
    max_grad_norm: float = 1.0
    optimizer: str = "adam"
    use_clipped_value_loss: bool = True
    schedule: str = "adaptive"
    desired_kl: float = 0.01
    normalize_advantage_per_mini_batch: bool = False


@dataclass
class GaussianDistributionConfig:
    """The PPO actor's action distribution (rsl-rl's `GaussianDistribution`)."""

    class_name: str = "GaussianDistribution"
    # 0.3, not 1: at std 1 the action-rate penalty (-0.1 ||a_t - a_{t-1}||^2, about -4.6 per
    # step over 23 joints) outweighs the six tracking terms, returns go negative and PPO learns
    # to end episodes early (benchmarks/compare.py, 150 k steps: episode length fell from 27 to 9 steps)
    init_std: float = 0.3
    std_type: str = "scalar"


@dataclass
class PpoModelConfig:
    """An rsl-rl `MLPModel`: the PPO critic (and the actor, with its distribution).

    BeyondMimic / mjlab use [512, 256, 128] ELU. [256, 128]: a quarter of the FLOPs per sample
    for the 2 CPU cores, and with 1536 samples per iteration (not 4096 x 24) a smaller net has
    fewer parameters to fit from each batch. Observation normalization as in mjlab's trackers
    (our observations are raw: joint velocities of O(10) next to unit gravity).
    """

    class_name: str = "MLPModel"
    hidden_dims: list[int] = _mutable([256, 128])
    activation: str = "elu"
    obs_normalization: bool = True


@dataclass
class PpoActorConfig(PpoModelConfig):
    """The PPO actor: an `MLPModel` with a Gaussian action distribution."""

    distribution_cfg: GaussianDistributionConfig = field(default_factory=GaussianDistributionConfig)
    # None: rsl-rl's MLP of `hidden_dims`. Set by `mugen-train --student-from` to a distilled MuGen
    # student's architecture (`mugen_rl.finetune.StudentActorNetwork`, the only network allowed)
    network_cfg: dict | None = None


@dataclass
class PpoFinetuneConfig:
    """A ppo run from a distilled MuGen student (`mugen-train --algo ppo --student-from CK`,
    `mugen_rl.finetune`; beyond the paper): the first ``critic_warmup_iterations`` train the
    critic alone (the actor frozen, so a fresh critic's advantages cannot wreck it), and the
    actor's Gaussian starts at ``init_std`` (instead of ``actor.distribution_cfg.init_std``):
    MuGen's rollout noise ``algorithm.action_noise_std``, as N(0, 0.3) makes a distilled student
    fall (models/g1_lafan1_ablation/README.md, "Known weaknesses"). When the actor starts
    learning, PPO's learning rate (actor and critic share rsl-rl's optimizer) is set to
    ``learning_rate``, from which its adaptive schedule goes on: at the critic's 1e-3 the first
    minibatches moved every weight of a distilled student by ~1e-3 (Adam's first steps are
    ~lr per weight) before the schedule could react, and the training episodes fell from 440 to
    35 steps within 5 iterations (g1_lafan1_ablation, 2026-12-23)."""

    critic_warmup_iterations: int = 50
    init_std: float = 0.05
    learning_rate: float = 1e-5
    #: RL+BC (`mugen_rl.finetune.TeacherBC`): > 0 fits the actor to the checkpoint's frozen teacher
    #: after each PPO update from the warm-up's end on, with its own Adam at this rate; 0: PPO alone
    teacher_bc_learning_rate: float = 0.0
    teacher_bc_epochs: int = 1


@dataclass
class PpoConfig:
    """algo "ppo": rsl-rl-lib's OnPolicyRunner config (6.x layout) less the shared top-level
    keys; `rsl_rl_runner_config` assembles the dict the runner gets. Defaults from the PPO
    trackers of BeyondMimic (HybridRobotics/whole_body_tracking) and mjlab (mujocolab/mjlab)
    where they fit a 2-core CPU."""

    # actor on the deployable student observation, critic on the privileged teacher one
    # (asymmetric actor-critic; the same split as MuGen's teacher / student)
    obs_groups: dict[str, list[str]] = _mutable({"actor": ["student"], "critic": ["teacher"]})
    algorithm: PpoAlgorithmConfig = field(default_factory=PpoAlgorithmConfig)
    actor: PpoActorConfig = field(default_factory=PpoActorConfig)
    critic: PpoModelConfig = field(default_factory=PpoModelConfig)
    check_for_nan: bool = True
    finetune: PpoFinetuneConfig = field(default_factory=PpoFinetuneConfig)
    #: when the run ends (not interrupted), also write ``model_swa<i>-<j>.pt``: the actor averaged over
    #: the run's checkpoints from iteration A on (`mugen_rl.averaging`, as ``mugen-average``); None: off
    average_from: int | None = None


@dataclass
class SkillCommandConfig:
    """algo skills: uniform ranges of the commands (heading-frame v_x, v_y in m/s, yaw rate in
    rad/s), redrawn per env every ``resample_s`` seconds and at each episode's start. v_x up to
    2 m/s: LAFAN1's walks go at 1-1.5 m/s, its runs faster."""

    lin_vel_x: list[float] = _mutable([-0.3, 2.0])
    lin_vel_y: list[float] = _mutable([-0.3, 0.3])
    yaw_rate: list[float] = _mutable([-0.8, 0.8])
    resample_s: float = 5.0
    #: shares of the draws that stand, (0, 0, 0), and that turn in place, (0, 0, yaw rate from its
    #: range): Isaac Lab's ``UniformVelocityCommandCfg.rel_standing_envs`` and the same for turns
    standing_ratio: float = 0.0
    turning_ratio: float = 0.0


@dataclass
class SkillRewardConfig:
    """algo skills: legged_gym's velocity-tracking terms, weight x exp(-error^2 / sigma)
    (``tracking_lin_vel`` 1.0, ``tracking_ang_vel`` 0.5, sigma 0.25), and a penalty on a fall."""

    lin_vel_weight: float = 1.0
    yaw_rate_weight: float = 0.5
    sigma: float = 0.25
    fall_penalty: float = -2.0


@dataclass
class SkillsConfig:
    """algo skills (`mugen_rl.skills`): episodes of ``episode_s`` from random frames of the
    checkpoint's training clips, its commands and reward. PPO's own settings are
    ``ppo.algorithm`` and the critic ``ppo.critic``; the actor is the checkpoint's prior."""

    episode_s: float = 20.0
    commands: SkillCommandConfig = field(default_factory=SkillCommandConfig)
    reward: SkillRewardConfig = field(default_factory=SkillRewardConfig)


def _trainer_env() -> EnvConfig:
    """`EnvConfig`'s defaults, with the trainer's two differences: the per-step tensor work
    compiled (it pays over a training run) and no final observations (no runner reads them)."""
    return EnvConfig(compile=True, final_obs=False)


@dataclass
class TrainConfig:
    """A whole training run: the shared settings, each algorithm's sections and the env."""

    algo: str = "mugen"  # one of KNOWN_ALGOS
    task: str | None = None
    seed: int = 1
    device: str = "cpu"
    run_name: str = ""
    motion_dir: str | None = None  # LAFAN1 tasks: folder of Unitree's retargeted CSVs
    motion_lib: str | None = None  # a saved MotionLibrary .npz to train on instead of the task's motions
    teacher_from: str | None = None  # mugen-train --teacher-from: the checkpoint whose teacher this run started from
    student_from: str | None = None  # mugen-train --student-from: the MuGen checkpoint a ppo run fine-tunes
    skills_from: str | None = None  # mugen-train --skills-from: the MuGen checkpoint whose codebook algo skills uses
    # 64 envs x 24 steps = 1536 transitions per iteration: the "1-2 k newly collected
    # transitions" per round of updates of MoConVQ-style training; 64 MuJoCo envs step at ~3000 steps/s on
    # 2 cores, so collection is ~0.5 s of an iteration (the updates are the cost).
    num_envs: int = 64
    num_steps_per_env: int = 24
    # measured on this 2-core CPU (LAFAN1 walking, 64 envs): a pretrain / warmup iteration
    # takes ~5.5 s (median; contention from neighbours makes the mean ~8 s), a distill / post
    # iteration ~1-1.5 s. 300 + 150 iterations: ~30 min, under 45 min when contended.
    max_iterations: int = 450
    save_interval: int = 50
    # buff_len 256 (Tab. hyper) steps per env: 64 x 256 = 16 k transitions, the last ~10
    # iterations (~110 MB of records).
    buffer_steps: int = 256
    # the world model and the teacher sample clips from the newest this-many steps per env
    # (None: the whole buffer); with buffer_steps > 256 the student and the prior see older
    # data while the world model and teacher keep Tab. hyper's buff_len of 256
    model_buffer_steps: int | None = None
    schedule: ScheduleConfig = field(default_factory=ScheduleConfig)
    policy: PolicyConfig = field(default_factory=PolicyConfig)
    world_model: WorldModelConfig = field(default_factory=WorldModelConfig)
    prior: PriorConfig = field(default_factory=PriorConfig)
    algorithm: AlgorithmConfig = field(default_factory=AlgorithmConfig)
    ppo: PpoConfig = field(default_factory=PpoConfig)
    skills: SkillsConfig = field(default_factory=SkillsConfig)
    # "tensorboard" or "wandb" (rsl-rl's WandbLogWriter: TensorBoard events and a W&B run), both
    # algorithms (mugen_rl.logger); wandb_project names the W&B project
    logger: str = "tensorboard"
    wandb_project: str = "mugen"
    env: EnvConfig = field(default_factory=_trainer_env)
