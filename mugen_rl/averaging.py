"""Weight averaging of a ppo run's checkpoints (stochastic weight averaging, beyond the paper).

``mugen-average --run DIR --from A [--to B]`` (or, at the end of a ppo run, ``ppo.average_from``
= A) writes one rsl-rl checkpoint whose actor is the uniform average of the actors of the run's
``model_<i>.pt`` with A <= i <= B: SWA (Izmailov et al., "Averaging Weights Leads to Wider Optima
and Better Generalization", 2018), where the weights one run visits late in training at a small
learning rate (a fine-tuning's 1e-5, which rsl-rl's adaptive schedule kept), sampled every
``save_interval``, are averaged after the fact. MuGen's own distillation deploys a Polyak
average of its student for the same reason (`mugen_rl.algorithm.MuGen.update_student_average`);
a PPO fine-tuning (`mugen_rl.finetune`) keeps none, and its late checkpoints wander (the
``models/g1_lafan1_ablation/finetune_estimator`` card). Several runs fine-tuned from one start
(other seeds) average together as a "model soup" (Wortsman et al. 2022), each run with the same
number of checkpoints. ``--alpha A`` < 1 then moves the average back toward the runs' common start
(their ``model_0.pt``, the student the fine-tuning began from): A x average + (1 - A) x start,
the weight-space ensemble of WiSE-FT (Wortsman et al., "Robust fine-tuning of zero-shot models",
2022), which trades part of what fine-tuning gained for part of what it lost (here: SR for
tracking accuracy, the ``models/g1_lafan1_ablation/finetune_estimator_wise`` card). A run that
went on from a checkpoint file (``mugen-train --resume FILE``) has no ``model_0.pt`` of that
start; ``--start FILE`` names it.

What is averaged: every floating-point entry of ``actor_state_dict`` that differs between the
checkpoints (the Gaussian's std too, which does not act at evaluation; with ``--alpha`` the same
entries are interpolated toward the start). Kept exactly: the
entries equal in all of them (a fine-tuned student's fixed codebook and normalizers). The last
checkpoint's: the other entries (integer counters, flags), rsl-rl's observation normalizer
(``obs_normalizer.*``: running statistics, kept together as one consistent set), the critic, the
optimizer state and ``iter``; ``infos`` becomes the list of what was averaged. The checkpoints
are read with ``weights_only=True``.
"""

from __future__ import annotations

import os

import torch

from mugen_gym.files import atomic_path
from mugen_rl.checkpoints import (
    CheckpointError,
    checkpoint_index,
    is_rsl_rl_checkpoint,
    read_checkpoint_file,
    run_checkpoints,
)
from mugen_rl.ppo import config_beside

#: actor entries that are running statistics, taken as a set from the last checkpoint
_RUNNING_STATS = "obs_normalizer."


def average_checkpoints(paths: list[str]) -> dict:
    """One rsl-rl checkpoint dict: the actors of `paths` (rsl-rl checkpoints of one network, at
    least two) averaged uniformly, the rest as the module docstring says."""
    if len(paths) < 2:
        raise CheckpointError(f"averaging needs at least two checkpoints, got {len(paths)}: {', '.join(paths) or '-'}")
    ckpts = []
    for path in paths:
        ckpt = read_checkpoint_file(path)
        if not is_rsl_rl_checkpoint(ckpt):
            raise CheckpointError(f"{path}: not an rsl-rl (ppo) checkpoint; a MuGen checkpoint's student is "
                                  f"already a Polyak average (algorithm.student_average_decay)")
        _check_actor(path, ckpt["actor_state_dict"], paths[0], ckpts[0]["actor_state_dict"] if ckpts else None)
        ckpts.append(ckpt)
    last = ckpts[-1]
    actor = {}
    for key, value in last["actor_state_dict"].items():
        values = [c["actor_state_dict"][key] for c in ckpts]
        if value.is_floating_point() and _RUNNING_STATS not in key and not all(torch.equal(v, value) for v in values):
            value = (sum(values) / len(values)).to(value.dtype)
        actor[key] = value
    return {**last, "actor_state_dict": actor,
            "infos": {"averaged_iterations": [int(c["iter"]) for c in ckpts],
                      "averaged_checkpoints": [os.path.join(os.path.basename(os.path.dirname(os.path.abspath(p))),
                                                            os.path.basename(p)) for p in paths]}}


