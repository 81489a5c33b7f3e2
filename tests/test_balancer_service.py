"""Balancer service: reports from real Ray actors, duplicates, rejected input, state round trips
across an actor kill, and the /metrics endpoint scraped by a real Prometheus."""
import math
import time
import uuid

import msgpack
import pytest
import ray
from conftest import prometheus_query

from balancer import BalancerConfig, BalancerError, Weights
from protocol.messages import RewardReport, decode_weights, encode_report, encode_weights
from balancer.client import BalancerClient
from balancer.service import BalancerService, get_balancer, start_balancer

approx = pytest.approx

# alpha 0.5 keeps the hand computations short; schedule "ema" publishes the computed weights.
CONFIG = BalancerConfig(schedule="ema", alpha=0.5, update_interval=10, total_steps=1000)


def report(actor_id, seq, task, style, count=512, version=0) -> bytes:
    return encode_report(RewardReport(actor_id, seq, task, style, count, version))


def raw_report(**fields) -> bytes:
    """A reward_report envelope packed by hand, bypassing the encoder's checks."""
    body = {"actor_id": "a", "seq": 1, "task": 0.1, "style": 0.1, "count": 1, "weights_version": 0}
    body.update(fields)
    return msgpack.packb({"schema": 1, "kind": "reward_report", "body": body}, use_bin_type=True)


def _reporter_class():
    """A Ray actor class standing in for a rollout actor: it looks the balancer up by name and
    sends encoded reports. Built in a function so that Ray ships the class by value (the workers
    cannot import this test module); it uses only importable modules."""

    class Reporter:
        def __init__(self, balancer_name: str, actor_id: str):
            from balancer.service import get_balancer

            self.balancer = get_balancer(balancer_name)
            self.actor_id = actor_id
            self.seq = 0

        def _send(self, seq, task, style):
            from protocol.messages import RewardReport, encode_report

            msg = encode_report(RewardReport(self.actor_id, seq, task, style, 512, 0))
            return ray.get(self.balancer.report.remote(msg)).outcome

        def send(self, magnitudes):
            replies = []
            for task, style in magnitudes:
                self.seq += 1
                replies.append(self._send(self.seq, task, style))
            return replies

        def resend(self, seq, task, style):
            return self._send(seq, task, style)

    return ray.remote(num_cpus=0)(Reporter)


Reporter = _reporter_class()


@pytest.fixture
def balancer(ray_local):
    """Start a uniquely named balancer actor; kill whatever is left of it at the end."""
    names = []

    def start(**kwargs):
        name = f"balancer-test-{uuid.uuid4().hex[:8]}"
        names.append(name)
        return name, start_balancer(CONFIG, name=name, **kwargs)

    yield start
    for name in names:
        try:
            ray.kill(get_balancer(name), no_restart=True)
        except ValueError:
            pass


def wait_gone(name, timeout=15.0):
    deadline = time.monotonic() + timeout
    while True:
        try:
            get_balancer(name)
        except ValueError:
            return
        if time.monotonic() > deadline:
            pytest.fail(f"actor {name} still registered {timeout}s after ray.kill")
        time.sleep(0.1)


# ---------------------------------------------------------------- real Ray actors
def test_reports_from_two_ray_actors_give_hand_computed_emas(balancer):
    name, handle = balancer()
    a, b = Reporter.remote(name, "actor-a"), Reporter.remote(name, "actor-b")
    # sequential (each send waits for its replies), so the order of the EMA updates is known
    assert ray.get(a.send.remote([(0.4, 0.2)])) == ["accepted"]
    assert ray.get(b.send.remote([(0.8, 0.6), (0.2, 0.0)])) == ["accepted", "accepted"]
    assert ray.get(a.send.remote([(1.0, 1.0)])) == ["accepted"]
    # first report sets the MA: (0.4, 0.2); then MA = 0.5 * MA + 0.5 * x:
    # (0.6, 0.4) -> (0.4, 0.2) -> (0.7, 0.6)
    stats = ray.get(handle.stats.remote())
    assert stats["ma_task"] == approx(0.7)
    assert stats["ma_style"] == approx(0.6)
    assert stats["reports_accepted"] == 4
    assert stats["actors_seen"] == 2
    assert stats["transitions_reported"] == 4 * 512
    # wt = 0.6 / 1.3, ws = 0.7 / 1.3 (inside the clip bounds)
    assert (stats["computed"]["task"], stats["computed"]["style"]) == approx((0.6 / 1.3, 0.7 / 1.3))
    w = decode_weights(ray.get(handle.step.remote(0)))
    assert (w.task, w.style, w.version, w.phase, w.step) == (approx(0.6 / 1.3), approx(0.7 / 1.3), 1, "adaptive", 0)
    assert decode_weights(ray.get(handle.latest.remote())) == w
    # between refreshes the published weights do not move, even with new reports
    assert ray.get(a.send.remote([(0.0, 1.0)])) == ["accepted"]
    assert decode_weights(ray.get(handle.step.remote(5))) == w
    assert decode_weights(ray.get(handle.step.remote(10))).version == 2


