"""A command-following skill policy over a MuGen checkpoint's codebook (beyond the paper).

The paper's generation (Sec. "Generation Ability") samples codes from the prior p(k | s), fitted
by cross-entropy to the codes the encoder chose while tracking. On ``g1_lafan1_locomotion`` such
a prior walks but falls within seconds (the locomotion model card): a code is one step of a
tracked motion, and codes drawn one at a time from p(k | s) do not make a motion the decoder
can hold. Trackers with a learned skill space reuse it for tasks with a *high-level policy*
over the latent, trained by RL with the low level frozen (ControlVAE, MoConVQ, ASE, CALM).
This module does that for MuGen:

- `SkillVecEnv`: rsl-rl's `VecEnv` on our env in which an action is one code index k; the
  frozen student decoder turns (proprioception, codebook[k]) into joint targets; the reward is
  velocity-command tracking (legged_gym's ``tracking_lin_vel`` / ``tracking_ang_vel`` terms);
  commands (heading-frame v_x, v_y, yaw rate) are drawn per env and redrawn every few seconds.
  The reference motion only gives start states (a random frame of a training clip).
- `CategoricalDistribution`: rsl-rl 6's output-distribution interface for a choice among
  the codes, so rsl-rl's own `PPO` trains the policy (nothing of PPO is written here).
- `PriorActorNetwork`: the high-level policy's network, p(k | s, command), initialized from the
  checkpoint's code prior with the command's weights at zero: before any update it *is* the
  paper's prior, and RL moves it from there.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from rsl_rl.modules.distribution import Distribution
from tensordict import TensorDict
from torch import Tensor, nn
from torch.distributions import Categorical

from mugen_gym.deploy.policy_format import COMMAND_DIM, COMMAND_RANGES  # (v_x, v_y m/s; yaw rate rad/s), heading frame
from mugen_gym.env import MuGenG1TrackingVecEnv
from mugen_gym.kinematics import BodyState
from mugen_gym.rsl_rl_env import RslRlVecEnv
from mugen_rl.checkpoints import LoadedPolicy, root_velocity_command
from mugen_rl.networks import PriorEncoder

#: the classes a skills run's actor is made of (rsl-rl imports them by name)
SKILL_ACTOR_NETWORK = "mugen_rl.skills:PriorActorNetwork"
SKILL_DISTRIBUTION = "mugen_rl.skills:CategoricalDistribution"


def command_reward(achieved: Tensor, command: Tensor, cfg: dict) -> Tensor:
    """(N,) velocity-tracking reward of achieved (N, 3) against command (N, 3) velocities
    (``skills.reward``, `mugen_rl.config_types.SkillRewardConfig`)."""
    lin = ((achieved[:, :2] - command[:, :2]) ** 2).sum(-1)
    yaw = (achieved[:, 2] - command[:, 2]) ** 2
    return (cfg["lin_vel_weight"] * torch.exp(-lin / cfg["sigma"])
            + cfg["yaw_rate_weight"] * torch.exp(-yaw / cfg["sigma"]))


def sample_commands(n: int, cfg: dict, generator: torch.Generator) -> Tensor:
    """(n, 3) commands drawn uniformly from ``skills.commands``' ranges; a ``standing_ratio``
    share of them then stands (all zero) and a ``turning_ratio`` share turns in place (v_x =
    v_y = 0), each draw independently."""
    low, high = torch.tensor([cfg[k] for k in COMMAND_RANGES]).T
    command = low + (high - low) * torch.rand(n, COMMAND_DIM, generator=generator)
    u = torch.rand(n, generator=generator)
    standing = u < cfg["standing_ratio"]
    in_place = u < cfg["standing_ratio"] + cfg["turning_ratio"]  # standing or turning in place
    command[:, :2] *= ~in_place[:, None]
    command[:, 2] *= ~standing
    return command


def skill_env_config(policy: LoadedPolicy, episode_s: float):
    """The checkpoint's `EnvConfig` for reference-free episodes: a start at a random frame of a
    training clip (no segments, uniform start frames, no adaptive sampling), no deviation
    termination (only a fall or the clip's end stops an episode), `episode_s` long."""
    from mugen_gym.motion.sampling import AdaptiveSampling
    from mugen_gym.termination import DeviationTermination

    cfg = policy.env_config(segment_length=None)
    cfg.deviation = DeviationTermination()
    cfg.adaptive_sampling = AdaptiveSampling()
    cfg.max_episode_length = max(1, round(episode_s / cfg.control_dt))
    return cfg


class CategoricalDistribution(Distribution):
    """rsl-rl's output distribution for a choice among ``num_codes`` codes: the network gives
    logits (N, K), the action is the chosen index as a float (N, 1) (rsl-rl stores actions as
    floats). ``std`` is the distribution's perplexity exp(H) (rsl-rl logs it as
    ``Model/mean_policy_std``): K for a uniform choice, 1 for a certain one."""

    def __init__(self, output_dim: int, num_codes: int):
        if output_dim != 1:
            raise ValueError(f"CategoricalDistribution: one code per step, output_dim must be 1, got {output_dim}")
        super().__init__(output_dim)
        self.num_codes = int(num_codes)
        self._distribution: Categorical | None = None

    def update(self, mlp_output: Tensor) -> None:
        self._distribution = Categorical(logits=mlp_output, validate_args=False)

    def sample(self) -> Tensor:
        return self._distribution.sample().unsqueeze(-1).float()

    def deterministic_output(self, mlp_output: Tensor) -> Tensor:
        return mlp_output.argmax(-1, keepdim=True).float()

    def as_deterministic_output_module(self) -> nn.Module:
        return _Argmax()

    @property
    def input_dim(self) -> int:
        return self.num_codes

    @property
    def mean(self) -> Tensor:
        return self._distribution.probs.argmax(-1, keepdim=True).float()  # the mode: an index has no mean

    @property
    def std(self) -> Tensor:
        return self._distribution.entropy().exp().unsqueeze(-1)

    @property
    def entropy(self) -> Tensor:
        return self._distribution.entropy()

    @property
    def params(self) -> tuple[Tensor, ...]:
        return (self._distribution.logits,)

    def log_prob(self, outputs: Tensor) -> Tensor:
        return self._distribution.log_prob(outputs.squeeze(-1).long())

    def kl_divergence(self, old_params: tuple[Tensor, ...], new_params: tuple[Tensor, ...]) -> Tensor:
        return torch.distributions.kl_divergence(Categorical(logits=old_params[0], validate_args=False),
                                                 Categorical(logits=new_params[0], validate_args=False))


class _Argmax(nn.Module):
    def forward(self, x: Tensor) -> Tensor:
        return x.argmax(-1, keepdim=True).float()


class PriorActorNetwork(nn.Module):
    """An rsl-rl ``MLPModel`` network (its ``network_cfg``): [proprioception, command] -> code
    logits, a `PriorEncoder` over both. `init_from_prior` copies a checkpoint's prior into it
    with zero weights on the command, so that it starts as that prior exactly."""

    def __init__(self, input_dim: int, output_dim: int, state_dim: int, hidden: list[int], activation: str = "elu"):
        super().__init__()
        if input_dim != state_dim + COMMAND_DIM:
            raise ValueError(f"PriorActorNetwork: the observation has {input_dim} values, expected {state_dim} "
                             f"(proprioception) + {COMMAND_DIM} (command)")
        self.state_dim = state_dim
        self.prior = PriorEncoder(input_dim, output_dim, hidden, activation)

    def forward(self, x: Tensor) -> Tensor:
        return self.prior(x)

    @torch.no_grad()
    def init_from_prior(self, prior: PriorEncoder) -> None:
        ours, theirs = self.prior.state_dict(), prior.state_dict()
        if set(ours) != set(theirs):
            raise ValueError("PriorActorNetwork.init_from_prior: the prior's layers differ from this network's")
        for key, value in theirs.items():
            target = ours[key]
            if target.shape == value.shape:
                target.copy_(value)
            elif key == "state_norm.mean":
                target.zero_()[:self.state_dim] = value
            elif key == "state_norm.std":
                target.fill_(1.0)[:self.state_dim] = value
            else:  # the first layer: the command's columns start at zero
                target.zero_()[:, :self.state_dim] = value


class SkillVecEnv(RslRlVecEnv):
    """rsl-rl's `VecEnv` (our `RslRlVecEnv` with other observations and actions): observations
    ``skill`` (the student's proprioception and the command) and ``critic`` (the teacher's
    privileged state and the command); an action is a code index (N, 1); the frozen student
    decoder of `policy` acts; `cfg` is a config's ``skills`` section; the reward is
    `command_reward`, plus ``fall_penalty`` on a fall. A step that ends an episode earns no
    tracking reward: with SAME_STEP autoreset its end state is already the next episode's first.
    Extras ``log`` adds ``Skills/command_error`` (the mean ||achieved - command|| of the step) to
    the env's."""

    def __init__(self, env: MuGenG1TrackingVecEnv, policy: LoadedPolicy, cfg: dict, seed: int = 0):
        if policy.prior is None or policy.codebook is None:
            raise ValueError(f"SkillVecEnv: {policy.path} has no codebook and code prior (a MuGen VQ checkpoint)")
        super().__init__(env)
        self.policy, self.task, self.num_actions = policy, cfg, 1
        self.generator = torch.Generator().manual_seed(seed)
        self.command = torch.zeros(self.num_envs, COMMAND_DIM, device=self.device)
        self.command_steps = torch.zeros(self.num_envs, dtype=torch.long, device=self.device)
        self.resample_steps = max(1, round(cfg["commands"]["resample_s"] / env.cfg.control_dt))

    def reset(self, seed: int | None = None) -> TensorDict:
        self._redraw(torch.ones(self.num_envs, dtype=torch.bool, device=self.device))
        return self._observe(self.env.reset_tensors(seed=seed))

    def decode(self, codes: Tensor) -> Tensor:
        """Joint actions (N, 23) of the frozen student decoder for code indices (N,)."""
        state = self._obs["skill"][:, :-COMMAND_DIM]
        with torch.no_grad():
            return self.policy.alg.student_average.decode(state, self.policy.codebook.lookup(codes))[0]

    def step(self, actions: Tensor):
        codes = actions.reshape(self.num_envs).round().long().clamp(0, self.policy.num_codes - 1)
        obs, _, terminated, truncated, info = self.env.step_tensors(self.decode(codes))
        s = self.env.sim_state()
        achieved = root_velocity_command(BodyState(s["pos"], s["quat"], s["lin_vel"], s["ang_vel"]))
        done = terminated | truncated
        reward = torch.where(done, torch.zeros_like(terminated, dtype=torch.float32),
                             command_reward(achieved, self.command, self.task["reward"]))
        reward = reward + self.task["reward"]["fall_penalty"] * terminated.float()
        error = (achieved - self.command).norm(dim=-1)
        log = dict(info["log"])
        kept = (~done).float()
        log["Skills/command_error"] = (error * kept).sum() / kept.sum().clamp_min(1)
        self.command_steps += 1
        self._redraw(done | (self.command_steps >= self.resample_steps))
        return self._observe(obs), reward, done, {"time_outs": truncated, "log": log}

    def _redraw(self, which: Tensor) -> None:
        fresh = sample_commands(self.num_envs, self.task["commands"], self.generator).to(self.device)
        self.command = torch.where(which[:, None], fresh, self.command)
        self.command_steps = torch.where(which, torch.zeros_like(self.command_steps), self.command_steps)

    def _observe(self, obs: dict[str, Tensor]) -> TensorDict:
        alg = self.policy.alg
        student, teacher = alg.split_student(obs["student"])[0], alg.split_teacher(obs["teacher"])[0]
        self._obs = self._wrap({"skill": torch.cat([student, self.command], -1),
                                "critic": torch.cat([teacher, self.command], -1)})
        return self._obs


# ---------------------------------------------------------------------- a skills run
def actor_config(loaded: LoadedPolicy) -> dict:
    """rsl-rl's actor of a skills run: an ``MLPModel`` whose network is `PriorActorNetwork`
    sized like `loaded`'s prior, with a categorical output over its codes; it normalizes its
    inputs itself (the prior's fixed statistics), so no rsl-rl normalizer."""
    p = loaded.config["prior"]
    return {"class_name": "MLPModel", "obs_normalization": False,
            "network_cfg": {"class_name": SKILL_ACTOR_NETWORK, "state_dim": int(loaded.alg.student_dims[0]),
                            "hidden": list(p["hidden"]), "activation": p["activation"]},
            "distribution_cfg": {"class_name": SKILL_DISTRIBUTION, "num_codes": int(loaded.num_codes)}}


def runner_config(cfg: dict, loaded: LoadedPolicy) -> dict:
    """rsl-rl's ``train_cfg`` of a skills run: `rsl_rl_runner_config`'s (``ppo.algorithm``,
    ``ppo.critic``, the logger, ...) with the actor on the ``skill`` observation (`actor_config`:
    derived from the checkpoint, so not in the config) and the critic on ``critic``."""
    from mugen_rl.config import rsl_rl_runner_config

    train_cfg = rsl_rl_runner_config(cfg)
    train_cfg["obs_groups"] = {"actor": ["skill"], "critic": ["critic"]}
    train_cfg["actor"] = actor_config(loaded)
    return train_cfg


def load_codebook_policy(path: str) -> LoadedPolicy:
    """The MuGen checkpoint a skills run builds on (its student decoder, codebook and prior), or
    a `CheckpointError` saying why it cannot be one."""
    from mugen_rl.checkpoints import CheckpointError, load_policy

    loaded = load_policy(path, "student")
    if type(loaded) is not LoadedPolicy or loaded.prior is None or loaded.codebook is None:
        raise CheckpointError(f"--skills-from {path}: algo skills needs a MuGen (VQ) checkpoint with a codebook and a "
                              f"code prior")
    return loaded


def init_actor(runner, loaded: LoadedPolicy) -> None:
    """A fresh skills run's actor starts as `loaded`'s code prior (`PriorActorNetwork.init_from_prior`)."""
    runner.alg.actor.mlp.init_from_prior(loaded.prior)


@dataclass
class SkillLoadedPolicy(LoadedPolicy):
    """A skills run's checkpoint for inference: its MuGen checkpoint's networks (``alg``, the
    decoder and codebook; ``config`` is that checkpoint's) and the trained ``actor``. It follows
    velocity commands (`steer`); it does not track references (`act`) or generate without a
    command (`generate`): both raise `CheckpointError`."""

    actor: nn.Module | None = None
    skills_path: str = ""
    skills: dict | None = None  # the skills run's ``skills`` section (its command ranges)

    def act(self, obs):
        from mugen_rl.checkpoints import CheckpointError

        raise CheckpointError(f"{self.skills_path}: a skill policy follows velocity commands; it tracks no "
                              f"reference (its codebook's checkpoint does: {self.path})")

    def generate(self, student_obs: Tensor, deterministic: bool = False):
        from mugen_rl.checkpoints import CheckpointError

        raise CheckpointError(f"{self.skills_path}: a skill policy needs a velocity command (--command VX,VY,YAW_RATE)")

    @torch.no_grad()
    def steer(self, student_obs: Tensor, body_state, command: Tensor, candidates: int = 8,
              prev_codes: Tensor | None = None, lookahead: int = 1, upright_weight: float = 0.0
              ) -> tuple[Tensor, Tensor]:
        """(actions, codes): the actor's most likely code for (proprioception, command), decoded;
        the other arguments (of the prior's look-ahead steering, `LoadedPolicy.steer`) are not used."""
        state = self._generation_state(student_obs)
        x = torch.cat([state, command.to(state)], -1)
        obs = TensorDict({"skill": x}, batch_size=[x.shape[0]])
        codes = self.actor(obs).reshape(-1).long()
        return self.alg.student_average.decode(state, self.codebook.lookup(codes))[0], codes


def skills_source(path: str, cfg: dict) -> str:
    """The MuGen checkpoint under the skills run's checkpoint at `path` (its run config `cfg`):
    ``skills_from``, a relative path taken from `path`'s folder (a shipped model's config.json
    names its codebook's file so), an absolute one as it is."""
    import os

    return os.path.normpath(os.path.join(os.path.dirname(os.path.abspath(path)), cfg["skills_from"]))


def load_skill_policy(path: str, ckpt: dict, cfg: dict) -> SkillLoadedPolicy:
    """A skills run's rsl-rl checkpoint `ckpt` (at `path`, its run config `cfg`) with the MuGen
    checkpoint it was trained over (``skills_from``, which must still be there; a relative path
    is taken from `path`'s folder, as a shipped model's config.json names its codebook's file)."""
    import dataclasses
    import os

    from rsl_rl.models import MLPModel

    from mugen_rl.checkpoints import CheckpointError

    source = skills_source(path, cfg)
    if not os.path.isfile(source):
        raise CheckpointError(f"{path}: a skill policy over the codebook of {source}, which is not there")
    loaded = load_codebook_policy(source)
    spec = actor_config(loaded)
    state_dim = spec["network_cfg"]["state_dim"]
    obs = TensorDict({"skill": torch.zeros(1, state_dim + COMMAND_DIM)}, batch_size=[1])
    actor = MLPModel(obs, {"actor": ["skill"]}, "actor", 1, network_cfg=spec["network_cfg"],
                     distribution_cfg=spec["distribution_cfg"])
    try:
        actor.load_state_dict(ckpt["actor_state_dict"], strict=True)
    except RuntimeError as e:
        raise CheckpointError(f"{path}: its actor does not fit the codebook checkpoint {source}: "
                              f"{str(e).strip().splitlines()[0]}") from None
    fields = {f.name: getattr(loaded, f.name) for f in dataclasses.fields(LoadedPolicy)}
    fields["iteration"] = int(ckpt["iter"]) + 1
    return SkillLoadedPolicy(**fields, actor=actor.eval(), skills_path=path, skills=cfg.get("skills"))
