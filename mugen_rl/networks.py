"""Policy networks: MLP, latent bottlenecks (VQ / VAE / none), latent policy (and its variant
with a state estimator), code prior.

Paper App. "Network Structure": pi = {Emb_s, Emb_g, E, bottleneck, D}; teacher and student
are the same class with different input sizes and share one codebook (Sec. "Policy
Distillation"). Bottleneck losses are returned per sample (shape ``...``) so callers can
discount them with gamma^t as in Eq. 3.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from mugen_rl import distributed

ACTIVATIONS = {"elu": nn.ELU, "relu": nn.ReLU, "tanh": nn.Tanh, "silu": nn.SiLU}


def mlp(in_dim: int, hidden: Sequence[int], out_dim: int, activation: str = "elu",
        last_activation: bool = False) -> nn.Sequential:
    """Linear layers ``in_dim -> hidden... -> out_dim`` with ``activation`` between them."""
    dims = [in_dim, *hidden, out_dim]
    layers: list[nn.Module] = []
    for i, (a, b) in enumerate(zip(dims[:-1], dims[1:])):
        layers.append(nn.Linear(a, b))
        if i < len(dims) - 2 or last_activation:
            layers.append(ACTIVATIONS[activation]())
    return nn.Sequential(*layers)


class FixedNormalizer(nn.Module):
    """x -> (x - mean) / std with statistics fixed once from data (buffers; identity until
    `fit`), stds floored at ``std_floor`` so near-constant features are not blown up
    (ControlVAE / MoConVQ's world-model practice, applied to the policies' observations too)."""

    def __init__(self, dim: int):
        super().__init__()
        self.register_buffer("mean", torch.zeros(dim))
        self.register_buffer("std", torch.ones(dim))

    @torch.no_grad()
    def fit(self, x: Tensor, std_floor: float = 0.1) -> None:
        x = x.reshape(-1, self.mean.numel())
        self.mean.copy_(x.mean(0))
        self.std.copy_(x.std(0, unbiased=False).clamp_min(std_floor))

    def forward(self, x: Tensor) -> Tensor:
        return (x - self.mean) / self.std


class VectorQuantizer(nn.Module):
    """Nearest-neighbour VQ bottleneck with an EMA codebook (paper Eq. 3, VQ-VAE appendix A.1).

    The codebook, EMA cluster sizes N, EMA sums m and the ``initialized`` flag are buffers:
    they are learned by EMA, not by the optimizer, and round-trip through ``state_dict``.
    The codebook moves only in training mode, when ``forward(update=True)`` and not
    ``frozen`` (the student and the distillation stage use it frozen, Sec. "Skill Embeddings").
    It is k-means-initialized from the first such batch; dead codes are restarted at random
    current encoder outputs. A code is dead when its EMA count falls below ``dead_fraction``
    of the uniform share (the EMA of rows per update / number of codes), so the rule does not
    depend on the batch size; ``dead_threshold`` (an absolute count) is the older rule, which
    checkpoints that were trained with it keep. ``restarts`` counts restarted codes.

    With ``synchronize`` (data-parallel training, `mugen_rl.distributed`; set by `MuGen`) each
    update's code counts and sums are averaged over the ranks, and dead codes restart at rank 0's
    encoder outputs, in one all-reduce: the codebook stays the same on every rank.
    """

    def __init__(self, num_codes: int, code_dim: int, decay: float = 0.99, commitment: float = 0.05,
                 dead_threshold: float | None = None, eps: float = 1e-5, kmeans_iters: int = 10,
                 dead_fraction: float = 0.03):
        super().__init__()
        self.num_codes, self.code_dim = num_codes, code_dim
        self.in_dim = code_dim
        self.decay, self.commitment = decay, commitment
        self.dead_threshold, self.eps, self.kmeans_iters = dead_threshold, eps, kmeans_iters
        self.dead_fraction = dead_fraction
        self.register_buffer("restarts", torch.zeros((), dtype=torch.long), persistent=False)
        self.frozen = False
        self.synchronize = False
        codebook = torch.randn(num_codes, code_dim)
        self.register_buffer("codebook", codebook)
        self.register_buffer("ema_count", torch.ones(num_codes))
        self.register_buffer("ema_sum", codebook.clone())
        self.register_buffer("initialized", torch.tensor(False))
        self._known_initialized = False  # a host-side copy of `initialized`, so forward need not read it

    def _load_from_state_dict(self, *args, **kwargs):
        super()._load_from_state_dict(*args, **kwargs)
        self._known_initialized = False  # read the loaded flag once, at the next update

    def freeze(self) -> None:
        self.frozen = True

    def unfreeze(self) -> None:
        self.frozen = False

    def forward(self, z: Tensor, update: bool = True) -> tuple[Tensor, Tensor, Tensor]:
        """z (..., D) -> (zq straight-through (..., D), indices (...), commitment loss (...))."""
        flat = z.detach().reshape(-1, self.code_dim)
        if self.training and update and not self.frozen:
            if not self._known_initialized:  # one host read, not one per forward
                if not bool(self.initialized):
                    self._kmeans_init(flat)
                self._known_initialized = True
            idx = self.assign(flat)
            self._ema_update(flat, idx)
        else:
            idx = self.assign(flat)
        indices = idx.reshape(z.shape[:-1])
        zq = self.lookup(indices)
        # Eq. 3 writes beta1 ||sg(E(s, m)) - zq||; with an EMA codebook we use the standard
        # VQ-VAE commitment beta ||z - sg(zq)||^2 (van den Oord et al. 2017, Eq. 3), which trains E.
        commit = self.commitment * (z - zq.detach()).pow(2).mean(-1)
        return z + (zq - z).detach(), indices, commit

    def lookup(self, indices: Tensor) -> Tensor:
        """Codebook vectors (..., D) for integer indices (...)."""
        return F.embedding(indices, self.codebook)

    def assign(self, flat: Tensor) -> Tensor:
        """Index of the nearest code (Euclidean) for each row of flat (N, D)."""
        return torch.cdist(flat, self.codebook).argmin(-1)

    @torch.no_grad()
    def _kmeans_init(self, flat: Tensor) -> None:
        """A few Lloyd iterations from random batch rows; resets the EMA statistics."""
        n = flat.shape[0]
        pick = torch.randperm(n, device=flat.device)[:self.num_codes] if n >= self.num_codes \
            else torch.randint(n, (self.num_codes,), device=flat.device)
        centroids = flat[pick].clone()
        for _ in range(self.kmeans_iters):
            idx = torch.cdist(flat, centroids).argmin(-1)
            count = torch.bincount(idx, minlength=self.num_codes).to(flat.dtype)
            sums = torch.zeros_like(centroids).index_add_(0, idx, flat)
            used = count > 0
            centroids[used] = sums[used] / count[used, None]
        self.codebook.copy_(centroids)
        self.ema_sum.copy_(centroids)
        self.ema_count.fill_(1.0)
        self.initialized.fill_(True)

    @torch.no_grad()
    def _ema_update(self, flat: Tensor, idx: Tensor) -> None:
        """N <- dN + (1-d)n, m <- dm + (1-d) sum z, e = m / N (Laplace-smoothed); dead-code restart."""
        d = self.decay
        count = torch.bincount(idx, minlength=self.num_codes).to(flat.dtype)
        sums = torch.zeros_like(self.ema_sum).index_add_(0, idx, flat)
        fresh = flat[torch.randint(flat.shape[0], (self.num_codes,), device=flat.device)]  # restart candidates
        if self.synchronize:  # every rank's batch counts; restarts take rank 0's rows
            distributed.all_reduce_mean_([count, sums], from_main=[fresh])
        self.ema_count.mul_(d).add_(count, alpha=1 - d)
        self.ema_sum.mul_(d).add_(sums, alpha=1 - d)
        total = self.ema_count.sum()
        smoothed = (self.ema_count + self.eps) / (total + self.num_codes * self.eps) * total
        self.codebook.copy_(self.ema_sum / smoothed[:, None])
        # dead codes restart at random encoder outputs; written without asking the host whether
        # any code is dead (a GPU would wait for that answer at every rollout step)
        dead = self.dead()[:, None]
        self.restarts += dead.sum()
        self.codebook.copy_(torch.where(dead, fresh, self.codebook))
        self.ema_sum.copy_(torch.where(dead, fresh, self.ema_sum))
        self.ema_count.copy_(torch.where(dead[:, 0], torch.ones_like(self.ema_count), self.ema_count))

    @torch.no_grad()
    def metrics(self, indices: Tensor) -> dict[str, Tensor]:
        """Perplexity exp(H) of the code usage in ``indices`` and the number of dead codes (0-d tensors)."""
        p = torch.bincount(indices.flatten(), minlength=self.num_codes).float()
        p = p / p.sum()
        entropy = -(p * p.clamp_min(1e-12).log()).sum()
        return {"perplexity": entropy.exp(), "dead_codes": self.dead().sum().float()}

    def dead(self) -> Tensor:
        """(K,) bool: codes used too little (see the class docstring)."""
        if self.dead_threshold is not None:
            return self.ema_count < self.dead_threshold
        return self.ema_count < self.dead_fraction * self.ema_count.sum() / self.num_codes


class GaussianBottleneck(nn.Module):
    """VAE bottleneck (ablation "VAE-based", App. "Ablation Baselines").

    Input (..., 2D) = (mu, logvar); samples mu + sigma * eps in training, mu in eval.
    Loss: beta * KL(N(mu, sigma^2) || N(0, I)) = beta * 0.5 * sum(mu^2 + var - 1 - logvar).
    """

    def __init__(self, code_dim: int, beta: float = 0.05):
        super().__init__()
        self.code_dim, self.in_dim, self.beta = code_dim, 2 * code_dim, beta

    def forward(self, h: Tensor, update: bool = True) -> tuple[Tensor, None, Tensor]:
        mu, logvar = h.chunk(2, dim=-1)
        kl = 0.5 * (mu.pow(2) + logvar.exp() - 1.0 - logvar).sum(-1)
        zq = mu + torch.randn_like(mu) * (0.5 * logvar).exp() if self.training else mu
        return zq, None, self.beta * kl


class IdentityBottleneck(nn.Module):
    """No bottleneck (ablation "MLP baseline"): zq = z, zero latent loss."""

    def __init__(self, code_dim: int):
        super().__init__()
        self.code_dim = self.in_dim = code_dim

    def forward(self, z: Tensor, update: bool = True) -> tuple[Tensor, None, Tensor]:
        return z, None, z.new_zeros(z.shape[:-1])


def make_bottleneck(kind: str, code_dim: int, **kwargs) -> nn.Module:
    """"vq" -> VectorQuantizer(kwargs), "vae" -> GaussianBottleneck(kwargs), "none" -> identity."""
    if kind == "vq":
        return VectorQuantizer(kwargs.pop("num_codes", 512), code_dim, **kwargs)
    if kind == "vae":
        return GaussianBottleneck(code_dim, **kwargs)
    if kind == "none":
        return IdentityBottleneck(code_dim)
    raise ValueError(f"unknown bottleneck {kind!r}; expected 'vq', 'vae' or 'none'")


@dataclass
class PolicyOutput:
    """mean, std: (..., A) action distribution; z: encoder output (mu for "vae"); zq: the
    decoder's latent; indices: codes (vq only); latent_loss: (...) commitment or KL."""

    mean: Tensor
    std: Tensor
    z: Tensor
    zq: Tensor
    indices: Tensor | None
    latent_loss: Tensor


