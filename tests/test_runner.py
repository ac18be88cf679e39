"""Behaviour of mugen_rl.runner: checkpoints (atomic, weights_only, resume), errors, logging."""

import glob
import os

import pytest
import torch
from conftest import count_host_reads, rollout_step_reads, tiny_train_config

from mugen_gym.observation_layout import STUDENT_FRAME_DIM
from mugen_rl.checkpoints import CHECKPOINT_FORMAT, CheckpointError
from mugen_rl.runner import MuGenRunner


def quiet(runner: MuGenRunner) -> MuGenRunner:
    runner.on_iteration = lambda summary: None
    return runner


def test_save_load_gives_identical_inference(make_env, tmp_path):
    a = quiet(MuGenRunner(make_env(), tiny_train_config(), log_dir=str(tmp_path)))
    a.learn(3)  # pretrain, warmup, distill: every module trained
    path = str(tmp_path / "model_3.pt")
    assert os.path.isfile(path)
    env_b = make_env()
    b = quiet(MuGenRunner(env_b, tiny_train_config(seed=5)))
    obs = env_b.get_observations()
    for role in ("teacher", "student"):
        assert not torch.equal(a.get_inference_policy(role)(obs), b.get_inference_policy(role)(obs))
    b.load(path)
    assert b.current_learning_iteration == 3
    for role in ("teacher", "student"):
        pa, pb = a.get_inference_policy(role), b.get_inference_policy(role)
        assert torch.equal(pa(obs), pb(obs)) and pa(obs).shape == (4, 23)
    for k, v in a.alg.world_model.state_dict().items():  # incl. the normalization buffers
        assert torch.equal(v, b.alg.world_model.state_dict()[k]), k
    assert torch.equal(a.alg.codebook.ema_count, b.alg.codebook.ema_count)
    assert b.alg.initialized and b.history["iteration"] == [0.0, 1.0, 2.0]


def test_inference_student_is_the_average(make_env):
    runner = quiet(MuGenRunner(make_env(), tiny_train_config(
        algorithm={**tiny_train_config()["algorithm"], "student_average_decay": 0.9})))
    runner.learn(3)  # iterations 1, 2 train the student: two averaging steps
    assert runner.alg.average_updates == 2
    obs = runner.env.get_observations()
    s = runner.alg.split_student(obs["student"])
    with torch.no_grad():
        average, live = runner.alg.student_average(*s).mean, runner.alg.student.eval()(*s).mean
    acted = runner.get_inference_policy("student")(obs)
    assert torch.equal(acted, average) and not torch.equal(acted, live)


def test_inference_teacher_is_the_average_frozen_at_ms2(make_env):
    runner = quiet(MuGenRunner(make_env(), tiny_train_config(
        algorithm={**tiny_train_config()["algorithm"], "teacher_average_decay": 0.5})))
    runner.learn(2)  # milestones [1, 2, 4]: iterations 0, 1 train the teacher, two averaging steps
    alg = runner.alg
    assert alg.teacher_average_updates == 2
    obs = runner.env.get_observations()
    t = alg.split_teacher(obs["teacher"])
    with torch.no_grad():
        average, live = alg.teacher_average(*t).mean, alg.teacher.eval()(*t).mean
    acted = runner.get_inference_policy("teacher")(obs)
    assert torch.equal(acted, average) and not torch.equal(acted, live)
    runner.learn(2)  # distill: the frozen teacher, and the one that labels the records, is that average
    assert alg.teacher_average_updates == 2
    n = min(runner.buffer.steps_written, runner.buffer.capacity)
    held = runner.buffer.data["obs.teacher"][:n]
    with torch.no_grad():
        frozen = alg.teacher.eval()(*t).mean
        labels = alg.teacher_average(*alg.split_teacher(held)).mean
    torch.testing.assert_close(frozen, average)
    torch.testing.assert_close(runner.buffer.data["target.mean"][:n], labels)


