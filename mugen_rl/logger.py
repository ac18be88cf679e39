"""Run logging shared by the MuGen trainer and the ppo baseline: the writer, the code state,
and the per-iteration episode bookkeeping of `MuGenRunner` (rsl-rl 6's ``Logger`` conventions).

Writers (``logger`` in the config, ``mugen-train --logger``): ``"tensorboard"``, a
``SummaryWriter``; ``"wandb"``, rsl-rl's own ``WandbLogWriter`` (TensorBoard events *and* a
W&B run of project ``wandb_project``; ``wandb`` is imported only then, and ``WANDB_MODE=offline``
works without a network; its files go to the run directory unless ``WANDB_DIR`` says otherwise).
The run directory records the code it ran, as rsl-rl's logger does: ``git/<repo>.diff`` with
the commit, ``git status`` and the diff of uncommitted changes, for this project's repository.
"""

from __future__ import annotations

import contextlib
import math
import os
import pathlib
import statistics
from collections import deque

import torch
from torch import Tensor

LOGGERS = ("tensorboard", "wandb")
#: rsl-rl 6's W&B writer, by the qualified name its ``resolve_callable`` takes
WANDB_WRITER = "rsl_rl.utils.wandb_log_writer:WandbLogWriter"


def rsl_rl_logger_config(cfg: dict) -> str | dict:
    """rsl-rl 6's ``train_cfg["logger"]`` for a resolved config's ``logger`` / ``wandb_project``."""
    if cfg["logger"] == "wandb":
        return {"class_name": WANDB_WRITER, "project_name": cfg["wandb_project"]}
    return "tensorboard"


def make_writer(kind: str, log_dir: str, project: str, env_cfg: dict, train_cfg: dict):
    """A TensorBoard ``SummaryWriter`` or rsl-rl's ``WandbLogWriter`` writing into `log_dir`."""
    os.makedirs(log_dir, exist_ok=True)
    if kind == "tensorboard":
        from torch.utils.tensorboard import SummaryWriter

        return SummaryWriter(log_dir=log_dir, flush_secs=10)
    if kind != "wandb":
        raise ValueError(f"logger must be one of {LOGGERS}, got {kind!r}")
    try:
        import wandb  # noqa: F401
    except ModuleNotFoundError:
        raise ModuleNotFoundError("--logger wandb needs the wandb package: pip install 'mugen[wandb]'") from None
    from rsl_rl.utils import resolve_callable

    with wandb_dir(log_dir):
        writer = resolve_callable(WANDB_WRITER)(log_dir=log_dir, project_name=project)
    writer.store_config(env_cfg, train_cfg)
    return writer


@contextlib.contextmanager
def wandb_dir(log_dir: str):
    """W&B's files in the run directory while the block runs (rsl-rl's writer starts its run
    without a ``dir``), unless the user set ``WANDB_DIR``; the environment is restored after."""
    if "WANDB_DIR" in os.environ:
        yield
        return
    os.environ["WANDB_DIR"] = log_dir
    try:
        yield
    finally:
        os.environ.pop("WANDB_DIR", None)


def close_writer(writer) -> None:
    """Flush and close a writer; finish its W&B run, if it has one."""
    if writer is None:
        return
    writer.flush()
    writer.close()
    if hasattr(writer, "stop"):
        writer.stop()
        end_wandb()


def end_wandb() -> None:
    """Tear W&B's process state down after a run finished (``wandb.teardown``), so that the next
    run of the same process (benchmarks/compare.py, tests) starts afresh with its own ``WANDB_DIR``."""
    import sys

    if "wandb" in sys.modules:
        sys.modules["wandb"].teardown()


def project_repository() -> str:
    """A path inside this project's source (for the git state of a run)."""
    return str(pathlib.Path(__file__).resolve().parent)


