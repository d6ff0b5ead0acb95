"""The scaled relative state shared by both solution paths, the result type and its codes.

Integration variable and state
------------------------------
The solvers' "time" is the input angle theta = omega_in t (rad), so one revolution is 2 pi
whatever the speed.  The state is measured relative to the ideal rigid kinematics q_kin(theta)
(twist 0, cage on the bisector plane, balls on the groove intersections: the contact model's
``kinematic_reference``) and scaled by ``STATE_SCALE`` = 1 urad:

    z = [ (q - q_kin) / s ,  (dq/dtheta - dq_kin/dtheta) / s ]

so every component is an elastic deflection of order 1..1e3, not an absolute angle of several
radians whose round-off would swamp the Newton tolerance of the implicit stages.  The
irregularity is then read off the state exactly: r = omega_o/omega_in - 1 = s * z_vel[twist].
The dynamic path (``dynamic``) integrates z; the quasi-static path (``quasistatic``) solves
its equilibrium; both return a ``SimulationResult`` whose ``result`` is a ``RESULTS`` code.
"""

from __future__ import annotations

import abc
from typing import ClassVar

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import lineax as lx
import numpy as np
import optimistix as optx
from jaxtyping import Array, Float, Int

from ._x64 import require_x64
from .dynamics import accelerations_and_powers
from .errors import Errors
from .kinematics import CAGE, CageSupport, Model
from .observables import Observables
from .params import JointParams
from .units import DEG

STATE_SCALE = 1e-6  # rad per unit of state
ENERGY_SCALE = 1e-6  # J per unit of the work accounts


class RESULTS(eqx.Enumeration):
    """Why a simulation did not give a trustworthy result (as diffrax's ``RESULTS``); the
    message is completed with the run's figures by ``SimulationResult.check``."""

    successful = ""
    start_not_converged = ("static equilibrium at t = 0 did not converge{where}: {eq}"
                           "{residual}. The errors may be too large for a ball to keep its "
                           "seat; try smaller errors or a larger torque.")
    equilibrium_not_converged = (
        "quasi-static equilibrium did not converge{where} at input angle {angle:.4g} deg: {eq}"
        "{residual}. The errors may be too large for a ball to keep its "
        "seat; try smaller errors, a larger torque, or QuasiStaticSettings(max_steps=...) "
        "larger.")
    integration_failed = (
        "time integration failed{where}: {solver} after {steps} steps ({rejected} rejected). "
        "Try SolverSettings(max_steps=...) larger, looser rtol/atol, or fewer revolutions; "
        "near beta = 2 gamma the joint is soft and slow to solve.")
    nonfinite = "simulation produced non-finite values{where}"


def result_code(equilibrium, solver, finite, quasistatic: bool):
    """One ``RESULTS`` code from the equilibrium's (optimistix) and the integration's
    (diffrax) codes and whether every output is finite; the first failure wins."""
    eq_failed = RESULTS.equilibrium_not_converged if quasistatic else RESULTS.start_not_converged
    code = RESULTS.where(finite, RESULTS.successful, RESULTS.nonfinite)
    code = RESULTS.where(solver == diffrax.RESULTS.successful, code, RESULTS.integration_failed)
    return RESULTS.where(equilibrium == optx.RESULTS.successful, code, eq_failed)


class SimulationError(RuntimeError):
    """A simulation that did not produce a trustworthy result (message says what to try)."""


