"""mugen_rl.evaluation and mugen-eval: metric definitions, the protocol, reports, bad input."""

import json
import math
import subprocess
import sys

import numpy as np
import pytest
import torch
from conftest import benchmark_module
from evalkit import tiny_checkpoint, tiny_library_file

from mugen_gym.motion.clip import MotionFormatError
from mugen_rl.checkpoints import load_policy
from mugen_rl.evaluation import (
    ClipResult,
    aggregate,
    band_counts,
    eval_env_config,
    evaluate,
    falls_per_min,
    gait,
    load_motion_files,
    pool_falls_by_band,
    reference_bands,
    set_report,
    summarize,
)
from mugen_rl.reports import markdown_table
from runners.eval import main as eval_main
from runners.eval import motion_sets


@pytest.fixture(scope="module")
def ckpt(root):
    return tiny_checkpoint(root)


# ---------------------------------------------------------------------- metric definitions
def test_summarize_on_hand_made_rollouts():
    # 4 envs over a 10-step clip; env 1 fell (its huge errors must not count)
    fell = torch.tensor([False, True, False, False])
    per_step_mjre = torch.tensor([0.1, 9.0, 0.2, 0.3])  # constant per-step errors
    per_step_mve = torch.tensor([0.5, 9.0, 1.0, 1.5])
    steps = torch.tensor([10, 4, 10, 10])
    s = summarize(fell, per_step_mjre * steps, per_step_mve * steps, steps)
    assert s["SR"] == 0.75 and s["num_envs"] == 4 and s["num_success"] == 3
    assert s["MJRE"] == pytest.approx(0.2) and s["MVE"] == pytest.approx(1.0)


def test_summarize_averages_over_time_then_envs():
    # env 0: errors 0, 0, 0.6 (mean 0.2); env 1: 0.4 each step (mean 0.4) -> MJRE 0.3
    traj = torch.tensor([[0.0, 0.0, 0.6], [0.4, 0.4, 0.4]])
    s = summarize(torch.tensor([False, False]), traj.sum(1), traj.sum(1) * 2, torch.tensor([3, 3]))
    assert s["SR"] == 1.0 and s["MJRE"] == pytest.approx(0.3) and s["MVE"] == pytest.approx(0.6)


def test_summarize_without_survivors_is_nan():
    s = summarize(torch.tensor([True, True]), torch.ones(2), torch.ones(2), torch.tensor([3, 5]))
    assert s["SR"] == 0.0 and math.isnan(s["MJRE"]) and math.isnan(s["MVE"]) and s["num_success"] == 0


def test_aggregate_pools_envs_of_all_clips():
    a = (torch.tensor([False, True]), torch.tensor([2.0, 50.0]), torch.tensor([4.0, 50.0]), torch.tensor([10, 3]))
    b = (torch.tensor([False, False, False, True]), torch.tensor([1.0, 2.0, 3.0, 9.0]),
         torch.tensor([1.0, 1.0, 1.0, 9.0]), torch.tensor([5, 5, 5, 2]))
    clips = [summarize(*a), summarize(*b)]
    pooled = summarize(*(torch.cat([x, y]) for x, y in zip(a, b)))
    agg = aggregate(clips)
    for k in ("SR", "MJRE", "MVE", "num_envs", "num_success"):
        assert agg[k] == pytest.approx(pooled[k]), k
    assert agg["SR"] == pytest.approx((0.5 * 2 + 0.75 * 4) / 6)  # weighted by env count
    assert math.isnan(aggregate([summarize(torch.tensor([True]), torch.ones(1), torch.ones(1), torch.ones(1))])["MJRE"])


def test_set_report_splits_walks_and_runs():
    def result(name, fell):
        fell = torch.tensor(fell)
        s = summarize(fell, torch.full((len(fell),), 3.0), torch.full((len(fell),), 6.0), torch.full((len(fell),), 30))
        return ClipResult(name=name, frames=31, alive_fraction=1.0, **s)

    assert [gait(n) for n in ("run2_subject4", "walk1_subject1_2480_2591", "walk_straight", "turn_left")] == \
        ["run", "walk", "walk", "turn"]
    report = set_report([result("walk1_subject1", [False, False]), result("run1_subject2", [True, False]),
                         result("walk2_subject3", [False, True])], "test")
    assert report["SR"] == pytest.approx(4 / 6) and [c["name"] for c in report["clips"]][0] == "walk1_subject1"
    assert report["gaits"]["run"]["SR"] == 0.5 and report["gaits"]["walk"]["SR"] == 0.75
    assert report["gaits"]["walk"]["num_envs"] == 4 and report["gaits"]["walk"]["MJRE"] == pytest.approx(0.1)
    assert "gaits" not in set_report([result("walk1_subject1", [False])], "one gait")


def test_falls_per_minute_pools_falls_over_time_up():
    """Two clips at 30 fps: 3 falls over (60 + 30 + 30) s of tracking -> 1.5 falls per minute;
    the runs alone: 2 falls over 30 s -> 4 per minute; nothing tracked: NaN."""
    def clip(name, falls, seconds_up):
        return {"name": name, "num_envs": 4, "num_success": 4 - falls, "seconds_up": seconds_up}

    walk, run = clip("walk1_subject1", 1, 90.0), clip("run1_subject2", 2, 30.0)
    assert falls_per_min([walk, run]) == pytest.approx(3 / 2.0)
    assert falls_per_min([run]) == pytest.approx(4.0)
    assert math.isnan(falls_per_min([clip("stand", 0, 0.0)]))


def test_heading_frame_mve_does_not_charge_heading_drift():
    """A robot turned 90 deg from its reference, walking 1 m/s forward as the reference does:
    the protocol's world-frame MVE is sqrt(2) m/s per step, the heading-frame one 0; a robot
    as fast sideways in its own frame is charged in both."""
    from mugen_gym.kinematics import BodyState
    from mugen_gym.tracking import tracking_errors

    half = 2 ** -0.5
    quat = torch.tensor([[[half, 0.0, 0.0, half]], [[half, 0.0, 0.0, half]]])  # yaw +90 deg: forward is +y
    ref_quat = torch.tensor([[[1.0, 0.0, 0.0, 0.0]]] * 2)
    v = torch.tensor([[[0.0, 1.0, 0.0]], [[-1.0, 0.0, 0.0]]])  # env 0 forward, env 1 to its left
    robot = BodyState(torch.zeros(2, 1, 3), quat, v, torch.zeros(2, 1, 3))
    ref = BodyState(torch.tensor([[[3.0, 1.0, 0.8]]] * 2), ref_quat, torch.tensor([[[1.0, 0.0, 0.0]]] * 2),
                    torch.zeros(2, 1, 3))
    err = tracking_errors(robot, torch.zeros(2, 23), ref, torch.zeros(2, 23), anchor_body=0)
    assert err["root_vel"].tolist() == pytest.approx([2 ** 0.5, 2.0])
    assert err["root_vel_heading"].tolist() == pytest.approx([0.0, 2 ** 0.5], abs=1e-6)


