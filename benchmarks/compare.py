"""Sample efficiency: MuGen against its baselines at the same env-step budget.

Trains each algorithm (``--algos mugen ppo [mlp vae]``) on the same task for each seed with
the SAME number of env steps (``--env-steps``, turned into iterations per algorithm from its
``num_envs x num_steps_per_env``; MuGen's first iteration also fills its replay buffer up to
the longest clip, which is counted), one training at a time, through ``mugen-train``; then
evaluates each final checkpoint with ``mugen-eval``'s protocol and prints one table (SR /
MJRE / MVE on seen and unseen motions, env steps, iterations, training wall time). Writes
``compare.md``, ``compare.json`` and ``curves.png`` (training-time episode length, survival,
MJRE and tracking reward against env steps, from each run's TensorBoard events) to ``--out``.

    python benchmarks/compare.py --algos mugen ppo --env-steps 300000 --seeds 1 2
    python benchmarks/compare.py --algos mugen ppo mlp vae --dry-run     # the plan only
    python benchmarks/compare.py --tiny                                  # tiny end-to-end check

MuGen's schedule milestones are scaled to the iterations the budget gives (the default
config's milestones are for its ``max_iterations``) so that every stage, the student's
distillation included, happens within the budget; ``--no-scale-schedule`` keeps them.
The training-time curves come from each run's acting policy (MuGen: teacher until the
hand-over, stochastic PPO actor); the table evaluates the deployable policies (MuGen's
student, PPO's deterministic actor), both on the student observation.
"""

from __future__ import annotations

import argparse
import contextlib
import datetime
import json
import math
import os
import sys
import time

from runners.progress import progress

ALGOS = ("mugen", "mlp", "vae", "ppo")
MUGEN_FAMILY = ("mugen", "mlp", "vae")
#: --tiny: networks and clips small enough for an iteration well under a second
TINY = {
    "num_steps_per_env": 8, "buffer_steps": 64, "save_interval": 100,
    "policy": {"emb_dim": 16, "encoder_hidden": [32], "decoder_hidden": [32, 32], "code_dim": 8, "num_codes": 16},
    "world_model": {"hidden": [32, 32]},
    "prior": {"hidden": [32]},
    "algorithm": {"wm_horizon": 4, "teacher_horizon": 4, "student_horizon": 4, "wm_batch_size": 8,
                  "teacher_batch_size": 8, "student_batch_size": 8, "prior_batch_size": 16, "num_wm_updates": 1,
                  "num_teacher_updates": 1, "num_student_updates": 1, "num_prior_updates": 1, "init_samples": 64,
                  "compile": False},
    "env": {"compile": False},
    "ppo": {"algorithm": {"num_learning_epochs": 1, "num_mini_batches": 2}, "actor": {"hidden_dims": [32, 32]},
            "critic": {"hidden_dims": [32, 32]}},
}
TINY_NUM_ENVS, TINY_ITERATIONS, TINY_EVAL_ENVS, TINY_EVAL_FRAMES = 4, 2, 2, 10
#: training-time curves: (TensorBoard tag, panel title)
CURVE_TAGS = [("Training/mean_episode_length", "mean episode length (steps)"),
              ("Episode/survival", "survival rate of ended episodes"),
              ("Episode/mjre", "MJRE (rad) of ended episodes"),
              ("Training/mean_reward", "mean episode tracking reward")]


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="compare.py", description=__doc__.split("\n\n")[0])
    p.add_argument("--task", default="g1_walk")
    p.add_argument("--algos", nargs="+", choices=ALGOS, default=["mugen", "ppo"])
    p.add_argument("--env-steps", type=int,
                   help="env steps per run (default: what MuGen's config collects in its max_iterations)")
    p.add_argument("--seeds", nargs="+", type=int, default=[1])
    p.add_argument("--num-envs", type=int, help="training envs for every algorithm (default: the config's)")
    p.add_argument("--config", nargs="+", default=[], metavar="[ALGO=]FILE",
                   help="JSON config overrides (as mugen-train --config) for all algorithms or ALGO=FILE for one")
    p.add_argument("--motion-lib", help="train on this MotionLibrary .npz (as mugen-train --motion-lib)")
    p.add_argument("--motion-dir", help="folder of LAFAN1 G1 CSVs (LAFAN1 tasks)")
    p.add_argument("--eval-num-envs", type=int,
                   help=f"mugen-eval --num-envs (default 16; --tiny: {TINY_EVAL_ENVS})")
    p.add_argument("--eval-max-frames", type=int, help="mugen-eval --max-frames (cut clips; a quick check)")
    p.add_argument("--eval-sets", nargs="+", choices=["seen", "unseen"], default=["seen", "unseen"])
    p.add_argument("--unseen-motions", nargs="+", metavar="FILE", help="mugen-eval --motions (default: task test set)")
    p.add_argument("--eval-seed", type=int, default=0)
    p.add_argument("--no-scale-schedule", action="store_true", help="keep MuGen's milestones as configured")
    p.add_argument("--out", help="output folder (default runs/compare/<task>/<time>)")
    p.add_argument("--device", choices=["cpu", "cuda"])
    p.add_argument("--tiny", action="store_true",
                   help=f"tiny networks, {TINY_NUM_ENVS} envs, {TINY_ITERATIONS} iterations' budget, "
                        f"{TINY_EVAL_ENVS} eval envs x {TINY_EVAL_FRAMES} frames: checks the script end to end")
    p.add_argument("--dry-run", action="store_true", help="print the plan (iterations per algorithm) and exit")
    return p


