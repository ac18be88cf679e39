"""Behaviour of mugen_rl.algorithm: schedule, stage updates, gradient paths, policy mixing."""

import copy

import pytest
import torch
from conftest import tiny_train_config

from mugen_gym.kinematics import BodyState
from mugen_gym.observation_layout import STUDENT_FRAME_DIM, STUDENT_GOAL_DIM, TEACHER_FRAME_DIM
from mugen_gym.observations import teacher_goal, teacher_state
from mugen_gym.randomization import RandomizationConfig
from mugen_rl.algorithm import MuGen, NonFiniteGradientError, eval_mode, stage_of, teacher_probability
from mugen_rl.config import ConfigError, deep_merge, default_config, resolve_config, validate_config
from mugen_rl.runner import MuGenRunner

MS = (10, 20, 30)


def tiny_alg(**algorithm) -> MuGen:
    cfg = validate_config(deep_merge(default_config(), tiny_train_config(algorithm={
        **tiny_train_config()["algorithm"], **algorithm})))
    return MuGen((TEACHER_FRAME_DIM, TEACHER_FRAME_DIM), (6 * STUDENT_FRAME_DIM, STUDENT_GOAL_DIM), 23, cfg)


@pytest.fixture(scope="module")
def filled_runner(robot, tiny_library):
    """A runner whose buffer holds 12 steps of 4 envs, algorithm initialized."""
    from mugen_gym.env import MuGenG1TrackingVecEnv
    from mugen_gym.rsl_rl_env import RslRlVecEnv

    env = RslRlVecEnv(MuGenG1TrackingVecEnv(num_envs=4, motion_lib=tiny_library, robot=robot))
    torch.manual_seed(0)
    runner = MuGenRunner(env, tiny_train_config())
    runner.collect(12, 1.0)
    runner.alg.initialize(runner.buffer.sample(64, 2))
    yield runner
    env.close()


def snapshot(module: torch.nn.Module) -> dict:
    return {k: v.detach().clone() for k, v in module.state_dict().items()}


def changed(before: dict, module: torch.nn.Module) -> set[str]:
    return {k for k, v in module.state_dict().items() if not torch.equal(before[k], v)}


# ------------------------------------------------------------------ schedule
def replay_world_model(alg: MuGen, batch: dict) -> None:
    """Replace W by a perfect one: each call returns the batch's next recorded state."""
    states, step = BodyState.from_dict(batch, "state"), [0]

    def perfect_world_model(state, action):
        step[0] += 1
        return states[:, step[0]]

    alg.world_model.forward = perfect_world_model


def record_inputs(policy: torch.nn.Module) -> list[tuple[torch.Tensor, torch.Tensor]]:
    """The (obs_state, obs_goal) of each call of `policy`, detached, in order."""
    seen, forward = [], policy.forward

    def recording(obs_state, obs_goal):
        seen.append((obs_state.detach(), obs_goal.detach()))
        return forward(obs_state, obs_goal)

    policy.forward = recording
    return seen


def spy_action_grads(alg: MuGen) -> list[torch.Tensor]:
    """|gradient| sums of each differentiable action fed to the world model, as the backward pass reaches them."""
    grads, forward = [], alg.world_model.forward

    def spy(state, action):
        if action.requires_grad:
            action.register_hook(lambda g: grads.append(g.abs().sum()))
        return forward(state, action)

    alg.world_model.forward = spy
    return grads


def test_teacher_probability_hand_values():
    expected = {0: 1.0, 9: 1.0, 10: 1.0, 19: 1.0, 20: 1.0, 21: 0.9, 25: 0.5, 29: 0.1, 30: 0.0, 31: 0.0, 1000: 0.0}
    for it, p in expected.items():
        assert teacher_probability(it, MS) == pytest.approx(p), it
    # the paper's ablation: control jumps to the student at ms2
    for it, p in {19: 1.0, 20: 0.0, 25: 0.0, 30: 0.0}.items():
        assert teacher_probability(it, MS, smooth_transition=False) == p, it


def test_stage_boundaries_and_updates():
    stages = {0: "pretrain", 9: "pretrain", 10: "warmup", 19: "warmup", 20: "distill", 29: "distill", 30: "post"}
    for it, s in stages.items():
        assert stage_of(it, MS) == s, it
    assert stage_of(2, (0, 0, 3)) == "distill"  # no pretrain / warmup at all
    alg = tiny_alg()
    n = {s: alg.updates_of(s) for s in ("pretrain", "warmup", "distill", "post")}
    assert n["pretrain"]["world_model"] and n["pretrain"]["teacher"] and not n["pretrain"]["student"]
    assert all(v for k, v in n["warmup"].items() if k != "student_wm")
    assert not any(n[s]["student_wm"] for s in n)  # the paper's student: Eq. 4 only, by default
    n = {s: tiny_alg(num_student_wm_updates=3).updates_of(s) for s in ("pretrain", "warmup", "distill", "post")}
    assert [n[s]["student_wm"] for s in ("pretrain", "warmup", "distill", "post")] == [0, 3, 3, 3]
    for s in ("distill", "post"):
        assert not n[s]["world_model"] and not n[s]["teacher"] and n[s]["student"] and n[s]["prior"]
    n = {s: tiny_alg(world_model_after_ms2=True).updates_of(s) for s in ("pretrain", "warmup", "distill", "post")}
    assert len({n[s]["world_model"] for s in n}) == 1 and n["post"]["world_model"] > 0  # W trains throughout
    assert not n["distill"]["teacher"] and not n["post"]["teacher"]  # the teacher still freezes at ms2
    alg.set_stage("distill")
    assert alg.codebook.frozen
    alg.set_stage("warmup")
    assert not alg.codebook.frozen


