"""The state-space L1 metric of the paper's Eq. 2 and 3 on full states (`BodyState`).

A full state is ``{x_i, q_i, v_i, w_i}`` for every body i, world frame, body 0 the root
(paper App. "Observation Space", Global Space). Every tensor has leading batch dims ``...``.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor

from mugen_gym.kinematics import BodyState
from mugen_gym.rotations import quat_to_rot6d

FEATURES_PER_BODY = 15  # 3 position + 6 rotation (6-D) + 3 linear + 3 angular velocity


def _components(s: BodyState) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    return s.pos, quat_to_rot6d(s.quat), s.lin_vel, s.ang_vel


FRAMES = ("target", "own")


def _own_heading_frame(s: BodyState) -> BodyState:
    """s in its own root heading frame, origin on the ground below its root (height kept)."""
    origin = s.pos[..., 0, :] * torch.tensor([1.0, 1.0, 0.0], dtype=s.pos.dtype, device=s.pos.device)
    return s.in_frame(s.heading(), origin)


def state_errors(pred: BodyState, target: BodyState, frame: str = "target") -> Tensor:
    """(..., 4) L1 errors (position, rotation, velocity, angular velocity), mean over bodies.

    frame "target": both states in the TARGET's root heading frame at the target root, so the
    position term keeps the root's global drift (what a world model must predict). frame
    "own": each state in its own root heading frame (paper App. "Global Space": "we express
    it in the root heading frame"), so drift in the plane and in yaw cancels and only the
    pose, height and velocities count. Either way the L1 norm does not depend on the world
    yaw. Rotation error is the L1 of the 6-D rotation difference; each term is the per-body
    L1 norm over coordinates.
    """
    if frame == "target":
        h, origin = target.heading(), target.pos[..., 0, :]
        pred, target = pred.in_frame(h, origin), target.in_frame(h, origin)
    elif frame == "own":
        pred, target = _own_heading_frame(pred), _own_heading_frame(target)
    else:
        raise ValueError(f"unknown frame {frame!r}; expected one of {FRAMES}")
    errs = [(a - b).abs().sum(-1).mean(-1) for a, b in zip(_components(pred), _components(target))]
    return torch.stack(errs, dim=-1)


def state_l1(pred: BodyState, target: BodyState, weights: Sequence[float], frame: str = "target") -> Tensor:
    """(...) weighted state error ``||W (s_pred - s_target)||_1`` (paper Eq. 2 and L_rec of Eq. 3).

    weights: (position, rotation, velocity, angular velocity), e.g. W_W = [2, 1, 10, 5] or
    W_T = [2, 1, 0.5/3, 0.5/3] * 0.1 (Tab. hyper). frame: see `state_errors`.
    """
    w = torch.as_tensor(weights, dtype=pred.pos.dtype, device=pred.pos.device)
    return (state_errors(pred, target, frame) * w).sum(-1)
