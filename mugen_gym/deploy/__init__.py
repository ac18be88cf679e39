"""Deployment side of MuGen: what runs next to a robot, in plain MuJoCo, onnxruntime and numpy.

- `reference`: reference motions as small ``.npz`` files of per-frame arrays (written
  from a `MotionLibrary` on the training machine, read with numpy alone).
- `sim2sim`: the deployment loop of unitree_rl_gym's ``deploy_mujoco`` on any G1 MJCF
  (ours or Unitree's official one): PD torques at 480 Hz computed in numpy, the exported
  ONNX policy at 30 Hz, observations from `MjData` only, a linear interpolation from the
  standing pose to the first reference frame, then tracking; SR, MJRE and MVE. A skill policy
  follows a velocity command instead (no reference): time up, distance, velocity, command error.

Nothing here imports torch or `mugen_rl`.
"""