def test_duplicate_report_is_ignored_and_counted(balancer):
    name, handle = balancer()
    a = Reporter.remote(name, "actor-a")
    assert ray.get(a.send.remote([(0.4, 0.2), (0.8, 0.6)])) == ["accepted", "accepted"]
    before = ray.get(handle.stats.remote())
    assert ray.get(a.resend.remote(2, 0.8, 0.6)) == "duplicate"  # a retry of the last report
    assert ray.get(a.resend.remote(1, 5.0, 5.0)) == "duplicate"  # an older seq, other values
    after = ray.get(handle.stats.remote())
    assert (after["ma_task"], after["ma_style"]) == (before["ma_task"], before["ma_style"])
    assert (after["ma_task"], after["ma_style"]) == approx((0.6, 0.4))
    assert after["reports_accepted"] == before["reports_accepted"] == 2
    assert after["reports_duplicate"] == before["reports_duplicate"] + 2
    # the same seq from another actor is not a duplicate; a gap is counted as missing
    b = Reporter.remote(name, "actor-b")
    assert ray.get(b.resend.remote(2, 0.6, 0.4)) == "accepted"
    assert ray.get(a.resend.remote(5, 0.6, 0.4)) == "accepted"
    stats = ray.get(handle.stats.remote())
    assert stats["reports_accepted"] == 4 and stats["reports_missing"] == 2


MALFORMED = [
    (b"\xc1 not msgpack", "decode"),
    (b"", "decode"),
    (msgpack.packb([1, 2, 3]), "decode"),
    ("a str, not bytes", "decode"),
    (encode_weights(Weights(0.5, 0.5, 1, "adaptive", 0)), "kind"),
    (raw_report(task=float("nan")), "schema"),
    (raw_report(style=float("inf")), "schema"),
    (raw_report(count=1.5), "schema"),
    (raw_report(seq=True), "schema"),
    (raw_report(extra=1), "schema"),
    (report("a", 3, 0.1, -0.5), "value"),
    (report("a", 3, -0.1, 0.5), "value"),
    (report("a", 3, 0.1, 0.5, count=0), "value"),
    (report("", 3, 0.1, 0.5), "value"),
    (report("a", -1, 0.1, 0.5), "value"),
    (report("a" * 129, 3, 0.1, 0.5), "limit"),
    (raw_report(seq=2**64 - 1), "limit"),
    (raw_report(seq=3, count=2**64 - 1), "limit"),
    (b"\x00" * 5000, "limit"),
]


def test_malformed_reports_are_rejected_by_reason_and_never_applied(balancer):
    name, handle = balancer()
    assert ray.get(handle.report.remote(report("a", 1, 0.4, 0.2))).outcome == "accepted"
    before = ray.get(handle.state_dict.remote())
    replies = ray.get([handle.report.remote(msg) for msg, _ in MALFORMED])
    assert [r.outcome for r in replies] == [f"rejected:{reason}" for _, reason in MALFORMED]
    after = ray.get(handle.state_dict.remote())
    assert after["balancer"] == before["balancer"]
    assert after["seen"] == before["seen"] == {"a": 1}
    expected = dict(before["counters"]["rejected"])
    for _, reason in MALFORMED:
        expected[reason] += 1
    assert after["counters"] == {**before["counters"], "rejected": expected}
    assert expected == {"decode": 4, "kind": 1, "schema": 5, "value": 5, "limit": 4, "stale": 0, "internal": 0}
    # the actor survived all of it, and seq 3 (used by rejected reports only) is still free
    assert ray.get(handle.report.remote(report("a", 3, 0.8, 0.6))).outcome == "accepted"
    assert ray.get(handle.stats.remote())["ma_task"] == approx(0.6)


