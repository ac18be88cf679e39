"""Charts (matplotlib, Agg): a run's training curves (``curves.png``) and an evaluation
report's per-clip bars, joint-error heat map and code usage."""

from __future__ import annotations

import math
import os

import numpy as np

from mugen_gym.files import atomic_path
from mugen_gym.robot import JOINT_NAMES
from mugen_rl.reports import report_sets

MUGEN_PANELS = [("losses", ["loss/world_model", "loss/teacher", "loss/student"], True),
                ("teacher / student terms", ["loss/teacher_rec", "loss/student_bc"], True),
                ("survival rate", ["SR"], False), ("MJRE (rad) / MVE (m/s)", ["MJRE", "MVE"], False),
                ("world model error at l_W (W_W-weighted)", ["wm_error"], True),
                ("teacher probability", ["teacher_prob"], False),
                ("mean episode length (steps)", ["episode_length"], False),
                ("codebook perplexity", ["perplexity"], False)]


def plot_history(history: dict[str, list[float]], path: str, panels=None) -> None:
    """curves.png from the in-memory history (written atomically): 8 panels (default
    `MUGEN_PANELS`) of ``history[key]`` against ``history["iteration"]``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    it = history.get("iteration", [])
    panels = MUGEN_PANELS if panels is None else panels
    fig, axes = plt.subplots(2, 4, figsize=(18, 7), sharex=True)
    for ax, (title, keys, log) in zip(axes.flat, panels):
        for k in keys:
            y = np.asarray(history.get(k, []), dtype=float)
            if len(y) == len(it) and np.isfinite(y).any():
                ax.plot(it, y, label=k, marker=".", markersize=3)
                if log and (y[np.isfinite(y)] > 0).all():
                    ax.set_yscale("log")
        ax.set_title(title)
        ax.set_xlabel("iteration")
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=8)
        ax.grid(alpha=0.3)
    fig.tight_layout()
    try:
        with atomic_path(path) as tmp:
            fig.savefig(tmp, dpi=80, format="png")
    finally:
        plt.close(fig)


def plot_report(report: dict, out_dir: str) -> list[str]:
    """PNGs: per-clip SR / MJRE bars, a clip x joint error heat map, where the envs fell along
    each clip, code usage (VQ)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    os.makedirs(out_dir, exist_ok=True)
    rows = [(key, c) for key in report_sets(report) for c in report[key]["clips"]]
    labels = [f"{c['name']} ({key})" for key, c in rows]
    palette = {"seen": "tab:blue", "unseen": "tab:orange", "unseen_disjoint": "tab:green"}
    colors = [palette[key] for key, _ in rows]
    paths = []

    def nan(v):
        return math.nan if v is None else v

    fig, axes = plt.subplots(1, 2, figsize=(12, 0.35 * len(rows) + 1.5), squeeze=False)
    y = np.arange(len(rows))
    for ax, key, title in ((axes[0, 0], "SR", "survival rate"), (axes[0, 1], "MJRE", "MJRE (rad), successful envs")):
        ax.barh(y, [nan(c[key]) for _, c in rows], color=colors)
        ax.set_yticks(y, labels, fontsize=7)
        ax.invert_yaxis()
        ax.set_title(title)
        ax.grid(axis="x", alpha=0.3)
    axes[0, 0].set_xlim(0, 1)
    fig.tight_layout()
    paths.append(os.path.join(out_dir, "sr_mjre.png"))
    fig.savefig(paths[-1], dpi=90)
    plt.close(fig)

    err = np.array([[nan(v) for v in c["joint_mae"]] for _, c in rows], dtype=float)
    fig, ax = plt.subplots(figsize=(12, 0.3 * len(rows) + 3))
    im = ax.imshow(err, aspect="auto", cmap="magma")
    ax.set_xticks(range(len(JOINT_NAMES)), [j.replace("_joint", "") for j in JOINT_NAMES], rotation=70, fontsize=7)
    ax.set_yticks(range(len(rows)), labels, fontsize=7)
    ax.set_title("mean |joint angle error| (rad), successful envs")
    fig.colorbar(im, ax=ax)
    fig.tight_layout()
    paths.append(os.path.join(out_dir, "joint_error_heatmap.png"))
    fig.savefig(paths[-1], dpi=90)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(12, 0.35 * len(rows) + 1.5))
    for i, (_, c) in enumerate(rows):  # where along each clip its envs fell (reports before fall_frames: none)
        ax.hlines(i, 0, c["frames"], color="lightgray", lw=3)
        falls = c.get("fall_frames") or []
        ax.plot(falls, [i] * len(falls), "|", color=colors[i], ms=10, mew=1.5)
    ax.set_yticks(y, [f"{lab}: {len(c.get('fall_frames') or [])} of {c['num_envs']}" for lab, (_, c) in
                      zip(labels, rows)], fontsize=7)
    ax.invert_yaxis()
    ax.set_xlabel("frame")
    ax.set_title("falls along each clip (a tick per env, at the frame it fell; grey: the clip)")
    ax.grid(axis="x", alpha=0.3)
    fig.tight_layout()
    paths.append(os.path.join(out_dir, "falls.png"))
    fig.savefig(paths[-1], dpi=90)
    plt.close(fig)

    k = report["model"].get("num_codes")
    usage = [c.get("code_usage") for _, c in rows]
    if k and any(u is not None for u in usage):
        mat = np.zeros((len(rows), k))
        for i, u in enumerate(usage):
            for code, count in (u or {}).items():
                mat[i, int(code)] = count
        frac = mat / np.maximum(mat.sum(1, keepdims=True), 1)
        fig, (top, bottom) = plt.subplots(2, 1, figsize=(12, 0.3 * len(rows) + 4),
                                          gridspec_kw={"height_ratios": [1, max(1, len(rows) / 4)]}, sharex=True)
        top.bar(np.arange(k), mat.sum(0), width=1.0, color="tab:gray")
        top.set_title(f"codebook usage ({int((mat.sum(0) > 0).sum())} of {k} codes used)")
        top.set_ylabel("steps")
        bottom.imshow(frac, aspect="auto", cmap="viridis", interpolation="nearest")
        bottom.set_yticks(range(len(rows)), labels, fontsize=7)
        bottom.set_xlabel("code index")
        fig.tight_layout()
        paths.append(os.path.join(out_dir, "codebook_usage.png"))
        fig.savefig(paths[-1], dpi=90)
        plt.close(fig)
    return paths
