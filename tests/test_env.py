"""`MuGenG1Tracking-v0`: Gymnasium contract, episodes, randomization, blow-ups, rsl-rl."""

import copy

import gymnasium as gym
import numpy as np
import pytest
import torch
from conftest import assert_model_holds_the_draws
from gymnasium.utils.env_checker import check_env

import mugen_gym  # noqa: F401  (registers the env)
from mugen_gym.env import EnvConfig, MuGenG1TrackingVecEnv
from mugen_gym.observation_layout import STUDENT_FRAME_DIM, STUDENT_GOAL_DIM, TEACHER_FRAME_DIM
from mugen_gym.observations import student_state
from mugen_gym.randomization import RandomizationConfig


def quiet_cfg(**kw) -> EnvConfig:
    cfg = EnvConfig(randomization=RandomizationConfig.off(), **kw)
    cfg.reset_noise.scale = 0.0
    return cfg


def test_single_env_passes_gymnasium_checker(tiny_library):
    env = gym.make("MuGenG1Tracking-v0", motion_lib=tiny_library)
    check_env(env.unwrapped, skip_render_check=True)
    obs, _ = env.reset(seed=0)
    assert obs["teacher"].shape == (2 * TEACHER_FRAME_DIM,)
    assert obs["student"].shape == (6 * STUDENT_FRAME_DIM + STUDENT_GOAL_DIM,)
    env.close()


def test_make_vec_gives_one_batched_env(tiny_library):
    env = gym.make_vec("MuGenG1Tracking-v0", num_envs=8, motion_lib=tiny_library)
    assert isinstance(env.unwrapped, MuGenG1TrackingVecEnv) and env.num_envs == 8
    obs, _ = env.reset(seed=1)
    assert obs["student"].shape == (8, 367) and obs["teacher"].shape == (8, 722)
    obs, rew, term, trunc, info = env.step(np.zeros((8, 23), np.float32))
    assert rew.shape == (8,) and info["mjre"].shape == (8,) and np.isfinite(rew).all()
    env.close()


def test_reset_puts_the_robot_on_its_reference(robot, tiny_library):
    env = MuGenG1TrackingVecEnv(4, motion_lib=tiny_library, cfg=quiet_cfg())
    env.reset(seed=0)
    ref = env._reference(env.ref_frame)
    state = env.sim_state()
    assert torch.allclose(state["pos"], ref.body.pos, atol=1e-5)
    assert torch.allclose(state["joint_pos"], ref.joint_pos, atol=1e-6)
    # the teacher's goal is the next reference frame, seen from the robot: it moved forward by v dt
    goal = env.reference_goal()
    assert torch.all(goal.body.pos[:, 0, 0] - ref.body.pos[:, 0, 0] >= -1e-6)
    env.close()


def test_reset_options_start_named_clips_at_given_frames(robot, tiny_library):
    env = MuGenG1TrackingVecEnv(3, motion_lib=tiny_library, cfg=quiet_cfg())
    env.reset(seed=0, options={"clip": ["glide", "stand", "glide"], "frame": [0, 10, 120]})
    assert env.ref_frame.tolist() == [0, 10, 120]
    # the robot stands on those frames: glide moves forward at 0.3 m/s, 30 fps
    x = env.sim_state()["pos"][:, 0, 0]
    assert float(x[2] - x[0]) == pytest.approx(0.3 * 120 / 30, abs=1e-4)
    env.reset(seed=0, options={"clip": "glide", "frame": 5})
    assert env.ref_frame.tolist() == [5, 5, 5]
    with pytest.raises(ValueError, match=r"frame 299 of clip 'stand', expected 0\.\.298"):
        env.reset(seed=0, options={"clip": "stand", "frame": 299})
    with pytest.raises(ValueError, match=r"options\['frame'\]: \(2,\) frames for 3 envs"):
        env.reset(seed=0, options={"clip": "glide", "frame": [1, 2]})
    with pytest.raises(ValueError, match=r"options\['frame'\] needs options\['clip'\]"):
        env.reset(seed=0, options={"frame": 3})
    env.close()


