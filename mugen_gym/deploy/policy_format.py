"""The ONNX policy format, one contract for the exporter (``mugen-export``) and the robot side
(`mugen_gym.deploy.sim2sim`): its tag, the graph's inputs and outputs, the student observation's
layout and the metadata keys. numpy-free and torch-free.

The graph (dynamic batch dimension B; #HS = the checkpoint's student history):

| input | shape | content |
|---|---|---|
| ``frame`` | (B, 52) | the current proprioception (`FRAME_LAYOUT`) |
| ``goal`` | (B, 55) | the next reference frame (`GOAL_LAYOUT`) |
| ``history`` | (B, #HS, 52) | the previous frames, oldest first |

| output | shape | content |
|---|---|---|
| ``action`` | (B, 23) | the deterministic action (the policy mean) |
| ``next_history`` | (B, #HS, 52) | ``history[:, 1:] + frame``: feed it back next step |
| ``code`` | (B,) int64 | the codebook index chosen (VQ checkpoints only) |

Metadata (ONNX ``metadata_props``, JSON values, and ``<file>.json`` beside it): our keys
(`METADATA_KEYS`) plus the keys mjlab / BeyondMimic exporters write (`mjlab_keys`), so a
controller built for those files reads the joint order, gains, default pose and action scale
of ours unchanged.
"""

from __future__ import annotations

FORMAT = "mugen-onnx-policy-1"
INPUTS = ("frame", "goal", "history")
OUTPUTS = ("action", "next_history")
CODE_OUTPUT = "code"

#: The student's observation layout (`mugen_gym.observations`), name -> size, in order.
FRAME_LAYOUT = (("projected_gravity", 3), ("base_ang_vel", 3), ("joint_pos_rel", 23), ("joint_vel", 23))
GOAL_LAYOUT = (("ref_joint_pos_rel", 23), ("ref_joint_vel", 23), ("ref_root_lin_vel_local", 3),
               ("ref_root_ang_vel_local", 3), ("ref_projected_gravity", 3))
FRAME_DIM = sum(n for _, n in FRAME_LAYOUT)
GOAL_DIM = sum(n for _, n in GOAL_LAYOUT)
OBS_MEANING = {
    "projected_gravity": "unit gravity vector (0, 0, -1) in the pelvis frame, from the IMU (pelvis) quaternion",
    "base_ang_vel": "pelvis angular velocity in the pelvis frame (rad/s), the gyro",
    "joint_pos_rel": "joint positions minus default_joint_pos (rad), joint_names order",
    "joint_vel": "joint velocities (rad/s)",
    "ref_joint_pos_rel": "the next reference frame's joint positions minus default_joint_pos",
    "ref_joint_vel": "the next reference frame's joint velocities (backward differences at control_dt)",
    "ref_root_lin_vel_local": "reference pelvis linear velocity in the reference's own pelvis frame (m/s)",
    "ref_root_ang_vel_local": "reference pelvis angular velocity in the reference's own pelvis frame (rad/s)",
    "ref_projected_gravity": "unit gravity in the reference's pelvis frame",
}
#: the metadata keys every policy file has (values: see ``mugen-export``'s `policy_metadata`)
METADATA_KEYS = ("format", "joint_names", "default_joint_pos", "default_root_height", "action_scale", "action_clip",
                 "kp", "kd", "effort_limit", "armature", "joint_lower", "joint_upper", "pd_law", "control_dt",
                 "control_rate_hz", "history_length", "history_order", "observation", "inputs", "outputs",
                 "termination", "source")


def slices(layout) -> dict[str, list[int]]:
    """name -> [start, stop) of each segment of a layout."""
    out, i = {}, 0
    for name, n in layout:
        out[name] = [i, i + n]
        i += n
    return out


def mjlab_keys(meta: dict) -> dict:
    """The metadata keys of mjlab's / BeyondMimic's ONNX exports, from ours: joint names,
    stiffness and damping (our kp, kd), default joint positions, action scale, and the names
    of the observation terms in input order."""
    return {"joint_names": list(meta["joint_names"]), "joint_stiffness": list(meta["kp"]),
            "joint_damping": list(meta["kd"]), "default_joint_pos": list(meta["default_joint_pos"]),
            "action_scale": list(meta["action_scale"]),
            "observation_names": [name for name, _ in FRAME_LAYOUT + GOAL_LAYOUT] + ["history"]}

