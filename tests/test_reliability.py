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
    opsets = onnx.load(str(tmp_path / "p17.onnx")).opset_import
    assert [o.version for o in opsets if o.domain in ("", "ai.onnx")] == [17]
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


def _signal_inside_update(monkeypatch, algo, call, times):
    """Send SIGTERM `times` times from inside the `call`-th learning update (1-based): a kill
    that lands while the networks are being updated."""
    import signal

    calls = []

    def wrap(update):
        def inside(*a, **k):
            calls.append(1)
            if len(calls) == call:
                for _ in range(times):
                    os.kill(os.getpid(), signal.SIGTERM)
            return update(*a, **k)
        return inside

    if algo == "ppo":
        from mugen_rl import ppo

        original = ppo.make_runner

        def make(*a, **k):
            runner = original(*a, **k)
            runner.alg.update = wrap(runner.alg.update)
            return runner

        monkeypatch.setattr(ppo, "make_runner", make)
    else:
        from mugen_rl.runner import MuGenRunner

        monkeypatch.setattr(MuGenRunner, "update", wrap(MuGenRunner.update))


@pytest.mark.parametrize("algo", ["mugen", "ppo"])
def test_a_kill_inside_an_update_saves_that_whole_iteration(tiny_cli, algo, monkeypatch, capsys):
    """The first SIGTERM lets the iteration under way finish: the checkpoint is of whole
    iterations (never networks caught mid-update under the previous iteration's name)."""
    from runners.train import main

    args, logs = tiny_cli
    with monkeypatch.context() as m:
        _signal_inside_update(m, algo, call=2, times=1)
        assert main([*args, "--algo", algo, "--max-iterations", "5"]) == 130
    (run,) = logs.glob("g1_walk/*")
    expected = ["model_2.pt"] if algo == "mugen" else ["model_0.pt", "model_1.pt"]  # ppo: model_0 periodic
    assert sorted(p.name for p in run.glob("model_*.pt")) == expected
    assert torch.load(run / expected[-1], weights_only=True)["iter"] == (2 if algo == "mugen" else 1)
    assert "stopping after this iteration" in capsys.readouterr().err


@pytest.mark.parametrize("algo", ["mugen", "ppo"])
def test_a_second_kill_aborts_at_once_and_saves_nothing_half_done(tiny_cli, algo, monkeypatch, capsys):
    from runners.train import main

    args, logs = tiny_cli
    with monkeypatch.context() as m:
        _signal_inside_update(m, algo, call=2, times=2)
        assert main([*args, "--algo", algo, "--max-iterations", "5"]) == 130
    (run,) = logs.glob("g1_walk/*")
    expected = [] if algo == "mugen" else ["model_0.pt"]  # save_interval 100: only rsl-rl's model_0 before
    assert sorted(p.name for p in run.glob("model_*.pt")) == expected
    assert "aborted inside an iteration" in capsys.readouterr().err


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


# ---------------------------------------------------------------------- the bad-input corpus and fuzzing
import badinputs  # noqa: E402
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from mugen_gym.motion.clip import MotionFormatError  # noqa: E402
from mugen_gym.motion.csv_io import load_lafan1_csv  # noqa: E402
from mugen_gym.motion.library import MotionLibrary  # noqa: E402
from mugen_rl.checkpoints import CheckpointError, load_checkpoint  # noqa: E402
from mugen_rl.config import ConfigError, resolve_config  # noqa: E402


def _one_line(err: BaseException, fragment: str, path=None):
    text = str(err)
    assert "\n" not in text.strip() and fragment in text, text
    if path is not None:
        assert str(path) in text, text


@pytest.mark.parametrize("case", badinputs.CSV_CASES, ids=[c[0] for c in badinputs.CSV_CASES])
def test_bad_csv_gives_a_one_line_error_naming_the_file(case, tmp_path):
    name, content, fragment = case
    path = tmp_path / f"{name}.csv"
    path.write_bytes(content.encode("latin-1") if name == "binary" else content.encode())
    with pytest.raises(MotionFormatError) as e:
        load_lafan1_csv(path)
    _one_line(e.value, fragment, path)