def test_fall_terminates_and_resets(tiny_library):
    env = MuGenG1TrackingVecEnv(3, motion_lib=tiny_library, cfg=quiet_cfg())
    env.reset(seed=0)
    env.sim.qpos[1, 2] = 0.12  # pelvis (a non-foot link) below h_0 = 0.2 m
    env._refresh_state()
    _, _, term, trunc, info = env.step_tensors(torch.zeros(3, 23))
    assert term.tolist() == [False, True, False] and not trunc.any()
    assert info["log"]["Episode/survival"] == 0.0
    assert info["log"]["Episode/falls_at_start"] == 1.0  # it fell on its first step
    assert env.episode_length.tolist() == [1, 0, 1]
    for _ in range(12):  # a fall after 12 more steps is not one at the start
        env.step_tensors(torch.zeros(3, 23))
    env.sim.qpos[0, 2] = 0.12
    env._refresh_state()
    _, _, term, _, info = env.step_tensors(torch.zeros(3, 23))
    assert term.tolist() == [True, False, False] and info["log"]["Episode/falls_at_start"] == 0.0
    env.close()


def test_deviation_termination_ends_only_lost_envs(tiny_library):
    """BeyondMimic's termination tests: anchor height error > 0.25 m or projected-gravity z
    difference > 0.8 terminate when switched on; off (the paper's default) they don't."""
    for on in (False, True):
        cfg = quiet_cfg()
        if on:
            cfg.deviation.anchor_height, cfg.deviation.gravity_z = 0.25, 0.8
        env = MuGenG1TrackingVecEnv(3, motion_lib=tiny_library, cfg=cfg)
        env.reset(seed=0)
        env.sim.qpos[0, 2] += 0.4  # 0.4 m above the reference, nothing near the ground
        env.sim.qpos[2, 3:7] = torch.tensor([np.cos(np.pi / 4), 0.0, np.sin(np.pi / 4), 0.0])  # pitched 90 degrees
        env._refresh_state()
        _, _, term, _, info = env.step_tensors(torch.zeros(3, 23))
        assert info["errors"]["anchor_height"][0] > 0.25 and info["errors"]["anchor_gravity_z"][2] > 0.8
        assert term.tolist() == ([True, False, True] if on else [False, False, False])
        if on:
            assert info["log"]["Episode/deviation_terminations"] == 1.0
        env.close()


def test_simulator_blow_up_resets_only_that_env(tiny_library):
    env = MuGenG1TrackingVecEnv(3, motion_lib=tiny_library, cfg=quiet_cfg())
    env.reset(seed=0)
    env.step_tensors(torch.zeros(3, 23))
    env.sim.state[2, 10] = np.nan  # a diverged simulation
    obs, rew, term, trunc, info = env.step_tensors(torch.zeros(3, 23))
    assert info["sim_reset"].tolist() == [False, False, True]
    assert trunc[2] and not term.any() and rew[2] == 0.0
    assert info["log"]["Episode/sim_resets"] == 1.0
    assert env.episode_length.tolist() == [2, 2, 0]
    assert all(torch.isfinite(v).all() for v in obs.values())
    assert np.isfinite(env.sim.state).all()
    env.close()


def test_episode_truncates_at_T(tiny_library):
    env = MuGenG1TrackingVecEnv(2, motion_lib=tiny_library, cfg=quiet_cfg(max_episode_length=5))
    env.reset(seed=0)
    for _ in range(4):
        _, _, term, trunc, _ = env.step_tensors(torch.zeros(2, 23))
        assert not trunc.any()
    _, _, term, trunc, info = env.step_tensors(torch.zeros(2, 23))
    assert (trunc | term).all()
    env.close()


def test_new_segment_starts_where_the_robot_stands(tiny_library):
    env = MuGenG1TrackingVecEnv(2, motion_lib=tiny_library, cfg=quiet_cfg(segment_length=4))
    env.reset(seed=3)
    for _ in range(4):
        env.step_tensors(torch.zeros(2, 23))
    # a new segment was drawn at step 4 and placed under the robot
    ref = env._reference(env.ref_frame)
    root = torch.as_tensor(env.sim.qpos[:, :2], dtype=torch.float32)
    assert torch.allclose(ref.body.pos[:, 0, :2], root, atol=1e-4)
    clip_end = tiny_library.clip_length[env.ref_clip] - 1
    assert (env.segment_end - env.ref_frame == 4).all() or (env.segment_end == clip_end).any()
    env.close()


def test_domain_randomization_follows_the_paper_ranges(tiny_library):
    env = MuGenG1TrackingVecEnv(16, motion_lib=tiny_library)
    env.reset(seed=0)
    p = env.randomizer.params
    assert ((0.6 <= p["friction"]) & (p["friction"] <= 1.0)).all() and p["friction"].std() > 0
    assert ((-2 <= p["torso_payload"]) & (p["torso_payload"] <= 2)).all()
    assert ((0.9 <= p["kp_scale"]) & (p["kp_scale"] <= 1.1)).all()
    assert_model_holds_the_draws(env, 5)
    noise = env.randomizer.noise((1000, 23), None, "cpu")
    assert noise["joint_vel"].abs().max() <= 0.5 and noise["joint_vel"].abs().max() > 0.4
    env.close()
    off = MuGenG1TrackingVecEnv(4, motion_lib=tiny_library, cfg=quiet_cfg())
    off.reset(seed=0)
    assert (off.randomizer.params["kp_scale"] == 1).all()
    for field in ("body_mass", "actuator_gainprm", "actuator_biasprm", "geom_friction"):  # exactly the base model
        assert np.array_equal(off.sim.model_field(field, 2), getattr(off.sim.base_model, field)), field
    off.close()


