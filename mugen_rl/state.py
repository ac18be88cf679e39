"""`BodyState`: the full (global-space) robot state, and the state-space L1 metric.

A full state is ``{x_i, q_i, v_i, w_i}`` for every body i, world frame, body 0 the root
(paper App. "Observation Space", Global Space). Every tensor has leading batch dims ``...``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Sequence

import torch
from torch import Tensor

from mugen_gym.rotations import quat_conj, quat_mul, quat_rotate_inv, quat_to_rot6d, yaw_quat

FEATURES_PER_BODY = 15  # 3 position + 6 rotation (6-D) + 3 linear + 3 angular velocity


@dataclass
class BodyState:
    """Per-body world-frame state.

    Attributes:
        pos: (..., B, 3) body positions (m).
        quat: (..., B, 4) body orientations, w x y z.
        lin_vel: (..., B, 3) linear velocities, world frame (m/s).
        ang_vel: (..., B, 3) angular velocities, world frame (rad/s).
    """

    pos: Tensor
    quat: Tensor
    lin_vel: Tensor
    ang_vel: Tensor

    FIELDS = ("pos", "quat", "lin_vel", "ang_vel")

    @property
    def batch_shape(self) -> torch.Size:
        return self.pos.shape[:-2]

    @property
    def num_bodies(self) -> int:
        return self.pos.shape[-2]

    def heading(self) -> Tensor:
        """(..., 1, 4) yaw-only quaternion of the root, broadcastable over bodies."""
        return yaw_quat(self.quat[..., :1, :])

    def to_heading_frame(self) -> Tensor:
        """Flat features (..., B*15 + 1): ``h^-1 (x_i - x_0, q_i, v_i, w_i)`` and root height.

        h is the root heading (yaw) quaternion, rotations as 6-D (paper App. "Observation
        Space"); the root height x_0.z is appended since the heading frame drops it.
        """
        h = self.heading()
        per_body = torch.cat(_in_frame(self, h, self.pos[..., :1, :]), dim=-1)
        return torch.cat([per_body.flatten(-2), self.pos[..., 0, 2:3]], dim=-1)

    def map(self, fn: Callable[[Tensor], Tensor]) -> "BodyState":
        return BodyState(*(fn(getattr(self, f)) for f in self.FIELDS))

    def detach(self) -> "BodyState":
        return self.map(Tensor.detach)

    def __getitem__(self, idx) -> "BodyState":
        """Index the batch dims only (the body and component dims are kept)."""
        return self.map(lambda t: t[idx])

    @staticmethod
    def stack(states: Sequence["BodyState"], dim: int = 0) -> "BodyState":
        """Stack along a new batch dim ``dim`` (0 <= dim <= len(batch_shape))."""
        return BodyState(*(torch.stack([getattr(s, f) for s in states], dim=dim) for f in BodyState.FIELDS))

    def to_dict(self, prefix: str = "state") -> dict[str, Tensor]:
        """Flat named tensors ``{prefix}.pos`` ... for the replay buffer."""
        return {f"{prefix}.{f}": getattr(self, f) for f in self.FIELDS}

    @staticmethod
    def from_dict(d: dict[str, Tensor], prefix: str = "state") -> "BodyState":
        return BodyState(*(d[f"{prefix}.{f}"] for f in BodyState.FIELDS))


def _in_frame(s: BodyState, frame_quat: Tensor, origin: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """(position, 6-D rotation, linear velocity, angular velocity) of s in a frame at origin."""
    q = frame_quat.expand_as(s.quat)
    return (quat_rotate_inv(q, s.pos - origin), quat_to_rot6d(quat_mul(quat_conj(q), s.quat)),
            quat_rotate_inv(q, s.lin_vel), quat_rotate_inv(q, s.ang_vel))


def state_errors(pred: BodyState, target: BodyState) -> Tensor:
    """(..., 4) L1 errors (position, rotation, velocity, angular velocity), mean over bodies.

    Both states are expressed in the TARGET's root heading frame at the target root: the
    position term then keeps the root's global drift (which per-state frames would cancel),
    and the L1 norm does not depend on the world yaw. Rotation error is the L1 of the 6-D
    rotation difference. Each term is the per-body L1 norm over coordinates.
    """
    h, origin = target.heading(), target.pos[..., :1, :]
    errs = [(a - b).abs().sum(-1).mean(-1) for a, b in zip(_in_frame(pred, h, origin), _in_frame(target, h, origin))]
    return torch.stack(errs, dim=-1)


def state_l1(pred: BodyState, target: BodyState, weights: Sequence[float]) -> Tensor:
    """(...) weighted state error ``||W (s_pred - s_target)||_1`` (paper Eq. 2 and L_rec of Eq. 3).

    weights: (position, rotation, velocity, angular velocity), e.g. W_W = [2, 1, 10, 5] or
    W_T = [2, 1, 0.5/3, 0.5/3] * 0.1 (Tab. hyper).
    """
    w = torch.as_tensor(weights, dtype=pred.pos.dtype, device=pred.pos.device)
    return (state_errors(pred, target) * w).sum(-1)
