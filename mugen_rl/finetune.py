"""RL fine-tuning of a distilled MuGen student with rsl-rl's PPO (beyond the paper).

``mugen-train --task T --algo ppo --student-from CK`` runs the ``ppo`` baseline (`mugen_rl.ppo`:
rsl-rl's own `OnPolicyRunner` and `PPO`, the env's tracking reward, the actor on the student
observation, the critic on the teacher's) with one change: the actor's network is the MuGen
student of checkpoint CK (`StudentActorNetwork`: encoder -> codebook -> decoder, its weights and
codebook copied, the codebook fixed) instead of a fresh MLP. Why: distilled by Eq. 4 the student
keeps 0.4-0.6 of its teacher's seen SR under Tab. domain's sensor noise, while PPO's own actor
on the same noisy observations stays up (models/g1_lafan1_ablation/README.md): trackers that
distil a privileged teacher finish their students with RL (TWIST, OmniH2O).

Two things differ from a PPO run from scratch (``ppo.finetune``, `PpoFinetuneConfig`): the
first ``critic_warmup_iterations`` update the critic alone (the actor frozen by the
`CriticWarmup` callback until then), so the fresh critic's advantages cannot undo the
distillation before they mean anything, and then the actor starts at a small learning rate
(``learning_rate``, from which PPO's adaptive schedule goes on); the Gaussian's std starts at
``init_std`` (MuGen's rollout noise).

Beyond that, ``teacher_bc_learning_rate`` > 0 adds the checkpoint's frozen teacher (`TeacherBC`):
after each of PPO's updates, the actor's mean is fitted to the teacher's actions on the states of
the rollout just collected, RL+BC as in TWIST's and OmniH2O's students, to hold the tracking
that PPO's reward alone lets drift (models/g1_lafan1_ablation/finetune/README.md).

A fine-tuning can go on without the student's quantizer (``--resume CK --set
ppo.actor.network_cfg.bottleneck=none``): the same weights, the encoder's output decoded as it is
(beyond the paper; generation, which decodes the codebook's vectors, then refuses the checkpoint).
It can also go on with a longer history (``--resume CK --student-history N``, N above CK's #HS),
later reference frames in its goal (``--set env.student_goal_lookahead=[3,9]`` where CK had fewer)
or wider hidden layers (``--set ppo.actor.network_cfg.sizes.decoder_hidden=[512,512]``):
`grow_student` starts the larger actor as CK's exactly, its new inputs and units weighted zero.

The network's architecture is recorded in the run's ``config.json`` (``ppo.actor.network_cfg``,
`student_network_cfg`), so `mugen_rl.ppo.build_actor` rebuilds it for mugen-eval / -play /
-export like any ppo actor; mugen-export writes the MuGen student's graph (`OnnxStudent`).
"""

from __future__ import annotations

import copy

import torch
from torch import Tensor, nn

from mugen_gym.observation_layout import STUDENT_GOAL_DIM
from mugen_rl import distributed
from mugen_rl.algorithm import student_class, student_sizes
from mugen_rl.checkpoints import CheckpointError, LoadedPolicy, load_policy
from mugen_rl.config import STUDENT_ACTOR_NETWORK
from mugen_rl.networks import EstimatingPolicy, LatentPolicy

#: the bottlenecks a fine-tuned student may have: a VAE's samples would make PPO's mean random
FINETUNE_BOTTLENECKS = ("vq", "none")


class StudentActorNetwork(nn.Module):
    """An rsl-rl ``MLPModel`` network (its ``network_cfg``): student observation (state frames,
    then the goal) -> the student's action mean, `LatentPolicy.forward` with the codebook fixed
    (straight-through, so PPO's gradients reach the encoder as Eq. 4's do); an `EstimatingPolicy`
    where `sizes` has the estimator's (`mugen_rl.algorithm.student_sizes`)."""

    def __init__(self, input_dim: int, output_dim: int, state_dim: int, goal_dim: int, bottleneck: str,
                 sizes: dict):
        super().__init__()
        if input_dim != state_dim + goal_dim:
            raise ValueError(f"StudentActorNetwork: the actor's observation has {input_dim} values, the student "
                             f"takes {state_dim} (state) + {goal_dim} (goal)")
        if bottleneck not in FINETUNE_BOTTLENECKS:
            raise ValueError(f"StudentActorNetwork: bottleneck {bottleneck!r} cannot be fine-tuned "
                             f"(one of {', '.join(FINETUNE_BOTTLENECKS)})")
        self.state_dim, self.goal_dim = state_dim, goal_dim
        self.policy = student_class(sizes)(state_dim, goal_dim, output_dim, bottleneck=bottleneck,
                                           update_codebook=False, **sizes)
        if bottleneck == "none":
            self.register_load_state_dict_pre_hook(_drop_codebook)

    def forward(self, x: Tensor) -> Tensor:
        return self.policy(x[..., :self.state_dim], x[..., self.state_dim:]).mean


