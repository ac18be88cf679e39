"""benchmarks/scale.py: its table on a tiny run (the numbers themselves are the benchmark's job)."""

import re

import pytest
import torch
from conftest import benchmark_module, tiny_run_files


def test_scale_prints_a_row_per_size_and_the_largest(tmp_path, tiny_library, capsys):
    lib, cfg = tiny_run_files(tmp_path, tiny_library)
    assert benchmark_module("scale").main(["--sizes", "2", "3", "--steps", "2", "--iterations", "1",
                                           "--config", str(cfg), "--motion-lib", str(lib)]) == 0
    out = capsys.readouterr().out.splitlines()
    rows = [line for line in out if re.match(r"\| [0-9]+ \|", line)]
    assert [r.split("|")[1].strip() for r in rows] == ["2", "3"]
    for r in rows:  # env steps/s, physics steps/s (6 substeps), s per iteration, trained steps/s: all numbers
        cells = [float(c) for c in r.strip("|").split("|")[1:]]
        assert cells[1] == pytest.approx(6 * cells[0], rel=0.01) and min(cells) > 0
    assert re.fullmatch(r"largest: 3 envs, [0-9]+ env steps/s", out[-1])


def test_mve_breakdown_separates_heading_drift_from_tracking():
    """A robot turned 90 deg from its reference, walking 1 m/s forward as the reference does:
    the protocol's world-frame error is sqrt(2) m/s, the heading-frame one 0."""
    errors = benchmark_module("mve_breakdown").velocity_errors
    half = 2 ** -0.5
    quat = torch.tensor([[half, 0.0, 0.0, half]])  # yaw +90 deg: forward is world +y
    ref_quat = torch.tensor([[1.0, 0.0, 0.0, 0.0]])
    v, v_ref = torch.tensor([[0.0, 1.0, 0.0]]), torch.tensor([[1.0, 0.0, 0.0]])
    e = {k: float(x) for k, x in errors(v, v + torch.tensor([[0.0, 0.0, 0.3]]), quat, v_ref, ref_quat).items()}
    assert e["world_3d"] == pytest.approx(2 ** 0.5) and e["world_planar"] == pytest.approx(2 ** 0.5)
    assert e["world_per_axis"] == pytest.approx(2 / 3)
    assert e["own_heading_3d"] == pytest.approx(0.0, abs=1e-6)
    assert e["own_heading_fd_per_axis"] == pytest.approx(0.1, abs=1e-6)  # the finite difference's 0.3 m/s up
    assert e["robot_fd_world_3d"] == pytest.approx((2 + 0.09) ** 0.5)
    assert e["ref_speed"] == pytest.approx(1.0) and e["robot_speed"] == pytest.approx(1.0)


def test_sampler_stats_shares_a_checkpoints_fall_statistics(root, tmp_path, capsys):
    from evalkit import tiny_checkpoint

    from mugen_rl.checkpoints import read_checkpoint_file

    raw = read_checkpoint_file(str(tiny_checkpoint(root)))
    assert raw["adaptive_sampler"] is None  # trained without adaptive sampling: given by hand below
    # the tiny library: clips stand and glide of 40 frames at 30 fps, bins of 1 s: 2 bins each
    raw["adaptive_sampler"] = {"failures": torch.tensor([0.0, 0.1, 0.3, 0.0], dtype=torch.float64)}
    path = tmp_path / "model_3.pt"
    torch.save(raw, path)
    rows = benchmark_module("sampler_stats").main(["--checkpoint", str(path)])
    assert [r["clip"] for r in rows] == ["glide", "stand"]
    assert rows[0]["falls"] == pytest.approx(0.75) and rows[0]["top_bins"] == [(0.0, pytest.approx(0.75))]
    assert rows[1]["top_bins"] == [(1.0, pytest.approx(0.25))]
    # starts: 0.9 by the falls plus the uniform 0.1 by frames (glide has 40 of 80)
    assert rows[0]["starts"] == pytest.approx(0.9 * 0.75 + 0.1 * 0.5)
    assert capsys.readouterr().out.splitlines()[-1] == "most falls: glide 0.750"
    raw["adaptive_sampler"] = None
    torch.save(raw, path)
    with pytest.raises(SystemExit, match="no adaptive-sampling statistics"):
        benchmark_module("sampler_stats").main(["--checkpoint", str(path)])


