"""The simulation engine: N humanoid envs on one prepared MjModel, stepped together, with resets, falls,
the target task and the observations (no auto-reset).

Observation (float32; ``observation_layout`` names the slices): the AMP single-frame features of
motions.amp_obs (84 for the shipped humanoid), then the target's (x, y) relative to the root in the
heading frame (x forward, y left). AMP observation: ``amp_num_frames`` frames one control step apart,
oldest first, as the motion library's demonstrations.

Resets: a share ``default_pose_share`` of episodes starts from the default standing pose (random heading),
the others from a reference-clip frame (clip by library weight, time uniform on the StartStates grid).
The first target lies at a uniform distance in ``target_distance`` and direction in ``target_angle``
(relative to the heading) from the root; a reached target (< ``target_reached_radius``) is counted and
replaced the same way, and so, uncounted, is one not reached within ``target_timeout_seconds`` (if set).
``v*`` of the task reward is the episode's clip speed unless ``target_speed`` is set; the reward's form is
``task_form`` (actors/task.py).

Physics: one persistent ``mujoco.batch.Batch`` (one MjData per env, stepped in MuJoCo's C loop). A control
step is ``step(nstep=substeps, stage=mjSTAGE_VEL)``: the substeps, then the position and velocity stages
of the new state (what ``mj_step1`` computes), so afterwards the kinematics and contacts belong to the new
state; bit-identical to ``mj_step2`` + ``mj_step1`` per substep on one MjData (tested). ``qpos`` / ``qvel``
are views of the batch's state rows, ``xpos`` / ``xmat`` its read-only outputs.

Falls (``terminated``): root height < ``fall_height``, or (``fall_on_contact``) a floor contact of a
character geom other than the feet (FloorContacts), or a non-finite / exploding state (also reported as
``unstable``), checked after ``termination_grace_steps`` control steps. The time limit gives
``truncated``; never both: a fall on the last step is terminated.
"""
from __future__ import annotations

import math
import time
from typing import Any

import mujoco
import mujoco.batch
import numpy as np

import motions
from motions.amp_obs import AmpObservation, features_from_kinematics, root_heading
from motions.rotations import to_heading_frame

from . import task
from .contacts import FloorContacts, fall_geom_mask
from .env_config import EnvConfig
from .sim_model import ActionMap, prepare_model
from .start_states import StartStates

#: |qvel| beyond this is treated as a numerical explosion (terminated, counted unstable).
MAX_ABS_QVEL = 1e3


def motion_library(config: EnvConfig, model: mujoco.MjModel | None = None) -> motions.MotionLibrary:
    """The motion library of ``config``: the clips of its motions (shipped names, clip or dataset files) at
    their dataset weights, with the AMP observation its envs produce. ``mirror_clips`` mirrors every clip."""
    dataset = motions.load_motions(config.motions, model)
    mirror = [m or config.mirror_clips for m in dataset.mirror]
    return motions.MotionLibrary(list(dataset.clips), model=model, amp_num_frames=config.amp_num_frames,
                                 amp_dt=config.control_dt, amp_excluded_joints=config.amp_excluded_joints,
                                 weights=dataset.weights, mirror=mirror)


