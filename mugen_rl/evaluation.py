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
  same rollouts as MJRE). NaN when no env succeeded. World frame, the reference placed
  once at frame 0, so a robot whose heading drifts off the reference's path is charged for
  the drift at every step.
- **falls_per_min** (not in the paper): a set's falls per minute of motion tracked (its envs'
  time up summed), the rate behind SR on long clips: an env survives a clip of T minutes with
  about exp(-rate * T). Each clip lists the frames its envs fell at (``fall_frames``).
- **falls_by_band** (not in the paper): the same rate split by what the reference did in the
  second before each frame (pelvis horizontal speed, |yaw rate|; `FALL_BANDS`), which says
  whether a policy falls in the fast or the turning parts of its motions.
- **MVE_heading** (not in the paper): the same with each root velocity in its own root's
  heading frame (``root_vel_heading``), the error of the gait without the heading drift;
  reported beside MVE, since the paper's definition ("the average deviation of root velocity
  from the reference") fits either.

A set's numbers (`aggregate`) pool all its envs: SR weights each clip by its env count,
MJRE and MVE by its number of successful envs (all clips have the same env count, so SR
is the plain mean over clips). Clips of different lengths weigh the same per env.

Sets (`SET_SPLITS`): ``seen`` (the motions the checkpoint was trained on), ``unseen`` (the
task's test motions or any files given) and ``unseen_disjoint`` (a task's second test set,
sharing no frame with the training motions). Deterministic for a given seed.
"""

from __future__ import annotations

import dataclasses
import math
import re
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
import torch
from torch import Tensor

from mugen_gym.robot import JOINT_NAMES
from mugen_rl.checkpoints import LoadedPolicy

if TYPE_CHECKING:
    from mugen_gym.motion.library import MotionLibrary

DEFAULT_NUM_ENVS = 64  # the paper uses 1024 envs per clip; 64 suits a 2-core CPU
PAPER_NUM_ENVS = 1024
#: evaluation set -> the task split it comes from (`mugen_gym.tasks.Task.motions`), in report order
SET_SPLITS = {"seen": "train", "unseen": "test", "unseen_disjoint": "disjoint"}


# ---------------------------------------------------------------------- metrics
def summarize(fell: Tensor, mjre_sum: Tensor, mve_sum: Tensor, steps: Tensor,
              mve_heading_sum: Tensor | None = None) -> dict:
    """SR, MJRE, MVE (and MVE_heading) of N rollouts of one clip (module docstring).

    Args:
        fell: (N,) bool, the env fell (or blew up) before the clip's end.
        mjre_sum, mve_sum, mve_heading_sum: (N,) sums over each env's steps of the per-step
            MJRE / MVE / heading-frame MVE (the last optional).
        steps: (N,) number of steps summed (the clip's steps for a successful env).
    Returns:
        dict with SR, MJRE, MVE (and MVE_heading when its sums are given; floats, NaN when no
        env succeeded), num_envs, num_success.
    """
    fell = torch.as_tensor(fell, dtype=torch.bool)
    ok = ~fell
    n, k = int(fell.numel()), int(ok.sum())
    if n == 0:
        raise ValueError("summarize: no rollouts")
    steps = torch.as_tensor(steps, dtype=torch.float64).clamp_min(1)

    def over_successes(per_env_sum: Tensor) -> float:
        per_step = torch.as_tensor(per_env_sum, dtype=torch.float64) / steps
        return float(per_step[ok].mean()) if k else math.nan

    out = {"SR": k / n, "MJRE": over_successes(mjre_sum), "MVE": over_successes(mve_sum)}
    if mve_heading_sum is not None:
        out["MVE_heading"] = over_successes(mve_heading_sum)
    return {**out, "num_envs": n, "num_success": k}


def aggregate(clips: list[dict]) -> dict:
    """A set's SR, MJRE, MVE (MVE_heading where every clip has it) from its clips' `summarize`
    dicts: SR weighted by env count, the errors by successful env count (the same as
    `summarize` over all the set's envs)."""
    if not clips:
        raise ValueError("aggregate: no clips")
    n = sum(c["num_envs"] for c in clips)
    k = sum(c["num_success"] for c in clips)

    def pooled(key):
        return sum(c[key] * c["num_success"] for c in clips if c["num_success"]) / k if k else math.nan

    errors = ("MJRE", "MVE", "MVE_heading") if all("MVE_heading" in c for c in clips) else ("MJRE", "MVE")
    return {"SR": sum(c["SR"] * c["num_envs"] for c in clips) / n, **{e: pooled(e) for e in errors},
            "num_envs": n, "num_success": k}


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
    """A library from LAFAN1 G1 CSVs (``.csv``, or ``.csv[start:stop]`` for frames [start, stop)
    of one, named ``clip[start:stop]`` as the tasks' segments) and/or MuGen motion libraries (``.npz``)."""
    from mugen_gym.motion.clip import MotionFormatError
    from mugen_gym.motion.csv_io import load_lafan1_csv, parse_segment
    from mugen_gym.motion.library import MotionLibrary, default_cache_dir
    from mugen_gym.robot import Robot

    libs, clips = [], []
    for p in paths:
        path, frames = (p.rsplit("[", 1)[0], p[p.rindex("["):]) if p.endswith("]") and "[" in p else (p, "")
        if path.endswith(".npz") and not frames:
            libs.append(MotionLibrary.load(path))
        elif path.endswith(".csv"):
            clip = load_lafan1_csv(path)
            if frames:
                try:
                    _, start, stop = parse_segment(f"{clip.name}{frames}")
                    clip = clip.slice(start or 0, clip.num_frames if stop is None else stop)
                except ValueError as e:
                    raise MotionFormatError(f"{p}: {e}") from None
            clips.append(clip)
        else:
            raise MotionFormatError(f"{p}: expected a LAFAN1 G1 .csv (optionally .csv[start:stop]) "
                                    "or a MuGen motion library .npz")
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
    MVE_heading: float = math.nan  # MVE with each root velocity in its own heading frame
    joint_mae: list[float] = field(default_factory=list)  # (23,) over successful envs' steps
    code_counts: list[int] | None = None  # (K,) codes chosen by envs still standing (VQ only)
    alive_fraction: float = math.nan  # mean fraction of the clip's steps the envs stayed up
    nonfinite_envs: int = 0  # envs failed because the policy gave a non-finite action
    fall_frames: list[int] = field(default_factory=list)  # the frame each failed env fell at, sorted
    seconds_up: float = 0.0  # env-seconds tracked before a fall or the clip's end, summed over its envs
    falls_by_band: dict = field(default_factory=dict)  # `FALL_BANDS` name -> {"seconds": [...], "falls": [...]}

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        counts = d.pop("code_counts")
        if counts is not None:
            d["code_usage"] = {str(i): c for i, c in enumerate(counts) if c}
        return d


def eval_env_config(policy: LoadedPolicy, max_clip_frames: int, randomize: bool = True,
                    noise_off: tuple[str, ...] = (), physics: str | None = None):
    """The protocol's env config: the checkpoint's, tracking whole clips (segment_length
    None), no reset noise, no deviation termination (only falls end a rollout), no adaptive
    sampling, Tab. domain randomization (or none; `noise_off`: observation-noise terms of
    `mugen_gym.randomization.SENSOR_NOISE_TERMS` switched off, a diagnostic, not the protocol),
    no episode-length cut; `physics`: another backend than the one it trained on
    (`EnvConfig.physics`)."""
    from mugen_gym.motion.sampling import AdaptiveSampling
    from mugen_gym.randomization import RandomizationConfig
    from mugen_gym.termination import DeviationTermination

    cfg = policy.env_config(segment_length=None)
    cfg.compile = False  # a batch size of its own each time: a compile would not pay
    cfg.reset_noise.scale = 0.0
    cfg.deviation = DeviationTermination()
    cfg.adaptive_sampling = AdaptiveSampling()
    cfg.randomization = RandomizationConfig() if randomize else RandomizationConfig.off()
    if noise_off:
        cfg.randomization = cfg.randomization.without_sensor_noise(noise_off)
    cfg.max_episode_length = max(cfg.max_episode_length, max_clip_frames + 1)
    if physics is not None:
        cfg.physics = physics
        cfg.validate()
    return cfg


def batch_seed(seed: int, batch: int) -> int:
    """The reset seed of an evaluation's batch: `seed` itself for the first (a one-batch
    evaluation is seeded by ``--seed``), else drawn from (seed, batch), so that no two eval
    seeds share a batch's draws (``seed + batch`` would give seed 1's first batch seed 0's second)."""
    return seed if batch == 0 else int(np.random.SeedSequence([seed, batch]).generate_state(1)[0])


def evaluate_library(policy: LoadedPolicy, lib, num_envs: int = DEFAULT_NUM_ENVS, seed: int = 0,
                     max_frames: int | None = None, randomize: bool = True,
                     on_step: Callable[[int, str], None] | None = None, max_batch_envs: int = 1024,
                     early_stop: bool = True, noise_off: tuple[str, ...] = (),
                     physics: str | None = None) -> list[ClipResult]:
    """Track every clip of `lib` with `num_envs` envs by the protocol; one `ClipResult` each.

    Clips are stepped side by side, as many as fit `max_batch_envs` envs in one batched env
    (longest first, so that a batch's clips have similar lengths); batch b is reset with seed
    `batch_seed` (seed, b) (randomization draws, observation noise). A batch stops once none of its envs
    is both standing and short of its clip's end (`early_stop`; the results are the same).
    `max_frames` cuts clips and `noise_off` drops observation-noise terms (neither is the
    paper's protocol: quick checks, diagnostics). `on_step(n, clip)` is called as control steps
    of clips are done (progress display).
    """
    from mugen_gym.env import MuGenG1TrackingVecEnv

    if abs(lib.dt - policy.config["env"]["control_dt"]) > 1e-9:
        raise ValueError(f"motion library at {lib.fps} fps, the policy runs at "
                         f"{1 / policy.config['env']['control_dt']:.0f} Hz")
    lengths = [int(x) for x in lib.clip_length]
    if max_frames is not None:
        lengths = [min(n, max_frames) for n in lengths]
    cfg = eval_env_config(policy, max(lengths), randomize, noise_off, physics)
    per_batch = max(1, max_batch_envs // num_envs)
    order = sorted(range(lib.num_clips), key=lambda i: -lengths[i])
    results: dict[int, ClipResult] = {}
    for b, first in enumerate(range(0, len(order), per_batch)):
        clips = order[first:first + per_batch]
        env = MuGenG1TrackingVecEnv(num_envs=num_envs * len(clips), motion_lib=lib, cfg=cfg, autoreset=False)
        try:
            with torch.inference_mode():
                batch = _rollout(env, policy, [lib.names[i] for i in clips], [lengths[i] for i in clips], num_envs,
                                 batch_seed(seed, b), on_step, early_stop)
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
    mjre, mve, mve_heading = (torch.zeros(n, dtype=torch.float64) for _ in range(3))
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
        mve_heading += info["mve_heading"].double() * w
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
        s = summarize(~alive[e], mjre[e], mve[e], torch.full((num_envs,), total), mve_heading[e])
        ok = alive[e]
        jm = (joint_err[e][ok] / total).mean(0) if ok.any() else torch.full((nj,), math.nan)
        out.append(ClipResult(name, frames[c], s["SR"], s["MJRE"], s["MVE"], num_envs, s["num_success"],
                              s["MVE_heading"], jm.tolist(), codes[c].tolist() if codes is not None else None,
                              float(alive_steps[e].mean()) / total, int(nonfinite[e].sum()),
                              sorted((alive_steps[e][~ok] + 1).long().tolist()),  # step t falls on frame t + 1
                              float(alive_steps[e].sum()) * lib.dt,
                              band_counts(reference_bands(lib, lib.names.index(name), frames[c]),
                                          alive_steps[e].long(), ~ok, lib.dt)))
    return out


def falls_per_min(clips: list[dict]) -> float:
    """Falls per minute of motion tracked, pooled over `clips` (`ClipResult` dicts); NaN when
    none was tracked."""
    minutes = sum(c["seconds_up"] for c in clips) / 60
    return sum(c["num_envs"] - c["num_success"] for c in clips) / minutes if minutes else math.nan


#: falls per minute by what the reference does (not in the paper): name -> (band edges, unit); the
#: bands are [0, e1), [e1, e2), [e2, inf)
FALL_BANDS = {"ref_speed": ((1.0, 2.0), "m/s"), "ref_yaw_rate": ((0.5, 1.5), "rad/s")}


def reference_bands(lib: MotionLibrary, clip: int, frames: int) -> dict[str, Tensor]:
    """(frames,) band of each of `clip`'s first `frames` frames, per `FALL_BANDS` name: the
    reference pelvis's horizontal speed and |yaw rate| (world z), each averaged over the second up
    to that frame (a fall follows what the motion did just before it)."""
    start, window = int(lib.clip_start[clip]), max(1, round(lib.fps))
    root = slice(start, start + frames)
    features = {"ref_speed": lib.body_lin_vel[root, 0, :2].norm(dim=-1),
                "ref_yaw_rate": lib.body_ang_vel[root, 0, 2].abs()}
    i = torch.arange(frames)
    first = (i + 1 - window).clamp_min(0)
    bands = {}
    for name, x in features.items():
        x = x.double().cpu()
        total = torch.cat([x.new_zeros(1), x.cumsum(0)])
        trailing_mean = (total[i + 1] - total[first]) / (i + 1 - first)
        bands[name] = torch.bucketize(trailing_mean, torch.tensor(FALL_BANDS[name][0], dtype=torch.float64), right=True)
    return bands


def band_counts(bands: dict[str, Tensor], up: Tensor, fell: Tensor, dt: float) -> dict:
    """Seconds tracked and falls per band of one clip's envs (`reference_bands`): env e tracked
    frames 1..up[e] and, if it fell, fell on frame up[e] + 1."""
    out = {}
    for name, band in bands.items():
        per_frame = torch.nn.functional.one_hot(band, len(FALL_BANDS[name][0]) + 1).double()
        tracked = per_frame.cumsum(0) - per_frame[0]  # row f: frames 1..f
        seconds = tracked[up.clamp(0, len(band) - 1)].sum(0) * dt
        falls = per_frame[(up[fell] + 1).clamp_max(len(band) - 1)].sum(0)
        out[name] = {"seconds": seconds.tolist(), "falls": [int(f) for f in falls.tolist()]}
    return out


def pool_falls_by_band(clips: list[dict]) -> dict:
    """`band_counts` pooled over `clips`: per `FALL_BANDS` name its edges, unit, minutes tracked,
    falls and falls per minute (NaN where nothing was tracked) per band; {} for reports without them."""
    if not clips or not all(c.get("falls_by_band") for c in clips):
        return {}
    out = {}
    for name, (edges, unit) in FALL_BANDS.items():
        minutes = np.sum([c["falls_by_band"][name]["seconds"] for c in clips], axis=0) / 60
        falls = np.sum([c["falls_by_band"][name]["falls"] for c in clips], axis=0)
        rate = [f / m if m > 0 else math.nan for f, m in zip(falls, minutes)]
        out[name] = {"edges": list(edges), "unit": unit, "minutes": minutes.tolist(), "falls": falls.tolist(),
                     "falls_per_min": rate}
    return out


def gait(clip_name: str) -> str:
    """A clip's gait: the letters its name starts with ("run2_subject4" -> "run", "walk_fwd_0.3" -> "walk")."""
    return re.match(r"[A-Za-z]*", clip_name).group(0).lower() or clip_name


def set_report(results: list[ClipResult], source: str) -> dict:
    """The JSON object of one set: aggregate numbers, the same per gait (`gait`; Tab. dataset lists
    walks and runs apart) where the set has more than one, and its clips."""
    clips = [r.to_dict() for r in results]
    alive = sum(c["alive_fraction"] * c["num_envs"] for c in clips) / sum(c["num_envs"] for c in clips)
    gaits = sorted({gait(c["name"]) for c in clips})
    by_gait = {g: [c for c in clips if gait(c["name"]) == g] for g in gaits} if len(gaits) > 1 else {}
    groups = {g: {**aggregate(cs), "falls_per_min": falls_per_min(cs), "falls_by_band": pool_falls_by_band(cs)}
              for g, cs in by_gait.items()}
    return {**aggregate(clips), "alive_fraction": alive, "falls_per_min": falls_per_min(clips),
            "falls_by_band": pool_falls_by_band(clips),
            "nonfinite_envs": sum(c["nonfinite_envs"] for c in clips), "source": source,
            **({"gaits": groups} if groups else {}), "clips": clips}


def evaluate(policy: LoadedPolicy, sets: dict[str, tuple], num_envs: int = DEFAULT_NUM_ENVS, seed: int = 0,
             max_frames: int | None = None, randomize: bool = True, on_step=None, max_batch_envs: int = 1024,
             physics: str | None = None) -> dict:
    """The whole report: ``sets`` maps names of `SET_SPLITS` to (MotionLibrary, source text)."""
    report = {"model": policy.describe(),
              "protocol": {"num_envs_per_clip": num_envs, "paper_num_envs_per_clip": PAPER_NUM_ENVS, "seed": seed,
                           "randomization": "paper Tab. domain" if randomize else "off", "reset_noise": 0.0,
                           "from_frame": 0, "max_frames": max_frames, "resets": "none (a fallen env stays failed)",
                           "max_batch_envs": max_batch_envs,
                           "physics": physics or policy.config["env"].get("physics", "mujoco"),
                           "MJRE_MVE_over": "successful rollouts",
                           "aggregate": "SR weighted by env count, MJRE/MVE by successful env count"}}
    for key, (lib, source) in sets.items():
        report[key] = set_report(evaluate_library(policy, lib, num_envs, seed, max_frames, randomize, on_step,
                                                  max_batch_envs, physics=physics), source)
    return report


# ---------------------------------------------------------------------- output
