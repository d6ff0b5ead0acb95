"""The dynamic solution path: time integration of the equations of motion with diffrax.

The state is the scaled relative one of ``state`` (deviation from the ideal kinematics in
units of 1 urad, integrated over the input angle); the start is the static equilibrium at
theta = 0 with the velocity of the quasi-static path through it (``initial_state``), so the
start-up transient is only the small dynamic correction.
"""

from __future__ import annotations

import dataclasses
import math
from typing import ClassVar

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx

from .integrators import AUTO, SOLVERS, auto_integrator
from .kinematics import CAGE, TWIST, CageSupport, Model
from .observables import Observables  # noqa: F401  (the result's observables)
from .dynamics import observe
from .state import (
    ENERGY_SCALE,
    STATE_SCALE,
    AbstractSolutionPath,
    SimulationResult,
    augmented_vector_field,
    equilibrium_residual,
    physical,
    residual_weights,
    result_code,
    start_guess,
    vector_field,
)


def _integer(lo):
    return lambda v: isinstance(v, (int, np.integer)) and not isinstance(v, bool) and v >= lo


# field -> (test, what is allowed): the numeric fields' limits, checked by SolverSettings and,
# under the configuration's key names, by the config loader (one table, so they cannot drift)
LIMITS = {
    **{name: (lambda v: 0.0 < float(v) <= 10.0, "a number in (0, 10]")
       for name in ("rtol", "atol", "newton_rtol", "newton_atol")},
    "settle_revolutions": (_integer(0), "an integer >= 0"),
    "measure_revolutions": (_integer(1), "an integer >= 1"),
    "samples_per_revolution": (_integer(32), "an integer >= 32 (to resolve orders up to 12 "
                               "without aliasing)"),
    "max_steps": (_integer(1), "an integer >= 1 (steps of the whole run)"),
}


