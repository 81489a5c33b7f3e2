"""The MuJoCo humanoid environment: PD-controlled physics, reference-state resets, falls and the target task.

Where this sits in the data flow: motions (model, clips, AMP features) -> env (this module, plus
vec_env.py for N envs) -> rollout actor (policy and discriminator inference, trajectories) -> learner /
balancer. The env produces the policy observation, the task reward r_task, terminated/truncated flags
and the AMP observation (``info["amp_obs"]``) the discriminator scores; it knows nothing of networks.

Two layers:

* :class:`HumanoidBatch` -- the engine: N simulations of one prepared MjModel, all per-step maths
  vectorised over the N envs (numpy), no auto-reset. Used by VecHumanoidEnv and HumanoidEnv.
* :class:`HumanoidEnv` -- one env with a Gymnasium-style API (``reset(seed, options)`` and
  ``step(action) -> (obs, reward, terminated, truncated, info)``), without depending on gymnasium.

Observation (float32, ``observation_size`` = 84 + 2 for the shipped humanoid; ``observation_layout``
names the slices):
    [0:84]   the AMP single-frame features of motions.amp_obs (root height, heading-free root rotation
             as tangent/normal, root linear and angular velocity in the heading frame, 28 joint
             positions, 28 joint velocities, 5 key-body positions relative to the root, heading frame)
    [84:86]  the target's (x, y) relative to the root in the heading frame (x forward, y left)
AMP observation (float32, ``amp_obs_size`` = amp_num_frames * 84): frames one control step apart,
oldest first (the motion library's demonstrations use the same order and spacing).
Action (``action_size`` = 28, in qpos order of the hinge joints, see ``joint_names``): normalised PD
targets, ``target = mid + action_scale * half_range * clip(a, -1, 1)`` per joint; each joint's MuJoCo
position actuator is found by ``actuator_trnid`` (never by index order).

Resets: a share ``default_pose_share`` of episodes starts from the default standing pose (random heading,
feet on the floor, AMP history = the current frame repeated); the others from a reference-clip frame at
a random time (clip by library weight, time uniform on a ``rsi_grid_hz`` grid), lifted so no geom is
under the floor, with the AMP history taken from the clip at t - k * dt (same lift). The start states
are precomputed (:class:`StartStates`), so a reset costs a few copies and one forward pass. The first
target is sampled at a uniform distance in ``target_distance`` and direction in ``target_angle``
(relative to the heading) from the root; a reached target (< ``target_reached_radius``) is counted and
replaced the same way. ``v*`` of the task reward is the episode's clip speed.

Physics: the N simulations live in one ``mujoco.batch.Batch`` (persistent: one MjData each, stepped
in MuJoCo's C loop, not N Python calls). A control step is ``step(nstep=substeps, stage=mjSTAGE_VEL)``:
the substeps, then the position and velocity stages of the new state (what ``mj_step1`` computes, and
the next step starts from), so after a control step the kinematics and contacts belong to the new
state. This is bit-identical to ``mj_step2`` + ``mj_step1`` per substep on one MjData per env (tested).
``qpos`` / ``qvel`` are views of the batch's state rows; ``xpos`` / ``xmat`` its read-only outputs.

Falls (``terminated``): root height < ``fall_height``, or (``fall_on_contact``) any floor contact of a
body geom other than the feet, or a non-finite / exploding state (counted in ``info["unstable"]``).
The contacts are decided from the geom poses with MuJoCo's own plane-sphere and plane-capsule test
(:class:`FloorContacts`: the same arithmetic, so the same answer as MuJoCo's contact list, tested), or,
for a model where that test does not cover every pair, from each simulation's contact list.
Checks start after ``termination_grace_steps`` control steps (default 0: resets are lifted clear of
the floor, so an early contact is a real fall, e.g. a reset lying down). Time limit: ``truncated``
(never both: a fall on the last step is reported as terminated).
"""
from __future__ import annotations

import bisect
import copy
import math
import time
from typing import Any

import mujoco
import mujoco.batch
import numpy as np

import motions
from motions.amp_obs import AmpObservation, features_from_kinematics

from . import task
from .env_config import EnvConfig