def test_config_bottleneck_by_algo_and_unknown_keys():
    assert resolve_config("g1_walk")["policy"]["bottleneck"] == "vq"
    assert resolve_config("g1_walk", {"algo": "mlp"})["policy"]["bottleneck"] == "none"
    assert resolve_config("g1_walk", {"algo": "vae"})["policy"]["bottleneck"] == "vae"
    with pytest.raises(ConfigError, match="'algorithm.lr'"):
        resolve_config("g1_walk", {"algorithm": {"lr": 1.0}})
    with pytest.raises(ConfigError, match="unknown config key 'env.gravity'"):
        resolve_config("g1_walk", {"env": {"gravity": 1.0}})
    assert resolve_config("g1_walk", {"algo": "ppo"})["policy"]["bottleneck"] is None  # rsl-rl's PPO: no bottleneck
    with pytest.raises(ConfigError, match="unknown algo 'sac'"):
        resolve_config("g1_walk", {"algo": "sac"})
    env = resolve_config("g1_walk", {"env": {"reset_noise": {"yaw": 0.0}}})["env"]
    assert env["reset_noise"]["yaw"] == 0.0 and env["reset_noise"]["pos_xy"] == 0.05


@pytest.mark.parametrize("algo", ["vae", "mlp"])
def test_baseline_bottlenecks_train(algo):
    cfg = validate_config(deep_merge(default_config(), tiny_train_config(algo=algo)))
    alg = MuGen((TEACHER_FRAME_DIM, TEACHER_FRAME_DIM), (6 * STUDENT_FRAME_DIM, STUDENT_GOAL_DIM), 23, cfg)
    assert alg.codebook is None and alg.prior is None
    obs_s = torch.randn(8, 4, 6 * STUDENT_FRAME_DIM + STUDENT_GOAL_DIM)
    out = alg.update_student({"obs.teacher": torch.randn(8, 4, 2 * TEACHER_FRAME_DIM), "obs.student": obs_s})
    assert torch.isfinite(torch.as_tensor(out["student"]))


# ------------------------------------------------------------------ data and gradients
def test_initialize_fits_the_policies_input_normalization(filled_runner):
    alg = filled_runner.alg
    obs = filled_runner.buffer.sample(64, 2)["obs.teacher"][:, 0]
    state, _ = alg.split_teacher(obs)
    # fitted on another sample of the same buffer: close to this sample's statistics, not identity
    assert not torch.equal(alg.teacher.state_norm.std, torch.ones_like(alg.teacher.state_norm.std))
    assert (alg.teacher.state_norm.std >= 0.1).all() and (alg.student.goal_norm.std >= 0.1).all()
    assert (alg.teacher.state_norm.mean - state.mean(0)).abs().max() < 0.5
    assert not torch.equal(alg.prior.state_norm.mean, torch.zeros_like(alg.prior.state_norm.mean))


def test_loading_keeps_the_configured_learning_rate(filled_runner):
    alg = filled_runner.alg
    slower = MuGen(alg.teacher_dims, alg.student_dims, alg.action_dim,
                   deep_merge(alg.cfg, {"algorithm": {"learning_rate": alg.a["learning_rate"] / 4}}))
    slower.load_state_dict(alg.state_dict())
    for name, opt in slower.optimizers.items():
        assert opt.param_groups[0]["lr"] == pytest.approx(alg.a["learning_rate"] / 4), name
        assert opt.state_dict()["state"].keys() == alg.optimizers[name].state_dict()["state"].keys()


def first_polyak_step(alg, net):
    """One update of `net`'s average at decay 0.5 (n = 0: d = min(0.5, 1/10) = 0.1); returns p0."""
    live, average = getattr(alg, net), getattr(alg, f"{net}_average")
    p0 = live.mean_head.bias.detach().clone()
    assert torch.equal(average.mean_head.bias, p0)  # starts as the live network
    assert average.bottleneck is live.bottleneck  # the one shared codebook
    with torch.no_grad():
        live.mean_head.bias.copy_(p0 + 1.0)
        live.state_norm.mean.fill_(3.0)
    getattr(alg, f"update_{net}_average")()
    assert torch.allclose(average.mean_head.bias, p0 + 0.9)
    assert torch.equal(average.state_norm.mean, live.state_norm.mean)  # buffers are copied
    assert not any(p.requires_grad for p in average.parameters())
    return p0


def test_student_average_follows_polyak_schedule():
    alg = tiny_alg(student_average_decay=0.5)
    p0 = first_polyak_step(alg, "student")
    with torch.no_grad():
        alg.student.mean_head.bias.copy_(p0 + 2.0)
    alg.update_student_average()  # n = 1: d = min(0.5, 2/11)
    d = 2 / 11
    assert torch.allclose(alg.student_average.mean_head.bias, d * (p0 + 0.9) + (1 - d) * (p0 + 2.0))
    for _ in range(20):  # n >= 8: d = 0.5
        alg.update_student_average()
    with torch.no_grad():
        alg.student.mean_head.bias.copy_(p0)
    before = alg.student_average.mean_head.bias.detach().clone()
    alg.update_student_average()
    assert torch.allclose(alg.student_average.mean_head.bias, 0.5 * before + 0.5 * p0)
    assert alg.average_updates == 23


