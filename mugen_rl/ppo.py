"""The model-free baseline (``algo: ppo``): rsl-rl-lib's own `OnPolicyRunner` and `PPO`.

Nothing of rsl-rl is forked; one method is overridden: `make_runner` builds an
``rsl_rl.runners.OnPolicyRunner`` whose ``save`` writes atomically, on the same env as MuGen
(`mugen_gym.rsl_rl_env.RslRlVecEnv`, its reward is the env's tracking reward) from the config's ``ppo`` section
(`mugen_rl.config.rsl_rl_runner_config`): the actor reads the ``student`` observation (what a
robot has), the critic the privileged ``teacher`` one.

The run directory is rsl-rl's: its runner writes TensorBoard events and ``model_<it>.pt``
into ``log_dir`` itself; ``mugen-train`` adds ``config.json`` before and ``curves.png``
(`plot_curves`, from the event files) after. rsl-rl's checkpoint ``iter`` (and the ``<it>``
of its file name) is the index of the last *finished* iteration, so ``model_1.pt`` holds 2
iterations; `resume` reads one with ``weights_only=True`` (rsl-rl 6's ``OnPolicyRunner.load``
unpickles with ``weights_only=False``, which could run code from a downloaded file), hands it
to the algorithm's own ``PPO.load`` and sets ``current_learning_iteration`` to ``iter``:
rsl-rl 6's ``learn`` starts at ``current_learning_iteration + 1``. rsl-rl also saves when
``it % save_interval == 0`` (so ``model_0.pt`` always) and at the end.

mugen-eval / mugen-play / mugen-export read these checkpoints through `build_actor`, which
rebuilds rsl-rl's actor (`rsl_rl.models.MLPModel`) from the run's ``config.json``.
"""

from __future__ import annotations

import json
import os

import torch

from mugen_gym.files import atomic_path
from mugen_gym.observation_layout import ObservationLayout
from mugen_rl.checkpoints import CheckpointError, is_rsl_rl_checkpoint, read_checkpoint_file
from mugen_rl.config import deep_merge, default_config, rsl_rl_runner_config, validate_config
from mugen_rl.logger import project_repository
from mugen_rl.plots import plot_history

#: curves.png of a ppo run: history key -> TensorBoard tag (rsl-rl 6's logger and our env's extras)
CURVES = {"reward": "Training/mean_reward", "episode_length": "Training/mean_episode_length",
          "SR": "Episode/survival", "MJRE": "Episode/mjre", "MVE": "Episode/mve", "loss/value": "Loss/value",
          "loss/surrogate": "Loss/surrogate", "entropy": "Loss/entropy", "action_std": "Model/mean_policy_std",
          "learning_rate": "Optimizer/learning_rate", "fps": "Performance/steps_per_second"}
PANELS = [("mean episode reward (tracking reward)", ["reward"], False),
          ("mean episode length (steps)", ["episode_length"], False), ("survival rate", ["SR"], False),
          ("MJRE (rad) / MVE (m/s)", ["MJRE", "MVE"], False), ("value loss", ["loss/value"], True),
          ("surrogate loss / entropy", ["loss/surrogate", "entropy"], False),
          ("mean action std", ["action_std"], False), ("learning rate (adaptive)", ["learning_rate"], True)]


def make_runner(env, cfg: dict, log_dir: str | None = None, device: str = "cpu", train_cfg: dict | None = None):
    """rsl-rl's `OnPolicyRunner` on `env` for a resolved ``algo: ppo`` config (or the given
    `train_cfg`: a skills run's, `mugen_rl.skills.runner_config`), whose checkpoints are
    written atomically (`atomic_runner_class`)."""
    train_cfg = rsl_rl_runner_config(cfg) if train_cfg is None else train_cfg
    runner = atomic_runner_class()(env, train_cfg, log_dir=log_dir, device=device)
    runner.add_git_repo_to_log(project_repository())  # rsl-rl writes git/<repo>.diff for each
    return runner


