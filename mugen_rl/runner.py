"""`MuGenRunner`: collection, updates, logging and checkpoints (shaped like rsl-rl's OnPolicyRunner).

Each iteration (paper Alg. 1): collect ``num_steps_per_env`` steps from every env into
the replay buffer, the acting policy chosen per env and per step (teacher with the
schedule's probability P, else student); then the stage's minibatch updates
(`MuGen.updates_of`). Logs go to TensorBoard under rsl-rl 6's names (``Loss/...``,
``Performance/...``, ``Training/...``, ``Optimizer/...``, the env's ``Episode/...``,
``Episode_Reward/...`` and ``Episode_Termination/...``) plus ``WorldModel/...``,
``Codebook/...`` and ``Schedule/...`` (README, "Logs").

Checkpoints (``model_<iter>.pt``, written atomically) hold everything needed to resume
except the replay buffer, which refills: ``iter`` is the number of completed iterations
and a resumed `learn` starts there. They load with ``torch.load(weights_only=True)``.

Distributed (``WORLD_SIZE`` > 1, e.g. under torchrun; `mugen_rl.distributed`, rsl-rl's
convention): every rank runs this loop with its own envs, reset with seed + rank, and its own
replay buffer; `MuGen` keeps the networks identical. Rank 0 alone logs, prints and saves (the
``log_dir`` of the other ranks is ignored). ``Performance/total_env_steps`` and
``…/steps_per_second`` count the steps of all ranks (as rsl-rl's logger); the losses, episode
and codebook numbers are rank 0's.
"""

from __future__ import annotations

import copy
import math
import os
import random
import time
from collections.abc import Callable
from types import SimpleNamespace

import numpy as np
import torch
from torch import Tensor

from mugen_gym.files import atomic_path
from mugen_gym.kinematics import BodyState
from mugen_gym.observation_layout import ObservationLayout
from mugen_gym.robot import JOINT_NAMES
from mugen_rl import distributed
from mugen_rl.algorithm import STAGES, MuGen, eval_mode
from mugen_rl.buffer import ReplayBuffer
from mugen_rl.checkpoints import CHECKPOINT_FORMAT, CheckpointError, LoadedPolicy, load_checkpoint
from mugen_rl.config import deep_merge, default_config, env_steps_of, validate_config
from mugen_rl.evaluation import evaluate_library, set_report
from mugen_rl.logger import EpisodeLogger
from mugen_rl.plots import plot_history
from mugen_rl.teacher_selection import TeacherSelection, candidate_iterations

#: curves kept in memory (and in checkpoints) for curves.png: name -> logged scalar
CURVES = {
    "loss/world_model": "Loss/world_model", "loss/teacher": "Loss/teacher", "loss/teacher_rec": "Loss/teacher_rec",
    "loss/student": "Loss/student", "loss/student_bc": "Loss/student_bc", "SR": "Episode/survival",
    "MJRE": "Episode/mjre", "MVE": "Episode/mve", "wm_error": "WorldModel/error_horizon",
    "teacher_prob": "Schedule/teacher_prob", "fps": "Performance/steps_per_second",
    "episode_length": "Training/mean_episode_length",
    "perplexity": "Codebook/perplexity", "env_steps": "Performance/total_env_steps",
}


class InferencePolicy(torch.nn.Module):
    """obs (TensorDict / dict with the role's group, or a tensor) -> deterministic action (mean)."""

    def __init__(self, policy: torch.nn.Module, state_dim: int, group: str):
        super().__init__()
        self.policy, self.state_dim, self.group = policy, state_dim, group

    def forward(self, obs) -> Tensor:
        x = obs if isinstance(obs, Tensor) else obs[self.group]
        x = x.to(next(self.policy.parameters()).device)
        with torch.no_grad(), eval_mode(self.policy):
            return self.policy(x[..., :self.state_dim], x[..., self.state_dim:]).mean


