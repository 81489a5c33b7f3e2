"""The learner's training metrics: one JSON line per step in ``metrics.jsonl``, the same as TensorBoard
scalars where asked, and, on request, a Prometheus endpoint on 127.0.0.1 with the learner's figures and
each rollout actor's (label ``actor``)."""
from __future__ import annotations

import json
import math
import statistics
from pathlib import Path
from typing import Any, Iterable, NamedTuple

from prometheus_client import CollectorRegistry, Counter, Gauge, start_http_server

from balancer.core import PHASES

LEARNER_PREFIX = "phased_amp_learner"
ACTOR_PREFIX = "phased_amp_actor"


class Exported(NamedTuple):
    """One ``metrics.jsonl`` key and the Prometheus metric it is exported as (``{prefix}_{name}``)."""

    key: str
    name: str
    help: str


#: Record keys exported as gauges (the value of the latest step).
GAUGES = (
    Exported("step", "step", "Learner step of the latest update (0-based)"),
    Exported("w_task", "w_task", "Task reward weight the step was trained with"),
    Exported("w_style", "w_style", "Style reward weight the step was trained with"),
    Exported("w_task_scheduled", "w_task_scheduled", "Task weight the balancer's schedule computed (applied "
             "unless it only observes)"),
    Exported("w_style_scheduled", "w_style_scheduled", "Style weight the balancer's schedule computed (applied "
             "unless it only observes)"),
    Exported("weights_version", "weights_version", "Version of the balancer weights the step used"),
    Exported("ma_task", "ma_task", "Balancer's moving average of |r_task| after the step's reports"),
    Exported("ma_style", "ma_style", "Balancer's moving average of |r_style| after the step's reports"),
    Exported("progress", "progress_ratio", "Share of the configured iterations done (0..1)"),
    Exported("task_reward_mean", "task_reward_mean", "Mean task reward of the step's batch"),
    Exported("style_reward_mean", "style_reward_mean", "Mean style reward of the step's batch"),
    Exported("total_reward_mean", "total_reward_mean", "Mean weighted total reward of the step's batch"),
    Exported("episode_length_mean", "episode_length_mean", "Mean length (control steps) of the episodes that ended"),
    Exported("fall_rate", "fall_ratio", "Share of the episodes that ended by a fall"),
    Exported("env_steps_per_s", "env_steps_per_second", "Env steps per second of the step (sampling and update)"),
    Exported("iteration_seconds", "iteration_seconds", "Wall time of the learner step"),
    Exported("sample_seconds", "sample_seconds", "Slowest actor's sampling time in the step"),
    Exported("learner_seconds", "learner_seconds", "Time of the learner update"),
    Exported("policy_lag", "policy_lag", "Policy versions between the batch's policy and the updated one"),
    Exported("policy_loss", "policy_loss", "PPO surrogate loss"),
    Exported("value_loss", "value_loss", "Value function loss"),
    Exported("approx_kl", "approx_kl", "Approximate KL divergence of the PPO update"),
    Exported("clip_fraction", "clip_fraction", "Share of samples whose ratio was clipped"),
    Exported("ppo_epochs_run", "ppo_epochs_run", "PPO epochs run before early stopping"),
    Exported("explained_variance", "explained_variance", "Explained variance of the value function"),
    Exported("action_std", "action_std", "Policy action standard deviation"),
    Exported("policy_entropy", "policy_entropy", "Policy entropy"),
    Exported("action_mean_abs", "action_mean_abs", "Mean |action mean| of the policy"),
    Exported("disc_loss", "disc_loss", "Discriminator loss"),
    Exported("disc_agent_acc", "disc_agent_accuracy", "Discriminator accuracy on agent samples"),
    Exported("disc_demo_acc", "disc_demo_accuracy", "Discriminator accuracy on demonstration samples"),
    Exported("disc_agent_logit", "disc_agent_logit", "Mean discriminator logit on agent samples"),
    Exported("disc_demo_logit", "disc_demo_logit", "Mean discriminator logit on demonstration samples"),
    Exported("grad_penalty", "grad_penalty", "Discriminator gradient penalty"),
    Exported("style_reward_zero_share", "style_reward_zero_ratio", "Share of transitions with zero style reward"),
)
#: The memory figures (MB; VmRSS and VmHWM) that a record carries every ``run.memory_every`` steps and at
#: the first and last step of a training process (learner.app.trainer): the learner's process (the
#: ``phased-amp train`` driver, or the Ray task a cluster placement runs it in), the rollout actors' (the
#: largest; ``*_each``: a list by actor index) and the balancer service's.
MEMORY_KEYS = ("learner_rss_mb", "learner_peak_rss_mb", "actor_rss_mb", "actor_peak_rss_mb",
               "actor_rss_mb_each", "actor_peak_rss_mb_each", "balancer_rss_mb", "balancer_peak_rss_mb")
