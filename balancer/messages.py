"""The balancer's public message types and their wire schemas.

Where this sits in the data flow: each rollout actor sends a ``RewardReport``
(raw mean |r_task| and |r_style| over ``count`` transitions, kind
"reward_report") -> the balancer service feeds it to ``RewardBalancer.report``
-> the published weights go out as a ``WeightsUpdate`` (kind "weights") to the
learner and the actors. Both sides encode and decode with
``balancer.wire.Codec``. The ``encode_*``/``decode_*`` helpers use a private
codec holding these schemas unless one is passed in. ``default_codec()`` gives
a fresh codec with them, to which other packages may register their own
schemas.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import ClassVar

from .core import Weights
from .wire import Codec, MessageSchema, Scalar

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
})

SCHEMAS = (REWARD_REPORT_SCHEMA, WEIGHTS_SCHEMA)


def default_codec(*extra: MessageSchema) -> Codec:
    """A new codec with the balancer's schemas, plus ``extra``."""
    return Codec((*SCHEMAS, *extra))


_CODEC = default_codec()  # private; never handed out, so never mutated


def _pick(codec: Codec | None) -> Codec:
    return _CODEC if codec is None else codec


@dataclass(frozen=True)
class RewardReport:
    """One actor's reward magnitudes: mean |r_task|, mean |r_style| over ``count``
    transitions, collected under weights ``weights_version`` (0: none received yet).
    ``seq`` counts this actor's reports, so that duplicates or gaps can be seen.

    The wire checks types and finiteness only; ``RewardBalancer.report`` checks
    the values (>= 0, count >= 1)."""

    KIND: ClassVar[str] = "reward_report"
    actor_id: str
    seq: int
    task: float
    style: float
    count: int
    weights_version: int

    def to_wire(self, codec: Codec | None = None) -> bytes:
        return _pick(codec).encode(self.KIND, asdict(self))

    @classmethod
    def from_wire(cls, data: bytes, codec: Codec | None = None) -> RewardReport:
        return cls(**_pick(codec).decode(data, expect=cls.KIND))


@dataclass(frozen=True)
class WeightsUpdate:
    """A weights broadcast: the balancer's published ``Weights``."""

    KIND: ClassVar[str] = "weights"
    task: float
    style: float
    version: int
    phase: str
    step: int

    @classmethod
    def from_weights(cls, w: Weights) -> WeightsUpdate:
        return cls(w.task, w.style, w.version, w.phase, w.step)

    def to_weights(self) -> Weights:
        return Weights(self.task, self.style, self.version, self.phase, self.step)

    def to_wire(self, codec: Codec | None = None) -> bytes:
        return _pick(codec).encode(self.KIND, asdict(self))

    @classmethod
    def from_wire(cls, data: bytes, codec: Codec | None = None) -> WeightsUpdate:
        return cls(**_pick(codec).decode(data, expect=cls.KIND))


def encode_report(report: RewardReport, codec: Codec | None = None) -> bytes:
    return report.to_wire(codec)


def decode_report(data: bytes, codec: Codec | None = None) -> RewardReport:
    return RewardReport.from_wire(data, codec)


def encode_weights(update: WeightsUpdate | Weights, codec: Codec | None = None) -> bytes:
    """Encode a WeightsUpdate, or a balancer ``Weights`` directly."""
    if isinstance(update, Weights):
        update = WeightsUpdate.from_weights(update)
    return update.to_wire(codec)


def decode_weights(data: bytes, codec: Codec | None = None) -> WeightsUpdate:
    return WeightsUpdate.from_wire(data, codec)


__all__ = [
    "REWARD_REPORT_SCHEMA", "WEIGHTS_SCHEMA", "SCHEMAS", "default_codec",
    "RewardReport", "WeightsUpdate",
    "encode_report", "decode_report", "encode_weights", "decode_weights",
]
