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

#: Bounds on what callers may send: they decide what is accepted, not what the weights are, so they are
#: left out of the fingerprint (a state saved under other limits loads if it is within these).
LIMIT_FIELDS = ("max_actor_id_chars", "max_actors", "max_count", "max_seq", "max_seq_jump", "max_message_bytes",
                "max_magnitude")
_FLOAT_FIELDS = ("alpha", "w_min", "w_max", "warmup_end", "transition_end", "fixed_task_weight", "max_magnitude")
#: Fields added after states were first saved: in the fingerprint only away from their defaults, so that
#: those states keep loading.
LATER_FIELDS = ("apply_weights", "fixed_task_weight")
_INT_FIELDS = ("update_interval", "total_steps", *(f for f in LIMIT_FIELDS if f not in _FLOAT_FIELDS))

#: Every int the balancer takes, keeps or publishes (steps, counts, seqs, totals) stays at or below this
#: (the next refresh step at most one update_interval above): exact as a float64, so JSON readers and
#: Prometheus carry it exactly, and far inside msgpack's 64 bits.
INT_LIMIT = 2**53 - 1
#: The most bytes a reward_report takes besides its actor_id's UTF-8 (every int at 64 bits, a str32 header).
REPORT_BYTES_BESIDES_ID = 130


class BalancerError(ValueError):
    """Bad input to the balancer: a config, a report, a step or a saved state."""


class BalancerLimitError(BalancerError):
    """Input over one of the balancer's limits (the LIMIT_FIELDS of its config, or INT_LIMIT)."""


@dataclass(frozen=True)
class BalancerConfig:
    """Settings of a :class:`~balancer.core.RewardBalancer`.

    schedule:        "fixed" (always fixed_task_weight / 1 - fixed_task_weight: 0.5/0.5 by default, the
                     AMP baseline), "ema" (computed
                     weights from step 0) or "phased" (0.5/0.5 warm-up, linear
                     transition, then computed weights).
    alpha:           EMA factor for the reward magnitudes, 0 < alpha < 1.
    w_min, w_max:    clip bounds for each raw weight, 0 < w_min <= w_max.
    warmup_end:      fraction of total_steps where the transition starts.
    transition_end:  fraction of total_steps where the adaptive phase starts;
                     0 <= warmup_end <= transition_end <= 1.
    update_interval: weights are refreshed every this many learner steps (>= 1).
    fixed_task_weight: the task weight of the "fixed" schedule, 0 < w < 1 (default 0.5); the style
                     weight is 1 - w. The other schedules' warm-up stays 0.5/0.5.
    apply_weights:   True (default): the published weights are the schedule's. False: the schedule is
                     still computed and published as ``scheduled_task``/``_style``, but the weights to
                     apply stay 0.5/0.5 (what the seed paper's code did: its weights never moved).
    total_steps:     length of the run in learner steps (>= 1); progress is
                     step / total_steps.

    Limits on the reports (the service takes them from any caller; a report over one is refused):

    max_actor_id_chars: characters of one actor_id (default 128; ids like "actor-12" are short).
    max_actors:      distinct actor ids kept (default 4096); a report from a new id beyond them is refused.
    max_count:       transitions in one report (default 2**24: a batch is envs x horizon, 1024 by default,
                     and 2**24 transitions would be a trajectory of over 10 GB).
    max_seq:         highest seq accepted (default 2**53 - 1).
    max_seq_jump:    how far past the highest seq accepted from its actor (0 for a new one) a report's seq
                     may be (default 1024). Reports are numbered 1, 2, 3, ...; a gap means lost reports,
                     which are rare and few, and the bound keeps one bad seq from making the actor's
                     later reports "duplicates" for more than this many of them.
    max_message_bytes: bytes of one encoded report (default 4096; one with the longest id takes at most
                     REPORT_BYTES_BESIDES_ID + 4 * max_actor_id_chars), checked before it is unpacked.
    max_magnitude:   highest mean |r_task| and mean |r_style| of one report (default 1e6, > 0). This
                     project's rewards are per transition in [0, 1] (the task reward, the lsgan style
                     reward) or [0, 9.21] (the bce one), so 1e6 leaves users' own reward scales a wide
                     margin. One report at M moves an MA by (1 - alpha) M, which then decays by alpha
                     per report, so the reports it holds the weights for grow only with log(M) / -log(alpha):
                     a wide bound costs little, while an absurd finite value (1e308) would hold them for
                     thousands of reports.

    Every int field is at most INT_LIMIT (2**53 - 1), so states stay exact in JSON and msgpack.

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
    max_actor_id_chars: int = 128
    max_actors: int = 4096
    max_count: int = 2**24
    max_seq: int = INT_LIMIT
    max_seq_jump: int = 1024
    max_message_bytes: int = 4096
    max_magnitude: float = 1e6
    apply_weights: bool = True
    fixed_task_weight: float = 0.5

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
            if not 1 <= value <= INT_LIMIT:
                raise bad(name, f"must satisfy 1 <= {name} <= 2**53 - 1")
            object.__setattr__(self, name, int(value))

        if not isinstance(self.apply_weights, bool):
            raise bad("apply_weights", "must be true or false")
        if not self.max_magnitude > 0.0:
            raise bad("max_magnitude", "must be > 0")
        if not 0.0 < self.fixed_task_weight < 1.0:
            raise bad("fixed_task_weight", "must satisfy 0 < fixed_task_weight < 1")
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
        needed = REPORT_BYTES_BESIDES_ID + 4 * self.max_actor_id_chars
        if self.max_message_bytes < needed:
            raise bad("max_message_bytes", f"must be >= {needed}, so that a report with an actor_id of "
                                           f"max_actor_id_chars ({self.max_actor_id_chars}) characters fits")

    def to_dict(self) -> dict[str, Any]:
        """Plain dict of the fields (JSON/msgpack-able)."""
        return to_plain_dict(self)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> BalancerConfig:
        """Build a config from ``to_dict()`` output. Unknown keys are an error;
        missing keys take their defaults."""
        return from_plain_dict(cls, data, "BalancerConfig", BalancerError)

    def fingerprint(self) -> str:
        """Short hash of the fields that decide the weights (saved in state dicts, so that a state is
        only loaded into a balancer that computes the same weights): all but the LIMIT_FIELDS, and the
        LATER_FIELDS only where they differ from their defaults."""
        defaults = BalancerConfig.__dataclass_fields__
        fields = {k: v for k, v in self.to_dict().items() if k not in LIMIT_FIELDS
                  and not (k in LATER_FIELDS and v == defaults[k].default)}
        text = json.dumps(fields, sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:16]
