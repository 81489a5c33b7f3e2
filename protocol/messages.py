"""Every message of the system: its wire schema and, for the balancer's, a typed record.

``reward_report`` (actor -> balancer, answered with a :class:`~protocol.records.ReportAck`), ``weights`` (balancer ->
learner), ``broadcast`` (learner -> actors: policy, discriminator with its style reward form, and
normalisers, all of one ``policy_version``; plus the ``weights_version`` the actors report under) and
``trajectory`` (actor -> learner).
"""
from __future__ import annotations

from dataclasses import asdict

import numpy as np

from .records import RewardReport, Weights
from .wire import Array, ArrayMap, Codec, DecodeLimits, MessageSchema, Scalar, StrFloatMap

REWARD_REPORT_SCHEMA = MessageSchema("reward_report", {
    "actor_id": str,
    "seq": int,
    "task": Scalar(float, finite=True),
    "style": Scalar(float, finite=True),
    "count": int,
    "weights_version": int,
})

WEIGHTS_SCHEMA = MessageSchema("weights", {
    "task": Scalar(float, finite=True),
    "style": Scalar(float, finite=True),
    "version": int,
    "phase": str,
    "step": int,
    "scheduled_task": Scalar(float, finite=True),
    "scheduled_style": Scalar(float, finite=True),
})

BROADCAST_SCHEMA = MessageSchema("broadcast", {
    "policy_version": int,
    "weights_version": int,
    "policy": ArrayMap(np.float32, finite=True),
    "disc": ArrayMap(np.float32, finite=True),
    "style_form": str,
    "obs_norm": ArrayMap(np.float64, finite=True),
    "amp_norm": ArrayMap(np.float64, finite=True),
})

TRAJECTORY_SCHEMA = MessageSchema("trajectory", {
    "actor_id": str,
    "seq": int,
    "policy_version": int,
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
    "episodes": StrFloatMap(finite=True),
    "sample_seconds": Scalar(float, finite=True),
    "physics_seconds": Scalar(float, finite=True),
})

SCHEMAS = (REWARD_REPORT_SCHEMA, WEIGHTS_SCHEMA, BROADCAST_SCHEMA, TRAJECTORY_SCHEMA)


def make_codec(*extra: MessageSchema) -> Codec:
    """A new codec that knows every message of the system, plus ``extra``."""
    return Codec((*SCHEMAS, *extra))


_CODEC = make_codec()  # private; never handed out, so never mutated


def _pick(codec: Codec | None) -> Codec:
    return _CODEC if codec is None else codec


def encode_report(report: RewardReport, codec: Codec | None = None) -> bytes:
    return _pick(codec).encode("reward_report", asdict(report))


def decode_report(data: bytes, codec: Codec | None = None, limits: DecodeLimits | None = None) -> RewardReport:
    return RewardReport(**_pick(codec).decode(data, expect="reward_report", limits=limits))


def encode_weights(weights: Weights, codec: Codec | None = None) -> bytes:
    return _pick(codec).encode("weights", asdict(weights))


def decode_weights(data: bytes, codec: Codec | None = None) -> Weights:
    return Weights(**_pick(codec).decode(data, expect="weights"))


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


def encode_broadcast(*, policy: dict[str, np.ndarray], disc: dict[str, np.ndarray], style_form: str,
                     obs_norm_state: dict, amp_norm_state: dict, policy_version: int, weights_version: int,
                     codec: Codec | None = None) -> bytes:
    """Encode one broadcast from parameter arrays (``nets.networks.state_to_arrays``) and normaliser
    states; ``policy_version`` versions all of it, ``weights_version`` is what the actors report under."""
    return _pick(codec).encode("broadcast", {
        "policy_version": policy_version, "weights_version": weights_version, "policy": policy, "disc": disc,
        "style_form": style_form, "obs_norm": pack_normalizer(obs_norm_state),
        "amp_norm": pack_normalizer(amp_norm_state)})