class SolverSettings(AbstractSolutionPath):
    """The dynamic solution path: time integration of the equations of motion with diffrax
    (``Dynamic`` is the same class).  Fields marked static fix array shapes or the compiled
    program.

    rtol, atol: step-size control of the scaled state (atol in units of STATE_SCALE = 1 urad,
        and 1 urad of dq/dtheta, i.e. 1e-6 of irregularity).  The defaults reach the noise floor
        of the ideal joint (every non-6x order below 1e-9; docs/validation.md, "Accuracy")
        with the integrator ``auto`` takes (Tsit5: at 1e-5 / 1e-3, Kvaerno4's defaults until
        2026-12-25, Tsit5's ripple at beta = 0 was 1.5e-9; at 1e-6 / 1e-4 it is 1.6e-10, at
        1.0-2.3x the run time: 0.36 against 0.30-0.35 s a revolution on the ideal joint,
        0.80 against 0.35 s on the flatness error, docs/performance.md).
    newton_rtol, newton_atol: tolerances of the implicit stages' chord iterations, set on
        purpose rather than inherited from the step controller.  diffrax stops the chord
        iteration when the predicted remaining error is below kappa = 0.01 times this scale;
        inherited tolerances (1e-6) made most steps fail to converge and be rejected (7000
        steps per revolution instead of ~700, docs/performance.md).
    solver: "auto" (default): the explicit "tsit5", unless the joint's fastest modes do
        not oscillate and limit an explicit step far below what the motion asks for (then the
        implicit "kvaerno4"; ``integrators.choose``: measured, every joint with the paper's
        contacts takes Tsit5, 2.4-10x faster, at 100-1000 rpm), chosen by ``resolved`` from
        the joint's parameters before the program is compiled (``simulate`` does it); or the
        name of one of "kvaerno4" (implicit, L-stable ESDIRK), "kvaerno5", "kvaerno3",
        "tsit5", "dopri8"; or a diffrax solver object (e.g.
        ``diffrax.Kvaerno4(root_finder=...)``:
        then its own root finder's tolerances apply, not newton_rtol / newton_atol).  See
        docs/performance.md for when each is the right choice.
    settle_revolutions: revolutions integrated and discarded before measuring, so that the
        start-up transient (mainly the outer-ring torsional mode, ~3 kHz, about 1.5 % of
        critical, decaying by ~1e-7 per revolution at 1000 rpm) has died out.
    measure_revolutions, samples_per_revolution: the output grid (whole revolutions, uniform in
        the input angle, so order spectra are exact DFTs).
    checkpoints: reverse-mode memory of ``diffrax.RecursiveCheckpointAdjoint``: k stores k
        states and recomputes the rest; ``max_steps`` stores every step (nothing
        recomputed); None is diffrax's default, about sqrt(2 max_steps) states, so that each
        step is recomputed at most once (docs/guides/sensitivity.md has the measured
        trade-off on the sensitivity program: 0-10 % slower, 1/14 of the memory).
    fixed_steps: if set, that many constant steps per revolution instead of step-size
        control (rtol / atol then unused): the solution is then a smooth function of every
        input, so its reverse-mode gradient is the exact derivative of the very function
        evaluated, with no noise from accepted/rejected steps (``sensitivity``).
    progress: show a progress bar with the time left during the integration
        (``diffrax.TqdmProgressMeter``, on stderr); a program of its own (compiled once).
    """

    rtol: float = 1e-6
    atol: float = 1e-4
    newton_rtol: float = 1e-2
    newton_atol: float = 1.0
    settle_revolutions: int = eqx.field(static=True, default=1)
    measure_revolutions: int = eqx.field(static=True, default=1)
    samples_per_revolution: int = eqx.field(static=True, default=360)
    max_steps: int = eqx.field(static=True, default=40_000)
    solver: str | diffrax.AbstractSolver = eqx.field(static=True, default=AUTO)
    checkpoints: int | None = eqx.field(static=True, default=None)
    fixed_steps: int | None = eqx.field(static=True, default=None)
    progress: bool = eqx.field(static=True, default=False)

    def __check_init__(self):
        for name, (ok, allowed) in LIMITS.items():
            v = getattr(self, name)
            if not isinstance(v, jax.core.Tracer) and not ok(v):
                raise ValueError(f"SolverSettings.{name} = {v!r}; allowed: {allowed}")
        if self.fixed_steps is not None and not (
            64 <= self.fixed_steps
            and self.fixed_steps * (self.settle_revolutions + self.measure_revolutions)
            <= self.max_steps
        ):
            raise ValueError(
                f"SolverSettings.fixed_steps = {self.fixed_steps} per revolution; allowed: "
                f">= 64 and, over all revolutions, <= max_steps = {self.max_steps}"
            )
        if self.checkpoints is not None and self.checkpoints < 1:
            raise ValueError(
                f"SolverSettings.checkpoints = {self.checkpoints}; allowed: None or >= 1"
            )
        if not (isinstance(self.solver, diffrax.AbstractSolver) or self.solver in SOLVERS
                or self.solver == AUTO):
            raise ValueError(
                f"SolverSettings.solver = {self.solver!r}; allowed: a diffrax solver object "
                f"or one of the names {[AUTO] + sorted(SOLVERS)}"
            )

    method: ClassVar[str] = "dynamic"

    def solver_object(self) -> diffrax.AbstractSolver:
        """The diffrax solver: ``solver`` itself if it is one, else the one it names (with
        this path's Newton tolerances for the implicit ones)."""
        if isinstance(self.solver, diffrax.AbstractSolver):
            return self.solver
        if self.solver == AUTO:
            raise ValueError(
                "SolverSettings(solver='auto') is chosen from the joint's parameters before "
                "the program is traced: call settings.resolved(params, errors, beta) outside "
                "jit (simulate() does), or name an integrator (e.g. solver='tsit5')")
        return SOLVERS[self.solver](self)

    def resolved(self, params, errors, beta) -> "SolverSettings":
        """These settings with "auto" replaced by the integrator it takes for this joint
        (``integrators.auto_integrator``: concrete values, outside jit); else themselves."""
        if not (isinstance(self.solver, str) and self.solver == AUTO):
            return self
        return dataclasses.replace(self, solver=auto_integrator(params, errors, beta)[0])

    def allocation_error(self) -> str | None:
        return ("allocation runs on the quasi-static path (QuasiStaticSettings); the dynamic "
                "path's adaptive steps are not differentiable")

    def with_progress(self) -> "SolverSettings":
        return dataclasses.replace(self, progress=True)

    def irregularity(self, model: Model):
        res = self.solve(model)
        r = res.irregularity[-self.samples_per_revolution - 1:]
        ok = ((res.solver_result == diffrax.RESULTS.successful)
              & (res.equilibrium_result == optx.RESULTS.successful))
        return r, ok

    def solve(self, model: Model) -> SimulationResult:
        """Integrate from the equilibrium at theta = 0 (``initial_state``) through the settle
        and measured revolutions; observables on the output grid."""
        z0, eq_result, residual = initial_state(model)

        rev = 2.0 * math.pi
        n = self.samples_per_revolution * self.measure_revolutions
        th_start = rev * self.settle_revolutions
        th_end = rev * (self.settle_revolutions + self.measure_revolutions)
        ts = th_start + (th_end - th_start) * jnp.arange(n + 1) / n

        solver = self.solver_object()
        if self.fixed_steps is None:
            controller, dt0 = diffrax.PIDController(
                rtol=self.rtol, atol=self.atol, pcoeff=0.3, icoeff=0.4
            ), 1e-3
        else:
            controller, dt0 = diffrax.ConstantStepSize(), rev / self.fixed_steps
        sol = diffrax.diffeqsolve(
            diffrax.ODETerm(augmented_vector_field),
            solver,
            t0=0.0,
            t1=th_end,
            dt0=dt0,
            y0=jnp.concatenate([z0, jnp.zeros(2)]),
            args=model,
            saveat=diffrax.SaveAt(ts=ts),
            stepsize_controller=controller,
            max_steps=self.max_steps,
            adjoint=diffrax.RecursiveCheckpointAdjoint(checkpoints=self.checkpoints),
            throw=False,
            # ~1000 refreshes over a default run (~10^4 steps): no measurable cost
            progress_meter=(diffrax.TqdmProgressMeter(refresh_steps=10) if self.progress
                            else diffrax.NoProgressMeter()),
        )

        def obs_at(theta, z):
            q, qd, t = physical(model, theta, z)
            return observe(model, q, qd, t)

        nq = model.contact.n_coordinates()
        obs = jax.vmap(obs_at)(sol.ts, sol.ys[:, : 2 * nq])
        irregularity = STATE_SCALE * sol.ys[:, nq + TWIST]
        return SimulationResult(
            beta=model.beta,
            t=sol.ts / model.params.omega_in,
            theta_in=sol.ts,
            irregularity=irregularity,
            obs=obs,
            net_work=ENERGY_SCALE * sol.ys[:, 2 * nq],
            dissipated_energy=ENERGY_SCALE * sol.ys[:, 2 * nq + 1],
            initial_residual=residual,
            num_steps=sol.stats["num_steps"],
            num_accepted_steps=sol.stats["num_accepted_steps"],
            num_rejected_steps=sol.stats["num_rejected_steps"],
            solver_result=sol.result,
            equilibrium_result=eq_result,
            residual_theta=jnp.zeros(()),
            result=result_code(eq_result, sol.result, jnp.all(jnp.isfinite(irregularity)), False),
            samples_per_revolution=self.samples_per_revolution,
            method=self.method,
        )


