"""``mugen-play``: watch a checkpoint track a clip, or generate motion without one.

    mugen-play --checkpoint PATH [--task T | --motion FILE] [--clip NAME]
               [--role student|teacher] [--video out.mp4] [--frames N] [--viewer]
               [--generate [--greedy | --command VX,VY,YAW_RATE] [--prior-from MUGEN] [--transition-prior PRIOR]]
               [--seed S] [--motion-dir DIR]
               [--no-randomization]

One env (evaluation settings: the clip from frame 0, no reset noise, Tab. domain
randomization) tracks the clip; it starts again at frame 0 when it falls or the clip
ends. ``--video`` (default ``play.mp4``) records it offscreen with a translucent ghost
of the reference and a follow camera (``MUJOCO_GL=egl`` on a headless machine);
``--viewer`` opens MuJoCo's viewer instead (needs a display). ``--generate`` runs the
reference-free policy of the paper's Sec. "Generation Ability": the checkpoint's code
prior samples a code from the student's proprioception (``--greedy``: its most likely
code), the codebook gives the latent, the student's decoder the action; no ghost, and
the codes it walks through are printed. ``--command`` steers it (beyond the paper): each
step, among the prior's likeliest codes, the one whose world-model look-ahead best follows
the heading-frame velocity command, with integral action (`mugen_rl.steering.Steering`, its
defaults; with ``--transition-prior`` its candidates are that prior's); a skills run's checkpoint
(``mugen-train --algo skills``) picks the codes with its trained policy instead and needs
``--command`` (`mugen_rl.skills.SkillLoadedPolicy`). ``--prior-from MUGEN`` takes the prior,
codebook and world model from the MuGen checkpoint MUGEN and the student from ``--checkpoint``,
a PPO fine-tuning of MUGEN's student (`mugen_rl.finetune.with_finetuned_student`);
``--transition-prior PRIOR`` draws each code after the first (and after a fall) from p(k | s,
previous code) (`mugen_rl.code_transitions`). User errors: one line, exit 2.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

from runners.common import (
    UserError,
    check_display,
    check_writable,
    code_walk,
    parse_command,
    run_cli,
    task_clip_library,
)

PROG = "mugen-play"


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=PROG, description="Render a MuGen policy tracking (or generating) motion.")
    p.add_argument("--checkpoint", required=True, help="a model_<iter>.pt of mugen-train")
    src = p.add_mutually_exclusive_group()
    src.add_argument("--task", help="take the clip from this task's motions (default: the checkpoint's)")
    src.add_argument("--motion", help="a LAFAN1 G1 .csv (FILE.csv[START:STOP]: those frames) or a motion library .npz")
    p.add_argument("--clip", help="clip name (default: the first one)")
    p.add_argument("--role", choices=["student", "teacher"], default="student")
    p.add_argument("--video", help="mp4 to write (default play.mp4 unless --viewer)")
    p.add_argument("--frames", type=int, help="control steps to run (default: the clip once; 300 with --generate)")
    p.add_argument("--viewer", action="store_true", help="MuJoCo's interactive viewer, real time (needs a display)")
    p.add_argument("--generate", action="store_true", help="reference-free: code prior -> codebook -> student decoder")
    p.add_argument("--greedy", action="store_true", help="with --generate: the prior's most likely code")
    p.add_argument("--command", type=parse_command, metavar="VX,VY,YAW_RATE",
                   help="with --generate: steer to this heading-frame speed (m/s, m/s) and yaw rate (rad/s)")
    p.add_argument("--prior-from", metavar="MUGEN", help="with --generate: the code prior, codebook and world model "
                   "of this MuGen checkpoint, --checkpoint being a PPO fine-tuning of its student")
    p.add_argument("--transition-prior", metavar="PRIOR", help="with --generate: draw each code after the first from "
                   "this p(k | s, previous code) (benchmarks/fit_transition_prior.py)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--motion-dir", help="folder of LAFAN1 G1 CSVs (LAFAN1 tasks; or $MUGEN_MOTION_DIR)")
    p.add_argument("--no-randomization", action="store_true", help="no domain randomization")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if not args.viewer and "MUJOCO_GL" not in os.environ and sys.platform.startswith("linux") \
            and not os.environ.get("DISPLAY"):
        os.environ["MUJOCO_GL"] = "egl"  # headless: offscreen EGL (before mujoco is imported)
    return run_cli(PROG, lambda: run(args))


def motion_library(args, policy):
    """(MotionLibrary, clip name) that the arguments ask for."""
    from mugen_gym.motion.library import MotionLibrary
    from mugen_gym.robot import Robot
    from mugen_gym.tasks import get_task
    from mugen_rl.evaluation import load_motion_files

    cfg = policy.config
    motion_dir = args.motion_dir or cfg.get("motion_dir")
    if args.motion:
        lib = load_motion_files([args.motion])
    elif not args.task and cfg.get("motion_lib") and os.path.isfile(cfg["motion_lib"]):
        lib = MotionLibrary.load(cfg["motion_lib"])
    else:
        name = args.task or cfg.get("task")
        if not name:
            raise UserError(f"{args.checkpoint} names no task: pass --task T or --motion FILE")
        if args.clip:
            return task_clip_library(name, args.clip, motion_dir)
        lib = get_task(name).build_library(Robot.default(), motion_dir=motion_dir, split="train")
    clip = args.clip or lib.names[0]
    if clip not in lib.names:
        raise UserError(f"no clip {clip!r}; the motions have: {', '.join(lib.names)}")
    return lib, clip


def run(args: argparse.Namespace) -> int:
    import torch

    from mugen_gym.env import MuGenG1TrackingVecEnv
    from mugen_gym.kinematics import BodyState
    from mugen_gym.render import render_env
    from mugen_rl.checkpoints import load_policy
    from mugen_rl.evaluation import eval_env_config
    from mugen_rl.steering import Steering
    from runners.progress import progress

    if args.frames is not None and args.frames < 1:
        raise UserError(f"--frames must be positive, got {args.frames}")
    if args.viewer and args.video:
        raise UserError("--viewer and --video: choose one")
    if not args.viewer:
        check_writable(os.path.dirname(os.path.abspath(args.video or "play.mp4")), "--video")
    if args.viewer:
        check_display("use --video out.mp4 to record offscreen")
    if args.command and not args.generate:
        raise UserError("--command steers reference-free generation: add --generate")
    if args.command and args.greedy:
        raise UserError("--greedy and --command exclude each other (--command picks the code)")
    if (args.prior_from or args.transition_prior) and not args.generate:
        raise UserError("--prior-from and --transition-prior give reference-free generation its code prior: "
                        "add --generate")
    torch.manual_seed(args.seed)  # --generate's samples from the prior
    policy = load_policy(args.checkpoint, args.role)
    if args.prior_from:
        from mugen_rl.finetune import with_finetuned_student

        policy = with_finetuned_student(load_policy(args.prior_from, args.role), policy)
    if args.transition_prior:
        from mugen_rl.code_transitions import load as load_transition_prior

        policy.transition_prior = load_transition_prior(args.transition_prior, policy)
    if args.generate:
        if args.role != "student":
            raise UserError("--generate runs the student's decoder: use --role student")
        if policy.prior is None:
            raise UserError(f"{args.checkpoint}: --generate needs a VQ checkpoint with a code prior (algo mugen); "
                            f"this one is algo {policy.config.get('algo')!r} (bottleneck {policy.bottleneck!r}), "
                            f"which has no codebook to sample skills from")
    lib, clip = motion_library(args, policy)
    length = int(lib.clip_length[lib.clip_id(clip)])
    frames = args.frames or (300 if args.generate else length - 1)
    cfg = eval_env_config(policy, length, randomize=not args.no_randomization)
    env = MuGenG1TrackingVecEnv(num_envs=1, motion_lib=lib, cfg=cfg, autoreset=False,
                                render_mode="human" if args.viewer else "rgb_array")
    video = None if args.viewer else (args.video or "play.mp4")
    writer, codes, restarts = None, [], 0
    steering = Steering(policy, torch.tensor([args.command]), cfg.control_dt) if args.command else None
    try:
        with torch.inference_mode():
            env.reset(seed=args.seed, options={"clip": clip})
            try:
                first = render_env(env, ghost=not args.generate)
            except Exception as e:  # noqa: BLE001 - no OpenGL context (no EGL / no display)
                raise UserError(f"rendering failed ({type(e).__name__}: {str(e).strip()[:120]}); set MUJOCO_GL=egl "
                                f"(or osmesa) for offscreen rendering") from None
            if video:
                writer = _video_writer(video)
                writer.append_data(first)
            mode = f"tracking {clip}" if not args.generate else \
                f"steering to {args.command}" if args.command else "generating (code prior)"
            with progress(PROG, frames, "frames") as advance:
                t0, fell = time.perf_counter(), False
                for i in range(frames):
                    obs = env.observations()
                    if steering is not None:
                        s = env.sim_state()
                        action, k = steering.act(obs["student"], BodyState(s["pos"], s["quat"], s["lin_vel"],
                                                                           s["ang_vel"]))
                    elif args.generate:
                        prev = {"prev_codes": k} if args.transition_prior and i > 0 and not fell else {}
                        action, k = policy.generate(obs["student"], deterministic=args.greedy, **prev)
                    else:
                        action, k = policy.act(obs)
                    if k is not None:
                        codes.append(int(k[0]))
                    _, _, terminated, truncated, info = env.step_tensors(action)
                    frame = render_env(env, ghost=not args.generate)
                    if writer is not None:
                        writer.append_data(frame)
                    fell = bool(terminated[0] or info["sim_reset"][0])
                    if fell or (bool(truncated[0]) and not args.generate):
                        restarts += fell
                        env.reset(options={"clip": clip})
                        if steering is not None:
                            steering.reset()
                    desc = mode + (f", code {codes[-1]}" if codes else "") + (f", {restarts} falls" if restarts else "")
                    advance(1, desc)
                    if args.viewer:
                        wait = t0 + (i + 1) * cfg.control_dt - time.perf_counter()
                        if wait > 0:
                            time.sleep(wait)
    finally:
        if writer is not None:
            writer.close()
        env.close()
    if video:
        print(f"{PROG}: wrote {video} ({frames + 1} frames at 30 fps; {restarts} falls)")
    if codes:
        print(f"{PROG}: codes {code_walk(codes)}")
    return 0


def _video_writer(path: str):
    import imageio.v2 as imageio

    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    try:
        return imageio.get_writer(path, fps=30, codec="libx264", quality=7, macro_block_size=16)
    except (ImportError, ValueError, RuntimeError) as e:
        raise UserError(f"cannot write {path}: {e} (mp4 needs the imageio-ffmpeg package)") from None


if __name__ == "__main__":
    sys.exit(main())