def test_noise_reaches_only_the_student(tiny_library):
    cfg = EnvConfig()
    cfg.reset_noise.scale = 0.0
    env = MuGenG1TrackingVecEnv(2, motion_lib=tiny_library, cfg=cfg)
    env.reset(seed=0)
    clean = copy.deepcopy(env.sim.state)
    o1 = env.observations()
    env._push_history(env._draw_student_noise(), reset=torch.tensor([True, True]))  # new noise, same state
    o2 = env.observations()
    assert np.array_equal(clean, env.sim.state)
    assert torch.allclose(o1["teacher"], o2["teacher"]) and not torch.allclose(o1["student"], o2["student"])
    env.close()


def test_student_noise_is_what_the_student_obs_holds(tiny_library):
    env = MuGenG1TrackingVecEnv(3, motion_lib=tiny_library)
    env.reset(seed=0)
    for _ in range(4):  # histories hold frames of different steps, some after resets
        env.step(np.zeros((3, 23), dtype=np.float32))
    state = env.observations()["student"][:, :6 * STUDENT_FRAME_DIM]
    noise = env.student_noise()
    assert noise.shape == state.shape and noise.abs().max() > 0
    s = env.sim_state()
    clean = student_state(s["joint_pos"], s["joint_vel"], s["quat"][:, 0], s["ang_vel"][:, 0], env.default_joint_pos)
    assert torch.allclose(state[:, -STUDENT_FRAME_DIM:] - noise[:, -STUDENT_FRAME_DIM:], clean, atol=1e-5)
    frames = noise.unflatten(-1, (6, STUDENT_FRAME_DIM))
    assert frames[..., 6:29].abs().max() <= 0.05 and frames[..., 29:].abs().max() <= 0.5  # Tab. domain
    env.close()


def test_rsl_rl_ppo_runs_on_the_adapter(tiny_library, tmp_path):
    from rsl_rl.runners import OnPolicyRunner

    from mugen_gym.rsl_rl_env import RslRlVecEnv

    env = RslRlVecEnv(MuGenG1TrackingVecEnv(4, motion_lib=tiny_library))
    cfg = {
        "num_steps_per_env": 8, "save_interval": 50, "obs_groups": {"actor": ["student"], "critic": ["teacher"]},
        "algorithm": {"class_name": "PPO", "num_learning_epochs": 1, "num_mini_batches": 2},
        "actor": {"class_name": "MLPModel", "hidden_dims": [32, 32],
                  "distribution_cfg": {"class_name": "GaussianDistribution", "init_std": 1.0}},
        "critic": {"class_name": "MLPModel", "hidden_dims": [32, 32]},
    }
    runner = OnPolicyRunner(env, cfg, log_dir=None, device="cpu")
    runner.learn(2)
    assert runner.current_learning_iteration == 1
    policy = runner.get_inference_policy()
    assert policy(env.get_observations()).shape == (4, 23)
    env.close()


def test_rgb_array_shows_robot_and_ghost(tiny_library):
    env = MuGenG1TrackingVecEnv(1, motion_lib=tiny_library, render_mode="rgb_array")
    env.reset(seed=0)
    try:
        frame = env.render()
    except Exception as err:  # no OpenGL on this machine (e.g. no libEGL)
        pytest.skip(f"offscreen OpenGL unavailable: {err}")
    finally:
        env.close()
    assert frame.shape == (480, 640, 3) and frame.dtype == np.uint8
    ghost = (frame[..., 2].astype(int) - frame[..., 0] > 60).sum()  # the blue-ish ghost is visible
    assert ghost > 500


def test_env_config_from_dict():
    cfg = EnvConfig.from_dict({"segment_length": None, "randomization": {"friction": {"enabled": False}}})
    assert cfg.segment_length is None and not cfg.randomization.friction.enabled and cfg.randomization.kp_scale.enabled
    with pytest.raises(KeyError, match="EnvConfig.randomization has no field 'fricton'"):
        EnvConfig.from_dict({"randomization": {"fricton": 1}})


