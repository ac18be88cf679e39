"""Adaptive start-state sampling: start more segments where the policy fails.

BeyondMimic's "adaptive sampling" (HybridRobotics/whole_body_tracking), over the bins of every clip of a library
instead of one long motion. Every clip is cut into bins of ``bin_seconds``. Each control step, the
falls are counted in the bin of the frame the env was tracking when it fell, and every
bin's count is smoothed by an exponential moving average, f_b <- alpha * falls_b +
(1 - alpha) * f_b. A new segment starts in bin b with probability

    p_b = (1 - u) * w_b / sum(w) + u * frames_b / frames,    w_b = sum_{k < K} lambda^k f_{b+k},

where the sum runs over the next K bins of the same clip (a fall is often caused a little
earlier), u is the uniform share that keeps every motion in the data, and the start frame
is uniform inside the bin. Before the first fall p is the uniform share over frames alone.

With ``weighting="rate"`` (not in BeyondMimic), f_b is replaced by the bin's expected falls
per pass, its fall rate times its frames,

    r_b = (f_b + alpha kappa rbar_c) / (v_b + alpha kappa),    w_b = r_b * frames_b,

v_b the same moving average of the control steps spent tracking bin b, rbar_c = sum f / sum v
over the bin's clip, and kappa (``prior_steps``) the control steps of evidence that a bin's own
rate needs to move away from its clip's (a pseudo-count, as in empirical-Bayes shrinkage). Why:
counts grow with the starts a bin is given, so p_b ~ f_b feeds on itself, and one hard spot takes
the starts from every other clip (74% of `g1_lafan1_locomotion`'s starts went to one run clip in
a 2000-iteration fine-tuning); a rate does not. Why the pseudo-count: the memory holds ~76 steps
per bin at 256 envs over an hour of 1 s bins, and a fall rate of ~1e-3 per step gives ~0.08 falls
per bin, so a bin's raw rate is mostly one fall over a few steps (a bin reached once by a uniform
start that falls at once would draw half of all starts); shrunk, one fall moves a bin little, a
cluster of falls much, and a bin never visited has its clip's rate. At the default ``alpha`` that
leaves little but per-clip rates on an hour of motion (start entropy 0.983 of uniform's after a
2000-iteration fine-tuning); a memory as long as the run (``alpha`` 2e-5: ~3800 steps per bin)
put the bins of a known hard turn at the top of their clip, and moved the runs' share of the
starts from 28% to 39% (`g1_lafan1_locomotion`'s work-in-progress notes, 2026-12-24).

Falls of episodes shorter than ``min_steps_up`` control steps are not counted (not in
BeyondMimic; 0, off, by default): such a fall says that the start state was unrecoverable, not
where the policy fails when it tracks. Counted, a bin whose every start fails at once (a LAFAN1
kneel that the retargeting left with both feet 0.3 m in the air: each start there falls within
~4 steps) draws more starts the more it fails, and took about half of the fall statistics of
`g1_lafan1_locomotion`'s fine-tuning. It judges episode starts (reference-state resets) only: a
new segment inside an episode starts from the robot's own state, and a fall soon after counts.

The paper itself draws start states uniformly (Alg. 1, RSI); this is off by default. The
statistics live in the env; the trainers checkpoint them (`state_dict`), so a resumed run
starts its segments where the interrupted one would have.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor


@dataclass
class AdaptiveSampling:
    """`AdaptiveSampler` settings: BeyondMimic's 1 s bins; K = 1, lambda 0.8 and a uniform share
    of 0.1 as in BeyondMimic's motion command config."""

    enabled: bool = False
    bin_seconds: float = 1.0
    alpha: float = 0.001  # EMA rate per control step: a memory of ~1000 steps (~40 iterations of 24)
    kernel_bins: int = 1  # K
    decay: float = 0.8  # lambda
    uniform_ratio: float = 0.1  # u
    min_steps_up: int = 0  # falls of episodes shorter than this are not counted (0: all are)
    weighting: str = "falls"  # "falls" (BeyondMimic's counts) or "rate" (falls per step tracked, shrunk)
    prior_steps: float = 1000.0  # kappa of "rate": ~1 fall at the fine-tunings' ~1e-3 falls per step

    def validate(self) -> None:
        checks = {"bin_seconds": self.bin_seconds > 0, "alpha": 0 < self.alpha <= 1,
                  "kernel_bins": isinstance(self.kernel_bins, int) and self.kernel_bins >= 1,
                  "decay": 0 <= self.decay <= 1, "uniform_ratio": 0 <= self.uniform_ratio <= 1,
                  "min_steps_up": isinstance(self.min_steps_up, int) and self.min_steps_up >= 0,
                  "weighting": self.weighting in ("falls", "rate"), "prior_steps": self.prior_steps >= 0}
        bad = [k for k, ok in checks.items() if not ok]
        if bad:
            raise ValueError(f"AdaptiveSampling: invalid {', '.join(f'{k}={getattr(self, k)!r}' for k in bad)} "
                             "(bin_seconds > 0, 0 < alpha <= 1, kernel_bins >= 1, decay and uniform_ratio in [0, 1], "
                             "min_steps_up an integer >= 0, weighting 'falls' or 'rate', prior_steps >= 0)")


