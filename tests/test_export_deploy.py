"""mugen-export (ONNX parity, metadata) and the sim2sim deployment loop (mugen-deploy)."""

import json
import subprocess
import sys

import numpy as np
import pytest
import torch
from evalkit import tiny_checkpoint, tiny_library_file, tiny_onnx, tiny_skill_checkpoint, tiny_skill_onnx

from mugen_gym.deploy.reference import Reference, load_reference, reference_from_library
from mugen_gym.deploy.sim2sim import DeployConfig, DeployError, OnnxPolicy, Sim2Sim
from mugen_gym.motion.library import MotionLibrary
from mugen_gym.robot import JOINT_NAMES
from mugen_rl.checkpoints import load_policy
from mugen_rl.export import sidecar_path
from runners.deploy import main as deploy_main
from runners.export import main as export_main

ort = pytest.importorskip("onnxruntime")


@pytest.fixture(scope="module")
def onnx_file(root):
    return tiny_onnx(root)


@pytest.fixture(scope="module")
def reference(root):
    return reference_from_library(MotionLibrary.load(tiny_library_file(root)), "glide")


def _parity(ckpt, onnx_path, hs, frame_dim=52, goal_dim=55):
    policy = load_policy(str(ckpt))
    session = ort.InferenceSession(str(onnx_path))
    gen = np.random.default_rng(0)
    for b in (1, 7):
        frame, goal = (gen.normal(size=(b, n)).astype(np.float32) for n in (frame_dim, goal_dim))
        history = gen.normal(size=(b, hs, frame_dim)).astype(np.float32)
        out = dict(zip([o.name for o in session.get_outputs()],
                       session.run(None, {"frame": frame, "goal": goal, "history": history})))
        obs = torch.cat([torch.from_numpy(history).flatten(1), torch.from_numpy(frame), torch.from_numpy(goal)], -1)
        action, codes = policy.act({"student": obs})  # PyTorch, as the env drives it
        assert out["action"].shape == (b, 23)
        same = np.ones(b, dtype=bool)
        if codes is not None:  # a code may differ only where two codes are equally near (float32 rounding)
            same = out["code"] == codes.numpy()
            z = policy.policy(obs[:, :policy.state_dim], obs[:, policy.state_dim:]).z
            d_onnx, d_torch = ((z - policy.codebook.lookup(torch.as_tensor(k))).square().sum(-1)
                               for k in (out["code"], codes))
            gap = (d_onnx - d_torch).abs()
            assert (gap[torch.from_numpy(~same)] < 1e-4).all(), gap
            assert same.sum() >= b // 2
        np.testing.assert_allclose(out["action"][same], action.numpy()[same], atol=1e-5, rtol=0)
        np.testing.assert_array_equal(out["next_history"], np.concatenate([history, frame[:, None]], 1)[:, 1:])


# ---------------------------------------------------------------------- export
def test_onnx_matches_pytorch(root, onnx_file):
    _parity(tiny_checkpoint(root), onnx_file, 5)


def test_onnx_without_history_or_codebook(root):
    _parity(tiny_checkpoint(root, "mlp", 0), tiny_onnx(root, "mlp", 0), 0)


def test_onnx_of_a_student_with_a_state_estimator(root):
    _parity(tiny_checkpoint(root, estimator=True), tiny_onnx(root, estimator=True), 5)


def test_onnx_of_a_student_that_sees_its_last_action(root, reference, tmp_path):
    """`env.student_last_action`: the frame input is 52 + 23 wide, named in the metadata, and the
    deploy loop appends the clipped action it sent last (zero before the policy's first step)."""
    onnx_path = tiny_onnx(root, last_action=True)
    _parity(tiny_checkpoint(root, last_action=True), onnx_path, 5, frame_dim=75)
    policy = OnnxPolicy(str(onnx_path))
    assert policy.frame_dim == 75 and policy.last_action_in_frame
    assert policy.meta["observation"]["frame"]["last_action"] == [52, 75]
    assert policy.meta["inputs"]["history"] == ["B", 5, 75] and policy.meta["observation_names"][4] == "last_action"
    sim = Sim2Sim(policy, reference, cfg=DeployConfig(seconds=1))
    sent = []
    result = sim.run(on_tick=lambda s, tick, phase: sent.append((phase, s.last_action.copy(), s.observe())))
    assert np.isfinite(result.MJRE)
    track = [(a, f) for phase, a, f in sent if phase == "track"]
    assert all(not a.any() for phase, a, _ in sent if phase == "interpolate")
    assert track and all(np.array_equal(f[52:], a) for a, f in track)  # observed = sent
    assert any(a.any() for a, _ in track) and np.abs(track[-1][0]).max() <= policy.meta["action_clip"]
    import onnx  # a file whose frame layout is not the one the loop builds is refused

    model = onnx.load(str(onnx_path))
    for p in model.metadata_props:
        if p.key == "observation":
            obs = json.loads(p.value)
            obs["frame"]["last_action"] = [53, 76]
            p.value = json.dumps(obs)
    onnx.save(model, str(tmp_path / "moved.onnx"))
    with pytest.raises(DeployError, match="not the one this loop builds"):
        OnnxPolicy(str(tmp_path / "moved.onnx"))