@pytest.mark.parametrize("case", badinputs.npz_cases(), ids=[c[0] for c in badinputs.npz_cases()])
def test_bad_motion_library_gives_a_one_line_error(case, tmp_path):
    name, content, fragment = case
    path = tmp_path / f"{name}.npz"
    path.write_bytes(content)
    with pytest.raises(MotionFormatError) as e:
        MotionLibrary.load(path)
    _one_line(e.value, fragment, path)


def test_implausible_references_are_refused(robot):
    from conftest import synthetic_clip

    from mugen_gym.deploy.reference import Reference, ReferenceFormatError

    clip = synthetic_clip(robot, "spin", 0.0, 20)
    clip.joint_pos[7, 3] = 50.0  # a knee at 50 rad
    with pytest.raises(MotionFormatError, match="spin: frame 7, joint .* at 50 rad"):
        MotionLibrary.from_clips([clip], robot)
    clip = synthetic_clip(robot, "teleport", 0.0, 20)
    clip.root_pos[12:, 0] += 1000.0  # a 1000 m root jump
    with pytest.raises(MotionFormatError, match="teleport: the root moves 1e\\+03 m between frames 11 and 12"):
        MotionLibrary.from_clips([clip], robot)
    lib = MotionLibrary.from_clips([synthetic_clip(robot, "ok", 0.3, 20)], robot)
    from mugen_gym.deploy.reference import reference_from_library

    ref = reference_from_library(lib, "ok")
    with pytest.raises(ReferenceFormatError, match="joint left_hip_pitch_joint at 49.9 rad"):
        Reference(ref.name, ref.fps, ref.joint_names, ref.joint_pos + 50.0, ref.joint_vel, ref.root_pos,
                  ref.root_quat, ref.root_lin_vel, ref.root_ang_vel)


def test_corrupt_motion_cache_is_rebuilt_with_a_warning(robot, tmp_path):
    from conftest import synthetic_clip

    clips = [synthetic_clip(robot, "glide", 0.3, 20)]
    first = MotionLibrary.from_clips(clips, robot, cache_dir=tmp_path)
    (cache,) = tmp_path.glob("motionlib-*.npz")
    cache.write_bytes(cache.read_bytes()[:100])  # a crash mid-write of an older version
    with pytest.warns(UserWarning, match="rebuilding the motion cache"):
        again = MotionLibrary.from_clips(clips, robot, cache_dir=tmp_path)
    assert torch.equal(first.body_pos, again.body_pos)
    MotionLibrary.load(cache)  # rewritten whole


@pytest.fixture(scope="module")
def valid_checkpoint_bytes(root):
    return tiny_checkpoint(root).read_bytes()


def test_bad_checkpoints_give_one_line_errors(valid_checkpoint_bytes, tmp_path, capsys):
    for name, content, fragment in badinputs.checkpoint_cases(valid_checkpoint_bytes):
        path = tmp_path / f"{name}.pt"
        path.write_bytes(content)
        with pytest.raises(CheckpointError) as e:
            load_checkpoint(str(path))
        _one_line(e.value, fragment, path)
    assert "this ran" not in capsys.readouterr().out  # weights_only: the pickle's code never ran


@pytest.mark.parametrize("case", badinputs.CONFIG_CASES, ids=[c[0] for c in badinputs.CONFIG_CASES])
def test_bad_config_values_are_rejected_before_a_run(case, tmp_path, tiny_library, capsys):
    name, override, fragment = case
    with pytest.raises(ConfigError) as e:
        resolve_config("g1_walk", override)
    _one_line(e.value, fragment)
    from runners.train import main

    cfg = tmp_path / "bad.json"
    cfg.write_text(json.dumps(override))
    logs = tmp_path / "runs"
    assert main(["--task", "g1_walk", "--config", str(cfg), "--log-dir", str(logs)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("mugen-train: error: ") and err.count("\n") == 1 and not logs.exists()


def test_unwritable_outputs_fail_before_the_work(root, tmp_path, capsys):
    from runners.eval import main as eval_main
    from runners.train import main as train_main

    blocker = tmp_path / "file"
    blocker.write_text("a file, not a folder")
    assert train_main(["--task", "g1_walk", "--log-dir", str(blocker / "runs"), "--max-iterations", "1"]) == 2
    assert "is a file, not a folder" in capsys.readouterr().err
    assert eval_main(["--checkpoint", str(tiny_checkpoint(root)), "--json", str(blocker / "r.json")]) == 2
    assert "--json" in capsys.readouterr().err


_SETTINGS = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])


