"""Rollout storage (T steps x N envs), generalised advantage estimation and the minibatch iterator."""
from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Iterator

import numpy as np
import torch

__all__ = ["compute_gae", "RolloutBatch", "RolloutStorage", "minibatch_indices"]


def compute_gae(rewards, values, next_values, terminated, truncated, gamma: float, lam: float):
    """Generalised advantage estimation over the leading time axis (shapes ``(T, ...)``).

    ``delta_t = r_t + gamma * (1 - term_t) * next_values_t - values_t``;
    ``A_t = delta_t + gamma * lam * (1 - (term_t | trunc_t)) * A_{t+1}``; ``returns = A + values``.

    ``next_values[t]`` is the value of the observation step ``t`` reached, before any reset: ``V(s_{t+1})``
    when the episode goes on, ``V(final obs)`` when it was truncated (cut by the time limit, not over);
    ignored when it terminated (no bootstrap). The recursion is cut at every episode end, since
    ``s_{t+1}`` then belongs to a new episode.
    Works on numpy arrays or torch tensors (result in the float dtype of ``rewards``).
    Returns ``(advantages, returns)``.
    """
    if not (0.0 <= gamma <= 1.0 and 0.0 <= lam <= 1.0):
        raise ValueError(f"gamma and lam must be in [0, 1], got {gamma}, {lam}")
    arrays = (rewards, values, next_values, terminated, truncated)
    shape = tuple(rewards.shape)
    for name, a in zip(("values", "next_values", "terminated", "truncated"), arrays[1:]):
        if tuple(a.shape) != shape:
            raise ValueError(f"{name} shape {tuple(a.shape)} != rewards shape {shape}")
    if len(shape) == 0:
        raise ValueError("rewards need a leading time axis")
    if isinstance(rewards, torch.Tensor):
        dt = rewards.dtype
        cv = lambda a: torch.as_tensor(a, device=rewards.device).to(dt)  # noqa: E731
        advantages = torch.zeros_like(rewards)
        last = torch.zeros_like(rewards[0])
    else:
        dt = np.asarray(rewards).dtype if np.issubdtype(np.asarray(rewards).dtype, np.floating) else np.float64
        cv = lambda a: np.asarray(a).astype(dt)  # noqa: E731
        advantages = np.zeros(shape, dtype=dt)
        last = np.zeros(shape[1:], dtype=dt)
    r, v, nv = cv(rewards), cv(values), cv(next_values)
    term = cv(terminated != 0)
    done = cv((terminated != 0) | (truncated != 0))
    for t in reversed(range(shape[0])):
        delta = r[t] + gamma * (1.0 - term[t]) * nv[t] - v[t]
        last = delta + gamma * lam * (1.0 - done[t]) * last
        advantages[t] = last
    return advantages, advantages + v


def minibatch_indices(batch_size: int, minibatch_size: int, generator: torch.Generator | None = None,
                      drop_last: bool = False) -> Iterator[torch.Tensor]:
    """A random permutation of ``range(batch_size)`` cut into chunks of ``minibatch_size``.

    The last, smaller chunk is kept unless ``drop_last`` (or it is the only one).
    """
    if batch_size <= 0 or minibatch_size <= 0:
        raise ValueError(f"batch_size and minibatch_size must be positive, got {batch_size}, {minibatch_size}")
    perm = torch.randperm(batch_size, generator=generator)
    for start in range(0, batch_size, minibatch_size):
        idx = perm[start:start + minibatch_size]
        if drop_last and len(idx) < minibatch_size and start > 0:
            return
        yield idx


@dataclass
class RolloutBatch:
    """Flat PPO training batch of ``B = T * N`` samples (torch tensors, one device)."""

    obs: torch.Tensor         # (B, obs_size)
    actions: torch.Tensor     # (B, action_size)
    log_probs: torch.Tensor   # (B,)  log pi_old(a|s)
    values: torch.Tensor      # (B,)  V_old(s)
    advantages: torch.Tensor  # (B,)
    returns: torch.Tensor     # (B,)  advantages + values

    def __post_init__(self):
        b = self.obs.shape[0]
        for f in fields(self):
            t = getattr(self, f.name)
            if t.shape[0] != b:
                raise ValueError(f"{f.name} has {t.shape[0]} rows, obs has {b}")

    def __len__(self) -> int:
        return self.obs.shape[0]

    def index(self, idx) -> "RolloutBatch":
        return RolloutBatch(**{f.name: getattr(self, f.name)[idx] for f in fields(self)})

    def to(self, device) -> "RolloutBatch":
        return RolloutBatch(**{f.name: getattr(self, f.name).to(device) for f in fields(self)})

    def minibatches(self, minibatch_size: int, generator: torch.Generator | None = None,
                    drop_last: bool = False) -> Iterator["RolloutBatch"]:
        for idx in minibatch_indices(len(self), minibatch_size, generator, drop_last):
            yield self.index(idx.to(self.obs.device))