def store_code_state(log_dir: str, paths: list[str] | None = None) -> list[str]:
    """Write ``<log_dir>/git/<repo>.diff`` (commit, status, diff against HEAD) for the git
    repository of each path (default: this project's); an existing file is kept (a resumed
    run keeps its first state). Paths outside a repository are skipped. Returns the files."""
    import git

    written = []
    for path in paths or [project_repository()]:
        try:
            repo = git.Repo(path, search_parent_directories=True)
            commit = repo.head.commit
        except (git.InvalidGitRepositoryError, git.NoSuchPathError, ValueError):
            continue
        folder = os.path.join(log_dir, "git")
        os.makedirs(folder, exist_ok=True)
        out = os.path.join(folder, f"{pathlib.Path(repo.working_dir).name}.diff")
        if not os.path.exists(out):
            with open(out, "w", encoding="utf-8") as f:
                f.write(f"--- git commit ---\n{commit.hexsha}\n\n\n--- git status ---\n{repo.git.status()}\n\n\n"
                        f"--- git diff ---\n{repo.git.diff(commit.tree)}\n")
        written.append(out)
    return written


class EpisodeLogger:
    """rsl-rl's Logger bookkeeping for `MuGenRunner`: the env's ``extras["log"]`` averaged per
    iteration, reward and length over the last 100 finished episodes, written to a writer."""

    def __init__(self, num_envs: int, device: torch.device):
        self.writer = None
        self.device = device
        self.ep_extras: list[dict] = []
        self.rewbuffer: deque = deque(maxlen=100)
        self.lenbuffer: deque = deque(maxlen=100)
        self.cur_reward_sum = torch.zeros(num_envs, device=device)
        self.cur_episode_length = torch.zeros(num_envs, device=device)
        self._ended: list[tuple[Tensor, Tensor, Tensor]] = []  # (dones, reward sums, lengths) per step

    def open(self, kind: str, log_dir: str | None, project: str, env_cfg: dict, train_cfg: dict) -> None:
        if log_dir is not None and self.writer is None:
            self.writer = make_writer(kind, log_dir, project, env_cfg, train_cfg)
            store_code_state(log_dir)

    def process_env_step(self, rewards: Tensor, dones: Tensor, extras: dict) -> None:
        """Bookkeeping of one step on the device: nothing is read back to the host until
        `episode_scalars` (a GPU would sync there once per iteration, not every step)."""
        if "log" in extras:
            self.ep_extras.append(extras["log"])
        self.cur_reward_sum += rewards
        self.cur_episode_length += 1
        dones = dones.bool()
        self._ended.append((dones, self.cur_reward_sum.clone(), self.cur_episode_length.clone()))
        self.cur_reward_sum.masked_fill_(dones, 0.0)
        self.cur_episode_length.masked_fill_(dones, 0.0)

    def episode_scalars(self) -> dict[str, float]:
        """Each extras key averaged over the steps that reported it; clears the extras."""
        out: dict[str, list[Tensor]] = {}
        for e in self.ep_extras:
            for k, v in e.items():
                out.setdefault(k if "/" in k else f"Episode/{k}", []).append(
                    torch.as_tensor(v, dtype=torch.float32, device=self.device))
        self.ep_extras.clear()
        means = torch.stack([torch.stack(v).mean() for v in out.values()]).tolist() if out else []
        scalars = dict(zip(out, means))  # one read-back for all keys
        if self._ended:
            dones, rewards, lengths = (torch.stack(x) for x in zip(*self._ended))
            self._ended.clear()
            last = self.rewbuffer.maxlen  # in step order, as they ended; only the newest are kept
            self.rewbuffer.extend(rewards[dones][-last:].tolist())
            self.lenbuffer.extend(lengths[dones][-last:].tolist())
        if self.rewbuffer:
            scalars["Training/mean_reward"] = statistics.mean(self.rewbuffer)
            scalars["Training/mean_episode_length"] = statistics.mean(self.lenbuffer)
        return scalars

    def write(self, scalars: dict[str, float], it: int) -> None:
        if self.writer is not None:
            for k, v in scalars.items():
                if v is not None and math.isfinite(v):
                    self.writer.add_scalar(k, v, it)

    def close(self) -> None:
        close_writer(self.writer)
        self.writer = None
