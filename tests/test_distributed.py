"""Data-parallel training (mugen_rl.distributed) on the CPU: 2 processes on the gloo backend."""

from __future__ import annotations

import datetime
import os
import socket
import subprocess
import sys
from pathlib import Path

import pytest
import torch
import torch.distributed as dist
import torch.multiprocessing as mp
from conftest import tiny_run_files, tiny_train_config

from mugen_rl import distributed

ROOT = Path(__file__).resolve().parents[1]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _entry(rank: int, world: int, port: int, fn, args) -> None:
    """One rank: torchrun's environment, a gloo group with a timeout (a mismatch fails, not hangs)."""
    os.environ.update(MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port), WORLD_SIZE=str(world), RANK=str(rank),
                      LOCAL_RANK=str(rank))
    torch.set_num_threads(1)
    dist.init_process_group("gloo", rank=rank, world_size=world, timeout=datetime.timedelta(seconds=120))
    try:
        fn(rank, *args)
    finally:
        dist.destroy_process_group()


def spawn(fn, *args, world: int = 2) -> None:
    mp.spawn(_entry, args=(world, _free_port(), fn, args), nprocs=world, join=True)


def _gathered(t: torch.Tensor) -> list[torch.Tensor]:
    out = [torch.empty_like(t) for _ in range(dist.get_world_size())]
    dist.all_gather(out, t.contiguous())
    return out


# ---------------------------------------------------------------------- the helpers
def _helpers(rank: int) -> None:
    from mugen_rl.networks import VectorQuantizer

    assert distributed.is_active() and distributed.world_size() == 2 and distributed.rank() == rank
    # gradients: rank r holds r + 1 everywhere -> both hold the mean 1.5; the extra tensor too
    torch.manual_seed(rank)
    lin = torch.nn.Linear(3, 2)
    for p in lin.parameters():
        p.grad = torch.full_like(p, float(rank + 1))
    extra = torch.tensor([float(rank)])
    distributed.all_reduce_grads(lin.parameters(), extra)
    assert all(torch.equal(p.grad, torch.full_like(p, 1.5)) for p in lin.parameters())
    assert extra.item() == 0.5
    # a stop asked on one rank is seen on all (they leave the training loop together)
    assert distributed.any_rank(rank == 1) and not distributed.any_rank(False)
    # a module's parameters and buffers (a bool one too) become rank 0's
    lin.register_buffer("flag", torch.tensor(rank == 0))
    distributed.broadcast_module(lin)
    torch.manual_seed(0)
    expected = torch.nn.Linear(3, 2)
    assert torch.equal(lin.weight, expected.weight) and torch.equal(lin.bias, expected.bias) and bool(lin.flag)
    # the codebook: other batches on each rank, one codebook after the EMA update, whose counts
    # are the mean of the ranks' counts
    batches = [torch.randn(64, 2, generator=torch.Generator().manual_seed(100 + r)) + 3.0 * r for r in range(2)]
    torch.manual_seed(0)
    vq = VectorQuantizer(8, 2, decay=0.9, dead_fraction=0.0).train()
    vq.initialized.fill_(True)
    vq.synchronize = True
    counts = [torch.bincount(vq.assign(b), minlength=8).float() for b in batches]
    vq(batches[rank])
    for name in ("codebook", "ema_count", "ema_sum"):
        a, b = _gathered(getattr(vq, name))
        assert torch.equal(a, b), name
    assert torch.allclose(vq.ema_count, 0.9 + 0.1 * (counts[0] + counts[1]) / 2)
    # every code dead at once (an absolute threshold above any count): all restart at rank 0's rows
    torch.manual_seed(0)
    vq = VectorQuantizer(8, 2, dead_threshold=100.0).train()
    vq.initialized.fill_(True)
    vq.synchronize = True
    vq(batches[rank])
    a, b = _gathered(vq.codebook)
    assert torch.equal(a, b) and int(vq.restarts) == 8
    assert all((batches[0] == row).all(-1).any() for row in vq.codebook)


def test_helpers_average_gradients_and_broadcast_rank_0():
    spawn(_helpers)


