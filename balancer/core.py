"""The reward balancer: EMAs of the reported reward magnitudes -> bounded, normalised, phased task/style
weights. Pure Python: no I/O, no Ray, no numpy."""
from __future__ import annotations

import math
import numbers
from collections.abc import Mapping
from typing import Any

from protocol.records import Weights

from .config import INT_LIMIT, BalancerConfig, BalancerError, BalancerLimitError

PHASES = ("initial", "transition", "adaptive", "fixed")
STATE_FORMAT = 2

# key -> type of every entry of RewardBalancer.state_dict()
_STATE_TYPES: dict[str, type] = {
    "format": int,
    "config_fingerprint": str,
    "ma_task": float,
    "ma_style": float,
    "reports_accepted": int,
    "transitions_reported": int,
    "last_step": int,
    "next_refresh": int,
    "published_task": float,
    "published_style": float,
    "published_version": int,
    "published_phase": str,
    "published_step": int,
    "published_scheduled_task": float,
    "published_scheduled_style": float,
}
#: Keys a format-1 state (saved before the balancer could observe without applying) lacks.
_FORMAT_2_KEYS = ("published_scheduled_task", "published_scheduled_style")


def _real(name: str, value: Any) -> float:
    if type(value) is float and math.isfinite(value):  # the common case, without the abc checks below
        return value
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise BalancerError(f"{name} must be a real number, got {type(value).__name__} {value!r}")
    try:
        out = float(value)
    except (OverflowError, ValueError) as exc:
        raise BalancerError(f"{name}={value!r} is not representable as a float ({exc})") from None
    if not math.isfinite(out):
        raise BalancerError(f"{name} must be finite, got {out!r}")
    return out


def _integer(name: str, value: Any) -> int:
    if type(value) is int:
        return value
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise BalancerError(f"{name} must be an int, got {type(value).__name__} {value!r}")
    return int(value)


def _clip(x: float, lo: float, hi: float) -> float:
    return min(max(x, lo), hi)


