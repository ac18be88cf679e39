"""Weight averaging of a ppo run's checkpoints (`mugen_rl.averaging`, ``mugen-average``): the
actor's floating-point entries are the mean of the checkpoints', everything else the last one's;
the result evaluates like any ppo checkpoint; bad input is a one-line error."""

import glob
import json
import os
from pathlib import Path

import pytest
import torch
from conftest import tiny_run_files

from mugen_rl.averaging import average_checkpoints, write_run_average
from mugen_rl.checkpoints import CheckpointError, RslRlLoadedPolicy, load_policy, run_checkpoints
from mugen_rl.config import ConfigError, resolve_config
from runners.average import main as average_main
from runners.train import main as train_main


def _fake(it: int, weight: float, count: int) -> dict:
    """An rsl-rl-shaped checkpoint: a weight, a fixed float entry (a fine-tuned student's codebook),
    rsl-rl's observation normalizer (running statistics), an integer and a bool entry."""
    actor = {"w": torch.full((2, 3), weight), "codebook": torch.full((4,), 0.1), "count": torch.tensor(count),
             "obs_normalizer._mean": torch.full((3,), float(it)), "initialized": torch.tensor(True)}
    return {"actor_state_dict": actor, "critic_state_dict": {"v": torch.tensor([float(it)])},
            "optimizer_state_dict": {"it": it}, "iter": it, "infos": None}


FINETUNE_CONFIG = json.dumps({"student_from": "student.pt"})  # a fine-tuning (50 warm-up iterations by default)


@pytest.fixture
def fake_run(tmp_path):
    for it, w in ((0, 9.0), (50, 1.0), (100, 2.0), (150, 6.0)):
        torch.save(_fake(it, w, it), tmp_path / f"model_{it}.pt")
    torch.save(_fake(999, 0.0, 0), tmp_path / "model_swa0-50.pt")  # not a model_<i>.pt: never picked
    (tmp_path / "config.json").write_text(FINETUNE_CONFIG)
    return tmp_path


def test_checkpoints_are_picked_by_iteration_range(fake_run):
    names = lambda paths: [Path(p).name for p in paths]  # noqa: E731
    assert names(run_checkpoints(str(fake_run), 50)) == ["model_50.pt", "model_100.pt", "model_150.pt"]
    assert names(run_checkpoints(str(fake_run), 40, 100)) == ["model_50.pt", "model_100.pt"]
    assert run_checkpoints(str(fake_run), 200) == []


def test_the_actor_is_the_mean_and_the_rest_the_last_checkpoints(fake_run):
    out = average_checkpoints(run_checkpoints(str(fake_run), 50))
    actor = out["actor_state_dict"]
    torch.testing.assert_close(actor["w"], torch.full((2, 3), 3.0))  # (1 + 2 + 6) / 3
    assert torch.equal(actor["codebook"], torch.full((4,), 0.1))  # equal in all: kept bit for bit
    assert actor["count"].item() == 150 and actor["initialized"].item() is True  # integers, flags: the last one's
    assert torch.equal(actor["obs_normalizer._mean"], torch.full((3,), 150.0))  # running statistics: the last one's
    assert out["critic_state_dict"]["v"].item() == 150.0 and out["optimizer_state_dict"] == {"it": 150}
    assert out["iter"] == 150
    assert out["infos"]["averaged_iterations"] == [50, 100, 150]


