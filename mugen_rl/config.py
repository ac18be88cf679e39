"""The training configuration (mjlab-style): defaults, task overrides, merging, validation.

A resolved config is a plain JSON-able dict. `default_config()` is the typed defaults of
`mugen_rl.config_types` as one (``dataclasses.asdict(TrainConfig())``). `resolve_config(task,
*overrides)` starts from it, merges the task's trainer overrides (`mugen_rl.tasks`) and env
overrides (`mugen_gym.tasks.get_task(task).env`) and then each override dict in turn, with
`deep_merge`, which refuses keys the defaults do not have (a typo is an error, not a silently
ignored setting). The ``env`` section holds every `mugen_gym.env_config.EnvConfig` field.
"""

from __future__ import annotations

import copy
import dataclasses

from mugen_gym.env_config import EnvConfig
from mugen_gym.tasks import get_task
from mugen_rl.config_types import ALGO_BOTTLENECK, KNOWN_ALGOS, TrainConfig
from mugen_rl.tasks import TRAINER_OVERRIDES

FORMAT_VERSION = 1


#: the one network a ppo config's ``actor.network_cfg`` may name (`mugen_rl.finetune`)
STUDENT_ACTOR_NETWORK = "mugen_rl.finetune:StudentActorNetwork"


class ConfigError(ValueError):
    """A configuration the user wrote is invalid (unknown key, wrong type)."""


def default_config() -> dict:
    """The defaults as the plain dict the runtime reads: ``dataclasses.asdict(TrainConfig())``."""
    return dataclasses.asdict(TrainConfig())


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
    """Defaults <- task (trainer overrides of `mugen_rl.tasks`, if any; env overrides of
    `mugen_gym.tasks`) <- each override; validated; ``task`` set."""
    cfg = default_config()
    if task is not None:
        env = get_task(task).env  # an unknown task: UnknownTaskError
        cfg = deep_merge(cfg, TRAINER_OVERRIDES.get(task))
        cfg = deep_merge(cfg, {"env": env})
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
    _validate_skills(cfg)
    ms = cfg["schedule"]["milestones"]
    if len(ms) != 3 or not all(isinstance(m, int) for m in ms) or not 0 <= ms[0] <= ms[1] < ms[2]:
        raise ConfigError(f"schedule.milestones must be 3 integers 0 <= ms1 <= ms2 < ms3, got {ms}")
    if cfg["schedule"]["adaptive_sampling_from"] < 0:
        raise ConfigError(f"schedule.adaptive_sampling_from must be an iteration >= 0, "
                          f"got {cfg['schedule']['adaptive_sampling_from']}")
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
    for key in ("beta_smooth_warmup", "student_stages_noise_std"):
        v = a[key]
        if v is not None and (isinstance(v, bool) or not isinstance(v, (int, float)) or v < 0):
            raise ConfigError(f"algorithm.{key} must be None or a number >= 0, got {v!r}")
    for key in ("student_average_decay", "teacher_average_decay"):
        v = a[key]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0 <= v < 1:
            raise ConfigError(f"algorithm.{key} must be a number in [0, 1), got {v!r}")
    for key, least in (("num_student_wm_updates", 0), ("teacher_selection_window", 0),
                       ("teacher_selection_every", 1), ("teacher_selection_envs", 1)):
        n = a[key]
        if isinstance(n, bool) or not isinstance(n, int) or n < least:
            raise ConfigError(f"algorithm.{key} must be an integer >= {least}, got {n!r}")
    if a["optimizer"] not in ("adam", "radam"):
        raise ConfigError(f"algorithm.optimizer must be 'adam' or 'radam', got {a['optimizer']!r}")
    if a["student_records"] not in ("uniform", "clips"):
        raise ConfigError(f"algorithm.student_records must be 'uniform' or 'clips', got {a['student_records']!r}")
    if a["student_records"] == "uniform" and a["gamma"] != 1.0:
        raise ConfigError("algorithm.student_records 'uniform' drops the order of Eq. 4's steps: it needs "
                          f"gamma = 1 (got {a['gamma']}); use 'clips'")
    if a["student_decoder_init"] not in ("random", "teacher"):
        raise ConfigError(f"algorithm.student_decoder_init must be 'random' or 'teacher', "
                          f"got {a['student_decoder_init']!r}")
    from mugen_gym.observation_layout import TEACHER_FRAME

    known = [seg.name for seg in TEACHER_FRAME]
    for key in ("teacher_hidden", "teacher_decoder_hidden"):
        bad = [n for n in cfg["policy"][key] if n not in known]
        if bad:
            raise ConfigError(f"policy.{key}: unknown segment(s) {', '.join(map(repr, bad))}; "
                              f"the teacher's state frame has {', '.join(known)}")
    pol = cfg["policy"]
    for k in ("student_encoder_hidden", "student_decoder_hidden", "student_estimator_hidden"):
        v = pol[k]
        if v is not None and not (isinstance(v, list) and v and all(isinstance(n, int) and n > 0 for n in v)):
            raise ConfigError(f"policy.{k} must be None or a non-empty list of positive integers, got {v!r}")
    e = pol["student_emb_dim"]
    if e is not None and not (isinstance(e, int) and e > 0):
        raise ConfigError(f"policy.student_emb_dim must be None or a positive integer, got {e!r}")
    if a["student_decoder_init"] == "teacher" and any(
            pol[f"student_{k}"] not in (None, pol[k]) for k in ("emb_dim", "decoder_hidden")):
        raise ConfigError("algorithm.student_decoder_init 'teacher' copies the teacher's decoder: it needs "
                          "policy.student_emb_dim and policy.student_decoder_hidden equal to the teacher's (or None)")
    for key in ("teacher_hidden", "teacher_decoder_hidden"):
        if pol["student_estimator_hidden"] is not None and pol[key]:
            raise ConfigError("policy.student_estimator_hidden estimates the teacher's whole state: it needs "
                              f"policy.{key} empty, got {pol[key]}")
    if a["beta_estimate"] < 0:
        raise ConfigError(f"algorithm.beta_estimate must be >= 0, got {a['beta_estimate']}")
    if a["teacher_frame"] not in ("own", "target"):
        raise ConfigError(f"algorithm.teacher_frame must be 'own' or 'target', got {a['teacher_frame']!r}")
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


