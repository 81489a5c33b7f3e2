"""Prometheus metrics of the balancer service, on the service's own registry and ``/metrics`` endpoint."""
from __future__ import annotations

from typing import Any

from prometheus_client import CollectorRegistry, Counter, Gauge, generate_latest, start_http_server

from .core import PHASES

PREFIX = "phased_amp_balancer"

#: Why a report can be rejected (the ``reason`` label of ``reports_rejected_total``):
#: decode   - not bytes, not msgpack, or not a message envelope;
#: kind     - a valid message of another kind (e.g. a "weights" message);
#: schema   - a reward_report whose fields are missing/extra/of the wrong type/non-finite;
#: value    - well-formed, but refused by the service (empty actor_id, seq or
#:            weights_version < 0) or by ``RewardBalancer.report`` (negative magnitude, count < 1);
#: limit    - over one of the limits of the service's config (``balancer.config.LIMIT_FIELDS``: message bytes,
#:            actor_id length, number of actors, count, seq, seq jump and the task and style magnitudes)
#:            or past 2**53 - 1;
#: stale    - collected under weights older than the service's ``max_version_lag`` allows;
#: internal - an unexpected error in the service itself (a bug; logged with its traceback).
REJECT_REASONS = ("decode", "kind", "schema", "value", "limit", "stale", "internal")


