"""The training configuration in one place (mjlab-style): defaults, task overrides, merging.

A resolved config is a plain JSON-able dict. `resolve_config(task, *overrides)` starts
from `DEFAULT_CONFIG`, merges the task's ``runner`` and ``env`` overrides
(`mugen_gym.tasks.get_task(task)`) and then each override dict in turn, with
`deep_merge`, which refuses keys the defaults do not have (a typo is an error, not a
silently ignored setting). The ``env`` section holds every `mugen_gym.env.EnvConfig` field.

Sizing. The paper's Tab. hyper (1024 envs; batch sizes 512 / 1024 / 1024 sequences;
512-wide networks) is for a GPU. The defaults below are sized for a 2-core CPU and a
training run of about an hour: see the comments next to each value. The paper's method
constants (clip lengths 24 / 24 / 32, lr 2e-4, gamma 1, W_W, W_T, beta_1..beta_4) are kept.
"""

from __future__ import annotations

import copy
import dataclasses
from typing import Any

#: Algorithms. "mugen", "vae", "mlp": the MuGen trainer (`mugen_rl.runner.MuGenRunner`) with
#: the policy bottleneck below; "vae" / "mlp" are the paper's ablation baselines (App.
#: "Ablation Baselines"), the same model-based algorithm with another bottleneck. "ppo": the
#: model-free baseline, rsl-rl's own `OnPolicyRunner` / `PPO` on the same env and reward
#: (`mugen_rl.ppo`), configured by the ``ppo`` section. The top-level ``num_envs``,
#: ``num_steps_per_env``, ``max_iterations``, ``save_interval``, ``seed``, ``env`` are shared, so
#: the defaults give every algorithm the same env-step budget.
ALGO_BOTTLENECK = {"mugen": "vq", "vae": "vae", "mlp": "none"}
KNOWN_ALGOS = (*ALGO_BOTTLENECK, "ppo")
#: the sections only the MuGen trainer reads (ignored by "ppo") and the one only "ppo" reads
MUGEN_SECTIONS = ("schedule", "policy", "world_model", "prior", "algorithm", "buffer_steps")
PPO_SECTIONS = ("ppo",)
FORMAT_VERSION = 1


class ConfigError(ValueError):
    """A configuration the user wrote is invalid (unknown key, wrong type)."""


def _env_defaults() -> dict:
    """`EnvConfig`'s defaults, with the trainer's two differences: the per-step tensor work
    compiled (it pays over a training run) and no final observations (no runner reads them)."""
    from mugen_gym.env import EnvConfig

    return {**dataclasses.asdict(EnvConfig()), "compile": True, "final_obs": False}


