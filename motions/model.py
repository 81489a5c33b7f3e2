"""The shipped humanoid MJCF: where it is, how to load it, and small queries on a loaded model.

The clip conversion maps DeepMimic joints onto this model's joints by name, the AMP features read its
bodies by name, and the environment (elsewhere in the project) simulates it.
"""
from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np

#: The project's copy of IsaacGymEnvs' amp_humanoid.xml (changes listed in data/README.md).
MODEL_PATH = Path(__file__).resolve().parent / "data" / "amp_humanoid.xml"

#: Name of the root body (it carries the free joint).
ROOT_BODY = "pelvis"


def load_model(path: str | Path | None = None) -> mujoco.MjModel:
    """Load the shipped humanoid (or the MJCF at ``path``)."""
    return mujoco.MjModel.from_xml_path(str(MODEL_PATH if path is None else path))


def body_id(model: mujoco.MjModel, name: str) -> int:
    """Id of the named body; KeyError if the model has none of that name."""
    idx = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, name)
    if idx < 0:
        raise KeyError(f"model has no body named {name!r}")
    return int(idx)


def lowest_geom_height(model: mujoco.MjModel, data: mujoco.MjData) -> float:
    """Lowest world z over the character's geoms (not the world's, e.g. the floor) after kinematics.

    Exact for spheres, capsules and boxes; other shapes use their bounding sphere. The environment can
    lift a reference pose by ``-min(0, lowest_geom_height(...))`` so no geom starts under the floor.
    """
    lowest = np.inf
    for g in range(model.ngeom):
        if model.geom_bodyid[g] == 0:
            continue
        centre_z = data.geom_xpos[g, 2]
        rot_z = data.geom_xmat[g].reshape(3, 3)[2]  # z components of the geom's local axes in world
        size = model.geom_size[g]
        gtype = model.geom_type[g]
        if gtype == mujoco.mjtGeom.mjGEOM_SPHERE:
            z = centre_z - size[0]
        elif gtype == mujoco.mjtGeom.mjGEOM_CAPSULE:
            z = centre_z - abs(rot_z[2]) * size[1] - size[0]
        elif gtype == mujoco.mjtGeom.mjGEOM_BOX:
            z = centre_z - np.abs(rot_z) @ size
        else:
            z = centre_z - model.geom_rbound[g]
        lowest = min(lowest, float(z))
    return lowest