def test_student_trains_on_redrawn_noise(make_env):
    runner = quiet(MuGenRunner(make_env(), tiny_train_config(
        algorithm={**tiny_train_config()["algorithm"], "resample_student_noise": True})))
    calls, resample = [], runner.alg.resample_student_noise
    runner.alg.resample_student_noise = lambda obs, noise: calls.append(noise.shape) or resample(obs, noise)
    runner.learn(3)  # iterations 1, 2 train the student, one update each
    noise = runner.buffer.data["obs.student_noise"]
    assert noise.shape[-1] == 6 * STUDENT_FRAME_DIM and noise.abs().max() > 0
    assert calls == [torch.Size([8, 4, 6 * STUDENT_FRAME_DIM])] * 2  # student_batch_size x student_horizon
    assert all(torch.isfinite(torch.tensor(runner.history["loss/student"][1:])))


def test_interrupted_run_resumes_at_the_right_iteration(make_env, tmp_path):
    run = tmp_path / "run"
    a = quiet(MuGenRunner(make_env(), tiny_train_config(), log_dir=str(run)))
    a.learn(2)
    assert torch.load(run / "model_2.pt", weights_only=True)["iter"] == 2
    del a  # "killed" after two iterations
    b = quiet(MuGenRunner(make_env(), tiny_train_config(), log_dir=str(run)))
    b.load(str(run / "model_2.pt"))
    b.learn(1)
    assert b.current_learning_iteration == 3
    ckpt = torch.load(run / "model_3.pt", weights_only=True)
    assert ckpt["iter"] == 3 and ckpt["history"]["iteration"] == [0.0, 1.0, 2.0]
    c = quiet(MuGenRunner(make_env(), tiny_train_config()))
    c.learn(3)
    assert c.current_learning_iteration == b.current_learning_iteration


def test_resume_restores_the_adaptive_sampler(make_env, tmp_path):
    """The fall statistics travel in MuGen's and PPO's checkpoints, so a resumed run starts its
    segments where the interrupted one would have."""
    from mugen_rl import ppo
    from mugen_rl.config import resolve_config

    sampling = {"adaptive_sampling": {"enabled": True}}
    a = quiet(MuGenRunner(make_env(**sampling), tiny_train_config()))
    a.learn(1)
    sampler = a.env.unwrapped.sampler  # its statistics are inference tensors (the env steps in inference mode)
    sampler.failures = sampler.failures + torch.linspace(0, 1, sampler.num_bins, dtype=torch.float64)
    a.save(str(tmp_path / "mugen.pt"))
    b = quiet(MuGenRunner(make_env(**sampling), tiny_train_config()))
    b.load(str(tmp_path / "mugen.pt"))
    assert torch.equal(b.env.unwrapped.sampler.failures, a.env.unwrapped.sampler.failures)

    cfg = resolve_config("g1_walk", {"algo": "ppo", "num_steps_per_env": 4})
    p = ppo.make_runner(make_env(**sampling), cfg)
    p.learn(1)
    p.env.unwrapped.sampler.failures = p.env.unwrapped.sampler.failures + 0.5
    p.save(str(tmp_path / "ppo.pt"))
    q = ppo.make_runner(make_env(**sampling), cfg)
    ppo.resume(q, str(tmp_path / "ppo.pt"))
    assert torch.equal(q.env.unwrapped.sampler.failures, p.env.unwrapped.sampler.failures)


def test_save_interval_and_rng_restore(make_env, tmp_path):
    r = quiet(MuGenRunner(make_env(), tiny_train_config(save_interval=2), log_dir=str(tmp_path)))
    r.learn(3)
    events = [os.path.basename(f) for f in glob.glob(str(tmp_path / "events.*"))]
    assert len(events) == 1
    assert sorted(set(os.listdir(tmp_path)) - {"git"}) == sorted(["model_2.pt", "model_3.pt", "curves.png", *events])
    r.save(str(tmp_path / "x.pt"))
    expected = torch.rand(5)
    r.load(str(tmp_path / "x.pt"))
    assert torch.equal(torch.rand(5), expected)


