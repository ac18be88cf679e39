"""The paper's Tab. baseline on LAFAN1 (Tab. dataset2): our checkpoints beside the paper's rows.

    python benchmarks/paper_table.py --motion-dir DIR [--rows NAME=CKPT[:ROLE] ...] [--seeds 0 1]
                                     [--num-envs 64] [--out DIR] [--max-frames N]

Every row is evaluated by ``mugen-eval``'s protocol (`mugen_rl.evaluation`: each clip from frame
0 to its end, ``--num-envs`` envs per clip with their own Tab. domain draw; the paper uses 1024)
on the task's three sets: ``seen`` (the training segments), ``unseen`` (the paper's test
segments, which overlap the training ones) and ``unseen_disjoint`` (subjects never trained on,
`mugen_gym.tasks`), once per ``--seeds`` seed. A cell is the mean over the seeds, with the
range (min-max) when there are several. By default the rows are `ROWS`: the checkpoints
shipped under ``models/g1_lafan1_ablation/``; a row whose file is absent is listed as "not
trained" with the command that makes it. Writes ``paper_table.md`` and ``paper_table.json``
(every per-seed report, per clip) to ``--out`` (default ``runs/paper_table/<time>``).
"""

from __future__ import annotations

import argparse
import datetime
import math
import os
import sys
from dataclasses import dataclass

TASK = "g1_lafan1_ablation"
MODELS = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "models", TASK)
SETS = ("seen", "unseen", "unseen_disjoint")
METRICS = ("SR", "MJRE", "MVE")


@dataclass(frozen=True)
class Row:
    name: str
    checkpoint: str
    role: str = "student"
    #: the paper's Tab. baseline numbers: SR, MJRE, MVE seen, then unseen (None: not in the paper)
    paper: tuple[float, ...] | None = None
    command: str = ""


_TRAIN = f"mugen-train --task {TASK} --motion-dir DIR"
_ESTIMATOR = f"{_TRAIN} --set 'policy.student_estimator_hidden=[256,256]' --set algorithm.student_decoder_init=teacher"
#: Tab. baseline's rows (App. "Ablation Baselines"), then the teacher, rsl-rl's PPO and our
#: state-estimating student beyond the paper
ROWS = (
    Row("MLP w/o history", "mlp_hs0.pt", paper=(0.9082, 0.0759, 0.3581, 0.6070, 0.0996, 0.4832),
        command=f"{_TRAIN} --algo mlp --student-history 0"),
    Row("VAE w/o history", "vae_hs0.pt", paper=(0.6490, 0.0842, 0.3519, 0.5151, 0.1094, 0.4359),
        command=f"{_TRAIN} --algo vae --student-history 0"),
    Row("VQ w/o history", "mugen_hs0.pt", paper=(0.8072, 0.0977, 0.4303, 0.7279, 0.1108, 0.4686),
        command=f"{_TRAIN} --student-history 0 --teacher-from <MuGen run>/model_500.pt"),
    Row("MuGen", "mugen.pt", paper=(0.8820, 0.0791, 0.3404, 0.9535, 0.0927, 0.3652), command=_TRAIN),
    Row("MuGen teacher (privileged obs., not deployable)", "mugen.pt", role="teacher", command=_TRAIN),
    Row("PPO (rsl-rl, same env steps, beyond the paper)", "ppo/model.pt",
        command=f"{_TRAIN} --algo ppo --num-envs 256 --max-iterations 351"),
    Row("PPO (rsl-rl, same minutes, beyond the paper)", "ppo_wall/model.pt",
        command=f"{_TRAIN} --algo ppo --num-envs 256 --max-iterations 3936"),
    Row("MuGen + state estimator (beyond the paper)", "mugen_estimator.pt",
        command=_ESTIMATOR),
    Row("MuGen + state estimator: its teacher (privileged obs.)", "mugen_estimator.pt", role="teacher",
        command=_ESTIMATOR),
)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="paper_table.py", description=__doc__.split("\n\n")[0])
    p.add_argument("--motion-dir", help="folder of LAFAN1 G1 CSVs (or $MUGEN_MOTION_DIR)")
    p.add_argument("--rows", nargs="+", metavar="NAME=CKPT[:ROLE]",
                   help="rows to evaluate instead of the shipped ones; NAME picks the paper's numbers if it "
                        "is one of its rows")
    p.add_argument("--seeds", nargs="+", type=int, default=[0, 1], help="evaluation seeds (default 0 1)")
    p.add_argument("--num-envs", type=int, default=64, help="envs per clip (default 64; the paper uses 1024)")
    p.add_argument("--max-frames", type=int, help="cut clips to N frames (a quick check, not the protocol)")
    p.add_argument("--out", help="output folder (default runs/paper_table/<time>)")
    return p


def parse_rows(specs: list[str] | None) -> list[Row]:
    """`ROWS` with their shipped paths, or ``NAME=CKPT[:ROLE]`` specs (paper numbers by NAME)."""
    if not specs:
        return [Row(r.name, os.path.join(MODELS, r.checkpoint), r.role, r.paper, r.command) for r in ROWS]
    known = {r.name: r for r in ROWS}
    rows = []
    for spec in specs:
        name, sep, path = spec.partition("=")
        if not sep or not name or not path:
            raise SystemExit(f"paper_table.py: error: --rows {spec!r}: expected NAME=CKPT[:ROLE]")
        role = "student"
        if path.rsplit(":", 1)[-1] in ("student", "teacher"):
            path, role = path.rsplit(":", 1)
        if not os.path.isfile(path):
            raise SystemExit(f"paper_table.py: error: --rows {spec!r}: checkpoint not found: {path}")
        base = known.get(name)
        rows.append(Row(name, path, role, base.paper if base else None, base.command if base else ""))
    return rows


