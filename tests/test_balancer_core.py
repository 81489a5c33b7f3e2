"""RewardBalancer / BalancerConfig: equations against hand-computed numbers,
schedule phases, refresh cadence, rejected input and state round trips."""
import ast
import json
import math
import pathlib
import subprocess
import sys

import msgpack
import pytest

from balancer import BalancerConfig, BalancerError, BalancerLimitError, RewardBalancer, Weights

approx = pytest.approx


def make(**overrides):
    return RewardBalancer(BalancerConfig(**overrides))


# ------------------------------------------------------------------ equations
def test_first_report_sets_ma_and_weights_by_hand():
    b = make()
    b.report(task=0.3, style=0.1, count=10)
    assert (b.ma_task, b.ma_style) == (0.3, 0.1)
    # wt = 0.1 / 0.4 = 0.25, ws = 0.3 / 0.4 = 0.75: inside [0.2, 5], sum already 1
    assert b.computed == approx((0.25, 0.75))


def test_ema_update_by_hand():
    b = make(alpha=0.9)
    b.report(task=0.3, style=0.1, count=10)
    b.report(task=0.5, style=0.3, count=1)
    # MA_task = 0.9*0.3 + 0.1*0.5 = 0.32 ; MA_style = 0.9*0.1 + 0.1*0.3 = 0.12
    assert b.ma_task == approx(0.32)
    assert b.ma_style == approx(0.12)
    assert b.computed == approx((0.12 / 0.44, 0.32 / 0.44))
    assert b.reports_accepted == 2
    assert b.transitions_reported == 11


def test_one_ema_update_per_report_whatever_count():
    a, c = make(), make()
    for b, count in ((a, 1), (c, 10_000)):
        b.report(task=1.0, style=1.0, count=count)
        b.report(task=0.0, style=2.0, count=count)
    assert (a.ma_task, a.ma_style) == (c.ma_task, c.ma_style) == approx((0.9, 1.1))


def test_clipping_raises_small_weight_to_w_min_before_normalising():
    b = make()
    b.report(task=1.0, style=0.1, count=1)
    # wt_raw = 0.1/1.1 = 0.0909 -> 0.2 ; ws = 1/1.1 = 0.909 ; sum 1.109
    assert b.computed == approx((0.2 / (0.2 + 1 / 1.1), (1 / 1.1) / (0.2 + 1 / 1.1)))
    assert b.computed == approx((11 / 61, 50 / 61))


def test_computed_is_half_before_reports_and_when_both_zero():
    b = make()
    assert b.computed == (0.5, 0.5)
    b.report(task=0.0, style=0.0, count=3)
    assert b.computed == (0.5, 0.5)
    b.report(task=0.0, style=1.0, count=3)  # MA_task 0, MA_style 0.1: wt=1, ws=0->0.2
    assert b.computed == approx((1 / 1.2, 0.2 / 1.2))


def test_huge_magnitudes_do_not_overflow():
    b = make(max_magnitude=sys.float_info.max)  # the default limit refuses them (test_balancer_limits.py)
    b.report(task=1.5e308, style=1.5e308, count=1)
    assert b.computed == approx((0.5, 0.5))


# ------------------------------------------------------------------ schedules
def test_phase_boundaries_exactly_at_20_and_30_percent():
    b = make(update_interval=1, total_steps=10_000)
    b.report(task=0.3, style=0.1, count=1)  # computed (0.25, 0.75)
    w = b.step(1999)
    assert (w.phase, w.task, w.style) == ("initial", 0.5, 0.5)
    w = b.step(2000)  # p = 0.2: transition with lam 0
    assert w.phase == "transition"
    assert (w.task, w.style) == approx((0.5, 0.5))
    w = b.step(2999)
    assert w.phase == "transition"
    assert w.task == approx(0.5 * 0.001 + 0.25 * 0.999)
    w = b.step(3000)  # p = 0.3: adaptive
    assert w.phase == "adaptive"
    assert (w.task, w.style) == approx((0.25, 0.75))


def test_transition_midpoint_interpolates_halfway():
    b = make()
    b.report(task=0.3, style=0.1, count=1)
    w = b.step(2500)  # lam = 0.5 -> 0.5*0.5 + 0.5*computed
    assert w.phase == "transition"
    assert (w.task, w.style) == approx((0.375, 0.625))


