"""Batched MuJoCo simulation: N copies of the robot stepped together by `mujoco.rollout`.

`mujoco.rollout` runs the substeps of all envs in C++ on a thread pool (it releases the
GIL), so one control step of N envs is one call and no Python loop over envs. Each env
has its own `MjModel` copy, which is where per-env domain randomization (friction,
payload, gains) lives (`write_model`). States are MuJoCo's ``mjSTATE_FULLPHYSICS`` vectors
``[time, qpos, qvel]`` kept in one (N, nstate) array; the env sees them as torch tensors (views),
the interface `mugen_gym.warp_sim.WarpSim` shares.

Blow-ups (non-finite state, absurd velocities, a teleport of the root, or MuJoCo's silent
reset of a diverged `MjData`, seen because the state's clock goes back to 0) are reported
per env by `step`, so the env can reset just those envs.
"""

from __future__ import annotations

import copy
import os

import mujoco
import numpy as np
import torch
from mujoco import rollout
from torch import Tensor

_STATE = mujoco.mjtState.mjSTATE_FULLPHYSICS


def make_sim(model: mujoco.MjModel, num_envs: int, cfg, device):
    """The physics backend `cfg.physics` (an `EnvConfig`) names: "mujoco" (`BatchedSim`, CPU
    threads) or "warp" (`mugen_gym.warp_sim.WarpSim` on the env's device; optional extra)."""
    if cfg.physics == "warp":
        from mugen_gym.warp_sim import WarpSim

        return WarpSim(model, num_envs, cfg.control_dt, cfg.substeps, device=str(device))
    return BatchedSim(model, num_envs, cfg.control_dt, cfg.substeps, cfg.nthread)


class BatchedSim:
    """Steps `num_envs` copies of `model` with piecewise-constant controls.

    Args:
        model: compiled model (its timestep is set to ``control_dt / substeps``).
        num_envs: number of envs.
        control_dt: policy period (paper: 1/30 s). substeps: physics steps per control step (6).
        nthread: rollout threads (default: all cores).
        max_joint_speed: |qvel| above this (rad/s or m/s) counts as a blow-up.
        max_root_jump: a root move larger than this (m) in one control step counts as one.
    """

    def __init__(self, model: mujoco.MjModel, num_envs: int, control_dt: float = 1 / 30, substeps: int = 6,
                 nthread: int | None = None, max_joint_speed: float = 200.0, max_root_jump: float = 0.5):
        self.num_envs = num_envs
        self.substeps = substeps
        self.base_model = copy.copy(model)
        self.base_model.opt.timestep = control_dt / substeps
        self.models = [copy.copy(self.base_model) for _ in range(num_envs)]
        self.nthread = max(1, min(nthread or os.cpu_count() or 1, num_envs))
        self._datas = [mujoco.MjData(self.base_model) for _ in range(self.nthread)]
        self._pool = rollout.Rollout(nthread=self.nthread if self.nthread > 1 else 0)
        self.nq, self.nv, self.nu = model.nq, model.nv, model.nu
        self.nstate = mujoco.mj_stateSize(model, _STATE)
        self.state = np.zeros((num_envs, self.nstate))
        self.state[:, 1:1 + self.nq] = model.qpos0
        self._qpos = torch.from_numpy(self.state[:, 1:1 + self.nq])  # views: they follow self.state
        self._qvel = torch.from_numpy(self.state[:, 1 + self.nq:1 + self.nq + self.nv])
        self._rest_state = self.state[0].copy()  # where a blown-up env waits for its reset
        self._out = np.zeros((num_envs, substeps, self.nstate))
        self._ctrl = np.zeros((num_envs, substeps, self.nu))
        self.max_joint_speed = max_joint_speed
        self.max_root_jump = max_root_jump

    @property
    def qpos(self) -> Tensor:
        """(N, nq) generalized positions: a float64 CPU tensor sharing the state array's memory."""
        return self._qpos

    @property
    def qvel(self) -> Tensor:
        """(N, nv) generalized velocities (a view, as `qpos`)."""
        return self._qvel

    def set_state(self, env_ids: Tensor, qpos: Tensor, qvel: Tensor) -> None:
        """Put envs `env_ids` at (qpos, qvel) with the clock at 0 (tensors on any device)."""
        ids = env_ids.cpu().numpy()
        self.state[ids, 0] = 0.0
        self.state[ids, 1:1 + self.nq] = qpos.detach().cpu().double().numpy()
        self.state[ids, 1 + self.nq:1 + self.nq + self.nv] = qvel.detach().cpu().double().numpy()

    def step(self, ctrl: Tensor) -> Tensor:
        """Advance all envs one control step with actuator controls `ctrl` (N, nu).

        Returns a (N,) bool tensor (CPU) of envs that blew up; their state is set to the
        model's rest state (finite) for the caller to reset them.
        """
        self._ctrl[:] = ctrl.detach().cpu().double().numpy()[:, None, :]
        before = self.state.copy()
        self._pool.rollout(self.models, self._datas, self.state, self._ctrl, nstep=self.substeps,
                           state=self._out, skip_checks=True)
        after = self._out[:, -1]
        root_jump = np.linalg.norm(after[:, 1:4] - before[:, 1:4], axis=1)
        with np.errstate(invalid="ignore"):
            bad = ~np.isfinite(after).all(axis=1) | ~np.isfinite(before).all(axis=1)
            bad |= np.abs(self._out[:, :, 1 + self.nq:]).max(axis=(1, 2)) > self.max_joint_speed
            bad |= root_jump > self.max_root_jump
            # MuJoCo silently resets a diverged MjData (time back to 0): the clock shows it
            bad |= np.abs(after[:, 0] - before[:, 0] - self.substeps * self.base_model.opt.timestep) > 1e-9
        self.state[:] = after
        self.state[bad] = self._rest_state
        return torch.from_numpy(bad)

    def write_model(self, field: str, env_ids: Tensor, index: tuple, values: Tensor) -> None:
        """``models[e].<field>[index] = values[j]`` for the j-th env e of `env_ids` (domain
        randomization, at resets only: not a per-step loop; each env has its own `MjModel`,
        so the values come to the host here)."""
        index = tuple(i.cpu().numpy() if isinstance(i, Tensor) else i for i in index)
        values = values.detach().cpu().double().numpy()
        for j, e in enumerate(env_ids.tolist()):
            getattr(self.models[e], field)[index] = values[j]

    def model_field(self, field: str, env_id: int) -> np.ndarray:
        """One env's copy of a model field (what `write_model` wrote)."""
        return np.array(getattr(self.models[env_id], field))

    def close(self) -> None:
        self._pool.close()
