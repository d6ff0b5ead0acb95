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
import lineax as lx
import numpy as np
import optimistix as optx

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
    path_derivative,
    physical,
    residual_weights,
    result_code,
    start_guess,
    vector_field,
)


def _kvaerno(cls):
    return lambda s: cls(root_finder=diffrax.VeryChord(rtol=s.newton_rtol, atol=s.newton_atol))


# the integrators ``SolverSettings.solver`` may name (the configuration edge's strings)
SOLVERS = {
    "kvaerno5": _kvaerno(diffrax.Kvaerno5),
    "kvaerno4": _kvaerno(diffrax.Kvaerno4),
    "kvaerno3": _kvaerno(diffrax.Kvaerno3),
    "tsit5": lambda s: diffrax.Tsit5(),
    "dopri8": lambda s: diffrax.Dopri8(),
}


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
        of the ideal joint (every non-6x order below 1e-9; docs/validation.md, "Accuracy").
    newton_rtol, newton_atol: tolerances of the implicit stages' chord iterations, set on
        purpose rather than inherited from the step controller.  diffrax stops the chord
        iteration when the predicted remaining error is below kappa = 0.01 times this scale;
        inherited tolerances (1e-6) made most steps fail to converge and be rejected (7000
        steps per revolution instead of ~700, docs/performance.md).
    solver: a diffrax solver object (e.g. ``diffrax.Kvaerno4(root_finder=...)``: then its own
        root finder's tolerances apply, not newton_rtol / newton_atol), or the name of one at
        the configuration edge: "kvaerno4" (default, implicit, L-stable ESDIRK), "kvaerno5",
        "kvaerno3", or the explicit "tsit5" / "dopri8" (see docs/performance.md for when each is the right
        choice).
    settle_revolutions: revolutions integrated and discarded before measuring, so that the
        start-up transient (mainly the outer-ring torsional mode, ~3 kHz, about 1.5 % of
        critical, decaying by ~1e-7 per revolution at 1000 rpm) has died out.
    measure_revolutions, samples_per_revolution: the output grid (whole revolutions, uniform in
        the input angle, so order spectra are exact DFTs).
    checkpoints: reverse-mode memory of ``diffrax.RecursiveCheckpointAdjoint``: k stores k
        states and recomputes the rest; ``max_steps`` stores every step (nothing
        recomputed); None is diffrax's default, about sqrt(2 max_steps) states, so that each
        step is recomputed at most once (see ``sensitivity`` and docs/guides/sensitivity.md for the measured
        trade-off).
    fixed_steps: if set, that many constant steps per revolution instead of step-size
        control (rtol / atol then unused): the solution is then a smooth function of every
        input, so its reverse-mode gradient is the exact derivative of the very function
        evaluated, with no noise from accepted/rejected steps (``sensitivity``).
    progress: show a progress bar with the time left during the integration
        (``diffrax.TqdmProgressMeter``, on stderr); a program of its own (compiled once).
    """

    rtol: float = 1e-5
    atol: float = 1e-3
    newton_rtol: float = 1e-2
    newton_atol: float = 1.0
    settle_revolutions: int = eqx.field(static=True, default=1)
    measure_revolutions: int = eqx.field(static=True, default=1)
    samples_per_revolution: int = eqx.field(static=True, default=360)
    max_steps: int = eqx.field(static=True, default=40_000)
    solver: str | diffrax.AbstractSolver = eqx.field(static=True, default="kvaerno4")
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
        if not (isinstance(self.solver, diffrax.AbstractSolver) or self.solver in SOLVERS):
            raise ValueError(
                f"SolverSettings.solver = {self.solver!r}; allowed: a diffrax solver object "
                f"or one of the names {sorted(SOLVERS)}"
            )

    method: ClassVar[str] = "dynamic"

    def solver_object(self) -> diffrax.AbstractSolver:
        """The diffrax solver: ``solver`` itself if it is one, else the one it names (with
        this path's Newton tolerances for the implicit ones)."""
        if isinstance(self.solver, diffrax.AbstractSolver):
            return self.solver
        return SOLVERS[self.solver](self)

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
    Returns (z0, optimistix result, max |acceleration residual| in state units).
    """
    p = model.params
    theta0 = jnp.asarray(theta0, dtype=jnp.float64)
    weights = residual_weights(p)
    guess = start_guess(model, theta0)
    floor = model.contact.hints.newton_atol  # a model's soft directions (its SolverHints)
    if floor is not None:
        atol = max(atol, floor)
    sol = optx.least_squares(
        lambda z, args: equilibrium_residual(z, args) * weights,
        optx.Dogleg(rtol=rtol, atol=atol),
        guess,
        args=(model, theta0),
        max_steps=max_steps,
        throw=False,
    )
    zpos = sol.value

    # Quasi-static path z*(theta): G(z*, theta) = 0.  Its first two derivatives by the implicit
    # function theorem: G_z z' = -G_theta, G_z z'' = -d2/ds2 G(z* + s z', theta + s).
    def g(zp, th):
        return equilibrium_residual(zp, (model, th))

    jac = lx.MatrixLinearOperator(jax.jacfwd(g)(zpos, theta0))
    zvel = path_derivative(g, zpos, theta0, jac)

    def dg_ds(s):
        return jax.jvp(lambda s_: g(zpos + s_ * zvel, theta0 + s_), (s,), (jnp.ones(()),))[1]

    d2g = jax.jvp(dg_ds, (jnp.zeros(()),), (jnp.ones(()),))[1]
    zacc = -lx.linear_solve(jac, d2g, throw=False).value

    # Dynamic correction: with the path's velocity and acceleration imposed, solve the full
    # equations of motion F(z, z', theta0) = z'' for the position.  This puts the start on the
    # periodic orbit up to O((omega/omega_n)^4) and leaves only a tiny transient in the lightly
    # damped torsion and cage modes (about 1 % of critical).
    def dyn_residual(zp, args):
        f = vector_field(theta0, jnp.concatenate([zp, zvel]), model)[zp.shape[0]:] - zacc
        if p.cage_support is CageSupport.BISECTOR:
            f = f.at[CAGE].set(zp[CAGE])
        return f * weights

    sol2 = optx.least_squares(
        dyn_residual, optx.Dogleg(rtol=rtol, atol=atol), zpos,
        max_steps=max_steps, throw=False,
    )
    zpos = sol2.value
    residual = jnp.max(jnp.abs(dyn_residual(zpos, None) / weights))
    result = optx.RESULTS.where(sol.result == optx.RESULTS.successful, sol2.result, sol.result)
    return jnp.concatenate([zpos, zvel]), result, residual
