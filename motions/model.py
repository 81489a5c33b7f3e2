"""The shipped humanoid MJCF: where it is, how to load it, and small queries on a loaded model (body ids,
the lowest geom point)."""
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


def require_free_root(model: mujoco.MjModel, who: str) -> None:
    """ValueError (naming ``who``) unless the model's first joint is the free root joint, at qpos 0."""
    if model.njnt < 1 or model.jnt_type[0] != mujoco.mjtJoint.mjJNT_FREE or model.jnt_qposadr[0] != 0:
        raise ValueError(f"{who} needs a model whose first joint is the free root joint")


class LowestGeomHeight:
    """Lowest world z over the character's geoms (not the world's, e.g. the floor), for one model.

    Exact for spheres, capsules and boxes; other shapes use their bounding sphere. Vectorised over the
    geoms: the per-geom terms are tabled at construction.
    """

    def __init__(self, model: mujoco.MjModel):
        self.ids = np.flatnonzero(model.geom_bodyid != 0)
        n = self.ids.shape[0]
        self.coef = np.zeros((n, 3))   # lowest z = centre z - |R[2, :]| . coef - const
        self.const = np.zeros(n)
        for row, g in enumerate(self.ids):
            gtype, size = model.geom_type[g], model.geom_size[g]
            if gtype == mujoco.mjtGeom.mjGEOM_SPHERE:
                self.const[row] = size[0]
            elif gtype == mujoco.mjtGeom.mjGEOM_CAPSULE:
                self.coef[row, 2] = size[1]
                self.const[row] = size[0]
            elif gtype == mujoco.mjtGeom.mjGEOM_BOX:
                self.coef[row] = size
            else:
                self.const[row] = model.geom_rbound[g]

    def __call__(self, data: mujoco.MjData) -> float:
        """The lowest z of ``data``'s geoms (kinematics must be current)."""
        rz = data.geom_xmat[self.ids, 6:9]  # z components of each geom's local axes in world
        return float(np.min(data.geom_xpos[self.ids, 2] - np.sum(np.abs(rz) * self.coef, axis=1) - self.const))


def lowest_geom_height(model: mujoco.MjModel, data: mujoco.MjData) -> float:
    """:class:`LowestGeomHeight` of ``model`` applied to ``data`` once (after kinematics)."""
    return LowestGeomHeight(model)(data)
