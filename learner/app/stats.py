"""Intervals over a handful of values: the mean with its 95 % Student t half-width, and the Welch interval
of a difference of two means (evaluation episodes, seeds of a grid)."""
from __future__ import annotations

import math
from typing import Sequence

#: Two-sided 95 % Student t quantiles for 1 .. 30 degrees of freedom (beyond: 1.96).
_T975 = (12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179, 2.160, 2.145,
         2.131, 2.120, 2.110, 2.101, 2.093, 2.086, 2.080, 2.074, 2.069, 2.064, 2.060, 2.056, 2.052, 2.048,
         2.045, 2.042)


def t975(df: float) -> float:
    if df < 1:
        return math.nan
    if df >= len(_T975):
        return 1.96
    lo = int(math.floor(df))
    hi = min(lo + 1, len(_T975))
    frac = df - lo
    return _T975[lo - 1] + frac * (_T975[hi - 1] - _T975[lo - 1])


def mean_ci(values: Sequence[float]) -> tuple[float, float, int]:
    """(mean, half-width of the 95 % t interval, n); the half-width is NaN for fewer than 2 values."""
    xs = [float(v) for v in values if v is not None and math.isfinite(float(v))]
    n = len(xs)
    if n == 0:
        return math.nan, math.nan, 0
    m = sum(xs) / n
    if n < 2:
        return m, math.nan, n
    var = sum((x - m) ** 2 for x in xs) / (n - 1)
    return m, t975(n - 1) * math.sqrt(var / n), n


def welch_difference(a: Sequence[float], b: Sequence[float]) -> tuple[float, float]:
    """mean(a) - mean(b) and the half-width of its 95 % Welch interval (NaN with < 2 values a side)."""
    ma, _, na = mean_ci(a)
    mb, _, nb = mean_ci(b)
    if na < 2 or nb < 2:
        return ma - mb, math.nan
    va = sum((x - ma) ** 2 for x in a) / (na - 1) / na
    vb = sum((x - mb) ** 2 for x in b) / (nb - 1) / nb
    se2 = va + vb
    if se2 == 0:
        return ma - mb, 0.0
    df = se2 ** 2 / (va ** 2 / (na - 1) + vb ** 2 / (nb - 1))
    return ma - mb, t975(df) * math.sqrt(se2)
