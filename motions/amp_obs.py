"""The AMP observation: the one definition of the discriminator's input, from a MuJoCo state.

Features are read from MjData after kinematics (``mj_kinematics`` or ``mj_forward``), so a clip state and
a simulated state with the same qpos/qvel give the same features.

Per frame (84 numbers for the shipped humanoid), in this order:

==================  ====  ======================================================================
root_height            1  root (pelvis) origin z, metres
root_rotation          6  root x and z axes after removing the heading (tangent-normal form)
root_linear_velocity   3  root origin velocity (free-joint qvel[0:3], world) in the heading frame
root_angular_velocity  3  root angular velocity (free-joint qvel[3:6], body frame) in the heading frame
joint_positions       28  hinge qpos (qpos[7:])
joint_velocities      28  hinge qvel (qvel[6:])
key_body_positions    15  KEY_BODIES origins (data.xpos) minus the root origin, in the heading frame
==================  ====  ======================================================================

The heading frame is the world frame turned about +z by the heading: the yaw of the root's x axis
projected on the floor. The features are invariant to heading and horizontal position. A stacked
observation is ``num_frames`` frames, oldest first, concatenated.
"""
from __future__ import annotations

import math
from typing import Sequence

import mujoco
import numpy as np

from .model import ROOT_BODY, body_id, require_free_root
from .rotations import to_heading_frame

#: Bodies whose positions (relative to the root) enter the AMP observation, in this order.
KEY_BODIES = ("right_hand", "left_hand", "right_foot", "left_foot", "head")

#: Where the root x axis's horizontal part is shorter than this (the axis points straight up or down),
#: the heading is undefined and taken as 0.
HEADING_EPS = 1e-9


def root_heading(root_xmat) -> float:
    """The heading (radians) of one root orientation, MuJoCo's row-major ``xmat`` (9,), in plain floats:
    the yaw of the root x axis, 0 where undefined (the rule of :func:`features_from_kinematics`, which
    uses the cosine and sine of the same angle)."""
    hx, hy = root_xmat[0], root_xmat[3]
    return math.atan2(hy, hx) if math.hypot(hy, hx) >= HEADING_EPS else 0.0


def features_from_kinematics(root_pos: np.ndarray, root_rot: np.ndarray, qpos: np.ndarray,
                             qvel: np.ndarray, key_pos: np.ndarray, out: np.ndarray | None = None,
                             return_heading: bool = False):
    """Frame features (N, F) float64 from kinematic quantities of N states.

    root_pos (N, 3) and root_rot (N, 3, 3): the root body's data.xpos / data.xmat; qpos (N, nq) and
    qvel (N, nv) with the free joint first; key_pos (N, K, 3): data.xpos of the key bodies.
    ``out`` (optional, (N, F), may be a strided view, e.g. a history slot) receives the features and is
    returned. With ``return_heading``: (features, cos heading (N,), sin heading (N,)), the heading used.
    The heading is 0 where the root x axis points straight up or down (heading undefined).

    Only elementwise operations, so one state and a batch give bit-identical results (no einsum/matmul,
    whose summation order may depend on the batch size).
    """
    n, k = root_pos.shape[0], key_pos.shape[1]
    nj, nw = qpos.shape[1] - 7, qvel.shape[1] - 6
    width = 13 + nj + nw + 3 * k
    if out is None:
        out = np.empty((n, width))
    elif out.shape != (n, width):
        raise ValueError(f"out has shape {out.shape}, the features need {(n, width)}")
    hx, hy = root_rot[:, 0, 0], root_rot[:, 1, 0]
    norm = np.hypot(hx, hy)
    if n and norm.min() >= HEADING_EPS:  # heading defined everywhere (the usual case); same numbers as below
        c, s = (hx / norm)[:, None], (hy / norm)[:, None]
    else:  # the root x axis points straight up or down somewhere (or NaN): heading 0 there
        degenerate = norm < HEADING_EPS
        safe = np.where(degenerate, 1.0, norm)
        c = np.where(degenerate, 1.0, hx / safe)[:, None]
        s = np.where(degenerate, 0.0, hy / safe)[:, None]
    # The world vectors to express in the heading frame: root x axis, root z axis, root linear velocity,
    # root angular velocity (body-frame qvel turned to world), key bodies relative to the root.
    vec = np.empty((n, 4 + k, 3))
    vec[:, 0] = root_rot[:, :, 0]
    vec[:, 1] = root_rot[:, :, 2]
    vec[:, 2] = qvel[:, 0:3]
    w = qvel[:, 3:6]
    vec[:, 3] = root_rot[:, :, 0] * w[:, 0:1] + root_rot[:, :, 1] * w[:, 1:2] + root_rot[:, :, 2] * w[:, 2:3]
    np.subtract(key_pos, root_pos[:, None, :], out=vec[:, 4:])
    turned = to_heading_frame(vec, c, s).reshape(n, 3 * (4 + k))
    out[:, 0] = root_pos[:, 2]
    out[:, 1:13] = turned[:, :12]
    out[:, 13:13 + nj] = qpos[:, 7:]
    out[:, 13 + nj:13 + nj + nw] = qvel[:, 6:]
    out[:, 13 + nj + nw:] = turned[:, 12:]
    return (out, c[:, 0], s[:, 0]) if return_heading else out


