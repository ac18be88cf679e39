"""Batched forward kinematics of the G1 in PyTorch: body poses and velocities from (qpos, qvel).

MuJoCo computes the same quantities one `MjData` at a time; here thousands of envs or
motion frames go through one tensor program (on any device), which is what the env's
observations and the motion library's reference states need. `tests/test_kinematics.py`
checks it against `mujoco.mj_kinematics`.

Velocities are those of each body frame's origin in the world frame (linear) and the
body's angular velocity in the world frame.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import mujoco
import numpy as np
import torch
from torch import Tensor

from mugen_gym.rotations import axis_angle_to_quat, quat_conj, quat_mul, quat_rotate, quat_rotate_inv, yaw_quat


@dataclass
class BodyState:
    """World-frame states of the robot's bodies (paper App. Observation Space, global space).

    Attributes (leading batch dims ``...``; bodies in `robot.BODY_NAMES` order, root first):
        pos: (..., B, 3) positions (m); quat: (..., B, 4) orientations, w x y z;
        lin_vel: (..., B, 3) linear velocities (m/s); ang_vel: (..., B, 3) angular velocities (rad/s).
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
        """(..., 4) yaw-only quaternion of the root."""
        return yaw_quat(self.quat[..., 0, :])

    def in_frame(self, frame_quat: Tensor, origin: Tensor) -> BodyState:
        """The same states seen from a frame at `origin` (..., 3) with orientation `frame_quat` (..., 4)."""
        q = frame_quat.unsqueeze(-2).expand_as(self.quat)
        return BodyState(quat_rotate_inv(q, self.pos - origin.unsqueeze(-2)), quat_mul(quat_conj(q), self.quat),
                         quat_rotate_inv(q, self.lin_vel), quat_rotate_inv(q, self.ang_vel))

    def map(self, fn: Callable[[Tensor], Tensor]) -> BodyState:
        return BodyState(*(fn(getattr(self, f)) for f in self.FIELDS))

    def detach(self) -> BodyState:
        return self.map(Tensor.detach)

    def __getitem__(self, idx) -> BodyState:
        """Index the batch dims only (the body and component dims are kept)."""
        return self.map(lambda t: t[idx])

    @staticmethod
    def stack(states: Sequence[BodyState], dim: int = 0) -> BodyState:
        """Stack along a new batch dim ``dim`` (0 <= dim <= len(batch_shape))."""
        return BodyState(*(torch.stack([getattr(s, f) for s in states], dim=dim) for f in BodyState.FIELDS))

    def to_dict(self, prefix: str = "state") -> dict[str, Tensor]:
        """Flat named tensors ``{prefix}.pos`` ... for the replay buffer."""
        return {f"{prefix}.{f}": getattr(self, f) for f in self.FIELDS}

    @staticmethod
    def from_dict(d: dict[str, Tensor], prefix: str = "state") -> BodyState:
        return BodyState(*(d[f"{prefix}.{f}"] for f in BodyState.FIELDS))


