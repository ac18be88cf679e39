"""Behaviour of mugen_rl.networks: MLP, VQ bottleneck (EMA, k-means, restarts), VAE, policy, prior."""

import copy
import math

import pytest
import torch
import torch.nn.functional as F
from torch import nn

from mugen_rl.networks import (
    FixedNormalizer,
    GaussianBottleneck,
    IdentityBottleneck,
    LatentPolicy,
    PriorEncoder,
    VectorQuantizer,
    make_bottleneck,
    mlp,
)


def _set_codes(vq: VectorQuantizer, codes) -> None:
    codes = torch.as_tensor(codes, dtype=torch.float32)
    vq.codebook.copy_(codes)
    vq.ema_sum.copy_(codes)
    vq.ema_count.fill_(1.0)
    vq.initialized.fill_(True)


def test_mlp_layers_and_shape():
    net = mlp(5, [8, 8], 3)
    assert [type(m) for m in net] == [nn.Linear, nn.ELU, nn.Linear, nn.ELU, nn.Linear]
    assert net(torch.zeros(2, 4, 5)).shape == (2, 4, 3)
    assert isinstance(mlp(5, [], 3, last_activation=True)[-1], nn.ELU)


def test_vq_shapes_and_nearest_code():
    vq = VectorQuantizer(4, 2).eval()
    _set_codes(vq, [[0, 0], [1, 0], [0, 1], [5, 5]])
    z = torch.tensor([[[0.9, 0.1], [0.1, 0.8]], [[4, 4], [0.1, -0.1]]])
    zq, idx, loss = vq(z)
    assert zq.shape == z.shape and idx.shape == (2, 2) and loss.shape == (2, 2)
    assert idx.tolist() == [[1, 2], [3, 0]]
    torch.testing.assert_close(zq, vq.codebook[idx])
    torch.testing.assert_close(loss, 0.05 * (z - vq.codebook[idx]).pow(2).mean(-1))


def test_straight_through_gradient_reaches_encoder():
    torch.manual_seed(0)
    enc = nn.Linear(3, 2)
    vq = VectorQuantizer(4, 2)
    x = torch.randn(16, 3)
    zq, _, _ = vq(enc(x))
    zq.sum().backward()
    # d(sum zq)/dz = 1 under the straight-through estimator
    torch.testing.assert_close(enc.weight.grad, torch.ones(16, 2).T @ x)
    enc.zero_grad()
    _, _, commit = vq(enc(x))
    commit.sum().backward()
    assert enc.weight.grad.abs().sum() > 0
    assert list(vq.parameters()) == []  # the codebook is a buffer, moved by EMA only


def test_ema_update_hand_computed():
    vq = VectorQuantizer(2, 2, decay=0.9, eps=0.0, dead_threshold=0.0).train()
    _set_codes(vq, [[0, 0], [10, 10]])
    vq(torch.tensor([[1.0, 0.0], [0.0, 1.0], [9.0, 9.0]]))
    # code 0: N = 0.9*1 + 0.1*2 = 1.1, m = 0.9*0 + 0.1*(1, 1); code 1: N = 1.0, m = 0.9*10 + 0.1*9
    torch.testing.assert_close(vq.ema_count, torch.tensor([1.1, 1.0]))
    torch.testing.assert_close(vq.codebook, torch.tensor([[0.1 / 1.1, 0.1 / 1.1], [9.9, 9.9]]))


def test_dead_code_restarted_from_encoder_outputs():
    torch.manual_seed(0)
    vq = VectorQuantizer(2, 2, decay=0.5, dead_threshold=0.5).train()
    _set_codes(vq, [[0, 0], [100, 100]])
    z = 0.1 * torch.randn(8, 2)
    vq(z)  # unused code count 0.5: not yet dead
    assert vq.codebook[1].tolist() == pytest.approx([100, 100], rel=1e-3)
    assert vq.metrics(torch.zeros(1, dtype=torch.long))["dead_codes"] == 0
    vq(z)  # count 0.25 < 0.5: restarted at one of the batch vectors
    assert (vq.codebook[1] - z).norm(dim=-1).min() < 1e-6
    assert vq.ema_count[1] == 1.0 and int(vq.restarts) == 1


def test_dead_rule_is_relative_to_the_uniform_share():
    """dead_fraction: dead below that fraction of (EMA rows per update) / codes, whatever the
    batch size: the same usage pattern at 10x the rows marks the same codes; the absolute
    dead_threshold of older checkpoints marks them by count alone."""
    share = torch.tensor([0.55, 0.4, 0.04, 0.01])  # fractions of the rows each code gets
    for rows in (8.0, 80.0):
        vq = VectorQuantizer(4, 1, dead_fraction=0.1)  # uniform share 1/4: dead below 0.025 of the rows
        vq.ema_count.copy_(share * rows)
        assert vq.dead().tolist() == [False, False, False, True], rows
        legacy = VectorQuantizer(4, 1, dead_threshold=0.5)
        legacy.ema_count.copy_(share * rows)
        assert legacy.dead().tolist() == ([False, False, True, True] if rows == 8 else [False] * 4)


