"""World-model accuracy of a MuGen checkpoint on fresh simulated rollouts, per horizon.

Collects trajectories in the checkpoint's task with its teacher acting (mean + the
training action noise), then predicts them autoregressively from real start states with
the recorded actions and prints the paper's Eq. 2 error terms (position, rotation,
velocity, angular velocity L1, as `mugen_rl.state.state_errors`) and their W_W-weighted
sum at horizons 1, 8 and 24, next to a constant-velocity guess (positions advance by the
current velocities, velocities stay) as a floor that a useful model must beat.

It also rolls the teacher closed-loop through the world model from the same start states
and prints its reference error (Eq. 3's L_rec, W_T-weighted) in the model next to the
error the same teacher reaches in the simulator: a model error that the teacher exploits
shows as a much smaller error in the model than in the simulator.

Last, whether the model knows what an action does (the teacher's gradients are its
action derivatives): from the same simulator states, one control step with the action
and with one joint's action raised by one unit; the change of every body's velocities in
the simulator against the model's (cosine and sizes, mean over envs).

    python benchmarks/world_model_error.py --checkpoint models/g1_walk/mugen_g1_walk.pt
"""

from __future__ import annotations

import argparse

import torch

from mugen_gym.env import MuGenG1TrackingVecEnv
from mugen_gym.kinematics import BodyState
from mugen_gym.motion.sampling import AdaptiveSampling
from mugen_gym.observations import teacher_goal, teacher_state
from mugen_gym.robot import JOINT_NAMES
from mugen_gym.rotations import integrate_quat
from mugen_rl.checkpoints import load_policy
from mugen_rl.state import state_errors, state_l1
from runners.progress import progress

HORIZONS = (1, 8, 24)
PROBED_JOINTS = ("left_ankle_pitch_joint", "left_knee_joint", "left_hip_pitch_joint", "waist_yaw_joint")


def make_env(policy, num_envs: int, **kw) -> MuGenG1TrackingVecEnv:
    """The checkpoint's env, start states drawn uniformly (not by the training-time adaptive
    sampling, so the measurement does not depend on that choice)."""
    cfg = policy.env_config(adaptive_sampling=AdaptiveSampling())
    return MuGenG1TrackingVecEnv(num_envs, task=policy.config["task"], cfg=cfg, **kw)


def body_state(env: MuGenG1TrackingVecEnv) -> BodyState:
    s = env.sim_state()
    return BodyState(s["pos"], s["quat"], s["lin_vel"], s["ang_vel"])


def collect(policy, num_envs: int, steps: int, seed: int):
    """(states (T+1, N), references m_{t+1} (T, N), actions (T, N, A), alive (T+1, N)), teacher acting."""
    env = make_env(policy, num_envs)
    env.reset(seed=seed)
    alg = policy.alg
    noise = alg.cfg["algorithm"]["action_noise_std"]
    states, refs, actions, alive = [], [], [], [torch.ones(num_envs, dtype=torch.bool)]
    with torch.inference_mode(), progress("world_model_error: collecting", steps) as advance:
        for _ in range(steps):
            advance()
            states.append(body_state(env))
            refs.append(env.reference_goal().body)
            o = env.observations()
            a, _ = alg.act(o["teacher"], o["student"], 1.0, noise)
            _, _, term, trunc, _ = env.step_tensors(a)
            actions.append(a)
            alive.append(alive[-1] & ~(term | trunc))  # a done env was reset: its trajectory ends
        states.append(body_state(env))
    env.close()
    return BodyState.stack(states), BodyState.stack(refs), torch.stack(actions), torch.stack(alive)


@torch.no_grad()
def action_sensitivity(policy, num_envs: int, seed: int, warmup: int = 15) -> None:
    """Print sim vs world-model one-step velocity responses to +1 action unit per probed joint."""
    env = make_env(policy, num_envs, autoreset=False)
    env.reset(seed=seed)
    alg = policy.alg
    alive = torch.ones(num_envs, dtype=torch.bool)
    for _ in range(warmup):
        o = env.observations()
        _, _, term, trunc, _ = env.step_tensors(alg.act(o["teacher"], o["student"], 1.0, 0.0)[0])
        alive &= ~(term | trunc)
    o = env.observations()
    action = alg.act(o["teacher"], o["student"], 1.0, 0.0)[0]
    s0, start = body_state(env), env.sim.state.copy()

    def simulate(a):
        """One env step with actions `a` from the saved simulator state; the next body states."""
        env.sim.state[:] = start
        env.step_tensors(a)
        return body_state(env)

    sim0, wm0 = simulate(action), alg.world_model(s0, action)
    print(f"action sensitivity: one step, +1 action unit, {int(alive.sum())} envs after {warmup} teacher steps")
    for name in PROBED_JOINTS:
        bump = torch.zeros_like(action)
        bump[:, JOINT_NAMES.index(name)] = 1.0
        sim1, wm1 = simulate(action + bump), alg.world_model(s0, action + bump)
        for field in ("lin_vel", "ang_vel"):
            x = (getattr(sim1, field) - getattr(sim0, field)).flatten(1)[alive]
            y = (getattr(wm1, field) - getattr(wm0, field)).flatten(1)[alive]
            cos = torch.nn.functional.cosine_similarity(x, y, dim=1).mean()
            print(f"  {name:24s} {field:8s} sim |dv| {x.norm(dim=1).mean():7.3f}  model |dv| "
                  f"{y.norm(dim=1).mean():7.3f}  cosine {cos:5.2f}")
    env.close()