#: Record keys holding a run total (they survive a resume), exported as counters.
RUN_TOTALS = (
    Exported("env_steps", "env_steps", "Env steps trained on"),
    Exported("balancer_restarts", "balancer_restarts", "Restarts of the balancer service"),
    Exported("actor_restarts", "actor_restarts", "Restarts of rollout actors"),
)
#: Record keys holding a count of the step, exported as counters.
STEP_COUNTS = (
    Exported("episodes", "episodes", "Episodes that ended"),
)


class ActorMetrics:
    """Each rollout actor's figures, from the batches it returns, on the learner's registry."""

    def __init__(self, registry: CollectorRegistry):
        def gauge(name: str, doc: str) -> Gauge:
            return Gauge(f"{ACTOR_PREFIX}_{name}", doc, ["actor"], registry=registry)

        def counter(name: str, doc: str) -> Counter:
            return Counter(f"{ACTOR_PREFIX}_{name}", doc, ["actor"], registry=registry)

        self.env_steps = counter("env_steps", "Env steps the actor sampled")
        self.episodes = counter("episodes", "Episodes that ended in the actor's envs")
        self.episode_steps = counter("episode_steps", "Control steps of the episodes that ended")
        self.falls = counter("falls", "Episodes that ended by a fall")
        self.restarts = counter("restarts", "Times the actor was recreated")
        self.rate = gauge("env_steps_per_second", "Env steps per second of the actor's last batch")
        self.sample_seconds = gauge("sample_seconds", "Sampling time of the actor's last batch")
        self.episode_length = gauge("episode_length_mean",
                                    "Mean length (control steps) of the episodes that ended in the last batch")
        self._known: set[str] = set()

    def _introduce(self, actor: str) -> None:
        """Export every counter of a new actor from 0, so that rates and increases see its first batch."""
        if actor not in self._known:
            for counter in (self.env_steps, self.episodes, self.episode_steps, self.falls, self.restarts):
                counter.labels(actor=actor)
            self._known.add(actor)

    def observe(self, batch: dict[str, Any]) -> None:
        """One decoded trajectory batch (``actor_id``, ``task_rewards``, ``episodes``, ``sample_seconds``)."""
        actor = str(batch["actor_id"])
        self._introduce(actor)
        steps = int(batch["task_rewards"].size)
        seconds = float(batch["sample_seconds"])
        episodes = batch["episodes"]
        self.env_steps.labels(actor=actor).inc(steps)
        self.episodes.labels(actor=actor).inc(episodes["episodes"])
        self.episode_steps.labels(actor=actor).inc(episodes["length_sum"])
        self.falls.labels(actor=actor).inc(episodes["falls"])
        self.sample_seconds.labels(actor=actor).set(seconds)
        if seconds > 0:
            self.rate.labels(actor=actor).set(steps / seconds)
        if episodes["episodes"] > 0:
            self.episode_length.labels(actor=actor).set(episodes["length_sum"] / episodes["episodes"])

    def restarted(self, actor: str) -> None:
        self._introduce(actor)
        self.restarts.labels(actor=actor).inc()


