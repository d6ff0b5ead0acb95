"""Tolerance allocation (issue 7): the optax loop against a closed-form optimum, the real
model's allocation verified on a fresh sample, monotone cost in the target, infeasibility.

The real-model tests share one worker (xdist group) so the three compiled quasi-static
programs (forward, per-sample value and gradient, the verification's Monte Carlo chunk) are
built once.
"""

import io
import math
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import rzeppa_jax as rz
import rzeppa_jax.allocate as al
from rzeppa_jax.cli import main
from _process import cooperating, finished, kill_when

# ----------------------------------------------------------------------------- surrogate


def _surrogate(s, b, a, T, upper=None):
    """Linear sensitivities s, RSS constraint sqrt(sum (s t)^2) <= T, reciprocal costs
    a + b / t.  Lagrange: b_k / t_k^2 = nu s_k^2 t_k / T, so t_k = c (b_k / s_k^2)^(1/3)
    with c from the constraint; a tolerance held at its upper bound u_k leaves
    T^2 - (s_k u_k)^2 to the others."""
    lo = np.full(s.size, 1e-4)
    hi = np.full(s.size, 10.0) if upper is None else np.asarray(upper, float)
    w = (b / s**2) ** (1 / 3)
    fixed = np.zeros(s.size, bool)
    for _ in range(s.size):  # active-set iteration on the upper bounds
        rest = T**2 - np.sum((s[fixed] * hi[fixed]) ** 2)
        c = math.sqrt(rest) / np.sqrt(np.sum((s[~fixed] * w[~fixed]) ** 2))
        t = np.where(fixed, hi, c * w)
        if np.all(t <= hi * (1 + 1e-12)):
            break
        fixed |= t > hi
    cg = jax.jit(jax.value_and_grad(lambda u: jnp.sum(a + b / jnp.exp(u))))
    gg = jax.jit(jax.value_and_grad(lambda u: jnp.sqrt(jnp.sum((s * jnp.exp(u)) ** 2)) / T - 1))

    def cost(u):
        v, g = cg(jnp.asarray(u))
        return float(v), np.asarray(g)

    def cons(u):
        v, g = gg(jnp.asarray(u))
        return np.array([float(v)]), np.asarray(g)[None]

    u0 = np.log(np.full(s.size, 0.3) * T / np.sqrt(np.sum((s * 0.3) ** 2)))
    return cost, cons, u0, np.log(lo), np.log(hi), t


@pytest.mark.parametrize("method", ["lbfgs", "adam"])
@pytest.mark.parametrize("case", [0, 1, 2])
def test_surrogate_reaches_closed_form_optimum(method, case):
    rng = np.random.default_rng(case)
    s = rng.uniform(0.1, 3.0, 5)
    b = rng.uniform(0.2, 3.0, 5)
    a, T = 0.5, 1.0
    upper = None
    if case == 2:  # the least sensitive tolerance capped below its free optimum
        free = _surrogate(s, b, a, T)[-1]
        k = int(np.argmin(s))
        upper = np.full(5, 10.0)
        upper[k] = 0.5 * free[k]
    cost, cons, u0, lo, hi, t_star = _surrogate(s, b, a, T, upper)
    # tight stopping: the defaults stop where the real model's percentile wanders (~2e-4 in
    # cost), and the cost is flat to second order along the constraint, so pinning t to 1 %
    # needs cost steady to 1e-4 and log t to 2e-3
    tight = dict(rtol=1e-4, xtol=2e-3)
    st = al.OptimiserSettings.lbfgs(max_iter=200, **tight) if method == "lbfgs" else \
        al.OptimiserSettings.adam(max_iter=300, **tight)
    res = al.minimise(cost, cons, u0, lo, hi, st)
    t = np.exp(res.u)
    c_star = np.sum(a + b / t_star)
    assert res.converged, res.reason
    # the criterion: within 1 % in t and in cost (measured <= 0.14 %)
    assert np.max(np.abs(t / t_star - 1)) < 1e-2
    assert abs(np.sum(a + b / t) / c_star - 1) < 1e-2
    # the returned point meets the constraint (the last step scales onto it)
    assert cons(res.u)[0][0] <= 0.0


