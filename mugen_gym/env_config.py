"""`EnvConfig`: everything about `MuGenG1Tracking-v0` a task or a user may change, typed, with the
paper's Tab. hyper defaults; built from plain (JSON) dicts by `EnvConfig.from_dict`."""

from __future__ import annotations

from dataclasses import dataclass, field

from mugen_gym.motion.sampling import AdaptiveSampling
from mugen_gym.observation_layout import check_lookahead
from mugen_gym.randomization import RandomizationConfig
from mugen_gym.termination import DeviationTermination
from mugen_gym.tracking import RewardConfig


@dataclass
class ResetNoise:
    """Uniform noise on the initial reference state (BeyondMimic (HybridRobotics/whole_body_tracking)'s values)."""

    pos_xy: float = 0.05
    pos_z: float = 0.01
    roll_pitch: float = 0.1
    yaw: float = 0.2
    joints: float = 0.1
    scale: float = 1.0


#: the physics backends `EnvConfig.physics` may name (`mugen_gym.sim.make_sim`)
PHYSICS = ("mujoco", "warp")


@dataclass
class EnvConfig:
    """Everything about the env that a task or a user may change (paper Tab. hyper defaults)."""

    control_dt: float = 1.0 / 30.0
    substeps: int = 6
    max_episode_length: int = 1500  # T
    segment_length: int | None = 120  # T_m; None: track each clip from its start to its end
    # where segments start: uniform over frames (paper Alg. 1) or, enabled, more often where
    # the policy falls (`mugen_gym.motion.sampling`, BeyondMimic's adaptive sampling)
    adaptive_sampling: AdaptiveSampling = field(default_factory=AdaptiveSampling)
    termination_height: float = 0.2  # h_0
    # a link counts as down below min(h_0, its reference's height - termination_margin): the
    # paper's rule (Tab. hyper, h_0) wherever the reference keeps the link 0.3 m up, and no fall
    # for a robot that follows a reference whose knee dips below h_0 (LAFAN1 does, to -0.11 m)
    termination_margin: float = 0.1
    deviation: DeviationTermination = field(default_factory=DeviationTermination)
    teacher_history: int = 0  # #HT
    student_history: int = 5  # #HS
    # each student frame also holds the action that led to it (`observation_layout.LAST_ACTION`;
    # not in the paper, whose local state is proprioception only)
    student_last_action: bool = False
    # the student's goal also holds the reference frames these many control steps after the next
    # one (`observation_layout`; not in the paper, whose goal is the next frame m_{t+1} alone)
    student_goal_lookahead: list[int] = field(default_factory=list)
    action_clip: float = 10.0
    reset_noise: ResetNoise = field(default_factory=ResetNoise)
    randomization: RandomizationConfig = field(default_factory=RandomizationConfig)
    reward: RewardConfig = field(default_factory=RewardConfig)
    # the physics backend: "mujoco" (mujoco.rollout on CPU threads, `mugen_gym.sim`) or "warp"
    # (MuJoCo Warp on the env's device, `mugen_gym.warp_sim`; pip install "mugen[warp]")
    physics: str = "mujoco"
    nthread: int | None = None  # mujoco.rollout's threads (default: all cores)
    # torch.compile the per-step tensor work (FK of all envs, reference placement, tracking
    # errors and reward, observation features): about 3x less overhead per step on a CPU, after
    # a one-off compile of tens of seconds when the env is built (benchmarks/env_throughput.py
    # --compile). mugen-train turns it on (mugen_rl.config_types)
    compile: bool = False
    # SAME_STEP autoreset's final observations (info["final_obs"]): one more observation pass on
    # steps where an env ends. Gymnasium users and off-policy learners need them; mugen-train's
    # MuGen and PPO runners do not read them and turn them off
    final_obs: bool = True

    @classmethod
    def from_dict(cls, d: dict | None) -> EnvConfig:
        """Build from a plain (e.g. JSON) dict of overrides; an unknown key or a value out of range
        is an error naming it."""
        cfg = cls()
        _apply_overrides(cfg, d or {}, "EnvConfig")
        cfg.validate()
        return cfg

    def validate(self) -> None:
        """`ValueError` naming the first field whose value cannot work."""
        def need(ok: bool, field: str, what: str):
            if not ok:
                raise ValueError(f"EnvConfig.{field} must be {what}, got {getattr(self, field)!r}")

        def is_int(v) -> bool:
            return isinstance(v, int) and not isinstance(v, bool)

        need(is_int(self.substeps) and self.substeps >= 1, "substeps", "an integer >= 1")
        need(is_int(self.max_episode_length) and self.max_episode_length >= 1, "max_episode_length", "an integer >= 1")
        need(self.segment_length is None or (is_int(self.segment_length) and self.segment_length >= 2),
             "segment_length", "None or an integer >= 2")
        need(is_int(self.teacher_history) and self.teacher_history >= 0, "teacher_history", "an integer >= 0")
        need(is_int(self.student_history) and self.student_history >= 0, "student_history", "an integer >= 0")
        need(isinstance(self.student_last_action, bool), "student_last_action", "true or false")
        try:
            check_lookahead(self.student_goal_lookahead)
        except ValueError:
            need(False, "student_goal_lookahead", "a list of increasing ints >= 1")
        for name in ("control_dt", "action_clip"):
            need(isinstance(getattr(self, name), (int, float)) and getattr(self, name) > 0, name, "a number > 0")
        for name in ("termination_height", "termination_margin"):
            v = getattr(self, name)
            need(isinstance(v, (int, float)) and v == v, name, "a number")
        w = self.reward.termination_weight
        if not (isinstance(w, (int, float)) and w >= 0):  # a size, charged as -w: Isaac Lab writes it -200
            raise ValueError(f"EnvConfig.reward.termination_weight must be a number >= 0 (the penalty's size, "
                             f"charged as its negative), got {w!r}")
        need(self.physics in PHYSICS, "physics", f"one of {PHYSICS}")
        need(self.nthread is None or (is_int(self.nthread) and self.nthread >= 1), "nthread", "None or an integer >= 1")


def _apply_overrides(obj, overrides: dict, path: str) -> None:
    """Set dataclass fields from a nested dict, recursing into nested dataclasses."""
    for key, value in overrides.items():
        if not hasattr(obj, key):
            raise KeyError(f"{path} has no field {key!r}")
        current = getattr(obj, key)
        if isinstance(value, dict) and hasattr(current, "__dataclass_fields__"):
            _apply_overrides(current, value, f"{path}.{key}")
        else:
            setattr(obj, key, value)