def constant_velocity(s: BodyState, dt: float) -> BodyState:
    return BodyState(s.pos + s.lin_vel * dt, integrate_quat(s.quat, s.ang_vel, dt), s.lin_vel, s.ang_vel)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", required=True)
    parser.add_argument("--num-envs", type=int, default=64)
    parser.add_argument("--steps", type=int, default=90)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    torch.manual_seed(args.seed)  # the action noise: the same numbers for the same seed
    policy = load_policy(args.checkpoint, "teacher")
    wm = policy.alg.world_model
    weights = torch.tensor(policy.alg.cfg["algorithm"]["wm_weights"])
    states, refs, actions, alive = collect(policy, args.num_envs, args.steps, args.seed)
    if policy.alg.teacher_frames != 1:
        raise SystemExit("the closed-loop teacher check supports #HT = 0 only")
    w_t, frame = policy.alg.cfg["algorithm"]["teacher_weights"], policy.alg.cfg["algorithm"]["teacher_frame"]
    teacher = policy.alg.teacher
    rec = {"in the world model": {h: [] for h in HORIZONS}, "in the simulator": {h: [] for h in HORIZONS}}
    h_max = max(HORIZONS)
    starts = [t for t in range(0, args.steps - h_max, 4)]
    errs = {"world model": {h: [] for h in HORIZONS}, "constant velocity": {h: [] for h in HORIZONS}}
    with torch.no_grad(), progress("world_model_error: windows", len(starts), "windows") as advance:
        for t0 in starts:
            advance()
            valid = alive[t0 + h_max]  # the env ran the whole window without a reset
            if not valid.any():
                continue
            pred_w, pred_c, dream = states[t0][valid], states[t0][valid], states[t0][valid]
            for h in range(1, h_max + 1):
                ref = refs[t0 + h - 1][valid]  # m_{t+1}: the target of the step that reaches t0 + h
                dream = wm(dream, teacher(teacher_state(dream), teacher_goal(ref, dream)).mean)
                if h in HORIZONS:
                    rec["in the world model"][h].append(state_l1(dream, ref, w_t, frame))
                    rec["in the simulator"][h].append(state_l1(states[t0 + h][valid], ref, w_t, frame))
                pred_w = wm(pred_w, actions[t0 + h - 1][valid])
                pred_c = constant_velocity(pred_c, wm.dt)
                if h in HORIZONS:
                    target = states[t0 + h][valid]
                    errs["world model"][h].append(state_errors(pred_w, target))
                    errs["constant velocity"][h].append(state_errors(pred_c, target))
    windows = sum(len(v) for v in errs["world model"][1])
    print(f"checkpoint {args.checkpoint} (iteration {policy.iteration}), {windows} windows of {h_max} steps "
          f"from {args.num_envs} envs, teacher acting")
    print(f"{'model':18s} {'h':>3s} {'pos':>8s} {'rot':>8s} {'vel':>8s} {'angvel':>8s} {'weighted':>9s}")
    for name, by_h in errs.items():
        for h in HORIZONS:
            if not by_h[h]:
                continue
            e = torch.cat(by_h[h]).mean(0)
            print(f"{name:18s} {h:3d} {e[0]:8.4f} {e[1]:8.4f} {e[2]:8.4f} {e[3]:8.4f} {(e * weights).sum():9.3f}")
    print("teacher's reference error L_rec (W_T-weighted), closed loop from the same start states:")
    for name, by_h in rec.items():
        print(f"  {name:20s} " + "  ".join(f"h{h}: {torch.cat(by_h[h]).mean():.4f}" for h in HORIZONS if by_h[h]))
    action_sensitivity(policy, min(args.num_envs, 32), args.seed)


if __name__ == "__main__":
    main()