DEFAULT_CONFIG: dict[str, Any] = {
    "algo": "mugen",
    "task": None,
    "seed": 1,
    "device": "cpu",
    "run_name": "",
    "motion_dir": None,  # LAFAN1 tasks: folder of Unitree's retargeted CSVs
    "motion_lib": None,  # a saved MotionLibrary .npz to train on instead of the task's motions
    "teacher_from": None,  # mugen-train --teacher-from: the checkpoint whose teacher this run started from
    # 64 envs x 24 steps = 1536 transitions per iteration: the "1-2 k newly collected
    # transitions" per round of updates of MoConVQ-style training; 64 MuJoCo envs step at ~3000 steps/s on
    # 2 cores, so collection is ~0.5 s of an iteration (the updates are the cost).
    "num_envs": 64,
    "num_steps_per_env": 24,
    # measured on this 2-core CPU (LAFAN1 walking, 64 envs): a pretrain / warmup iteration
    # takes ~5.5 s (median; contention from neighbours makes the mean ~8 s), a distill / post
    # iteration ~1-1.5 s. 300 + 150 iterations: ~30 min, under 45 min when contended.
    "max_iterations": 450,
    "save_interval": 50,
    # buff_len 256 (Tab. hyper) steps per env: 64 x 256 = 16 k transitions, the last ~10
    # iterations (~110 MB of records).
    "buffer_steps": 256,
    # the world model and the teacher sample clips from the newest this-many steps per env
    # (None: the whole buffer); with buffer_steps > 256 the student and the prior see older
    # data while the world model and teacher keep Tab. hyper's buff_len of 256
    "model_buffer_steps": None,
    "schedule": {
        # pretrain [0, 100): world model + teacher; warmup [100, 300): + student;
        # distill [300, 400): teacher hands over linearly; post >= 400: student only.
        # The world model is the slow learner (after 50 iterations its one-step error barely
        # beats a constant-velocity guess), so most of the budget goes to the first two stages.
        "milestones": [100, 300, 400],
        "smooth_transition": True,  # False: teacher probability jumps to 0 at ms2 (paper's ablation)
    },
    "policy": {
        "bottleneck": None,  # None: from "algo" (ALGO_BOTTLENECK)
        # half the width of networks.LatentPolicy's defaults: the CPU does 4x fewer FLOPs per
        # layer, and the 24-step rollouts through the world model dominate the update time
        "emb_dim": 128,
        "encoder_hidden": [256, 256],
        "decoder_hidden": [256, 256],
        "code_dim": 32,
        "num_codes": 256,  # perplexity ~200 of 256 after 80 iterations on LAFAN1 walking
        "activation": "elu",
        "ema_decay": 0.99,  # VQ-VAE App. A.1 (van den Oord et al. 2017), MoConVQ
        # a code is dead (restarted at an encoder output) below this fraction of the uniform
        # usage share; dead_threshold: the older absolute EMA count (0.5 with 128 rows per
        # update and 256 codes is the uniform share itself: 235 of 256 codes of models/g1_walk
        # were below it), kept for checkpoints trained with it
        "dead_fraction": 0.03,
        "dead_threshold": None,
        "vae_beta": 0.05,  # KL weight of the "vae" baseline (not given by the paper)
        # inputs of teacher, student and prior normalized by statistics fixed from the first data
        # (as the world model's, ControlVAE / MoConVQ); the raw features mix metres, rad/s and 6-D rotations
        "obs_normalization": True,
        "obs_std_floor": 0.1,
    },
    "world_model": {
        "hidden": [256, 256, 256],  # ControlVAE / MoConVQ use 4 x 512; 3 x 256 for the CPU
        "activation": "elu",
        "in_std_floor": 0.1,
    },
    "prior": {"hidden": [256, 256], "activation": "elu"},
    "algorithm": {
        # torch.compile the world-model step and the rollouts' per-step features and losses:
        # world-model / teacher updates 3.1x / 2.7x faster on the 2-core CPU, after a one-off
        # compile of ~2 min (cached on disk by PyTorch: seconds in later runs)
        "compile": True,
        "optimizer": "adam",  # "adam" or "radam" (ControlVAE / MoConVQ)
        "learning_rate": 2e-4,  # Tab. hyper
        "max_grad_norm": 1.0,  # ControlVAE / MoConVQ
        "max_nonfinite_skips": 20,  # raise after this many consecutive non-finite gradients
        "gamma": 1.0,  # Tab. hyper
        # Eq. 2: l_W = 24, W_W = [2, 1, 10, 5]. Batch sizes: Tab. hyper's 512 / 1024 / 1024
        # are GPU-sized. On 2 cores an update is overhead-bound (thousands of small ops in a
        # 24-step rollout): 128 sequences cost ~1.5x 64 (WM ~0.3 s, teacher ~0.55 s per update),
        # 256 ~2.5x. 8 WM + 4 teacher updates of 128 per 1536 new transitions: ~4.6 s; more
        # world-model updates because the world model limits the teacher early on.
        "wm_horizon": 24,
        "wm_weights": [2.0, 1.0, 10.0, 5.0],
        "wm_batch_size": 128,
        "num_wm_updates": 8,
        "wm_action_std_floor": 1.0,  # see MuGen.initialize
        # Eq. 3: l_T = 24, W_T = [2, 1, 0.5/3, 0.5/3] * 0.1
        "teacher_horizon": 24,
        "teacher_weights": [0.2, 0.1, 0.5 / 30, 0.5 / 30],
        # L_rec's frame (mugen_rl.state.state_errors): "own", each state in its own root heading
        # frame (paper App. "Global Space"), or "target", the reference's frame, which also
        # charges the root's accumulated drift at every step and never saturates
        "teacher_frame": "own",
        "teacher_batch_size": 128,
        "num_teacher_updates": 4,
        "beta_commit": 0.05,  # beta_1
        "beta_smooth": 0.01,  # beta_2 of Tab. hyper (smoothness ||a_t - a_{t-1}||)
        "beta_l2": 0.001,  # beta_3 of Tab. hyper (||a_t||)
        # a = mean + N(0, 0.05) in world-model rollouts and in the env (ControlVAE); 0 in rollouts
        # samples from the policy's own std instead (the env then gets the mean)
        "action_noise_std": 0.05,
        # Eq. 4: l_S = 32, beta_4 = 1
        "student_horizon": 32,
        "student_batch_size": 64,  # x 32 steps = 2048 samples per minibatch (~40 ms per update)
        "num_student_updates": 16,  # cheap: distill / post iterations are mostly env stepping
        "beta_align": 1.0,
        # the student's l_S records per sample: "uniform", drawn one by one from the whole buffer
        # (every stored record equally likely; Eq. 4 is per step), or "clips", l_S consecutive
        # records of one episode (Alg. 2's clips); "clips" is needed for gamma < 1
        "student_records": "uniform",
        # Polyak average of the student's weights, per iteration (MuGen.update_student_average);
        # the average is the deployed student. 0: off (the deployed student is the trained one)
        "student_average_decay": 0.0,
        # redraw the student obs' sensor noise each time a record is replayed (MuGen.resample_student_noise)
        "resample_student_noise": False,
        # code prior (Sec. "Generation Ability"), trained on the side at a low rate
        "prior_batch_size": 256,
        "num_prior_updates": 1,
        "init_samples": 4096,  # records for the world-model normalization and the k-means codebook init
    },
    # algo "ppo": rsl-rl-lib's OnPolicyRunner config (5.x layout) less the shared keys above;
    # `rsl_rl_runner_config` assembles the dict the runner gets. Defaults from the PPO
    # trackers of BeyondMimic (HybridRobotics/whole_body_tracking) and mjlab (mujocolab/mjlab)
    # where they fit a 2-core CPU:
    "ppo": {
        # actor on the deployable student observation, critic on the privileged teacher one
        # (asymmetric actor-critic; the same split as MuGen's teacher / student)
        "obs_groups": {"actor": ["student"], "critic": ["teacher"]},
        "algorithm": {
            "class_name": "PPO",
            # 5 epochs x 4 minibatches, clip 0.2, gamma 0.99, lambda 0.95, lr 1e-3 adaptive on
            # KL 0.01, entropy 0.005 (BeyondMimic / mjlab). With the shared 64 envs x 24 steps an iteration
            # is 1536 transitions, minibatches of 384 (they use 4096 envs on a GPU)
            "num_learning_epochs": 5,
            "num_mini_batches": 4,
            "clip_param": 0.2,
            "gamma": 0.99,
            "lam": 0.95,
            "value_loss_coef": 1.0,
            "entropy_coef": 0.005,
            "learning_rate": 1e-3,
            "max_grad_norm": 1.0,
            "optimizer": "adam",
            "use_clipped_value_loss": True,
            "schedule": "adaptive",
            "desired_kl": 0.01,
            "normalize_advantage_per_mini_batch": False,
        },
        # BeyondMimic / mjlab: [512, 256, 128] ELU. [256, 128]: a quarter of the FLOPs per sample for the
        # 2 CPU cores, and with 1536 samples per iteration (not 4096 x 24) a smaller net has
        # fewer parameters to fit from each batch. Observation normalization as in mjlab's
        # trackers (our observations are raw: joint velocities of O(10) next to unit gravity).
        # init_std 0.3, not 1: at std 1 the action-rate penalty (-0.1 ||a_t - a_{t-1}||^2, about
        # -4.6 per step over 23 joints) outweighs the six tracking terms, returns go negative and
        # PPO learns to end episodes early (benchmarks/compare.py, 150 k steps: episode length
        # fell from 27 to 9 steps)
        "actor": {"class_name": "MLPModel", "hidden_dims": [256, 128], "activation": "elu",
                  "obs_normalization": True,
                  "distribution_cfg": {"class_name": "GaussianDistribution", "init_std": 0.3, "std_type": "scalar"}},
        "critic": {"class_name": "MLPModel", "hidden_dims": [256, 128], "activation": "elu",
                   "obs_normalization": True},
        "check_for_nan": True,
    },
    # "tensorboard" or "wandb" (rsl-rl's WandbLogWriter: TensorBoard events and a W&B run), both
    # algorithms (mugen_rl.logger); wandb_project names the W&B project
    "logger": "tensorboard",
    "wandb_project": "mugen",
    "env": None,  # filled with the EnvConfig fields by default_config()
}


