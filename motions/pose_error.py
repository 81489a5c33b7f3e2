"""Pose error of simulated humanoid states against a reference clip, heading- and position-invariant.

Reference grid. At construction every clip is sampled on a dense time grid: every clip frame plus
interpolated points (``MotionClip.grid``: linear hinges, slerped root rotation), ``substeps`` points per
1/30 s of clip, so a 30 fps clip gets ``substeps - 1`` points between frames (153 states for the walk
clip with the default 4) and a 120 fps clip its frames alone. For each grid state the features are
precomputed from ``mj_kinematics``:

* ``positions`` (B, 3): origins (``data.xpos``) of the compared bodies minus the root origin, in the
  root's heading frame (the world turned about +z by the heading, the yaw of the root x axis, as in
  ``motions.amp_obs``). Default bodies: every body of the model except the world and the root
  itself (the root's offset is zero by construction), 14 for the shipped humanoid.
* ``root_rotation`` (4,): the root orientation quaternion with the heading removed,
  ``conj(yaw(heading)) * q_root``.
* ``joints`` (28,): the hinge angles ``qpos[7:]``.

Errors of one simulated state against one grid state:

* ``position``: mean over bodies of the Euclidean distance of the relative positions (metres);
* ``rotation``: angle (radians, in [0, pi]) of the rotation between the two heading-free root
  orientations. Body orientations are *not* included: the joint term already measures every body's
  orientation relative to its parent, and the position term the resulting limb placement;
* ``joint``: mean over the 28 hinges of ``|angle difference|`` (radians);
* ``total = 0.1 * position + 0.2 * rotation + 0.7 * joint`` (the seed paper's weighting).

Each simulated state is compared with its *nearest* grid state: the one of least ``total``, over every
clip given (a dataset's clips together); the four numbers reported are those of that grid state (so a state lying exactly on the clip scores 0, and a
state between grid points scores at most the error of the grid spacing, about 1/120 s of motion for
the 30 fps clips). The search ranks the whole grid in float32 (torch) and picks among its best
``_CANDIDATES`` by the exact float64 errors. Because every term is expressed in the root's heading frame, translating the
character or turning it about the vertical leaves the error unchanged. Velocities play no part.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import mujoco
import numpy as np
import torch

from motions import MotionClip, load_model
from motions.model import ROOT_BODY, body_id, require_free_root
from motions.rotations import heading_angle, quat_conj, quat_mul, to_heading_frame, yaw_quat

#: Weights of the total pose error (position, rotation, joint), from the seed paper.
POSITION_WEIGHT = 0.1
ROTATION_WEIGHT = 0.2
JOINT_WEIGHT = 0.7

#: Pair-wise work per chunk in the nearest-neighbour search (elements of the largest temporary).
_CHUNK_ELEMENTS = 4_000_000
#: Grid states the float32 ranking hands to the exact float64 comparison per simulated state.
_CANDIDATES = 8
#: The frame interval ``substeps`` counts in (s).
_SUBSTEP_BASE_DT = 1.0 / 30.0


@dataclass(frozen=True)
class PoseFeatures:
    """Heading-frame pose features of N states (see the module docstring)."""

    positions: np.ndarray       # (N, B, 3) body origins minus the root origin, heading frame
    root_rotation: np.ndarray   # (N, 4) heading-free root quaternion (w first), w >= 0
    joints: np.ndarray          # (N, J) hinge angles qpos[7:]

    def __len__(self) -> int:
        return int(self.joints.shape[0])


def quat_angle(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Rotation angle (radians, [0, pi]) between unit quaternions a and b (broadcast over leading axes).

    Uses ``4 * atan2(|a - s b|, |a + s b|)`` with ``s = sign(a . b)``: accurate also for tiny angles,
    where ``2 * acos(|a . b|)`` loses half its digits.
    """
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    s = np.where(np.sum(a * b, axis=-1, keepdims=True) < 0.0, -1.0, 1.0)
    sb = s * b
    return 4.0 * np.arctan2(np.linalg.norm(a - sb, axis=-1), np.linalg.norm(a + sb, axis=-1))