class RunMetrics:
    def __init__(self, path: Path, metrics_host: str = "127.0.0.1", metrics_port: int | None = None,
                 tensorboard_dir: Path | None = None, first_step: int = 0):
        self.path = Path(path)
        self.registry = CollectorRegistry()
        self._gauges = {m.key: Gauge(f"{LEARNER_PREFIX}_{m.name}", m.help, registry=self.registry)
                        for m in GAUGES}
        self._run_totals = {m.key: Counter(f"{LEARNER_PREFIX}_{m.name}", m.help, registry=self.registry)
                            for m in RUN_TOTALS}
        self._last_totals = {m.key: 0.0 for m in RUN_TOTALS}
        self._step_counts = {m.key: Counter(f"{LEARNER_PREFIX}_{m.name}", m.help, registry=self.registry)
                             for m in STEP_COUNTS}
        self._phase = Gauge(f"{LEARNER_PREFIX}_phase", "1 for the balancer phase of the current step",
                            ["phase"], registry=self.registry)
        self._memory = {kind: Gauge(f"phased_amp_{kind}resident_memory_bytes", f"{doc} of the process (label "
                                    f"process: learner, balancer, actor-i) when last recorded", ["process"],
                                    registry=self.registry)
                        for kind, doc in (("", "Resident memory"), ("peak_", "Peak resident memory"))}
        self.actors = ActorMetrics(self.registry)
        self.address = ""
        self._server = None
        if metrics_port is not None:
            server, _thread = start_http_server(metrics_port, addr=metrics_host, registry=self.registry)
            self._server = server
            self.address = f"{metrics_host}:{server.server_port}"
        self._file = open(self.path, "a", buffering=1)  # only once the port is ours: a failure writes nothing
        self._tensorboard = None
        if tensorboard_dir is not None:
            from learner.app.tensorboard_log import TensorBoardLog

            try:
                self._tensorboard = TensorBoardLog(tensorboard_dir, first_step)
            except Exception:  # the port and the file are given back before the error is told
                self.close()
                raise

    def log(self, record: dict[str, Any], batches: Iterable[dict[str, Any]] = ()) -> None:
        """Write one step's record; export it and the step's decoded trajectory batches (per actor)."""
        clean = {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in record.items()}
        self._file.write(json.dumps(clean, sort_keys=True) + "\n")
        if self._tensorboard is not None:
            self._tensorboard.write(clean)
        for key, gauge in self._gauges.items():
            value = finite_number(record.get(key))
            if value is not None:
                gauge.set(value)
        for key, counter in self._run_totals.items():
            value = finite_number(record.get(key))
            if value is not None and value > self._last_totals[key]:
                counter.inc(value - self._last_totals[key])  # a resumed run's first step adds the saved total
                self._last_totals[key] = value
        for key, counter in self._step_counts.items():
            value = finite_number(record.get(key))
            if value is not None and value > 0:
                counter.inc(value)
        phase = record.get("phase")
        if isinstance(phase, str):
            for p in PHASES:
                self._phase.labels(phase=p).set(1.0 if p == phase else 0.0)
        for batch in batches:
            self.actors.observe(batch)
        if "learner_rss_mb" in record:
            self._export_memory(record)

    def _export_memory(self, record: dict[str, Any]) -> None:
        figures = {"learner": (record.get("learner_rss_mb"), record.get("learner_peak_rss_mb")),
                   "balancer": (record.get("balancer_rss_mb"), record.get("balancer_peak_rss_mb"))}
        each = zip(record.get("actor_rss_mb_each") or (), record.get("actor_peak_rss_mb_each") or ())
        figures.update((f"actor-{i}", pair) for i, pair in enumerate(each))
        for process, pair in figures.items():
            for gauge, mb in zip(self._memory.values(), pair):
                value = finite_number(mb)
                if value is not None:
                    gauge.labels(process=process).set(value * 2**20)

    def actor_restarted(self, actor_id: str) -> None:
        """Count one recreation of the rollout actor ``actor_id`` (``phased_amp_actor_restarts_total``)."""
        self.actors.restarted(actor_id)

    def close(self) -> None:
        self._file.close()
        if self._tensorboard is not None:
            self._tensorboard.close()
            self._tensorboard = None
        if self._server is not None:
            self._server.shutdown()
            self._server.server_close()
            self._server = None


def finite_number(value: Any) -> float | None:
    """``value`` as a float where it is a finite int or float (not a bool); else None."""
    if isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value):
        return float(value)
    return None


def read_metrics(path: Path) -> list[dict[str, Any]]:
    """All records of a metrics.jsonl (a torn last line, from a crash, is skipped)."""
    records = []
    for line in Path(path).read_text().splitlines():
        try:
            records.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return records


#: A process "grew" when its resident memory at the end exceeds that at the report's first step by more than
#: this share (allocators and caches move it by a few per cent without a leak).
MEMORY_GROWTH_TOLERANCE = 0.05
#: With at least this many readings from the first step on, the start and the end are the medians of the
#: first and the last quarter of them: one reading taken beside a large allocation is not a climb.
MEMORY_MEDIAN_READINGS = 8