def test_teacher_average_follows_polyak_and_becomes_the_frozen_teacher():
    alg = tiny_alg(teacher_average_decay=0.5)
    p0 = first_polyak_step(alg, "teacher")
    assert alg.teacher_average_updates == 1
    averaged = alg.teacher_average.mean_head.bias.detach().clone()
    alg.set_stage("warmup")  # the teacher still trains: it stays the live one
    assert torch.allclose(alg.teacher.mean_head.bias, p0 + 1.0)
    alg.set_stage("distill")  # ms2: the frozen teacher is the average
    for k, v in alg.teacher_average.state_dict().items():
        assert torch.equal(alg.teacher.state_dict()[k], v), k
    assert torch.equal(alg.teacher.mean_head.bias, averaged)
    # off (decay 0): the teacher of the last update is frozen, and the average follows it exactly
    off = tiny_alg()
    with torch.no_grad():
        off.teacher.mean_head.bias.add_(1.0)
    off.update_teacher_average()
    assert torch.equal(off.teacher_average.mean_head.bias, off.teacher.mean_head.bias)
    with torch.no_grad():
        off.teacher.mean_head.bias.add_(1.0)  # a last update the average has not seen
    off.set_stage("distill")
    assert not torch.equal(off.teacher_average.mean_head.bias, off.teacher.mean_head.bias)


@pytest.mark.parametrize("net, counter", [("student", "average_updates"), ("teacher", "teacher_average_updates")])
def test_averages_are_saved_and_loaded_from_old_checkpoints(net, counter):
    decay = {f"{net}_average_decay": 0.9}
    alg = tiny_alg(**decay)
    with torch.no_grad():
        getattr(alg, net).mean_head.bias.add_(1.0)
    getattr(alg, f"update_{net}_average")()
    state = alg.state_dict()
    fresh = tiny_alg(**decay)
    fresh.load_state_dict(state)
    average = getattr(fresh, f"{net}_average").mean_head.bias
    assert torch.equal(average, getattr(alg, f"{net}_average").mean_head.bias)
    assert not torch.equal(average, getattr(fresh, net).mean_head.bias)
    assert getattr(fresh, counter) == 1
    old = {k: v for k, v in state.items() if k not in (f"{net}_average", counter)}
    fresh.load_state_dict(old)  # written before the average existed: it starts as the network
    assert torch.equal(getattr(fresh, f"{net}_average").mean_head.bias, getattr(fresh, net).mean_head.bias)
    assert getattr(fresh, counter) == 0


def test_teacher_average_is_branched_with_the_teacher():
    alg = tiny_alg(teacher_average_decay=0.9)
    with torch.no_grad():
        alg.teacher.mean_head.bias.add_(1.0)
    alg.update_teacher_average()
    branched = tiny_alg(teacher_average_decay=0.9)
    branched.load_teacher_state_dict(alg.state_dict())  # Tab. ablation's students: the checkpoint's average too
    assert torch.equal(branched.teacher_average.mean_head.bias, alg.teacher_average.mean_head.bias)


def test_student_decoder_starts_as_the_teachers_once():
    heads = ("decoder", "mean_head", "log_std_head")

    def same(alg, module):
        return all(torch.equal(a, b) for a, b in zip(getattr(alg.student, module).state_dict().values(),
                                                     getattr(alg.teacher, module).state_dict().values()))

    alg = tiny_alg(student_decoder_init="teacher")
    with torch.no_grad():
        alg.teacher.mean_head.bias.fill_(0.7)  # a "trained" teacher head (init is 0)
    alg.set_stage("pretrain")
    assert not any(same(alg, m) for m in heads)  # the student does not train in pretraining
    alg.set_stage("warmup")
    assert all(same(alg, m) for m in heads) and not same(alg, "encoder") and not same(alg, "emb_s")
    assert torch.equal(alg.student_average.mean_head.bias, alg.teacher.mean_head.bias)
    alg.update_student_average()  # after its first iteration of updates it is the student's own
    with torch.no_grad():
        alg.teacher.mean_head.bias.fill_(-1.0)
    alg.set_stage("warmup")
    alg.set_stage("distill")
    assert torch.allclose(alg.student.mean_head.bias, torch.full((23,), 0.7))
    # resumed from a checkpoint whose student has trained: no copy; with an untrained one: copied
    resumed = tiny_alg(student_decoder_init="teacher")
    resumed.load_state_dict(alg.state_dict())
    resumed.set_stage("post")
    assert torch.allclose(resumed.student.mean_head.bias, torch.full((23,), 0.7))
    untrained = tiny_alg(student_decoder_init="teacher")
    untrained.load_state_dict({**alg.state_dict(), "average_updates": 0})
    untrained.set_stage("warmup")
    assert torch.allclose(untrained.student.mean_head.bias, torch.full((23,), -1.0))
    # the paper's default: a decoder of its own
    paper = tiny_alg()
    with torch.no_grad():
        paper.teacher.mean_head.bias.fill_(0.7)
    paper.set_stage("warmup")
    assert not same(paper, "mean_head") and not same(paper, "decoder")
    with pytest.raises(ConfigError, match="student_decoder_init"):
        tiny_alg(student_decoder_init="copy")


def estimating_alg(**algorithm) -> MuGen:
    policy = {**tiny_train_config()["policy"], "student_estimator_hidden": [32, 32]}
    cfg = validate_config(deep_merge(default_config(), tiny_train_config(policy=policy, algorithm={
        **tiny_train_config()["algorithm"], **algorithm})))
    return MuGen((TEACHER_FRAME_DIM, TEACHER_FRAME_DIM), (6 * STUDENT_FRAME_DIM, STUDENT_GOAL_DIM), 23, cfg)


