"""End-to-end `mugen-train`: a tiny run, its run directory, resume, and one-line user errors."""

import glob
import json
import os

import pytest
import torch

from runners.train import main


def test_train_then_resume(tiny_cli, capsys):
    args, logs = tiny_cli
    assert main([*args, "--max-iterations", "2", "--run-name", "smoke", "--seed", "3"]) == 0
    (run,) = glob.glob(str(logs / "g1_walk" / "*_smoke"))
    files = os.listdir(run)
    assert {"config.json", "model_2.pt", "curves.png"} <= set(files)
    assert any(f.startswith("events.out.tfevents") for f in files)
    cfg = json.load(open(os.path.join(run, "config.json")))
    assert cfg["task"] == "g1_walk" and cfg["seed"] == 3 and cfg["num_envs"] == 4
    assert cfg["env"]["student_history"] == 5 and cfg["policy"]["emb_dim"] == 16
    out = capsys.readouterr().out
    assert "[it 1/2] pretrain" in out and "[it 2/2] warmup" in out  # plain lines: stdout is not a TTY

    assert main([*args, "--max-iterations", "3", "--resume", "latest"]) == 0
    assert torch.load(os.path.join(run, "model_3.pt"), weights_only=True)["iter"] == 3
    assert "[it 3/3] distill" in capsys.readouterr().out
    assert main([*args, "--max-iterations", "4", "--resume", os.path.join(run, "model_2.pt")]) == 0
    assert torch.load(os.path.join(run, "model_4.pt"), weights_only=True)["iter"] == 4
    assert len(glob.glob(str(logs / "g1_walk" / "*"))) == 1  # resumed in the same run dir

    # a checkpoint outside --log-dir (a shipped model) starts a new run and stays untouched
    shipped = logs.parent / "models" / "model_4.pt"
    shipped.parent.mkdir()
    shipped.write_bytes(open(os.path.join(run, "model_4.pt"), "rb").read())
    assert main([*args, "--max-iterations", "5", "--resume", str(shipped), "--run-name", "tuned"]) == 0
    assert os.listdir(shipped.parent) == ["model_4.pt"]
    (new_run,) = glob.glob(str(logs / "g1_walk" / "*_tuned"))
    assert torch.load(os.path.join(new_run, "model_5.pt"), weights_only=True)["iter"] == 5


@pytest.mark.parametrize("extra, message", [
    (["--task", "g1_fly"], "unknown task 'g1_fly'"),
    (["--task", "g1_walk", "--resume", "missing.pt"], "checkpoint not found: missing.pt"),
    (["--task", "g1_walk", "--resume", "latest"], "no readable checkpoint of task 'g1_walk'"),
    (["--task", "g1_lafan1_ablation", "--motion-dir", "/nonexistent"], "needs the LAFAN1 G1 motions"),
    (["--task", "g1_walk", "--config", "missing.json"], "config file not found"),
])
def test_user_errors_are_one_line(extra, message, tmp_path, capsys, monkeypatch):
    monkeypatch.delenv("MUGEN_MOTION_DIR", raising=False)
    assert main([*extra, "--log-dir", str(tmp_path / "runs")]) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1 and "Traceback" not in err
    assert not (tmp_path / "runs").exists()  # nothing left behind


def test_unknown_config_key_is_a_user_error(tiny_cli, tmp_path, capsys):
    args, logs = tiny_cli
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"algorithm": {"learning_rat": 1e-3}}))
    assert main([*args, "--config", str(bad)]) == 2
    assert "unknown config key 'algorithm.learning_rat'" in capsys.readouterr().err
