"""The committed checkpoints under models/: they load safely, match their model cards, act, and
`--resume` continues them."""

import glob
import json
from pathlib import Path

import pytest
import torch

from mugen_gym.env import MuGenG1TrackingVecEnv
from mugen_rl.checkpoints import load_policy
from mugen_rl.evaluation import eval_env_config
from runners.train import main

MODELS = Path(__file__).resolve().parents[1] / "models"
MODEL_DIR = MODELS / "g1_walk"
CHECKPOINT = MODEL_DIR / "mugen_g1_walk.pt"
LAFAN1_CHECKPOINT = MODELS / "g1_lafan1_ablation" / "mugen.pt"
LOCOMOTION_CHECKPOINT = MODELS / "g1_lafan1_locomotion" / "mugen_g1_lafan1_locomotion.pt"


#: each shipped checkpoint and the folder of its model card and config.json
CARDS = {CHECKPOINT: MODEL_DIR, LAFAN1_CHECKPOINT: LAFAN1_CHECKPOINT.parent,
         LAFAN1_CHECKPOINT.parent / "mugen_hs0.pt": LAFAN1_CHECKPOINT.parent / "vq_hs0",
         LAFAN1_CHECKPOINT.parent / "mlp_hs0.pt": LAFAN1_CHECKPOINT.parent / "mlp_hs0",
         LAFAN1_CHECKPOINT.parent / "mugen_estimator.pt": LAFAN1_CHECKPOINT.parent / "estimator",
         LOCOMOTION_CHECKPOINT: LOCOMOTION_CHECKPOINT.parent}


@pytest.mark.parametrize("path", [p for p in CARDS if p.exists()], ids=lambda p: p.name)
def test_model_card_matches_the_checkpoint(path):
    ckpt = torch.load(path, weights_only=True)  # no pickled code in a shipped file
    config = json.loads((CARDS[path] / "config.json").read_text())
    assert ckpt["config"] == config and ckpt["iter"] == config["max_iterations"]
    card = (CARDS[path] / "README.md").read_text()
    assert f"iteration {ckpt['iter']}" in card and f"mugen-train --task {config['task']}" in card
    assert f"{ckpt['env_steps']:,} env steps" in card
    if config["algo"] != "mugen":
        assert f"--algo {config['algo']}" in card
    if config["env"]["student_history"] != 5:
        assert f"--student-history {config['env']['student_history']}" in card


@pytest.mark.parametrize("card_dir", [LAFAN1_CHECKPOINT.parent, LAFAN1_CHECKPOINT.parent / "vq_hs0",
                                      LAFAN1_CHECKPOINT.parent / "mlp_hs0", LAFAN1_CHECKPOINT.parent / "estimator"],
                         ids=lambda p: p.name)
def test_lafan1_model_card_numbers_come_from_its_report(card_dir):
    """The card's headline SRs are the means over the two eval seeds in the report beside it."""
    report = json.loads((card_dir / "eval_paper_table.json").read_text())
    card = (card_dir / "README.md").read_text()
    student = next(r for r in report["rows"] if r["role"] == "student")
    assert [r["model"]["iteration"] for r in student["reports"]] == [1400, 1400]
    for key in ("seen", "unseen", "unseen_disjoint"):
        mean = sum(r[key]["SR"] for r in student["reports"]) / 2
        assert f"**{mean:.3f}**" in card, key


@pytest.mark.parametrize("role", ["teacher", "student"])
def test_committed_policy_acts_on_the_env(role):
    policy = load_policy(str(CHECKPOINT), role)
    env = MuGenG1TrackingVecEnv(4, task="g1_walk", cfg=eval_env_config(policy, 300))
    obs = env.reset_tensors(seed=0, options={"clip": "walk_fwd_0.6"})
    fell = torch.zeros(4, dtype=torch.bool)
    for _ in range(90):  # 3 s: holding the default pose falls after about 2 s, open-loop replay 1.3 s
        with torch.no_grad():
            action, _ = policy.act(obs)
        assert action.shape == (4, 23) and torch.isfinite(action).all()
        obs, _, terminated, _, _ = env.step_tensors(action)
        fell |= terminated
    assert not fell.any()
    env.close()


