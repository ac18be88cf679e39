"""The ONNX policy format, one contract for the exporter (``mugen-export``) and the robot side
(`mugen_gym.deploy.sim2sim`): its tag, the graph's inputs and outputs, the student observation's
layout and the metadata keys. numpy-free and torch-free.

The graph (dynamic batch dimension B; #HS = the checkpoint's student history):

| input | shape | content |
|---|---|---|
| ``frame`` | (B, 52) | the current proprioception (`observation_layout.STUDENT_FRAME`); 75 wide below |
| ``goal`` | (B, 55) | the next reference frame (`observation_layout.STUDENT_GOAL`); more with look-ahead, below |
| ``history`` | (B, #HS, 52) | the previous frames, oldest first ((B, #HS, 75) with the last action) |

| output | shape | content |
|---|---|---|
| ``action`` | (B, 23) | the deterministic action (the policy mean) |
| ``next_history`` | (B, #HS, frame) | ``history[:, 1:] + frame``: feed it back next step |
| ``code`` | (B,) int64 | the codebook index chosen (VQ checkpoints only) |

A skill policy (``mugen-train --algo skills``, `mugen_rl.skills`) follows a velocity command
instead of a reference: its graph takes ``command`` (B, 3) in place of ``goal`` (`COMMAND_INPUTS`;
the root's forward and leftward speed in its heading frame, m/s, and its yaw rate, rad/s) and
always outputs ``code``; its metadata's ``inputs`` name ``command`` (`is_command_policy`) and
its ``command`` key gives the units and the ranges it was trained on.

A student trained with ``env.student_last_action`` has frames of 75: the proprioception, then the
previous control step's action as sent (`observation_layout.LAST_ACTION`; zero before the
policy's first step), named in the ``observation`` metadata. One trained with
``env.student_goal_lookahead`` [k1, k2, ...] has a goal of 55 values per reference frame: the next
frame's, then those k1, k2, ... control steps after it (the clip's last frame past its end), and
the metadata's ``observation.goal_lookahead`` lists the ks.

Metadata (ONNX ``metadata_props``, JSON values, and ``<file>.json`` beside it): our keys
(`METADATA_KEYS`) plus the keys mjlab / BeyondMimic exporters write (`mjlab_keys`), so a
controller built for those files reads the joint order, gains, default pose and action scale
of ours unchanged.
"""

from __future__ import annotations

from mugen_gym import observation_layout as layout

FORMAT = "mugen-onnx-policy-1"
INPUTS = ("frame", "goal", "history")
OUTPUTS = ("action", "next_history")
CODE_OUTPUT = "code"
#: a skill policy's graph inputs: the command in place of the goal
COMMAND_INPUTS = ("frame", "command", "history")
COMMAND_DIM = 3
#: the command's components in order, as a skills run's config names their ranges (``skills.commands``)
COMMAND_RANGES = ("lin_vel_x", "lin_vel_y", "yaw_rate")

#: the metadata keys every policy file has (values: see ``mugen-export``'s `policy_metadata`)
METADATA_KEYS = ("format", "joint_names", "default_joint_pos", "default_root_height", "action_scale", "action_clip",
                 "kp", "kd", "effort_limit", "armature", "joint_lower", "joint_upper", "pd_law", "control_dt",
                 "control_rate_hz", "history_length", "history_order", "observation", "inputs", "outputs",
                 "termination", "source")


def observation_metadata(frame: tuple = layout.STUDENT_FRAME, command: bool = False,
                         lookahead: tuple[int, ...] = ()) -> dict:
    """The ``observation`` metadata of the student's layout (`frame`: its frame's segments,
    `ObservationLayout.student_frame`; `lookahead`: its goal's later frames,
    `ObservationLayout.student_goal_lookahead`): sizes, segment slices, meanings; with `command`
    (a skill policy) no goal, whose place the command takes."""
    if command:
        return {"frame_dim": layout.size(frame), "command_dim": COMMAND_DIM, "frame": layout.slices(frame),
                "meaning": {s.name: s.meaning for s in frame}}
    goal = layout.ObservationLayout(student_goal_lookahead=tuple(lookahead)).student_goal
    return {"frame_dim": layout.size(frame), "goal_dim": layout.size(goal),
            "frame": layout.slices(frame), "goal": layout.slices(goal),
            **({"goal_lookahead": list(lookahead)} if lookahead else {}),
            "meaning": {s.name: s.meaning for s in frame + goal}}


def is_command_policy(meta: dict) -> bool:
    """Whether a policy file's metadata is a skill policy's (a ``command`` input, no ``goal``)."""
    return "command" in meta["inputs"]


def mjlab_keys(meta: dict) -> dict:
    """The metadata keys of mjlab's / BeyondMimic's ONNX exports, from ours: joint names,
    stiffness and damping (our kp, kd), default joint positions, action scale, and the names
    of the observation terms in input order."""
    return {"joint_names": list(meta["joint_names"]), "joint_stiffness": list(meta["kp"]),
            "joint_damping": list(meta["kd"]), "default_joint_pos": list(meta["default_joint_pos"]),
            "action_scale": list(meta["action_scale"]),
            "observation_names": [*meta["observation"]["frame"],
                                  *(["command"] if is_command_policy(meta) else meta["observation"]["goal"]),
                                  "history"]}

