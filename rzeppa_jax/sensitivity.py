"""Exact sensitivities: the gradient of an irregularity metric with respect to all 30
manufacturing errors and to the nominal design, from one reverse pass through
``diffrax.diffeqsolve`` (discretise-then-optimise, ``RecursiveCheckpointAdjoint``).

The start of each simulation (the static equilibrium at t = 0 and its dynamic correction,
optimistix solves) is differentiated by the implicit function theorem through its conditions
(``dynamic._start``'s own reverse rule), not through the solvers. ``GRADIENT_SETTINGS``
integrate with constant steps: diffrax does not differentiate the step-size controller's
decisions, so with adaptive steps the gradient would be that of the solution on a frozen
step sequence, while the function itself jumps whenever a step is accepted differently; with
constant steps the metric is a smooth function of every input and the gradient is its exact
derivative (tests: central finite differences, the Taylor remainder).

One compiled program serves every metric and every component: it returns the gradient of
``weights . metric_vector`` for a weight vector that is an ordinary (traced) input.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from . import _stored, metrics
from .errors import FIELDS, N_BALLS, Errors, errors_from_flat, errors_to_flat
from .params import DEG, JointParams
from .simulate import SimulationError, SolverSettings, check_beta
from .state import raise_for
from .simulate import _simulate as _simulate_program

METRIC_KINDS = ("rms", "mean_square", "order", "smooth_peak_to_peak")
MAX_ORDER = 12
# Layout of the metric vector that one compiled program returns (see ``metric_vector``).
_RMS, _MS, _SPP = 0, 1, 2
_AMP = 3  # |c_k|, k = 1..12
_RE = _AMP + MAX_ORDER  # Re c_k
_IM = _RE + MAX_ORDER  # Im c_k
N_METRICS = _IM + MAX_ORDER

# Explicit Tsit5 at 8448 constant steps per revolution (a multiple of 6: the step grid keeps
# the six-fold symmetry), no settle revolution (the start is
# already on the quasi-static path with its dynamic correction, so the transient is ~1e-9),
# 64 samples (the mean square of content up to order 31 exactly).  Constant steps make the
# metric a smooth function of every input: the reverse-mode gradient is then the exact
# derivative of the very function evaluated, where step-size control would add a
# discontinuous dependence through the accepted steps (measured: finite differences of the
# adaptive solution at rtol 1e-7 scatter by 1e-2 .. 1 relative).  8448 steps per revolution
# hold the RMS within 3.4e-6 of an rtol-1e-10 adaptive reference for the paper's errors and
# for 1 mm flatness / 2 deg inclination ones (experiments/bench_sensitivity.py,
# docs/guides/sensitivity.md).  diffrax's default checkpoints (about sqrt(2 max_steps)
# stored states, each step recomputed once): storing every step instead ran 0-10 % faster
# when both programs were timed round-robin (4.17 against 4.16 s and 3.31 against 3.70 s,
# medians of 9, experiments/bench_sensitivity.py, 2026-12-25) for 14x the buffers.
GRADIENT_SETTINGS = SolverSettings(
    solver="tsit5", settle_revolutions=0, measure_revolutions=1, samples_per_revolution=64,
    fixed_steps=8448, max_steps=8448 + 16, checkpoints=None,
)


def metric_vector(r, samples_per_revolution: int, width):
    """Every metric of one revolution of r, as one vector: [rms, mean square, smooth
    peak-to-peak (softness ``width``), |c_1..12|, Re c_1..12, Im c_1..12]."""
    c = metrics.order_components(r, samples_per_revolution, MAX_ORDER)[1:]
    re, im = jnp.real(c), jnp.imag(c)
    return jnp.concatenate([
        jnp.stack([metrics.rms(r), metrics.mean_square(r),
                   metrics.smooth_peak_to_peak(r, width)]),
        metrics.safe_sqrt(re**2 + im**2), re, im,
    ])


class Metric(eqx.Module):
    """A scalar irregularity metric of one revolution of r = omega_o / omega_in - 1.

    kind: "rms" (about the mean), "mean_square", "order" (amplitude |c_k| of rotation order
        ``order``), "smooth_peak_to_peak" (soft max - soft min at softness ``width``).
    The amplitudes are not differentiable at exactly zero error (|c| at c = 0); use
    ``component_jacobian`` there.  Every kind is one row of ``metric_vector``, selected by a
    weight vector, so one compiled program serves all of them.
    """

    kind: str = eqx.field(static=True, default="rms")
    order: int = eqx.field(static=True, default=1)
    width: float = eqx.field(static=True, default=1e-6)

    def __check_init__(self):
        if self.kind not in METRIC_KINDS:
            raise ValueError(f"Metric kind = {self.kind!r}; allowed: {', '.join(METRIC_KINDS)}")
        if not 1 <= self.order <= MAX_ORDER:
            raise ValueError(f"Metric order = {self.order}; allowed 1 .. {MAX_ORDER}")
        if not self.width > 0:
            raise ValueError(f"Metric width = {self.width}; must be > 0")

    @property
    def index(self) -> int:
        return {"rms": _RMS, "mean_square": _MS, "smooth_peak_to_peak": _SPP,
                "order": _AMP + self.order - 1}[self.kind]

    def weights(self):
        return jnp.zeros(N_METRICS).at[self.index].set(1.0)

    @property
    def label(self) -> str:
        return {"rms": "RMS irregularity", "mean_square": "mean-square irregularity",
                "order": f"order-{self.order} amplitude",
                "smooth_peak_to_peak": "smooth peak-to-peak irregularity"}[self.kind]


class Design(eqx.Module):
    """Continuous nominal design variables (SI): groove inclination gamma [rad], pressure
    angle alpha [rad], articulation angle beta [rad]."""

    groove_inclination: jax.Array
    pressure_angle: jax.Array
    beta: jax.Array


def _last_revolution(res, settings):
    return res.irregularity[-settings.samples_per_revolution - 1 :]


def _apply(params: JointParams, design: Design) -> JointParams:
    return eqx.tree_at(lambda p: (p.groove_inclination, p.pressure_angle), params,
                       (design.groove_inclination, design.pressure_angle))


@eqx.filter_jit
def _value_and_grad(params, errors, design, settings, weights, width):
    """weights . metric_vector and its gradient w.r.t. (errors, design); aux: the whole
    metric vector and the solver's codes.  One program for every metric and component."""

    def f(inputs):
        e, d = inputs
        res = _simulate_program(_apply(params, d), e, d.beta, settings)
        m = metric_vector(_last_revolution(res, settings), settings.samples_per_revolution,
                          width)
        # (not the start's residual: as an output it would keep a whole evaluation of the
        # equations of motion in the reverse-mode program, 2 % of its operations)
        return weights @ m, (m, res.result, res.solver_result, res.equilibrium_result,
                             res.num_steps)

    return eqx.filter_value_and_grad(f, has_aux=True)((errors, design))