class HumanoidBatch:
    """N humanoid envs on one prepared MjModel (``sims``: one mujoco.batch.Batch); every step advances all.

    No auto-reset: the caller resets finished envs with :meth:`reset_envs`. State arrays (``obs``,
    ``history``, ...) are preallocated and overwritten in place; copy what must outlive the next call.
    Each env draws from its own np.random.Generator (``rngs``, spawned from ``seed``).
    """

    def __init__(self, config: EnvConfig, num_envs: int, model: mujoco.MjModel | None = None,
                 library: motions.MotionLibrary | None = None, seed: int | None = None, sim_threads: int = 1):
        config.validate()
        if int(num_envs) < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        if int(sim_threads) < 1:
            raise ValueError(f"sim_threads must be >= 1, got {sim_threads}")
        self.config = config
        self.num_envs = n = int(num_envs)
        self.model = m = prepare_model(config, model)
        self.substeps = config.substeps
        self.control_dt = config.control_dt
        self.max_episode_steps = config.max_episode_steps
        self.library = library if library is not None else motion_library(config, m)
        if self.library.amp.num_frames != config.amp_num_frames:
            raise ValueError(f"library stacks {self.library.amp.num_frames} AMP frames, "
                             f"config.amp_num_frames = {config.amp_num_frames}")
        if self.library.amp.excluded_joints != config.amp_excluded_joints:
            raise ValueError(f"library leaves {self.library.amp.excluded_joints} out of the AMP observation, "
                             f"config.amp_excluded_joints = {config.amp_excluded_joints}")
        if abs(self.library.amp_dt - config.control_dt) > 1e-9:
            raise ValueError(f"library amp_dt {self.library.amp_dt} != control step {config.control_dt}: "
                             "demonstrations and policy samples would be spaced differently")
        self.amp = AmpObservation(m, config.amp_num_frames, config.amp_excluded_joints)
        self.actions = ActionMap(m, config.action_scale)
        self.root_id = self.amp.root_id
        self.key_ids = self.amp.key_ids
        self.starts = StartStates(m, self.library, self.amp, config.control_dt, config.reset_lift_margin,
                                  config.rsi_grid_hz)
        self.floor_contacts = FloorContacts(m, fall_geom_mask(m))
        self._clip_speed = [float(self.library.target_speed(c)) for c in range(self.library.num_clips)]
        self._target_timeout_steps = int(round(config.target_timeout_seconds * config.control_hz))

        self.frame_size = self.amp.frame_size
        self.observation_size = self.frame_size + task.TASK_OBS_SIZE
        #: Named slices of the observation: the AMP frame's parts (motions' layout) and the target.
        self.observation_layout = dict(self.amp.layout, target=slice(self.frame_size, self.observation_size))
        self.action_size = self.actions.size
        self.amp_obs_size = self.amp.size

        # The N simulations (module docstring). State fields are writable views of their state rows,
        # derived ones read-only outputs refreshed by every call on a simulation.
        self.sims = mujoco.batch.Batch(m, n, nthread=min(int(sim_threads), n), persistent=True)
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
        self.target_steps = np.zeros(n, dtype=np.int64)  # control steps since the current target was placed
        self.clip_ids = np.zeros(n, dtype=np.int64)
        self.clip_times = np.zeros(n)
        self.from_default_pose = np.zeros(n, dtype=bool)
        self.physics_seconds = 0.0  # wall time of step()'s physics (the batch call and the fall contacts)

    # ------------------------------------------------------------------ resets
    def reseed(self, index: int, seed: int | None) -> None:
        self.rngs[index] = np.random.default_rng(seed)

    def reset_envs(self, indices, options: dict[str, Any] | None = None) -> None:
        """Reset the listed envs (reference state or default pose) and write their first observations.

        ``options`` (applying to every listed env): ``"default_pose": bool`` forces the start kind;
        ``"clip_id"`` and/or ``"time"`` fix the reference frame (an exact, not gridded, time); ``"qpos"``
        (+ ``"qvel"``) start from an explicit state (not lifted, frame repeated as history);
        ``"target_xy"`` fixes the first target. Each reset draws 6 uniforms from the env's generator
        whatever the options, so the streams stay aligned.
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
        clip, e = st.choose(u[0], u[1])
        if u[2] < self.config.default_pose_share:
            return self._default_start(clip, u[3])
        return st.qpos[e], st.qvel[e], st.history[e], clip, float(st.time[e]), False, 0.0

    def _default_start(self, clip: int, u_yaw: float):
        """The default-pose start (heading uniform in [-pi, pi) from ``u_yaw``); ``clip`` sets v*."""
        st, e = self.starts, self.starts.default_entry
        return st.qpos[e], st.qvel[e], st.history[e], clip, 0.0, True, np.pi * (2.0 * u_yaw - 1.0)

    def _start_from_options(self, u: np.ndarray, options: dict[str, Any]):
        """As _start_from_uniforms, with the overrides of reset_envs' ``options`` (slow, exact)."""
        st, m = self.starts, self.model
        if "qpos" in options:
            q, v, h = st.explicit(options["qpos"], options.get("qvel", np.zeros(m.nv)))
            return q[0], v[0], h[0], 0, 0.0, False, 0.0
        start = self._start_from_uniforms(u)
        fixed_frame = "clip_id" in options or "time" in options
        # A fixed reference frame is a reference start unless default_pose says otherwise.
        default = bool(options["default_pose"]) if "default_pose" in options else start[5] and not fixed_frame
        if default:
            return self._default_start(start[3], u[3])
        if fixed_frame or start[5]:
            clip = int(options.get("clip_id", start[3]))
            t = float(options.get("time", u[1] * self.library.clips[clip].duration))
            q, v, h = st.reference(clip, [t])
            return q[0], v[0], h[0], clip, t, False, 0.0
        return start

    def _start(self, i: int, qpos, qvel, history, clip_id: int, t: float, default: bool, yaw: float) -> None:
        """Write env i's start state (default entry turned by ``yaw``); :meth:`_forward` then computes it."""
        # What mj_resetData would reset that affects the dynamics (it also clears ~100 kB of other
        # buffers, at a cost per reset): clock, state, activations, solver warm start.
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
        heading = root_heading(self.xmat[i, self.root_id])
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
        self.target_steps[i] = 0
        history = self.history[i]
        self.obs[i, :self.frame_size] = history[-1]
        self.obs[i, self.frame_size:] = task.heading_frame_scalar(tx - x, ty - y, heading)

    def set_target(self, i: int, target_xy) -> None:
        """Move env i's current target to ``target_xy`` (world x, y) mid-episode and rewrite the target part
        of its observation, so the next action already sees it (reaching it replaces it as any target)."""
        tx, ty = (float(v) for v in target_xy)
        if not (math.isfinite(tx) and math.isfinite(ty)):
            raise ValueError(f"target_xy must be finite, got {(tx, ty)}")
        heading = root_heading(self.xmat[i, self.root_id])
        self.targets[i] = (tx, ty)
        self.target_steps[i] = 0
        self.obs[i, self.frame_size:] = task.heading_frame_scalar(tx - float(self.qpos[i, 0]),
                                                                  ty - float(self.qpos[i, 1]), heading)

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
        if cfg.task_form == "amp":
            reward, dist = task.reward_and_distance(root_xy, vel_xy, self.targets, self.v_star)
        else:
            reward, dist = task.location_reward_and_distance(root_xy, vel_xy, self.targets, self.v_star,
                                                             cos_h, sin_h)
        self.episode_return += reward
        self.prev_root_xy[:] = root_xy
        reached = dist < cfg.target_reached_radius
        self.target_steps += 1
        replace = reached
        if self._target_timeout_steps:
            replace = reached | (self.target_steps >= self._target_timeout_steps)
        if replace.any():
            idx = np.flatnonzero(replace)
            self.targets_reached[idx] += reached[idx]
            self.target_steps[idx] = 0
            u = np.array([self.rngs[i].random(2) for i in idx.tolist()])
            self.targets[idx] = task.place_target(root_xy[idx], np.arctan2(sin_h[idx], cos_h[idx]), u[:, 0], u[:, 1],
                                                  cfg.target_distance, cfg.target_angle)

        self.obs[:, :self.frame_size] = history[:, -1]
        self.obs[:, self.frame_size:] = to_heading_frame(self.targets - root_xy, cos_h, sin_h)
        return reward, terminated, truncated, reached, unstable

    @property
    def amp_obs(self) -> np.ndarray:
        """AMP observations (N, amp_obs_size) float32 of the current histories (a new array)."""
        return self.amp.stack(self.history).astype(np.float32)
