"""`mugen_rl.steering.Steering` (integral action, the previous codes) and the world-model
look-ahead of `LoadedPolicy.steer`."""

import pytest
import torch
from evalkit import tiny_checkpoint

from mugen_gym.kinematics import BodyState
from mugen_rl.checkpoints import load_policy
from mugen_rl.steering import Steering


def moving(vx: float, yaw_rate: float = 0.0, n: int = 1) -> BodyState:
    """Body states (n, 2) whose root faces world +x, moving at vx and turning at yaw_rate."""
    quat = torch.zeros(n, 2, 4)
    quat[..., 0] = 1.0
    lin_vel, ang_vel = torch.zeros(n, 2, 3), torch.zeros(n, 2, 3)
    lin_vel[:, 0, 0], ang_vel[:, 0, 2] = vx, yaw_rate
    return BodyState(torch.zeros(n, 2, 3), quat, lin_vel, ang_vel)


class Recorder:
    """A stand-in policy: records what `Steering` asks of `steer`, answers codes 7, 8, ..."""

    def __init__(self):
        self.calls = []

    def steer(self, student_obs, body_state, target, candidates, prev_codes=None, lookahead=1, upright_weight=0.0):
        self.calls.append({"target": target.clone(), "prev": prev_codes, "candidates": candidates,
                           "lookahead": lookahead, "upright_weight": upright_weight})
        return torch.zeros(target.shape[0], 23), torch.full((target.shape[0],), 6 + len(self.calls))


def test_integral_action_by_hand():
    policy, command = Recorder(), torch.tensor([[0.5, 0.0, 0.0]])
    steering = Steering(policy, command, dt=0.1, candidates=4, gain=2.0, lookahead=3, upright_weight=0.5,
                        horizon_s=1.0)
    steering.act(None, moving(0.3, -0.2))  # recent = c + 0.1 (v - c) = (0.48, 0, -0.02)
    torch.testing.assert_close(policy.calls[0]["target"], torch.tensor([[0.54, 0.0, 0.04]]))
    steering.act(None, moving(0.3, -0.2))  # recent = 0.9 recent + 0.1 v = (0.462, 0, -0.038)
    torch.testing.assert_close(policy.calls[1]["target"], torch.tensor([[0.576, 0.0, 0.076]]))
    assert [c["candidates"] for c in policy.calls] == [4, 4]
    assert policy.calls[0]["lookahead"] == 3 and policy.calls[0]["upright_weight"] == 0.5
    # on target: no correction
    on = Steering(Recorder(), command, dt=0.1)
    on.act(None, moving(0.5))
    torch.testing.assert_close(on.policy.calls[0]["target"], command)


def test_previous_codes_are_threaded_and_reset():
    policy = Recorder()
    steering = Steering(policy, torch.zeros(1, 3), dt=0.1, gain=0.0)
    steering.act(None, moving(1.0))
    steering.act(None, moving(1.0))
    assert policy.calls[0]["prev"] is None and policy.calls[1]["prev"].tolist() == [7]
    torch.testing.assert_close(policy.calls[1]["target"], torch.zeros(1, 3))  # gain 0: the command itself
    steering.reset()
    steering.act(None, moving(1.0))
    assert policy.calls[2]["prev"] is None
    torch.testing.assert_close(steering.recent, torch.tensor([[0.1, 0.0, 0.0]]))  # started again at the command


@pytest.mark.parametrize("bad", [{"gain": -1.0}, {"upright_weight": -1.0}, {"lookahead": 0}, {"horizon_s": 0.0},
                                 {"candidates": 0}])
def test_bad_settings_are_refused(bad):
    with pytest.raises(ValueError, match="Steering"):
        Steering(Recorder(), torch.zeros(1, 3), dt=0.1, **bad)


def test_lookahead_holds_each_candidate_and_picks_the_best_average(root, make_env):
    """The world model is a stand-in whose root moves along x at the action's a_0 and is rolled
    about x by a_1 rad; each candidate's decoded actions over the look-ahead are recorded, and
    the one whose mean a_0 is closest to the command is taken, with its first action; with a
    large `upright_weight`, the one whose mean 1 - cos(a_1) is least."""
    policy = load_policy(str(tiny_checkpoint(root)))
    env = make_env().unwrapped
    obs, s = env.observations(), env.sim_state()
    body = BodyState(s["pos"], s["quat"], s["lin_vel"], s["ang_vel"])
    n, k, steps = obs["student"].shape[0], 3, 4

    def world_model(state, action):
        lin_vel, quat = torch.zeros_like(state.lin_vel), torch.zeros_like(state.quat).index_fill(-1, torch.tensor(0), 1)
        lin_vel[..., 0, 0] = action[..., 0]
        quat[:, 0, 0], quat[:, 0, 1] = torch.cos(action[:, 1] / 2), torch.sin(action[:, 1] / 2)
        return BodyState(state.pos, quat, lin_vel, torch.zeros_like(state.ang_vel))

    decode, decoded, histories = policy.alg.student_average.decode, [], []

    def recording_decode(history, latent):
        histories.append(history.clone())
        out = decode(history, latent)
        decoded.append(out[0].clone())
        return out

    policy.alg.world_model = world_model
    policy.alg.student_average.decode = recording_decode
    frame = policy.alg.student_frame_dim
    top = policy.prior(obs["student"][:, :policy.alg.student_dims[0]]).topk(k, -1).indices
    for c, upright in ((0.0, 0.0), (1e3, 0.0), (0.0, 1e6)):
        decoded.clear(), histories.clear()
        command = torch.tensor([c, 0.0, 0.0]).expand(n, 3)
        actions, codes = policy.steer(obs["student"], body, command, candidates=k, lookahead=steps,
                                      upright_weight=upright)
        assert len(decoded) == steps
        for t in range(1, steps):  # the history moves on by one predicted frame per step
            torch.testing.assert_close(histories[t][:, :-frame], histories[t - 1][:, frame:])
        mean_a0, tilt = (torch.stack(x).mean(0).unflatten(0, (n, k))
                         for x in ([a[:, 0] for a in decoded], [1 - torch.cos(a[:, 1]) for a in decoded]))
        best = ((mean_a0 - c).abs() if not upright else tilt).argmin(-1)
        rows = torch.arange(n)
        assert torch.equal(codes, top[rows, best])
        torch.testing.assert_close(actions, decoded[0].unflatten(0, (n, k))[rows, best])
