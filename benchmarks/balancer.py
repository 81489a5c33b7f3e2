"""Cost of the balancer service on the rollout path (reports, refreshes), measured with real Ray actors."""
from __future__ import annotations

import statistics
import time
import uuid

import ray

from actors.ray_setup import start_ray
from balancer.config import BalancerConfig
from balancer.service import get_balancer, start_balancer
from protocol.messages import RewardReport, decode_weights, encode_report

TARGET_REPORT_FRACTION = 0.01
BATCH_TRANSITIONS = 2048
ENV_STEPS_PER_S = 5000.0


@ray.remote(num_cpus=0)
class _Reporter:
    """A stand-in rollout actor: sends reports in a loop and receives weight broadcasts."""

    def __init__(self, balancer_name: str, namespace: str | None, actor_id: str) -> None:
        self.balancer = get_balancer(balancer_name, namespace)
        self.actor_id = actor_id
        self.seq = 0
        self.version = -1

    def _message(self) -> bytes:
        self.seq += 1
        k = self.seq % 7
        return encode_report(RewardReport(self.actor_id, self.seq, 0.1 + 0.01 * k, 0.2 - 0.01 * k,
                                          BATCH_TRANSITIONS, max(self.version, 0)))

    def ready(self) -> bool:
        return True

    def run_sync(self, seconds: float) -> dict:
        """Send one report at a time, awaiting each reply."""
        n = bad = 0
        encode_s = roundtrip_s = 0.0
        start = time.perf_counter()
        while True:
            t0 = time.perf_counter()
            msg = self._message()
            t1 = time.perf_counter()
            reply = ray.get(self.balancer.report.remote(msg)).outcome
            t2 = time.perf_counter()
            encode_s += t1 - t0
            roundtrip_s += t2 - t1
            n += 1
            bad += reply != "accepted"
            if t2 - start >= seconds:
                return {"n": n, "bad": bad, "elapsed": t2 - start, "encode_s": encode_s,
                        "roundtrip_s": roundtrip_s}

    def run_pipelined(self, seconds: float, in_flight: int) -> dict:
        """Keep up to ``in_flight`` reports outstanding (fire-and-forget, bounded)."""
        n = bad = 0
        submit_s = 0.0
        pending: list = []
        start = time.perf_counter()
        while time.perf_counter() - start < seconds:
            if len(pending) >= in_flight:
                done, pending = ray.wait(pending, num_returns=1)
                bad += sum(r.outcome != "accepted" for r in ray.get(done))
            msg = self._message()
            t0 = time.perf_counter()
            pending.append(self.balancer.report.remote(msg))
            submit_s += time.perf_counter() - t0
            n += 1
        bad += sum(r.outcome != "accepted" for r in ray.get(pending))
        return {"n": n, "bad": bad, "elapsed": time.perf_counter() - start, "submit_s": submit_s}

    def receive(self, data: bytes) -> tuple[int, float]:
        """Decode a weights broadcast; returns (version, perf_counter when held)."""
        self.version = decode_weights(data).version
        return self.version, time.perf_counter()