def interpolate_toward_start(averaged: dict, start: dict, alpha: float) -> dict:
    """`averaged` (an `average_checkpoints` dict) with each floating-point actor entry that differs
    from the start's (running statistics excepted) replaced by ``alpha * averaged + (1 - alpha) *
    start`` (WiSE-FT; `start` an actor state dict of the same network); ``infos`` records the
    start's weight."""
    if not 0.0 < alpha <= 1.0:
        raise CheckpointError(f"the average's weight against the start must be in (0, 1], got {alpha}")
    actor = dict(averaged["actor_state_dict"])
    for key, value in actor.items():
        if value.is_floating_point() and _RUNNING_STATS not in key and not torch.equal(value, start[key]):
            actor[key] = (alpha * value + (1.0 - alpha) * start[key]).to(value.dtype)
    return {**averaged, "actor_state_dict": actor, "infos": {**averaged["infos"], "start_weight": 1.0 - alpha}}


def common_start(run_dirs: list[str]) -> tuple[str, dict]:
    """The actor every run of `run_dirs` started from: the first run's ``model_0.pt``, which every
    other run's must equal (runs fine-tuned from one student); (its path, its actor state dict).
    rsl-rl writes ``model_0.pt`` after iteration 0's update, so it is the student only in a
    fine-tuning whose critic warm-up froze the actor then (``ppo.finetune.critic_warmup_iterations``
    >= 1); other runs are refused."""
    actors = []
    for run in run_dirs:
        path = os.path.join(run, "model_0.pt")
        if not os.path.isfile(path):
            raise CheckpointError(f"{run}: no model_0.pt, the start that --alpha interpolates toward")
        cfg = config_beside(path)
        if not cfg["student_from"] or cfg["ppo"]["finetune"]["critic_warmup_iterations"] < 1:
            raise CheckpointError(f"{run}: --alpha needs a fine-tuning from --student-from with a critic warm-up "
                                  f"(ppo.finetune.critic_warmup_iterations >= 1): only then is model_0.pt, "
                                  f"written after iteration 0's update, the student it started from")
        ckpt = read_checkpoint_file(path)
        if not is_rsl_rl_checkpoint(ckpt):
            raise CheckpointError(f"{path}: not an rsl-rl (ppo) checkpoint")
        _check_actor(path, ckpt["actor_state_dict"], actors[0][0] if actors else path, actors[0][1] if actors else None)
        if actors and not all(torch.equal(v, actors[0][1][k]) for k, v in ckpt["actor_state_dict"].items()):
            raise CheckpointError(f"{path}: its actor is not {actors[0][0]}'s; the runs did not start from one student")
        actors.append((path, ckpt["actor_state_dict"]))
    return actors[0]


def _check_actor(path: str, actor: dict, first_path: str, first: dict | None) -> None:
    """A `CheckpointError` naming `path` where its actor has a non-finite value or differs in
    entries or shapes from the first checkpoint's."""
    for key, value in actor.items():
        if value.is_floating_point() and not torch.isfinite(value).all():
            raise CheckpointError(f"{path}: actor entry {key!r} has non-finite values")
    if first is None:
        return
    if actor.keys() != first.keys():
        odd = sorted(set(actor) ^ set(first))[:3]
        raise CheckpointError(f"{path}: its actor's entries differ from {first_path}'s ({', '.join(odd)}): "
                              f"another network or config")
    for key, value in actor.items():
        if value.shape != first[key].shape:
            raise CheckpointError(f"{path}: actor entry {key!r} has shape {tuple(value.shape)}, "
                                  f"{first_path} {tuple(first[key].shape)}: another network or config")