class SimulationResult(eqx.Module):
    """Time histories over the measured revolutions (N + 1 samples, both ends included)."""

    beta: Float[Array, ""]
    t: Float[Array, " n"]  # time [s] from the start of the integration
    theta_in: Float[Array, " n"]  # input angle [rad]
    irregularity: Float[Array, " n"]  # omega_o / omega_in - 1
    obs: Observables  # every field with a leading time axis
    net_work: Float[Array, " n"]  # integral of (P_in - P_out) dt from the start [J]
    dissipated_energy: Float[Array, " n"]  # integral of P_diss dt from the start [J]
    initial_residual: Float[Array, ""]  # max |acceleration residual| of the t = 0 equilibrium
    num_steps: Int[Array, ""]
    num_accepted_steps: Int[Array, ""]
    num_rejected_steps: Int[Array, ""]
    solver_result: diffrax.RESULTS
    equilibrium_result: optx.RESULTS
    residual_theta: Float[Array, ""]  # input angle of the worst equilibrium residual [rad]
    result: RESULTS  # the verdict: successful, or why not (``check`` raises its message)
    samples_per_revolution: int = eqx.field(static=True)
    method: str = eqx.field(static=True, default="dynamic")  # a label for reports only

    @property
    def omega_out(self):
        return self.obs.omega_out

    @property
    def ok(self):
        """True where the result is trustworthy (an array under vmap)."""
        return self.result == RESULTS.successful

    def check(self, context: str = "") -> "SimulationResult":
        """Raise SimulationError with the code's message if the result is not trustworthy."""
        raise_for(self.result, context, self.equilibrium_result, self.solver_result,
                  residual=float(self.initial_residual), angle=float(self.residual_theta) / DEG,
                  steps=int(self.num_steps), rejected=int(self.num_rejected_steps))
        return self


def raise_for(code, context, equilibrium, solver, *, residual=float("nan"), angle=0.0,
              steps=0, rejected=0) -> None:
    """The one place a ``RESULTS`` code becomes a ``SimulationError`` (concrete values)."""
    if bool(code == RESULTS.successful):
        return
    # the sweep's residual is a generalised force; the start's, in state units
    unit = " N m" if bool(code == RESULTS.equilibrium_not_converged) else ""
    raise SimulationError(RESULTS[code].format(
        where=f" ({context})" if context else "", eq=optx.RESULTS[equilibrium].rstrip("."),
        solver=diffrax.RESULTS[solver], angle=angle, steps=steps,
        residual="" if residual != residual else f" (max residual {residual:.3g}{unit})",
        rejected=rejected))


class AbstractSolutionPath(eqx.Module):
    """A way to the joint's steady running state: a frozen settings object with methods, in
    the manner of diffrax's solvers.  ``SolverSettings`` (alias ``Dynamic``) integrates the
    equations of motion in time; ``QuasiStaticSettings`` (alias ``QuasiStatic``) sweeps the
    kineto-static equilibrium.  Monte Carlo, allocation and sensitivities take a path and call
    these methods; nothing asks which path it holds."""

    method: ClassVar[str]  # a label for reports ("dynamic", "quasistatic")

    @abc.abstractmethod
    def solve(self, model: Model) -> SimulationResult:
        """Every output over the measured revolutions (pure; no input checks)."""

    @abc.abstractmethod
    def irregularity(self, model: Model):
        """(r, ok): the irregularity omega_o / omega_in - 1 over one revolution
        (samples_per_revolution + 1 samples, both ends) and whether its solver succeeded;
        the lean function for ``jax.vmap`` over error samples and ``jax.grad``."""

    def irregularity_batch(self, models: Model):
        """(r, ok) of a batch of joints (``models``: a ``Model`` with a leading batch axis):
        ``irregularity`` vmapped, unless the path has a faster way (Monte Carlo's chunks)."""
        return jax.vmap(self.irregularity)(models)

    def extremes_batch(self, models: Model):
        """(r, ok, hi, lo) of a batch: ``irregularity_batch`` and each joint's largest and
        smallest irregularity over the revolution (joints,), the path's own where it looks
        between its samples (the quasi-static path's ``refine``), else r's at its samples."""
        r, ok = self.irregularity_batch(models)
        return r, ok, jnp.max(r, axis=-1), jnp.min(r, axis=-1)

    def fallback(self) -> AbstractSolutionPath | None:
        """A slower, more robust path that Monte Carlo re-solves a failed sample with, or
        None (the allocation does not use it yet)."""
        return None

    def allocation_error(self) -> str | None:
        """Why tolerance allocation cannot run on this path, or None if it can."""
        return None

    def with_progress(self) -> "AbstractSolutionPath":
        """The same path showing a progress bar while it runs, if it has one."""
        return self

    def resolved(self, params, errors, beta) -> "AbstractSolutionPath":
        """The path with every choice it makes from the joint's values made (the dynamic
        path's ``solver="auto"``), from concrete values outside jit; default: itself."""
        return self


