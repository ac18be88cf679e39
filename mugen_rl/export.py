"""The student policy, with its history handling, as an ONNX file (``mugen-export``'s library).

Any checkpoint of ``mugen-train``: MuGen's student (algos mugen / mlp / vae) or rsl-rl's
actor of a ppo run (its observation normalization inside the graph), with the same inputs,
outputs and metadata. A skill policy (algo skills, `OnnxSkillPolicy`) takes a velocity command
in place of the goal; its metadata adds ``command`` (order, units, frame, trained ranges).
The graph's inputs and outputs, the observation layout and the metadata
keys are the ONNX policy format of `mugen_gym.deploy.policy_format` (torch-free: the robot
side reads the same module).

PD targets are ``default_joint_pos + action_scale * action``. At start, fill the history
with the first frame (the env does so at reset). The graph takes raw observations (MuGen's
policy has no input normalization; a ppo actor's normalizer is part of the graph), so
nothing else happens outside it. Everything a deployment needs (joint order, default pose,
action scale, gains, effort limits, control rate, observation layout, history length,
frames, format version) is embedded in the ONNX ``metadata_props`` (JSON values) and
written beside it as ``<out>.json``.
"""

from __future__ import annotations

import contextlib
import io
import json
import logging
import os
import warnings

import numpy as np
import torch
from torch import Tensor, nn

from mugen_gym.deploy import policy_format as fmt
from mugen_gym.files import atomic_path


class ExportError(ValueError):
    """A checkpoint that cannot be exported as asked (non-finite weights, an opset the exporter does not produce)."""


class OnnxStudent(nn.Module):
    """(frame, goal, history) -> (action, next_history[, code]) of a student `LatentPolicy`.

    The same computation as `LatentPolicy.forward` in eval mode; the VQ nearest-code
    search is written as explicit squared distances (``torch.cdist`` has no ONNX export).
    """

    def __init__(self, policy: nn.Module, vq: bool):
        super().__init__()
        self.policy, self.vq = policy, vq

    def forward(self, frame: Tensor, goal: Tensor, history: Tensor):
        frames = torch.cat([history, frame.unsqueeze(1)], dim=1)
        state = frames.flatten(1)
        e_s, h = self.policy.encode(state, goal)
        if self.vq:
            cb = self.policy.bottleneck.codebook
            dist = (h * h).sum(-1, keepdim=True) - 2.0 * h @ cb.t() + (cb * cb).sum(-1)
            code = dist.argmin(-1)
            zq = cb[code]
        else:
            zq, _, _ = self.policy.bottleneck(h, update=False)
        mean, _ = self.policy.decode(state, zq, e_s)
        if self.vq:
            return mean, frames[:, 1:], code
        return mean, frames[:, 1:]


class OnnxRslRlStudent(nn.Module):
    """(frame, goal, history) -> (action, next_history) of an rsl-rl actor on the student
    observation: the env's student layout ``[history frames (oldest first), frame, goal]`` into
    rsl-rl's own export module (`MLPModel.as_onnx`: normalizer, MLP, deterministic output)."""

    def __init__(self, actor: nn.Module):
        super().__init__()
        self.actor = actor.as_onnx()

    def forward(self, frame: Tensor, goal: Tensor, history: Tensor):
        frames = torch.cat([history, frame.unsqueeze(1)], dim=1)
        return self.actor(torch.cat([frames.flatten(1), goal], dim=-1)), frames[:, 1:]


class OnnxSkillPolicy(nn.Module):
    """(frame, command, history) -> (action, next_history, code) of a skill policy: the actor's
    most likely code for (proprioception, command) (rsl-rl's `MLPModel.as_onnx`, an argmax),
    its codebook row, the frozen student decoder; the computation of `SkillLoadedPolicy.steer`."""

    def __init__(self, loaded):
        super().__init__()
        self.actor = loaded.actor.as_onnx()
        self.decoder = loaded.alg.student_average
        self.codebook = loaded.codebook

    def forward(self, frame: Tensor, command: Tensor, history: Tensor):
        frames = torch.cat([history, frame.unsqueeze(1)], dim=1)
        state = frames.flatten(1)
        code = self.actor(torch.cat([state, command], dim=-1)).squeeze(-1).long()
        mean, _ = self.decoder.decode(state, self.codebook.lookup(code))
        return mean, frames[:, 1:], code