def test_runs_from_one_start_average_together_into_the_out_path(fake_run, tmp_path_factory, capsys):
    """A model soup: two runs' checkpoints 50..150 averaged with equal weights, --out needed."""
    other = tmp_path_factory.mktemp("seed1")
    for it, w in ((50, 3.0), (100, 4.0), (150, 5.0)):
        torch.save(_fake(it, w, it), other / f"model_{it}.pt")
    (other / "config.json").write_text(FINETUNE_CONFIG)
    out = tmp_path_factory.mktemp("soup") / "model.pt"
    path, its = write_run_average([str(fake_run), str(other)], 50, out=str(out))
    assert path == str(out) and its == [50, 100, 150, 50, 100, 150]
    soup = torch.load(out, weights_only=True)
    torch.testing.assert_close(soup["actor_state_dict"]["w"], torch.full((2, 3), 3.5))  # (1+2+6+3+4+5) / 6
    assert soup["infos"]["averaged_checkpoints"][3] == f"{other.name}/model_50.pt"
    with pytest.raises(CheckpointError, match="--out"):
        write_run_average([str(fake_run), str(other)], 50)
    with pytest.raises(CheckpointError, match="different numbers of checkpoints"):
        write_run_average([str(fake_run), str(other)], 0, out=str(out))  # model_0.pt only in the first
    assert average_main(["--run", str(fake_run), str(other), "--from", "50"]) == 2
    assert "needs an output path (--out)" in capsys.readouterr().err


def test_every_leaves_out_a_resumed_runs_extra_checkpoint(fake_run, tmp_path_factory, capsys):
    """A run stopped at 120 and resumed saved model_120.pt besides the periodic ones: with it the
    soup's runs hold 4 and 3 checkpoints (refused), --every 50 keeps 50, 100 and the last, 150."""
    torch.save(_fake(120, 100.0, 120), fake_run / "model_120.pt")
    other = tmp_path_factory.mktemp("seed1")
    for it, w in ((50, 3.0), (100, 4.0), (149, 5.0)):  # a last checkpoint off the period is kept
        torch.save(_fake(it, w, it), other / f"model_{it}.pt")
    (other / "config.json").write_text(FINETUNE_CONFIG)
    out = tmp_path_factory.mktemp("soup") / "model.pt"
    with pytest.raises(CheckpointError, match=r"different numbers .*--every"):
        write_run_average([str(fake_run), str(other)], 50, out=str(out))
    path, its = write_run_average([str(fake_run), str(other)], 50, out=str(out), every=50)
    assert its == [50, 100, 150, 50, 100, 149]
    torch.testing.assert_close(torch.load(out, weights_only=True)["actor_state_dict"]["w"], torch.full((2, 3), 3.5))
    assert average_main(["--run", str(fake_run), "--from", "50", "--every", "0"]) == 2
    assert "--every 0: the checkpoints' period must be a positive" in capsys.readouterr().err
    assert average_main(["--run", str(fake_run), "--from", "50", "--every", "50", "--out", str(out)]) == 0
    assert "iterations 50..150 (50 100 150)" in capsys.readouterr().out


