"""Balancer limits (the core, the plain class the service actor is made of, and the Ray actor itself):
hostile reports and steps are refused with a line naming the field and the limit, change nothing, keep the
state and the log small."""
import logging
import math
import tracemalloc
import uuid

import msgpack
import pytest
import ray
import torch

from balancer import BalancerConfig, BalancerError, BalancerLimitError, RewardBalancer
from balancer.config import INT_LIMIT, REPORT_BYTES_BESIDES_ID
from balancer.service import BalancerService, start_balancer
from learner.app.checkpoint import latest_checkpoint
from learner.app.cli import main
from protocol.messages import RewardReport, decode_weights, encode_report

MB = 2**20


def report(actor_id="a", seq=1, task=0.1, style=0.2, count=512, version=0) -> bytes:
    return encode_report(RewardReport(actor_id, seq, task, style, count, version))


def raw_report(**fields) -> bytes:
    """A reward_report packed by hand, so that fields the encoder would refuse (ints over 64 bits
    aside) reach the service."""
    body = {"actor_id": "a", "seq": 1, "task": 0.1, "style": 0.2, "count": 512, "weights_version": 0}
    body.update(fields)
    return msgpack.packb({"schema": 1, "kind": "reward_report", "body": body}, use_bin_type=True)


def packed_size(svc) -> int:
    return len(msgpack.packb(svc.state_dict()))


def refused(svc, message, caplog, reason="limit"):
    """Send a report that must be refused for ``reason``; check that nothing but that refusal counter
    changed, and return what was logged."""
    before = svc.state_dict()
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="balancer.service"):
        assert svc.report(message).outcome == f"rejected:{reason}"
    after = svc.state_dict()
    before["counters"]["rejected"][reason] += 1
    assert after == before
    return caplog.text


# ------------------------------------------------------------------- actor ids
def test_a_multi_mb_actor_id_is_refused_before_it_is_copied(caplog):
    message = report(actor_id="x" * (8 * MB))
    svc = BalancerService(BalancerConfig())
    tracemalloc.start()
    try:
        log = refused(svc, message, caplog)
        limited_peak = tracemalloc.get_traced_memory()[1]
        # the control: a service whose limits admit the id copies it, and keeps it
        roomy = BalancerService(BalancerConfig(max_actor_id_chars=8 * MB, max_message_bytes=40 * MB))
        tracemalloc.reset_peak()
        assert roomy.report(message).outcome == "accepted"
        roomy_peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert limited_peak < 256 * 1024, limited_peak  # the state_dict copies above included
    assert roomy_peak > 8 * MB
    assert packed_size(svc) < 1000 < 8 * MB < packed_size(roomy)
    assert "BalancerConfig.max_message_bytes" in log and f"{len(message)} bytes" in log
    assert len(log) < 1000


def test_the_log_quotes_a_few_hundred_characters_of_an_id_whatever_the_limits(caplog):
    svc = BalancerService(BalancerConfig(max_actor_id_chars=2 * MB, max_message_bytes=10 * MB))
    log = refused(svc, report(actor_id="x" * (2 * MB), task=-1.0), caplog, reason="value")
    assert "task must be >= 0" in log and f"({2 * MB} characters)" in log
    assert len(log) < 1000


@pytest.mark.parametrize("chars,limit", [
    (129, "max_actor_id_chars=128"),  # fits every decode limit; counted in characters after decoding
    (1000, "max_actor_id_chars=128"),  # over msgpack's max_str_len (4 x 128 bytes) while unpacking
    (5000, "max_message_bytes"),  # over max_message_bytes before unpacking
])
def test_an_id_over_the_limit_is_refused_naming_it(caplog, chars, limit):
    svc = BalancerService(BalancerConfig())
    svc.report(report(actor_id="known"))
    log = refused(svc, report(actor_id="y" * chars), caplog)
    assert limit in log and len(log) < 1000
    assert "y" * 201 not in log  # at most a few hundred characters of the id are quoted


