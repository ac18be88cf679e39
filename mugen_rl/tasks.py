"""Each task's trainer settings: overrides of the defaults (`mugen_rl.config_types`) by task name.

A task's motions and env overrides are `mugen_gym.tasks`; `mugen_rl.config.resolve_config`
merges both over the defaults. A task without an entry here trains with the defaults.
"""

from __future__ import annotations

# g1_walk's trainer defaults: the whole recipe of the committed models/g1_walk checkpoint in one
# run (models/g1_walk/README.md). Teacher rollouts of Tab. hyper's l_T = 24 steps through a world
# model trained on 8-step clips (l_W = 24 made its loss grow 4x in the first 45 iterations); an
# 8-step teacher horizon, shorter than a fall, left the teacher at SR 0 (see the model card).
# The distillation: a replay buffer of 1024 steps for the student (the world model and teacher
# keep the newest 256, Tab. hyper's buff_len), 32 x 128 student updates, the teacher's
# probability annealed over 300 iterations, a Polyak average of the student as the deployed one,
# adaptive start-state sampling (an env setting: the task's env overrides in `mugen_gym.tasks`).
# A Polyak average of the teacher is what ms2 freezes: the live teacher's per-clip SR swings
# between neighbouring checkpoints (walk_back_0.4: 0.03-0.94 over 500-800), the average does not.
_G1_WALK = {"schedule": {"milestones": [500, 800, 1100]}, "max_iterations": 1400,
            "buffer_steps": 1024, "model_buffer_steps": 256,
            "algorithm": {"learning_rate": 5e-4, "wm_horizon": 8, "num_wm_updates": 20,
                          "teacher_horizon": 24, "num_teacher_updates": 5, "num_student_updates": 32,
                          "student_batch_size": 128, "student_average_decay": 0.99,
                          "teacher_average_decay": 0.99}}

# the paper's Tab. baseline (models/g1_lafan1_ablation): g1_walk's recipe, ms2 freezing the live
# teacher (Alg. 1), the recipe of the shipped mugen.pt; with g1_walk's teacher average (2026-12-21
# to 12-22 this task's default) one run's student was weaker (SR 0.250 against 0.330 seen,
# models/g1_lafan1_ablation/README.md)
_LAFAN1_ABLATION = {**_G1_WALK, "algorithm": {**_G1_WALK["algorithm"], "teacher_average_decay": 0.0}}

#: task name -> its overrides of the trainer defaults (a partial config, `deep_merge`d)
TRAINER_OVERRIDES: dict[str, dict] = {
    "g1_walk": _G1_WALK,
    "g1_lafan1_ablation": _LAFAN1_ABLATION,
    # the hour of LAFAN1 locomotion (Tab. dataset): the Tab. baseline's recipe with its best distilled
    # student, the state-estimating one (beyond the paper: SR 0.547 / 0.896 against the paper-faithful
    # 0.330 / 0.803 on g1_lafan1_ablation, models/g1_lafan1_ablation/estimator/README.md)
    "g1_lafan1_locomotion": {**_LAFAN1_ABLATION, "policy": {"student_estimator_hidden": [256, 256]},
                             "algorithm": {**_LAFAN1_ABLATION["algorithm"], "student_decoder_init": "teacher"}},
}