class PoseErrorMetric:
    """Nearest-reference pose error of simulated states (see the module docstring).

    ``clips``: one :class:`~motions.MotionClip` or several (the nearest state over all of them is used).
    ``model``: the humanoid the clips were converted for (default ``motions.load_model()``); any model
    with the same bodies and joints works (e.g. the environment's prepared copy).
    ``substeps``: grid points per 1/30 s of clip (>= 1; every clip frame is one). ``bodies``: names of the bodies whose
    relative positions are compared (default: all but the world and the root).
    """

    def __init__(self, clips: MotionClip | Sequence[MotionClip], model: mujoco.MjModel | None = None,
                 substeps: int = 4, bodies: Sequence[str] | None = None):
        self.model = load_model() if model is None else model
        clips = (clips,) if isinstance(clips, MotionClip) else tuple(clips)
        if not clips:
            raise ValueError("PoseErrorMetric needs at least one clip")
        if int(substeps) < 1:
            raise ValueError(f"substeps must be >= 1, got {substeps}")
        m = self.model
        require_free_root(m, "PoseErrorMetric")
        for c in clips:
            if c.qpos.shape[1] != m.nq:
                raise ValueError(f"clip {c.name} has nq {c.qpos.shape[1]}, the model {m.nq}")
        self.clips = clips
        self.substeps = int(substeps)
        self.root_id = body_id(m, ROOT_BODY)
        if bodies is None:
            ids = [b for b in range(1, m.nbody) if b != self.root_id]
        else:
            ids = [body_id(m, name) for name in bodies]
        if not ids:
            raise ValueError("PoseErrorMetric needs at least one body to compare")
        self.body_ids = np.array(ids, dtype=np.int64)
        self.body_names = tuple(m.body(int(b)).name for b in self.body_ids)
        self._data = mujoco.MjData(m)

        qpos, clip_index, times = [], [], []
        for ci, c in enumerate(clips):
            t, q, _ = c.grid(max(1, math.ceil(self.substeps * c.frame_dt / _SUBSTEP_BASE_DT - 1e-9)))
            qpos.append(q)
            clip_index.append(np.full(t.size, ci, dtype=np.int64))
            times.append(t)
        #: Reference grid: qpos (G, nq), clip index (G,) and clip time (G,) of every grid state.
        self.grid_qpos = np.concatenate(qpos)
        self.grid_clip = np.concatenate(clip_index)
        self.grid_time = np.concatenate(times)
        self.reference = self.features(self.grid_qpos)
        self._tensors: dict[str, torch.Tensor] | None = None

    # ------------------------------------------------------------------ features
    @property
    def grid_size(self) -> int:
        return len(self.reference)

    def features(self, qpos: np.ndarray) -> PoseFeatures:
        """Pose features of N states ``qpos`` (N, nq) (or one state (nq,)), via mj_kinematics."""
        qpos = np.asarray(qpos, dtype=np.float64).reshape(-1, self.model.nq)
        n = qpos.shape[0]
        root_pos = np.empty((n, 3))
        root_quat = np.empty((n, 4))
        body_pos = np.empty((n, self.body_ids.size, 3))
        d = self._data
        for i in range(n):
            d.qpos[:] = qpos[i]
            mujoco.mj_kinematics(self.model, d)
            root_pos[i] = d.xpos[self.root_id]
            root_quat[i] = d.xquat[self.root_id]
            body_pos[i] = d.xpos[self.body_ids]
        return self.features_from_kinematics(root_pos, root_quat, body_pos, qpos[:, 7:])

    def features_of_data(self, data: mujoco.MjData) -> PoseFeatures:
        """Pose features of one MjData on which kinematics (mj_kinematics / mj_forward / mj_step1) ran."""
        return self.features_from_kinematics(data.xpos[self.root_id][None].copy(),
                                             data.xquat[self.root_id][None].copy(),
                                             data.xpos[self.body_ids][None].copy(), data.qpos[None, 7:].copy())

    @staticmethod
    def features_from_kinematics(root_pos: np.ndarray, root_quat: np.ndarray, body_pos: np.ndarray,
                                 joints: np.ndarray) -> PoseFeatures:
        """Features from root origin (N, 3), root quaternion (N, 4), body origins (N, B, 3), hinges (N, J)."""
        root_quat = root_quat / np.linalg.norm(root_quat, axis=-1, keepdims=True)
        heading = heading_angle(root_quat)
        positions = to_heading_frame(body_pos - root_pos[:, None, :], np.cos(heading)[:, None],
                                     np.sin(heading)[:, None])
        local = quat_mul(quat_conj(yaw_quat(heading)), root_quat)
        local = np.where(local[:, :1] < 0.0, -local, local)
        return PoseFeatures(positions=positions, root_rotation=local,
                            joints=np.array(joints, dtype=np.float64))

    # ------------------------------------------------------------------ errors
    def pairwise(self, sim: PoseFeatures, index: np.ndarray) -> dict[str, np.ndarray]:
        """Errors of each simulated state i against the grid state ``index[i]`` (arrays (N,))."""
        ref = self.reference
        index = np.asarray(index, dtype=np.int64).reshape(-1)
        position = np.linalg.norm(sim.positions - ref.positions[index], axis=-1).mean(axis=-1)
        rotation = quat_angle(sim.root_rotation, ref.root_rotation[index])
        joint = np.abs(sim.joints - ref.joints[index]).mean(axis=-1)
        return self._pack(position, rotation, joint, index)

    def nearest(self, sim: PoseFeatures) -> dict[str, np.ndarray]:
        """For each simulated state, the errors against the grid state of least total error."""
        n, g = len(sim), self.grid_size
        if n == 0:
            return self.pairwise(sim, np.empty(0, dtype=np.int64))
        k = min(_CANDIDATES, g)
        ref = self._reference_tensors()
        positions = torch.as_tensor(sim.positions, dtype=torch.float32).transpose(0, 1)  # (B, N, 3)
        rotations = torch.as_tensor(sim.root_rotation, dtype=torch.float32)
        joints = torch.as_tensor(sim.joints, dtype=torch.float32)
        chunk = max(1, _CHUNK_ELEMENTS // g)
        candidates = np.empty((n, k), dtype=np.int64)
        with torch.no_grad():
            for start in range(0, n, chunk):
                sl = slice(start, min(n, start + chunk))
                pos = torch.cdist(positions[:, sl], ref["positions"]).mean(dim=0)
                rot = 2.0 * torch.acos(torch.clamp((rotations[sl] @ ref["rotations"].T).abs(), max=1.0))
                jnt = torch.cdist(joints[sl], ref["joints"], p=1) / joints.shape[1]
                cost = POSITION_WEIGHT * pos + ROTATION_WEIGHT * rot + JOINT_WEIGHT * jnt
                candidates[sl] = torch.topk(cost, k, dim=1, largest=False).indices.numpy()
        # Exact errors of the candidates; the float32 ranking only narrows the search.
        rows = np.repeat(np.arange(n), k)
        exact = self.pairwise(PoseFeatures(sim.positions[rows], sim.root_rotation[rows], sim.joints[rows]),
                              candidates.reshape(-1))["total"].reshape(n, k)
        return self.pairwise(sim, candidates[np.arange(n), np.argmin(exact, axis=1)])

    def _reference_tensors(self) -> dict[str, torch.Tensor]:
        if self._tensors is None:
            ref = self.reference
            self._tensors = {"positions": torch.as_tensor(ref.positions, dtype=torch.float32).transpose(0, 1)
                             .contiguous(),
                             "rotations": torch.as_tensor(ref.root_rotation, dtype=torch.float32),
                             "joints": torch.as_tensor(ref.joints, dtype=torch.float32)}
        return self._tensors

    def _pack(self, position, rotation, joint, index) -> dict[str, np.ndarray]:
        total = POSITION_WEIGHT * position + ROTATION_WEIGHT * rotation + JOINT_WEIGHT * joint
        return {"position": position, "rotation": rotation, "joint": joint, "total": total,
                "index": index, "clip": self.grid_clip[index], "time": self.grid_time[index]}

    def batch(self, qpos: np.ndarray) -> dict[str, np.ndarray]:
        """Nearest-reference errors of N states ``qpos`` (N, nq): arrays (N,) under ``position``,
        ``rotation``, ``joint``, ``total`` plus the matched grid state's ``index``, ``clip``, ``time``."""
        return self.nearest(self.features(qpos))

    def error_to(self, qpos: np.ndarray, index) -> dict[str, float]:
        """Errors of one state ``qpos`` against a given grid state ``index`` (no search): floats."""
        out = self.pairwise(self.features(qpos), np.array([int(index)]))
        return _scalars(out)

    def __call__(self, state, qvel: np.ndarray | None = None) -> dict[str, float]:
        """Nearest-reference errors of one state: ``metric(qpos)``, ``metric(qpos, qvel)`` (qvel is
        accepted for symmetry with the env's state and ignored: the metric compares poses only) or
        ``metric(data)`` for an MjData whose kinematics are current. Returns floats ``position``,
        ``rotation``, ``joint``, ``total``, and ``index``/``clip`` (ints) and ``time`` of the match."""
        if isinstance(state, mujoco.MjData):
            sim = self.features_of_data(state)
        else:
            sim = self.features(state)
        return _scalars(self.nearest(sim))


def _scalars(out: dict[str, np.ndarray]) -> dict[str, float]:
    return {k: (int(v[0]) if k in ("index", "clip") else float(v[0])) for k, v in out.items()}
