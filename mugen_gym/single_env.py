"""`gymnasium.make("MuGenG1Tracking-v0")`: one robot, the batched env with ``num_envs=1``."""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from mugen_gym.env import MuGenG1TrackingVecEnv


class MuGenG1TrackingEnv(gym.Env):
    """Single-robot view of `MuGenG1TrackingVecEnv`; same observations, metrics and info."""

    metadata = MuGenG1TrackingVecEnv.metadata

    def __init__(self, render_mode: str | None = None, **kwargs):
        self.vec = MuGenG1TrackingVecEnv(num_envs=1, render_mode=render_mode, autoreset=False, **kwargs)
        self.render_mode = render_mode
        self.observation_space = self.vec.single_observation_space
        self.action_space = self.vec.single_action_space
        self._needs_reset = True

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        obs, info = self.vec.reset(seed=seed, options=options)
        self._needs_reset = False
        return {k: v[0] for k, v in obs.items()}, info

    def step(self, action):
        if self._needs_reset:
            raise gym.error.ResetNeeded("step() called before reset() or after the episode ended; call reset()")
        obs, reward, terminated, truncated, info = self.vec.step(np.asarray(action, dtype=np.float32)[None])
        self._needs_reset = bool(terminated[0] or truncated[0])
        info = {k: (v[0] if isinstance(v, np.ndarray) and v.shape[:1] == (1,) else v) for k, v in info.items()
                if k != "errors" and not k.startswith("_")}
        return ({k: v[0] for k, v in obs.items()}, float(reward[0]), bool(terminated[0]), bool(truncated[0]), info)

    def render(self):
        return self.vec.render()

    def close(self):
        self.vec.close()