def _drop_codebook(module, state_dict: dict, prefix: str, *args) -> None:
    """Load a VQ student's weights into the same network without its quantizer: the codebook's
    entries are dropped, so ``--resume CK --set ppo.actor.network_cfg.bottleneck=none`` goes on
    from CK with the encoder's output passed to the decoder unquantized (beyond the paper: the
    256 codes' 8 bits per step are the only way the goal reaches the action, Sec. "Skill Embeddings")."""
    for key in [k for k in state_dict if k.startswith(prefix + "policy.bottleneck.")]:
        del state_dict[key]


#: the entries of a `StudentActorNetwork`'s state dict whose last axis is the state input
STATE_INPUTS = ("mlp.policy.state_norm.mean", "mlp.policy.state_norm.std", "mlp.policy.emb_s.0.weight",
                "mlp.policy.estimator.0.weight")
#: the entries of a `StudentActorNetwork`'s state dict whose last axis is the goal input
GOAL_INPUTS = ("mlp.policy.goal_norm.mean", "mlp.policy.goal_norm.std", "mlp.policy.emb_g.0.weight")
#: the sizes of a fine-tuned student that may grow (`grow_student`): hidden widths
GROWABLE_SIZES = ("encoder_hidden", "decoder_hidden", "estimator_hidden")


def growth_error(old: dict, new: dict) -> str | None:
    """Why ``ppo.actor.network_cfg`` `new` cannot start from `old` by `grow_student`, or None:
    only the state input (a longer #HS), the goal input (more look-ahead frames) and the hidden
    widths may grow, layer for layer."""
    for key in set(old) | set(new):
        a, b = old.get(key), new.get(key)
        if key in ("state_dim", "goal_dim") and a is not None and b is not None and b >= a:
            continue
        if key == "sizes":
            for name in set(a) | set(b):
                x, y = a.get(name), b.get(name)
                grows = (name in GROWABLE_SIZES and x is not None and y is not None and len(x) == len(y)
                         and all(j >= i for i, j in zip(x, y)))
                if x != y and not grows:
                    return f"sizes.{name} {x} -> {y} (only {', '.join(GROWABLE_SIZES)} may grow, layer for layer)"
        elif a != b:
            return f"{key} {a!r} -> {b!r}"
    return None