def test_surrogate_with_two_constraints_takes_the_worst():
    """Two RSS constraints (two 'angles'); the tighter one governs and the optimum is that
    one's closed form, the other inactive with a zero multiplier."""
    rng = np.random.default_rng(7)
    s = rng.uniform(0.5, 2.0, 4)
    b = rng.uniform(0.5, 2.0, 4)
    T = 1.0
    cost, cons1, u0, lo, hi, t_star = _surrogate(1.5 * s, b, 0.5, T)  # governing: 1.5 s

    gg = jax.jit(jax.jacrev(lambda u: jnp.stack([
        jnp.sqrt(jnp.sum((1.5 * s * jnp.exp(u)) ** 2)) / T - 1,
        jnp.sqrt(jnp.sum((s * jnp.exp(u)) ** 2)) / T - 1])))
    fg = jax.jit(lambda u: jnp.stack([jnp.sqrt(jnp.sum((1.5 * s * jnp.exp(u)) ** 2)) / T - 1,
                                      jnp.sqrt(jnp.sum((s * jnp.exp(u)) ** 2)) / T - 1]))

    def cons(u):
        return np.asarray(fg(jnp.asarray(u))), np.asarray(gg(jnp.asarray(u)))

    res = al.minimise(cost, cons, u0, lo, hi,
                      al.OptimiserSettings.adam(max_iter=300, rtol=1e-4, xtol=2e-3))
    assert np.max(np.abs(np.exp(res.u) / t_star - 1)) < 1e-2  # the 1 %
    assert res.multipliers[1] == 0.0  # inactive: sqrt(sum (s t)^2) = T / 1.5


# ----------------------------------------------------------------------------- pieces


def test_upper_confidence_rank_covers():
    """The distribution-free bound: X_(k) >= the true percentile with probability >= c.
    Checked by simulation on uniform samples (true P90 = 0.9): 20000 draws give a binomial
    standard error of 0.003 on the coverage, so 0.01 below c would be a real miss."""
    n, p, c = 40, 90.0, 0.8
    ranks, w = al.quantile_weights(n, p, c)
    assert w.tolist() == [1.0]
    rng = np.random.default_rng(0)
    x = np.sort(rng.uniform(size=(20000, n)), axis=1)
    coverage = np.mean(x[:, ranks[0]] >= 0.9)
    assert coverage >= c - 0.01
    # and the next lower rank does not cover: k is the smallest
    assert np.mean(x[:, ranks[0] - 1] >= 0.9) < c
    # the plain estimate (Harrell-Davis): weights sum to 1; on uniform samples its mean is
    # sum w_i i / (n + 1) = p exactly for the Beta(p (n+1), (1-p)(n+1)) kernel's mean, up
    # to the discretisation of the kernel into n cells (~1 / (2n) = 0.0125 here)
    r2, w2 = al.quantile_weights(n, p, None)
    assert abs(np.sum(w2) - 1) < 1e-12
    assert abs(np.mean(x[:, r2] @ w2) - 0.9) < 0.0125
    with pytest.raises(ValueError, match="allowed: at least 299 samples"):
        al.quantile_weights(100, 99.0, 0.95)


def test_percentile_interval_covers():
    """The fresh check's distribution-free 95 % interval [X_(l), X_(u)] of a percentile covers
    the true one with probability >= 0.95, and each end misses by at most 2.5 %: checked by
    simulation (uniform samples, true P90 = 0.9, n = 2,000 as in the real test below; 4,000
    draws give a binomial standard error of 0.0034 on the coverage and 0.0025 on each tail,
    so the bounds 0.95 - 0.01 and 0.025 + 0.0075 are three standard errors).  The ranks
    are those of the normal approximation n p +- 1.96 sqrt(n p (1 - p)) (+1 for the upper,
    a 1-based rank past the count) to within one rank (the binomial's skew at n p (1 - p) =
    99 moves its 2.5 % points by less than one)."""
    from rzeppa_jax.allocate.percentiles import interval_ranks, percentile_interval

    n, p = 2000, 90.0
    lo, hi = interval_ranks(n, p)
    half = 1.96 * math.sqrt(n * 0.9 * 0.1)
    assert abs(lo - (n * 0.9 - half)) <= 1 and abs(hi - (n * 0.9 + half + 1)) <= 1
    lo4, hi4 = interval_ranks(10_000, 99.0)  # the default check of a P99
    half = 1.96 * math.sqrt(10_000 * 0.99 * 0.01)
    assert abs(lo4 - (9900 - half)) <= 1 and abs(hi4 - (9900 + half + 1)) <= 1
    x = np.sort(np.random.default_rng(1).uniform(size=(4000, n)), axis=1)
    below, above = x[:, hi - 1] < 0.9, x[:, lo - 1] > 0.9
    assert np.mean(~below & ~above) >= 0.95 - 0.01
    assert np.mean(below) <= 0.025 + 0.0075 and np.mean(above) <= 0.025 + 0.0075
    # a failed joint (+inf) ranks above every value: the upper end can only rise with it,
    # and it is +inf once the failures reach rank u (never optimistic)
    y = np.random.default_rng(2).uniform(size=n)
    base = percentile_interval(y, p)
    assert base["ranks"] == [lo, hi] and base["ci"][0] <= base["value"] <= base["ci"][1]
    y_failed = np.where(y > 0.95, np.inf, y)  # ~5 % failed: into the P90's upper end
    worse = percentile_interval(y_failed, p)
    assert worse["ci"][1] >= base["ci"][1]
    assert percentile_interval(np.where(y > 0.85, np.inf, y), p)["ci"][1] == np.inf
    # too few joints for an upper end at all: it is +inf, not the largest sample
    assert percentile_interval(np.arange(20.0), 99.0)["ci"][1] == np.inf