def test_onnx_of_a_student_that_sees_later_reference_frames(root, reference, tmp_path):
    """`env.student_goal_lookahead` [2, 5]: the goal input holds three frames (165), their
    segments and ks in the metadata; the deploy loop feeds `Reference.goal` with those ks and
    refuses a file whose goal layout is not the one it builds."""
    onnx_path = tiny_onnx(root, lookahead=(2, 5))
    _parity(tiny_checkpoint(root, lookahead=(2, 5)), onnx_path, 5, goal_dim=165)
    policy = OnnxPolicy(str(onnx_path))
    assert policy.goal_lookahead == (2, 5) and policy.meta["inputs"]["goal"] == ["B", 165]
    assert policy.meta["observation"]["goal"]["ref_projected_gravity_plus5"] == [162, 165]
    fed = []  # the goals the loop gives the policy (through Sim2Sim._act)
    sim = Sim2Sim(policy, reference, cfg=DeployConfig(seconds=1))
    act = sim._act
    sim._act = lambda frame, target, history, tick: (fed.append(target), act(frame, target, history, tick))[1]
    assert np.isfinite(sim.run().MJRE)
    assert fed and all(t.shape == (165,) for t in fed)
    np.testing.assert_allclose(fed[-1], reference.goal(len(fed), policy.default_joint_pos, (2, 5)))
    import onnx

    model = onnx.load(str(onnx_path))
    for p in model.metadata_props:
        if p.key == "observation":
            obs = json.loads(p.value)
            obs["goal_lookahead"] = [2, 6]
            p.value = json.dumps(obs)
    onnx.save(model, str(tmp_path / "moved.onnx"))
    with pytest.raises(DeployError, match="goal layout .* is not the one this loop builds"):
        OnnxPolicy(str(tmp_path / "moved.onnx"))


def test_metadata_embedded_and_sidecar(onnx_file):
    raw = ort.InferenceSession(str(onnx_file)).get_modelmeta().custom_metadata_map
    meta = {k: json.loads(v) for k, v in raw.items()}
    assert meta == json.loads(open(sidecar_path(str(onnx_file))).read())
    assert meta["format"] == "mugen-onnx-policy-1" and meta["joint_names"] == list(JOINT_NAMES)
    assert meta["control_rate_hz"] == 30 and meta["history_length"] == 5
    for key in ("default_joint_pos", "action_scale", "kp", "kd", "effort_limit"):
        assert len(meta[key]) == 23, key
    obs = meta["observation"]
    assert obs["frame"]["projected_gravity"] == [0, 3] and obs["frame"]["joint_vel"] == [29, 52]
    assert obs["goal"]["ref_projected_gravity"] == [52, 55]
    assert obs["gravity_frame"].startswith("pelvis") and "code" in meta["outputs"]
    # the keys mjlab / BeyondMimic exports carry, with our values
    assert meta["joint_stiffness"] == meta["kp"] and meta["joint_damping"] == meta["kd"]
    assert meta["observation_names"][:4] == ["projected_gravity", "base_ang_vel", "joint_pos_rel", "joint_vel"]
    assert meta["observation_names"][-1] == "history" and len(meta["observation_names"]) == 10


