"""The state-space L1 metric of the paper's Eq. 2 and 3 on full states (`BodyState`).

A full state is ``{x_i, q_i, v_i, w_i}`` for every body i, world frame, body 0 the root
(paper App. "Observation Space", Global Space). Every tensor has leading batch dims ``...``.
"""

from __future__ import annotations

from typing import Sequence

import torch
from torch import Tensor

from mugen_gym.kinematics import BodyState
from mugen_gym.rotations import quat_to_rot6d

FEATURES_PER_BODY = 15  # 3 position + 6 rotation (6-D) + 3 linear + 3 angular velocity


def _components(s: BodyState) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    return s.pos, quat_to_rot6d(s.quat), s.lin_vel, s.ang_vel


def state_errors(pred: BodyState, target: BodyState) -> Tensor:
    """(..., 4) L1 errors (position, rotation, velocity, angular velocity), mean over bodies.

    Both states are expressed in the TARGET's root heading frame at the target root: the
    position term then keeps the root's global drift (which per-state frames would cancel),
    and the L1 norm does not depend on the world yaw. Rotation error is the L1 of the 6-D
    rotation difference. Each term is the per-body L1 norm over coordinates.
    """
    h, origin = target.heading(), target.pos[..., 0, :]
    errs = [(a - b).abs().sum(-1).mean(-1)
            for a, b in zip(_components(pred.in_frame(h, origin)), _components(target.in_frame(h, origin)))]
    return torch.stack(errs, dim=-1)


def state_l1(pred: BodyState, target: BodyState, weights: Sequence[float]) -> Tensor:
    """(...) weighted state error ``||W (s_pred - s_target)||_1`` (paper Eq. 2 and L_rec of Eq. 3).

    weights: (position, rotation, velocity, angular velocity), e.g. W_W = [2, 1, 10, 5] or
    W_T = [2, 1, 0.5/3, 0.5/3] * 0.1 (Tab. hyper).
    """
    w = torch.as_tensor(weights, dtype=pred.pos.dtype, device=pred.pos.device)
    return (state_errors(pred, target) * w).sum(-1)