def test_alpha_moves_the_average_toward_the_runs_common_start(fake_run, tmp_path_factory, capsys):
    """WiSE-FT: alpha x average + (1 - alpha) x model_0.pt, where averaging changed an entry."""
    other = tmp_path_factory.mktemp("seed1")
    for it, w in ((0, 9.0), (50, 3.0), (100, 4.0), (150, 5.0)):
        torch.save(_fake(it, w, it), other / f"model_{it}.pt")
    (other / "config.json").write_text(FINETUNE_CONFIG)
    out = tmp_path_factory.mktemp("wise") / "model.pt"
    path, its = write_run_average([str(fake_run), str(other)], 50, out=str(out), alpha=0.25)
    wise = torch.load(path, weights_only=True)
    actor = wise["actor_state_dict"]
    torch.testing.assert_close(actor["w"], torch.full((2, 3), 0.25 * 3.5 + 0.75 * 9.0))
    assert torch.equal(actor["codebook"], torch.full((4,), 0.1))  # equal everywhere: kept
    assert torch.equal(actor["obs_normalizer._mean"], torch.full((3,), 150.0))  # running statistics: the last's
    assert wise["iter"] == 150 and wise["infos"]["start_weight"] == 0.75 and its == [50, 100, 150] * 2
    assert write_run_average([str(fake_run)], 50, alpha=0.5)[0] == str(fake_run / "model_swa50-150_a0.5.pt")
    for bad in (0.0, 1.5):
        with pytest.raises(CheckpointError, match=r"must be in \(0, 1\]"):
            write_run_average([str(fake_run)], 50, alpha=bad)
    torch.save(_fake(0, 8.0, 0), other / "model_0.pt")  # another start
    with pytest.raises(CheckpointError, match="seed1.*model_0.pt: its actor is not .*model_0.pt's"):
        write_run_average([str(fake_run), str(other)], 50, out=str(out), alpha=0.5)
    os.remove(other / "model_0.pt")
    with pytest.raises(CheckpointError, match="no model_0.pt"):
        write_run_average([str(fake_run), str(other)], 50, out=str(out), alpha=0.5)
    # model_0.pt is written after iteration 0's update: the start only when a warm-up froze the actor
    for cfg in ({}, {"student_from": "student.pt", "ppo": {"finetune": {"critic_warmup_iterations": 0}}}):
        (fake_run / "config.json").write_text(json.dumps(cfg))
        with pytest.raises(CheckpointError, match="critic_warmup_iterations >= 1"):
            write_run_average([str(fake_run)], 50, alpha=0.5)
    (fake_run / "config.json").write_text("{}")
    assert average_main(["--run", str(fake_run), "--from", "50", "--alpha", "0.5"]) == 2
    assert "not a fine-tuning" in capsys.readouterr().err
    (fake_run / "config.json").write_text('{"student_from": "student.pt"}')
    assert average_main(["--run", str(fake_run), "--from", "50", "--alpha", "2"]) == 2
    assert "must be in (0, 1]" in capsys.readouterr().err
    assert average_main(["--run", str(fake_run), "--from", "50", "--alpha", "0.5"]) == 0
    assert "weighted 0.5 against the runs' model_0.pt" in capsys.readouterr().out


def test_alpha_moves_toward_an_explicit_start(fake_run, tmp_path, capsys):
    """--start: a run that went on from a checkpoint file (no model_0.pt of it, no student_from)."""
    os.remove(fake_run / "model_0.pt")
    (fake_run / "config.json").write_text("{}")
    start = tmp_path / "start" / "model.pt"
    start.parent.mkdir()
    torch.save(_fake(7, 5.0, 0), start)
    assert average_main(["--run", str(fake_run), "--from", "50", "--alpha", "0.5", "--start", str(start),
                         "--out", str(tmp_path / "wise.pt")]) == 0
    assert f"weighted 0.5 against {start}" in capsys.readouterr().out
    wise = torch.load(tmp_path / "wise.pt", weights_only=True)["actor_state_dict"]
    torch.testing.assert_close(wise["w"], torch.full((2, 3), 0.5 * 3.0 + 0.5 * 5.0))  # the mean (1+2+6)/3 and 5
    assert torch.equal(wise["obs_normalizer._mean"], torch.full((3,), 150.0))
    assert average_main(["--run", str(fake_run), "--from", "50", "--start", str(start)]) == 2  # without --alpha
    assert "give --alpha" in capsys.readouterr().err
    assert average_main(["--run", str(fake_run), "--from", "50", "--alpha", "0.5", "--start",
                         str(tmp_path / "nope.pt")]) == 2
    assert "checkpoint not found" in capsys.readouterr().err
    torch.save({"format": "mugen-checkpoint-x"}, start)
    with pytest.raises(CheckpointError, match="not an rsl-rl .* no start for --alpha"):
        write_run_average([str(fake_run)], 50, alpha=0.5, start=str(start))


