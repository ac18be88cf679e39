"""Behaviour of mugen_rl.state (heading frame, state L1) and mugen_rl.world_model."""

import math

import pytest
import torch

from mugen_gym.kinematics import BodyState
from mugen_gym.observations import teacher_state
from mugen_gym.rotations import axis_angle_to_quat, integrate_quat, quat_mul, quat_normalize, quat_rotate
from mugen_rl.networks import LatentPolicy
from mugen_rl.state import state_errors, state_l1
from mugen_rl.world_model import WorldModel


def random_state(*batch, bodies=3, seed=0) -> BodyState:
    g = torch.Generator().manual_seed(seed)
    shape = (*batch, bodies)
    return BodyState(torch.randn(*shape, 3, generator=g), quat_normalize(torch.randn(*shape, 4, generator=g)),
                     torch.randn(*shape, 3, generator=g), torch.randn(*shape, 3, generator=g))


def yaw_shift(s: BodyState, yaw: float, shift) -> BodyState:
    """The whole state rotated about world z by yaw and translated horizontally."""
    r = axis_angle_to_quat(torch.tensor([0.0, 0.0, yaw])).expand_as(s.quat)
    return BodyState(quat_rotate(r, s.pos) + torch.tensor([*shift, 0.0]), quat_mul(r, s.quat),
                     quat_rotate(r, s.lin_vel), quat_rotate(r, s.ang_vel))


def tiny_model(bodies=3, action_dim=4, hidden=(32, 32), dt=1 / 30) -> WorldModel:
    return WorldModel(num_bodies=bodies, action_dim=action_dim, hidden=list(hidden), dt=dt)


def test_heading_features_shape_and_invariance():
    s = random_state(2, 5, bodies=4)
    f = teacher_state(s)
    assert f.shape == (2, 5, 4 * 15 + 1)
    torch.testing.assert_close(teacher_state(yaw_shift(s, 1.3, (2.0, -1.0))), f, atol=1e-5, rtol=0)
    torch.testing.assert_close(f[..., -1], s.pos[..., 0, 2])  # root height kept
    torch.testing.assert_close(f[..., :3], torch.zeros(2, 5, 3))  # root relative position


def test_state_errors_hand_case_and_yaw_invariance():
    target = random_state(6, bodies=3)
    target.quat[..., 0, :] = torch.tensor([1.0, 0, 0, 0])  # identity root heading
    pred = BodyState(target.pos + torch.tensor([0.1, -0.2, 0.0]), target.quat,
                     target.lin_vel + 0.5, target.ang_vel)
    err = state_errors(pred, target)
    torch.testing.assert_close(err, torch.tensor([0.3, 0.0, 1.5, 0.0]).expand(6, 4), atol=1e-5, rtol=0)
    torch.testing.assert_close(state_l1(pred, target, [2, 1, 10, 5]), torch.full((6,), 15.6), atol=1e-4, rtol=0)
    pred2, target2 = yaw_shift(pred, 0.7, (1.0, 3.0)), yaw_shift(target, 0.7, (1.0, 3.0))
    torch.testing.assert_close(state_errors(pred2, target2), err, atol=1e-5, rtol=0)
    assert torch.equal(state_errors(target, target), torch.zeros(6, 4))


def test_own_frame_errors_ignore_planar_drift_and_yaw_but_not_height():
    target = random_state(6, bodies=3)
    # the whole robot moved 0.3 m in the plane and turned 0.5 rad about its root: same pose
    drifted = yaw_shift(target, 0.5, (0.3, -0.1))
    assert state_errors(drifted, target, "target")[:, 0].min() > 0.05  # drift charged in "target"
    torch.testing.assert_close(state_errors(drifted, target, "own"), torch.zeros(6, 4), atol=1e-5, rtol=0)
    lifted = BodyState(target.pos + torch.tensor([0.0, 0.0, 0.1]), target.quat, target.lin_vel, target.ang_vel)
    torch.testing.assert_close(state_errors(lifted, target, "own")[:, 0], torch.full((6,), 0.1), atol=1e-5, rtol=0)
    with pytest.raises(ValueError, match="frame"):
        state_errors(target, target, "world")


def test_zero_delta_integrates_constant_velocity_and_rotation():
    wm = tiny_model(dt=0.5)
    torch.nn.init.zeros_(wm.net[-1].weight)
    torch.nn.init.zeros_(wm.net[-1].bias)
    s = random_state(4)
    s.quat[:] = torch.tensor([1.0, 0, 0, 0])
    s.ang_vel[:] = torch.tensor([0.0, 0.0, 1.0])
    nxt = wm(s, torch.randn(4, 4))
    torch.testing.assert_close(nxt.lin_vel, s.lin_vel)
    torch.testing.assert_close(nxt.ang_vel, s.ang_vel)
    torch.testing.assert_close(nxt.pos, s.pos + 0.5 * s.lin_vel)
    expected = torch.tensor([math.cos(0.25), 0.0, 0.0, math.sin(0.25)]).expand(4, 3, 4)
    torch.testing.assert_close(nxt.quat, expected)


def test_prediction_is_yaw_equivariant():
    torch.manual_seed(0)
    wm = tiny_model()
    s, a = random_state(5), torch.randn(5, 4)
    moved = wm(yaw_shift(s, -2.0, (0.5, 0.5)), a)
    ref = yaw_shift(wm(s, a), -2.0, (0.5, 0.5))
    for f in BodyState.FIELDS:
        torch.testing.assert_close(getattr(moved, f), getattr(ref, f), atol=1e-5, rtol=0)


