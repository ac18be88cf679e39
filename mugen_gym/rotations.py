"""Batched rotation math in PyTorch, quaternions scalar-first (w, x, y, z) as in MuJoCo.

Every function takes tensors with any leading batch shape and is differentiable, so the
same code builds observations in the env and integrates states in the world model.
The 6-D rotation is the first two columns of the rotation matrix (Zhou et al. 2019),
flattened column by column: ``[R00, R10, R20, R01, R11, R21]``.
"""

from __future__ import annotations

import torch
from torch import Tensor


def quat_normalize(q: Tensor, eps: float = 1e-9) -> Tensor:
    return q / q.norm(dim=-1, keepdim=True).clamp_min(eps)


def quat_conj(q: Tensor) -> Tensor:
    return torch.cat([q[..., :1], -q[..., 1:]], dim=-1)


def quat_mul(a: Tensor, b: Tensor) -> Tensor:
    """Hamilton product a * b (apply b first, then a)."""
    aw, ax, ay, az = a.unbind(-1)
    bw, bx, by, bz = b.unbind(-1)
    return torch.stack([
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    ], dim=-1)


def quat_rotate(q: Tensor, v: Tensor) -> Tensor:
    """Rotate vectors v (..., 3) by unit quaternions q (..., 4)."""
    w, u = q[..., :1], q[..., 1:]
    t = 2.0 * torch.cross(u, v, dim=-1)
    return v + w * t + torch.cross(u, t, dim=-1)


def quat_rotate_inv(q: Tensor, v: Tensor) -> Tensor:
    """Rotate v by the inverse of q: express a world vector in q's frame."""
    return quat_rotate(quat_conj(q), v)


def quat_to_matrix(q: Tensor) -> Tensor:
    w, x, y, z = quat_normalize(q).unbind(-1)
    return torch.stack([
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
    ], dim=-1).reshape(*q.shape[:-1], 3, 3)


def matrix_to_quat(m: Tensor) -> Tensor:
    """Rotation matrices (..., 3, 3) to unit quaternions with w >= 0 (robust branch-free form)."""
    m00, m11, m22 = m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]
    w = 0.5 * torch.sqrt((1 + m00 + m11 + m22).clamp_min(0))
    x = 0.5 * torch.sqrt((1 + m00 - m11 - m22).clamp_min(0))
    y = 0.5 * torch.sqrt((1 - m00 + m11 - m22).clamp_min(0))
    z = 0.5 * torch.sqrt((1 - m00 - m11 + m22).clamp_min(0))
    x = torch.copysign(x, m[..., 2, 1] - m[..., 1, 2])
    y = torch.copysign(y, m[..., 0, 2] - m[..., 2, 0])
    z = torch.copysign(z, m[..., 1, 0] - m[..., 0, 1])
    return quat_normalize(torch.stack([w, x, y, z], dim=-1))


def matrix_to_rot6d(m: Tensor) -> Tensor:
    return m[..., :, :2].transpose(-1, -2).reshape(*m.shape[:-2], 6)


def rot6d_to_matrix(d6: Tensor) -> Tensor:
    """Gram-Schmidt on the two stored columns (Zhou et al. 2019, Sec. 4.2)."""
    a1, a2 = d6[..., :3], d6[..., 3:]
    b1 = a1 / a1.norm(dim=-1, keepdim=True).clamp_min(1e-9)
    b2 = a2 - (b1 * a2).sum(-1, keepdim=True) * b1
    b2 = b2 / b2.norm(dim=-1, keepdim=True).clamp_min(1e-9)
    b3 = torch.cross(b1, b2, dim=-1)
    return torch.stack([b1, b2, b3], dim=-1)


def quat_to_rot6d(q: Tensor) -> Tensor:
    return matrix_to_rot6d(quat_to_matrix(q))


def rot6d_to_quat(d6: Tensor) -> Tensor:
    return matrix_to_quat(rot6d_to_matrix(d6))


def quat_to_yaw(q: Tensor) -> Tensor:
    """q's yaw (heading) angle about world z (rad), (...,)."""
    w, x, y, z = q.unbind(-1)
    return torch.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def yaw_quat(q: Tensor) -> Tensor:
    """The heading part of q: rotation about world z by q's yaw."""
    yaw = quat_to_yaw(q)
    zero = torch.zeros_like(yaw)
    return torch.stack([torch.cos(yaw / 2), zero, zero, torch.sin(yaw / 2)], dim=-1)


def axis_angle_to_quat(v: Tensor) -> Tensor:
    """Exponential map: rotation vector (..., 3) to quaternion."""
    angle = v.norm(dim=-1, keepdim=True)
    half = 0.5 * angle
    # sin(half)/angle with its Taylor series near zero, so gradients stay finite at 0
    k = torch.where(angle > 1e-6, torch.sin(half) / angle.clamp_min(1e-6), 0.5 - angle * angle / 48.0)
    return torch.cat([torch.cos(half), v * k], dim=-1)


def quat_to_axis_angle(q: Tensor) -> Tensor:
    """Logarithmic map, shortest rotation (w >= 0): quaternion to rotation vector."""
    q = torch.where(q[..., :1] < 0, -q, q)
    s = q[..., 1:].norm(dim=-1, keepdim=True)
    angle = 2.0 * torch.atan2(s, q[..., :1])
    k = torch.where(s > 1e-6, angle / s.clamp_min(1e-6), 2.0 + s * s / 3.0)
    return q[..., 1:] * k


def integrate_quat(q: Tensor, omega: Tensor, dt: float) -> Tensor:
    """q advanced by world-frame angular velocity omega over dt."""
    return quat_normalize(quat_mul(axis_angle_to_quat(omega * dt), q))


def angular_velocity(q0: Tensor, q1: Tensor, dt: float) -> Tensor:
    """World-frame angular velocity that takes q0 to q1 in dt (finite difference)."""
    return quat_to_axis_angle(quat_mul(q1, quat_conj(q0))) / dt


def quat_angle(q0: Tensor, q1: Tensor) -> Tensor:
    """Angle (rad) of the rotation between q0 and q1."""
    return quat_to_axis_angle(quat_mul(q1, quat_conj(q0))).norm(dim=-1)
