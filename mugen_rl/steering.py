"""Steering reference-free generation with a velocity command (beyond the paper, which generates
without one; issue #17's demo).

`Steering` drives a policy's `steer` (`mugen_rl.checkpoints.LoadedPolicy.steer`: among the
prior's likeliest codes, the one whose world-model look-ahead brings the root's (v_x, v_y, yaw
rate) closest to a target; or a skill policy's code for a command,
`mugen_rl.skills.SkillLoadedPolicy`) step by step, with memory:

- the previous step's codes, for a policy with a ``transition_prior`` (p(k | s, k_prev),
  `mugen_rl.code_transitions`), as `LoadedPolicy.generate` uses them;
- **integral action**: the target is ``command + gain * (command - recent)``, ``recent`` the
  root's (v_x, v_y, yaw rate) averaged over about the last ``horizon_s`` seconds (an exponential
  average, started at the command). The world model's one-step yaw rate is biased (on
  `g1_lafan1_locomotion` it predicts +0.08 rad/s where the robot turns at -0.05) and a
  look-ahead cannot see what persists; a target that grows with the recent error corrects a
  steady turn, sideways drift or lack of speed. ``gain=0``: the look-ahead alone;
- an **uprightness** term: each candidate's cost adds ``upright_weight`` times its predicted root
  tilt (1 - cos), so that among codes that move alike the one the world model sees staying
  upright wins (on the shipped locomotion model at 0.5 m/s, 64 envs, eval seeds 0 / 1: 97% / 98%
  up for 20 s against 92% / 77% without it, command error 0.11 / 0.10 either way).

Defaults (`DEFAULT_*`) from one comparison on the shipped locomotion model
(``models/g1_lafan1_locomotion/finetune_continued2_soup``, its card): command error 0.113 / 0.103
at 0.5 m/s where one step of look-ahead without the integral gave 0.185 / 0.184.
"""

from __future__ import annotations

from dataclasses import dataclass

from torch import Tensor

from mugen_rl.checkpoints import root_velocity_command

DEFAULT_GAIN = 1.0
DEFAULT_HORIZON_S = 1.0
DEFAULT_LOOKAHEAD = 8  # control steps each candidate code is held through the world model
DEFAULT_UPRIGHT_WEIGHT = 2.0  # of the predicted root tilt in the candidates' cost


@dataclass
class Steering:
    """Per-step actions that follow `command` (N, 3) from `policy`; `act` once per control step
    of `dt` seconds, `reset` after restarting the envs (the previous codes and the average
    start afresh)."""

    policy: object
    command: Tensor
    dt: float
    candidates: int = 8
    gain: float = DEFAULT_GAIN
    lookahead: int = DEFAULT_LOOKAHEAD
    upright_weight: float = DEFAULT_UPRIGHT_WEIGHT
    horizon_s: float = DEFAULT_HORIZON_S

    def __post_init__(self):
        if self.gain < 0 or self.upright_weight < 0 or self.lookahead < 1 or not self.horizon_s > 0 \
                or self.candidates < 1:
            raise ValueError(f"Steering: gain and upright_weight must be >= 0, lookahead and candidates >= 1 and "
                             f"horizon_s > 0; got {self.gain}, {self.upright_weight}, {self.lookahead}, "
                             f"{self.candidates}, {self.horizon_s}")
        self.reset()

    def reset(self) -> None:
        self.prev_codes: Tensor | None = None
        self.recent = self.command.clone()

    def target(self) -> Tensor:
        """The velocity the look-ahead aims at this step (N, 3)."""
        return self.command + self.gain * (self.command - self.recent)

    def act(self, student_obs: Tensor, body_state) -> tuple[Tensor, Tensor]:
        """(actions, codes) for this step from the simulator's `body_state`
        (`mugen_gym.kinematics.BodyState`, (N, B)), whose root velocity updates the average first."""
        alpha = min(1.0, self.dt / self.horizon_s)
        self.recent = self.recent + alpha * (root_velocity_command(body_state) - self.recent)
        action, self.prev_codes = self.policy.steer(student_obs, body_state, self.target(), self.candidates,
                                                    prev_codes=self.prev_codes, lookahead=self.lookahead,
                                                    upright_weight=self.upright_weight)
        return action, self.prev_codes
