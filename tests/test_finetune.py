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
    assert "an rsl-rl checkpoint; a fine-tuning run starts from a MuGen" in capsys.readouterr().err
    assert train_main([*base, *logs, "--algo", "ppo", "--student-from", str(runs["root"] / "nope.pt")]) == 2
    assert "nope.pt" in capsys.readouterr().err
    assert not (runs["root"] / "errors").exists()  # nothing half-made


def test_config_accepts_no_other_actor_network():
    """rsl-rl imports any class a config names; a downloaded run's config.json must not choose one."""
    with pytest.raises(ConfigError, match="ppo.actor.network_cfg must be None or name class_name"):
        resolve_config("g1_walk", {"algo": "ppo", "ppo": {"actor": {"network_cfg": {"class_name": "os:system"}}}})
    with pytest.raises(ConfigError, match="ppo.finetune needs"):
        resolve_config("g1_walk", {"ppo": {"finetune": {"init_std": 0.0}}})


class _Actor(torch.nn.Module):
    """rsl-rl's MLPModel as TeacherBC sees it: ``mlp`` (the trained network) and a call on the
    observation TensorDict that returns the mean; ``std`` stands for the Gaussian's parameter."""

    def __init__(self):
        super().__init__()
        self.mlp = torch.nn.Linear(6, 3)
        self.std = torch.nn.Parameter(torch.ones(3))

    def forward(self, obs):
        return self.mlp(obs["student"])


class _Teacher:
    role = "teacher"

    def __init__(self):
        self.w = torch.randn(8, 3, generator=torch.Generator().manual_seed(1))
        self.w[6:] *= 0.1  # mostly what the student sees too, so most of its error can be fitted

    def act(self, obs):
        return obs["teacher"] @ self.w, None


def _bc_runner():
    from types import SimpleNamespace

    from tensordict import TensorDict

    g = torch.Generator().manual_seed(0)
    student = torch.randn(24, 4, 6, generator=g)  # (steps, envs), as rsl-rl's RolloutStorage holds them
    teacher = torch.cat([student, torch.randn(24, 4, 2, generator=g)], dim=-1)  # it sees more than the student
    obs = TensorDict({"student": student, "teacher": teacher}, batch_size=[24, 4])
    return SimpleNamespace(alg=SimpleNamespace(actor=_Actor(), storage=SimpleNamespace(observations=obs),
                                               num_mini_batches=4))


def test_teacher_bc_fits_the_actor_to_the_teacher_after_the_warmup():
    """RL+BC (ppo.finetune.teacher_bc_learning_rate): nothing before iteration `first`; from it on
    the actor's network (not its std) moves toward the teacher's actions on the stored rollout,
    and the mean Eq. 4 action error of each pass is logged."""
    from mugen_rl.finetune import TeacherBC

    runner, teacher = _bc_runner(), _Teacher()
    actor, obs = runner.alg.actor, runner.alg.storage.observations.flatten(0, 1)

    def error():
        with torch.no_grad():
            return (actor(obs) - teacher.act(obs)[0]).norm(dim=-1).mean().item()

    bc = TeacherBC(runner, teacher, first=2, learning_rate=1e-2, epochs=2)
    before = {k: v.clone() for k, v in actor.state_dict().items()}
    losses = {}
    bc(runner, 1, losses, {})
    assert losses == {} and all(torch.equal(before[k], v) for k, v in actor.state_dict().items())
    start = error()
    logged = []
    for it in range(2, 40):
        bc(runner, it, losses, {})
        logged.append(losses["teacher_bc"])
    assert error() < 0.5 * start
    assert logged[-1] < logged[0] and abs(logged[0] - start) < 0.1 * start  # the first pass starts near `start`
    torch.testing.assert_close(actor.std, before["std"], rtol=0, atol=0)
    with pytest.raises(ValueError, match="needs a checkpoint's teacher"):
        TeacherBC(runner, _student_stub(), 0, 1e-3, 1)


def _student_stub():
    student = _Teacher()
    student.role = "student"
    return student


