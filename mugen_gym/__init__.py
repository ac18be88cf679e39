"""MuGen's Gymnasium package: the G1 model, motion library and `MuGenG1Tracking-v0`.

Importing it registers ``MuGenG1Tracking-v0`` for ``gymnasium.make`` (one robot) and
``gymnasium.make_vec`` (N robots in one batched `VectorEnv`).
"""

from gymnasium.envs.registration import register, registry

ENV_ID = "MuGenG1Tracking-v0"

if ENV_ID not in registry:
    register(id=ENV_ID, entry_point="mugen_gym.single_env:MuGenG1TrackingEnv",
             vector_entry_point="mugen_gym.env:MuGenG1TrackingVecEnv", disable_env_checker=False)
