"""The code prior that sees the previous code (`mugen_rl.code_transitions`): fitting, files,
generation with it, and the fitting benchmark end to end on a tiny checkpoint."""

import pytest
import torch
from conftest import benchmark_module
from evalkit import offscreen_gl_error, tiny_checkpoint

from mugen_rl import code_transitions
from mugen_rl.checkpoints import CheckpointError, load_policy
from mugen_rl.networks import CodeTransitionPrior


def test_fit_learns_a_transition_the_state_does_not_tell():
    """k_t = k_{t-1} + 1 (mod 8) whatever the state: a prior of the state alone gets 1/8 right,
    the transition prior all of them."""
    g = torch.Generator().manual_seed(0)
    states, prevs = torch.randn(4000, 4, generator=g), torch.randint(0, 8, (4000,), generator=g)
    prior = CodeTransitionPrior(4, 8, hidden=(64,), code_emb=8)
    stats = code_transitions.fit(prior, states, prevs, (prevs + 1) % 8, epochs=20, learning_rate=1e-2,
                                 generator=torch.Generator().manual_seed(0))
    assert stats["accuracy"] == 1.0 and stats["repeats"] == 0.0
    assert torch.equal(prior.sample(states[:5], prevs[:5], deterministic=True), (prevs[:5] + 1) % 8)
    assert torch.allclose(prior.state_norm.mean, states.mean(0))  # the normalizer was fitted to the data


def test_generation_draws_from_the_transition_prior_given_the_previous_codes(root, tmp_path):
    policy = load_policy(str(tiny_checkpoint(root)))

    class NextCode:  # a transition prior that always says "the previous code plus one"
        def sample(self, state, prev, deterministic=False):
            return (prev + 1) % policy.num_codes

    prior = NextCode()
    policy.transition_prior = prior
    obs = torch.randn(6, policy.obs_dims["student"])
    prev = torch.arange(6)
    _, k = policy.generate(obs, deterministic=True, prev_codes=prev)
    assert torch.equal(k, prev + 1)
    _, first = policy.generate(obs, deterministic=True)  # no previous codes: the checkpoint's own prior
    assert torch.equal(first, policy.prior.sample(obs[:, :policy.state_dim], deterministic=True))


def test_fit_benchmark_writes_a_prior_that_loads_only_over_its_codebook(root, tmp_path, capsys):
    ckpt = str(tiny_checkpoint(root))
    out = tmp_path / "transitions.pt"
    assert benchmark_module("fit_transition_prior").main(
        ["--checkpoint", ckpt, "--out", str(out), "--steps", "30", "--num-envs", "4", "--epochs", "2"]) == 0
    last = capsys.readouterr().out.strip().splitlines()[-1]
    assert last.startswith("accuracy: ") and " repeats: " in last
    policy = load_policy(ckpt)
    prior = code_transitions.load(str(out), policy)
    assert prior.code_emb.num_embeddings == policy.num_codes and not prior.training
    policy.codebook.codebook.add_(0.5)
    with pytest.raises(CheckpointError, match="another codebook"):
        code_transitions.load(str(out), policy)
    with pytest.raises(CheckpointError, match="not a code transition prior"):
        code_transitions.load(ckpt, policy)
    if offscreen_gl_error():
        return  # mugen-play below needs offscreen OpenGL
    from runners.play import main as play_main

    capsys.readouterr()
    assert play_main(["--checkpoint", ckpt, "--generate", "--transition-prior", str(out), "--frames", "4",
                      "--video", str(tmp_path / "gen.mp4")]) == 0
    assert (tmp_path / "gen.mp4").stat().st_size > 0
    assert play_main(["--checkpoint", ckpt, "--transition-prior", str(out)]) == 2  # without --generate
    assert "add --generate" in capsys.readouterr().err