# ----------------------------------------------------------------------------- the state
def kinematic_reference(model: Model, theta):
    """q_kin(theta) and its first two theta-derivatives (the contact model's)."""
    return model.contact.kinematic_reference(model, theta)


def physical(model: Model, theta, z):
    """(q, q_dot, t) of the scaled relative state z at input angle theta."""
    omega = model.params.omega_in
    nq = model.contact.n_coordinates()
    qk, dqk, _ = kinematic_reference(model, theta)
    q = qk + STATE_SCALE * z[:nq]
    qd = omega * (dqk + STATE_SCALE * z[nq : 2 * nq])
    return q, qd, theta / omega


def vector_field(theta, z, model: Model):
    """dz/dtheta of the scaled relative state (pure; parameters travel in ``model``)."""
    return _vector_field(theta, z, model)[0]


def _vector_field(theta, z, model: Model):
    # one traced sub-program for every call: a time integrator evaluates the field in many
    # places (each stage, the Jacobian, the work accounts, the start), and tracing it once per
    # signature instead of once per call site cut the dynamic program's tracing and lowering
    # from 32-37 s to 13-15 s (same numbers to the bit; the compile itself changed within
    # this machine's noise); theta as an array, so that eager calls with new numbers reuse it
    return _vector_field_program(jnp.asarray(theta, dtype=jnp.float64), z, model)


@eqx.filter_jit
def _vector_field_program(theta, z, model: Model):
    return _vector_field_inline(theta, z, model)


def _vector_field_inline(theta, z, model: Model, kin=None):
    """The field traced in place; ``kin``: ``kinematic_reference(model, theta)`` if the caller
    has it (a solve at a fixed angle computes it once, not in every iteration)."""
    omega = model.params.omega_in
    nq = model.contact.n_coordinates()
    qk, dqk, ddqk = kinematic_reference(model, theta) if kin is None else kin
    q = qk + STATE_SCALE * z[:nq]
    qd = omega * (dqk + STATE_SCALE * z[nq : 2 * nq])
    qdd, p_in, p_out, p_diss = accelerations_and_powers(model, q, qd, theta / omega,
                                                        dq=STATE_SCALE * z[:nq], qk=qk)
    zvel_dot = (qdd / omega**2 - ddqk) / STATE_SCALE
    if model.params.cage_support is CageSupport.BISECTOR:
        zvel_dot = zvel_dot.at[CAGE].set(0.0)
    return jnp.concatenate([z[nq : 2 * nq], zvel_dot]), (p_in, p_out, p_diss)


def augmented_vector_field(theta, y, model: Model):
    """State plus two work accounts integrated by the solver itself (in ENERGY_SCALE units):
    net work in minus out, and energy dissipated.  Adaptive quadrature is exact where a
    trapezoid on the output grid is not: loads that unload balls have sharp features."""
    nq = model.contact.n_coordinates()
    dz, (p_in, p_out, p_diss) = _vector_field(theta, y[: 2 * nq], model)
    omega = model.params.omega_in
    works = jnp.stack([p_in - p_out, p_diss]) / (omega * ENERGY_SCALE)
    return jnp.concatenate([dz, works])


def equilibrium_residual(zpos, args, inline: bool = False, kin=None):
    """Accelerations with the relative velocity set to zero: quasi-static balance incl. the
    inertial loads of steady rotation.  ``inline``: trace the field in place, not as the
    shared sub-program (the quasi-static sweep, vmapped over angles and joints, ran 2x slower
    and compiled longer through the sub-program: 601 against 1180 joints a minute); ``kin``
    (inline only): the kinematic reference at theta, if the caller has it."""
    model, theta = args
    nq = zpos.shape[0]
    z = jnp.concatenate([zpos, jnp.zeros(nq)])
    if inline:
        res = _vector_field_inline(theta, z, model, kin)[0][nq:]
    else:
        assert kin is None, "the shared sub-program computes its own kinematic reference"
        res = _vector_field(theta, z, model)[0][nq:]
    if model.params.cage_support is CageSupport.BISECTOR:
        res = res.at[CAGE].set(zpos[CAGE])
    return res


