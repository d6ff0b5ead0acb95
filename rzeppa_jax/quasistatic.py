"""Kineto-static solution path: the joint's equilibrium swept over the input angle.

At 1000 rpm the first excitation of the joint (order 1, ~17 Hz) lies two to three decades
below its contact natural frequencies (1-10 kHz), so the steady running state is, up to a
correction of order (f / f_n)^2 ~ 1e-4, the equilibrium of the same springs at each input
angle.  This module solves that equilibrium directly, with optimistix, at every angle of one
revolution at once (``jax.vmap``), and differentiates it by the implicit function theorem:

* the coordinates z*(theta) solve G(z, theta; params, errors) = 0, the equations of motion
  with the elastic coordinates at rest relative to the rigid kinematics (so the inertial loads
  of steady rotation, centrifugal and gyroscopic, are included when ``inertial=True``; with
  ``inertial=False`` G is the pure statics of the springs and the torque);
* the irregularity omega_o / omega_in - 1 = d twist*/d theta comes from the same linearisation,
  G_z z' = -G_theta (implicit differentiation, not finite differences of the sampled curve);
* gradients with respect to errors and parameters go through optimistix's ``ImplicitAdjoint``
  (one linear solve per angle, no unrolled Newton iterations).

The coordinates are the same scaled relative ones as the dynamic path (``simulate``): z is the
deviation from the ideal kinematics in units of 1 urad.  Every angle starts from the ideal
kinematic configuration twisted by the nominal elastic twist; a trust region (Dogleg) takes the
first steps, because at zero deflection a Hertz spring has zero stiffness (the cage tilt is
singular there) and plain Newton may diverge, then converges quadratically.
"""

from __future__ import annotations

import math

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import lineax as lx
import optimistix as optx

from . import clearance as _cl
from .dynamics import (
    CAGE,
    TWIST,
    Model,
    make_model,
    observe,
    paper_deflections,
    positions,
    potential,
    spring_forces,
)
from .errors import Errors
from .params import DEG, CageSupport, JointParams
from .simulate import (
    STATE_SCALE,
    SimulationResult,
    _equilibrium_residual,
    _kinematic_reference,
    _residual_weights,
    run_checked,
    start_guess,
)


class QuasiStaticSettings(eqx.Module):
    """Settings of the kineto-static path; passing it as ``settings`` to ``simulate`` selects
    that path (``SolverSettings`` selects the time integration).

    samples_per_revolution: input angles solved (uniform over one revolution; the result has
        one more sample, the first repeated one period later, like the dynamic path's grid).
    inertial: include the inertial loads of steady rotation at omega_in (what the dynamic
        solution sees); False gives the pure statics.
    rtol, atol: Newton termination: step below atol + rtol |z| (z in urad) and the
        residual below atol (generalised forces in N m).  The round-off floor of the residual
        is ~1e-11 N m at the nominal load (forces of 1e2 N from deflections of 1e-6 m computed
        as differences of positions of 2e-2 m) and ~1e-9 N m at the kN loads of the paper's
        error cases, so atol = 1e-8 is always reachable; Newton's last step then leaves z
        exact to far below 1e-6 urad.
    max_steps: Newton / trust-region iterations per angle (the trust region from the ideal
        kinematics uses 10-25, Newton along the continuation 2-4).
    chains: parallel continuation chains over the revolution (see ``_sweep``).
    """

    samples_per_revolution: int = eqx.field(static=True, default=128)
    inertial: bool = eqx.field(static=True, default=True)
    rtol: float = 1e-10
    atol: float = 1e-8
    max_steps: int = eqx.field(static=True, default=64)
    chains: int = eqx.field(static=True, default=8)

    def __check_init__(self):
        if self.samples_per_revolution < 32:
            raise ValueError(
                f"QuasiStaticSettings.samples_per_revolution = {self.samples_per_revolution}; "
                "allowed: an integer >= 32 (to resolve orders up to 12 without aliasing)"
            )
        for name in ("rtol", "atol"):
            v = getattr(self, name)
            if not isinstance(v, jax.core.Tracer) and not (0.0 < float(v) <= 1.0):
                raise ValueError(f"QuasiStaticSettings.{name} = {v} must lie in (0, 1]")
        if self.chains < 1 or self.samples_per_revolution % self.chains:
            raise ValueError(
                f"QuasiStaticSettings.chains = {self.chains} must divide "
                f"samples_per_revolution = {self.samples_per_revolution}"
            )
        if self.max_steps < 2:
            raise ValueError(f"QuasiStaticSettings.max_steps = {self.max_steps} must be >= 2")


