"""Clopper-Pearson bounds on a violation probability."""
from __future__ import annotations

from scipy.stats import beta


def clopper_pearson_upper(violations: int, n: int, confidence: float = 0.95) -> float:
    """One-sided upper ``confidence`` bound on p from ``violations`` out of ``n`` i.i.d. runs
    (``k = 0``: ``1 - (1 - confidence)^(1/n)``, the 'rule of three' ~ 3/n at 95 %)."""
    if n <= 0:
        return 1.0
    if violations >= n:
        return 1.0
    return float(beta.ppf(confidence, violations + 1, n - violations))


def clopper_pearson_interval(violations: int, n: int, confidence: float = 0.95):
    """Two-sided exact interval."""
    a = 1.0 - confidence
    lo = 0.0 if violations == 0 else float(beta.ppf(a / 2, violations, n - violations + 1))
    hi = 1.0 if violations == n else float(beta.ppf(1 - a / 2, violations + 1, n - violations))
    return lo, hi