def select_checkpoints(run_dirs: list[str], first: int, last: int | None = None,
                       every: int | None = None) -> list[str]:
    """The checkpoints of iterations `first`..`last` of every run of `run_dirs` (`run_checkpoints`),
    run by run; with `every`, only iterations that are multiples of it and each run's last in the
    range (a resumed run's extra checkpoint, saved where it was stopped, is left out). Several
    runs must be distinct and hold the same number each (equal weights)."""
    if len({os.path.realpath(r) for r in run_dirs}) != len(run_dirs):
        raise CheckpointError(f"a run is named twice: {' '.join(run_dirs)}")
    per_run = [run_checkpoints(run, first, last) for run in run_dirs]
    if every is not None:
        per_run = [[p for p in paths if checkpoint_index(p) % every == 0 or p == paths[-1]] for paths in per_run]
    bounds = f"{first} <= i" + (f" <= {last}" if last is not None else "") + (f", i % {every} == 0 or the last"
                                                                              if every is not None else "")
    for run, paths in zip(run_dirs, per_run):
        if len(paths) < (2 if len(run_dirs) == 1 else 1):
            raise CheckpointError(f"{run}: {len(paths)} model_<i>.pt with {bounds} (averaging needs two or more)")
    if len({len(p) for p in per_run}) > 1:
        counts = ", ".join(f"{run}: {len(p)}" for run, p in zip(run_dirs, per_run))
        raise CheckpointError(f"the runs hold different numbers of checkpoints with {bounds} ({counts}); "
                              f"a soup weighs every run the same (--every picks the periodic ones)")
    return [p for paths in per_run for p in paths]


def start_actor(path: str) -> dict:
    """The actor state dict of the rsl-rl checkpoint at `path`, a start given explicitly (a run
    that went on from a checkpoint file by ``--resume`` has no ``model_0.pt`` of it)."""
    ckpt = read_checkpoint_file(path)
    if not is_rsl_rl_checkpoint(ckpt):
        raise CheckpointError(f"{path}: not an rsl-rl (ppo) checkpoint, so no start for --alpha")
    return ckpt["actor_state_dict"]


def write_run_average(run_dirs: list[str], first: int, last: int | None = None, out: str | None = None,
                      alpha: float = 1.0, start: str | None = None, every: int | None = None
                      ) -> tuple[str, list[int]]:
    """Average `select_checkpoints(run_dirs, first, last, every)`, with `alpha` < 1 interpolated toward
    the runs' `common_start` (or the checkpoint at `start`, `start_actor`), into `out`, written
    atomically; returns (the path, the iterations
    averaged). With one run `out` defaults to ``<run>/model_swa<i>-<j>.pt`` (``..._a<alpha>.pt``
    with `alpha`), i and j the first and last iterations found; several runs need `out`. `out`
    may not be named like a checkpoint of a run (``model_<i>.pt``)."""
    if len(run_dirs) > 1 and out is None:
        raise CheckpointError(f"averaging {len(run_dirs)} runs needs an output path (--out)")
    if out is not None and checkpoint_index(out) is not None:
        raise CheckpointError(f"{out}: named like a run's checkpoint (model_<i>.pt), which --resume latest and "
                              f"later averages would take for one; choose another name")
    paths = select_checkpoints(run_dirs, first, last, every)
    averaged = average_checkpoints(paths)
    if alpha != 1.0:
        start_path, actor = (start, start_actor(start)) if start is not None else common_start(run_dirs)
        _check_actor(start_path, actor, paths[0], averaged["actor_state_dict"])
        averaged = interpolate_toward_start(averaged, actor, alpha)
    its = averaged["infos"]["averaged_iterations"]
    out = out or os.path.join(run_dirs[0], f"model_swa{its[0]}-{its[-1]}" + (f"_a{alpha:g}" if alpha != 1.0 else "")
                              + ".pt")
    with atomic_path(out) as tmp:
        torch.save(averaged, tmp)
    return out, its
