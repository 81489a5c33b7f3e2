"""Running mean / variance normaliser (float64 statistics merged batch by batch, exact in any batching): the
learner updates it and broadcasts its state; actors only apply it."""
from __future__ import annotations

from typing import Mapping

import numpy as np
import torch

__all__ = ["RunningNormalizer"]


class RunningNormalizer:
    """``normalize(x) = clip((x - mean) / sqrt(var + eps), -clip, clip)`` with running statistics.

    Before any update ``mean = 0`` and ``var = 1`` (identity up to ``eps``).
    ``clip=None`` disables clipping.
    """

    def __init__(self, size: int, clip: float | None = 5.0, eps: float = 1e-8):
        if int(size) <= 0:
            raise ValueError(f"size must be positive, got {size}")
        if clip is not None and clip <= 0:
            raise ValueError(f"clip must be positive or None, got {clip}")
        if eps < 0:
            raise ValueError(f"eps must be >= 0, got {eps}")
        self.size = int(size)
        self.clip = None if clip is None else float(clip)
        self.eps = float(eps)
        self.mean = np.zeros(self.size, dtype=np.float64)
        self.var = np.ones(self.size, dtype=np.float64)
        self.count = 0.0
        self._f32: tuple[np.ndarray, np.ndarray] | None = None  # (mean, std) as float32; None = stale

    @property
    def std(self) -> np.ndarray:
        return np.sqrt(self.var + self.eps)

    def update(self, batch) -> None:
        """Merge a batch of shape ``(..., size)`` (numpy or torch) into the statistics."""
        if isinstance(batch, torch.Tensor):
            batch = batch.detach().cpu().numpy()
        x = np.asarray(batch, dtype=np.float64)
        if x.ndim == 0 or x.shape[-1] != self.size:
            raise ValueError(f"batch shape {x.shape} does not end in size {self.size}")
        x = x.reshape(-1, self.size)
        n = x.shape[0]
        if n == 0:
            return
        if not np.all(np.isfinite(x)):
            raise ValueError("batch contains non-finite values; refusing to corrupt the running statistics")
        b_mean = x.mean(axis=0)
        b_var = x.var(axis=0)
        total = self.count + n
        delta = b_mean - self.mean
        m2 = self.var * self.count + b_var * n + delta ** 2 * (self.count * n / total)
        self.mean = self.mean + delta * (n / total)
        self.var = m2 / total
        self.count = total
        self._f32 = None

    def _float32_stats(self) -> tuple[np.ndarray, np.ndarray]:
        """(mean, std) as float32, computed once after each change of the statistics."""
        if self._f32 is None:
            self._f32 = (self.mean.astype(np.float32), self.std.astype(np.float32))
        return self._f32

    def normalize(self, x, out: np.ndarray | None = None):
        """Normalise numpy (returns float32) or torch (keeps dtype / device) input of shape ``(..., size)``.

        Both paths compute in float32 with the same operations, so the rollout actors (numpy) and the
        learner (either) see bit-identical inputs. ``out`` (numpy only, float32, the shape of ``x``)
        receives the result without allocating (the actors' per-step path).
        """
        if x.shape[-1] != self.size:
            raise ValueError(f"input shape {tuple(x.shape)} does not end in size {self.size}")
        if isinstance(x, torch.Tensor):
            mean = torch.as_tensor(self.mean, dtype=x.dtype, device=x.device)
            std = torch.as_tensor(self.std, dtype=x.dtype, device=x.device)
            y = (x - mean) / std
            return y if self.clip is None else torch.clamp(y, -self.clip, self.clip)
        mean, std = self._float32_stats()
        if out is None:
            out = np.empty(np.shape(x), dtype=np.float32)
        np.subtract(np.asarray(x, dtype=np.float32), mean, out=out)
        np.divide(out, std, out=out)
        if self.clip is not None:  # np.clip is several times slower than the pair on small arrays
            np.minimum(out, self.clip, out=out)
            np.maximum(out, -self.clip, out=out)
        return out

    def state_dict(self) -> dict:
        """``{'mean': float64 array, 'var': float64 array, 'count': float}`` (copies)."""
        return {"mean": self.mean.copy(), "var": self.var.copy(), "count": float(self.count)}

    def load_state_dict(self, state: Mapping) -> None:
        mean = np.asarray(state["mean"], dtype=np.float64).copy()
        var = np.asarray(state["var"], dtype=np.float64).copy()
        count = float(state["count"])
        if mean.shape != (self.size,) or var.shape != (self.size,):
            raise ValueError(f"state shapes mean {mean.shape}, var {var.shape} != ({self.size},)")
        if count < 0 or np.any(var < 0) or not (np.all(np.isfinite(mean)) and np.all(np.isfinite(var))):
            raise ValueError("invalid normaliser state (negative count/var or non-finite values)")
        self.mean, self.var, self.count = mean, var, count
        self._f32 = None