def test_a_perfect_state_estimate_makes_the_students_decoder_the_teachers():
    """policy.student_estimator_hidden + student_decoder_init "teacher": the student's decoder
    starts as D^T on Emb_s^T, so with the estimator replaced by the truth (the teacher's
    normalized state) it decodes any code exactly as the teacher does; the student's own
    state embedding plays no part in it."""
    from mugen_rl.networks import EstimatingPolicy

    alg = estimating_alg(student_decoder_init="teacher")
    assert isinstance(alg.student, EstimatingPolicy) and isinstance(alg.student_average, EstimatingPolicy)
    with torch.no_grad():
        for p in alg.teacher.parameters():  # a "trained" teacher: no longer its init
            p.add_(0.1 * torch.randn_like(p))
        alg.teacher.state_norm.mean.normal_()
    alg.set_stage("warmup")
    assert torch.equal(alg.student.emb_d[0].weight, alg.teacher.emb_s[0].weight)
    obs_t, obs_s = torch.randn(7, 2 * TEACHER_FRAME_DIM), torch.randn(7, 6 * STUDENT_FRAME_DIM + STUDENT_GOAL_DIM)
    t_state = alg.split_teacher(obs_t)[0]
    zq = alg.codebook.lookup(torch.arange(7))
    alg.student.estimate = lambda obs_state: alg.teacher.state_norm(t_state)
    with torch.no_grad():
        student = alg.student.decode(alg.split_student(obs_s)[0], zq, state_emb=torch.randn(7, 16))
        teacher = alg.teacher.decode(t_state, zq)
    torch.testing.assert_close(student, teacher)


def test_the_student_learns_to_estimate_the_teachers_state():
    """Eq. 4 plus the estimation loss: on one batch, repeated updates lower the estimate's error
    (logged as student_estimate), and its gradient reaches the estimator."""
    alg = estimating_alg(learning_rate=3e-3)
    torch.manual_seed(0)
    batch = {"obs.teacher": torch.randn(8, 1, 2 * TEACHER_FRAME_DIM),
             "obs.student": torch.randn(8, 1, 6 * STUDENT_FRAME_DIM + STUDENT_GOAL_DIM)}
    alg.set_stage("warmup")
    before = snapshot(alg.student.estimator)
    errors = [alg.update_student(batch)["student_estimate"] for _ in range(30)]
    assert {k.split(".")[0] for k in changed(before, alg.student.estimator)} == {"0", "2", "4"}
    assert float(errors[-1]) < 0.5 * float(errors[0])
    with pytest.raises(ConfigError, match="teacher_hidden empty"):
        validate_config(deep_merge(default_config(), {"policy": {"student_estimator_hidden": [8],
                                                                 "teacher_hidden": ["body_lin_vel"]}}))
    with pytest.raises(ConfigError, match="teacher_decoder_hidden empty"):
        validate_config(deep_merge(default_config(), {"policy": {"student_estimator_hidden": [8],
                                                                 "teacher_decoder_hidden": ["root_height"]}}))


def test_student_sizes_of_its_own_and_their_checks():
    """policy.student_*: the student (and its average) get their own widths; the teacher keeps its
    own; a checkpoint round trip keeps them; a decoder copied from the teacher needs its shape."""
    cfg = validate_config(deep_merge(default_config(), tiny_train_config(policy={
        **tiny_train_config()["policy"], "student_emb_dim": 24, "student_encoder_hidden": [40, 40],
        "student_decoder_hidden": [48, 48]})))
    dims = ((TEACHER_FRAME_DIM, TEACHER_FRAME_DIM), (6 * STUDENT_FRAME_DIM, STUDENT_GOAL_DIM), 23)
    alg = MuGen(*dims, cfg)
    teacher_widths = [m.out_features for m in alg.teacher.encoder.modules() if isinstance(m, torch.nn.Linear)]
    for net in (alg.student, alg.student_average):
        assert net.emb_s[0].out_features == 24
        widths = [m.out_features for m in net.encoder.modules() if isinstance(m, torch.nn.Linear)]
        assert widths[:-1] == [40, 40] and widths[-1] == teacher_widths[-1]  # into the shared codebook
        assert net.mean_head.in_features == 48
    assert teacher_widths[:-1] == tiny_train_config()["policy"]["encoder_hidden"]
    obs_s = torch.randn(5, sum(dims[1]))
    assert alg.student(*alg.split_student(obs_s)).mean.shape == (5, 23)
    again = MuGen(*dims, cfg)
    again.load_state_dict(alg.state_dict())
    assert torch.equal(again.student.mean_head.weight, alg.student.mean_head.weight)
    with pytest.raises(ConfigError, match="student_decoder_init"):
        validate_config(deep_merge(cfg, {"algorithm": {"student_decoder_init": "teacher"}}))
    with pytest.raises(ConfigError, match="student_encoder_hidden"):
        validate_config(deep_merge(cfg, {"policy": {"student_encoder_hidden": [0]}}))


def test_student_average_off_is_the_student():
    alg = tiny_alg(student_average_decay=0.0)
    with torch.no_grad():
        for p in alg.student.parameters():
            p.add_(0.1)
    alg.update_student_average()
    for k, v in alg.student.state_dict().items():
        assert torch.equal(v, alg.student_average.state_dict()[k]), k


def test_resampled_student_noise_keeps_the_clean_obs_and_shares_frames():
    alg = tiny_alg(resample_student_noise=True)
    dim = 6 * STUDENT_FRAME_DIM
    gen = torch.Generator().manual_seed(0)
    obs = torch.randn(3, 5, dim + STUDENT_GOAL_DIM, generator=gen)
    recorded = torch.rand(3, 5, dim, generator=gen) - 0.5
    out = alg.resample_student_noise(obs, recorded)
    assert torch.equal(out[..., dim:], obs[..., dim:])  # the goal has no noise
    fresh = (out[..., :dim] - (obs[..., :dim] - recorded)).unflatten(-1, (6, STUDENT_FRAME_DIM))
    bounds = [(0, 3, 0.05), (3, 6, 0.5), (6, 29, 0.05), (29, 52, 0.5)]  # gravity, ang vel, jp, jv (Tab. domain)
    for lo, hi, bound in bounds:
        largest = fresh[..., lo:hi].abs().max()
        assert bound / 2 < largest <= bound + 1e-5, (lo, hi)
    # record t's slot j is record t + 1's slot j - 1: one draw per frame
    assert torch.allclose(fresh[:, 1:, :-1], fresh[:, :-1, 1:], atol=1e-5)
    assert not torch.allclose(fresh[:, :, -1], fresh[:, :, -2], atol=1e-3)
    assert not torch.allclose(fresh, recorded.unflatten(-1, (6, STUDENT_FRAME_DIM)), atol=1e-3)
    alg.noise_cfg = RandomizationConfig.off()
    assert torch.allclose(alg.resample_student_noise(obs, recorded)[..., :dim], obs[..., :dim] - recorded)