def export_module(loaded) -> nn.Module:
    """The ONNX-exportable module of a loaded checkpoint (`mugen_rl.checkpoints.load_policy`)."""
    from mugen_rl.checkpoints import RslRlLoadedPolicy
    from mugen_rl.skills import SkillLoadedPolicy

    if isinstance(loaded, SkillLoadedPolicy):
        return OnnxSkillPolicy(loaded).eval()
    if isinstance(loaded, RslRlLoadedPolicy):
        if loaded.config["ppo"]["actor"]["network_cfg"] is not None:  # a fine-tuned MuGen student
            return OnnxStudent(loaded.actor.mlp.policy, loaded.codebook is not None).eval()
        return OnnxRslRlStudent(loaded.actor).eval()
    return OnnxStudent(loaded.alg.student_average, loaded.codebook is not None).eval()


def _normalization(loaded) -> str:
    from mugen_rl.checkpoints import RslRlLoadedPolicy

    if isinstance(loaded, RslRlLoadedPolicy) and loaded.config["ppo"]["actor"].get("obs_normalization"):
        return "none outside the graph: raw values (the rsl-rl actor's empirical normalization is inside it)"
    return "none: raw values"


def policy_metadata(loaded, robot=None) -> dict:
    """Everything a deployment needs, JSON-able (see the module docstring)."""
    from mugen_gym.observation_layout import ObservationLayout
    from mugen_gym.robot import DEFAULT_ROOT_HEIGHT, FOOT_LIKE_BODIES, Robot
    from mugen_rl.skills import SkillLoadedPolicy

    robot = robot or Robot.default()
    skill = isinstance(loaded, SkillLoadedPolicy)
    env = loaded.config["env"]
    layout = ObservationLayout.of_env(env)
    frame, frame_dim = layout.student_frame, layout.student_frame_dim
    vq = loaded.codebook is not None
    lst = lambda a: [float(x) for x in np.asarray(a)]  # noqa: E731
    meta = {
        "format": fmt.FORMAT,
        "joint_names": list(robot.joint_names),
        "default_joint_pos": lst(robot.default_joint_pos),
        "default_root_height": DEFAULT_ROOT_HEIGHT,
        "action_scale": lst(robot.action_scale),
        "action_clip": float(env["action_clip"]),
        "kp": lst(robot.kp),
        "kd": lst(robot.kd),
        "effort_limit": lst(robot.effort_limit),
        "armature": lst(robot.armature),
        "joint_lower": lst(robot.joint_lower),
        "joint_upper": lst(robot.joint_upper),
        "pd_law": "q_target = default_joint_pos + action_scale * clip(action, -action_clip, action_clip); "
                  "tau = clip(kp * (q_target - q) - kd * qd, -effort_limit, effort_limit)",
        "control_dt": float(env["control_dt"]),
        "control_rate_hz": round(1.0 / float(env["control_dt"]), 6),
        "history_length": int(loaded.student_history),
        "history_order": "oldest first; next_history = history[1:] + [frame]; at start fill it with the first frame",
        "observation": {**fmt.observation_metadata(frame, command=skill, lookahead=layout.student_goal_lookahead),
                        "gravity_frame": "pelvis (IMU) frame", "ang_vel_frame": "pelvis (IMU) frame",
                        **({} if skill else {"goal_frame": "the reference frame after the current one (t + 1)"}),
                        "normalization": _normalization(loaded)},
        "inputs": {"frame": ["B", frame_dim],
                   **({"command": ["B", fmt.COMMAND_DIM]} if skill else {"goal": ["B", layout.student_goal_dim]}),
                   "history": ["B", int(loaded.student_history), frame_dim]},
        "outputs": {"action": ["B", robot.num_joints],
                    "next_history": ["B", int(loaded.student_history), frame_dim],
                    **({"code": ["B"]} if vq else {})},
        "termination": {"height": float(env["termination_height"]),
                        "margin": float(env.get("termination_margin", 0.1)),
                        "bodies": [b for b in robot.body_names if b not in FOOT_LIKE_BODIES],
                        "rule": "fallen when any of these bodies is below min(height, its reference height - margin) "
                                "(m); without body references (mugen-deploy), below height"},
        "source": {"checkpoint": os.path.abspath(loaded.path), "iteration": loaded.iteration,
                   "algo": loaded.config.get("algo"), "bottleneck": loaded.bottleneck, "num_codes": loaded.num_codes,
                   "task": loaded.config.get("task")},
    }
    if skill:
        meta["command"] = _command_metadata(loaded.skills)
        meta["source"] = {**meta["source"], "algo": "skills", "checkpoint": os.path.abspath(loaded.skills_path),
                          "codebook_checkpoint": os.path.abspath(loaded.path)}
    return {**meta, **{k: v for k, v in fmt.mjlab_keys(meta).items() if k not in meta}}


