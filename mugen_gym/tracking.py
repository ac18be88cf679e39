"""Tracking errors, the paper's metrics and a tracking reward, from simulated vs reference states.

Metrics (paper Sec. ablation study): MJRE, the mean absolute joint angle error (for hinge
joints the local rotation error between a joint and its reference joint is the angle
difference), and MVE, the norm of the root linear velocity error (world frame; also in each
root's own heading frame, ``root_vel_heading``, which does not charge a drifted heading). SR
is decided per episode by the env (no fall before the end).

The reward (for PPO-style baselines; the MuGen teacher is trained on the differentiable
Eq. 3 instead) follows BeyondMimic's terms (HybridRobotics/whole_body_tracking): ``exp(-err^2 / sigma^2)`` for the
anchor (torso) position and orientation, and for all bodies' positions, orientations,
linear and angular velocities relative to the root in the heading frame, minus an action
rate penalty; optionally (off by default, as in BeyondMimic) a kernel on the joint angles
(DeepMimic's pose term) and a termination penalty (Isaac Lab's ``is_terminated`` term).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from mugen_gym.kinematics import BodyState
from mugen_gym.rotations import quat_angle, quat_rotate_inv


@dataclass
class RewardConfig:
    """Each term's weight and each kernel's width (BeyondMimic's: weight 1 per kernel)."""

    anchor_body: int = 13  # torso_link in BODY_NAMES
    sigma_anchor_pos: float = 0.3
    sigma_anchor_ori: float = 0.4
    sigma_body_pos: float = 0.3
    sigma_body_ori: float = 0.4
    sigma_body_lin_vel: float = 1.0
    sigma_body_ang_vel: float = 3.14
    weight_anchor_pos: float = 1.0
    weight_anchor_ori: float = 1.0
    weight_body_pos: float = 1.0
    weight_body_ori: float = 1.0
    weight_body_lin_vel: float = 1.0
    weight_body_ang_vel: float = 1.0
    # beyond BeyondMimic (whose terms see bodies, not joints): a kernel on the joint angles, the
    # error MJRE measures. Off by default; sigma from DeepMimic's pose reward (Peng et al. 2018,
    # exp(-2 sum_j dq_j^2)) written as a mean over the 23 joints: sigma^2 = 1 / (2 * 23)
    sigma_joint_pos: float = 0.15
    weight_joint_pos: float = 0.0
    action_rate_weight: float = 0.1  # the penalty's weight (the term is its negative)
    # a size (>= 0), charged as its negative once, on the step an episode is terminated (fell or
    # deviated, also on the time-out step; not a time-out alone or a blow-up). 0 = BeyondMimic's
    # reward; Isaac Lab's G1 velocity task (isaaclab_tasks, locomotion/velocity/config/g1) weighs
    # is_terminated -200 against velocity-tracking kernels of weight 1 and 2
    termination_weight: float = 0.0


def _local(body: BodyState) -> BodyState:
    """Bodies relative to the root, in the root heading frame (targets shifted to the robot)."""
    return body.in_frame(body.heading(), body.pos[..., 0, :])


def tracking_errors(body: BodyState, joint_pos: Tensor, ref: BodyState, ref_joint_pos: Tensor,
                    anchor_body: int = 13) -> dict[str, Tensor]:
    """Per-env errors (N,) between the robot and its reference at the same instant."""
    lb, lr = _local(body), _local(ref)
    return {
        "joint_rot": (joint_pos - ref_joint_pos).abs().mean(-1),  # MJRE per step (rad)
        "root_vel": (body.lin_vel[..., 0, :] - ref.lin_vel[..., 0, :]).norm(dim=-1),  # MVE per step (m/s)
        # the same with each root velocity in its own heading frame: no charge for heading drift
        "root_vel_heading": (lb.lin_vel[..., 0, :] - lr.lin_vel[..., 0, :]).norm(dim=-1),
        "global_body_pos": (body.pos - ref.pos).norm(dim=-1).mean(-1),  # drift included (m)
        "anchor_pos": (body.pos[..., anchor_body, :] - ref.pos[..., anchor_body, :]).norm(dim=-1),
        "anchor_ori": quat_angle(body.quat[..., anchor_body, :], ref.quat[..., anchor_body, :]),
        "anchor_height": (body.pos[..., anchor_body, 2] - ref.pos[..., anchor_body, 2]).abs(),
        "anchor_gravity_z": (_gravity_z(body.quat[..., anchor_body, :])
                             - _gravity_z(ref.quat[..., anchor_body, :])).abs(),
        "body_pos_sq": ((lb.pos - lr.pos) ** 2).sum(-1).mean(-1),
        "body_ori_sq": (quat_angle(lb.quat, lr.quat) ** 2).mean(-1),
        "body_lin_vel_sq": ((lb.lin_vel - lr.lin_vel) ** 2).sum(-1).mean(-1),
        "body_ang_vel_sq": ((lb.ang_vel - lr.ang_vel) ** 2).sum(-1).mean(-1),
        "joint_pos_sq": ((joint_pos - ref_joint_pos) ** 2).mean(-1),
    }


def _gravity_z(quat: Tensor) -> Tensor:
    """z component of gravity's direction (0, 0, -1) seen in the frame of `quat`."""
    down = torch.zeros_like(quat[..., 1:])
    down[..., 2] = -1.0
    return quat_rotate_inv(quat, down)[..., 2]


#: the names of `reward_terms`, in its order
REWARD_TERMS = ("anchor_pos", "anchor_ori", "body_pos", "body_ori", "body_lin_vel", "body_ang_vel", "joint_pos",
                "action_rate", "termination")


#: kernel name -> (its error in `tracking_errors`, whether that error is a norm, to be squared)
_KERNEL_ERRORS = {"anchor_pos": ("anchor_pos", True), "anchor_ori": ("anchor_ori", True),
                  "body_pos": ("body_pos_sq", False), "body_ori": ("body_ori_sq", False),
                  "body_lin_vel": ("body_lin_vel_sq", False), "body_ang_vel": ("body_ang_vel_sq", False),
                  "joint_pos": ("joint_pos_sq", False)}


def kernel(sq_error: Tensor, sigma: float, weight: float) -> Tensor:
    """One tracking term: ``weight * exp(-err^2 / sigma^2)``."""
    return weight * torch.exp(-sq_error / sigma ** 2)


def reward_terms(err: dict[str, Tensor], action: Tensor, last_action: Tensor, terminated: Tensor,
                 cfg: RewardConfig) -> dict[str, Tensor]:
    """The reward's named terms, each (N,) and weighted (`RewardConfig`): the exponential tracking
    kernels, the (negative) action-rate penalty and the (negative) termination penalty on the envs
    `terminated` (N,) bool this step. The env logs each as ``Episode_Reward/<name>``."""
    terms = {}
    for name, (key, is_norm) in _KERNEL_ERRORS.items():
        sq = err[key] ** 2 if is_norm else err[key]
        terms[name] = kernel(sq, getattr(cfg, f"sigma_{name}"), getattr(cfg, f"weight_{name}"))
    terms["action_rate"] = -cfg.action_rate_weight * ((action - last_action) ** 2).sum(-1)
    terms["termination"] = -cfg.termination_weight * terminated.to(action.dtype)
    return terms