def test_the_longest_ids_and_ints_within_the_limits_are_accepted():
    cfg = BalancerConfig()
    svc = BalancerService(cfg)
    widest = "\U0001f600" * cfg.max_actor_id_chars  # 4 bytes each in UTF-8
    message = report(actor_id=widest, seq=cfg.max_seq_jump, count=cfg.max_count, version=INT_LIMIT)
    assert len(message) <= cfg.max_message_bytes
    assert svc.report(message).outcome == "accepted"
    assert svc.report(report(actor_id="z" * cfg.max_actor_id_chars)).outcome == "accepted"
    # the size bound the config checks max_message_bytes against is a report's true worst case
    worst = raw_report(actor_id="x" * 70_000, seq=2**64 - 1, count=2**64 - 1, weights_version=2**64 - 1)
    assert len(worst) - 70_000 == REPORT_BYTES_BESIDES_ID
    with pytest.raises(BalancerError, match="max_message_bytes.*must be >= 4130"):
        BalancerConfig(max_actor_id_chars=1000)


# ---------------------------------------------------------------------- actors
def test_actors_beyond_max_actors_are_refused_and_the_known_ones_go_on(caplog):
    svc = BalancerService(BalancerConfig())
    with caplog.at_level(logging.WARNING, logger="balancer.service"):
        outcomes = [svc.report(report(actor_id=f"actor-{i}")).outcome for i in range(10_000)]
    assert outcomes == ["accepted"] * 4096 + ["rejected:limit"] * (10_000 - 4096)
    assert svc.stats()["actors_seen"] == 4096
    assert "BalancerConfig.max_actors=4096" in caplog.records[0].getMessage()
    assert len(caplog.records) == 10 + 5  # the first 10 refusals, then every 1000th
    refused(svc, report(actor_id="one-more"), caplog)
    assert svc.report(report(actor_id="actor-7", seq=2)).outcome == "accepted"
    assert packed_size(svc) < 4096 * (128 + 16) + 1000


# ---------------------------------------------------------------------- counts
def test_a_count_of_2_64_minus_1_is_refused_and_the_state_stays_packable(caplog):
    svc = BalancerService(BalancerConfig())
    svc.report(report())
    for actor in ("a", "b"):
        log = refused(svc, raw_report(actor_id=actor, seq=2, count=2**64 - 1), caplog)
        assert "BalancerConfig.max_count=16777216" in log
    state = svc.state_dict()
    assert msgpack.unpackb(msgpack.packb(state), raw=False) == state
    assert state["balancer"]["transitions_reported"] == 512


def test_the_total_of_the_counts_is_refused_past_2_53(caplog):
    svc = BalancerService(BalancerConfig(max_count=INT_LIMIT))
    assert svc.report(report(seq=1, count=INT_LIMIT - 1)).outcome == "accepted"
    log = refused(svc, report(seq=2, count=2), caplog)
    assert "past 2**53 - 1" in log
    assert svc.report(report(seq=2, count=1)).outcome == "accepted"
    state = svc.state_dict()
    assert state["balancer"]["transitions_reported"] == INT_LIMIT
    assert msgpack.unpackb(msgpack.packb(state), raw=False) == state


# ------------------------------------------------------------------ magnitudes
#: Mean |r_task| 0.2 and mean |r_style| 0.5 give the task weight 0.5 / 0.7 = 5/7.
NORMAL = (0.2, 0.5)
HUGE = 1e308  # finite, so only the magnitude limit refuses it
EMA = BalancerConfig(schedule="ema", update_interval=1)


@pytest.mark.parametrize("field", ["task", "style"])
def test_a_1e308_magnitude_is_refused_and_the_weights_stay(caplog, field):
    svc = BalancerService(EMA)
    for seq in range(1, 4):
        svc.report(report(seq=seq, task=NORMAL[0], style=NORMAL[1]))
    assert decode_weights(svc.step(0)).task == pytest.approx(5 / 7)
    log = refused(svc, report(seq=4, **{"task": NORMAL[0], "style": NORMAL[1], field: HUGE}), caplog)
    assert f"{field} 1e+308 is over the limit BalancerConfig.max_magnitude=1000000.0" in log
    assert log.count("\n") == 1
    assert svc.report(report(seq=4, task=NORMAL[0], style=NORMAL[1])).outcome == "accepted"
    assert (svc.stats()["ma_task"], svc.stats()["ma_style"]) == pytest.approx(NORMAL)
    assert decode_weights(svc.step(1)).task == pytest.approx(5 / 7)