def _round(p, upper):
    return [{"beta_deg": 15.0, "percentile_pct": p, "ci95_pct": [0.9 * p, upper]}]


def test_correction_factor_tightens_loosens_and_stops():
    """The correction loop's rule (verify module docstring), on records with a target of
    0.1 %, slack 0.05: each factor is the one that brings the governing upper end to aim x
    the target, aim halfway between 1 and (1 - slack) x (upper / estimate), capped so that
    the aim stays under the target by half the interval's upper half-width."""
    from rzeppa_jax.allocate.verify import correction_factor

    T = 1e-3
    f, why = correction_factor(_round(0.1, 0.102), T, 0.05)  # misses
    aim = 0.5 * (1 + 0.95 * 1.02)
    assert why == "the upper end is above the target" and abs(f - aim / 1.02) < 1e-12
    f, why = correction_factor(_round(0.08, 0.0816), T, 0.05)  # holds, needlessly tight
    assert "needlessly tight" in why and abs(f - aim / 0.816) < 1e-12 and f > 1
    f, why = correction_factor(_round(0.097, 0.0989), T, 0.05)  # holds, in the window
    assert (f, why) == (1.0, None)
    # an interval wider than the slack: a round that holds is kept as it is, and a miss
    # aims under the target by half the upper half-width (here 3 %)
    assert correction_factor(_round(0.09, 0.0963), T, 0.05) == (1.0, None)
    f, _ = correction_factor(_round(0.1, 0.106), T, 0.05)
    assert abs(f * 0.106 / 0.1 - 0.97) < 1e-12
    # the governing angle is the one with the highest upper end, not the highest estimate
    recs = _round(0.097, 0.0985) + [{"beta_deg": 5.0, "percentile_pct": 0.096,
                                     "ci95_pct": [0.09, 0.1005]}]
    assert correction_factor(recs, T, 0.05)[1] == "the upper end is above the target"
    f, why = correction_factor(_round(0.09, np.inf), T, 0.05)
    assert f == 0.8 and "infinite" in why
    # a few joints far above the rest hold the upper rank (measured on the clearance model:
    # P99 0.111 %, upper end 3.197 %): the upper end is aimed at half the target, a factor
    # in (0, 1), where the cap alone gave a negative aim (and a math domain error)
    f, _ = correction_factor(_round(0.111, 3.197), T, 0.05)
    assert abs(f - 0.5 * 0.1 / 3.197) < 1e-12
    # pooled: the aim comes from the estimate of every round's joints scaled to the current
    # tolerances, with the round's own width (upper / estimate = 1.02 here)
    f, _ = correction_factor(_round(0.1, 0.102), T, 0.05, pooled={15.0: 0.00098})
    assert abs(f - aim * T / (0.00098 * 1.02)) < 1e-12


