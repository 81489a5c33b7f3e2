"""Wire schemas of what the rollout actors exchange with the learner.

Data flow: the learner encodes one ``broadcast`` (policy, discriminator, observation normalisers, the
balancer's current weights, all versioned) -> ``ray.put`` once -> every rollout actor decodes the same
object -> each actor returns one ``trajectory`` batch. Both use the project's single msgpack codec
(``balancer.wire``); the actors' reward reports to the balancer use the balancer's own
``RewardReport`` type. No pickle on this path.
"""
from __future__ import annotations

import numpy as np

from balancer.messages import RewardReport, default_codec
from balancer.wire import Array, ArrayMap, Codec, MessageSchema, Scalar, StrFloatMap

BROADCAST_SCHEMA = MessageSchema("broadcast", {
    "policy_version": int,
    "disc_version": int,
    "weights_version": int,
    "w_task": Scalar(float, finite=True),
    "w_style": Scalar(float, finite=True),
    "policy": ArrayMap(np.float32, finite=True),
    "disc": ArrayMap(np.float32, finite=True),
    "obs_norm": ArrayMap(np.float64, finite=True),
    "amp_norm": ArrayMap(np.float64, finite=True),
})

TRAJECTORY_SCHEMA = MessageSchema("trajectory", {
    "actor_id": str,
    "seq": int,
    "policy_version": int,
    "disc_version": int,
    "weights_version": int,
    "obs": Array(np.float32, ("T", "N", "O"), finite=True),
    "actions": Array(np.float32, ("T", "N", "A"), finite=True),
    "log_probs": Array(np.float32, ("T", "N"), finite=True),
    "values": Array(np.float32, ("T", "N"), finite=True),
    "task_rewards": Array(np.float32, ("T", "N"), finite=True),
    "style_rewards": Array(np.float32, ("T", "N"), finite=True),
    "amp_obs": Array(np.float32, ("T", "N", "M"), finite=True),
    "terminated": Array(np.bool_, ("T", "N")),
    "truncated": Array(np.bool_, ("T", "N")),
    "final_values": Array(np.float32, ("T", "N"), finite=True),
    "last_values": Array(np.float32, ("N",), finite=True),
    "task_abs_mean": Scalar(float, finite=True),
    "style_abs_mean": Scalar(float, finite=True),
    "episodes": StrFloatMap(finite=True),
    "sample_seconds": Scalar(float, finite=True),
    "physics_seconds": Scalar(float, finite=True),
})


def make_codec() -> Codec:
    """A codec that knows every message of the system (balancer's and actors')."""
    return default_codec(BROADCAST_SCHEMA, TRAJECTORY_SCHEMA)


def pack_normalizer(state: dict) -> dict[str, np.ndarray]:
    """RunningNormalizer.state_dict() -> arrays for the ``broadcast`` message."""
    return {"mean": np.asarray(state["mean"], np.float64), "var": np.asarray(state["var"], np.float64),
            "count": np.asarray(state["count"], np.float64)}


def unpack_normalizer(arrays: dict[str, np.ndarray]) -> dict:
    """Inverse of :func:`pack_normalizer`; missing keys are a KeyError naming them."""
    missing = {"mean", "var", "count"} - set(arrays)
    if missing:
        raise KeyError(f"normaliser state lacks {sorted(missing)}")
    return {"mean": arrays["mean"], "var": arrays["var"], "count": float(arrays["count"])}


def encode_broadcast(codec: Codec, *, policy, disc, obs_norm_state: dict, amp_norm_state: dict,
                     policy_version: int, disc_version: int, weights_version: int, w_task: float,
                     w_style: float) -> bytes:
    """Encode one versioned broadcast from the live modules and normaliser states."""
    from .networks import state_to_arrays

    return codec.encode("broadcast", {
        "policy_version": policy_version, "disc_version": disc_version, "weights_version": weights_version,
        "w_task": w_task, "w_style": w_style, "policy": state_to_arrays(policy), "disc": state_to_arrays(disc),
        "obs_norm": pack_normalizer(obs_norm_state), "amp_norm": pack_normalizer(amp_norm_state)})


def report_of_batch(batch: dict) -> RewardReport:
    """The balancer report that describes a ``trajectory`` batch (its raw reward magnitudes)."""
    return RewardReport(actor_id=batch["actor_id"], seq=batch["seq"], task=batch["task_abs_mean"],
                        style=batch["style_abs_mean"], count=int(batch["task_rewards"].size),
                        weights_version=batch["weights_version"])
