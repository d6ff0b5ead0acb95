"""Percentile estimates as weighted order statistics, with a one-sided confidence bound, and
the distribution-free confidence interval of a percentile from a fresh sample."""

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


def binom_cdf(k: int, n: int, p: float) -> float:
    """P(X <= k), X ~ Binomial(n, p), as the regularised incomplete beta I_{1-p}(n - k, k + 1)
    (one evaluation at any n, where ``_binom_cdf`` sums k + 1 terms)."""
    if k < 0:
        return 0.0
    if k >= n:
        return 1.0
    return _betainc(n - k, k + 1, 1.0 - p)


def _binom_ppf(q: float, n: int, p: float) -> int:
    """The smallest k in 0..n with P(Binomial(n, p) <= k) >= q (bisection on the CDF)."""
    lo, hi = -1, n  # cdf(lo) < q <= cdf(hi) = 1
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if binom_cdf(mid, n, p) >= q:
            hi = mid
        else:
            lo = mid
    return hi


def interval_ranks(n: int, percentile: float, level: float = 0.95) -> tuple[int, int]:
    """1-based ranks (l, u) of the distribution-free confidence interval [X_(l), X_(u)] of the
    ``percentile`` from n independent samples of a continuous distribution: the number of
    samples below the true percentile xi_p is Binomial(n, p), so P(X_(l) > xi_p) =
    P(B <= l - 1) and P(X_(u) < xi_p) = P(B >= u); l and u are chosen so that each is at most
    (1 - level) / 2 (Conover, *Practical Nonparametric Statistics*, 3rd ed., sec. 3.2; the
    coverage is then >= level, exact up to the binomial's discreteness).  u = n + 1 means the
    sample is too small for an upper end (it is +inf); l = 0, for a lower end (-inf)."""
    p, a = percentile / 100.0, (1.0 - level) / 2.0
    lower = _binom_ppf(a, n, p)  # P(B <= lower - 1) < a <= P(B <= lower)
    upper = _binom_ppf(1.0 - a, n, p) + 1  # P(B <= upper - 1) >= 1 - a
    return lower, upper


def percentile_interval(y, percentile: float, level: float = 0.95) -> dict:
    """The sample ``percentile`` of y and its distribution-free ``level`` interval
    (``interval_ranks``).  A +inf in y (a sample that failed) ranks above every value, so it
    can only raise the estimate and the interval (never make them optimistic); an end past
    the sample is +-inf.  Returns {"value", "ci": [lo, hi], "ranks": [l, u], "n"}."""
    y = np.sort(np.asarray(y, float))
    n = y.size
    l_, u_ = interval_ranks(n, percentile, level)
    lo = -np.inf if l_ < 1 else float(y[l_ - 1])
    hi = np.inf if u_ > n else float(y[u_ - 1])
    return {"value": sample_percentile(y, percentile), "ci": [lo, hi],
            "ranks": [int(l_), int(u_)], "n": int(n)}


def sample_percentile(y, percentile: float) -> float:
    """np.percentile of y with failed samples at +inf: a percentile that reaches past the
    largest finite value (into the failures) is +inf, not an interpolation towards them."""
    y = np.asarray(y, float)
    fin = np.isfinite(y)
    v = float(np.percentile(np.where(fin, y, 1e300), percentile))  # inf - inf would be NaN
    return v if fin.any() and v <= y[fin].max() else math.inf