def grow_student(ckpt: dict, actor: nn.Module, frame_dim: int) -> dict:
    """A fine-tuning checkpoint (rsl-rl's dict) made to fit `actor`, the same `StudentActorNetwork`
    on more state frames, more goal frames and/or with wider hidden layers (`growth_error`),
    computing the same actions (function-preserving, as Net2Net grows a network: Chen et al. 2016;
    beyond the paper). A new input or hidden unit's outgoing weights are zero, so it changes nothing
    until PPO's gradients move them; a new hidden unit's incoming weights and bias are `actor`'s
    fresh initialization. State frames are stored oldest first (`mugen_gym.observation_layout`), so
    the new, older frames come first in each state input (`STATE_INPUTS`), their normalizer stats
    those of the oldest frame the checkpoint had; the goal's look-ahead frames come after the
    next frame's (`GOAL_INPUTS`), their normalizer stats those of the next frame. Adam's moments of
    the new entries are zero; the critic, the std and the rest are the checkpoint's; a `TeacherBC`
    optimizer state, shaped for the old network, is dropped (it starts afresh). `ckpt` is changed
    in place and returned; a `CheckpointError` if it does not fit so."""
    old, fresh = ckpt["actor_state_dict"], actor.state_dict()
    if old.keys() != fresh.keys():
        raise CheckpointError(f"the checkpoint's student has other entries than this actor "
                              f"({sorted(set(old) ^ set(fresh))[0]})")
    index = {name: i for i, (name, _) in enumerate(actor.named_parameters())}  # rsl-rl's PPO: actor's, then critic's
    moments = ckpt["optimizer_state_dict"]["state"]
    for key, new in fresh.items():
        was = old[key]
        if was.shape == new.shape:
            continue
        if was.dim() != new.dim() or any(a > b for a, b in zip(was.shape, new.shape)):
            raise CheckpointError(f"{key}: {tuple(was.shape)} in the checkpoint cannot grow to {tuple(new.shape)}")
        state_input = key in STATE_INPUTS
        unit = frame_dim if state_input else STUDENT_GOAL_DIM if key in GOAL_INPUTS else 1
        if (new.shape[-1] - was.shape[-1]) % unit:
            raise CheckpointError(f"{key}: {was.shape[-1]} -> {new.shape[-1]} input values is no whole number of "
                                  f"{unit}-value frames")
        if key.startswith("mlp.policy.state_norm."):
            old[key] = torch.cat([was[:frame_dim].repeat((new.shape[0] - was.shape[0]) // frame_dim), was])
            continue
        if key.startswith("mlp.policy.goal_norm."):
            old[key] = torch.cat([was, was[:unit].repeat((new.shape[0] - was.shape[0]) // unit)])
            continue
        old[key] = _place(was, new.clone(), state_input)
        state = moments.get(index[key], {})
        for m in ("exp_avg", "exp_avg_sq"):
            if m in state:
                state[m] = _place(state[m], torch.zeros_like(new), state_input)
    ckpt.get("callback_states", {}).pop("TeacherBC", None)
    return ckpt


def _place(was: Tensor, out: Tensor, state_input: bool) -> Tensor:
    """`out` (the grown shape: new rows / entries kept as they are) with `was` in its first rows,
    and for a weight its new input columns zero: before the old ones for a state input (older
    frames), after them for a widened hidden layer."""
    rows = was.shape[0]
    if out.dim() == 1:
        out[:rows] = was
        return out
    inputs = was.shape[1]
    cols = slice(out.shape[1] - inputs, None) if state_input else slice(0, inputs)
    out[:rows] = 0
    out[:rows, cols] = was
    return out


def load_student(path: str) -> LoadedPolicy:
    """The MuGen checkpoint whose student a run fine-tunes, or a `CheckpointError` saying why not."""
    from mugen_rl.skills import SkillLoadedPolicy

    loaded = load_policy(path, "student")
    if not isinstance(loaded, LoadedPolicy) or isinstance(loaded, SkillLoadedPolicy):
        raise CheckpointError(f"--student-from {path}: an rsl-rl checkpoint; a fine-tuning run starts from a MuGen "
                              f"(mugen / mlp) checkpoint's student (use --resume to continue a ppo run)")
    if type(loaded.policy) not in (LatentPolicy, EstimatingPolicy) or loaded.bottleneck not in FINETUNE_BOTTLENECKS:
        raise CheckpointError(f"--student-from {path}: its student ({type(loaded.policy).__name__}, bottleneck "
                              f"{loaded.bottleneck!r}) cannot be fine-tuned; a LatentPolicy or EstimatingPolicy "
                              f"with bottleneck {' or '.join(FINETUNE_BOTTLENECKS)} can")
    return loaded


def student_network_cfg(loaded: LoadedPolicy) -> dict:
    """``ppo.actor.network_cfg`` that rebuilds `loaded`'s student as a `StudentActorNetwork`."""
    state_dim, goal_dim = loaded.alg.student_dims
    sizes = student_sizes(loaded.config["policy"], loaded.alg.teacher_dims[0])
    return {"class_name": STUDENT_ACTOR_NETWORK, "state_dim": int(state_dim), "goal_dim": int(goal_dim),
            "bottleneck": loaded.bottleneck, "sizes": sizes}


def finetune_overrides(loaded: LoadedPolicy, init_std: float) -> dict:
    """Config overrides of a fine-tuning run: the student's network (which normalizes its own
    inputs, so no rsl-rl normalizer before it), its Gaussian's initial std, and the env's
    student observation as the checkpoint's (#HS, last action, goal look-ahead)."""
    env = loaded.config["env"]
    return {"student_from": loaded.path,
            "env": {"student_history": int(env["student_history"]),
                    "student_last_action": bool(env.get("student_last_action", False)),
                    "student_goal_lookahead": list(env.get("student_goal_lookahead", ()))},
            "ppo": {"actor": {"network_cfg": student_network_cfg(loaded), "obs_normalization": False,
                              "distribution_cfg": {"init_std": float(init_std)}}}}


def copy_student(runner, loaded: LoadedPolicy) -> None:
    """The student's weights and codebook (its Polyak average: the deployed one) into the actor."""
    network = runner.alg.actor.mlp
    if not isinstance(network, StudentActorNetwork):
        raise TypeError(f"the actor's network is a {type(network).__name__}, not a StudentActorNetwork")
    network.policy.load_state_dict(loaded.policy.state_dict(), strict=True)


def with_finetuned_student(base: LoadedPolicy, finetuned) -> LoadedPolicy:
    """`base` (a MuGen checkpoint with a code prior) with its deployed student replaced, in place,
    by `finetuned`'s (an rsl-rl fine-tuning of that student, `StudentActorNetwork`): reference-free
    generation (Sec. "Generation Ability") then samples codes from base's prior and decodes them
    with the fine-tuned decoder; the world model that steers is base's (beyond the paper).

    A student grown on ``--resume`` (`grow_student`) with later goal frames or wider layers takes
    the place of base's as a whole, and base's env config takes its goal look-ahead, so that it
    tracks a clip (``act``) on the observation it was trained on; the prior and the world model
    read the state, which such growth leaves as it was. A `CheckpointError` when `finetuned` is not
    a fine-tuning of base's student (another network, its codebook differs: the fine-tuning keeps
    it fixed), decodes without the codebook, or sees another state (another #HS: the prior would
    read another state)."""
    network = getattr(getattr(finetuned, "actor", None), "mlp", None)
    if not isinstance(network, StudentActorNetwork):
        raise CheckpointError(f"{finetuned.path}: not a fine-tuned MuGen student (algo ppo --student-from)")
    if base.prior is None or base.role != "student":
        raise CheckpointError(f"{base.path}: generation needs the student of a VQ checkpoint with a code prior")
    tuned_cfg = finetuned.config["ppo"]["actor"]["network_cfg"]
    if tuned_cfg["bottleneck"] != base.bottleneck:
        raise CheckpointError(f"{finetuned.path}: its student decodes without the codebook (bottleneck "
                              f"{tuned_cfg['bottleneck']!r}, not {base.bottleneck!r}); generation decodes the "
                              f"codebook's vectors")
    mine, theirs = base.policy.state_dict(), network.policy.state_dict()
    moved = [k for k in mine if k.startswith("bottleneck.") and not torch.equal(mine[k], theirs.get(k, torch.empty(0)))]
    if moved:
        raise CheckpointError(f"{finetuned.path}: its codebook is not {base.path}'s ({moved[0]} differs): "
                              "not a fine-tuning of that checkpoint's student")
    if network.state_dim != base.state_dim:
        raise CheckpointError(f"{finetuned.path}: its student sees #HS {finetuned.student_history}, not "
                              f"{base.path}'s {base.student_history} ({network.state_dim} state values, not "
                              f"{base.state_dim}): the code prior and the world model read the state")
    why = growth_error(student_network_cfg(base), tuned_cfg)
    if why is not None:
        raise CheckpointError(f"{finetuned.path}: its student is not shaped as {base.path}'s, nor grown from it "
                              f"({why})")
    if all(mine[k].shape == theirs[k].shape for k in mine):
        base.policy.load_state_dict(theirs, strict=True)
        return base
    grown = copy.deepcopy(network.policy).to(base.alg.device).requires_grad_(False).eval()
    base.alg.student_average = grown  # goal frames or width: the whole network
    base.alg.student_dims = (network.state_dim, network.goal_dim)
    lookahead = list(finetuned.config["env"].get("student_goal_lookahead", ()))
    base.config = {**base.config, "env": {**base.config["env"], "student_goal_lookahead": lookahead}}
    dims = {k: v for k, v in base.obs_dims.items() if k != "student_goal_lookahead"}
    base.obs_dims = {**dims, "student": finetuned.obs_dims["student"],
                     **({"student_goal_lookahead": lookahead} if lookahead else {})}
    return base


class CriticWarmup:
    """rsl-rl iteration callback of the critic warm-up: built, it freezes the actor's parameters
    (network and std; with a frozen actor PPO's KL is 0, so its adaptive learning rate stays
    where it is, and the critic still learns); after the iteration of index ``last`` it gives
    them back their own ``requires_grad`` and sets PPO's learning rate to `learning_rate`
    (`mugen_rl.config_types.PpoFinetuneConfig`)."""

    def __init__(self, runner, last: int, learning_rate: float):
        self.last, self.learning_rate = last, learning_rate
        self.learns = [(p, p.requires_grad) for p in runner.alg.actor.parameters()]
        runner.alg.actor.requires_grad_(False)

    def __call__(self, runner, it: int, loss_dict: dict, stats_dict: dict) -> None:
        if it != self.last:
            return
        for p, learns in self.learns:
            p.requires_grad_(learns)
        set_learning_rate(runner, self.learning_rate)
        print(f"mugen-train: critic warm-up done after iteration {it}; the actor learns from now on, "
              f"learning rate {self.learning_rate:g}", flush=True)


def set_learning_rate(runner, lr: float) -> None:
    """PPO's learning rate (its adaptive schedule's current value) and its optimizer's."""
    runner.alg.learning_rate = lr
    for group in runner.alg.optimizer.param_groups:
        group["lr"] = lr


class TeacherBC:
    """rsl-rl iteration callback of RL+BC (beyond the paper): after PPO's update of every
    iteration from index ``first`` on, ``epochs`` passes in PPO's ``num_mini_batches`` over the
    rollout just collected (still in rsl-rl's storage: PPO's ``clear`` only rewinds its write
    cursor) fit the actor's mean to the frozen teacher's action on the same states, with Eq. 4's
    action term ||a^S - a^T||_2 (DAgger's labels: the states the student drove itself into).
    Its own Adam at ``learning_rate`` on the actor's network (not the Gaussian's std), because
    rsl-rl's ``PPO.update`` takes no extra loss term (PPG's auxiliary phase works the same way);
    under torchrun its gradients are averaged over the ranks as PPO's are. The mean error is
    logged as ``Loss/teacher_bc``. Its optimizer's state goes into the runner's checkpoints
    (`state_dict`, `mugen_rl.ppo.atomic_runner_class`), so a resumed run goes on with it."""

    def __init__(self, runner, teacher: LoadedPolicy, first: int, learning_rate: float, epochs: int):
        if teacher.role != "teacher":
            raise ValueError(f"TeacherBC needs a checkpoint's teacher, got its {teacher.role}")
        self.teacher, self.first, self.epochs = teacher, first, epochs
        self.network = runner.alg.actor.mlp
        self.optimizer = torch.optim.Adam(self.network.parameters(), lr=learning_rate)

    def state_dict(self) -> dict:
        return {"optimizer": self.optimizer.state_dict()}

    def load_state_dict(self, state: dict) -> None:
        self.optimizer.load_state_dict(state["optimizer"])

    def __call__(self, runner, it: int, loss_dict: dict, stats_dict: dict) -> None:
        if it < self.first:
            return
        actor, storage = runner.alg.actor, runner.alg.storage
        obs = storage.observations.flatten(0, 1)
        target = self.teacher.act(obs)[0]
        n = obs.batch_size[0]
        size = -(-n // runner.alg.num_mini_batches)
        total = torch.zeros((), device=target.device)
        steps = 0
        for _ in range(self.epochs):
            for idx in torch.randperm(n, device=target.device).split(size):
                loss = (actor(obs[idx]) - target[idx]).norm(dim=-1).mean()
                self.optimizer.zero_grad()
                loss.backward()
                if distributed.is_active():
                    distributed.all_reduce_grads(self.network.parameters())
                self.optimizer.step()
                total += loss.detach()
                steps += 1
        loss_dict["teacher_bc"] = (total / steps).item()  # one sync per iteration, as rsl-rl's own losses
