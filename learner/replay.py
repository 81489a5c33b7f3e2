"""Replay buffer of agent AMP observations, so the discriminator keeps penalising behaviour the policy has left."""
from __future__ import annotations

import numpy as np
import torch

__all__ = ["ReplayBuffer"]


class ReplayBuffer:
    """Ring buffer of ``capacity`` rows of size ``obs_size``; the oldest rows are overwritten first."""

    def __init__(self, capacity: int, obs_size: int):
        if int(capacity) <= 0 or int(obs_size) <= 0:
            raise ValueError(f"capacity and obs_size must be positive, got {capacity}, {obs_size}")
        self.capacity, self.obs_size = int(capacity), int(obs_size)
        self.data = np.zeros((self.capacity, self.obs_size), dtype=np.float32)
        self.head = 0   # next row to write
        self.size = 0   # rows filled

    def __len__(self) -> int:
        return self.size

    def add(self, batch) -> None:
        """Append rows of shape ``(..., obs_size)``; a batch larger than the capacity keeps its last rows."""
        if isinstance(batch, torch.Tensor):
            batch = batch.detach().cpu().numpy()
        x = np.asarray(batch, dtype=np.float32)
        if x.ndim == 0 or x.shape[-1] != self.obs_size:
            raise ValueError(f"batch shape {x.shape} does not end in obs_size {self.obs_size}")
        x = x.reshape(-1, self.obs_size)
        if len(x) > self.capacity:
            # Keep the last `capacity` rows, but advance head as if all were written.
            skip = len(x) - self.capacity
            self.head = (self.head + skip) % self.capacity
            x = x[skip:]
        n = len(x)
        first = min(n, self.capacity - self.head)
        self.data[self.head:self.head + first] = x[:first]
        self.data[:n - first] = x[first:]
        self.head = (self.head + n) % self.capacity
        self.size = min(self.size + n, self.capacity)

    def sample(self, n: int, rng) -> np.ndarray:
        """``n`` rows drawn uniformly with replacement (a copy); ``rng`` is a numpy or torch Generator."""
        if self.size == 0:
            raise ValueError("cannot sample from an empty replay buffer")
        if n < 0:
            raise ValueError(f"n must be >= 0, got {n}")
        if isinstance(rng, torch.Generator):
            idx = torch.randint(0, self.size, (n,), generator=rng).numpy()
        elif isinstance(rng, np.random.Generator):
            idx = rng.integers(0, self.size, size=n)
        else:
            raise TypeError(f"rng must be numpy.random.Generator or torch.Generator, got {type(rng).__name__}")
        return self.data[idx]

    def state_dict(self) -> dict:
        return {"data": self.data[: self.size].copy(), "head": self.head, "capacity": self.capacity}

    def load_state_dict(self, state) -> None:
        data = np.asarray(state["data"], dtype=np.float32)
        if int(state["capacity"]) != self.capacity or data.ndim != 2 or data.shape[1] != self.obs_size \
                or len(data) > self.capacity:
            raise ValueError(f"replay state {data.shape} / capacity {state['capacity']} does not fit "
                             f"({self.capacity}, {self.obs_size})")
        self.data[:] = 0.0
        self.data[: len(data)] = data
        self.size = len(data)
        self.head = int(state["head"]) % self.capacity