def test_bad_input_is_named(fake_run, tmp_path_factory, capsys):
    with pytest.raises(CheckpointError, match="at least two checkpoints"):
        average_checkpoints(run_checkpoints(str(fake_run), 150))
    with pytest.raises(CheckpointError, match="1 model_<i>.pt with 150 <= i"):
        write_run_average([str(fake_run)], 150)
    with pytest.raises(CheckpointError, match="named twice"):
        write_run_average([str(fake_run), str(fake_run) + "/"], 50, out=str(fake_run / "soup.pt"))
    with pytest.raises(CheckpointError, match="named like a run's checkpoint"):
        write_run_average([str(fake_run)], 50, out=str(fake_run / "model_150.pt"))
    assert torch.load(fake_run / "model_150.pt", weights_only=True)["iter"] == 150  # not overwritten
    other = _fake(200, 1.0, 0)
    other["actor_state_dict"]["w"] = torch.zeros(3, 2)
    torch.save(other, fake_run / "model_200.pt")
    with pytest.raises(CheckpointError, match=r"model_200.pt: actor entry 'w' has shape \(3, 2\)"):
        average_checkpoints(run_checkpoints(str(fake_run), 100))
    torch.save({"format": "mugen-checkpoint-x"}, fake_run / "model_300.pt")
    with pytest.raises(CheckpointError, match="model_300.pt: not an rsl-rl"):
        average_checkpoints([str(fake_run / "model_50.pt"), str(fake_run / "model_300.pt")])
    nan = _fake(400, float("nan"), 0)
    torch.save(nan, fake_run / "model_400.pt")
    with pytest.raises(CheckpointError, match="model_400.pt: actor entry 'w' has non-finite"):
        average_checkpoints([str(fake_run / "model_50.pt"), str(fake_run / "model_400.pt")])
    for bad in (-1, True, 1.5):
        with pytest.raises(ConfigError, match="ppo.average_from"):
            resolve_config("g1_walk", {"algo": "ppo", "ppo": {"average_from": bad}})
    empty = tmp_path_factory.mktemp("no_config")
    assert average_main(["--run", str(empty), "--from", "0"]) == 2
    assert "no config.json" in capsys.readouterr().err
    assert average_main(["--run", str(fake_run), "--from", "1000"]) == 2
    assert "0 model_<i>.pt with 1000 <= i" in capsys.readouterr().err
    assert average_main(["--run", str(fake_run), "--from", "100", "--to", "50"]) == 2
    assert "0 <= from <= to" in capsys.readouterr().err
    # --out elsewhere: a failed average leaves nothing there; another run's config.json there is an error
    target = tmp_path_factory.mktemp("target")
    assert average_main(["--run", str(fake_run), "--from", "150", "--to", "150", "--out", str(target / "m.pt")]) == 2
    assert list(target.iterdir()) == []
    (target / "config.json").write_text('{"another": "run"}')
    assert average_main(["--run", str(fake_run), "--from", "50", "--to", "100", "--out", str(target / "m.pt")]) == 2
    assert "another run's config" in capsys.readouterr().err and not (target / "m.pt").exists()
    seed1 = tmp_path_factory.mktemp("seed1")
    for it in (50, 100):
        torch.save(_fake(it, 1.0, it), seed1 / f"model_{it}.pt")
    (seed1 / "config.json").write_text('{"student_from": "another.pt"}')
    assert average_main(["--run", str(fake_run), str(seed1), "--from", "50", "--to", "100", "--out",
                         str(target / "soup.pt")]) == 2
    assert "student_from" in capsys.readouterr().err