def atomic_runner_class():
    """rsl-rl's `OnPolicyRunner` with one change: ``save`` writes a temporary file and renames it
    (`mugen_gym.files.atomic_path`), so a crash mid-save leaves the previous checkpoint, not a
    truncated one; the dict saved (plus the env's ``adaptive_sampler`` statistics and the
    ``callback_states`` of the iteration callbacks that have a ``state_dict``, e.g. `TeacherBC`'s
    optimizer, which `resume` restores) and the upload to W&B are rsl-rl's."""
    from rsl_rl.runners import OnPolicyRunner

    class AtomicOnPolicyRunner(OnPolicyRunner):
        def save(self, path: str, infos: dict | None = None) -> None:
            saved = self.alg.save()
            saved["iter"] = self.current_learning_iteration
            saved["infos"] = infos
            saved["adaptive_sampler"] = self.env.unwrapped.sampler_state()
            saved["callback_states"] = {type(cb).__name__: cb.state_dict()
                                        for cb in self.iteration_callbacks if hasattr(cb, "state_dict")}
            with atomic_path(path) as tmp:
                torch.save(saved, tmp)
            self.logger.save_model(path, self.current_learning_iteration)

    return AtomicOnPolicyRunner


def completed_iterations(ckpt: dict) -> int:
    """Iterations an rsl-rl checkpoint has finished: its ``iter`` (last finished index) + 1."""
    return int(ckpt["iter"]) + 1


def resume(runner, path: str, adapt=None) -> int:
    """Restore `path` (networks, optimizer, iteration) into rsl-rl's runner: read safely, loaded
    by rsl-rl's ``PPO.load``, after ``adapt(ckpt)`` where given (e.g. `mugen_rl.finetune.lengthen_history`);
    returns the number of finished iterations (= the next index)."""
    ckpt = read_checkpoint_file(path)
    if not is_rsl_rl_checkpoint(ckpt):
        raise CheckpointError(f"{path}: not an rsl-rl checkpoint (no actor_state_dict / critic_state_dict / iter)")
    ckpt = {k: _to_device(v, runner.device) for k, v in ckpt.items()}
    if adapt is not None:
        try:
            ckpt = adapt(ckpt)
        except CheckpointError as e:
            raise CheckpointError(f"{path}: {e}") from None
    try:
        runner.alg.load(ckpt, None, True)
    except (RuntimeError, KeyError, ValueError) as e:
        first = (str(e).strip().splitlines() or [type(e).__name__])[0]
        raise CheckpointError(f"{path}: networks do not match this config: {first}") from None
    runner.current_learning_iteration = int(ckpt["iter"])
    runner.resumed_callback_states = ckpt.get("callback_states", {})  # for callbacks registered after this
    note = runner.env.unwrapped.load_sampler_state(ckpt.get("adaptive_sampler"))
    if note:
        print(f"mugen-train: {path}: {note}", flush=True)
    return completed_iterations(ckpt)


def _to_device(value, device):
    """`value` (a checkpoint entry) with its tensors moved to `device`, containers kept."""
    if isinstance(value, torch.Tensor):
        return value.to(device)
    if isinstance(value, dict):
        return {k: _to_device(v, device) for k, v in value.items()}
    if isinstance(value, list):
        return [_to_device(v, device) for v in value]
    return value


def close_writer(runner) -> None:
    """Flush and close the runner's TensorBoard writer (rsl-rl's ``stop_logging_writer`` only
    stops its W&B / Neptune writers), so the event files are complete for `plot_curves`."""
    writer = runner.logger.writer
    if writer is not None and hasattr(writer, "flush"):
        writer.flush()
        writer.close()


