"""Batched physics on MuJoCo Warp (``EnvConfig.physics = "warp"``): N worlds of one model.

The interface is `mugen_gym.sim.BatchedSim`'s (``qpos``, ``qvel``, ``set_state``, ``step`` with
per-env blow-up flags, ``write_model`` / ``model_field`` for domain randomization), so the env
does not know which backend steps it. MuJoCo Warp (``pip install "mugen[warp]"``, imported only
here) keeps every world's state in Warp arrays on one device, float32; the torch views of them
(``wp.to_torch``) share their memory, and the env reads and writes them as tensors on its own
device: on a GPU, stepping, reading the state and flagging blow-ups copy nothing to the host.

Tab. domain's physical terms are Model fields that Warp batches per world
(``put_model(batch_sizes=...)``: one slice per env): friction -> ``geom_friction``, torso
payload -> ``body_mass``, Kp / Kd scales -> ``actuator_gainprm`` / ``actuator_biasprm``; none
is shared across envs. As with `BatchedSim`, derived constants compiled from the masses (e.g.
``body_subtreemass``) keep their nominal values.

Blow-ups are found as `BatchedSim` finds them (non-finite state, a joint speed above
``max_joint_speed`` at any substep, a root jump above ``max_root_jump``); Warp does not reset a
diverged world itself, so there is no clock check.
"""

from __future__ import annotations

import copy

import mujoco
import numpy as np
import torch

#: the Model fields domain randomization writes (`mugen_gym.randomization.DomainRandomizer`)
BATCHED_FIELDS = ("geom_friction", "body_mass", "actuator_gainprm", "actuator_biasprm")


def import_warp():
    """(warp, mujoco_warp), or an ImportError saying how to install them."""
    try:
        import mujoco_warp
        import warp
    except ImportError as e:
        raise ImportError(f"physics 'warp' needs MuJoCo Warp: pip install \"mugen[warp]\" ({e})") from None
    return warp, mujoco_warp


class WarpSim:
    """Steps `num_envs` worlds of `model` on MuJoCo Warp with piecewise-constant controls.

    Args: as `BatchedSim` (``nthread`` has no meaning here), plus ``device``: Warp's device
    ("cpu", "cuda:0", ...).
    """

    def __init__(self, model: mujoco.MjModel, num_envs: int, control_dt: float = 1 / 30, substeps: int = 6,
                 device: str = "cpu", max_joint_speed: float = 200.0, max_root_jump: float = 0.5):
        wp, mjw = import_warp()
        self._mjw = mjw
        self.num_envs, self.substeps = num_envs, substeps
        self.base_model = copy.copy(model)
        self.base_model.opt.timestep = control_dt / substeps
        self.nq, self.nv, self.nu = model.nq, model.nv, model.nu
        self.device = wp.get_device(device)
        with wp.ScopedDevice(self.device):
            self._model = mjw.put_model(self.base_model, batch_sizes={f: num_envs for f in BATCHED_FIELDS})
            self._data = mjw.make_data(self.base_model, nworld=num_envs)
        self._qpos, self._qvel = wp.to_torch(self._data.qpos), wp.to_torch(self._data.qvel)
        self._ctrl, self._time = wp.to_torch(self._data.ctrl), wp.to_torch(self._data.time)
        self._warmstart = wp.to_torch(self._data.qacc_warmstart)
        self._fields = {f: wp.to_torch(getattr(self._model, f)) for f in BATCHED_FIELDS}
        self._qpos[:] = torch.as_tensor(model.qpos0, dtype=self._qpos.dtype)
        self._rest_qpos = self._qpos[0].clone()  # where a blown-up env waits for its reset
        self.max_joint_speed = max_joint_speed
        self.max_root_jump = max_root_jump

    @property
    def qpos(self) -> torch.Tensor:
        """(N, nq) generalized positions: a float32 tensor on Warp's device sharing its memory."""
        return self._qpos

    @property
    def qvel(self) -> torch.Tensor:
        """(N, nv) generalized velocities (a view, as `qpos`)."""
        return self._qvel

    def set_state(self, env_ids: torch.Tensor, qpos: torch.Tensor, qvel: torch.Tensor) -> None:
        """Put envs `env_ids` at (qpos, qvel) with the clock at 0 and a cold solver start."""
        ids = env_ids.to(self._qpos.device)
        self._qpos[ids] = qpos.to(self._qpos.device, self._qpos.dtype)
        self._qvel[ids] = qvel.to(self._qvel.device, self._qvel.dtype)
        self._time[ids] = 0.0
        self._warmstart[ids] = 0.0  # as a fresh MjData

    def step(self, ctrl: torch.Tensor) -> torch.Tensor:
        """Advance all envs one control step with actuator controls `ctrl` (N, nu); the (N,)
        bool tensor of envs that blew up (their state is reset to the model's rest pose). No
        host round trip: everything stays on Warp's device."""
        self._ctrl[:] = ctrl.to(self._ctrl.device, self._ctrl.dtype)
        root_before = self._qpos[:, :3].clone()
        fast = torch.zeros(self.num_envs, dtype=torch.bool, device=self._qpos.device)
        for _ in range(self.substeps):
            self._mjw.step(self._model, self._data)
            fast |= ~(self._qvel.abs() <= self.max_joint_speed).all(-1)  # NaN counts as too fast
        bad = fast | ~torch.isfinite(self._qpos).all(-1)
        bad |= ~((self._qpos[:, :3] - root_before).norm(dim=-1) <= self.max_root_jump)
        self._qpos.copy_(torch.where(bad[:, None], self._rest_qpos, self._qpos))
        self._qvel.masked_fill_(bad[:, None], 0.0)
        self._warmstart.masked_fill_(bad[:, None], 0.0)
        return bad

    def write_model(self, field: str, env_ids: torch.Tensor, index: tuple, values: torch.Tensor) -> None:
        """``<field>[e][index] = values[j]`` in world e's slice, for the j-th env e of `env_ids`
        (tensors: on a GPU nothing comes to the host)."""
        table = self._fields[field]
        ids = env_ids.to(table.device)
        rows = table[ids]
        rows[(slice(None), *(i.to(table.device) if isinstance(i, torch.Tensor) else i for i in index))] = \
            values.to(table.device, table.dtype)
        table[ids] = rows

    def model_field(self, field: str, env_id: int) -> np.ndarray:
        """World `env_id`'s slice of a batched model field."""
        return self._fields[field][env_id].cpu().numpy()

    def close(self) -> None:
        pass
