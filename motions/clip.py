"""Reference clips: read a DeepMimic clip file, validate it, convert it to the MJCF's qpos/qvel, and sample it.

``humanoid3d_*.txt`` is Y-up in DeepMimic joint order; a :class:`MotionClip` is Z-up in MuJoCo qpos order,
with qvel from ``mj_differentiatePos``. Conventions (see data/README.md for the file format):

* Frames are evenly spaced; ``frame_dt`` is the mean of the per-frame durations (they must agree to 1 %).
* ``qvel[i]`` is the forward difference from frame i to frame i+1. For the last frame: a looping clip's
  frame N-1 is (nearly) the pose of frame 0 one cycle on, so its successor is frame 1 shifted by the cycle
  drift; a non-looping clip repeats the last interval's velocity.
* ``root_drift`` is the horizontal root displacement from the first to the last frame (vertical part
  zeroed, as DeepMimic does); a looping clip advances by it once per cycle.
* A 3-DOF joint's quaternion becomes intrinsic XYZ Euler angles (hinges x, y, z); of the two solutions
  per rotation the one that fits the joint ranges is kept, and each hinge's series is unwrapped.
* Hinge angles still outside the MJCF joint ranges are clamped into them; ``max_clamp`` records the
  largest correction (0.0 for the shipped clips with the shipped model, whose hip_x limits were widened).
* Quaternions within 1 % of unit norm are renormalised; others (zero, garbage) are rejected.
* Values a human motion cannot have are rejected at load time, naming the file, the field and the frame:
  root positions beyond 1 km, joint angles beyond 4 pi, frame durations outside 0.1 ms .. 1 s, and, after
  differencing, root speeds above 100 m/s or angular speeds above 200 rad/s.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import mujoco
import numpy as np

from . import rotations as rot
from .errors import MotionError
from .model import MODEL_PATH, load_model

#: The clips shipped in data/ (``load_clip("walk")`` etc.).
CLIP_NAMES = ("walk", "jog", "run")

DATA_DIR = MODEL_PATH.parent

#: Columns of a DeepMimic humanoid3d frame: (joint, kind, first column). Column 0 is the frame duration,
#: 1-3 the root position, 4-7 the root quaternion.
_DEEPMIMIC_JOINTS = (
    ("chest", "spherical", 8),
    ("neck", "spherical", 12),
    ("right_hip", "spherical", 16),
    ("right_knee", "revolute", 20),
    ("right_ankle", "spherical", 21),
    ("right_shoulder", "spherical", 25),
    ("right_elbow", "revolute", 29),
    ("left_hip", "spherical", 30),
    ("left_knee", "revolute", 34),
    ("left_ankle", "spherical", 35),
    ("left_shoulder", "spherical", 39),
    ("left_elbow", "revolute", 43),
)
FRAME_WIDTH = 44

#: DeepMimic joint -> MJCF body carrying the corresponding hinges.
_BODY_OF_JOINT = {
    "chest": "torso",
    "neck": "head",
    "right_hip": "right_thigh",
    "right_knee": "right_shin",
    "right_ankle": "right_foot",
    "right_shoulder": "right_upper_arm",
    "right_elbow": "right_lower_arm",
    "left_hip": "left_thigh",
    "left_knee": "left_shin",
    "left_ankle": "left_foot",
    "left_shoulder": "left_upper_arm",
    "left_elbow": "left_lower_arm",
}

#: DeepMimic revolute joints turn about z of their own (Y-up) frame, which is -y in the Z-up frame.
_REVOLUTE_AXIS_Z_UP = np.array([0.0, -1.0, 0.0])

_QUAT_NORM_TOL = 1e-2   # larger deviations from unit norm are rejected, smaller ones renormalised
_DT_REL_TOL = 1e-2      # per-frame durations must agree to this relative tolerance
# Plausibility bounds, far outside any human motion but small enough that the physics stays finite.
_MAX_POSITION = 1e3        # m, any root coordinate
_MAX_ANGLE = 4 * math.pi   # rad, any hinge angle
_FRAME_DT_RANGE = (1e-4, 1.0)  # s
_MAX_SPEED = 100.0         # m/s, root linear velocity per axis
_MAX_ANGULAR_SPEED = 200.0  # rad/s, root angular velocity and hinge velocities
_LOOP_VALUES = {"wrap": True, "none": False}
_NUMBER_TYPES = frozenset((int, float))  # what json gives for numbers; bool, str and None are refused


@dataclass(frozen=True, eq=False)
class MotionClip:
    """One reference clip in MuJoCo coordinates. Arrays are read-only."""

    name: str
    path: Path | None
    frame_dt: float
    loop: bool
    qpos: np.ndarray          # (num_frames, nq) float64, MJCF qpos order, Z-up, root quaternion w first
    qvel: np.ndarray          # (num_frames, nv) float64, consistent with mj_differentiatePos
    root_drift: np.ndarray    # (3,) root displacement per loop cycle (z = 0)
    max_clamp: float = 0.0    # largest hinge-range clamp applied during conversion (radians)
    _free_adr: tuple = field(default=(0, 0), repr=False)  # (qpos, qvel) address of the free joint

    @property
    def fps(self) -> float:
        return 1.0 / self.frame_dt

    @property
    def num_frames(self) -> int:
        return int(self.qpos.shape[0])

    @property
    def duration(self) -> float:
        return (self.num_frames - 1) * self.frame_dt

    @property
    def speed(self) -> float:
        """Path speed (m/s): the horizontal root travel summed frame to frame, over the duration: a clip that
        walks in circles keeps its walking speed (for a straight clip, within 1 % of its displacement speed)."""
        pa, _ = self._free_adr
        steps = np.diff(self.qpos[:, pa:pa + 2], axis=0)
        return float(np.linalg.norm(steps, axis=1).sum() / self.duration)

    @classmethod
    def from_qpos(cls, name: str, qpos: np.ndarray, frame_dt: float, loop: bool,
                  model: mujoco.MjModel | None = None, path: Path | None = None,
                  max_clamp: float = 0.0) -> MotionClip:
        """Build a clip from MuJoCo qpos frames (N x nq, N >= 2), computing qvel and the cycle drift."""
        model = load_model() if model is None else model
        qpos = np.array(qpos, dtype=np.float64)
        if qpos.ndim != 2 or qpos.shape[1] != model.nq or qpos.shape[0] < 2:
            raise MotionError(f"{name}: qpos must be N x {model.nq} with N >= 2, got {qpos.shape}")
        if not np.isfinite(qpos).all():
            raise MotionError(f"{name}: qpos holds non-finite values")
        where = path if path is not None else name
        if not (_FRAME_DT_RANGE[0] <= frame_dt <= _FRAME_DT_RANGE[1]):
            raise MotionError(f"{where}: frame_dt {frame_dt} s is outside {_FRAME_DT_RANGE[0]} .. "
                              f"{_FRAME_DT_RANGE[1]} s")
        pa, va = _free_joint_adr(model)
        _check_bound(where, qpos[:, pa:pa + 3], _MAX_POSITION, "root position {axis}", "m", "xyz")
        hinge_adr = [int(model.jnt_qposadr[j]) for j in range(model.njnt)
                     if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE]
        hinge_names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, j) for j in range(model.njnt)
                       if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE]
        _check_bound(where, qpos[:, hinge_adr], _MAX_ANGLE, "{axis} angle", "rad", hinge_names)
        norms = np.linalg.norm(qpos[:, pa + 3:pa + 7], axis=1)
        if (np.abs(norms - 1.0) > _QUAT_NORM_TOL).any():
            raise MotionError(f"{name}: root quaternions must have unit norm")
        qpos[:, pa + 3:pa + 7] /= norms[:, None]
        drift = qpos[-1, pa:pa + 3] - qpos[0, pa:pa + 3]
        drift[2] = 0.0
        n = qpos.shape[0]
        qvel = np.zeros((n, model.nv))
        for i in range(n - 1):
            mujoco.mj_differentiatePos(model, qvel[i], frame_dt, qpos[i], qpos[i + 1])
        if loop:
            successor = qpos[1].copy()
            successor[pa:pa + 3] += drift
            mujoco.mj_differentiatePos(model, qvel[n - 1], frame_dt, qpos[n - 1], successor)
        else:
            qvel[n - 1] = qvel[n - 2]
        _check_bound(where, qvel[:, va:va + 3], _MAX_SPEED, "root velocity {axis} (differenced)", "m/s", "xyz")
        _check_bound(where, qvel[:, va + 3:va + 6], _MAX_ANGULAR_SPEED, "root angular velocity {axis} "
                     "(differenced)", "rad/s", "xyz")
        hinge_dof = [int(model.jnt_dofadr[j]) for j in range(model.njnt)
                     if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE]
        _check_bound(where, qvel[:, hinge_dof], _MAX_ANGULAR_SPEED, "{axis} velocity (differenced)", "rad/s",
                     hinge_names)
        for arr in (qpos, qvel, drift):
            arr.flags.writeable = False
        return cls(name=name, path=path, frame_dt=float(frame_dt), loop=bool(loop), qpos=qpos,
                   qvel=qvel, root_drift=drift, max_clamp=float(max_clamp), _free_adr=(pa, va))

    def grid(self, per_frame: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(times, qpos, qvel) on a grid of ``per_frame`` points per frame interval, from frame 0 to the last
        frame: ``(num_frames - 1) * per_frame + 1`` states, every frame among them. The last point is the
        last frame itself (a looping clip's ``sample(duration)`` is the next cycle's frame 0, which need
        not match it: the clips' seams are not seamless)."""
        times = np.arange((self.num_frames - 1) * per_frame + 1) * (self.frame_dt / per_frame)
        qpos, qvel = self.sample_batch(times)
        qpos[-1], qvel[-1] = self.qpos[-1], self.qvel[-1]
        return times, qpos, qvel

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """(qpos, qvel) at time t (seconds); see sample_batch."""
        qpos, qvel = self.sample_batch(np.array([float(t)]))
        return qpos[0], qvel[0]

    def sample_batch(self, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(qpos N x nq, qvel N x nv) at each time: linear in positions, hinges and qvel, slerp for the root
        rotation. Looping clips wrap and add one ``root_drift`` per completed cycle (also for t < 0);
        non-looping clips clamp t to [0, duration]."""
        times = np.asarray(times, dtype=np.float64).reshape(-1)
        dur = self.duration
        if self.loop:
            cycles = np.floor(times / dur)
            tau = times - cycles * dur
        else:
            cycles = np.zeros_like(times)
            tau = np.clip(times, 0.0, dur)
        u = tau / self.frame_dt
        i0 = np.clip(np.floor(u).astype(np.int64), 0, self.num_frames - 2)
        w = np.clip(u - i0, 0.0, 1.0)
        q0, q1 = self.qpos[i0], self.qpos[i0 + 1]
        qpos = q0 + w[:, None] * (q1 - q0)
        pa, _ = self._free_adr
        qpos[:, pa + 3:pa + 7] = rot.quat_slerp(q0[:, pa + 3:pa + 7], q1[:, pa + 3:pa + 7], w)
        qpos[:, pa:pa + 3] += cycles[:, None] * self.root_drift
        v0, v1 = self.qvel[i0], self.qvel[i0 + 1]
        qvel = v0 + w[:, None] * (v1 - v0)
        return qpos, qvel


def load_clip(name_or_path: str | Path, model: mujoco.MjModel | None = None) -> MotionClip:
    """Load a shipped clip by name ("walk", "jog", "run") or a DeepMimic humanoid3d clip file by path.

    Raises MotionError (naming the file) for a missing, unreadable or malformed file.
    """
    if isinstance(name_or_path, str) and name_or_path in CLIP_NAMES:
        name, path = name_or_path, DATA_DIR / f"humanoid3d_{name_or_path}.txt"
    else:
        path = Path(name_or_path)
        name = path.stem
    model = load_model() if model is None else model
    frames, loop = _read_frames(path)
    qpos, max_clamp = _convert_frames(frames, model)
    return MotionClip.from_qpos(name, qpos, float(np.mean(frames[:-1, 0])), loop, model=model,
                                path=path, max_clamp=max_clamp)


def _read_frames(path: Path) -> tuple[np.ndarray, bool]:
    """Parse and validate a DeepMimic clip file: (frames N x 44 with unit quaternions, loop flag)."""
    def fail(problem: str) -> MotionError:
        return MotionError(f"{path}: {problem}")

    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise fail("no such clip file (shipped clips: " + ", ".join(CLIP_NAMES) + ")") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise fail(f"cannot read clip file ({exc})") from None
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise fail(f"not valid JSON ({exc})") from None
    if not isinstance(doc, dict):
        raise fail("top level must be a JSON object with 'Loop' and 'Frames'")
    for key in ("Loop", "Frames"):
        if key not in doc:
            raise fail(f"missing key {key!r}")
    loop_value = doc["Loop"]
    if not isinstance(loop_value, str) or loop_value not in _LOOP_VALUES:
        raise fail(f"'Loop' must be one of {sorted(_LOOP_VALUES)}, got {loop_value!r}")
    rows = doc["Frames"]
    if not isinstance(rows, list) or len(rows) < 2:
        raise fail("'Frames' must be a list of at least 2 frames")
    for i, row in enumerate(rows):
        if not isinstance(row, list) or len(row) != FRAME_WIDTH:
            width = len(row) if isinstance(row, list) else type(row).__name__
            raise fail(f"frame {i} must be a list of {FRAME_WIDTH} numbers (a DeepMimic humanoid3d clip), "
                       f"got {width}: a clip of another skeleton?")
        if not _NUMBER_TYPES.issuperset(map(type, row)):
            raise fail(f"frame {i} holds a value that is not a number")
    frames = np.array(rows, dtype=np.float64)
    bad = ~np.isfinite(frames)
    if bad.any():
        i, j = np.argwhere(bad)[0]
        raise fail(f"frame {i} column {j} is not finite ({frames[i, j]})")
    durations = frames[:-1, 0]
    if (durations <= 0).any():
        i = int(np.argmax(durations <= 0))
        raise fail(f"frame {i} has non-positive duration {durations[i]}")
    if durations.max() - durations.min() > _DT_REL_TOL * durations.mean():
        raise fail(f"frame durations must be uniform (got {durations.min()} .. {durations.max()})")
    low, high = _FRAME_DT_RANGE
    if ((durations < low) | (durations > high)).any():
        i = int(np.argmax((durations < low) | (durations > high)))
        raise fail(f"frame {i}: duration {durations[i]} s is outside {low} .. {high} s")
    _check_bound(path, frames[:, 1:4], _MAX_POSITION, "root position {axis} (Y-up)", "m", "xyz")
    revolute = [(j, c) for j, kind, c in _DEEPMIMIC_JOINTS if kind == "revolute"]
    _check_bound(path, frames[:, [c for _, c in revolute]], _MAX_ANGLE, "{axis} angle", "rad",
                 [j for j, _ in revolute])
    for joint, start in [("root", 4)] + [(j, c) for j, kind, c in _DEEPMIMIC_JOINTS if kind == "spherical"]:
        q = frames[:, start:start + 4]
        norms = np.linalg.norm(q, axis=1)
        off = np.abs(norms - 1.0) > _QUAT_NORM_TOL
        if off.any():
            i = int(np.argmax(off))
            raise fail(f"frame {i}: {joint} quaternion has norm {norms[i]:.6g}, not a unit quaternion")
        frames[:, start:start + 4] = q / norms[:, None]
    return frames, _LOOP_VALUES[loop_value]


def _check_bound(where, values: np.ndarray, bound: float, field: str, unit: str, columns) -> None:
    """MotionError naming ``where``, the first frame and the column (``field`` with ``{axis}`` replaced by
    its name in ``columns``) where ``|values| > bound``."""
    over = np.abs(values) > bound
    if over.any():
        i, j = np.argwhere(over)[0]
        raise MotionError(f"{where}: frame {i}: {field.format(axis=columns[j])} = {values[i, j]:.6g} {unit} "
                          f"is outside +-{bound:g} {unit}")


def _convert_frames(frames: np.ndarray, model: mujoco.MjModel) -> tuple[np.ndarray, float]:
    """DeepMimic frames (N x 44, Y-up) -> MuJoCo qpos (N x nq, Z-up) and the largest range clamp applied."""
    n = frames.shape[0]
    qpos = np.tile(model.qpos0, (n, 1))
    pa, _ = _free_joint_adr(model)
    qpos[:, pa:pa + 3] = rot.y_up_to_z_up_vec(frames[:, 1:4])
    qpos[:, pa + 3:pa + 7] = rot.y_up_to_z_up_quat(frames[:, 4:8])
    max_clamp = 0.0
    for joint, kind, col in _DEEPMIMIC_JOINTS:
        hinges = _body_hinges(model, _BODY_OF_JOINT[joint])
        if kind == "spherical":
            if [tuple(axis) for _, axis in hinges] != [(1, 0, 0), (0, 1, 0), (0, 0, 1)]:
                raise MotionError(f"humanoid model: body {_BODY_OF_JOINT[joint]} must have "
                                  "hinges about x, y, z in that order")
            local = rot.y_up_to_z_up_quat(frames[:, col:col + 4])
            ranges = np.array([model.jnt_range[j] if model.jnt_limited[j] else (-np.pi, np.pi)
                               for j, _ in hinges])
            angles = _fit_euler_to_ranges(rot.quat_to_euler_xyz(local), ranges[:, 0], ranges[:, 1])
        else:
            if len(hinges) != 1 or abs(abs(np.dot(hinges[0][1], _REVOLUTE_AXIS_Z_UP)) - 1) > 1e-9:
                raise MotionError(f"humanoid model: body {_BODY_OF_JOINT[joint]} must have "
                                  "one hinge about +-y")
            sign = float(np.dot(hinges[0][1], _REVOLUTE_AXIS_Z_UP))
            angles = (sign * frames[:, col])[:, None]
        for k, (jid, _) in enumerate(hinges):
            adr = model.jnt_qposadr[jid]
            value = angles[:, k]
            if model.jnt_limited[jid]:
                low, high = model.jnt_range[jid]
                clamped = np.clip(value, low, high)
                max_clamp = max(max_clamp, float(np.abs(clamped - value).max()))
                value = clamped
            qpos[:, adr] = value
    return qpos, max_clamp


def _fit_euler_to_ranges(angles: np.ndarray, low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """Pick, per frame, the XYZ Euler solution that best fits the hinge ranges, then make the series
    continuous.

    Every rotation has two solutions, (a, b, c) and (a + pi, pi - b, c + pi); the principal one has
    |b| <= 90 degrees, so a hip flexed past 90 degrees needs the other. The series is then unwrapped
    (no 2*pi jumps between frames, so finite differences stay small) and shifted by whole turns towards
    the middle of the ranges.
    """
    def wrap(x):
        return (x + np.pi) % (2 * np.pi) - np.pi

    def violation(x):
        return (np.maximum(low - x, 0) + np.maximum(x - high, 0)).sum(axis=-1)

    other = wrap(angles + np.array([np.pi, 0.0, np.pi]))
    other[:, 1] = wrap(np.pi - angles[:, 1])
    use_other = violation(other) < violation(angles) - 1e-9
    chosen = np.where(use_other[:, None], other, angles)
    chosen = np.unwrap(chosen, axis=0)
    centre = 0.5 * (low + high)
    turns = np.round((centre - chosen.mean(axis=0)) / (2 * np.pi))
    return chosen + 2 * np.pi * turns


def _free_joint_adr(model: mujoco.MjModel) -> tuple[int, int]:
    free = [j for j in range(model.njnt) if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE]
    if len(free) != 1:
        raise MotionError(f"humanoid model: expected exactly one free joint, found {len(free)}")
    return int(model.jnt_qposadr[free[0]]), int(model.jnt_dofadr[free[0]])


def _body_hinges(model: mujoco.MjModel, body: str) -> list[tuple[int, np.ndarray]]:
    bid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, body)
    if bid < 0:
        raise MotionError(f"humanoid model: model has no body {body!r}")
    start, count = model.body_jntadr[bid], model.body_jntnum[bid]
    return [(j, np.round(model.jnt_axis[j], 12)) for j in range(start, start + count)]


def summarise_clips() -> list[dict]:
    """One dict per shipped clip: name, fps, frames, duration (s), speed (m/s), loop."""
    model = load_model()
    out = []
    for name in CLIP_NAMES:
        clip = load_clip(name, model)
        out.append({"name": clip.name, "fps": clip.fps, "frames": clip.num_frames,
                    "duration": clip.duration, "speed": clip.speed, "loop": clip.loop})
    return out
