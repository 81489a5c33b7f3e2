"""Reference motions for AMP: the humanoid model, DeepMimic clips converted to MuJoCo, the AMP observation,
the motion library (reference states, demonstrations) and the pose error against a clip.

Modules: model.py (the MJCF), rotations.py (quaternion maths), clip.py (clip files -> MotionClip),
amp_obs.py (the AMP features), library.py (MotionLibrary), pose_error.py (PoseErrorMetric), errors.py
(MotionError). This package imports no other package of the project.
"""
from .amp_obs import KEY_BODIES, AmpObservation, compute_amp_features
from .clip import CLIP_NAMES, MotionClip, load_clip, summarise_clips
from .errors import MotionError
from .library import MotionLibrary
from .model import MODEL_PATH, LowestGeomHeight, load_model, lowest_geom_height

__all__ = [
    "MODEL_PATH",
    "CLIP_NAMES",
    "KEY_BODIES",
    "MotionError",
    "MotionClip",
    "MotionLibrary",
    "AmpObservation",
    "compute_amp_features",
    "load_clip",
    "summarise_clips",
    "load_model",
    "LowestGeomHeight",
    "lowest_geom_height",
]
