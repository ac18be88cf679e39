"""The baselines as alternative runners: mugen-train --algo mugen|mlp|vae|ppo, the history
ablation flags, rsl-rl's PPO on our env (unchanged), its checkpoints in eval / export, and
benchmarks/compare.py's tiny mode. Everything tiny: 4 envs, 2-3 iterations, 32-wide nets."""

import glob
import json
import math
import os
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import TINY_PPO, tiny_run_files, tiny_train_config

from mugen_gym.kinematics import BodyState
from mugen_rl.checkpoints import RslRlLoadedPolicy, load_policy
from mugen_rl.config import ConfigError, env_steps_of, iterations_for_env_steps, resolve_config, rsl_rl_runner_config
from mugen_rl.runner import MuGenRunner
from runners.train import main as train_main

ROOT = Path(__file__).resolve().parents[1]
@pytest.fixture(scope="module")
def files(tmp_path_factory, tiny_library):
    root = tmp_path_factory.mktemp("baselines")
    return (root, *tiny_run_files(root, tiny_library))


def _train(files, algo, *extra, run_name=None):
    root, lib, cfg = files
    logs = root / "runs" / (run_name or algo)
    argv = ["--task", "g1_walk", "--algo", algo, "--motion-lib", str(lib), "--config", str(cfg), "--num-envs", "4",
            "--log-dir", str(logs), "--run-name", run_name or algo, *extra]
    assert train_main(argv) == 0
    (run,) = glob.glob(str(logs / "g1_walk" / "*"))
    return Path(run), argv


@pytest.fixture(scope="module")
def trained(files):
    """algo -> run dir after 2 iterations of mugen-train (ppo: then resumed to 3)."""
    runs = {algo: _train(files, algo, "--max-iterations", "2")[0] for algo in ("mugen", "mlp", "vae")}
    run, argv = _train(files, "ppo", "--max-iterations", "2")
    runs["ppo_after_2"] = {p.name for p in run.glob("model_*.pt")}
    assert train_main([*argv, "--max-iterations", "3", "--resume", "latest"]) == 0
    runs["ppo"] = run
    return runs


# ---------------------------------------------------------------------- config registry
def test_config_registry_per_algo():
    assert resolve_config("g1_walk", {"algo": "mlp"})["policy"]["bottleneck"] == "none"
    ppo = resolve_config("g1_walk", {"algo": "ppo"})
    assert ppo["policy"]["bottleneck"] is None  # MuGen's sections are unused by ppo
    assert ppo["ppo"]["obs_groups"] == {"actor": ["student"], "critic": ["teacher"]}
    assert ppo["ppo"]["algorithm"]["class_name"] == "PPO" and ppo["ppo"]["actor"]["class_name"] == "MLPModel"
    rc = rsl_rl_runner_config(ppo)
    assert rc["num_steps_per_env"] == ppo["num_steps_per_env"] and rc["save_interval"] == ppo["save_interval"]
    rc["algorithm"]["learning_rate"] = 1.0  # a copy: the runner mutates its cfg
    assert ppo["ppo"]["algorithm"]["learning_rate"] == 1e-3
    with pytest.raises(ConfigError, match="algo 'mlp' has bottleneck 'none'"):
        resolve_config("g1_walk", {"algo": "mlp", "policy": {"bottleneck": "vq"}})
    with pytest.raises(ConfigError, match="ppo.obs_groups.actor"):
        resolve_config("g1_walk", {"algo": "ppo", "ppo": {"obs_groups": {"actor": ["policy"]}}})
    with pytest.raises(ConfigError, match="unknown config key 'ppo.algorithm.lr'"):
        resolve_config("g1_walk", {"ppo": {"algorithm": {"lr": 1.0}}})


def test_env_step_budget_to_iterations():
    mugen, ppo = resolve_config("g1_walk"), resolve_config("g1_walk", {"algo": "ppo"})
    # 64 envs x 24 steps; MuGen's first iteration fills the buffer to the longest clip (l_S = 32 steps)
    assert env_steps_of(ppo, 10) == 10 * 64 * 24 and env_steps_of(mugen, 10) == 64 * 32 + 9 * 64 * 24
    assert iterations_for_env_steps(ppo, 64 * 24 * 10) == 10 and iterations_for_env_steps(ppo, 64 * 24 * 10 + 1) == 11
    assert iterations_for_env_steps(mugen, env_steps_of(mugen, 7)) == 7 and iterations_for_env_steps(mugen, 1) == 1