def test_finetune_with_teacher_bc_logs_it_after_the_warmup(runs):
    """The same fine-tuning run with the checkpoint's teacher guiding the actor: Loss/teacher_bc
    in TensorBoard for the learning iterations only, and the run resumes with it."""
    from mugen_rl.ppo import read_scalars

    argv = [*runs["base"], "--algo", "ppo", "--student-from", runs["mugen"], "--max-iterations", "4", "--log-dir",
            str(runs["root"] / "ftbc"), "--set", "ppo.finetune.critic_warmup_iterations=2",
            "--set", "ppo.finetune.teacher_bc_learning_rate=1e-3"]
    assert train_main(argv) == 0
    (run,) = glob.glob(str(runs["root"] / "ftbc" / "g1_walk" / "*"))
    steps, values = read_scalars(run)["Loss/teacher_bc"]
    assert steps == [2, 3] and all(np.isfinite(values)) and all(v > 0 for v in values)
    assert json.loads((Path(run) / "config.json").read_text())["ppo"]["finetune"]["teacher_bc_learning_rate"] == 1e-3
    resumed = [*runs["base"], "--resume", str(Path(run) / "model_3.pt"), "--max-iterations", "5", "--log-dir",
               str(runs["root"] / "ftbc")]
    assert train_main(resumed) == 0
    assert read_scalars(run)["Loss/teacher_bc"][0] == [2, 3, 4]

    def adam_steps(name):  # TeacherBC's Adam steps on its first parameter, as checkpointed
        state = torch.load(Path(run) / name, weights_only=True)["callback_states"]["TeacherBC"]["optimizer"]
        return float(state["state"][0]["step"])

    # two BC iterations before the resume, one after: the resumed optimizer went on (3/2), not afresh (1/2)
    assert adam_steps("model_3.pt") > 0 and adam_steps("model_4.pt") == 1.5 * adam_steps("model_3.pt")


def test_a_state_estimating_student_is_fine_tuned_whole(runs):
    """A student with policy.student_estimator_hidden (an EstimatingPolicy) becomes the actor with
    its estimator: the actor acts as the student to the bit while the warm-up holds it."""
    from mugen_rl.networks import EstimatingPolicy

    root, base = runs["root"], runs["base"]
    est = ["--set", "policy.student_estimator_hidden=[16]"]
    assert train_main([*base, *est, "--max-iterations", "2", "--log-dir", str(root / "est")]) == 0
    (mugen,) = glob.glob(str(root / "est" / "g1_walk" / "*" / "model_2.pt"))
    assert train_main([*base, "--algo", "ppo", "--student-from", mugen, "--max-iterations", "1", "--log-dir",
                       str(root / "estft")]) == 0
    (ck,) = glob.glob(str(root / "estft" / "g1_walk" / "*" / "model_0.pt"))
    student, actor = load_policy(mugen, "student"), load_policy(ck, "student")
    assert isinstance(student.policy, EstimatingPolicy) and isinstance(actor.actor.mlp.policy, EstimatingPolicy)
    obs = _obs(student)
    torch.testing.assert_close(actor.act(obs)[0], student.act(obs)[0], rtol=0, atol=0)


def test_a_fine_tuned_student_generates_with_its_sources_prior(runs):
    """`with_finetuned_student`: the MuGen checkpoint's prior picks the code, the fine-tuned
    student decodes it; a student with another codebook, or a plain actor, is refused."""
    from mugen_rl.checkpoints import CheckpointError
    from mugen_rl.finetune import with_finetuned_student

    finetuned = load_policy(str(runs["run"] / "model_3.pt"))
    policy = with_finetuned_student(load_policy(runs["mugen"]), finetuned)
    distilled = load_policy(runs["mugen"])
    obs = _obs(policy)["student"]
    state = obs[..., :policy.state_dim]
    torch.manual_seed(0)
    actions, k = policy.generate(obs, deterministic=True)
    assert torch.equal(k, distilled.prior.sample(state, deterministic=True))  # the source's prior
    expected, _ = finetuned.actor.mlp.policy.decode(state, distilled.codebook.lookup(k))
    assert torch.allclose(actions, expected)
    assert not torch.allclose(actions, distilled.generate(obs, deterministic=True)[0])  # not the distilled decoder
    moved = load_policy(str(runs["run"] / "model_3.pt"))
    moved.actor.mlp.policy.bottleneck.codebook.add_(0.1)
    with pytest.raises(CheckpointError, match="its codebook is not"):
        with_finetuned_student(load_policy(runs["mugen"]), moved)
    with pytest.raises(CheckpointError, match="not a fine-tuned MuGen student"):
        with_finetuned_student(load_policy(runs["mugen"]), distilled)