# ----------------------------------------------------------------------------- residual
def _force_scale(model: Model):
    """Mass-weighted accelerations in state units -> generalised forces [N m]."""
    omega = model.params.omega_in
    return _residual_weights(model.params) * omega**2 * STATE_SCALE


def residual(z, theta, model: Model, inertial: bool = True):
    """Equilibrium residual G(z, theta) in generalised-force units [N m] (zero at equilibrium).

    inertial=True: the equations of motion with the elastic coordinates at rest relative to
    the rigid kinematics (relative velocity and acceleration zero), i.e. springs + torque +
    inertial loads of steady rotation, mass-weighted.  inertial=False: springs + torque only.
    """
    p = model.params
    if inertial:
        g = _equilibrium_residual(z, (model, theta)) * _force_scale(model)
    else:
        qk, _, _ = _kinematic_reference(model, theta)
        g = _static_forces(model, qk + STATE_SCALE * z, theta / p.omega_in, STATE_SCALE * z, qk)
    if p.cage_support is CageSupport.BISECTOR:
        g = g.at[CAGE].set(z[CAGE])
    return g


def _static_forces(model: Model, q, t, dq=None, qk=None):
    """Generalised forces of the springs and the resisting torque alone [N m] (dq = q - q_kin:
    see ``dynamics.paper_deflections``)."""
    x, vjp = jax.vjp(lambda q_: positions(model, q_, t), q)
    if model.params.is_clearance:
        f = jax.tree.map(jnp.negative, jax.grad(lambda x_: potential(model, *x_))(x))
    else:
        f = spring_forces(model, x[0], x[2], *paper_deflections(model, q, t, dq, qk))
    gen = vjp(f)[0]
    return gen.at[TWIST].add(-model.params.torque)


def _solve(model: Model, theta, guess, settings: QuasiStaticSettings, solver, max_steps=None):
    sol = optx.root_find(
        lambda z, th: residual(z, th, model, settings.inertial),
        solver,
        jax.lax.stop_gradient(guess),  # the root does not depend on where the search began
        args=theta,
        max_steps=settings.max_steps if max_steps is None else max_steps,
        adjoint=optx.ImplicitAdjoint(),
        throw=False,
    )
    return sol.value, sol.result, sol.stats["num_steps"]


def _trust_region(settings, model: Model | None = None):
    # globalisation only: loose tolerances, then Newton polishes (near the root a trust region
    # at round-off level may cycle on rejected steps instead of terminating).  The clearance
    # model's soft directions (clearance.NEWTON_ATOL) need a looser step test still.
    if model is not None and model.params.is_clearance:
        return optx.Dogleg(rtol=1e-6, atol=1e-2)
    return optx.Dogleg(rtol=1e-6, atol=1e-4)


def _newton(settings, model: Model):
    # LU on the materialised 15 x 15 Jacobian: optimistix's default linear solver for the
    # function operator gave wild steps here (cond(G_z) ~ 1e2, yet 1e7-urad iterates)
    atol = settings.atol
    if model.params.is_clearance:
        atol = jnp.maximum(atol, _cl.NEWTON_ATOL)
    return optx.Newton(rtol=settings.rtol, atol=atol, linear_solver=lx.LU())


def _solve_one(model: Model, theta, settings: QuasiStaticSettings):
    """From the ideal kinematic configuration: trust region (robust where Hertz stiffness
    vanishes at zero deflection) to 1e-6 relative, then Newton to full precision."""
    # the clearance model starts from balls seated in their play, where only the flank
    # conformity holds them across their contact normals: the trust region needs 40-70 steps
    # there (measured at 15 deg), against 10-25 for the paper's springs
    steps = settings.max_steps * (4 if model.params.is_clearance else 1)
    z, _, n1 = _solve(model, theta, start_guess(model, theta), settings,
                      _trust_region(settings, model), steps)
    # the trust region only has to bring Newton into its basin: the result is Newton's (a
    # trust region that stalls short of its own step test but leaves Newton converging has
    # found the root)
    z, r2, n2 = _solve(model, theta, z, settings, _newton(settings, model))
    return z, r2, n1 + n2