def test_not_distributed_without_torchrun(monkeypatch):
    for k in ("WORLD_SIZE", "RANK", "LOCAL_RANK"):
        monkeypatch.delenv(k, raising=False)
    assert distributed.init("cpu") is False and not distributed.is_active()
    assert distributed.world_size() == 1 and distributed.rank() == 0
    assert distributed.device_for("cuda") == torch.device("cuda")
    grad = torch.ones(3)
    distributed.all_reduce_mean_([grad])  # a no-op
    assert distributed.any_rank(True) and not distributed.any_rank(False)
    assert torch.equal(grad, torch.ones(3))
    monkeypatch.setenv("WORLD_SIZE", "2")
    monkeypatch.setenv("LOCAL_RANK", "1")
    assert distributed.device_for("cuda") == torch.device("cuda", 1)  # one GPU per rank
    assert distributed.device_for("cpu") == torch.device("cpu")


# ---------------------------------------------------------------------- training
def _state(runner) -> dict[str, torch.Tensor]:
    """Every tensor that must agree across ranks: modules (codebook, normalizers), the averaged
    student and teacher, the optimizers' moments, the skip and restart counters."""
    alg = runner.alg
    averages = {"student_average": alg.student_average, "teacher_average": alg.teacher_average}
    out = {f"{k}.{n}": t.clone() for k, m in {**alg.modules, **averages}.items() for n, t in m.state_dict().items()}
    for k, opt in alg.optimizers.items():
        for i, st in opt.state_dict()["state"].items():
            out.update({f"optimizer.{k}.{i}.{n}": t.clone() for n, t in st.items() if torch.is_tensor(t)})
    out["restarts"] = alg.codebook.restarts.clone()
    out["skips"] = torch.stack(list(alg._skips.values()))
    return out


def _run(lib_path: str, seed: int, torch_seed: int, log_dir: str | None) -> dict:
    """3 tiny iterations (milestones [1, 2, 4]: pretrain, warmup, distill) on 4 envs."""
    from mugen_gym.env import MuGenG1TrackingVecEnv
    from mugen_gym.motion.library import MotionLibrary
    from mugen_gym.robot import Robot
    from mugen_gym.rsl_rl_env import RslRlVecEnv
    from mugen_rl.runner import MuGenRunner

    torch.manual_seed(torch_seed)  # as mugen-train's seed_all(seed + rank)
    env = RslRlVecEnv(MuGenG1TrackingVecEnv(num_envs=4, motion_lib=MotionLibrary.load(lib_path), robot=Robot.default()))
    try:
        cfg = tiny_train_config(seed=seed)
        cfg["policy"].update(ema_decay=0.5, dead_fraction=0.9)  # dead codes restart in every update
        cfg["algorithm"]["teacher_average_decay"] = 0.5  # the distill stage's teacher is the average
        runner = MuGenRunner(env, cfg, log_dir=log_dir)
        runner.on_iteration = lambda summary: None
        first = env.get_observations()["teacher"].clone()
        runner.learn(3)
        return {"first_obs": first, "state": _state(runner), "log_dir": runner.log_dir,
                "env_steps": runner.total_env_steps}
    finally:
        env.close()


def _train(rank: int, lib_path: str, out: str) -> None:
    results = {
        # as mugen-train: torch seeded with seed + rank, envs reset with seed + rank (the runner)
        "ranks": _run(lib_path, 1, 1 + rank, os.path.join(out, "logs")),
        # both ranks on the same data (rank 1's envs reset with (1 - 1) + 1): a single process's run
        "same": _run(lib_path, 1 - rank, 1, None),
    }
    torch.save(results, os.path.join(out, f"rank{rank}.pt"))


