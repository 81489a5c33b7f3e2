"""One humanoid env with a Gymnasium-style API (``reset(seed, options)``, ``step(action)``), without
depending on gymnasium."""
from __future__ import annotations

from typing import Any

import mujoco
import numpy as np

import motions

from .batch import HumanoidBatch
from .env_config import EnvConfig


class HumanoidEnv:
    """One humanoid env: ``reset(seed=None, options=None) -> (obs, info)``,
    ``step(action) -> (obs, reward, terminated, truncated, info)``.

    Deterministic given the seed passed to ``reset`` (its own np.random.Generator). ``info`` holds
    ``amp_obs`` (float32, amp_obs_size), ``target_xy``, ``target_reached`` (this step),
    ``targets_reached`` and ``episode_step`` (this episode), ``fell``, ``unstable``, ``clip_id``,
    ``clip_time``, ``default_pose``. ``model`` (if given) is copied, never modified.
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
        """Start an episode; ``seed`` re-seeds the env's generator. ``options``:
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
