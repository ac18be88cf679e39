"""``mugen-eval``: SR, MJRE and MVE of a checkpoint by the paper's protocol (Tab. baseline).

    mugen-eval --checkpoint PATH [--task T] [--role student|teacher] [--motions FILE ...]
               [--num-envs N] [--seed S] [--json OUT.json] [--markdown OUT.md] [--plot DIR]
               [--motion-dir DIR] [--sets seen unseen unseen_disjoint] [--max-frames N] [--name NAME]
               [--no-randomization] [--max-batch-envs N] [--physics mujoco|warp]

Each clip is tracked by N envs (default 64; the paper uses 1024), each with its own
domain-randomization draw, from frame 0 to the clip's end, no reset noise, no resets
(`mugen_rl.evaluation`); clips are stepped side by side in batches of up to
``--max-batch-envs`` envs, and a batch stops once all its envs fell or finished. Progress: a
bar on a terminal, a line every 30 s otherwise. Sets: ``seen`` are the motions the checkpoint was trained on
(``--task``'s train motions, else the checkpoint's ``motion_lib``, else its task's);
``unseen`` are ``--motions`` (LAFAN1 G1 CSVs, ``FILE.csv[START:STOP]`` for a window of one, or
MuGen motion libraries, ``.npz``), else
the task's test motions; ``unseen_disjoint`` is a task's second test set, sharing no frame
with its training motions (``g1_lafan1_ablation``). By default every set the task has.
Prints a table; ``--json``, ``--markdown`` (the paper's Tab. baseline layout) and ``--plot``
(PNG charts) write files. User errors: one line, exit 2.
"""

from __future__ import annotations

import argparse
import os
import sys

from runners.common import UserError, check_writable, run_cli

PROG = "mugen-eval"


def build_parser() -> argparse.ArgumentParser:
    from mugen_gym.env_config import PHYSICS
    from mugen_rl.evaluation import DEFAULT_NUM_ENVS, PAPER_NUM_ENVS, SET_SPLITS

    p = argparse.ArgumentParser(prog=PROG, description="Evaluate a MuGen checkpoint (SR, MJRE, MVE).")
    p.add_argument("--checkpoint", required=True, help="a model_<iter>.pt of mugen-train")
    p.add_argument("--task", help="task whose train (seen) / test (unseen) motions to use (default: the checkpoint's)")
    p.add_argument("--role", choices=["student", "teacher"], default="student", help="policy to evaluate")
    p.add_argument("--motions", nargs="+", metavar="FILE",
                   help="unseen motions: LAFAN1 G1 .csv (FILE.csv[START:STOP]: those frames) or motion library .npz")
    p.add_argument("--num-envs", type=int, default=DEFAULT_NUM_ENVS,
                   help=f"envs per clip (default {DEFAULT_NUM_ENVS}; the paper uses {PAPER_NUM_ENVS})")
    p.add_argument("--seed", type=int, default=0,
                   help="seed of the randomization draws (the first batch of clips uses it, "
                        "later ones seeds drawn from (seed, batch))")
    p.add_argument("--max-batch-envs", type=int, default=1024,
                   help="clips stepped side by side in one batch of at most this many envs (default 1024)")
    p.add_argument("--json", metavar="OUT.json", help="write the full report as JSON")
    p.add_argument("--markdown", metavar="OUT.md", help="write the paper's Tab. baseline row as Markdown")
    p.add_argument("--plot", metavar="DIR", help="write per-clip charts, a joint-error heat map, falls along "
                   "each clip, code usage (PNG)")
    p.add_argument("--motion-dir", help="folder of LAFAN1 G1 CSVs (LAFAN1 tasks; or $MUGEN_MOTION_DIR)")
    p.add_argument("--sets", nargs="+", choices=list(SET_SPLITS),
                   help="which motion sets to evaluate (default: every set the task has)")
    p.add_argument("--max-frames", type=int, help="cut clips to N frames (a quick check, not the paper's protocol)")
    p.add_argument("--name", help="model name in the Markdown row (default: algo, role, iteration)")
    p.add_argument("--no-randomization", action="store_true", help="no domain randomization (diagnostics)")
    p.add_argument("--physics", choices=list(PHYSICS),
                   help="physics backend (default: the checkpoint's): e.g. a MuJoCo-trained policy on MuJoCo Warp")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return run_cli(PROG, lambda: run(args))