def test_resume_continues_the_committed_checkpoint(tmp_path):
    it = torch.load(CHECKPOINT, weights_only=True)["iter"]
    logs = tmp_path / "runs"
    assert main(["--task", "g1_walk", "--resume", str(CHECKPOINT), "--num-envs", "4",
                 "--max-iterations", str(it + 1), "--log-dir", str(logs), "--run-name", "more"]) == 0
    (run,) = glob.glob(str(logs / "g1_walk" / "*_more"))
    assert torch.load(Path(run) / f"model_{it + 1}.pt", weights_only=True)["iter"] == it + 1


@pytest.mark.shared
def test_lafan1_teacher_walks_a_lafan1_clip(shared_dir):
    policy = load_policy(str(LAFAN1_CHECKPOINT), "teacher")
    env = MuGenG1TrackingVecEnv(2, task="g1_lafan1_ablation", motion_dir=str(shared_dir / "motions/lafan1_g1"),
                                cfg=eval_env_config(policy, 1100))
    obs = env.reset_tensors(seed=0, options={"clip": "walk1_subject1[100:1170]"})
    fell = torch.zeros(2, dtype=torch.bool)
    for _ in range(90):
        with torch.no_grad():
            action, _ = policy.act(obs)
        obs, _, terminated, _, _ = env.step_tensors(action)
        fell |= terminated
    assert not fell.any()
    env.close()


#: the PPO rows: at MuGen's env steps, at its minutes (run with a larger --max-iterations, stopped by time),
#: the PPO fine-tuning of MuGen's students (--student-from), and weight averages of them (mugen-average)
PPO_DIRS = [LAFAN1_CHECKPOINT.parent / name
            for name in ("ppo", "ppo_wall", "finetune", "finetune_estimator", "finetune_estimator_swa",
                         "finetune_estimator_soup", "finetune_estimator_wise")]


@pytest.mark.parametrize("ppo_dir", PPO_DIRS, ids=lambda d: d.name)
def test_ppo_row_matches_its_card_and_report(ppo_dir):
    """rsl-rl's checkpoint (iter = last finished index), its config, the card's command and env
    steps, and the card's headline SRs against the report beside it."""
    if not (ppo_dir / "model.pt").exists():
        pytest.skip(f"no shipped PPO row {ppo_dir.name}")
    ckpt = torch.load(ppo_dir / "model.pt", weights_only=True)
    config = json.loads((ppo_dir / "config.json").read_text())
    card = (ppo_dir / "README.md").read_text()
    iterations = ckpt["iter"] + 1
    assert config["algo"] == "ppo" and iterations <= config["max_iterations"]
    assert f"iteration {iterations}" in card
    for flag in (f"--task {config['task']}", "--algo ppo", f"--num-envs {config['num_envs']}",
                 f"--max-iterations {iterations}"):
        assert flag in card, flag
    steps = iterations * config["num_envs"] * config["num_steps_per_env"]
    assert f"{steps:,} env steps" in card
    averaged = (ckpt.get("infos") or {}).get("averaged_iterations")
    assert bool(averaged) == ppo_dir.name.endswith(("_swa", "_soup", "_wise")), \
        "averaged actors ship in *_swa / *_soup / *_wise"
    if averaged:  # an actor averaged by mugen-average: the card's command names the same checkpoints
        assert "mugen-average --run" in card and f"--from {averaged[0]} --to {averaged[-1]}" in card
    start_weight = ckpt["infos"].get("start_weight") if averaged else None
    assert (start_weight is not None) == ppo_dir.name.endswith("_wise"), "WiSE-FT actors ship in *_wise"
    if start_weight is not None:  # and its weight against the fine-tuning's start
        assert f"--alpha {1 - start_weight:g}" in card
    report = json.loads((ppo_dir / "eval_paper_table.json").read_text())["rows"][0]["reports"]
    assert [r["model"]["rsl_rl_iter"] for r in report] == [ckpt["iter"]] * 2
    for key in ("seen", "unseen", "unseen_disjoint"):
        assert f"**{sum(r[key]['SR'] for r in report) / 2:.3f}**" in card, key


def test_the_generation_benchmark_defaults_to_the_shipped_locomotion_model():
    from conftest import benchmark_module

    generation = benchmark_module("generation")
    assert Path(generation.DEFAULT_CHECKPOINT) == LOCOMOTION_CHECKPOINT
    policy = load_policy(str(LOCOMOTION_CHECKPOINT))
    assert policy.prior is not None and policy.num_codes == 256 and policy.config["task"] == "g1_lafan1_locomotion"


SKILLS_DIR = LOCOMOTION_CHECKPOINT.parent / "skills"


