"""Tolerance allocation: the cheapest tolerances that meet a target irregularity.

The question a designer asks: "which tolerance on each feature keeps the P99 of the speed
irregularity below 0.1 % at 5, 10 and 15 deg, at least cost?"  Posed here as

    minimise    C(t) = sum over features of c_k(t_k)            (manufacturing cost)
    subject to  Q_p(t; beta_j) <= target      for every articulation angle beta_j
                t_lo <= t <= t_hi                                 (process limit, ISO class v)

with ``Q_p`` the p-th percentile of the irregularity over random errors uniformly (or
normally) distributed within the tolerances.  ``Q_p`` is estimated by Monte Carlo with common
random numbers: the standard samples ``xi`` are drawn once, errors are ``t * xi``, so the
estimate is a deterministic, piecewise-smooth function of ``t`` whose gradient is that of the
order statistic(s) it interpolates: one vmapped reverse pass per sample through the
quasi-static path's implicit adjoint.

Optimiser: optax (Adam by default, L-BFGS as an option; measured comparison in
``OptimiserSettings``) on ``u = log t`` (tolerances span decades; log space makes a step a
relative change) with the box projected after each step, on the augmented Lagrangian of the
inequality constraints (Powell-Hestenes-Rockafellar form)

    L(u, lam) = C(u) / C_0 + sum_j [max(0, lam_j + rho g_j(u))^2 - lam_j^2] / (2 rho),
    g_j = Q_p(t; beta_j) / target - 1,

with the multipliers updated every few steps, ``lam_j <- max(0, lam_j + rho g_j)`` (an
inexact method of multipliers: one model evaluation per iteration, the cost that counts).
Stopping rule: the last ``patience`` iterations are all feasible within ``feasibility_tol``
and changed the cost by less than ``rtol`` and every tolerance by less than ``xtol`` (in log
t); otherwise ``max_iter``.  The returned tolerances are the iterate that is cheapest once
scaled onto the constraint, so scaled (they meet it on the optimisation sample, ``g <= 0``).

Verification: a fresh, independent, larger sample (another seed) re-estimates the percentile
at every angle with its bootstrap confidence interval; the report says whether the target holds.

Cost models (per machined feature: each of the six cage windows and 2 x 6 grooves, ``t`` in
mm or deg; the coefficients are user inputs, the defaults are illustrative only):
  - reciprocal  ``c = a + b / t``          Chase, Greenwood, Loosli & Hauglund (1990), "Least
    cost tolerance allocation for mechanical assemblies with automated process selection",
    Manufacturing Review 3(1), 49-59; Chase & Greenwood (1988), Manufacturing Review 1(1).
  - exponential ``c = a + b exp(-m t)``    Speckhart (1972), "Calculation of tolerance based
    on a minimum cost approach", ASME J. Eng. Ind. 94(2), 447-453.
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
import sys
import time
from pathlib import Path
from typing import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax
from tqdm import tqdm
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from . import _io, metrics
from .errors import FIELDS, N_BALLS, Errors, errors_from_flat, errors_to_flat
from .montecarlo import FIELD_KEY, SPEC_KEYS, ToleranceSpec, model_hash
from .params import DEG, JointParams

# ISO 2768-1 general tolerances (permissible deviations, +-), for the nominal size range that
# matches each error: the cage windows (6-30 mm), the 45 mm groove radius (30-120 mm), the
# groove inclination with a shorter leg of 10-50 mm.  The paper's errors are the "m" column.
ISO_2768 = {
    "cage_flatness": ("linear, over 6 up to 30 mm", {"f": 0.1, "m": 0.2, "c": 0.5, "v": 1.0}),
    "inner_groove_radius": ("linear, over 30 up to 120 mm",
                            {"f": 0.15, "m": 0.3, "c": 0.8, "v": 1.5}),
    "outer_groove_radius": ("linear, over 30 up to 120 mm",
                            {"f": 0.15, "m": 0.3, "c": 0.8, "v": 1.5}),
    "inner_groove_inclination": ("angular, shorter leg over 10 up to 50 mm",
                                 {"f": 0.5, "m": 0.5, "c": 1.0, "v": 2.0}),
    "outer_groove_inclination": ("angular, shorter leg over 10 up to 50 mm",
                                 {"f": 0.5, "m": 0.5, "c": 1.0, "v": 2.0}),
}
# The lowest tolerance a production process holds (fine grinding: ~5 um, ~0.01 deg).
# Default upper bounds: ISO class v, except the groove radii: 0.3 mm (class m), because the
# zero-clearance springs turn a radius error into an interference preload (89 kN at 0.3 mm)
# and beyond ~0.4 mm some equilibria fail (measured: 1 of 16 samples at inner 0.43 / outer
# 0.34 mm); the clearance model (a later issue) lifts this limit.
MODEL_UPPER = {"inner_groove_radius": 0.3, "outer_groove_radius": 0.3}
PROCESS_LIMIT = {"cage_flatness": 0.005, "inner_groove_radius": 0.005,
                 "outer_groove_radius": 0.005, "inner_groove_inclination": 0.01,
                 "outer_groove_inclination": 0.01}
COST_KINDS = ("reciprocal", "exponential")
ALLOC_METRICS = ("peak_to_peak", "rms", "order_1", "order_2")


def iso_class(field: str, t_eng: float) -> str:
    """The coarsest ISO 2768-1 class whose general tolerance guarantees +-t_eng (its limit is
    no larger than t), or "< f" where even class f is too loose (an individual tolerance)."""
    if field not in ISO_2768:
        raise ValueError(f"no ISO 2768 table for {field!r}; allowed: {', '.join(ISO_2768)}")
    best = "< f"
    for cls, limit in ISO_2768[field][1].items():  # f, m, c, v: ascending limits
        if limit <= t_eng * (1 + 1e-9):
            best = cls
    return best


class CostModel(eqx.Module):
    """Cost of one feature made to +-t (t in mm or deg): reciprocal ``a + b / t`` or
    exponential ``a + b exp(-m t)`` (sources in the module docstring)."""

    kind: str = eqx.field(static=True)
    a: float
    b: float
    m: float = 0.0

    def __check_init__(self):
        if self.kind not in COST_KINDS:
            raise ValueError(f"cost model kind = {self.kind!r}; allowed: {', '.join(COST_KINDS)}")
        for name in ("a", "b", "m"):
            v = getattr(self, name)
            if isinstance(v, jax.core.Tracer):
                continue
            v = float(v)
            if not math.isfinite(v) or v < 0:
                raise ValueError(f"cost coefficient {name} = {v:g}; allowed: finite and >= 0")
        if not isinstance(self.b, jax.core.Tracer) and not float(self.b) > 0:
            raise ValueError(f"cost coefficient b = {float(self.b):g}; allowed: > 0 (a cost "
                             "that does not grow as the tolerance tightens allocates nothing)")
        if self.kind == "exponential" and not isinstance(self.m, jax.core.Tracer) \
                and not float(self.m) > 0:
            raise ValueError(f"exponential cost model needs m > 0 (per mm or deg), got {self.m:g}")

    def __call__(self, t_eng):
        if self.kind == "reciprocal":
            return self.a + self.b / t_eng
        return self.a + self.b * jnp.exp(-self.m * t_eng)


def default_costs(kind: str = "reciprocal") -> dict:
    """Illustrative coefficients (not industrial data; replace with your shop's): a fixed
    part of 0.5 per feature, and a tolerance-driven part equal to 0.5 at the ISO "m" limit."""
    if kind not in COST_KINDS:
        raise ValueError(f"cost model kind = {kind!r}; allowed: {', '.join(COST_KINDS)}")
    out = {}
    for f in FIELDS:
        tm = ISO_2768[f][1]["m"]
        if kind == "reciprocal":
            out[f] = CostModel("reciprocal", 0.5, 0.5 * tm)
        else:  # b exp(-m t_m) = 0.5 with m t_m = 1
            out[f] = CostModel("exponential", 0.5, 0.5 * math.e, 1.0 / tm)
    return out


def baseline_tolerances() -> dict:
    """The paper's medium-class tolerances (ISO 2768-1 "m") of every allocated type [mm, deg]."""
    return {f: ISO_2768[f][1]["m"] for f in FIELDS}


# ----------------------------------------------------------------------------- percentiles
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
    need = math.ceil(math.log(1.0 - confidence) / math.log(p))
    raise ValueError(
        f"{n} samples cannot bound P{percentile:g} from above with {100 * confidence:g} % "
        f"confidence (even the largest sample is not enough); use at least {need} samples, "
        "or a lower confidence, or confidence = None for the plain estimate"
    )


# ----------------------------------------------------------------------------- the optimiser
@dataclasses.dataclass(frozen=True)
class OptimiserSettings:
    """The optax loop on the augmented Lagrangian (module docstring).

    method: "adam" (default): ``optax.adam`` with b1 = 0.5; "lbfgs": ``optax.lbfgs`` without
        line search (a line search would cost model evaluations), its step capped at
        ``max_step`` in log t, its memory cleared at each multiplier update.
        Measured on six random closed-form surrogates (5 tolerances, sensitivities 0.1..3,
        reciprocal costs, start 0.3 scaled onto the constraint, tight stopping rtol 1e-4,
        xtol 2e-3): L-BFGS stops after 29-36 iterations with t within 0.08 % of the
        optimum, Adam after 36-114 within 0.14 %.  On the real model (P90 of 16 samples at
        15 deg, an order statistic: piecewise smooth, kinks where samples swap ranks) Adam
        settles within 20 iterations (cost steady to 2e-4, the constraint to 5e-4), while
        L-BFGS, fed inconsistent curvature by the kinks, swung between cost 31.5 and 45.3
        and hit the step cap 20 times in 40 iterations: hence Adam by default.  Adam with
        optax's b1 = 0.9 orbited the surrogates' optimum (10-40 % off after 200
        iterations): the cost is flat, to second order, along the constraint.
    learning_rate: Adam's step (about the relative change of each tolerance per iteration)
        or L-BFGS's step multiplier (1: the quasi-Newton step).
    max_step: largest change of any log t in one iteration (0.25: a factor 1.28).
    rho: penalty parameter (constraints are relative to the target, so 10 weighs a 10 %
        violation like the whole cost).
    dual_every: iterations between multiplier updates (Adam 5: updating every iteration
        orbited; L-BFGS 10: 1 % of the surrogate optimum in 20 iterations, against 40 with 5).
    Stopping: see the module docstring (feasibility_tol, rtol, xtol over ``patience``); the
        defaults stop where the real model's percentile wanders by its kinks (~2e-4 in
        cost); the surrogate tests ask for rtol 1e-4, xtol 2e-3 to pin t to 1 %.
    """

    method: str = "adam"
    learning_rate: float = 0.1
    max_step: float = 0.25
    b1: float = 0.5
    rho: float = 10.0
    dual_every: int = 5
    memory: int = 10
    max_iter: int = 60
    feasibility_tol: float = 2e-3
    rtol: float = 5e-4
    xtol: float = 5e-3
    patience: int = 3

    def __post_init__(self):
        checks = {
            "method": self.method in ("lbfgs", "adam"),
            "learning_rate": self.learning_rate > 0, "max_step": self.max_step > 0,
            "b1": 0 <= self.b1 < 1, "rho": self.rho > 0,
            "dual_every": isinstance(self.dual_every, int) and self.dual_every >= 1,
            "memory": isinstance(self.memory, int) and self.memory >= 1,
            "max_iter": isinstance(self.max_iter, int) and self.max_iter >= 1,
            "feasibility_tol": self.feasibility_tol >= 0, "rtol": self.rtol >= 0,
            "xtol": self.xtol >= 0,
            "patience": isinstance(self.patience, int) and self.patience >= 1,
        }
        for name, ok in checks.items():
            if not ok:
                raise ValueError(f"OptimiserSettings.{name} = {getattr(self, name)!r} is out "
                                 "of range")

    @classmethod
    def lbfgs(cls, **kw) -> "OptimiserSettings":
        return cls(**{"method": "lbfgs", "learning_rate": 1.0, "dual_every": 10, **kw})

    @classmethod
    def adam(cls, **kw) -> "OptimiserSettings":
        return cls(**{"method": "adam", **kw})


@dataclasses.dataclass
class OptimiserResult:
    u: np.ndarray  # the returned point (log t)
    iteration: int  # the iteration it came from
    converged: bool
    reason: str
    multipliers: np.ndarray
    history: list  # per iteration: cost, constraints, step, u, multipliers


def _transform(settings: OptimiserSettings):
    if settings.method == "adam":
        opt = optax.adam(settings.learning_rate, b1=settings.b1)
    else:
        opt = optax.lbfgs(settings.learning_rate, memory_size=settings.memory,
                          linesearch=None)
    # jit once per settings: optax.lbfgs's update is costly to trace on every call
    update = jax.jit(lambda g, st, u, val: opt.update(g, st, u, value=val, grad=g,
                                                      value_fn=None))
    return opt, update


def minimise(cost: Callable, constraints: Callable, u0, lower, upper,
             settings: OptimiserSettings = OptimiserSettings(), callback: Callable | None = None
             ) -> OptimiserResult:
    """Minimise cost(u) subject to constraints(u) <= 0 and lower <= u <= upper.

    cost(u) -> (value, gradient);  constraints(u) -> (g of shape (m,), Jacobian (m, n)).
    Both are evaluated once per iteration (the model evaluation is the expensive part).
    """
    lower, upper = np.asarray(lower, float), np.asarray(upper, float)
    u = np.clip(np.asarray(u0, float), lower, upper)
    opt, update = _transform(settings)
    state = opt.init(jnp.asarray(u))
    lam = None
    c0 = None
    history = []
    reason = f"max_iter = {settings.max_iter} reached"
    converged = False
    for k in range(settings.max_iter):
        c, dc = cost(u)
        g, jac = constraints(u)
        g, jac, dc = np.atleast_1d(np.asarray(g, float)), np.atleast_2d(jac), np.asarray(dc)
        if not (np.isfinite(c) and np.all(np.isfinite(g)) and np.all(np.isfinite(jac))
                and np.all(np.isfinite(dc))):
            reason = f"non-finite cost or constraint at iteration {k} (u = {u.tolist()})"
            break
        if lam is None:
            lam = np.zeros_like(g)
            c0 = abs(float(c)) or 1.0
        mu = np.maximum(0.0, lam + settings.rho * g)
        value = float(c) / c0 + float(np.sum(mu**2 - lam**2)) / (2 * settings.rho)
        grad = np.asarray(dc) / c0 + jac.T @ mu
        upd, state = update(jnp.asarray(grad), state, jnp.asarray(u), value)
        upd = np.clip(np.asarray(upd), -settings.max_step, settings.max_step)
        u_new = np.clip(u + upd, lower, upper)
        step = float(np.max(np.abs(u_new - u)))
        history.append({"iteration": k, "cost": float(c), "constraints": g.tolist(),
                        "step": step, "u": u.tolist(), "multipliers": mu.tolist()})
        if callback is not None:
            callback(history[-1])
        if (k + 1) % settings.dual_every == 0:
            lam = mu
            if settings.method == "lbfgs":
                state = opt.init(jnp.asarray(u_new))  # a new inner problem
        if len(history) > settings.patience:
            window = history[-settings.patience - 1:]
            feas = all(max(h["constraints"]) <= settings.feasibility_tol for h in window[1:])
            dcost = abs(window[-1]["cost"] - window[0]["cost"]) / abs(window[-1]["cost"])
            du = np.max(np.abs(np.asarray(window[-1]["u"]) - np.asarray(window[0]["u"])))
            if feas and dcost <= settings.rtol and du <= settings.xtol:
                converged = True
                reason = (f"converged: feasible within {settings.feasibility_tol:g}, cost "
                          f"changed {dcost:.1e} and log t {du:.1e} over {settings.patience} "
                          "iterations")
                break
        u = u_new
    # The iterate that is cheapest once scaled onto the constraint, then scaled there: the
    # method of multipliers approaches the boundary from either side, and on the real model
    # an iterate can jump off a kink of the percentile (measured: Adam steady at cost 37.85
    # for 15 iterations, then 40.8 at the last).  For a Q_p homogeneous of degree 1 in t,
    # scaling every free tolerance by 1 / (1 + g) lands on the constraint exactly, so the
    # cost after scaling is known without a model evaluation; the scaling is then done with
    # evaluations (a few repeats absorb the real model's departure from homogeneity).
    def scaled(h):
        uu = np.asarray(h["u"])
        fr = (uu > lower + 1e-12) & (uu < upper - 1e-12)
        gg = max(max(h["constraints"]), 0.0)
        return np.clip(np.where(fr, uu - math.log1p(gg), uu), lower, upper)

    near = [h for h in history if max(h["constraints"]) <= 0.05]  # homogeneity holds there
    if near:
        pick = min(near, key=lambda h: cost(scaled(h))[0])
        u, it = np.asarray(pick["u"]), pick["iteration"]
    else:
        it = len(history) - 1
    free = (u > lower + 1e-12) & (u < upper - 1e-12)
    for _ in range(6):
        g, _ = constraints(u)
        g = float(np.max(g))
        if g <= 0.0 or not np.any(free):
            break
        u = np.clip(np.where(free, u - math.log1p(g) - 1e-6, u), lower, upper)
    else:
        g = float(np.max(constraints(u)[0]))
    if g > 0.0:
        return OptimiserResult(u, it, False,
                               reason + f"; the last iterate violates the constraint by {g:.3g}",
                               lam if lam is not None else np.zeros(0), history)
    return OptimiserResult(u, it, converged, reason, lam, history)


# ----------------------------------------------------------------------------- the model
class Variables(eqx.Module):
    """Map from the decision vector u = log t (SI) to the 30 tolerance half-widths.

    fields: the allocated error types (the others are zero: made exactly); per_groove: one
    variable per window / groove (6 a type) instead of one per type.
    """

    fields: tuple[str, ...] = eqx.field(static=True)
    per_groove: bool = eqx.field(static=True)

    @property
    def n(self) -> int:
        return len(self.fields) * (N_BALLS if self.per_groove else 1)

    def names(self) -> list[str]:
        if not self.per_groove:
            return [FIELD_KEY[f] for f in self.fields]
        return [f"{FIELD_KEY[f]}[{j}]" for f in self.fields for j in range(N_BALLS)]

    def field_of(self) -> list[str]:
        return [f for f in self.fields for _ in range(N_BALLS if self.per_groove else 1)]

    def unit_factor(self) -> np.ndarray:
        """SI per engineering unit of each variable (mm or deg)."""
        return np.array([SPEC_KEYS[FIELD_KEY[f]][1] for f in self.field_of()])

    def expand(self) -> np.ndarray:
        """(30, n) 0/1 matrix: flat half-widths t_flat = E @ t_vars."""
        e = np.zeros((len(FIELDS) * N_BALLS, self.n))
        col = 0
        for f in self.fields:
            i = FIELDS.index(f)
            for j in range(N_BALLS):
                e[i * N_BALLS + j, col + (j if self.per_groove else 0)] = 1.0
            col += N_BALLS if self.per_groove else 1
        return e

    def spec(self, t_vars_si, distribution="uniform") -> ToleranceSpec:
        flat = self.expand() @ np.asarray(t_vars_si, float)
        return ToleranceSpec(errors_from_flat(flat), distribution)


def metric_vector(r, samples_per_revolution: int):
    """Every allocation metric of the irregularity r, in ``ALLOC_METRICS`` order:
    [peak-to-peak, RMS, |c_1|, |c_2|] (dimensionless)."""
    c = metrics.order_components(r, samples_per_revolution, 2)[1:]
    # zero-safe RMS and modulus: a row of weight 0 must not turn the gradient into
    # 0 * inf = NaN where it vanishes (the RMS at beta = 0, an order the errors do not excite)
    nz = c != 0
    return jnp.concatenate([jnp.stack([metrics.peak_to_peak(r), metrics.rms(r)]),
                            jnp.where(nz, jnp.abs(jnp.where(nz, c, 1.0)), 0.0)])


def metric_weights(metric: str) -> np.ndarray:
    """One-hot selection of ``metric`` (one of ``ALLOC_METRICS``) in ``metric_vector``."""
    return np.eye(len(ALLOC_METRICS))[ALLOC_METRICS.index(metric)]


def sample_metric(params, flat_errors, beta, settings, weights):
    """One sample's irregularity metric ``weights . metric_vector`` (dimensionless) on the
    quasi-static path, and ok."""
    from .quasistatic import irregularity
    import optimistix as optx

    r, result = irregularity(params, errors_from_flat(flat_errors), beta, settings)
    y = jnp.asarray(weights) @ metric_vector(r, settings.samples_per_revolution)
    ok = (result == optx.RESULTS.successful) & jnp.all(jnp.isfinite(r))
    return y, ok


@eqx.filter_jit
def _batch_value_and_grad(params, beta, settings, flat_errors, weights):
    """Per-sample metric and its gradient w.r.t. the sample's 30 errors (n, 30) [m, rad].
    The metric is selected by a traced weight vector, and the tolerance parametrisation
    (errors = t * xi, so d/dt = xi * d/d errors) is applied outside: one program serves every
    metric, tolerance vector and angle (and tests/test_quasistatic.py's check of the implicit
    gradient against finite differences)."""

    def one(e):
        (y, ok), g = jax.value_and_grad(
            lambda e: sample_metric(params, e, beta, settings, weights), has_aux=True
        )(e)
        return y, g, ok

    return jax.vmap(one)(flat_errors)


class EvaluationStore:
    """Every model evaluation of an allocation, kept on disk as it completes, so that a
    killed run resumes where it stopped (``--resume``); without a directory, in memory only
    (a point the optimiser evaluates twice, as the final check of the returned point does,
    is then evaluated once).

    The optimiser is deterministic given the model's answers, so a resumed run replays the
    iterations already made from the stored evaluations (exactly: the arrays are stored in
    binary) and goes on with new ones; it ends with the result the uninterrupted run would
    have given.  Each evaluation is one ``eval_NNNNN.npz`` (written atomically), keyed by a
    digest of everything it depends on: the half-widths, the angle, the standard samples,
    the metric and the joint and solver settings.  ``manifest.json`` records the problem,
    the optimiser and the model, and a resume with any of them changed is refused.
    """

    def __init__(self, directory=None, manifest: dict | None = None, resume: bool = False):
        self.entries, self.loaded, self.hits, self.hits_stored = {}, 0, 0, 0
        self.dir = None if directory is None else Path(directory)
        if self.dir is None:  # in memory only: a point evaluated twice is evaluated once
            return
        _io.claim(self.dir, manifest, resume, "the checkpoint of an earlier allocation",
                  "allocation")
        for path in sorted(self.dir.glob("eval_*.npz")):
            with np.load(path) as z:
                self.entries[str(z["key"])] = (z["y"], z["g"], z["ok"], True)
        self.loaded = len(self.entries)

    @staticmethod
    def key(model: str, metric: str, t_flat, xi, beta) -> str:
        h = hashlib.sha256(f"{model}|{metric}|".encode())
        for a in (t_flat, xi, beta):
            h.update(np.ascontiguousarray(np.asarray(a, np.float64)).tobytes())
        return h.hexdigest()

    def get(self, key):
        """(values, gradients, ok) if evaluated before (``hits_stored`` counts those read
        from disk), else None."""
        hit = self.entries.get(key)
        if hit is None:
            return None
        self.hits += 1
        self.hits_stored += hit[3]
        return hit[:3]

    def put(self, key, y, g, ok):
        if self.dir is not None:
            _io.savez(self.dir / f"eval_{len(self.entries):05d}.npz", key=key, y=y, g=g,
                      ok=ok)
        self.entries[key] = (y, g, ok, False)


class SampleEvaluator:
    """Per-sample metric and gradient w.r.t. the 30 half-widths for standard samples xi,
    in device-sharded chunks of ``chunk_size`` (4: the reverse-mode program of a chunk of 4
    compiles and first runs in ~160 s on this machine; one of 16 had not after 6.5 min).
    One compiled program serves the optimisation, the bound checks and the verification (a
    forward-only program would save ~30 % per evaluation but cost another ~50 s of
    compilation)."""

    def __init__(self, params, settings, metric: str, chunk_size: int = 4, devices=None,
                 store: EvaluationStore | None = None):
        self.store = EvaluationStore() if store is None else store
        self.model = model_hash(params, settings)
        as_array = lambda x: jnp.asarray(x, dtype=jnp.float64)  # noqa: E731
        # traced, not baked in: one compiled program for every angle and joint
        self.params, self.settings = jax.tree.map(as_array, (params, settings))
        self.metric = metric
        devices = jax.devices() if devices is None else list(devices)
        self.n_devices = len(devices)
        self.chunk = int(math.ceil(chunk_size / self.n_devices) * self.n_devices)
        self.sharding = NamedSharding(Mesh(np.asarray(devices), ("batch",)),
                                      PartitionSpec("batch"))
        self.calls = 0

    def __call__(self, t_flat, xi: np.ndarray, beta):
        """values (n,), gradients (n, 30), ok (n,) at half-widths t_flat (SI)."""
        key = self.store.key(self.model, self.metric, t_flat, xi, beta)
        hit = self.store.get(key)
        if hit is not None:
            return hit
        y, g, ok = self._evaluate(t_flat, xi, beta)
        self.store.put(key, y, g, ok)
        return y, g, ok

    def _evaluate(self, t_flat, xi, beta):
        xi = np.asarray(xi, np.float64)
        y, g, ok = self.at_errors(xi * np.asarray(t_flat, np.float64), beta)
        self.calls += 1
        return y, g * xi, ok  # d/dt = xi * d/d errors, for errors = t * xi

    def at_errors(self, flat_errors, beta):
        """values (n,), gradients w.r.t. the errors (n, 30) [per m or rad], ok (n,) of the
        metric at explicit flat error vectors (n, 30) [m, rad]."""
        flat_errors = np.asarray(flat_errors, np.float64)
        n = flat_errors.shape[0]
        chunk = min(self.chunk, int(math.ceil(n / self.n_devices) * self.n_devices))
        n_pad = int(math.ceil(n / chunk) * chunk)
        e_p = np.concatenate([flat_errors, np.repeat(flat_errors[:1], n_pad - n, axis=0)])
        b = jnp.asarray(beta, jnp.float64)
        w = jnp.asarray(metric_weights(self.metric))
        ys, gs, oks = [], [], []
        for i in range(0, n_pad, chunk):  # the padding (copies of the first) is dropped
            e = jax.device_put(jnp.asarray(e_p[i:i + chunk]), self.sharding)
            y, g, ok = _batch_value_and_grad(self.params, b, self.settings, e, w)
            ys.append(np.asarray(y))
            gs.append(np.asarray(g))
            oks.append(np.asarray(ok))
        return (np.concatenate(ys)[:n], np.concatenate(gs)[:n],
                np.concatenate(oks)[:n].astype(bool))


class PercentileConstraint:
    """Q_p(t; beta_j) for each angle from a fixed standard sample xi (common random numbers),
    with its exact gradient (that of the order statistics it weights).

    A sample whose equilibrium sweep fails is left out of that evaluation (and counted in
    ``failed``), like Monte Carlo's failed samples: measured, such failures are isolated
    and numerical (1 sample of 16 at one iterate, solved at tolerances rounded to 4 digits,
    and with a metric in the middle of the distribution), not the joints with the largest
    irregularity.  More than ``max_failed_fraction`` failing in one evaluation stops the run.
    """

    max_failed_fraction = 0.1

    def __init__(self, evaluator: SampleEvaluator, betas_deg, xi: np.ndarray,
                 percentile: float, confidence: float | None):
        self.evaluator, self.xi = evaluator, xi
        self.betas_deg = tuple(betas_deg)
        self.percentile, self.confidence = percentile, confidence
        quantile_weights(xi.shape[0], percentile, confidence)  # enough samples?
        self.evaluations = 0
        self.failed = 0

    def __call__(self, t_flat):
        """Q_p at each angle (len(betas),) and its gradient w.r.t. t_flat (len(betas), 30)."""
        qs, dq = [], []
        for b_deg in self.betas_deg:
            y, g, ok = self.evaluator(t_flat, self.xi, b_deg * DEG)
            _check_ok(ok, b_deg, t_flat, self.max_failed_fraction)
            self.failed += int(np.sum(~ok))
            y, g = y[ok], g[ok]
            try:
                ranks, weights = quantile_weights(y.size, self.percentile, self.confidence)
            except ValueError as e:
                raise AllocationError(f"after {int(np.sum(~ok))} failed samples: {e}") from None
            idx = np.argsort(y, kind="stable")[ranks]
            qs.append(float(np.dot(weights, y[idx])))
            dq.append(weights @ g[idx])
        self.evaluations += 1
        return np.asarray(qs), np.asarray(dq)


def _check_ok(ok, b_deg, t_flat, max_failed_fraction=0.0):
    if np.sum(~ok) > max_failed_fraction * ok.size:
        bad = np.flatnonzero(~ok)
        raise AllocationError(
            f"{bad.size} of {ok.size} samples did not reach equilibrium at beta = {b_deg:g} "
            f"deg (sample {bad[0]}) at the tolerances {_format_t(t_flat)}; lower the upper "
            "bounds (large radius errors are interference fits in this model) or raise "
            "[solver] max_steps"
        )


def _format_t(t_flat) -> str:
    t = np.asarray(t_flat)
    parts = []
    for i, f in enumerate(FIELDS):
        v = t[i * N_BALLS:(i + 1) * N_BALLS] / SPEC_KEYS[FIELD_KEY[f]][1]
        if np.any(v > 0):
            parts.append(f"{FIELD_KEY[f]} = {np.max(v):.4g}")
    return "(" + ", ".join(parts) + ")"


class AllocationError(RuntimeError):
    pass


class InfeasibleTarget(AllocationError):
    """The target cannot be met even with every tolerance at its lower bound."""

    def __init__(self, message, tightest: float):
        super().__init__(message)
        self.tightest = tightest


@dataclasses.dataclass(frozen=True)
class AllocationProblem:
    """What to allocate and what must hold (engineering units at this edge).

    target_pct: the irregularity target [%] for ``metric`` at ``percentile``.
    betas_deg: articulation angles that must all meet it (the worst governs).
    fields: error types allocated (the others are made exactly: zero error).
    lower / upper: bounds per type [mm or deg] (default: process limit / ISO 2768 class v,
        the groove radii 0.3 mm: ``MODEL_UPPER``).
    costs: CostModel per type (default: ``default_costs(cost_kind)``).
    n_samples, seed: the optimisation's common random numbers.
    confidence: None (the sample percentile) or c in (0, 1): the order statistic that bounds
        the percentile from above with confidence c (conservative; needs more samples).
    verify_samples, verify_seed: the fresh check after convergence (another seed).
    """

    target_pct: float = 0.1
    percentile: float = 99.0
    betas_deg: tuple = (15.0,)
    fields: tuple = FIELDS
    per_groove: bool = False
    distribution: str = "uniform"
    metric: str = "peak_to_peak"
    cost_kind: str = "reciprocal"
    costs: dict | None = None
    lower: dict | None = None
    upper: dict | None = None
    n_samples: int = 64
    seed: int = 0
    confidence: float | None = None
    verify_samples: int = 512
    verify_seed: int | None = None

    def __post_init__(self):
        def bad(what, v, allowed):
            raise ValueError(f"allocation {what} = {v!r}; allowed: {allowed}")

        if not (isinstance(self.target_pct, (int, float)) and math.isfinite(self.target_pct)
                and self.target_pct > 0):
            bad("target", self.target_pct, "a number > 0 [%]")
        if not 0 < self.percentile < 100:
            bad("percentile", self.percentile, "0 < percentile < 100")
        betas = tuple(float(b) for b in np.atleast_1d(self.betas_deg))
        if not betas or any(not (0 < b < 20.0) for b in betas):
            bad("beta", self.betas_deg, "angles in (0, 20) deg (2 x the groove inclination "
                "of 10 deg is the limit; at 0 the joint has no kinematic irregularity)")
        object.__setattr__(self, "betas_deg", betas)
        for f in self.fields:
            if f not in FIELDS:
                bad("field", f, ", ".join(FIELDS))
        if not self.fields:
            bad("fields", self.fields, "at least one error type")
        if self.metric not in ALLOC_METRICS:
            bad("metric", self.metric, ", ".join(ALLOC_METRICS))
        if self.distribution not in ("uniform", "normal"):
            bad("distribution", self.distribution, "uniform, normal")
        costs = default_costs(self.cost_kind) if self.costs is None else dict(self.costs)
        lower = dict(PROCESS_LIMIT, **(self.lower or {}))
        upper = dict({f: MODEL_UPPER.get(f, ISO_2768[f][1]["v"]) for f in FIELDS},
                     **(self.upper or {}))
        for f in self.fields:
            if f not in costs:
                bad(f"cost model of {f}", None, "a CostModel for every allocated type")
            lo, hi = lower[f], upper[f]
            if not (math.isfinite(lo) and math.isfinite(hi) and 0 < lo < hi):
                bad(f"bounds of {FIELD_KEY[f]}", (lo, hi), "0 < lower < upper")
        object.__setattr__(self, "costs", costs)
        object.__setattr__(self, "lower", lower)
        object.__setattr__(self, "upper", upper)
        if not isinstance(self.n_samples, int) or self.n_samples < 2:
            bad("n_samples", self.n_samples, "an integer >= 2")
        if not isinstance(self.verify_samples, int) or self.verify_samples < 2:
            bad("verify_samples", self.verify_samples, "an integer >= 2")
        if self.confidence is not None and not 0 < self.confidence < 1:
            bad("confidence", self.confidence, "None or 0 < confidence < 1")
        vs = self.seed + 1_000_003 if self.verify_seed is None else self.verify_seed
        if vs == self.seed:
            bad("verify_seed", vs, "a seed other than the optimisation's (an independent check)")
        object.__setattr__(self, "verify_seed", vs)
        quantile_weights(self.n_samples, self.percentile, self.confidence)  # enough samples?

    @property
    def target(self) -> float:
        return self.target_pct / 100.0

    @property
    def betas(self) -> tuple:
        return tuple(b * DEG for b in self.betas_deg)


@dataclasses.dataclass
class AllocationResult:
    report: dict  # everything allocation.json holds
    spec: ToleranceSpec  # the allocated tolerances
    baseline: ToleranceSpec  # ISO "m" tolerances of the same types
    history: list
    verification: dict  # per angle: fresh-sample values (%), for the histogram
    baseline_samples: dict | None


def _standard_samples(n: int, seed: int, distribution: str) -> np.ndarray:
    """(n, 30) standard samples xi of sample indices 0..n-1 (those of ``monte_carlo``)."""
    spec = ToleranceSpec(Errors(), distribution)
    key = jax.random.key(seed)
    xi = jax.vmap(lambda i: spec.standard_sample(jax.random.fold_in(key, i)))(jnp.arange(n))
    return np.asarray(errors_to_flat(xi))


def allocate(problem: AllocationProblem, params: JointParams | None = None, settings=None,
             optimiser: OptimiserSettings = OptimiserSettings(), progress: bool = False,
             verify: bool = True, baseline_histogram: bool = False,
             checkpoint_dir: str | Path | None = None, resume: bool = False
             ) -> AllocationResult:
    """Allocate the tolerances of ``problem`` (module docstring); see ``AllocationResult``.

    checkpoint_dir: if given, every model evaluation is kept there as it completes
        (``EvaluationStore``); ``resume=True`` continues a killed run from it, to the result
        the uninterrupted run gives.

    Raises InfeasibleTarget (with the tightest achievable value) when the target cannot be
    met with every tolerance at its lower bound.
    """
    from .montecarlo import bootstrap_percentiles, wilson_interval
    from .quasistatic import QuasiStaticSettings

    params = JointParams() if params is None else params
    settings = QuasiStaticSettings() if settings is None else settings
    if not isinstance(settings, QuasiStaticSettings):
        raise TypeError("allocation runs on the quasi-static path (QuasiStaticSettings); "
                        "the dynamic path's adaptive steps are not differentiable")
    for b in problem.betas_deg:
        if not b * DEG < 2 * float(params.groove_inclination):
            raise ValueError(f"beta = {b:g} deg; allowed: below 2 gamma = "
                             f"{2 * float(params.groove_inclination) / DEG:g} deg")
    t_start = time.perf_counter()
    var = Variables(tuple(problem.fields), problem.per_groove)
    E = var.expand()
    fac = var.unit_factor()
    fof = var.field_of()
    lo_eng = np.array([problem.lower[f] for f in fof])
    hi_eng = np.array([problem.upper[f] for f in fof])
    base_eng = np.clip([baseline_tolerances()[f] for f in fof], lo_eng, hi_eng)
    mult = N_BALLS if not problem.per_groove else 1  # features per variable
    costs = [problem.costs[f] for f in fof]
    target = problem.target

    def t_of(u):
        return np.exp(u) / fac  # engineering units

    def cost(u):
        def total(uu):
            te = jnp.exp(uu) / jnp.asarray(fac)
            return mult * sum(c(te[i]) for i, c in enumerate(costs))

        v, g = jax.value_and_grad(total)(jnp.asarray(u))
        return float(v), np.asarray(g)

    xi = _standard_samples(problem.n_samples, problem.seed, problem.distribution)
    store = EvaluationStore()
    if checkpoint_dir is not None:
        manifest = {"problem": repr(problem), "optimiser": repr(optimiser),
                    "model_hash": model_hash(params, settings), "verify": verify,
                    "baseline_histogram": baseline_histogram}
        store = EvaluationStore(checkpoint_dir, manifest, resume)
        if store.loaded and progress:
            print(f"rzeppa: resuming from {store.loaded} stored model evaluations in "
                  f"{str(store.dir)!r}", file=sys.stderr)
    evaluator = SampleEvaluator(params, settings, problem.metric, store=store)
    con = PercentileConstraint(evaluator, problem.betas_deg, xi, problem.percentile,
                               problem.confidence)

    def log(msg):
        if progress:
            print(msg, file=sys.stderr, flush=True)

    def constraints(u):
        t_si = np.exp(u)
        q, dq_dt = con(E @ t_si)
        # d q / d u_v = sum over the entries of v of (d q / d t_entry) t_entry
        return q / target - 1.0, (dq_dt @ E) * t_si / target

    u_lo, u_hi = np.log(lo_eng * fac), np.log(hi_eng * fac)
    log(f"rzeppa: allocation of {var.n} tolerance(s), P{problem.percentile:g} of "
        f"{problem.metric} <= {problem.target_pct:g} % at beta = "
        f"{', '.join(f'{b:g}' for b in problem.betas_deg)} deg, {problem.n_samples} samples "
        "(the first evaluation compiles, ~2-4 min) ...")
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
    history = []
    if np.max(q_hi) <= target:
        u_best, reason, converged, lam = u_hi, "every tolerance at its upper bound meets the " \
            "target: the constraint is inactive", True, np.zeros(len(problem.betas))
        it = 0
    else:
        q_b, _ = con(E @ (base_eng * fac))
        # start on the constraint: Q_p is close to homogeneous of degree 1 in t
        u0 = np.clip(np.log(base_eng * fac) + math.log(target / np.max(q_b)), u_lo, u_hi)

        # in a terminal, a bar over max_iter with the time left (an upper bound: the run
        # may converge sooner) under the iteration lines; in a log, the lines alone
        bar = tqdm(total=optimiser.max_iter, unit="it", desc="  allocation", file=sys.stderr,
                   disable=not (progress and sys.stderr.isatty()), leave=False)

        def cb(h):
            worst = max(h["constraints"])
            line = (f"  it {h['iteration']:3d}  cost {h['cost']:10.4f}  max Q/target "
                    f"{1 + worst:8.4f}  step {h['step']:.3g}")
            if bar.disable:
                log(line)
            else:
                bar.write(line, file=sys.stderr)
                bar.update(1)

        try:
            res = minimise(cost, constraints, u0, u_lo, u_hi, optimiser, cb)
        finally:
            bar.close()
        history = res.history
        if not np.isfinite(res.u).all() or res.reason.endswith("no iterate met the constraint"):
            raise AllocationError(f"allocation failed: {res.reason}")
        u_best, reason, converged, lam, it = res.u, res.reason, res.converged, \
            res.multipliers, res.iteration
    t_eng = t_of(u_best)
    t_si = t_eng * fac
    q_best, _ = con(E @ t_si)
    c_best = cost(u_best)[0]
    c_base = cost(np.log(base_eng * fac))[0]
    spec = var.spec(t_si, problem.distribution)
    base_spec = var.spec(base_eng * fac, problem.distribution)

    verification, samples, base_samples = [], {}, {}
    if verify:
        log(f"  verifying on {problem.verify_samples} fresh samples (seed "
            f"{problem.verify_seed}) ...")
        xi_v = _standard_samples(problem.verify_samples, problem.verify_seed,
                                 problem.distribution)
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
            y, _, ok = evaluator(E @ (base_eng * fac), xi_v, b_deg * DEG)
            base_samples[b_deg] = 100 * y[ok]

    names = var.names()
    g_best = q_best / target - 1
    active = [b for b, g, l_ in zip(problem.betas_deg, g_best, np.atleast_1d(lam))
              if g > -5 * optimiser.feasibility_tol or l_ > 0]
    rows = []
    for i, name in enumerate(names):
        f = fof[i]
        rows.append({
            "name": name, "unit": SPEC_KEYS[FIELD_KEY[f]][2], "tolerance": float(t_eng[i]),
            "lower": float(lo_eng[i]), "upper": float(hi_eng[i]),
            "at_bound": ("lower" if t_eng[i] <= lo_eng[i] * (1 + 1e-6) else
                         "upper" if t_eng[i] >= hi_eng[i] * (1 - 1e-6) else None),
            "iso_2768_class": iso_class(f, t_eng[i]),
            "iso_2768_range": ISO_2768[f][0],
            "baseline": float(base_eng[i]),
            "cost": float(mult * costs[i](t_eng[i])),
            "cost_model": {"kind": costs[i].kind, "a": float(costs[i].a),
                           "b": float(costs[i].b), "m": float(costs[i].m)},
        })
    report = {
        "problem": {
            "target_pct": problem.target_pct, "percentile": problem.percentile,
            "metric": problem.metric, "betas_deg": list(problem.betas_deg),
            "fields": [FIELD_KEY[f] for f in problem.fields], "per_groove": problem.per_groove,
            "distribution": problem.distribution, "cost_kind": problem.cost_kind,
            "n_samples": problem.n_samples, "seed": problem.seed,
            "confidence": problem.confidence, "verify_samples": problem.verify_samples,
            "verify_seed": problem.verify_seed,
        },
        "tolerances": rows,
        "cost": c_best,
        "baseline_cost": c_base,
        "cost_ratio_to_baseline": c_best / c_base,
        "constraint_pct": {f"{b:g}": float(100 * q) for b, q in zip(problem.betas_deg, q_best)},
        "active_constraints_beta_deg": active,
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
    return AllocationResult(report, spec, base_spec, history, samples, base_samples or None)


__all__ = [
    "AllocationProblem", "AllocationResult", "AllocationError", "InfeasibleTarget",
    "CostModel", "EvaluationStore", "OptimiserSettings", "OptimiserResult",
    "PercentileConstraint", "Variables",
    "allocate", "minimise", "iso_class", "default_costs", "baseline_tolerances",
    "quantile_weights", "ISO_2768", "PROCESS_LIMIT",
]
