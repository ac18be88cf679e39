"""The teacher that ms2 freezes, chosen by evaluation on the training motions (mugen_rl.teacher_selection)."""

import pytest
import torch
from conftest import tiny_train_config

import mugen_rl.runner as runner_module
from mugen_rl.config import ConfigError, resolve_config
from mugen_rl.evaluation import ClipResult
from mugen_rl.runner import MuGenRunner
from mugen_rl.teacher_selection import TeacherSelection, candidate_iterations


def selecting(window=1, every=1, envs=1, **algorithm):
    base = tiny_train_config()
    return tiny_train_config(save_interval=1, algorithm={
        **base["algorithm"], "teacher_selection_window": window, "teacher_selection_every": every,
        "teacher_selection_envs": envs, **algorithm})


def quiet(runner):
    runner.on_iteration = lambda summary: None
    return runner


def test_candidate_iterations():
    assert candidate_iterations(800, 300, 50) == [500, 550, 600, 650, 700, 750, 800]
    assert candidate_iterations(800, 120, 50) == [700, 750, 800]  # ms2 - window need not be a candidate
    assert candidate_iterations(100, 250, 50) == [50, 100]  # not before the first iteration
    assert candidate_iterations(2, 1, 1) == [1, 2]
    assert candidate_iterations(800, 0, 50) == []


def test_the_best_candidate_is_kept_ties_to_the_later():
    sel = TeacherSelection([1, 2, 3, 4])
    w = torch.zeros(2)
    assert sel.consider(1, {"SR": 0.5, "alive_fraction": 0.9}, {"w": w})
    w += 7  # the kept state is a copy
    assert not sel.consider(2, {"SR": 0.25, "alive_fraction": 1.0}, {"w": torch.ones(2)})
    assert sel.best_iteration == 1 and torch.equal(sel.best_state["w"], torch.zeros(2))
    assert sel.consider(3, {"SR": 0.5, "alive_fraction": 0.95}, {"w": torch.full((2,), 3.0)})  # time up breaks SR ties
    assert sel.consider(4, {"SR": 0.5, "alive_fraction": 0.95}, {"w": torch.full((2,), 4.0)})  # a full tie: the later
    assert sel.best_iteration == 4 and not sel.is_candidate(4) and sel.last == 4
    restored = TeacherSelection([1, 2, 3, 4])
    restored.load_state_dict(sel.state_dict())
    assert restored.scores == sel.scores and restored.best_iteration == 4


@pytest.mark.parametrize("key,value", [("teacher_selection_window", -1), ("teacher_selection_every", 0),
                                       ("teacher_selection_envs", 1.5)])
def test_bad_selection_settings_are_refused(key, value):
    with pytest.raises(ConfigError, match=f"algorithm.{key}"):
        resolve_config(None, {"algorithm": {key: value}})


def fake_evaluation(srs, seen):
    """evaluate_library stand-in: candidate i gets SR srs[i]; records the candidate's weights."""
    def evaluate(policy, lib, num_envs, seed):
        seen.append({k: v.clone() for k, v in policy.policy.state_dict().items()})
        sr = srs[len(seen) - 1]
        return [ClipResult(name, 10, sr, 0.1, 0.1, num_envs, round(sr * num_envs), alive_fraction=sr)
                for name in lib.names]
    return evaluate


def test_the_best_scored_teacher_is_frozen_at_ms2(make_env, monkeypatch, tmp_path):
    seen = []
    monkeypatch.setattr(runner_module, "evaluate_library", fake_evaluation([1.0, 0.0], seen))
    r = quiet(MuGenRunner(make_env(), selecting(envs=4), log_dir=str(tmp_path)))  # milestones [1, 2, 4]
    r.learn(2)  # candidates after iterations 1 and 2 (= ms2); the first scores higher
    assert len(seen) == 2 and any(not torch.equal(seen[0][k], seen[1][k]) for k in seen[0])
    sel = r.teacher_selection
    assert sel.scores == {1: {"SR": 1.0, "alive_fraction": 1.0}, 2: {"SR": 0.0, "alive_fraction": 0.0}}
    assert sel.best_iteration == 1
    frozen_average, frozen = r.alg.teacher_average.state_dict(), r.alg.teacher.state_dict()
    for k, v in seen[0].items():  # the average and the teacher, codebook included, are candidate 1's
        assert torch.equal(frozen_average[k], v) and torch.equal(frozen[k], v), k
    assert any(k.startswith("bottleneck.") for k in seen[0])
    r.learn(2)  # distill: no more candidates, the teacher stays
    assert len(seen) == 2
    assert all(torch.equal(r.alg.teacher_average.state_dict()[k], v) for k, v in seen[0].items())
    # a run resumed between the candidates keeps the first score and still freezes the best
    seen.clear()
    monkeypatch.setattr(runner_module, "evaluate_library", fake_evaluation([0.5], seen))
    b = quiet(MuGenRunner(make_env(), selecting(envs=4)))
    b.load(str(tmp_path / "model_1.pt"))
    b.learn(1)
    assert b.teacher_selection.scores == {1: {"SR": 1.0, "alive_fraction": 1.0}, 2: {"SR": 0.5, "alive_fraction": 0.5}}
    assert b.teacher_selection.best_iteration == 1


def test_teacher_selection_evaluates_for_real_and_logs(make_env, tmp_path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    r = MuGenRunner(make_env(), selecting(envs=2), log_dir=str(tmp_path))
    notes = []
    r.on_iteration = lambda summary: notes.append(summary["notes"])
    r.learn(3)
    sel = r.teacher_selection
    assert [len(n) for n in notes] == [1, 1, 0]  # a console line per candidate, the second one saying which is frozen
    assert "after iteration 1: SR" in notes[0][0] and "frozen" not in notes[0][0]
    assert f"frozen from here on: the teacher of iteration {sel.best_iteration}" in notes[1][0]
    assert sorted(sel.scores) == [1, 2] and sel.best_iteration in (1, 2)
    assert all(0.0 <= s["SR"] <= 1.0 and 0.0 < s["alive_fraction"] <= 1.0 for s in sel.scores.values())
    acc = EventAccumulator(str(tmp_path))
    acc.Reload()
    assert [e.step for e in acc.Scalars("TeacherSelection/SR")] == [0, 1]
    assert [e.value for e in acc.Scalars("TeacherSelection/chosen_iteration")] == [float(sel.best_iteration)]
    ckpt = torch.load(tmp_path / "model_2.pt", weights_only=True)
    assert ckpt["teacher_selection"]["best_iteration"] == sel.best_iteration
    assert ckpt["teacher_selection"]["best_state"] is None  # frozen into the teacher at ms2
    assert torch.load(tmp_path / "model_1.pt", weights_only=True)["teacher_selection"]["best_state"] is not None


def test_no_selection_when_off_or_the_teacher_does_not_train(make_env, monkeypatch):
    calls = []
    monkeypatch.setattr(runner_module, "evaluate_library", lambda *a, **k: calls.append(1))
    quiet(MuGenRunner(make_env(), tiny_train_config())).learn(2)
    quiet(MuGenRunner(make_env(), selecting(num_teacher_updates=0))).learn(2)
    assert calls == []