def test_pooled_percentile_scales_each_round_to_the_current_tolerances():
    """Joints of a degree-1 homogeneous irregularity: round j's values at scale s_j are
    s_j y_j, so scaled to the current s they are s y_j, and the pooled percentile is that of
    all the s y_j together (exact to round-off); a failed joint stays above every value."""
    from rzeppa_jax.allocate.verify import pooled_percentile

    rng = np.random.default_rng(3)
    y0, y1 = rng.uniform(size=500), rng.uniform(size=700)
    logs = [0.0, math.log(0.9), math.log(0.9 * 1.05)]
    s = math.exp(logs[-1])
    rounds = [y0 * 1.0, y1 * 0.9, y0[:300] * s]
    want = np.percentile(np.concatenate([y0, y1, y0[:300]]) * s, 90.0)
    assert abs(pooled_percentile(rounds, logs, 90.0) / want - 1) < 1e-14
    with_failed = [np.where(y0 > 0.5, np.inf, y0)]  # half failed: P90 among the failures
    assert pooled_percentile(with_failed, [0.0], 90.0) == math.inf


def test_iso_classes_and_costs():
    assert al.iso_class("inner_groove_radius", 0.3) == "m"
    assert al.iso_class("inner_groove_radius", 0.25) == "f"
    assert al.iso_class("inner_groove_radius", 0.1) == "< f"
    assert al.iso_class("cage_flatness", 1.2) == "v"
    assert al.iso_class("inner_groove_inclination", 0.6) == "m"  # f = m = 30' for angles
    c = al.CostModel("reciprocal", 0.5, 0.1)
    assert abs(float(c(0.2)) - 1.0) < 1e-15
    e = al.CostModel("exponential", 0.5, 2.0, 5.0)
    assert abs(float(e(0.2)) - (0.5 + 2 * math.exp(-1))) < 1e-15
    with pytest.raises(ValueError, match="m > 0"):
        al.CostModel("exponential", 0.5, 1.0)
    with pytest.raises(ValueError, match="allowed: reciprocal, exponential"):
        al.CostModel("linear", 0.5, 1.0)
    with pytest.raises(ValueError, match="b = 0"):
        al.CostModel("reciprocal", 0.5, 0.0)


def test_clearance_model_caps_the_groove_radius_bounds_by_its_play():
    """The clearance model's radial play (0.02 mm) bounds the sum of the two groove-radius
    tolerances (``groove_radius_limit``: a shallow groove past the play is an interference
    fit, docs/guides/clearance.md): 0.01 mm each when both are allocated, 0.02 mm for one
    alone; the other bounds and the paper's springs (ISO class m, 0.3 mm) are untouched; a
    lower bound at the cap is refused with the reason."""
    from rzeppa_jax.allocate.driver import _radius_bounds
    from rzeppa_jax.contact import ClearanceContact

    clearance = rz.JointParams(contact=ClearanceContact())
    both, note = _radius_bounds(al.AllocationProblem(), clearance)
    assert both.upper["inner_groove_radius"] == pytest.approx(0.01, rel=1e-12)
    assert both.upper["outer_groove_radius"] == pytest.approx(0.01, rel=1e-12)
    assert both.upper["cage_flatness"] == al.AllocationProblem().upper["cage_flatness"]
    assert "0.02 mm" in note
    one, _ = _radius_bounds(al.AllocationProblem(fields=("inner_groove_radius",)), clearance)
    assert one.upper["inner_groove_radius"] == pytest.approx(0.02, rel=1e-12)
    paper, none = _radius_bounds(al.AllocationProblem(), rz.JointParams())
    assert none is None and paper.upper["inner_groove_radius"] == 0.3
    with pytest.raises(ValueError, match="lower bound of inner_groove_radius_mm = 0.01 mm"):
        _radius_bounds(al.AllocationProblem(lower={"inner_groove_radius": 0.01}), clearance)


@pytest.mark.parametrize("kw, match", [
    ({"target_pct": 0.0}, "target"),
    ({"percentile": 100.0}, "percentile"),
    ({"betas_deg": (25.0,)}, "beta"),
    ({"fields": ("cage_flatness", "groove_depth")}, "field"),
    ({"lower": {"cage_flatness": 0.5}, "upper": {"cage_flatness": 0.1}}, "0 < lower < upper"),
    ({"n_samples": 16, "percentile": 99.0, "confidence": 0.9},
     "n_samples = 16; allowed: an integer >= 230"),
    ({"seed": 3, "verify_seed": 3}, "independent"),
    ({"seed": 5, "verify_seed": 3}, "independent"),  # round 2 of the check would use seed 5
    ({"max_corrections": -1}, "max_corrections = -1; allowed: an integer >= 0"),
    ({"slack": 1.0}, "slack = 1.0; allowed: a number in \\(0, 1\\)"),
    # 1 - 0.99^n >= 0.975 needs n >= 368 for the fresh P99's interval to have an upper end
    ({"verify_samples": 300}, "verify_samples = 300; allowed: an integer >= 368"),
])
def test_problem_rejects_bad_input(kw, match):
    with pytest.raises(ValueError, match=match):
        al.AllocationProblem(**kw)