class ForwardKinematics:
    """FK for a tree of bodies with one hinge each below a free-floating root.

    Built from a compiled `MjModel` (`robot.model`); joints must sit at their body's
    origin, as in the G1 descriptions.
    """

    def __init__(self, robot, device: str | torch.device = "cpu", dtype=torch.float32):
        m = robot.model
        ids = [int(i) for i in robot.body_ids]
        index = {b: k for k, b in enumerate(ids)}
        self.parent = []  # index into BODY_NAMES of each body's parent (-1 for the root)
        self.joint_col = []  # column of its hinge in the 23-joint vector
        joint_of_body = {int(m.jnt_bodyid[m.joint(n).id]): k for k, n in enumerate(robot.joint_names)}
        for k, b in enumerate(ids):
            if k == 0:
                self.parent.append(-1)
                self.joint_col.append(-1)
                continue
            p = int(m.body_parentid[b])
            if p not in index or b not in joint_of_body:
                raise ValueError(f"body {m.body(b).name!r}: FK needs a parent in the body set and one hinge joint")
            jid = m.joint(robot.joint_names[joint_of_body[b]]).id
            if np.abs(m.jnt_pos[jid]).max() > 1e-9:
                raise ValueError(f"joint {m.joint(jid).name!r} is not at its body's origin")
            self.parent.append(index[p])
            self.joint_col.append(joint_of_body[b])
        kw = dict(device=device, dtype=dtype)
        axes = np.zeros((len(ids), 3))
        for k, col in enumerate(self.joint_col):
            if col >= 0:
                axes[k] = m.jnt_axis[m.joint(robot.joint_names[col]).id]
        # Bodies grouped by depth: each level is one batched step (6 levels for the G1, not 23 bodies).
        depth = [0] * len(ids)
        for k in range(1, len(ids)):
            depth[k] = depth[self.parent[k]] + 1
        order = sorted(range(len(ids)), key=lambda k: (depth[k], k))  # bodies in level order
        where = {k: i for i, k in enumerate(order)}  # position of body k in the level order
        self.levels = []
        for d in range(1, max(depth) + 1):
            bodies = [k for k in order if depth[k] == d]
            self.levels.append({
                "parent": torch.tensor([where[self.parent[k]] for k in bodies], device=device),
                "col": torch.tensor([self.joint_col[k] for k in bodies], device=device),
                "offset_pos": torch.tensor(m.body_pos[[ids[k] for k in bodies]], **kw),
                "offset_quat": torch.tensor(m.body_quat[[ids[k] for k in bodies]], **kw),
                "axis": torch.tensor(axes[bodies], **kw),
            })
        self.unorder = torch.tensor([where[k] for k in range(len(ids))], device=device)
        # per joint column: its body, that body's parent, fixed offset rotation and hinge axis (`joint_state`)
        by_col = sorted((col, k) for k, col in enumerate(self.joint_col) if col >= 0)
        bodies = [k for _, k in by_col]
        self._joint_body = torch.tensor(bodies, device=device)
        self._joint_parent = torch.tensor([self.parent[k] for k in bodies], device=device)
        self._joint_offset_quat = torch.tensor(m.body_quat[[ids[k] for k in bodies]], **kw)
        self._joint_axis = torch.tensor(axes[bodies], **kw)

    def __call__(self, root_pos: Tensor, root_quat: Tensor, joint_pos: Tensor,
                 root_lin_vel: Tensor | None = None, root_ang_vel_world: Tensor | None = None,
                 joint_vel: Tensor | None = None) -> BodyState:
        """Body states for a batch (...,) of configurations.

        Args:
            root_pos (..., 3), root_quat (..., 4), joint_pos (..., 23): the pose.
            root_lin_vel, root_ang_vel_world (..., 3), joint_vel (..., 23): the velocity,
                world frame (MuJoCo's free joint stores angular velocity in the body frame:
                rotate it first). Zero when omitted.
        """
        zeros3 = torch.zeros_like(root_pos)
        v_root = zeros3 if root_lin_vel is None else root_lin_vel
        w_root = zeros3 if root_ang_vel_world is None else root_ang_vel_world
        qd = torch.zeros_like(joint_pos) if joint_vel is None else joint_vel
        # (..., bodies so far, k) in level order; each level reads its parents from them
        pos, quat, lin, ang = (x.unsqueeze(-2) for x in (root_pos, root_quat, v_root, w_root))
        for lv in self.levels:
            pp, pq, pl, pa = (x[..., lv["parent"], :] for x in (pos, quat, lin, ang))
            q_joint, qd_joint = joint_pos[..., lv["col"]].unsqueeze(-1), qd[..., lv["col"]].unsqueeze(-1)
            p_k = pp + quat_rotate(pq, lv["offset_pos"].expand_as(pp))
            q_fixed = quat_mul(pq, lv["offset_quat"].expand_as(pq))
            axis = lv["axis"].expand_as(pp)
            q_k = quat_mul(q_fixed, axis_angle_to_quat(axis * q_joint))
            w_k = pa + quat_rotate(q_fixed, axis) * qd_joint
            v_k = pl + torch.cross(pa, p_k - pp, dim=-1)
            pos, quat = torch.cat([pos, p_k], -2), torch.cat([quat, q_k], -2)
            lin, ang = torch.cat([lin, v_k], -2), torch.cat([ang, w_k], -2)
        u = self.unorder
        return BodyState(pos[..., u, :], quat[..., u, :], lin[..., u, :], ang[..., u, :])

    def joint_state(self, body: BodyState) -> tuple[Tensor, Tensor]:
        """The inverse of the joint part of FK: joint positions and velocities (..., 23) of body
        states, e.g. the world model's predictions (which carry no joint coordinates). Per hinge,
        the child's rotation relative to its parent's offset frame is a turn about the axis by
        the angle, q_rel = (cos a/2, sin a/2 axis), so a = 2 atan2(<v, axis>, w) (the sign of the
        double cover chosen with w >= 0, a in (-pi, pi]); the joint velocity is the child's
        angular velocity relative to its parent's along the axis in world coordinates.
        Differentiable; exact (to float error) on FK's own output."""
        q_child, q_parent = body.quat[..., self._joint_body, :], body.quat[..., self._joint_parent, :]
        q_fixed = quat_mul(q_parent, self._joint_offset_quat.expand_as(q_parent))
        q_rel = quat_mul(quat_conj(q_fixed), q_child)
        sign = torch.where(q_rel[..., :1] < 0, -1.0, 1.0)
        along = (q_rel[..., 1:] * self._joint_axis).sum(-1, keepdim=True)
        joint_pos = 2.0 * torch.atan2(sign * along, sign * q_rel[..., :1]).squeeze(-1)
        relative = body.ang_vel[..., self._joint_body, :] - body.ang_vel[..., self._joint_parent, :]
        axis_world = quat_rotate(q_fixed, self._joint_axis.expand_as(relative))
        return joint_pos, (relative * axis_world).sum(-1)

    def from_qpos_qvel(self, qpos: Tensor, qvel: Tensor, qpos_adr, dof_adr) -> BodyState:
        """Body states from MuJoCo's generalized coordinates (..., nq) and velocities (..., nv)."""
        root_quat = qpos[..., 3:7]
        return self(qpos[..., 0:3], root_quat, qpos[..., qpos_adr],
                    qvel[..., 0:3], quat_rotate(root_quat, qvel[..., 3:6]), qvel[..., dof_adr])


def mujoco_body_states(robot, qpos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Reference FK by MuJoCo for one configuration: (pos (B,3), quat (B,4)) of BODY_NAMES."""
    data = mujoco.MjData(robot.model)
    data.qpos[:] = qpos
    mujoco.mj_kinematics(robot.model, data)
    return data.xpos[robot.body_ids].copy(), data.xquat[robot.body_ids].copy()