def test_env_steps_inside_and_outside_inference_mode(tiny_library):
    """rsl-rl collects under torch.inference_mode(); resets and steps outside it must still work."""
    env = MuGenG1TrackingVecEnv(4, motion_lib=tiny_library, cfg=quiet_cfg(max_episode_length=3))
    env.reset(seed=0)
    actions = torch.zeros(4, 23)
    with torch.inference_mode():
        for _ in range(3):  # the third step ends every episode and resets inside inference mode
            env.step_tensors(actions)
    env.reset(seed=1)
    for _ in range(3):
        env.step_tensors(actions)
    actions[:] = 1.0
    assert not torch.equal(env.last_action, actions)  # a copy, not the caller's tensor
    env.close()


def test_compiled_step_matches_eager(tiny_library):
    """EnvConfig.compile hands the per-step tensor work to torch.compile: same numbers."""
    envs = [MuGenG1TrackingVecEnv(3, motion_lib=tiny_library, cfg={"compile": c, "max_episode_length": 4})
            for c in (False, True)]
    outs = []
    for env in envs:
        with torch.inference_mode():  # as the trainer drives it
            env.reset(seed=5)
            steps = [env.step_tensors(torch.full((3, 23), 0.1 * k)) for k in range(6)]  # crosses a reset
        outs.append(steps)
        env.close()
    for (o1, r1, te1, tr1, _), (o2, r2, te2, tr2, _) in zip(*outs):
        assert torch.allclose(o1["teacher"], o2["teacher"], atol=1e-4)
        assert torch.allclose(o1["student"], o2["student"], atol=1e-4)
        assert torch.allclose(r1, r2, atol=1e-4) and torch.equal(te1, te2) and torch.equal(tr1, tr2)


def _check_vector_obs(env, obs):
    """What Gymnasium's vector API promises of an observation batch."""
    assert env.observation_space.contains(obs)
    assert all(v.dtype == np.float32 and v.shape[0] == env.num_envs for v in obs.values())


def _assert_gymnasium_info(info, n):
    """Numpy only (no torch tensors, nested dicts too) and a ``_key`` mask beside every key."""
    for k, v in info.items():
        if k.startswith("_"):
            assert isinstance(v, np.ndarray) and v.dtype == np.bool_ and v.shape == (n,), k
            continue
        assert f"_{k}" in info, f"no mask _{k}"
        if isinstance(v, dict):
            _assert_gymnasium_info(v, n)
        else:
            assert isinstance(v, np.ndarray) and not isinstance(v, torch.Tensor), (k, type(v))


def test_vector_env_contract_and_seed_determinism(tiny_library):
    env = gym.make_vec("MuGenG1Tracking-v0", num_envs=4, motion_lib=tiny_library)
    assert env.metadata["autoreset_mode"] == gym.vector.AutoresetMode.SAME_STEP
    first, _ = env.reset(seed=7)
    _check_vector_obs(env, first)
    actions = np.random.default_rng(0).uniform(-0.3, 0.3, (4, 23)).astype(np.float32)
    obs, rew, term, trunc, info = env.step(actions)
    _check_vector_obs(env, obs)
    assert rew.dtype == np.float32 and term.dtype == np.bool_ and trunc.dtype == np.bool_
    _assert_gymnasium_info(info, 4)
    again, _ = env.reset(seed=7)
    assert all(np.array_equal(first[k], again[k]) for k in first)  # same seed, same start
    obs2, rew2, *_ = env.step(actions)
    assert np.array_equal(rew, rew2) and all(np.array_equal(obs[k], obs2[k]) for k in obs)
    env.close()


def _fall_in_env_1(env):
    env.reset(seed=0)
    env.sim.qpos[1, 2] = 0.12  # pelvis below h_0: env 1 terminates in the next step
    env._refresh_state()
    return env.step(np.zeros((3, 23), np.float32))


