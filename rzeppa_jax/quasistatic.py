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
  (one linear solve per angle, no unrolled Newton iterations); for a batch (the
  allocation's, on either engine), ``roots_batch`` solves forward and ``rates_at_roots``
  differentiates one Newton correction and the rate at the roots: the same gradient, and a
  reverse pass with no solver in it.

The coordinates are the same scaled relative ones as the dynamic path (``simulate``): z is the
deviation from the ideal kinematics in units of 1 urad.  Every angle starts from the ideal
kinematic configuration twisted by the nominal elastic twist; a trust region (Dogleg) takes the
first steps, because at zero deflection a Hertz spring has zero stiffness (the cage tilt is
singular there) and plain Newton may diverge, then converges quadratically.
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
import optimistix as optx

from . import qs_batched, qs_extrema, qs_roots, qs_sweep
from .dynamics import observe
from .errors import Errors
from .kinematics import CAGE, TWIST, CageSupport, Model, make_model, static_forces
from .params import JointParams
from .state import (
    STATE_SCALE,
    AbstractSolutionPath,
    SimulationResult,
    equilibrium_residual,
    kinematic_reference,
    path_derivative as _path_derivative,
    residual_weights,
    result_code,
    start_guess,
)


class QuasiStaticSettings(AbstractSolutionPath):
    """The kineto-static solution path (``QuasiStatic`` is the same class); passing it as
    ``settings`` to ``simulate`` selects that path (``SolverSettings`` selects the time
    integration).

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
    chains: parallel continuation chains over the revolution (``_sweep``; the per-joint engine
        runs one where the contact model asks: ``SolverHints.check_chain_starts``).
    engine: how joints are swept (``irregularity_batch``, the Monte Carlo path, and
        ``solve``, a batch of one): "batched" (default) solves every joint and chain of the
        batch in one set of loops (``qs_batched``: the same roots as the per-joint engine to
        1e-10 of the peak-to-peak, a chunk program that traces and compiles 4.5-7x faster, a
        failed continuation step tried again in halves); "per-joint" vmaps the single-joint
        sweep (optimistix's solvers, as the gradients use; the fallback's engine).  Figures:
        docs/performance.md.
    jacobian: how the batched engine's Newton passes get G_z: "per-ball" (default) assembles
        it from each ball's derivatives in its five coordinates (``contact.paper_balls``,
        where the contact model has them; the same matrix to round-off), "dense" is
        ``jax.jacfwd`` of the whole residual over the 15 coordinates (the engine before
        2026-12-21; any contact model).  Figures: docs/performance.md.
    gradient: how the allocation's gradient is taken at the roots (``rates_at_roots``):
        "tangent" (default) differentiates one Jacobian-vector product of the residual
        (``qs_roots.rates_at_roots``), "dense" the whole [G_z | G_theta] (the program
        before 2026-12-22, ``qs_roots.rates_at_roots_dense``); the same gradient to
        round-off.  Figures: docs/performance.md.
    refine, refine_margin: Monte Carlo's peak-to-peak and max |r| looked for between the
        samples too (``extremes_batch``, ``qs_extrema``; the batched engine): beside the
        largest local maxima and smallest minima of r (as many as ``chains``) within
        ``refine_margin`` of the sampled peak-to-peak of the extreme, in n / chains steps an
        interval (16: those of 2,048 angles).  Off (default), the 128 samples alone are 6 %
        low on average, 30 % at worst where a ball unloads; on, Monte Carlo is slower.
    robust: run the trust region from every continuation predictor, before Newton (2-5 steps
        more per angle).  Where a contact passes through zero load its stiffness vanishes and
        plain Newton from the predictor may creep without meeting the tolerance (measured: 1 of
        400 joints of a flatness and 10 of 400 of an inclination population); Monte Carlo
        re-solves such a sample with ``fallback()``, which sets this.
    """

    samples_per_revolution: int = eqx.field(static=True, default=128)
    inertial: bool = eqx.field(static=True, default=True)
    rtol: float = 1e-10
    atol: float = 1e-8
    max_steps: int = eqx.field(static=True, default=64)
    chains: int = eqx.field(static=True, default=8)
    refine: bool = eqx.field(static=True, default=False)
    refine_margin: float = 0.25
    robust: bool = eqx.field(static=True, default=False)
    engine: str = eqx.field(static=True, default="batched")
    jacobian: str = eqx.field(static=True, default="per-ball")
    gradient: str = eqx.field(static=True, default="tangent")

    ENGINES: ClassVar[tuple[str, ...]] = ("per-joint", "batched")
    JACOBIANS: ClassVar[tuple[str, ...]] = ("per-ball", "dense")
    GRADIENTS: ClassVar[tuple[str, ...]] = ("tangent", "dense")

    def __check_init__(self):
        if self.engine not in self.ENGINES:
            raise ValueError(f"QuasiStaticSettings.engine = {self.engine!r}; allowed: "
                             + ", ".join(repr(e) for e in self.ENGINES))
        if self.jacobian not in self.JACOBIANS:
            raise ValueError(f"QuasiStaticSettings.jacobian = {self.jacobian!r}; allowed: "
                             + ", ".join(repr(e) for e in self.JACOBIANS))
        if self.gradient not in self.GRADIENTS:
            raise ValueError(f"QuasiStaticSettings.gradient = {self.gradient!r}; allowed: "
                             + ", ".join(repr(e) for e in self.GRADIENTS))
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
        m = self.refine_margin
        if not isinstance(m, jax.core.Tracer) and not 0.0 <= float(m) <= 1.0:
            raise ValueError(f"QuasiStaticSettings.refine_margin = {m}; allowed: a fraction "
                             "of the peak-to-peak in [0, 1]")

    method: ClassVar[str] = "quasistatic"

    def solve(self, model: Model) -> SimulationResult:
        return _solve_sweep(model, self)

    def irregularity(self, model: Model):
        r, result = _irregularity(model, self)
        return r, result == optx.RESULTS.successful

    def irregularity_batch(self, models: Model):
        """(r, ok) of a batch of joints (``models`` with a leading batch axis), as
        ``irregularity`` of each; the "batched" engine unless ``robust`` settings (which
        take the per-joint engine)."""
        if not self.batched_engine(models):
            return super().irregularity_batch(models)
        r, ok, _ = qs_sweep.sweep(models, self, _newton_atol(self, models))
        return jnp.concatenate([r, r[:, :1]], axis=1), ok

    def extremes_batch(self, models: Model):
        """``irregularity_batch`` and each joint's largest and smallest r, the extrema between
        the samples refined (``refine``, ``qs_extrema.sweep_extrema``); a refined step that
        did not converge is left out, and the joint is not flagged for it."""
        if not (self.refine and self.batched_engine(models)):
            return super().extremes_batch(models)
        r, ok, hi, lo, _, _ = qs_extrema.sweep_extrema(models, self, _newton_atol(self, models))
        return jnp.concatenate([r, r[:, :1]], axis=1), ok, hi, lo

    def _residual(self, z, theta, model: Model, kin=None):
        """``residual`` with these settings' inertial loads: G(z, theta; model)."""
        return residual(z, theta, model, self.inertial, kin)

    def _angle_data(self, model: Model, theta):
        """What the batched engine's Newton passes at the angle theta share (computed once
        per solve): the kinematic reference, and the contact model's per-ball constants
        where ``jacobian`` is "per-ball" and the model has them (else None)."""
        kin = kinematic_reference(model, theta)
        balls = (model.contact.ball_angle_data(model, theta, kin)
                 if self.jacobian == "per-ball" else None)
        return kin, balls

    def _angle_rate(self, z, theta, model: Model):
        """G_theta at z: one forward tangent in the angle through ``_angle_data`` and the G
        of ``_value_and_state_jacobian`` (the path rate z' = -G_z^{-1} G_theta needs it at
        the root only; the per-ball G carries the tangent at a fraction of the whole
        residual's cost, and its Jacobian, unused, is left out of the program)."""
        def g(th):
            return self._value_and_state_jacobian(z, th, model, self._angle_data(model, th))[0]

        return jax.jvp(g, (theta,), (jnp.ones_like(theta),))[1]

    def _value_and_state_jacobian(self, z, theta, model: Model, data):
        """G and G_z at a fixed angle (``data`` from ``_angle_data``): the batched engine's
        Newton pass.  "per-ball" (where the contact model has it,
        ``AbstractContactModel.ball_jacobian``) assembles G_z from each ball's five-coordinate
        derivatives; "dense" (and any other model) is ``jax.jacfwd`` of the residual over the
        15 coordinates.  The same G_z to round-off (``tests/test_quasistatic.py``)."""
        kin, balls = data
        if balls is None:
            return qs_batched.value_and_state_jacobian(self._residual, z, theta, model, kin)
        g, jac = model.contact.ball_jacobian(model, z, theta, balls, STATE_SCALE,
                                             self.inertial)
        if model.params.cage_support is CageSupport.BISECTOR:  # as ``residual``
            g = g.at[CAGE].set(z[CAGE])
            jac = jac.at[CAGE].set(jnp.eye(z.shape[-1])[CAGE])
        return g, jac

    def _start_root(self, model: Model, theta):
        """``_solve_one`` with its linear solves written out (no LAPACK): the batched
        engine's chain starts where the contact model asks (``qs_sweep``)."""
        return _solve_one(model, theta, self, qs_roots.WrittenOutLU())

    def batched_engine(self, models: Model) -> bool:
        """Whether ``irregularity_batch`` takes the batched engine for these models (static)."""
        return self.engine == "batched" and not self.robust

    def roots_batch(self, models: Model):
        """A batch's sweep with its roots: (r, ok, z, jac), z (joints, n, 15) and
        [G_z | G_theta] there (joints, n, 15, 16) in angle order, for ``rates_at_roots``;
        forward only (no gradient flows through).  The batched engine's (``qs_sweep.sweep``
        with ``roots``) where it applies, else each joint's sweep (the per-joint engine) and
        the Jacobian at its roots."""
        models = jax.lax.stop_gradient(models)
        g = self._residual
        if self.batched_engine(models):
            r, ok, _, z, jac = qs_sweep.sweep(models, self, _newton_atol(self, models),
                                              roots=True)
            return jnp.concatenate([r, r[:, :1]], axis=1), ok, z, jac

        def one(model):
            theta, z, zvel, result, _ = _sweep(model, self)
            jac = jax.vmap(lambda zz, th: qs_batched.value_and_jacobian(g, zz, th, model)[1])(
                z, theta)
            r = STATE_SCALE * zvel[:, TWIST]
            return (jnp.concatenate([r, r[:1]]), jnp.all(result == optx.RESULTS.successful),
                    z, jac)

        return jax.vmap(one)(models)

    def rates_at_roots(self, model: Model, z, jac):
        """One joint's irregularity (n + 1 samples, both ends) at its roots from
        ``roots_batch``, differentiable with respect to ``model`` by the implicit function
        theorem without differentiating a solver (``qs_roots.rates_at_roots``): equal to
        ``irregularity``'s, value and gradient, to the solver's tolerance."""
        theta = qs_batched.angles(self).reshape(-1)
        rates = (qs_roots.rates_at_roots if self.gradient == "tangent"
                 else qs_roots.rates_at_roots_dense)
        r = rates(self._residual, model, theta, z, jac)
        return jnp.concatenate([r, r[:1]])

    def fallback(self) -> QuasiStaticSettings | None:
        """The settings a failed sample is re-solved with: the per-joint engine with the trust
        region at every angle, four times the step budget and one chain (its starts are not
        checked as ``qs_sweep``'s: the first is its only) (None once robust)."""
        if self.robust:
            return None
        return dataclasses.replace(self, robust=True, max_steps=4 * self.max_steps,
                                   engine="per-joint", chains=1)


# ----------------------------------------------------------------------------- residual
def _force_scale(model: Model):
    """Mass-weighted accelerations in state units -> generalised forces [N m]."""
    omega = model.params.omega_in
    return residual_weights(model.params) * omega**2 * STATE_SCALE


def residual(z, theta, model: Model, inertial: bool = True, kin=None):
    """Equilibrium residual G(z, theta) in generalised-force units [N m] (zero at equilibrium).

    inertial=True: the equations of motion with the elastic coordinates at rest relative to
    the rigid kinematics (relative velocity and acceleration zero), i.e. springs + torque +
    inertial loads of steady rotation, mass-weighted.  inertial=False: springs + torque only.
    ``kin``: ``state.kinematic_reference(model, theta)`` if the caller has it (it depends on
    theta alone: a Newton solve at a fixed angle computes it once).
    """
    p = model.params
    if inertial:
        g = equilibrium_residual(z, (model, theta), inline=True, kin=kin) * _force_scale(model)
    else:
        qk, _, _ = kinematic_reference(model, theta) if kin is None else kin
        g = static_forces(model, qk + STATE_SCALE * z, theta / p.omega_in, STATE_SCALE * z, qk)
    if p.cage_support is CageSupport.BISECTOR:
        g = g.at[CAGE].set(z[CAGE])
    return g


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


def _trust_region(model: Model, linear_solver=lx.AutoLinearSolver(well_posed=None)):
    # globalisation only: loose tolerances, then Newton polishes (near the root a trust region
    # at round-off level may cycle on rejected steps instead of terminating); a contact model
    # with soft directions asks for a looser step test still (its SolverHints)
    return optx.Dogleg(rtol=1e-6, atol=model.contact.hints.trust_region_atol,
                       linear_solver=linear_solver)


def _newton_atol(settings, model: Model):
    """Newton's step tolerance: the settings', raised to the contact model's floor if any."""
    floor = model.contact.hints.newton_atol
    return settings.atol if floor is None else jnp.maximum(settings.atol, floor)


def _newton(settings, model: Model, linear_solver=lx.LU()):
    # LU on the materialised 15 x 15 Jacobian: optimistix's default linear solver for the
    # function operator gave wild steps here (cond(G_z) ~ 1e2, yet 1e7-urad iterates)
    return optx.Newton(rtol=settings.rtol, atol=_newton_atol(settings, model),
                       linear_solver=linear_solver)


def _solve_one(model: Model, theta, settings: QuasiStaticSettings, linear_solver=None):
    """From the ideal kinematic configuration: trust region (robust where Hertz stiffness
    vanishes at zero deflection) to 1e-6 relative, then Newton to full precision; both with
    ``linear_solver`` if given (else optimistix's LU, LAPACK's)."""
    tr, newton = ((_trust_region(model), _newton(settings, model)) if linear_solver is None
                  else (_trust_region(model, linear_solver),
                        _newton(settings, model, linear_solver)))
    # a model may need more trust-region steps (SolverHints: the clearance model's balls start
    # seated in their play, held across their contact normals by the conformity alone)
    steps = settings.max_steps * model.contact.hints.trust_region_steps
    z, _, n1 = _solve(model, theta, start_guess(model, theta), settings, tr, steps)
    # the trust region only has to bring Newton into its basin: the result is Newton's (a
    # trust region that stalls short of its own step test but leaves Newton converging has
    # found the root)
    z, r2, n2 = _solve(model, theta, z, settings, newton)
    return z, r2, n1 + n2


def _sweep(model: Model, settings: QuasiStaticSettings):
    """Equilibria and path rates at the n angles of one revolution, by continuation.

    ``settings.chains`` chains run in parallel (vmap), each over n / chains consecutive angles:
    its first angle is solved from the ideal kinematics by the trust region, every next one by
    Newton from the first-order predictor z + z' dtheta (z' from the implicit function theorem,
    needed anyway for the irregularity), which leaves an O(dtheta^2) start and 2-4 Newton steps.
    """
    hints = model.contact.hints  # one chain where a start needs qs_sweep's check
    n, c = settings.samples_per_revolution, 1 if hints.check_chain_starts else settings.chains
    theta = (2.0 * math.pi / n) * jnp.arange(n).reshape(c, n // c)
    inertial = settings.inertial
    robust = settings.robust or hints.continuation_trust_region

    def chain(th_c):
        z0, r0, n0 = _solve_one(model, th_c[0], settings)
        v0 = path_derivative(model, z0, th_c[0], inertial)

        def step(carry, th):
            z, v, th_prev = carry
            guess = z + v * (th - th_prev)
            if robust:
                # a contact that opens or closes between two angles (lift-off) can throw plain
                # Newton off; the trust region from the predictor costs 2-5 steps more
                guess, _, n0 = _solve(model, th, guess, settings, _trust_region(model),
                                      hints.trust_region_steps * settings.max_steps)
            z1, r1, n1 = _solve(model, th, guess, settings, _newton(settings, model))
            if robust:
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
    return _path_derivative(lambda zz, th: residual(zz, th, model, inertial), z, theta)


def irregularity(
    params: JointParams, errors: Errors, beta, settings: QuasiStaticSettings | None = None
):
    """Just the irregularity omega_o/omega_in - 1 over one revolution (n + 1 samples, both
    ends) and the worst equilibrium result code: the lean function for ``jax.vmap`` over
    error samples (Monte Carlo) and ``jax.grad`` (no bearing reactions or contact forces).
    Pure; no input checks (call ``check_beta`` outside jit)."""
    settings = QuasiStaticSettings() if settings is None else settings
    return _irregularity(make_model(params, errors, beta), settings)


def _irregularity(model: Model, settings: QuasiStaticSettings):
    _, _, zvel, result, _ = _sweep(model, settings)
    r = STATE_SCALE * zvel[:, TWIST]
    first_failed = jnp.argmax(result != optx.RESULTS.successful)  # 0 if none failed
    return jnp.concatenate([r, r[:1]]), jax.tree.map(lambda x: x[first_failed], result)


# ----------------------------------------------------------------------------- sweep
def _solve_sweep(model: Model, settings: QuasiStaticSettings) -> SimulationResult:
    """The sweep and every output on it (``QuasiStaticSettings.solve``)."""
    n, atol = settings.samples_per_revolution, _newton_atol(settings, model)
    theta, z, zvel, result, steps = (qs_sweep.single(model, settings, atol)
                                     if settings.batched_engine(model) else _sweep(model, settings))
    g = jax.vmap(lambda zz, th: residual(zz, th, model, settings.inertial))(z, theta)
    gnorm = jnp.max(jnp.abs(g), axis=-1)

    omega = model.params.omega_in

    def obs_at(th, zp, zv):
        qk, dqk, _ = kinematic_reference(model, th)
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
        beta=model.beta,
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
        result=result_code(worst_result, diffrax.RESULTS.successful,
                           jnp.all(jnp.isfinite(irregularity)), True),
        method=settings.method,
    )