# ---------------------------------------------------------------------- training via the CLI
@pytest.mark.parametrize("algo, bottleneck", [("mugen", "vq"), ("mlp", "none"), ("vae", "vae")])
def test_mugen_family_trains_saves_and_loads(trained, algo, bottleneck):
    run = trained[algo]
    assert {"config.json", "model_2.pt", "curves.png"} <= set(os.listdir(run))
    assert any(f.startswith("events.out.tfevents") for f in os.listdir(run))
    cfg = json.loads((run / "config.json").read_text())
    assert cfg["algo"] == algo and cfg["policy"]["bottleneck"] == bottleneck
    ckpt = torch.load(run / "model_2.pt", weights_only=True)
    assert ckpt["iter"] == 2 and ckpt["env_steps"] == 2 * 4 * 8
    policy = load_policy(str(run / "model_2.pt"))
    assert policy.bottleneck == bottleneck and (policy.prior is not None) == (algo == "mugen")
    action, codes = policy.act({"student": torch.zeros(3, policy.obs_dims["student"])})
    assert action.shape == (3, 23) and (codes is not None) == (algo == "mugen")


def test_ppo_run_directory_and_resume_count(trained):
    run = trained["ppo"]
    # rsl-rl names checkpoints by the last finished iteration: 2 iterations -> model_1.pt (and its it-0 save)
    assert trained["ppo_after_2"] == {"model_0.pt", "model_1.pt"}
    files = set(os.listdir(run))
    assert {"config.json", "model_2.pt", "curves.png"} <= files
    assert len([f for f in files if f.startswith("events.out.tfevents")]) == 2  # one per session
    assert json.loads((run / "config.json").read_text())["algo"] == "ppo"
    ckpt = torch.load(run / "model_2.pt", weights_only=True)
    assert {"actor_state_dict", "critic_state_dict", "optimizer_state_dict"} <= set(ckpt)
    assert ckpt["iter"] == 2  # 3 iterations: the resumed one ran index 2, not index 1 again
    from mugen_rl.ppo import read_scalars

    steps, _ = read_scalars(str(run))["Loss/value"]
    assert steps == [0, 1, 2]  # no iteration logged twice
    assert load_policy(str(run / "model_2.pt")).iteration == 3


def test_ppo_is_rsl_rl_own_runner(make_env):
    from rsl_rl.algorithms import PPO
    from rsl_rl.models import MLPModel
    from rsl_rl.runners import OnPolicyRunner

    from mugen_rl import ppo

    cfg = resolve_config("g1_walk", {"algo": "ppo", "num_steps_per_env": 4, "ppo": TINY_PPO})
    env = make_env(4)
    runner = ppo.make_runner(env, cfg)
    # rsl-rl's own runner, its save made atomic (the only override)
    assert type(runner).__mro__[1] is OnPolicyRunner and type(runner.alg) is PPO and type(runner.alg.actor) is MLPModel
    assert [k for k, v in vars(type(runner)).items() if callable(v)] == ["save"]
    assert runner.alg.actor.obs_groups == ["student"] and runner.alg.critic.obs_groups == ["teacher"]
    assert runner.alg.actor.obs_dim == env.unwrapped.student_dim
    assert runner.alg.critic.obs_dim == env.unwrapped.teacher_dim
    runner.learn(1)
    assert runner.current_learning_iteration == 0  # rsl-rl's count: index of the last finished iteration


