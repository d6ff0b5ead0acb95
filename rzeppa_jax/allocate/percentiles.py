"""Percentile estimates as weighted order statistics, with a one-sided confidence bound."""

from __future__ import annotations

import math

import jax
import numpy as np


def _binom_cdf(k: int, n: int, p: float) -> float:
    """P(X <= k), X ~ Binomial(n, p), summed in log space (n up to ~1e5)."""
    if k < 0:
        return 0.0
    if k >= n:
        return 1.0
    lp, lq = math.log(p), math.log1p(-p)
    terms = [math.lgamma(n + 1) - math.lgamma(i + 1) - math.lgamma(n - i + 1) + i * lp
             + (n - i) * lq for i in range(k + 1)]
    m = max(terms)
    return min(1.0, math.exp(m) * sum(math.exp(t - m) for t in terms))


def _betainc(a: float, b: float, x: float) -> float:
    """Regularised incomplete beta I_x(a, b) (jax.scipy's, evaluated once on the host)."""
    return float(jax.scipy.special.betainc(a, b, x))


def quantile_weights(n: int, percentile: float, confidence: float | None):
    """(ranks, weights) of the estimator of the ``percentile`` from n sorted samples.

    confidence None: the Harrell-Davis estimator (Harrell & Davis 1982, Biometrika 69(3)),
    sum_i w_i X_(i) with w_i = I_{i/n}(p (n+1), (1-p)(n+1)) - I_{(i-1)/n}(...): every order
    statistic weighted smoothly, so the estimate's gradient changes little when two samples
    swap ranks (a single interpolated order statistic jumps; the optimiser then sees
    inconsistent curvature), and it is less noisy than the sample percentile.
    confidence c: the distribution-free upper confidence bound, the smallest order
    statistic X_(k) with P(X_(k) >= true percentile) >= c, i.e. P(Binom(n, p) <= k - 1) >= c.
    """
    p = percentile / 100.0
    if confidence is None:
        a, b = p * (n + 1), (1 - p) * (n + 1)
        cdf = np.array([_betainc(a, b, i / n) for i in range(n + 1)])
        w = np.diff(cdf)
        keep = np.flatnonzero(w > 1e-12 * w.max())
        return keep, w[keep] / w[keep].sum()
    for k in range(1, n + 1):
        if _binom_cdf(k - 1, n, p) >= confidence:
            return np.array([k - 1]), np.array([1.0])
    raise ValueError(
        f"{n} samples cannot bound P{percentile:g} from above with {100 * confidence:g} % "
        f"confidence (not even the largest of them); allowed: at least "
        f"{samples_needed(percentile, confidence)} samples, or a lower confidence, or "
        "confidence = None for the plain estimate"
    )


def samples_needed(percentile: float, confidence: float | None) -> int:
    """The fewest samples whose largest bounds the ``percentile`` from above with
    ``confidence``: P(all n below the percentile) = p^n <= 1 - c (2 without a confidence)."""
    if confidence is None:
        return 2
    return max(2, math.ceil(math.log(1.0 - confidence) / math.log(percentile / 100.0)))