def test_the_ack_carries_the_moving_averages_after_its_report():
    svc = BalancerService(CONFIG)
    acks = [svc.report(msg) for msg in (report("a", 1, 0.4, 0.2), report("b", 1, 0.8, 0.6), b"garbage",
                                        report("a", 1, 9.0, 9.0))]
    assert [a.outcome for a in acks] == ["accepted", "accepted", "rejected:decode", "duplicate"]
    assert [(a.ma_task, a.ma_style, a.reports_accepted) for a in acks] == [
        (0.4, 0.2, 1), (approx(0.6), approx(0.4), 2), (approx(0.6), approx(0.4), 2), (approx(0.6), approx(0.4), 2)]
    stats = svc.stats()
    assert (acks[-1].ma_task, acks[-1].ma_style) == (stats["ma_task"], stats["ma_style"])


def test_stale_reports_rejected_only_when_a_lag_is_set():
    svc = BalancerService(BalancerConfig(schedule="ema", update_interval=1), max_version_lag=1)
    for s in range(3):
        svc.step(s)  # published version 3
    assert svc.report(report("a", 1, 0.1, 0.1, version=1)).outcome == "rejected:stale"
    assert svc.report(report("a", 1, 0.1, 0.1, version=2)).outcome == "accepted"
    assert svc.report(report("a", 2, 0.1, 0.1, version=9)).outcome == "accepted"  # newer than published: after a restore
    assert BalancerService(CONFIG).report(report("a", 1, 0.1, 0.1, version=0)).outcome == "accepted"


def test_step_errors_reach_the_learner(balancer):
    _, handle = balancer()
    ray.get(handle.step.remote(20))
    with pytest.raises(BalancerError, match="backwards"):
        ray.get(handle.step.remote(10))


# ------------------------------------------------------------------ save / restore
def feed(svc, reports, steps):
    out = []
    for msg in reports:
        out.append(svc.report(msg))
    for s in steps:
        out.append(decode_weights(svc.step(s)))
    return out


FIRST = [report("a", 1, 0.4, 0.2), report("b", 1, 0.3, 0.9), report("a", 2, 0.2, 0.1)]
SECOND = [report("a", 3, 0.5, 0.1), report("b", 2, 0.1, 0.7), report("b", 3, 0.9, 0.3)]


def test_state_round_trip_gives_identical_future_weights_and_keeps_seen_seqs():
    ref = BalancerService(CONFIG)
    feed(ref, FIRST, [0, 7])
    state = ref.state_dict()
    state = msgpack.unpackb(msgpack.packb(state), raw=False)  # it travels through checkpoints
    new = BalancerService(CONFIG.to_dict(), state=state)
    assert new.state_dict() == ref.state_dict()
    assert new.latest() == ref.latest()
    # already-seen seqs stay duplicates after the restore
    assert new.report(report("a", 2, 9.0, 9.0)).outcome == "duplicate"
    assert ref.report(report("a", 2, 9.0, 9.0)).outcome == "duplicate"
    assert feed(new, SECOND, [10, 15, 20]) == feed(ref, SECOND, [10, 15, 20])
    run_totals = lambda svc: {k: v for k, v in svc.stats().items()  # noqa: E731
                              if k not in ("reports_handled", "report_seconds")}
    assert run_totals(new) == run_totals(ref)
    # a state of another config, or a broken one, is refused and changes nothing
    with pytest.raises(BalancerError, match="fingerprint"):
        BalancerService(BalancerConfig(alpha=0.7), state=state)
    snapshot = new.state_dict()
    for bad in ({**state, "seen": {"a": -1}}, {**state, "seen": {"": 1}}, {**state, "format": 2},
                {**state, "counters": {"duplicate": 0}}, {k: v for k, v in state.items() if k != "seen"},
                {**state, "balancer": {**state["balancer"], "ma_task": float("nan")}}, "not a dict"):
        with pytest.raises(BalancerError):
            new.load_state_dict(bad)
        assert new.state_dict() == snapshot
    with pytest.raises(BalancerError):  # validated in the driver, before any actor is made
        start_balancer(CONFIG, name="never-created", state={**state, "format": 0})