def test_train_uses_make_runner_and_rejects_changes_on_resume(files, trained, monkeypatch, capsys):
    """mugen-train --algo ppo builds exactly rsl-rl's runner; a resumed run keeps algo and histories."""
    from rsl_rl.runners import OnPolicyRunner

    from mugen_rl import ppo

    made = []
    original = ppo.make_runner
    monkeypatch.setattr(ppo, "make_runner", lambda *a, **k: made.append(original(*a, **k)) or made[-1])
    _train(files, "ppo", "--max-iterations", "1", run_name="spy")
    assert len(made) == 1 and type(made[0]).__mro__[1] is OnPolicyRunner
    root, lib, cfg = files
    base = ["--task", "g1_walk", "--motion-lib", str(lib), "--config", str(cfg), "--num-envs", "4"]
    ckpt = str(trained["ppo"] / "model_2.pt")
    assert train_main([*base, "--resume", ckpt, "--algo", "mugen"]) == 2
    assert "checkpoint of algo 'ppo'" in capsys.readouterr().err
    assert train_main([*base, "--resume", str(trained["mlp"] / "model_2.pt"), "--student-history", "2"]) == 2
    assert "student_history 5; a resumed run keeps it" in capsys.readouterr().err


def test_history_flags_set_ht_and_hs(files):
    run, _ = _train(files, "mugen", "--max-iterations", "1", "--teacher-history", "2", "--student-history", "10",
                    run_name="ht2hs10")
    cfg = json.loads((run / "config.json").read_text())
    assert cfg["env"]["teacher_history"] == 2 and cfg["env"]["student_history"] == 10
    dims = torch.load(run / "model_1.pt", weights_only=True)["obs_dims"]
    assert dims["teacher_history"] == 2 and dims["teacher"] == 3 * 361 + 361
    assert dims["student_history"] == 10 and dims["student"] == 11 * 52 + 55


# ---------------------------------------------------------------------- the algorithm's loss paths
def _filled_runner(make_env, algo="mugen", **env_cfg):
    torch.manual_seed(0)
    runner = MuGenRunner(make_env(4, **env_cfg), tiny_train_config(algo=algo))
    runner.collect(12, 1.0)
    runner.alg.initialize(runner.buffer.sample(64, 2))
    return runner


def test_teacher_rollout_recomputes_history_from_predicted_states(make_env):
    """#HT = 2: with a world model that predicts the recorded next states exactly, the history
    frames (and goal) the teacher sees at every rollout step are the env's own observations."""
    runner = _filled_runner(make_env, teacher_history=2)
    alg = runner.alg
    assert alg.teacher_frames == 3
    batch = runner.buffer.sample(8, alg.a["teacher_horizon"])
    states = BodyState.from_dict(batch, "state")
    horizon = states.pos.shape[1]
    calls, seen = [0], []

    def oracle(state, action):  # s_{t+1} as recorded (the action still enters the loss)
        t = calls[0] = calls[0] + 1
        return states[:, min(t, horizon - 1)]

    teacher_forward = alg.teacher.forward

    def spy(obs_state, obs_goal):
        seen.append((obs_state.detach().clone(), obs_goal.detach().clone()))
        return teacher_forward(obs_state, obs_goal)

    alg.world_model.forward, alg.teacher.forward = oracle, spy
    alg.update_teacher(batch)
    assert len(seen) == horizon
    state_dim = alg.teacher_dims[0]
    for t, (hist, goal) in enumerate(seen):
        torch.testing.assert_close(hist, batch["obs.teacher"][:, t, :state_dim], atol=1e-4, rtol=1e-4)
        torch.testing.assert_close(goal, batch["obs.teacher"][:, t, state_dim:], atol=1e-4, rtol=1e-4)
    # the history really moves: the oldest frame at the last step is s_{t-2}, not s_0
    assert not torch.allclose(seen[-1][0][:, :361], seen[0][0][:, :361])


@pytest.mark.parametrize("algo", ["vae", "mlp"])
def test_teacher_latent_loss_is_the_kl_for_vae(make_env, algo):
    """Hand case: the teacher's encoder outputs mu = 0.5, log var = ln 2 in every latent dim,
    so KL(N(mu, var) || N(0, 1)) = 0.5 (mu^2 + var - 1 - ln var) per dim; the teacher loss's
    latent term is beta * KL * horizon (gamma 1). The MLP baseline has none."""
    runner = _filled_runner(make_env, algo)
    alg = runner.alg
    last = alg.teacher.encoder[-1]
    d = alg.teacher.bottleneck.code_dim
    with torch.no_grad():
        last.weight.zero_()
        last.bias.copy_(torch.cat([torch.full((d,), 0.5), torch.full((last.bias.numel() - d,), math.log(2.0))]))
    out = alg.update_teacher(runner.buffer.sample(8, alg.a["teacher_horizon"]))
    if algo == "mlp":
        assert out["teacher_latent"] == 0.0
        return
    kl = d * 0.5 * (0.25 + 2.0 - 1.0 - math.log(2.0))
    beta = runner.cfg["policy"]["vae_beta"]
    assert alg.a["gamma"] == 1.0
    assert out["teacher_latent"] == pytest.approx(alg.a["teacher_horizon"] * beta * kl, rel=1e-5)