def test_skill_policy_matches_its_card_and_reports():
    """The shipped skill policy (algo skills): rsl-rl's checkpoint over the shipped locomotion
    codebook (named relative to itself), its card's command and env steps, and every survival
    in its generation reports quoted by the card."""
    from mugen_rl.skills import SkillLoadedPolicy

    if not (SKILLS_DIR / "model.pt").exists():
        pytest.skip("no shipped skill policy")
    ckpt = torch.load(SKILLS_DIR / "model.pt", weights_only=True)
    config = json.loads((SKILLS_DIR / "config.json").read_text())
    card = (SKILLS_DIR / "README.md").read_text()
    iterations = ckpt["iter"] + 1
    assert config["algo"] == "skills" and config["skills_from"] == "../mugen_g1_lafan1_locomotion.pt"
    for text in (f"iteration {iterations}", "--algo skills", f"--num-envs {config['num_envs']}",
                 f"{iterations * config['num_envs'] * config['num_steps_per_env']:,} env steps"):
        assert text in card, text
    policy = load_policy(str(SKILLS_DIR / "model.pt"))
    assert isinstance(policy, SkillLoadedPolicy) and Path(policy.path).resolve() == LOCOMOTION_CHECKPOINT
    reports = sorted(SKILLS_DIR.glob("generation_*.json"))
    assert reports
    for path in reports:
        r = json.loads(path.read_text())
        assert f"{r['survival']:.3f}" in card and f"{r['command_error']:.3f}" in card, path.name


LOCOMOTION_SOUP_DIR = LOCOMOTION_CHECKPOINT.parent / "finetune_estimator_soup"


def shipped_locomotion_average(folder, missing: str) -> tuple[dict, dict, str]:
    """(checkpoint, config, card) of a shipped average of locomotion PPO fine-tunings (skips the
    test with `missing` when it is not shipped); its config is a ppo run's on the task."""
    if not (folder / "model.pt").exists():
        pytest.skip(missing)
    config = json.loads((folder / "config.json").read_text())
    assert config["algo"] == "ppo" and config["task"] == "g1_lafan1_locomotion"
    return torch.load(folder / "model.pt", weights_only=True), config, (folder / "README.md").read_text()


def test_locomotion_soup_matches_its_card_and_reports():
    """The shipped locomotion soup: an average of rsl-rl checkpoints of two fine-tuning runs of
    the shipped student (its card's commands, iterations and env steps), and its card's headline
    SRs (all clips, walks, runs; mean of the two eval seeds) against the protocol reports beside it."""
    ckpt, config, card = shipped_locomotion_average(LOCOMOTION_SOUP_DIR, "no shipped locomotion soup")
    iterations = ckpt["iter"] + 1
    averaged = ckpt["infos"]["averaged_iterations"]
    assert iterations == 1501
    assert averaged == list(range(800, 1501, 50)) * 2  # each run's 800, 850, ..., 1500
    runs = {c.split("/")[0] for c in ckpt["infos"]["averaged_checkpoints"]}
    assert sorted(r.rsplit("_", 1)[1] for r in runs) == ["s0", "s1"]
    for text in (f"iteration {iterations}", "--algo ppo", f"--num-envs {config['num_envs']}",
                 f"--max-iterations {iterations}", "mugen-average --run", "--from 800 --to 1500",
                 f"{iterations * config['num_envs'] * config['num_steps_per_env']:,} env steps"):
        assert text in card, text
    assert_headline_srs(LOCOMOTION_SOUP_DIR, card)


def assert_headline_srs(folder, card: str, seeds: tuple[int, ...] = (0, 1)) -> None:
    """A locomotion card's headline SRs (seen: all clips, walks, runs; mean over `seeds`) are
    those of the whole-clip protocol reports beside it (``eval_s<seed>.json``)."""
    reports = [json.loads((folder / f"eval_s{s}.json").read_text()) for s in seeds]
    assert [r["protocol"]["seed"] for r in reports] == list(seeds)
    assert all(r["protocol"]["max_frames"] is None for r in reports)  # whole clips: the protocol
    seen = [r["seen"] for r in reports]
    for value in (sum(s["SR"] for s in seen), sum(s["gaits"]["walk"]["SR"] for s in seen),
                  sum(s["gaits"]["run"]["SR"] for s in seen)):
        assert f"**{value / len(seeds):.3f}**" in card, value / len(seeds)