def test_checkpoints_without_normalizers_load_as_identity(filled_runner):
    alg = filled_runner.alg
    state = alg.state_dict()
    fresh = MuGen(alg.teacher_dims, alg.student_dims, alg.action_dim, alg.cfg)
    old = copy.deepcopy(state)
    for sd in old["models"].values():
        for key in [k for k in sd if "_norm." in k]:
            del sd[key]
    fresh.load_state_dict(old)
    assert torch.equal(fresh.teacher.state_norm.std, torch.ones_like(fresh.teacher.state_norm.std))
    assert torch.equal(fresh.world_model.in_std, alg.world_model.in_std)
    broken = copy.deepcopy(state)
    broken["models"]["teacher"]["surprise"] = torch.zeros(1)
    with pytest.raises(ValueError, match="teacher.*surprise"):
        fresh.load_state_dict(broken)


def test_teacher_inputs_are_recomputable_from_recorded_states(filled_runner):
    """o^T_t = [teacher_state(s_t), teacher_goal(m_{t+1}, s_t)]: what the rollout recomputes."""
    b = filled_runner.buffer.sample(16, 3)
    s, m = BodyState.from_dict(b, "state"), BodyState.from_dict(b, "ref")
    recomputed = torch.cat([teacher_state(s), teacher_goal(m, s)], -1)
    torch.testing.assert_close(recomputed, b["obs.teacher"], atol=1e-4, rtol=1e-4)


def test_teacher_loss_flows_through_frozen_world_model(filled_runner):
    alg = copy.deepcopy(filled_runner.alg)
    alg.a = {**alg.a, "beta_commit": 0.0, "beta_smooth": 0.0, "beta_l2": 0.0}  # L_rec alone
    alg.codebook.commitment = 0.0
    batch = filled_runner.buffer.sample(8, alg.a["teacher_horizon"])
    action_grads = spy_action_grads(alg)
    wm_before, teacher_before = snapshot(alg.world_model), snapshot(alg.teacher)
    out = alg.update_teacher(batch)
    assert out["teacher_latent"] == 0.0 and out["teacher_rec"] > 0
    # L_rec depends on the teacher only through W(s_t, a_t): gradients reached the actions
    # fed to the world model and, through them, the teacher's encoder
    assert len(action_grads) == alg.a["teacher_horizon"] and all(g > 0 for g in action_grads)
    moved = changed(teacher_before, alg.teacher)
    for name in ("emb_s.0.weight", "emb_g.0.weight", "encoder.0.weight", "decoder.0.weight", "mean_head.weight"):
        assert name in moved, name
    assert not changed(wm_before, alg.world_model)
    assert all(p.grad is None for p in alg.world_model.parameters())
    assert all(p.requires_grad for p in alg.world_model.parameters())  # restored after the step


def test_warmup_smoothness_weight_applies_in_the_warmup_stage_only(filled_runner):
    """algorithm.beta_smooth_warmup replaces beta_2 of Eq. 3 in the Warm-up stage only."""
    base = copy.deepcopy(filled_runner.alg)
    base.a = {**base.a, "beta_smooth": 0.01, "beta_smooth_warmup": 0.05}
    batch = filled_runner.buffer.sample(8, base.a["teacher_horizon"])
    smooth = {}
    for stage in ("pretrain", "warmup"):
        alg = copy.deepcopy(base)
        alg.set_stage(stage)
        torch.manual_seed(3)  # the same action noise in both stages
        smooth[stage] = float(alg.update_teacher(batch)["teacher_smooth"])
    assert smooth["pretrain"] > 0
    assert smooth["warmup"] == pytest.approx(5 * smooth["pretrain"], rel=1e-4)
    for stage, beta in {"pretrain": 0.01, "warmup": 0.05, "distill": 0.01, "post": 0.01}.items():
        base.set_stage(stage)
        assert base.beta_smooth() == beta, stage
    base.a = {**base.a, "beta_smooth_warmup": None}
    base.set_stage("warmup")
    assert base.beta_smooth() == 0.01
    with pytest.raises(ConfigError, match="beta_smooth_warmup"):
        validate_config(deep_merge(default_config(), {"algorithm": {"beta_smooth_warmup": -1.0}}))


def test_student_stages_rollout_noise(filled_runner):
    """algorithm.student_stages_noise_std is the env's action noise from the Warm-up stage on;
    pretraining keeps action_noise_std."""
    alg = copy.deepcopy(filled_runner.alg)
    alg.a = {**alg.a, "action_noise_std": 0.05, "student_stages_noise_std": 0.3}
    batch = filled_runner.buffer.sample(512, 1)
    ot, os_ = batch["obs.teacher"][:, 0], batch["obs.student"][:, 0]
    with torch.no_grad(), eval_mode(alg.teacher):
        mean = alg.teacher(*alg.split_teacher(ot)).mean
    for stage, std in {"pretrain": 0.05, "warmup": 0.3, "distill": 0.3, "post": 0.3}.items():
        alg.set_stage(stage)
        assert alg.rollout_noise_std() == std, stage
        actions, acted = alg.act(ot, os_, p_teacher=1.0)
        assert bool(acted.all())
        assert float((actions - mean).std()) == pytest.approx(std, rel=0.05), stage
    alg.a = {**alg.a, "student_stages_noise_std": None}
    assert alg.rollout_noise_std() == 0.05
    with pytest.raises(ConfigError, match="student_stages_noise_std"):
        validate_config(deep_merge(default_config(), {"algorithm": {"student_stages_noise_std": "loud"}}))