# ---------------------------------------------------------------------- eval / export of baselines
@pytest.mark.parametrize("algo", ["ppo", "mlp"])
def test_eval_and_export_on_baseline_checkpoints(trained, files, algo, tmp_path, capsys):
    ort = pytest.importorskip("onnxruntime")
    from runners.eval import main as eval_main
    from runners.export import main as export_main

    _, lib, _ = files
    ckpt = str(trained[algo] / "model_2.pt")
    report = tmp_path / "eval.json"
    assert eval_main(["--checkpoint", ckpt, "--num-envs", "2", "--max-frames", "6", "--motions", str(lib),
                      "--json", str(report)]) == 0
    r = json.loads(report.read_text())
    assert r["model"]["algo"] == algo and r["model"]["iteration"] == (3 if algo == "ppo" else 2)
    assert r["seen"]["num_envs"] == 4 and 0.0 <= r["seen"]["SR"] <= 1.0
    onnx_path = tmp_path / "policy.onnx"
    assert export_main(["--checkpoint", ckpt, "--out", str(onnx_path)]) == 0
    meta = json.loads((tmp_path / "policy.json").read_text())
    assert meta["source"]["algo"] == algo and meta["history_length"] == 5 and "code" not in meta["outputs"]
    session = ort.InferenceSession(str(onnx_path))
    assert [o.name for o in session.get_outputs()] == ["action", "next_history"]
    policy = load_policy(ckpt)
    assert isinstance(policy, RslRlLoadedPolicy) == (algo == "ppo")
    gen = np.random.default_rng(0)
    for b in (1, 5):  # a dynamic batch dimension
        frame, goal = gen.normal(size=(b, 52)).astype(np.float32), gen.normal(size=(b, 55)).astype(np.float32)
        history = gen.normal(size=(b, 5, 52)).astype(np.float32)
        action, history_out = session.run(None, {"frame": frame, "goal": goal, "history": history})
        obs = torch.cat([torch.from_numpy(history).flatten(1), torch.from_numpy(frame), torch.from_numpy(goal)], -1)
        np.testing.assert_allclose(action, policy.act({"student": obs})[0].numpy(), atol=1e-5, rtol=0)
        np.testing.assert_array_equal(history_out, np.concatenate([history, frame[:, None]], 1)[:, 1:])


def test_ppo_checkpoint_errors(trained, tmp_path, capsys):
    from mugen_rl.checkpoints import CheckpointError
    from runners.play import main as play_main

    ckpt = trained["ppo"] / "model_2.pt"
    with pytest.raises(CheckpointError, match="--role teacher is not available"):
        load_policy(str(ckpt), "teacher")
    lonely = tmp_path / "model_2.pt"
    lonely.write_bytes(ckpt.read_bytes())
    with pytest.raises(CheckpointError, match="needs its run's config.json beside it"):
        load_policy(str(lonely))
    assert play_main(["--checkpoint", str(ckpt), "--generate", "--frames", "2"]) == 2
    err = capsys.readouterr().err
    assert "needs a VQ checkpoint" in err and "algo 'ppo'" in err and err.count("\n") == 1