def test_atomic_save_leaves_no_temp_files(make_env, tmp_path, monkeypatch):
    r = quiet(MuGenRunner(make_env(), tiny_train_config()))
    r.learn(1)
    r.save(str(tmp_path / "model_1.pt"))
    assert sorted(os.listdir(tmp_path)) == ["curves.png", "model_1.pt"]

    def broken_save(obj, f):
        with open(f, "wb") as out:
            out.write(b"partial")
        raise OSError("disk full")

    monkeypatch.setattr(torch, "save", broken_save)
    with pytest.raises(OSError, match="disk full"):
        r.save(str(tmp_path / "model_2.pt"))
    assert sorted(os.listdir(tmp_path)) == ["curves.png", "model_1.pt"]  # no temp file, no partial target


def test_checkpoint_is_weights_only_and_complete(make_env, tmp_path):
    r = quiet(MuGenRunner(make_env(), tiny_train_config()))
    r.learn(2)
    r.save(str(tmp_path / "m.pt"))
    ckpt = torch.load(tmp_path / "m.pt", weights_only=True)
    assert ckpt["format"] == CHECKPOINT_FORMAT and ckpt["iter"] == 2
    assert set(ckpt["algorithm"]["models"]) == {"world_model", "teacher", "student", "prior"}
    assert set(ckpt["algorithm"]["optimizers"]) == {"world_model", "teacher", "student", "prior"}
    assert {"bottleneck.codebook", "bottleneck.ema_count", "bottleneck.ema_sum"} <= set(
        ckpt["algorithm"]["models"]["teacher"])
    assert {"in_mean", "in_std", "out_mean", "out_std"} <= set(ckpt["algorithm"]["models"]["world_model"])
    assert set(ckpt["rng"]) >= {"torch", "numpy", "python"}
    assert ckpt["obs_dims"] == {"teacher": 722, "student": 367, "actions": 23, "teacher_history": 0,
                                "student_history": 5}
    assert len(ckpt["joint_names"]) == 23 and ckpt["config"]["num_envs"] == 4


def test_load_errors_are_clear(make_env, tmp_path):
    r = quiet(MuGenRunner(make_env(), tiny_train_config()))
    with pytest.raises(CheckpointError, match="checkpoint not found: .*nope.pt"):
        r.load(str(tmp_path / "nope.pt"))
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="not a readable checkpoint"):
        r.load(str(tmp_path / "junk.pt"))
    r.learn(1)
    r.save(str(tmp_path / "m.pt"))
    other = quiet(MuGenRunner(make_env(student_history=2), tiny_train_config()))
    with pytest.raises(CheckpointError,
                       match=r"checkpoint made for obs dims .*'student': 367.*env has .*'student': 211"):
        other.load(str(tmp_path / "m.pt"))
    ckpt = torch.load(tmp_path / "m.pt", weights_only=True)
    ckpt["joint_names"] = ckpt["joint_names"][::-1]
    torch.save(ckpt, tmp_path / "joints.pt")
    with pytest.raises(CheckpointError, match="checkpoint made for joints"):
        r.load(str(tmp_path / "joints.pt"))
    bigger = quiet(MuGenRunner(make_env(), tiny_train_config(world_model={"hidden": [64, 64]})))
    with pytest.raises(CheckpointError, match="networks do not match this config"):
        bigger.load(str(tmp_path / "m.pt"))


