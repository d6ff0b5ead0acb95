"""The optax loop on the augmented Lagrangian of the inequality constraints (package
docstring): ``minimise`` and its settings."""

from __future__ import annotations

import dataclasses
import math
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np
import optax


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
        done = _converged(history, settings)
        if done is not None:
            converged, reason = True, done
            break
        u = u_new
    u, it, g = _onto_constraint(history, cost, constraints, u, lower, upper)
    if g > 0.0:
        return OptimiserResult(u, it, False,
                               reason + f"; the last iterate violates the constraint by {g:.3g}",
                               lam if lam is not None else np.zeros(0), history)
    return OptimiserResult(u, it, converged, reason, lam, history)


def _converged(history, settings: OptimiserSettings) -> str | None:
    """The stopping message if the last ``patience`` iterations are all feasible and changed
    the cost and the tolerances by less than ``rtol`` and ``xtol``, else None."""
    if len(history) <= settings.patience:
        return None
    window = history[-settings.patience - 1:]
    feas = all(max(h["constraints"]) <= settings.feasibility_tol for h in window[1:])
    dcost = abs(window[-1]["cost"] - window[0]["cost"]) / abs(window[-1]["cost"])
    du = np.max(np.abs(np.asarray(window[-1]["u"]) - np.asarray(window[0]["u"])))
    if feas and dcost <= settings.rtol and du <= settings.xtol:
        return (f"converged: feasible within {settings.feasibility_tol:g}, cost "
                f"changed {dcost:.1e} and log t {du:.1e} over {settings.patience} "
                "iterations")
    return None


def _onto_constraint(history, cost, constraints, u, lower, upper):
    """(u, iteration, worst constraint value) of the returned point."""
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
    return u, it, g