class AdaptiveSampler:
    """Per-bin fall statistics of a motion library and segment starts drawn from them.

    Args:
        cfg: the settings.
        clip_length: (C,) frames per clip.
        fps: frames per second of the library.
    """

    def __init__(self, cfg: AdaptiveSampling, clip_length: Tensor, fps: float):
        cfg.validate()
        self.cfg = cfg
        self.device = clip_length.device
        self.bin_frames = max(1, int(round(cfg.bin_seconds * fps)))
        lengths = clip_length.long()
        bins_per_clip = (lengths + self.bin_frames - 1) // self.bin_frames
        self.clip_first_bin = torch.cumsum(bins_per_clip, 0) - bins_per_clip  # (C,)
        #: per bin: its clip, first frame and frame count
        self.bin_clip = torch.repeat_interleave(torch.arange(len(lengths), device=self.device), bins_per_clip)
        local = torch.arange(len(self.bin_clip), device=self.device) - self.clip_first_bin[self.bin_clip]
        self.bin_start = local * self.bin_frames
        self.bin_size = torch.minimum(lengths[self.bin_clip] - self.bin_start,
                                      torch.full_like(self.bin_start, self.bin_frames))
        self.clip_length = lengths
        self.failures = torch.zeros(self.num_bins, dtype=torch.float64, device=self.device)  # f_b
        self.visits = torch.zeros_like(self.failures)  # v_b
        #: whether its env starts segments by `sample` (False: uniformly, the statistics still count)
        self.active = True

    @property
    def num_bins(self) -> int:
        return int(self.bin_clip.numel())

    def bin_of(self, clip: Tensor, frame: Tensor) -> Tensor:
        """Global bin index of `frame` of `clip` (frames clamped to the clip)."""
        frame = torch.minimum(frame, self.clip_length[clip] - 1).clamp_min(0)
        return self.clip_first_bin[clip] + frame // self.bin_frames

    def record(self, clip: Tensor, frame: Tensor, fell: Tensor, episode_length: Tensor) -> None:
        """One control step: count the envs that fell (bool (N,)) at their (clip, frame) after
        `episode_length` (N,) steps of their episode (at least ``min_steps_up``), and the steps of
        every env that far into its episode, then update the moving averages of every bin."""
        up = episode_length >= self.cfg.min_steps_up
        b = self.bin_of(clip, frame)
        # index_add_, not a mask or bincount (which reads its input's range back to the host)
        falls = torch.zeros_like(self.failures).index_add_(0, b, (fell & up).to(self.failures.dtype))
        steps = torch.zeros_like(self.visits).index_add_(0, b, up.to(self.visits.dtype))
        a = self.cfg.alpha
        self.failures = a * falls + (1 - a) * self.failures
        self.visits = a * steps + (1 - a) * self.visits

    def weights(self) -> Tensor:
        """(num_bins,) what the kernel smooths: the fall counts f_b, or the shrunk rates times
        the bins' frames (module docstring)."""
        if self.cfg.weighting == "falls":
            return self.failures
        # f <= v in every bin (one mask counts both), so x / max(v, tiny) is 0 where nothing was tracked
        tiny = torch.finfo(self.failures.dtype).tiny
        per_clip = torch.zeros((len(self.clip_length), 2), dtype=self.failures.dtype, device=self.device)
        per_clip.index_add_(0, self.bin_clip, torch.stack([self.failures, self.visits], -1))
        clip_rate = per_clip[:, 0] / per_clip[:, 1].clamp_min(tiny)
        prior = self.cfg.alpha * self.cfg.prior_steps  # kappa in the moving averages' units
        rate = (self.failures + prior * clip_rate[self.bin_clip]) / (self.visits + prior).clamp_min(tiny)
        return rate * self.bin_size.to(rate.dtype)

    def probabilities(self) -> Tensor:
        """(num_bins,) start probabilities p_b (module docstring)."""
        c = self.cfg
        idx = torch.arange(self.num_bins, device=self.device)
        f = self.weights()
        w = torch.zeros_like(f)
        for k in range(c.kernel_bins):  # K is small (1 by default): a loop over kernel taps
            ahead = (idx + k).clamp_max(self.num_bins - 1)
            same_clip = (idx + k < self.num_bins) & (self.bin_clip[ahead] == self.bin_clip)
            w = w + (c.decay ** k) * torch.where(same_clip, f[ahead], torch.zeros_like(w))
        uniform = self.bin_size.to(w.dtype) / self.bin_size.sum()
        total = w.sum()
        mixed = (1 - c.uniform_ratio) * w / torch.where(total > 0, total, torch.ones_like(total)) \
            + c.uniform_ratio * uniform
        return torch.where(total > 0, mixed, uniform)  # no falls yet: uniform

    def sample(self, n: int, generator: torch.Generator | None = None) -> tuple[Tensor, Tensor]:
        """Clip ids and start frames of `n` segments: a bin by `probabilities`, then a uniform
        frame inside it (at most the clip's second-to-last frame, so a segment has a step)."""
        b = torch.multinomial(self.probabilities(), n, replacement=True, generator=generator)
        u = torch.rand(n, generator=generator, dtype=torch.float64, device=self.device)
        frame = self.bin_start[b] + (u * self.bin_size[b]).long().clamp_max(self.bin_size[b] - 1)
        clip = self.bin_clip[b]
        return clip, torch.minimum(frame, (self.clip_length[clip] - 2).clamp_min(0))

    def state_dict(self) -> dict:
        """The statistics f_b and v_b (a checkpoint's ``adaptive_sampler``)."""
        return {"failures": self.failures.clone(), "visits": self.visits.clone()}

    def load_state_dict(self, state: dict) -> str | None:
        """Restore `state_dict`'s statistics; ValueError if they were counted over another
        number of bins (another motion library or ``bin_seconds``). A line saying why they
        start afresh when rates are asked of statistics saved without visits (before v_b was
        counted), else None."""
        failures = torch.as_tensor(state["failures"])
        if failures.shape != self.failures.shape:
            raise ValueError(f"fall statistics over {failures.numel()} bins, this env's motions have {self.num_bins}")
        if "visits" not in state and self.cfg.weighting == "rate":  # old counts over fresh visits: wrong rates
            return "fall statistics saved without visit counts (weighting='rate' needs both): they start afresh"
        visits = torch.as_tensor(state.get("visits", torch.zeros_like(failures)))
        if visits.shape != failures.shape:
            raise ValueError(f"visit counts over {visits.numel()} bins, fall statistics over {failures.numel()}")
        self.failures, self.visits = failures.to(self.failures), visits.to(self.visits)
        return None

    def entropy(self) -> Tensor:
        """Entropy of `probabilities` over that of the uniform share (1: uniform over frames), a
        0-d tensor."""
        p, q = self.probabilities(), self.bin_size.double() / self.bin_size.sum()
        h = lambda x: -torch.xlogy(x, x).sum()  # noqa: E731  (0 log 0 = 0)
        if self.num_bins == 1:
            return torch.ones((), dtype=p.dtype, device=self.device)
        return h(p) / h(q)
