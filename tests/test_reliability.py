"""No silent wrong result: non-finite policies, atomic files, interrupted and corrupt runs."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest
import torch
from evalkit import tiny_checkpoint, tiny_library_file, tiny_onnx

from mugen_gym.env import MuGenG1TrackingVecEnv
from mugen_gym.files import atomic_path, clean_stale_temps


@pytest.fixture(scope="module")
def nan_checkpoint(root):
    """The tiny checkpoint with every weight of its deployed student NaN."""
    ckpt = torch.load(tiny_checkpoint(root), weights_only=True)
    for k, v in ckpt["algorithm"]["student_average"].items():
        if v.is_floating_point() and not k.startswith("bottleneck."):
            v.fill_(float("nan"))
    path = root / "nan" / "model_3.pt"
    path.parent.mkdir(exist_ok=True)
    torch.save(ckpt, path)
    return path


def test_env_reports_nonfinite_actions_and_keeps_the_physics_finite(tiny_library):
    env = MuGenG1TrackingVecEnv(3, motion_lib=tiny_library)
    env.reset(seed=0)
    actions = torch.zeros(3, 23)
    actions[1, 4] = float("nan")
    actions[2, 0] = float("inf")
    _, reward, _, _, info = env.step_tensors(actions)
    assert info["nonfinite_action"].tolist() == [False, True, True]
    assert info["log"]["Episode/nonfinite_actions"] == 2.0
    assert np.isfinite(env.sim.state).all() and torch.isfinite(reward).all()
    env.close()


def test_eval_fails_envs_of_a_nan_policy_and_says_so(nan_checkpoint, root, capsys):
    from runners.eval import main as eval_main

    out = root / "nan_eval.json"
    assert eval_main(["--checkpoint", str(nan_checkpoint), "--motions", str(tiny_library_file(root)),
                      "--num-envs", "2", "--max-frames", "10", "--json", str(out)]) == 0
    report = json.loads(out.read_text())
    assert report["seen"]["SR"] == 0.0 and report["unseen"]["SR"] == 0.0  # not 1.0, as before
    assert report["seen"]["nonfinite_envs"] == 4
    assert "non-finite (NaN / inf) actions in 4 envs" in capsys.readouterr().err


def test_export_refuses_nonfinite_weights(nan_checkpoint, tmp_path, capsys):
    from runners.export import main as export_main

    assert export_main(["--checkpoint", str(nan_checkpoint), "--out", str(tmp_path / "p.onnx")]) == 2
    err = capsys.readouterr().err
    assert "non-finite weights" in err and err.count("\n") == 1
    assert not (tmp_path / "p.onnx").exists()


def test_export_honours_opset_or_says_it_cannot(root, tmp_path, capsys):
    import onnx

    from runners.export import main as export_main

    ckpt = str(tiny_checkpoint(root))
    assert export_main(["--checkpoint", ckpt, "--out", str(tmp_path / "p17.onnx"), "--opset", "17"]) == 0
    assert [o.version for o in onnx.load(str(tmp_path / "p17.onnx")).opset_import if o.domain in ("", "ai.onnx")] == [17]
    assert export_main(["--checkpoint", ckpt, "--out", str(tmp_path / "p9.onnx"), "--opset", "9"]) == 2
    assert "--opset 9" in capsys.readouterr().err and not (tmp_path / "p9.onnx").exists()
    mode = os.stat(tmp_path / "p17.onnx").st_mode & 0o777
    assert mode == os.stat(tmp_path / "p17.json").st_mode & 0o777  # not mkstemp's 0600


def test_deploy_stops_on_a_nonfinite_action(root, tmp_path):
    import onnx
    from onnx import numpy_helper

    from mugen_gym.deploy.reference import reference_from_library
    from mugen_gym.deploy.sim2sim import DeployConfig, DeployError, OnnxPolicy, Sim2Sim
    from mugen_gym.motion.library import MotionLibrary

    model = onnx.load(str(tiny_onnx(root)))
    for init in model.graph.initializer:
        arr = numpy_helper.to_array(init)
        if arr.dtype == np.float32 and arr.size > 100:
            init.CopyFrom(numpy_helper.from_array(np.full_like(arr, np.nan), init.name))
    bad = tmp_path / "nan.onnx"
    onnx.save(model, str(bad))
    (tmp_path / "nan.json").write_text((tiny_onnx(root).with_suffix(".json")).read_text())
    ref = reference_from_library(MotionLibrary.load(tiny_library_file(root)), "glide")
    with pytest.raises(DeployError, match="non-finite action"):
        Sim2Sim(OnnxPolicy(str(bad)), ref, cfg=DeployConfig(interp_seconds=0.1)).run()


def test_atomic_path_leaves_the_old_file_or_none(tmp_path):
    target = tmp_path / "model.pt"
    target.write_bytes(b"old")
    with pytest.raises(RuntimeError):
        with atomic_path(str(target)) as tmp:
            with open(tmp, "wb") as f:
                f.write(b"half")
            raise RuntimeError("killed mid-write")
    assert target.read_bytes() == b"old" and os.listdir(tmp_path) == ["model.pt"]
    stale = tmp_path / ".tmp_abc.pt"
    stale.write_bytes(b"x")
    os.utime(stale, (0, 0))
    assert clean_stale_temps(str(tmp_path)) == [str(stale)] and not stale.exists()


# ---------------------------------------------------------------------- interrupted and crashed runs
@pytest.fixture
def tiny_cli(tmp_path, tiny_library):
    from conftest import tiny_train_config
    from test_baselines import TINY_PPO

    lib = tmp_path / "tiny_lib.npz"
    tiny_library.save(lib)
    cfg = tmp_path / "tiny.json"
    cfg.write_text(json.dumps({**tiny_train_config(), "ppo": TINY_PPO}))
    logs = tmp_path / "runs"
    return ["--task", "g1_walk", "--motion-lib", str(lib), "--config", str(cfg), "--num-envs", "4",
            "--log-dir", str(logs)], logs


def _interrupt_after(monkeypatch, algo, iterations):
    """Raise KeyboardInterrupt (as a SIGTERM does, through train's handler) once `iterations`
    iterations finished: between iterations, like a kill at a random moment of a long run."""
    import signal

    if algo == "ppo":
        from mugen_rl import ppo

        original = ppo.make_runner

        def make(*a, **k):
            runner = original(*a, **k)
            runner.iteration_callbacks.append(
                lambda r, it, *_: os.kill(os.getpid(), signal.SIGTERM) if it + 1 >= iterations else None)
            return runner

        monkeypatch.setattr(ppo, "make_runner", make)
    else:
        from mugen_rl.runner import MuGenRunner

        original = MuGenRunner.learn

        def learn(self, n):
            self.on_iteration = lambda s: os.kill(os.getpid(), signal.SIGTERM) if s["it"] + 1 >= iterations else None
            return original(self, n)

        monkeypatch.setattr(MuGenRunner, "learn", learn)


@pytest.mark.parametrize("algo", ["mugen", "ppo"])
def test_killed_run_resumes_at_the_next_iteration(tiny_cli, algo, monkeypatch, capsys):
    from runners.train import main

    args, logs = tiny_cli
    with monkeypatch.context() as m:
        _interrupt_after(m, algo, 2)
        assert main([*args, "--algo", algo, "--max-iterations", "5"]) == 130
    (run,) = logs.glob("g1_walk/*")
    saved = "model_2.pt" if algo == "mugen" else "model_1.pt"  # rsl-rl names by the last index
    assert (run / saved).is_file(), os.listdir(run)
    assert main([*args, "--algo", algo, "--max-iterations", "3", "--resume", "latest"]) == 0
    out = capsys.readouterr().out
    assert ("at iteration 2" in out) if algo == "mugen" else ("after 2 iterations" in out)
    last = torch.load(run / ("model_3.pt" if algo == "mugen" else "model_2.pt"), weights_only=True)
    assert last["iter"] == (3 if algo == "mugen" else 2)


@pytest.mark.parametrize("algo", ["mugen", "ppo"])
def test_crash_inside_a_checkpoint_write_keeps_a_resumable_run(tiny_cli, algo, monkeypatch, capsys):
    """A crash while a checkpoint is written leaves no partial file: the previous checkpoints
    stay readable and --resume latest continues from the newest of them. A truncated file (an
    older writer's) is skipped with a warning."""
    from runners.train import main

    args, logs = tiny_cli
    assert main([*args, "--algo", algo, "--max-iterations", "2"]) == 0
    (run,) = logs.glob("g1_walk/*")
    before = sorted(p.name for p in run.glob("model_*.pt"))
    real_save = torch.save

    def crashing_save(obj, f, *a, **k):
        with open(f, "wb") as out:
            out.write(b"half a checkpoint")
        raise OSError("No space left on device")

    with monkeypatch.context() as m:
        m.setattr(torch, "save", crashing_save)
        with pytest.raises(OSError):
            main([*args, "--algo", algo, "--max-iterations", "3", "--resume", "latest"])
    assert sorted(p.name for p in run.glob("model_*.pt")) == before  # nothing half-written
    assert not list(run.glob(".tmp_*"))
    (run / "model_9.pt").write_bytes(b"truncated by an old crash")
    assert real_save is torch.save
    capsys.readouterr()
    assert main([*args, "--algo", algo, "--max-iterations", "3", "--resume", "latest"]) == 0
    captured = capsys.readouterr()
    assert "skipping unreadable" in captured.err and "model_9.pt" in captured.err


def test_run_name_cannot_leave_the_log_dir(tiny_cli, capsys):
    from runners.train import main

    args, logs = tiny_cli
    assert main([*args, "--run-name", "../outside", "--max-iterations", "1"]) == 2
    assert "--run-name" in capsys.readouterr().err and not logs.exists()