def test_no_transition_when_warmup_end_equals_transition_end():
    b = make(warmup_end=0.5, transition_end=0.5, update_interval=1, total_steps=100)
    b.report(task=0.3, style=0.1, count=1)
    assert b.step(49).phase == "initial"
    w = b.step(50)
    assert w.phase == "adaptive"
    assert (w.task, w.style) == approx((0.25, 0.75))


def test_fixed_schedule_always_half():
    b = make(schedule="fixed", update_interval=10, total_steps=100)
    for s in range(0, 200, 7):
        b.report(task=5.0, style=0.01 * (s + 1), count=4)
        w = b.step(s)
        assert (w.task, w.style, w.phase) == (0.5, 0.5, "fixed")
    assert w.version > 1


def test_fixed_schedule_with_other_weights():
    b = make(schedule="fixed", fixed_task_weight=0.3, update_interval=10, total_steps=100)
    assert (b.published.task, b.published.style, b.published.version) == approx((0.3, 0.7, 0))
    for s in range(0, 100, 7):
        b.report(task=5.0, style=0.01 * (s + 1), count=4)
        w = b.step(s)
        assert (w.task, w.style) == approx((0.3, 0.7)) and w.phase == "fixed"
    # Only the fixed schedule uses it: a phased run's warm-up stays 0.5 / 0.5.
    assert make(fixed_task_weight=0.3, total_steps=100).step(0).task == 0.5
    assert BalancerConfig(fixed_task_weight=0.3).fingerprint() != BalancerConfig().fingerprint()


def test_ema_schedule_uses_computed_from_step_zero():
    b = make(schedule="ema")
    b.report(task=0.3, style=0.1, count=1)
    w = b.step(0)
    assert w.phase == "adaptive"
    assert (w.task, w.style) == approx((0.25, 0.75))


def test_w_max_never_binds():
    lo, hi = make(w_max=5.0), make(w_max=1.0)
    for b in (lo, hi):
        b.report(task=1.0, style=0.0, count=1)
    assert lo.computed == hi.computed == approx((0.2 / 1.2, 1 / 1.2))


# ------------------------------------------------------------- refresh cadence
def test_refresh_only_at_multiples_of_update_interval():
    b = make(schedule="ema", update_interval=100)
    assert b.published.version == 0 and b.next_refresh == 0
    b.report(task=0.3, style=0.1, count=1)
    w0 = b.step(0)
    assert (w0.version, w0.step, w0.task) == (1, 0, approx(0.25))
    assert b.next_refresh == 100
    b.report(task=10.0, style=0.0, count=1)  # computed changes ...
    assert b.step(50) is w0                   # ... but nothing is published
    assert b.step(99) is w0
    w1 = b.step(100)
    assert (w1.version, w1.step) == (2, 100)
    assert w1.task != w0.task
    assert b.next_refresh == 200


def test_skipping_several_refresh_points_refreshes_once():
    b = make(update_interval=100)
    b.step(0)
    w = b.step(350)
    assert (w.version, w.step) == (2, 350)
    assert b.next_refresh == 400
    assert b.step(399) is w
    assert b.step(400).version == 3


def test_first_step_not_at_zero_still_refreshes():
    b = make(update_interval=100)
    w = b.step(120)
    assert (w.version, w.step) == (1, 120)
    assert b.next_refresh == 200


def test_same_step_twice_is_fine():
    b = make()
    w = b.step(100)
    assert b.step(100) is w


def test_backwards_step_rejected_and_state_unchanged():
    b = make()
    b.step(200)
    before = b.state_dict()
    with pytest.raises(BalancerError, match="backwards"):
        b.step(199)
    assert b.state_dict() == before


@pytest.mark.parametrize("bad", [-1, 1.0, True, "3", None])
def test_bad_step_values_rejected(bad):
    b = make()
    before = b.state_dict()
    with pytest.raises(BalancerError, match="step"):
        b.step(bad)
    assert b.state_dict() == before