class LatentPolicy(nn.Module):
    """pi(a | s, g) = D(bottleneck(E(Emb_s(s), Emb_g(g))), Emb_s(s)) (App. "Network Structure").

    Teacher (global-space obs) and student (local-space obs) differ only in state_dim /
    goal_dim; pass the teacher's ``bottleneck`` module to the student to share the codebook,
    and ``update_codebook=False`` so the student never moves it. The decoder conditions on
    the state embedding, so goal information reaches the action only through the bottleneck.

    Defaults: emb 256 and 2x512 encoder/decoder layers match the 512-wide MLPs used for the
    world model of the same line of work (ControlVAE / MoConVQ); code_dim 64 with 512 codes is a
    VQ-VAE-scale codebook, large enough for hours of locomotion, small enough to stay used.
    The std is ``exp(clamp(log_std, *log_std_range))``, initialized near ``init_std``
    (0.05, the action noise used for rollouts through the world model). State and goal
    are normalized first (`FixedNormalizer`, identity until ``fit_normalization``); a
    ``state_mask`` hides state features from the policy, a ``decoder_state_mask`` from its
    decoder only (the encoder sees them, so they reach the action only through the code).
    """

    def __init__(self, state_dim: int, goal_dim: int, action_dim: int, bottleneck: str | nn.Module = "vq",
                 emb_dim: int = 256, encoder_hidden: Sequence[int] = (512, 512),
                 decoder_hidden: Sequence[int] = (512, 512), code_dim: int = 64, num_codes: int = 512,
                 update_codebook: bool = True, activation: str = "elu",
                 log_std_range: tuple[float, float] = (-5.0, 1.0), init_std: float = 0.05,
                 bottleneck_kwargs: dict | None = None, state_mask: Tensor | None = None,
                 decoder_state_mask: Tensor | None = None):
        super().__init__()
        # (state_dim,) 0 / 1: state features the policy (its decoder) does not see (zero after
        # normalization); rebuilt from the config, not saved in checkpoints
        self.register_buffer("state_mask", state_mask, persistent=False)
        self.register_buffer("decoder_state_mask", decoder_state_mask, persistent=False)
        if isinstance(bottleneck, str):
            kwargs = dict(bottleneck_kwargs or {})
            if bottleneck == "vq":
                kwargs.setdefault("num_codes", num_codes)
            bottleneck = make_bottleneck(bottleneck, code_dim, **kwargs)
        self.bottleneck = bottleneck
        self.update_codebook = update_codebook
        self.log_std_range = log_std_range
        self.state_norm, self.goal_norm = FixedNormalizer(state_dim), FixedNormalizer(goal_dim)
        self.emb_s = mlp(state_dim, [], emb_dim, activation, last_activation=True)
        self.emb_g = mlp(goal_dim, [], emb_dim, activation, last_activation=True)
        self.encoder = mlp(2 * emb_dim, encoder_hidden, bottleneck.in_dim, activation)
        self.decoder = mlp(bottleneck.code_dim + emb_dim, decoder_hidden[:-1], decoder_hidden[-1], activation,
                           last_activation=True)
        self.mean_head = nn.Linear(decoder_hidden[-1], action_dim)
        self.log_std_head = nn.Linear(decoder_hidden[-1], action_dim)
        for head, bias in ((self.mean_head, 0.0), (self.log_std_head, math.log(init_std))):
            nn.init.normal_(head.weight, std=0.01)
            nn.init.constant_(head.bias, bias)

    def fit_normalization(self, obs_state: Tensor, obs_goal: Tensor, std_floor: float = 0.1) -> None:
        self.state_norm.fit(obs_state, std_floor)
        self.goal_norm.fit(obs_goal, std_floor)

    def embed_state(self, obs_state: Tensor, mask: Tensor | None = None) -> Tensor:
        """Emb_s of the normalized state, ``state_mask`` (and `mask`) applied."""
        x = self.state_norm(obs_state)
        for m in (self.state_mask, mask):
            if m is not None:
                x = x * m
        return self.emb_s(x)

    def encode(self, obs_state: Tensor, obs_goal: Tensor) -> tuple[Tensor, Tensor]:
        """(state embedding, encoder output E(Emb_s(s), Emb_g(g)))."""
        e_s = self.embed_state(obs_state)
        return e_s, self.encoder(torch.cat([e_s, self.emb_g(self.goal_norm(obs_goal))], dim=-1))

    def decoder_state(self, obs_state: Tensor, state_emb: Tensor | None = None) -> Tensor:
        """The decoder's state input: the state embedding (``state_emb`` if the encoder made it),
        or with a ``decoder_state_mask`` the embedding of the state without the masked features."""
        if self.decoder_state_mask is not None:
            return self.embed_state(obs_state, self.decoder_state_mask)
        return self.embed_state(obs_state) if state_emb is None else state_emb

    def decode(self, obs_state: Tensor, zq: Tensor, state_emb: Tensor | None = None) -> tuple[Tensor, Tensor]:
        """Action (mean, std) from a latent; used alone with a code prior for generation."""
        h = self.decoder(torch.cat([zq, self.decoder_state(obs_state, state_emb)], dim=-1))
        return self.mean_head(h), self.log_std_head(h).clamp(*self.log_std_range).exp()

    def forward(self, obs_state: Tensor, obs_goal: Tensor) -> PolicyOutput:
        e_s, h = self.encode(obs_state, obs_goal)
        zq, indices, latent_loss = self.bottleneck(h, update=self.update_codebook)
        mean, std = self.decode(obs_state, zq, e_s)
        z = h[..., :self.bottleneck.code_dim]  # "vae": mu
        return PolicyOutput(mean, std, z, zq, indices, latent_loss)

    def act(self, obs_state: Tensor, obs_goal: Tensor, deterministic: bool = False) -> tuple[Tensor, PolicyOutput]:
        """Action a ~ N(mean, std) (reparameterized) and the forward output."""
        out = self(obs_state, obs_goal)
        action = out.mean if deterministic else out.mean + out.std * torch.randn_like(out.std)
        return action, out


