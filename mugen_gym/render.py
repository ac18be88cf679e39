"""Rendering of env 0: the robot and a translucent ghost of its reference, follow camera.

``render_mode="rgb_array"`` draws offscreen with `mujoco.Renderer` (set ``MUJOCO_GL=egl``
or ``osmesa`` on a headless machine); ``"human"`` opens MuJoCo's passive viewer.
"""

from __future__ import annotations

import mujoco
import numpy as np

GHOST_RGBA = (0.3, 0.7, 1.0, 0.35)


def _ghost_data(env) -> mujoco.MjData:
    """An MjData posed at env 0's current reference frame."""
    ref = env._reference(env.ref_frame[:1], slice(0, 1))
    data = mujoco.MjData(env.sim.base_model)
    data.qpos[:] = env.robot.default_qpos
    data.qpos[0:3] = ref.body.pos[0, 0].cpu().numpy()
    data.qpos[3:7] = ref.body.quat[0, 0].cpu().numpy()
    data.qpos[env.robot.qpos_adr] = ref.joint_pos[0].cpu().numpy()
    mujoco.mj_kinematics(env.sim.base_model, data)
    return data


def _robot_data(env) -> mujoco.MjData:
    data = mujoco.MjData(env.sim.base_model)
    data.qpos[:] = env.sim.qpos[0].cpu().numpy()
    data.qvel[:] = env.sim.qvel[0].cpu().numpy()
    mujoco.mj_forward(env.sim.base_model, data)
    return data


def add_ghost(model: mujoco.MjModel, ghost: mujoco.MjData, scene: mujoco.MjvScene) -> None:
    """Append the ghost's geoms to `scene`, translucent."""
    first = scene.ngeom
    mujoco.mjv_addGeoms(model, ghost, mujoco.MjvOption(), mujoco.MjvPerturb(),
                        mujoco.mjtCatBit.mjCAT_DYNAMIC, scene)
    for i in range(first, scene.ngeom):
        scene.geoms[i].rgba[:] = GHOST_RGBA


def render_env(env, width: int = 640, height: int = 480, ghost: bool = True):
    """Render env 0 as `env.render_mode` asks (``ghost=False``: the robot alone)."""
    if env.render_mode is None:
        return None
    model = env.sim.base_model
    robot, ghost = _robot_data(env), (_ghost_data(env) if ghost else None)
    if env.render_mode == "human":
        from mujoco import viewer

        if env._viewer is None:
            env._viewer_data = robot  # the viewer shows this MjData: later frames are copied into it
            env._viewer = viewer.launch_passive(model, robot)
        with env._viewer.lock():
            shown = env._viewer_data
            shown.qpos[:], shown.qvel[:] = robot.qpos, robot.qvel
            mujoco.mj_forward(model, shown)
            env._viewer.user_scn.ngeom = 0
            if ghost is not None:
                add_ghost(model, ghost, env._viewer.user_scn)
        env._viewer.sync()
        return None
    if env._renderer is None:
        env._renderer = mujoco.Renderer(model, height, width)
    camera = mujoco.MjvCamera()
    camera.type = mujoco.mjtCamera.mjCAMERA_TRACKING
    camera.trackbodyid = env.robot.root_body_id
    camera.distance, camera.elevation, camera.azimuth = 3.0, -15.0, 135.0
    env._renderer.update_scene(robot, camera)
    if ghost is not None:
        add_ghost(model, ghost, env._renderer.scene)
    return np.asarray(env._renderer.render())