# ------------------------------------------------------------ rejected reports
BAD_REPORTS = [
    dict(task=math.nan, style=0.1, count=1),
    dict(task=0.1, style=math.nan, count=1),
    dict(task=math.inf, style=0.1, count=1),
    dict(task=0.1, style=-math.inf, count=1),
    dict(task=-0.1, style=0.1, count=1),
    dict(task=0.1, style=-1e-9, count=1),
    dict(task=0.1, style=0.1, count=0),
    dict(task=0.1, style=0.1, count=-5),
    dict(task=True, style=0.1, count=1),
    dict(task=0.1, style=False, count=1),
    dict(task=0.1, style=0.1, count=True),
    dict(task=0.1, style=0.1, count=1.0),
    dict(task="0.1", style=0.1, count=1),
    dict(task=None, style=0.1, count=1),
    dict(task=0.1, style=[0.1], count=1),
    dict(task=10**400, style=0.1, count=1),
    dict(task=0.1, style=0.1, count=2**24 + 1),  # over the default max_count
    dict(task=0.1, style=0.1, count=2**64 - 1),
]


@pytest.mark.parametrize("bad", BAD_REPORTS, ids=repr)
@pytest.mark.parametrize("primed", [False, True], ids=["fresh", "after_report"])
def test_rejected_report_leaves_state_unchanged(bad, primed):
    b = make()
    if primed:
        b.report(task=0.3, style=0.1, count=7)
        b.step(0)
    before = b.state_dict()
    with pytest.raises(BalancerError) as err:
        b.report(**bad)
    assert isinstance(err.value, ValueError)
    assert b.state_dict() == before


def test_limits_name_the_field_and_the_limit_and_change_nothing():
    b = make(max_count=100)
    b.report(task=0.3, style=0.1, count=100)
    before = b.state_dict()
    with pytest.raises(BalancerLimitError, match=r"count 101 is over the limit BalancerConfig.max_count=100"):
        b.report(task=0.3, style=0.1, count=101)
    assert b.state_dict() == before
    b.step(3)
    before = b.state_dict()
    with pytest.raises(BalancerLimitError, match=r"step 1180591620717411303424 is over the limit of 2\*\*53 - 1"):
        b.step(2**70)
    assert b.state_dict() == before
    assert b.step(5) == b.published  # the failed call moved nothing: not "step went backwards"
    assert isinstance(BalancerLimitError("x"), BalancerError)


def test_the_transition_total_stays_packable():
    b = make(max_count=2**53 - 1)
    b.report(task=0.3, style=0.1, count=2**53 - 2)
    b.report(task=0.3, style=0.1, count=1)
    before = b.state_dict()
    with pytest.raises(BalancerLimitError, match=r"transitions_reported \(9007199254740991\) past 2\*\*53 - 1"):
        b.report(task=0.3, style=0.1, count=1)
    assert b.state_dict() == before
    assert msgpack.unpackb(msgpack.packb(before)) == before
    json.loads(json.dumps(before))


def test_the_limits_are_left_out_of_the_fingerprint():
    """A state saved before the limits existed (same fingerprint) or under other limits still loads."""
    assert BalancerConfig().fingerprint() == "89f49bf0a6f962a6"  # the fingerprint without the limit fields
    state = make(max_actors=10, max_count=5, max_magnitude=10.0).state_dict()
    make().load_state_dict(state)
    with pytest.raises(BalancerError, match="fingerprint"):
        make(alpha=0.8).load_state_dict(state)


def test_report_error_names_the_field():
    with pytest.raises(BalancerError, match="style"):
        make().report(task=0.1, style=math.nan, count=1)
    with pytest.raises(BalancerError, match="count"):
        make().report(task=0.1, style=0.1, count=0)


# -------------------------------------------------------------- configuration
def test_default_config():
    assert BalancerConfig().to_dict() == dict(
        schedule="phased", alpha=0.9, w_min=0.2, w_max=5.0, warmup_end=0.2,
        transition_end=0.3, update_interval=100, total_steps=10_000, max_actor_id_chars=128, max_actors=4096,
        max_count=2**24, max_seq=2**53 - 1, max_seq_jump=1024, max_message_bytes=4096, max_magnitude=1e6,
        apply_weights=True, fixed_task_weight=0.5)