#: |qvel| beyond this is treated as a numerical explosion (terminated, counted unstable).
MAX_ABS_QVEL = 1e3


# ---------------------------------------------------------------------------------------------------
# Model preparation and static tables
# ---------------------------------------------------------------------------------------------------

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
    """Normalised actions <-> PD targets <-> actuator controls for the hinge joints (qpos order)."""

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


class _GeomTable:
    """Vectorised lowest-point computation over the character's geoms (spheres, capsules, boxes exact)."""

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

    def lowest(self, data: mujoco.MjData) -> float:
        """Lowest world z of any character geom (kinematics must be current)."""
        rz = data.geom_xmat[self.ids, 6:9]
        return float(np.min(data.geom_xpos[self.ids, 2] - np.sum(np.abs(rz) * self.coef, axis=1) - self.const))


def _fall_geom_mask(model: mujoco.MjModel) -> np.ndarray:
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


# ---------------------------------------------------------------------------------------------------
# Precomputed reset states
# ---------------------------------------------------------------------------------------------------

class StartStates:
    """Reset states: reference-clip frames on a ``grid_hz`` time grid plus the default standing pose.

    Each entry holds qpos (lifted so the lowest geom point is at least ``lift_margin`` above the floor;
    reference frames are only ever lifted, the default pose is also lowered onto the floor), qvel and
    the AMP frame history (K frames one control step apart, oldest first, the last one the entry's
    own state; the older frames come from the clip at t - k * dt with the same lift, the default pose
    repeats its frame). Precomputing keeps a reset to a few array copies and one forward pass.
    """

    def __init__(self, model: mujoco.MjModel, library: motions.MotionLibrary, amp: AmpObservation,
                 control_dt: float, lift_margin: float, grid_hz: int):
        self.model, self.library, self.amp = model, library, amp
        self.control_dt, self.lift_margin = float(control_dt), float(lift_margin)
        self._geoms = _GeomTable(model)
        self._data = mujoco.MjData(model)
        qpos, qvel, history, clip_ids, times, starts, counts = [], [], [], [], [], [], []
        total = 0
        for c, clip in enumerate(library.clips):
            m = max(1, math.ceil(clip.duration * grid_hz - 1e-9))
            grid = np.arange(m if clip.loop else m + 1) * (clip.duration / m)  # a loop's end = its start
            q, v, h = self.reference(c, grid)
            qpos.append(q), qvel.append(v), history.append(h)
            clip_ids.append(np.full(grid.size, c)), times.append(grid)
            starts.append(total), counts.append(grid.size)
            total += grid.size
        q, v, h = self.default_pose()
        qpos.append(q), qvel.append(v), history.append(h), clip_ids.append([-1]), times.append([0.0])
        self.qpos = np.concatenate(qpos)
        self.qvel = np.concatenate(qvel)
        self.history = np.concatenate(history)
        self.clip_id = np.concatenate(clip_ids).astype(np.int64)
        self.time = np.concatenate(times)
        self.clip_start = np.array(starts, dtype=np.int64)
        self.clip_count = np.array(counts, dtype=np.int64)
        self.default_entry = total
        self.cum_weights = np.cumsum(library.weights)

    def lowest(self, qpos: np.ndarray) -> float:
        d = self._data
        d.qpos[:] = qpos
        mujoco.mj_kinematics(self.model, d)
        return self._geoms.lowest(d)

    def reference(self, clip_id: int, times: np.ndarray):
        """(qpos (S, nq), qvel (S, nv), history (S, K, F)) of clip ``clip_id`` at ``times`` (exact)."""
        times = np.asarray(times, dtype=np.float64).reshape(-1)
        k = self.amp.num_frames
        frame_times = (times[:, None] - self.control_dt * np.arange(k - 1, -1, -1)[None, :]).reshape(-1)
        qpos, qvel = self.library.states(np.full(frame_times.size, clip_id), frame_times)
        qpos = qpos.reshape(times.size, k, -1)
        for s in range(times.size):
            qpos[s, :, 2] += max(0.0, self.lift_margin - self.lowest(qpos[s, -1]))
        qpos = qpos.reshape(frame_times.size, -1)
        history = self.amp.features_batch(qpos, qvel, self._data).reshape(times.size, k, -1)
        return qpos[k - 1::k].copy(), qvel[k - 1::k].copy(), history

    def default_pose(self):
        """The model's qpos0 (joint angles 0: standing, arms down) at the origin, feet on the floor."""
        qpos = self.model.qpos0.copy()
        qpos[0:2] = 0.0
        qpos[3:7] = (1.0, 0.0, 0.0, 0.0)
        qpos[2] += self.lift_margin - self.lowest(qpos)
        return self.explicit(qpos, np.zeros(self.model.nv))

    def explicit(self, qpos: np.ndarray, qvel: np.ndarray):
        """An entry for a given state, as is (no lift), its frame repeated as history."""
        qpos = np.asarray(qpos, dtype=np.float64).reshape(1, -1)
        qvel = np.asarray(qvel, dtype=np.float64).reshape(1, -1)
        frame = self.amp.features_batch(qpos, qvel, self._data)
        return qpos, qvel, np.repeat(frame[:, None, :], self.amp.num_frames, axis=1)

    def choose(self, u_clip: np.ndarray, u_time: np.ndarray) -> np.ndarray:
        """Reference entries for uniforms in [0, 1): clip by library weight, grid time uniform."""
        clip = np.minimum(np.searchsorted(self.cum_weights, u_clip, side="right"), self.clip_count.size - 1)
        offset = np.minimum((u_time * self.clip_count[clip]).astype(np.int64), self.clip_count[clip] - 1)
        return self.clip_start[clip] + offset