class AmpObservation:
    """AMP features of one model: per-frame features from MjData and stacking of ``num_frames`` frames.

    ``excluded_joints``: hinge joints whose position and velocity columns the stacked observation (what
    the discriminator sees) leaves out, e.g. a joint the clips never move; frames keep every feature.
    """

    def __init__(self, model: mujoco.MjModel, num_frames: int = 2, excluded_joints: Sequence[str] = ()):
        if int(num_frames) < 1:
            raise ValueError(f"num_frames must be >= 1, got {num_frames}")
        require_free_root(model, "the AMP observation")
        self.model = model
        self.num_frames = int(num_frames)
        self.root_id = body_id(model, ROOT_BODY)
        self.key_ids = np.array([body_id(model, name) for name in KEY_BODIES])
        sizes = {
            "root_height": 1,
            "root_rotation": 6,
            "root_linear_velocity": 3,
            "root_angular_velocity": 3,
            "joint_positions": model.nq - 7,
            "joint_velocities": model.nv - 6,
            "key_body_positions": 3 * len(KEY_BODIES),
        }
        self.layout: dict[str, slice] = {}
        start = 0
        for name, width in sizes.items():
            self.layout[name] = slice(start, start + width)
            start += width
        self.frame_size = start
        self.excluded_joints = tuple(excluded_joints)
        dropped = []
        for name in self.excluded_joints:
            j = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)
            if j < 0 or model.jnt_type[j] != mujoco.mjtJoint.mjJNT_HINGE:
                raise ValueError(f"excluded AMP joint {name!r} is not a hinge joint of the model")
            dropped += [self.layout["joint_positions"].start + model.jnt_qposadr[j] - 7,
                        self.layout["joint_velocities"].start + model.jnt_dofadr[j] - 6]
        #: Frame columns the stacked observation keeps (all of them without excluded joints).
        self.kept_columns = np.setdiff1d(np.arange(self.frame_size), dropped)
        self._select = len(dropped) > 0
        self.size = len(self.kept_columns) * self.num_frames

    @property
    def column_names(self) -> list[str]:
        """Names of the stacked observation's ``size`` columns, e.g. ``f1.joint_positions.right_knee``
        (``f0`` the oldest frame), ``f0.root_rotation.z_axis.x``, ``f1.key_body_positions.head.z``."""
        joints = [mujoco.mj_id2name(self.model, mujoco.mjtObj.mjOBJ_JOINT, j) for j in range(self.model.njnt)
                  if self.model.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE]
        detail = {
            "root_height": [""],
            "root_rotation": [f".{axis}_axis.{c}" for axis in "xz" for c in "xyz"],
            "root_linear_velocity": [f".{c}" for c in "xyz"],
            "root_angular_velocity": [f".{c}" for c in "xyz"],
            "joint_positions": [f".{j}" for j in joints],
            "joint_velocities": [f".{j}" for j in joints],
            "key_body_positions": [f".{b}.{c}" for b in KEY_BODIES for c in "xyz"],
        }
        frame = [group + d for group in self.layout for d in detail[group]]
        kept = [frame[c] for c in self.kept_columns]
        return [f"f{k}.{name}" for k in range(self.num_frames) for name in kept]

    def frame_times(self, times: np.ndarray, dt: float) -> np.ndarray:
        """(S, num_frames) times of the stacked frames that end at each of ``times`` (S,), ``dt`` apart,
        oldest first."""
        return np.asarray(times, dtype=np.float64).reshape(-1)[:, None] - dt * np.arange(self.num_frames - 1, -1, -1)

    def frame_features(self, data: mujoco.MjData) -> np.ndarray:
        """Features (frame_size,) float64 of ``data``, on which mj_kinematics or mj_forward has run."""
        return features_from_kinematics(
            data.xpos[self.root_id][None].copy(), data.xmat[self.root_id].reshape(1, 3, 3),
            data.qpos[None], data.qvel[None], data.xpos[self.key_ids][None])[0]

    def features_batch(self, qpos: np.ndarray, qvel: np.ndarray,
                       data: mujoco.MjData | None = None) -> np.ndarray:
        """Features (N, frame_size) float64 of N states, running mj_kinematics on one MjData per state.

        ``data`` (optional scratch MjData of this model) is overwritten.
        """
        qpos = np.asarray(qpos, dtype=np.float64).reshape(-1, self.model.nq)
        qvel = np.asarray(qvel, dtype=np.float64).reshape(-1, self.model.nv)
        if qpos.shape[0] != qvel.shape[0]:
            raise ValueError(f"qpos and qvel hold {qpos.shape[0]} and {qvel.shape[0]} states")
        data = mujoco.MjData(self.model) if data is None else data
        n = qpos.shape[0]
        root_pos = np.empty((n, 3))
        root_rot = np.empty((n, 3, 3))
        key_pos = np.empty((n, len(self.key_ids), 3))
        for i in range(n):
            data.qpos[:] = qpos[i]
            data.qvel[:] = qvel[i]
            mujoco.mj_kinematics(self.model, data)
            root_pos[i] = data.xpos[self.root_id]
            root_rot[i] = data.xmat[self.root_id].reshape(3, 3)
            key_pos[i] = data.xpos[self.key_ids]
        return features_from_kinematics(root_pos, root_rot, qpos, qvel, key_pos)

    def stack(self, frames: np.ndarray) -> np.ndarray:
        """Concatenate frames (..., num_frames, frame_size), oldest first, into (..., size), leaving out
        the excluded joints' columns."""
        frames = np.asarray(frames)
        if frames.shape[-2:] != (self.num_frames, self.frame_size):
            raise ValueError(f"expected (..., {self.num_frames}, {self.frame_size}) frames, got {frames.shape}")
        if self._select:
            frames = frames[..., self.kept_columns]
        return frames.reshape(frames.shape[:-2] + (self.size,))

    def new_history(self, frame: np.ndarray) -> np.ndarray:
        """A history (num_frames, frame_size) filled with ``frame`` (e.g. at an episode's reset)."""
        return np.repeat(np.asarray(frame, dtype=np.float64)[None], self.num_frames, axis=0)

    def push(self, history: np.ndarray, frame: np.ndarray) -> np.ndarray:
        """New history: drop the oldest frame of ``history`` (num_frames, frame_size), append ``frame``."""
        return np.concatenate([history[1:], np.asarray(frame, dtype=history.dtype)[None]], axis=0)


def compute_amp_features(model: mujoco.MjModel, qpos: np.ndarray, qvel: np.ndarray,
                         data: mujoco.MjData | None = None) -> np.ndarray:
    """Frame features (N, F) of N states (qpos N x nq, qvel N x nv) of ``model``; see AmpObservation."""
    return AmpObservation(model, num_frames=1).features_batch(qpos, qvel, data)