def test_summarize_and_aggregate_carry_the_heading_frame_mve():
    fell, steps = torch.tensor([False, True, False]), torch.tensor([4, 2, 4])
    s = summarize(fell, torch.ones(3), torch.ones(3), steps, torch.tensor([0.4, 9.0, 1.2]))
    assert s["MVE_heading"] == pytest.approx(0.2)  # (0.1 + 0.3) / 2 over the successful envs
    other = summarize(torch.tensor([False]), torch.ones(1), torch.ones(1), torch.tensor([2]), torch.tensor([1.0]))
    assert aggregate([s, other])["MVE_heading"] == pytest.approx((0.2 * 2 + 0.5) / 3)
    assert "MVE_heading" not in summarize(fell, torch.ones(3), torch.ones(3), steps)
    assert "MVE_heading" not in aggregate([s, summarize(fell, torch.ones(3), torch.ones(3), steps)])


# ---------------------------------------------------------------------- the protocol
def test_protocol_env_config(ckpt):
    policy = load_policy(str(ckpt))
    cfg = eval_env_config(policy, 2000)
    assert cfg.segment_length is None and cfg.reset_noise.scale == 0.0 and cfg.max_episode_length >= 2001
    assert cfg.randomization.friction.enabled and cfg.randomization.kp_scale.enabled
    assert cfg.student_history == policy.student_history
    assert not eval_env_config(policy, 10, randomize=False).randomization.torso_payload.enabled
    # a run trained with deviation terminations is still judged by falls only
    policy.config["env"]["deviation"] = {"anchor_height": 0.25, "gravity_z": 0.8}
    assert policy.env_config().deviation.anchor_height == 0.25
    dev = eval_env_config(policy, 2000).deviation
    assert dev.anchor_height is None and dev.gravity_z is None


def test_the_deployed_student_is_the_average(ckpt, tmp_path):
    from mugen_rl.export import export_module

    state = torch.load(str(ckpt), weights_only=True)
    state["algorithm"]["student_average"]["mean_head.bias"] += 1.0  # an average away from the student
    path = tmp_path / "averaged.pt"
    torch.save(state, path)
    policy = load_policy(str(path))
    obs = torch.randn(3, policy.alg.student_dims[0] + policy.alg.student_dims[1])
    action, _ = policy.act({"student": obs})
    with torch.no_grad():
        live = policy.alg.student.eval()(*policy.alg.split_student(obs)).mean
    torch.testing.assert_close(action, live + 1.0)  # the mean head's bias adds to the action
    assert export_module(policy).policy is policy.alg.student_average


def test_evaluate_is_deterministic_and_consistent(ckpt, root):
    policy = load_policy(str(ckpt))
    lib = load_motion_files([str(tiny_library_file(root))])
    runs = [evaluate(policy, {"seen": (lib, "tiny")}, num_envs=3, seed=s, max_frames=25) for s in (7, 7, 8)]
    clean = [json.loads(json.dumps(r, default=str).replace("NaN", "null")) for r in runs]
    assert clean[0] == clean[1]
    seen = runs[0]["seen"]
    assert [c["name"] for c in seen["clips"]] == ["stand", "glide"] and seen["num_envs"] == 6
    for c in seen["clips"]:
        assert c["frames"] == 25 and c["num_envs"] == 3
        if c["num_success"]:  # the heat map row averages to the clip's MJRE
            assert np.mean(c["joint_mae"]) == pytest.approx(c["MJRE"], rel=1e-6)
        used = sum(c["code_usage"].values())
        assert c["num_success"] * 24 <= used <= 3 * 24  # one code per standing env and step
        # time up: survivors count the whole clip, so the fraction is at least the SR
        assert c["SR"] - 1e-9 <= c["alive_fraction"] <= 1.0
        # one fall frame per failed env, inside the clip; time up is the steps before them
        falls = c["fall_frames"]
        assert len(falls) == c["num_envs"] - c["num_success"] and falls == sorted(falls)
        assert all(1 <= f <= 24 for f in falls)
        steps_up = sum(f - 1 for f in falls) + c["num_success"] * 24
        assert c["seconds_up"] == pytest.approx(steps_up * lib.dt)
        assert c["alive_fraction"] == pytest.approx(steps_up / 72)
        # the bands split the same time up and falls (the tiny clips are slow and do not turn: band 0)
        for band in c["falls_by_band"].values():
            assert band["seconds"] == pytest.approx([c["seconds_up"], 0, 0])
            assert band["falls"] == [len(falls), 0, 0]
    falls = sum(c["num_envs"] - c["num_success"] for c in seen["clips"])
    assert seen["falls_per_min"] == pytest.approx(falls / (sum(c["seconds_up"] for c in seen["clips"]) / 60))
    assert seen["SR"] == pytest.approx(np.mean([c["SR"] for c in seen["clips"]]))


def test_band_counts_on_a_hand_made_clip():
    # 6 frames in bands 0 0 1 1 2 2; env 0 survived to frame 5, env 1 fell on frame 3, env 2 on frame 1
    bands = {"ref_speed": torch.tensor([0, 0, 1, 1, 2, 2])}
    out = band_counts(bands, up=torch.tensor([5, 2, 0]), fell=torch.tensor([False, True, True]), dt=0.5)
    # tracked frames: env 0 1..5 (bands 0 1 1 2 2), env 1 1..2 (0 1), env 2 none
    assert out["ref_speed"]["seconds"] == pytest.approx([1.0, 1.5, 1.0])
    assert out["ref_speed"]["falls"] == [1, 1, 0]