# ---------------------------------------------------------------------- benchmarks/compare.py
def test_compare_tiny_mode_end_to_end(files, tmp_path, capsys):
    sys.path.insert(0, str(ROOT / "benchmarks"))
    try:
        import compare
    finally:
        sys.path.remove(str(ROOT / "benchmarks"))
    _, lib, _ = files
    short = tmp_path / "short.json"  # 5-step episodes: the training curves get points
    short.write_text(json.dumps({"env": {"max_episode_length": 5}}))
    out = tmp_path / "cmp"
    assert compare.main(["--tiny", "--algos", "mugen", "ppo", "--motion-lib", str(lib), "--unseen-motions", str(lib),
                         "--config", str(short), "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "| algo | seed | iterations | env steps |" in text
    rows = [line for line in text.splitlines() if line.startswith("| mugen ") or line.startswith("| ppo ")]
    assert len(rows) == 2 and all("| 2 | 64 |" in r for r in rows)  # same budget: 2 iterations x 4 envs x 8 steps
    result = json.loads((out / "compare.json").read_text())
    assert [r["algo"] for r in result["rows"]] == ["mugen", "ppo"]
    assert all(r["env_steps"] == 64 and 0.0 <= r["SR_seen"] <= 1.0 for r in result["rows"])
    assert (out / "curves.png").stat().st_size > 10_000 and (out / "compare.md").is_file()
    curves = compare.curves_of(result["runs"][1])
    assert curves["Training/mean_episode_length"][0] == [32.0, 64.0]  # ppo: (it + 1) x 4 envs x 8 steps
    assert compare.main(["--tiny", "--algos", "mugen", "ppo", "mlp", "vae", "--dry-run"]) == 0


# ---------------------------------------------------------------------- benchmarks/learning_curve.py
def _learning_curve():
    sys.path.insert(0, str(ROOT / "benchmarks"))
    try:
        import learning_curve
    finally:
        sys.path.remove(str(ROOT / "benchmarks"))
    return learning_curve


def test_learning_curve_training_cost_by_hand():
    lc = _learning_curve()
    scalars = {"Performance/total_env_steps": ([0, 1, 2], [100.0, 164.0, 228.0]),
               "Performance/collection_time": ([0, 1, 2], [6.0, 6.0, 6.0]),
               "Performance/learning_time": ([0, 1, 2], [24.0, 54.0, 54.0])}
    assert lc.training_cost(scalars, 2, 64) == (164.0, 1.5)  # 6 + 24 + 6 + 54 s
    assert lc.training_cost({}, 3, 64) == (192.0, 0.0)  # rsl-rl: iterations x envs x steps
    rows = [{"SR_seen": 0.5}, {"SR_seen": None}, {"SR_seen": 0.9}, {"SR_seen": 1.0}]
    assert lc.first_reaching(rows, 0.8, "SR_seen") is rows[2]
    assert lc.first_reaching(rows, 1.1, "SR_seen") is None


def test_learning_curve_picks_rsl_rl_checkpoints_by_their_names(tmp_path):
    """rsl-rl saves model_<index>.pt every save_interval-th index (0, 50, 100, ..., and the
    last): `--every 100` picks model_0/100/200 and the last, reported as finished iterations."""
    lc = _learning_curve()
    for index in (0, 50, 100, 150, 200, 234):
        torch.save({"actor_state_dict": {}, "critic_state_dict": {}, "iter": index}, tmp_path / f"model_{index}.pt")
    picked = lc.checkpoints(str(tmp_path), 100)
    assert [(n, os.path.basename(p)) for n, p in picked] == [
        (1, "model_0.pt"), (101, "model_100.pt"), (201, "model_200.pt"), (235, "model_234.pt")]


def test_learning_curve_of_a_tiny_run(files, tmp_path, capsys):
    lc = _learning_curve()
    root, lib, cfg = files
    every_iteration = tmp_path / "save_each.json"
    every_iteration.write_text(json.dumps({**json.loads(cfg.read_text()), "save_interval": 1}))
    run, _ = _train((root, lib, every_iteration), "mugen", "--max-iterations", "3", run_name="curve")
    out = tmp_path / "curve.json"
    assert lc.main(["--run", str(run), "--every", "1", "--num-envs", "1", "--max-frames", "5",
                    "--target", "0", "--json", str(out)]) == 0
    data = json.loads(out.read_text())
    assert [r["iterations"] for r in data["rows"]] == [1, 2, 3]
    for r in data["rows"]:
        assert r["env_steps"] == torch.load(r["checkpoint"], weights_only=True)["env_steps"]
        assert 0.0 <= r["SR_seen"] <= 1.0
    minutes = [r["minutes"] for r in data["rows"]]
    assert 0 < minutes[0] < minutes[1] < minutes[2]
    assert data["first_reaching"]["iterations"] == 1
    assert "SR seen >= 0.0 first at iteration 1" in capsys.readouterr().out
