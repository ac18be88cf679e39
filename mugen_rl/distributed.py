"""Data-parallel training over processes with ``torch.distributed`` (rsl-rl's multi-GPU convention).

``torchrun --nproc-per-node N -m runners.train ...`` sets ``WORLD_SIZE``, ``RANK``, ``LOCAL_RANK``,
``MASTER_ADDR`` and ``MASTER_PORT``; as in rsl-rl's ``OnPolicyRunner``, ``WORLD_SIZE`` > 1 makes a run
distributed, and `init` joins the process group: NCCL on CUDA devices (one per process,
``cuda:LOCAL_RANK``), gloo on the CPU. Without these variables every function here is a no-op and
a run is the single-process one, number for number.

What a distributed MuGen run does (`mugen_rl.runner`, `mugen_rl.algorithm`, `mugen_rl.networks`):
each rank steps its own envs (seed + rank) into its own replay buffer and takes the same updates
on its own batches; the networks stay identical because

- rank 0's parameters and buffers are broadcast at the start of ``learn`` and after the one-off
  initialization (input normalizers and k-means codebook fitted from rank 0's first data);
- every optimizer step uses the gradients averaged over the ranks (`all_reduce_grads`: one
  all-reduce of one flat buffer per step, which also carries the loss's finiteness, so the skip
  of a non-finite step is decided on the same numbers on every rank);
- the codebook's EMA statistics (code counts and sums) are averaged over the ranks, and dead
  codes restart at rank 0's encoder outputs, in the same all-reduce.

Rank 0 alone writes logs and checkpoints.
"""

from __future__ import annotations

import os
from collections.abc import Iterable

import torch
import torch.distributed as dist
from torch import Tensor, nn


def is_active() -> bool:
    """A process group of more than one rank is initialized: the collectives below do something."""
    return dist.is_available() and dist.is_initialized() and dist.get_world_size() > 1


def world_size() -> int:
    """Number of ranks: the process group's, else ``$WORLD_SIZE`` (1 without it)."""
    if dist.is_available() and dist.is_initialized():
        return dist.get_world_size()
    return int(os.environ.get("WORLD_SIZE", "1"))


def rank() -> int:
    """This process's global rank: the process group's, else ``$RANK`` (0 without it)."""
    if dist.is_available() and dist.is_initialized():
        return dist.get_rank()
    return int(os.environ.get("RANK", "0"))


def local_rank() -> int:
    """This process's rank on its machine (``$LOCAL_RANK``, 0 without it): its GPU index."""
    return int(os.environ.get("LOCAL_RANK", "0"))


def device_for(device: str | torch.device) -> torch.device:
    """The device of this rank: a bare ``cuda`` becomes ``cuda:LOCAL_RANK`` in a distributed run
    (one GPU per process); anything else is kept."""
    device = torch.device(device)
    if device.type == "cuda" and device.index is None and world_size() > 1:
        return torch.device("cuda", local_rank())
    return device


def init(device: str | torch.device) -> bool:
    """Join the process group torchrun describes, unless one is initialized already (a test's,
    rsl-rl's); returns whether the run is distributed. NCCL for a CUDA `device` (which must be
    ``cuda:LOCAL_RANK``), gloo otherwise."""
    n = world_size()
    if n <= 1:
        return False
    if not dist.is_initialized():
        r, device = rank(), device_for(device)
        if not 0 <= r < n or not 0 <= local_rank() < n:
            raise ValueError(f"RANK {r} / LOCAL_RANK {local_rank()} out of range for WORLD_SIZE {n}")
        if device.type == "cuda":
            if device.index != local_rank():
                raise ValueError(f"device {device} is not cuda:LOCAL_RANK (cuda:{local_rank()})")
            torch.cuda.set_device(device)
        dist.init_process_group("nccl" if device.type == "cuda" else "gloo", rank=r, world_size=n)
    return is_active()


def shutdown() -> None:
    """Leave the process group, if this process is in one."""
    if dist.is_available() and dist.is_initialized():
        dist.destroy_process_group()


def all_reduce_mean_(tensors: Iterable[Tensor], from_main: Iterable[Tensor] = ()) -> None:
    """In place on every rank: each of `tensors` becomes its mean over the ranks, each of
    `from_main` rank 0's value; all of one dtype and device, sent as one flat buffer in one
    all-reduce (the other ranks contribute zeros for `from_main`). No-op when not distributed."""
    tensors, from_main = list(tensors), list(from_main)
    everything = tensors + from_main
    if not everything or not is_active():
        return
    if len({(t.dtype, t.device) for t in everything}) > 1:
        raise ValueError("all_reduce_mean_: tensors of one dtype and device only")
    main = rank() == 0
    flat = torch.cat([t.reshape(-1) for t in tensors]
                     + [(t if main else torch.zeros_like(t)).reshape(-1) for t in from_main])
    dist.all_reduce(flat, op=dist.ReduceOp.SUM)
    n_mean = sum(t.numel() for t in tensors)
    flat[:n_mean].div_(dist.get_world_size())
    for t, chunk in zip(everything, flat.split([t.numel() for t in everything])):
        t.copy_(chunk.view_as(t))


def any_rank(flag: bool, device: str | torch.device = "cpu") -> bool:
    """True on every rank when `flag` is True on any rank (a stop request, so that all ranks
    leave the training loop at the same iteration; `device` the process group's: cuda for
    NCCL); `flag` itself when not distributed."""
    if not is_active():
        return flag
    t = torch.tensor([float(flag)], device=device)
    dist.all_reduce(t, op=dist.ReduceOp.MAX)
    return bool(t.item())


def all_reduce_grads(params: Iterable[nn.Parameter], *extra: Tensor) -> None:
    """Average the gradients of `params` (those that have one) over the ranks, and `extra`
    tensors of the same dtype with them, in one all-reduce. Which parameters have a gradient
    must agree across ranks (it does: it follows the code path, not the data)."""
    all_reduce_mean_([*(p.grad for p in params if p.grad is not None), *extra])


def broadcast_(tensors: Iterable[Tensor], src: int = 0) -> None:
    """In place: every rank's `tensors` become rank `src`'s; one broadcast of one flat buffer per
    dtype (bools travel as bytes); a tensor listed twice (a shared module) is sent once."""
    if not is_active():
        return
    groups: dict[torch.dtype, list[Tensor]] = {}
    seen = set()
    for t in tensors:
        key = (t.data_ptr(), t.numel(), t.dtype)
        if t.numel() and key not in seen:
            seen.add(key)
            groups.setdefault(t.dtype, []).append(t)
    for dtype, group in groups.items():
        flat = torch.cat([t.reshape(-1) for t in group])
        if dtype == torch.bool:
            flat = flat.to(torch.uint8)
        dist.broadcast(flat, src=src)
        for t, chunk in zip(group, flat.split([t.numel() for t in group])):
            t.copy_(chunk.view(t.shape))


def broadcast_module(*modules: nn.Module, src: int = 0) -> None:
    """Every rank's `modules` (parameters and buffers: their whole state dicts) become rank `src`'s."""
    broadcast_([t for m in modules for t in m.state_dict().values()], src=src)