def test_falls_by_band_pools_clips():
    def clip(seconds, falls):
        return {"falls_by_band": {"ref_speed": {"seconds": seconds, "falls": falls},
                                  "ref_yaw_rate": {"seconds": [sum(seconds), 0, 0], "falls": [sum(falls), 0, 0]}}}

    pooled = pool_falls_by_band([clip([60, 30, 0], [1, 2, 0]), clip([60, 90, 0], [0, 4, 0])])
    speed = pooled["ref_speed"]
    assert speed["edges"] == [1.0, 2.0] and speed["unit"] == "m/s"
    assert speed["minutes"] == pytest.approx([2.0, 2.0, 0.0]) and speed["falls"] == [1, 6, 0]
    assert speed["falls_per_min"][:2] == pytest.approx([0.5, 3.0]) and math.isnan(speed["falls_per_min"][2])
    assert pooled["ref_yaw_rate"]["falls_per_min"][0] == pytest.approx(7 / 4.0)
    assert pool_falls_by_band([{"name": "old report"}]) == {}  # reports from before the bands


def test_reference_bands_follow_the_reference_speed():
    from conftest import synthetic_clip

    from mugen_gym.motion.library import MotionLibrary
    from mugen_gym.robot import Robot

    robot = Robot.default()
    lib = MotionLibrary.from_clips([synthetic_clip(robot, f"glide{v}", v, 40) for v in (0.3, 1.5, 2.5)], robot)
    for clip, expected in enumerate((0, 1, 2)):
        bands = reference_bands(lib, clip, 40)
        assert bands["ref_speed"].tolist() == [expected] * 40
        assert bands["ref_yaw_rate"].tolist() == [0] * 40  # straight lines


# ---------------------------------------------------------------------- the command
def test_eval_cli_writes_json_markdown_and_plots(ckpt, root, tmp_path, capsys):
    lib = tiny_library_file(root)
    out = tmp_path / "out"
    rc = eval_main(["--checkpoint", str(ckpt), "--motions", str(lib), "--num-envs", "2", "--max-frames", "20",
                    "--json", str(out / "r.json"), "--markdown", str(out / "r.md"), "--plot", str(out / "plots"),
                    "--name", "tiny"])
    assert rc == 0
    report = json.loads((out / "r.json").read_text())
    for key in ("seen", "unseen"):
        s = report[key]
        assert {"SR", "MJRE", "MVE", "MVE_heading", "num_envs", "clips"} <= set(s) and s["num_envs"] == 4
        for c in s["clips"]:
            assert {"name", "SR", "MJRE", "MVE", "MVE_heading", "frames"} <= set(c)
    assert report["seen"]["source"].startswith("training motion library")
    md = (out / "r.md").read_text().splitlines()
    assert md[0].startswith("| Model | SR$_{seen}$ | MJRE$_{seen}$ (rad) | MVE$_{seen}$ (m/s) | SR$_{unseen}$")
    assert md[2].startswith("| tiny | ") and md[2].count("|") == 8
    assert "own heading frame (no charge for heading drift; not in the paper): seen " in md[4]
    assert sorted(p.name for p in (out / "plots").iterdir()) == ["codebook_usage.png", "falls.png",
                                                                 "joint_error_heatmap.png", "sr_mjre.png"]
    printed = capsys.readouterr().out
    assert "seen" in printed
    # the falls-by-band caption: the slow tiny clips put all their time up in the first speed band
    seen_speed = report["seen"]["falls_by_band"]["ref_speed"]
    minutes = sum(c["seconds_up"] for c in report["seen"]["clips"]) / 60
    assert seen_speed["minutes"] == pytest.approx([minutes, 0.0, 0.0])
    assert "seen, falls/min by the reference's speed (over the second before): < 1 m/s: " in " ".join(printed.split())


def test_markdown_dash_for_missing_numbers():
    report = {"seen": {"SR": 0.0, "MJRE": math.nan, "MVE": math.nan},
              "protocol": {"num_envs_per_clip": 2, "paper_num_envs_per_clip": 1024, "randomization": "x", "seed": 0,
                           "max_frames": None}}
    assert "| m | 0.0000 | - | - | - | - | - |" in markdown_table(report, "m")


def test_markdown_adds_the_disjoint_set_after_the_papers_columns():
    report = {"unseen_disjoint": {"SR": 0.5, "MJRE": 0.1, "MVE": 0.2}, "seen": {"SR": 1.0, "MJRE": 0.05, "MVE": 0.3},
              "protocol": {"num_envs_per_clip": 2, "paper_num_envs_per_clip": 1024, "randomization": "x", "seed": 0,
                           "max_frames": None}}
    header, rule, row = markdown_table(report, "m").splitlines()[:3]
    assert header.endswith("MVE$_{unseen}$ (m/s) | SR$_{unseen disjoint}$ | MJRE$_{unseen disjoint}$ (rad) | "
                           "MVE$_{unseen disjoint}$ (m/s) |")
    assert rule.count("---") == 10
    assert row == "| m | 1.0000 | 0.0500 | 0.3000 | - | - | - | 0.5000 | 0.1000 | 0.2000 |"


# ---------------------------------------------------------------------- bad input
def _user_error(capsys, argv, match):
    assert eval_main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("mugen-eval: error: "), err
    assert match in err[0], err[0]


def test_a_task_without_a_disjoint_set(ckpt, capsys):
    _user_error(capsys, ["--checkpoint", str(ckpt), "--task", "g1_walk", "--sets", "unseen_disjoint"],
                "task 'g1_walk' has no disjoint test set")


def test_bad_checkpoints(ckpt, tmp_path, capsys):
    _user_error(capsys, ["--checkpoint", str(tmp_path / "nope.pt")], "checkpoint not found")
    (tmp_path / "junk.pt").write_bytes(b"\x00not a checkpoint")
    _user_error(capsys, ["--checkpoint", str(tmp_path / "junk.pt")], "not a readable checkpoint")
    data = torch.load(ckpt, weights_only=True)
    data["obs_dims"] = {**data["obs_dims"], "student": data["obs_dims"]["student"] + 3}
    torch.save(data, tmp_path / "layout.pt")
    _user_error(capsys, ["--checkpoint", str(tmp_path / "layout.pt")], "another observation layout")
    data = torch.load(ckpt, weights_only=True)
    data["joint_names"] = data["joint_names"][::-1]
    torch.save(data, tmp_path / "joints.pt")
    _user_error(capsys, ["--checkpoint", str(tmp_path / "joints.pt")], "other joints")


