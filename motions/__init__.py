"""Reference motions for AMP: the humanoid model, DeepMimic clips converted to MuJoCo, the AMP observation,
the motion library (reference states, demonstrations) and the pose error against a clip.

Modules: model.py (the MJCF), rotations.py (quaternion maths), clip.py (clip files -> MotionClip),
amp_obs.py (the AMP features), dataset.py (what --motion names: clips and
datasets), library.py (MotionLibrary), pose_error.py (PoseErrorMetric), errors.py
(MotionError), gl.py (MuJoCo's OpenGL backend). This package imports no other package of the project.

Importing the package chooses MuJoCo's OpenGL backend (gl.py) and loads nothing else: the names below
load their module (and mujoco) when first used, so that the choice comes before mujoco reads ``MUJOCO_GL``.
"""
from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

from .gl import choose_gl_backend

choose_gl_backend()

#: Each name the package exports -> the module that defines it.
_EXPORTED_FROM = {
    "MODEL_PATH": "model", "load_model": "model", "LowestGeomHeight": "model", "lowest_geom_height": "model",
    "CLIP_NAMES": "clip", "MotionClip": "clip", "load_clip": "clip", "summarise_clips": "clip",
    "KEY_BODIES": "amp_obs", "AmpObservation": "amp_obs", "compute_amp_features": "amp_obs",
    "MotionError": "errors",
    "MotionLibrary": "library",
    "DATASET_NAMES": "dataset", "SHIPPED_NAMES": "dataset", "load_dataset": "dataset",
    "load_motions": "dataset", "resolve_motion": "dataset", "describe": "dataset",
}
__all__ = list(_EXPORTED_FROM)


def __getattr__(name: str):
    if name not in _EXPORTED_FROM:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{_EXPORTED_FROM[name]}", __name__), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_EXPORTED_FROM))


if TYPE_CHECKING:
    from .amp_obs import KEY_BODIES, AmpObservation, compute_amp_features
    from .clip import CLIP_NAMES, MotionClip, load_clip, summarise_clips
    from .errors import MotionError
    from .dataset import DATASET_NAMES, SHIPPED_NAMES, describe, load_dataset, load_motions, resolve_motion
    from .library import MotionLibrary
    from .model import MODEL_PATH, LowestGeomHeight, load_model, lowest_geom_height