# ----------------------------------------------------------------------------- real model
# 15 deg, P80, 16 samples bounded from above with 90 % confidence (the largest of 16:
# 1 - 0.8^16 = 0.97), verified on 64 fresh samples: the smallest problem whose answer means
# something.  (The bound holds for a fixed t; an optimised t is chosen partly for its luck on
# those 16 samples, so the confidence must be generous: with P90 and the largest of 16,
# 81 %, the fresh P90 missed by 2-4 % after both Adam and L-BFGS.)  Few iterations: the
# claims tested do not need the optimum.
REAL = dict(percentile=80.0, betas_deg=(15.0,), n_samples=16, confidence=0.9,
            verify_samples=64)
REAL_OPT = al.OptimiserSettings(max_iter=6)


@pytest.fixture(scope="module")
def real_allocations():
    out = {}
    for target in (0.1, 0.06):
        out[target] = al.allocate(al.AllocationProblem(target_pct=target, **REAL),
                                  optimiser=REAL_OPT)
    return out


@pytest.mark.xdist_group("allocation")
@pytest.mark.slow  # stage 2: two real allocations (8.4 min cold with the compile, 2026-12-20)
def test_real_allocation_meets_target_on_fresh_sample(real_allocations):
    for target, res in real_allocations.items():
        rep = res.report
        # the optimisation sample's bound meets the target (the last step lands on it)
        assert rep["constraint_pct"]["15"] <= target * (1 + 1e-12)
        v = rep["verification"][0]
        assert v["n"] == 64 and v["n_failed"] == 0
        assert v["holds"], v  # fresh P80 <= target
        assert v["percentile_pct"] <= target
        # every tolerance within its bounds
        for r in rep["tolerances"]:
            assert r["lower"] * (1 - 1e-9) <= r["tolerance"] <= r["upper"] * (1 + 1e-9)
        assert rep["constraint_pct"]["15"] > 0.9 * target  # the constraint binds


@pytest.mark.xdist_group("allocation")
@pytest.mark.slow  # stage 2: uses the two real allocations
def test_tighter_target_never_costs_less(real_allocations):
    loose, tight = real_allocations[0.1].report, real_allocations[0.06].report
    assert tight["cost"] > loose["cost"]
    # and the cheapest joint meeting 0.06 % is at least as tight everywhere that matters:
    # the cost is a sum of decreasing functions, so some tolerance must have tightened
    assert any(t["tolerance"] < l_["tolerance"]
               for t, l_ in zip(tight["tolerances"], loose["tolerances"]))


@pytest.mark.xdist_group("allocation")
@pytest.mark.slow  # stage 2: the allocation's value-and-gradient program (~1.5 min cold)
def test_infeasible_target_says_tightest_achievable():
    """1e-3 % at P80 is below what 5 um / 0.01 deg allow (~3-5e-3 %): a clear error with the
    tightest achievable value, not a silent non-answer."""
    with pytest.raises(al.InfeasibleTarget, match="tightest achievable P80 is") as e:
        al.allocate(al.AllocationProblem(target_pct=1e-3, **REAL), optimiser=REAL_OPT)
    assert 1e-3 < e.value.tightest < 1e-2


# Issue 24, must-show 2 (default suite): a P90 allocation checked on 2,000 fresh joints, and
# the correction loop from a start that misses.  64 angles a revolution (the refined check
# looks between them): half the 128's time for the same claims; 32 optimisation samples and 4
# iterations: the loop under test corrects whatever the optimiser leaves.  Slack 0.1: on 2,000
# joints a P90's estimate has a standard deviation of ~0.9 % (its 95 % interval is +-1.8 %),
# and its upper end sits 2.1 % over it, so the default slack's window (P90 in 0.95 .. 0.979 x
# the target) is +-1.6 sigma wide: one round in ~8 would land outside it by chance alone
# (measured: rounds 2-4 of one run at 0.935, 0.943, 0.955); 0.1 gives +-3.3 sigma.
P90 = dict(percentile=90.0, betas_deg=(15.0,), n_samples=32, verify_samples=2000, slack=0.1)
P90_SETTINGS = dict(samples_per_revolution=64)


