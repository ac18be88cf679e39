"""Adaptive start-state sampling: bins, the moving average, the kernel, the draw, the env."""

import pytest
import torch

from mugen_gym.env import EnvConfig, MuGenG1TrackingVecEnv
from mugen_gym.motion.sampling import AdaptiveSampler, AdaptiveSampling


def sampler(lengths=(70, 30), **kw) -> AdaptiveSampler:
    """10 fps and 1 s bins: clip 0 has bins of 10 x 7 frames, clip 1 of 10 x 3."""
    return AdaptiveSampler(AdaptiveSampling(enabled=True, **kw), torch.tensor(lengths), fps=10.0)


def fall(s: AdaptiveSampler, clip: int, frame: int, times: int = 1) -> None:
    for _ in range(times):
        s.record(torch.tensor([clip, 0]), torch.tensor([frame, 0]), torch.tensor([True, False]), torch.tensor([50, 50]))


def test_bins_cover_every_clip():
    s = sampler((25, 30))  # 25 frames: bins of 10, 10, 5
    assert s.num_bins == 6
    assert s.bin_clip.tolist() == [0, 0, 0, 1, 1, 1]
    assert s.bin_start.tolist() == [0, 10, 20, 0, 10, 20]
    assert s.bin_size.tolist() == [10, 10, 5, 10, 10, 10]
    assert s.bin_of(torch.tensor([0, 0, 1, 1]), torch.tensor([9, 24, 0, 99])).tolist() == [0, 2, 3, 5]


def test_without_falls_the_draw_is_uniform_over_frames():
    s = sampler()
    assert torch.allclose(s.probabilities(), torch.full((10,), 0.1, dtype=torch.float64))
    assert float(s.entropy()) == pytest.approx(1.0)


def test_fall_counts_follow_the_moving_average():
    s = sampler(alpha=0.1)
    fall(s, 1, 15, times=3)  # clip 1, frame 15: global bin 7 + 1 = 8
    assert float(s.failures[8]) == pytest.approx(1 - 0.9 ** 3)
    s.record(torch.tensor([0]), torch.tensor([0]), torch.tensor([False]), torch.tensor([50]))  # no falls: it decays
    assert float(s.failures[8]) == pytest.approx(0.9 * (1 - 0.9 ** 3))
    assert float(s.failures.sum() - s.failures[8]) == 0.0


def test_falls_right_after_a_start_are_not_counted():
    s = sampler(alpha=1.0, min_steps_up=10)
    clip, frame = torch.tensor([0, 0, 1]), torch.tensor([5, 15, 5])  # bins 0, 1 and 7
    s.record(clip, frame, torch.tensor([True, True, True]), torch.tensor([9, 10, 3]))
    assert s.failures.tolist() == [0.0, 1.0] + [0.0] * 8  # only the fall after 10 steps counts
    with pytest.raises(ValueError, match="min_steps_up=-1"):
        AdaptiveSampling(min_steps_up=-1).validate()


def test_rates_do_not_grow_with_the_starts_a_bin_is_given():
    """Every env falls, 10 of them in bin 0 and 1 in bin 7: the same fall rate (1 per step). By
    counts bin 0 takes 10/11 of the starts; by (raw, kappa 0) rates the two bins share them."""
    clip, frame, fell, up = torch.tensor([0] * 10 + [1]), torch.full((11,), 5), torch.ones(11, dtype=torch.bool), \
        torch.full((11,), 50)
    counts = sampler(alpha=1.0, uniform_ratio=0.0)
    rates = sampler(alpha=1.0, uniform_ratio=0.0, weighting="rate", prior_steps=0.0)
    for s in (counts, rates):
        s.record(clip, frame, fell, up)
    assert counts.probabilities()[[0, 7]].tolist() == pytest.approx([10 / 11, 1 / 11])
    assert rates.probabilities()[[0, 7]].tolist() == pytest.approx([0.5, 0.5])


def track(s: AdaptiveSampler, steps: dict[int, int], falls: dict[int, int]) -> None:
    """One `record` (alpha 1: the whole memory) with `steps[b]` envs tracking clip 0's bin b (frame
    10 b + 5), `falls[b]` of them falling."""
    clip, frame, fell = [], [], []
    for b, n in steps.items():
        clip += [0] * n
        frame += [10 * b + 5] * n
        fell += [i < falls.get(b, 0) for i in range(n)]
    s.record(torch.tensor(clip), torch.tensor(frame), torch.tensor(fell), torch.full((len(clip),), 50))


