"""Where does a MuGen student lose to its teacher: its code choice, its decoder, or the sensor noise?

    python benchmarks/student_diagnosis.py CHECKPOINT [--set seen] [--num-envs 16] [--seed 0]
                                           [--variants student teacher ...] [--no-sensor-noise]
                                           [--max-frames N] [--error-profile] [--action-filter ALPHA]
                                           [--action-noise STD]
                                           [--motion-dir DIR]
                                           [--json OUT]

Each variant tracks every clip of one evaluation set by the protocol of `mugen_rl.evaluation`
(from frame 0, no resets, Tab. domain randomization; ``--no-sensor-noise`` keeps its physical
terms and drops the observation noise, which only the student sees). The variants recombine the
two halves of the policies around the shared codebook (paper Fig. pipeline, App. "Network
Structure": encoder -> code -> decoder):

| variant | code from | decoder (and the state it sees) |
|---|---|---|
| ``student`` | student encoder | student decoder, proprioception (the deployed policy) |
| ``teacher`` | teacher encoder | teacher decoder, privileged state |
| ``student_decoder_teacher_code`` | teacher encoder | student decoder, proprioception |
| ``teacher_decoder_student_code`` | student encoder | teacher decoder, privileged state |
| ``teacher_drift_free`` | teacher encoder, goal without drift | teacher decoder, privileged state |
| ``mixed`` | each step and env: the teacher with probability p, else the student (Alg. 1's TakeOver) | |

If the teacher's decoder on the student's codes does as well as the teacher, the student picks
its codes well and its decoder is what fails; if the student's decoder on the teacher's codes
fails as the student does, the same. ``teacher_drift_free`` gives the teacher its goal as if the
robot had not drifted: the reference moved in the plane onto the robot's root and turned to the
robot's heading (`drift_free_goal`), so it sees what the student can know of the reference
(pose, velocities, height) and not where the reference is; if it does as well as the teacher,
the teacher does not rely on the drift the student cannot see. ``mixed`` (``--teacher-probability
p``, default 0.5) is the Distillation stage's per-step mixing of the two: how much of the teacher's
help the student needs, and whether the teacher recovers from the states the student leaves it
in. The student is its Polyak
average, as deployed. Prints one line per variant (set SR, mean fraction of a clip an env stays
up, the action rate ``||a_t - a_{t-1}||`` per step of a standing env, per-clip SR).

``--action-filter ALPHA`` sends ``ALPHA * a_t + (1 - ALPHA) * a_{t-1}`` (the last action sent)
instead of each variant's action: a first-order low-pass filter, as deployments of legged robots
often put after the policy. If the student's falls come from its actions' response to the sensor
noise (the teacher never sees it), a filter that smooths that noise out without much lag raises
its SR. ``--action-noise STD`` adds N(0, STD) per step and joint to what is sent (after the
filter): how far a policy tolerates perturbed actions (the teacher trains through the world model
with N(0, `algorithm.action_noise_std`) on its actions, 0.05 by default).

``--error-profile``: along each variant's own rollouts, the deployed student's action error
against the teacher (``||a^S - a^T||_2`` per step, on the same observations, whoever acts) and
how often their codes agree, binned by the steps left before the env falls (its root below
`FALL_ROOT_HEIGHT`, not the protocol's fall rule: a robot kneeling on a link below h_0 counts as
up), over the steps every clip of the set has (all clips in one batch; envs with no fall in that
window, which may fall later in a longer clip, in a bin of their own). Are the student's errors
spread over its path, or do they grow into the falls?
"""

from __future__ import annotations

import argparse
import os
import sys

import torch

VARIANTS = ("student", "teacher", "student_decoder_teacher_code", "teacher_decoder_student_code",
            "teacher_drift_free", "mixed")
#: `--error-profile`: an env has fallen once its root is this low (the G1 stands at ~0.75 m)
FALL_ROOT_HEIGHT = 0.45
#: `--error-profile`'s bins of steps before the fall (inclusive ranges)
PROFILE_BINS = ((1, 5), (6, 10), (11, 20), (21, 40), (41, 80), (81, None))


def drift_free_goal(goal):
    """A teacher goal (..., TEACHER_FRAME_DIM; the reference in the robot's root heading frame,
    relative to the robot's root, `mugen_gym.observations.teacher_goal`) with the reference's
    root moved onto the robot's in the plane and its heading turned onto the robot's: the
    reference as seen from its own root heading frame, at the robot's root height."""
    from mugen_gym.kinematics import BodyState
    from mugen_gym.observation_layout import NUM_BODIES
    from mugen_gym.observations import heading_frame_features
    from mugen_gym.rotations import rot6d_to_quat

    n = NUM_BODIES
    pos, rot6d, lin_vel, ang_vel = goal[..., :-1].unflatten(-1, (n, 15)).split([3, 6, 3, 3], dim=-1)
    ref = BodyState(pos, rot6d_to_quat(rot6d), lin_vel, ang_vel)
    origin = pos[..., 0, :].clone()
    origin[..., 2] = 0.0  # keep the height of the reference above the robot's root
    feats = heading_frame_features(ref, origin, ref.heading())
    return torch.cat([feats[..., :-1], goal[..., -1:]], dim=-1)  # the reference root's height above ground