@pytest.mark.parametrize("how", ["freeze", "update_false", "eval"])
def test_codebook_does_not_move_when_frozen(how):
    vq = VectorQuantizer(4, 2).train()
    if how == "freeze":
        vq.freeze()
    elif how == "eval":
        vq.eval()
    before = {k: v.clone() for k, v in vq.state_dict().items()}
    for _ in range(3):
        vq(torch.randn(32, 2), update=how != "update_false")
    for k, v in vq.state_dict().items():
        assert torch.equal(v, before[k]), k
    assert not bool(vq.initialized)
    vq.unfreeze()
    vq.train()(torch.randn(32, 2))
    assert bool(vq.initialized)


def test_kmeans_init_happens_once(monkeypatch):
    torch.manual_seed(0)
    vq = VectorQuantizer(2, 2).train()
    calls = []
    original = vq._kmeans_init
    monkeypatch.setattr(vq, "_kmeans_init", lambda flat: (calls.append(1), original(flat)))
    a, b = torch.tensor([0.0, 0.0]), torch.tensor([5.0, 5.0])
    z = torch.cat([a + 0.1 * torch.randn(20, 2), b + 0.1 * torch.randn(20, 2)])
    vq(z)
    means = torch.stack([z[:20].mean(0), z[20:].mean(0)])
    got = vq.codebook[vq.codebook[:, 0].argsort()]
    torch.testing.assert_close(got, means, atol=1e-4, rtol=0)  # EMA keeps a k-means centroid fixed
    vq(torch.randn(40, 2))
    assert calls == [1] and bool(vq.initialized)


def test_perplexity_and_dead_count():
    vq = VectorQuantizer(4, 2, dead_fraction=0.5)  # dead below 0.5 * 2.3 / 4 = 0.29
    vq.ema_count.copy_(torch.tensor([1.0, 0.1, 0.2, 1.0]))
    assert vq.metrics(torch.tensor([0, 0, 1, 1]))["perplexity"] == pytest.approx(2.0)
    assert vq.metrics(torch.tensor([3, 3, 3]))["perplexity"] == pytest.approx(1.0)
    assert vq.metrics(torch.arange(4))["perplexity"] == pytest.approx(4.0)
    assert vq.metrics(torch.arange(4))["dead_codes"] == 2


def test_vae_kl_hand_cases():
    vae = GaussianBottleneck(2, beta=1.0).eval()
    _, idx, kl = vae(torch.zeros(3, 4))
    assert idx is None
    torch.testing.assert_close(kl, torch.zeros(3))
    h = torch.tensor([[1.0, 1.0, math.log(2.0), math.log(2.0)]])
    zq, _, kl = vae(h)
    # 0.5 * sum_d (mu^2 + var - 1 - log var) = 0.5 * 2 * (1 + 2 - 1 - ln 2)
    torch.testing.assert_close(kl, torch.tensor([2.0 - math.log(2.0)]))
    torch.testing.assert_close(zq, h[:, :2])  # eval: the mean
    vae.train()
    h = h.repeat(4000, 1).requires_grad_()
    zq, _, _ = vae(h)
    assert abs(zq.std(0).mean() - math.sqrt(2.0)) < 0.1
    zq.sum().backward()
    assert (h.grad[:, 2:] != 0).any()  # reparameterized: gradient reaches logvar


def test_identity_bottleneck_and_factory():
    z = torch.randn(3, 5)
    zq, idx, loss = IdentityBottleneck(5)(z)
    assert zq is z and idx is None and torch.equal(loss, torch.zeros(3))
    assert isinstance(make_bottleneck("vq", 8, num_codes=16), VectorQuantizer)
    assert make_bottleneck("vae", 8).in_dim == 16
    with pytest.raises(ValueError):
        make_bottleneck("gumbel", 8)


def _policy(bottleneck="vq", **kw):
    cfg = dict(emb_dim=16, encoder_hidden=[32], decoder_hidden=[32, 32], code_dim=8, num_codes=16)
    cfg.update(kw)
    return LatentPolicy(10, 6, 4, bottleneck=bottleneck, **cfg)


@pytest.mark.parametrize("kind", ["vq", "vae", "none"])
def test_policy_output_shapes(kind):
    pi = _policy(kind)
    out = pi(torch.randn(5, 3, 10), torch.randn(5, 3, 6))
    assert out.mean.shape == out.std.shape == (5, 3, 4)
    assert out.z.shape == out.zq.shape == (5, 3, 8)
    assert out.latent_loss.shape == (5, 3)
    assert (out.indices is not None) == (kind == "vq")
    assert ((out.std >= math.exp(-5) - 1e-7) & (out.std <= math.e + 1e-6)).all()
    torch.testing.assert_close(out.std, torch.full_like(out.std, 0.05), atol=0.02, rtol=0)


