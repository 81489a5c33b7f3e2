"""Falls by floor contact: which simulations have a character geom other than the feet touching the floor."""
from __future__ import annotations

import mujoco
import numpy as np


def fall_geom_mask(model: mujoco.MjModel) -> np.ndarray:
    """Bool per geom: True for character geoms whose floor contact means a fall (all but the feet)."""
    mask = model.geom_bodyid != 0
    for name in ("right_foot", "left_foot"):
        g = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, name)
        if g < 0:
            raise ValueError(f"model has no geom named {name!r}")
        mask[g] = False
    return mask


class FloorContacts:
    """Which simulations have a contact between the floor (world-body geoms) and a fall geom.

    ``bad_pair[g1][g2]`` is the rule on MuJoCo's contact list (:meth:`of_data`). For a model whose
    floor geoms that can touch a fall geom are planes, and whose fall geoms that can touch the floor are
    spheres or capsules (the shipped humanoid), :meth:`of_poses` decides the same from the geom poses
    alone, vectorised over simulations: MuJoCo's plane-sphere test (a capsule: one sphere per end) with
    the same operations in the same order, ``dot(pos - plane_pos, normal) > margin + radius`` meaning no
    contact. ``exact_from_poses`` says whether it applies; without explicit pairs, exclusions, margin
    override or disabled contacts, MuJoCo's broad phase only drops pairs that test rejects too.
    """

    def __init__(self, model: mujoco.MjModel, fall_mask: np.ndarray):
        floor = np.flatnonzero(model.geom_bodyid == 0)
        table = np.zeros((model.ngeom, model.ngeom), dtype=bool)
        table[np.ix_(floor, np.flatnonzero(fall_mask))] = True
        self.bad_pair = (table | table.T).tolist()  # nested lists: faster than numpy for ~4 contacts
        contype, conaffinity = model.geom_contype, model.geom_conaffinity
        pairs = [(int(f), int(g)) for f in floor for g in np.flatnonzero(fall_mask)
                 if (contype[f] & conaffinity[g]) or (contype[g] & conaffinity[f])]
        plane, sphere, capsule = (int(t) for t in (mujoco.mjtGeom.mjGEOM_PLANE, mujoco.mjtGeom.mjGEOM_SPHERE,
                                                   mujoco.mjtGeom.mjGEOM_CAPSULE))
        types = model.geom_type.tolist()
        opt, off = model.opt, int(mujoco.mjtDisableBit.mjDSBL_CONTACT) | int(mujoco.mjtDisableBit.mjDSBL_CONSTRAINT)
        self.exact_from_poses = bool(
            model.npair == 0 and model.nexclude == 0 and not opt.disableflags & off
            and not opt.enableflags & int(mujoco.mjtEnableBit.mjENBL_OVERRIDE)
            and all(types[f] == plane and types[g] in (sphere, capsule) for f, g in pairs))
        # One row per (plane, sphere) test: a sphere gives one, a capsule two (its ends, +/- half-length).
        rows = [(f, g, s) for f, g in pairs for s in ((0.0,) if types[g] == sphere else (1.0, -1.0))]
        self._geom = np.array([r[1] for r in rows], dtype=np.int64)
        self._signed_half = np.array([r[2] for r in rows]) * model.geom_size[self._geom, 1]  # 0 for spheres
        # MuJoCo's pair margin is the larger geom margin; it compares against margin + radius.
        planes = np.array([r[0] for r in rows], dtype=np.int64)
        margin = np.maximum(model.geom_margin[planes], model.geom_margin[self._geom])
        self._limit = margin + model.geom_size[self._geom, 0]
        # World-body geoms never move: the planes' positions and normals (z axes) are constants.
        data = mujoco.MjData(model)
        mujoco.mj_kinematics(model, data)
        self._plane_pos = data.geom_xpos[planes].copy()                  # (R, 3)
        self._plane_normal = data.geom_xmat[planes][:, 2::3].copy()      # (R, 3)
        # A floor whose normal is exactly +z: the dot product reduces, exactly, to the z difference.
        self._horizontal = bool(np.all(self._plane_normal == (0.0, 0.0, 1.0)))

    def of_data(self, data: mujoco.MjData) -> bool:
        """From one MjData's contact list."""
        return bool(data.ncon) and any(self.bad_pair[a][b] for a, b in data.contact.geom.tolist())

    def of_poses(self, geom_xpos: np.ndarray, geom_xmat: np.ndarray) -> np.ndarray:
        """(N,) bool from geom poses (N, ngeom, 3) and (N, ngeom, 9); only if ``exact_from_poses``."""
        if self._geom.size == 0:
            return np.zeros(geom_xpos.shape[0], dtype=bool)
        g = self._geom
        if self._horizontal:
            # MuJoCo's tmp = pos - plane_pos, dot(tmp, (0, 0, 1)) = tmp_z (x * 0 + y * 0 + z is z).
            end_z = geom_xpos[:, g, 2] + geom_xmat[:, g, 8] * self._signed_half  # sphere centre or capsule end
            cdist = end_z - self._plane_pos[:, 2]
        else:
            tmp = geom_xpos[:, g] + geom_xmat[:, g, 2::3] * self._signed_half[:, None] - self._plane_pos
            n = self._plane_normal
            cdist = tmp[..., 0] * n[:, 0] + tmp[..., 1] * n[:, 1] + tmp[..., 2] * n[:, 2]
        return (~(cdist > self._limit)).any(axis=1)  # not '<=': a NaN distance is a contact in MuJoCo
