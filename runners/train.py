"""``mugen-train``: train MuGen (paper Alg. 1) or a baseline on a task and write a run directory.

    mugen-train --task g1_walk [--algo mugen|mlp|vae|ppo|skills] [--num-envs N] [--max-iterations N]
                [--seed S] [--device cpu|cuda] [--physics mujoco|warp] [--run-name X]
                [--resume PATH|latest] [--teacher-from PATH] [--student-from PATH] [--skills-from PATH]
                [--teacher-history N] [--student-history N]
                [--log-dir DIR] [--motion-dir DIR] [--motion-lib FILE] [--config FILE.json] [--set KEY=VALUE ...]
                [--logger tensorboard|wandb] [--wandb-project NAME]

Algorithms (`mugen_rl.config_types`): ``mugen`` (VQ bottleneck), ``vae`` and ``mlp`` (the paper's
ablation baselines: the same model-based trainer with a VAE / no bottleneck) run
`mugen_rl.runner.MuGenRunner`; ``ppo`` runs rsl-rl's own OnPolicyRunner (`mugen_rl.ppo`).
``--teacher-history`` / ``--student-history`` set the env's #HT / #HS (paper Tab. ablation).

A run directory ``<log-dir>/<task>/<timestamp>[_<run-name>]`` holds ``config.json`` (the
resolved config), TensorBoard events (and a W&B run with ``--logger wandb``), ``git/`` (the
commit and uncommitted diff of the code), checkpoints ``model_<iter>.pt`` and ``curves.png``.
``iter`` is the number of completed iterations for MuGen runs; rsl-rl's ppo checkpoints
are named by the index of their last finished iteration (``model_1.pt`` after 2).
``--max-iterations`` is the total the run should reach: ``--resume`` continues a run in
its own directory (``latest``: the newest checkpoint of the newest run of the task) up to
that total, with the checkpoint's algorithm and histories; a checkpoint that is not in a run
directory of ``--log-dir`` (a shipped model, a copy) is left untouched and the run goes on in
a new one. ``--teacher-from`` starts a new
run from a checkpoint's world model, teacher and codebook with a fresh student, at the
checkpoint's iteration or the first milestone if that is earlier (Tab. ablation:
``--student-history`` 0 and 5 distilled from one teacher; a finished run's teacher distilled
again). ``--student-from`` (with ``--algo ppo``) starts a ppo run whose actor is a MuGen
checkpoint's distilled student, fine-tuned by PPO (`mugen_rl.finetune`; beyond the paper), with
the checkpoint's student observation (#HS, last action). ``--skills-from`` (with ``--algo
skills``) trains, by rsl-rl's PPO, a velocity-command-following policy over a MuGen checkpoint's
codebook, its actor starting as the checkpoint's code prior (`mugen_rl.skills`; beyond the
paper). ``--config`` merges a JSON file
shaped like ``config.json`` (any subset of its keys, ``env`` included) over the task's
defaults (or the checkpoint's config with ``--resume`` / ``--teacher-from``); then each ``--set KEY=VALUE``
(``KEY`` dotted, e.g. ``algorithm.num_student_updates``; ``VALUE`` JSON, else a string), then
the other flags. Errors a user can fix print one line and exit with status 2.

Multi-GPU / distributed (`mugen_rl.distributed`, rsl-rl's convention): ``torchrun --nproc-per-node N
-m runners.train --task ... [--device cuda]`` runs N data-parallel ranks, each with its own
``--num-envs`` envs and seed + rank; ``--device cuda`` means ``cuda:LOCAL_RANK`` (NCCL), the CPU
uses gloo. Rank 0 alone makes the run directory and writes the config, logs and checkpoints.
``--algo ppo`` is rsl-rl's own multi-GPU training, which needs ``--device cuda``.
"""

from __future__ import annotations

import argparse
import datetime
import glob
import json
import os
import signal
import sys

import torch

