"""Differentiable world model W(s' | s, a) (paper Sec. "Dynamics Model", Eq. 2).

An MLP on the normalized heading-frame state and the normalized action predicts each
body's change of linear and angular velocity in the root heading frame; velocities are
updated and positions / rotations integrated (ControlVAE, Yao et al. 2022; MoConVQ, Yao et al. 2024:
predicting velocity deltas and integrating beats predicting positions).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor, nn

from mugen_gym.observations import teacher_state
from mugen_gym.rotations import integrate_quat, quat_rotate, quat_rotate_inv
from mugen_rl.networks import mlp
from mugen_rl.state import FEATURES_PER_BODY, BodyState, state_errors, state_l1


class WorldModel(nn.Module):
    """s_{t+1} = integrate(s_t, MLP(norm(features(s_t)), norm(a_t))).

    Normalization statistics are buffers, set once from data by ``set_normalization``;
    input stds are floored at ``in_std_floor`` (0.1, as ControlVAE / MoConVQ) so near-constant features
    (e.g. the root's zero relative position) are not blown up; output stds only get a
    small ``out_std_floor`` since they merely scale the network's outputs.
    """

    def __init__(self, num_bodies: int = 24, action_dim: int = 23, hidden: Sequence[int] = (512,) * 4,
                 dt: float = 1 / 30, activation: str = "elu", in_std_floor: float = 0.1,
                 out_std_floor: float = 1e-3, compile: bool = False):
        super().__init__()
        # torch.compile of one step fuses its ~150 small tensor ops (features, integration) and
        # their backward; ~3x faster updates on a 2-core CPU (benchmarks/train_speed.py)
        self._step = torch.compile(self._forward, dynamic=False) if compile else self._forward
        self.num_bodies, self.action_dim, self.dt = num_bodies, action_dim, dt
        self.in_std_floor, self.out_std_floor = in_std_floor, out_std_floor
        in_dim, out_dim = num_bodies * FEATURES_PER_BODY + 1 + action_dim, num_bodies * 6
        self.net = mlp(in_dim, hidden, out_dim, activation)
        self.register_buffer("in_mean", torch.zeros(in_dim))
        self.register_buffer("in_std", torch.ones(in_dim))
        self.register_buffer("out_mean", torch.zeros(out_dim))
        self.register_buffer("out_std", torch.ones(out_dim))

    @staticmethod
    def features(state: BodyState, action: Tensor) -> Tensor:
        """(..., B*15 + 1 + A) un-normalized network input."""
        return torch.cat([teacher_state(state), action], dim=-1)

    @staticmethod
    def deltas(state: BodyState, next_state: BodyState) -> Tensor:
        """(..., B*6) per-body (dv, dw) in the heading frame of ``state``: the regression target."""
        h = state.heading().unsqueeze(-2).expand_as(state.quat)
        dv = quat_rotate_inv(h, next_state.lin_vel - state.lin_vel)
        dw = quat_rotate_inv(h, next_state.ang_vel - state.ang_vel)
        return torch.cat([dv, dw], dim=-1).flatten(-2)

    @torch.no_grad()
    def set_normalization(self, states: BodyState, actions: Tensor, next_states: BodyState) -> None:
        """Fix input / output mean and std from transitions (any matching leading dims)."""
        x = self.features(states, actions).reshape(-1, self.in_mean.numel())
        y = self.deltas(states, next_states).reshape(-1, self.out_mean.numel())
        self.in_mean.copy_(x.mean(0))
        self.in_std.copy_(x.std(0, unbiased=False).clamp_min(self.in_std_floor))
        self.out_mean.copy_(y.mean(0))
        self.out_std.copy_(y.std(0, unbiased=False).clamp_min(self.out_std_floor))

    def forward(self, state: BodyState, action: Tensor) -> BodyState:
        """One differentiable step: v' = v + dv, w' = w + dw, p' = p + v' dt, q' = q (+) w' dt."""
        return self._step(state, action)

    def _forward(self, state: BodyState, action: Tensor) -> BodyState:
        x = (self.features(state, action) - self.in_mean) / self.in_std
        d = (self.net(x) * self.out_std + self.out_mean).unflatten(-1, (self.num_bodies, 6))
        h = state.heading().unsqueeze(-2).expand_as(state.quat)
        lin_vel = state.lin_vel + quat_rotate(h, d[..., :3])
        ang_vel = state.ang_vel + quat_rotate(h, d[..., 3:])
        return BodyState(state.pos + lin_vel * self.dt, integrate_quat(state.quat, ang_vel, self.dt),
                         lin_vel, ang_vel)

    def rollout(self, s0: BodyState, actions: Tensor) -> BodyState:
        """Autoregressive predictions s_1..s_T, not detached: actions (..., T, A) -> (..., T, B, k)."""
        states, s = [], s0
        for t in range(actions.shape[-2]):
            s = self(s, actions[..., t, :])
            states.append(s)
        return BodyState.stack(states, dim=actions.dim() - 2)

    @staticmethod
    def loss(pred: BodyState, target: BodyState, weights: Sequence[float] = (2, 1, 10, 5),
             gamma: float = 1.0, l1=state_l1) -> Tensor:
        """Eq. 2: sum_t gamma^t ||W_W (s_{t+1}^sim - s_{t+1}^W)||_1, batch mean; states (..., T, B, k).
        `l1`: `state_l1` or a compiled copy of it."""
        per_step = l1(pred, target, weights)
        per_step = per_step.reshape(-1, per_step.shape[-1]).mean(0)
        discount = gamma ** torch.arange(per_step.shape[0], dtype=per_step.dtype, device=per_step.device)
        return (discount * per_step).sum()

    @staticmethod
    @torch.no_grad()
    def step_errors(pred: BodyState, target: BodyState) -> Tensor:
        """(T, 4) batch-mean (position, rotation, velocity, angular velocity) error per horizon step."""
        err = state_errors(pred, target)
        return err.reshape(-1, *err.shape[-2:]).mean(0)