def test_act_samples_with_gradient():
    torch.manual_seed(0)
    pi = _policy()
    s, g = torch.randn(64, 10), torch.randn(64, 6)
    a, out = pi.act(s, g, deterministic=True)
    torch.testing.assert_close(a, out.mean)
    a, out = pi.act(s, g)
    assert not torch.allclose(a, out.mean)
    a.sum().backward()
    assert pi.log_std_head.weight.grad.abs().sum() > 0 and pi.encoder[0].weight.grad.abs().sum() > 0


def test_teacher_and_student_share_codebook_student_does_not_update_it():
    torch.manual_seed(0)
    teacher = _policy()
    student = LatentPolicy(7, 6, 4, bottleneck=teacher.bottleneck, update_codebook=False, emb_dim=16,
                           encoder_hidden=[32], decoder_hidden=[32, 32], code_dim=8)
    assert student.bottleneck is teacher.bottleneck
    teacher(torch.randn(32, 10), torch.randn(32, 6))
    before = teacher.bottleneck.codebook.clone()
    out = student(torch.randn(32, 7), torch.randn(32, 6))
    assert torch.equal(teacher.bottleneck.codebook, before)
    torch.testing.assert_close(out.zq, before[out.indices])
    teacher(torch.randn(32, 10), torch.randn(32, 6))
    assert not torch.equal(teacher.bottleneck.codebook, before)


@pytest.mark.parametrize("kind", ["vq", "vae"])
def test_state_dict_round_trip(kind):
    torch.manual_seed(0)
    a = _policy(kind)
    a(torch.randn(64, 10), torch.randn(64, 6))  # initializes / moves the codebook
    b = _policy(kind)
    b.load_state_dict(a.state_dict())
    s, g = torch.randn(8, 10), torch.randn(8, 6)
    oa, ob = a.eval()(s, g), b.eval()(s, g)
    torch.testing.assert_close(oa.mean, ob.mean, rtol=0, atol=0)
    torch.testing.assert_close(oa.std, ob.std, rtol=0, atol=0)
    if kind == "vq":
        assert bool(b.bottleneck.initialized) and torch.equal(oa.indices, ob.indices)


def test_decode_from_prior_codes():
    torch.manual_seed(0)
    pi = _policy().eval()
    prior = PriorEncoder(10, 16, hidden=[32])
    s = torch.randn(5, 10)
    idx = prior.sample(s)
    assert idx.shape == (5,) and idx.dtype == torch.long and ((idx >= 0) & (idx < 16)).all()
    mean, std = pi.decode(s, pi.bottleneck.lookup(idx))
    assert mean.shape == std.shape == (5, 4)


def test_prior_cross_entropy_and_fit():
    torch.manual_seed(0)
    prior = PriorEncoder(3, 5, hidden=[32])
    s, k = torch.randn(4, 2, 3), torch.randint(5, (4, 2))
    expected = F.cross_entropy(prior(s).reshape(-1, 5), k.reshape(-1))
    torch.testing.assert_close(prior.loss(s, k), expected)
    opt = torch.optim.Adam(prior.parameters(), lr=1e-2)
    for _ in range(100):
        opt.zero_grad()
        prior.loss(s, k).backward()
        opt.step()
    assert torch.equal(prior.sample(s, deterministic=True), k)


def test_fixed_normalizer_hand_values_and_floor():
    norm = FixedNormalizer(2)
    x = torch.tensor([[1.0, 5.0], [3.0, 5.02]])
    assert torch.equal(norm(x), x)  # identity until fit
    norm.fit(x, std_floor=0.1)
    assert torch.allclose(norm.mean, torch.tensor([2.0, 5.01]))
    assert torch.allclose(norm.std, torch.tensor([1.0, 0.1]))  # 0.01 floored to 0.1
    assert torch.allclose(norm(x), torch.tensor([[-1.0, -0.1], [1.0, 0.1]]), atol=1e-5)


def test_policy_normalizes_its_inputs_before_embedding():
    torch.manual_seed(0)
    pol = LatentPolicy(3, 2, 4, "none", emb_dim=8, encoder_hidden=[8], decoder_hidden=[8], code_dim=4)
    s, g = torch.randn(64, 3) * 5 + 2, torch.randn(64, 2) * 0.01
    pol.fit_normalization(s, g, std_floor=0.1)
    ref = copy.deepcopy(pol)
    ref.state_norm, ref.goal_norm = FixedNormalizer(3), FixedNormalizer(2)  # identity
    sn, gn = (s - pol.state_norm.mean) / pol.state_norm.std, (g - pol.goal_norm.mean) / 0.1
    assert torch.allclose(pol(s, g).mean, ref(sn, gn).mean, atol=1e-6)
    assert set(pol.state_dict()) >= {"state_norm.mean", "state_norm.std", "goal_norm.mean", "goal_norm.std"}
