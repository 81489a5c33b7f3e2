"""N humanoid envs stepped together as a ``gymnasium.vector.VectorEnv`` with same-step auto-reset and
batched numpy outputs (the rollout actor's env).

A HumanoidBatch underneath: one prepared MjModel, one simulation and np.random.Generator per env (spawned
from ``seed``). Every step advances all envs; envs whose episode ended (terminated or truncated) are
reset at once, so the returned ``obs`` row is already the first observation of the next episode:
Gymnasium's ``AutoresetMode.SAME_STEP`` (``metadata["autoreset_mode"]``), the last observation of the
ended episode in ``info["final_obs"]`` where ``info["_final_obs"]``.

``step(actions (N, action_size))`` returns ``(obs, reward, terminated, truncated, info)``:
    obs         (N, observation_size) float32   (post-reset rows for finished envs)
    reward      (N,) float32                    task reward r_task of the transition
    terminated  (N,) bool                       fell (or numerically unstable): do not bootstrap
    truncated   (N,) bool                       time limit: bootstrap from final_obs
    info["amp_obs"]     (N, amp_obs_size) float32  AMP obs of the transition (pre-reset for finished envs)
    info["final_obs"]   (N, observation_size) float32  last obs of the transition (= obs for running envs;
        one batched array where Gymnasium's own vector envs hold an object array with None rows)
    info["_final_obs"], info["done"]  (N,) bool  terminated | truncated
    info["target_reached"] (N,) bool, info["fell"] (N,) bool, info["unstable"] (N,) bool (this step)
    info["episode_length"], info["episode_return"], info["episode_targets_reached"] (N,): the finished
        episode's length (control steps), summed r_task and targets reached; 0 where not done (the
        ``_episode_*`` masks: done).
Every info entry describes the transition, finished envs included (no separate ``final_info``).
Arrays are fresh copies (safe to keep). ``totals()`` gives running totals (episodes, falls, ...).
"""
from __future__ import annotations

from typing import Any, Sequence

import gymnasium
import mujoco
import numpy as np
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space

import motions

from .batch import HumanoidBatch
from .env import action_space, observation_space
from .env_config import EnvConfig
from .frames import RENDER_MODES, FrameRenderer, check_render_mode


