"""RL fine-tuning of a distilled student (`mugen_rl.finetune`): mugen-train --algo ppo
--student-from CK starts rsl-rl's PPO with the MuGen student as its actor, trains the critic
alone for the warm-up, and its checkpoints evaluate and export as the student's graph. Tiny:
4 envs, 32-wide nets, a few iterations."""

import glob
import json
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import tiny_run_files

from mugen_rl.checkpoints import LoadedPolicy, RslRlLoadedPolicy, load_policy
from mugen_rl.config import ConfigError, resolve_config
from mugen_rl.finetune import StudentActorNetwork
from runners.train import main as train_main


@pytest.fixture(scope="module")
def runs(tmp_path_factory, tiny_library):
    """A tiny MuGen run (its student distilled for 3 iterations) and a fine-tuning run from it:
    2 warm-up iterations, then 2 with the actor learning (rsl-rl saves model_0.pt and model_3.pt)."""
    root = tmp_path_factory.mktemp("finetune")
    lib, cfg = tiny_run_files(root, tiny_library)
    base = ["--task", "g1_walk", "--motion-lib", str(lib), "--config", str(cfg), "--num-envs", "4"]
    assert train_main([*base, "--max-iterations", "3", "--log-dir", str(root / "mugen")]) == 0
    (mugen,) = glob.glob(str(root / "mugen" / "g1_walk" / "*" / "model_3.pt"))
    argv = [*base, "--algo", "ppo", "--student-from", mugen, "--max-iterations", "4", "--log-dir",
            str(root / "ft"), "--set", "ppo.finetune.critic_warmup_iterations=2"]
    assert train_main(argv) == 0
    (run,) = glob.glob(str(root / "ft" / "g1_walk" / "*"))
    return {"base": base, "mugen": mugen, "run": Path(run), "root": root}


def _obs(loaded, n=16, seed=0):
    g = torch.Generator().manual_seed(seed)
    return {"student": torch.randn(n, loaded.obs_dims["student"], generator=g),
            "teacher": torch.randn(n, loaded.obs_dims["teacher"], generator=g)}


def test_actor_is_the_student_until_the_warmup_ends(runs):
    student = load_policy(runs["mugen"], "student")
    assert isinstance(student, LoadedPolicy)
    frozen, tuned = (load_policy(str(runs["run"] / f"model_{i}.pt"), "student") for i in (0, 3))
    assert isinstance(frozen, RslRlLoadedPolicy) and isinstance(frozen.actor.mlp, StudentActorNetwork)
    obs = _obs(student)
    want = student.act(obs)[0]
    # after iteration 0 (warm-up) the actor is the student to the bit; after 2 learning iterations it is not
    torch.testing.assert_close(frozen.act(obs)[0], want, rtol=0, atol=0)
    assert (tuned.act(obs)[0] - want).abs().max() > 1e-6
    # the codebook is the student's and never moves (no EMA in the actor)
    for loaded in (frozen, tuned):
        assert loaded.bottleneck == "vq" and loaded.num_codes == student.num_codes
        torch.testing.assert_close(loaded.codebook.codebook, student.codebook.codebook, rtol=0, atol=0)
    # the Gaussian starts at ppo.finetune.init_std and the run records where its actor came from
    cfg = json.loads((runs["run"] / "config.json").read_text())
    assert cfg["student_from"] == runs["mugen"]
    assert cfg["ppo"]["actor"]["distribution_cfg"]["init_std"] == cfg["ppo"]["finetune"]["init_std"] == 0.05
    assert cfg["ppo"]["actor"]["obs_normalization"] is False
    std = torch.load(runs["run"] / "model_0.pt", weights_only=True)["actor_state_dict"]["distribution.std_param"]
    torch.testing.assert_close(std, torch.full_like(std, 0.05))


def test_critic_learns_during_the_warmup_and_the_actor_starts_slow(runs):
    first, last = (torch.load(runs["run"] / f"model_{i}.pt", weights_only=True) for i in (0, 3))
    assert any(not torch.equal(first["critic_state_dict"][k], last["critic_state_dict"][k])
               for k in first["critic_state_dict"])
    # the warm-up ran at PPO's own rate (the actor's KL is 0, so the schedule keeps it); from
    # the first learning iteration on, ppo.finetune.learning_rate, then 4 minibatches of the
    # adaptive schedule (each x1.5, /1.5 or kept)
    lr = [c["optimizer_state_dict"]["param_groups"][0]["lr"] for c in (first, last)]
    assert lr[0] == 1e-3
    assert 1e-5 / 1.5 ** 4 * 0.999 <= lr[1] <= 1e-5 * 1.5 ** 4 * 1.001


def test_finetuned_student_exports_as_the_student_graph(runs, tmp_path):
    import onnxruntime as ort

    from mugen_rl.export import export_onnx

    path = str(runs["run"] / "model_3.pt")
    meta = export_onnx(path, str(tmp_path / "policy.onnx"))
    assert meta["source"]["algo"] == "ppo" and meta["source"]["bottleneck"] == "vq"
    assert meta["observation"]["normalization"] == "none: raw values"
    loaded = load_policy(path, "student")
    hs, frame_dim = loaded.student_history, meta["observation"]["frame_dim"]
    obs = _obs(loaded, n=3)["student"]
    frames = obs[:, :(hs + 1) * frame_dim].reshape(3, hs + 1, frame_dim)
    session = ort.InferenceSession(str(tmp_path / "policy.onnx"))
    action, _, code = session.run(None, {"frame": frames[:, -1].numpy(), "goal": obs[:, (hs + 1) * frame_dim:].numpy(),
                                         "history": frames[:, :-1].numpy()})
    want, _ = loaded.act({"student": obs})
    np.testing.assert_allclose(action, want.numpy(), atol=1e-4, rtol=1e-4)
    assert code.shape == (3,)


def test_student_from_errors_name_the_problem(runs, capsys):
    base, mugen = runs["base"], runs["mugen"]
    logs = ["--log-dir", str(runs["root"] / "errors")]
    assert train_main([*base, *logs, "--student-from", mugen]) == 2
    assert "needs --algo ppo, not 'mugen'" in capsys.readouterr().err
    assert train_main([*base, *logs, "--algo", "ppo", "--student-from", mugen, "--student-history", "2"]) == 2
    assert "its student sees #HS 5; --student-history 2 would not fit it" in capsys.readouterr().err
    assert train_main([*base, *logs, "--algo", "ppo", "--student-from", str(runs["run"] / "model_3.pt")]) == 2
    assert "a ppo checkpoint; a fine-tuning run starts from a MuGen" in capsys.readouterr().err
    assert train_main([*base, *logs, "--algo", "ppo", "--student-from", str(runs["root"] / "nope.pt")]) == 2
    assert "nope.pt" in capsys.readouterr().err
    assert not (runs["root"] / "errors").exists()  # nothing half-made


def test_config_accepts_no_other_actor_network():
    """rsl-rl imports any class a config names; a downloaded run's config.json must not choose one."""
    with pytest.raises(ConfigError, match="ppo.actor.network_cfg must be None or name class_name"):
        resolve_config("g1_walk", {"algo": "ppo", "ppo": {"actor": {"network_cfg": {"class_name": "os:system"}}}})
    with pytest.raises(ConfigError, match="ppo.finetune needs"):
        resolve_config("g1_walk", {"ppo": {"finetune": {"init_std": 0.0}}})