@pytest.fixture(scope="module")
def p90_allocation():
    from rzeppa_jax.quasistatic import QuasiStaticSettings

    return al.allocate(al.AllocationProblem(target_pct=0.1, **P90),
                       settings=QuasiStaticSettings(**P90_SETTINGS),
                       optimiser=al.OptimiserSettings(max_iter=4))


@pytest.mark.xdist_group("allocation-p90")
def test_p90_allocation_holds_by_the_upper_bound_on_fresh_joints(p90_allocation):
    """The report says "holds" only where the distribution-free 95 % interval's upper end of
    the fresh P90 (2,000 joints, ranks 1,773 .. 1,827) is under the target; every round is on
    joints of its own seed (none the optimisation's), and the answer is the optimiser's
    tolerances scaled by the recorded corrections (exactly: the free ones, in log space)."""
    from rzeppa_jax.allocate.percentiles import interval_ranks, percentile_interval
    from rzeppa_jax.allocate.verify import correction_factor

    res, rep = p90_allocation, p90_allocation.report
    T = 0.1
    assert rep["target_holds_on_fresh_sample"] is True
    rounds = rep["verification_rounds"]
    seeds = [r["seed"] for r in rounds]
    assert len(set(seeds)) == len(seeds) and rep["problem"]["seed"] not in seeds
    last = rounds[-1]["verification"][0]
    assert last["n"] == 2000 and last["ci95_ranks"] == list(interval_ranks(2000, 90.0))
    assert last["ci95_pct"][1] <= T and last["holds"]
    # the record is the interval of the fresh values themselves (failures at +inf)
    y = np.concatenate([res.verification[15.0] / 100, np.full(last["n_failed"], np.inf)])
    est = percentile_interval(y, 90.0)
    assert abs(100 * est["ci"][1] - last["ci95_pct"][1]) <= 1e-12 * T
    # the loop stopped by its rule, not by running out of rounds: the last round holds and
    # is not needlessly tight (P90 >= 0.9 x the target), or its interval is too wide to be
    f, why = correction_factor(rounds[-1]["verification"], T / 100, rep["problem"]["slack"])
    assert why is None and f == 1.0
    w = last["ci95_pct"][1] / last["percentile_pct"]
    assert last["percentile_pct"] >= 0.9 * T or 0.9 * w >= 1.0
    assert rep["margin"]["upper_over_target"] <= 1.0
    # tolerances: the optimiser's, times the product of the scales (all five are free here)
    t_opt = np.asarray(rep["optimised_tolerances"])
    t = np.array([r["tolerance"] for r in rep["tolerances"]])
    scale = math.prod(r["scale"] for r in rounds)
    free = np.array([r["at_bound"] is None for r in rep["tolerances"]])
    assert np.allclose(t[free], t_opt[free] * scale, rtol=1e-12)


@pytest.mark.xdist_group("allocation-p90")
def test_correction_loop_brings_a_missing_start_under_the_target(p90_allocation):
    """Forced to miss: the allocated tolerances loosened by 10 % (a P90 close to homogeneous of
    degree 1 in them then sits ~10 % over the target, far past the interval's ~3 % on 1,000
    joints).  The first round must miss, the loop tighten by what that round measured, and
    a later round, on joints of its own seed, hold by the upper end."""
    from rzeppa_jax.allocate.driver import _Posed, _verify_and_correct
    from rzeppa_jax.allocate.problem import EvaluationStore
    from rzeppa_jax.allocate.verify import correction_factor
    from rzeppa_jax.params import JointParams
    from rzeppa_jax.progress import Log
    from rzeppa_jax.quasistatic import QuasiStaticSettings

    problem = al.AllocationProblem(target_pct=0.1, **{**P90, "verify_samples": 1000})
    posed = _Posed.of(problem)
    t = np.array([r["tolerance"] for r in p90_allocation.report["tolerances"]])
    u0 = np.log(t * 1.1 * posed.fac)
    u, rounds, values = _verify_and_correct(
        posed, JointParams(), QuasiStaticSettings(**P90_SETTINGS), u0, EvaluationStore(),
        False, Log(False))
    first, last = rounds[0]["verification"][0], rounds[-1]["verification"][0]
    assert not first["holds"] and first["ci95_pct"][1] > 0.1
    assert len(rounds) >= 2 and last["holds"] and last["ci95_pct"][1] <= 0.1
    # the first correction is the factor the first round's numbers give, and it tightens
    f, why = correction_factor(rounds[0]["verification"], 1e-3, problem.slack)
    # (after one round the pooled estimate is that round's own: equal to round-off)
    assert abs(rounds[1]["scale"] / f - 1) < 1e-12 and f < 1 and rounds[1]["reason"] == why
    assert np.all(u <= u0 + 1e-12)