def test_one_policy_format_for_exporter_deploy_and_env(onnx_file, tmp_path):
    """The format module's layout is the env's observation layout, the exporter writes every
    key it names, and the deploy side refuses a file that lacks one."""
    import onnx

    from mugen_gym import observation_layout as layout
    from mugen_gym.deploy import policy_format as fmt

    model = onnx.load(str(onnx_file))
    meta = {p.key: json.loads(p.value) for p in model.metadata_props}
    assert meta["observation"]["frame"] == layout.slices(layout.STUDENT_FRAME)  # the contract's layout, written
    assert meta["observation"]["goal"]["ref_projected_gravity"] == [52, 55]
    assert meta["observation_names"][:2] == ["projected_gravity", "base_ang_vel"]
    assert [i.name for i in model.graph.input] == list(fmt.INPUTS)
    assert [o.name for o in model.graph.output] == [*fmt.OUTPUTS, fmt.CODE_OUTPUT]
    keys = [p.key for p in model.metadata_props]
    assert set(fmt.METADATA_KEYS) <= set(keys)
    kept = [p for p in model.metadata_props if p.key != "kd"]
    del model.metadata_props[:]
    model.metadata_props.extend(kept)
    onnx.save(model, str(tmp_path / "no_kd.onnx"))
    with pytest.raises(DeployError, match="policy metadata without kd"):
        OnnxPolicy(str(tmp_path / "no_kd.onnx"))


def test_export_cli_errors(tmp_path, capsys):
    assert export_main(["--checkpoint", str(tmp_path / "none.pt"), "--out", str(tmp_path / "p.onnx")]) == 2
    assert capsys.readouterr().err.strip() == f"mugen-export: error: checkpoint not found: {tmp_path / 'none.pt'}"
    assert export_main(["--checkpoint", "x.pt", "--out", str(tmp_path / "p.txt")]) == 2
    assert "must name a .onnx file" in capsys.readouterr().err


# ---------------------------------------------------------------------- robot-side observations
def test_numpy_observations_match_the_env(root):
    from mugen_gym.env import EnvConfig, MuGenG1TrackingVecEnv
    from mugen_gym.randomization import RandomizationConfig

    lib = MotionLibrary.load(tiny_library_file(root))
    cfg = EnvConfig(segment_length=None, randomization=RandomizationConfig.off())
    env = MuGenG1TrackingVecEnv(num_envs=1, motion_lib=lib, cfg=cfg, autoreset=False)
    ref = reference_from_library(lib, "glide")
    sim = Sim2Sim(OnnxPolicy(str(tiny_onnx(root))), ref)
    try:
        with torch.inference_mode():
            env.reset(seed=0, options={"clip": "glide"})
            for _ in range(3):
                env.step_tensors(0.3 * torch.ones(1, 23))
            student = env.observations()["student"][0].numpy()
        sim.data.qpos[:], sim.data.qvel[:] = env.sim.qpos[0], env.sim.qvel[0]
        import mujoco

        mujoco.mj_forward(sim.model, sim.data)
        np.testing.assert_allclose(sim.observe(), student[5 * 52:6 * 52], atol=1e-5)
        goal = ref.goal(int(env.ref_frame[0]) + 1, np.asarray(env.robot.default_joint_pos))
        np.testing.assert_allclose(goal, student[6 * 52:], atol=1e-5)
    finally:
        env.close()


# ---------------------------------------------------------------------- sim2sim
def _check_run(result, reference, policy):
    n = len(result.interp_targets)
    assert n == 30  # 1 s at 30 Hz
    np.testing.assert_array_equal(result.interp_targets[-1], reference.joint_pos[0])  # ends at frame 0's joints
    np.testing.assert_allclose(np.diff(result.interp_targets, axis=0), np.tile(
        (reference.joint_pos[0] - policy.default_joint_pos) / n, (n - 1, 1)), atol=1e-12)  # linear from standing
    assert result.tracked_steps >= 1 and (30 + result.tracked_steps) * 16 >= 300  # a few hundred PD steps
    assert np.isfinite(result.MJRE) and np.isfinite(result.MVE) and result.SR in (0.0, 1.0)
    assert result.success == (result.fell_at_tick is None)


def test_sim2sim_on_our_model(onnx_file, reference):
    policy = OnnxPolicy(str(onnx_file))
    sim = Sim2Sim(policy, reference, cfg=DeployConfig(seconds=8))
    assert sim.cfg.pd_dt * sim.cfg.decimation == pytest.approx(1 / 30) and sim.model.opt.timestep == 1 / 480
    assert "servos replaced by torque motors" in sim.notes
    _check_run(sim.run(), reference, policy)


def test_sim2sim_on_unitree_official_model(shared_dir, onnx_file, reference):
    policy = OnnxPolicy(str(onnx_file))
    sim = Sim2Sim(policy, reference, str(shared_dir / "robots/unitree_g1/g1_23dof.xml"), DeployConfig(seconds=8))
    assert any("armature" in n for n in sim.notes) and sim.gyro_adr is not None  # its pelvis IMU gyro
    _check_run(sim.run(), reference, policy)