def default_config() -> dict:
    """A deep copy of `DEFAULT_CONFIG` with the ``env`` section filled from `EnvConfig`."""
    cfg = copy.deepcopy(DEFAULT_CONFIG)
    cfg["env"] = _env_defaults()
    return cfg


def deep_merge(base: dict, override: dict | None, path: str = "") -> dict:
    """A new dict: `base` with `override` merged in recursively.

    Every key of `override` must exist in `base` (``ConfigError`` naming the dotted key
    otherwise); a dict may only replace a dict, and then merges into it.
    """
    out = copy.deepcopy(base)
    for k, v in (override or {}).items():
        where = f"{path}{k}"
        if k not in base:
            known = ", ".join(sorted(map(str, base)))
            raise ConfigError(f"unknown config key {where!r} (known at this level: {known})")
        if isinstance(base[k], dict):
            if not isinstance(v, dict):
                raise ConfigError(f"config key {where!r} must be a dict, got {type(v).__name__}")
            out[k] = deep_merge(base[k], v, where + ".")
        else:
            _check_type(where, base[k], v)
            out[k] = copy.deepcopy(v)
    return out


def _check_type(where: str, default, value) -> None:
    """A value of the default's type (an int where a float is expected too); None only where the
    default is None or in the env section, whose optional fields `EnvConfig.validate` checks."""
    if default is None or (value is None and where.startswith("env.")):
        return
    if isinstance(default, bool) or isinstance(value, bool):
        ok = isinstance(default, bool) and isinstance(value, bool)
    elif isinstance(default, float):
        ok = isinstance(value, (int, float))
    else:
        ok = isinstance(value, type(default))
    if not ok:
        raise ConfigError(f"config key {where!r} must be a {type(default).__name__} like its default "
                          f"{default!r}, got {value!r}")


