"""The motion library: a set of clips with precomputed AMP feature tables, sampled for reference states
(qpos, qvel) and stacked AMP demonstrations.

Grid: clip c gets S_c = ceil(frame_dt_c * grid_substeps / amp_dt) points per frame interval, so the step
is frame_dt_c / S_c <= amp_dt / grid_substeps (default 8: 1/240 s, about 4.2 ms, for the 30 fps clips), and
every clip frame is a grid point. A demo frame at time t is the linear interpolation of the two grid
points around t. Hinge positions and velocities are linear between clip frames, so they come out exact;
the rotation, heading-frame velocities and key-body positions are off from the exact features of
``clip.sample(t)`` by far less than 1 % of their range (tests check the bound). Looping clips wrap (the
features ignore horizontal position and heading, so a cycle's drift does not change them); for
non-looping clips times before 0 or after the end are clamped, as in MotionClip.sample.
"""
from __future__ import annotations

import math
from typing import Sequence

import mujoco
import numpy as np

from .amp_obs import AmpObservation
from .clip import MotionClip, load_clip
from .errors import MotionError
from .mirror import mirrored_clip
from .model import load_model


class MotionLibrary:
    """Clips plus precomputed AMP feature tables; every sampling method is vectorised."""

    def __init__(self, clips: Sequence[MotionClip | str], model: mujoco.MjModel | None = None,
                 amp_num_frames: int = 2, amp_dt: float = 1.0 / 30.0,
                 weights: Sequence[float] | None = None, *, grid_substeps: int = 8,
                 amp_excluded_joints: Sequence[str] = (), mirror: bool | Sequence[bool] = False):
        if len(clips) == 0:
            raise MotionError("MotionLibrary: needs at least one clip")
        if not (amp_dt > 0 and math.isfinite(amp_dt)):
            raise MotionError(f"MotionLibrary: amp_dt must be positive, got {amp_dt}")
        if int(grid_substeps) < 1:
            raise MotionError(f"MotionLibrary: grid_substeps must be >= 1, got {grid_substeps}")
        self.model = load_model() if model is None else model
        #: The clips as given; a clip whose ``mirror`` flag is set (one bool for all, or one per clip) is
        #: followed in ``clips`` by its mirror image, at the same weight. Pose errors compare against
        #: ``source_clips``.
        self.source_clips: tuple[MotionClip, ...] = tuple(
            c if isinstance(c, MotionClip) else load_clip(c, self.model) for c in clips)
        flags = [bool(mirror)] * len(clips) if isinstance(mirror, (bool, np.bool_)) else [bool(m) for m in mirror]
        if len(flags) != len(clips):
            raise MotionError(f"MotionLibrary: {len(flags)} mirror flags for {len(clips)} clips")
        self.clips: tuple[MotionClip, ...] = tuple(
            x for c, m in zip(self.source_clips, flags) for x in ((c, mirrored_clip(c, self.model)) if m else (c,)))
        if weights is not None:
            weights = np.asarray(weights, dtype=np.float64).reshape(-1)
            if weights.shape[0] == len(flags):  # else _normalise_weights names the mismatch
                weights = np.repeat(weights, [2 if m else 1 for m in flags])
        for c in self.clips:
            if c.qpos.shape[1] != self.model.nq:
                raise MotionError(f"MotionLibrary: clip {c.name} has nq {c.qpos.shape[1]}, model {self.model.nq}")
        self.weights = self._normalise_weights(weights, len(self.clips))
        self.amp = AmpObservation(self.model, amp_num_frames, amp_excluded_joints)
        self.amp_dt = float(amp_dt)
        self.grid_substeps = int(grid_substeps)

        self._durations = np.array([c.duration for c in self.clips])
        self._loop = np.array([c.loop for c in self.clips])
        data = mujoco.MjData(self.model)
        tables, starts, steps, counts = [], [], [], []
        start = 0
        for c in self.clips:
            per_frame = max(1, math.ceil(c.frame_dt * self.grid_substeps / self.amp_dt - 1e-9))
            times, qpos, qvel = c.grid(per_frame)
            tables.append(self.amp.features_batch(qpos, qvel, data))
            starts.append(start)
            steps.append(c.frame_dt / per_frame)
            counts.append(times.size - 1)
            start += times.size
        self._table = np.concatenate(tables).astype(np.float32)
        self._grid_start = np.array(starts, dtype=np.int64)
        self._grid_step = np.array(steps)
        self._grid_count = np.array(counts, dtype=np.int64)

    @staticmethod
    def _normalise_weights(weights, n: int) -> np.ndarray:
        if weights is None:
            return np.full(n, 1.0 / n)
        w = np.asarray(weights, dtype=np.float64).reshape(-1)
        if w.shape[0] != n or not np.isfinite(w).all() or (w < 0).any() or w.sum() <= 0:
            raise MotionError(f"MotionLibrary: weights must be {n} finite non-negative numbers with a "
                              f"positive sum, got {list(np.atleast_1d(weights))}")
        return w / w.sum()

    # -- description -------------------------------------------------------------------------------

    @property
    def num_clips(self) -> int:
        return len(self.clips)

    @property
    def clip_names(self) -> tuple[str, ...]:
        return tuple(c.name for c in self.clips)

    @property
    def amp_obs_size(self) -> int:
        """Length of one stacked AMP observation (amp_num_frames * frame size)."""
        return self.amp.size

    @property
    def amp_frame_size(self) -> int:
        return self.amp.frame_size

    @property
    def grid_points(self) -> int:
        """Total number of precomputed feature frames over all clips."""
        return int(self._table.shape[0])

    def target_speed(self, clip_id: int) -> float:
        """Path speed of clip ``clip_id`` (m/s; MotionClip.speed)."""
        return self.clips[int(clip_id)].speed

    # -- reference states --------------------------------------------------------------------------

    def sample_times(self, rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
        """(clip_ids int64 (n,), times float64 (n,)): clips drawn by weight, times uniform in [0, duration)."""
        clip_ids = rng.choice(self.num_clips, size=int(n), p=self.weights).astype(np.int64)
        times = rng.random(int(n)) * self._durations[clip_ids]
        return clip_ids, times

    def states(self, clip_ids: np.ndarray, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(qpos (n, nq), qvel (n, nv)) of each (clip, time) pair, as MotionClip.sample_batch."""
        clip_ids = np.asarray(clip_ids, dtype=np.int64).reshape(-1)
        times = np.asarray(times, dtype=np.float64).reshape(-1)
        qpos = np.empty((clip_ids.shape[0], self.model.nq))
        qvel = np.empty((clip_ids.shape[0], self.model.nv))
        for c in np.unique(clip_ids):
            rows = clip_ids == c
            qpos[rows], qvel[rows] = self.clips[c].sample_batch(times[rows])
        return qpos, qvel

    def state(self, clip_id: int, time: float) -> tuple[np.ndarray, np.ndarray]:
        """(qpos (nq,), qvel (nv,)) of clip ``clip_id`` at ``time``."""
        return self.clips[int(clip_id)].sample(time)

    def sample_state(self, rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
        """(qpos (n, nq), qvel (n, nv)) at random clips and times (see sample_times)."""
        return self.states(*self.sample_times(rng, n))

    # -- AMP demonstrations ------------------------------------------------------------------------

    def amp_demos(self, clip_ids: np.ndarray, times: np.ndarray) -> np.ndarray:
        """Stacked demo observations (n, amp_obs_size) float32: frames at t-(K-1)*amp_dt ... t, from the grid."""
        clip_ids = np.asarray(clip_ids, dtype=np.int64).reshape(-1)
        times = np.asarray(times, dtype=np.float64).reshape(-1)
        count = self._grid_count[clip_ids][:, None]
        u = self.amp.frame_times(times, self.amp_dt) / self._grid_step[clip_ids][:, None]
        u = np.where(self._loop[clip_ids][:, None], np.mod(u, count), np.clip(u, 0, count))
        i0 = np.minimum(u.astype(np.int64), count - 1)  # u >= 0 here, so astype floors
        w = (u - i0).astype(np.float32)[..., None]
        idx = self._grid_start[clip_ids][:, None] + i0
        f0 = self._table[idx]
        return self.amp.stack(f0 + w * (self._table[idx + 1] - f0))

    def sample_amp_demos(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """n demonstration observations (n, amp_obs_size) float32 at random clips and times."""
        return self.amp_demos(*self.sample_times(rng, n))

    def exact_amp_demos(self, clip_ids: np.ndarray, times: np.ndarray) -> np.ndarray:
        """As amp_demos but from exact clip states (mj_kinematics per frame; slow, float64): a reference."""
        clip_ids = np.asarray(clip_ids, dtype=np.int64).reshape(-1)
        times = np.asarray(times, dtype=np.float64).reshape(-1)
        k = self.amp.num_frames
        frame_times = self.amp.frame_times(times, self.amp_dt).reshape(-1)
        qpos, qvel = self.states(np.repeat(clip_ids, k), frame_times)
        frames = self.amp.features_batch(qpos, qvel).reshape(-1, k, self.amp.frame_size)
        return self.amp.stack(frames)
