"""Weight averaging of a ppo run's checkpoints (stochastic weight averaging, beyond the paper).

``mugen-average --run DIR --from A [--to B]`` (or, at the end of a ppo run, ``ppo.average_from``
= A) writes one rsl-rl checkpoint whose actor is the
uniform average of the actors of the run's ``model_<i>.pt`` with A <= i <= B: SWA (Izmailov et
al., "Averaging Weights Leads to Wider Optima and Better Generalization", 2018), where the
weights of one constant-learning-rate run, sampled every rsl-rl ``save_interval``, are averaged
after the fact. MuGen's own distillation deploys a Polyak average of its student for the same
reason (`mugen_rl.algorithm.MuGen.update_student_average`); a PPO fine-tuning
(`mugen_rl.finetune`) keeps none, and its late checkpoints wander (the
``models/g1_lafan1_ablation/finetune_estimator`` card).

Every floating-point entry of ``actor_state_dict`` that differs between the checkpoints is
averaged (the Gaussian's std too, which does not act at evaluation); the entries equal in all
of them (a fine-tuned student's fixed codebook and normalizers) stay exactly as they are, and
the other entries (integer counters, flags), the critic, the optimizer state and ``iter`` are
the last checkpoint's. ``infos`` records the
iterations averaged. The checkpoints are read with ``weights_only=True``.
"""

from __future__ import annotations

import glob
import os
import re

import torch

from mugen_gym.files import atomic_path
from mugen_rl.checkpoints import CheckpointError, is_rsl_rl_checkpoint, read_checkpoint_file

_NAME = re.compile(r"model_(\d+)\.pt")


def run_checkpoints(run_dir: str, first: int, last: int | None = None) -> list[str]:
    """The ``model_<i>.pt`` of `run_dir` with ``first <= i <= last`` (``last`` None: no bound),
    by iteration."""
    if not os.path.isdir(run_dir):
        raise CheckpointError(f"run directory not found: {run_dir}")
    found = {}
    for path in glob.glob(os.path.join(run_dir, "model_*.pt")):
        m = _NAME.fullmatch(os.path.basename(path))
        if m and first <= int(m.group(1)) and (last is None or int(m.group(1)) <= last):
            found[int(m.group(1))] = path
    return [found[i] for i in sorted(found)]


def average_checkpoints(paths: list[str]) -> dict:
    """One rsl-rl checkpoint dict: the actors of `paths` (rsl-rl checkpoints of one network, at
    least two) averaged uniformly, everything else the last one's (module docstring)."""
    if len(paths) < 2:
        raise CheckpointError(f"averaging needs at least two checkpoints, got {len(paths)}: {', '.join(paths) or '-'}")
    ckpts = []
    for path in paths:
        ckpt = read_checkpoint_file(path)
        if not is_rsl_rl_checkpoint(ckpt):
            raise CheckpointError(f"{path}: not an rsl-rl (ppo) checkpoint; a MuGen checkpoint's student is "
                                  f"already a Polyak average (algorithm.student_average_decay)")
        ckpts.append(ckpt)
    last = ckpts[-1]
    reference = last["actor_state_dict"]
    for path, ckpt in zip(paths, ckpts):
        actor = ckpt["actor_state_dict"]
        if actor.keys() != reference.keys() or any(actor[k].shape != v.shape for k, v in reference.items()):
            raise CheckpointError(f"{path}: its actor's entries differ from {paths[-1]}'s (another run or config?)")
    actor = {}
    for key, value in reference.items():
        values = [c["actor_state_dict"][key] for c in ckpts]
        if value.is_floating_point() and not all(torch.equal(v, value) for v in values):
            actor[key] = (sum(values) / len(values)).to(value.dtype)
            if not torch.isfinite(actor[key]).all():
                raise CheckpointError(f"actor entry {key!r}: non-finite values in the checkpoints averaged")
        else:
            actor[key] = value
    iterations = [int(c["iter"]) for c in ckpts]
    return {**last, "actor_state_dict": actor,
            "infos": {"averaged_iterations": iterations,
                      "averaged_checkpoints": [os.path.join(os.path.basename(os.path.dirname(os.path.abspath(p))),
                                                            os.path.basename(p)) for p in paths]}}


def write_run_average(run_dirs: list[str], first: int, last: int | None = None, out: str | None = None
                      ) -> tuple[str, list[int]]:
    """Average the checkpoints of iterations `first`..`last` (`run_checkpoints`) of every run of
    `run_dirs` into `out`, written atomically; returns (the path, the iterations averaged). With
    one run `out` defaults to ``<run>/model_swa<first>-<last>.pt`` (by the iterations found);
    several runs fine-tuned from one start average as a "model soup" (Wortsman et al. 2022) and
    need `out`."""
    if len(run_dirs) > 1 and out is None:
        raise CheckpointError(f"averaging {len(run_dirs)} runs needs an output path (--out)")
    averaged = average_checkpoints([p for run in run_dirs for p in run_checkpoints(run, first, last)])
    its = averaged["infos"]["averaged_iterations"]
    out = out or os.path.join(run_dirs[0], f"model_swa{its[0]}-{its[-1]}.pt")
    with atomic_path(out) as tmp:
        torch.save(averaged, tmp)
    return out, its