def initial_state(model: Model, theta0=0.0, rtol=1e-12, atol=1e-9, max_steps=256):
    """Static equilibrium at theta0 and the velocity of the quasi-static path through it.

    The quasi-static balance (accelerations with zero relative velocity, so the inertial loads
    of steady rotation are included) is solved by optimistix's Dogleg trust region on the
    mass-weighted residual, from the ideal kinematics twisted by the nominal elastic twist.
    Plain Newton diverges from there: at zero deflection a Hertz spring has zero stiffness, so
    the cage tilt starts with a singular Jacobian; the trust region steps through it.
    The initial relative velocity is dq*/dtheta of the equilibrium path (implicit function
    theorem), so the start-up transient is only the small dynamic correction.
    Differentiated in reverse mode by the implicit function theorem along the four solves
    (``_start``'s own rule), not through the solvers.
    Returns (z0, optimistix result, max |acceleration residual| in state units).
    """
    theta0 = jnp.asarray(theta0, dtype=jnp.float64)
    floor = model.contact.hints.newton_atol  # a model's soft directions (its SolverHints)
    if floor is not None:
        atol = max(atol, floor)
    (_, zvel, zacc, zpos), result = _start(model, theta0, rtol, atol, max_steps)
    residual = jnp.max(jnp.abs(_dyn_residual(model, theta0, zpos, zvel, zacc)))
    return jnp.concatenate([zpos, zvel]), result, residual