def residual_weights(p: JointParams):
    """Generalised masses that turn the acceleration residual into a force-like one, so the
    least-squares solver weighs the light balls and the heavy outer ring alike."""
    return p.contact.residual_weights(p)


def nominal_twist_guess(p: JointParams):
    """Ideal kinematics twisted by the nominal elastic twist (balls equally loaded), in state
    units: the start of every equilibrium search."""
    return p.contact.nominal_twist_guess(p, STATE_SCALE)


def start_guess(model: Model, theta):
    """Where every equilibrium search starts, in state units (the contact model's)."""
    return model.contact.start_guess(model, theta, STATE_SCALE)


def path_derivative(g, z, theta, jac=None):
    """dz*/dtheta along the equilibrium path G(z*(theta), theta) = 0: G_z z' = -G_theta
    (implicit function theorem); ``g(z, theta)`` is the residual, ``jac`` G_z as a lineax
    operator if the caller has it (one Jacobian, not two, in the program)."""
    if jac is None:
        jac = lx.MatrixLinearOperator(jax.jacfwd(g)(z, theta))
    g_theta = jax.jvp(lambda th: g(z, th), (theta,), (jnp.ones_like(theta),))[1]
    return -lx.linear_solve(jac, g_theta, throw=False).value


# ----------------------------------------------------------------------------- the edge
def check_beta(beta, params: JointParams) -> None:
    """Refuse an articulation outside [0, 2 gamma) with a clear message (concrete values)."""
    b = np.asarray(beta, dtype=float)
    g2 = 2.0 * float(params.groove_inclination)
    if not np.all(np.isfinite(b)) or np.any(b < 0) or np.any(b >= g2):
        raise ValueError(
            f"articulation angle beta = {np.round(b / DEG, 6).tolist()} deg is out of range; "
            f"allowed [0, {g2 / DEG:.6g}) deg (2 x groove inclination: at beta = 2 gamma the "
            "inner and outer grooves become tangent and lose control of the ball)"
        )


def poisoned_beta(beta, params: JointParams):
    """beta as float64, NaN if outside [0, 2 gamma) (at 2 gamma the grooves are tangent).

    The NaN poisons the result, which ``SimulationResult.check`` reports; concrete angles
    never get here (``check_beta`` refuses them by name first).  Not ``eqx.error_if``: on CPU
    that is a host callback, and JAX's persistent compilation cache does not store a program
    with one."""
    beta = jnp.asarray(beta, dtype=jnp.float64)
    return jnp.where((beta < 0) | (beta >= 2.0 * params.groove_inclination), jnp.nan, beta)


def prepared(params, errors, beta, settings):
    """Defaults and input checks; every numeric leaf made an array (a Python float would be
    static to filter_jit: one compilation per value) so one program serves all values."""
    require_x64()
    params = JointParams() if params is None else params
    errors = Errors.zeros() if errors is None else errors
    if not isinstance(beta, jax.core.Tracer):
        check_beta(beta, params)
    as_array = lambda x: jnp.asarray(x, dtype=jnp.float64)  # noqa: E731
    params, errors, settings = jax.tree.map(as_array, (params, errors, settings))
    if not any(isinstance(x, jax.core.Tracer) for x in jax.tree.leaves((params, errors, beta))):
        settings = settings.resolved(params, errors, as_array(beta))  # e.g. solver="auto"
    return params, errors, as_array(beta), settings


def checked(res, beta, throw: bool):
    """``res.check`` where the values are concrete and ``throw`` asks for it."""
    if (throw and not isinstance(beta, jax.core.Tracer)
            and not isinstance(res.irregularity, jax.core.Tracer)):
        res.check(f"beta = {float(np.asarray(beta)) / DEG:.4g} deg")
    return res
