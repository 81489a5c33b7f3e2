"""The env's MjModel and how actions drive it: the model set up for an EnvConfig, and the map from
normalised actions to PD targets and actuator controls."""
from __future__ import annotations

import copy

import mujoco
import numpy as np

import motions

from .env_config import EnvConfig


def prepare_model(config: EnvConfig, model: mujoco.MjModel | None = None) -> mujoco.MjModel:
    """A copy of ``model`` (default: motions.load_model()) set up for ``config``.

    Timestep 1 / sim_hz; position-actuator gains scaled (kp by pd_kp_scale, kv by pd_kd_scale);
    sensors disabled unless enable_sensors. The caller's model is never modified.
    """
    model = motions.load_model() if model is None else copy.deepcopy(model)
    model.opt.timestep = 1.0 / config.sim_hz
    if not config.enable_sensors:
        model.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_SENSOR)
    # A position actuator: force = kp * ctrl - kp * q - kv * qdot (gainprm[0], biasprm[1], biasprm[2]).
    model.actuator_gainprm[:, 0] *= config.pd_kp_scale
    model.actuator_biasprm[:, 1] *= config.pd_kp_scale
    model.actuator_biasprm[:, 2] *= config.pd_kd_scale
    return model


class ActionMap:
    """Normalised actions <-> PD targets <-> actuator controls for the hinge joints (qpos order).

    ``target = mid + action_scale * half_range * clip(a, -1, 1)`` per joint (mid and half_range of the
    joint's range); each joint's position actuator is found by ``actuator_trnid``, not by index order.
    """

    def __init__(self, model: mujoco.MjModel, action_scale: float = 1.0):
        joints = _hinge_joints(model)
        self.joint_names = tuple(name for name, _, _, _ in joints)
        self.qpos_adr = np.array([adr for _, adr, _, _ in joints], dtype=np.int64)
        low = np.array([lo for _, _, lo, _ in joints])
        high = np.array([hi for _, _, _, hi in joints])
        if not (np.isfinite(low).all() and np.isfinite(high).all()):
            raise ValueError("every actuated hinge joint needs a finite range")
        self.mid = 0.5 * (low + high)
        self.half_range = 0.5 * (high - low)
        self.action_scale = float(action_scale)
        self._gain = self.action_scale * self.half_range
        # Actuator driving each joint, by joint id (actuator_trnid[:, 0] for joint transmissions).
        joint_id = {int(model.jnt_qposadr[j]): j for j in range(model.njnt)}
        act_of_joint = {}
        for a in range(model.nu):
            if model.actuator_trntype[a] != mujoco.mjtTrn.mjTRN_JOINT:
                continue
            act_of_joint[int(model.actuator_trnid[a, 0])] = a
        missing = [n for n, adr in zip(self.joint_names, self.qpos_adr) if joint_id[int(adr)] not in act_of_joint]
        if missing:
            raise ValueError(f"hinge joints without a joint actuator: {missing}")
        self.actuator_ids = np.array([act_of_joint[joint_id[int(adr)]] for adr in self.qpos_adr], dtype=np.int64)
        self.identity = bool(np.array_equal(self.actuator_ids, np.arange(model.nu)))

    @property
    def size(self) -> int:
        return int(self.qpos_adr.shape[0])

    def targets(self, actions: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """PD targets (..., 28) in radians for normalised actions (..., 28) (clipped to [-1, 1]);
        written into ``out`` (float64, the shape of ``actions``) if given."""
        if out is None:
            return self.mid + self._gain * np.minimum(np.maximum(actions, -1.0), 1.0)  # np.clip is slower
        np.maximum(actions, -1.0, out=out)
        np.minimum(out, 1.0, out=out)
        np.multiply(out, self._gain, out=out)
        return np.add(out, self.mid, out=out)

    def actions_for_targets(self, targets: np.ndarray) -> np.ndarray:
        """Inverse of :meth:`targets` (clipped to [-1, 1]): the action that asks for joint angles ``targets``."""
        return np.clip((np.asarray(targets, dtype=float) - self.mid) / self._gain, -1.0, 1.0)


def _hinge_joints(model: mujoco.MjModel) -> list[tuple[str, int, float, float]]:
    """(name, qpos address, range low, range high) of every hinge joint, in qpos order."""
    out = []
    for j in range(model.njnt):
        if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE:
            low, high = model.jnt_range[j] if model.jnt_limited[j] else (-np.inf, np.inf)
            out.append((model.joint(j).name, int(model.jnt_qposadr[j]), float(low), float(high)))
    return sorted(out, key=lambda item: item[1])