def test_a_magnitude_at_the_limit_is_accepted_and_one_past_it_refused():
    cfg = BalancerConfig(max_magnitude=1000)
    assert cfg.max_magnitude == 1000.0 and isinstance(cfg.max_magnitude, float)
    b = RewardBalancer(cfg)
    above = math.nextafter(1000.0, math.inf)
    for task, style in ((above, 0.0), (0.0, above)):
        with pytest.raises(BalancerLimitError, match=r"over the limit BalancerConfig\.max_magnitude=1000\.0"):
            b.report(task=task, style=style, count=1)
    assert b.reports_accepted == 0 and (b.ma_task, b.ma_style) == (0.0, 0.0)
    b.report(task=1000.0, style=1000, count=1)
    assert (b.ma_task, b.ma_style) == (1000.0, 1000.0)
    svc = BalancerService(cfg)
    assert svc.report(report(task=1000.0, style=1000.0)).outcome == "accepted"
    assert svc.report(report(seq=2, task=above)).outcome == "rejected:limit"


def test_the_moving_averages_stay_within_the_limit_and_their_state_loads():
    # alpha 0.42: 0.42 * 1e6 + 0.58 * 1e6 rounds to one ulp above 1e6
    cfg = BalancerConfig(alpha=0.42, max_magnitude=1e6)
    b = RewardBalancer(cfg)
    for _ in range(3):
        b.report(task=1e6, style=1e6, count=1)
    assert b.ma_task <= 1e6 and b.ma_style <= 1e6
    RewardBalancer(cfg).load_state_dict(b.state_dict())
    svc = BalancerService(cfg)
    for seq in (1, 2):
        svc.report(report(seq=seq, task=1e6, style=1e6))
    BalancerService(cfg, state=svc.state_dict())


def test_a_saved_state_with_a_moving_average_over_the_limit_is_refused():
    """A state saved under a higher max_magnitude (or before there was one) loads only where its moving
    averages are within the limit: the limit is not in the fingerprint, so a higher one loads it."""
    roomy = BalancerConfig(max_magnitude=1e308)
    svc = BalancerService(roomy)
    svc.report(report(seq=1, task=0.2, style=0.5))
    svc.report(report(seq=2, task=HUGE, style=0.5))  # accepted here: it is within this limit
    state = svc.state_dict()
    for key in ("ma_task", "ma_style"):
        core_state = {**state["balancer"], "ma_task": 0.2, "ma_style": 0.5, key: 1e307}
        with pytest.raises(BalancerError, match=rf"{key} 1e\+307 is over the limit BalancerConfig\.max_magnitude="
                                                rf"1000000\.0"):
            RewardBalancer(BalancerConfig()).load_state_dict(core_state)
        RewardBalancer(roomy).load_state_dict(core_state)
    with pytest.raises(BalancerError, match="max_magnitude"):
        BalancerService(BalancerConfig(), state=state)
    assert BalancerService(roomy, state=state).state_dict() == state