class BalancerMetrics:
    """The balancer's metrics on one ``CollectorRegistry`` (a new one unless given, never the global one,
    so several balancers and a learner can share a process).

    Prefix ``phased_amp_balancer_``. Gauges ``ma_task``, ``ma_style``, ``weight_task``, ``weight_style``
    (the published weights, the ones the learner uses), ``scheduled_weight_task``/``_style`` (what the
    schedule published: the same unless the balancer only observes), ``computed_weight_task``/``_style`` (what the
    current MAs would give), ``weights_version``, ``published_step``, ``next_refresh_step``,
    ``transitions_reported``, ``actors_seen``, and ``phase{phase=...}`` (1 for the published phase, 0 for
    the others). Counters ``reports_accepted_total``, ``reports_duplicate_total``, ``reports_missing_total``
    (sequence gaps), ``reports_rejected_total{reason=...}`` (every reason exported from 0) and
    ``report_seconds_total`` count since this process started, as Prometheus expects; the run totals,
    which survive a restart, are in ``BalancerService.stats()``.
    """

    def __init__(self, registry: CollectorRegistry | None = None) -> None:
        self.registry = CollectorRegistry(auto_describe=True) if registry is None else registry
        r = self.registry

        def gauge(name: str, doc: str, labels: tuple[str, ...] = ()) -> Gauge:
            return Gauge(f"{PREFIX}_{name}", doc, labels, registry=r)

        def counter(name: str, doc: str, labels: tuple[str, ...] = ()) -> Counter:
            return Counter(f"{PREFIX}_{name}", doc, labels, registry=r)

        self.ma_task = gauge("ma_task", "EMA of the reported mean |r_task|")
        self.ma_style = gauge("ma_style", "EMA of the reported mean |r_style|")
        self.weight_task = gauge("weight_task", "Published task weight (used by the learner)")
        self.weight_style = gauge("weight_style", "Published style weight (used by the learner)")
        self.scheduled_task = gauge("scheduled_weight_task", "Task weight the schedule published (applied "
                                    "unless the balancer only observes)")
        self.scheduled_style = gauge("scheduled_weight_style", "Style weight the schedule published (applied "
                                     "unless the balancer only observes)")
        self.computed_task = gauge("computed_weight_task", "Task weight computed from the current MAs")
        self.computed_style = gauge("computed_weight_style", "Style weight computed from the current MAs")
        self.version = gauge("weights_version", "Version of the published weights (0: none yet)")
        self.published_step = gauge("published_step", "Learner step the published weights were made at")
        self.next_refresh = gauge("next_refresh_step", "Learner step at which the weights are next refreshed")
        self.transitions = gauge("transitions_reported", "Transitions covered by the accepted reports (run total)")
        self.actors_seen = gauge("actors_seen", "Distinct actor ids that sent an accepted report")
        self.phase = gauge("phase", "1 for the phase of the published weights, 0 for the others", ("phase",))
        self._phase_children = {p: self.phase.labels(phase=p) for p in PHASES}

        self.accepted = counter("reports_accepted", "Reports applied to the moving averages")
        self.duplicate = counter("reports_duplicate",
                                 "Reports ignored because their (actor_id, seq) was already seen")
        self.missing = counter("reports_missing",
                               "Sequence numbers skipped by an actor (reports lost before the service)")
        self.rejected = counter("reports_rejected", "Reports refused and never applied", ("reason",))
        self._rejected_children = {reason: self.rejected.labels(reason=reason) for reason in REJECT_REASONS}
        self.report_seconds = counter("report_seconds", "Service time spent handling reports")

        self._phase = None  # last phase written, so that step() sets the labels only on a change
        self._server = None
        self._thread = None
        self._address: tuple[str, int] | None = None

    # ------------------------------------------------------------- updates
    def update_from(self, balancer: Any, actors_seen: int | None = None) -> None:
        """Set every gauge from a :class:`~balancer.core.RewardBalancer` (anything
        with its ``ma_task``, ``ma_style``, ``computed``, ``published``,
        ``next_refresh`` and ``transitions_reported`` attributes)."""
        self.update_moving_averages(balancer)
        w = balancer.published
        self.weight_task.set(w.task)
        self.weight_style.set(w.style)
        self.scheduled_task.set(w.scheduled_task)
        self.scheduled_style.set(w.scheduled_style)
        self.version.set(w.version)
        self.published_step.set(w.step)
        self.next_refresh.set(balancer.next_refresh)
        if actors_seen is not None:
            self.actors_seen.set(actors_seen)
        if w.phase != self._phase:
            for phase, child in self._phase_children.items():
                child.set(1.0 if phase == w.phase else 0.0)
            self._phase = w.phase

    def update_moving_averages(self, balancer: Any) -> None:
        """The part of :meth:`update_from` that a report can change (MAs, computed weights)."""
        self.ma_task.set(balancer.ma_task)
        self.ma_style.set(balancer.ma_style)
        task, style = balancer.computed
        self.computed_task.set(task)
        self.computed_style.set(style)
        self.transitions.set(balancer.transitions_reported)

    def count_accepted(self) -> None:
        self.accepted.inc()

    def count_duplicate(self) -> None:
        self.duplicate.inc()

    def count_missing(self, n: int) -> None:
        if n > 0:
            self.missing.inc(n)

    def count_rejected(self, reason: str) -> None:
        child = self._rejected_children.get(reason)
        if child is None:  # an unknown reason is still counted, never dropped
            child = self._rejected_children[reason] = self.rejected.labels(reason=reason)
        child.inc()

    def add_report_seconds(self, seconds: float) -> None:
        self.report_seconds.inc(seconds)

    # ------------------------------------------------------------- serving
    def serve(self, host: str = "127.0.0.1", port: int = 0) -> int:
        """Serve ``/metrics`` over HTTP on ``host:port`` in a daemon thread; returns
        the port actually bound (``port=0`` picks a free one). Raises OSError if
        the port is taken, RuntimeError if already serving."""
        if self._server is not None:
            raise RuntimeError(f"metrics already served on {self._address[0]}:{self._address[1]}")
        server, thread = start_http_server(int(port), addr=host, registry=self.registry)
        self._server, self._thread = server, thread
        self._address = (host, int(server.server_port))
        return self._address[1]

    @property
    def address(self) -> tuple[str, int] | None:
        """``(host, port)`` being served, or None."""
        return self._address

    def close(self) -> None:
        """Stop serving (no-op if not serving)."""
        if self._server is not None:
            self._server.shutdown()
            self._server.server_close()
            self._server = self._thread = self._address = None

    def text(self) -> str:
        """The exposition text a scrape would get."""
        return generate_latest(self.registry).decode()


__all__ = ["BalancerMetrics", "REJECT_REASONS", "PREFIX"]