def _sweep(model: Model, settings: QuasiStaticSettings):
    """Equilibria and path rates at the n angles of one revolution, by continuation.

    ``settings.chains`` chains run in parallel (vmap), each over n / chains consecutive angles:
    its first angle is solved from the ideal kinematics by the trust region, every next one by
    Newton from the first-order predictor z + z' dtheta (z' from the implicit function theorem,
    needed anyway for the irregularity), which leaves an O(dtheta^2) start and 2-4 Newton steps.
    """
    n, c = settings.samples_per_revolution, settings.chains
    theta = (2.0 * math.pi / n) * jnp.arange(n).reshape(c, n // c)
    inertial = settings.inertial

    def chain(th_c):
        z0, r0, n0 = _solve_one(model, th_c[0], settings)
        v0 = path_derivative(model, z0, th_c[0], inertial)

        def step(carry, th):
            z, v, th_prev = carry
            guess = z + v * (th - th_prev)
            if model.params.is_clearance:
                # a contact that opens or closes between two angles (lift-off) can throw plain
                # Newton off; the trust region from the predictor costs 2-5 steps more
                guess, _, n0 = _solve(model, th, guess, settings,
                                      _trust_region(settings, model), 4 * settings.max_steps)
            z1, r1, n1 = _solve(model, th, guess, settings, _newton(settings, model))
            if model.params.is_clearance:
                n1 = n1 + n0
            v1 = path_derivative(model, z1, th, inertial)
            return (z1, v1, th), (z1, v1, r1, n1)

        _, (zs, vs, rs, ns) = jax.lax.scan(step, (z0, v0, th_c[0]), th_c[1:])
        cat = lambda a, b: jnp.concatenate([a[None], b])  # noqa: E731
        return cat(z0, zs), cat(v0, vs), jax.tree.map(cat, r0, rs), cat(n0, ns)

    z, v, r, steps = jax.vmap(chain)(theta)
    flat = lambda x: x.reshape((n,) + x.shape[2:])  # noqa: E731
    return theta.reshape(n), flat(z), flat(v), jax.tree.map(flat, r), flat(steps)


def equilibrium(
    params: JointParams,
    errors: Errors,
    beta,
    theta_in,
    settings: QuasiStaticSettings | None = None,
):
    """Free coordinates at static equilibrium under the resisting torque, at input angle(s).

    Returns (z, result, residual_norm): z (..., 15) the deviation from the ideal kinematics in
    units of 1 urad (``dynamics`` module docstring lists the coordinates), the optimistix result
    code and max |G| [N m] per angle.  Differentiable (implicit function theorem) and vmapped
    over ``theta_in``.
    """
    settings = QuasiStaticSettings() if settings is None else settings
    model = make_model(params, errors, beta)
    theta = jnp.asarray(theta_in, dtype=jnp.float64)
    flat = theta.reshape(-1)
    z, res, _ = jax.vmap(lambda th: _solve_one(model, th, settings))(flat)
    g = jax.vmap(lambda zz, th: residual(zz, th, model, settings.inertial))(z, flat)
    norm = jnp.max(jnp.abs(g), axis=-1)
    return (
        z.reshape(theta.shape + z.shape[-1:]),
        jax.tree.map(lambda r: r.reshape(theta.shape), res),
        norm.reshape(theta.shape),
    )


def path_derivative(model: Model, z, theta, inertial: bool = True):
    """dz*/dtheta along the equilibrium path: G_z z' = -G_theta (implicit function theorem)."""

    def g(zz, th):
        return residual(zz, th, model, inertial)

    jac = lx.MatrixLinearOperator(jax.jacfwd(g)(z, theta))
    g_theta = jax.jvp(lambda th: g(z, th), (theta,), (jnp.ones_like(theta),))[1]
    return -lx.linear_solve(jac, g_theta, throw=False).value


def irregularity(
    params: JointParams, errors: Errors, beta, settings: QuasiStaticSettings | None = None
):
    """Just the irregularity omega_o/omega_in - 1 over one revolution (n + 1 samples, both
    ends) and the worst equilibrium result code: the lean function for ``jax.vmap`` over
    error samples (Monte Carlo) and ``jax.grad`` (no bearing reactions or contact forces).
    Pure; no input checks (call ``check_beta`` outside jit)."""
    settings = QuasiStaticSettings() if settings is None else settings
    model = make_model(params, errors, beta)
    _, _, zvel, result, _ = _sweep(model, settings)
    r = STATE_SCALE * zvel[:, TWIST]
    first_failed = jnp.argmax(result != optx.RESULTS.successful)  # 0 if none failed
    return jnp.concatenate([r, r[:1]]), jax.tree.map(lambda x: x[first_failed], result)


# ----------------------------------------------------------------------------- sweep
@eqx.filter_jit
def _quasistatic(params: JointParams, errors: Errors, beta, settings: QuasiStaticSettings):
    # An angle outside [0, 2 gamma) (at 2 gamma the grooves are tangent) poisons the result
    # with NaN, which ``SimulationResult.check`` reports; concrete angles never get here
    # (``check_beta`` refuses them by name first).  Not ``eqx.error_if``: on CPU that is a
    # host callback, and JAX's persistent compilation cache does not store a program with one.
    beta = jnp.asarray(beta, dtype=jnp.float64)
    beta = jnp.where((beta < 0) | (beta >= 2.0 * params.groove_inclination), jnp.nan, beta)
    model = make_model(params, errors, beta)
    n = settings.samples_per_revolution
    theta, z, zvel, result, steps = _sweep(model, settings)
    g = jax.vmap(lambda zz, th: residual(zz, th, model, settings.inertial))(z, theta)
    gnorm = jnp.max(jnp.abs(g), axis=-1)

    omega = params.omega_in

    def obs_at(th, zp, zv):
        qk, dqk, _ = _kinematic_reference(model, th)
        q = qk + STATE_SCALE * zp
        qd = omega * (dqk + STATE_SCALE * zv)
        return observe(model, q, qd, th / omega, settings.inertial)

    obs = jax.vmap(obs_at)(theta, z, zvel)

    def close(x):  # append the first sample one period later (the path is periodic)
        return jnp.concatenate([x, x[:1]], axis=0)

    obs = jax.tree.map(close, obs)
    theta_out = 2.0 * math.pi * jnp.arange(n + 1) / n
    irregularity = close(STATE_SCALE * zvel[:, TWIST])

    # work accounts by the trapezoid rule over the periodic path (the dynamic path integrates
    # them adaptively); on a static path input = output + dissipation by the elastic rates
    def cumtrapz(power):
        dt = (2.0 * math.pi / n) / omega
        return jnp.concatenate([jnp.zeros(1), jnp.cumsum(0.5 * (power[1:] + power[:-1]) * dt)])

    failed = result != optx.RESULTS.successful
    worst = jnp.where(jnp.any(failed), jnp.argmax(failed), jnp.argmax(gnorm))
    worst_result = jax.tree.map(lambda r: r[worst], result)
    return SimulationResult(
        beta=beta,
        t=theta_out / omega,
        theta_in=theta_out,
        irregularity=irregularity,
        obs=obs,
        net_work=cumtrapz(obs.input_power - obs.output_power),
        dissipated_energy=cumtrapz(obs.dissipation),
        initial_residual=gnorm[worst],
        num_steps=jnp.sum(steps),
        num_accepted_steps=jnp.sum(steps),
        num_rejected_steps=jnp.zeros((), dtype=jnp.int32),
        solver_result=diffrax.RESULTS.successful,
        equilibrium_result=worst_result,
        samples_per_revolution=n,
        residual_theta=theta[worst],
        method="quasistatic",
    )


def quasistatic(
    params: JointParams | None = None,
    errors: Errors | None = None,
    beta=15.0 * DEG,
    settings: QuasiStaticSettings | None = None,
    *,
    throw: bool = True,
) -> SimulationResult:
    """Kineto-static solution over one revolution, as a ``SimulationResult`` (same fields and
    metrics as ``simulate``).  ``simulate(..., settings=QuasiStaticSettings())`` calls this.

    The irregularity is d twist*/d theta by implicit differentiation at every angle; the
    observables (bearing reactions, contact forces, powers) are evaluated on the equilibrium
    path moving at its own rate dz*/dtheta, so dampers see the elastic rates as in the
    dynamic solution (with ``inertial=False``: the pure statics, springs only).  With
    ``throw`` (outside jit), an angle where the equilibrium does not
    converge raises ``SimulationError`` naming the angle and the residual.
    """
    settings = QuasiStaticSettings() if settings is None else settings
    return run_checked(_quasistatic, params, errors, beta, settings, throw)