def test_teacher_update_moves_codebook_by_ema(filled_runner):
    alg = copy.deepcopy(filled_runner.alg)
    before = alg.codebook.codebook.clone()
    out = alg.update_teacher(filled_runner.buffer.sample(8, alg.a["teacher_horizon"]))
    assert not torch.equal(before, alg.codebook.codebook)
    assert out["codebook_perplexity"] >= 1.0


def test_world_model_update_moves_only_the_world_model(filled_runner):
    alg = copy.deepcopy(filled_runner.alg)
    wm_before, teacher_before = snapshot(alg.world_model), snapshot(alg.teacher)
    out = alg.update_world_model(filled_runner.buffer.sample(8, alg.a["wm_horizon"] + 1))
    assert {"world_model", "wm_error_h1"} <= out.keys() and out["world_model"] > 0
    moved = changed(wm_before, alg.world_model)
    assert moved and not moved & {"in_mean", "in_std", "out_mean", "out_std"}  # normalization fixed
    assert not changed(teacher_before, alg.teacher)


def test_student_update_moves_neither_codebook_nor_teacher(filled_runner):
    alg = copy.deepcopy(filled_runner.alg)
    teacher_before, student_before = snapshot(alg.teacher), snapshot(alg.student)
    batch = filled_runner.buffer.sample(8, alg.a["student_horizon"])
    out = alg.update_student(batch)
    alg.update_prior(filled_runner.buffer.sample(16, 1))
    alg.act(batch["obs.teacher"][:, 0], batch["obs.student"][:, 0], 0.5)
    assert {"student_bc", "student_align"} <= out.keys()
    assert not changed(teacher_before, alg.teacher)  # includes codebook, ema_count, ema_sum
    moved = changed(student_before, alg.student)
    assert "encoder.0.weight" in moved and "mean_head.weight" in moved
    assert not any(k.startswith("bottleneck.") for k in moved)


def test_nonfinite_loss_skips_then_raises():
    alg = tiny_alg(max_nonfinite_skips=3)
    before = snapshot(alg.world_model)
    for _ in range(2):
        alg._step("world_model", alg.world_model.net[0].weight.sum() * float("nan"))
    assert alg.nonfinite_skips["world_model"] == 2 and not changed(before, alg.world_model)  # skipped
    alg.check_nonfinite()  # 2 in a row: fine
    alg._step("world_model", alg.world_model.net[0].weight.sum())  # a finite step resets the run
    assert changed(before, alg.world_model)
    for _ in range(3):
        alg._step("world_model", alg.world_model.net[0].weight.sum() * float("inf"))
    assert alg.nonfinite_skips["world_model"] == 5
    with pytest.raises(NonFiniteGradientError, match="world_model: 3 consecutive"):
        alg.check_nonfinite()


# ------------------------------------------------------------------ acting
def test_acting_policy_mixing_follows_probability():
    torch.manual_seed(0)
    alg = tiny_alg()
    n = 500
    obs_t = torch.randn(n, 2 * TEACHER_FRAME_DIM)
    obs_s = torch.randn(n, 6 * STUDENT_FRAME_DIM + STUDENT_GOAL_DIM)
    with torch.no_grad():
        a_t = alg.teacher(*alg.split_teacher(obs_t)).mean
        a_s = alg.student(*alg.split_student(obs_s)).mean
    for p in (0.0, 0.3, 0.75, 1.0):
        picks = []
        for _ in range(20):  # 20 env steps x 500 envs, drawn per env and per step
            actions, use_teacher = alg.act(obs_t, obs_s, p, noise_std=0.0)
            torch.testing.assert_close(actions, torch.where(use_teacher[:, None], a_t, a_s))
            picks.append(use_teacher)
        picks = torch.stack(picks).float()
        assert abs(picks.mean().item() - p) < 4 * (p * (1 - p) / picks.numel()) ** 0.5 + 1e-9, p
        if 0 < p < 1:  # not one choice per env: envs switch between steps
            assert 0 < picks.std(0).mean()
    actions, _ = alg.act(obs_t, obs_s, 1.0)  # default noise N(0, 0.05)
    assert 0.03 < (actions - a_t).std().item() < 0.07


def test_rollout_inputs_match_env_obs_with_a_perfect_world_model(make_env):
    """With W replaced by the recorded next states, the teacher inputs recomputed in the
    rollout (history shift + goal) equal the env's recorded teacher obs at every step."""
    torch.manual_seed(0)
    runner = MuGenRunner(make_env(teacher_history=2), tiny_train_config())
    runner.collect(16, 1.0)
    runner.alg.initialize(runner.buffer.sample(64, 2))
    alg = runner.alg
    assert alg.teacher_frames == 3
    horizon = alg.a["teacher_horizon"]
    batch = runner.buffer.sample(8, horizon + 1)
    replay_world_model(alg, batch)
    seen = record_inputs(alg.teacher)
    alg.update_teacher({k: v[:, :horizon] for k, v in batch.items()})
    assert len(seen) == horizon
    for t, x in enumerate(seen):
        torch.testing.assert_close(torch.cat(x, -1), batch["obs.teacher"][:, t], atol=1e-4, rtol=1e-4)


def _student_wm_runner(make_env, **algorithm) -> MuGenRunner:
    """A tiny runner with Eq. 3 for the student on, its sensor noise recorded, 16 steps collected."""
    torch.manual_seed(0)
    cfg = tiny_train_config(algorithm={**tiny_train_config()["algorithm"], "num_student_wm_updates": 1,
                                       "resample_student_noise": True, **algorithm})
    runner = MuGenRunner(make_env(), cfg)
    runner.collect(16, 1.0)
    runner.alg.initialize(runner.buffer.sample(64, 2))
    return runner


