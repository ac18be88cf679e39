"""Behaviour cloning alone, without DAgger: a student fitted to the teacher's own rollouts.

    python benchmarks/offline_bc.py CHECKPOINT [--set seen] [--num-envs 16] [--steps 6000]
                                    [--batch-size 1024] [--seed 0] [--max-frames N]
                                    [--student-set KEY=VALUE ...] [--inputs student|teacher]
                                    [--no-rollouts] [--motion-dir DIR] [--json OUT]

The teacher of a MuGen checkpoint tracks every clip of the set by the protocol of
`mugen_rl.evaluation` (Tab. domain's physical terms; no sensor noise, which only the student
sees); every control step's observations are recorded up to the first step at which the env's
pelvis tilts past ~37 degrees (projected gravity z > -0.8: it is falling). A fresh student of
the checkpoint's architecture, sharing its frozen codebook, is fitted to 80% of the envs by the
student's own update (Eq. 4 on single records, a fresh draw of the sensor noise each time,
`MuGen.update_student`); the other 20% are held out. Printed: the held-out action error
(``||a^S - a^T||_2`` per step, with and without sensor noise) of the fitted student, of the
checkpoint's (deployed) student and of its live student (``checkpoint_live``: the network
trained, before its Polyak average), then the students' SR on the set by the protocol. The
difference between the fitted and the checkpoint's student is what the paper's Distillation
stage (Alg. 1, DAgger-style rollouts by the student) is for: the states a student reaches by itself.

Capacity or information? ``--student-set policy.student_encoder_hidden=[512,512]`` (any config
override, as `mugen-train --set`) changes the fresh student; ``--inputs teacher`` fits a fresh
network of the student's sizes to the teacher's own (privileged, noise-free) observations: its
held-out error is what behaviour cloning reaches on these records with everything the teacher
knows, so the student's excess over it is what its observations lack. ``--no-rollouts``
skips the SR evaluation of the students (the held-out errors only).
"""

from __future__ import annotations

import os
import sys

import torch
from student_diagnosis import diagnostic_parser, write_report

TILT_GRAVITY_Z = -0.8  # projected gravity z above this: the pelvis is tilted past ~37 degrees


class Acting:
    """A `LoadedPolicy` acting with `act(obs) -> (actions, codes)` of one of its networks."""

    def __init__(self, policy, net, group: str):
        self.base, self.net, self.group = policy, net.eval(), group
        self.split = policy.alg.split_student if group == "student" else policy.alg.split_teacher

    def __getattr__(self, name):  # config, num_codes, ... of the checkpoint
        return getattr(self.base, name)

    def act(self, obs):
        with torch.no_grad():
            out = self.net(*self.split(obs[self.group]))
        return out.mean, out.indices


class Recorder(Acting):
    """The teacher acting, its observations kept (`records`: (N, T, dim) per group)."""

    def __init__(self, policy):
        super().__init__(policy, policy.alg.teacher, "teacher")
        self.steps = []

    def act(self, obs):
        self.steps.append({k: obs[k].clone() for k in ("teacher", "student")})
        return super().act(obs)

    def records(self) -> dict[str, torch.Tensor]:
        return {k: torch.stack([s[k] for s in self.steps], 1) for k in ("teacher", "student")}


def upright(student_obs: torch.Tensor, frames: int, frame_dim: int = 52) -> torch.Tensor:
    """(N, T) bool: steps before an env's first tilted one (the newest frame's projected gravity,
    `mugen_gym.observation_layout.STUDENT_FRAME`, z above `TILT_GRAVITY_Z`); `frame_dim`: a student
    frame's size (`ObservationLayout.student_frame_dim`)."""
    g_z = student_obs[..., (frames - 1) * frame_dim + 2]
    return (g_z > TILT_GRAVITY_Z).cumsum(1) == 0


def fresh_student(alg, overrides: list[dict], inputs: str = "student"):
    """A `MuGen` whose teacher and codebook are `alg`'s and whose student is new (Eq. 4,
    `MuGen.update_student`): on the student's obs with a fresh draw of the sensor noise per
    record, or (`inputs` "teacher") on the teacher's obs, noise-free. `overrides`: config
    overrides of the new student (``--student-set``)."""
    from mugen_rl.algorithm import MuGen
    from mugen_rl.config import deep_merge, validate_config

    cfg = {**alg.cfg, "algorithm": {**alg.cfg["algorithm"], "compile": False,
                                    "resample_student_noise": inputs == "student"}}
    for o in overrides:
        cfg = deep_merge(cfg, o)
    cfg = validate_config(cfg)
    student_dims = alg.student_dims if inputs == "student" else alg.teacher_dims
    fit = MuGen(alg.teacher_dims, student_dims, alg.action_dim, cfg, alg.device)
    fit.teacher = alg.teacher
    fit.student.bottleneck = alg.teacher.bottleneck
    return fit


def action_error(alg, fit, student, records: dict[str, torch.Tensor], group: str, noise: bool) -> float:
    """Mean ||a^S - a^T||_2 over records (B, dim) per group of `student` (of `fit`'s dims) on
    the `group` obs, with a fresh sensor-noise draw (student obs only) or none."""
    obs_s = records[group]
    if noise:
        zeros = torch.zeros(obs_s.shape[0], 1, alg.student_dims[0], device=obs_s.device)
        obs_s = alg.resample_student_noise(obs_s.unsqueeze(1), zeros).squeeze(1)
    with torch.no_grad():
        a_t = alg.teacher(*alg.split_teacher(records["teacher"])).mean
        a_s = student(*fit.split_student(obs_s)).mean
    return float((a_s - a_t).norm(dim=-1).mean())