def test_a_rate_is_falls_per_step_tracked_shrunk_toward_its_clips():
    """Clip 0: bins 0-5 tracked 100 steps each, 10 falls in bin 3, bin 6 never; kappa 100 steps.
    Clip rate 10/600; bin 3 (10 + 100/60) / 200, the others 100/60 / 200, bin 6 the clip's rate;
    clip 1, never tracked, 0. Weights are rates times the bins' 10 frames."""
    s = sampler(alpha=1.0, uniform_ratio=0.0, weighting="rate", prior_steps=100.0)
    track(s, {b: 100 for b in range(6)}, {3: 10})
    w = [10 * (100 / 60) / 200] * 6 + [10 / 60, 0.0, 0.0, 0.0]
    w[3] = 10 * (10 + 100 / 60) / 200
    assert s.weights().tolist() == pytest.approx(w)
    raw = sampler(alpha=1.0, uniform_ratio=0.0, weighting="rate", prior_steps=0.0)
    track(raw, {b: 100 for b in range(6)}, {3: 10})
    assert raw.weights().tolist() == pytest.approx([0, 0, 0, 1.0, 0, 0, 0, 0, 0, 0])


def test_one_fall_in_a_few_steps_moves_a_bin_little():
    """Bins 0-5: 1 fall in 100 steps each; bin 6: 1 fall in 2 steps (a start there that fell). Raw,
    bin 6 draws 50x the starts of bin 0; shrunk toward the clip's rate, about 2x."""
    steps, falls = {**{b: 100 for b in range(6)}, 6: 2}, {b: 1 for b in range(7)}
    raw = sampler(alpha=1.0, uniform_ratio=0.0, weighting="rate", prior_steps=0.0)
    shrunk = sampler(alpha=1.0, uniform_ratio=0.0, weighting="rate", prior_steps=100.0)
    for s in (raw, shrunk):
        track(s, steps, falls)
    p, q = raw.probabilities(), shrunk.probabilities()
    assert float(p[6] / p[0]) == pytest.approx(50.0)
    assert 1.5 < float(q[6] / q[0]) < 2.5
    with pytest.raises(ValueError, match="prior_steps=-1"):
        AdaptiveSampling(prior_steps=-1.0).validate()


def test_rates_refuse_counts_saved_without_visits():
    old = {"failures": torch.full((10,), 0.5, dtype=torch.float64)}  # a checkpoint from before v_b
    counts, rates = sampler(), sampler(weighting="rate")
    assert counts.load_state_dict(old) is None and float(counts.failures[0]) == 0.5
    assert "without visit counts" in rates.load_state_dict(old) and float(rates.failures.sum()) == 0.0
    with pytest.raises(ValueError, match="weighting='counts'"):
        sampler(weighting="counts")
    with pytest.raises(ValueError, match="visit counts over 3 bins"):
        counts.load_state_dict({"failures": old["failures"], "visits": torch.zeros(3)})


def test_probabilities_mix_failures_with_the_uniform_share():
    s = sampler(alpha=1.0, uniform_ratio=0.2)
    fall(s, 0, 35)  # bin 3 holds every fall
    p = s.probabilities()
    assert float(p[3]) == pytest.approx(0.8 + 0.2 * 0.1)
    assert float(p[0]) == pytest.approx(0.2 * 0.1)
    assert float(p.sum()) == pytest.approx(1.0)
    assert float(s.entropy()) < 0.5


def test_kernel_spreads_a_fall_to_earlier_bins_of_the_same_clip_only():
    s = sampler(alpha=1.0, uniform_ratio=0.0, kernel_bins=3, decay=0.5)
    fall(s, 1, 5)  # clip 1's first bin (global 7): no earlier bin of clip 1
    fall_bins = s.probabilities()
    assert float(fall_bins[7]) == pytest.approx(1.0) and float(fall_bins[6]) == 0.0  # bin 6 is clip 0's
    s = sampler(alpha=1.0, uniform_ratio=0.0, kernel_bins=3, decay=0.5)
    fall(s, 0, 45)  # bin 4
    p = s.probabilities()
    assert p[[2, 3, 4]].tolist() == pytest.approx([0.25 / 1.75, 0.5 / 1.75, 1 / 1.75])
    assert float(p[5]) == 0.0


def test_draws_land_in_the_chosen_bins_at_their_frequencies():
    s = sampler(alpha=1.0, uniform_ratio=0.5)
    fall(s, 1, 25)  # clip 1's last bin (global 9): frames 20-29
    g = torch.Generator().manual_seed(0)
    clip, frame = s.sample(20000, g)
    in_bin9 = (clip == 1) & (frame >= 20)
    assert float(in_bin9.float().mean()) == pytest.approx(0.5 + 0.05, abs=0.015)
    assert bool((frame <= torch.tensor([70, 30])[clip] - 2).all()) and bool((frame >= 0).all())
    assert int(frame[clip == 1].max()) == 28  # at most the second-to-last frame


def test_bad_settings_name_the_field():
    with pytest.raises(ValueError, match="uniform_ratio=1.5"):
        sampler(uniform_ratio=1.5)
    with pytest.raises(ValueError, match="bin_seconds=0"):
        sampler(bin_seconds=0)