def motion_sets(policy, sets: list[str] | None = None, task: str | None = None, motions: list[str] | None = None,
                motion_dir: str | None = None) -> dict[str, tuple]:
    """{"seen": (MotionLibrary, source), "unseen": ..., "unseen_disjoint": ...} of `policy` (a
    loaded checkpoint) as the module docstring says: ``--sets``, ``--task``, ``--motions`` and
    ``--motion-dir`` are `sets`, `task`, `motions`, `motion_dir` (None: the checkpoint's)."""
    from mugen_gym.motion.library import MotionLibrary
    from mugen_gym.robot import Robot
    from mugen_gym.tasks import get_task
    from mugen_rl.evaluation import SET_SPLITS, load_motion_files

    robot = Robot.default()
    cfg = policy.config
    task_name = task or cfg.get("task")
    found = get_task(task_name) if task_name else None
    motion_dir = motion_dir or cfg.get("motion_dir")
    wanted = sets or list(SET_SPLITS)
    out = {}
    if "seen" in wanted:
        if task or not cfg.get("motion_lib"):
            if found is None:
                raise UserError(f"{policy.path} names no task: pass --task T")
            out["seen"] = (found.build_library(robot, motion_dir=motion_dir, split="train"),
                           f"task {found.name} train motions")
        else:
            path = cfg["motion_lib"]
            if not os.path.isfile(path):
                raise UserError(f"the checkpoint was trained on the motion library {path}, which is not there; "
                                f"pass --task T to evaluate on a task's train motions")
            out["seen"] = (MotionLibrary.load(path), f"training motion library {path}")
    if "unseen" in wanted:
        if motions:
            out["unseen"] = (load_motion_files(motions, robot), "files " + ", ".join(motions))
        elif found is not None and found.test_motions:
            out["unseen"] = (found.build_library(robot, motion_dir=motion_dir, split="test"),
                             f"task {found.name} test motions")
        elif sets == ["unseen"]:
            raise UserError(f"no unseen motions: task {task_name!r} has no test motions; pass --motions FILE ...")
    if "unseen_disjoint" in wanted:
        if found is not None and found.disjoint_motions:
            out["unseen_disjoint"] = (found.build_library(robot, motion_dir=motion_dir, split="disjoint"),
                                      f"task {found.name} disjoint test motions")
        elif sets and "unseen_disjoint" in sets:
            raise UserError(f"task {task_name!r} has no disjoint test set (unseen_disjoint)")
    return out


def run(args: argparse.Namespace) -> int:
    if args.num_envs < 1:
        raise UserError(f"--num-envs must be positive, got {args.num_envs}")
    for flag, path in (("--json", args.json), ("--markdown", args.markdown), ("--plot", args.plot)):
        if path:
            check_writable(path if flag == "--plot" else os.path.dirname(os.path.abspath(path)), flag)
    if args.max_batch_envs < 1:
        raise UserError(f"--max-batch-envs must be positive, got {args.max_batch_envs}")
    if args.max_frames is not None and args.max_frames < 2:
        raise UserError(f"--max-frames must be at least 2, got {args.max_frames}")
    from rich.console import Console

    from mugen_rl.checkpoints import load_policy
    from mugen_rl.evaluation import evaluate
    from mugen_rl.plots import plot_report
    from mugen_rl.reports import markdown_table, rich_table, write_json
    from runners.progress import progress

    policy = load_policy(args.checkpoint, args.role)
    sets = motion_sets(policy, args.sets, args.task, args.motions, args.motion_dir)
    console = Console()
    if not console.is_terminal:
        console = Console(width=120)  # logs: room for clip names
    total = sum(min(int(n), args.max_frames or int(n)) - 1 for lib, _ in sets.values() for n in lib.clip_length)
    clips = sum(lib.num_clips for lib, _ in sets.values())
    print(f"{PROG}: {policy.role} of {args.checkpoint}: {clips} clips, {args.num_envs} envs each, "
          f"{total} control steps", file=sys.stderr, flush=True)
    with progress(PROG, total, "control steps") as on_step:
        report = evaluate(policy, sets, args.num_envs, args.seed, args.max_frames, not args.no_randomization,
                          on_step, args.max_batch_envs, physics=args.physics)
    console.print(rich_table(report))
    for key in sets:
        if report[key]["nonfinite_envs"]:
            print(f"{PROG}: warning: the policy gave non-finite (NaN / inf) actions in {report[key]['nonfinite_envs']} "
                  f"envs of the {key} set; they count as failed", file=sys.stderr)
    if args.json:
        write_json(report, args.json)
        print(f"{PROG}: wrote {args.json}")
    if args.markdown:
        name = args.name or f"{policy.config.get('algo')} {policy.role} (it {policy.iteration})"
        os.makedirs(os.path.dirname(os.path.abspath(args.markdown)), exist_ok=True)
        with open(args.markdown, "w") as f:
            f.write(markdown_table(report, name))
        print(f"{PROG}: wrote {args.markdown}")
    if args.plot:
        for path in plot_report(report, args.plot):
            print(f"{PROG}: wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