def test_student_rollout_inputs_match_env_obs_with_a_perfect_world_model(make_env):
    """With W replaced by the recorded next states and the fresh sensor noise off, the student
    obs recomputed in its world-model rollout (joint coordinates from the predicted bodies,
    history shift, the recorded goal) equal the env's: the newest frame is the recorded one
    less its recorded noise, and at t = 0 the whole obs is the recorded one."""
    runner = _student_wm_runner(make_env)
    alg = runner.alg
    alg.noise_cfg = alg.noise_cfg.without_sensor_noise()
    horizon = alg.a["teacher_horizon"]
    batch = runner.buffer.sample(8, horizon + 1)
    replay_world_model(alg, batch)
    seen = record_inputs(alg.student)
    out = alg.update_student_world_model({k: v[:, :horizon] for k, v in batch.items()})
    assert {"student_wm", "student_wm_rec", "student_wm_final_rec"} <= out.keys()
    assert len(seen) == horizon
    state, goal = alg.split_student(batch["obs.student"])
    clean = state - batch["obs.student_noise"]
    torch.testing.assert_close(seen[0][0], state[:, 0])
    for t, (obs_state, obs_goal) in enumerate(seen):
        torch.testing.assert_close(obs_goal, goal[:, t])
        if t == 0:
            continue
        torch.testing.assert_close(obs_state[:, -STUDENT_FRAME_DIM:], clean[:, t, -STUDENT_FRAME_DIM:],
                                   atol=1e-4, rtol=1e-4)


def test_student_world_model_loss_moves_only_the_student(make_env):
    """Eq. 3 for the student: its tracking loss reaches it through the frozen world model
    (gradients at every action fed to W); the world model, teacher and codebook stay as they are."""
    runner = _student_wm_runner(make_env)
    alg = runner.alg
    alg.set_stage("distill")
    batch = runner.buffer.sample(8, alg.a["teacher_horizon"])
    action_grads = spy_action_grads(alg)
    before = {m: snapshot(getattr(alg, m)) for m in ("world_model", "teacher", "student")}
    codebook = alg.codebook.codebook.clone()
    out = alg.update_student_world_model(batch)
    assert out["student_wm_rec"] > 0
    assert len(action_grads) == alg.a["teacher_horizon"] and all(g > 0 for g in action_grads)
    moved = changed(before["student"], alg.student)
    for name in ("emb_s.0.weight", "emb_g.0.weight", "encoder.0.weight", "decoder.0.weight", "mean_head.weight"):
        assert name in moved, name
    assert not changed(before["world_model"], alg.world_model) and not changed(before["teacher"], alg.teacher)
    assert torch.equal(codebook, alg.codebook.codebook)
    assert all(p.grad is None for p in alg.world_model.parameters())
    # the runner takes these updates beside Eq. 4's from the Warm-up stage on
    assert {"student", "student_wm"} <= runner.update("warmup").keys()
    assert "student_wm" not in runner.update("pretrain")
    with pytest.raises(ConfigError, match="num_student_wm_updates"):
        validate_config(deep_merge(default_config(), {"algorithm": {"num_student_wm_updates": -1}}))


def test_world_model_after_ms2_trains_on_the_student_stages_records(make_env):
    """`algorithm.world_model_after_ms2`: the post-training stage's update moves the world model
    (Eq. 2 on the buffer) beside the student; the teacher and codebook stay frozen."""
    runner = _student_wm_runner(make_env, world_model_after_ms2=True)
    alg = runner.alg
    alg.set_stage("post")
    before = {m: snapshot(getattr(alg, m)) for m in ("world_model", "teacher", "student")}
    codebook = alg.codebook.codebook.clone()
    out = runner.update("post")
    assert {"world_model", "student", "student_wm"} <= out.keys() and "teacher" not in out
    assert changed(before["world_model"], alg.world_model) and changed(before["student"], alg.student)
    assert not changed(before["teacher"], alg.teacher) and torch.equal(codebook, alg.codebook.codebook)
    with pytest.raises(ConfigError, match="world_model_after_ms2"):
        validate_config(deep_merge(default_config(), {"algorithm": {"world_model_after_ms2": 1}}))


def test_compiled_updates_match_eager(filled_runner):
    """algorithm.compile (torch.compile of the world-model step, the teacher's features and
    the state L1) computes the same losses and gradients as eager code (the optimizer steps
    are left out: Adam's first step is about lr * sign(g), which float noise can flip)."""
    cfg = copy.deepcopy(filled_runner.cfg)
    buf = filled_runner.buffer
    torch.manual_seed(3)
    wm_batch, t_batch = buf.sample(8, 5), buf.sample(8, 4)
    results = {}
    for compiled in (False, True):
        cfg["algorithm"]["compile"] = compiled
        alg = MuGen(filled_runner.alg.teacher_dims, filled_runner.alg.student_dims, 23, cfg)
        alg.load_state_dict(filled_runner.alg.state_dict())
        for opt in alg.optimizers.values():
            opt.step = lambda *a, **k: None  # keep the weights: compare the gradients
        torch.manual_seed(5)  # the same action noise in both
        losses = alg.update_world_model(wm_batch)
        wm_grads = [p.grad.clone() for p in alg.world_model.parameters()]
        losses.update(alg.update_teacher(t_batch))
        t_grads = [p.grad.clone() for p in alg.teacher.parameters() if p.grad is not None]
        results[compiled] = losses, wm_grads, t_grads
    (eager, wm_e, t_e), (comp, wm_c, t_c) = results[False], results[True]
    for k in ("world_model", "wm_error_h1", "teacher", "teacher_rec", "teacher_latent", "teacher_smooth"):
        assert float(comp[k]) == pytest.approx(float(eager[k]), rel=1e-4, abs=1e-6), k
    assert len(wm_e) == len(wm_c) and len(t_e) == len(t_c) > 0
    for a, b in zip(wm_e + t_e, wm_c + t_c):
        assert torch.allclose(a, b, rtol=1e-3, atol=1e-6 * a.abs().max().item() + 1e-9)