def test_env_starts_segments_where_the_robot_falls(tiny_library):
    cfg = EnvConfig.from_dict({"adaptive_sampling": {"enabled": True, "alpha": 1.0, "uniform_ratio": 0.0}})
    env = MuGenG1TrackingVecEnv(16, motion_lib=tiny_library, cfg=cfg)
    env.reset(seed=0)
    glide = tiny_library.clip_id("glide")
    env.sim.qpos[:, 2] = 0.12  # every pelvis below h_0: all 16 envs fall this step
    env.ref_clip[:] = glide
    env.ref_frame[:] = 100
    env._refresh_state()
    _, _, term, _, info = env.step_tensors(torch.zeros(16, 23))
    assert bool(term.all())
    # the falls were counted in glide's bin of frame 101 and the resets started there
    assert bool((env.ref_clip == glide).all())
    assert bool(((env.ref_frame >= 90) & (env.ref_frame < 120)).all())
    assert info["log"]["Episode/sampling_entropy"] == pytest.approx(0.0, abs=1e-9)
    env.close()


def test_an_inactive_sampler_counts_falls_but_starts_uniformly(tiny_library):
    cfg = EnvConfig.from_dict({"adaptive_sampling": {"enabled": True, "alpha": 1.0, "uniform_ratio": 0.0}})
    env = MuGenG1TrackingVecEnv(16, motion_lib=tiny_library, cfg=cfg)
    env.reset(seed=0)
    env.set_adaptive_sampling(False)
    glide = tiny_library.clip_id("glide")

    def everyone_falls_at_glide_100():
        env.sim.qpos[:, 2] = 0.12
        env.ref_clip[:] = glide
        env.ref_frame[:] = 100
        env._refresh_state()
        _, _, term, _, info = env.step_tensors(torch.zeros(16, 23))
        assert bool(term.all())
        return info

    info = everyone_falls_at_glide_100()
    bin_ = env.sampler.bin_of(torch.tensor([glide]), torch.tensor([101]))
    assert float(env.sampler.failures[bin_]) == pytest.approx(16.0)  # counted
    in_bin = (env.ref_clip == glide) & (env.ref_frame >= 90) & (env.ref_frame < 120)
    assert not bool(in_bin.all())  # but the 16 resets were drawn uniformly, not all from that bin
    assert "Episode/sampling_entropy" not in info["log"]
    env.set_adaptive_sampling(True)  # the statistics of the inactive steps now decide
    everyone_falls_at_glide_100()
    assert bool(((env.ref_clip == glide) & (env.ref_frame >= 90) & (env.ref_frame < 120)).all())
    env.close()


def test_switching_a_missing_sampler_is_an_error(tiny_library):
    env = MuGenG1TrackingVecEnv(2, motion_lib=tiny_library)
    with pytest.raises(ValueError, match="adaptive_sampling.enabled"):
        env.set_adaptive_sampling(True)
    env.close()


def test_off_by_default_and_off_in_evaluation(tiny_library):
    from mugen_rl.evaluation import eval_env_config

    env = MuGenG1TrackingVecEnv(2, motion_lib=tiny_library)
    assert env.sampler is None
    env.close()

    class Policy:
        def env_config(self, **kw):
            return EnvConfig.from_dict({"adaptive_sampling": {"enabled": True}, **kw})

    assert eval_env_config(Policy(), 100).adaptive_sampling.enabled is False


def test_statistics_round_trip_and_refuse_another_library():
    a = sampler(alpha=0.5)
    fall(a, 1, 15, times=2)
    b = sampler(alpha=0.5)
    assert b.load_state_dict(a.state_dict()) is None
    assert torch.equal(b.failures, a.failures) and torch.equal(b.visits, a.visits)
    assert torch.equal(b.probabilities(), a.probabilities())
    fall(a, 0, 3)  # a copy: a's later falls do not reach b
    assert float(b.failures[0]) == 0.0
    with pytest.raises(ValueError, match="over 10 bins, this env's motions have 6"):
        sampler((25, 30)).load_state_dict(a.state_dict())


def test_env_restores_statistics_or_says_why_not(tiny_library):
    cfg = EnvConfig.from_dict({"adaptive_sampling": {"enabled": True}})
    env = MuGenG1TrackingVecEnv(2, motion_lib=tiny_library, cfg=cfg)
    plain = MuGenG1TrackingVecEnv(2, motion_lib=tiny_library)
    env.sampler.failures += 0.25
    state = env.sampler_state()
    env.sampler.failures.zero_()
    assert env.load_sampler_state(state) is None and float(env.sampler.failures.min()) == 0.25
    assert "start afresh" in env.load_sampler_state(None)  # a checkpoint written without them
    assert "not restored (fall statistics over 3 bins" in env.load_sampler_state({"failures": torch.zeros(3)})
    assert plain.sampler_state() is None and plain.load_sampler_state(state) is None  # no sampler: nothing to do
    env.close()
    plain.close()
