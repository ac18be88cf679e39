"""Evaluation reports (`mugen_rl.evaluation.evaluate`'s dict): strict JSON, the paper's Tab.
baseline row as Markdown, a rich table for the terminal."""

from __future__ import annotations

import json
import math
import os

from mugen_rl.evaluation import FALL_BANDS, SET_SPLITS, falls_per_min


def _clean(x):
    """NaN -> None, recursively (strict JSON)."""
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, dict):
        return {k: _clean(v) for k, v in x.items()}
    if isinstance(x, list):
        return [_clean(v) for v in x]
    return x


def write_json(report: dict, path: str) -> None:
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    with open(path, "w") as f:
        json.dump(_clean(report), f, indent=2, allow_nan=False)


def _fmt(v, digits: int = 4) -> str:
    return "-" if v is None or (isinstance(v, float) and not math.isfinite(v)) else f"{v:.{digits}f}"


def report_sets(report: dict) -> list[str]:
    """The evaluation sets a report holds, in `SET_SPLITS` order."""
    return [key for key in SET_SPLITS if report.get(key)]


def markdown_header(sets: list[str]) -> list[str]:
    """The paper's Tab. baseline header (seen, unseen), and a column group per further set."""
    cols = [f"{metric}$_{{{key.replace('_', ' ')}}}${unit}" for key in sets
            for metric, unit in (("SR", ""), ("MJRE", " (rad)"), ("MVE", " (m/s)"))]
    return ["| Model | " + " | ".join(cols) + " |", "|---|" + "---|" * len(cols)]


def markdown_cells(report: dict, sets: list[str]) -> list[str]:
    return [_fmt((report.get(key) or {}).get(metric)) for key in sets for metric in ("SR", "MJRE", "MVE")]


def markdown_table(report: dict, name: str) -> str:
    """The paper's Tab. baseline layout, one row; then the protocol in a note."""
    sets = ["seen", "unseen"] + [k for k in report_sets(report) if k not in ("seen", "unseen")]
    p = report["protocol"]
    note = (f"Protocol: each clip tracked from frame 0 to its end by {p['num_envs_per_clip']} envs (paper: "
            f"{p['paper_num_envs_per_clip']}), randomization {p['randomization']}, no reset noise, seed {p['seed']}"
            + (f", clips cut at {p['max_frames']} frames" if p["max_frames"] else "")
            + ". SR: envs that finish without falling; MJRE, MVE: over successful rollouts; a set pools its "
              "clips (SR weighted by env count, MJRE/MVE by successful env count).")
    heading = [f"{key.replace('_', ' ')} {_fmt(report[key]['MVE_heading'])}" for key in sets
               if "MVE_heading" in (report.get(key) or {})]
    if heading:
        note += (" MVE (m/s) with each root velocity in its own heading frame (no charge for heading drift; "
                 "not in the paper): " + ", ".join(heading) + ".")
    lines = [*markdown_header(sets), f"| {name} | " + " | ".join(markdown_cells(report, sets)) + " |", "", note]
    return "\n".join(lines) + "\n"


def band_labels(name: str) -> list[str]:
    """`FALL_BANDS` name -> its bands as text ("< 1", "1-2", ">= 2")."""
    edges = FALL_BANDS[name][0]
    return [f"< {edges[0]:g}", *(f"{a:g}-{b:g}" for a, b in zip(edges, edges[1:])), f">= {edges[-1]:g}"]


def falls_by_band_lines(report: dict) -> list[str]:
    """One line per set and `FALL_BANDS` name: falls per minute (and minutes tracked) per band."""
    lines = []
    for key in report_sets(report):
        for name, b in (report[key].get("falls_by_band") or {}).items():
            cells = [f"{label} {b['unit']}: {_fmt(r, 3)} ({m:.1f} min)"
                     for label, r, m in zip(band_labels(name), b["falls_per_min"], b["minutes"])]
            lines.append(f"{key}, falls/min by the reference's {name.removeprefix('ref_').replace('_', ' ')} "
                         f"(over the second before): " + "; ".join(cells))
    return lines


def rich_table(report: dict):
    from rich.table import Table

    m = report["model"]
    t = Table(title=f"{m['algo']} {m['role']} (iteration {m['iteration']}), "
                    f"{report['protocol']['num_envs_per_clip']} envs per clip",
              caption="\n".join(falls_by_band_lines(report)) or None, caption_justify="left")
    for col, just in (("set", "left"), ("clip", "left"), ("frames", "right"), ("envs", "right"), ("SR", "right"),
                      ("MJRE (rad)", "right"), ("MVE (m/s)", "right"), ("MVE heading", "right"), ("time up", "right"),
                      ("falls/min", "right")):
        t.add_column(col, justify=just, overflow="fold")
    for key in report_sets(report):
        s = report[key]
        for c in s["clips"]:
            t.add_row(key, c["name"], str(c["frames"]), str(c["num_envs"]), _fmt(c["SR"], 3), _fmt(c["MJRE"]),
                      _fmt(c["MVE"]), _fmt(c.get("MVE_heading")), _fmt(c["alive_fraction"], 3),
                      _fmt(falls_per_min([c]) if "seconds_up" in c else None, 3))
        for g, a in s.get("gaits", {}).items():
            t.add_row(key, f"[italic]{g} clips[/]", "", str(a["num_envs"]), _fmt(a["SR"], 3), _fmt(a["MJRE"]),
                      _fmt(a["MVE"]), _fmt(a.get("MVE_heading")), "", _fmt(a.get("falls_per_min"), 3))
        t.add_row(f"[bold]{key}[/]", "[bold]all[/]", str(sum(c["frames"] for c in s["clips"])), str(s["num_envs"]),
                  f"[bold]{_fmt(s['SR'], 3)}[/]", f"[bold]{_fmt(s['MJRE'])}[/]", f"[bold]{_fmt(s['MVE'])}[/]",
                  f"[bold]{_fmt(s.get('MVE_heading'))}[/]",
                  f"[bold]{_fmt(s['alive_fraction'], 3)}[/]", f"[bold]{_fmt(s.get('falls_per_min'), 3)}[/]",
                  end_section=True)
    return t