from mugen_gym.env_config import PHYSICS
from mugen_rl.runner import seed_all
from runners.common import UserError, check_writable, run_cli


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="mugen-train", description="Train a MuGen teacher-student controller.")
    p.add_argument("--task", required=True, help="task name (mugen_gym.tasks), e.g. g1_walk")
    p.add_argument("--algo", choices=["mugen", "mlp", "vae", "ppo", "skills"],
                   help="mugen (VQ), the ablation baselines mlp / vae, rsl-rl's PPO, or a command-following "
                        "policy over a MuGen codebook (skills, with --skills-from) (default: mugen)")
    p.add_argument("--teacher-history", type=int, metavar="N", help="#HT: past state frames the teacher sees")
    p.add_argument("--student-history", type=int, metavar="N", help="#HS: past state frames the student sees")
    p.add_argument("--num-envs", type=int, help="parallel envs (default: the task's config)")
    p.add_argument("--max-iterations", type=int, help="total iterations the run should reach")
    p.add_argument("--seed", type=int, help="random seed")
    p.add_argument("--device", choices=["cpu", "cuda"], help="torch device of the networks")
    p.add_argument("--physics", choices=list(PHYSICS),
                   help="physics backend: mujoco (CPU threads, default) or warp (MuJoCo Warp; pip install mugen[warp])")
    p.add_argument("--run-name", help="suffix of the run directory name")
    p.add_argument("--resume", metavar="PATH|latest", help="continue from a checkpoint, or the newest one")
    p.add_argument("--teacher-from", metavar="PATH",
                   help="new run from a checkpoint's world model, teacher and codebook, with a fresh student "
                        "(e.g. another --student-history), from its iteration or the first milestone if earlier")
    p.add_argument("--student-from", metavar="PATH",
                   help="with --algo ppo: a new run whose actor is this MuGen checkpoint's student, fine-tuned by "
                        "PPO after a critic warm-up (ppo.finetune)")
    p.add_argument("--skills-from", metavar="PATH",
                   help="with --algo skills: a new run whose PPO policy picks this MuGen checkpoint's codes to follow "
                        "velocity commands, starting as its code prior (mugen_rl.skills)")
    p.add_argument("--log-dir", default="runs", help="root of run directories (default: runs/)")
    p.add_argument("--motion-dir", help="folder of LAFAN1 G1 CSVs (LAFAN1 tasks; or $MUGEN_MOTION_DIR)")
    p.add_argument("--motion-lib", help="a saved MotionLibrary .npz to train on instead of the task's motions")
    p.add_argument("--config", help="JSON file of config overrides (same shape as a run's config.json)")
    # plain argparse, not tyro: one flag of dotted overrides is not worth a new dependency
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", dest="assignments",
                   help="one config override, after --config (repeatable): KEY dotted as in config.json, "
                        "VALUE JSON or else a string, e.g. --set algorithm.num_student_updates=32")
    p.add_argument("--logger", choices=["tensorboard", "wandb"],
                   help="tensorboard (default) or wandb (W&B and TensorBoard; WANDB_MODE=offline works offline)")
    p.add_argument("--wandb-project", help="W&B project name (default: mugen)")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    with STOP:
        return run_cli("mugen-train", lambda: run(args),
                       interrupted="aborted inside an iteration: nothing half-done was saved; "
                                   "--resume the run's last checkpoint")


class StopSignal:
    """SIGTERM (a scheduler's kill) and SIGINT (Ctrl-C) while training: the first asks the
    runner to stop after the iteration it is in, which is then checkpointed whole; a second
    aborts at once (KeyboardInterrupt) and saves nothing, since networks caught inside an
    update are half-updated. Called, it says whether a stop was asked."""

    SIGNALS = (signal.SIGTERM, signal.SIGINT)

    def __init__(self):
        self.requested = False
        self._previous = {}

    def __enter__(self) -> StopSignal:
        self.requested = False
        self._previous = {s: signal.signal(s, self._handle) for s in self.SIGNALS}
        return self

    def __exit__(self, *exc) -> None:
        for s, handler in self._previous.items():
            signal.signal(s, handler)

    def __call__(self) -> bool:
        return self.requested

    def _handle(self, signum, frame) -> None:
        if self.requested:
            raise KeyboardInterrupt(f"signal {signum}")
        self.requested = True
        print(f"mugen-train: {signal.Signals(signum).name}: stopping after this iteration, which is checkpointed "
              f"(send it again to abort at once)", file=sys.stderr, flush=True)


class StopRequested(Exception):
    """Raised by `stop_after_iteration` between rsl-rl iterations to leave `OnPolicyRunner.learn`."""


STOP = StopSignal()  # main()'s, read by the runners it starts


def stop_after_iteration(runner, it, *_) -> None:
    """rsl-rl iteration callback, registered last: leaves `learn` once iteration `it` is whole
    (PPO's update and the other callbacks done) if a stop was asked on any rank."""
    from mugen_rl import distributed

    if distributed.any_rank(STOP(), runner.device):
        raise StopRequested(f"stop asked at iteration {it}")


