"""Behaviour of mugen_rl.buffer.ReplayBuffer: clips stay inside one episode and one contiguous window."""

import pytest
import torch

from mugen_rl.buffer import ReplayBuffer

# episode starts per env: env 0 at steps 0, 7, 15; env 1 every 4 steps; env 2 only at 0
STARTS = [{0, 7, 15}, set(range(0, 100, 4)), {0}]


def fill(buf: ReplayBuffer, steps: int, starts=STARTS):
    """Records carry the global step t, a true episode id and a vector payload."""
    episode = [-1] * buf.num_envs
    for t in range(steps):
        start = torch.tensor([t in starts[e] for e in range(buf.num_envs)])
        episode = [100 * e + t if start[e] else episode[e] for e in range(buf.num_envs)]
        buf.add({"t": torch.full((buf.num_envs,), t), "ep": torch.tensor(episode),
                 "state.pos": torch.full((buf.num_envs, 2, 3), float(t)), "env": torch.arange(buf.num_envs)},
                start)


def brute_force_starts(steps, capacity, length, starts=STARTS):
    held = range(max(0, steps - capacity), steps)
    valid = set()
    for e, ss in enumerate(starts):
        for t0 in held:
            if t0 + length - 1 < steps and not any(t in ss for t in range(t0 + 1, t0 + length)):
                valid.add((t0, e))
    return valid


@pytest.mark.parametrize("steps", [6, 10, 23])
def test_clips_never_cross_episodes_or_the_seam(steps):
    torch.manual_seed(0)
    buf = ReplayBuffer(capacity=10, num_envs=3)
    fill(buf, steps)
    length = 3
    expected = brute_force_starts(steps, 10, length)
    assert buf.num_valid_starts(length) == len(expected)
    clips = buf.sample(4000, length)
    t, ep, env = clips["t"], clips["ep"], clips["env"]
    assert t.shape == (4000, length) and clips["state.pos"].shape == (4000, length, 2, 3)
    assert (t[:, 1:] - t[:, :-1] == 1).all()  # contiguous in time
    assert (ep == ep[:, :1]).all() and (env == env[:, :1]).all()  # one episode, one env
    assert (t >= steps - 10).all() and (t < steps).all()  # only held steps
    assert torch.equal(clips["state.pos"][..., 0, 0], t.float())
    got = set(zip(t[:, 0].tolist(), env[:, 0].tolist()))
    assert got == expected  # every valid start is reachable, nothing else


def test_sampling_is_uniform_over_valid_starts():
    torch.manual_seed(0)
    buf = ReplayBuffer(capacity=10, num_envs=3)
    fill(buf, 23)
    clips = buf.sample(20000, 2)
    keys = clips["t"][:, 0] * 3 + clips["env"][:, 0]
    counts = torch.bincount(keys)[torch.bincount(keys) > 0].float()
    assert counts.numel() == buf.num_valid_starts(2)
    assert (counts / counts.mean() - 1).abs().max() < 0.25


def test_wrap_around_clips():
    buf = ReplayBuffer(capacity=5, num_envs=1)
    fill(buf, 7, starts=[{0}])  # holds steps 2..6 in slots 2,3,4,0,1
    assert len(buf) == 5 and buf.num_valid_starts(3) == 3
    seen = {tuple(c) for c in buf.sample(500, 3, keys=["t"])["t"].tolist()}
    assert seen == {(2, 3, 4), (3, 4, 5), (4, 5, 6)}  # (4, 5, 6) spans the ring end; (5, 6, 2) the seam
    assert buf.num_valid_starts(5) == 1


def test_keys_subset_and_len():
    buf = ReplayBuffer(capacity=8, num_envs=3)
    assert len(buf) == 0
    fill(buf, 3)
    assert len(buf) == 9
    assert set(buf.sample(4, 2, keys=["t", "ep"])) == {"t", "ep"}
    with pytest.raises(KeyError):
        buf.add({"t": torch.zeros(3)}, torch.zeros(3, dtype=torch.bool))


