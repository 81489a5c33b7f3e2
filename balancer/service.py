"""The reward balancer service: :class:`BalancerService` (a plain class, testable without Ray) and the
named Ray actor made of it (:func:`start_balancer`, :func:`get_balancer`)."""
from __future__ import annotations

import logging
import time
from collections.abc import Mapping
from typing import Any

import ray
from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

from protocol.messages import REWARD_REPORT_SCHEMA, decode_report, encode_weights
from protocol.records import ReportAck, RewardReport
from protocol.wire import DecodeLimits, WireError, WireLimitError, unpack

from .config import INT_LIMIT, BalancerConfig, BalancerError, BalancerLimitError
from .core import RewardBalancer
from .metrics import REJECT_REASONS, BalancerMetrics

logger = logging.getLogger(__name__)

DEFAULT_NAME = "phased-amp-balancer"
SERVICE_STATE_FORMAT = 1
_STATE_KEYS = frozenset({"format", "balancer", "seen", "counters"})
_COUNTER_KEYS = frozenset({"duplicate", "missing", "rejected"})
_LOG_FIRST = 10  # log the first N refusals of each reason, then every _LOG_EVERY-th
_LOG_EVERY = 1000
_LOG_EXCERPT = 200  # characters of caller-supplied text (an id, an error's text) in one log line


def _as_config(config: BalancerConfig | Mapping[str, Any] | None) -> BalancerConfig:
    if config is None:
        return BalancerConfig()
    if isinstance(config, BalancerConfig):
        return config
    if isinstance(config, Mapping):
        return BalancerConfig.from_dict(config)
    raise BalancerError(f"config must be a BalancerConfig or a dict, got {type(config).__name__}")