def run(args: argparse.Namespace) -> int:
    from mugen_gym.files import clean_stale_temps
    from mugen_gym.tasks import get_task
    from mugen_rl import distributed
    from mugen_rl.config import deep_merge, default_config, resolve_config, validate_config

    get_task(args.task)  # unknown task: a clear error before anything else
    if args.run_name is not None and (not args.run_name or any(c in args.run_name for c in "/\\")
                                      or args.run_name.startswith(".")):
        raise UserError(f"--run-name must be a plain folder-name suffix (no '/', '\\', leading '.'), "
                        f"got {args.run_name!r}")
    for flag, n in (("--teacher-history", args.teacher_history), ("--student-history", args.student_history)):
        if n is not None and n < 0:
            raise UserError(f"{flag} must be >= 0, got {n}")
    # --config, then each --set, then the flags below: later ones win
    overrides = [_read_json(args.config) if args.config else {}, *map(parse_assignment, args.assignments)]
    cli = {k: v for k, v in {"algo": args.algo, "num_envs": args.num_envs, "max_iterations": args.max_iterations,
                              "seed": args.seed, "device": args.device, "run_name": args.run_name,
                              "motion_dir": args.motion_dir, "motion_lib": args.motion_lib, "logger": args.logger,
                              "wandb_project": args.wandb_project}.items() if v is not None}
    if args.skills_from:  # before validation: algo skills and skills_from go together
        cli["skills_from"] = os.path.abspath(args.skills_from)
    histories = {k: v for k, v in {"teacher_history": args.teacher_history,
                                    "student_history": args.student_history}.items() if v is not None}
    env_flags = {**histories, **({"physics": args.physics} if args.physics else {})}
    if env_flags:
        cli["env"] = env_flags
    resume_path, grow = None, False
    if args.resume and args.teacher_from:
        raise UserError("--resume continues a run; --teacher-from starts a new one: pass one of them")
    if args.resume or args.teacher_from:
        if args.resume:
            resume_path = find_latest_checkpoint(args.log_dir, args.task) if args.resume == "latest" else args.resume
        flag, source = ("--resume", resume_path) if args.resume else ("--teacher-from", args.teacher_from)
        run_kind = "a resumed run" if args.resume else "a run from --teacher-from"
        ckpt_cfg = checkpoint_config(source)
        if ckpt_cfg.get("task") != args.task:
            raise UserError(f"{source} is a checkpoint of task {ckpt_cfg.get('task')!r}, not {args.task!r}")
        # a resumed run keeps what its networks were built for; a branched one its teacher's
        if args.algo is not None and args.algo != ckpt_cfg.get("algo", "mugen"):
            raise UserError(f"{source} is a checkpoint of algo {ckpt_cfg.get('algo')!r}; "
                            f"{run_kind} keeps it, --algo {args.algo} would need a new run")
        kept = histories if args.resume else {k: v for k, v in histories.items() if k == "teacher_history"}
        for k, v in kept.items():
            was = ckpt_cfg.get("env", {}).get(k, v)
            if was == v:
                continue
            if args.resume and k == "student_history" and v > was and ckpt_cfg.get("student_from"):
                continue  # a fine-tuned student goes on with more frames (grown_student)
            hint = (" (a fine-tuned student, --algo ppo --student-from, can go on with a longer --student-history)"
                    if k == "student_history" else "")
            raise UserError(f"{source} was trained with {k} {was}; {run_kind} keeps it{hint}")
        if args.teacher_from:
            if ckpt_cfg.get("algo", "mugen") in ("ppo", "skills"):
                raise UserError(f"--teacher-from {source}: a {ckpt_cfg['algo']} checkpoint has no MuGen teacher")
            cli["teacher_from"] = os.path.abspath(source)
        # defaults first: keys added since the checkpoint was written get their default values
        cfg = default_config()
        for o in (ckpt_cfg, *overrides, cli):
            cfg = deep_merge(cfg, o)
        cfg = validate_config(cfg)
        if args.resume:
            check_lookahead_kept(source, ckpt_cfg, cfg)
        grow = bool(args.resume) and grown_student(source, ckpt_cfg, cfg)
        # a run folder of --log-dir (<log-dir>/<task>/<run>) goes on in itself; a checkpoint from
        # elsewhere (models/, a download, a copy in --log-dir itself) starts a new run folder and
        # is left untouched; a branched run always does
        ckpt_dir = os.path.dirname(os.path.abspath(source))
        in_run_folder = os.path.dirname(ckpt_dir) == os.path.join(os.path.abspath(args.log_dir), args.task)
        run_dir = ckpt_dir if in_run_folder and args.resume and not grow else None  # a new shape, a new folder
    else:
        cfg = resolve_config(args.task, *overrides, cli)
        run_dir = None
    if args.student_from:
        cfg = finetune_config(cfg, args)
    if args.skills_from:
        cfg = skills_config(cfg, args)
    if cfg["device"].startswith("cuda") and not torch.cuda.is_available():
        raise UserError("--device cuda: no CUDA device is available")
    # under torchrun (WORLD_SIZE > 1): this process is rank `rank`, on cuda:LOCAL_RANK with --device cuda
    ranks = distributed.world_size()
    rank = distributed.rank() if ranks > 1 else 0
    device = str(distributed.device_for(cfg["device"]))
    if ranks > 1:
        if cfg["algo"] in ("ppo", "skills") and not device.startswith("cuda"):
            raise UserError("--algo ppo under torchrun needs --device cuda: rsl-rl's multi-GPU PPO runs NCCL on "
                            "cuda:LOCAL_RANK (the algos mugen, vae and mlp also train distributed on the CPU)")
        if device.startswith("cuda") and distributed.local_rank() >= torch.cuda.device_count():
            raise UserError(f"LOCAL_RANK {distributed.local_rank()}: this machine has "
                            f"{torch.cuda.device_count()} CUDA device(s)")
    check_writable(run_dir or args.log_dir, "--log-dir")  # before the motions are built and the run starts

    seed_all(cfg["seed"] + rank)
    env = make_env(cfg)  # before the run dir: a missing motion set leaves nothing behind
    try:
        if rank == 0:  # the other ranks write nothing
            run_dir = run_dir or make_run_dir(args.log_dir, args.task, cfg["run_name"])
            for stale in clean_stale_temps(run_dir):  # a killed run's half-written files
                print(f"mugen-train: removed {stale} (left by an interrupted write)", flush=True)
            with open(os.path.join(run_dir, "config.json"), "w") as f:
                json.dump(cfg, f, indent=2)
            on = f", {ranks} ranks" if ranks > 1 else ""
            print(f"mugen-train: task {args.task}, algo {cfg['algo']}{on}, run dir {run_dir}", flush=True)
        else:
            run_dir = None
        if cfg["algo"] in ("ppo", "skills"):
            return train_ppo(env, cfg, run_dir, resume_path, device, rank, grow)
        return train_mugen(env, cfg, run_dir, resume_path, args.teacher_from, device, rank)
    finally:
        env.close()
        distributed.shutdown()