def test_tensorboard_tags(make_env, tmp_path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    r = quiet(MuGenRunner(make_env(), tiny_train_config(), log_dir=str(tmp_path)))
    r.learn(3)
    acc = EventAccumulator(str(tmp_path))
    acc.Reload()
    tags = set(acc.Tags()["scalars"])
    expected = {"Loss/world_model", "Loss/teacher", "Loss/teacher_rec", "Loss/student", "Loss/student_bc",
                "Loss/student_align", "Loss/prior", "Performance/steps_per_second", "Performance/collection_time",
                "Performance/learning_time",
                "WorldModel/error_h1", "Codebook/perplexity", "Codebook/dead_codes", "Schedule/teacher_prob",
                "Schedule/stage", "Episode/sim_resets"}
    assert expected <= tags, expected - tags
    assert [e.value for e in acc.Scalars("Schedule/stage")] == [0.0, 1.0, 2.0]


def test_updates_read_nothing_back_per_update(make_env, monkeypatch):
    """GPU readiness: an iteration's updates read values back to the host (a device sync on a
    GPU) a fixed number of times, however many updates and rollout steps it runs: none inside
    the update loops or the rollouts through the world model."""
    r = quiet(MuGenRunner(make_env(), tiny_train_config()))
    r.learn(3)  # buffer filled, normalization and codebook initialized
    reads = count_host_reads(monkeypatch)
    a = r.cfg["algorithm"]
    for stage in ("pretrain", "warmup", "distill"):
        found = {}
        for n, horizon in ((1, 4), (3, 8)):
            a.update(num_wm_updates=n, num_teacher_updates=n, num_student_updates=n, num_prior_updates=n,
                     wm_horizon=horizon, teacher_horizon=horizon, student_horizon=horizon)
            reads["n"] = 0
            r.update(stage)
            found[n] = reads["n"]
        assert found[1] == found[3], (stage, found)


def test_adaptive_sampling_starts_at_its_scheduled_iteration(make_env):
    env = make_env(adaptive_sampling={"enabled": True})
    runner = MuGenRunner(env, tiny_train_config(schedule={"milestones": [1, 2, 4], "adaptive_sampling_from": 2}))
    active = []
    runner.on_iteration = lambda summary: active.append(env.unwrapped.sampler.active)
    runner.learn(4)
    assert active == [False, False, True, True]


@pytest.mark.parametrize("p_teacher", [1.0, 0.5, 0.0])
def test_a_rollout_step_reads_back_only_the_env_ids_to_restart(make_env, monkeypatch, p_teacher):
    """GPU readiness of the env and the collection loop: a control step (policy, env step with
    rewards, terminations, resets, domain randomization and adaptive sampling, buffer, episode
    logging) reads back two index sets, the envs whose segment ran out and the envs that
    ended (``nonzero``, as mjlab's command resampling and resets do); the logging's values
    stay on the device until the iteration's summary. What this sees: Python-level reads
    (a CUDA run would check the C++ ones with ``torch.cuda.set_sync_debug_mode``; none is
    known: the code avoids ``bincount`` and per-step constant copies). Not counted: the CPU backend
    (`mugen_gym/sim.py`), whose state and models are MuJoCo's host arrays by nature; the Warp
    backend is counted whole (`tests/test_warp.py`)."""
    env = make_env(num_envs=8, segment_length=2, max_episode_length=3, adaptive_sampling={"enabled": True})
    assert env.unwrapped.sampler is not None
    assert rollout_step_reads(env, monkeypatch, p_teacher, exempt=("mugen_gym/sim.py",)) == 2


def test_frozen_teacher_targets_are_stored_once_per_record(make_env, monkeypatch):
    """Without teacher updates (distill on) the student's targets come with the records: every
    held record labelled by the frozen teacher (the values it gives now), each labelled once; a
    stage in which the teacher trains makes the next frozen one relabel everything."""
    r = quiet(MuGenRunner(make_env(), tiny_train_config()))
    r.learn(2)  # pretrain, warmup: no stored targets
    assert not r.buffer.derived and r._targets_upto is None
    labelled = []
    targets = r.alg.teacher_targets
    monkeypatch.setattr(r.alg, "teacher_targets", lambda obs: labelled.append(obs.shape[:2]) or targets(obs))
    r.learn(2)  # distill x 2: the 24 held steps (16 + the 8 just collected), then the 8 new ones
    assert [s[0] for s in labelled] == [24, 8] and r._targets_upto == r.buffer.steps_written == 32
    held = r.buffer.data["obs.teacher"][:32]
    for k, v in targets(held).items():
        torch.testing.assert_close(r.buffer.data[k][:32], v)
    r.update("warmup")
    assert r._targets_upto is None
    labelled.clear()
    r.update("post")
    assert [s[0] for s in labelled] == [32]
    r.cfg["algorithm"]["num_teacher_updates"] = 0  # a warm-up that keeps the teacher (--teacher-from a finished run)
    r.update("warmup")
    assert r._targets_upto == 32 and len(labelled) == 1  # nothing new to label, nothing made stale