def test_bad_motions(ckpt, root, tmp_path, capsys):
    lib = np.load(tiny_library_file(root))
    arrays = {k: lib[k] for k in lib.files}
    arrays["joint_names"] = arrays["joint_names"][::-1]
    np.savez(tmp_path / "other_joints.npz", **arrays)
    base = ["--checkpoint", str(ckpt), "--sets", "unseen", "--num-envs", "1", "--motions"]
    _user_error(capsys, base + [str(tmp_path / "other_joints.npz")], "joint order differs")
    (tmp_path / "short.csv").write_text(",".join(["0"] * 30) + "\n")  # 30 columns: not the G1 29-joint layout
    _user_error(capsys, base + [str(tmp_path / "short.csv")], "has 30 columns, expected 36")
    _user_error(capsys, base + [str(tmp_path / "missing.csv")], "missing.csv")
    _user_error(capsys, base + [str(tmp_path / "x.bvh")], "expected a LAFAN1 G1 .csv")


def test_console_entry_point_one_line_error(tmp_path):
    p = subprocess.run([sys.executable, "-m", "runners.eval", "--checkpoint", str(tmp_path / "none.pt")],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 2 and "Traceback" not in p.stderr
    assert p.stderr.strip().splitlines()[-1] == f"mugen-eval: error: checkpoint not found: {tmp_path / 'none.pt'}"


# ---------------------------------------------------------------------- batching, early stop, progress
def _comparable(results):
    return [json.loads(json.dumps(r.to_dict()).replace("NaN", "null")) for r in results]


def test_no_two_eval_seeds_share_a_batch_seed():
    """A one-batch evaluation is seeded by --seed itself; later batches get seeds of their own,
    so eval seeds 0 and 1 draw independent randomizations in every batch (not seed + b)."""
    from mugen_rl.evaluation import batch_seed

    assert [batch_seed(s, 0) for s in range(3)] == [0, 1, 2]
    seeds = {(s, b): batch_seed(s, b) for s in range(4) for b in range(8)}
    assert len(set(seeds.values())) == len(seeds)
    assert batch_seed(1, 1) == batch_seed(1, 1)  # reproducible


def test_batched_clips_match_one_clip_at_a_time(ckpt, root, robot):
    """Without randomization a rollout is deterministic, so clips stepped side by side (one
    batch) give each clip what it gets alone; clips of different lengths stop at their own end."""
    from conftest import synthetic_clip

    from mugen_gym.motion.library import MotionLibrary
    from mugen_rl.evaluation import evaluate_library

    policy = load_policy(str(ckpt))
    lib = MotionLibrary.from_clips([synthetic_clip(robot, "stand", 0.0, 30), synthetic_clip(robot, "glide", 0.3, 18)],
                                   robot)
    steps = []
    batched = evaluate_library(policy, lib, num_envs=2, randomize=False, max_batch_envs=4,
                               on_step=lambda n, item: steps.append(n))
    alone = evaluate_library(policy, lib, num_envs=2, randomize=False, max_batch_envs=2)
    assert [r.frames for r in batched] == [30, 18]
    for b, a in zip(batched, alone):
        assert b.name == a.name and b.SR == a.SR and b.num_success == a.num_success
        assert b.MJRE == pytest.approx(a.MJRE, rel=1e-5, nan_ok=True)
        assert b.alive_fraction == pytest.approx(a.alive_fraction)
        assert b.code_counts == a.code_counts
    assert sum(steps) == 29 + 17  # progress counts every clip's control steps once


def test_early_stop_once_every_env_fell_changes_nothing(ckpt, root, robot):
    from conftest import synthetic_clip

    from mugen_gym.motion.library import MotionLibrary
    from mugen_rl.evaluation import evaluate_library

    policy = load_policy(str(ckpt))
    # a clip 0.6 m under the ground: every env falls at once (a non-foot link below h_0)
    low = synthetic_clip(robot, "sunk", 0.0, 200)
    low.root_pos[:, 2] -= 0.6
    lib = MotionLibrary.from_clips([low, synthetic_clip(robot, "stand", 0.0, 40)], robot)
    calls = []
    stopped = evaluate_library(policy, lib, num_envs=3, seed=4, on_step=lambda n, item: calls.append(n))
    full = evaluate_library(policy, lib, num_envs=3, seed=4, early_stop=False)
    assert _comparable(stopped) == _comparable(full)
    assert stopped[0].SR == 0.0 and sum(calls) == 199 + 39
    assert len(calls) < 199  # it did not step the long clip to its end


def test_plain_progress_lines_when_not_a_terminal():
    import io

    from runners.progress import PlainProgress, progress

    t = iter([0.0, 5.0, 31.0, 40.0, 61.0, 62.0])
    out = io.StringIO()
    p = PlainProgress("mugen-eval", 100, "steps", 30.0, out, clock=lambda: next(t))
    p(10, "walk")  # 5 s: quiet
    p(20, "walk")  # 31 s: a line
    p(30, "run")  # 40 s: quiet
    p(40, "run")  # 61 s: done
    p(0)  # nothing more to say: no second 100% line
    lines = out.getvalue().splitlines()
    assert lines == ["mugen-eval: 30/100 steps (30%) walk, 31 s, eta 72 s",
                     "mugen-eval: 100/100 steps (100%) run, 61 s, eta 0 s"]
    t = iter([0.0, 31.0])
    quiet = PlainProgress("compare", 4, "jobs", 30.0, out := io.StringIO(), clock=lambda: next(t))
    quiet.item = "training ppo"
    quiet.beat()  # the heartbeat: a long item still prints a line
    assert out.getvalue() == "compare: 0/4 jobs (0%) training ppo, 31 s, eta ?\n"
    with progress("x", 3, stream=io.StringIO()) as advance:
        assert isinstance(advance, PlainProgress)


# ---------------------------------------------------------------------- benchmarks/paper_table.py
def _paper_table():
    return benchmark_module("paper_table")


def test_paper_table_cells_are_seed_means_with_their_range():
    pt = _paper_table()
    assert pt.cell([0.5, 1.0], 3) == "0.750 (0.500-1.000)"
    assert pt.cell([0.25], 4) == "0.2500"
    assert pt.cell([None, math.nan], 3) == "-"
    assert pt.cell([None, 0.1], 4) == "0.1000"  # a seed without successful rollouts has no MJRE


def test_paper_table_beside_the_papers_rows(ckpt, shared_dir, tmp_path, capsys):
    pt = _paper_table()
    out = tmp_path / "table"
    rc = pt.main(["--motion-dir", str(shared_dir / "motions/lafan1_g1"), "--rows", f"MuGen={ckpt}",
                  f"VQ w/o history={ckpt}:teacher", "--seeds", "0", "1", "--num-envs", "1", "--max-frames", "4",
                  "--out", str(out)])
    assert rc == 0
    text = (out / "paper_table.md").read_text()
    assert ("| MuGen | paper (Isaac Gym, 1024 envs) | 0.8820 | 0.0791 | 0.3404 | 0.9535 | 0.0927 | 0.3652 "
            "| - | - | - |") in text
    data = json.loads((out / "paper_table.json").read_text())
    mugen, vq = data["rows"]
    assert (mugen["role"], vq["role"]) == ("student", "teacher") and vq["paper"][0] == 0.8072
    assert len(mugen["reports"]) == 2 and [r["protocol"]["seed"] for r in mugen["reports"]] == [0, 1]
    assert [len(mugen["reports"][0][s]["clips"]) for s in pt.SETS] == [5, 4, 3]
    ours = next(line for line in text.splitlines() if line.startswith("| MuGen | ours"))
    seen_sr = pt.cell([r["seen"]["SR"] for r in mugen["reports"]], 3)
    assert ours.split(" | ")[2] == seen_sr
    # the shipped rows: absent files are listed as not trained, with the command that makes them
    rows = pt.parse_rows(None)
    assert [r.name for r in rows][:4] == ["MLP w/o history", "VAE w/o history", "VQ w/o history", "MuGen"]
    heading = text.split("MVE (m/s) in each root's own heading frame")[1]
    assert heading.count("| MuGen (student) | ") == 1 and "| VQ w/o history (teacher) | " in heading
    seen_heading = pt.cell([r["seen"]["MVE_heading"] for r in mugen["reports"]], 4)
    assert next(line for line in heading.splitlines() if line.startswith("| MuGen")).split(" | ")[1] == seen_heading
    missing = pt.markdown(rows[:1], {}, pt.build_parser().parse_args([]))
    assert "| MLP w/o history | ours: not trained (`mugen-train --task g1_lafan1_ablation" in missing
    with pytest.raises(SystemExit, match="checkpoint not found"):
        pt.parse_rows([f"MuGen={tmp_path / 'none.pt'}"])


# ---------------------------------------------------------------------- benchmarks/generation.py
def test_generation_benchmark_report(ckpt, capsys, tmp_path):
    generation = benchmark_module("generation")
    # by hand: 2 envs over 10 steps of 0.1 s; env 1 fell after 4 steps
    r = generation.summarize(torch.tensor([10, 4]), torch.tensor([1.0, 0.2]), torch.tensor([1.0, 0.4]),
                             torch.tensor([0.5, 0.1]), torch.tensor([3.0, 1.0]), torch.tensor([6, 2]), 10, 0.1)
    assert r["survival"] == 0.5 and r["time_up"] == pytest.approx(0.7) and r["distance_m"] == pytest.approx(0.6)
    assert r["mean_speed_mps"] == pytest.approx((1.0 / 1.0 + 0.4 / 0.4) / 2)
    assert r["steps_per_env"] == 4.0 and r["codes_per_env"] == 2.0
    out = tmp_path / "gen.json"
    assert generation.main(["--checkpoint", str(ckpt), "--num-envs", "2", "--seconds", "0.2", "--json", str(out)]) == 0
    last = capsys.readouterr().out.strip().splitlines()[-1]
    assert last.startswith("survival: ") and " distance_m: " in last
    report = json.loads(out.read_text())
    assert report["num_envs"] == 2 and 1 <= report["distinct_codes"] <= 2 * 6
    assert 0.0 <= report["survival"] <= report["time_up"] <= 1.0
    again = tmp_path / "again.json"  # the prior's samples are seeded: the same seed, the same report
    argv = ["--checkpoint", str(ckpt), "--num-envs", "2", "--seconds", "0.2", "--json", str(again)]
    assert generation.main(argv) == 0
    assert json.loads(again.read_text()) == report


def test_generation_benchmark_tracks_first_with_track_seconds(ckpt, monkeypatch, tmp_path):
    from mugen_rl.checkpoints import LoadedPolicy

    generation = benchmark_module("generation")
    calls = {"act": 0, "generate": 0}
    for name in calls:
        original = getattr(LoadedPolicy, name)

        def counted(self, *a, _original=original, _name=name, **k):
            calls[_name] += 1
            return _original(self, *a, **k)
        monkeypatch.setattr(LoadedPolicy, name, counted)
    out = tmp_path / "gen.json"
    assert generation.main(["--checkpoint", str(ckpt), "--num-envs", "2", "--seconds", "0.2", "--track-seconds",
                            "0.1", "--json", str(out)]) == 0
    dt = load_policy(str(ckpt)).env_config().control_dt
    # by hand: round(0.1 / dt) tracking steps by the student, then round(0.2 / dt) generated ones
    assert calls == {"act": round(0.1 / dt), "generate": round(0.2 / dt)}
    assert json.loads(out.read_text())["track_seconds"] == 0.1
    with pytest.raises(SystemExit, match="must be positive"):
        generation.main(["--checkpoint", str(ckpt), "--track-seconds", "-1"])


def test_root_velocity_command_by_hand():
    from mugen_gym.kinematics import BodyState
    from mugen_rl.checkpoints import root_velocity_command

    # root yawed +90 deg (facing world +y), moving along world +y at 1 m/s and -x at 0.2, turning at 0.3 rad/s
    quat = torch.zeros(1, 2, 4)
    quat[..., 0], quat[..., 3] = math.cos(math.pi / 4), math.sin(math.pi / 4)
    lin_vel = torch.tensor([[[-0.2, 1.0, 0.0], [5.0, 5.0, 5.0]]])
    ang_vel = torch.tensor([[[0.0, 0.0, 0.3], [1.0, 1.0, 1.0]]])
    command = root_velocity_command(BodyState(torch.zeros(1, 2, 3), quat, lin_vel, ang_vel))
    torch.testing.assert_close(command, torch.tensor([[1.0, 0.2, 0.3]]))


def test_steer_takes_the_likely_code_the_world_model_says_follows_the_command(ckpt, make_env):
    from mugen_gym.kinematics import BodyState

    policy = load_policy(str(ckpt))
    env = make_env().unwrapped
    obs, s = env.observations(), env.sim_state()
    body = BodyState(s["pos"], s["quat"], s["lin_vel"], s["ang_vel"])

    def world_model(state, action):  # a stand-in W: the root moves along the world x at a_0 m/s
        lin_vel = torch.zeros_like(state.lin_vel)
        lin_vel[..., 0, 0] = action[..., 0]
        return BodyState(state.pos, torch.zeros_like(state.quat).index_fill(-1, torch.tensor(0), 1.0), lin_vel,
                         torch.zeros_like(state.ang_vel))

    policy.alg.world_model = world_model
    state = obs["student"][:, :policy.alg.student_dims[0]]
    top = policy.prior(state).topk(3, dim=-1).indices
    first = policy.alg.student_average.decode(state, policy.codebook.lookup(top[:, 0]))[0][:, 0]
    # by hand: the command asks for the first candidate's a_0, then for more than any: the largest a_0 wins
    for c in (first, torch.full_like(first, 1e3)):
        actions, codes = policy.steer(obs["student"], body, torch.stack([c, 0 * c, 0 * c], -1), candidates=3)
        a0 = torch.stack([policy.alg.student_average.decode(state, policy.codebook.lookup(top[:, j]))[0][:, 0]
                          for j in range(3)], -1)
        best = (a0 - c[:, None]).abs().argmin(-1)
        assert torch.equal(codes, top[torch.arange(len(codes)), best])
        assert torch.equal(actions[:, 0], a0[torch.arange(len(codes)), best])


def test_generation_benchmark_steers_and_reports_the_command_error(ckpt, capsys, tmp_path):
    generation = benchmark_module("generation")
    out = tmp_path / "steer.json"
    assert generation.main(["--checkpoint", str(ckpt), "--num-envs", "2", "--seconds", "0.2", "--command",
                            "0.5,0,0.1", "--candidates", "4", "--json", str(out)]) == 0
    text = capsys.readouterr().out
    assert "command [0.5, 0.0, 0.1], achieved (" in text
    r = json.loads(out.read_text())
    achieved = torch.tensor([r["achieved_vx_mps"], r["achieved_vy_mps"], r["achieved_yaw_rate"]])
    assert r["command_error"] >= float((achieved - torch.tensor([0.5, 0.0, 0.1])).norm()) - 1e-6  # Jensen
    for bad in ("0.5,0", "a,b,c", "0.5,0,nan"):
        with pytest.raises(SystemExit):
            generation.build_parser().parse_args(["--command", bad])
    assert "VX,VY,YAW_RATE" in capsys.readouterr().err


def test_generation_reference_windows_by_hand():
    """A 91-frame clip at 30 fps whose root moves along x at 0.6 m/s while its yaw turns at
    0.5 rad/s, and a 20-frame clip (shorter than a window): three 1 s windows, each 0.6 m,
    0.5 rad, 0.6 m/s."""
    from types import SimpleNamespace

    generation = benchmark_module("generation")
    t = torch.arange(111, dtype=torch.float32) / 30
    pos = torch.zeros(111, 2, 3)
    pos[:, 0, 0] = 0.6 * t
    yaw = 0.5 * t
    quat = torch.zeros(111, 2, 4)
    quat[:, 0, 0], quat[:, 0, 3] = torch.cos(yaw / 2), torch.sin(yaw / 2)
    lib = SimpleNamespace(fps=30.0, clip_start=torch.tensor([0, 91]), clip_length=torch.tensor([91, 20]),
                          body_pos=pos, body_quat=quat)
    r = generation.reference_windows(lib, 1.0)
    assert r["windows"] == 3
    for key, value in (("distance_m", 0.6), ("heading_change_rad", 0.5), ("mean_speed_mps", 0.6)):
        assert r[key] == pytest.approx(value, rel=1e-4)
    assert generation.reference_windows(lib, 10.0) == {"windows": 0}


# ---------------------------------------------------------------------- benchmarks/student_diagnosis.py
def test_protocol_without_sensor_noise(ckpt):
    from mugen_gym.randomization import SENSOR_NOISE_TERMS

    r = eval_env_config(load_policy(str(ckpt)), 100, noise_off=SENSOR_NOISE_TERMS).randomization
    assert not any(getattr(r, t).enabled for t in SENSOR_NOISE_TERMS)
    assert r.friction.enabled and r.torso_payload.enabled and r.kp_scale.enabled and r.kd_scale.enabled
    one = eval_env_config(load_policy(str(ckpt)), 100, noise_off=("joint_vel_noise",)).randomization
    assert [t for t in SENSOR_NOISE_TERMS if not getattr(one, t).enabled] == ["joint_vel_noise"]
    with pytest.raises(ValueError, match="unknown observation-noise term.*joint_vel_noise"):
        one.without_sensor_noise(("joint_vel",))


def test_student_diagnosis_variants(ckpt, capsys, tmp_path):
    from mugen_gym.env import MuGenG1TrackingVecEnv
    from mugen_rl.evaluation import evaluate_library

    sd = benchmark_module("student_diagnosis")
    student, teacher = load_policy(str(ckpt), "student"), load_policy(str(ckpt), "teacher")
    # the recombined halves, by hand on one observation
    env = MuGenG1TrackingVecEnv(3, task="g1_walk", cfg=eval_env_config(student, 50))
    env.reset(seed=0)
    obs = env.observations()
    env.close()
    alg = student.alg
    s_out = alg.student_average(*alg.split_student(obs["student"]))
    t_out = alg.teacher(*alg.split_teacher(obs["teacher"]))
    act = {v: sd.Recombined(student, v).act(obs)[0] for v in sd.VARIANTS}
    assert torch.equal(act["student"], s_out.mean) and torch.equal(act["teacher"], t_out.mean)
    assert torch.equal(act["student_decoder_teacher_code"],
                       alg.student_average.decode(alg.split_student(obs["student"])[0], t_out.zq)[0])
    assert torch.equal(act["teacher_decoder_student_code"],
                       alg.teacher.decode(alg.split_teacher(obs["teacher"])[0], s_out.zq)[0])
    assert not torch.equal(act["student_decoder_teacher_code"], act["student"])
    t_state, t_goal = alg.split_teacher(obs["teacher"])
    assert torch.equal(act["teacher_drift_free"], alg.teacher(t_state, sd.drift_free_goal(t_goal)).mean)
    # mixed: each env's action is the teacher's or the student's, the teacher's about p of the time
    mixed = sd.Recombined(student, "mixed", teacher_probability=0.5, seed=0)
    picks = torch.stack([mixed.act(obs)[0] for _ in range(40)])  # (40, 3, 23)
    by_teacher = (picks == t_out.mean).all(-1)
    assert (by_teacher | (picks == s_out.mean).all(-1)).all() and 0.3 < by_teacher.float().mean() < 0.7
    assert (torch.stack([sd.Recombined(student, "mixed", teacher_probability=1.0).act(obs)[0]]) == t_out.mean).all()
    # the protocol starts each env on its reference: no drift yet, only the next frame's step (< 5 cm)
    assert torch.allclose(sd.drift_free_goal(t_goal), t_goal, atol=0.05)
    # the student and teacher variants are the deployed policies: the protocol's numbers exactly
    out = tmp_path / "diag.json"
    assert sd.main([str(ckpt), "--num-envs", "2", "--max-frames", "20", "--variants", "student", "teacher",
                    "--json", str(out)]) == 0
    report = json.loads(out.read_text())
    (lib, _), = motion_sets(student, ["seen"]).values()
    for role, policy in (("student", student), ("teacher", teacher)):
        want = {r.name: r.SR for r in evaluate_library(policy, lib, 2, 0, 20)}
        assert report["variants"][role]["clips"] == want
    assert capsys.readouterr().out.splitlines()[0].startswith("student: SR ")
    with pytest.raises(SystemExit, match="unknown variant"):
        sd.Recombined(student, "oracle")


def test_student_diagnosis_action_filter_and_rate(ckpt, capsys):
    from mugen_gym.env import MuGenG1TrackingVecEnv

    sd = benchmark_module("student_diagnosis")
    student = load_policy(str(ckpt), "student")
    env = MuGenG1TrackingVecEnv(3, task="g1_walk", cfg=eval_env_config(student, 50))
    env.reset(seed=0)
    obs = env.observations()
    env.close()
    raw = sd.Recombined(student, "student").act(obs)[0]
    # alpha 0.25: the first action goes out as it is, the next is 0.25 of it plus 0.75 of the last sent
    filt = sd.Recombined(student, "student", action_filter=0.25)
    first = filt.act(obs)[0]
    assert torch.equal(first, raw) and filt.action_rate() == 0.0
    last = torch.zeros_like(raw)
    filt.last = last  # as if zero had been sent last
    second = filt.act(obs)[0]
    assert torch.allclose(second, 0.25 * raw)
    # standing envs (the protocol starts them on the reference) count: mean ||a_t - a_{t-1}||
    assert abs(filt.action_rate() - float((0.25 * raw).norm(dim=-1).mean())) < 1e-5
    # a new batch of clips (another env count) starts unfiltered
    assert torch.equal(filt.act({k: v[:2] for k, v in obs.items()})[0], raw[:2])
    # action noise: N(0, std) on what is sent, from the variant's seeded generator
    noisy = [sd.Recombined(student, "student", seed=3, action_noise=0.5).act(obs)[0] for _ in range(2)]
    assert torch.equal(noisy[0], noisy[1]) and not torch.allclose(noisy[0], raw)
    assert 0.3 < float((noisy[0] - raw).std()) < 0.7
    with pytest.raises(SystemExit):
        sd.main([str(ckpt), "--action-noise", "-1"])
    assert "--action-noise must be >= 0" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        sd.main([str(ckpt), "--action-filter", "0"])
    assert "--action-filter must be in (0, 1]" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        sd.main([str(ckpt), "--noise-off", "joint_vel"])
    assert "invalid choice" in capsys.readouterr().err


def test_error_profile_bins_by_steps_before_the_fall(ckpt, capsys, tmp_path):
    sd = benchmark_module("student_diagnosis")
    t_max = 100
    error, agree = torch.ones(t_max, 3), torch.zeros(t_max, 3, dtype=torch.bool)
    root = torch.full((t_max, 3), 0.75)
    root[60:, 0] = 0.3  # env 0 falls at step 60; env 1 never; env 2 at step 90
    root[90:, 2] = 0.2
    error[55:60, 0] = 3.0  # the last 5 steps of env 0 and env 2 before their falls
    error[85:90, 2] = 3.0
    error[:, 1] = 0.5
    agree[:, 1] = True
    p = sd.error_profile(error, agree, root)
    assert p["1-5 before the fall"] == {"error": 3.0, "codes_agree": 0.0, "records": 10}  # env 0 and env 2
    assert p["6-10 before the fall"]["records"] == 10 and p["6-10 before the fall"]["error"] == 1.0
    assert p["81-end before the fall"]["records"] == 10  # env 0 has none, env 2 its first ten steps
    assert p["no fall in the window"] == {"error": 0.5, "codes_agree": 1.0, "records": t_max}
    assert sum(v["records"] for v in p.values()) == 60 + 90 + t_max  # nothing after a fall
    # from the command line: one profile per variant, over the steps every clip has
    out = tmp_path / "profile.json"
    assert sd.main([str(ckpt), "--num-envs", "2", "--max-frames", "15", "--variants", "student",
                    "--error-profile", "--json", str(out)]) == 0
    prof = json.loads(out.read_text())["variants"]["student"]["error_profile"]
    n_clips = len(json.loads(out.read_text())["variants"]["student"]["clips"])
    assert sum(v["records"] for v in prof.values()) <= 14 * 2 * n_clips
    assert prof["no fall in the window"]["records"] > 0 and prof["no fall in the window"]["error"] > 0
    assert "student action error" in capsys.readouterr().out


def test_drift_free_goal_hides_where_the_reference_is():
    from mugen_gym.kinematics import BodyState
    from mugen_gym.observations import teacher_goal
    from mugen_gym.rotations import axis_angle_to_quat, quat_mul, quat_rotate

    sd = benchmark_module("student_diagnosis")
    g = torch.Generator().manual_seed(0)
    n = 24

    def random_state():
        pos = torch.randn(2, n, 3, generator=g)
        pos[..., 2] = pos[..., 2].abs() + 0.5
        quat = torch.nn.functional.normalize(torch.randn(2, n, 4, generator=g), dim=-1)
        return BodyState(pos, quat, torch.randn(2, n, 3, generator=g), torch.randn(2, n, 3, generator=g))

    robot, ref = random_state(), random_state()
    # the reference moved in the plane by (1.5, -0.7) and turned by 0.9 rad about world z
    turn = axis_angle_to_quat(torch.tensor([0.0, 0.0, 0.9])).expand(2, n, 4)
    shift = torch.tensor([1.5, -0.7, 0.0])
    moved = BodyState(quat_rotate(turn, ref.pos) + shift, quat_mul(turn, ref.quat),
                      quat_rotate(turn, ref.lin_vel), quat_rotate(turn, ref.ang_vel))
    a, b = sd.drift_free_goal(teacher_goal(ref, robot)), sd.drift_free_goal(teacher_goal(moved, robot))
    assert torch.allclose(a, b, atol=1e-4)
    assert not torch.allclose(teacher_goal(ref, robot), teacher_goal(moved, robot), atol=1e-2)
    # a reference whose root is above the robot's with the robot's heading: nothing to hide
    robot_heading = robot.heading()
    aligned = ref.in_frame(ref.heading(), ref.pos[:, 0] * torch.tensor([1.0, 1.0, 0.0]))
    aligned = BodyState(quat_rotate(robot_heading.unsqueeze(1).expand(2, n, 4), aligned.pos)
                        + robot.pos[:, :1] * torch.tensor([1.0, 1.0, 0.0]),
                        quat_mul(robot_heading.unsqueeze(1).expand(2, n, 4), aligned.quat),
                        quat_rotate(robot_heading.unsqueeze(1).expand(2, n, 4), aligned.lin_vel),
                        quat_rotate(robot_heading.unsqueeze(1).expand(2, n, 4), aligned.ang_vel))
    goal = teacher_goal(aligned, robot)
    assert torch.allclose(sd.drift_free_goal(goal), goal, atol=1e-4)


# ---------------------------------------------------------------------- benchmarks/offline_bc.py
def test_offline_bc_keeps_the_steps_before_the_first_tilt():
    from mugen_gym.observation_layout import STUDENT_FRAME_DIM

    bc = benchmark_module("offline_bc")
    obs = torch.zeros(2, 5, 2 * STUDENT_FRAME_DIM + 3)
    gz = STUDENT_FRAME_DIM + 2  # the newest of 2 frames
    obs[0, :, gz] = torch.tensor([-1.0, -0.9, -0.5, -1.0, -1.0])  # tilted at step 2, upright again later
    obs[1, :, gz] = -1.0
    obs[1, :, 2] = 0.0  # the older frame is not looked at
    assert bc.upright(obs, 2).tolist() == [[True, True, False, False, False], [True] * 5]


def test_offline_bc_report(ckpt, tmp_path, capsys):
    from mugen_rl.evaluation import evaluate_library

    bc = benchmark_module("offline_bc")
    student = load_policy(str(ckpt), "student")
    fit = bc.fresh_student(student.alg, [])
    assert fit.teacher is student.alg.teacher and fit.student.bottleneck is student.alg.teacher.bottleneck
    assert fit.a["resample_student_noise"]
    wide = bc.fresh_student(student.alg, [{"policy": {"student_encoder_hidden": [40, 40]}}])
    assert [m.out_features for m in wide.student.encoder if isinstance(m, torch.nn.Linear)][:-1] == [40, 40]
    privileged = bc.fresh_student(student.alg, [], "teacher")
    assert privileged.student_dims == student.alg.teacher_dims and not privileged.a["resample_student_noise"]
    out = tmp_path / "bc.json"
    assert bc.main([str(ckpt), "--num-envs", "2", "--max-frames", "12", "--steps", "2", "--batch-size", "8",
                    "--json", str(out)]) == 0
    report = json.loads(out.read_text())
    r = report["records"]
    assert r["train"] > 0 and r["held_out"] > 0 and 0 < r["upright_fraction"] <= 1
    for row in report["students"].values():
        assert math.isfinite(row["held_out_error_clean"]) and math.isfinite(row["held_out_error_noisy"])
        assert 0 <= row["SR"] <= 1
    # the checkpoint's row is the deployed student by the protocol
    (lib, _), = motion_sets(student, ["seen"]).values()
    want = [x.to_dict() for x in evaluate_library(student, lib, 2, 0, 12)]
    assert report["students"]["checkpoint"]["SR"] == aggregate(want)["SR"]
    lines = capsys.readouterr().out.splitlines()
    assert lines[-2].startswith("checkpoint (student obs): held-out action error ")
    assert lines[-1].startswith("checkpoint_live (student obs): held-out action error ")  # before its average
    assert set(report["students"]) == {"offline_bc", "checkpoint", "checkpoint_live"}
    nets = {name: net for name, _, net, _ in bc.compared_students(student.alg, fit, "student")}
    assert nets["checkpoint"] is student.alg.student_average and nets["checkpoint_live"] is student.alg.student
    assert nets["offline_bc"] is fit.student
    # the privileged control, held-out errors only
    assert bc.main([str(ckpt), "--num-envs", "2", "--max-frames", "12", "--steps", "2", "--batch-size", "8",
                    "--inputs", "teacher", "--no-rollouts", "--student-set", "policy.student_emb_dim=8",
                    "--json", str(out)]) == 0
    rows = json.loads(out.read_text())["students"]
    assert rows["offline_bc"]["inputs"] == "teacher" and rows["offline_bc"]["held_out_error_noisy"] is None
    assert math.isfinite(rows["offline_bc"]["held_out_error_clean"]) and "SR" not in rows["offline_bc"]
    assert rows["checkpoint"]["held_out_error_clean"] == report["students"]["checkpoint"]["held_out_error_clean"]


def test_load_motion_files_takes_a_window_of_a_csv(tmp_path):
    rows = [",".join([f"{0.01 * i:.2f}", "0", "0.79", "0", "0", "0", "1"] + ["0"] * 29) for i in range(40)]
    path = tmp_path / "walk.csv"
    path.write_text("\n".join(rows) + "\n")
    lib = load_motion_files([f"{path}[10:30]", str(path)])
    assert lib.names == ["walk[10:30]", "walk"]
    assert lib.clip_length.tolist() == [20, 40]
    first = int(lib.clip_start[0])
    assert float(lib.body_pos[first, 0, 0]) == pytest.approx(0.10)  # the pelvis at row 10's root x
    for bad, fragment in ((f"{path}[30:10]", "below"), (f"{path}[10:99]", "outside"), (f"{path}[a:b]", "bad segment")):
        with pytest.raises(MotionFormatError, match=fragment) as err:
            load_motion_files([bad])
        assert str(path) in str(err.value)