class _Terminal(io.StringIO):
    def isatty(self):
        return True


@pytest.mark.xdist_group("allocation")
@pytest.mark.slow  # stage 2: uses the two real allocations
def test_killed_allocation_resumes_to_the_uninterrupted_result(real_allocations, tmp_path,
                                                               monkeypatch):
    """Issue 8 #3-4: a run killed midway leaves its whole evaluations on disk and no result;
    --resume replays them and ends, bit for bit, where the uninterrupted run (the fixture's,
    same problem and seed) ended."""
    problem = al.AllocationProblem(target_pct=0.1, **REAL)
    ck = tmp_path / "checkpoint"
    real_eval = al.SampleEvaluator._evaluate
    calls = []

    def killed_after_five(self, *a):  # Ctrl-C during the 6th model evaluation
        if len(calls) == 5:
            raise KeyboardInterrupt
        calls.append(1)
        return real_eval(self, *a)

    monkeypatch.setattr(al.SampleEvaluator, "_evaluate", killed_after_five)
    with pytest.raises(KeyboardInterrupt):
        al.allocate(problem, optimiser=REAL_OPT, checkpoint_dir=ck)
    monkeypatch.undo()
    stored = sorted(p.name for p in ck.iterdir())
    # five whole evaluations, no partial file left behind
    assert stored == [f"eval_{i:05d}.npz" for i in range(5)] + ["manifest.json"]
    with pytest.raises(FileExistsError, match="resume"):  # never silently started over
        al.allocate(problem, optimiser=REAL_OPT, checkpoint_dir=ck)
    with pytest.raises(ValueError, match="differs in problem"):
        al.allocate(al.AllocationProblem(target_pct=0.06, **REAL), optimiser=REAL_OPT,
                    checkpoint_dir=ck, resume=True)
    tty = _Terminal()
    monkeypatch.setattr(sys, "stderr", tty)  # in a terminal: the iteration lines and a bar
    res = al.allocate(problem, optimiser=REAL_OPT, checkpoint_dir=ck, resume=True,
                      progress=True)
    monkeypatch.undo()
    shown = tty.getvalue()
    assert "resuming from 5 stored model evaluations" in shown
    assert "it   0" in shown and "allocation" in shown and "<" in shown  # bar: time left
    rep, ref = res.report, real_allocations[0.1].report
    assert rep["evaluations_from_checkpoint"] == 5
    # identical, not close: the same floats in the same order (exact equality is the claim)
    for key in ("tolerances", "cost", "constraint_pct", "verification", "multipliers",
                "returned_iteration", "iterations", "model_evaluations", "stopping"):
        assert rep[key] == ref[key], key
    assert res.history == real_allocations[0.1].history


def test_cli_allocate_rejects_bad_input(tmp_path):
    """Bad input: one line, exit 2, before any model evaluation (the CLI's full run and its
    files are checked from the example study, tests/test_examples.py)."""
    assert main(["allocate", "--beta", "5,x", "--out", str(tmp_path / "b")]) == 2
    assert main(["allocate", "--target", "-1", "--out", str(tmp_path / "c")]) == 2
    assert main(["allocate", "--samples", "8", "--confidence", "0.95", "--percentile", "99",
                 "--out", str(tmp_path / "d")]) == 2


# --------------------------------------------------------------- several processes
# Issue 22, in the default suite (it asks them there): `rzeppa allocate` as two cooperating
# processes (jax.distributed, Gloo over localhost), against one process.  Each process solves
# its own block of 4 joints of every chunk of 8 with the one-process run's program, loaded,
# not compiled again (the keys of the compilation cache are shared across processes,
# rzeppa_jax._cache), and the P90 allocation's program above (the same 64 angles a
# revolution, in its group: one compile for the three).  Three Adam steps, 12 samples and 20
# fresh joints (17 are the fewest whose P80 interval has an upper end): the claim is that the
# runs agree step for step, which three steps test as six did; 12 samples (3 blocks of 4, the
# third process 0's beside a padding one of process 1) are the fewest above the 11 that bound
# P80 with 90 % confidence (samples_needed), where 16 cost a block more per evaluation.
TWO_ARGS = ["allocate", "--target", "0.1", "--percentile", "80", "--beta", "15", "--samples",
            "12", "--confidence", "0.9", "--verify-samples", "20", "--max-iter", "3",
            "--quiet", "--no-report"]


