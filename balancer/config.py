"""Settings of the reward balancer and their validation (stdlib only)."""
from __future__ import annotations

import hashlib
import json
import math
import numbers
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from protocol.records_io import from_plain_dict, to_plain_dict

SCHEDULES = ("fixed", "ema", "phased")

_FLOAT_FIELDS = ("alpha", "w_min", "w_max", "warmup_end", "transition_end")
_INT_FIELDS = ("update_interval", "total_steps")


class BalancerError(ValueError):
    """Bad input to the balancer: a config, a report, a step or a saved state."""


@dataclass(frozen=True)
class BalancerConfig:
    """Settings of a :class:`~balancer.core.RewardBalancer`.

    schedule:        "fixed" (always 0.5/0.5, the AMP baseline), "ema" (computed
                     weights from step 0) or "phased" (0.5/0.5 warm-up, linear
                     transition, then computed weights).
    alpha:           EMA factor for the reward magnitudes, 0 < alpha < 1.
    w_min, w_max:    clip bounds for each raw weight, 0 < w_min <= w_max.
    warmup_end:      fraction of total_steps where the transition starts.
    transition_end:  fraction of total_steps where the adaptive phase starts;
                     0 <= warmup_end <= transition_end <= 1.
    update_interval: weights are refreshed every this many learner steps (>= 1).
    total_steps:     length of the run in learner steps (>= 1); progress is
                     step / total_steps.

    Validation happens at construction and raises :class:`BalancerError`, naming
    the field and the value. Int values for float fields are stored as floats.
    """

    schedule: str = "phased"
    alpha: float = 0.9
    w_min: float = 0.2
    w_max: float = 5.0
    warmup_end: float = 0.2
    transition_end: float = 0.3
    update_interval: int = 100
    total_steps: int = 10_000

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        """Check every field, and store int values of float fields as floats.

        Raises BalancerError if a field is wrong.
        """
        def bad(name: str, rule: str) -> BalancerError:
            return BalancerError(f"BalancerConfig.{name}={getattr(self, name)!r}: {rule}")

        if not isinstance(self.schedule, str) or self.schedule not in SCHEDULES:
            raise bad("schedule", f"must be one of {', '.join(SCHEDULES)}")
        for name in _FLOAT_FIELDS:
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, numbers.Real):
                raise bad(name, "must be a real number")
            try:
                value = float(value)
            except (OverflowError, ValueError) as exc:
                raise bad(name, f"not representable as a float ({exc})") from None
            if not math.isfinite(value):
                raise bad(name, "must be finite")
            object.__setattr__(self, name, value)
        for name in _INT_FIELDS:
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, numbers.Integral):
                raise bad(name, "must be an int")
            object.__setattr__(self, name, int(value))

        if not 0.0 < self.alpha < 1.0:
            raise bad("alpha", "must satisfy 0 < alpha < 1")
        if not self.w_min > 0.0:
            raise bad("w_min", "must be > 0")
        if not self.w_max >= self.w_min:
            raise bad("w_max", f"must be >= w_min ({self.w_min!r})")
        if not 0.0 <= self.warmup_end <= 1.0:
            raise bad("warmup_end", "must satisfy 0 <= warmup_end <= 1")
        if not self.warmup_end <= self.transition_end <= 1.0:
            raise bad("transition_end",
                      f"must satisfy warmup_end ({self.warmup_end!r}) <= transition_end <= 1")
        if self.update_interval < 1:
            raise bad("update_interval", "must be >= 1")
        if self.total_steps < 1:
            raise bad("total_steps", "must be >= 1")

    def to_dict(self) -> dict[str, Any]:
        """Plain dict of the fields (JSON/msgpack-able)."""
        return to_plain_dict(self)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> BalancerConfig:
        """Build a config from ``to_dict()`` output. Unknown keys are an error;
        missing keys take their defaults."""
        return from_plain_dict(cls, data, "BalancerConfig", BalancerError)

    def fingerprint(self) -> str:
        """Short hash of the fields (saved in state dicts, so that a state is
        only loaded into a balancer with the same config)."""
        text = json.dumps(self.to_dict(), sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:16]