def test_no_valid_clip_raises():
    buf = ReplayBuffer(capacity=8, num_envs=2)
    with pytest.raises(ValueError, match="no valid clip"):
        buf.sample(4, 2)
    fill(buf, 8, starts=[set(range(0, 8, 2)), set(range(8))])  # episodes of 2 and 1 steps
    assert buf.num_valid_starts(2) == 4
    with pytest.raises(ValueError, match="no valid clip"):
        buf.sample(4, 3)
    with pytest.raises(ValueError):
        buf.sample(4, 9)  # longer than the ring


def test_recent_windows_lie_in_the_newest_steps():
    """model_buffer_steps: the world model and teacher sample only clips within the newest N steps."""
    buf = ReplayBuffer(capacity=10, num_envs=2)
    for t in range(14):  # 14 steps into a ring of 10: stamps 4..13 are held
        buf.add({"t": torch.full((2,), float(t))}, torch.tensor([t == 0, t == 0]))
    assert buf.num_valid_starts(3) == 2 * 8  # starts at stamps 4..11
    assert buf.num_valid_starts(3, recent=5) == 2 * 3  # clips inside stamps 9..13: starts 9, 10, 11
    clips = buf.sample(200, 3, recent=5)["t"]
    assert clips[:, 0].min() >= 9 and clips[:, -1].max() <= 13
    assert set(clips[:, 0].tolist()) == {9.0, 10.0, 11.0}


def test_record_sampling_gives_every_record_the_same_chance():
    """The student's records (algorithm.student_records "uniform"): each stored record equally
    likely, the last ones before an episode's end and short episodes' too; windows of 8
    never reach an episode of 5 steps and reach an episode's last record in 1 of 8 windows."""
    torch.manual_seed(0)
    buf = ReplayBuffer(capacity=40, num_envs=1)
    for t in range(40):  # episodes of 5, 30 and 5 steps
        buf.add({"t": torch.tensor([float(t)])}, torch.tensor([t in (0, 5, 35)]))
    counts = torch.bincount(buf.sample_records(4000, 8)["t"].long().flatten(), minlength=40).float()
    expected = 4000 * 8 / 40
    assert counts.min() > 0.85 * expected and counts.max() < 1.15 * expected
    windows = torch.bincount(buf.sample(4000, 8)["t"].long().flatten(), minlength=40)
    assert windows[:5].sum() == 0 and windows[35:].sum() == 0  # the short episodes: never
    assert windows[34] < windows[20] / 4  # the long episode's last record: rarely


def test_derived_fields_are_written_after_the_fact():
    buf = ReplayBuffer(capacity=8, num_envs=3)
    with pytest.raises(KeyError, match="nothing stored yet"):
        buf.write("label", torch.tensor([0]), torch.zeros(1, 3))
    fill(buf, 10)  # slots hold steps 2..9; step t sits in slot t % 8
    assert buf.steps_written == 10
    slots = torch.tensor([1, 2])  # steps 9 and 2
    buf.write("label", slots, 10.0 * buf.data["t"][slots].float())
    fill_more = {"t": torch.full((3,), 10), "ep": torch.zeros(3, dtype=torch.long),
                 "state.pos": torch.zeros(3, 2, 3), "env": torch.arange(3)}
    buf.add(fill_more, torch.zeros(3, dtype=torch.bool))  # the steps' keys need not carry the derived field
    assert buf.data["label"][1].tolist() == [90.0] * 3 and buf.data["label"][2].tolist() == [0.0] * 3  # slot 2: step 10
    with pytest.raises(KeyError, match="not a derived one"):
        buf.write("t", slots, torch.zeros(2, 3))
    with pytest.raises(KeyError, match="differ from the stored keys"):
        buf.add({**fill_more, "label": torch.zeros(3)}, torch.zeros(3, dtype=torch.bool))