def run_benchmark(seconds: float = 2.0, batch_transitions: int = BATCH_TRANSITIONS,
                  env_steps_per_s: float = ENV_STEPS_PER_S, refreshes: int = 50,
                  in_flight: int = 8) -> dict[str, float]:
    """Time the report and refresh paths for ``seconds`` each.

    Set-up: the service actor plus two small reporter actors (stand-ins for rollout
    actors) on one node. Ray is started with ``num_cpus=2`` if it is not running
    already, and shut down afterwards only in that case. Figures (flat floats):

    - ``balancer_reports_per_s``: reports accepted by the service per second from
      the 2 actors together, each keeping ``in_flight`` reports outstanding
      (msgpack decode, dedupe, EMA and metrics included);
      ``balancer_reports_per_s_sync``: the same with each actor awaiting every reply.
    - ``balancer_report_cost_ms``: service-side time per report, inside
      ``BalancerService.report`` (without Ray's own per-task overhead);
      ``balancer_report_roundtrip_ms``: actor-side round trip per awaited report;
      ``balancer_report_encode_ms``: actor-side encode; ``balancer_report_submit_ms``:
      actor-side cost of a fire-and-forget ``report.remote`` (what the rollout
      actor pays, since it does not wait for the reply).
    - ``balancer_refresh_to_last_actor_ms`` (median over ``refreshes``; ``_p90`` too):
      from the learner calling ``step`` at a refresh step until the last of the 2
      actors has decoded the new version from one ``ray.put`` object: ``step`` ->
      encoded weights -> ``ray.put`` once -> each actor's ``receive(ref)`` (the ref
      is a top-level argument, resolved by Ray as for ``RolloutWorker.sample``; in a
      run the version travels inside the learner's broadcast). The actors record ``time.perf_counter()``
      (CLOCK_MONOTONIC, shared by the processes of one Linux host). The actors are
      idle here; in a run the broadcast also waits for an actor's current batch.
      ``balancer_step_roundtrip_ms``: the ``step`` call alone.
    - ``balancer_report_fraction_of_batch``: (encode + awaited round trip) / the
      time of the batch one report describes, ``batch_transitions /
      env_steps_per_s`` (defaults 2048 transitions at 5000 env steps/s = 0.41 s;
      for scale, a batch of 16 envs x 64 steps at ~5k steps/s is ~0.2 s, and the
      shipped ``RolloutWorker`` default of 16 x 32 is ~0.1 s). Target: < 1 %
      (``TARGET_REPORT_FRACTION``). ``balancer_report_fraction_of_batch_async``:
      the same with encode + fire-and-forget submit. ``balancer_batch_ms`` is the
      batch time used.
    - ``balancer_reports_not_accepted``: replies other than "accepted" (must be 0).
    """
    started = start_ray()
    name = f"phased-amp-balancer-bench-{uuid.uuid4().hex[:8]}"
    namespace = ray.get_runtime_context().namespace
    config = BalancerConfig(schedule="ema", update_interval=10, total_steps=10 * (refreshes + 2))
    handle = start_balancer(config, name=name, namespace=namespace)
    actors = [_Reporter.remote(name, namespace, f"bench-{i}") for i in range(2)]
    try:
        ray.get([a.ready.remote() for a in actors])
        ray.get([a.run_sync.remote(0.2) for a in actors])  # warm-up

        sync = ray.get([a.run_sync.remote(seconds) for a in actors])
        before = ray.get(handle.stats.remote())
        piped = ray.get([a.run_pipelined.remote(seconds, in_flight) for a in actors])
        after = ray.get(handle.stats.remote())

        # refresh -> last actor holds the new version, via step + one ray.put + receive(ref)
        delays, step_rts = [], []
        for k in range(refreshes + 1):
            t0 = time.perf_counter()
            data = ray.get(handle.step.remote(k * config.update_interval))
            t1 = time.perf_counter()
            ref = ray.put(data)
            held = ray.get([a.receive.remote(ref) for a in actors])
            if {v for v, _ in held} != {k + 1}:
                raise RuntimeError(f"refresh {k}: actors hold versions {held}, expected {k + 1}")
            if k > 0:  # the first one is a warm-up
                delays.append(max(t for _, t in held) - t0)
                step_rts.append(t1 - t0)
    finally:
        for a in actors:
            ray.kill(a, no_restart=True)
        ray.kill(handle, no_restart=True)
        if started:
            ray.shutdown()

    n_sync = sum(r["n"] for r in sync)
    n_piped = sum(r["n"] for r in piped)
    handled = after["reports_handled"] - before["reports_handled"]
    service_ms = 1e3 * (after["report_seconds"] - before["report_seconds"]) / max(handled, 1)
    encode_ms = 1e3 * sum(r["encode_s"] for r in sync) / n_sync
    roundtrip_ms = 1e3 * sum(r["roundtrip_s"] for r in sync) / n_sync
    submit_ms = 1e3 * sum(r["submit_s"] for r in piped) / n_piped
    batch_ms = 1e3 * batch_transitions / env_steps_per_s
    delays.sort()
    return {
        "balancer_reports_per_s": float(n_piped / max(r["elapsed"] for r in piped)),
        "balancer_reports_per_s_sync": float(n_sync / max(r["elapsed"] for r in sync)),
        "balancer_report_cost_ms": float(service_ms),
        "balancer_report_roundtrip_ms": float(roundtrip_ms),
        "balancer_report_encode_ms": float(encode_ms),
        "balancer_report_submit_ms": float(submit_ms),
        "balancer_refresh_to_last_actor_ms": float(1e3 * statistics.median(delays)),
        "balancer_refresh_to_last_actor_p90_ms": float(1e3 * delays[int(0.9 * (len(delays) - 1))]),
        "balancer_step_roundtrip_ms": float(1e3 * statistics.median(step_rts)),
        "balancer_batch_ms": float(batch_ms),
        "balancer_report_fraction_of_batch": float((encode_ms + roundtrip_ms) / batch_ms),
        "balancer_report_fraction_of_batch_async": float((encode_ms + submit_ms) / batch_ms),
        "balancer_target_report_fraction": TARGET_REPORT_FRACTION,
        "balancer_reports_not_accepted": float(sum(r["bad"] for r in sync + piped)),
    }


__all__ = ["run_benchmark", "TARGET_REPORT_FRACTION"]