def check_lookahead_kept(source: str, ckpt_cfg: dict, cfg: dict) -> None:
    """A resumed run keeps its student's goal frames (``env.student_goal_lookahead``); a fine-tuned
    student may add frames after them (`grown_student`), since its goal input grows at the end.
    A `UserError` otherwise: the checkpoint's weights would read other frames than they learnt."""
    was = list(ckpt_cfg.get("env", {}).get("student_goal_lookahead") or [])
    now = list(cfg["env"]["student_goal_lookahead"])  # increasing (EnvConfig.validate): added ones come after
    if was == now or (ckpt_cfg.get("student_from") and now[:len(was)] == was):
        return
    hint = (f" (a fine-tuned student can add frames after them, e.g. {was + [max(was, default=0) + 1]})"
            if ckpt_cfg.get("student_from") else "")
    raise UserError(f"{source} was trained with student_goal_lookahead {was}; a resumed run keeps it{hint}")


def grown_student(source: str, ckpt_cfg: dict, cfg: dict) -> bool:
    """Whether resuming `source` (config `ckpt_cfg`) under `cfg` grows its fine-tuned student (a
    longer #HS, more goal look-ahead frames, wider hidden layers: `mugen_rl.finetune.grow_student`),
    with ``cfg``'s network's ``state_dim`` and ``goal_dim`` set for its env; a `UserError` naming
    what cannot grow. A quantizer dropped
    (``bottleneck``) is no growth: its load hook does that."""
    from mugen_rl.finetune import growth_error
    from mugen_rl.ppo import layout_of

    if not ckpt_cfg.get("student_from"):
        return False
    net = cfg["ppo"]["actor"]["network_cfg"]
    net["state_dim"], net["goal_dim"] = layout_of(cfg).student_dims
    old, new = ({k: v for k, v in n.items() if k != "bottleneck"}
                for n in (ckpt_cfg["ppo"]["actor"]["network_cfg"], net))
    if old == new:
        return False
    why = growth_error(old, new)
    if why:
        raise UserError(f"{source}: its fine-tuned student cannot grow to this run's network: {why}")
    return True