def test_resuming_a_checkpoint_with_a_moving_average_over_the_limit_is_one_line(ray_local, tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["train", "--iterations", "2", "--actors", "1", "--envs-per-actor", "4", "--horizon", "16",
                 "--out", str(out)]) == 0
    checkpoint = latest_checkpoint(out)
    state = torch.load(checkpoint, weights_only=True)
    state["balancer"]["balancer"]["ma_task"] = 1e307  # what a 1e308 report left before there was a limit
    torch.save(state, checkpoint)
    written = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    capsys.readouterr()
    assert main(["train", "--resume", "--out", str(out)]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1, lines
    assert "ma_task 1e+307 is over the limit BalancerConfig.max_magnitude=1000000.0" in lines[0]
    assert {p: p.read_bytes() for p in out.rglob("*") if p.is_file()} == written


def test_the_ray_service_refuses_a_1e308_report(ray_local):
    name = f"balancer-limits-{uuid.uuid4().hex[:8]}"
    handle = start_balancer(EMA, name=name)
    try:
        assert ray.get(handle.report.remote(report(seq=1, task=NORMAL[0], style=NORMAL[1]))).outcome == "accepted"
        assert decode_weights(ray.get(handle.step.remote(0))).task == pytest.approx(5 / 7)
        before = ray.get(handle.state_dict.remote())
        ack = ray.get(handle.report.remote(report(seq=2, task=HUGE, style=NORMAL[1])))
        assert ack.outcome == "rejected:limit"
        assert (ack.ma_task, ack.ma_style, ack.reports_accepted) == (*NORMAL, 1)
        after = ray.get(handle.state_dict.remote())
        assert after["balancer"] == before["balancer"] and after["seen"] == before["seen"]
        assert after["counters"]["rejected"] == {**before["counters"]["rejected"], "limit": 1}
        assert 'phased_amp_balancer_reports_rejected_total{reason="limit"} 1.0' in ray.get(
            handle.metrics_text.remote())
        assert decode_weights(ray.get(handle.step.remote(1))).task == pytest.approx(5 / 7)
    finally:
        ray.kill(handle, no_restart=True)


# ------------------------------------------------------------------------ seqs
@pytest.mark.parametrize("seq,limit", [
    (2**64 - 1, "BalancerConfig.max_seq="),
    (INT_LIMIT, "BalancerConfig.max_seq_jump=1024"),
    (13 + 1025, "BalancerConfig.max_seq_jump=1024"),
])
def test_a_huge_seq_is_refused_and_the_actors_genuine_reports_go_on(caplog, seq, limit):
    svc = BalancerService(BalancerConfig())
    for s in range(1, 14):
        svc.report(report(seq=s))
    log = refused(svc, raw_report(seq=seq), caplog)
    assert limit in log
    assert [svc.report(report(seq=s)).outcome for s in (14, 15)] == ["accepted", "accepted"]
    assert svc.stats()["reports_duplicate"] == 0


def test_a_new_actor_starts_within_the_jump():
    svc = BalancerService(BalancerConfig(max_seq_jump=8))
    assert svc.report(report(actor_id="new", seq=9)).outcome == "rejected:limit"
    assert svc.report(report(actor_id="new", seq=8)).outcome == "accepted"
    assert svc.stats()["reports_missing"] == 0  # the first seq of an actor is its start, not a gap


def test_a_bad_seq_within_the_jump_holds_an_actor_back_for_at_most_the_jump():
    svc = BalancerService(BalancerConfig(max_seq_jump=8))
    for s in range(1, 4):
        svc.report(report(seq=s))
    assert svc.report(report(seq=3 + 8)).outcome == "accepted"  # a bogus report, as far as it may go
    outcomes = [svc.report(report(seq=s)).outcome for s in range(4, 14)]
    assert outcomes == ["duplicate"] * 8 + ["accepted"] * 2


def test_a_restarted_actor_reports_again():
    """How an actor restarts (see the BalancerService docstring): it continues its numbering (its saved
    seq, as RolloutWorker.set_state restores it) or reports under a new id; one that starts over at 1
    under its old id is a duplicate until it passes its old highest seq, and is accepted after that."""
    svc = BalancerService(BalancerConfig())
    for s in range(1, 6):
        svc.report(report(actor_id="actor-0", seq=s))
    assert svc.report(report(actor_id="actor-0", seq=6)).outcome == "accepted"  # continued numbering
    assert svc.report(report(actor_id="actor-0-restart-1", seq=1)).outcome == "accepted"  # a new id
    fresh = [svc.report(report(actor_id="actor-0", seq=s)).outcome for s in range(1, 9)]
    assert fresh == ["duplicate"] * 6 + ["accepted"] * 2


# ----------------------------------------------------------------------- steps
def test_a_huge_step_is_refused_and_changes_nothing():
    svc = BalancerService(BalancerConfig(schedule="ema", update_interval=10))
    svc.report(report())
    svc.step(3)
    before = svc.state_dict()
    with pytest.raises(BalancerError, match=r"step 1180591620717411303424 is over the limit of 2\*\*53 - 1"):
        svc.step(2**70)
    assert svc.state_dict() == before
    assert decode_weights(svc.step(5)).version == 1  # not "step went backwards"
    assert decode_weights(svc.step(INT_LIMIT)).step == INT_LIMIT
    assert msgpack.unpackb(msgpack.packb(svc.state_dict()), raw=False) == svc.state_dict()


# ------------------------------------------------------------------ every case
HOSTILE = [
    (report(actor_id="x" * (2 * MB)), "limit"),
    (b"\x00" * 5000, "limit"),
    (msgpack.packb({"schema": 1, "kind": "reward_report", "body": list(range(1000))}), "limit"),
    (msgpack.packb({"schema": 1, "kind": "reward_report", "body": {str(i): i for i in range(100)}}), "limit"),
    (report(actor_id="x" * 129), "limit"),
    (raw_report(seq=2**64 - 1), "limit"),
    (raw_report(seq=5000), "limit"),
    (raw_report(count=2**64 - 1), "limit"),
    (raw_report(weights_version=2**64 - 1), "limit"),
    (raw_report(actor_id=""), "value"),
    (raw_report(count=0), "value"),
    (raw_report(task=-1.0), "value"),
    (raw_report(seq=-1), "value"),
    (b"\xc1", "decode"),
    (raw_report(count="512"), "schema"),
]


def test_every_refused_report_changes_nothing_and_logs_a_short_line(caplog):
    svc = BalancerService(BalancerConfig(schedule="ema", update_interval=1))
    svc.report(report(actor_id="another", seq=1))
    svc.step(0)
    for message, reason in HOSTILE:
        log = refused(svc, message, caplog, reason)
        assert log.count("\n") == 1 and len(log) < 1000, log
    assert svc.report(report(seq=1)).outcome == "accepted"  # "a": only refused reports used seq 1


def test_three_refused_100_mb_reports_log_under_3_kb(caplog):
    message = report(actor_id="x" * (100 * MB))
    svc = BalancerService(BalancerConfig())
    with caplog.at_level(logging.WARNING, logger="balancer.service"):
        for _ in range(3):
            assert svc.report(message).outcome == "rejected:limit"
    assert 0 < len(caplog.text) < 3000
    assert packed_size(svc) < 1000


# ---------------------------------------------------------------- saved states
def test_a_saved_state_over_the_limits_is_refused():
    svc = BalancerService(BalancerConfig(max_actors=3, max_actor_id_chars=4, max_seq=100, max_message_bytes=200))
    for actor in ("a", "b", "c"):
        svc.report(report(actor_id=actor))
    state = svc.state_dict()
    BalancerService(svc.config, state=state)  # within the limits: loads
    for bad, match in (({**state, "seen": {**state["seen"], "d": 1}}, "4 actors seen.*max_actors=3"),
                       ({**state, "seen": {"abcde": 1}}, "max_actor_id_chars=4"),
                       ({**state, "seen": {"a": 101}}, "max_seq=100"),
                       ({**state, "counters": {**state["counters"], "duplicate": 2**64}}, r"2\*\*53 - 1")):
        with pytest.raises(BalancerError, match=match):
            BalancerService(svc.config, state=bad)


#: A service state as the balancer wrote it before it had limits (default config; in every checkpoint).
STATE_BEFORE_THE_LIMITS = {
    "format": 1, "balancer": {
        "format": 1, "config_fingerprint": "89f49bf0a6f962a6", "ma_task": 0.275, "ma_style": 0.475,
        "reports_accepted": 2, "transitions_reported": 2048, "last_step": 0, "next_refresh": 100,
        "published_task": 0.5, "published_style": 0.5, "published_version": 1, "published_phase": "initial",
        "published_step": 0},
    "seen": {"actor-0": 1, "actor-1": 3},
    "counters": {"duplicate": 0, "missing": 0,
                 "rejected": {"decode": 1, "kind": 0, "schema": 0, "value": 0, "stale": 0, "internal": 0}}}


def test_a_state_saved_before_the_limits_still_loads():
    svc = BalancerService(BalancerConfig.from_dict({"schedule": "phased"}), state=STATE_BEFORE_THE_LIMITS)
    state = svc.state_dict()
    # the fingerprint still matches; the state comes back in format 2, the scheduled weights = the published
    assert state["balancer"] == {**STATE_BEFORE_THE_LIMITS["balancer"], "format": 2,
                                 "published_scheduled_task": 0.5, "published_scheduled_style": 0.5}
    assert state["seen"] == STATE_BEFORE_THE_LIMITS["seen"]
    assert state["counters"]["rejected"] == {**STATE_BEFORE_THE_LIMITS["counters"]["rejected"], "limit": 0}
    assert svc.report(report(actor_id="actor-1", seq=4)).outcome == "accepted"
