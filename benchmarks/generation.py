"""Reference-free generation (paper Sec. "Generation Ability"): does the student walk from the
code prior alone?

    python benchmarks/generation.py [--checkpoint PATH] [--num-envs 64] [--seconds 20] [--seed 0] [--track-seconds 0]
                                    [--greedy | --command VX,VY,YAW_RATE [--candidates 8] [--lookahead 8]
                                     [--upright-weight 2] [--steer-gain 1]]
                                    [--motion-dir DIR] [--no-randomization] [--json OUT]

N envs start from frame 0 of the checkpoint's longest training clip (the only use of a
reference: its goal part of the observation is ignored) and act by the code prior -> codebook
-> student decoder (`LoadedPolicy.generate`) for ``--seconds``, under Tab. domain
randomization; ``--track-seconds T`` first lets the student track that clip for T s (a start in
motion rather than standing; not measured). An env has fallen once a non-foot link is below h_0
(``termination_height``; the reference plays no part) or its simulation blew up; it is not
reset. Per env, up to its fall or the end: distance (straight line in the ground plane between
start and end, m), mean speed (path length / time, m/s), heading change (summed |yaw rate| dt,
rad), distinct codes, and steps (changes of the lower foot). Beside them, the same distance,
heading change and speed of the training clips themselves over windows of ``--seconds``
(``reference`` in the JSON): what a prior that moves like its data would give. The last line is
``survival: X distance_m: Y``.

``--prior-from MUGEN`` generates with the code prior, codebook and world model of the MuGen
checkpoint MUGEN and the student of ``--checkpoint``, a PPO fine-tuning of MUGEN's student
(``mugen-train --algo ppo --student-from MUGEN``; `mugen_rl.finetune.with_finetuned_student`):
the fine-tuned decoder holds its balance where the distilled one falls.

``--transition-prior PRIOR`` draws each code after the first from p(k | s, previous code)
instead (`mugen_rl.code_transitions`, fitted by ``benchmarks/fit_transition_prior.py``); with
``--command`` its likeliest codes are the candidates.

``--command`` steers the generated motion (`mugen_rl.steering.Steering` over
`LoadedPolicy.steer`: among the prior's ``--candidates`` likeliest codes, the one whose
world-model prediction, each held ``--lookahead`` steps, best follows the command plus
``--steer-gain`` times the last second's error (integral action) while staying upright
(``--upright-weight``); or, for the checkpoint of a
skills run, ``mugen-train --algo skills``, its policy's code for that target,
`mugen_rl.skills.SkillLoadedPolicy`, which needs ``--command``); the
report adds, per env averaged over its time up, the root's forward and leftward speed in its
heading frame and its yaw rate, and ``command_error``: the mean over envs of the distance
between that average and the command (m/s and rad/s in one norm); envs down at their first step
are left out of both (``envs_up`` counts the others).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys

DEFAULT_CHECKPOINT = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "models",
                                  "g1_lafan1_locomotion", "mugen_g1_lafan1_locomotion.pt")
FEET = ("left_ankle_roll_link", "right_ankle_roll_link")


def summarize(alive_steps, distance, path, turning, codes_per_env, foot_changes, steps: int, dt: float) -> dict:
    """The report from per-env tensors (alive_steps, distance, path length, turning, codes, foot changes)."""
    n = int(alive_steps.numel())
    seconds = alive_steps.double().clamp_min(1) * dt
    return {"num_envs": n, "seconds": steps * dt, "survival": float((alive_steps >= steps).double().mean()),
            "time_up": float(alive_steps.double().mean() / steps), "distance_m": float(distance.double().mean()),
            "mean_speed_mps": float((path.double() / seconds).mean()),
            "heading_change_rad": float(turning.double().mean()), "codes_per_env": float(codes_per_env.mean()),
            "steps_per_env": float(foot_changes.double().mean())}


def reference_windows(lib, seconds: float) -> dict:
    """The motions' own numbers to set the report against: over every window of `seconds` in
    the clips of `lib` (one starting each second; clips shorter than a window are left out),
    the root's straight-line distance in the ground plane, heading change (summed |yaw step|)
    and mean speed (path length / time), means over all windows."""
    import torch

    from mugen_gym.rotations import quat_to_yaw

    n, hop = int(round(seconds * lib.fps)), int(round(lib.fps))
    distance, heading, speed = [], [], []
    for start, length in zip(lib.clip_start.tolist(), lib.clip_length.tolist()):
        xy = lib.body_pos[start:start + length, 0, :2].double()
        yaw = quat_to_yaw(lib.body_quat[start:start + length, 0]).double()
        step = torch.remainder(yaw.diff() + math.pi, 2 * math.pi) - math.pi
        turned = torch.cat([torch.zeros(1, dtype=step.dtype), step.abs().cumsum(0)])
        walked = torch.cat([torch.zeros(1, dtype=xy.dtype), xy.diff(dim=0).norm(dim=-1).cumsum(0)])
        for i in range(0, length - n, hop):
            distance.append(float((xy[i + n] - xy[i]).norm()))
            heading.append(float(turned[i + n] - turned[i]))
            speed.append(float(walked[i + n] - walked[i]) / seconds)
    if not distance:
        return {"windows": 0}
    mean = lambda x: sum(x) / len(x)  # noqa: E731
    return {"windows": len(distance), "distance_m": mean(distance), "heading_change_rad": mean(heading),
            "mean_speed_mps": mean(speed)}


def run(args) -> dict:
    import torch

    from mugen_gym.env import MuGenG1TrackingVecEnv
    from mugen_gym.kinematics import BodyState
    from mugen_gym.rotations import quat_to_yaw
    from mugen_rl.checkpoints import load_policy, root_velocity_command
    from mugen_rl.evaluation import eval_env_config
    from mugen_rl.skills import SkillLoadedPolicy
    from mugen_rl.steering import Steering
    from runners.eval import motion_sets

    torch.manual_seed(args.seed)  # the prior's samples: a seed gives one report
    policy = load_policy(args.checkpoint, "student")
    if args.prior_from:
        from mugen_rl.finetune import with_finetuned_student

        policy = with_finetuned_student(load_policy(args.prior_from, "student"), policy)
    if args.transition_prior:
        from mugen_rl.code_transitions import load as load_transition_prior

        policy.transition_prior = load_transition_prior(args.transition_prior, policy)
    if isinstance(policy, SkillLoadedPolicy) and not args.command:
        raise SystemExit(f"generation.py: error: {args.checkpoint} is a skill policy (algo skills): it follows a "
                         f"velocity command; pass --command VX,VY,YAW_RATE")
    if policy.prior is None:
        raise SystemExit(f"generation.py: error: {args.checkpoint} has no code prior (algo "
                         f"{policy.config.get('algo')!r}); generation needs a MuGen (VQ) checkpoint")
    (lib, _), = motion_sets(policy, ["seen"], motion_dir=args.motion_dir).values()
    clip = lib.names[int(lib.clip_length.argmax())]
    steps = int(round(args.seconds / policy.env_config().control_dt))
    track_steps = int(round(args.track_seconds / policy.env_config().control_dt))
    cfg = eval_env_config(policy, track_steps + steps + 1, randomize=not args.no_randomization)
    env = MuGenG1TrackingVecEnv(num_envs=args.num_envs, motion_lib=lib, cfg=cfg, autoreset=False)
    n, dt = args.num_envs, cfg.control_dt
    feet = [env.robot.body_names.index(f) for f in FEET]
    non_foot = torch.as_tensor(env.robot.non_foot_body_idx)
    try:
        with torch.inference_mode():
            env.reset(seed=args.seed, options={"clip": clip})
            for _ in range(track_steps):  # --track-seconds: the student tracks the clip, then the prior acts
                env.step_tensors(policy.act(env.observations())[0])
            s = env.sim_state()
            start = s["pos"][:, 0, :2].clone()
            last_xy, last_yaw = start.clone(), quat_to_yaw(s["quat"][:, 0])
            alive = torch.ones(n, dtype=torch.bool)
            alive_steps = torch.zeros(n, dtype=torch.long)
            path, turning = torch.zeros(n), torch.zeros(n)
            end = start.clone()
            lower = (s["pos"][:, feet[0], 2] < s["pos"][:, feet[1], 2])
            foot_changes = torch.zeros(n, dtype=torch.long)
            seen_codes = torch.zeros(n, int(policy.num_codes), dtype=torch.bool)
            command = torch.tensor(args.command or (0.0, 0.0, 0.0)).expand(n, 3)
            achieved = torch.zeros(n, 3)  # sum over time up of (v_x, v_y, yaw rate)
            k = None  # the previous step's codes (None: the first step draws from the checkpoint's prior)
            steering = Steering(policy, command, dt, args.candidates, args.steer_gain, args.lookahead,
                                args.upright_weight) if args.command else None
            for _ in range(steps):
                obs = env.observations()
                prev = {"prev_codes": k} if args.transition_prior else {}
                if steering is not None:
                    action, k = steering.act(obs["student"], BodyState(s["pos"], s["quat"], s["lin_vel"], s["ang_vel"]))
                else:
                    action, k = policy.generate(obs["student"], deterministic=args.greedy, **prev)
                seen_codes[torch.arange(n)[alive], k[alive]] = True
                _, _, _, _, info = env.step_tensors(action)
                s = env.sim_state()
                down = (s["pos"][:, non_foot, 2] < cfg.termination_height).any(-1) | info["sim_reset"]
                alive &= ~down
                achieved += torch.where(alive[:, None], root_velocity_command(
                    BodyState(s["pos"], s["quat"], s["lin_vel"], s["ang_vel"])), torch.zeros(n, 3))
                xy, yaw = s["pos"][:, 0, :2], quat_to_yaw(s["quat"][:, 0])
                path += torch.where(alive, (xy - last_xy).norm(dim=-1), torch.zeros(n))
                turn = torch.remainder(yaw - last_yaw + math.pi, 2 * math.pi) - math.pi
                turning += torch.where(alive, turn.abs(), torch.zeros(n))
                now_lower = s["pos"][:, feet[0], 2] < s["pos"][:, feet[1], 2]
                foot_changes += (alive & (now_lower != lower)).long()
                lower = now_lower
                end = torch.where(alive[:, None], xy, end)
                alive_steps += alive.long()
                last_xy, last_yaw = xy.clone(), yaw
    finally:
        env.close()
    report = summarize(alive_steps, (end - start).norm(dim=-1), path, turning, seen_codes.sum(-1).double(),
                       foot_changes, steps, dt)
    report.update({"checkpoint": os.path.abspath(args.checkpoint),
                   "prior_from": os.path.abspath(args.prior_from) if args.prior_from else None,
                   "transition_prior": os.path.abspath(args.transition_prior) if args.transition_prior else None,
                   "start_clip": clip,
                   "seed": args.seed, "greedy": args.greedy, "track_seconds": args.track_seconds,
                   "randomization": not args.no_randomization, "distinct_codes": int(seen_codes.any(0).sum()),
                   "reference": reference_windows(lib, args.seconds)})
    if args.command:
        up = alive_steps > 0  # an env down at its first step has no velocity to report
        mean = (achieved / alive_steps.clamp_min(1)[:, None])[up]
        error = (mean - command[up]).norm(dim=-1)
        report.update({"command": list(args.command), "candidates": args.candidates, "steer_gain": args.steer_gain,
                       "lookahead": args.lookahead, "upright_weight": args.upright_weight,
                       "envs_up": int(up.sum()),
                       "achieved_vx_mps": float(mean[:, 0].mean()), "achieved_vy_mps": float(mean[:, 1].mean()),
                       "achieved_yaw_rate": float(mean[:, 2].mean()), "command_error": float(error.mean())})
    return report


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="generation.py", description=__doc__.split("\n\n")[0])
    p.add_argument("--checkpoint", default=DEFAULT_CHECKPOINT, help="a MuGen checkpoint (default: the shipped "
                                                                    "g1_lafan1_locomotion model)")
    p.add_argument("--prior-from", metavar="MUGEN", help="the MuGen checkpoint whose code prior, codebook and world "
                   "model generate, --checkpoint being a PPO fine-tuning of its student")
    p.add_argument("--transition-prior", metavar="PRIOR", help="draw each code after the first from this "
                   "p(k | s, previous code) (benchmarks/fit_transition_prior.py)")
    p.add_argument("--num-envs", type=int, default=64)
    p.add_argument("--seconds", type=float, default=20.0)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--track-seconds", type=float, default=0.0,
                   help="start in motion: the student first tracks the start clip for this long (not measured)")
    p.add_argument("--greedy", action="store_true", help="the prior's most likely code instead of a sample")
    from mugen_rl.steering import DEFAULT_GAIN, DEFAULT_LOOKAHEAD, DEFAULT_UPRIGHT_WEIGHT
    from runners.common import parse_command

    p.add_argument("--command", type=parse_command, metavar="VX,VY,YAW_RATE",
                   help="steer: heading-frame forward / leftward speed (m/s) and yaw rate (rad/s)")
    p.add_argument("--candidates", type=int, default=8,
                   help="with --command: the prior's likeliest codes to choose from")
    p.add_argument("--lookahead", type=int, default=DEFAULT_LOOKAHEAD,
                   help="with --command: control steps each candidate code is held through the world model")
    p.add_argument("--upright-weight", type=float, default=DEFAULT_UPRIGHT_WEIGHT,
                   help="with --command: weight of the predicted root tilt in a candidate's cost")
    p.add_argument("--steer-gain", type=float, default=DEFAULT_GAIN,
                   help="with --command: integral action, the target is command + gain * (command - the last "
                        "second's average velocity); 0: one-step look-ahead only (mugen_rl.steering)")
    p.add_argument("--motion-dir", help="folder of LAFAN1 G1 CSVs (LAFAN1 checkpoints: the start clip)")
    p.add_argument("--no-randomization", action="store_true")
    p.add_argument("--json", help="write the report as JSON")
    return p


def main(argv: list[str] | None = None) -> int:
    from mugen_rl.checkpoints import CheckpointError

    args = build_parser().parse_args(argv)
    if args.num_envs < 1 or not args.seconds > 0 or args.candidates < 1 or args.lookahead < 1 \
            or args.track_seconds < 0 or args.steer_gain < 0 or args.upright_weight < 0:
        raise SystemExit("generation.py: error: --num-envs, --seconds, --candidates and --lookahead must be positive "
                         "(--track-seconds, --steer-gain and --upright-weight not negative)")
    if args.command and args.greedy:
        raise SystemExit("generation.py: error: --greedy and --command exclude each other (--command picks the code)")
    for path in (args.checkpoint, args.prior_from, args.transition_prior):
        if path is not None and not os.path.isfile(path):
            raise SystemExit(f"generation.py: error: checkpoint not found: {path}")
    try:
        r = run(args)
    except CheckpointError as e:
        raise SystemExit(f"generation.py: error: {e}") from None
    prior = f"{r['prior_from']}, decoded by the student of {r['checkpoint']}" if r["prior_from"] else r["checkpoint"]
    print(f"generation: {r['num_envs']} envs x {r['seconds']:.0f} s from the code prior of {prior} "
          f"(start: {r['start_clip']} frame 0)")
    print(f"generation: time up {r['time_up']:.3f}, mean speed {r['mean_speed_mps']:.2f} m/s, heading change "
          f"{r['heading_change_rad']:.2f} rad, steps {r['steps_per_env']:.1f}, codes per env "
          f"{r['codes_per_env']:.1f} ({r['distinct_codes']} distinct over all envs)")
    ref = r["reference"]
    if ref["windows"]:
        print(f"generation: the training clips themselves, over their {ref['windows']} windows of "
              f"{r['seconds']:.0f} s: distance {ref['distance_m']:.2f} m, mean speed {ref['mean_speed_mps']:.2f} m/s, "
              f"heading change {ref['heading_change_rad']:.2f} rad")
    if args.command:
        print(f"generation: command {r['command']}, achieved ({r['achieved_vx_mps']:.2f} m/s, "
              f"{r['achieved_vy_mps']:.2f} m/s, {r['achieved_yaw_rate']:.2f} rad/s), "
              f"command error {r['command_error']:.3f}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(r, f, indent=2)
    print(f"survival: {r['survival']:.3f} distance_m: {r['distance_m']:.2f}")
    return 0


if __name__ == "__main__":
    sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    sys.exit(main())