class Sensitivity(eqx.Module):
    """value: the metric; errors: d value / d error (an Errors pytree, per SI unit);
    design: d value / d (gamma, alpha, beta) [per rad]; metrics: the whole metric vector
    (``metric_vector``) of the same run."""

    value: jax.Array
    errors: Errors
    design: Design
    metrics: jax.Array
    num_steps: jax.Array

    def to_engineering(self, percent: bool = True) -> dict:
        """Per mm and per deg (and in % of irregularity per unit if ``percent``)."""
        k = 100.0 if percent else 1.0
        out = {}
        for f in FIELDS:
            per, unit = per_unit(f)
            out[f"{f}_per_{unit}"] = (np.asarray(getattr(self.errors, f)) * per * k).tolist()
        for f in ("groove_inclination", "pressure_angle", "beta"):
            out[f"{f}_per_deg"] = float(np.asarray(getattr(self.design, f)) * DEG * k)
        return out


def _check_constant_steps(settings) -> None:
    """The gradient is the derivative of the function evaluated only at constant steps."""
    if getattr(settings, "fixed_steps", None) is None:
        raise ValueError(
            "SolverSettings.fixed_steps = None: a gradient through step-size control is not "
            "the derivative of the metric (diffrax does not differentiate the controller's "
            "decisions; through adaptive Kvaerno4 at rtol 1e-8 it was off by 2.6 % of the "
            "largest entry, experiments/gradient_solvers.py); allowed: constant steps, e.g. "
            "sensitivity.GRADIENT_SETTINGS (Tsit5, 8448 steps per revolution)")


def _run(params, errors, beta, weights, width, settings, *, constant_steps_only=True):
    if constant_steps_only:
        _check_constant_steps(settings)
    params = JointParams() if params is None else params
    errors = Errors.zeros() if errors is None else errors
    check_beta(beta, params)
    f64 = lambda x: jnp.asarray(x, dtype=jnp.float64)  # noqa: E731
    params, errors, settings = jax.tree.map(f64, (params, errors, settings))
    design = Design(params.groove_inclination, params.pressure_angle, f64(beta))
    # through a stored trace where the compilation cache is on (_stored: a later run loads
    # the traced reverse-mode program instead of tracing it, ~45 s)
    (value, (mvec, code, sr, er, steps)), (g_err, g_des) = _stored.call(
        _value_and_grad, params, errors, design, settings, f64(weights), f64(width))
    raise_for(code, f"beta = {float(beta) / DEG:.4g} deg", er, sr, steps=int(steps))
    if not bool(jnp.all(jnp.isfinite(mvec))) or not all(
        bool(jnp.all(jnp.isfinite(x))) for x in jax.tree.leaves((g_err, g_des))
    ):
        raise SimulationError(
            "non-finite metric or gradient; the errors may be too large for the constant "
            "step size (try SolverSettings(fixed_steps=...) larger)"
        )
    return Sensitivity(value, g_err, g_des, mvec, steps)


