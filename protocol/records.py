"""The balancer's message records as plain dataclasses (stdlib only, so the balancer core stays pure Python)."""
from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class RewardReport:
    """One actor's reward magnitudes: mean |r_task|, mean |r_style| over ``count`` transitions,
    collected under weights ``weights_version`` (0: none received yet). ``seq`` counts this actor's
    reports, so that duplicates or gaps can be seen.

    The wire checks types and finiteness only; ``RewardBalancer.report`` checks the values
    (>= 0, count >= 1)."""

    actor_id: str
    seq: int
    task: float
    style: float
    count: int
    weights_version: int


@dataclass(frozen=True)
class Weights:
    """Reward weights published by the balancer. ``task``/``style`` are the weights to apply;
    ``scheduled_task``/``scheduled_style`` what the balancer's schedule computed (the same unless the
    balancer only observes, applying 0.5/0.5; None given: the applied ones). ``version`` 0 means
    nothing has been published yet (the 0.5/0.5 placeholder); ``step`` is the learner step they were
    published at."""

    task: float
    style: float
    version: int
    phase: str
    step: int
    scheduled_task: float | None = None
    scheduled_style: float | None = None

    def __post_init__(self):
        if self.scheduled_task is None:
            object.__setattr__(self, "scheduled_task", self.task)
        if self.scheduled_style is None:
            object.__setattr__(self, "scheduled_style", self.style)


@dataclass(frozen=True)
class ReportAck:
    """The balancer's answer to one report: ``outcome`` ("accepted", "duplicate" or
    "rejected:<reason>") and the moving averages and accepted-report count right after handling it.
    ``reports_accepted`` orders the acks of reports sent side by side: the highest is the last applied."""

    outcome: str
    ma_task: float
    ma_style: float
    reports_accepted: int
