"""``allocate``: the driver that poses the problem, checks it is feasible, runs the optimiser,
verifies the answer on fresh joints and writes the report dict (no files: the CLI writes)."""

from __future__ import annotations

import dataclasses
import math
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from ..errors import N_BALLS
from ..montecarlo import FIELD_KEY, SPEC_KEYS, bootstrap_percentiles, model_hash, wilson_interval
from ..params import JointParams
from ..progress import Log, bar_line
from ..progress import bar as progress_bar
from ..quasistatic import QuasiStaticSettings
from ..units import DEG
from .costs import ISO_2768, baseline_tolerances, iso_class
from .optimiser import OptimiserSettings, minimise
from .problem import (
    AllocationError,
    AllocationProblem,
    AllocationResult,
    EvaluationStore,
    InfeasibleTarget,
    PercentileConstraint,
    SampleEvaluator,
    Variables,
    _check_ok,
    _format_t,
    _standard_samples,
)


@dataclasses.dataclass
class _Posed:
    """The problem in the optimiser's terms: variables, bounds, costs (engineering units)."""

    problem: AllocationProblem
    var: Variables
    E: np.ndarray  # (30, n) expansion of the variables to the flat half-widths
    fac: np.ndarray  # SI per engineering unit of each variable
    fof: list  # the error type of each variable
    lo_eng: np.ndarray
    hi_eng: np.ndarray
    base_eng: np.ndarray
    mult: int  # features per variable
    costs: list

    @classmethod
    def of(cls, problem: AllocationProblem) -> "_Posed":
        var = Variables(tuple(problem.fields), problem.per_groove)
        fof = var.field_of()
        lo_eng = np.array([problem.lower[f] for f in fof])
        hi_eng = np.array([problem.upper[f] for f in fof])
        base_eng = np.clip([baseline_tolerances()[f] for f in fof], lo_eng, hi_eng)
        return cls(problem, var, var.expand(), var.unit_factor(), fof, lo_eng, hi_eng,
                   base_eng, N_BALLS if not problem.per_groove else 1,
                   [problem.costs[f] for f in fof])

    def cost(self, u):
        """Total cost and its gradient in u = log t (SI)."""
        def total(uu):
            te = jnp.exp(uu) / jnp.asarray(self.fac)
            return self.mult * sum(c(te[i]) for i, c in enumerate(self.costs))

        v, g = jax.value_and_grad(total)(jnp.asarray(u))
        return float(v), np.asarray(g)

    @property
    def u_bounds(self):
        return np.log(self.lo_eng * self.fac), np.log(self.hi_eng * self.fac)


def _checked_inputs(problem, params, settings):
    params = JointParams() if params is None else params
    settings = QuasiStaticSettings() if settings is None else settings
    why = settings.allocation_error()
    if why is not None:
        raise TypeError(why)
    for b in problem.betas_deg:
        if not b * DEG < 2 * float(params.groove_inclination):
            raise ValueError(f"beta = {b:g} deg; allowed: below 2 gamma = "
                             f"{2 * float(params.groove_inclination) / DEG:g} deg")
    return params, settings


def _store(checkpoint_dir, resume, problem, optimiser, params, settings, verify,
           baseline_histogram, log) -> EvaluationStore:
    if checkpoint_dir is None:
        return EvaluationStore()
    manifest = {"problem": repr(problem), "optimiser": repr(optimiser),
                "model_hash": model_hash(params, settings), "verify": verify,
                "baseline_histogram": baseline_histogram}
    store = EvaluationStore(checkpoint_dir, manifest, resume)
    if store.loaded:
        log(f"rzeppa: resuming from {store.loaded} stored model evaluations in "
            f"{str(store.dir)!r}")
    return store