class RolloutStorage:
    """Fixed-size ``(T, N)`` rollout buffer (float32 torch tensors; numpy or torch accepted on input).

    Fill it step by step with :meth:`insert` (+ :meth:`set_last_values`) or in
    one go with :meth:`from_arrays`; set ``rewards`` (combined reward), then
    :meth:`compute_returns` and :meth:`flatten`.
    """

    def __init__(self, num_steps: int, num_envs: int, obs_size: int, action_size: int, device="cpu"):
        if min(num_steps, num_envs, obs_size, action_size) <= 0:
            raise ValueError("num_steps, num_envs, obs_size and action_size must be positive")
        self.num_steps, self.num_envs = int(num_steps), int(num_envs)
        self.obs_size, self.action_size = int(obs_size), int(action_size)
        self.device = torch.device(device)
        T, N = self.num_steps, self.num_envs
        z = lambda *s: torch.zeros(*s, dtype=torch.float32, device=self.device)  # noqa: E731
        self.obs = z(T, N, obs_size)
        self.actions = z(T, N, action_size)
        self.log_probs = z(T, N)
        self.values = z(T, N)
        self.rewards = z(T, N)
        self.terminated = torch.zeros(T, N, dtype=torch.bool, device=self.device)
        self.truncated = torch.zeros(T, N, dtype=torch.bool, device=self.device)
        self.final_values = z(T, N)   # V(final pre-reset obs); read only where truncated
        self.last_values = z(N)       # V(obs after the last step)
        self.advantages = z(T, N)
        self.returns = z(T, N)
        self._has_returns = False

    def _put(self, name: str, value, t=None) -> None:
        dst = getattr(self, name)
        target = dst if t is None else dst[t]
        src = torch.as_tensor(np.asarray(value) if not isinstance(value, torch.Tensor) else value,
                              device=self.device).to(dst.dtype)
        if tuple(src.shape) != tuple(target.shape):
            raise ValueError(f"{name}: shape {tuple(src.shape)} != expected {tuple(target.shape)}")
        target.copy_(src)
        self._has_returns = False

    def insert(self, t: int, obs, actions, log_probs, values, rewards, terminated, truncated,
               final_values=None) -> None:
        """Write step ``t`` for all envs; ``final_values`` needed where ``truncated`` (zeros if omitted)."""
        if not 0 <= t < self.num_steps:
            raise IndexError(f"step {t} outside [0, {self.num_steps})")
        for name, val in (("obs", obs), ("actions", actions), ("log_probs", log_probs), ("values", values),
                          ("rewards", rewards), ("terminated", terminated), ("truncated", truncated)):
            self._put(name, val, t)
        self._put("final_values", torch.zeros(self.num_envs) if final_values is None else final_values, t)

    def set_last_values(self, last_values) -> None:
        self._put("last_values", last_values)

    def set_rewards(self, rewards) -> None:
        """Overwrite the (combined) rewards, shape ``(T, N)``."""
        self._put("rewards", rewards)

    @classmethod
    def from_arrays(cls, *, obs, actions, log_probs, values, rewards, terminated, truncated,
                    final_values, last_values, device="cpu") -> "RolloutStorage":
        """Build from whole ``(T, N, ...)`` arrays (e.g. actor chunks concatenated on axis 1)."""
        T, N, obs_size = np.shape(obs)
        storage = cls(T, N, obs_size, np.shape(actions)[-1], device)
        for name, val in (("obs", obs), ("actions", actions), ("log_probs", log_probs), ("values", values),
                          ("rewards", rewards), ("terminated", terminated), ("truncated", truncated),
                          ("final_values", final_values), ("last_values", last_values)):
            storage._put(name, val)
        return storage

    def next_values(self) -> torch.Tensor:
        """``V`` of the state each step reached (see module doc): next step's value, last bootstrap
        value at ``t = T - 1``, ``final_values`` where truncated."""
        nxt = torch.cat([self.values[1:], self.last_values[None]], dim=0)
        return torch.where(self.truncated, self.final_values, nxt)

    def compute_returns(self, gamma: float, lam: float) -> None:
        self.advantages, self.returns = compute_gae(self.rewards, self.values, self.next_values(),
                                                    self.terminated, self.truncated, gamma, lam)
        self._has_returns = True

    def flatten(self) -> RolloutBatch:
        if not self._has_returns:
            raise RuntimeError("call compute_returns() after the last write and before flatten()")
        B = self.num_steps * self.num_envs
        return RolloutBatch(obs=self.obs.reshape(B, self.obs_size),
                            actions=self.actions.reshape(B, self.action_size),
                            log_probs=self.log_probs.reshape(B), values=self.values.reshape(B),
                            advantages=self.advantages.reshape(B), returns=self.returns.reshape(B))