# ---------------------------------------------------------------------------------------------------
# The batched engine
# ---------------------------------------------------------------------------------------------------

class HumanoidBatch:
    """N humanoid envs on one prepared MjModel (``sims``: one mujoco.batch.Batch); every step advances all.

    No auto-reset: the caller resets finished envs with :meth:`reset_envs`. State arrays (``obs``,
    ``history``, ...) are preallocated and overwritten in place; copy what must outlive the next call.
    Each env draws from its own np.random.Generator (``rngs``, spawned from ``seed``).
    """

    def __init__(self, config: EnvConfig, num_envs: int, model: mujoco.MjModel | None = None,
                 library: motions.MotionLibrary | None = None, seed: int | None = None):
        config.validate()
        if int(num_envs) < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        self.config = config
        self.num_envs = n = int(num_envs)
        self.model = m = prepare_model(config, model)
        self.substeps = config.substeps
        self.control_dt = config.control_dt
        self.max_episode_steps = config.max_episode_steps
        self.library = library if library is not None else motions.MotionLibrary(
            list(config.motions), model=m, amp_num_frames=config.amp_num_frames, amp_dt=config.control_dt)
        if self.library.amp.num_frames != config.amp_num_frames:
            raise ValueError(f"library stacks {self.library.amp.num_frames} AMP frames, "
                             f"config.amp_num_frames = {config.amp_num_frames}")
        if abs(self.library.amp_dt - config.control_dt) > 1e-9:
            raise ValueError(f"library amp_dt {self.library.amp_dt} != control step {config.control_dt}: "
                             "demonstrations and policy samples would be spaced differently")
        self.amp = AmpObservation(m, config.amp_num_frames)
        self.actions = ActionMap(m, config.action_scale)
        self.root_id = self.amp.root_id
        self.key_ids = self.amp.key_ids
        self.starts = StartStates(m, self.library, self.amp, config.control_dt, config.reset_lift_margin,
                                  config.rsi_grid_hz)
        self.floor_contacts = FloorContacts(m, _fall_geom_mask(m))
        self._clip_speed = [float(self.library.target_speed(c)) for c in range(self.library.num_clips)]
        self._cum_weights = np.cumsum(self.library.weights).tolist()

        self.frame_size = self.amp.frame_size
        self.observation_size = self.frame_size + task.TASK_OBS_SIZE
        #: Named slices of the observation: the AMP frame's parts (motions' layout) and the target.
        self.observation_layout = dict(self.amp.layout, target=slice(self.frame_size, self.observation_size))
        self.action_size = self.actions.size
        self.amp_obs_size = self.amp.size

        # The N simulations (module docstring). State fields are writable views of their state rows,
        # derived ones read-only outputs refreshed by every call on a simulation.
        self.sims = mujoco.batch.Batch(m, n, nthread=1, persistent=True)
        sims = self.sims
        self.qpos, self.qvel = sims.bind("qpos"), sims.bind("qvel")
        self.xpos, self.xmat = sims.bind("xpos"), sims.bind("xmat")
        self._time, self._warmstart, self._ctrl = sims.bind("time"), sims.bind("qacc_warmstart"), sims.bind("ctrl")
        self._act = sims.bind("act") if m.na else None
        self._geom_xpos, self._geom_xmat = sims.bind("geom_xpos"), sims.bind("geom_xmat")
        # MuJoCo resets a simulation whose state went bad (mj_checkPos/Vel/Acc) and counts a warning.
        bad = sorted(int(w) for w in (mujoco.mjtWarning.mjWARN_BADQPOS, mujoco.mjtWarning.mjWARN_BADQVEL,
                                      mujoco.mjtWarning.mjWARN_BADQACC))
        self._bad_state_warnings = slice(bad[0], bad[-1] + 1) if bad == list(range(bad[0], bad[-1] + 1)) else bad
        self._bad_state_count = self.bad_state_resets()
        self._snapshot = mujoco.MjData(m)  # where data(i) copies a simulation to (contact list fallback)
        self.rngs = [np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(n)]

        # Per-env state, preallocated (rows = envs).
        self.contact_fall = np.zeros(n, dtype=bool)  # fall contacts found by the last step
        self.history = np.zeros((n, self.amp.num_frames, self.frame_size))  # AMP frames, oldest first
        self.obs = np.zeros((n, self.observation_size), dtype=np.float32)
        self.targets = np.zeros((n, 2))
        self.v_star = np.zeros(n)
        self.prev_root_xy = np.zeros((n, 2))
        self.episode_steps = np.zeros(n, dtype=np.int64)
        self.episode_return = np.zeros(n)
        self.targets_reached = np.zeros(n, dtype=np.int64)
        self.clip_ids = np.zeros(n, dtype=np.int64)
        self.clip_times = np.zeros(n)
        self.from_default_pose = np.zeros(n, dtype=bool)
        self.physics_seconds = 0.0  # wall time of step()'s physics (the batch call and the fall contacts)

    # ------------------------------------------------------------------ resets
    def reseed(self, index: int, seed: int | None) -> None:
        self.rngs[index] = np.random.default_rng(seed)

    def reset_envs(self, indices, options: dict[str, Any] | None = None) -> None:
        """Reset the listed envs (reference state or default pose) and write their first observations.

        ``options`` (tests and evaluation; applies to every listed env): ``"default_pose": bool`` forces
        the start kind; ``"clip_id"`` and/or ``"time"`` fix the reference frame (an exact, not gridded,
        time); ``"qpos"`` (+ ``"qvel"``) start from an explicit state (not lifted, frame repeated as
        history); ``"target_xy"`` fixes the first target. Each reset draws 6 uniforms from the env's
        generator whatever the options, so the streams stay aligned.
        """
        target_xy = None if not options else options.get("target_xy")
        ids = np.atleast_1d(np.asarray(indices, dtype=np.int64))
        uniforms = []
        for i in ids.tolist():
            u = self.rngs[i].random(6)  # clip, time, default?, yaw, target distance, target angle
            start = self._start_from_options(u, options) if options else self._start_from_uniforms(u)
            self._start(i, *start)
            uniforms.append(u)
        self._forward(ids)
        for i, u in zip(ids.tolist(), uniforms):
            self._first_observation(i, u[4], u[5], target_xy)

    def _start_from_uniforms(self, u: np.ndarray):
        """(qpos, qvel, history, clip_id, time, default?, yaw) of a random start (scalar code: fast)."""
        st = self.starts
        clip = min(bisect.bisect_right(self._cum_weights, u[0]), self.library.num_clips - 1)
        if u[2] < self.config.default_pose_share:
            e = st.default_entry
            return st.qpos[e], st.qvel[e], st.history[e], clip, 0.0, True, np.pi * (2.0 * u[3] - 1.0)
        count = int(st.clip_count[clip])
        e = int(st.clip_start[clip]) + min(int(u[1] * count), count - 1)
        return st.qpos[e], st.qvel[e], st.history[e], clip, float(st.time[e]), False, 0.0

    def _start_from_options(self, u: np.ndarray, options: dict[str, Any]):
        """As _start_from_uniforms, with the overrides of reset_envs' ``options`` (slow, exact)."""
        st, m = self.starts, self.model
        if "qpos" in options:
            q, v, h = st.explicit(options["qpos"], options.get("qvel", np.zeros(m.nv)))
            return q[0], v[0], h[0], 0, 0.0, False, 0.0
        start = self._start_from_uniforms(u)
        default = bool(options.get("default_pose", start[5]))
        if default:
            e = st.default_entry
            return st.qpos[e], st.qvel[e], st.history[e], start[3], 0.0, True, np.pi * (2.0 * u[3] - 1.0)
        if "clip_id" in options or "time" in options or start[5]:
            clip = int(options.get("clip_id", start[3]))
            t = float(options.get("time", u[1] * self.library.clips[clip].duration))
            q, v, h = st.reference(clip, [t])
            return q[0], v[0], h[0], clip, t, False, 0.0
        return start

    def _start(self, i: int, qpos, qvel, history, clip_id: int, t: float, default: bool, yaw: float) -> None:
        """Write env i's start state (default entry turned by ``yaw``); :meth:`_forward` then computes it."""
        # What mj_resetData would reset that affects the dynamics (it also clears ~100 kB of other
        # buffers, which costs 5-30 us per reset): clock, state, activations, solver warm start.
        self._time[i] = 0.0
        self.qpos[i] = qpos
        self.qvel[i] = qvel
        self._warmstart[i] = 0.0
        if self._act is not None:
            self._act[i] = 0.0
        if default:  # the default entry faces +x; turning it leaves its (heading-free) features unchanged
            self.qpos[i, 3] = math.cos(0.5 * yaw)
            self.qpos[i, 6] = math.sin(0.5 * yaw)
        self.history[i] = history
        self.clip_ids[i] = clip_id
        self.clip_times[i] = t
        self.from_default_pose[i] = default
        self.v_star[i] = self._clip_speed[clip_id]

    def _forward(self, ids: np.ndarray | None = None) -> None:
        """Kinematics, contacts etc. of the current states of simulations ``ids`` (None: all), as
        ``mj_step1`` computes them (module docstring). (``contact_fall`` is only read after a step.)"""
        self.sims.forward(ids, stage=mujoco.mjtStage.mjSTAGE_VEL)

    def _fall_contacts(self) -> np.ndarray:
        """(N,) fall-contact flags from the current kinematics (module docstring)."""
        fc = self.floor_contacts
        if fc.exact_from_poses:
            return fc.of_poses(self._geom_xpos, self._geom_xmat)
        return np.array([fc.of_data(self.data(i)) for i in range(self.num_envs)], dtype=bool)

    def physics_state(self) -> np.ndarray:
        """(N, mj_stateSize(mjSTATE_INTEGRATION)) a copy of the simulations' states (checkpoints)."""
        return self.sims.state.copy()

    def set_physics_state(self, rows: np.ndarray) -> None:
        """Inverse of :meth:`physics_state` (shape checked by the caller): states, then their kinematics."""
        self.sims.state[:] = rows
        self._forward()
        self._bad_state_count = self.bad_state_resets()

    def bad_state_resets(self) -> np.ndarray:
        """(N,) how many times MuJoCo has reset each simulation for a bad state (warning counters)."""
        return self.sims.warning[:, self._bad_state_warnings, 1].sum(axis=1)

    def data(self, i: int) -> mujoco.MjData:
        """A copy of env i's whole MjData (state, kinematics, contacts of the last call), in one MjData
        that the next call to ``data`` overwrites; writing to it does not change the env."""
        return self.sims.get_data(int(i), self._snapshot)

    def _first_observation(self, i: int, u_distance: float, u_angle: float, target_xy) -> None:
        """Per-env rest of a reset: first target, counters, observations (row-wise, in plain floats where
        it helps: resets come one or two at a time, where batched numpy would cost more than it saves)."""
        cfg = self.config
        rot = self.xmat[i, self.root_id]
        heading = math.atan2(rot[3], rot[0]) if math.hypot(rot[3], rot[0]) >= 1e-9 else 0.0  # as the features
        x, y = float(self.qpos[i, 0]), float(self.qpos[i, 1])
        if target_xy is None:
            tx, ty = task.place_target_scalar(x, y, heading, float(u_distance), float(u_angle),
                                              cfg.target_distance, cfg.target_angle)
        else:
            tx, ty = (float(v) for v in target_xy)
        self.targets[i] = (tx, ty)
        if cfg.target_speed is not None:
            self.v_star[i] = cfg.target_speed
        self.prev_root_xy[i] = (x, y)
        self.episode_steps[i] = 0
        self.episode_return[i] = 0.0
        self.targets_reached[i] = 0
        history = self.history[i]
        self.obs[i, :self.frame_size] = history[-1]
        self.obs[i, self.frame_size:] = task.heading_frame_scalar(tx - x, ty - y, heading)

    # --------------------------------------------------------------- stepping
    def step(self, actions: np.ndarray):
        """Advance every env by one control step.

        Returns (reward (N,), terminated (N,), truncated (N,), reached (N,), unstable (N,)); the new
        observations are in ``self.obs`` / ``self.amp_obs``.
        """
        actions = np.asarray(actions, dtype=np.float64)
        if actions.shape != (self.num_envs, self.action_size):
            raise ValueError(f"actions must have shape {(self.num_envs, self.action_size)}, got {actions.shape}")
        if self.actions.identity:
            self.actions.targets(actions, out=self._ctrl)
        else:
            self._ctrl[:, self.actions.actuator_ids] = self.actions.targets(actions)
        clock = time.perf_counter
        t0 = clock()
        self.sims.step(nstep=self.substeps, stage=mujoco.mjtStage.mjSTAGE_VEL)
        self.contact_fall[:] = self._fall_contacts()
        self.physics_seconds += clock() - t0
        qpos, qvel, xpos, xmat = self.qpos, self.qvel, self.xpos, self.xmat
        self.episode_steps += 1
        cfg = self.config

        # Unstable: MuJoCo silently reset the simulation during the step (mj_checkPos/Vel/Acc found a
        # bad state and counted a warning), or a velocity exploded / went NaN. Bounded velocities keep
        # positions bounded over an episode.
        resets = self.bad_state_resets()
        unstable = resets != self._bad_state_count
        self._bad_state_count = resets
        if not (qvel.max() <= MAX_ABS_QVEL and qvel.min() >= -MAX_ABS_QVEL):  # fast path; NaN fails it too
            unstable |= ~(np.abs(qvel).max(axis=1) <= MAX_ABS_QVEL)
        fell = qpos[:, 2] < cfg.fall_height
        if cfg.fall_on_contact:
            fell |= self.contact_fall
        if cfg.termination_grace_steps:
            fell &= self.episode_steps > cfg.termination_grace_steps
        terminated = fell | unstable
        truncated = (self.episode_steps >= self.max_episode_steps) & ~terminated

        history = self.history
        if self.amp.num_frames > 1:
            history[:, :-1] = history[:, 1:]
        _, cos_h, sin_h = features_from_kinematics(xpos[:, self.root_id], xmat[:, self.root_id].reshape(-1, 3, 3),
                                                   qpos, qvel, xpos[:, self.key_ids], out=history[:, -1],
                                                   return_heading=True)

        root_xy = qpos[:, 0:2]
        vel_xy = (root_xy - self.prev_root_xy) * cfg.control_hz  # mean velocity over the control step
        reward, dist = task.reward_and_distance(root_xy, vel_xy, self.targets, self.v_star)
        self.episode_return += reward
        self.prev_root_xy[:] = root_xy
        reached = dist < cfg.target_reached_radius
        if reached.any():
            idx = np.flatnonzero(reached)
            self.targets_reached[idx] += 1
            u = np.array([self.rngs[i].random(2) for i in idx.tolist()])
            self.targets[idx] = task.place_target(root_xy[idx], np.arctan2(sin_h[idx], cos_h[idx]), u[:, 0], u[:, 1],
                                                  cfg.target_distance, cfg.target_angle)

        self.obs[:, :self.frame_size] = history[:, -1]
        self.obs[:, self.frame_size:] = task.rotate_to_heading(self.targets - root_xy, cos_h, sin_h)
        return reward, terminated, truncated, reached, unstable

    @property
    def amp_obs(self) -> np.ndarray:
        """AMP observations (N, amp_obs_size) float32 of the current histories (a new array)."""
        return self.history.reshape(self.num_envs, self.amp_obs_size).astype(np.float32)