def test_two_ranks_train_one_set_of_networks(tmp_path, tiny_library):
    lib = tmp_path / "lib.npz"
    tiny_library.save(lib)
    spawn(_train, str(lib), str(tmp_path))
    r0, r1 = (torch.load(tmp_path / f"rank{r}.pt", weights_only=True) for r in range(2))
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # as the ranks
    try:
        single = _run(str(lib), 1, 1, None)
    finally:
        torch.set_num_threads(threads)

    a0, a1 = r0["ranks"], r1["ranks"]
    # every parameter, buffer (codebook, its EMA statistics, normalizers) and optimizer moment agrees
    assert a0["state"].keys() == a1["state"].keys()
    for k in a0["state"]:
        assert torch.equal(a0["state"][k], a1["state"][k]), k
    assert int(a0["state"]["restarts"]) > 0  # at rank 0's encoder outputs, on both ranks
    # each rank its own envs: seed + rank
    assert not torch.equal(a0["first_obs"], a1["first_obs"])
    assert torch.equal(a0["first_obs"], single["first_obs"])
    # rank 0 alone wrote: one checkpoint set and one event file; env steps of both ranks
    assert a0["log_dir"] == str(tmp_path / "logs") and a1["log_dir"] is None
    logs = sorted(os.listdir(tmp_path / "logs"))
    assert [f for f in logs if f.startswith("events.")] and len([f for f in logs if f.startswith("events.")]) == 1
    assert {f for f in logs if not f.startswith("events.")} == {"model_3.pt", "curves.png", "git"}
    ckpt = torch.load(tmp_path / "logs" / "model_3.pt", weights_only=True)
    assert ckpt["world_size"] == 2 and ckpt["env_steps"] == a0["env_steps"] == 2 * single["env_steps"]
    # against a single process with rank 0's seed: the statistics fitted once from the first
    # data are rank 0's, i.e. that run's; what was trained on both ranks' batches is not
    fitted = [k for k in single["state"] if "_norm." in k or k.split(".")[-1] in ("in_mean", "in_std", "out_mean",
                                                                                     "out_std")]
    assert len(fitted) >= 12
    for k in fitted:
        assert torch.equal(a0["state"][k], single["state"][k]), k
    for k in ("world_model.net.0.weight", "teacher.encoder.0.weight", "student.encoder.0.weight",
              "prior.net.0.weight", "teacher.bottleneck.codebook"):
        assert not torch.allclose(a0["state"][k], single["state"][k]), k
    # both ranks on the same data: averaging changes nothing, the single process's run
    s0, s1 = r0["same"], r1["same"]
    assert torch.equal(s0["first_obs"], s1["first_obs"])
    for k, v in single["state"].items():
        assert torch.equal(s0["state"][k], v), k
        assert torch.equal(s1["state"][k], v), k


# ---------------------------------------------------------------------- the command line
def test_mugen_train_under_torchrun(tmp_path, tiny_library):
    lib, cfg = tiny_run_files(tmp_path, tiny_library)
    logs = tmp_path / "runs"
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1"}
    for k in ("WORLD_SIZE", "RANK", "LOCAL_RANK", "MASTER_ADDR", "MASTER_PORT"):
        env.pop(k, None)
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc-per-node", "2",
           "-m", "runners.train", "--task", "g1_walk", "--motion-lib", str(lib), "--config", str(cfg),
           "--num-envs", "4", "--log-dir", str(logs), "--max-iterations", "2"]
    p = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-4000:]
    runs = sorted((logs / "g1_walk").iterdir())
    assert len(runs) == 1  # rank 0 alone made a run directory
    files = os.listdir(runs[0])
    assert {"config.json", "model_2.pt", "curves.png"} <= set(files)
    assert len([f for f in files if f.startswith("events.")]) == 1
    assert p.stdout.count("run dir") == 1 and "2 ranks" in p.stdout and p.stdout.count("mugen-train: done") == 1
    assert torch.load(runs[0] / "model_2.pt", weights_only=True)["world_size"] == 2


def test_ppo_under_torchrun_needs_cuda(tiny_cli, monkeypatch, capsys):
    from runners.train import main

    args, logs = tiny_cli
    monkeypatch.setenv("WORLD_SIZE", "2")
    monkeypatch.setenv("RANK", "0")
    assert main([*args, "--algo", "ppo", "--max-iterations", "1"]) == 2
    assert "--algo ppo under torchrun needs --device cuda" in capsys.readouterr().err
    assert not logs.exists()  # checked before anything is written


if __name__ == "__main__":  # pragma: no cover
    sys.exit(pytest.main([__file__, "-q"]))
