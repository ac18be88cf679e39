"""Where a run's adaptive sampler starts its segments: a checkpoint's fall statistics by clip.

    python benchmarks/sampler_stats.py --checkpoint RUN/model_<i>.pt [--motion-dir DIR] [--top 3]

For each clip of the checkpoint's training motions: its share of the fall statistics (the
moving averages f_b of `mugen_gym.motion.sampling`, summed over its bins), its share of the
segment starts p_b (the uniform share included) and its bins with the most falls (seconds into
the clip). A clip that takes a large share of the falls while `mugen-eval` tracks it well from
frame 0 has starts that cannot succeed (an infeasible reference frame: `Episode/falls_at_start`
in the run's logs; `env.adaptive_sampling.min_steps_up` leaves such falls out). Checkpoints
carry these statistics since 2026-12-24 (MuGen's and PPO's runners). Last line:
``most falls: CLIP SHARE``.
"""

from __future__ import annotations

import argparse

from mugen_gym.motion.sampling import AdaptiveSampler, AdaptiveSampling
from mugen_rl.checkpoints import CheckpointError, load_policy, read_checkpoint_file
from runners.common import UserError
from runners.eval import motion_sets


def clip_shares(sampler: AdaptiveSampler, names: list[str], fps: float, top: int) -> list[dict]:
    """Per clip: name, share of the falls and of the starts, and its `top` bins by falls as
    (second, share of all falls); most falls first."""
    falls, starts = sampler.failures, sampler.probabilities()
    total = float(falls.sum())
    rows = []
    for c, name in enumerate(names):
        mine = (sampler.bin_clip == c).nonzero().squeeze(-1)
        f = falls[mine]
        order = f.argsort(descending=True)[:top]
        rows.append({"clip": name, "falls": float(f.sum()) / total if total else 0.0,
                     "starts": float(starts[mine].sum()),
                     "top_bins": [(int(sampler.bin_start[mine[b]]) / fps, float(f[b]) / total)
                                  for b in order if f[b] > 0]})
    return sorted(rows, key=lambda r: -r["falls"])


def main(argv=None) -> list[dict]:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--checkpoint", required=True, help="a model_<iter>.pt of mugen-train (mugen, mlp, vae or ppo)")
    p.add_argument("--motion-dir", help="folder of LAFAN1 G1 CSVs (LAFAN1 tasks; or $MUGEN_MOTION_DIR)")
    p.add_argument("--top", type=int, default=3, help="bins listed per clip")
    args = p.parse_args(argv)

    state = read_checkpoint_file(args.checkpoint).get("adaptive_sampler")
    if state is None:
        raise SystemExit(f"{args.checkpoint}: no adaptive-sampling statistics (adaptive sampling off, or a "
                         "checkpoint from before 2026-12-24)")
    policy = load_policy(args.checkpoint)
    lib = motion_sets(policy, ["seen"], motion_dir=args.motion_dir)["seen"][0]
    sampler = AdaptiveSampler(AdaptiveSampling(**policy.config["env"]["adaptive_sampling"]), lib.clip_length, lib.fps)
    try:
        why_not = sampler.load_state_dict(state)
    except ValueError as e:
        raise CheckpointError(f"{args.checkpoint}: {e}") from None
    if why_not:
        raise CheckpointError(f"{args.checkpoint}: {why_not}")
    rows = clip_shares(sampler, list(lib.names), lib.fps, args.top)
    print(f"{args.checkpoint}: {sampler.num_bins} bins of {sampler.cfg.bin_seconds:g} s, "
          f"min_steps_up {sampler.cfg.min_steps_up}, weighting {sampler.cfg.weighting}, "
          f"start entropy {float(sampler.entropy()):.3f} of uniform's")
    print("| clip | share of falls | share of starts | bins with most falls (s: share) |")
    print("|---|---|---|---|")
    for r in rows:
        bins = ", ".join(f"{s:g}: {share:.3f}" for s, share in r["top_bins"])
        print(f"| {r['clip']} | {r['falls']:.3f} | {r['starts']:.3f} | {bins} |")
    print(f"most falls: {rows[0]['clip']} {rows[0]['falls']:.3f}" if float(sampler.failures.sum()) > 0
          else "most falls: none recorded")
    return rows


if __name__ == "__main__":
    try:
        main()
    except (CheckpointError, UserError) as e:  # a bad checkpoint or missing motions: one line, no traceback
        raise SystemExit(f"sampler_stats: {e}") from None
