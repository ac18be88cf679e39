"""Replay buffer of vector-env steps, sampled as same-episode clips (paper Alg. 1-2).

Records are arbitrary named tensors, so the global-space data (full states, reference
motion, teacher obs) and the local-space data (student obs) of App. "Pseudo Code" are
stored side by side and sampled together or separately via ``keys``. Fields computed after the
fact for records already stored (the frozen teacher's targets, `MuGenRunner`) are written with
`write`.
"""

from __future__ import annotations

from collections.abc import Iterable

import torch
from torch import Tensor


class ReplayBuffer:
    """Ring buffer over time of ``capacity`` steps x ``num_envs`` envs.

    Each slot keeps a global step stamp (-1: never written) and, per env, an episode id.
    A window of ``length`` slots starting at ring slot s is valid for env e when the stamp
    at its last slot equals stamp[s] + length - 1 (contiguous in time: it does not span the
    write seam and is fully written) and the episode ids at its first and last slot agree
    (ids only grow along time, so the whole window is one episode).
    """

    def __init__(self, capacity: int, num_envs: int, device: str | torch.device = "cpu"):
        self.capacity, self.num_envs, self.device = capacity, num_envs, torch.device(device)
        self.data: dict[str, Tensor] = {}
        self.derived: set[str] = set()  # keys of `write`, not of `add`
        self.stamp = torch.full((capacity,), -1, dtype=torch.long, device=self.device)
        self.episode = torch.zeros(capacity, num_envs, dtype=torch.long, device=self.device)
        self._current_episode = torch.arange(num_envs, device=self.device)
        self._next_episode = torch.tensor(num_envs, device=self.device)  # a tensor: no read-back per step
        self._steps = 0

    def __len__(self) -> int:
        """Transitions stored (steps held x envs)."""
        return min(self._steps, self.capacity) * self.num_envs

    def add(self, step: dict[str, Tensor], episode_start: Tensor) -> None:
        """Append one step: tensors (num_envs, ...); episode_start (num_envs,) bool marks the
        first record of a new episode in that env."""
        if not self.data:
            for k, v in step.items():
                self.data[k] = torch.zeros((self.capacity, *v.shape), dtype=v.dtype, device=self.device)
        added = self.data.keys() - self.derived
        if step.keys() != added:
            raise KeyError(f"step keys {sorted(step)} differ from the stored keys {sorted(added)}")
        start = episode_start.to(self.device, torch.bool)
        new_ids = self._next_episode + torch.cumsum(start.long(), 0) - 1
        self._current_episode = torch.where(start, new_ids, self._current_episode)
        self._next_episode += start.sum()
        slot = self._steps % self.capacity
        for k, v in step.items():
            self.data[k][slot] = v.to(self.device)
        for k in self.derived:  # a new record's derived fields are zero until written
            self.data[k][slot] = 0
        self.episode[slot] = self._current_episode
        self.stamp[slot] = self._steps
        self._steps += 1

    @property
    def steps_written(self) -> int:
        """Steps added since the buffer was made (the newest `capacity` of them are held)."""
        return self._steps

    def write(self, key: str, slots: Tensor, values: Tensor) -> None:
        """Set field `key` of the records at ring slots `slots` (S,) to `values` (S, num_envs, ...);
        the field is made (zeros) at its first write, and is zero for records added after."""
        if key not in self.data:
            if not self.data:
                raise KeyError(f"write {key!r}: nothing stored yet")
            self.data[key] = torch.zeros((self.capacity, *values.shape[1:]), dtype=values.dtype, device=self.device)
            self.derived.add(key)
        elif key not in self.derived:
            raise KeyError(f"write {key!r}: a field of the added steps, not a derived one")
        self.data[key][slots] = values

    def valid_starts(self, length: int, recent: int | None = None) -> Tensor:
        """(capacity, num_envs) bool: clips of ``length`` steps may start here; with `recent`,
        only clips that lie within the newest `recent` steps."""
        if not 1 <= length <= self.capacity:
            raise ValueError(f"clip length {length} must be in [1, {self.capacity}]")
        end = (torch.arange(self.capacity, device=self.device) + length - 1) % self.capacity
        contiguous = (self.stamp >= 0) & (self.stamp[end] == self.stamp + length - 1)
        if recent is not None:
            contiguous &= self.stamp >= self._steps - recent
        return contiguous[:, None] & (self.episode == self.episode[end])

    def num_valid_starts(self, length: int, recent: int | None = None) -> int:
        return int(self.valid_starts(length, recent).sum())

    def sample(self, batch_size: int, length: int, keys: Iterable[str] | None = None,
               recent: int | None = None, check: bool = True) -> dict[str, Tensor]:
        """Clips {key: (batch_size, length, ...)} drawn uniformly (with replacement) among
        valid (start, env) pairs (within the newest `recent` steps, if given). The draw reads
        nothing back to the host; `check` (one host read) first makes sure a valid clip exists,
        which a caller that counted them (`num_valid_starts`) may skip."""
        valid = self.valid_starts(length, recent)
        if check and not bool(valid.any()):
            raise ValueError(f"no valid clip of length {length}: {self._steps} steps written, "
                             f"capacity {self.capacity}; collect longer episodes or sample shorter clips")
        flat = torch.multinomial(valid.flatten().float(), batch_size, replacement=True)
        start, env = flat // self.num_envs, flat % self.num_envs
        t = (start[:, None] + torch.arange(length, device=self.device)) % self.capacity
        env = env[:, None].expand(-1, length)
        return {k: self.data[k][t, env] for k in (self.data if keys is None else keys)}

    def sample_records(self, batch_size: int, length: int, keys: Iterable[str] | None = None,
                       check: bool = True) -> dict[str, Tensor]:
        """{key: (batch_size, length, ...)} of batch_size x length records drawn independently and
        uniformly (with replacement) from all stored records: every record is equally likely,
        those just before an episode's end too (which windows of `length` under-sample)."""
        flat = self.sample(batch_size * length, 1, keys, check=check)
        return {k: v.reshape(batch_size, length, *v.shape[2:]) for k, v in flat.items()}
