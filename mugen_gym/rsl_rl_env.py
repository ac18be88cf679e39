"""`RslRlVecEnv`: our env behind rsl-rl's `rsl_rl.env.VecEnv` contract (rsl-rl-lib 6.x).

Observations come as a `TensorDict` with the groups ``teacher`` and ``student``; a runner
config maps them, e.g. ``obs_groups = {"actor": ["student"], "critic": ["teacher"]}``.
``extras["time_outs"]`` marks truncations, ``extras["final_obs"]`` (a step in which an env
ended) holds the ended envs' last observations before their reset, as rsl-rl 6's off-policy
algorithms need (rows of the other envs are their current observations), and
``extras["log"]`` carries the env's episode scalars (survival, MJRE, MVE, reward terms,
termination causes, simulator resets) as 0-d tensors on the env's device, which rsl-rl's
logger (and MuGen's) averages per iteration, reading them back once. A pure
adapter: MuGen's trainer reaches the simulator's state through ``unwrapped``.
"""

from __future__ import annotations

import torch
from rsl_rl.env import VecEnv
from tensordict import TensorDict

from mugen_gym.env import MuGenG1TrackingVecEnv


class RslRlVecEnv(VecEnv):
    """Wraps a `MuGenG1TrackingVecEnv` without copying: torch tensors in, torch tensors out."""

    def __init__(self, env: MuGenG1TrackingVecEnv):
        self.env = env
        self.num_envs = env.num_envs
        self.num_actions = env.num_actions
        self.max_episode_length = env.cfg.max_episode_length
        self.device = env.device
        self.cfg = env.cfg
        self._obs: TensorDict | None = None

    @property
    def episode_length_buf(self) -> torch.Tensor:
        return self.env.episode_length

    @episode_length_buf.setter
    def episode_length_buf(self, value: torch.Tensor) -> None:
        self.env.episode_length[:] = value

    @property
    def unwrapped(self) -> MuGenG1TrackingVecEnv:
        return self.env

    def _wrap(self, obs: dict[str, torch.Tensor]) -> TensorDict:
        return TensorDict(obs, batch_size=[self.num_envs], device=self.device)

    def reset(self, seed: int | None = None) -> TensorDict:
        self._obs = self._wrap(self.env.reset_tensors(seed=seed))
        return self._obs

    def get_observations(self) -> TensorDict:
        if self._obs is None:
            return self.reset()
        return self._obs

    def step(self, actions: torch.Tensor):
        obs, reward, terminated, truncated, info = self.env.step_tensors(actions.to(self.device))
        self._obs = self._wrap(obs)
        extras = {"time_outs": truncated, "log": info["log"], "mjre": info["mjre"], "mve": info["mve"],
                  "sim_reset": info["sim_reset"]}
        if "final_obs" in info:
            extras["final_obs"] = self._wrap(info["final_obs"])
        return self._obs, reward, terminated | truncated, extras

    def close(self) -> None:
        self.env.close()
