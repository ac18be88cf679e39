"""Termination terms: when an episode ends because the robot left its reference.

- `fallen`: paper Tab. hyper's ``h_0`` rule, a non-foot link below 0.2 m, judged against what the
  reference itself does (a robot that tracks a reference whose knee dips below h_0 does not fall).
  Training and evaluation use it alike; SR counts these falls.
- `deviated`: optional BeyondMimic-style early terminations (`DeviationTermination`), off by
  default and always off in evaluation.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from mugen_gym.kinematics import BodyState


@dataclass
class DeviationTermination:
    """Optional early termination when the robot has left its reference (BeyondMimic,
    HybridRobotics/whole_body_tracking:
    anchor height error > 0.25 m, projected-gravity z difference > 0.8); None switches a test off.

    The paper ends episodes only at h_0; a falling robot then spends its last ~0.5 s in
    unrecoverable states that fill the replay buffer and dominate the world-model and teacher
    losses. Evaluation (`mugen_rl.evaluation`) always switches these off: SR counts falls only.
    """

    anchor_height: float | None = None
    gravity_z: float | None = None


def fallen(body: BodyState, ref: BodyState, non_foot: Tensor, height: float, margin: float) -> Tensor:
    """(N,) a non-foot link is below min(h_0, its reference's height - margin) (paper Tab. hyper's
    h_0 where the reference is well above it; a perfect tracker of any reference never falls)."""
    limit = torch.clamp(ref.pos[:, non_foot, 2] - margin, max=height)
    return (body.pos[:, non_foot, 2] < limit).any(-1)


def deviated(err: dict[str, Tensor], cfg: DeviationTermination) -> Tensor:
    """Envs past a `DeviationTermination` threshold, from `tracking_errors`."""
    out = torch.zeros_like(err["anchor_height"], dtype=torch.bool)
    if cfg.anchor_height is not None:
        out |= err["anchor_height"] > cfg.anchor_height
    if cfg.gravity_z is not None:
        out |= err["anchor_gravity_z"] > cfg.gravity_z
    return out
