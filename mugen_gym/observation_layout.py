"""The observation contract (paper App. "Observation Space"): named segments, their sizes and
order, and the sizes of both groups for given history lengths. numpy-free and torch-free, so
the env, the trainer, the exporter and the robot-side deploy loop all read this one module.

| group | layout: state frames oldest first, then the goal | size (#HT = 0, #HS = 5) |
|---|---|---|
| ``teacher`` | #HT + 1 `TEACHER_FRAME`, the reference's next frame as a `TEACHER_FRAME` | 722 |
| ``student`` | #HS + 1 `STUDENT_FRAME`, a `STUDENT_GOAL` | 367 |

With ``student_last_action`` (`EnvConfig`, not in the paper) each student frame ends with
`LAST_ACTION`: 6 * (52 + 23) + 55 = 505 for #HS = 5. With ``student_goal_lookahead`` (not in the
paper either) the goal also holds later reference frames, a `STUDENT_GOAL` each: 367 + 2 * 55 = 477
for two.

`mugen_gym.observations` computes the features in this order.
"""

from __future__ import annotations

from dataclasses import dataclass

NUM_BODIES = 24
NUM_JOINTS = 23


@dataclass(frozen=True)
class Segment:
    name: str
    size: int
    meaning: str


#: one frame of the teacher's global state; all but the height in the robot's root heading frame
TEACHER_FRAME = (
    Segment("body_pos", NUM_BODIES * 3, "body positions minus the root position, root heading (yaw) frame (m)"),
    Segment("body_rot6d", NUM_BODIES * 6, "body orientations as 6-D rotations, root heading frame"),
    Segment("body_lin_vel", NUM_BODIES * 3, "body linear velocities, root heading frame (m/s)"),
    Segment("body_ang_vel", NUM_BODIES * 3, "body angular velocities, root heading frame (rad/s)"),
    Segment("root_height", 1, "root height above the ground (m)"),
)
#: one frame of the student's proprioception: what the robot's IMU and encoders give
STUDENT_FRAME = (
    Segment("projected_gravity", 3, "unit gravity vector (0, 0, -1) in the pelvis frame, from the IMU (pelvis) "
                                    "quaternion"),
    Segment("base_ang_vel", 3, "pelvis angular velocity in the pelvis frame (rad/s), the gyro"),
    Segment("joint_pos_rel", NUM_JOINTS, "joint positions minus default_joint_pos (rad), joint_names order"),
    Segment("joint_vel", NUM_JOINTS, "joint velocities (rad/s)"),
)
#: appended to every student frame with ``student_last_action`` (not in the paper, whose local state
#: is proprioception only; legged_gym's and Isaac Lab's deployable policies observe it): the
#: command the robot itself sent, known exactly on a robot, where its joint readings are noisy
LAST_ACTION = (
    Segment("last_action", NUM_JOINTS, "the action of the control step that led to this frame (before "
                                       "action_scale, joint_names order); zero in an episode's first frame"),
)
#: the student's goal: what a robot can be told of the next reference frame (no global position)
STUDENT_GOAL = (
    Segment("ref_joint_pos_rel", NUM_JOINTS, "the next reference frame's joint positions minus default_joint_pos"),
    Segment("ref_joint_vel", NUM_JOINTS, "the next reference frame's joint velocities (backward differences at "
                                         "control_dt)"),
    Segment("ref_root_lin_vel_local", 3, "reference pelvis linear velocity in the reference's own pelvis frame (m/s)"),
    Segment("ref_root_ang_vel_local", 3, "reference pelvis angular velocity in the reference's own pelvis frame "
                                         "(rad/s)"),
    Segment("ref_projected_gravity", 3, "unit gravity in the reference's pelvis frame"),
)


def size(segments) -> int:
    return sum(s.size for s in segments)


def slices(segments) -> dict[str, list[int]]:
    """name -> [start, stop) of each segment."""
    out, i = {}, 0
    for s in segments:
        out[s.name] = [i, i + s.size]
        i += s.size
    return out


TEACHER_FRAME_DIM = size(TEACHER_FRAME)  # 361
STUDENT_FRAME_DIM = size(STUDENT_FRAME)  # 52
STUDENT_GOAL_DIM = size(STUDENT_GOAL)  # 55