class EstimatingPolicy(LatentPolicy):
    """A student whose decoder conditions on an estimate of the teacher's state (not in the paper).

    pi(a | o, g) = D(B(E(Emb_s(o), Emb_g(g))), Emb_d(X(o))): X estimates, from the student's
    proprioception o (its history frames), the teacher's state s^T in the teacher's normalized
    units; Emb_d and D have the shapes of the teacher's Emb_s and D^T, so they can start as
    copies of them (`MuGen.start_student`). The code still comes from the student's own
    encoder; only the decoder's view of the state changes. Motivation: the teacher's decoder
    on the student's codes keeps most of the teacher's SR given the true state, the student's
    own decoder does not (models/g1_lafan1_ablation/README.md, "Known weaknesses").
    """

    def __init__(self, state_dim: int, goal_dim: int, action_dim: int, estimate_dim: int,
                 estimator_hidden: Sequence[int], emb_dim: int = 256, activation: str = "elu", **kwargs):
        super().__init__(state_dim, goal_dim, action_dim, emb_dim=emb_dim, activation=activation, **kwargs)
        self.estimator = mlp(state_dim, estimator_hidden, estimate_dim, activation)
        self.emb_d = mlp(estimate_dim, [], emb_dim, activation, last_activation=True)

    def estimate(self, obs_state: Tensor) -> Tensor:
        """X(o): the teacher's normalized state, estimated from the student's state obs."""
        return self.estimator(self.state_norm(obs_state))

    def decoder_state(self, obs_state: Tensor, state_emb: Tensor | None = None) -> Tensor:
        return self.emb_d(self.estimate(obs_state))


