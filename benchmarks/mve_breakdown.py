"""What MVE measures: the protocol's world-frame root-velocity error split into its parts, on one clip.

    python benchmarks/mve_breakdown.py CHECKPOINT CLIP [--role student|teacher] [--set seen]
                                       [--num-envs 8] [--seed 0] [--motion-dir DIR] [--json OUT]

The paper defines MVE only as "the average deviation of root velocity from the reference" (Sec.
Experiments). `mugen_rl.evaluation`'s MVE is ||v_robot - v_ref||_2 per step in the world frame, the
reference placed once at frame 0 (`mugen_gym.tracking.tracking_errors`): a robot that walks well
but whose heading has drifted from the reference's is charged for the drift at every step. This
rolls one clip out by the protocol (Tab. domain randomization, no resets) and prints, averaged
over the envs that finish it (as MVE is), the same error

| key | velocities compared |
|---|---|
| ``world_3d`` | the protocol's MVE: world frame, 3-D norm |
| ``world_planar`` | world frame, horizontal components |
| ``own_heading_3d`` | each velocity in its own root's heading frame (no heading drift) |
| ``robot_fd_world_3d`` | the robot's as a finite difference over a control step, like the reference's |
| ``world_per_axis`` | world frame, mean of the three absolute components |
| ``own_heading_fd_per_axis`` | the last three together |

and the mean root speeds of the robot and the reference, the mean heading error |psi_robot -
psi_ref| (degrees) per 5 s and both frames' errors per 5 s.
"""

from __future__ import annotations

import argparse
import math
import os
import sys

import torch

KEYS = ("world_3d", "world_planar", "own_heading_3d", "robot_fd_world_3d", "world_per_axis",
        "own_heading_fd_per_axis", "ref_speed", "robot_speed")


def velocity_errors(v: torch.Tensor, v_fd: torch.Tensor, quat: torch.Tensor, v_ref: torch.Tensor,
                    quat_ref: torch.Tensor) -> dict[str, torch.Tensor]:
    """Per env (N,): the `KEYS` for root velocities (N, 3) (`v_fd`: the robot's finite difference)
    and root orientations (N, 4)."""
    from mugen_gym.rotations import quat_rotate_inv, yaw_quat

    own, own_ref, own_fd = (quat_rotate_inv(yaw_quat(quat), v), quat_rotate_inv(yaw_quat(quat_ref), v_ref),
                            quat_rotate_inv(yaw_quat(quat), v_fd))
    d = v - v_ref
    return {"world_3d": d.norm(dim=-1), "world_planar": d[:, :2].norm(dim=-1),
            "own_heading_3d": (own - own_ref).norm(dim=-1), "robot_fd_world_3d": (v_fd - v_ref).norm(dim=-1),
            "world_per_axis": d.abs().mean(-1), "own_heading_fd_per_axis": (own_fd - own_ref).abs().mean(-1),
            "ref_speed": v_ref.norm(dim=-1), "robot_speed": v.norm(dim=-1)}


def run(args) -> dict:
    from mugen_gym.env import MuGenG1TrackingVecEnv
    from mugen_gym.rotations import quat_to_yaw
    from mugen_rl.checkpoints import load_policy
    from mugen_rl.evaluation import eval_env_config
    from runners.eval import motion_sets

    policy = load_policy(args.checkpoint, args.role)
    (lib, _), = motion_sets(policy, [args.set], motion_dir=args.motion_dir).values()
    if args.clip not in lib.names:
        raise SystemExit(f"mve_breakdown.py: error: no clip {args.clip!r} in the {args.set} set; "
                         f"known: {', '.join(lib.names)}")
    steps = int(lib.clip_length[lib.names.index(args.clip)]) - 1
    cfg = eval_env_config(policy, steps + 1)
    n = args.num_envs
    env = MuGenG1TrackingVecEnv(num_envs=n, motion_lib=lib, cfg=cfg, autoreset=False)
    env.reset(seed=args.seed, options={"clip": [args.clip] * n})
    alive = torch.ones(n, dtype=torch.bool)
    per_step = {k: [] for k in (*KEYS, "heading_error")}
    prev = env.sim_state()["pos"][:, 0].clone()
    with torch.inference_mode():
        for _ in range(steps):
            action, _ = policy.act(env.observations())
            ref = env.reference_goal().body  # m_{t+1}: what the step's MVE compares with
            _, _, terminated, _, info = env.step_tensors(action)
            alive &= ~(terminated | info["sim_reset"] | info["nonfinite_action"])
            s = env.sim_state()
            pos, quat = s["pos"][:, 0], s["quat"][:, 0]
            errors = velocity_errors(s["lin_vel"][:, 0], (pos - prev) / cfg.control_dt, quat, ref.lin_vel[:, 0],
                                     ref.quat[:, 0])
            prev = pos.clone()
            dy = quat_to_yaw(quat) - quat_to_yaw(ref.quat[:, 0])
            errors["heading_error"] = torch.atan2(torch.sin(dy), torch.cos(dy)).abs().rad2deg()
            for k, v in errors.items():
                per_step[k].append(v.double())
    env.close()
    series = {k: torch.stack(v)[:, alive] for k, v in per_step.items()}  # (T, envs that finished)
    report = {"checkpoint": args.checkpoint, "role": args.role, "clip": args.clip, "num_envs": n,
              "seed": args.seed, "finished": int(alive.sum())}
    report.update({k: float(series[k].mean()) if alive.any() else math.nan for k in KEYS})
    w = 5 * round(1 / cfg.control_dt)
    for k in ("heading_error", "world_3d", "own_heading_3d"):
        report[f"{k}_per_5s"] = [round(float(series[k][i:i + w].mean()), 3) for i in range(0, steps, w)]
    return report


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("checkpoint")
    p.add_argument("clip", help="a clip name of the set, e.g. 'walk1_subject1[100:1170]'")
    p.add_argument("--role", default="student", choices=["student", "teacher"])
    p.add_argument("--set", default="seen", choices=["seen", "unseen", "unseen_disjoint"])
    p.add_argument("--num-envs", type=int, default=8)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--motion-dir", help="folder of LAFAN1 G1 CSVs (LAFAN1 tasks; or $MUGEN_MOTION_DIR)")
    p.add_argument("--json", help="write the report here")
    args = p.parse_args(argv)
    report = run(args)
    for k, v in report.items():
        print(f"{k}: {v:.3f}" if isinstance(v, float) else f"{k}: {v}")
    if args.json:
        from mugen_rl.reports import write_json

        write_json(report, args.json)
    return 0


if __name__ == "__main__":
    sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    raise SystemExit(main())