class Recombined:
    """A `LoadedPolicy` (role student) acting as one of `VARIANTS`: `act(obs) -> (actions, codes)`."""

    def __init__(self, policy, variant: str, teacher_probability: float = 0.5, seed: int = 0,
                 action_filter: float = 1.0, action_noise: float = 0.0):
        if policy.codebook is None:
            raise SystemExit(f"student_diagnosis.py: error: {policy.path} has no codebook (algo "
                             f"{policy.config.get('algo')!r}); the variants need a VQ checkpoint")
        if variant not in VARIANTS:
            raise SystemExit(f"student_diagnosis.py: error: unknown variant {variant!r}; known: {', '.join(VARIANTS)}")
        self.base, self.variant = policy, variant
        alg = policy.alg
        self.student, self.teacher = alg.student_average, alg.teacher_average
        self.split_student, self.split_teacher = alg.split_student, alg.split_teacher
        self.p, self.gen = teacher_probability, torch.Generator().manual_seed(seed)
        self.profile: list[tuple] | None = None  # `record_profile`: per step (error, codes agree, root height)
        self.alpha, self.last = action_filter, None  # `--action-filter`: the previous sent action
        self.action_noise = action_noise  # `--action-noise`: std of N(0, std) added to what is sent
        self.rate_sum, self.rate_count = 0.0, 0  # ||a_t - a_{t-1}|| over the steps of standing envs

    def record_profile(self) -> None:
        """From now on, keep per step the student's action error against the teacher, whether their
        codes agree, and the root height (`error_profile`)."""
        self.profile = []

    def __getattr__(self, name):  # config, num_codes, ... of the checkpoint
        return getattr(self.base, name)

    def act(self, obs):
        """The variant's actions, low-pass filtered by `action_filter`, plus `action_noise`, and its
        codes; counts the action rate of the envs still standing."""
        actions, codes = self._act(obs)
        if self.action_noise > 0:
            actions = actions + self.action_noise * torch.randn(actions.shape, generator=self.gen)
        if self.last is not None and self.last.shape == actions.shape:  # not a new batch of clips
            actions = self.alpha * actions + (1.0 - self.alpha) * self.last
            up = self.split_teacher(obs["teacher"])[0][:, -1] > FALL_ROOT_HEIGHT
            self.rate_sum += float((actions - self.last).norm(dim=-1)[up].sum())
            self.rate_count += int(up.sum())
        self.last = actions
        return actions, codes

    def action_rate(self) -> float:
        """Mean ||a_t - a_{t-1}|| (normalized action units) per step of a standing env."""
        return self.rate_sum / max(self.rate_count, 1)

    def _act(self, obs):
        with torch.no_grad():
            s_state, s_goal = self.split_student(obs["student"])
            t_state, t_goal = self.split_teacher(obs["teacher"])
            if self.profile is not None:
                s, t = self.student(s_state, s_goal), self.teacher(t_state, t_goal)
                self.profile.append(((s.mean - t.mean).norm(dim=-1), s.indices == t.indices, t_state[:, -1]))
            if self.variant == "mixed":
                s, t = self.student(s_state, s_goal), self.teacher(t_state, t_goal)
                by_teacher = torch.rand(s.mean.shape[0], generator=self.gen) < self.p
                return (torch.where(by_teacher[:, None], t.mean, s.mean),
                        torch.where(by_teacher, t.indices, s.indices))
            if self.variant in ("student", "teacher_decoder_student_code"):
                code = self.student(s_state, s_goal)
            elif self.variant == "teacher_drift_free":
                code = self.teacher(t_state, drift_free_goal(t_goal))
            else:
                code = self.teacher(t_state, t_goal)
            if self.variant in ("student", "teacher", "teacher_drift_free"):
                return code.mean, code.indices
            if self.variant == "student_decoder_teacher_code":
                return self.student.decode(s_state, code.zq)[0], code.indices
            return self.teacher.decode(t_state, code.zq)[0], code.indices


def error_profile(error, agree, root_height) -> dict:
    """The student's action error and code agreement (T, N) binned by steps before each env's
    fall: its first step with the root (T, N) below `FALL_ROOT_HEIGHT`. One entry per bin of
    `PROFILE_BINS` and for the envs that do not fall within the T steps: mean error, code
    agreement, records."""
    t_max, n = error.shape
    low = root_height < FALL_ROOT_HEIGHT
    fall = torch.where(low.any(0), low.float().argmax(0), torch.full((n,), t_max))
    before = fall[None, :] - torch.arange(t_max)[:, None]  # steps left before the fall; <= 0 after it
    falls = (fall < t_max)[None, :].expand(t_max, n)
    masks = {f"{lo}-{hi or 'end'} before the fall": falls & (before >= lo) & (before <= (hi or t_max))
             for lo, hi in PROFILE_BINS}
    masks["no fall in the window"] = ~falls
    return {k: {"error": float(error[m].mean()) if m.any() else None,
                "codes_agree": float(agree[m].float().mean()) if m.any() else None, "records": int(m.sum())}
            for k, m in masks.items()}