@_SETTINGS
@given(row=st.integers(0, 4), col=st.integers(0, 35),
       value=st.one_of(st.floats(allow_nan=True, allow_infinity=True).map(repr), st.text(max_size=6),
                       st.sampled_from(["1e39", "-1e300", "", " ", "0x10", "1,2"])))
def test_fuzzed_csv_loads_or_gives_the_projects_error(tmp_path, row, col, value):
    rows = [badinputs.GOOD_ROW.split(",") for _ in range(5)]
    rows[row][col] = value
    path = tmp_path / "fuzz.csv"
    path.write_text("\n".join(",".join(r) for r in rows) + "\n", errors="surrogatepass")
    try:
        clip = load_lafan1_csv(path)
    except MotionFormatError as e:
        assert "\n" not in str(e).strip() and str(path) in str(e)
        return
    assert np.isfinite(clip.joint_pos.astype(np.float32)).all()  # loaded: then it is usable


@_SETTINGS
@given(key=st.sampled_from(list(badinputs.library_arrays())),
       value=st.one_of(st.just(np.array([np.nan], np.float32)), st.just(np.zeros((2, 2))),
                       st.just(np.array(["x"])), st.just(np.array(7)), st.just(np.full((4, 23), 1e39)),
                       st.just(np.zeros((4, 24, 3), np.float16))))
def test_fuzzed_motion_library_loads_or_gives_the_projects_error(tmp_path, key, value):
    arrays = {**badinputs.library_arrays(), key: value}
    path = tmp_path / "fuzz.npz"
    path.write_bytes(badinputs._npz_bytes(**arrays))
    try:
        lib = MotionLibrary.load(path)
    except MotionFormatError as e:
        assert "\n" not in str(e).strip()
        return
    assert all(torch.isfinite(getattr(lib, k)).all() for k in ("joint_pos", "body_pos"))


@_SETTINGS
@given(content=st.binary(max_size=200))
def test_fuzzed_checkpoint_bytes_give_the_projects_error(tmp_path, content):
    path = tmp_path / "fuzz.pt"
    path.write_bytes(content)
    with pytest.raises(CheckpointError):
        load_checkpoint(str(path))


@_SETTINGS
@given(section=st.sampled_from([None, "env", "algorithm", "schedule", "policy"]),
       key=st.sampled_from(["num_envs", "seed", "substeps", "teacher_history", "segment_length", "milestones",
                            "learning_rate", "max_iterations", "bogus"]),
       value=st.one_of(st.integers(-5, 5), st.floats(allow_nan=True), st.text(max_size=3), st.none(),
                       st.lists(st.integers(-2, 9), max_size=4)))
def test_fuzzed_config_overrides_resolve_or_give_the_projects_error(section, key, value):
    override = {key: value} if section is None else {section: {key: value}}
    try:
        resolve_config("g1_walk", override)
    except ConfigError as e:
        assert "\n" not in str(e).strip()


def test_deploy_rejects_nan_durations(root, tmp_path, capsys):
    from runners.deploy import main as deploy_main

    onnx_path = str(tiny_onnx(root))
    for flag in ("--seconds", "--interp-seconds"):
        assert deploy_main(["--onnx", onnx_path, "--task", "g1_walk", "--clip", "stand", flag, "nan"]) == 2
        err = capsys.readouterr().err
        assert flag in err and err.count("\n") == 1