def finetune_config(cfg: dict, args: argparse.Namespace) -> dict:
    """The config of a ppo run from ``--student-from``: the student's network and observation
    (`mugen_rl.finetune.finetune_overrides`) merged over the resolved `cfg`."""
    from mugen_rl.config import deep_merge, validate_config
    from mugen_rl.finetune import finetune_overrides, load_student

    if args.resume or args.teacher_from:
        raise UserError("--student-from starts a new ppo run from a MuGen student: not with --resume / --teacher-from "
                        "(a fine-tuning run resumes with --resume alone)")
    if cfg["algo"] != "ppo":
        raise UserError(f"--student-from fine-tunes a MuGen student with PPO: it needs --algo ppo, not {cfg['algo']!r}")
    loaded = load_student(os.path.abspath(args.student_from))
    history = int(loaded.config["env"]["student_history"])
    if args.student_history is not None and args.student_history != history:
        raise UserError(f"--student-from {args.student_from}: its student sees #HS {history}; "
                        f"--student-history {args.student_history} would not fit it")
    return validate_config(deep_merge(cfg, finetune_overrides(loaded, cfg["ppo"]["finetune"]["init_std"])))


def skills_config(cfg: dict, args: argparse.Namespace) -> dict:
    """The config of a skills run from ``--skills-from``: the checkpoint's path and its env
    settings for reference-free episodes (`mugen_rl.skills.skill_env_config`), and its motions
    where the command line names none."""
    import dataclasses

    from mugen_rl.config import deep_merge, validate_config
    from mugen_rl.skills import load_codebook_policy, skill_env_config

    if args.resume or args.teacher_from or args.student_from:
        raise UserError("--skills-from starts a new skills run: not with --resume / --teacher-from / --student-from "
                        "(a skills run resumes with --resume alone)")
    loaded = load_codebook_policy(cfg["skills_from"])
    if loaded.config.get("task") != cfg["task"]:
        raise UserError(f"--skills-from {args.skills_from} is a checkpoint of task {loaded.config.get('task')!r}, "
                        f"not {cfg['task']!r}")
    env = dataclasses.asdict(skill_env_config(loaded, cfg["skills"]["episode_s"]))
    motions = {k: loaded.config.get(k) for k in ("motion_dir", "motion_lib") if cfg[k] is None and loaded.config.get(k)}
    return validate_config(deep_merge(cfg, {"skills_from": loaded.path, "env": env, **motions}))


def checkpoint_config(path: str) -> dict:
    """The config a checkpoint was trained with: a MuGen checkpoint holds it; an rsl-rl (ppo,
    skills) checkpoint has its run's ``config.json`` beside it."""
    from mugen_rl.checkpoints import CheckpointError, check_checkpoint, is_rsl_rl_checkpoint, read_checkpoint_file
    from mugen_rl.ppo import config_beside

    ckpt = read_checkpoint_file(path)
    if is_rsl_rl_checkpoint(ckpt):
        cfg = config_beside(path)
        if cfg["algo"] not in ("ppo", "skills"):
            raise CheckpointError(f"{path}: an rsl-rl checkpoint, but its config.json is of algo {cfg['algo']!r}")
        if cfg.get("skills_from"):  # a shipped skill policy names its codebook's file relative to itself
            from mugen_rl.skills import skills_source

            cfg = {**cfg, "skills_from": skills_source(path, cfg)}
        return cfg
    return check_checkpoint(ckpt, path)["config"]


def train_mugen(env, cfg: dict, run_dir: str | None, resume_path: str | None, teacher_from: str | None = None,
                device: str | None = None, rank: int = 0) -> int:
    """algos mugen / mlp / vae: `MuGenRunner` up to ``max_iterations`` completed iterations
    (distributed: on every rank; rank 0, with the `run_dir`, shows the progress and saves)."""
    from mugen_rl.runner import MuGenRunner

    say = print if rank == 0 else (lambda *a, **k: None)
    runner = MuGenRunner(env, cfg, log_dir=run_dir, device=device or cfg["device"])
    if resume_path:
        runner.load(resume_path)
        say(f"mugen-train: resumed {resume_path} at iteration {runner.current_learning_iteration}", flush=True)
    elif teacher_from:
        ckpt = runner.load_teacher(teacher_from)
        say(f"mugen-train: world model, teacher and codebook of {teacher_from} (iteration {ckpt['iter']}), "
            f"a new student from iteration {runner.current_learning_iteration}", flush=True)
    remaining = cfg["max_iterations"] - runner.current_learning_iteration
    if remaining <= 0:
        say(f"mugen-train: already at iteration {runner.current_learning_iteration} "
            f"(max_iterations {cfg['max_iterations']}); nothing to do", flush=True)
        return 0
    runner.should_stop = STOP
    if rank != 0:
        runner.on_iteration = lambda summary: None
        runner.learn(remaining)
        return 130 if STOP() else 0
    display = make_display(runner.current_learning_iteration, cfg["max_iterations"], sys.stdout.isatty())
    runner.on_iteration = display.update
    with display:
        runner.learn(remaining)
    done = runner.current_learning_iteration
    if STOP() and done < cfg["max_iterations"]:
        print(f"mugen-train: stopped by a signal after {done} iterations; saved model_{done}.pt", file=sys.stderr)
        return 130
    print(f"mugen-train: done, {done} iterations; checkpoint {os.path.join(run_dir, f'model_{done}.pt')}",
          flush=True)
    return 0