def _command_metadata(skills: dict | None) -> dict:
    """A skill policy's ``command`` metadata: order, units, frame and the ranges it was trained on."""
    ranges = (skills or {}).get("commands", {})
    return {"order": ["v_x", "v_y", "yaw_rate"], "units": ["m/s", "m/s", "rad/s"],
            "frame": "the root's heading frame (the pelvis's yaw): v_x forward, v_y leftward; yaw rate about world z",
            "trained_ranges": {k: ranges[k] for k in fmt.COMMAND_RANGES if k in ranges}}


def export_onnx(checkpoint: str, out: str, opset: int = 18) -> dict:
    """Write ``out`` (ONNX, metadata embedded) and ``<out>.json``; returns the metadata."""
    import onnx

    from mugen_rl.checkpoints import load_policy

    loaded = load_policy(checkpoint, "student")
    meta = policy_metadata(loaded)
    module = export_module(loaded)
    bad = [name for name, t in module.state_dict().items() if t.is_floating_point() and not torch.isfinite(t).all()]
    if bad:
        raise ExportError(f"{checkpoint}: the policy has non-finite weights ({', '.join(bad[:3])}"
                        f"{', ...' if len(bad) > 3 else ''}); refusing to export it")
    hs = loaded.student_history
    b = 2
    frame_dim = meta["observation"]["frame_dim"]
    inputs = fmt.COMMAND_INPUTS if fmt.is_command_policy(meta) else fmt.INPUTS
    middle = meta["inputs"][inputs[1]][1]  # the goal's or the command's width
    args = (torch.zeros(b, frame_dim), torch.zeros(b, middle), torch.zeros(b, hs, frame_dim))
    outputs = list(fmt.OUTPUTS) + ([fmt.CODE_OUTPUT] if loaded.codebook is not None else [])
    batch = torch.export.Dim("batch", min=1)
    folder = os.path.dirname(os.path.abspath(out))
    os.makedirs(folder, exist_ok=True)
    quiet = io.StringIO()
    with torch.no_grad(), warnings.catch_warnings(), contextlib.redirect_stdout(quiet), _quiet_loggers():
        warnings.simplefilter("ignore")
        program = torch.onnx.export(module, args, None, input_names=list(inputs),
                                    output_names=outputs, dynamo=True, opset_version=opset, external_data=False,
                                    dynamic_shapes={name: {0: batch} for name in inputs})
    model = program.model_proto
    for key, value in meta.items():
        entry = model.metadata_props.add()
        entry.key, entry.value = key, json.dumps(value)
    model.producer_name = "mugen-export"
    produced = next((o.version for o in model.opset_import if o.domain in ("", "ai.onnx")), None)
    if produced != opset:
        raise ExportError(f"--opset {opset}: torch's ONNX exporter produced opset {produced}; "
                        f"choose an opset it converts to (18 works)")
    with atomic_path(out) as tmp:
        onnx.save(model, tmp)
    with atomic_path(sidecar_path(out)) as tmp, open(tmp, "w") as f:
        json.dump(meta, f, indent=2)
    return meta


def sidecar_path(onnx_path: str) -> str:
    root, _ = os.path.splitext(onnx_path)
    return root + ".json"


@contextlib.contextmanager
def _quiet_loggers():
    names = ["torch.onnx", "torch.export", "torch._dynamo", "torch.fx", "onnxscript", "torch._subclasses"]
    loggers = [logging.getLogger(n) for n in names]
    levels = [lg.level for lg in loggers]
    for lg in loggers:
        lg.setLevel(logging.ERROR)
    try:
        yield
    finally:
        for lg, lv in zip(loggers, levels):
            lg.setLevel(lv)