#: the continued fine-tunings: folder, the checkpoint they resumed, its iterations, the averaged iterations
LOCOMOTION_CONTINUED = {
    "finetune_continued": ("finetune_estimator_soup", 1501, [*range(2300, 2801, 50), 2801]),
    "finetune_continued2": ("finetune_continued", 2802, [*range(3800, 4351, 50), 4380]),
}


@pytest.mark.parametrize("name", sorted(LOCOMOTION_CONTINUED))
def test_locomotion_continued_matches_its_card_and_reports(name):
    """A continued fine-tuning: an average of one run's checkpoints, resumed from a shipped
    average (its card's commands, iterations and env steps, its falls per minute)."""
    folder = LOCOMOTION_CHECKPOINT.parent / name
    resumed, start, averaged = LOCOMOTION_CONTINUED[name]
    ckpt, config, card = shipped_locomotion_average(folder, f"no shipped {name}")
    iterations = ckpt["iter"] + 1
    assert iterations == averaged[-1] + 1
    assert ckpt["infos"]["averaged_iterations"] == averaged
    assert len({c.split("/")[0] for c in ckpt["infos"]["averaged_checkpoints"]}) == 1  # one run
    new_steps = (iterations - start) * config["num_envs"] * config["num_steps_per_env"]  # after the resumed file's
    for text in (f"iteration {iterations}", f"--resume models/g1_lafan1_locomotion/{resumed}/model.pt",
                 f"{config['num_envs']} envs", f"mugen-average --run <run> --from {averaged[0]}",
                 f"{new_steps:,} env steps"):
        assert text in card, text
    assert_headline_srs(folder, card)
    walks = [json.loads((folder / f"eval_s{s}.json").read_text())["seen"]["gaits"]["walk"] for s in (0, 1)]
    assert f"{sum(w['falls_per_min'] for w in walks) / 2:.3f} falls per minute" in card


def test_locomotion_continued_soup_matches_its_card_and_reports():
    """The two-seed soup of the second continuation: the same window of two runs resumed from
    one file (seeds 3 and 6), its card's commands and env steps, its headline SRs."""
    folder = LOCOMOTION_CHECKPOINT.parent / "finetune_continued2_soup"
    resumed, start, window = LOCOMOTION_CONTINUED["finetune_continued2"]
    ckpt, config, card = shipped_locomotion_average(folder, "no shipped finetune_continued2_soup")
    assert ckpt["iter"] + 1 == window[-1] + 1 and ckpt["infos"]["averaged_iterations"] == window * 2
    runs = sorted({c.split("/")[0] for c in ckpt["infos"]["averaged_checkpoints"]})
    assert len(runs) == 2 and runs[1].endswith("_s6")
    new_steps = (window[-1] + 1 - start) * config["num_envs"] * config["num_steps_per_env"]
    for text in (f"iteration {window[-1] + 1}", f"--resume models/g1_lafan1_locomotion/{resumed}/model.pt",
                 "--seed 6", f"--from {window[0]} --to {window[-1]}", f"{new_steps:,} env steps"):
        assert text in card, text
    assert_headline_srs(folder, card)
    assert_generation_reports(folder, card)


def assert_generation_reports(folder, card: str) -> int:
    """A fine-tuned locomotion student's generation reports (from the MuGen run's prior, this
    decoder) are in its card, and its ``transition_prior.pt`` loads over its codebook; returns
    how many reports there are."""
    reports = sorted(folder.glob("generation_*.json"))
    assert reports
    for path in reports:
        r = json.loads(path.read_text())
        assert Path(r["prior_from"]).name == LOCOMOTION_CHECKPOINT.name, path.name  # absolute where it ran
        assert f"{r['survival']:.3f}" in card and f"{r['distance_m']:.2f}" in card, path.name
    from mugen_rl.code_transitions import load as load_transition_prior
    from mugen_rl.finetune import with_finetuned_student

    policy = with_finetuned_student(load_policy(str(LOCOMOTION_CHECKPOINT)), load_policy(str(folder / "model.pt")))
    assert load_transition_prior(str(folder / "transition_prior.pt"), policy).code_emb.num_embeddings == 256
    return len(reports)


#: the fall-rate continuations of the continued soup: folder, the seeds of the runs averaged
LOCOMOTION_RATE = {"finetune_rate_wise": (7,), "finetune_rate_soup": (7, 8)}