def train_ppo(env, cfg: dict, run_dir: str | None, resume_path: str | None, device: str | None = None,
              rank: int = 0, grow: bool = False) -> int:
    """algo ppo: rsl-rl's OnPolicyRunner (unchanged) up to ``max_iterations`` finished
    iterations; rsl-rl writes the events and checkpoints, we add curves.png. With `grow`
    the resumed fine-tuning's student grows to the config's network (`grown_student`). Under torchrun
    rsl-rl distributes the training itself (its ``WORLD_SIZE`` / ``RANK`` / ``LOCAL_RANK``
    convention, NCCL); rank 0, with the `run_dir`, writes, the other ranks get none."""
    import contextlib

    from mugen_rl import ppo
    from mugen_rl.logger import end_wandb, wandb_dir

    say = print if rank == 0 else (lambda *a, **k: None)
    done = 0
    with torch.inference_mode():  # as MuGenRunner: env state tensors stay usable in rsl-rl's rollouts
        env.reset(seed=cfg["seed"] + rank)
    skills = cfg["algo"] == "skills"
    train_cfg = None
    if skills:
        from mugen_rl import skills as skill_policy

        train_cfg = skill_policy.runner_config(cfg, env.policy)
    runner = ppo.make_runner(env, cfg, log_dir=run_dir, device=device or cfg["device"], train_cfg=train_cfg)
    if resume_path:
        adapt = None
        if grow:
            import functools

            from mugen_rl.finetune import GROWABLE_SIZES, grow_student

            adapt = functools.partial(grow_student, actor=runner.alg.get_policy(),
                                      frame_dim=ppo.layout_of(cfg).student_frame_dim)
        done = ppo.resume(runner, resume_path, adapt)
        if grow:  # its start, in its own shape, for mugen-average --alpha --start
            start = os.path.join(run_dir, f"model_{done - 1}.pt") if run_dir else None
            if start:
                runner.save(start)
            saved = f"; saved as {start}" if start else ""
            net = cfg["ppo"]["actor"]["network_cfg"]
            sizes = ", ".join(f"{k} {net['sizes'][k]}" for k in GROWABLE_SIZES if k in net["sizes"])
            ahead = cfg["env"].get("student_goal_lookahead") or []
            say(f"mugen-train: the student of {resume_path} grows to #HS {cfg['env']['student_history']}, goal "
                f"look-ahead {list(ahead)}, {sizes}, "
                f"its new inputs and units weighted zero (the same actions to start{saved})", flush=True)
        with torch.inference_mode():
            env.reset(seed=cfg["seed"] + done + rank)
        say(f"mugen-train: resumed {resume_path} after {done} iterations (rsl-rl iter {done - 1})", flush=True)
    if cfg["student_from"]:
        start_finetune(runner, cfg, done, fresh=not resume_path, say=say)
    if skills and not resume_path:
        skill_policy.init_actor(runner, env.policy)
        say(f"mugen-train: the actor starts as the code prior of {cfg['skills_from']}", flush=True)
    remaining = cfg["max_iterations"] - done
    if remaining <= 0:
        say(f"mugen-train: already at {done} iterations (max_iterations {cfg['max_iterations']}); nothing to do",
            flush=True)
        return 0
    runner.iteration_callbacks.append(stop_after_iteration)  # last: after the fine-tuning's callbacks
    try:
        with wandb_dir(run_dir) if run_dir else contextlib.nullcontext():  # rsl-rl starts W&B inside learn()
            runner.learn(remaining)
    except StopRequested:
        last = runner.current_learning_iteration
        if run_dir is not None:
            runner.save(os.path.join(run_dir, f"model_{last}.pt"))
            print(f"mugen-train: stopped by a signal; saved model_{last}.pt ({last + 1} iterations)", file=sys.stderr)
        return 130
    finally:
        ppo.close_writer(runner)
        end_wandb()
        if run_dir and any(f.startswith("events.out.tfevents") for f in os.listdir(run_dir)):
            ppo.plot_curves(run_dir)
    last = runner.current_learning_iteration
    if run_dir:
        print(f"mugen-train: done, {last + 1} iterations; checkpoint {os.path.join(run_dir, f'model_{last}.pt')} "
              f"(rsl-rl names checkpoints by the last finished iteration's index)", flush=True)
        if cfg["ppo"]["average_from"] is not None:
            from mugen_rl.averaging import write_run_average
            from mugen_rl.checkpoints import CheckpointError

            try:  # the training itself succeeded: a failed average is a warning, not the run's status
                out, its = write_run_average([run_dir], cfg["ppo"]["average_from"])
                print(f"mugen-train: wrote {out}, the actor averaged over the {len(its)} checkpoints of iterations "
                      f"{its[0]}..{its[-1]} (ppo.average_from)", flush=True)
            except CheckpointError as e:
                print(f"mugen-train: warning: no weight average (ppo.average_from): {e}", file=sys.stderr)
    return 0


