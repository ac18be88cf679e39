"""Choosing the teacher that ms2 freezes, by evaluation on the training motions (not in the paper).

Sec. "Training Schedule" freezes the teacher and the codebook at ms2 for the rest of the run: the
student distils from whichever teacher the last Warm-up iteration left. That teacher is one draw
of a noisy process. On `g1_walk` a seed-0 run's teachers, 50 iterations apart in the Warm-up
stage, track one clip with SR 0.69, 0.39, 0.94, 0.17, 0.77, 0.89, 0.03, and the teachers frozen at
ms2 by runs of one `g1_lafan1_ablation` recipe range from SR 0.53 to 0.89 on the seen clips (the
model cards). With ``algorithm.teacher_selection_window`` W > 0 the runner scores a candidate
every ``teacher_selection_every`` iterations over the last W before ms2 (ms2 included): the
teacher that would be frozen there (`MuGen.teacher_average`, which with
``teacher_average_decay`` 0 is the teacher itself) together with the shared codebook. The score
is the evaluation protocol's (`mugen_rl.evaluation`) on the run's own training motions:
``teacher_selection_envs`` envs per clip, Tab. domain, every clip from frame 0 to its end, one eval
seed for all candidates (common random numbers). At ms2 the best candidate (highest SR, then
time up; the later one on a tie) becomes the frozen teacher. It selects on the seen motions only,
never on a test set.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field


def candidate_iterations(ms2: int, window: int, every: int) -> list[int]:
    """Finished-iteration counts after which a candidate is scored: ms2, ms2 - every, ... down to
    ms2 - window (and not below 1), in increasing order; empty for window 0."""
    if window <= 0:
        return []
    return sorted(range(ms2, max(ms2 - window, 1) - 1, -every))


@dataclass
class TeacherSelection:
    """The candidates scored so far and the best one's state (`MuGen.teacher_average`'s state
    dict, the codebook included; dropped once frozen at ms2); saved in checkpoints so that a
    resumed run keeps them."""

    iterations: list[int]
    scores: dict[int, dict] = field(default_factory=dict)  # iteration -> {"SR", "alive_fraction"}
    best_iteration: int | None = None
    best_state: dict | None = None

    @property
    def last(self) -> int | None:
        return self.iterations[-1] if self.iterations else None

    def is_candidate(self, done: int) -> bool:
        return done in self.iterations and done not in self.scores

    def consider(self, done: int, score: dict, state: dict) -> bool:
        """Record the candidate after `done` iterations; keep its state if it is the best so far
        (a tie goes to the later, i.e. this, one). Returns whether it is the best."""
        self.scores[done] = {"SR": float(score["SR"]), "alive_fraction": float(score["alive_fraction"])}
        key = lambda s: (s["SR"], s["alive_fraction"])  # noqa: E731
        if self.best_iteration is None or key(self.scores[done]) >= key(self.scores[self.best_iteration]):
            self.best_iteration = done
            self.best_state = {k: v.detach().clone() for k, v in state.items()}
            return True
        return False

    def state_dict(self) -> dict:
        return {"iterations": list(self.iterations), "scores": {str(k): dict(v) for k, v in self.scores.items()},
                "best_iteration": self.best_iteration, "best_state": self.best_state}

    def load_state_dict(self, state: dict) -> None:
        self.scores = {int(k): dict(v) for k, v in state["scores"].items()}
        self.best_iteration = state["best_iteration"]
        self.best_state = copy.copy(state["best_state"])