@pytest.mark.parametrize("name", sorted(LOCOMOTION_RATE))
def test_locomotion_rate_averages_match_their_cards_and_reports(name):
    """The fall-rate continuations of the continued soup (one seed, then a two-seed soup): the
    window 5400..6380 of each run averaged, half-way back to that soup (WiSE-FT toward an
    explicit start), their cards' commands and env steps, headline SRs and generation reports."""
    folder = LOCOMOTION_CHECKPOINT.parent / name
    ckpt, config, card = shipped_locomotion_average(folder, f"no shipped {name}")
    seeds = LOCOMOTION_RATE[name]
    window, start = [*range(5400, 6351, 50), 6380], 4381  # the soup's iterations: where the runs went on
    assert ckpt["iter"] + 1 == 6381 and ckpt["infos"]["averaged_iterations"] == window * len(seeds)
    assert ckpt["infos"]["start_weight"] == 0.5
    assert len({c.split("/")[0] for c in ckpt["infos"]["averaged_checkpoints"]}) == len(seeds)
    assert config["env"]["adaptive_sampling"]["weighting"] == "rate"
    soup = "models/g1_lafan1_locomotion/finetune_continued2_soup/model.pt"
    new_steps = (6381 - start) * config["num_envs"] * config["num_steps_per_env"]  # per run
    for text in (f"--resume {soup}", "--max-iterations 6381", *(f"--seed {s}" for s in seeds),
                 "env.adaptive_sampling.weighting=rate", "--from 5381", "--alpha 0.5", f"--start {soup}",
                 f"{new_steps:,}"):
        assert text in card, text
    assert_headline_srs(folder, card)
    walks = [json.loads((folder / f"eval_s{s}.json").read_text())["seen"]["gaits"]["walk"] for s in (0, 1)]
    assert f"{sum(w['falls_per_min'] for w in walks) / 2:.3f} falls per minute" in card
    reports = assert_generation_reports(folder, card)
    # sampled and steered at eval seeds 0 and 1; the two-seed soup also at seeds 2-9 (sampled) and 2-5 (steered)
    assert reports == (16 if name == "finetune_rate_soup" else 4)


def test_locomotion_lookahead_matches_its_card_and_reports():
    """The fall-rate soup continued with the student's goal also 3, 9 and 15 frames ahead (seed 15,
    resumed from its committed copy after a machine restart): the window 7800..8380 of the resumed
    run, half-way back to its grown start; its card's commands and env steps, its headline SRs over
    the six eval seeds, its unseen reports and its generation reports (its decoder, grown to the
    longer goal, in the MuGen run's student's place)."""
    folder = LOCOMOTION_CHECKPOINT.parent / "finetune_rate_ahead"
    ckpt, config, card = shipped_locomotion_average(folder, "no shipped finetune_rate_ahead")
    assert ckpt["iter"] == 8380 and ckpt["infos"]["averaged_iterations"] == [*range(7800, 8351, 50), 8380]
    assert ckpt["infos"]["start_weight"] == 0.5
    assert {c.split("/")[0] for c in ckpt["infos"]["averaged_checkpoints"]} == {
        "2026-12-25_11-06-29_finetune_rate_ahead_s15_resumed"}
    assert config["env"]["student_goal_lookahead"] == [3, 9, 15] and config["seed"] == 15
    soup = "models/g1_lafan1_locomotion/finetune_rate_soup/model.pt"
    for text in (f"--resume {soup}", "--max-iterations 8381", "--seed 15", "--max-iterations 6381",
                 "'env.student_goal_lookahead=[3,9,15]'", "--from 7781 --every 50 --alpha 0.5",
                 f"{2000 * config['num_envs'] * config['num_steps_per_env']:,} env steps"):
        assert text in card, text
    assert_headline_srs(folder, card, seeds=tuple(range(6)))
    reports = [json.loads((folder / f"eval_unseen_s{seed}.json").read_text()) for seed in (0, 1)]
    assert [r["protocol"]["seed"] for r in reports] == [0, 1]
    assert all(r["protocol"]["max_frames"] is None for r in reports)
    for name in ("unseen", "unseen_disjoint"):  # the card's row: SR, MJRE and MVE at eval seeds 0 / 1
        a, b = (r[name] for r in reports)
        row = f"| {a['SR']:.3f} / {b['SR']:.3f} | {a['MJRE']:.4f} / {b['MJRE']:.4f} | {a['MVE']:.3f} / {b['MVE']:.3f} |"
        assert row in card, (name, row)
    assert assert_generation_reports(folder, card) == 16  # sampled at eval seeds 0-9, steered at 0-5