def _g(model, theta, zp):
    """G(z, theta): the quasi-static balance (``equilibrium_residual``)."""
    return equilibrium_residual(zp, (model, theta))


# Step of the central difference that gives the path's second derivative [rad of input
# angle]: its truncation error is h^2/6 |G_ssss| / |G_ss| relative, at most h^2 12^2 / 6 =
# 2.4e-9 for a path with content up to order 12, and its round-off eps |G_s| / h ~1e-11;
# measured 2e-10 .. 1.3e-9 on the paper's cases (a test), far below what the start needs
# (z'' only puts the start on the periodic orbit up to O((omega / omega_n)^4)).
PATH_STEP = 1e-5


def _path_terms(model, theta0, x1, zvel, zacc):
    """G_z z'' + d2/ds2 G(x1 + s z', theta0 + s): zero on the quasi-static path, whose second
    theta-derivative z'' it defines (G_z z'' = -G_ss).  G_ss is the central difference of the
    exact first derivative along the path (``_path_velocity`` at s = +-h, h = PATH_STEP), so
    the condition holds first derivatives of the equations of motion and its reverse pass
    second ones, not the third derivatives of G_ss itself (measured on the start's value and
    gradient, one after the other on this 2-core machine: traced and lowered in 13.2 s
    against 20.5 s, compiled in 57.1 s against 65.4 s, 26.3 M characters of HLO against
    29.1 M); z'' differs from the exact derivative's by ~1e-9 relative (a test), and the
    start stays a smooth function, differentiated exactly."""
    h = jnp.asarray([PATH_STEP, -PATH_STEP])
    g_s = jax.vmap(lambda s: _path_velocity(model, theta0 + s, x1 + s * zvel, zvel))(h)
    g_ss = (g_s[0] - g_s[1]) / (2.0 * PATH_STEP)
    return jax.jvp(lambda z: _g(model, theta0, z), (x1,), (zacc,))[1] + g_ss


def _path_velocity(model, theta0, x1, zvel):
    """G_z z' + G_theta: the first theta-derivative of G along x1 + s z' (G_theta alone
    for z' = 0)."""
    return jax.jvp(lambda s: _g(model, theta0 + s, x1 + s * zvel), (jnp.zeros(()),),
                   (jnp.ones(()),))[1]


def _add(a, b):
    """Sum of two cotangents of the model (None where a leaf is not differentiated)."""
    return jax.tree.map(lambda x, y: x + y, a, b)


def _dyn_residual(model, theta0, zp, zvel, zacc):
    """The full equations of motion at position zp with the path's velocity and acceleration
    imposed, F(zp, z', theta0) - z'' (the cage row pinned where the cage is on the bisector)."""
    f = vector_field(theta0, jnp.concatenate([zp, zvel]), model)[zp.shape[0]:] - zacc
    if model.params.cage_support is CageSupport.BISECTOR:
        f = f.at[CAGE].set(zp[CAGE])
    return f