def run(args) -> dict:
    from mugen_rl.checkpoints import load_policy
    from mugen_rl.evaluation import SET_SPLITS, aggregate, evaluate_library
    from runners.eval import motion_sets

    policy = load_policy(args.checkpoint, "student")
    (lib, source), = motion_sets(policy, [args.set], motion_dir=args.motion_dir).values()
    report = {"checkpoint": args.checkpoint, "set": args.set, "split": SET_SPLITS[args.set], "source": source,
              "num_envs_per_clip": args.num_envs, "seed": args.seed, "noise_off": list(args.noise_off),
              "max_frames": args.max_frames, "teacher_probability": args.teacher_probability,
              "action_filter": args.action_filter, "action_noise": args.action_noise,
              "variants": {}}
    for variant in args.variants:
        acting = Recombined(policy, variant, args.teacher_probability, args.seed, args.action_filter,
                            args.action_noise)
        if args.error_profile:
            acting.record_profile()
        one_batch = {"max_batch_envs": lib.num_clips * args.num_envs} if args.error_profile else {}
        results = evaluate_library(acting, lib, args.num_envs, args.seed, args.max_frames,
                                   noise_off=args.noise_off, **one_batch)
        clips = [r.to_dict() for r in results]
        up = sum(c["alive_fraction"] for c in clips) / len(clips)
        row = {"SR": aggregate(clips)["SR"], "time_up": up, "action_rate": acting.action_rate(),
               "clips": {c["name"]: c["SR"] for c in clips}}
        report["variants"][variant] = row
        per_clip = " ".join(f"{k}={v:.2f}" for k, v in row["clips"].items())
        print(f"{variant}: SR {row['SR']:.3f} time_up {up:.3f} action_rate {row['action_rate']:.3f} | {per_clip}",
              flush=True)
        if args.error_profile:
            common = min(r.frames for r in results) - 1  # the steps every env's clip has
            row["error_profile"] = error_profile(*(torch.stack(x[:common]) for x in zip(*acting.profile)))
            for k, v in row["error_profile"].items():
                if v["records"]:
                    print(f"  {k}: student action error {v['error']:.3f}, codes agree {v['codes_agree']:.2f} "
                          f"({v['records']} records)", flush=True)
    return report


def diagnostic_parser(description: str) -> argparse.ArgumentParser:
    """The arguments of the student diagnostics (this script and `offline_bc.py`): a checkpoint,
    one evaluation set, envs per clip, seed, a frame cut, the motion folder, a JSON report."""
    p = argparse.ArgumentParser(description=description)
    p.add_argument("checkpoint", help="a MuGen (VQ) checkpoint")
    p.add_argument("--set", default="seen", choices=["seen", "unseen", "unseen_disjoint"])
    p.add_argument("--num-envs", type=int, default=16, help="envs per clip (default 16: a diagnostic)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--max-frames", type=int, help="cut clips to N frames (a quick check)")
    p.add_argument("--motion-dir", help="folder of LAFAN1 G1 CSVs (LAFAN1 tasks; or $MUGEN_MOTION_DIR)")
    p.add_argument("--json", help="write the report here")
    return p


def write_report(report: dict, args) -> int:
    if args.json:
        from mugen_rl.reports import write_json

        write_json(report, args.json)
    return 0


def main(argv=None) -> int:
    from mugen_gym.randomization import SENSOR_NOISE_TERMS

    p = diagnostic_parser(__doc__.splitlines()[0])
    p.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=VARIANTS)
    p.add_argument("--no-sensor-noise", action="store_true", help="drop all of Tab. domain's observation noise")
    p.add_argument("--noise-off", nargs="+", default=[], choices=SENSOR_NOISE_TERMS, metavar="TERM",
                   help=f"drop these observation-noise terms only ({', '.join(SENSOR_NOISE_TERMS)})")
    p.add_argument("--error-profile", action="store_true",
                   help="the student's action error against the teacher by steps before the fall")
    p.add_argument("--teacher-probability", type=float, default=0.5, metavar="P",
                   help="the mixed variant's per-step probability of the teacher acting (default 0.5)")
    p.add_argument("--action-filter", type=float, default=1.0, metavar="ALPHA",
                   help="send alpha * action + (1 - alpha) * the last sent action (default 1: unfiltered)")
    p.add_argument("--action-noise", type=float, default=0.0, metavar="STD",
                   help="add N(0, STD) per step and joint to what is sent (policy action units; default 0)")
    args = p.parse_args(argv)
    if args.action_noise < 0:
        p.error(f"--action-noise must be >= 0, got {args.action_noise}")
    args.noise_off = SENSOR_NOISE_TERMS if args.no_sensor_noise else tuple(args.noise_off)
    if not 0.0 < args.action_filter <= 1.0:
        p.error(f"--action-filter must be in (0, 1], got {args.action_filter}")
    return write_report(run(args), args)


if __name__ == "__main__":
    sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    raise SystemExit(main())