def test_reference_feasibility_finds_long_stretches_in_the_air(capsys):
    feasibility = benchmark_module("reference_feasibility")
    # 10 fps: the lower foot up on frames 2-3 (0.2 s: a flight phase) and 5-10 (0.6 s) of 12
    z = torch.tensor([0.0, 0.05, 0.2, 0.3, 0.0, 0.2, 0.2, 0.5, 0.2, 0.2, 0.2, 0.0])
    assert feasibility.airborne_stretches(z, 10.0, 0.1, 0.5) == [(0.5, pytest.approx(0.6))]
    assert feasibility.airborne_stretches(z, 10.0, 0.1, 0.1) == [(0.2, pytest.approx(0.2)), (0.5, pytest.approx(0.6))]
    assert feasibility.airborne_stretches(z[-8:-1], 10.0, 0.1, 0.5) == [(0.1, pytest.approx(0.6))]  # to the end
    # the built-in gaits keep a foot on the ground
    rows = feasibility.main(["--task", "g1_walk"])
    assert len(rows) > 5 and all(r["airborne"] == [] for r in rows)
    assert capsys.readouterr().out.splitlines()[-1].startswith("airborne: 0.0 s of ")


def test_reference_feasibility_on_lafan1(shared_dir):
    """The LAFAN1 kneel that the adaptive sampler got stuck on (`min_steps_up`): walk3_subject3
    keeps both feet above 0.1 m for over a minute; the runs' flight phases are too short to count."""
    rows = benchmark_module("reference_feasibility").main(
        ["--task", "g1_lafan1_locomotion", "--motion-dir", str(shared_dir / "motions/lafan1_g1")])
    by_clip = {r["clip"]: r["airborne"] for r in rows}
    kneel = by_clip["walk3_subject3"]
    assert sum(s for _, s in kneel) > 60 and kneel[0][0] == pytest.approx(172.6, abs=0.5)
    assert by_clip["run1_subject2"] == [] and by_clip["walk1_subject1"] == []


def test_fall_windows_clusters_an_evaluations_falls(root, tmp_path, capsys):
    import json

    from evalkit import tiny_library_file

    from mugen_rl.evaluation import load_motion_files

    windows = benchmark_module("fall_windows")
    assert windows.clusters([38, 5, 30, 6, 12], 6) == [[5, 6, 12], [30], [38]]  # 6 apart joins, 8 splits
    assert windows.clusters([], 6) == []
    # the tiny library: clips stand and glide of 40 frames at 30 fps; gap 0.2 s = 6 frames
    report = {"seen": {"clips": [{"name": "glide", "num_envs": 4, "num_success": 0, "fall_frames": [5, 6, 30, 38]},
                                 {"name": "stand", "num_envs": 4, "num_success": 3, "fall_frames": [10]}]}}
    path = tmp_path / "eval.json"
    path.write_text(json.dumps(report))
    motions = str(tiny_library_file(root))
    rows = windows.main([str(path), "--motions", motions, "--gap", "0.2", "--min-falls", "2",
                         "--before", "0.1", "--after", "0.1"])
    assert len(rows) == 1
    row = rows[0]
    assert (row["clip"], row["frames"], row["falls"], row["window"]) == ("glide", (5, 6), 2, "glide[2:9]")
    lib = load_motion_files([motions])
    frames = slice(int(lib.clip_start[lib.names.index("glide")]) + 3, int(lib.clip_start[lib.names.index("glide")]) + 7)
    assert row["max_speed"] == pytest.approx(float(lib.body_lin_vel[frames, 0, :2].norm(dim=-1).max()))
    assert row["min_pelvis_z"] == pytest.approx(float(lib.body_pos[frames, 0, 2].min()))
    assert capsys.readouterr().out.splitlines()[-1] == "clustered: 2 of 5 falls in 1 windows"
    report["seen"]["clips"][0]["name"] = "jump"
    path.write_text(json.dumps(report))
    with pytest.raises(SystemExit, match="'jump'"):
        windows.main([str(path), "--motions", motions])