def format_summary(s: dict) -> str:
    """One plain log line for an iteration summary (see `MuGenRunner.learn`)."""
    def f(key, fmt="{:.3f}"):
        v = s["scalars"].get(key)
        return "-" if v is None or not math.isfinite(v) else fmt.format(v)
    return (f"[it {s['it'] + 1}/{s['total']}] {s['stage']:<8} P={s['teacher_prob']:.2f} "
            f"fps={f('Performance/steps_per_second', '{:.0f}')} wm={f('Loss/world_model')} teacher={f('Loss/teacher')} "
            f"student={f('Loss/student')} ep_len={f('Training/mean_episode_length', '{:.0f}')} "
            f"SR={f('Episode/survival', '{:.2f}')} MJRE={f('Episode/mjre')} "
            f"(collect {s['collect_time']:.1f}s, learn {s['learn_time']:.1f}s)")


class MuGenRunner:
    """Trains MuGen on an `RslRlVecEnv` (``get_observations``, ``step``, ``sim_state``,
    ``reference_goal``, ``unwrapped``).

    Args:
        env: the vector env (`mugen_gym.rsl_rl_env.RslRlVecEnv`).
        train_cfg: a (partial) config, merged into `mugen_rl.config.default_config()`;
            not mutated. Its ``env`` section is replaced by the env's actual config.
        log_dir: run directory for TensorBoard, checkpoints and curves.png (None: none).
        device: torch device of the networks and the replay buffer.

    ``on_iteration``: a callable receiving each iteration's summary dict (``it``, ``total``,
    ``stage``, ``teacher_prob``, ``collect_time``, ``learn_time``, ``scalars``, ``notes``: the
    iteration's one-line messages, e.g. a scored teacher candidate), on every rank; by default
    rank 0 prints `format_summary` lines and the notes.
    """

    def __init__(self, env, train_cfg: dict | None, log_dir: str | None = None, device: str = "cpu"):
        import dataclasses

        self.env = env
        self.device = distributed.device_for(device)
        self.is_distributed = distributed.init(self.device)  # joins torchrun's process group (WORLD_SIZE > 1)
        self.rank, self.world_size = (distributed.rank(), distributed.world_size()) if self.is_distributed else (0, 1)
        u = env.unwrapped
        cfg = deep_merge(default_config(), {k: v for k, v in (train_cfg or {}).items() if k != "env"})
        cfg["env"] = dataclasses.asdict(u.cfg)
        cfg["num_envs"] = env.num_envs
        cfg["device"] = str(self.device)
        self.cfg = validate_config(cfg)
        self.log_dir = log_dir if self.rank == 0 else None  # rank 0 writes logs and checkpoints
        self.num_envs = env.num_envs
        # envs of all ranks (for the env-step counts)
        self.total_envs = self.num_envs
        if self.is_distributed:
            count = torch.tensor([float(self.num_envs)], device=self.device)
            distributed.all_reduce_mean_([count])
            self.total_envs = round(float(count) * self.world_size)
        layout = ObservationLayout.of_env(u.cfg)
        self.obs_dims = layout.obs_dims()
        env_dims = {"teacher": int(u.teacher_dim), "student": int(u.student_dim), "actions": int(env.num_actions)}
        if env_dims != {k: self.obs_dims[k] for k in env_dims}:
            raise ValueError(f"the env's observation sizes {env_dims} are not the layout's {self.obs_dims}")
        self.alg = MuGen(layout.teacher_dims, layout.student_dims, env.num_actions, self.cfg, self.device)
        self.buffer = ReplayBuffer(self.cfg["buffer_steps"], self.num_envs, self.device)
        self.logger = EpisodeLogger(self.num_envs, self.device)
        self.current_learning_iteration = 0
        self.total_env_steps = 0  # transitions collected over the run (resumes included)
        self.history: dict[str, list[float]] = {"iteration": [], **{k: [] for k in CURVES}}
        self.on_iteration: Callable[[dict], None] | None = None
        self.should_stop: Callable[[], bool] = lambda: False  # asked after each whole iteration (mugen-train's signals)
        self.update_times: dict[str, float] = {}  # seconds per module in the last `update`
        self._restarts_seen = 0
        self._targets_upto: int | None = None  # buffer steps labelled by the frozen teacher (`_store_teacher_targets`)
        self.sync_timing = False
        a = self.cfg["algorithm"]
        # the teacher that ms2 freezes, chosen among scored candidates (none when the teacher does not train)
        window = a["teacher_selection_window"] if a["num_teacher_updates"] else 0
        self.teacher_selection = TeacherSelection(candidate_iterations(
            self.cfg["schedule"]["milestones"][1], window, a["teacher_selection_every"]))
        self._reset_env(self.cfg["seed"] + self.rank)

    # ------------------------------------------------------------------ learning
    def learn(self, num_learning_iterations: int) -> None:
        """Run iterations current .. current + n - 1, or until `should_stop` says so after one;
        checkpoints every ``save_interval`` completed iterations and at the end (with a log dir).
        An exception inside an iteration saves nothing: its networks may be half-updated (or
        non-finite), so the last checkpoint written is the one to resume."""
        self.logger.open(self.cfg["logger"], self.log_dir, self.cfg["wandb_project"], self.cfg["env"], self.cfg)
        start = self.current_learning_iteration
        total = start + num_learning_iterations
        a = self.cfg["algorithm"]
        need = max(a["wm_horizon"] + 1, a["teacher_horizon"], a["student_horizon"])
        last_saved = None
        self.alg.broadcast_parameters()  # distributed: every rank starts from rank 0's networks
        try:
            for it in range(start, total):
                stage = self.alg.stage_of(it)
                self.alg.set_stage(stage)
                p = self.alg.teacher_probability(it)
                if self.env.unwrapped.sampler is not None:
                    self.env.unwrapped.set_adaptive_sampling(it >= self.cfg["schedule"]["adaptive_sampling_from"])
                t0 = time.time()
                steps = self.cfg["num_steps_per_env"]
                held = len(self.buffer) // self.num_envs
                if held + steps < need:  # first iteration (or after resume): fill up to the longest clip
                    steps = need - held
                teacher_frac = self.collect(steps, p)
                self.total_env_steps += steps * self.total_envs
                collect_time = time.time() - t0
                t1 = time.time()
                losses = self.update(stage)
                learn_time = time.time() - t1
                self.current_learning_iteration = it + 1
                selection, notes = {}, []  # notes: one-line messages of this iteration, for the console
                if self.teacher_selection.is_candidate(it + 1):
                    selection = self._select_teacher(it + 1)
                    notes.append(self._selection_note(it + 1, selection))
                scalars = self._scalars(stage, p, teacher_frac, losses, steps, collect_time, learn_time)
                scalars.update(selection)
                self.logger.write(scalars, it)
                self._record_history(it, scalars)
                summary = {"it": it, "total": total, "stage": stage, "teacher_prob": p,
                           "collect_time": collect_time, "learn_time": learn_time, "scalars": scalars,
                           "notes": notes}
                if self.on_iteration is not None:
                    self.on_iteration(summary)
                elif self.rank == 0:
                    print("\n".join([format_summary(summary), *notes]), flush=True)
                compiled = self.cfg["algorithm"]["compile"] or self.cfg["env"]["compile"]
                if it == start and compiled and self.rank == 0:
                    print(f"mugen: the first iteration took {collect_time + learn_time:.0f} s, torch.compile's one-off "
                          f"compilation included (PyTorch caches it on disk: seconds in later runs)", flush=True)
                if self.log_dir is not None and (it + 1) % self.cfg["save_interval"] == 0:
                    self.save(os.path.join(self.log_dir, f"model_{it + 1}.pt"))
                    last_saved = it + 1
                if distributed.any_rank(self.should_stop(), self.device):
                    break
        finally:
            if self.log_dir is not None:
                self.logger.close()
        done = self.current_learning_iteration
        if self.log_dir is not None and done > start and last_saved != done:
            self.save(os.path.join(self.log_dir, f"model_{done}.pt"))

    def collect(self, num_steps: int, p_teacher: float) -> float:
        """Step all envs `num_steps` times into the buffer; returns the fraction of teacher actions."""
        teacher_steps = torch.zeros((), device=self.device)  # counted on the device, read once at the end
        sim = self.env.unwrapped  # the simulator's state and references, beyond rsl-rl's VecEnv contract
        with torch.inference_mode():
            for _ in range(num_steps):
                obs = self.env.get_observations()
                state = sim.sim_state()
                ref = sim.reference_goal()
                ot, os_ = obs["teacher"].to(self.device), obs["student"].to(self.device)
                actions, use_teacher = self.alg.act(ot, os_, p_teacher)
                record = {**BodyState(state["pos"], state["quat"], state["lin_vel"], state["ang_vel"]).to_dict("state"),
                          **ref.body.to_dict("ref"), "action": actions, "obs.teacher": ot, "obs.student": os_,
                          "teacher_acted": use_teacher}
                if self.cfg["algorithm"]["resample_student_noise"]:
                    record["obs.student_noise"] = sim.student_noise().to(self.device)
                self.buffer.add(record, self._episode_start)
                _, rewards, dones, extras = self.env.step(actions.to(self.env.device))
                self._episode_start = dones.to(self.device, torch.bool)
                self.logger.process_env_step(rewards.to(self.device), dones.to(self.device), extras)
                teacher_steps += use_teacher.sum()
        return float(teacher_steps) / (num_steps * self.num_envs)

    def update(self, stage: str) -> dict[str, float]:
        """The stage's minibatch updates from the buffer; returns mean values per key."""
        a = self.cfg["algorithm"]
        if not self.alg.initialized:
            n = min(a["init_samples"], max(1, len(self.buffer)))
            self.alg.initialize(self.buffer.sample(n, 2))
        recent = self.cfg["model_buffer_steps"]  # the world model and teacher learn from the newest steps
        # Eq. 4 is a sum of per-step terms: with gamma = 1 its records need not be consecutive, and
        # drawing them one by one gives every stored record, the last ones before a fall too, the
        # same chance (windows of l_S reach a record k steps before its episode's end min(k + 1, l_S)
        # times, and never one of an episode shorter than l_S)
        student_length = 1 if a["student_records"] == "uniform" else a["student_horizon"]
        plan = {"world_model": (self.alg.update_world_model, a["wm_batch_size"], a["wm_horizon"] + 1, recent),
                "teacher": (self.alg.update_teacher, a["teacher_batch_size"], a["teacher_horizon"], recent),
                "student": (self.alg.update_student, a["student_batch_size"], student_length, None),
                "student_wm": (self.alg.update_student_world_model, a["teacher_batch_size"], a["teacher_horizon"],
                               recent),
                "prior": (self.alg.update_prior, a["prior_batch_size"], 1, None)}
        keys = {"world_model": ["state.pos", "state.quat", "state.lin_vel", "state.ang_vel", "action"],
                "teacher": ["state.pos", "state.quat", "state.lin_vel", "state.ang_vel", "ref.pos", "ref.quat",
                            "ref.lin_vel", "ref.ang_vel", "obs.teacher"],
                "student": ["obs.teacher", "obs.student"], "prior": ["obs.teacher", "obs.student"],
                "student_wm": ["state.pos", "state.quat", "state.lin_vel", "state.ang_vel", "ref.pos", "ref.quat",
                               "ref.lin_vel", "ref.ang_vel", "obs.student"]}
        if a["resample_student_noise"]:
            keys["student"] = [*keys["student"], "obs.student_noise"]
        todo = self.alg.updates_of(stage)
        if not todo["teacher"]:  # the teacher does not move (distill, post; or no teacher updates configured)
            self._store_teacher_targets()
            targets = sorted(k for k in self.buffer.derived if k.startswith("target."))
            keys["student"], keys["prior"] = [*keys["student"], *targets], [*keys["prior"], *targets]
        else:
            self._targets_upto = None  # the teacher may move: stored targets go stale
        sums: dict[str, list[float]] = {}
        skipped = 0
        self.update_times = {}
        # no clip of that length yet (episodes too short); distributed: on any rank, so that all
        # ranks take the same updates (and collectives)
        short = {name: bool(n) and self.buffer.num_valid_starts(plan[name][2], plan[name][3]) == 0
                 for name, n in todo.items()}
        if self.is_distributed:
            flags = torch.tensor([float(v) for v in short.values()], device=self.device)
            distributed.all_reduce_mean_([flags])
            short = dict(zip(short, (flags > 0).tolist()))
        for name, n in todo.items():
            fn, batch_size, length, window = plan[name]
            if short[name]:
                skipped += n
                continue
            t0 = self._clock()
            for _ in range(n):
                if name == "student" and a["student_records"] == "uniform":
                    batch = self.buffer.sample_records(batch_size, a["student_horizon"], keys[name], check=False)
                else:
                    batch = self.buffer.sample(batch_size, length, keys[name], window, check=False)
                for k, v in fn(batch).items():
                    sums.setdefault(k, []).append(v)
            if n:
                self.update_times[name] = self._clock() - t0
        if "student" in sums:
            self.alg.update_student_average()
        if "teacher" in sums:
            self.alg.update_teacher_average()
        self.alg.check_nonfinite()
        # the updates' numbers stay on the device until here: one host read per iteration
        means = torch.stack([torch.stack(v).float().mean() for v in sums.values()]).tolist() if sums else []
        out = dict(zip(sums, means))
        out["skipped_updates"] = float(skipped)
        return out

    @torch.no_grad()
    def _store_teacher_targets(self, chunk: int = 64) -> None:
        """The frozen teacher's Eq. 4 targets (`MuGen.teacher_targets`) stored with the records
        it has not labelled yet: all held ones at the first iteration without teacher updates
        (since the start or since the teacher last moved), then the newly collected. Once per
        record instead of once per replay: each record is replayed ~85 times by the student
        (32 x 128 x 32 records per 64 x 24 new ones); the same values."""
        written, capacity = self.buffer.steps_written, self.buffer.capacity
        start = max(written - capacity, 0) if self._targets_upto is None else self._targets_upto
        for first in range(start, written, chunk):
            slots = torch.arange(first, min(first + chunk, written), device=self.device) % capacity
            for k, v in self.alg.teacher_targets(self.buffer.data["obs.teacher"][slots]).items():
                self.buffer.write(k, slots, v)
        self._targets_upto = written

    def _select_teacher(self, done: int) -> dict[str, float]:
        """Score the candidate teacher after `done` iterations on the training motions
        (`mugen_rl.teacher_selection`); after the last one (ms2) the best becomes the frozen
        teacher. Returns the iteration's ``TeacherSelection/...`` scalars."""
        t0 = time.time()
        a, sel = self.cfg["algorithm"], self.teacher_selection
        # a CPU copy of the candidate (its codebook with it) and the parts of `MuGen` that a
        # teacher `LoadedPolicy` reads: evaluated as mugen-eval does, whatever the training device
        teacher = copy.deepcopy(self.alg.teacher_average).cpu().eval()
        codebook = teacher.bottleneck if self.alg.codebook is not None else None
        candidate = SimpleNamespace(teacher_average=teacher, teacher_dims=self.alg.teacher_dims, codebook=codebook)
        policy = LoadedPolicy("(training)", "teacher", candidate, self.cfg, dict(self.obs_dims), done)
        results = evaluate_library(policy, self.env.unwrapped.motion_lib.to("cpu"), a["teacher_selection_envs"],
                                   seed=self.cfg["seed"])
        score = set_report(results, "training motions")
        sel.consider(done, score, self.alg.teacher_average.state_dict())
        out = {"TeacherSelection/SR": score["SR"], "TeacherSelection/alive_fraction": score["alive_fraction"]}
        if done == sel.last:
            self.alg.load_frozen_teacher(sel.best_state)
            sel.best_state = None  # frozen into the teacher: later checkpoints need not carry a copy
            if self.is_distributed:  # the ranks' evaluations agree on a CPU; make sure of it
                distributed.broadcast_module(self.alg.teacher, self.alg.teacher_average)
            out["TeacherSelection/chosen_iteration"] = float(sel.best_iteration)
        out["Performance/teacher_selection_time"] = time.time() - t0
        return out

    def _selection_note(self, done: int, scalars: dict[str, float]) -> str:
        sel = self.teacher_selection
        chosen = (f"; frozen from here on: the teacher of iteration {sel.best_iteration} "
                  f"(SR {sel.scores[sel.best_iteration]['SR']:.3f})" if done == sel.last else "")
        return (f"mugen: teacher candidate after iteration {done}: SR {scalars['TeacherSelection/SR']:.3f}, time up "
                f"{scalars['TeacherSelection/alive_fraction']:.3f} on the training motions "
                f"({self.cfg['algorithm']['teacher_selection_envs']} envs per clip, "
                f"{scalars['Performance/teacher_selection_time']:.0f} s){chosen}")

    def _clock(self) -> float:
        """Wall time for the per-module update times (``Performance/<module>_time``); with
        ``sync_timing`` it waits for the GPU first (benchmarks only: a sync costs a GPU run)."""
        if self.sync_timing and self.device.type == "cuda":
            torch.cuda.synchronize(self.device)
        return time.perf_counter()

    def _scalars(self, stage, p, teacher_frac, losses, steps, collect_time, learn_time) -> dict[str, float]:
        names = {"wm_error_h1": "WorldModel/error_h1", "wm_error_h8": "WorldModel/error_h8",
                 "wm_error_h24": "WorldModel/error_h24", "wm_error_last": "WorldModel/error_horizon",
                 "wm_pos_error_last": "WorldModel/pos_error_last",
                 "codebook_perplexity": "Codebook/perplexity", "codebook_dead_codes": "Codebook/dead_codes",
                 "student_code_agreement": "Codebook/student_agreement", "prior_accuracy": "Codebook/prior_accuracy",
                 "skipped_updates": "Training/skipped_updates", "teacher_final_rec": "Teacher/final_step_rec"}
        s = {names.get(k, f"Loss/{k}"): v for k, v in losses.items()}
        s["Optimizer/learning_rate"] = self.cfg["algorithm"]["learning_rate"]
        s.update(self.logger.episode_scalars())
        if "Codebook/perplexity" not in s and self.alg.codebook is not None:
            s.update(self._codebook_metrics())
        n = steps * self.total_envs
        s["Performance/steps_per_second"] = n / max(collect_time + learn_time, 1e-9)
        s["Performance/total_env_steps"] = float(self.total_env_steps)
        s["Performance/collection_time"] = collect_time
        s["Performance/learning_time"] = learn_time
        s.update({f"Performance/{name}_time": t for name, t in self.update_times.items()})
        s["Schedule/teacher_prob"] = p
        s["Schedule/teacher_fraction"] = teacher_frac
        s["Schedule/stage"] = float(STAGES.index(stage))
        s["Training/nonfinite_skips"] = float(sum(self.alg.nonfinite_skips.values()))
        if self.alg.codebook is not None:  # codes restarted this iteration
            total = int(self.alg.codebook.restarts)
            s["Codebook/restarts"] = float(total - self._restarts_seen)
            self._restarts_seen = total
        return s

    @torch.no_grad()
    def _codebook_metrics(self) -> dict[str, float]:
        """Code usage of the teacher on recent recorded obs (when the teacher is not updated)."""
        if len(self.buffer) == 0:
            return {}
        obs = self.buffer.sample(min(2048, len(self.buffer)), 1, ["obs.teacher"])["obs.teacher"]
        with eval_mode(self.alg.teacher):
            idx = self.alg.teacher(*self.alg.split_teacher(obs)).indices
        m = self.alg.codebook.metrics(idx)
        return {"Codebook/perplexity": float(m["perplexity"]), "Codebook/dead_codes": float(m["dead_codes"])}

    def _record_history(self, it: int, scalars: dict[str, float]) -> None:
        self.history["iteration"].append(float(it))
        for k, tag in CURVES.items():
            self.history.setdefault(k, []).append(float(scalars.get(tag, float("nan"))))

    # ------------------------------------------------------------------ inference
    def get_inference_policy(self, role: str = "student", device: str | None = None) -> InferencePolicy:
        """A callable obs -> deterministic action of the ``"student"`` or ``"teacher"`` (their
        Polyak averages, `MuGen.update_student_average` / `update_teacher_average`). On the
        training device it shares the live networks; on another device it is a copy."""
        if role not in ("student", "teacher"):
            raise ValueError(f"role must be 'student' or 'teacher', got {role!r}")
        policy = self.alg.student_average if role == "student" else self.alg.teacher_average
        dims = self.alg.student_dims if role == "student" else self.alg.teacher_dims
        if device is not None and torch.device(device) != self.device:
            policy = copy.deepcopy(policy).to(device)
        return InferencePolicy(policy, dims[0], role)

    # ------------------------------------------------------------------ checkpoints
    def save(self, path: str) -> None:
        """Write a checkpoint atomically (temp file in the same folder + os.replace); also curves.png."""
        ckpt = {
            "format": CHECKPOINT_FORMAT,
            "iter": self.current_learning_iteration,
            "env_steps": self.total_env_steps,  # of all ranks
            "world_size": self.world_size,  # ranks of the run that wrote it (1: single-process)
            "algorithm": self.alg.state_dict(),
            "rng": _rng_state(),
            "config": copy.deepcopy(self.cfg),
            "obs_dims": dict(self.obs_dims),
            "joint_names": list(JOINT_NAMES),
            "history": {k: list(v) for k, v in self.history.items()},
            "teacher_selection": self.teacher_selection.state_dict(),
            "adaptive_sampler": self.env.unwrapped.sampler_state(),  # rank 0's
        }
        with atomic_path(path) as tmp:
            torch.save(ckpt, tmp)
        self.plot_curves(os.path.join(os.path.dirname(os.path.abspath(path)), "curves.png"))

    def load(self, path: str, load_optimizer: bool = True) -> dict:
        """Restore a checkpoint (networks, codebook, normalization, optimizers, iteration,
        RNG states, curves); the env is reset. Returns the checkpoint dict."""
        ckpt = self._read_compatible(path, groups=tuple(self.obs_dims))
        try:
            self.alg.load_state_dict(ckpt["algorithm"], load_optimizers=load_optimizer)
        except (RuntimeError, ValueError, KeyError) as e:
            first = str(e).strip().splitlines()[0]
            raise CheckpointError(f"{path}: networks do not match this config (policy / world_model / prior "
                                  f"sizes differ?): {first}") from None
        self._restore_progress(ckpt)
        if "teacher_selection" in ckpt and self.teacher_selection.iterations:
            self.teacher_selection.load_state_dict(ckpt["teacher_selection"])
        note = self.env.unwrapped.load_sampler_state(ckpt.get("adaptive_sampler"))
        if note and self.rank == 0:
            print(f"mugen: {path}: {note}", flush=True)
        return ckpt

    def load_teacher(self, path: str) -> dict:
        """Start from a checkpoint's world model, teacher and codebook with this runner's new
        student and prior (`MuGen.load_teacher_state_dict`). Tab. ablation varies #HS
        with #HT fixed: such students can share one pretrained teacher. The run goes on at the
        checkpoint's iteration, or at this run's first milestone if that comes earlier, so that
        the new student trains from the warm-up on (Sec. "Training Stages"): a teacher taken
        after its pretraining (refined in its warm-up, frozen from its distillation on) is
        distilled into a new student. Its curves are kept up to that iteration."""
        ckpt = self._read_compatible(path, groups=("teacher", "actions", "teacher_history"))
        try:
            self.alg.load_teacher_state_dict(ckpt["algorithm"])
        except (RuntimeError, ValueError, KeyError) as e:
            first = str(e).strip().splitlines()[0]
            raise CheckpointError(f"{path}: the world model or teacher does not match this config: {first}") from None
        self._restore_progress(ckpt)
        start = min(self.current_learning_iteration, self.cfg["schedule"]["milestones"][0])
        if start < self.current_learning_iteration:
            self.current_learning_iteration = start
            keep = [i for i, it in enumerate(self.history["iteration"]) if it < start]
            self.history = {k: [v[i] for i in keep] for k, v in self.history.items()}
        return ckpt

    def _read_compatible(self, path: str, groups: tuple[str, ...]) -> dict:
        ckpt = load_checkpoint(path)
        dims = {g: ckpt["obs_dims"].get(g) for g in groups}
        if dims != {g: self.obs_dims[g] for g in groups}:
            raise CheckpointError(f"{path}: checkpoint made for obs dims {ckpt['obs_dims']}, env has {self.obs_dims}")
        if list(ckpt["joint_names"]) != list(JOINT_NAMES):
            raise CheckpointError(f"{path}: checkpoint made for joints {ckpt['joint_names']}, "
                                  f"env has {list(JOINT_NAMES)}")
        return ckpt

    def _restore_progress(self, ckpt: dict) -> None:
        """Iteration, env-step count, curves and RNG states of a loaded checkpoint; the env is reset."""
        self.current_learning_iteration = int(ckpt["iter"])
        # checkpoints written before the count was kept: the steps of a fresh run to this iteration
        self.total_env_steps = int(ckpt.get("env_steps", env_steps_of(self.cfg, self.current_learning_iteration)))
        self.history = {k: list(v) for k, v in ckpt.get("history", {}).items()} or self.history
        _set_rng_state(ckpt["rng"])
        if self.rank > 0:  # the checkpoint holds rank 0's RNG states: the others draw their own streams
            seed_all(int(np.random.SeedSequence([self.cfg["seed"], self.rank, self.current_learning_iteration])
                          .generate_state(1)[0]))
        self._reset_env(self.cfg["seed"] + self.current_learning_iteration + self.rank)

    def plot_curves(self, path: str) -> None:
        """Training curves (losses, SR, MJRE, world-model error, teacher probability) as a PNG."""
        plot_history(self.history, path)

    # ------------------------------------------------------------------ internals
    def _reset_env(self, seed: int) -> None:
        # the env is always driven in inference mode: its state tensors become inference
        # tensors once stepped there, and in-place updates outside it would then fail
        with torch.inference_mode():
            self.env.reset(seed=seed)
        self._episode_start = torch.ones(self.num_envs, dtype=torch.bool, device=self.device)


