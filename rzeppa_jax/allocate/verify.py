"""The allocation's verification on fresh joints, and the correction loop that makes it hold.

Each round is a Monte Carlo run of the allocated tolerances (``monte_carlo``: the same
joints as ``rzeppa montecarlo --seed S`` with those tolerances) at every angle, on a seed of
its own, so that no round is judged on the sample that chose its tolerances.  At each angle
it reports the sample percentile and its distribution-free 95 % interval
(``percentiles.percentile_interval``); the target holds only where the interval's upper end
is at or under it, at every angle.  The peak-to-peak is looked for between the samples
(``QuasiStaticSettings(refine=True)``): the 128 samples alone read it low by 6 % on average,
30 % at worst where a ball unloads, which would make the check optimistic.

When a round misses (an upper end above the target) or is needlessly tight (the percentile
at the governing angle under ``1 - slack`` of the target while some tolerance could still be
loosened), the free tolerances are scaled by the factor that brings that round's governing
upper end to ``aim`` x target, where ``aim`` sits halfway between the target and the upper end
of a percentile at ``1 - slack`` of it (the irregularity is close to homogeneous of degree 1
in the tolerances: the optimiser's own assumption, ``optimiser._onto_constraint``), and the
next round checks the result on fresh joints.  The scale aims from the percentile of every
round's joints so far, each scaled to the current tolerances (``pooled_percentile``): after
k rounds its scatter is about 1 / sqrt(k) of one round's, where the homogeneity holds.  Every round,
its seed and its scale are in the report.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from ..montecarlo import monte_carlo, wilson_interval
from ..units import DEG
from .percentiles import percentile_interval, sample_percentile

LEVEL = 0.95  # two-sided: the upper end bounds the percentile with 97.5 % confidence
BASELINE_SAMPLES = 2000  # the baseline's histogram (a figure, not a check)


def verification_settings(settings, metric: str):
    """The solution path of the fresh check: the peak-to-peak refined between the samples
    where the path can (the batched quasi-static engine); the other metrics (an RMS, an order
    amplitude: averages over the revolution, not extremes) are those of the samples."""
    if metric == "peak_to_peak" and hasattr(settings, "refine"):
        return dataclasses.replace(settings, refine=True)
    return settings


def fresh_check(problem, params, settings, spec, seed: int, log, out_dir=None,
                resume: bool = False, n: int | None = None) -> tuple[list, dict]:
    """(per-angle records, per-angle fresh values, dimensionless, a failed joint +inf) of
    ``spec`` on ``n`` (default ``problem.verify_samples``) fresh joints of ``seed``; failed
    joints count above every value, never dropped."""
    n = problem.verify_samples if n is None else n
    target, p = problem.target, problem.percentile
    records, values = [], {}
    for b_deg in problem.betas_deg:
        sub = None if out_dir is None else out_dir / f"seed{seed}_beta{b_deg:g}"
        res = monte_carlo(spec, n, seed, b_deg * DEG, params, settings, metric=problem.metric,
                          out_dir=sub, resume=resume and sub is not None, progress=log.enabled)
        y = np.where(res.ok, res.samples[problem.metric], np.inf)
        est = percentile_interval(y, p, LEVEL)
        k = int(np.sum(y > target))
        records.append({
            "beta_deg": b_deg, "n": int(y.size), "n_failed": int(np.sum(~res.ok)),
            "n_retried": res.summary["n_retried"], "seed": seed,
            "percentile_pct": 100 * est["value"],
            "ci95_pct": [100 * est["ci"][0], 100 * est["ci"][1]],
            "ci95_ranks": est["ranks"],
            "holds": bool(est["ci"][1] <= target),
            "estimate_under_target": bool(est["value"] <= target),
            "fraction_above_target": k / y.size,
            "fraction_above_target_ci95": wilson_interval(k, y.size),
            "allowed_fraction_above": 1 - p / 100,
        })
        values[b_deg] = y  # failed joints as +inf
        log(f"  beta {b_deg:g} deg: P{p:g} {records[-1]['percentile_pct']:.4g} % (95 % "
            f"interval {records[-1]['ci95_pct'][0]:.4g} .. {records[-1]['ci95_pct'][1]:.4g} "
            f"%), target {problem.target_pct:g} %: "
            + ("holds" if records[-1]["holds"] else "does NOT hold"))
    return records, values


def governing(records) -> dict:
    """The record of the governing angle: the one whose interval's upper end is highest."""
    return max(records, key=lambda r: r["ci95_pct"][1])


def correction_factor(records, target: float, slack: float,
                      pooled: dict | None = None) -> tuple[float, str | None]:
    """(scale for the free tolerances, why) after one round, or (1, None) when it holds and is
    not needlessly tight (module docstring).  Holding comes first: where the interval is
    wider than the slack allows (an upper end at the target puts the percentile under
    1 - slack of it), a round that holds is taken as it is.

    pooled: per angle, the percentile of every round's joints so far, each scaled to the
    current tolerances (``pooled_percentile``): the scale then aims from that estimate, of
    k times the joints, with the round's own interval width (the next round is judged on a
    round's joints alone); None: from the round's estimate."""
    gov = governing(records)
    upper, value = gov["ci95_pct"][1] / 100, gov["percentile_pct"] / 100
    if not math.isfinite(upper):
        return 0.8, "the upper end is infinite (failed joints reach into the interval)"
    width = upper / value if value > 0 else 1.0  # the interval's upper end over the estimate
    # halfway between an upper end at the target and a percentile at 1 - slack of it, and
    # at most as far under the target as the upper end is over the estimate's half of it;
    # where a few joints far above the rest hold the interval's upper rank (upper over the
    # estimate past 2: that cap would fall under a half, then under zero), half the target
    aim = max(min(0.5 * (1.0 + (1.0 - slack) * width), 1.0 - 0.5 * (width - 1.0)), 0.5)
    if upper > target:
        why = "the upper end is above the target"
    elif value < (1 - slack) * target and (1 - slack) * width < 1.0:
        why = f"needlessly tight: the percentile is under {1 - slack:g} x the target"
    else:
        return 1.0, None
    # the upper end each angle would have at the current tolerances: estimate x its width
    est = [(pooled[r["beta_deg"]] if pooled else r["percentile_pct"] / 100)
           * r["ci95_pct"][1] / r["percentile_pct"] for r in records]
    if not all(math.isfinite(e) and e > 0 for e in est):
        return aim * target / upper, why
    return aim * target / max(est), why


def pooled_percentile(rounds_values, log_scales, percentile: float) -> float:
    """The percentile of every round's joints at one angle, each round's values times
    exp(log_scales[-1] - log_scales[j]): what its joints would give at the current
    tolerances if the irregularity were homogeneous of degree 1 in them (+inf stays)."""
    return sample_percentile(np.concatenate([v * math.exp(log_scales[-1] - c) for v, c in
                                             zip(rounds_values, log_scales)]), percentile)


def scaled(u, lower, upper, factor: float):
    """log t with the free tolerances (those the scale can move) scaled by ``factor``."""
    free = (u > lower + 1e-12) if factor < 1 else (u < upper - 1e-12)
    return np.clip(np.where(free, u + math.log(factor), u), lower, upper), bool(np.any(free))