def test_normalization_from_data_and_state_dict_round_trip():
    torch.manual_seed(0)
    wm = tiny_model()
    s, nxt, a = random_state(200, seed=1), random_state(200, seed=2), 3.0 + 2.0 * torch.randn(200, 4)
    wm.set_normalization(s, a, nxt)
    x = (wm.features(s, a) - wm.in_mean) / wm.in_std
    torch.testing.assert_close(x[:, -4:].mean(0), torch.zeros(4), atol=1e-5, rtol=0)
    torch.testing.assert_close(x[:, -4:].std(0, unbiased=False), torch.ones(4), atol=1e-4, rtol=0)
    assert wm.in_std[:3].eq(0.1).all()  # root relative position is constant: floored std
    y = (wm.deltas(s, nxt) - wm.out_mean) / wm.out_std
    torch.testing.assert_close(y.mean(0), torch.zeros(18), atol=1e-5, rtol=0)
    other = tiny_model()
    other.load_state_dict(wm.state_dict())
    p, q = wm(s, a), other(s, a)
    for f in BodyState.FIELDS:
        assert torch.equal(getattr(p, f), getattr(q, f))


def test_rollout_shapes_and_discounted_loss():
    torch.manual_seed(0)
    wm = tiny_model()
    s0, actions = random_state(2), torch.randn(2, 5, 4)
    pred = wm.rollout(s0, actions)
    assert pred.pos.shape == (2, 5, 3, 3) and pred.quat.shape == (2, 5, 3, 4)
    step2 = wm(wm(s0, actions[:, 0]), actions[:, 1])
    torch.testing.assert_close(pred[:, 1].pos, step2.pos)
    target = random_state(2, 5, seed=3)
    per_step = state_l1(pred, target, (2, 1, 10, 5)).mean(0)
    expected = sum(0.9 ** t * per_step[t] for t in range(5))
    torch.testing.assert_close(wm.loss(pred, target, gamma=0.9), expected)
    errs = wm.step_errors(pred, target)
    assert errs.shape == (5, 4) and not errs.requires_grad
    assert torch.equal(wm.step_errors(target, target), torch.zeros(5, 4))


def test_gradient_reaches_first_action_through_24_steps():
    torch.manual_seed(0)
    wm = tiny_model()
    actions = torch.randn(3, 24, 4, requires_grad=True)
    pred = wm.rollout(random_state(3), actions)
    target = random_state(3)
    state_l1(pred[:, -1], target, (2, 1, 10, 5)).sum().backward()
    g0 = actions.grad[:, 0]
    assert torch.isfinite(actions.grad).all() and (g0.abs().sum(-1) > 0).all()


def test_policy_gradient_through_24_step_rollout():
    torch.manual_seed(0)
    wm = tiny_model().requires_grad_(False)
    pi = LatentPolicy(3 * 15 + 1, 7, 4, bottleneck="vq", emb_dim=16, encoder_hidden=[16],
                      decoder_hidden=[16, 16], code_dim=4, num_codes=8)
    s, goal, target = random_state(8), torch.randn(8, 7), random_state(8, seed=5)
    for _ in range(24):
        a, _ = pi.act(teacher_state(s), goal)
        s = wm(s, a)
    state_l1(s, target, (2, 1, 0.5 / 3, 0.5 / 3)).mean().backward()
    for name in ("emb_s.0.weight", "emb_g.0.weight", "encoder.0.weight", "decoder.0.weight", "mean_head.weight"):
        grad = dict(pi.named_parameters())[name].grad
        assert grad is not None and torch.isfinite(grad).all() and grad.abs().sum() > 0, name


def synthetic_transitions(n: int, dt: float, seed: int):
    """Constant-acceleration dynamics: gravity on every body plus a heading-frame push from
    the action; spin changes by a heading-frame action term. Finite-difference consistent."""
    s = random_state(n, bodies=2, seed=seed)
    a = torch.randn(n, 3, generator=torch.Generator().manual_seed(seed + 100))
    h = s.heading().unsqueeze(-2).expand_as(s.quat)
    push = quat_rotate(h, a[:, None, :].expand(n, 2, 3))
    lin_vel = s.lin_vel + dt * (torch.tensor([0.0, 0.0, -9.81]) + 5.0 * push)
    ang_vel = s.ang_vel + dt * 3.0 * push
    return s, a, BodyState(s.pos + dt * lin_vel, integrate_quat(s.quat, ang_vel, dt), lin_vel, ang_vel)


def test_fit_synthetic_dynamics():
    torch.manual_seed(0)
    dt = 1 / 30
    s, a, target = synthetic_transitions(256, dt, seed=7)
    wm = WorldModel(num_bodies=2, action_dim=3, hidden=[64, 64], dt=dt)
    wm.set_normalization(s, a, target)
    opt = torch.optim.Adam(wm.parameters(), lr=2e-3)

    def loss():
        return wm.loss(wm(s, a)[:, None], target[:, None])

    first = loss().item()
    for _ in range(100):
        opt.zero_grad()
        value = loss()
        value.backward()
        opt.step()
    assert loss().item() < 0.3 * first