def test_a_fine_tuned_student_goes_on_without_its_quantizer(runs, tmp_path):
    """``--resume CK --set ppo.actor.network_cfg.bottleneck=none``: the same weights, the encoder's
    output decoded unquantized (the codebook's entries dropped on load); it trains, evaluates and
    exports, and generation (which needs the codebook) refuses it by name."""
    from mugen_rl.checkpoints import CheckpointError
    from mugen_rl.export import export_onnx
    from mugen_rl.finetune import with_finetuned_student
    from mugen_rl.networks import IdentityBottleneck
    from mugen_rl.ppo import build_actor

    source = str(runs["run"] / "model_3.pt")
    argv = [*runs["base"], "--algo", "ppo", "--resume", source, "--max-iterations", "5", "--log-dir",
            str(tmp_path), "--set", "ppo.actor.network_cfg.bottleneck=none"]
    assert train_main(argv) == 0
    (ck,) = glob.glob(str(tmp_path / "g1_walk" / "*" / "model_4.pt"))
    unquantized = load_policy(ck, "student")
    assert isinstance(unquantized.actor.mlp.policy.bottleneck, IdentityBottleneck)
    assert not any("bottleneck" in k for k in torch.load(ck, weights_only=True)["actor_state_dict"])
    # the resumed weights with the quantizer gone: the decoder takes the encoder's output itself
    vq = load_policy(source, "student")
    cfg = json.loads((Path(ck).parent / "config.json").read_text())
    start = build_actor(cfg, torch.load(source, weights_only=True)["actor_state_dict"])
    obs = _obs(vq)["student"]
    policy, s = vq.actor.mlp.policy, vq.actor.mlp.state_dim
    e_s, h = policy.encode(obs[:, :s], obs[:, s:])
    torch.testing.assert_close(start.mlp(obs), policy.decode(obs[:, :s], h, e_s)[0])
    assert (start.mlp(obs) - vq.act({"student": obs})[0]).abs().max() > 1e-6  # not the quantized action
    meta = export_onnx(ck, str(tmp_path / "policy.onnx"))
    assert meta["source"]["bottleneck"] == "none"
    with pytest.raises(CheckpointError, match="decodes without the codebook \\(bottleneck 'none', not 'vq'\\)"):
        with_finetuned_student(load_policy(runs["mugen"]), unquantized)


def _grown_run(runs, log_dir, *flags):
    """Resume the fine-tuning's model_3.pt with `flags` for one more iteration into `log_dir`;
    returns (the source's config, the grown run's config, its actor at the start, after it)."""
    from mugen_rl.ppo import build_actor

    source = runs["run"] / "model_3.pt"
    argv = [*runs["base"], "--algo", "ppo", "--resume", str(source), "--max-iterations", "5", "--log-dir",
            str(log_dir), *flags]
    assert train_main(argv) == 0
    (ck,) = glob.glob(str(log_dir / "g1_walk" / "*" / "model_4.pt"))
    assert not (runs["run"] / "model_4.pt").exists()  # the source run is left as it was
    cfg = json.loads((Path(ck).parent / "config.json").read_text())
    start = torch.load(Path(ck).parent / "model_3.pt", weights_only=True)  # its start, saved in its folder
    shapes = {i: p.shape for i, p in enumerate(build_actor(cfg).parameters())}
    for i, state in start["optimizer_state_dict"]["state"].items():  # Adam's moments fit the grown actor
        if i in shapes:
            assert state["exp_avg"].shape == shapes[i] and state["exp_avg_sq"].shape == shapes[i]
    return (json.loads((runs["run"] / "config.json").read_text()), cfg, build_actor(cfg, start["actor_state_dict"]),
            build_actor(cfg, torch.load(ck, weights_only=True)["actor_state_dict"]))


