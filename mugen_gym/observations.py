"""The two observation groups of the paper (App. Observation Space), as pure torch functions.

The layout (segment names, sizes, order) is `mugen_gym.observation_layout`; this module
computes the features in that order.

Both the env and the trainer's world-model rollouts call these, so the teacher sees the
same features from simulated and from predicted states (and gradients flow through them).

Teacher (global space, privileged), per frame, ``TEACHER_FRAME_DIM = 24 * 15 + 1``:

| features | size | frame |
|---|---|---|
| body position minus root position | 24 x 3 | root heading (yaw) frame |
| body orientation, 6-D | 24 x 6 | root heading frame |
| body linear velocity | 24 x 3 | root heading frame |
| body angular velocity | 24 x 3 | root heading frame |
| root height | 1 | world |

The teacher's goal is the reference's next frame in the same layout but expressed in the
*robot's* root heading frame and relative to the robot's root position, so drift shows.

Student (local space, what the robot senses), per frame, ``STUDENT_FRAME_DIM = 52``:
projected gravity (3) and root angular velocity (3), both in the pelvis frame, joint
positions minus the default pose (23), joint velocities (23). Its goal,
``STUDENT_GOAL_DIM = 55``: the reference's next joint positions minus default (23) and
joint velocities (23), and its root linear velocity, angular velocity and projected
gravity in the reference's own pelvis frame (3 + 3 + 3): no global position, no height.
"""

from __future__ import annotations

import torch
from torch import Tensor

from mugen_gym.kinematics import BodyState
from mugen_gym.rotations import quat_rotate_inv, quat_to_rot6d

_GRAVITY = (0.0, 0.0, -1.0)


def heading_frame_features(body: BodyState, origin: Tensor, heading: Tensor) -> Tensor:
    """Bodies in the frame at `origin` (..., 3) with yaw `heading` (..., 4), flattened, plus root height."""
    b = body.in_frame(heading, origin)
    feats = torch.cat([b.pos, quat_to_rot6d(b.quat), b.lin_vel, b.ang_vel], dim=-1).flatten(-2)
    return torch.cat([feats, body.pos[..., 0, 2:3]], dim=-1)


def teacher_state(body: BodyState) -> Tensor:
    """The teacher's state features (..., TEACHER_FRAME_DIM) of simulated or predicted states."""
    return heading_frame_features(body, body.pos[..., 0, :], body.heading())


def teacher_goal(reference: BodyState, robot: BodyState) -> Tensor:
    """The reference frame as seen from the robot's root heading frame (..., TEACHER_FRAME_DIM)."""
    return heading_frame_features(reference, robot.pos[..., 0, :], robot.heading())


def projected_gravity(root_quat: Tensor) -> Tensor:
    g = torch.zeros_like(root_quat[..., :3])  # made on the device: no host-to-device copy per step
    g[..., 2] = _GRAVITY[2]
    return quat_rotate_inv(root_quat, g)


def student_state(joint_pos: Tensor, joint_vel: Tensor, root_quat: Tensor, root_ang_vel_world: Tensor,
                  default_joint_pos: Tensor, noise: Tensor | None = None, last_action: Tensor | None = None) -> Tensor:
    """The student's state frame: its proprioception (..., STUDENT_FRAME_DIM), then `last_action`
    if given (`observation_layout.LAST_ACTION`), plus optional sensor noise in the same layout
    (`student_frame_noise`)."""
    parts = [projected_gravity(root_quat), quat_rotate_inv(root_quat, root_ang_vel_world),
             joint_pos - default_joint_pos, joint_vel]
    frame = torch.cat(parts if last_action is None else [*parts, last_action], dim=-1)
    return frame if noise is None else frame + noise


def student_frame_noise(noise: dict[str, Tensor], last_action: bool = False) -> Tensor:
    """Sensor noise (`mugen_gym.randomization.observation_noise`) in the layout of a student
    state frame (..., STUDENT_FRAME_DIM, + NUM_JOINTS zeros with `last_action`: the command sent
    is known exactly)."""
    parts = [noise["gravity"], noise["ang_vel"], noise["joint_pos"], noise["joint_vel"]]
    return torch.cat(parts + ([torch.zeros_like(noise["joint_pos"])] if last_action else []), dim=-1)


def student_goal(ref_joint_pos: Tensor, ref_joint_vel: Tensor, ref_body: BodyState,
                 default_joint_pos: Tensor) -> Tensor:
    """What a robot can be told of the next reference frame (..., STUDENT_GOAL_DIM)."""
    q = ref_body.quat[..., 0, :]
    return torch.cat([ref_joint_pos - default_joint_pos, ref_joint_vel,
                      quat_rotate_inv(q, ref_body.lin_vel[..., 0, :]),
                      quat_rotate_inv(q, ref_body.ang_vel[..., 0, :]),
                      projected_gravity(q)], dim=-1)
