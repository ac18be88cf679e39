"""Tiny checkpoints, motion libraries and ONNX files for the evaluation / deployment tests.

Made once per test session (a few seconds each) and shared by the test files that ask.
"""

from __future__ import annotations

import os
from pathlib import Path

from conftest import synthetic_clip, tiny_train_config

_CACHE: dict[tuple, Path] = {}


def tiny_library_file(root: Path, frames: int = 40) -> Path:
    """Two short synthetic clips, ``stand`` and ``glide``, saved as a motion library .npz."""
    key = ("lib", frames)
    if key not in _CACHE:
        from mugen_gym.motion.library import MotionLibrary
        from mugen_gym.robot import Robot

        robot = Robot.default()
        lib = MotionLibrary.from_clips([synthetic_clip(robot, "stand", 0.0, frames),
                                        synthetic_clip(robot, "glide", 0.3, frames)], robot)
        path = root / f"tiny_lib_{frames}.npz"
        lib.save(path)
        _CACHE[key] = path
    return _CACHE[key]


def tiny_checkpoint(root: Path, algo: str = "mugen", student_history: int = 5, estimator: bool = False,
                    last_action: bool = False, lookahead: tuple[int, ...] = ()) -> Path:
    """A checkpoint after 3 tiny iterations (pretrain, warmup, distill: every module trained once),
    trained on `tiny_library_file` (its config's ``motion_lib``) as task g1_walk; ``estimator``:
    a student with a state estimator (``policy.student_estimator_hidden``); ``last_action``: with
    ``env.student_last_action``; ``lookahead``: ``env.student_goal_lookahead``."""
    key = ("ckpt", algo, student_history, estimator, last_action, tuple(lookahead))
    if key not in _CACHE:
        from mugen_gym.env import MuGenG1TrackingVecEnv
        from mugen_gym.motion.library import MotionLibrary
        from mugen_gym.rsl_rl_env import RslRlVecEnv
        from mugen_rl.runner import MuGenRunner

        lib_path = tiny_library_file(root)
        env = RslRlVecEnv(MuGenG1TrackingVecEnv(num_envs=4, motion_lib=MotionLibrary.load(lib_path),
                                                cfg={"student_history": student_history,
                                                     "student_last_action": last_action,
                                                     "student_goal_lookahead": list(lookahead)}))
        try:
            policy = {**tiny_train_config()["policy"], "student_estimator_hidden": [32] if estimator else None}
            runner = MuGenRunner(env, tiny_train_config(task="g1_walk", algo=algo, motion_lib=str(lib_path),
                                                        policy=policy))
            runner.on_iteration = lambda s: None
            runner.learn(3)
            name = f"{algo}_hs{student_history}{'_estimator' if estimator else ''}{'_lastact' if last_action else ''}"
            name += "".join(f"_ahead{k}" for k in lookahead)
            path = root / name / "model_3.pt"
            runner.save(str(path))
        finally:
            env.close()
        _CACHE[key] = path
    return _CACHE[key]


def tiny_onnx(root: Path, algo: str = "mugen", student_history: int = 5, estimator: bool = False,
              last_action: bool = False, lookahead: tuple[int, ...] = ()) -> Path:
    key = ("onnx", algo, student_history, estimator, last_action, tuple(lookahead))
    if key not in _CACHE:
        from mugen_rl.export import export_onnx

        ckpt = tiny_checkpoint(root, algo, student_history, estimator, last_action, lookahead)
        path = ckpt.parent / "policy.onnx"
        export_onnx(str(ckpt), str(path))
        _CACHE[key] = path
    return _CACHE[key]


def tiny_skill_checkpoint(root: Path) -> Path:
    """The checkpoint of a 2-iteration skills run (``mugen-train --algo skills``, 2 envs) over
    `tiny_checkpoint`'s codebook; its run folder also holds ``model_0.pt``."""
    key = ("skills",)
    if key not in _CACHE:
        from runners.train import main

        logs = root / "skills_runs"
        rc = main(["--task", "g1_walk", "--algo", "skills", "--skills-from", str(tiny_checkpoint(root)),
                   "--num-envs", "2", "--log-dir", str(logs), "--set", "num_steps_per_env=4",
                   "--max-iterations", "2", "--run-name", "sk"])
        assert rc == 0, rc
        (run,) = (logs / "g1_walk").glob("*_sk")
        _CACHE[key] = run / "model_1.pt"
    return _CACHE[key]


def tiny_skill_onnx(root: Path) -> Path:
    key = ("skills_onnx",)
    if key not in _CACHE:
        from mugen_rl.export import export_onnx

        ckpt = tiny_skill_checkpoint(root)
        path = ckpt.parent / "skills.onnx"
        export_onnx(str(ckpt), str(path))
        _CACHE[key] = path
    return _CACHE[key]


def session_root(tmp_path_factory) -> Path:
    key = ("root",)
    if key not in _CACHE:
        _CACHE[key] = tmp_path_factory.mktemp("evalkit")
    return _CACHE[key]


def offscreen_gl_error() -> str | None:
    """None if MuJoCo can render offscreen here, else the reason."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    import mujoco

    try:
        model = mujoco.MjModel.from_xml_string("<mujoco><worldbody><geom size='1'/></worldbody></mujoco>")
        with mujoco.Renderer(model, 16, 16) as r:
            r.update_scene(mujoco.MjData(model))
            r.render()
    except Exception as e:  # noqa: BLE001 - any GL failure
        return f"{type(e).__name__}: {e}"
    return None