@pytest.mark.parametrize("field,value", [
    ("schedule", "adaptive"), ("schedule", None),
    ("alpha", 0.0), ("alpha", 1.0), ("alpha", -0.5), ("alpha", math.nan), ("alpha", True),
    ("alpha", "0.9"),
    ("w_min", 0.0), ("w_min", -0.1), ("w_min", math.inf),
    ("w_max", 0.1),  # < w_min
    ("warmup_end", -0.1), ("warmup_end", 1.5),
    ("transition_end", 0.1),  # < warmup_end
    ("transition_end", 1.01),
    ("update_interval", 0), ("update_interval", 1.5), ("update_interval", True),
    ("total_steps", 0), ("total_steps", -10), ("total_steps", "100"), ("total_steps", 2**53),
    ("update_interval", 2**70),
    ("max_actor_id_chars", 0), ("max_actors", 0), ("max_count", 0), ("max_count", 2**53), ("max_seq", 2**64 - 1),
    ("max_seq_jump", 0), ("max_seq_jump", 1.0), ("max_message_bytes", 100),
    ("max_magnitude", 0.0), ("max_magnitude", -1.0), ("max_magnitude", math.inf), ("max_magnitude", "1e6"),
    ("fixed_task_weight", 0.0), ("fixed_task_weight", 1.0), ("fixed_task_weight", math.nan),
])
def test_config_validation_names_field_and_value(field, value):
    with pytest.raises(BalancerError) as err:
        BalancerConfig(**{field: value})
    assert f"{field}=" in str(err.value)
    assert repr(value) in str(err.value)


def test_config_accepts_ints_for_floats_and_edges():
    cfg = BalancerConfig(w_max=5, warmup_end=0, transition_end=1, w_min=0.5)
    assert isinstance(cfg.w_max, float) and cfg.w_max == 5.0
    assert cfg.fingerprint() == BalancerConfig(w_max=5.0, warmup_end=0.0,
                                               transition_end=1.0, w_min=0.5).fingerprint()


def test_config_dict_round_trip_and_unknown_keys():
    cfg = BalancerConfig(schedule="ema", alpha=0.5, update_interval=7)
    assert BalancerConfig.from_dict(json.loads(json.dumps(cfg.to_dict()))) == cfg
    assert BalancerConfig.from_dict({"alpha": 0.5}).alpha == 0.5
    with pytest.raises(BalancerError, match="unknown"):
        BalancerConfig.from_dict({"alpha": 0.5, "beta": 1})
    with pytest.raises(BalancerError):
        BalancerConfig.from_dict({"alpha": 2.0})


def test_balancer_rejects_non_config():
    with pytest.raises(BalancerError):
        RewardBalancer({"alpha": 0.9})


# ----------------------------------------------------------------- save / load
def _drive(b, start, stop, seed):
    out = []
    for s in range(start, stop, 37):
        b.report(task=0.05 + ((s * seed) % 13) / 10, style=0.02 + ((s * 7) % 11) / 20, count=1 + s % 5)
        out.append(b.step(s))
    return out


@pytest.mark.parametrize("serialise", [
    lambda d: d,
    lambda d: json.loads(json.dumps(d)),
    lambda d: msgpack.unpackb(msgpack.packb(d)),
], ids=["dict", "json", "msgpack"])
def test_state_round_trip_gives_identical_future_weights(serialise):
    cfg = BalancerConfig(update_interval=50, total_steps=5_000)
    a = RewardBalancer(cfg)
    _drive(a, 0, 1300, seed=3)
    state = serialise(a.state_dict())
    b = RewardBalancer(cfg)
    b.load_state_dict(state)
    assert b.state_dict() == a.state_dict()
    assert b.published == a.published
    assert _drive(a, 1300, 5000, seed=5) == _drive(b, 1300, 5000, seed=5)
    with pytest.raises(BalancerError, match="backwards"):
        b.step(100)


def test_state_dict_is_plain():
    state = make().state_dict()
    assert all(type(v) in (int, float, str) for v in state.values())
    assert "config_fingerprint" in state


def _state_after_work():
    b = make()
    b.report(task=0.3, style=0.1, count=4)
    b.step(250)
    return b.state_dict()