def memory_report(records: Iterable[dict[str, Any]], from_step: int = 100) -> dict[str, dict[str, Any]]:
    """Per process (``learner``, ``balancer``, ``actor-i``) of the records' memory figures (:data:`MEMORY_KEYS`):
    the peak resident memory of the run (the largest VmHWM recorded), the resident memory at the first record
    at or after ``from_step`` and at the last (``rss_mb_from``, ``rss_mb_end``; with
    :data:`MEMORY_MEDIAN_READINGS` or more readings, the medians of the first and last quarter of them,
    ``measured`` says which), their difference, and whether it ``grew`` (by more than
    :data:`MEMORY_GROWTH_TOLERANCE`). A resumed run's records span two processes: its peaks are the larger
    of both. ValueError if no record carries the figures."""
    points: dict[str, list[tuple[int, float | None, float | None]]] = {}
    for r in records:
        if "learner_rss_mb" not in r or finite_number(r.get("step")) is None:
            continue
        step = int(r["step"])
        figures = [("learner", r.get("learner_rss_mb"), r.get("learner_peak_rss_mb")),
                   ("balancer", r.get("balancer_rss_mb"), r.get("balancer_peak_rss_mb"))]
        each = zip(r.get("actor_rss_mb_each") or (), r.get("actor_peak_rss_mb_each") or ())
        figures += [(f"actor-{i}", rss, peak) for i, (rss, peak) in enumerate(each)]
        for process, rss, peak in figures:
            points.setdefault(process, []).append((step, finite_number(rss), finite_number(peak)))
    if not points:
        raise ValueError("no record carries memory figures (learner_rss_mb ...): the run was trained before "
                         "run.memory_every existed, or logged no step yet")
    report = {}
    for process, series in points.items():
        rss = [(step, value) for step, value, _ in series if value is not None]
        peaks = [value for _, _, value in series if value is not None]
        window = [(step, value) for step, value in rss if step >= from_step]
        start, end = (window[0], window[-1]) if window else (None, rss[-1] if rss else None)
        measured = "first and last reading"
        if len(window) >= MEMORY_MEDIAN_READINGS:
            quarter = len(window) // 4
            start = (start[0], statistics.median(v for _, v in window[:quarter]))
            end = (end[0], statistics.median(v for _, v in window[-quarter:]))
            measured = f"medians of the first and last {quarter} readings"
        growth = end[1] - start[1] if start is not None and end[0] > start[0] else None
        report[process] = {"peak_rss_mb": max(peaks) if peaks else None,
                           "from_step": start[0] if start else None, "rss_mb_from": start[1] if start else None,
                           "end_step": end[0] if end else None, "rss_mb_end": end[1] if end else None,
                           "rss_growth_mb": growth, "measured": measured,
                           "grew": None if growth is None else growth > MEMORY_GROWTH_TOLERANCE * start[1]}
    return report


def format_memory_report(report: dict[str, dict[str, Any]], from_step: int) -> str:
    """The table ``phased-amp diagnose --memory`` prints of a :func:`memory_report`."""
    def mb(value):
        return f"{value:10.1f}" if value is not None else f"{'-':>10}"

    lines = [f"{'process':<10} {'peak RSS':>10} {'RSS from':>10} {'RSS end':>10} {'change':>10}  (MB; from the "
             f"records at step >= {from_step}: the first to the last, or from {MEMORY_MEDIAN_READINGS} records "
             "on, the medians of the first and last quarter)"]
    grew, unmeasured = [], []
    for process, f in report.items():
        span = f"steps {f['from_step']}..{f['end_step']}" if f["rss_growth_mb"] is not None else "no span"
        change = f"{f['rss_growth_mb']:+10.1f}" if f["rss_growth_mb"] is not None else f"{'-':>10}"
        lines.append(f"{process:<10} {mb(f['peak_rss_mb'])} {mb(f['rss_mb_from'])} {mb(f['rss_mb_end'])} {change}"
                     f"  {span}")
        if f["grew"]:
            grew.append(process)
        elif f["grew"] is None:
            unmeasured.append(process)
    tolerance = f"{MEMORY_GROWTH_TOLERANCE:.0%}"
    if len(unmeasured) == len(report):
        lines.append(f"no two memory records at or after step {from_step}: growth not measured")
    else:
        lines.append(f"grew by more than {tolerance}: {', '.join(grew)}" if grew else
                     f"no process grew by more than {tolerance}")
        if unmeasured:
            lines.append(f"not measured (no two records at or after step {from_step}): {', '.join(unmeasured)}")
    return "\n".join(lines)
