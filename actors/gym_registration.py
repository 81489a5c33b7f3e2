"""Registers the humanoid env with Gymnasium as ``phased_amp/HumanoidAMP-v0`` on import (no Ray, no MuJoCo
until an env is made): ``gymnasium.make(ENV_ID, motion="jog")``, ``gymnasium.make_vec(ENV_ID, num_envs=16)``.

Keywords of both: ``motion`` (what ``--motion`` takes: a clip or dataset name, a clip file or a dataset
.toml, or a list of them; default "walk"), ``render_mode`` (None or "rgb_array"), ``width`` / ``height``
of rendered frames, and any other :class:`EnvConfig` field
(e.g. ``episode_seconds=5``); ``make_vec`` also takes ``seed``. ``make_vec`` builds one batched
:class:`~actors.vec_env.VecHumanoidEnv` (its vector entry point), not N single envs in a SyncVectorEnv.
"""
from __future__ import annotations

from typing import Any, Sequence

import gymnasium

ENV_ID = "phased_amp/HumanoidAMP-v0"


def make_env(motion: str | Sequence[str] = "walk", render_mode: str | None = None, width: int = 480,
             height: int = 360, **config_fields: Any):
    """A :class:`~actors.env.HumanoidEnv` of the clip(s) ``motion`` (the registered entry point)."""
    from .env import HumanoidEnv

    return HumanoidEnv(_config(motion, config_fields), render_mode=render_mode, width=width, height=height)


def make_vec_env(num_envs: int = 16, motion: str | Sequence[str] = "walk", seed: int | None = None,
                 render_mode: str | None = None, width: int = 480, height: int = 360, **config_fields: Any):
    """A :class:`~actors.vec_env.VecHumanoidEnv` of ``num_envs`` envs (the registered vector entry point)."""
    from .vec_env import VecHumanoidEnv

    return VecHumanoidEnv(_config(motion, config_fields), num_envs=num_envs, seed=seed, render_mode=render_mode,
                          width=width, height=height)


def _config(motion, config_fields: dict[str, Any]):
    from .env_config import EnvConfig

    if "motions" in config_fields:
        raise ValueError("pass the clips as motion=..., not motions=...")
    return EnvConfig.from_dict({"motions": motion, **config_fields})


def register() -> None:
    """Add ENV_ID to Gymnasium's registry (once: importing this module again changes nothing)."""
    if ENV_ID not in gymnasium.registry:
        gymnasium.register(ENV_ID, entry_point=f"{__name__}:make_env", vector_entry_point=f"{__name__}:make_vec_env",
                           kwargs={"motion": "walk"})


register()