def resolve_config(task: str | None = None, *overrides: dict | None) -> dict:
    """Defaults <- task (``runner``, ``env``) <- each override; validated; ``task`` set."""
    cfg = default_config()
    if task is not None:
        from mugen_gym.tasks import get_task

        t = get_task(task)
        cfg = deep_merge(cfg, t.runner)
        cfg = deep_merge(cfg, {"env": t.env})
        cfg["task"] = task
    for o in overrides:
        cfg = deep_merge(cfg, o)
    return validate_config(cfg)


def validate_config(cfg: dict) -> dict:
    """Checks values and fills derived ones (the bottleneck from ``algo``); returns cfg. Any
    value that does not fit is a `ConfigError`, never another exception."""
    try:
        return _validate(cfg)
    except ConfigError:
        raise
    except (TypeError, ValueError, KeyError, IndexError, AttributeError) as e:
        raise ConfigError(f"invalid config ({type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''})") from None


def _validate(cfg: dict) -> dict:
    if cfg["algo"] not in KNOWN_ALGOS:
        raise ConfigError(f"unknown algo {cfg['algo']!r}; known: {', '.join(KNOWN_ALGOS)}")
    if cfg["algo"] in ALGO_BOTTLENECK:
        want = ALGO_BOTTLENECK[cfg["algo"]]
        if cfg["policy"]["bottleneck"] is None:
            cfg["policy"]["bottleneck"] = want
        elif cfg["policy"]["bottleneck"] != want:
            raise ConfigError(f"algo {cfg['algo']!r} has bottleneck {want!r}, the config says "
                              f"policy.bottleneck {cfg['policy']['bottleneck']!r} (set algo instead)")
    _validate_ppo(cfg["ppo"])
    ms = cfg["schedule"]["milestones"]
    if len(ms) != 3 or not all(isinstance(m, int) for m in ms) or not 0 <= ms[0] <= ms[1] < ms[2]:
        raise ConfigError(f"schedule.milestones must be 3 integers 0 <= ms1 <= ms2 < ms3, got {ms}")
    for k in ("num_envs", "num_steps_per_env", "save_interval", "buffer_steps"):
        if not isinstance(cfg[k], int) or cfg[k] < 1:
            raise ConfigError(f"{k} must be a positive integer, got {cfg[k]!r}")
    m, a = cfg["model_buffer_steps"], cfg["algorithm"]
    if m is not None and (not isinstance(m, int) or m < max(a["wm_horizon"] + 1, a["teacher_horizon"])):
        raise ConfigError(f"model_buffer_steps must be None or an integer of at least the world model's and the "
                          f"teacher's clip length, got {m!r} (a value >= buffer_steps means the whole buffer)")
    a = cfg["algorithm"]
    need = max(a["wm_horizon"] + 1, a["teacher_horizon"], a["student_horizon"])
    if cfg["buffer_steps"] < need:
        raise ConfigError(f"buffer_steps {cfg['buffer_steps']} is shorter than the longest clip ({need} steps)")
    from mugen_rl.logger import LOGGERS

    if cfg["logger"] not in LOGGERS:
        raise ConfigError(f"logger must be one of {', '.join(LOGGERS)}, got {cfg['logger']!r}")
    if a["optimizer"] not in ("adam", "radam"):
        raise ConfigError(f"algorithm.optimizer must be 'adam' or 'radam', got {a['optimizer']!r}")
    if a["student_records"] not in ("uniform", "clips"):
        raise ConfigError(f"algorithm.student_records must be 'uniform' or 'clips', got {a['student_records']!r}")
    if a["student_records"] == "uniform" and a["gamma"] != 1.0:
        raise ConfigError("algorithm.student_records 'uniform' drops the order of Eq. 4's steps: it needs "
                          f"gamma = 1 (got {a['gamma']}); use 'clips'")
    if a["teacher_frame"] not in ("own", "target"):
        raise ConfigError(f"algorithm.teacher_frame must be 'own' or 'target', got {a['teacher_frame']!r}")
    from mugen_gym.env import EnvConfig

    try:
        EnvConfig.from_dict(cfg["env"])
    except KeyError as e:
        raise ConfigError(f"env: {e.args[0]}") from None
    except ValueError as e:
        raise ConfigError(f"env: {e}") from None
    if not isinstance(cfg["seed"], int) or not 0 <= cfg["seed"] < 2 ** 32:
        raise ConfigError(f"seed must be an integer in [0, 2^32) (numpy's seeds), got {cfg['seed']!r}")
    if not isinstance(cfg["max_iterations"], int) or cfg["max_iterations"] < 1:
        raise ConfigError(f"max_iterations must be a positive integer, got {cfg['max_iterations']!r}")
    return cfg


