"""Open-loop replay of the built-in motions: how long the robot stays up without a policy.

Foundation issue's sanity check: zero action noise, the reference's own joint angles as
PD targets (`mugen_gym.motion.builtin.open_loop_survival`, no domain randomization),
seconds until the robot falls, per built-in clip. Then the static reason it cannot last:
the ankles' PD stiffness against the gravity stiffness ``m g l`` of the body pivoting
about them (an inverted pendulum falls open-loop when ``k_ankle < m g l``).

    python benchmarks/open_loop_replay.py
"""

from __future__ import annotations

import mujoco
import numpy as np

from mugen_gym.motion.builtin import BUILTIN_CLIP_NAMES, builtin_clip, open_loop_survival
from mugen_gym.robot import JOINT_NAMES, Robot


def ankle_stiffness_margin(robot: Robot) -> tuple[float, float, float]:
    """(both ankles' pitch kp in N m/rad, m g l in N m/rad, the fall's time constant in s)
    in the default pose; the time constant of a point mass m at l above the ankles,
    sqrt(m l^2 / (m g l - k)), when m g l > k."""
    m = robot.model
    d = mujoco.MjData(m)
    d.qpos[:] = robot.default_qpos
    mujoco.mj_forward(m, d)
    com = d.subtree_com[robot.root_body_id]
    ankles = [m.jnt_bodyid[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, f"{side}_ankle_pitch_joint")]
              for side in ("left", "right")]
    ankle_height = float(np.mean([d.xpos[b, 2] for b in ankles]))
    mass = float(m.body_subtreemass[robot.root_body_id])
    kp = 2 * float(robot.kp[JOINT_NAMES.index("left_ankle_pitch_joint")])
    length = float(com[2] - ankle_height)
    mgl = mass * 9.81 * length
    tau = float(np.sqrt(mass * length ** 2 / (mgl - kp))) if mgl > kp else float("inf")
    return kp, mgl, tau


def main() -> None:
    robot = Robot.default()
    print(f"{'clip':22s} {'length (s)':>10s} {'stays up (s)':>12s}")
    for name in BUILTIN_CLIP_NAMES:
        clip = builtin_clip(name)
        print(f"{name:22s} {clip.num_frames / clip.fps:10.2f} {open_loop_survival(clip, robot):12.2f}")
    kp, mgl, tau = ankle_stiffness_margin(robot)
    print(f"ankle pitch stiffness, both feet: {kp:.1f} N m/rad; gravity stiffness m g l: {mgl:.1f} N m/rad; "
          f"open-loop fall time constant {tau:.2f} s ({tau * 30:.1f} control steps)")


if __name__ == "__main__":
    main()