@dataclass(frozen=True)
class ObservationLayout:
    """Both groups' sizes for history lengths #HT (`teacher_history`) and #HS (`student_history`)."""

    teacher_history: int = 0
    student_history: int = 5
    student_last_action: bool = False  # `LAST_ACTION` in each student frame
    # the goal also holds the reference frames these many control steps after the next one
    student_goal_lookahead: tuple[int, ...] = ()

    def __post_init__(self):
        for name in ("teacher_history", "student_history"):
            n = getattr(self, name)
            if not isinstance(n, int) or isinstance(n, bool) or n < 0:
                raise ValueError(f"{name} must be an int >= 0, got {n!r}")
        if not isinstance(self.student_last_action, bool):
            raise ValueError(f"student_last_action must be a bool, got {self.student_last_action!r}")
        object.__setattr__(self, "student_goal_lookahead", check_lookahead(self.student_goal_lookahead))

    @classmethod
    def of_env(cls, env) -> ObservationLayout:
        """The layout of an env config: an `EnvConfig`, or its dict (a run's ``config["env"]``, whose
        keys added since a checkpoint was written take their defaults)."""
        get = env.get if isinstance(env, dict) else (lambda key, default: getattr(env, key, default))
        return cls(int(get("teacher_history", 0)), int(get("student_history", 5)),
                   bool(get("student_last_action", False)), tuple(get("student_goal_lookahead", ()) or ()))

    @property
    def student_frame(self) -> tuple[Segment, ...]:
        """The segments of one student state frame."""
        return STUDENT_FRAME + (LAST_ACTION if self.student_last_action else ())

    @property
    def student_frame_dim(self) -> int:
        return size(self.student_frame)

    @property
    def student_goal(self) -> tuple[Segment, ...]:
        """The segments of the student's goal: the next reference frame's, then each look-ahead frame's."""
        later = tuple(Segment(f"{s.name}_plus{k}", s.size, f"{s.meaning}; of the reference frame {k} control "
                                                             f"steps after the next one")
                      for k in self.student_goal_lookahead for s in STUDENT_GOAL)
        return STUDENT_GOAL + later

    @property
    def student_goal_dim(self) -> int:
        return size(self.student_goal)

    @property
    def teacher_state_dim(self) -> int:
        return (self.teacher_history + 1) * TEACHER_FRAME_DIM

    @property
    def student_state_dim(self) -> int:
        return (self.student_history + 1) * self.student_frame_dim

    @property
    def teacher_dims(self) -> tuple[int, int]:
        """(state, goal) sizes of the teacher observation."""
        return self.teacher_state_dim, TEACHER_FRAME_DIM

    @property
    def student_dims(self) -> tuple[int, int]:
        """(state, goal) sizes of the student observation."""
        return self.student_state_dim, self.student_goal_dim

    @property
    def teacher_dim(self) -> int:
        return sum(self.teacher_dims)

    @property
    def student_dim(self) -> int:
        return sum(self.student_dims)

    def obs_dims(self) -> dict[str, int]:
        """The ``obs_dims`` record of a checkpoint: group sizes, action count, histories."""
        return {"teacher": self.teacher_dim, "student": self.student_dim, "actions": NUM_JOINTS,
                "teacher_history": self.teacher_history, "student_history": self.student_history,
                **({"student_last_action": True} if self.student_last_action else {}),
                **({"student_goal_lookahead": list(ahead)} if (ahead := self.student_goal_lookahead) else {})}


def check_lookahead(value) -> tuple[int, ...]:
    """`student_goal_lookahead` as a tuple: control steps after the next reference frame, each an
    int >= 1, increasing; a `ValueError` naming what is wrong otherwise."""
    ok = isinstance(value, (list, tuple)) and all(isinstance(k, int) and not isinstance(k, bool) and k >= 1
                                                   for k in value)
    if not ok or list(value) != sorted(set(value)):
        raise ValueError(f"student_goal_lookahead must be a list of increasing ints >= 1 (control steps after the "
                         f"next reference frame), got {value!r}")
    return tuple(value)