def test_same_step_autoreset_returns_final_obs(tiny_library):
    """Gymnasium's SAME_STEP: the ended env's last observation is in info["final_obs"], the
    returned one is its new episode's first; the same last observation an env without
    autoreset returns."""
    env = MuGenG1TrackingVecEnv(3, motion_lib=tiny_library, cfg=quiet_cfg())
    obs, _, term, _, info = _fall_in_env_1(env)
    held = MuGenG1TrackingVecEnv(3, motion_lib=tiny_library, cfg=quiet_cfg(), autoreset=False)
    last, *_ = _fall_in_env_1(held)
    assert term.tolist() == [False, True, False]
    assert info["_final_obs"].tolist() == [False, True, False] and info["_final_info"].tolist() == [False, True, False]
    assert info["final_obs"][0] is None and info["final_obs"][2] is None
    final = info["final_obs"][1]
    for k in ("teacher", "student"):
        np.testing.assert_array_equal(final[k], last[k][1])  # the fallen state, before the reset
        assert not np.allclose(obs[k][1], last[k][1])  # the returned row is the reset one
        np.testing.assert_array_equal(obs[k][[0, 2]], last[k][[0, 2]])
    assert info["final_info"]["_mjre"].tolist() == [False, True, False]
    assert info["final_info"]["mjre"][1] == info["mjre"][1]
    _assert_gymnasium_info(info, 3)
    # the torch API and rsl-rl's adapter carry the same final observations
    from mugen_gym.rsl_rl_env import RslRlVecEnv

    adapter = RslRlVecEnv(MuGenG1TrackingVecEnv(3, motion_lib=tiny_library, cfg=quiet_cfg()))
    adapter.reset(seed=0)
    adapter.env.sim.qpos[1, 2] = 0.12
    adapter.env._refresh_state()
    _, _, dones, extras = adapter.step(torch.zeros(3, 23))
    assert dones.tolist() == [False, True, False]
    assert torch.equal(extras["final_obs"]["teacher"][1], torch.as_tensor(last["teacher"][1]))
    _, _, dones, extras = adapter.step(torch.zeros(3, 23))
    assert not dones.any() and "final_obs" not in extras
    for e in (env, held, adapter):
        e.close()


def test_single_env_needs_reset_after_the_episode_ends(tiny_library):
    env = gym.make("MuGenG1Tracking-v0", motion_lib=tiny_library, cfg=quiet_cfg())
    with pytest.raises(gym.error.ResetNeeded):
        env.step(np.zeros(23, np.float32))
    env.reset(seed=0)
    vec = env.unwrapped.vec
    vec.sim.qpos[0, 2] = 0.12
    vec._refresh_state()
    _, _, terminated, _, info = env.step(np.zeros(23, np.float32))
    assert terminated and "final_obs" not in info and not any(k.startswith("_") for k in info)
    with pytest.raises(gym.error.ResetNeeded):
        env.step(np.zeros(23, np.float32))
    env.reset(seed=1)
    env.step(np.zeros(23, np.float32))
    env.close()


def test_fall_rule_follows_the_reference_near_the_ground():
    """A link is down below min(h_0, reference height - margin): the paper's h_0 where the
    reference keeps it high, the reference's own height (less 0.1 m) where it dips lower."""
    from mugen_gym.kinematics import BodyState
    from mugen_gym.termination import fallen

    def body(z):
        pos = torch.zeros(len(z), 2, 3)
        pos[:, 1, 2] = torch.tensor(z)
        return BodyState(pos, torch.zeros(len(z), 2, 4), torch.zeros(len(z), 2, 3), torch.zeros(len(z), 2, 3))

    non_foot = torch.tensor([1])
    robot = body([0.15, 0.15, 0.19, 0.14, 0.04, 0.21])
    ref = body([0.5, 0.15, 0.3, 0.25, 0.15, 0.5])
    # h_0 (ref 0.3 m and up); the reference less 0.1 m below that: 0.15 for 0.25, 0.05 for 0.15
    assert fallen(robot, ref, non_foot, 0.2, 0.1).tolist() == [True, False, True, True, True, False]


@pytest.mark.shared
def test_a_perfect_tracker_never_falls_on_lafan1(shared_dir, robot):
    """Replaying every LAFAN1 clip of ../shared kinematically (the robot exactly on its
    reference) reports no fall on any frame; the paper's plain h_0 rule would (knees of the
    references go below 0.2 m)."""
    from mugen_gym.motion.csv_io import load_lafan1_csv
    from mugen_gym.motion.library import MotionLibrary
    from mugen_gym.termination import fallen

    non_foot = torch.as_tensor(robot.non_foot_body_idx)
    plain_rule_falls = 0
    for csv in sorted((shared_dir / "motions" / "lafan1_g1").glob("*.csv")):
        lib = MotionLibrary.from_clips([load_lafan1_csv(str(csv))], robot)
        ref = lib.frames(torch.arange(int(lib.clip_length[0])))
        assert not fallen(ref.body, ref.body, non_foot, 0.2, 0.1).any(), csv.name
        plain_rule_falls += int((ref.body.pos[:, non_foot, 2] < 0.2).any(-1).sum())
    assert plain_rule_falls > 1000  # 2707 frames of the locomotion set, by the count