def _optimise(posed: _Posed, con: PercentileConstraint, optimiser, log):
    """(u, stopping reason, converged, multipliers, returned iteration, history), after the
    feasibility probes at the bounds."""
    problem, E, target = posed.problem, posed.E, posed.problem.target
    u_lo, u_hi = posed.u_bounds
    q_lo, _ = con(E @ np.exp(u_lo))
    if np.max(q_lo) > target:
        j = int(np.argmax(q_lo))
        raise InfeasibleTarget(
            f"target P{problem.percentile:g} <= {problem.target_pct:g} % is infeasible: with "
            f"every tolerance at its lower bound {_format_t(E @ np.exp(u_lo))} the tightest "
            f"achievable P{problem.percentile:g} is {100 * q_lo[j]:.4g} % (beta = "
            f"{problem.betas_deg[j]:g} deg); loosen the target or lower the bounds",
            tightest=float(100 * np.max(q_lo)),
        )
    try:
        q_hi, _ = con(E @ np.exp(u_hi))
    except AllocationError as e:  # not all samples solved at the upper bounds: not the answer
        log(f"  (at the upper bounds: {e}; optimising)")
        q_hi = np.array([np.inf])
    if np.max(q_hi) <= target:
        return (u_hi, "every tolerance at its upper bound meets the target: the constraint is "
                "inactive", True, np.zeros(len(problem.betas)), 0, [])

    def constraints(u):
        t_si = np.exp(u)
        q, dq_dt = con(E @ t_si)
        # d q / d u_v = sum over the entries of v of (d q / d t_entry) t_entry
        return q / target - 1.0, (dq_dt @ E) * t_si / target

    q_b, _ = con(E @ (posed.base_eng * posed.fac))
    # start on the constraint: Q_p is close to homogeneous of degree 1 in t
    u0 = np.clip(np.log(posed.base_eng * posed.fac) + math.log(target / np.max(q_b)),
                 u_lo, u_hi)
    # in a terminal, a bar over max_iter with the time left (an upper bound: the run may
    # converge sooner) under the iteration lines; in a log, the lines alone
    bar = progress_bar(optimiser.max_iter, "  allocation", "it", log.enabled, leave=False)

    def cb(h):
        line = (f"  it {h['iteration']:3d}  cost {h['cost']:10.4f}  max Q/target "
                f"{1 + max(h['constraints']):8.4f}  step {h['step']:.3g}")
        bar_line(bar, log, line)
        bar.update(1)

    try:
        res = minimise(posed.cost, constraints, u0, u_lo, u_hi, optimiser, cb)
    finally:
        bar.close()
    if not np.isfinite(res.u).all() or res.reason.endswith("no iterate met the constraint"):
        raise AllocationError(f"allocation failed: {res.reason}")
    return res.u, res.reason, res.converged, res.multipliers, res.iteration, res.history


def _verify(posed: _Posed, evaluator, t_si, q_best, baseline_histogram, log):
    """The percentile on a fresh, independent sample at every angle, with its bootstrap
    interval (and the baseline's samples at the governing angle, if asked)."""
    problem, E, target = posed.problem, posed.E, posed.problem.target
    log(f"  verifying on {problem.verify_samples} fresh samples (seed "
        f"{problem.verify_seed}) ...")
    xi_v = _standard_samples(problem.verify_samples, problem.verify_seed, problem.distribution)
    verification, samples, base_samples = [], {}, {}
    for b_deg in problem.betas_deg:
        y, _, ok = evaluator(E @ t_si, xi_v, b_deg * DEG)
        _check_ok(ok, b_deg, E @ t_si, PercentileConstraint.max_failed_fraction)
        y = y[ok]  # failed samples: counted, left out (as in Monte Carlo)
        samples[b_deg] = 100 * y
        p = bootstrap_percentiles(y, (problem.percentile,), seed=problem.verify_seed)[
            f"P{problem.percentile:g}"]
        k = int(np.sum(y > target))
        verification.append({
            "beta_deg": b_deg, "n": int(y.size), "n_failed": int(np.sum(~ok)),
            "percentile_pct": 100 * p["value"],
            "ci95_pct": [100 * p["ci"][0], 100 * p["ci"][1]],
            "holds": bool(p["value"] <= target),
            "holds_at_upper_ci": bool(p["ci"][1] <= target),
            "fraction_above_target": k / y.size,
            "fraction_above_target_ci95": wilson_interval(k, y.size),
            "allowed_fraction_above": 1 - problem.percentile / 100,
        })
    if baseline_histogram:
        b_deg = problem.betas_deg[int(np.argmax(q_best))]
        y, _, ok = evaluator(E @ (posed.base_eng * posed.fac), xi_v, b_deg * DEG)
        base_samples[b_deg] = 100 * y[ok]
    return verification, samples, base_samples


def _tolerance_rows(posed: _Posed, t_eng) -> list[dict]:
    rows = []
    for i, name in enumerate(posed.var.names()):
        f, c = posed.fof[i], posed.costs[i]
        lo, hi = posed.lo_eng[i], posed.hi_eng[i]
        rows.append({
            "name": name, "unit": SPEC_KEYS[FIELD_KEY[f]][2], "tolerance": float(t_eng[i]),
            "lower": float(lo), "upper": float(hi),
            "at_bound": ("lower" if t_eng[i] <= lo * (1 + 1e-6) else
                         "upper" if t_eng[i] >= hi * (1 - 1e-6) else None),
            "iso_2768_class": iso_class(f, t_eng[i]),
            "iso_2768_range": ISO_2768[f][0],
            "baseline": float(posed.base_eng[i]),
            "cost": float(posed.mult * c(t_eng[i])),
            "cost_model": {"kind": c.kind, "a": float(c.a), "b": float(c.b), "m": float(c.m)},
        })
    return rows