def test_a_fine_tuned_student_goes_on_with_a_longer_history(runs, tmp_path, capsys):
    """``--resume CK --student-history N`` (N above CK's #HS): a new run folder whose actor starts
    as CK's exactly on the longer observation (the older frames weighted zero, Adam's moments
    padded to fit), then trains; a shorter history, or a longer one for a run that is no
    fine-tuning, is refused by name."""
    from mugen_rl.ppo import build_actor, layout_of

    hs = json.loads((runs["run"] / "config.json").read_text())["env"]["student_history"]
    old_cfg, cfg, grown, after = _grown_run(runs, tmp_path, "--student-history", str(hs + 2))
    assert cfg["env"]["student_history"] == hs + 2
    assert cfg["ppo"]["actor"]["network_cfg"]["state_dim"] == layout_of(cfg).student_state_dim
    old = build_actor(old_cfg, torch.load(runs["run"] / "model_3.pt", weights_only=True)["actor_state_dict"])
    obs = _obs(load_policy(str(runs["run"] / "model_3.pt"), "student"))["student"]
    older = torch.randn(obs.shape[0], 2 * layout_of(cfg).student_frame_dim) * 3
    # the same actions whatever the two older frames hold; then it learns on
    torch.testing.assert_close(grown.mlp(torch.cat([older, obs], -1)), old.mlp(obs))
    assert (after.mlp(torch.cat([older, obs], -1)) - old.mlp(obs)).abs().max() > 0
    argv = [*runs["base"], "--algo", "ppo", "--resume", str(runs["run"] / "model_3.pt"), "--max-iterations", "5",
            "--log-dir", str(tmp_path / "refused")]
    capsys.readouterr()
    assert train_main([*argv, "--student-history", str(hs - 1)]) == 2
    assert "can go on with a longer --student-history" in capsys.readouterr().err
    assert train_main([*runs["base"], "--resume", runs["mugen"], "--max-iterations", "5", "--log-dir",
                       str(tmp_path / "refused"), "--student-history", str(hs + 2)]) == 2
    assert f"trained with student_history {hs}" in capsys.readouterr().err
    assert train_main([*argv, "--set", "ppo.actor.network_cfg.sizes.emb_dim=64"]) == 2
    assert "cannot grow to this run's network: sizes.emb_dim" in capsys.readouterr().err
    assert not (tmp_path / "refused").exists()
    # generation cannot decode with it: the MuGen run's prior reads the shorter state
    from mugen_rl.checkpoints import CheckpointError
    from mugen_rl.finetune import with_finetuned_student

    (ck,) = glob.glob(str(tmp_path / "g1_walk" / "*" / "model_4.pt"))
    with pytest.raises(CheckpointError, match=f"its student sees #HS {hs + 2}, not .*'s {hs}"):
        with_finetuned_student(load_policy(runs["mugen"]), load_policy(ck, "student"))


def test_a_fine_tuned_student_goes_on_wider(runs, tmp_path):
    """``--resume CK --set ppo.actor.network_cfg.sizes.decoder_hidden=[...]`` (and the encoder's):
    the new hidden units' outgoing weights are zero, so the grown actor starts with CK's actions
    (Net2Net's function-preserving start), then learns with them."""
    from mugen_rl.ppo import build_actor

    sizes = json.loads((runs["run"] / "config.json").read_text())["ppo"]["actor"]["network_cfg"]["sizes"]
    wider = {k: [w + 8 * (i + 1) for i, w in enumerate(sizes[k])] for k in ("encoder_hidden", "decoder_hidden")}
    old_cfg, cfg, grown, after = _grown_run(runs, tmp_path, *(f for k, v in wider.items() for f in (
        "--set", f"ppo.actor.network_cfg.sizes.{k}={json.dumps(v)}")))
    assert {k: cfg["ppo"]["actor"]["network_cfg"]["sizes"][k] for k in wider} == wider
    old = build_actor(old_cfg, torch.load(runs["run"] / "model_3.pt", weights_only=True)["actor_state_dict"])
    obs = _obs(load_policy(str(runs["run"] / "model_3.pt"), "student"))["student"]
    torch.testing.assert_close(grown.mlp(obs), old.mlp(obs))
    new_units = grown.mlp.policy.decoder[0].weight[sizes["decoder_hidden"][0]:]
    assert new_units.abs().sum() > 0  # fresh incoming weights, so the new units are alive
    assert (after.mlp(obs) - old.mlp(obs)).abs().max() > 0
    # generation decodes with it whole (the MuGen run's prior draws the codes); a network that is
    # not a growth of the MuGen run's student is refused by name
    from mugen_rl.checkpoints import CheckpointError
    from mugen_rl.finetune import with_finetuned_student

    (ck,) = glob.glob(str(tmp_path / "g1_walk" / "*" / "model_4.pt"))
    mugen = load_policy(runs["mugen"])
    policy = with_finetuned_student(load_policy(runs["mugen"]), load_policy(ck, "student"))
    torch.testing.assert_close(policy.act({"student": obs})[0], after.mlp(obs))
    action, codes = policy.generate(obs, deterministic=True)
    state = obs[:, :policy.state_dim]
    assert torch.equal(codes, mugen.prior.sample(state, deterministic=True))
    torch.testing.assert_close(action, after.mlp.policy.decode(state, policy.codebook.lookup(codes))[0])
    narrower = load_policy(ck, "student")
    narrower.config["ppo"]["actor"]["network_cfg"]["sizes"]["decoder_hidden"] = [w - 8 for w in sizes["decoder_hidden"]]
    with pytest.raises(CheckpointError, match="nor grown from it \\(sizes.decoder_hidden"):
        with_finetuned_student(load_policy(runs["mugen"]), narrower)