def compared_students(alg, fit, inputs: str) -> tuple:
    """(row name, owner of the obs split, network, obs group) of the students compared: the fitted
    one, the checkpoint's deployed student (its Polyak average) and its live one."""
    return (("offline_bc", fit, fit.student, inputs), ("checkpoint", alg, alg.student_average, "student"),
            ("checkpoint_live", alg, alg.student, "student"))


def run(args) -> dict:
    from mugen_gym.randomization import SENSOR_NOISE_TERMS
    from mugen_rl.checkpoints import load_policy
    from mugen_rl.evaluation import SET_SPLITS, aggregate, evaluate_library
    from runners.eval import motion_sets
    from runners.train import parse_assignment

    torch.manual_seed(args.seed)
    policy = load_policy(args.checkpoint, "teacher")
    alg = policy.alg
    if policy.codebook is None:
        raise SystemExit(f"offline_bc.py: error: {args.checkpoint} has no codebook (algo "
                         f"{policy.config.get('algo')!r}); expected a MuGen (VQ) checkpoint")
    (lib, source), = motion_sets(policy, [args.set], motion_dir=args.motion_dir).values()
    recorder = Recorder(policy)
    evaluate_library(recorder, lib, args.num_envs, args.seed, args.max_frames, noise_off=SENSOR_NOISE_TERMS)
    rec = recorder.records()
    keep = upright(rec["student"], alg.student_frames, alg.student_dims[0] // alg.student_frames)
    envs = torch.randperm(keep.shape[0])
    held = envs[: max(1, keep.shape[0] // 5)]
    train_envs = envs[held.numel():]
    split = {name: {k: v[e][keep[e]] for k, v in rec.items()} for name, e in (("train", train_envs), ("held", held))}
    n_train = split["train"]["student"].shape[0]
    if n_train == 0:
        raise SystemExit("offline_bc.py: error: no upright records to fit (the teacher fell at once)")

    fit = fresh_student(alg, [parse_assignment(a) for a in args.student_set], args.inputs)
    train = split["train"]
    fit.student.fit_normalization(*fit.split_student(train[args.inputs]), alg.cfg["policy"]["obs_std_floor"])
    for _ in range(args.steps):
        idx = torch.randint(0, n_train, (args.batch_size,))
        batch = {"obs.teacher": train["teacher"][idx].unsqueeze(1), "obs.student": train[args.inputs][idx].unsqueeze(1)}
        batch["obs.student_noise"] = torch.zeros_like(batch["obs.student"][..., :alg.student_dims[0]])
        fit.update_student(batch)
    report = {"checkpoint": args.checkpoint, "set": args.set, "split": SET_SPLITS[args.set], "source": source,
              "num_envs_per_clip": args.num_envs, "seed": args.seed, "steps": args.steps,
              "batch_size": args.batch_size, "max_frames": args.max_frames, "inputs": args.inputs,
              "student_set": args.student_set,
              "records": {"train": n_train, "held_out": int(split["held"]["student"].shape[0]),
                          "upright_fraction": float(keep.float().mean())}, "students": {}}
    for name, owner, net, group in compared_students(alg, fit, args.inputs):
        noises = (False, True) if group == "student" else (False,)
        errors = [action_error(alg, owner, net, split["held"], group, noise) for noise in noises]
        row = {"inputs": group, "held_out_error_clean": errors[0], "held_out_error_noisy": errors[-1] if
               group == "student" else None}
        line = f"{name} ({group} obs): held-out action error {errors[0]:.3f} clean"
        if group == "student":
            line += f" / {errors[1]:.3f} with sensor noise"
        if not args.no_rollouts:
            acting = Acting(policy, net, group)
            acting.split = owner.split_student
            clips = [r.to_dict() for r in evaluate_library(acting, lib, args.num_envs, args.seed, args.max_frames)]
            row.update(SR=aggregate(clips)["SR"], time_up=sum(c["alive_fraction"] for c in clips) / len(clips))
            line += f"; SR {row['SR']:.3f} time_up {row['time_up']:.3f}"
        report["students"][name] = row
        print(line, flush=True)
    return report


def main(argv=None) -> int:
    p = diagnostic_parser(__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=6000, help="student updates (default 6000)")
    p.add_argument("--batch-size", type=int, default=1024, help="records per update (default 1024)")
    p.add_argument("--student-set", action="append", default=[], metavar="KEY=VALUE",
                   help="a config override of the fresh student, as mugen-train --set (repeatable), "
                        "e.g. policy.student_encoder_hidden=[512,512]")
    p.add_argument("--inputs", choices=["student", "teacher"], default="student",
                   help="the fresh student's observations: its own (noisy) or the teacher's (privileged)")
    p.add_argument("--no-rollouts", action="store_true", help="skip the SR evaluation of the students")
    args = p.parse_args(argv)
    return write_report(run(args), args)


if __name__ == "__main__":
    sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    raise SystemExit(main())