class VecHumanoidEnv(gymnasium.vector.VectorEnv):
    """``num_envs`` humanoid envs on one MjModel with same-step auto-reset (see module docstring).

    ``render_mode="rgb_array"``: ``render()`` returns one (height, width, 3) uint8 frame per env.
    """

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP, "render_modes": list(RENDER_MODES),
                "render_fps": EnvConfig().control_hz}

    def __init__(self, config: EnvConfig | None = None, num_envs: int = 16, seed: int | None = None,
                 model: mujoco.MjModel | None = None, library: motions.MotionLibrary | None = None,
                 render_mode: str | None = None, width: int = 480, height: int = 360, sim_threads: int = 1):
        self.config = config if config is not None else EnvConfig()
        self.render_mode = check_render_mode(render_mode)
        self.batch = HumanoidBatch(self.config, num_envs, model=model, library=library, seed=seed,
                                   sim_threads=sim_threads)
        self.metadata = dict(type(self).metadata, render_fps=self.config.control_hz)
        self.num_envs = self.batch.num_envs
        self.observation_size = self.batch.observation_size
        self.action_size = self.batch.action_size
        self.amp_obs_size = self.batch.amp_obs_size
        self.observation_layout = self.batch.observation_layout
        self.joint_names = self.batch.actions.joint_names
        self.single_observation_space = observation_space(self.observation_size)
        self.single_action_space = action_space(self.action_size)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._frames = FrameRenderer(self.batch.model, width, height)
        self._totals = self._zero_totals()
        self._needs_reset = True

    @staticmethod
    def _zero_totals() -> dict[str, float | int]:
        totals: dict[str, float | int] = dict.fromkeys(
            ("steps", "episodes", "falls", "truncations", "unstable", "targets_reached", "episode_steps",
             "episode_targets_reached"), 0)
        totals["episode_return"] = 0.0
        return totals

    @property
    def model(self) -> mujoco.MjModel:
        return self.batch.model

    def action_for_targets(self, joint_targets: np.ndarray) -> np.ndarray:
        """Normalised actions (..., action_size) whose PD targets are the joint angles ``joint_targets``."""
        return self.batch.actions.actions_for_targets(joint_targets)

    def reset(self, seed: int | Sequence[int | None] | None = None,
              options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset every env, or those of ``options["reset_mask"]`` ((N,) bool); returns (obs, {"amp_obs"})
        for all envs. ``seed``: an int re-spawns the per-env generators (``SeedSequence(seed).spawn(N)``),
        a list of N seeds (or None: keep) re-seeds each env as ``np.random.default_rng(seed)``. Other
        ``options`` apply to every env reset, as in HumanoidEnv.reset."""
        b = self.batch
        options = dict(options) if options else {}
        mask = self._reset_mask(options.pop("reset_mask", None))
        rngs = self._seeded_rngs(seed)
        if isinstance(seed, (int, np.integer)):
            super().reset(seed=int(seed))
        for i in np.flatnonzero(mask).tolist():
            if rngs[i] is not None:
                b.rngs[i] = rngs[i]
        b.reset_envs(np.flatnonzero(mask), options or None)
        if mask.all():
            self._needs_reset = False
        return b.obs.copy(), {"amp_obs": b.amp_obs}

    def _reset_mask(self, mask) -> np.ndarray:
        if mask is None:
            return np.ones(self.num_envs, dtype=bool)
        mask = np.asarray(mask)
        if mask.dtype != np.bool_ or mask.shape != (self.num_envs,) or not mask.any():
            raise ValueError(f"options['reset_mask'] must be a ({self.num_envs},) bool array with a True entry, "
                             f"got {mask.dtype} {mask.shape}")
        return mask

    def _seeded_rngs(self, seed) -> list[np.random.Generator | None]:
        """One new generator (or None: keep the env's) per env for ``seed`` (see :meth:`reset`)."""
        if seed is None:
            return [None] * self.num_envs
        if isinstance(seed, (int, np.integer)):
            return [np.random.default_rng(s) for s in np.random.SeedSequence(int(seed)).spawn(self.num_envs)]
        seeds = list(seed)
        if len(seeds) != self.num_envs:
            raise ValueError(f"reset got {len(seeds)} seeds for {self.num_envs} envs")
        return [None if s is None else np.random.default_rng(s) for s in seeds]

    def step(self, actions: np.ndarray):
        if self._needs_reset:
            raise RuntimeError("call reset() before step()")
        b = self.batch
        reward, terminated, truncated, reached, unstable = b.step(actions)
        done = terminated | truncated
        final_obs = b.obs.copy()
        amp_obs = b.amp_obs  # a new array
        fell = terminated & ~unstable
        t = self._totals
        t["steps"] += self.num_envs
        t["targets_reached"] += int(np.count_nonzero(reached))
        idx = np.flatnonzero(done)
        if idx.size:
            # Episode figures of the finished envs (0 elsewhere), read before their reset clears them.
            ep_len = np.where(done, b.episode_steps, 0)
            ep_ret = np.where(done, b.episode_return, 0.0).astype(np.float32)
            ep_targets = np.where(done, b.targets_reached, 0)
            t["episodes"] += idx.size
            t["falls"] += int(np.count_nonzero(fell))
            t["truncations"] += int(np.count_nonzero(truncated))
            t["unstable"] += int(np.count_nonzero(unstable))
            t["episode_steps"] += int(ep_len.sum())
            t["episode_targets_reached"] += int(ep_targets.sum())
            t["episode_return"] += float(ep_ret.sum())
            b.reset_envs(idx)
        else:
            ep_len = np.zeros(self.num_envs, dtype=np.int64)
            ep_ret = np.zeros(self.num_envs, dtype=np.float32)
            ep_targets = np.zeros(self.num_envs, dtype=np.int64)
        info = {
            "amp_obs": amp_obs,
            "final_obs": final_obs,
            "_final_obs": done,
            "done": done.copy(),
            "target_reached": reached,
            "fell": fell,
            "unstable": unstable,
            "episode_length": ep_len,
            "episode_return": ep_ret,
            "episode_targets_reached": ep_targets,
        }
        for key in ("episode_length", "episode_return", "episode_targets_reached"):
            info["_" + key] = done.copy()
        return b.obs.copy(), reward.astype(np.float32), terminated, truncated, info

    def render(self) -> tuple[np.ndarray, ...] | None:
        """One RGB frame per env of the current states (render_mode "rgb_array"); None without one."""
        if self.render_mode is None:
            gymnasium.logger.warn("render() called on an env made without render_mode; pass render_mode='rgb_array'")
            return None
        return tuple(self._frames.frame(self.batch.data(i), self.batch.targets[i]) for i in range(self.num_envs))

    def close_extras(self, **kwargs: Any) -> None:
        """Releases the renderer's GL context (VectorEnv.close calls this once)."""
        self._frames.close()

    # Per-env arrays of the engine that, with each simulation's integration state and each env's RNG,
    # make up the whole state of the vector env (what a checkpoint must hold for an exact resume).
    # (qpos, qvel and controls are part of the MuJoCo state; kinematics and contacts are recomputed.)
    _BATCH_ARRAYS = ("history", "obs", "targets", "v_star", "prev_root_xy", "episode_steps", "episode_return",
                     "targets_reached", "clip_ids", "clip_times", "from_default_pose", "target_steps")
    #: Arrays a state saved before they existed lacks; they start at 0.
    _NEWER_ARRAYS = ("target_steps",)
    _MJ_STATE = mujoco.mjtState.mjSTATE_INTEGRATION

    def get_state(self) -> dict[str, Any]:
        """Everything needed to continue exactly where this env is (numpy arrays and plain values)."""
        b = self.batch
        return {"physics": b.physics_state(),  # rows of mj_getState(mjSTATE_INTEGRATION)
                "rngs": [r.bit_generator.state for r in b.rngs],
                "arrays": {k: getattr(b, k).copy() for k in self._BATCH_ARRAYS},
                "totals": dict(self._totals), "needs_reset": self._needs_reset}

    def set_state(self, state: dict[str, Any]) -> None:
        """Inverse of :meth:`get_state`; shapes are checked before anything is changed."""
        b, m = self.batch, self.batch.model
        physics = np.asarray(state["physics"], dtype=np.float64)
        expected = (self.num_envs, mujoco.mj_stateSize(m, self._MJ_STATE))
        if physics.shape != expected:
            raise ValueError(f"env state has physics of shape {physics.shape}, this env needs {expected}")
        arrays = dict(state["arrays"])
        for k in self._NEWER_ARRAYS:
            arrays.setdefault(k, np.zeros_like(getattr(b, k)))
        for k in self._BATCH_ARRAYS:
            if np.shape(arrays[k]) != getattr(b, k).shape:
                raise ValueError(f"env state {k!r} has shape {np.shape(arrays[k])}, expected {getattr(b, k).shape}")
        if len(state["rngs"]) != self.num_envs:
            raise ValueError(f"env state has {len(state['rngs'])} RNG states for {self.num_envs} envs")
        for k in self._BATCH_ARRAYS:
            getattr(b, k)[...] = arrays[k]
        for r, rs in zip(b.rngs, state["rngs"]):
            r.bit_generator.state = rs
        b.set_physics_state(physics)
        totals = self._zero_totals()  # a state saved before a total existed starts it at 0
        totals.update({k: type(totals[k])(v) for k, v in state["totals"].items() if k in totals})
        self._totals = totals
        self._needs_reset = bool(state["needs_reset"])

    def totals(self) -> dict[str, float | int]:
        """Raw running totals since construction (a copy): steps, episodes, falls, truncations, unstable,
        targets_reached (this step's reaches, summed), and over finished episodes: episode_steps,
        episode_targets_reached, episode_return."""
        return dict(self._totals)