class RewardBalancer:
    """Adapts the task/style reward weights to the reported reward magnitudes.

    Semantics:

    - `report`: values must be finite, >= 0, `count` >= 1. The first accepted
      report sets `MA_task = task`, `MA_style = style`; every later one applies
      `MA = alpha * MA + (1 - alpha) * value` (one update per report).
    - Computed weights, from the current MAs:
      `wt = clip(MA_style / (MA_task + MA_style), w_min, w_max)`,
      `ws = clip(MA_task / (MA_task + MA_style), w_min, w_max)`, then
      `(wt, ws) / (wt + ws)`. Before any report, or if both MAs are 0, the
      computed weights are the initial 0.5 / 0.5.
    - Weights are refreshed at steps 0, `update_interval`, `2*update_interval`, ...
      (at the first `step(s)` call with `s` at or past the next refresh step);
      between refreshes `step` returns the last published weights unchanged.
      `version` grows by one at each refresh. `s` must not go backwards.
    - What a refresh publishes, with progress `p = s / total_steps`: schedule
      `"fixed"`: always `fixed_task_weight` / `1 - fixed_task_weight` (0.5 / 0.5 by
      default: the AMP baseline). `"ema"`: the computed
      weights from step 0 on. `"phased"`: 0.5 / 0.5 while `p < warmup_end`;
      `(1 - lam) * 0.5 + lam * computed` with
      `lam = (p - warmup_end) / (transition_end - warmup_end)` while
      `p < transition_end`; the computed weights after. `phase` is
      `"initial"`, `"transition"` or `"adaptive"` (always `"fixed"` for the
      fixed schedule). That is the published `scheduled_task`/`_style`; the
      weights to apply (`task`/`style`) are the same, or 0.5 / 0.5 with
      `config.apply_weights` off (the schedule observed, not applied).
    - A rejected report (NaN, infinite, negative, a magnitude over
      `config.max_magnitude`, count < 1 or over `config.max_count`, a
      `transitions_reported` that would pass 2**53 - 1, wrong types incl. bool)
      raises a clear BalancerError (subclass ValueError; BalancerLimitError for
      the limits) and leaves the state exactly as it was. The MAs stay within
      `[0, max_magnitude]`, and a saved state whose MAs are not is refused.

    Choices made here:

    - The first refresh (the first `step` call, normally `step(0)`) publishes
      version 1. Before it, `published` is a placeholder
      `Weights(0.5, 0.5, version=0, phase="initial", step=0)` (the fixed
      schedule's own weights and phase `"fixed"` for that schedule). A report
      message's `weights_version` 0 therefore means "no weights received yet".
    - The `"ema"` schedule always reports phase `"adaptive"`.
    - If `warmup_end == transition_end` there is no transition: the phased
      schedule goes straight from "initial" to "adaptive".
    - `w_max` (default 5.0) can never bind: each raw weight is a ratio <= 1
      and w_min <= w_max. This follows the paper's spec and is kept on purpose.
    - `count` is only checked and summed (`transitions_reported`); every
      report updates the EMA once, whatever its count.
    - `step` raises BalancerError for a non-int, negative or over 2**53 - 1 `s`,
      or one smaller than the previous call's. The state stays as it was.
    """

    def __init__(self, config: BalancerConfig | None = None) -> None:
        if config is None:
            config = BalancerConfig()
        if not isinstance(config, BalancerConfig):
            raise BalancerError(f"config must be a BalancerConfig, got {type(config).__name__}")
        self._cfg = config
        self._ma_task = 0.0
        self._ma_style = 0.0
        self._reports = 0
        self._transitions = 0
        self._last_step = -1  # -1: step() not called yet
        self._next_refresh = 0
        if config.schedule == "fixed":
            self._published = Weights(*self._fixed_weights(), 0, "fixed", 0)
        else:
            self._published = Weights(0.5, 0.5, 0, "initial", 0)

    # ---------------------------------------------------------------- reads
    @property
    def config(self) -> BalancerConfig:
        return self._cfg

    @property
    def ma_task(self) -> float:
        """EMA of the reported mean |r_task| (0.0 before any report)."""
        return self._ma_task

    @property
    def ma_style(self) -> float:
        """EMA of the reported mean |r_style| (0.0 before any report)."""
        return self._ma_style

    @property
    def reports_accepted(self) -> int:
        return self._reports

    @property
    def transitions_reported(self) -> int:
        """Sum of ``count`` over the accepted reports."""
        return self._transitions

    @property
    def next_refresh(self) -> int:
        """The step at or after which the next ``step`` call refreshes."""
        return self._next_refresh

    @property
    def published(self) -> Weights:
        """The last published weights (version 0 placeholder before any step)."""
        return self._published

    @property
    def computed(self) -> tuple[float, float]:
        """``(task, style)`` weights computed from the current MAs."""
        mt, ms = self._ma_task, self._ma_style
        if self._reports == 0 or (mt == 0.0 and ms == 0.0):
            return 0.5, 0.5
        total = mt + ms
        if math.isinf(total):  # both MAs near float max: rescale, same ratios
            mt, ms = mt / 2.0, ms / 2.0
            total = mt + ms
        cfg = self._cfg
        wt = _clip(ms / total, cfg.w_min, cfg.w_max)
        ws = _clip(mt / total, cfg.w_min, cfg.w_max)
        return wt / (wt + ws), ws / (wt + ws)

    # -------------------------------------------------------------- updates
    def check_report(self, task: float, style: float, count: int) -> tuple[float, float, int]:
        """``(task, style, count)`` as ``report`` would take them; BalancerError if it would refuse them.
        Changes nothing."""
        t = _real("task", task)
        s = _real("style", style)
        n = _integer("count", count)
        if t < 0.0:
            raise BalancerError(f"task must be >= 0 (a mean |r|), got {t!r}")
        if s < 0.0:
            raise BalancerError(f"style must be >= 0 (a mean |r|), got {s!r}")
        limit = self._cfg.max_magnitude
        for name, value in (("task", t), ("style", s)):
            if value > limit:
                raise BalancerLimitError(f"{name} {value!r} is over the limit BalancerConfig.max_magnitude="
                                         f"{limit!r}")
        if n < 1:
            raise BalancerError(f"count must be >= 1, got {n}")
        if n > self._cfg.max_count:
            raise BalancerLimitError(f"count {n} is over the limit BalancerConfig.max_count="
                                     f"{self._cfg.max_count}")
        if self._transitions + n > INT_LIMIT:
            raise BalancerLimitError(f"count {n} would take transitions_reported ({self._transitions}) past "
                                f"2**53 - 1")
        return t, s, n

    def report(self, task: float, style: float, count: int) -> None:
        """Take one report: mean |r_task| and mean |r_style| over ``count`` transitions."""
        t, s, n = self.check_report(task, style, count)
        if self._reports == 0:
            self._ma_task, self._ma_style = t, s
        else:
            a, limit = self._cfg.alpha, self._cfg.max_magnitude
            # A weighted mean of values <= limit is <= limit; the min only undoes rounding, so that a
            # state saved here always loads under the same limit.
            self._ma_task = min(a * self._ma_task + (1.0 - a) * t, limit)
            self._ma_style = min(a * self._ma_style + (1.0 - a) * s, limit)
        self._reports += 1
        self._transitions += n

    def step(self, s: int) -> Weights:
        """Move to learner step ``s``. Refresh if due, and return the published weights."""
        s = _integer("step", s)
        if s < 0:
            raise BalancerError(f"step must be >= 0, got {s}")
        if s > INT_LIMIT:
            raise BalancerLimitError(f"step {s} is over the limit of 2**53 - 1")
        if s < self._last_step:
            raise BalancerError(f"step went backwards: {s} < previous step {self._last_step}")
        self._last_step = s
        if s >= self._next_refresh:
            task, style, phase = self._target(s)
            applied = (task, style) if self._cfg.apply_weights else (0.5, 0.5)
            self._published = Weights(*applied, self._published.version + 1, phase, s, task, style)
            interval = self._cfg.update_interval
            self._next_refresh = (s // interval + 1) * interval
        return self._published

    def _fixed_weights(self) -> tuple[float, float]:
        w = self._cfg.fixed_task_weight
        return w, 1.0 - w

    def _target(self, s: int) -> tuple[float, float, str]:
        cfg = self._cfg
        if cfg.schedule == "fixed":
            return (*self._fixed_weights(), "fixed")
        if cfg.schedule == "ema":
            return (*self.computed, "adaptive")
        p = s / cfg.total_steps
        if p < cfg.warmup_end:
            return 0.5, 0.5, "initial"
        if p < cfg.transition_end:  # implies warmup_end < transition_end
            lam = (p - cfg.warmup_end) / (cfg.transition_end - cfg.warmup_end)
            wt, ws = self.computed
            return (1.0 - lam) * 0.5 + lam * wt, (1.0 - lam) * 0.5 + lam * ws, "transition"
        return (*self.computed, "adaptive")

    # ------------------------------------------------------------ save/load
    def state_dict(self) -> dict[str, Any]:
        """Plain JSON/msgpack-able state (ints, floats, strs) with a config fingerprint."""
        w = self._published
        return {
            "format": STATE_FORMAT,
            "config_fingerprint": self._cfg.fingerprint(),
            "ma_task": self._ma_task,
            "ma_style": self._ma_style,
            "reports_accepted": self._reports,
            "transitions_reported": self._transitions,
            "last_step": self._last_step,
            "next_refresh": self._next_refresh,
            "published_task": w.task,
            "published_style": w.style,
            "published_version": w.version,
            "published_phase": w.phase,
            "published_step": w.step,
            "published_scheduled_task": w.scheduled_task,
            "published_scheduled_style": w.scheduled_style,
        }

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        """Restore a ``state_dict()``. Raises BalancerError, leaving the state
        as it was, on wrong keys, types or values or a different config."""
        if not isinstance(state, Mapping):
            raise BalancerError(f"state must be a mapping, got {type(state).__name__}")
        if state.get("format") == 1 and not any(k in state for k in _FORMAT_2_KEYS):
            state = {**state, "format": STATE_FORMAT, "published_scheduled_task": state.get("published_task"),
                     "published_scheduled_style": state.get("published_style")}
        missing = sorted(set(_STATE_TYPES) - set(state))
        extra = sorted(str(k) for k in state if k not in _STATE_TYPES)
        if missing or extra:
            raise BalancerError(f"state keys wrong: missing {missing}, unexpected {extra}")
        v: dict[str, Any] = {}
        for key, kind in _STATE_TYPES.items():
            value = state[key]
            if kind is float:
                v[key] = _real(f"state[{key!r}]", value)
            elif kind is int:
                v[key] = _integer(f"state[{key!r}]", value)
            elif not isinstance(value, str):
                raise BalancerError(f"state[{key!r}] must be a str, got {type(value).__name__}")
            else:
                v[key] = value

        def check(ok: bool, what: str) -> None:
            if not ok:
                raise BalancerError(f"invalid state: {what}")

        too_big = [k for k, kind in _STATE_TYPES.items() if kind is int and k != "next_refresh"
                   and v[k] > INT_LIMIT]
        check(not too_big, f"{', '.join(too_big)} over 2**53 - 1")
        check(v["next_refresh"] <= INT_LIMIT + self._cfg.update_interval,
              "next_refresh over 2**53 - 1 + update_interval")
        check(v["format"] == STATE_FORMAT, f"format {v['format']} (expected {STATE_FORMAT})")
        check(v["config_fingerprint"] == self._cfg.fingerprint(),
              f"config_fingerprint {v['config_fingerprint']!r} does not match this balancer's "
              f"config ({self._cfg.fingerprint()!r})")
        check(v["ma_task"] >= 0.0 and v["ma_style"] >= 0.0, "negative moving average")
        for key in ("ma_task", "ma_style"):
            check(v[key] <= self._cfg.max_magnitude,
                  f"{key} {v[key]!r} is over the limit BalancerConfig.max_magnitude={self._cfg.max_magnitude!r}")
        check(v["reports_accepted"] >= 0, "reports_accepted < 0")
        check(v["reports_accepted"] > 0 or (v["ma_task"] == 0.0 and v["ma_style"] == 0.0),
              "non-zero moving average with no reports")
        check(v["transitions_reported"] >= v["reports_accepted"],
              "transitions_reported < reports_accepted")
        check(v["last_step"] >= -1, "last_step < -1")
        check(v["next_refresh"] > v["last_step"], "next_refresh <= last_step")
        check(v["next_refresh"] % self._cfg.update_interval == 0,
              "next_refresh is not a multiple of update_interval")
        check(v["published_version"] >= 0, "published_version < 0")
        check(v["published_step"] >= 0, "published_step < 0")
        check(v["published_phase"] in PHASES, f"unknown published_phase {v['published_phase']!r}")

        self._ma_task, self._ma_style = v["ma_task"], v["ma_style"]
        self._reports = v["reports_accepted"]
        self._transitions = v["transitions_reported"]
        self._last_step = v["last_step"]
        self._next_refresh = v["next_refresh"]
        self._published = Weights(v["published_task"], v["published_style"],
                                  v["published_version"], v["published_phase"],
                                  v["published_step"], v["published_scheduled_task"],
                                  v["published_scheduled_style"])
