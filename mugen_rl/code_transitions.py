"""A code prior that remembers the previous code, fitted on a student's own tracking (beyond the paper).

The paper generates by sampling k ~ p(k | s) each step (Sec. "Generation Ability"). On
`g1_lafan1_locomotion` that prior predicts the teacher's code with 6% accuracy, and codes drawn
one at a time do not continue a motion: with the distilled decoder the robot falls within
4-7 s; with a PPO-fine-tuned decoder it stays up but steps about on the spot
(``models/g1_lafan1_locomotion/finetune_continued2_soup``). `CodeTransitionPrior` adds the
previous code, p(k_t | s_t, k_{t-1}), fitted here by cross-entropy on (s_t, k_{t-1}, k_t) of
the student tracking the training clips in the training env (Tab. domain randomization), its
codes the student's own encoder's (the codes its decoder was trained on):

    python benchmarks/fit_transition_prior.py --checkpoint FINETUNED --prior-from MUGEN --out PRIOR.pt
    python benchmarks/generation.py --checkpoint FINETUNED --prior-from MUGEN --transition-prior PRIOR.pt

A file of it holds its weights, sizes and the codebook it was fitted over; `load` refuses it for
a policy with another codebook.
"""

from __future__ import annotations

import torch
from torch import Tensor

from mugen_gym.files import atomic_path
from mugen_rl.checkpoints import CheckpointError, LoadedPolicy, read_checkpoint_file
from mugen_rl.networks import CodeTransitionPrior

FORMAT = "mugen-code-transition-prior-1"


@torch.no_grad()
def collect(policy: LoadedPolicy, env, steps: int, seed: int) -> tuple[Tensor, Tensor, Tensor]:
    """(states (T N, S), previous codes, codes) of `policy`'s student tracking in `env` (an
    autoresetting vector env) for `steps` control steps; at an episode's first step the
    previous code is the code itself."""
    obs = env.reset_tensors(seed=seed)
    n = obs["student"].shape[0]
    prev = torch.zeros(n, dtype=torch.long, device=obs["student"].device)
    first = torch.ones(n, dtype=torch.bool, device=prev.device)
    states, prevs, codes = [], [], []
    for _ in range(steps):
        x = obs["student"]
        out = policy.policy(x[..., :policy.state_dim], x[..., policy.state_dim:])
        prev = torch.where(first, out.indices, prev)
        states.append(x[..., :policy.state_dim].clone())
        prevs.append(prev.clone())
        codes.append(out.indices.clone())
        obs, _, terminated, truncated, _ = env.step_tensors(out.mean)
        first, prev = terminated | truncated, out.indices
    return torch.cat(states), torch.cat(prevs), torch.cat(codes)


def fit(prior: CodeTransitionPrior, states: Tensor, prevs: Tensor, codes: Tensor, epochs: int,
        learning_rate: float = 3e-4, batch_size: int = 1024, generator: torch.Generator | None = None) -> dict:
    """Adam on the cross-entropy over shuffled minibatches; the state normalizer is fitted to
    `states` first. Returns the last epoch's mean loss and the accuracy (argmax) on all data."""
    prior.state_norm.fit(states)
    opt = torch.optim.Adam(prior.parameters(), lr=learning_rate)
    for _ in range(epochs):
        total, batches = torch.zeros(()), 0
        for idx in torch.randperm(len(states), generator=generator).split(batch_size):
            loss = prior.loss(states[idx], prevs[idx], codes[idx])
            opt.zero_grad()
            loss.backward()
            opt.step()
            total, batches = total + loss.detach(), batches + 1
    with torch.no_grad():
        accuracy = (prior(states, prevs).argmax(-1) == codes).double().mean()
    return {"loss": float(total / max(batches, 1)), "accuracy": float(accuracy),
            "repeats": float((prevs == codes).double().mean())}


def save(path: str, prior: CodeTransitionPrior, policy: LoadedPolicy, meta: dict) -> None:
    """Write `prior` (fitted over `policy`'s codebook) atomically, with `meta` (how it was fitted)."""
    sizes = {"state_dim": prior.state_norm.mean.numel(), "num_codes": prior.code_emb.num_embeddings,
             "code_emb": prior.code_emb.embedding_dim,
             "hidden": [m.out_features for m in prior.net if isinstance(m, torch.nn.Linear)][:-1]}
    with atomic_path(path) as tmp:
        torch.save({"format": FORMAT, "state_dict": prior.state_dict(), "sizes": sizes,
                    "codebook": policy.codebook.codebook.detach().clone(), "meta": meta}, tmp)


def load(path: str, policy: LoadedPolicy) -> CodeTransitionPrior:
    """The prior of `path` (read with ``weights_only=True``), or a `CheckpointError` when it is
    not one or was fitted over another codebook than `policy`'s."""
    ckpt = read_checkpoint_file(path)
    if not isinstance(ckpt, dict) or ckpt.get("format") != FORMAT:
        raise CheckpointError(f"{path}: not a code transition prior (format {FORMAT!r})")
    if policy.codebook is None or not torch.equal(ckpt["codebook"].to(policy.codebook.codebook),
                                                  policy.codebook.codebook):
        raise CheckpointError(f"{path}: fitted over another codebook than {policy.path}'s")
    sizes = ckpt["sizes"]
    prior = CodeTransitionPrior(sizes["state_dim"], sizes["num_codes"], sizes["hidden"], sizes["code_emb"])
    prior.load_state_dict(ckpt["state_dict"])
    return prior.eval()