def test_weights_continue_after_actor_kill_and_restore(balancer):
    ref = BalancerService(CONFIG)  # the uninterrupted run
    name, handle = balancer()
    for msg in FIRST:
        got, want = ray.get(handle.report.remote(msg)), ref.report(msg)
        assert got == want and got.outcome == "accepted"
    assert ray.get(handle.step.remote(0)) == ref.step(0)
    saved = ray.get(handle.state_dict.remote())  # what the learner checkpoints

    ray.kill(handle, no_restart=True)
    wait_gone(name)
    handle = start_balancer(CONFIG, name=name, state=saved)
    assert ray.get(handle.latest.remote()) == ref.latest()
    assert ray.get(handle.report.remote(FIRST[-1])).outcome == "duplicate"  # a retry of a pre-kill report
    got, want = [], []
    for s, msg in zip((10, 20, 30), SECOND):
        ack, ref_ack = ray.get(handle.report.remote(msg)), ref.report(msg)
        assert ack == ref_ack and ack.outcome == "accepted"
        got.append(decode_weights(ray.get(handle.step.remote(s))))
        want.append(decode_weights(ref.step(s)))
    assert got == want
    assert [w.version for w in got] == [2, 3, 4]
    assert ray.get(handle.stats.remote())["ma_task"] == ref.stats()["ma_task"]


def test_client_settles_a_steps_reports_and_restarts_from_its_journal(ray_local):
    """The client returns the ack of the last report applied, and a service restarted after a crash
    between checkpoints continues exactly as the uninterrupted one."""
    ref = BalancerService(CONFIG)
    client = BalancerClient(CONFIG, f"balancer-test-{uuid.uuid4().hex[:8]}")
    try:
        for s, msgs in ((0, FIRST), (1, SECOND)):
            assert client.step(s) == decode_weights(ref.step(s))
            ack = client.settle(msgs, [client.handle.report.remote(m) for m in msgs])
            assert ack == [ref.report(m) for m in msgs][-1]
        saved = client.state_dict()
        assert saved == ref.state_dict()
        assert client.step(2) == decode_weights(ref.step(2))
        msg = report("a", 4, 0.3, 0.3)
        ack = client.settle([msg], [client.handle.report.remote(msg)])
        assert ack == ref.report(msg)
        ray.kill(client.handle, no_restart=True)
        wait_gone(client.name)  # ray.kill returns before the actor is gone
        assert client.step(10) == decode_weights(ref.step(10))  # restarted: the saved state + the journal
        assert client.restarts == 1
        assert ray.get(client.handle.state_dict.remote()) == ref.state_dict()
    finally:
        client.close()


def test_one_balancer_per_name(balancer):
    name, _ = balancer()
    with pytest.raises(ValueError):
        start_balancer(CONFIG, name=name)


# ----------------------------------------------------------------------- Prometheus
def test_prometheus_scrapes_the_service(balancer, prometheus_server, free_port):
    port = free_port()
    _, handle = balancer(metrics_port=port)
    address = ray.get(handle.metrics_address.remote())
    assert address == f"127.0.0.1:{port}"
    for msg in (report("a", 1, 0.4, 0.2), report("a", 2, 0.8, 0.6), b"garbage",
                report("a", 3, -1.0, 0.0), report("a", 4, 0.1, -1.0), report("a", 2, 0.0, 0.0)):
        ray.get(handle.report.remote(msg))
    ray.get(handle.step.remote(0))
    url = prometheus_server([address])

    def value(expr):
        result = prometheus_query(url, expr)
        assert len(result) == 1, (expr, result)
        return float(result[0]["value"][1])

    assert value("phased_amp_balancer_ma_task") == approx(0.6)
    assert value("phased_amp_balancer_ma_style") == approx(0.4)
    assert value('phased_amp_balancer_reports_rejected_total{reason="value"}') == 2
    assert value('phased_amp_balancer_reports_rejected_total{reason="decode"}') == 1
    assert value('phased_amp_balancer_reports_rejected_total{reason="schema"}') == 0
    assert value("phased_amp_balancer_reports_duplicate_total") == 1
    assert value("phased_amp_balancer_reports_accepted_total") == 2
    assert value("phased_amp_balancer_weights_version") == 1
    assert value('phased_amp_balancer_phase{phase="adaptive"}') == 1
    assert value("phased_amp_balancer_weight_task") == approx(0.4)  # 0.4 / (0.6 + 0.4)
    assert not math.isnan(value("phased_amp_balancer_report_seconds_total"))