def _count(name: str, value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= INT_LIMIT:
        raise BalancerError(f"invalid service state: {name} must be an int in [0, 2**53 - 1], "
                            f"got {_excerpt(repr(value))}")
    return int(value)


def _excerpt(text: str) -> str:
    """``text`` cut to _LOG_EXCERPT characters, saying how long it was."""
    if len(text) <= _LOG_EXCERPT:
        return text
    return f"{text[:_LOG_EXCERPT]}... ({len(text)} characters)"


def _quote(text: str) -> str:
    """``repr(text)``, of at most its first _LOG_EXCERPT characters (saying how long it was)."""
    if len(text) <= _LOG_EXCERPT:
        return repr(text)
    return f"{text[:_LOG_EXCERPT]!r}... ({len(text)} characters)"


def _decode_limits(cfg: BalancerConfig) -> DecodeLimits:
    """What a reward_report may hold: strs up to the longest actor_id (in UTF-8: 4 bytes a character at
    most; the field names are shorter than 32) and no long array or map (it has two maps, of 3 and 6)."""
    longest = max(4 * cfg.max_actor_id_chars, 32)
    return DecodeLimits(max_bytes=cfg.max_message_bytes, max_str_len=longest, max_bin_len=longest,
                        max_array_len=16, max_map_len=16)


def _limit_text(exc: WireLimitError, cfg: BalancerConfig) -> str:
    if exc.limit == "max_bytes":
        return f"{exc} (BalancerConfig.max_message_bytes)"
    if exc.limit in ("max_str_len", "max_bin_len"):
        return f"{exc}: an actor_id has at most BalancerConfig.max_actor_id_chars={cfg.max_actor_id_chars} characters"
    return f"{exc}: a reward_report has no long arrays or maps"


def _classify_wire_error(data: Any, limits: DecodeLimits) -> str:
    """Reason of a report that failed to decode (only run on the error path)."""
    try:
        msg = unpack(data, limits)
    except WireLimitError:
        return "limit"
    except WireError:
        return "decode"
    if not isinstance(msg, dict) or set(msg) != {"schema", "kind", "body"}:
        return "decode"
    if msg["kind"] != REWARD_REPORT_SCHEMA.kind:
        return "kind"
    return "schema"


class BalancerService:
    """A :class:`~balancer.core.RewardBalancer` fed with encoded ``RewardReport`` messages, with
    duplicate detection, rejection accounting, Prometheus metrics (:mod:`balancer.metrics`) and
    save/restore. Not thread-safe: as a Ray actor it runs one call at a time.

    Reports (``report``) never raise: each returns a :class:`~protocol.records.ReportAck` whose
    ``outcome`` is "accepted", "duplicate" or "rejected:<reason>" (reasons in
    :data:`balancer.metrics.REJECT_REASONS`); refusals are logged (rate-limited) and counted, and are
    never applied. One bad report therefore cannot crash an actor's sample loop.

    Duplicates: per-actor sequence numbers must be strictly increasing. The service keeps the highest
    ``seq`` accepted from each ``actor_id``; a report at or below it is a duplicate (a retry, or a
    resend after a restart) and is ignored. Ray runs the tasks one caller submits to an actor in
    submission order, so an in-order stream is never misread as duplicates. Skipped numbers are
    counted as ``missing``; a seq more than ``max_seq_jump`` past the highest (0 for a new id) is
    refused, so one bad seq cannot make an actor's later reports duplicates (for more than
    ``max_seq_jump`` of them). An actor that restarts must keep numbering where it stopped (its saved
    ``seq``, or the last one its reports carried) or use a new ``actor_id``; one that starts over at 1
    under its old id sends duplicates until it passes its old highest seq.

    Limits (the ``LIMIT_FIELDS`` of the config): everything a report carries is checked against them
    before anything is changed, and a report over one is rejected as "limit" with a line naming the
    field and the limit. The message size first, before it is unpacked, then msgpack's own length
    limits while it is, so an oversized id is refused before it is copied. The state is bounded:
    at most ``max_actors`` ids of at most ``max_actor_id_chars`` characters; its ints stay below
    2**53, its moving averages at or below ``max_magnitude`` (so one finite but huge report cannot
    hold the weights for long). Logged refusals quote at most a few hundred characters of what the
    caller sent.

    Restarts: ``state_dict()`` holds the core state, the highest seq per actor and the counters;
    ``start_balancer(..., state=...)`` starts from one. The actor is created with ``max_restarts=0``
    by default on purpose: Ray would restart it with its *creation* arguments, silently rolling the
    moving averages, weights version and seen sequence numbers back to the state it was first given.
    Whoever holds the state (the learner's :class:`balancer.client.BalancerClient`) recreates it.

    config:          a BalancerConfig, or its ``to_dict()``.
    metrics_host/port: serve ``/metrics`` there (port 0: any free port); port
                     None (default): do not serve (metrics are still kept, see
                     ``metrics_text()``). A port that cannot be bound is an error.
    state:           a ``state_dict()`` to start from (checkpoint resume).
    max_version_lag: if set, reports collected under weights more than this
                     many versions older than the published ones are rejected
                     as "stale". Default None: every version is accepted (the
                     reports are raw magnitudes, which do not depend on the
                     weights). Reports from a *newer* version than published
                     (possible right after a restore) are always accepted.
    """

    def __init__(self, config: BalancerConfig | Mapping[str, Any] | None = None,
                 metrics_host: str = "127.0.0.1", metrics_port: int | None = None,
                 state: Mapping[str, Any] | None = None, max_version_lag: int | None = None) -> None:
        self._config = _as_config(config)
        if max_version_lag is not None and (isinstance(max_version_lag, bool)
                                            or not isinstance(max_version_lag, int) or max_version_lag < 0):
            raise BalancerError(f"max_version_lag must be None or an int >= 0, got {max_version_lag!r}")
        self._max_lag = max_version_lag
        self._core = RewardBalancer(self._config)
        self._limits = _decode_limits(self._config)
        self._seen: dict[str, int] = {}
        self._duplicate = 0
        self._missing = 0
        self._rejected: dict[str, int] = dict.fromkeys(REJECT_REASONS, 0)
        # since this process started (not saved):
        self._handled = 0
        self._report_seconds = 0.0
        self._encoded: tuple[int, bytes] | None = None  # (version, encoded published weights)
        self.metrics = BalancerMetrics()
        if state is not None:
            self.load_state_dict(state)
        self.metrics.update_from(self._core, actors_seen=0 if state is None else len(self._seen))
        self._metrics_host = metrics_host
        if metrics_port is not None:
            self.metrics.serve(metrics_host, metrics_port)
            logger.info("balancer metrics on %s", self.metrics_address())

    # ----------------------------------------------------------------- reports
    def report(self, message: bytes) -> ReportAck:
        """Apply one encoded ``RewardReport``; never raises. The ack's outcome is "accepted",
        "duplicate" or "rejected:<reason>", its moving averages those right after this report."""
        start = time.perf_counter()
        try:
            outcome = self._report(message)
        except Exception as exc:  # a bug here must not reach (and crash) the reporting actor
            outcome = self._reject("internal", exc, None)
            logger.exception("balancer: internal error while handling a report")
        elapsed = time.perf_counter() - start
        self._handled += 1
        self._report_seconds += elapsed
        self.metrics.add_report_seconds(elapsed)
        core = self._core
        return ReportAck(outcome, core.ma_task, core.ma_style, core.reports_accepted)

    def _report(self, message: Any) -> str:
        """Every check comes before the first change (``RewardBalancer.report`` checks the values before
        it applies them), so a refused report changes nothing but the refusal counters."""
        cfg = self._config
        try:
            r = decode_report(message, limits=self._limits)
        except WireLimitError as exc:
            return self._reject("limit", _limit_text(exc, cfg), None)
        except WireError as exc:
            return self._reject(_classify_wire_error(message, self._limits), exc, None)
        refused = self._check_fields(r)
        if refused is not None:
            return self._reject(*refused, r)
        highest = self._seen.get(r.actor_id)
        if highest is not None and r.seq <= highest:
            self._duplicate += 1
            self.metrics.count_duplicate()
            if logger.isEnabledFor(logging.DEBUG):
                logger.debug("balancer: duplicate report %r seq %d (highest seen %d)",
                             r.actor_id, r.seq, highest)
            return "duplicate"
        jump = r.seq - (highest or 0)
        if jump > cfg.max_seq_jump:
            return self._reject("limit", f"seq {r.seq} is {jump} past the highest seq {highest or 0} accepted "
                                         f"from this actor (BalancerConfig.max_seq_jump={cfg.max_seq_jump})", r)
        if highest is None and len(self._seen) >= cfg.max_actors:
            return self._reject("limit", f"a new actor_id, and {len(self._seen)} are kept already "
                                         f"(BalancerConfig.max_actors={cfg.max_actors})", r)
        lag = self._core.published.version - r.weights_version
        if self._max_lag is not None and lag > self._max_lag:
            return self._reject("stale", f"weights_version {r.weights_version} is {lag} versions behind "
                                         f"(max_version_lag {self._max_lag})", r)
        try:
            self._core.report(r.task, r.style, r.count)  # checks the values before it changes anything
        except BalancerLimitError as exc:
            return self._reject("limit", exc, r)
        except BalancerError as exc:
            return self._reject("value", exc, r)
        self._seen[r.actor_id] = r.seq
        if highest is None:
            self.metrics.actors_seen.set(len(self._seen))
        elif r.seq > highest + 1:
            self._missing += r.seq - highest - 1
            self.metrics.count_missing(r.seq - highest - 1)
        self.metrics.count_accepted()
        self.metrics.update_moving_averages(self._core)
        return "accepted"

    def _check_fields(self, r: RewardReport) -> tuple[str, str] | None:
        """``(reason, why)`` if the report's id, seq or weights_version is refused, else None."""
        cfg = self._config
        if not r.actor_id:
            return "value", "empty actor_id"
        if len(r.actor_id) > cfg.max_actor_id_chars:
            return "limit", (f"actor_id of {len(r.actor_id)} characters is over the limit "
                             f"BalancerConfig.max_actor_id_chars={cfg.max_actor_id_chars}")
        if r.seq < 0:
            return "value", f"seq {r.seq} < 0"
        if r.seq > cfg.max_seq:
            return "limit", f"seq {r.seq} is over the limit BalancerConfig.max_seq={cfg.max_seq}"
        if r.weights_version < 0:
            return "value", f"weights_version {r.weights_version} < 0"
        if r.weights_version > INT_LIMIT:
            return "limit", f"weights_version {r.weights_version} is over the limit of 2**53 - 1"
        return None

    def _reject(self, reason: str, why: Any, report: RewardReport | None) -> str:
        n = self._rejected.get(reason, 0) + 1
        self._rejected[reason] = n
        self.metrics.count_rejected(reason)
        if n <= _LOG_FIRST or n % _LOG_EVERY == 0:
            who = ""
            if report is not None:
                who = f" from {_quote(report.actor_id)} seq {report.seq}"
            logger.warning("balancer: rejected report%s (%s, %d so far): %s", who, reason, n, _excerpt(str(why)))
        return f"rejected:{reason}"

    # -------------------------------------------------------------------- steps
    def step(self, learner_step: int) -> bytes:
        """Move to learner step ``learner_step`` (refreshing the weights if due)
        and return the published weights, encoded (``protocol.messages.encode_weights``).
        Raises BalancerError for a bad or backwards step: that is a learner bug."""
        self._core.step(learner_step)
        self.metrics.update_from(self._core)
        return self.latest()

    def latest(self) -> bytes:
        """The last published weights, encoded, without stepping (version 0
        placeholder 0.5/0.5 before the first step)."""
        w = self._core.published
        if self._encoded is None or self._encoded[0] != w.version:
            self._encoded = (w.version, encode_weights(w))
        return self._encoded[1]

    # -------------------------------------------------------------------- reads
    @property
    def config(self) -> BalancerConfig:
        return self._config

    def stats(self) -> dict[str, Any]:
        """Current state and counters as plain data. ``reports_*`` and
        ``transitions_reported`` are run totals (restored with the state);
        ``reports_handled`` and ``report_seconds`` count since this process started."""
        core = self._core
        w = core.published
        task, style = core.computed
        return {
            "ma_task": core.ma_task,
            "ma_style": core.ma_style,
            "computed": {"task": task, "style": style},
            "published": {"task": w.task, "style": w.style, "version": w.version,
                          "phase": w.phase, "step": w.step, "scheduled_task": w.scheduled_task,
                          "scheduled_style": w.scheduled_style},
            "next_refresh": core.next_refresh,
            "reports_accepted": core.reports_accepted,
            "reports_duplicate": self._duplicate,
            "reports_missing": self._missing,
            "reports_rejected": dict(self._rejected),
            "transitions_reported": core.transitions_reported,
            "actors_seen": len(self._seen),
            "reports_handled": self._handled,
            "report_seconds": self._report_seconds,
        }

    def metrics_address(self) -> str:
        """``"host:port"`` of the ``/metrics`` endpoint, or "" if not serving.
        A wildcard host (0.0.0.0, ::) is given as this node's IP."""
        address = self.metrics.address
        if address is None:
            return ""
        host, port = address
        if host in ("", "0.0.0.0", "::"):
            host = ray.util.get_node_ip_address() if ray.is_initialized() else "127.0.0.1"
        return f"[{host}]:{port}" if ":" in host else f"{host}:{port}"

    def metrics_text(self) -> str:
        """What a scrape of ``/metrics`` returns (also when not serving)."""
        return self.metrics.text()

    def ping(self) -> bool:
        return True

    def close(self) -> None:
        """Stop serving metrics."""
        self.metrics.close()

    # ---------------------------------------------------------------- save/load
    def state_dict(self) -> dict[str, Any]:
        """Plain msgpack/JSON-able state: ``{"format", "balancer": core state,
        "seen": {actor_id: highest seq}, "counters": {"duplicate", "missing",
        "rejected": {reason: n}}}`` (accepted reports are in the core state)."""
        return {
            "format": SERVICE_STATE_FORMAT,
            "balancer": self._core.state_dict(),
            "seen": dict(self._seen),
            "counters": {"duplicate": self._duplicate, "missing": self._missing,
                         "rejected": dict(self._rejected)},
        }

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        """Restore a ``state_dict()``. Raises BalancerError and keeps the current
        state on a wrong key, type or value, or a state of another config."""
        if not isinstance(state, Mapping):
            raise BalancerError(f"service state must be a mapping, got {type(state).__name__}")
        if set(state) != _STATE_KEYS:
            raise BalancerError(f"service state keys wrong: missing {sorted(_STATE_KEYS - set(state))}, "
                                f"unexpected {sorted(str(k) for k in set(state) - _STATE_KEYS)}")
        if state["format"] != SERVICE_STATE_FORMAT or isinstance(state["format"], bool):
            raise BalancerError(f"service state format {state['format']!r} (expected {SERVICE_STATE_FORMAT})")
        seen_in = state["seen"]
        if not isinstance(seen_in, Mapping):
            raise BalancerError(f"invalid service state: seen must be a mapping, got {type(seen_in).__name__}")
        cfg = self._config
        if len(seen_in) > cfg.max_actors:
            raise BalancerError(f"invalid service state: {len(seen_in)} actors seen, over the limit "
                                f"BalancerConfig.max_actors={cfg.max_actors}")
        seen: dict[str, int] = {}
        for actor, seq in seen_in.items():
            if not isinstance(actor, str) or not actor:
                raise BalancerError(f"invalid service state: actor id {actor!r} is not a non-empty str")
            if len(actor) > cfg.max_actor_id_chars:
                raise BalancerError(f"invalid service state: actor id {_quote(actor)} is over the limit "
                                    f"BalancerConfig.max_actor_id_chars={cfg.max_actor_id_chars}")
            seen[actor] = _count(f"seen[{actor!r}]", seq)
            if seen[actor] > cfg.max_seq:
                raise BalancerError(f"invalid service state: seen[{actor!r}] is over the limit "
                                    f"BalancerConfig.max_seq={cfg.max_seq}")
        counters = state["counters"]
        if not isinstance(counters, Mapping) or set(counters) != _COUNTER_KEYS:
            raise BalancerError(f"invalid service state: counters must be a mapping with keys "
                                f"{sorted(_COUNTER_KEYS)}, got {counters!r}")
        duplicate = _count("counters['duplicate']", counters["duplicate"])
        missing = _count("counters['missing']", counters["missing"])
        if not isinstance(counters["rejected"], Mapping):
            raise BalancerError("invalid service state: counters['rejected'] must be a mapping")
        rejected = dict.fromkeys(REJECT_REASONS, 0)
        for reason, n in counters["rejected"].items():
            if not isinstance(reason, str):
                raise BalancerError(f"invalid service state: rejection reason {reason!r} is not a str")
            rejected[reason] = _count(f"counters['rejected'][{reason!r}]", n)
        core_state = state["balancer"]
        accepted = core_state.get("reports_accepted") if isinstance(core_state, Mapping) else None
        if isinstance(accepted, int) and accepted < len(seen):
            raise BalancerError(f"invalid service state: {len(seen)} actors seen but only "
                                f"{accepted} reports accepted")
        self._core.load_state_dict(core_state)  # validates everything else; atomic
        self._seen, self._duplicate, self._missing, self._rejected = seen, duplicate, missing, rejected
        self._encoded = None
        self.metrics.update_from(self._core, actors_seen=len(seen))


# ------------------------------------------------------------------- Ray actor
def start_balancer(config: BalancerConfig | Mapping[str, Any] | None = None, name: str = DEFAULT_NAME,
                   namespace: str | None = None, metrics_port: int | None = None,
                   state: Mapping[str, Any] | None = None, detached: bool = False, *,
                   metrics_host: str = "127.0.0.1", max_version_lag: int | None = None,
                   max_restarts: int = 0, wait: bool = True, beside_caller: bool = True):
    """Create the named balancer actor and return its handle. It reserves no CPU slot
    (``num_cpus=0``): it is mostly idle. With ``beside_caller`` (default) it is placed on the caller's
    node while that node is alive (soft node affinity): the learner's node, so that a lost worker node
    does not take it along and its metrics endpoint on ``metrics_host`` sits beside the learner's.

    The config and ``state`` are validated here first, so a bad one raises
    BalancerError in the caller. A live actor of the same name is an error
    (ValueError from Ray): there is one balancer per run. ``detached=True``
    makes it outlive the driver. ``max_restarts=0`` (default): see
    :class:`BalancerService`. ``wait`` (default True) returns only once the actor is up (its
    metrics port bound); a failure to start raises here.
    """
    cfg = _as_config(config)
    BalancerService(cfg, state=state, max_version_lag=max_version_lag)  # validate, without Ray or a port
    actor_cls = ray.remote(num_cpus=0, max_restarts=max_restarts)(BalancerService)
    placement = ({"scheduling_strategy": NodeAffinitySchedulingStrategy(
        node_id=ray.get_runtime_context().get_node_id(), soft=True)} if beside_caller else {})
    handle = actor_cls.options(name=name, namespace=namespace, get_if_exists=False,
                               lifetime="detached" if detached else None, **placement).remote(
        cfg.to_dict(), metrics_host=metrics_host, metrics_port=metrics_port, state=state,
        max_version_lag=max_version_lag)
    if wait:
        ray.get(handle.ping.remote())
    return handle


def get_balancer(name: str = DEFAULT_NAME, namespace: str | None = None):
    """The handle of the running balancer actor ``name`` (ValueError if there is none)."""
    return ray.get_actor(name, namespace=namespace)


__all__ = ["BalancerService", "start_balancer", "get_balancer", "DEFAULT_NAME", "SERVICE_STATE_FORMAT"]