# ---------------------------------------------------------------------------------------------------
# Single env, Gymnasium conventions
# ---------------------------------------------------------------------------------------------------

class HumanoidEnv:
    """One humanoid env: ``reset(seed=None, options=None) -> (obs, info)``,
    ``step(action) -> (obs, reward, terminated, truncated, info)``.

    Deterministic given the seed passed to ``reset`` (its own np.random.Generator). ``info`` holds
    ``amp_obs`` (float32, amp_obs_size), ``target_xy``, ``target_reached`` (this step),
    ``targets_reached`` and ``episode_step`` (this episode), ``fell``, ``unstable``, ``clip_id``,
    ``default_pose``. ``model`` (if given) is copied, never modified.
    """

    def __init__(self, config: EnvConfig | None = None, model: mujoco.MjModel | None = None,
                 library: motions.MotionLibrary | None = None):
        self.config = config if config is not None else EnvConfig()
        self._batch = HumanoidBatch(self.config, 1, model=model, library=library)
        self.observation_size = self._batch.observation_size
        self.action_size = self._batch.action_size
        self.amp_obs_size = self._batch.amp_obs_size
        self.observation_layout = self._batch.observation_layout
        self.joint_names = self._batch.actions.joint_names
        self._needs_reset = True

    @property
    def model(self) -> mujoco.MjModel:
        return self._batch.model

    @property
    def data(self) -> mujoco.MjData:
        """A copy of the env's MjData (state, kinematics, contacts); see HumanoidBatch.data."""
        return self._batch.data(0)

    @property
    def library(self) -> motions.MotionLibrary:
        return self._batch.library

    @property
    def target_xy(self) -> np.ndarray:
        return self._batch.targets[0].copy()

    def action_for_targets(self, joint_targets: np.ndarray) -> np.ndarray:
        """The normalised action whose PD targets are ``joint_targets`` (28 angles, qpos order)."""
        return self._batch.actions.actions_for_targets(joint_targets)

    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None):
        """Start an episode; ``seed`` re-seeds the env's generator. ``options`` (tests, evaluation):
        ``default_pose`` (bool), ``clip_id`` / ``time`` (exact reference frame), ``qpos`` / ``qvel``
        (explicit state), ``target_xy`` -- see HumanoidBatch.reset_envs."""
        if seed is not None:
            self._batch.reseed(0, seed)
        self._batch.reset_envs([0], options)
        self._needs_reset = False
        return self._batch.obs[0].copy(), self._info(reached=False, fell=False, unstable=False)

    def step(self, action):
        if self._needs_reset:
            raise RuntimeError("call reset() before step()")
        reward, terminated, truncated, reached, unstable = self._batch.step(np.asarray(action).reshape(1, -1))
        info = self._info(reached=bool(reached[0]), fell=bool(terminated[0] and not unstable[0]),
                          unstable=bool(unstable[0]))
        return self._batch.obs[0].copy(), float(reward[0]), bool(terminated[0]), bool(truncated[0]), info

    def close(self) -> None:
        """Gymnasium convention; nothing to release."""

    def _info(self, reached: bool, fell: bool, unstable: bool) -> dict[str, Any]:
        b = self._batch
        return {
            "amp_obs": b.amp_obs[0],
            "target_xy": b.targets[0].copy(),
            "target_reached": reached,
            "targets_reached": int(b.targets_reached[0]),
            "episode_step": int(b.episode_steps[0]),
            "fell": fell,
            "unstable": unstable,
            "clip_id": int(b.clip_ids[0]),
            "clip_time": float(b.clip_times[0]),
            "default_pose": bool(b.from_default_pose[0]),
        }