def _solve_start(model, theta0, rtol, atol, max_steps):
    p = model.params
    weights = residual_weights(p)
    sol = optx.least_squares(
        lambda z, args: equilibrium_residual(z, args) * weights,
        optx.Dogleg(rtol=rtol, atol=atol),
        start_guess(model, theta0),
        args=(model, theta0),
        max_steps=max_steps,
        throw=False,
    )
    x1 = sol.value

    # Quasi-static path z*(theta): G(z*, theta) = 0.  Its first two derivatives by the implicit
    # function theorem: G_z z' = -G_theta, G_z z'' = -d2/ds2 G(z* + s z', theta + s).
    def g(zp, th):
        return _g(model, th, zp)

    jac = jax.jacfwd(g)(x1, theta0)
    lu = jax.scipy.linalg.lu_factor(jac)  # one factorisation: z', z'' and the reverse pass
    zvel = -jax.scipy.linalg.lu_solve(lu, _path_velocity(model, theta0, x1, jnp.zeros_like(x1)))
    zacc = -jax.scipy.linalg.lu_solve(lu, _path_terms(model, theta0, x1, zvel,
                                                      jnp.zeros_like(x1)))

    # Dynamic correction: with the path's velocity and acceleration imposed, solve the full
    # equations of motion F(z, z', theta0) = z'' for the position.  This puts the start on the
    # periodic orbit up to O((omega/omega_n)^4) and leaves only a tiny transient in the lightly
    # damped torsion and cage modes (about 1 % of critical).
    sol2 = optx.least_squares(
        lambda zp, args: _dyn_residual(model, theta0, zp, zvel, zacc) * weights,
        optx.Dogleg(rtol=rtol, atol=atol), x1, max_steps=max_steps, throw=False,
    )
    result = optx.RESULTS.where(sol.result == optx.RESULTS.successful, sol2.result, sol.result)
    return (x1, zvel, zacc, sol2.value), result, lu


@eqx.filter_custom_vjp
def _start(model, theta0, rtol, atol, max_steps):
    """(x1, z', z'', z0) of ``initial_state`` and the solvers' result: x1 the static
    equilibrium, z' and z'' the path's derivatives there, z0 the dynamically corrected
    position."""
    return _solve_start(model, theta0, rtol, atol, max_steps)[:2]


@_start.def_fwd
def _start_fwd(perturbed, model, theta0, rtol, atol, max_steps):
    out, result, lu = _solve_start(model, theta0, rtol, atol, max_steps)
    return (out, result), (out, lu)


@_start.def_bwd
def _start_bwd(residuals, cotangent, perturbed, model, theta0, rtol, atol, max_steps):
    """The reverse pass by the implicit function theorem, stage by stage backwards through
    the four conditions G(x1) = 0, G_z z' + G_theta = 0, G_z z'' + G_ss = 0 and
    F(z0, z') - z'' = 0: each stage one transposed solve and one vector-Jacobian product of
    its residual with respect to its inputs and the model at once.  Differentiating
    through the solvers instead (optimistix's implicit adjoint of each least-squares solve,
    the transposes of the materialised Jacobian and of the second derivatives) made the
    reverse-mode program several times larger; this is the same derivative (a test)."""
    (x1, zvel, zacc, z0), lu = residuals
    c1, cv, ca, c0 = (jnp.zeros_like(x) if c is None else c
                      for c, x in zip(cotangent[0], (x1, zvel, zacc, z0)))
    solve_t = lambda b: jax.scipy.linalg.lu_solve(lu, b, trans=1)  # noqa: E731  G_z^T x = b

    def pull(fn, primals, cot):  # one product per condition, its model part included
        return eqx.filter_vjp(fn, primals)[1](cot)[0]

    # F(z0, z', z'') = 0 for z0
    j0 = jax.jacfwd(lambda zp: _dyn_residual(model, theta0, zp, zvel, zacc))(z0)
    mu = -jnp.linalg.solve(j0.T, c0)
    gv, ga, grad = pull(lambda a: _dyn_residual(a[2], theta0, z0, a[0], a[1]),
                        (zvel, zacc, model), mu)
    cv, ca = cv + gv, ca + ga
    # G_z z'' + G_ss = 0 for z''
    mu = -solve_t(ca)
    g1, gv, gm = pull(lambda a: _path_terms(a[2], theta0, a[0], a[1], zacc),
                      (x1, zvel, model), mu)
    c1, cv, grad = c1 + g1, cv + gv, _add(grad, gm)
    # G_z z' + G_theta = 0 for z'
    mu = -solve_t(cv)
    g1, gm = pull(lambda a: _path_velocity(a[1], theta0, a[0], zvel), (x1, model), mu)
    c1, grad = c1 + g1, _add(grad, gm)
    # G(x1) = 0 for x1
    grad = _add(grad, pull(lambda m: _g(m, theta0, x1), model, -solve_t(c1)))
    return jax.tree.map(lambda g, p: g if p else None, grad, perturbed,
                        is_leaf=lambda x: x is None)
