"""One humanoid env as a ``gymnasium.Env``: Box spaces, ``reset(seed, options)``, ``step(action)``, RGB
frames from ``render()`` (render_mode "rgb_array")."""
from __future__ import annotations

from typing import Any

import gymnasium
import mujoco
import numpy as np
from gymnasium import spaces

import motions

from .batch import HumanoidBatch
from .env_config import EnvConfig
from .frames import RENDER_MODES, FrameRenderer, check_render_mode


def observation_space(size: int) -> spaces.Box:
    """The observation features are unbounded (positions, velocities, the target's offset)."""
    return spaces.Box(-np.inf, np.inf, shape=(size,), dtype=np.float32)


def action_space(size: int) -> spaces.Box:
    """Normalised actions: PD target = mid + action_scale * half_range * clip(a, -1, 1) per joint."""
    return spaces.Box(-1.0, 1.0, shape=(size,), dtype=np.float32)


class HumanoidEnv(gymnasium.Env):
    """One humanoid env: ``reset(seed=None, options=None) -> (obs, info)``,
    ``step(action) -> (obs, reward, terminated, truncated, info)``; obs float32, reward a float.

    The env truncates at ``config.max_episode_steps`` by itself (no TimeLimit wrapper needed).
    Deterministic given the seed passed to ``reset``: ``np_random`` is the generator every draw comes
    from. ``info`` holds ``amp_obs`` (float32, amp_obs_size), ``target_xy``, ``target_reached`` (this
    step), ``targets_reached`` and ``episode_step`` (this episode), ``fell``, ``unstable``, ``clip_id``,
    ``clip_time``, ``default_pose``. ``model`` (if given) is copied, never modified.
    ``render_mode="rgb_array"``: ``render()`` returns a (height, width, 3) uint8 frame (actors.frames).
    """

    metadata = {"render_modes": list(RENDER_MODES), "render_fps": EnvConfig().control_hz}

    def __init__(self, config: EnvConfig | None = None, model: mujoco.MjModel | None = None,
                 library: motions.MotionLibrary | None = None, render_mode: str | None = None,
                 width: int = 480, height: int = 360):
        self.config = config if config is not None else EnvConfig()
        self.render_mode = check_render_mode(render_mode)
        self._batch = HumanoidBatch(self.config, 1, model=model, library=library)
        self.metadata = dict(type(self).metadata, render_fps=self.config.control_hz)
        self.observation_size = self._batch.observation_size
        self.action_size = self._batch.action_size
        self.amp_obs_size = self._batch.amp_obs_size
        self.observation_layout = self._batch.observation_layout
        self.joint_names = self._batch.actions.joint_names
        self.observation_space = observation_space(self.observation_size)
        self.action_space = action_space(self.action_size)
        self._frames = FrameRenderer(self._batch.model, width, height)
        self._np_random = self._batch.rngs[0]
        self._needs_reset = True

    @property
    def np_random(self) -> np.random.Generator:
        """The generator of the env's resets and targets (Gymnasium's ``np_random``)."""
        return self._batch.rngs[0]

    @np_random.setter
    def np_random(self, value: np.random.Generator) -> None:
        self._np_random = self._batch.rngs[0] = value
        self._np_random_seed = -1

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

    def set_target(self, target_xy) -> np.ndarray:
        """Move the current target to ``target_xy`` (world x, y) mid-episode; returns the observation with
        the new target in it (the one the next action should see). See HumanoidBatch.set_target."""
        self._batch.set_target(0, target_xy)
        return self._batch.obs[0].copy()

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Start an episode; ``seed`` re-seeds the env's generator (as ``np.random.default_rng(seed)``).
        ``options``: ``default_pose`` (bool), ``clip_id`` / ``time`` (exact reference frame), ``qpos`` /
        ``qvel`` (explicit state), ``target_xy`` -- see HumanoidBatch.reset_envs."""
        super().reset(seed=seed)  # seeds self._np_random as Gymnasium does
        self._batch.rngs[0] = self._np_random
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

    def render(self) -> np.ndarray | None:
        """The current state as an RGB frame (render_mode "rgb_array"); None without a render mode."""
        if self.render_mode is None:
            gymnasium.logger.warn("render() called on an env made without render_mode; pass render_mode='rgb_array'")
            return None
        return self._frames.frame(self.data, self._batch.targets[0])

    def close(self) -> None:
        """Releases the renderer's GL context (if one was made); calling it again does nothing."""
        self._frames.close()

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