def test_a_fine_tuned_student_goes_on_with_goal_lookahead(runs, tmp_path, capsys):
    """``--resume CK --set env.student_goal_lookahead=[2,5]``: the goal's two later frames come
    after the next frame's, weighted zero, so the actor starts with CK's actions whatever they
    hold, normalized by the next frame's stats; then it learns with them, and exports with the
    longer goal named in its metadata. Other frames than the checkpoint's, or frames added to a
    run that is no fine-tuning, are refused by name."""
    from mugen_rl.export import policy_metadata
    from mugen_rl.ppo import build_actor, layout_of

    old_cfg, cfg, grown, after = _grown_run(runs, tmp_path, "--set", "env.student_goal_lookahead=[2,5]")
    assert cfg["env"]["student_goal_lookahead"] == [2, 5]
    assert cfg["ppo"]["actor"]["network_cfg"]["goal_dim"] == layout_of(cfg).student_goal_dim == 3 * 55
    old = build_actor(old_cfg, torch.load(runs["run"] / "model_3.pt", weights_only=True)["actor_state_dict"])
    obs = _obs(load_policy(str(runs["run"] / "model_3.pt"), "student"))["student"]
    later = torch.randn(obs.shape[0], 2 * 55) * 3
    torch.testing.assert_close(grown.mlp(torch.cat([obs, later], -1)), old.mlp(obs))
    norm = grown.mlp.policy.goal_norm
    torch.testing.assert_close(norm.mean[55:110], norm.mean[:55])
    assert (after.mlp(torch.cat([obs, later], -1)) - old.mlp(obs)).abs().max() > 0
    (ck,) = glob.glob(str(tmp_path / "g1_walk" / "*" / "model_4.pt"))
    meta = policy_metadata(load_policy(ck, "student"))
    assert meta["inputs"]["goal"] == ["B", 165] and meta["observation"]["goal_lookahead"] == [2, 5]
    # generation decodes with it whole: the MuGen run's prior, this network, the env's goal its frames
    from mugen_rl.finetune import with_finetuned_student

    policy = with_finetuned_student(load_policy(runs["mugen"]), load_policy(ck, "student"))
    assert list(policy.env_config().student_goal_lookahead) == [2, 5]
    assert policy.obs_dims["student"] == layout_of(cfg).obs_dims()["student"] == obs.shape[-1] + 2 * 55
    grown_obs = _obs(policy)
    torch.testing.assert_close(policy.act(grown_obs)[0], after.mlp(grown_obs["student"]))
    action, codes = policy.generate(grown_obs["student"], deterministic=True)
    state = grown_obs["student"][:, :policy.state_dim]
    assert torch.equal(codes, load_policy(runs["mugen"]).prior.sample(state, deterministic=True))
    torch.testing.assert_close(action, after.mlp.policy.decode(state, policy.codebook.lookup(codes))[0])
    # frames may only be added after the checkpoint's: other ones would meet weights learnt for others
    refused = ["--max-iterations", "6", "--log-dir", str(tmp_path / "refused")]
    for frames in ("[2]", "[1,2,5]", "[5,9]"):
        capsys.readouterr()
        assert train_main([*runs["base"], "--algo", "ppo", "--resume", ck, *refused,
                           "--set", f"env.student_goal_lookahead={frames}"]) == 2
        assert "was trained with student_goal_lookahead [2, 5]; a resumed run keeps it" in capsys.readouterr().err
    assert train_main([*runs["base"], "--resume", runs["mugen"], *refused,
                       "--set", "env.student_goal_lookahead=[3]"]) == 2
    assert "was trained with student_goal_lookahead []; a resumed run keeps it" in capsys.readouterr().err
    assert not (tmp_path / "refused").exists()