def test_deploy_side_needs_no_torch(onnx_file, reference, tmp_path):
    ref_file = tmp_path / "ref.npz"
    reference.save(ref_file)
    assert load_reference(ref_file).name == "glide"
    # the packages of a training install that requirements-deploy.txt leaves out cannot be imported
    blocked = ["torch", "tensordict", "rsl_rl", "matplotlib", "tensorboard", "mink", "yourdfpy", "onnx",
               "onnxscript", "imageio", "imageio_ffmpeg", "rich", "git", "wandb"]
    code = (f"import sys; sys.modules.update(dict.fromkeys({blocked!r})); "
            "import mugen_gym.deploy, runners.deploy as d; "
            "rc = d.main(['--onnx', sys.argv[1], '--motion', sys.argv[2], "
            "'--seconds', '0.3', '--json', sys.argv[3]]); "
            "assert 'mugen_rl' not in sys.modules, 'the trainer imported'; sys.exit(rc)")
    p = subprocess.run([sys.executable, "-c", code, str(onnx_file), str(ref_file), str(tmp_path / "r.json")],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    result = json.loads((tmp_path / "r.json").read_text())
    assert result["clip"] == "glide" and result["total_steps"] == 9 and "MJRE" in result


def test_deploy_bad_inputs(onnx_file, reference, tmp_path, capsys):
    def user_error(argv, match):
        assert deploy_main(argv) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("mugen-deploy: error: ") and match in err[0], err

    ref_file = tmp_path / "ref.npz"
    reference.save(ref_file)
    (tmp_path / "junk.onnx").write_bytes(b"junk")
    user_error(["--onnx", str(tmp_path / "junk.onnx"), "--motion", str(ref_file)], "not a readable ONNX model")
    user_error(["--onnx", str(tmp_path / "none.onnx"), "--motion", str(ref_file)], "ONNX policy not found")
    user_error(["--onnx", str(onnx_file), "--motion", str(ref_file), "--model", str(tmp_path / "g1.xml")],
               "robot model not found")
    other = Reference("glide", 30.0, JOINT_NAMES[::-1], reference.joint_pos, reference.joint_vel, reference.root_pos,
                      reference.root_quat, reference.root_lin_vel, reference.root_ang_vel)
    other.save(tmp_path / "other.npz")
    user_error(["--onnx", str(onnx_file), "--motion", str(tmp_path / "other.npz")], "do not match the policy's")
    user_error(["--onnx", str(onnx_file), "--task", "g1_walk", "--clip", "moonwalk"], "has no clip 'moonwalk'")
    arrays = dict(np.load(ref_file))
    arrays["joint_pos"] = arrays["joint_pos"][:, :20]  # a clip of another robot
    np.savez(tmp_path / "bad_ref.npz", **arrays)
    user_error(["--onnx", str(onnx_file), "--motion", str(tmp_path / "bad_ref.npz")], "joint_pos has shape")
    (tmp_path / "bad.xml").write_text("<mujoco><worldbody><body name='pelvis'><freejoint/><geom size='.1'/>"
                                      "</body></worldbody></mujoco>")
    user_error(["--onnx", str(onnx_file), "--motion", str(ref_file), "--model", str(tmp_path / "bad.xml")],
               "lacks 23 of the policy's joints")
    with pytest.raises(DeployError, match="at 60.0 fps"):
        Sim2Sim(OnnxPolicy(str(onnx_file)), Reference("x", 60.0, JOINT_NAMES, reference.joint_pos,
                                                      reference.joint_vel, reference.root_pos, reference.root_quat,
                                                      reference.root_lin_vel, reference.root_ang_vel))


# ---------------------------------------------------------------------- a skill policy (a command, no reference)
@pytest.fixture(scope="module")
def skill_onnx(root):
    return tiny_skill_onnx(root)


def _skill_checkpoint_whose_actor_reads_the_command(root, tmp_path):
    """A copy of `tiny_skill_checkpoint` (and its config) with random weights on the actor's
    command inputs: a freshly trained actor starts with them at zero, so the command would not
    change its codes."""
    import shutil

    src = tiny_skill_checkpoint(root)
    inputs = load_policy(str(src)).alg.student_dims[0] + 3  # proprioception, command
    ckpt = torch.load(src, map_location="cpu", weights_only=True)
    state = ckpt["actor_state_dict"]
    (key,) = [k for k, v in state.items() if v.dim() == 2 and v.shape[1] == inputs]  # the first layer
    gen = torch.Generator().manual_seed(0)
    state[key][:, -3:] = 3.0 * torch.randn(state[key].shape[0], 3, generator=gen)
    torch.save(ckpt, tmp_path / "model_1.pt")
    shutil.copy(src.parent / "config.json", tmp_path / "config.json")
    return tmp_path / "model_1.pt"


def test_skill_policy_onnx_matches_pytorch(root, tmp_path):
    from mugen_gym.deploy import policy_format as fmt
    from mugen_rl.export import export_onnx

    ckpt = _skill_checkpoint_whose_actor_reads_the_command(root, tmp_path)
    export_onnx(str(ckpt), str(tmp_path / "skills.onnx"))
    policy = load_policy(str(ckpt))
    session = ort.InferenceSession(str(tmp_path / "skills.onnx"))
    assert [i.name for i in session.get_inputs()] == list(fmt.COMMAND_INPUTS)
    gen = np.random.default_rng(1)
    b, hs = 16, policy.student_history
    frame, history = gen.normal(size=(b, 52)).astype(np.float32), gen.normal(size=(b, hs, 52)).astype(np.float32)
    obs = torch.cat([torch.from_numpy(history).flatten(1), torch.from_numpy(frame), torch.zeros(b, 55)], -1)
    codes_by_command = []
    for command in (np.zeros((b, 3)), gen.uniform(-1, 1, size=(b, 3))):
        command = command.astype(np.float32)
        out = dict(zip([o.name for o in session.get_outputs()],
                       session.run(None, {"frame": frame, "command": command, "history": history})))
        action, codes = policy.steer(obs, None, torch.from_numpy(command))  # PyTorch, as generation.py drives it
        np.testing.assert_array_equal(out["code"], codes.numpy())
        np.testing.assert_allclose(out["action"], action.numpy(), atol=1e-5, rtol=0)
        np.testing.assert_array_equal(out["next_history"], np.concatenate([history, frame[:, None]], 1)[:, 1:])
        codes_by_command.append(out["code"])
    assert (codes_by_command[0] != codes_by_command[1]).any()  # the command reaches the graph
    meta = json.loads(open(sidecar_path(str(tmp_path / "skills.onnx"))).read())
    assert fmt.is_command_policy(meta) and "goal" not in meta["inputs"] and "goal" not in meta["observation"]
    assert meta["inputs"]["command"] == ["B", 3] and meta["outputs"]["code"] == ["B"]
    assert meta["command"]["order"] == ["v_x", "v_y", "yaw_rate"]
    assert meta["command"]["trained_ranges"] == {"lin_vel_x": policy.skills["commands"]["lin_vel_x"],
                                                 "lin_vel_y": policy.skills["commands"]["lin_vel_y"],
                                                 "yaw_rate": policy.skills["commands"]["yaw_rate"]}
    assert meta["source"]["algo"] == "skills" and meta["source"]["iteration"] == 2
    assert meta["source"]["checkpoint"] == str(ckpt)
    assert meta["source"]["codebook_checkpoint"] == str(tiny_checkpoint(root))
    assert meta["observation_names"][-2:] == ["command", "history"]


def test_root_velocity_command_by_hand(skill_onnx):
    """A robot turned 90 degrees left (and pitched 30 degrees forward) moving along world +y at
    1 m/s and spinning about world z at 0.3 rad/s: in its heading frame it walks forward at
    1 m/s and turns at 0.3 rad/s; MuJoCo gives a free joint's angular velocity in its body frame."""
    from mugen_gym.deploy.reference import quat_mul, quat_rotate_inv

    sim = Sim2Sim(OnnxPolicy(str(skill_onnx)), command=(0.5, 0.0, 0.0))
    d, q = sim.data, sim.root_q
    yaw = np.array([np.cos(np.pi / 4), 0.0, 0.0, np.sin(np.pi / 4)])
    pitch = np.array([np.cos(np.pi / 12), 0.0, np.sin(np.pi / 12), 0.0])
    quat = quat_mul(yaw, pitch)
    d.qpos[q + 3:q + 7] = quat
    d.qvel[sim.root_d:sim.root_d + 3] = (0.0, 1.0, 0.0)
    d.qvel[sim.root_d + 3:sim.root_d + 6] = quat_rotate_inv(quat, np.array([0.0, 0.0, 0.3]))
    np.testing.assert_allclose(sim.root_velocity_command(), [1.0, 0.0, 0.3], atol=1e-12)


def test_sim2sim_follows_a_command(skill_onnx, onnx_file):
    policy = OnnxPolicy(str(skill_onnx))
    assert policy.command_policy
    result = Sim2Sim(policy, command=(0.5, 0.0, 0.1), cfg=DeployConfig(seconds=0.5)).run()
    assert result.clip == "command" and result.command == [0.5, 0.0, 0.1] and result.total_steps == 15
    assert result.tracked_steps >= 1 and len(result.codes) == result.tracked_steps and np.isnan(result.MJRE)
    assert len(result.achieved) == 3 and np.isfinite(result.command_error) and result.distance_m < 0.5
    sim = Sim2Sim(policy, command=(3.0, 0.0, 0.0))
    assert any("lin_vel_x 3 outside the trained range" in n for n in sim.notes)
    with pytest.raises(DeployError, match="follows a velocity command"):
        Sim2Sim(policy)
    with pytest.raises(DeployError, match="three finite numbers"):
        Sim2Sim(policy, command=(0.5, float("nan"), 0.0))
    with pytest.raises(DeployError, match="takes no command"):
        Sim2Sim(OnnxPolicy(str(onnx_file)), command=(0.5, 0.0, 0.0))


def test_deploy_cli_with_a_command(skill_onnx, onnx_file, tmp_path, capsys):
    out = tmp_path / "r.json"
    assert deploy_main(["--onnx", str(skill_onnx), "--command=-0.3,0,0", "--seconds", "0.3",
                        "--json", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "command error" in printed and "distance" in printed
    result = json.loads(out.read_text())
    assert result["command"] == [-0.3, 0.0, 0.0] and result["total_steps"] == 9 and result["MJRE"] is None

    def user_error(argv, match):
        assert deploy_main(argv) == 2
        assert match in capsys.readouterr().err

    user_error(["--onnx", str(skill_onnx), "--task", "g1_walk", "--clip", "walk_fwd_0.6"],
               "is a skill policy: give --command")
    user_error(["--onnx", str(onnx_file), "--command", "0.5,0,0"], "tracks a reference motion")
    user_error(["--onnx", str(skill_onnx), "--command", "0.5,0,0", "--clip", "walk"], "--command takes no --clip")
    user_error(["--onnx", str(skill_onnx), "--command", "0.5,0,0", "--save-reference", str(tmp_path / "r.npz")],
               "--save-reference needs a reference motion")
    for bad in ("0.5,0", "0.5,nan,0"):
        with pytest.raises(SystemExit) as exit_info:
            deploy_main(["--onnx", str(skill_onnx), "--command", bad])
        assert exit_info.value.code == 2 and "expected VX,VY,YAW_RATE" in capsys.readouterr().err


def test_sim2sim_table_runs_every_clip_on_every_model(shared_dir, onnx_file, skill_onnx, tmp_path, capsys):
    from conftest import benchmark_module

    table = benchmark_module("sim2sim_table")
    official = str(shared_dir / "robots/unitree_g1/g1_23dof.xml")
    out = tmp_path / "t.json"
    assert table.main(["--onnx", str(onnx_file), "--task", "g1_walk", "--sets", "unseen", "--model", "ours",
                       "--model", official, "--seconds", "0.2", "--json", str(out)]) == 0
    printed = capsys.readouterr().out.splitlines()
    report = json.loads(out.read_text())
    clips = ["walk_fwd_0.9", "turn_right"]  # g1_walk's unseen clips, each on both models
    assert [(r["clip"], r["model_name"]) for r in report["runs"]] == [(c, m) for c in clips for m in ("ours", official)]
    assert all(r["total_steps"] == 6 for r in report["runs"])
    for s, m in zip(report["summaries"], ("ours", official)):
        mine = [r for r in report["runs"] if r["model_name"] == m]
        assert s["SR"] == pytest.approx(np.mean([r["SR"] for r in mine]))
        assert s["frames_tracked"] == pytest.approx(sum(r["tracked_steps"] for r in mine) / 12)
        assert s["up_at_15s"] == sum(r["tracked_steps"] == 6 for r in mine)  # 0.2 s: the whole run is the window
    assert sum(line.startswith("| unseen |") for line in printed) == 2
    assert printed[-1] == f"SR: ours {report['summaries'][0]['SR']:.3f} {official} {report['summaries'][1]['SR']:.3f}"
    with pytest.raises(SystemExit):
        table.main(["--onnx", str(skill_onnx), "--task", "g1_walk"])
    assert "is a skill policy" in capsys.readouterr().err