def test_an_averaged_ppo_run_evaluates_like_its_checkpoints(tmp_path, tiny_library, capsys):
    """A tiny ppo run (rsl-rl saves model_0, _2, _4 at save_interval 2) with ppo.average_from 2
    ends by writing model_swa2-4.pt; mugen-average writes model_swa0-4.pt beside them, which
    loads as the run's actor with the mean weights; --out elsewhere copies the run's config.json
    there."""
    lib, cfg = tiny_run_files(tmp_path, tiny_library)
    cfg.write_text(json.dumps({**json.loads(cfg.read_text()), "save_interval": 2}))
    argv = ["--task", "g1_walk", "--motion-lib", str(lib), "--config", str(cfg), "--num-envs", "4", "--algo", "ppo",
            "--max-iterations", "5", "--log-dir", str(tmp_path / "runs"), "--set", "ppo.average_from=2"]
    assert train_main(argv) == 0
    (run,) = glob.glob(str(tmp_path / "runs" / "g1_walk" / "*"))
    at_end = torch.load(os.path.join(run, "model_swa2-4.pt"), weights_only=True)
    assert at_end["infos"]["averaged_iterations"] == [2, 4]
    paths = run_checkpoints(run, 0)
    assert [Path(p).name for p in paths] == ["model_0.pt", "model_2.pt", "model_4.pt"]
    capsys.readouterr()
    assert average_main(["--run", run, "--from", "0"]) == 0
    assert "3 checkpoints" in capsys.readouterr().out
    swa = load_policy(os.path.join(run, "model_swa0-4.pt"))
    assert isinstance(swa, RslRlLoadedPolicy)
    actors = [torch.load(p, weights_only=True)["actor_state_dict"] for p in paths]
    weights = 0
    for key, value in swa.actor.state_dict().items():
        if key.startswith("obs_normalizer."):  # rsl-rl's running statistics: the last checkpoint's set
            torch.testing.assert_close(value, actors[-1][key], rtol=0, atol=0)
        elif value.is_floating_point():
            torch.testing.assert_close(value, sum(a[key] for a in actors) / 3)
            weights += not torch.equal(value, actors[-1][key])
    assert weights > 0  # the weights did move over the run: the average is not the last checkpoint
    obs = {"student": torch.randn(8, swa.obs_dims["student"]), "teacher": torch.randn(8, swa.obs_dims["teacher"])}
    action, _ = swa.act(obs)
    assert action.shape == (8, 23) and torch.isfinite(action).all()
    elsewhere = tmp_path / "shipped" / "model.pt"
    assert average_main(["--run", run, "--from", "2", "--out", str(elsewhere)]) == 0
    assert (elsewhere.parent / "config.json").read_text() == Path(run, "config.json").read_text()
    assert load_policy(str(elsewhere)).iteration == 5


def test_a_soup_start_may_be_named_by_two_paths_of_the_same_file(tmp_path, capsys):
    """Runs fine-tuned from a run's checkpoint and from its byte-identical copy under models/ share
    their start; a start of other bytes does not."""
    start, copy, other = tmp_path / "model_1400.pt", tmp_path / "shipped.pt", tmp_path / "other.pt"
    start.write_bytes(b"weights")
    copy.write_bytes(b"weights")
    other.write_bytes(b"other weights")
    runs = []
    for name, source in (("s0", start), ("s1", copy), ("s2", other)):
        run = tmp_path / name
        run.mkdir()
        for it in (50, 100):
            torch.save(_fake(it, 1.0, it), run / f"model_{it}.pt")
        (run / "config.json").write_text(json.dumps({"student_from": str(source)}))
        runs.append(str(run))
    out = tmp_path / "soup" / "model.pt"
    out.parent.mkdir()
    assert average_main(["--run", runs[0], runs[1], "--from", "50", "--out", str(out)]) == 0 and out.exists()
    assert average_main(["--run", runs[0], runs[2], "--from", "50", "--out", str(tmp_path / "x" / "m.pt")]) == 2
    assert "student_from" in capsys.readouterr().err


def test_a_key_an_older_run_lacks_is_its_default_off_or_empty():
    """`SOUP_KEYS` compare a key missing from an older run's config (None) as off or empty, so the
    soup of an old and a new run needs no edit; a set value, a history of 0 too, differs."""
    from runners.average import _same

    assert _same(("env", "student_goal_lookahead"), None, []) and _same(("env", "student_last_action"), None, False)
    assert not _same(("env", "student_goal_lookahead"), None, [3])
    assert not _same(("env", "student_history"), 0, None) and not _same(("env", "teacher_history"), None, 0)
