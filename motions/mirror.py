"""Left-right mirrored clips: each pose reflected through the character's sagittal (x-z) plane."""
from __future__ import annotations

import mujoco
import numpy as np

from .clip import MotionClip
from .errors import MotionError
from .model import require_free_root

SIDES = ("left_", "right_")


def _partner(name: str) -> str:
    for a, b in (SIDES, SIDES[::-1]):
        if name.startswith(a):
            return b + name[len(a):]
    return name


def mirror_map(model: mujoco.MjModel) -> tuple[np.ndarray, np.ndarray]:
    """(source, sign) over qpos: mirrored ``qpos[i] = sign[i] * qpos[source[i]]`` for every entry but the
    root quaternion, which :func:`mirror_qpos` handles. Hinges swap with their other-side partner
    (``left_*`` <-> ``right_*``); those turning about x or z change sign, those about y keep it. The
    root position's y changes sign. MotionError if the model's hinges are not axis-aligned or a hinge
    has no partner."""
    require_free_root(model, "mirroring")
    names = {mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, j): j for j in range(model.njnt)}
    source = np.arange(model.nq)
    sign = np.ones(model.nq)
    sign[1] = -1.0
    for name, j in names.items():
        if model.jnt_type[j] != mujoco.mjtJoint.mjJNT_HINGE:
            continue
        partner = names.get(_partner(name))
        if partner is None or model.jnt_type[partner] != mujoco.mjtJoint.mjJNT_HINGE:
            raise MotionError(f"mirroring: hinge {name!r} has no {_partner(name)!r} partner")
        axis = np.abs(model.jnt_axis[j])
        if np.count_nonzero(axis > 1e-9) != 1 or not np.allclose(axis, np.abs(model.jnt_axis[partner])):
            raise MotionError(f"mirroring: hinge {name!r} is not axis-aligned like its partner")
        source[model.jnt_qposadr[partner]] = model.jnt_qposadr[j]
        sign[model.jnt_qposadr[partner]] = 1.0 if axis[1] > 0.5 else -1.0
    return source, sign


def mirror_qpos(model: mujoco.MjModel, qpos: np.ndarray) -> np.ndarray:
    """Mirrored copies of qpos frames (N, nq): reflected through the world x-z plane, left and right
    swapped; the root quaternion (w, x, y, z) becomes (w, -x, y, -z)."""
    source, sign = mirror_map(model)
    qpos = np.asarray(qpos, dtype=np.float64)
    out = qpos[..., source] * sign
    out[..., 3:7] = qpos[..., 3:7] * np.array([1.0, -1.0, 1.0, -1.0])
    return out


def mirrored_clip(clip: MotionClip, model: mujoco.MjModel) -> MotionClip:
    """``clip`` mirrored (name ``<name>-mirrored``), its qvel differenced anew from the mirrored poses."""
    return MotionClip.from_qpos(f"{clip.name}-mirrored", mirror_qpos(model, clip.qpos), clip.frame_dt,
                                clip.loop, model=model, path=clip.path, max_clamp=clip.max_clamp)
