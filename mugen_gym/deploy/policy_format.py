"""The ONNX policy format, one contract for the exporter (``mugen-export``) and the robot side
(`mugen_gym.deploy.sim2sim`): its tag, the graph's inputs and outputs, the student observation's
layout and the metadata keys. numpy-free and torch-free.

The graph (dynamic batch dimension B; #HS = the checkpoint's student history):

| input | shape | content |
|---|---|---|
| ``frame`` | (B, 52) | the current proprioception (`observation_layout.STUDENT_FRAME`); 75 wide below |
| ``goal`` | (B, 55) | the next reference frame (`observation_layout.STUDENT_GOAL`) |
| ``history`` | (B, #HS, 52) | the previous frames, oldest first ((B, #HS, 75) with the last action) |

| output | shape | content |
|---|---|---|
| ``action`` | (B, 23) | the deterministic action (the policy mean) |
| ``next_history`` | (B, #HS, frame) | ``history[:, 1:] + frame``: feed it back next step |
| ``code`` | (B,) int64 | the codebook index chosen (VQ checkpoints only) |

A student trained with ``env.student_last_action`` has frames of 75: the proprioception, then the
previous control step's action as sent (`observation_layout.LAST_ACTION`; zero before the
policy's first step), named in the ``observation`` metadata.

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

#: the metadata keys every policy file has (values: see ``mugen-export``'s `policy_metadata`)
METADATA_KEYS = ("format", "joint_names", "default_joint_pos", "default_root_height", "action_scale", "action_clip",
                 "kp", "kd", "effort_limit", "armature", "joint_lower", "joint_upper", "pd_law", "control_dt",
                 "control_rate_hz", "history_length", "history_order", "observation", "inputs", "outputs",
                 "termination", "source")


def observation_metadata(frame: tuple = layout.STUDENT_FRAME) -> dict:
    """The ``observation`` metadata of the student's layout (`frame`: its frame's segments,
    `ObservationLayout.student_frame`): sizes, segment slices, meanings."""
    segments = frame + layout.STUDENT_GOAL
    return {"frame_dim": layout.size(frame), "goal_dim": layout.STUDENT_GOAL_DIM,
            "frame": layout.slices(frame), "goal": layout.slices(layout.STUDENT_GOAL),
            "meaning": {s.name: s.meaning for s in segments}}


def mjlab_keys(meta: dict) -> dict:
    """The metadata keys of mjlab's / BeyondMimic's ONNX exports, from ours: joint names,
    stiffness and damping (our kp, kd), default joint positions, action scale, and the names
    of the observation terms in input order."""
    return {"joint_names": list(meta["joint_names"]), "joint_stiffness": list(meta["kp"]),
            "joint_damping": list(meta["kd"]), "default_joint_pos": list(meta["default_joint_pos"]),
            "action_scale": list(meta["action_scale"]),
            "observation_names": [*meta["observation"]["frame"], *meta["observation"]["goal"], "history"]}