def read_scalars(log_dir: str) -> dict[str, tuple[list[int], list[float]]]:
    """All scalars of the TensorBoard event files in `log_dir`: tag -> (steps, values), sorted
    by step (a resumed run's later files win on a repeated step)."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(log_dir, size_guidance={"scalars": 0})
    acc.Reload()
    out = {}
    for tag in acc.Tags().get("scalars", []):
        by_step = {e.step: e.value for e in acc.Scalars(tag)}
        steps = sorted(by_step)
        out[tag] = (steps, [float(by_step[s]) for s in steps])
    return out


def history_from_events(log_dir: str, curves: dict[str, str] = CURVES) -> dict[str, list[float]]:
    """A `plot_history` history (``iteration`` + one list per curve) from the event files."""
    scalars = read_scalars(log_dir)
    steps = sorted({s for tag in curves.values() if tag in scalars for s in scalars[tag][0]})
    history = {"iteration": [float(s) for s in steps]}
    for key, tag in curves.items():
        values = dict(zip(*scalars[tag])) if tag in scalars else {}
        history[key] = [values.get(s, float("nan")) for s in steps]
    return history


def plot_curves(log_dir: str, path: str | None = None) -> str:
    """``curves.png`` of a ppo run (reward, episode length, SR, MJRE/MVE, PPO losses, std, lr)."""
    path = path or os.path.join(log_dir, "curves.png")
    plot_history(history_from_events(log_dir), path, PANELS)
    return path


# ---------------------------------------------------------------------- checkpoints
def config_beside(path: str) -> dict:
    """The resolved config of the run an rsl-rl checkpoint belongs to (its ``config.json``,
    which rsl-rl's checkpoints do not hold), with defaults for keys added since."""
    cfg_path = os.path.join(os.path.dirname(os.path.abspath(path)), "config.json")
    if not os.path.isfile(cfg_path):
        raise CheckpointError(f"{path}: an rsl-rl (ppo) checkpoint needs its run's config.json beside it "
                              f"({cfg_path} is missing)")
    try:
        with open(cfg_path) as f:
            cfg = json.load(f)
        return validate_config(deep_merge(default_config(), cfg))
    except (json.JSONDecodeError, ValueError, KeyError, TypeError) as e:
        raise CheckpointError(f"{cfg_path}: not a usable run config ({type(e).__name__}: {e})") from None


def load_rsl_rl_checkpoint(path: str) -> tuple[dict, dict]:
    """(checkpoint dict, run config) of an rsl-rl checkpoint of a ``ppo`` run."""
    ckpt = read_checkpoint_file(path)
    if not is_rsl_rl_checkpoint(ckpt):
        raise CheckpointError(f"{path}: not an rsl-rl checkpoint (no actor_state_dict / critic_state_dict / iter)")
    cfg = config_beside(path)
    if cfg["algo"] != "ppo":
        raise CheckpointError(f"{path}: an rsl-rl checkpoint, but the config.json beside it is of algo {cfg['algo']!r}")
    return ckpt, cfg


def layout_of(cfg: dict) -> ObservationLayout:
    """The env's observation layout for a config (`mugen_gym.observations` computes it)."""
    return ObservationLayout.of_env(cfg["env"])


def obs_dims_of(cfg: dict) -> dict:
    """The env's observation sizes for a config, in the shape of a MuGen checkpoint's ``obs_dims``."""
    return layout_of(cfg).obs_dims()


def build_actor(cfg: dict, state_dict: dict | None = None, path: str = "checkpoint"):
    """rsl-rl's actor (the config's ``ppo.actor``, an `rsl_rl.models.MLPModel`) for the env's
    observation groups, in eval mode, with `state_dict` loaded (strict)."""
    from rsl_rl.utils import resolve_class
    from tensordict import TensorDict

    dims = obs_dims_of(cfg)
    obs = TensorDict({"teacher": torch.zeros(1, dims["teacher"]), "student": torch.zeros(1, dims["student"])},
                     batch_size=[1])
    actor_class, actor_cfg = resolve_class(cfg["ppo"]["actor"])
    actor = actor_class(obs, {k: list(v) for k, v in cfg["ppo"]["obs_groups"].items()}, "actor", dims["actions"],
                        **actor_cfg)
    if state_dict is not None:
        try:
            actor.load_state_dict(state_dict, strict=True)
        except RuntimeError as e:
            first = (str(e).strip().splitlines() or [type(e).__name__])[0]
            raise CheckpointError(f"{path}: the actor does not match the run's config.json "
                                  f"(ppo.actor / histories changed?): {first}") from None
    return actor.eval()