def _validate_skills(cfg: dict) -> None:
    if (cfg["algo"] == "skills") != bool(cfg["skills_from"]):
        raise ConfigError("algo 'skills' trains over a MuGen checkpoint's codebook: it needs skills_from "
                          "(mugen-train --algo skills --skills-from CK), and skills_from needs algo 'skills'")
    s = cfg["skills"]
    for key in ("lin_vel_x", "lin_vel_y", "yaw_rate"):
        r = s["commands"][key]
        if not (isinstance(r, list) and len(r) == 2 and all(isinstance(v, (int, float)) for v in r) and r[0] <= r[1]):
            raise ConfigError(f"skills.commands.{key} must be [low, high] with low <= high, got {r!r}")
    shares = (s["commands"]["standing_ratio"], s["commands"]["turning_ratio"])
    if not (min(shares) >= 0 and sum(shares) <= 1):
        raise ConfigError(f"skills.commands.standing_ratio and turning_ratio must be >= 0 with a sum <= 1, got "
                          f"{shares[0]!r} and {shares[1]!r}")
    if not (s["commands"]["resample_s"] > 0 and s["episode_s"] > 0 and s["reward"]["sigma"] > 0):
        raise ConfigError("skills.commands.resample_s, skills.episode_s and skills.reward.sigma must be > 0")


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
    network = p["actor"]["network_cfg"]
    if network is not None and (not isinstance(network, dict) or network.get("class_name") != STUDENT_ACTOR_NETWORK):
        # rsl-rl imports whatever class a config names: only ours may come from a config.json
        raise ConfigError(f"ppo.actor.network_cfg must be None or name class_name {STUDENT_ACTOR_NETWORK!r} "
                          f"(set by mugen-train --student-from), got {network!r}")
    f = p["finetune"]
    if (f["critic_warmup_iterations"] < 0 or f["init_std"] <= 0 or f["learning_rate"] <= 0
            or f["teacher_bc_learning_rate"] < 0 or not isinstance(f["teacher_bc_epochs"], int)
            or f["teacher_bc_epochs"] < 1):
        raise ConfigError(f"ppo.finetune needs critic_warmup_iterations >= 0, init_std > 0, learning_rate > 0, "
                          f"teacher_bc_learning_rate >= 0 and teacher_bc_epochs >= 1, got {f!r}")
    a = p["algorithm"]
    if not isinstance(a["num_mini_batches"], int) or a["num_mini_batches"] < 1:
        raise ConfigError(f"ppo.algorithm.num_mini_batches must be a positive integer, got {a['num_mini_batches']!r}")
    start = p["average_from"]
    if start is not None and (not isinstance(start, int) or isinstance(start, bool) or start < 0):
        raise ConfigError(f"ppo.average_from must be null or an iteration >= 0, got {start!r}")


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
    if cfg["algo"] in ("ppo", "skills"):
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
