"""The task registry: one place per task for its motions and env config (its trainer settings:
`mugen_rl.tasks`).

| task | motions | source |
|---|---|---|
| ``g1_walk`` | the built-in gait library (`motion/builtin.py`), 2 clips held out as unseen | generated, no download |
| ``g1_lafan1_ablation`` | Tab. dataset2: 5 train, 3 test segments + ``walk_straight``; a disjoint test set | LAFAN1 |
| ``g1_lafan1_locomotion`` | paper Tab. dataset: the 14 walk/run clips; test and disjoint sets below | LAFAN1 |

LAFAN1 tasks read Unitree's retargeted CSVs (the ``g1/`` folder of Unitree's
"LAFAN1_Retargeting_Dataset") from ``--motion-dir`` or ``$MUGEN_MOTION_DIR``.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field

from mugen_gym.motion.clip import MotionClip
from mugen_gym.motion.library import MotionLibrary, default_cache_dir

MOTION_DIR_ENV = "MUGEN_MOTION_DIR"
#: a LAFAN1 task's motion spec naming a built-in gait (`motion/builtin.py`), e.g. "builtin:turn_left"
BUILTIN_PREFIX = "builtin:"


class UnknownTaskError(KeyError):
    def __str__(self):
        return str(self.args[0])


@dataclass
class Task:
    """A named training setup (mjlab-style task config): its motions and env overrides."""

    name: str
    description: str
    source: str  # "builtin" or "lafan1"
    train_motions: tuple[str, ...]
    test_motions: tuple[str, ...] = ()
    #: a second test set sharing no frame and no subject with the training motions
    disjoint_motions: tuple[str, ...] = ()
    env: dict = field(default_factory=dict)  # EnvConfig overrides

    def motions(self, split: str) -> tuple[str, ...]:
        """The motion specs of a split: "train", "test" or "disjoint"."""
        splits = {"train": self.train_motions, "test": self.test_motions, "disjoint": self.disjoint_motions}
        if split not in splits:
            raise ValueError(f"unknown split {split!r}; expected one of {', '.join(splits)}")
        return splits[split]

    def clips(self, split: str = "train", motion_dir: str | None = None) -> list[MotionClip]:
        names = self.motions(split)
        if self.source == "builtin":
            from mugen_gym.motion.builtin import builtin_clip

            return [builtin_clip(n) for n in names]
        directory = resolve_motion_dir(motion_dir, self.name)
        return [_lafan1_motion(directory, n) for n in names]

    def build_library(self, robot, motion_dir: str | None = None, device: str = "cpu",
                      split: str = "train") -> MotionLibrary:
        return MotionLibrary.from_clips(self.clips(split, motion_dir), robot, device=device,
                                        cache_dir=default_cache_dir())


def resolve_motion_dir(motion_dir: str | None, task: str) -> str:
    directory = motion_dir or os.environ.get(MOTION_DIR_ENV)
    if not directory or not os.path.isdir(directory):
        where = f"{directory!r} is not a directory" if directory else "no motion directory given"
        raise FileNotFoundError(
            f"task {task!r} needs the LAFAN1 G1 motions: {where}. Download Unitree's LAFAN1 retargeting "
            f"dataset (its g1/ folder of CSVs) and pass --motion-dir DIR or set {MOTION_DIR_ENV}=DIR")
    return directory


def _lafan1_motion(directory: str, spec: str) -> MotionClip:
    from mugen_gym.motion.csv_io import load_lafan1_csv, load_segment
    from mugen_gym.motion.loop import find_gait_cycle, loop_gait_cycle

    if spec.startswith(BUILTIN_PREFIX):  # a generated gait in a LAFAN1 task's test set
        from mugen_gym.motion.builtin import builtin_clip

        return builtin_clip(spec[len(BUILTIN_PREFIX):])
    if spec == "walk_straight":
        # paper App. dataset: "created by looping a single gait cycle", 1590 frames (Tab. dataset2);
        # we take the cycle at frame 800 of walk1_subject1, where the walker goes straight
        clip = load_lafan1_csv(os.path.join(directory, "walk1_subject1.csv"))
        start, stop = find_gait_cycle(clip, 800)
        repeats = -(-1590 // (stop - start))
        # straightened: the raw cycle turns -0.057 rad per repetition (about 124 degrees over the clip)
        looped = loop_gait_cycle(clip, start, stop, repeats, name="walk_straight", straight=True)
        return looped.slice(0, 1590) if looped.num_frames > 1590 else looped
    return load_segment(directory, spec)


_ABLATION_TRAIN = ("walk1_subject1_100_1170", "walk1_subject5_5740_6830", "walk1_subject5_80_1715",
                   "walk1_subject1_2460_3680", "walk3_subject5_320_1410")
_ABLATION_TEST = ("walk1_subject1_2480_2591", "walk1_subject1_2657_3117", "walk1_subject1_5344_5772",
                  "walk_straight")
# The paper's test segments lie inside its training segments (2480_2591 and 2657_3117 inside
# 2460_3680, walk_straight's cycle inside 100_1170), so a second test set: 30 s (frames 900-1800,
# past each take's start) of the first take of each LAFAN1 subject the training never saw
# (subjects 2, 3, 4), chosen by that rule and not by how well any policy tracks it.
_ABLATION_DISJOINT = ("walk1_subject2_900_1800", "walk2_subject3_900_1800", "walk2_subject4_900_1800")
# The locomotion task trains on every LAFAN1 clip of the paper's Tab. dataset, so no LAFAN1 frame is
# left to test on unseen: its test set is the paper's Tab. dataset2 test segments (inside its
# training clips, i.e. seen motion cut where the paper cuts it) and its disjoint set the built-in
# gaits (generated, `motion/builtin.py`), all of them, the only motion here no training frame comes from.
_LOCOMOTION = ("walk2_subject4", "walk2_subject3", "walk3_subject2", "walk1_subject5", "walk2_subject1",
               "walk1_subject1", "walk3_subject5", "walk4_subject1", "walk1_subject2", "walk3_subject3",
               "run2_subject4", "run1_subject5", "run2_subject1", "run1_subject2")
_BUILTIN_TEST = ("walk_fwd_0.9", "turn_right")
# adaptive start-state sampling: part of g1_walk's recipe (its trainer settings: mugen_rl/tasks.py)
_G1_WALK_ENV = {"adaptive_sampling": {"enabled": True}}


def _builtin_all() -> tuple[str, ...]:
    from mugen_gym.motion.builtin import BUILTIN_CLIP_NAMES

    return tuple(BUILTIN_PREFIX + n for n in BUILTIN_CLIP_NAMES)


def _builtin_train() -> tuple[str, ...]:
    from mugen_gym.motion.builtin import BUILTIN_CLIP_NAMES

    return tuple(n for n in BUILTIN_CLIP_NAMES if n not in _BUILTIN_TEST)


def _make_tasks() -> dict[str, Task]:
    return {t.name: t for t in (
        Task("g1_walk", "built-in gaits: walk at 0.3-1.2 m/s, backward, sideways, turning, crouching, standing",
             "builtin", _builtin_train(), _BUILTIN_TEST, env=_G1_WALK_ENV),
        Task("g1_lafan1_ablation", "paper Tab. dataset2 (about 200 s of walking; 90 s test)", "lafan1",
             _ABLATION_TRAIN, _ABLATION_TEST, _ABLATION_DISJOINT, env=_G1_WALK_ENV),
        Task("g1_lafan1_locomotion", "paper Tab. dataset (14 LAFAN1 walk and run clips, one hour)", "lafan1",
             _LOCOMOTION, _ABLATION_TEST, _builtin_all(), env=_G1_WALK_ENV),
    )}


def task_names() -> list[str]:
    return list(_make_tasks())


def get_task(name: str) -> Task:
    tasks = _make_tasks()
    if name not in tasks:
        raise UnknownTaskError(f"unknown task {name!r}; known tasks: {', '.join(tasks)}")
    return tasks[name]
