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
from ..montecarlo import FIELD_KEY, SPEC_KEYS, model_hash
from ..params import JointParams
from ..progress import Log, bar_line
from ..progress import bar as progress_bar
from ..quasistatic import QuasiStaticSettings
from ..units import DEG, MM
from .costs import ISO_2768, baseline_tolerances, iso_class
from .optimiser import OptimiserSettings, minimise
from .verify import (
    BASELINE_SAMPLES,
    LEVEL,
    correction_factor,
    fresh_check,
    governing,
    pooled_percentile,
    scaled,
    verification_settings,
)
from .problem import (
    AllocationError,
    AllocationProblem,
    AllocationResult,
    EvaluationStore,
    InfeasibleTarget,
    PercentileConstraint,
    SampleEvaluator,
    Variables,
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
    problem, note = _radius_bounds(problem, params)
    return problem, params, settings, note


def _radius_bounds(problem, params):
    """The groove-radius upper bounds capped where the contact model sets a limit on their
    sum (``groove_radius_limit``: the clearance model's radial play), shared equally by the
    allocated radius types; returns the problem and a line saying so (or None)."""
    limit = params.contact.groove_radius_limit()
    radii = [f for f in problem.fields if f.endswith("_groove_radius")]
    if limit is None or not radii:
        return problem, None
    cap = limit / MM / len(radii)
    over = [f for f in radii if problem.upper[f] > cap]
    if not over:
        return problem, None
    for f in over:
        if problem.lower[f] >= cap:
            raise ValueError(
                f"lower bound of {FIELD_KEY[f]} = {problem.lower[f]:g} mm; allowed: below "
                f"{cap:g} mm, the {params.contact.name} model's limit on the groove radius "
                "tolerances (beyond it a shallow groove is an interference fit)")
    upper = dict(problem.upper, **{f: cap for f in over})
    return dataclasses.replace(problem, upper=upper), (
        f"  upper bound of {', '.join(FIELD_KEY[f] for f in over)}: {cap:g} mm (the "
        f"{params.contact.name} model: the radius tolerances together within the radial play "
        f"{limit / MM:g} mm, past which a shallow groove is an interference fit)")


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


def _verify_and_correct(posed: _Posed, params, settings, u, store, resume, log):
    """(log t, rounds, fresh values of the last round per angle [%]): the fresh check and the
    correction loop (``verify`` module docstring)."""
    problem = posed.problem
    vset = verification_settings(settings, problem.metric)
    fresh_dir = None if store.dir is None else store.dir / "fresh"
    u_lo, u_hi = posed.u_bounds
    rounds, seen, logs, factor, why = [], [], [0.0], 1.0, None
    for k in range(problem.max_corrections + 1):
        seed = problem.verify_seed + k
        t_si = np.exp(u)
        log(f"  verifying on {problem.verify_samples} fresh joints per angle (seed {seed}"
            + (f", tolerances x {factor:.4f}: {why}" if k else "") + ") ...")
        records, values = fresh_check(problem, params, vset, posed.var.spec(
            t_si, problem.distribution), seed, log, fresh_dir, resume)
        seen.append(values)
        rounds.append({"round": k, "seed": seed, "scale": factor, "reason": why,
                       "tolerances": (t_si / posed.fac).tolist(),
                       "cost": posed.cost(u)[0], "verification": records})
        pooled = {b: pooled_percentile([v[b] for v in seen], logs, problem.percentile)
                  for b in problem.betas_deg}
        factor, why = correction_factor(records, problem.target, problem.slack, pooled)
        if why is None or k == problem.max_corrections:
            break
        u_new, moved = scaled(u, u_lo, u_hi, factor)
        if not moved:  # every tolerance at the bound the correction would move past
            rounds[-1]["stopped"] = (f"{why}, and every tolerance is at its "
                                     f"{'lower' if factor < 1 else 'upper'} bound")
            break
        u = u_new
        logs.append(logs[-1] + math.log(factor))
    values = {b: 100 * v[np.isfinite(v)] for b, v in seen[-1].items()}  # [%], for the figure
    return u, rounds, values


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
        "verify_seed": problem.verify_seed, "max_corrections": problem.max_corrections,
        "slack": problem.slack,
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
    problem, params, settings, note = _checked_inputs(problem, params, settings)
    t_start = time.perf_counter()
    log = Log(progress)
    if note:
        log(note)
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
    u_opt, reason, converged, lam, it, history = _optimise(posed, con, optimiser, log)
    t_opt = np.exp(u_opt)
    q_best, _ = con(posed.E @ t_opt)
    t_opt_s = time.perf_counter() - t_start
    u_best, rounds, samples, base_samples = u_opt, [], {}, {}
    if verify:
        u_best, rounds, samples = _verify_and_correct(posed, params, settings, u_opt, store,
                                                      resume, log)
    if verify and baseline_histogram:  # the baseline's joints at the governing angle
        gov, seed = governing(rounds[-1]["verification"])["beta_deg"], rounds[-1]["seed"]
        n = min(BASELINE_SAMPLES, problem.verify_samples)
        log(f"  the baseline (ISO m) on {n} of those joints at beta = {gov:g} deg ...")
        _, base = fresh_check(dataclasses.replace(problem, betas_deg=(gov,)), params,
                              verification_settings(settings, problem.metric),
                              posed.var.spec(posed.base_eng * posed.fac, problem.distribution),
                              seed, Log(False), None, False, n)
        base_samples = {b: 100 * v[np.isfinite(v)] for b, v in base.items()}
    report = _report(posed, optimiser, u_opt, u_best, q_best, lam, converged, reason, it,
                     history, con, store, rounds)
    report["optimisation_time_s"] = t_opt_s
    report["wall_time_s"] = time.perf_counter() - t_start
    spec = posed.var.spec(np.exp(u_best), problem.distribution)
    base_spec = posed.var.spec(posed.base_eng * posed.fac, problem.distribution)
    return AllocationResult(report, spec, base_spec, history, samples, base_samples or None)


def _report(posed, optimiser, u_opt, u_best, q_best, lam, converged, reason, it, history,
            con, store, rounds) -> dict:
    """allocation.json's record (less the wall times)."""
    problem = posed.problem
    c_best = posed.cost(u_best)[0]
    c_base = posed.cost(np.log(posed.base_eng * posed.fac))[0]
    g_best = q_best / problem.target - 1
    last = rounds[-1]["verification"] if rounds else []
    gov = governing(last) if last else None
    return {
        "problem": _problem_record(problem),
        "tolerances": _tolerance_rows(posed, np.exp(u_best) / posed.fac),
        "cost": c_best,
        "baseline_cost": c_base,
        "cost_ratio_to_baseline": c_best / c_base,
        "optimised_tolerances": (np.exp(u_opt) / posed.fac).tolist(),
        "optimised_cost": posed.cost(u_opt)[0],
        # on the optimisation's own samples, at the optimiser's answer (before corrections)
        "constraint_pct": {f"{b:g}": float(100 * q) for b, q in zip(problem.betas_deg, q_best)},
        "active_constraints_beta_deg": [
            b for b, g, l_ in zip(problem.betas_deg, g_best, np.atleast_1d(lam))
            if g > -5 * optimiser.feasibility_tol or l_ > 0],
        "governing_beta_deg": (gov["beta_deg"] if gov else
                               problem.betas_deg[int(np.argmax(q_best))]),
        "multipliers": np.atleast_1d(lam).tolist(),
        "converged": converged,
        "stopping": reason,
        "returned_iteration": it,
        "iterations": len(history),
        "model_evaluations": con.evaluations,
        "evaluations_from_checkpoint": store.hits_stored,
        "evaluations_repeated": store.hits - store.hits_stored,
        "failed_sample_evaluations": con.failed,
        "verification": last,
        "verification_rounds": rounds,
        "corrections": max(len(rounds) - 1, 0),
        "confidence_level": LEVEL,
        # how far under the target the answer sits: its percentile and the interval's upper
        # end over the target, at the governing angle (the upper end is what must be <= 1)
        "margin": ({"beta_deg": gov["beta_deg"],
                    "percentile_over_target": gov["percentile_pct"] / problem.target_pct,
                    "upper_over_target": gov["ci95_pct"][1] / problem.target_pct}
                   if gov else None),
        "target_holds_on_fresh_sample": all(v["holds"] for v in last) if rounds else None,
    }