def evaluate_row(row: Row, args) -> list[dict]:
    """One `mugen_rl.evaluation.evaluate` report per seed, on the task's three sets."""
    from mugen_rl.checkpoints import load_policy
    from mugen_rl.evaluation import evaluate
    from runners.eval import motion_sets

    policy = load_policy(row.checkpoint, row.role)
    sets = motion_sets(policy, list(SETS), TASK, motion_dir=args.motion_dir)
    return [evaluate(policy, sets, args.num_envs, seed, args.max_frames) for seed in args.seeds]


def cell(values: list[float], digits: int) -> str:
    """Mean over seeds, and the range (min-max) when there are several; '-' when undefined."""
    vals = [v for v in values if v is not None and math.isfinite(v)]
    if not vals:
        return "-"
    mean = sum(vals) / len(vals)
    if len(vals) == 1:
        return f"{mean:.{digits}f}"
    return f"{mean:.{digits}f} ({min(vals):.{digits}f}-{max(vals):.{digits}f})"


def heading_mve_table(rows: list[Row], reports: dict[str, list[dict] | None]) -> list[str]:
    """Our rows' MVE with each root velocity in its own heading frame (`mugen_rl.evaluation`'s
    MVE_heading), the gait's velocity error without the heading drift the protocol's MVE
    charges; no rows when no report has it (reports from before it was measured)."""
    got = [(row, reports.get(f"{row.name} [{row.role}]")) for row in rows]
    got = [(row, r) for row, r in got if r and any("MVE_heading" in (x.get(s) or {}) for x in r for s in SETS)]
    if not got:
        return []
    lines = ["", "MVE (m/s) in each root's own heading frame (not in the paper; the paper's MVE definition, "
                 "\"the average deviation of root velocity from the reference\", fits either):", "",
             "| Model | " + " | ".join(f"MVE heading {s.replace('_', ' ')}" for s in SETS) + " |",
             "|---|" + "---|" * len(SETS)]
    for row, r in got:
        cells = [cell([(x.get(s) or {}).get("MVE_heading") for x in r], 4) for s in SETS]
        lines.append(f"| {row.name} ({row.role}) | " + " | ".join(cells) + " |")
    return lines


def markdown(rows: list[Row], reports: dict[str, list[dict] | None], args) -> str:
    cols = [f"{m} {s.replace('_', ' ')}" for s in SETS for m in METRICS]
    lines = ["| Model | source | " + " | ".join(cols) + " |", "|---|---|" + "---|" * len(cols)]
    for row in rows:
        key = f"{row.name} [{row.role}]"
        if row.paper:
            lines.append(f"| {row.name} | paper (Isaac Gym, 1024 envs) | "
                         + " | ".join(f"{v:.4f}" for v in row.paper) + " | - | - | - |")
        got = reports.get(key)
        if got is None:
            lines.append(f"| {row.name} | ours: not trained (`{row.command}`) |" + " - |" * len(cols))
            continue
        cells = [cell([(r.get(s) or {}).get(m) for r in got], 3 if m == "SR" else 4) for s in SETS for m in METRICS]
        lines.append(f"| {row.name} | ours ({os.path.basename(row.checkpoint)}, {row.role}) | " + " | ".join(cells)
                     + " |")
    lines += heading_mve_table(rows, reports)
    lines += ["", f"Ours: `python benchmarks/paper_table.py --num-envs {args.num_envs} --seeds "
                  f"{' '.join(map(str, args.seeds))}`"
              + (f" --max-frames {args.max_frames} (clips cut: not the paper's protocol)" if args.max_frames else "")
              + f"; MuJoCo, {args.num_envs} envs per clip (paper: 1024), Tab. domain randomization, every clip "
                "from frame 0 to its end; mean over the evaluation seeds (range). SR: envs that finish without "
                "falling; MJRE (rad), MVE (m/s) over successful rollouts. \"unseen\" is the paper's test set "
                "(two of its segments lie inside a training segment); \"unseen disjoint\" holds 3 subjects "
                "never trained on."]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.num_envs < 1:
        raise SystemExit(f"paper_table.py: error: --num-envs must be positive, got {args.num_envs}")
    from mugen_rl.reports import write_json

    rows = parse_rows(args.rows)
    out = args.out or os.path.join("runs", "paper_table", datetime.datetime.now().strftime("%Y-%m-%d_%H-%M-%S"))
    os.makedirs(out, exist_ok=True)
    reports: dict[str, list[dict] | None] = {}
    for row in rows:
        key = f"{row.name} [{row.role}]"
        if not os.path.isfile(row.checkpoint):
            print(f"paper_table: {key}: {row.checkpoint} absent, not trained", flush=True)
            reports[key] = None
            continue
        print(f"paper_table: evaluating {key} ({row.checkpoint}), seeds {args.seeds}", flush=True)
        reports[key] = evaluate_row(row, args)
    text = markdown(rows, reports, args)
    with open(os.path.join(out, "paper_table.md"), "w") as f:
        f.write(text)
    write_json({"rows": [{"name": r.name, "checkpoint": r.checkpoint, "role": r.role, "paper": r.paper,
                          "command": r.command, "reports": reports[f"{r.name} [{r.role}]"]} for r in rows],
                "seeds": args.seeds, "num_envs_per_clip": args.num_envs, "max_frames": args.max_frames},
               os.path.join(out, "paper_table.json"))
    print(text)
    print(f"paper_table: wrote {out}/paper_table.md and paper_table.json")
    return 0


if __name__ == "__main__":
    sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    sys.exit(main())