def _validate_ppo(p: dict) -> None:
    groups = p["obs_groups"]
    for role in ("actor", "critic"):
        g = groups.get(role)
        if not isinstance(g, list) or not g or not set(g) <= {"teacher", "student"}:
            raise ConfigError(f"ppo.obs_groups.{role} must be a non-empty list of 'teacher' / 'student', got {g!r}")
    if p["algorithm"]["class_name"] != "PPO":
        raise ConfigError(f"ppo.algorithm.class_name must be 'PPO' (rsl-rl's), got {p['algorithm']['class_name']!r}")
    for role in ("actor", "critic"):
        if p[role]["class_name"] != "MLPModel":
            raise ConfigError(f"ppo.{role}.class_name must be 'MLPModel' (what mugen-eval / mugen-export rebuild), "
                              f"got {p[role]['class_name']!r}")
    a = p["algorithm"]
    if not isinstance(a["num_mini_batches"], int) or a["num_mini_batches"] < 1:
        raise ConfigError(f"ppo.algorithm.num_mini_batches must be a positive integer, got {a['num_mini_batches']!r}")


def rsl_rl_runner_config(cfg: dict) -> dict:
    """The train_cfg dict for rsl-rl's `OnPolicyRunner` from a resolved ``ppo`` config: the
    ``ppo`` section plus the shared ``num_steps_per_env``, ``save_interval``, ``run_name`` and
    ``logger``. A fresh deep copy (the runner mutates it)."""
    from mugen_rl.logger import rsl_rl_logger_config

    p = copy.deepcopy(cfg["ppo"])
    return {"num_steps_per_env": cfg["num_steps_per_env"], "save_interval": cfg["save_interval"],
            "run_name": cfg["run_name"], "logger": rsl_rl_logger_config(cfg), "obs_groups": p["obs_groups"],
            "algorithm": p["algorithm"], "actor": p["actor"], "critic": p["critic"],
            "check_for_nan": p["check_for_nan"]}


def env_steps_per_iteration(cfg: dict) -> int:
    """Transitions one iteration collects: num_envs x num_steps_per_env (for MuGen not the first
    iteration, which also fills the replay buffer up to the longest clip, `first_iteration_steps`)."""
    return int(cfg["num_envs"]) * int(cfg["num_steps_per_env"])


def first_iteration_steps(cfg: dict) -> int:
    """Steps per env of the first iteration of a fresh run (MuGen: at least the longest clip)."""
    if cfg["algo"] == "ppo":
        return int(cfg["num_steps_per_env"])
    a = cfg["algorithm"]
    return max(int(cfg["num_steps_per_env"]), a["wm_horizon"] + 1, a["teacher_horizon"], a["student_horizon"])


def iterations_for_env_steps(cfg: dict, env_steps: int) -> int:
    """The fewest iterations (at least 1) of a fresh run that collect `env_steps` transitions."""
    first = first_iteration_steps(cfg) * int(cfg["num_envs"])
    if env_steps <= first:
        return 1
    per = env_steps_per_iteration(cfg)
    return 1 + -(-(env_steps - first) // per)


def env_steps_of(cfg: dict, iterations: int) -> int:
    """Transitions a fresh run collects in `iterations` iterations."""
    if iterations <= 0:
        return 0
    return first_iteration_steps(cfg) * int(cfg["num_envs"]) + (iterations - 1) * env_steps_per_iteration(cfg)