def value_and_grad(
    params: JointParams | None = None,
    errors: Errors | None = None,
    beta=15.0 * DEG,
    metric: Metric = Metric(),
    settings: SolverSettings = GRADIENT_SETTINGS,
) -> Sensitivity:
    """The metric and its gradient with respect to every error and to (gamma, alpha, beta),
    in one call: a forward simulation and one reverse pass through ``diffeqsolve``."""
    return _run(params, errors, beta, metric.weights(), metric.width, settings)


_flatten = errors_to_flat  # the shared 30-entry layout (errors.py)
_unflatten = errors_from_flat


def component_jacobian(params=None, errors=None, beta=15.0 * DEG, orders=(1, 2),
                       settings: SolverSettings = GRADIENT_SETTINGS):
    """(c, J): the complex order components c_k (k in ``orders``) of the irregularity and
    their first-order sensitivities J[k, i] = d c_k / d e_i to the 30 errors (SI, entries
    in ``entry_names`` order), from 2 len(orders) reverse passes of the one compiled program.
    Smooth also at zero error, where the amplitudes |c_k| are not: |J[k, i]| is how much of
    order k a unit error i excites."""
    rows, comps = [], []
    for k in orders:
        parts = []
        for base in (_RE, _IM):
            w = jnp.zeros(N_METRICS).at[base + k - 1].set(1.0)
            s = _run(params, errors, beta, w, 1e-6, settings)
            parts.append((float(s.value), np.asarray(_flatten(s.errors))))
        comps.append(parts[0][0] + 1j * parts[1][0])
        rows.append(parts[0][1] + 1j * parts[1][1])
    return np.asarray(comps), np.stack(rows)


def entry_names() -> list[str]:
    """Names of the 30 error entries in ``component_jacobian`` order (groove j = 1..6)."""
    return [f"{f}[{j + 1}]" for f in FIELDS for j in range(N_BALLS)]


def per_unit(field: str) -> tuple[float, str]:
    """SI per engineering unit of an error field, and the unit (the Monte Carlo spec's table)."""
    from .montecarlo import FIELD_KEY, SPEC_KEYS

    _, si_per_unit, unit = SPEC_KEYS[FIELD_KEY[field]]
    return si_per_unit, unit


__all__ = [
    "GRADIENT_SETTINGS",
    "Metric",
    "Design",
    "Sensitivity",
    "value_and_grad",
    "metric_vector",
    "batched_metric",
    "batched_metric_vector",
    "design_metric_vector",
    "forward_metric_vector",
    "component_jacobian",
    "entry_names",
    "per_unit",
]


def batched_metric(params: JointParams, beta, metric: Metric | None = None):
    """The metric ``value_and_grad`` differentiates, as one jitted program vmapped over flat
    error vectors (n, 30) [m, rad]: the same constant-step simulation, without the gradient.
    Constant steps run in lockstep, so a batch costs no more than its members: the cheap way
    to evaluate many perturbed states (finite differences, noise and Taylor checks)."""
    metric = Metric("rms") if metric is None else metric
    vectors = batched_metric_vector(params, beta, metric.width)
    w = metric.weights()
    return lambda x: vectors(x) @ w


def batched_metric_vector(params: JointParams, beta, width: float = Metric().width):
    """Every metric at once, (n, N_METRICS) rows of ``metric_vector`` for flat error vectors
    (n, 30): one forward program serves every metric's finite differences, as one gradient
    program serves every metric (a metric's value is its ``weights()`` times a row).

    The program is ``design_metric_vector``'s, with the design and the angle the same for
    every member: a batch of n perturbed designs and one of n perturbed errors are then the
    same compiled program (the batch shape and ``width`` fix it), not two."""
    def rows(x):
        x = jnp.asarray(x, jnp.float64)
        n = x.shape[0]
        spread = lambda v: jnp.broadcast_to(jnp.asarray(v), (n,) + jnp.shape(v))  # noqa: E731
        return design_metric_vector(jax.tree.map(spread, params), x, spread(beta), width)

    return rows


@eqx.filter_jit
def design_metric_vector(params: JointParams, x, beta, width: float = Metric().width):
    """``forward_metric_vector`` of n joints at once, each with its own design, errors and
    angle: ``params`` with a leading axis n on every array, x (n, 30), beta (n,).  Forward
    only, one program for every batch of the same size: the finite differences of the
    errors and of the design (tests) run through it alike."""
    return jax.vmap(lambda p, xx, b: forward_metric_vector(p, xx, b, width))(params, x, beta)


def forward_metric_vector(params: JointParams, x, beta, width: float = Metric().width):
    """Every metric (a ``metric_vector`` row) of the constant-step simulation that
    ``value_and_grad`` differentiates, at flat errors x (30,) [m, rad], forward only; pure,
    so that it can be vmapped over the errors (``batched_metric_vector``) or over the
    design (params, beta) for finite differences."""
    settings = GRADIENT_SETTINGS
    spr = settings.samples_per_revolution
    res = _simulate_program(params, _unflatten(x), beta, settings)
    return metric_vector(res.irregularity[-spr - 1:], spr, width)