def start_finetune(runner, cfg: dict, done: int, fresh: bool, say=print) -> None:
    """A run from ``--student-from``: a fresh one copies the student into the actor; while fewer
    than ``ppo.finetune.critic_warmup_iterations`` are done the actor is frozen, and a callback
    unfreezes it after the last warm-up iteration (rsl-rl's index ``warmup - 1``), at
    ``ppo.finetune.learning_rate``. With ``ppo.finetune.teacher_bc_learning_rate`` > 0 the
    checkpoint's teacher guides the actor after the warm-up (RL+BC, `TeacherBC`)."""
    from mugen_rl.checkpoints import load_policy
    from mugen_rl.finetune import CriticWarmup, TeacherBC, copy_student, load_student

    f = cfg["ppo"]["finetune"]
    if fresh:
        copy_student(runner, load_student(cfg["student_from"]))
        say(f"mugen-train: the actor is the student of {cfg['student_from']}", flush=True)
    warmup = f["critic_warmup_iterations"]
    if done < warmup:
        runner.iteration_callbacks.append(CriticWarmup(runner, warmup - 1, f["learning_rate"]))
        say(f"mugen-train: critic warm-up: the actor is frozen until {warmup} iterations are done", flush=True)
    if f["teacher_bc_learning_rate"] > 0:
        teacher = load_policy(cfg["student_from"], "teacher", device=runner.device)
        bc = TeacherBC(runner, teacher, warmup, f["teacher_bc_learning_rate"], f["teacher_bc_epochs"])
        state = getattr(runner, "resumed_callback_states", {}).get("TeacherBC")
        if state is not None:
            bc.load_state_dict(state)
        elif not fresh:
            say("mugen-train: RL+BC: the checkpoint has no TeacherBC optimizer state: it starts afresh", flush=True)
        runner.iteration_callbacks.append(bc)
        say(f"mugen-train: RL+BC: the teacher of {cfg['student_from']} guides the actor after each PPO update "
            f"from iteration {warmup} on (learning rate {f['teacher_bc_learning_rate']:g})", flush=True)


# ---------------------------------------------------------------------- helpers
def _read_json(path: str) -> dict:
    if not os.path.isfile(path):
        raise UserError(f"config file not found: {path}")
    try:
        with open(path) as f:
            data = json.load(f)
    except json.JSONDecodeError as e:
        raise UserError(f"{path}: not valid JSON ({e})") from None
    if not isinstance(data, dict):
        raise UserError(f"{path}: a config file must hold a JSON object")
    return data


def parse_assignment(text: str) -> dict:
    """``--set a.b=VALUE`` as the override ``{"a": {"b": VALUE}}``; VALUE is parsed as JSON
    (``32``, ``0.5``, ``true``, ``null``, ``[64, 64]``), anything else is a string."""
    key, sep, raw = text.partition("=")
    if not sep or not key.strip():
        raise UserError(f"--set {text!r}: expected KEY=VALUE, e.g. --set algorithm.num_student_updates=32")
    try:
        value = json.loads(raw)
    except json.JSONDecodeError:
        value = raw
    for part in reversed(key.strip().split(".")):
        value = {part: value}
    return value


def make_run_dir(log_root: str, task: str, run_name: str) -> str:
    stamp = datetime.datetime.now().strftime("%Y-%m-%d_%H-%M-%S")
    name = f"{stamp}_{run_name}" if run_name else stamp
    base = os.path.join(os.path.abspath(log_root), task, name)
    path, k = base, 1
    while os.path.exists(path):
        path, k = f"{base}-{k}", k + 1
    os.makedirs(path)
    return path