class PriorEncoder(nn.Module):
    """Categorical prior p(k | s) over codebook indices (Sec. "Generation Ability")."""

    def __init__(self, state_dim: int, num_codes: int, hidden: Sequence[int] = (512, 512),
                 activation: str = "elu"):
        super().__init__()
        self.state_norm = FixedNormalizer(state_dim)
        self.net = mlp(state_dim, hidden, num_codes, activation)

    def forward(self, state: Tensor) -> Tensor:
        """Logits (..., num_codes)."""
        return self.net(self.state_norm(state))

    def loss(self, state: Tensor, target_indices: Tensor) -> Tensor:
        """Cross-entropy against the teacher's code indices (scalar, mean)."""
        logits = self(state)
        return F.cross_entropy(logits.reshape(-1, logits.shape[-1]), target_indices.reshape(-1))

    @torch.no_grad()
    def sample(self, state: Tensor, deterministic: bool = False) -> Tensor:
        """Code indices (...) sampled from (or the argmax of) the prior."""
        logits = self(state)
        if deterministic:
            return logits.argmax(-1)
        return torch.distributions.Categorical(logits=logits).sample()


class CodeTransitionPrior(nn.Module):
    """Categorical prior p(k_t | s_t, k_{t-1}) over codebook indices (beyond the paper, whose
    prior p(k | s) of Sec. "Generation Ability" sees the state alone): the previous code,
    embedded, carries the motion a code is a step of, so codes drawn one at a time continue a
    gait instead of restarting one every step (`mugen_rl.code_transitions`)."""

    def __init__(self, state_dim: int, num_codes: int, hidden: Sequence[int] = (512, 512), code_emb: int = 64,
                 activation: str = "elu"):
        super().__init__()
        self.state_norm = FixedNormalizer(state_dim)
        self.code_emb = nn.Embedding(num_codes, code_emb)
        self.net = mlp(state_dim + code_emb, hidden, num_codes, activation)

    def forward(self, state: Tensor, prev_codes: Tensor) -> Tensor:
        """Logits (..., num_codes)."""
        return self.net(torch.cat([self.state_norm(state), self.code_emb(prev_codes)], -1))

    def loss(self, state: Tensor, prev_codes: Tensor, codes: Tensor) -> Tensor:
        """Cross-entropy against the codes that followed (scalar, mean)."""
        return F.cross_entropy(self(state, prev_codes), codes)

    @torch.no_grad()
    def sample(self, state: Tensor, prev_codes: Tensor, deterministic: bool = False) -> Tensor:
        """Code indices (...) sampled from (or the argmax of) the prior."""
        logits = self(state, prev_codes)
        if deterministic:
            return logits.argmax(-1)
        return torch.distributions.Categorical(logits=logits).sample()
