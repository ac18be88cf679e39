"""The task registry: names, motion sets of the paper's tables, clear errors."""

import glob
import json
from pathlib import Path

import numpy as np
import pytest

from mugen_gym.motion.builtin import BUILTIN_CLIP_NAMES, builtin_clip
from mugen_gym.tasks import UnknownTaskError, get_task, task_names


def test_registry_names():
    assert task_names() == ["g1_walk", "g1_lafan1_ablation", "g1_lafan1_locomotion"]
    with pytest.raises(UnknownTaskError, match="unknown task 'g1_fly'; known tasks: g1_walk, "):
        get_task("g1_fly")


def test_lafan1_task_without_data_says_how_to_get_it(monkeypatch, tmp_path):
    monkeypatch.delenv("MUGEN_MOTION_DIR", raising=False)
    with pytest.raises(FileNotFoundError, match="LAFAN1.*--motion-dir DIR or set MUGEN_MOTION_DIR"):
        get_task("g1_lafan1_ablation").clips()
    with pytest.raises(FileNotFoundError, match="is not a directory"):
        get_task("g1_lafan1_ablation").clips(motion_dir=str(tmp_path / "missing"))


def test_ablation_sets_match_paper_table(shared_dir):
    """Tab. dataset2: 6105 training frames; test segments 111 + 460 + 428 and the 1590-frame walk_straight."""
    task = get_task("g1_lafan1_ablation")
    motions = str(shared_dir / "motions/lafan1_g1")
    train = task.clips("train", motions)
    assert sum(c.num_frames for c in train) == 6105
    test = task.clips("test", motions)
    assert [c.num_frames for c in test] == [111, 460, 428, 1590]
    assert train[0].name == "walk1_subject1[100:1170]"


def test_ablation_disjoint_set_shares_no_subject_with_training(shared_dir):
    """The second unseen set: 30 s from each of three subjects that no training segment comes from."""
    task = get_task("g1_lafan1_ablation")
    clips = task.clips("disjoint", str(shared_dir / "motions/lafan1_g1"))
    assert [c.num_frames for c in clips] == [900, 900, 900]
    subjects = lambda specs: {spec.split("_")[1] for spec in specs if spec != "walk_straight"}  # noqa: E731
    assert subjects(task.train_motions) == {"subject1", "subject5"}
    assert subjects(task.disjoint_motions) == {"subject2", "subject3", "subject4"}
    with pytest.raises(ValueError, match="unknown split 'val'; expected one of train, test, disjoint"):
        task.motions("val")
    assert get_task("g1_walk").motions("disjoint") == ()


def test_locomotion_task_lists_the_14_clips(shared_dir, monkeypatch):
    task = get_task("g1_lafan1_locomotion")
    assert len(task.train_motions) == 14
    monkeypatch.setenv("MUGEN_MOTION_DIR", str(shared_dir / "motions/lafan1_g1"))
    frames = {c.name: c.num_frames for c in task.clips()}
    assert frames["run1_subject2"] == 7135 and frames["walk4_subject1"] == 4918
    # no LAFAN1 frame is left unseen: the disjoint set is every built-in gait, the same clips as g1_walk's
    assert task.test_motions == get_task("g1_lafan1_ablation").test_motions
    disjoint = task.clips("disjoint")
    assert [c.name for c in disjoint] == list(BUILTIN_CLIP_NAMES)
    turn = builtin_clip("turn_left")
    np.testing.assert_array_equal(disjoint[BUILTIN_CLIP_NAMES.index("turn_left")].joint_pos, turn.joint_pos)


@pytest.mark.parametrize("path", sorted(glob.glob(str(Path(__file__).resolve().parents[1] / "benchmarks" / "configs" /
                                                       "*.json"))), ids=lambda p: Path(p).name)
def test_benchmark_configs_resolve_against_the_current_defaults(path):
    """A config file that names a removed or misspelt key fails here, not at the start of a run."""
    from mugen_rl.config import resolve_config

    cfg = resolve_config("g1_walk", json.loads(Path(path).read_text()))
    assert cfg["task"] == "g1_walk"
