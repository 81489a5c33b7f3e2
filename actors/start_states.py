"""Precomputed reset states: reference-clip frames on a time grid and the default standing pose, with
their AMP frame histories."""
from __future__ import annotations

import bisect
import math

import mujoco
import numpy as np

import motions
from motions.amp_obs import AmpObservation


class StartStates:
    """Reset states: reference-clip frames on a ``grid_hz`` time grid plus the default standing pose.

    Each entry holds qpos (lifted so the lowest geom point is at least ``lift_margin`` above the floor;
    reference frames are only ever lifted, the default pose is also lowered onto the floor), qvel and
    the AMP frame history (K frames one control step apart, oldest first, the last one the entry's
    own state; the older frames come from the clip at t - k * dt with the same lift, the default pose
    repeats its frame). Precomputing keeps a reset to a few array copies and one forward pass.
    """

    def __init__(self, model: mujoco.MjModel, library: motions.MotionLibrary, amp: AmpObservation,
                 control_dt: float, lift_margin: float, grid_hz: int):
        self.model, self.library, self.amp = model, library, amp
        self.control_dt, self.lift_margin = float(control_dt), float(lift_margin)
        self._lowest = motions.LowestGeomHeight(model)
        self._data = mujoco.MjData(model)
        qpos, qvel, history, clip_ids, times, starts, counts = [], [], [], [], [], [], []
        total = 0
        for c, clip in enumerate(library.clips):
            m = max(1, math.ceil(clip.duration * grid_hz - 1e-9))
            grid = np.arange(m if clip.loop else m + 1) * (clip.duration / m)  # a loop's end = its start
            q, v, h = self.reference(c, grid)
            qpos.append(q), qvel.append(v), history.append(h)
            clip_ids.append(np.full(grid.size, c)), times.append(grid)
            starts.append(total), counts.append(grid.size)
            total += grid.size
        q, v, h = self.default_pose()
        qpos.append(q), qvel.append(v), history.append(h), clip_ids.append([-1]), times.append([0.0])
        self.qpos = np.concatenate(qpos)
        self.qvel = np.concatenate(qvel)
        self.history = np.concatenate(history)
        self.clip_id = np.concatenate(clip_ids).astype(np.int64)
        self.time = np.concatenate(times)
        self.clip_start, self.clip_count = starts, counts  # first entry and entry count of each clip
        self.default_entry = total
        self._cum_weights = np.cumsum(library.weights).tolist()

    def lowest(self, qpos: np.ndarray) -> float:
        """The lowest geom point of the model at ``qpos`` (mj_kinematics on a scratch MjData)."""
        d = self._data
        d.qpos[:] = qpos
        mujoco.mj_kinematics(self.model, d)
        return self._lowest(d)

    def reference(self, clip_id: int, times: np.ndarray):
        """(qpos (S, nq), qvel (S, nv), history (S, K, F)) of clip ``clip_id`` at ``times`` (exact)."""
        times = np.asarray(times, dtype=np.float64).reshape(-1)
        k = self.amp.num_frames
        frame_times = self.amp.frame_times(times, self.control_dt).reshape(-1)
        qpos, qvel = self.library.states(np.full(frame_times.size, clip_id), frame_times)
        qpos = qpos.reshape(times.size, k, -1)
        for s in range(times.size):
            qpos[s, :, 2] += max(0.0, self.lift_margin - self.lowest(qpos[s, -1]))
        qpos = qpos.reshape(frame_times.size, -1)
        history = self.amp.features_batch(qpos, qvel, self._data).reshape(times.size, k, -1)
        return qpos[k - 1::k].copy(), qvel[k - 1::k].copy(), history

    def default_pose(self):
        """The model's qpos0 (joint angles 0: standing, arms down) at the origin, feet on the floor."""
        qpos = self.model.qpos0.copy()
        qpos[0:2] = 0.0
        qpos[3:7] = (1.0, 0.0, 0.0, 0.0)
        qpos[2] += self.lift_margin - self.lowest(qpos)
        return self.explicit(qpos, np.zeros(self.model.nv))

    def explicit(self, qpos: np.ndarray, qvel: np.ndarray):
        """An entry for a given state, as is (no lift), its frame repeated as history."""
        qpos = np.asarray(qpos, dtype=np.float64).reshape(1, -1)
        qvel = np.asarray(qvel, dtype=np.float64).reshape(1, -1)
        frame = self.amp.features_batch(qpos, qvel, self._data)[0]
        return qpos, qvel, self.amp.new_history(frame)[None]

    def choose(self, u_clip: float, u_time: float) -> tuple[int, int]:
        """(clip, entry) of a reference start for uniforms in [0, 1): clip by library weight, grid time
        uniform (plain floats and bisect: resets come one or two at a time)."""
        clip = min(bisect.bisect_right(self._cum_weights, u_clip), len(self.clip_count) - 1)
        count = self.clip_count[clip]
        return clip, self.clip_start[clip] + min(int(u_time * count), count - 1)