# ---------------------------------------------------------------------- planning
def _read_json(path: str) -> dict:
    with open(path) as f:
        return json.load(f)


def config_files(specs: list[str]) -> dict[str | None, list[dict]]:
    """``FILE`` (all algorithms, key None) or ``ALGO=FILE`` -> override dicts."""
    out: dict[str | None, list[dict]] = {}
    for spec in specs:
        algo, sep, path = spec.partition("=")
        if not sep:
            algo, path = None, spec
        elif algo not in ALGOS:
            raise SystemExit(f"compare.py: error: --config {spec}: unknown algo {algo!r}")
        out.setdefault(algo, []).append(_read_json(path))
    return out


def scaled_milestones(milestones, iterations: int, planned: int) -> list[int]:
    """Milestones of a `planned`-iteration schedule scaled to `iterations` (valid: ms1 <= ms2 < ms3)."""
    f = iterations / max(planned, 1)
    m1 = int(math.floor(milestones[0] * f))
    m2 = max(m1, int(round(milestones[1] * f)))
    m3 = max(m2 + 1, int(round(milestones[2] * f)))
    return [m1, m2, m3]


def plan(args) -> tuple[int, list[dict]]:
    """(env-step budget, one entry per algorithm: the override dict for mugen-train --config,
    iterations, the env steps they collect)."""
    from mugen_rl.config import deep_merge, env_steps_of, iterations_for_env_steps, resolve_config

    files = config_files(args.config)
    top = {}
    if args.num_envs or args.tiny:
        top["num_envs"] = args.num_envs or TINY_NUM_ENVS
    budget = args.env_steps
    if budget is None:  # MuGen's own budget: its config's max_iterations
        base = resolve_config(args.task, TINY if args.tiny else {}, *files.get(None, []), *files.get("mugen", []),
                              top, {"algo": "mugen"})
        budget = env_steps_of(base, TINY_ITERATIONS if args.tiny else base["max_iterations"])
    entries = []
    for algo in args.algos:
        overrides = {}
        for o in (TINY if args.tiny else {}, *files.get(None, []), *files.get(algo, []), top):
            overrides = deep_merge_loose(overrides, o)
        cfg = resolve_config(args.task, overrides, {"algo": algo})
        iterations = iterations_for_env_steps(cfg, budget)
        if algo in MUGEN_FAMILY and not args.no_scale_schedule:
            ms = scaled_milestones(cfg["schedule"]["milestones"], iterations, cfg["max_iterations"])
            overrides = deep_merge_loose(overrides, {"schedule": {"milestones": ms}})
            cfg = deep_merge(cfg, {"schedule": {"milestones": ms}})
        entries.append({"algo": algo, "overrides": overrides, "iterations": iterations,
                        "env_steps": env_steps_of(cfg, iterations), "num_envs": cfg["num_envs"],
                        "num_steps_per_env": cfg["num_steps_per_env"],
                        "milestones": cfg["schedule"]["milestones"] if algo in MUGEN_FAMILY else None})
    return budget, entries


