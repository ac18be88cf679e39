"""Fit a code prior that sees the previous code, p(k_t | s_t, k_{t-1}), on a student's own
tracking of its training clips (beyond the paper; `mugen_rl.code_transitions`).

    python benchmarks/fit_transition_prior.py --checkpoint CK [--prior-from MUGEN] --out PRIOR.pt
                                              [--steps 1500] [--num-envs 64] [--epochs 10] [--seed 0] [--motion-dir DIR]

CK is a MuGen checkpoint, or with ``--prior-from MUGEN`` a PPO fine-tuning of MUGEN's student
(`mugen_rl.finetune.with_finetuned_student`). Its student tracks the training clips for
``--steps`` control steps in ``--num-envs`` envs of the training env (its config: Tab. domain
randomization, resets where it falls); the prior is fitted to the codes its encoder chose,
starting from the checkpoint's own prior's state normalization. The last line is
``accuracy: X repeats: Y`` (argmax accuracy on the data; share of steps whose code repeats the
previous one). Then: ``benchmarks/generation.py ... --transition-prior PRIOR.pt``.
"""

from __future__ import annotations

import argparse
import os
import sys
import time


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="fit_transition_prior.py", description=__doc__.split("\n\n")[0])
    p.add_argument("--checkpoint", required=True)
    p.add_argument("--prior-from", metavar="MUGEN", help="the MuGen checkpoint whose codebook --checkpoint's student "
                   "(a PPO fine-tuning) decodes")
    p.add_argument("--out", required=True, help="the prior file to write")
    p.add_argument("--steps", type=int, default=1500)
    p.add_argument("--num-envs", type=int, default=64)
    p.add_argument("--epochs", type=int, default=10)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--motion-dir", help="folder of LAFAN1 G1 CSVs (LAFAN1 checkpoints)")
    args = p.parse_args(argv)
    if min(args.steps, args.num_envs, args.epochs) < 1:
        raise SystemExit("fit_transition_prior.py: error: --steps, --num-envs and --epochs must be positive")

    import torch

    from mugen_gym.env import MuGenG1TrackingVecEnv
    from mugen_rl import code_transitions
    from mugen_rl.checkpoints import CheckpointError, load_policy
    from mugen_rl.networks import CodeTransitionPrior
    from runners.eval import motion_sets

    torch.manual_seed(args.seed)
    try:
        policy = load_policy(args.checkpoint, "student")
        if args.prior_from:
            from mugen_rl.finetune import with_finetuned_student

            policy = with_finetuned_student(load_policy(args.prior_from, "student"), policy)
        if policy.prior is None:
            raise CheckpointError(f"{args.checkpoint}: no code prior (a VQ MuGen checkpoint, or --prior-from one)")
    except CheckpointError as e:
        raise SystemExit(f"fit_transition_prior.py: error: {e}") from None
    (lib, _), = motion_sets(policy, ["seen"], motion_dir=args.motion_dir).values()
    cfg = policy.env_config()
    cfg.compile = False  # one short run: compiling the env would cost more than it saves
    env = MuGenG1TrackingVecEnv(num_envs=args.num_envs, motion_lib=lib, cfg=cfg)
    t0 = time.time()
    try:
        with torch.inference_mode():
            states, prevs, codes = code_transitions.collect(policy, env, args.steps, args.seed)
    finally:
        env.close()
    states, prevs, codes = states.clone(), prevs.clone(), codes.clone()  # out of inference mode
    collected = time.time() - t0
    prior = CodeTransitionPrior(policy.state_dim, int(policy.num_codes))
    stats = code_transitions.fit(prior, states, prevs, codes, args.epochs,
                                 generator=torch.Generator().manual_seed(args.seed))
    meta = {"checkpoint": os.path.abspath(args.checkpoint),
            "prior_from": os.path.abspath(args.prior_from) if args.prior_from else None,
            "steps": args.steps, "num_envs": args.num_envs, "epochs": args.epochs, "seed": args.seed, **stats}
    code_transitions.save(args.out, prior, policy, meta)
    print(f"fit_transition_prior: {len(states)} steps collected in {collected:.0f} s, fitted in "
          f"{time.time() - t0 - collected:.0f} s; loss {stats['loss']:.3f}; wrote {args.out}")
    print(f"accuracy: {stats['accuracy']:.3f} repeats: {stats['repeats']:.3f}")
    return 0


if __name__ == "__main__":
    sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    sys.exit(main())