def _rng_state() -> dict:
    """torch / numpy / python RNG states as tensors and plain containers (weights_only-safe)."""
    np_state = np.random.get_state(legacy=False)
    py_version, py_state, py_gauss = random.getstate()
    state = {"torch": torch.get_rng_state(),
             "numpy": {"key": torch.from_numpy(np_state["state"]["key"].astype(np.int64)),
                       "pos": int(np_state["state"]["pos"]), "has_gauss": int(np_state["has_gauss"]),
                       "gauss": float(np_state["gauss"])},
             "python": [py_version, list(py_state), py_gauss]}
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def seed_all(seed: int) -> None:
    """Python's, numpy's and torch's generators (torch's on every device)."""
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)  # all devices, CUDA included


def _set_rng_state(state: dict) -> None:
    torch.set_rng_state(state["torch"].cpu())
    n = state["numpy"]
    np.random.set_state({"bit_generator": "MT19937",
                         "state": {"key": n["key"].numpy().astype(np.uint32), "pos": n["pos"]},
                         "has_gauss": n["has_gauss"], "gauss": n["gauss"]})
    v, s, g = state["python"]
    random.setstate((v, tuple(s), g))
    if "cuda" in state and torch.cuda.is_available() and len(state["cuda"]) == torch.cuda.device_count():
        torch.cuda.set_rng_state_all(state["cuda"])