def deep_merge_loose(base: dict, override: dict) -> dict:
    """Nested merge without key checks (mugen-train checks the result against the defaults)."""
    out = dict(base)
    for k, v in override.items():
        out[k] = deep_merge_loose(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


# ---------------------------------------------------------------------- running
def train_one(args, entry: dict, seed: int, out: str) -> dict:
    """mugen-train in this process (stdout to a log file); the run's directory and timings."""
    from runners import train

    name = f"{entry['algo']}_seed{seed}"
    os.makedirs(os.path.join(out, "configs"), exist_ok=True)
    os.makedirs(os.path.join(out, "logs"), exist_ok=True)
    cfg_path = os.path.join(out, "configs", f"{entry['algo']}.json")
    with open(cfg_path, "w") as f:
        json.dump(entry["overrides"], f, indent=2)
    log_root = os.path.join(out, "runs", name)
    argv = ["--task", args.task, "--algo", entry["algo"], "--config", cfg_path, "--seed", str(seed),
            "--max-iterations", str(entry["iterations"]), "--log-dir", log_root, "--run-name", name]
    for flag, value in (("--motion-lib", args.motion_lib), ("--motion-dir", args.motion_dir),
                        ("--device", args.device)):
        if value:
            argv += [flag, value]
    log_path = os.path.join(out, "logs", f"{name}.log")
    print(f"compare: training {name}: {entry['iterations']} iterations, {entry['env_steps']} env steps "
          f"(log {log_path})", flush=True)
    t0 = time.perf_counter()
    with open(log_path, "w") as log, contextlib.redirect_stdout(log), contextlib.redirect_stderr(log):
        rc = train.main(argv)
    wall = time.perf_counter() - t0
    if rc != 0:
        with open(log_path) as f:
            tail = f.read()[-2000:]
        raise SystemExit(f"compare.py: error: mugen-train {name} exited with {rc}:\n{tail}")
    checkpoint = train.find_latest_checkpoint(log_root, args.task)
    return {"algo": entry["algo"], "seed": seed, "run_dir": os.path.dirname(checkpoint), "checkpoint": checkpoint,
            "train_wall_s": wall, "iterations": entry["iterations"], "planned_env_steps": entry["env_steps"]}


def collected_env_steps(run: dict) -> int:
    """Env steps the run actually collected: MuGen counts them; rsl-rl's are iterations x N x S."""
    import torch

    from mugen_rl.config import env_steps_per_iteration

    ckpt = torch.load(run["checkpoint"], map_location="cpu", weights_only=True)
    if "env_steps" in ckpt:
        return int(ckpt["env_steps"])
    with open(os.path.join(run["run_dir"], "config.json")) as f:
        cfg = json.load(f)
    return (int(ckpt["iter"]) + 1) * env_steps_per_iteration(cfg)


def evaluate_one(args, run: dict, out: str) -> dict:
    """mugen-eval's protocol on the run's final checkpoint; its JSON report."""
    from runners import eval as mugen_eval

    name = f"{run['algo']}_seed{run['seed']}"
    os.makedirs(os.path.join(out, "eval"), exist_ok=True)
    path = os.path.join(out, "eval", f"{name}.json")
    num_envs = eval_num_envs(args)
    max_frames = args.eval_max_frames or (TINY_EVAL_FRAMES if args.tiny else None)
    argv = ["--checkpoint", run["checkpoint"], "--num-envs", str(num_envs), "--seed", str(args.eval_seed),
            "--json", path, "--sets", *args.eval_sets]
    if max_frames:
        argv += ["--max-frames", str(max_frames)]
    if args.unseen_motions:
        argv += ["--motions", *args.unseen_motions]
    if args.motion_dir:
        argv += ["--motion-dir", args.motion_dir]
    print(f"compare: evaluating {name} ({num_envs} envs per clip)", flush=True)
    with open(os.path.join(out, "logs", f"{name}.eval.log"), "w") as log, contextlib.redirect_stdout(log), \
            contextlib.redirect_stderr(log):
        rc = mugen_eval.main(argv)
    if rc != 0:
        raise SystemExit(f"compare.py: error: mugen-eval of {name} exited with {rc}")
    with open(path) as f:
        return json.load(f)


def eval_num_envs(args) -> int:
    return args.eval_num_envs or (TINY_EVAL_ENVS if args.tiny else 16)


# ---------------------------------------------------------------------- output
# "alive_fraction": the mean fraction of a clip the envs stayed up (mugen-eval's "time up")
METRICS = [(s, m) for s in ("seen", "unseen") for m in ("SR", "MJRE", "MVE", "alive_fraction")]
LABELS = {"alive_fraction": "time up"}


def row_of(run: dict, report: dict) -> dict:
    row = {"algo": run["algo"], "seed": run["seed"], "iterations": run["iterations"], "env_steps": run["env_steps"],
           "train_wall_s": run["train_wall_s"]}
    for s, m in METRICS:
        v = (report.get(s) or {}).get(m)
        row[f"{m}_{s}"] = math.nan if v is None else float(v)
    return row


def mean_rows(rows: list[dict]) -> list[dict]:
    """One row per algorithm: the mean over its seeds (NaN-aware)."""
    out = []
    for algo in dict.fromkeys(r["algo"] for r in rows):
        group = [r for r in rows if r["algo"] == algo]
        row = {"algo": algo, "seed": "mean", "iterations": group[0]["iterations"]}
        for k in ("env_steps", "train_wall_s", *(f"{m}_{s}" for s, m in METRICS)):
            vals = [r[k] for r in group if not (isinstance(r[k], float) and math.isnan(r[k]))]
            row[k] = sum(vals) / len(vals) if vals else math.nan
        out.append(row)
    return out


def _f(v, digits=4) -> str:
    if isinstance(v, float) and math.isnan(v):
        return "-"
    return f"{v:.{digits}f}" if isinstance(v, float) else str(v)


def markdown(rows: list[dict]) -> str:
    head = ["algo", "seed", "iterations", "env steps", "train time (s)"]
    head += [f"{LABELS.get(m, m)} {s}" for s, m in METRICS]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        cells = [r["algo"], str(r["seed"]), str(r["iterations"]), f"{r['env_steps']:.0f}", f"{r['train_wall_s']:.1f}"]
        cells += [_f(r[f"{m}_{s}"], 4 if m in ("MJRE", "MVE") else 3) for s, m in METRICS]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def curves_of(run: dict) -> dict[str, tuple[list[float], list[float]]]:
    """tag -> (env steps, values) of a run's training-time curves (TensorBoard events)."""
    from mugen_rl.config import env_steps_per_iteration
    from mugen_rl.ppo import read_scalars

    scalars = read_scalars(run["run_dir"])
    if "Performance/total_env_steps" in scalars:  # MuGen logs its count
        at = dict(zip(*scalars["Performance/total_env_steps"]))
        x_of = lambda step: at.get(step, math.nan)  # noqa: E731
    else:  # rsl-rl: step it has collected (it + 1) x N x S
        with open(os.path.join(run["run_dir"], "config.json")) as f:
            per = env_steps_per_iteration(json.load(f))
        x_of = lambda step: float((step + 1) * per)  # noqa: E731
    return {tag: ([x_of(s) for s in scalars[tag][0]], scalars[tag][1]) for tag, _ in CURVE_TAGS if tag in scalars}


def plot_curves(runs: list[dict], path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    colors = {"mugen": "tab:blue", "mlp": "tab:green", "vae": "tab:purple", "ppo": "tab:red"}
    fig, axes = plt.subplots(1, len(CURVE_TAGS), figsize=(5 * len(CURVE_TAGS), 4))
    for run in runs:
        curves = curves_of(run)
        for ax, (tag, _) in zip(axes, CURVE_TAGS):
            if tag in curves:
                x, y = curves[tag]
                ax.plot(x, y, color=colors.get(run["algo"]), marker=".", markersize=3, alpha=0.8,
                        label=f"{run['algo']} seed {run['seed']}")
    for ax, (_, title) in zip(axes, CURVE_TAGS):
        ax.set_title(title, fontsize=10)
        ax.set_xlabel("env steps")
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7)
        else:
            ax.text(0.5, 0.5, "no episode ended yet", ha="center", va="center", transform=ax.transAxes)
    fig.suptitle("training-time episodes of the acting policy vs env steps", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.env_steps is not None and args.env_steps < 1:
        raise SystemExit("compare.py: error: --env-steps must be positive")
    budget, entries = plan(args)
    print(f"compare: task {args.task}, seeds {args.seeds}, budget {budget} env steps"
          + ("" if args.env_steps else f" (MuGen's {TINY_ITERATIONS if args.tiny else 'max_iterations'} iterations)"))
    for e in entries:
        ms = f", milestones {e['milestones']}" if e["milestones"] else ""
        print(f"  {e['algo']:<6} {e['num_envs']} envs x {e['num_steps_per_env']} steps: {e['iterations']} iterations "
              f"= {e['env_steps']} env steps{ms}")
    if args.dry_run:
        return 0
    out = args.out or os.path.join("runs", "compare", args.task, datetime.datetime.now().strftime("%Y-%m-%d_%H-%M-%S"))
    os.makedirs(out, exist_ok=True)
    runs, rows = [], []
    with progress("compare", 2 * len(args.seeds) * len(entries), "jobs") as advance:
        for seed in args.seeds:  # sequential: never two trainings at once
            for e in entries:
                advance(0, f"training {e['algo']}_seed{seed}")
                run = train_one(args, e, seed, out)
                run["env_steps"] = collected_env_steps(run)
                advance(1, f"evaluating {e['algo']}_seed{seed}")
                rows.append(row_of(run, evaluate_one(args, run, out)))
                runs.append(run)
                advance(1)
    table = rows + (mean_rows(rows) if len(args.seeds) > 1 else [])
    text = markdown(table)
    print()
    print(text, end="")
    with open(os.path.join(out, "compare.md"), "w") as f:
        f.write(f"Task {args.task}, budget {budget} env steps, seeds {args.seeds}; "
                f"eval: mugen-eval protocol, {eval_num_envs(args)} envs per clip"
                f"{', clips cut' if args.eval_max_frames or args.tiny else ''}.\n\n{text}")
    with open(os.path.join(out, "compare.json"), "w") as f:
        json.dump({"task": args.task, "seeds": args.seeds, "plan": entries, "runs": runs,
                   "rows": [{k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in r.items()}
                            for r in table]}, f, indent=2)
    plot_curves(runs, os.path.join(out, "curves.png"))
    print(f"compare: wrote {os.path.join(out, 'compare.md')}, compare.json and curves.png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