@pytest.fixture(scope="module")
def two_args(tmp_path_factory):
    """TWO_ARGS with a study file of the P90 test's solver settings (its program)."""
    study = tmp_path_factory.mktemp("study") / "p90_settings.toml"
    study.write_text(f"[solver]\nsamples_per_revolution = "
                     f"{P90_SETTINGS['samples_per_revolution']}\n")
    return TWO_ARGS + ["--config", str(study)]


def _two_processes(args, out, *extra):
    return cooperating([*args, "--out", str(out), *extra])


def _finished(procs):
    for rc, err in finished(procs):
        assert rc == 0, err[-3000:]


@pytest.fixture(scope="module")
def one_and_two(tmp_path_factory, two_args):
    """(one process's folder, two processes' folder) of the same allocation."""
    root = tmp_path_factory.mktemp("processes")
    assert main(two_args + ["--out", str(root / "one")]) == 0  # one process, in-process
    _finished(_two_processes(two_args, root / "two"))
    return root / "one", root / "two"


def _same_allocation(a, b):
    """Two allocation.json files that agree to the bit (the claim of both tests below)."""
    import json

    one, two = (json.loads((d / "allocation.json").read_text()) for d in (a, b))
    for key in ("iterations", "returned_iteration", "model_evaluations", "stopping",
                "cost", "constraint_pct", "verification"):
        assert two[key] == one[key], key
    assert [r["tolerance"] for r in two["tolerances"]] == [
        r["tolerance"] for r in one["tolerances"]]


@pytest.mark.xdist_group("allocation-p90")
def test_two_processes_allocate_what_one_process_allocates(one_and_two):
    """Two processes end where one process ends, to the bit: the same iterations,
    tolerances, cost and fresh check.  Each block is solved by the one-process run's program
    (the same batch of 4, the same joints side by side in it) and everything after the
    solves (the percentiles, their gradients, the Adam steps) is the same arithmetic on the
    same numbers, so nothing may differ; process 0 alone writes the files."""
    one, two = one_and_two
    _same_allocation(one, two)
    # one set of files: process 1 wrote none of its own (the checkpoint is process 0's)
    assert sorted(p.name for p in two.iterdir()) == sorted(p.name for p in one.iterdir())


@pytest.mark.xdist_group("allocation-p90")
def test_a_killed_allocation_process_stops_the_other_and_resume_completes(one_and_two, two_args,
                                                                          tmp_path):
    """Process 1 SIGKILLed after two model evaluations: process 0 exits 1 within a bounded
    time with one line that says what happened and to --resume (no traceback); both started
    again with --resume replay the stored evaluations and end where the uninterrupted run
    ended, to the bit."""
    import time

    out = tmp_path / "run"
    ck = out / "checkpoint"
    p0, p1 = _two_processes(two_args, out)
    kill_when(p1, lambda: len(list(ck.glob("eval_*.npz"))) >= 2, timeout=900, poll=0.05)
    killed_at = time.monotonic()
    # bound: process 0's next exchange with process 1 fails at once (the closed socket), at
    # worst after the coordination service's heartbeat time-out (distributed.HEARTBEAT_S,
    # 30 s) plus the evaluation in flight (~2 s): 60 s leaves it twice that
    _, err = p0.communicate(timeout=60)
    assert time.monotonic() - killed_at < 60.0
    assert p0.returncode == 1, err[-3000:]
    lines = [ln for ln in err.splitlines() if ln.startswith("rzeppa:")]
    assert len(lines) == 1, err[-3000:]
    assert "another process stopped" in lines[0] and "--resume" in lines[0], lines[0]
    assert "Traceback" not in err and "Check failure" not in err, err[-3000:]
    assert not (out / "allocation.json").exists()
    _finished(_two_processes(two_args, out, "--resume"))
    _same_allocation(one_and_two[1], out)