def find_latest_checkpoint(log_root: str, task: str) -> str:
    """The newest checkpoint (highest iteration) of the newest run (by name: timestamps) with one."""
    task_dir = os.path.join(log_root, task)
    runs = sorted(d for d in glob.glob(os.path.join(task_dir, "*")) if os.path.isdir(d))
    from mugen_rl.checkpoints import CheckpointError, read_checkpoint_file, run_checkpoints

    for run in reversed(runs):
        for ckpt in reversed(run_checkpoints(run)):
            try:
                read_checkpoint_file(ckpt)
                return ckpt
            except CheckpointError as e:  # truncated by a crash before atomic saves, or corrupted
                print(f"mugen-train: warning: skipping unreadable {e}", file=sys.stderr)
    raise UserError(f"--resume latest: no readable checkpoint of task {task!r} under {task_dir}")


def make_env(cfg: dict):
    """The task's vector env behind rsl-rl's VecEnv contract (MuJoCo runs on the CPU)."""
    from mugen_gym.env import EnvConfig, MuGenG1TrackingVecEnv
    from mugen_gym.motion.library import MotionLibrary
    from mugen_gym.rsl_rl_env import RslRlVecEnv

    lib = MotionLibrary.load(cfg["motion_lib"]) if cfg["motion_lib"] else None
    if lib is None:
        print(f"mugen-train: loading the motions of {cfg['task']} (built and cached on a task's first use)",
              flush=True)
    env = MuGenG1TrackingVecEnv(num_envs=cfg["num_envs"], task=cfg["task"], cfg=EnvConfig.from_dict(cfg["env"]),
                                motion_lib=lib, motion_dir=cfg["motion_dir"])
    if cfg["algo"] == "skills":  # codes in, the checkpoint's decoder acts, velocity commands rewarded
        from mugen_rl.skills import SkillVecEnv, load_codebook_policy

        return SkillVecEnv(env, load_codebook_policy(cfg["skills_from"]), cfg["skills"], seed=cfg["seed"])
    return RslRlVecEnv(env)


class PlainDisplay:
    """One log line per iteration (stdout is not a terminal)."""

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False

    def update(self, summary: dict) -> None:
        from mugen_rl.runner import format_summary

        print("\n".join([format_summary(summary), *summary.get("notes", [])]), flush=True)


class RichDisplay:
    """A progress bar and a table of the latest iteration's numbers (rich.live)."""

    COLUMNS = [("steps/s", "Performance/steps_per_second", "{:.0f}"), ("WM", "Loss/world_model", "{:.2f}"),
               ("WM h24", "WorldModel/error_h24", "{:.2f}"), ("teacher", "Loss/teacher", "{:.3f}"),
               ("student", "Loss/student", "{:.3f}"), ("SR", "Episode/survival", "{:.2f}"),
               ("MJRE", "Episode/mjre", "{:.3f}"), ("codes", "Codebook/perplexity", "{:.0f}")]

    def __init__(self, start: int, total: int):
        from runners.progress import rich_progress

        self.progress = rich_progress("[bold]{task.description}", "iterations")
        self.task = self.progress.add_task("iterations", total=total, completed=start)
        self.live = None
        self._table = None

    def __enter__(self):
        from rich.console import Group
        from rich.live import Live

        self.live = Live(Group(self.progress), refresh_per_second=4)
        self.live.__enter__()
        return self

    def __exit__(self, *exc):
        return self.live.__exit__(*exc)

    def update(self, summary: dict) -> None:
        import math

        from rich.console import Group
        from rich.table import Table

        s = summary["scalars"]
        table = Table(show_edge=False, pad_edge=False)
        table.add_column("stage")
        table.add_column("P")
        for name, _, _ in self.COLUMNS:
            table.add_column(name, justify="right")
        cells = []
        for _, key, fmt in self.COLUMNS:
            v = s.get(key)
            cells.append("-" if v is None or not math.isfinite(v) else fmt.format(v))
        table.add_row(summary["stage"], f"{summary['teacher_prob']:.2f}", *cells)
        self.progress.update(self.task, completed=summary["it"] + 1, description=f"iteration {summary['it'] + 1}")
        self.live.update(Group(self.progress, table))
        for note in summary.get("notes", []):
            self.live.console.print(note)


def make_display(start: int, total: int, tty: bool):
    return RichDisplay(start, total) if tty else PlainDisplay()


if __name__ == "__main__":
    sys.exit(main())