# ------------------------------------------------------------------ hidden teacher inputs
def test_teacher_hidden_segments_do_not_reach_the_teacher():
    from mugen_gym.observation_layout import TEACHER_FRAME, slices

    torch.manual_seed(0)
    def config(hidden):
        policy = {**tiny_train_config()["policy"], "teacher_hidden": hidden}
        return validate_config(deep_merge(default_config(), tiny_train_config(policy=policy)))

    cfg = config(["body_lin_vel"])
    frames = 2  # #HT = 1: the mask covers every history frame
    alg = MuGen((frames * TEACHER_FRAME_DIM, TEACHER_FRAME_DIM), (6 * STUDENT_FRAME_DIM, STUDENT_GOAL_DIM), 23, cfg)
    state, goal = torch.randn(3, frames * TEACHER_FRAME_DIM), torch.randn(3, TEACHER_FRAME_DIM)
    lo, hi = slices(TEACHER_FRAME)["body_lin_vel"]
    for f in range(frames):
        other = state.clone()
        other[:, f * TEACHER_FRAME_DIM + lo:f * TEACHER_FRAME_DIM + hi] += 5.0
        assert torch.equal(alg.teacher(other, goal).mean, alg.teacher(state, goal).mean)
        seen = state.clone()
        seen[:, f * TEACHER_FRAME_DIM + hi] += 5.0  # the next segment (body_ang_vel) is seen
        assert not torch.allclose(alg.teacher(seen, goal).mean, alg.teacher(state, goal).mean)
    # the goal keeps its velocities, the student and the checkpoint format are untouched
    moved = goal.clone()
    moved[:, lo:hi] += 5.0
    assert not torch.allclose(alg.teacher(state, moved).mean, alg.teacher(state, goal).mean)
    assert alg.student.state_mask is None and "state_mask" not in alg.teacher.state_dict()
    assert tiny_alg().teacher.state_mask is None  # the paper's default: the teacher sees everything
    with pytest.raises(ConfigError, match=r"policy.teacher_hidden: unknown segment\(s\) 'root_speed'.*body_lin_vel"):
        config(["root_speed"])


def test_teacher_decoder_hidden_segments_reach_the_action_only_through_the_code():
    from mugen_gym.observation_layout import TEACHER_FRAME, slices

    torch.manual_seed(0)
    def config(hidden):
        policy = {**tiny_train_config()["policy"], "teacher_decoder_hidden": hidden}
        return validate_config(deep_merge(default_config(), tiny_train_config(policy=policy)))

    alg = MuGen((TEACHER_FRAME_DIM, TEACHER_FRAME_DIM), (6 * STUDENT_FRAME_DIM, STUDENT_GOAL_DIM), 23,
                config(["body_lin_vel", "root_height"]))
    state, goal = torch.randn(3, TEACHER_FRAME_DIM), torch.randn(3, TEACHER_FRAME_DIM)
    where = slices(TEACHER_FRAME)
    lo, hi = where["body_lin_vel"]
    moved = state.clone()
    moved[:, lo:hi] += 5.0
    moved[:, slice(*where["root_height"])] += 1.0
    for net in (alg.teacher, alg.teacher_average):
        out = net(state, goal)
        # the decoder gives the same action for the same code: the hidden features do not reach it
        assert torch.equal(net.decode(moved, out.zq)[0], net.decode(state, out.zq)[0])
        assert torch.equal(net.decode(state, out.zq)[0], out.mean)
        # the encoder sees them: its output (and so, in general, the code) moves
        assert not torch.allclose(net(moved, goal).z, out.z)
        seen = state.clone()
        seen[:, hi] += 5.0  # the next segment (body_ang_vel) reaches the decoder
        assert not torch.allclose(net.decode(seen, out.zq)[0], out.mean)
    assert alg.student.decoder_state_mask is None and "decoder_state_mask" not in alg.teacher.state_dict()
    assert tiny_alg().teacher.decoder_state_mask is None  # the paper's default
    with pytest.raises(ConfigError, match=r"policy.teacher_decoder_hidden: unknown segment\(s\) 'speed'"):
        config(["speed"])


def test_student_update_takes_stored_teacher_targets(filled_runner):
    """Eq. 4 with the frozen teacher's targets stored with the records (distill / post) is the
    update that recomputes them: the same losses and the same student after the step."""
    alg = filled_runner.alg
    batch = filled_runner.buffer.sample(8, 4, ["obs.teacher", "obs.student"])
    start = copy.deepcopy(alg.state_dict())
    recomputed = alg.update_student(batch)
    after = copy.deepcopy(alg.student.state_dict())
    alg.load_state_dict(copy.deepcopy(start))
    targets = alg.teacher_targets(batch["obs.teacher"])
    assert set(targets) == {"target.mean", "target.z", "target.indices"} and targets["target.mean"].shape == (8, 4, 23)
    stored = alg.update_student({**batch, **targets})
    for k in recomputed:
        torch.testing.assert_close(stored[k], recomputed[k])
    for k, v in alg.student.state_dict().items():
        torch.testing.assert_close(v, after[k])
    alg.load_state_dict(copy.deepcopy(start))
    prior_stored = alg.update_prior({**batch, **targets})
    alg.load_state_dict(copy.deepcopy(start))
    torch.testing.assert_close(prior_stored["prior"], alg.update_prior(batch)["prior"])