def _problem_record(problem: AllocationProblem) -> dict:
    return {
        "target_pct": problem.target_pct, "percentile": problem.percentile,
        "metric": problem.metric, "betas_deg": list(problem.betas_deg),
        "fields": [FIELD_KEY[f] for f in problem.fields], "per_groove": problem.per_groove,
        "distribution": problem.distribution, "cost_kind": problem.cost_kind,
        "n_samples": problem.n_samples, "seed": problem.seed,
        "confidence": problem.confidence, "verify_samples": problem.verify_samples,
        "verify_seed": problem.verify_seed,
    }


def allocate(problem: AllocationProblem, params: JointParams | None = None, settings=None,
             optimiser: OptimiserSettings = OptimiserSettings(), progress: bool = False,
             verify: bool = True, baseline_histogram: bool = False,
             checkpoint_dir: str | Path | None = None, resume: bool = False
             ) -> AllocationResult:
    """Allocate the tolerances of ``problem`` (package docstring); see ``AllocationResult``.

    checkpoint_dir: if given, every model evaluation is kept there as it completes
        (``EvaluationStore``); ``resume=True`` continues a killed run from it, to the result
        the uninterrupted run gives.

    Raises InfeasibleTarget (with the tightest achievable value) when the target cannot be
    met with every tolerance at its lower bound.
    """
    params, settings = _checked_inputs(problem, params, settings)
    t_start = time.perf_counter()
    log = Log(progress)
    posed = _Posed.of(problem)
    xi = _standard_samples(problem.n_samples, problem.seed, problem.distribution)
    store = _store(checkpoint_dir, resume, problem, optimiser, params, settings, verify,
                   baseline_histogram, log)
    evaluator = SampleEvaluator(params, settings, problem.metric, store=store)
    con = PercentileConstraint(evaluator, problem.betas_deg, xi, problem.percentile,
                               problem.confidence)
    log(f"rzeppa: allocation of {posed.var.n} tolerance(s), P{problem.percentile:g} of "
        f"{problem.metric} <= {problem.target_pct:g} % at beta = "
        f"{', '.join(f'{b:g}' for b in problem.betas_deg)} deg, {problem.n_samples} samples "
        "(the first evaluation compiles, ~2-4 min) ...")
    u_best, reason, converged, lam, it, history = _optimise(posed, con, optimiser, log)
    t_eng = np.exp(u_best) / posed.fac  # engineering units
    t_si = t_eng * posed.fac
    q_best, _ = con(posed.E @ t_si)
    c_best = posed.cost(u_best)[0]
    c_base = posed.cost(np.log(posed.base_eng * posed.fac))[0]
    verification, samples, base_samples = (
        _verify(posed, evaluator, t_si, q_best, baseline_histogram, log) if verify
        else ([], {}, {}))
    g_best = q_best / problem.target - 1
    report = {
        "problem": _problem_record(problem),
        "tolerances": _tolerance_rows(posed, t_eng),
        "cost": c_best,
        "baseline_cost": c_base,
        "cost_ratio_to_baseline": c_best / c_base,
        "constraint_pct": {f"{b:g}": float(100 * q) for b, q in zip(problem.betas_deg, q_best)},
        "active_constraints_beta_deg": [
            b for b, g, l_ in zip(problem.betas_deg, g_best, np.atleast_1d(lam))
            if g > -5 * optimiser.feasibility_tol or l_ > 0],
        "governing_beta_deg": problem.betas_deg[int(np.argmax(q_best))],
        "multipliers": np.atleast_1d(lam).tolist(),
        "converged": converged,
        "stopping": reason,
        "returned_iteration": it,
        "iterations": len(history),
        "model_evaluations": con.evaluations,
        "evaluations_from_checkpoint": store.hits_stored,
        "evaluations_repeated": store.hits - store.hits_stored,
        "failed_sample_evaluations": con.failed,
        "verification": verification,
        "target_holds_on_fresh_sample": all(v["holds"] for v in verification)
        if verify else None,
        "wall_time_s": time.perf_counter() - t_start,
    }
    spec = posed.var.spec(t_si, problem.distribution)
    base_spec = posed.var.spec(posed.base_eng * posed.fac, problem.distribution)
    return AllocationResult(report, spec, base_spec, history, samples, base_samples or None)
