"""Evaluation of a trained policy by the paper's protocol (Sec. "Ablation Study").

Protocol: every clip of a motion set is tracked by ``num_envs`` envs at once (the paper
uses 1024; our CPU default is 64), each env with its own domain-randomization draw
(Tab. domain), all from the clip's frame 0 to its last frame, without reset noise and
without resets: an env that falls (or whose simulation blows up) stays failed.

Metrics (pure functions on tensors, `summarize`):

- **SR**, survival rate: the fraction of envs that reach the clip's end without falling.
- **MJRE**, mean joint rotation error (rad): per env the time average of the per-step
  mean absolute joint angle error (`mugen_gym.tracking`, ``joint_rot``), then the mean
  over the *successful* envs (paper: "over successful rollouts").
- **MVE**, mean root linear velocity error (m/s): likewise per step ``root_vel``, time
  average per env, mean over the successful envs (the paper does not say; we use the
  same rollouts as MJRE). NaN when no env succeeded.

A set's numbers (`aggregate`) pool all its envs: SR weights each clip by its env count,
MJRE and MVE by its number of successful envs (all clips have the same env count, so SR
is the plain mean over clips). Clips of different lengths weigh the same per env.

Sets (`SET_SPLITS`): ``seen`` (the motions the checkpoint was trained on), ``unseen`` (the
task's test motions or any files given) and ``unseen_disjoint`` (a task's second test set,
sharing no frame with the training motions). Deterministic for a given seed.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
import torch
from torch import Tensor

from mugen_gym.observation_layout import STUDENT_FRAME_DIM, STUDENT_GOAL_DIM, TEACHER_FRAME_DIM, ObservationLayout
from mugen_gym.robot import JOINT_NAMES
from mugen_rl.runner import CheckpointError, check_checkpoint, is_rsl_rl_checkpoint, read_checkpoint_file

if TYPE_CHECKING:
    from mugen_gym.motion.library import MotionLibrary

ROLES = ("student", "teacher")
DEFAULT_NUM_ENVS = 64  # the paper uses 1024 envs per clip; 64 suits a 2-core CPU
PAPER_NUM_ENVS = 1024
#: evaluation set -> the task split it comes from (`mugen_gym.tasks.Task.motions`), in report order
SET_SPLITS = {"seen": "train", "unseen": "test", "unseen_disjoint": "disjoint"}


# ---------------------------------------------------------------------- metrics
def summarize(fell: Tensor, mjre_sum: Tensor, mve_sum: Tensor, steps: Tensor) -> dict:
    """SR, MJRE, MVE of N rollouts of one clip (module docstring).

    Args:
        fell: (N,) bool, the env fell (or blew up) before the clip's end.
        mjre_sum, mve_sum: (N,) sums over each env's steps of the per-step MJRE / MVE.
        steps: (N,) number of steps summed (the clip's steps for a successful env).
    Returns:
        dict with SR, MJRE, MVE (floats, NaN when no env succeeded), num_envs, num_success.
    """
    fell = torch.as_tensor(fell, dtype=torch.bool)
    ok = ~fell
    n, k = int(fell.numel()), int(ok.sum())
    if n == 0:
        raise ValueError("summarize: no rollouts")
    steps = torch.as_tensor(steps, dtype=torch.float64).clamp_min(1)
    mjre = torch.as_tensor(mjre_sum, dtype=torch.float64) / steps
    mve = torch.as_tensor(mve_sum, dtype=torch.float64) / steps
    return {"SR": k / n, "MJRE": float(mjre[ok].mean()) if k else math.nan,
            "MVE": float(mve[ok].mean()) if k else math.nan, "num_envs": n, "num_success": k}


def aggregate(clips: list[dict]) -> dict:
    """A set's SR, MJRE, MVE from its clips' `summarize` dicts: SR weighted by env count,
    MJRE / MVE by successful env count (the same as `summarize` over all the set's envs)."""
    if not clips:
        raise ValueError("aggregate: no clips")
    n = sum(c["num_envs"] for c in clips)
    k = sum(c["num_success"] for c in clips)

    def pooled(key):
        return sum(c[key] * c["num_success"] for c in clips if c["num_success"]) / k if k else math.nan

    return {"SR": sum(c["SR"] * c["num_envs"] for c in clips) / n, "MJRE": pooled("MJRE"), "MVE": pooled("MVE"),
            "num_envs": n, "num_success": k}


# ---------------------------------------------------------------------- checkpoints
@dataclass
class LoadedPolicy:
    """The networks of a checkpoint, ready for inference (no env, no optimizer state).

    ``alg`` is the `mugen_rl.algorithm.MuGen` the checkpoint restores; ``role`` picks
    the acting policy (for the student its Polyak average, `MuGen.update_student_average`).
    `act` maps env observations to the deterministic action (the mean) and the code
    indices (VQ only); `generate` is the reference-free policy
    (code prior -> codebook -> student decoder, paper Sec. "Generation Ability").
    """

    path: str
    role: str
    alg: object
    config: dict
    obs_dims: dict
    iteration: int

    @property
    def policy(self):
        return self.alg.student_average if self.role == "student" else self.alg.teacher

    @property
    def state_dim(self) -> int:
        return (self.alg.student_dims if self.role == "student" else self.alg.teacher_dims)[0]

    @property
    def codebook(self):
        return self.alg.codebook

    @property
    def prior(self):
        return self.alg.prior

    @property
    def bottleneck(self) -> str:
        return self.config["policy"]["bottleneck"]

    @property
    def num_codes(self) -> int | None:
        return int(self.codebook.num_codes) if self.codebook is not None else None

    @property
    def student_history(self) -> int:
        return int(self.obs_dims["student_history"])

    @torch.no_grad()
    def act(self, obs: dict[str, Tensor]) -> tuple[Tensor, Tensor | None]:
        """(actions (N, 23), code indices (N,) or None) from the env's observation dict."""
        x = obs[self.role]
        out = self.policy(x[..., :self.state_dim], x[..., self.state_dim:])
        return out.mean, out.indices

    @torch.no_grad()
    def generate(self, student_obs: Tensor, deterministic: bool = False) -> tuple[Tensor, Tensor]:
        """Reference-free actions: k ~ prior(k | proprioception), zq = codebook[k], student
        decoder; the goal part of the observation is ignored. Returns (actions, k)."""
        if self.prior is None or self.codebook is None:
            raise CheckpointError(f"{self.path}: reference-free generation needs a VQ checkpoint with a code "
                                  f"prior (this one has bottleneck {self.bottleneck!r})")
        state = student_obs[..., :self.alg.student_dims[0]]
        k = self.prior.sample(state, deterministic=deterministic)
        mean, _ = self.alg.student_average.decode(state, self.codebook.lookup(k))
        return mean, k

    def env_config(self, **overrides):
        """The checkpoint's `EnvConfig` (histories, control rate, ...), with overrides."""
        from mugen_gym.env import EnvConfig

        cfg = EnvConfig.from_dict(self.config["env"])
        for k, v in overrides.items():
            setattr(cfg, k, v)
        return cfg

    def describe(self) -> dict:
        return {"checkpoint": os.path.abspath(self.path), "role": self.role, "algo": self.config.get("algo"),
                "bottleneck": self.bottleneck, "num_codes": self.num_codes, "iteration": self.iteration,
                "task": self.config.get("task"), "motion_lib": self.config.get("motion_lib"),
                "student_history": self.student_history, "teacher_history": int(self.obs_dims["teacher_history"])}


@dataclass
class RslRlLoadedPolicy:
    """An rsl-rl (``algo: ppo``) checkpoint's actor, with `LoadedPolicy`'s interface.

    ``actor`` is rsl-rl's `MLPModel`, rebuilt from the run's ``config.json``
    (`mugen_rl.ppo.build_actor`); `act` gives its deterministic output (the Gaussian's mean)
    on the observation groups of ``ppo.obs_groups.actor`` (``student`` by default, so
    ``role`` is "student"). No codebook, no prior: `generate` is an error. ``iteration`` is
    the number of finished iterations (rsl-rl's ``iter`` + 1), as for MuGen checkpoints.
    """

    path: str
    role: str
    actor: torch.nn.Module
    config: dict
    obs_dims: dict
    iteration: int
    alg: None = None
    codebook: None = None
    prior: None = None
    num_codes: None = None
    bottleneck: None = None

    @property
    def groups(self) -> list[str]:
        return list(self.config["ppo"]["obs_groups"]["actor"])

    @property
    def policy(self):
        return self.actor

    @property
    def student_history(self) -> int:
        return int(self.obs_dims["student_history"])

    @torch.no_grad()
    def act(self, obs: dict[str, Tensor]) -> tuple[Tensor, None]:
        return self.actor({g: obs[g] for g in self.groups}), None

    def generate(self, student_obs: Tensor, deterministic: bool = False):
        raise CheckpointError(f"{self.path}: reference-free generation needs a VQ checkpoint with a code prior "
                              f"(algo mugen); this one is algo 'ppo'")

    env_config = LoadedPolicy.env_config

    def describe(self) -> dict:
        return {"checkpoint": os.path.abspath(self.path), "role": self.role, "algo": "ppo", "bottleneck": None,
                "num_codes": None, "iteration": self.iteration, "rsl_rl_iter": self.iteration - 1,
                "task": self.config.get("task"), "motion_lib": self.config.get("motion_lib"),
                "student_history": self.student_history, "teacher_history": int(self.obs_dims["teacher_history"]),
                "actor_obs_groups": self.groups}


def load_rsl_rl_policy(path: str, role: str = "student") -> RslRlLoadedPolicy:
    """The actor of an rsl-rl (ppo) checkpoint for inference (see `RslRlLoadedPolicy`)."""
    from mugen_rl.ppo import build_actor, load_rsl_rl_checkpoint, obs_dims_of

    ckpt, cfg = load_rsl_rl_checkpoint(path)
    groups = list(cfg["ppo"]["obs_groups"]["actor"])
    if groups != [role]:
        raise CheckpointError(f"{path}: a ppo checkpoint has one policy, its actor on the {'+'.join(groups)} "
                              f"observation; --role {role} is not available (use --role {groups[0]})")
    actor = build_actor(cfg, ckpt["actor_state_dict"], path)
    return RslRlLoadedPolicy(path, role, actor, cfg, obs_dims_of(cfg), int(ckpt["iter"]) + 1)


def load_policy(path: str, role: str = "student") -> LoadedPolicy | RslRlLoadedPolicy:
    """Rebuild a checkpoint's networks for inference: `mugen_rl.algorithm.MuGen` from a MuGen
    checkpoint's config (algos mugen / mlp / vae), or rsl-rl's actor from a ppo checkpoint
    (`load_rsl_rl_policy`). Raises `CheckpointError` with a one-line message for a missing or
    unreadable file, another observation layout or joint set, or mismatched networks."""
    from mugen_rl.algorithm import MuGen

    if role not in ROLES:
        raise ValueError(f"role must be one of {', '.join(ROLES)}, got {role!r}")
    raw = read_checkpoint_file(path)
    if is_rsl_rl_checkpoint(raw):
        return load_rsl_rl_policy(path, role)
    ckpt = check_checkpoint(raw, path)
    try:
        cfg, dims = ckpt["config"], ckpt["obs_dims"]
        hs, ht, na = int(dims["student_history"]), int(dims["teacher_history"]), int(dims["actions"])
        student, teacher = int(dims["student"]), int(dims["teacher"])
        joints = list(ckpt["joint_names"])
    except (KeyError, TypeError, ValueError) as e:
        raise CheckpointError(f"{path}: checkpoint lacks its observation layout ({type(e).__name__}: {e})") from None
    if joints != list(JOINT_NAMES):
        raise CheckpointError(f"{path}: checkpoint made for other joints ({len(joints)} joints, "
                              f"first {joints[:2]}); this code drives the 23 G1 joints of mugen_gym.robot")
    layout = ObservationLayout(ht, hs)
    want_s, want_t = layout.student_dim, layout.teacher_dim
    if student != want_s or teacher != want_t or na != len(JOINT_NAMES):
        raise CheckpointError(
            f"{path}: checkpoint made for another observation layout (student {student}, teacher {teacher}, "
            f"actions {na}); this code's layout with #HS={hs}, #HT={ht} gives student {want_s}, teacher {want_t}, "
            f"actions {len(JOINT_NAMES)} (frames {STUDENT_FRAME_DIM} / {TEACHER_FRAME_DIM}, goal {STUDENT_GOAL_DIM})")
    try:
        from mugen_rl.config import deep_merge, default_config

        cfg = deep_merge(default_config(), cfg)  # keys added since the checkpoint get their defaults
        alg = MuGen(layout.teacher_dims, layout.student_dims, na, cfg)
        alg.load_state_dict(ckpt["algorithm"], load_optimizers=False)
    except (RuntimeError, ValueError, KeyError, TypeError) as e:
        first = (str(e).strip().splitlines() or [type(e).__name__])[0]
        raise CheckpointError(f"{path}: networks do not match the checkpoint's config: {first}") from None
    alg.eval_mode()
    return LoadedPolicy(path, role, alg, cfg, dict(dims), int(ckpt.get("iter", 0)))


# ---------------------------------------------------------------------- motion sets
def concat_libraries(libs: list) -> MotionLibrary:
    """One `MotionLibrary` holding the clips of several (same fps); repeated names get ``#2``..."""
    from mugen_gym.motion.library import _ARRAYS, MotionLibrary

    if len(libs) == 1:
        return libs[0]
    fps = {lib.fps for lib in libs}
    if len(fps) != 1:
        raise ValueError(f"motion libraries at different rates {sorted(fps)}")
    names, seen = [], {}
    for lib in libs:
        for n in lib.names:
            seen[n] = seen.get(n, 0) + 1
            names.append(n if seen[n] == 1 else f"{n}#{seen[n]}")
    lengths = np.concatenate([lib.clip_length.cpu().numpy() for lib in libs])
    arrays = {k: np.concatenate([getattr(lib, k).cpu().numpy() for lib in libs]) for k in _ARRAYS}
    return MotionLibrary(names, lengths, fps.pop(), arrays)


def load_motion_files(paths: list[str], robot=None) -> MotionLibrary:
    """A library from LAFAN1 G1 CSVs (``.csv``) and/or MuGen motion libraries (``.npz``)."""
    from mugen_gym.motion.clip import MotionFormatError
    from mugen_gym.motion.csv_io import load_lafan1_csv
    from mugen_gym.motion.library import MotionLibrary, default_cache_dir
    from mugen_gym.robot import Robot

    libs, clips = [], []
    for p in paths:
        if p.endswith(".npz"):
            libs.append(MotionLibrary.load(p))
        elif p.endswith(".csv"):
            clips.append(load_lafan1_csv(p))
        else:
            raise MotionFormatError(f"{p}: expected a LAFAN1 G1 .csv or a MuGen motion library .npz")
    if clips:
        libs.append(MotionLibrary.from_clips(clips, robot or Robot.default(), cache_dir=default_cache_dir()))
    return concat_libraries(libs)


# ---------------------------------------------------------------------- rollouts
@dataclass
class ClipResult:
    name: str
    frames: int
    SR: float
    MJRE: float
    MVE: float
    num_envs: int
    num_success: int
    joint_mae: list[float] = field(default_factory=list)  # (23,) over successful envs' steps
    code_counts: list[int] | None = None  # (K,) codes chosen by envs still standing (VQ only)
    alive_fraction: float = math.nan  # mean fraction of the clip's steps the envs stayed up
    nonfinite_envs: int = 0  # envs failed because the policy gave a non-finite action

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        counts = d.pop("code_counts")
        if counts is not None:
            d["code_usage"] = {str(i): c for i, c in enumerate(counts) if c}
        return d


def eval_env_config(policy: LoadedPolicy, max_clip_frames: int, randomize: bool = True):
    """The protocol's env config: the checkpoint's, tracking whole clips (segment_length
    None), no reset noise, no deviation termination (only falls end a rollout), no adaptive
    sampling, Tab. domain randomization (or none), no episode-length cut."""
    from mugen_gym.env import DeviationTermination
    from mugen_gym.motion.sampling import AdaptiveSampling
    from mugen_gym.randomization import RandomizationConfig

    cfg = policy.env_config(segment_length=None)
    cfg.compile = False  # a batch size of its own each time: a compile would not pay
    cfg.reset_noise.scale = 0.0
    cfg.deviation = DeviationTermination()
    cfg.adaptive_sampling = AdaptiveSampling()
    cfg.randomization = RandomizationConfig() if randomize else RandomizationConfig.off()
    cfg.max_episode_length = max(cfg.max_episode_length, max_clip_frames + 1)
    return cfg


def evaluate_library(policy: LoadedPolicy, lib, num_envs: int = DEFAULT_NUM_ENVS, seed: int = 0,
                     max_frames: int | None = None, randomize: bool = True,
                     on_step: Callable[[int, str], None] | None = None, max_batch_envs: int = 1024,
                     early_stop: bool = True) -> list[ClipResult]:
    """Track every clip of `lib` with `num_envs` envs by the protocol; one `ClipResult` each.

    Clips are stepped side by side, as many as fit `max_batch_envs` envs in one batched env
    (longest first, so that a batch's clips have similar lengths); batch b is reset with seed
    ``seed + b`` (randomization draws, observation noise). A batch stops once none of its envs
    is both standing and short of its clip's end (`early_stop`; the results are the same).
    `max_frames` cuts clips (not the paper's protocol; for quick checks). `on_step(n, clip)` is
    called as control steps of clips are done (progress display).
    """
    from mugen_gym.env import MuGenG1TrackingVecEnv

    if abs(lib.dt - policy.config["env"]["control_dt"]) > 1e-9:
        raise ValueError(f"motion library at {lib.fps} fps, the policy runs at "
                         f"{1 / policy.config['env']['control_dt']:.0f} Hz")
    lengths = [int(x) for x in lib.clip_length]
    if max_frames is not None:
        lengths = [min(n, max_frames) for n in lengths]
    cfg = eval_env_config(policy, max(lengths), randomize)
    per_batch = max(1, max_batch_envs // num_envs)
    order = sorted(range(lib.num_clips), key=lambda i: -lengths[i])
    results: dict[int, ClipResult] = {}
    for b, first in enumerate(range(0, len(order), per_batch)):
        clips = order[first:first + per_batch]
        env = MuGenG1TrackingVecEnv(num_envs=num_envs * len(clips), motion_lib=lib, cfg=cfg, autoreset=False)
        try:
            with torch.inference_mode():
                batch = _rollout(env, policy, [lib.names[i] for i in clips], [lengths[i] for i in clips], num_envs,
                                 seed + b, on_step, early_stop)
        finally:
            env.close()
        results.update(zip(clips, batch))
    return [results[i] for i in range(lib.num_clips)]


def _rollout(env, policy: LoadedPolicy, names: list[str], frames: list[int], num_envs: int, seed: int, on_step,
             early_stop: bool) -> list[ClipResult]:
    """`num_envs` envs per clip, clip c in envs ``c * num_envs ..``, each from its frame 0 to its last."""
    n, lib, k, nj = env.num_envs, env.motion_lib, policy.num_codes, len(JOINT_NAMES)
    clip_of = torch.arange(len(names)).repeat_interleave(num_envs)  # (n,) clip of each env in this batch
    steps = torch.tensor([f - 1 for f in frames])  # frame 0 is the initial state; a step reaches the next frame
    env.reset(seed=seed, options={"clip": [names[c] for c in clip_of.tolist()]})
    alive = torch.ones(n, dtype=torch.bool)
    mjre, mve = torch.zeros(n, dtype=torch.float64), torch.zeros(n, dtype=torch.float64)
    joint_err = torch.zeros(n, nj, dtype=torch.float64)
    codes = torch.zeros(len(names), k, dtype=torch.long) if k else None
    alive_steps = torch.zeros(n, dtype=torch.float64)
    nonfinite = torch.zeros(n, dtype=torch.bool)  # envs failed by a non-finite action of the policy
    env_steps = steps[clip_of]
    label = names[0] if len(names) == 1 else f"{names[0]} +{len(names) - 1} clips"
    for t in range(int(steps.max())):
        running = t < env_steps  # envs whose clip has a step t
        action, idx = policy.act(env.observations())
        if codes is not None and idx is not None:
            up = alive & running
            codes.index_put_((clip_of[up], idx[up]), torch.ones(int(up.sum()), dtype=torch.long), accumulate=True)
        _, _, terminated, _, info = env.step_tensors(action)
        nonfinite |= info["nonfinite_action"] & running & alive
        alive &= ~((terminated | info["sim_reset"] | info["nonfinite_action"]) & running)
        w = running.double()
        alive_steps += (alive & running).double()
        mjre += info["mjre"].double() * w
        mve += info["mve"].double() * w
        ref = lib.joint_pos[lib.global_index(env.ref_clip, env.ref_frame)]
        joint_err += (env.sim_state()["joint_pos"] - ref).abs().double() * w[:, None]
        done_now = (steps > t).sum()
        if on_step is not None:
            on_step(int(done_now), label)
        if early_stop and not (alive & (t + 1 < env_steps)).any():
            if on_step is not None:  # the steps skipped: every env fell or reached its clip's end
                on_step(int((steps - t - 1).clamp_min(0).sum()), label)
            break
    out = []
    for c, name in enumerate(names):
        e = clip_of == c
        total = max(int(steps[c]), 1)
        s = summarize(~alive[e], mjre[e], mve[e], torch.full((num_envs,), total))
        ok = alive[e]
        jm = (joint_err[e][ok] / total).mean(0) if ok.any() else torch.full((nj,), math.nan)
        out.append(ClipResult(name, frames[c], s["SR"], s["MJRE"], s["MVE"], num_envs, s["num_success"], jm.tolist(),
                              codes[c].tolist() if codes is not None else None,
                              float(alive_steps[e].mean()) / total, int(nonfinite[e].sum())))
    return out


def set_report(results: list[ClipResult], source: str) -> dict:
    """The JSON object of one set: aggregate numbers and its clips."""
    clips = [r.to_dict() for r in results]
    alive = sum(c["alive_fraction"] * c["num_envs"] for c in clips) / sum(c["num_envs"] for c in clips)
    return {**aggregate(clips), "alive_fraction": alive, "nonfinite_envs": sum(c["nonfinite_envs"] for c in clips),
            "source": source, "clips": clips}


def evaluate(policy: LoadedPolicy, sets: dict[str, tuple], num_envs: int = DEFAULT_NUM_ENVS, seed: int = 0,
             max_frames: int | None = None, randomize: bool = True, on_step=None, max_batch_envs: int = 1024) -> dict:
    """The whole report: ``sets`` maps names of `SET_SPLITS` to (MotionLibrary, source text)."""
    report = {"model": policy.describe(),
              "protocol": {"num_envs_per_clip": num_envs, "paper_num_envs_per_clip": PAPER_NUM_ENVS, "seed": seed,
                           "randomization": "paper Tab. domain" if randomize else "off", "reset_noise": 0.0,
                           "from_frame": 0, "max_frames": max_frames, "resets": "none (a fallen env stays failed)",
                           "max_batch_envs": max_batch_envs,
                           "MJRE_MVE_over": "successful rollouts",
                           "aggregate": "SR weighted by env count, MJRE/MVE by successful env count"}}
    for key, (lib, source) in sets.items():
        report[key] = set_report(evaluate_library(policy, lib, num_envs, seed, max_frames, randomize, on_step,
                                                  max_batch_envs), source)
    return report


# ---------------------------------------------------------------------- output
def _clean(x):
    """NaN -> None, recursively (strict JSON)."""
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, dict):
        return {k: _clean(v) for k, v in x.items()}
    if isinstance(x, list):
        return [_clean(v) for v in x]
    return x


def write_json(report: dict, path: str) -> None:
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    with open(path, "w") as f:
        json.dump(_clean(report), f, indent=2, allow_nan=False)


def _fmt(v, digits: int = 4) -> str:
    return "-" if v is None or (isinstance(v, float) and not math.isfinite(v)) else f"{v:.{digits}f}"


def report_sets(report: dict) -> list[str]:
    """The evaluation sets a report holds, in `SET_SPLITS` order."""
    return [key for key in SET_SPLITS if report.get(key)]


def markdown_header(sets: list[str]) -> list[str]:
    """The paper's Tab. baseline header (seen, unseen), and a column group per further set."""
    cols = [f"{metric}$_{{{key.replace('_', ' ')}}}${unit}" for key in sets
            for metric, unit in (("SR", ""), ("MJRE", " (rad)"), ("MVE", " (m/s)"))]
    return ["| Model | " + " | ".join(cols) + " |", "|---|" + "---|" * len(cols)]


def markdown_cells(report: dict, sets: list[str]) -> list[str]:
    return [_fmt((report.get(key) or {}).get(metric)) for key in sets for metric in ("SR", "MJRE", "MVE")]


def markdown_table(report: dict, name: str) -> str:
    """The paper's Tab. baseline layout, one row; then the protocol in a note."""
    sets = ["seen", "unseen"] + [k for k in report_sets(report) if k not in ("seen", "unseen")]
    p = report["protocol"]
    note = (f"Protocol: each clip tracked from frame 0 to its end by {p['num_envs_per_clip']} envs (paper: "
            f"{p['paper_num_envs_per_clip']}), randomization {p['randomization']}, no reset noise, seed {p['seed']}"
            + (f", clips cut at {p['max_frames']} frames" if p["max_frames"] else "")
            + ". SR: envs that finish without falling; MJRE, MVE: over successful rollouts; a set pools its "
              "clips (SR weighted by env count, MJRE/MVE by successful env count).")
    lines = [*markdown_header(sets), f"| {name} | " + " | ".join(markdown_cells(report, sets)) + " |", "", note]
    return "\n".join(lines) + "\n"


def rich_table(report: dict):
    from rich.table import Table

    m = report["model"]
    t = Table(title=f"{m['algo']} {m['role']} (iteration {m['iteration']}), "
                    f"{report['protocol']['num_envs_per_clip']} envs per clip")
    for col, just in (("set", "left"), ("clip", "left"), ("frames", "right"), ("envs", "right"), ("SR", "right"),
                      ("MJRE (rad)", "right"), ("MVE (m/s)", "right"), ("time up", "right")):
        t.add_column(col, justify=just, overflow="fold")
    for key in report_sets(report):
        s = report[key]
        for c in s["clips"]:
            t.add_row(key, c["name"], str(c["frames"]), str(c["num_envs"]), _fmt(c["SR"], 3), _fmt(c["MJRE"]),
                      _fmt(c["MVE"]), _fmt(c["alive_fraction"], 3))
        t.add_row(f"[bold]{key}[/]", "[bold]all[/]", str(sum(c["frames"] for c in s["clips"])), str(s["num_envs"]),
                  f"[bold]{_fmt(s['SR'], 3)}[/]", f"[bold]{_fmt(s['MJRE'])}[/]", f"[bold]{_fmt(s['MVE'])}[/]",
                  f"[bold]{_fmt(s['alive_fraction'], 3)}[/]", end_section=True)
    return t


def plot_report(report: dict, out_dir: str) -> list[str]:
    """PNGs: per-clip SR / MJRE bars, a clip x joint error heat map, code usage (VQ)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    os.makedirs(out_dir, exist_ok=True)
    rows = [(key, c) for key in report_sets(report) for c in report[key]["clips"]]
    labels = [f"{c['name']} ({key})" for key, c in rows]
    palette = dict(zip(SET_SPLITS, ("tab:blue", "tab:orange", "tab:green")))
    colors = [palette[key] for key, _ in rows]
    paths = []

    def nan(v):
        return math.nan if v is None else v

    fig, axes = plt.subplots(1, 2, figsize=(12, 0.35 * len(rows) + 1.5), squeeze=False)
    y = np.arange(len(rows))
    for ax, key, title in ((axes[0, 0], "SR", "survival rate"), (axes[0, 1], "MJRE", "MJRE (rad), successful envs")):
        ax.barh(y, [nan(c[key]) for _, c in rows], color=colors)
        ax.set_yticks(y, labels, fontsize=7)
        ax.invert_yaxis()
        ax.set_title(title)
        ax.grid(axis="x", alpha=0.3)
    axes[0, 0].set_xlim(0, 1)
    fig.tight_layout()
    paths.append(os.path.join(out_dir, "sr_mjre.png"))
    fig.savefig(paths[-1], dpi=90)
    plt.close(fig)

    err = np.array([[nan(v) for v in c["joint_mae"]] for _, c in rows], dtype=float)
    fig, ax = plt.subplots(figsize=(12, 0.3 * len(rows) + 3))
    im = ax.imshow(err, aspect="auto", cmap="magma")
    ax.set_xticks(range(len(JOINT_NAMES)), [j.replace("_joint", "") for j in JOINT_NAMES], rotation=70, fontsize=7)
    ax.set_yticks(range(len(rows)), labels, fontsize=7)
    ax.set_title("mean |joint angle error| (rad), successful envs")
    fig.colorbar(im, ax=ax)
    fig.tight_layout()
    paths.append(os.path.join(out_dir, "joint_error_heatmap.png"))
    fig.savefig(paths[-1], dpi=90)
    plt.close(fig)

    k = report["model"].get("num_codes")
    usage = [c.get("code_usage") for _, c in rows]
    if k and any(u is not None for u in usage):
        mat = np.zeros((len(rows), k))
        for i, u in enumerate(usage):
            for code, count in (u or {}).items():
                mat[i, int(code)] = count
        frac = mat / np.maximum(mat.sum(1, keepdims=True), 1)
        fig, (top, bottom) = plt.subplots(2, 1, figsize=(12, 0.3 * len(rows) + 4),
                                          gridspec_kw={"height_ratios": [1, max(1, len(rows) / 4)]}, sharex=True)
        top.bar(np.arange(k), mat.sum(0), width=1.0, color="tab:gray")
        top.set_title(f"codebook usage ({int((mat.sum(0) > 0).sum())} of {k} codes used)")
        top.set_ylabel("steps")
        bottom.imshow(frac, aspect="auto", cmap="viridis", interpolation="nearest")
        bottom.set_yticks(range(len(rows)), labels, fontsize=7)
        bottom.set_xlabel("code index")
        fig.tight_layout()
        paths.append(os.path.join(out_dir, "codebook_usage.png"))
        fig.savefig(paths[-1], dpi=90)
        plt.close(fig)
    return paths