@pytest.mark.parametrize("mutate", [
    lambda s: s.pop("ma_task"),
    lambda s: s.update(extra=1),
    lambda s: s.update(ma_task="0.3"),
    lambda s: s.update(reports_accepted=True),
    lambda s: s.update(next_refresh=1.0),
    lambda s: s.update(ma_style=math.nan),
    lambda s: s.update(ma_style=-1.0),
    lambda s: s.update(format=3),
    lambda s: s.update(config_fingerprint="0" * 16),
    lambda s: s.update(next_refresh=250),  # not > last_step
    lambda s: s.update(next_refresh=301),  # not a multiple of update_interval
    lambda s: s.update(published_phase="warmup"),
    lambda s: s.update(reports_accepted=0),  # MAs non-zero without reports
    lambda s: s.update(transitions_reported=2**64 - 1),  # over 2**53 - 1
    lambda s: s.update(last_step=2**70),
    lambda s: s.update(next_refresh=2**60),  # over 2**53 - 1 + update_interval
])
def test_bad_state_rejected_and_state_unchanged(mutate):
    state = _state_after_work()
    mutate(state)
    b = make()
    b.report(task=1.0, style=2.0, count=1)
    before = b.state_dict()
    with pytest.raises(BalancerError):
        b.load_state_dict(state)
    assert b.state_dict() == before


def test_state_from_other_config_rejected():
    state = make(alpha=0.8).state_dict()
    with pytest.raises(BalancerError, match="config"):
        make(alpha=0.9).load_state_dict(state)
    with pytest.raises(BalancerError):
        make().load_state_dict([("ma_task", 0.0)])


def test_weights_is_frozen_dataclass():
    w = make().step(0)
    assert isinstance(w, Weights)
    with pytest.raises(AttributeError):
        w.task = 0.9


# ----------------------------------------------------------------- layering
@pytest.mark.parametrize("src", ["balancer/core.py", "protocol/records.py"])
def test_core_imports_only_stdlib_config_and_records(src):
    src = pathlib.Path(__file__).parents[1] / src
    allowed = {"__future__", "math", "numbers", "collections.abc", "dataclasses", "typing"}
    for node in ast.walk(ast.parse(src.read_text())):
        if isinstance(node, ast.Import):
            assert {a.name for a in node.names} <= allowed
        elif isinstance(node, ast.ImportFrom):
            assert node.module in allowed | {"protocol.records"} or (node.level == 1 and node.module == "config")


def test_package_import_does_not_import_ray():
    code = "import sys, balancer; assert 'ray' not in sys.modules and 'torch' not in sys.modules"
    subprocess.run([sys.executable, "-c", code], check=True)


# ------------------------------------------------------- observing without applying
def _publish_over(b, steps=range(0, 1000, 50)):
    published = []
    for s in steps:
        b.report(task=0.3, style=0.1, count=8)
        published.append(b.step(s))
    return published


def test_observing_balancer_applies_half_half_and_publishes_the_schedule():
    applied, observed = _publish_over(make(total_steps=1000)), _publish_over(make(total_steps=1000, apply_weights=False))
    assert [(w.task, w.style) for w in observed] == [(0.5, 0.5)] * len(observed)
    assert [(w.scheduled_task, w.scheduled_style, w.phase, w.version) for w in observed] == [
        (w.task, w.style, w.phase, w.version) for w in applied]
    assert [(w.scheduled_task, w.scheduled_style) for w in applied] == [(w.task, w.style) for w in applied]
    assert observed[-1].scheduled_task == pytest.approx(0.25 / (0.25 + 0.75)) and observed[-1].phase == "adaptive"


def test_observing_is_part_of_the_fingerprint_and_survives_a_state_round_trip():
    assert BalancerConfig(apply_weights=False).fingerprint() != BalancerConfig().fingerprint()
    b = make(total_steps=1000, apply_weights=False)
    _publish_over(b)
    c = make(total_steps=1000, apply_weights=False)
    c.load_state_dict(b.state_dict())
    assert c.published == b.published and c.published.task == 0.5 != c.published.scheduled_task
    with pytest.raises(BalancerError, match="config_fingerprint"):
        make(total_steps=1000).load_state_dict(b.state_dict())


def test_bad_apply_weights_refused():
    with pytest.raises(BalancerError, match="apply_weights"):
        BalancerConfig(apply_weights="no")
