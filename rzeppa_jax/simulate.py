"""Time integration with diffrax: consistent initial state, solve, result pytree.

Integration variable and state
------------------------------
The solver's "time" is the input angle theta = omega_in t (rad), so one revolution is 2 pi
whatever the speed.  The state is measured relative to the ideal rigid kinematics q_kin(theta)
(twist 0, cage on the bisector plane, balls on the groove intersections) and scaled by
``STATE_SCALE`` = 1 urad:

    z = [ (q - q_kin) / s ,  (dq/dtheta - dq_kin/dtheta) / s ]

so every component is an elastic deflection of order 1..1e3, not an absolute angle of several
radians whose round-off would swamp the Newton tolerance of the implicit stages.  The
irregularity is then read off the state exactly: r = omega_o/omega_in - 1 = s * z_vel[twist].
"""

from __future__ import annotations

import enum
import math
import time

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import lineax as lx
import numpy as np
import optimistix as optx
from jaxtyping import Array, Float, Int

from ._x64 import require_x64
from .dynamics import (
    CAGE,
    NQ,
    TWIST,
    Model,
    Observables,
    accelerations_and_powers,
    make_model,
    observe,
)
from . import clearance as _cl
from .dynamics import n_coordinates
from .errors import Errors
from .geometry import kinematic_u_derivatives
from .params import DEG, CageSupport, JointParams

STATE_SCALE = 1e-6  # rad per unit of state
# Cage tilt of the equilibrium searches' start, both axes, in state units (1 nrad): on the
# bisector plane, with no window or inner-groove error, every ball-cage spring of the start is
# exactly unloaded, where Hertz stiffness is exactly zero, so the Jacobian's cage rows and
# columns vanish and the first linear solve returns NaN.  1 nrad loads them by ~4e-11 m
# (1e-5 of a working deflection): a start, not a physical offset (the root does not depend on
# it).  Before the springs were evaluated at ``dynamics.accurate_deflections`` the
# deflections' round-off (~1e-18 m) did the same by accident.
CAGE_SEAT = 1e-3
ENERGY_SCALE = 1e-6  # J per unit of the work accounts


class Method(enum.Enum):
    """Solution path: time integration of the equations of motion, or the kineto-static
    equilibrium swept over the input angle (see ``quasistatic``)."""

    DYNAMIC = "dynamic"
    QUASISTATIC = "quasistatic"

    def default_settings(self):
        if self is Method.DYNAMIC:
            return SolverSettings()
        from .quasistatic import QuasiStaticSettings

        return QuasiStaticSettings()


class SimulationError(RuntimeError):
    """A simulation that did not produce a trustworthy result (message says what to try)."""


class SolverSettings(eqx.Module):
    """Integrator settings.  Fields marked static fix array shapes or the compiled program.

    rtol, atol: step-size control of the scaled state (atol in units of STATE_SCALE = 1 urad,
        and 1 urad of dq/dtheta, i.e. 1e-6 of irregularity).  The defaults reach the noise floor
        of the ideal joint (every non-6x order below 1e-9; README, "Accuracy").
    newton_rtol, newton_atol: tolerances of the implicit stages' chord iterations, set on
        purpose rather than inherited from the step controller.  diffrax stops the chord
        iteration when the predicted remaining error is below kappa = 0.01 times this scale;
        inherited tolerances (1e-6) made most steps fail to converge and be rejected (7000
        steps per revolution instead of ~700, README "Speed").
    solver: "kvaerno4" (default, implicit, L-stable ESDIRK), "kvaerno5", "kvaerno3", or the
        explicit "tsit5" / "dopri8" (see README for when each is the right choice).
    settle_revolutions: revolutions integrated and discarded before measuring, so that the
        start-up transient (mainly the outer-ring torsional mode, ~3 kHz, about 1.5 % of
        critical, decaying by ~1e-7 per revolution at 1000 rpm) has died out.
    measure_revolutions, samples_per_revolution: the output grid (whole revolutions, uniform in
        the input angle, so order spectra are exact DFTs).
    checkpoints: reverse-mode memory of ``diffrax.RecursiveCheckpointAdjoint``: k stores k
        states and recomputes the rest; ``max_steps`` stores every step (nothing
        recomputed); None is diffrax's default, about sqrt(2 max_steps) states, so that each
        step is recomputed at most once (see ``sensitivity`` and README for the measured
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
    solver: str = eqx.field(static=True, default="kvaerno4")
    checkpoints: int | None = eqx.field(static=True, default=None)
    fixed_steps: int | None = eqx.field(static=True, default=None)
    progress: bool = eqx.field(static=True, default=False)

    def __check_init__(self):
        for name in ("rtol", "atol", "newton_rtol", "newton_atol"):
            v = getattr(self, name)
            if not isinstance(v, jax.core.Tracer) and not (0.0 < float(v) <= 10.0):
                raise ValueError(f"SolverSettings.{name} = {v} must lie in (0, 10]")
        if self.settle_revolutions < 0:
            raise ValueError(f"SolverSettings.settle_revolutions = {self.settle_revolutions}; "
                             "allowed: an integer >= 0")
        if self.measure_revolutions < 1:
            raise ValueError(f"SolverSettings.measure_revolutions = {self.measure_revolutions};"
                             " allowed: an integer >= 1")
        if self.samples_per_revolution < 32:
            raise ValueError(
                f"SolverSettings.samples_per_revolution = {self.samples_per_revolution}; "
                "allowed: an integer >= 32 (to resolve orders up to 12 without aliasing)"
            )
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
        if self.solver not in SOLVERS:
            raise ValueError(
                f"SolverSettings.solver = {self.solver!r}; allowed: {sorted(SOLVERS)}"
            )


def _kvaerno5(s: SolverSettings):
    return diffrax.Kvaerno5(
        root_finder=diffrax.VeryChord(rtol=s.newton_rtol, atol=s.newton_atol)
    )


SOLVERS = {
    "kvaerno5": _kvaerno5,
    "kvaerno4": lambda s: diffrax.Kvaerno4(
        root_finder=diffrax.VeryChord(rtol=s.newton_rtol, atol=s.newton_atol)
    ),
    "kvaerno3": lambda s: diffrax.Kvaerno3(
        root_finder=diffrax.VeryChord(rtol=s.newton_rtol, atol=s.newton_atol)
    ),
    "tsit5": lambda s: diffrax.Tsit5(),
    "dopri8": lambda s: diffrax.Dopri8(),
}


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
    samples_per_revolution: int = eqx.field(static=True)
    method: str = eqx.field(static=True, default="dynamic")  # "dynamic" | "quasistatic"

    @property
    def omega_out(self):
        return self.obs.omega_out

    def check(self, context: str = "") -> "SimulationResult":
        """Raise SimulationError if the equilibrium or the integration failed."""
        where = f" ({context})" if context else ""
        if self.method == "quasistatic" and not bool(
            self.equilibrium_result == optx.RESULTS.successful
        ):
            raise SimulationError(
                f"quasi-static equilibrium did not converge{where} at input angle "
                f"{float(self.residual_theta) / DEG:.4g} deg: "
                f"{optx.RESULTS[self.equilibrium_result]} (max residual "
                f"{float(self.initial_residual):.3g} N m). The errors may be too large for a "
                "ball to keep its seat; try smaller errors, a larger torque, or "
                "QuasiStaticSettings(max_steps=...) larger."
            )
        if not bool(self.equilibrium_result == optx.RESULTS.successful):
            raise SimulationError(
                f"static equilibrium at t = 0 did not converge{where}: "
                f"{optx.RESULTS[self.equilibrium_result]} (max residual "
                f"{float(self.initial_residual):.3g}). The errors may be too large for a ball "
                "to keep its seat; try smaller errors or a larger torque."
            )
        if not bool(self.solver_result == diffrax.RESULTS.successful):
            raise SimulationError(
                f"time integration failed{where}: {diffrax.RESULTS[self.solver_result]} "
                f"after {int(self.num_steps)} steps ({int(self.num_rejected_steps)} rejected). "
                "Try SolverSettings(max_steps=...) larger, looser rtol/atol, or fewer "
                "revolutions; near beta = 2 gamma the joint is soft and slow to solve."
            )
        if not bool(jnp.all(jnp.isfinite(self.irregularity))):
            raise SimulationError(f"simulation produced non-finite values{where}")
        return self


# ----------------------------------------------------------------------------- vector field
def _kinematic_reference(model: Model, theta):
    if model.params.is_clearance:
        return _cl.kinematic_reference(model, theta)
    u, du, ddu = kinematic_u_derivatives(model.params, model.beta, theta)
    pad = jnp.zeros(3)
    return (
        jnp.concatenate([pad, u]),
        jnp.concatenate([pad, du]),
        jnp.concatenate([pad, ddu]),
    )


def _physical(model: Model, theta, z):
    omega = model.params.omega_in
    nq = n_coordinates(model.params)
    qk, dqk, _ = _kinematic_reference(model, theta)
    q = qk + STATE_SCALE * z[:nq]
    qd = omega * (dqk + STATE_SCALE * z[nq : 2 * nq])
    return q, qd, theta / omega


def vector_field(theta, z, model: Model):
    """dz/dtheta of the scaled relative state (pure; parameters travel in ``model``)."""
    return _vector_field(theta, z, model)[0]


def _vector_field(theta, z, model: Model):
    omega = model.params.omega_in
    nq = n_coordinates(model.params)
    qk, dqk, ddqk = _kinematic_reference(model, theta)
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
    nq = n_coordinates(model.params)
    dz, (p_in, p_out, p_diss) = _vector_field(theta, y[: 2 * nq], model)
    omega = model.params.omega_in
    works = jnp.stack([p_in - p_out, p_diss]) / (omega * ENERGY_SCALE)
    return jnp.concatenate([dz, works])


def _equilibrium_residual(zpos, args):
    """Accelerations with the relative velocity set to zero: quasi-static balance incl. the
    inertial loads of steady rotation."""
    model, theta = args
    nq = zpos.shape[0]
    z = jnp.concatenate([zpos, jnp.zeros(nq)])
    res = vector_field(theta, z, model)[nq:]
    if model.params.cage_support is CageSupport.BISECTOR:
        res = res.at[CAGE].set(zpos[CAGE])
    return res


def _residual_weights(p: JointParams):
    """Generalised masses that turn the acceleration residual into a force-like one, so the
    least-squares solver weighs the light half-balls and the heavy outer ring alike."""
    if p.is_clearance:
        return _cl.residual_weights(p)
    i_d = p.cage_diametral_inertia
    mu = p.half_ball_mass * p.groove_radius**2
    return jnp.concatenate([jnp.stack([p.outer_inertia, i_d, i_d]), jnp.full(12, mu)])


def nominal_twist_guess(p: JointParams):
    """Ideal kinematics twisted by the nominal elastic twist (balls equally loaded), in state
    units: the start of every equilibrium search."""
    if p.is_clearance:
        return jnp.zeros(_cl.NQ).at[TWIST].set(_cl.nominal_twist(p) / STATE_SCALE)
    d_nom = (p.nominal_ball_groove_load / p.k_ball_ball) ** (2.0 / 3.0)
    twist0 = -d_nom / (p.groove_radius * jnp.cos(p.groove_inclination))
    return jnp.zeros(NQ).at[TWIST].set(twist0 / STATE_SCALE).at[CAGE].set(CAGE_SEAT)


def start_guess(model: Model, theta):
    """Where every equilibrium search starts, in state units: the ideal kinematics twisted by
    the nominal elastic twist (clearance model: each ball also seated by its actual grooves,
    ``clearance.seat_guess``)."""
    p = model.params
    guess = nominal_twist_guess(p)
    if p.is_clearance:
        qk, _, _ = _kinematic_reference(model, theta)
        q = _cl.seat_guess(model, theta, STATE_SCALE * guess[TWIST])
        guess = (q - qk) / STATE_SCALE
    return guess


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
    weights = _residual_weights(p)
    guess = start_guess(model, theta0)
    if p.is_clearance:  # soft across the contact normals: see clearance.NEWTON_ATOL
        atol = max(atol, _cl.NEWTON_ATOL)
    sol = optx.least_squares(
        lambda z, args: _equilibrium_residual(z, args) * weights,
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
        return _equilibrium_residual(zp, (model, th))

    jac = lx.MatrixLinearOperator(jax.jacfwd(g)(zpos, theta0))
    dg_dtheta = jax.jvp(lambda th: g(zpos, th), (theta0,), (jnp.ones(()),))[1]
    zvel = -lx.linear_solve(jac, dg_dtheta, throw=False).value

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


# ----------------------------------------------------------------------------- simulate
@eqx.filter_jit
def _simulate(params: JointParams, errors: Errors, beta, settings: SolverSettings):
    params_gamma = params.groove_inclination
    # An angle outside [0, 2 gamma) (at 2 gamma the grooves are tangent) poisons the result
    # with NaN, which ``SimulationResult.check`` reports; concrete angles never get here
    # (``check_beta`` refuses them by name first).  Not ``eqx.error_if``: on CPU that is a
    # host callback, and JAX's persistent compilation cache does not store a program with one.
    beta = jnp.asarray(beta, dtype=jnp.float64)
    beta = jnp.where((beta < 0) | (beta >= 2.0 * params_gamma), jnp.nan, beta)
    model = make_model(params, errors, beta)
    z0, eq_result, residual = initial_state(model)

    rev = 2.0 * math.pi
    n = settings.samples_per_revolution * settings.measure_revolutions
    th_start = rev * settings.settle_revolutions
    th_end = rev * (settings.settle_revolutions + settings.measure_revolutions)
    ts = th_start + (th_end - th_start) * jnp.arange(n + 1) / n

    solver = SOLVERS[settings.solver](settings)
    if settings.fixed_steps is None:
        controller, dt0 = diffrax.PIDController(
            rtol=settings.rtol, atol=settings.atol, pcoeff=0.3, icoeff=0.4
        ), 1e-3
    else:
        controller, dt0 = diffrax.ConstantStepSize(), rev / settings.fixed_steps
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
        max_steps=settings.max_steps,
        adjoint=diffrax.RecursiveCheckpointAdjoint(checkpoints=settings.checkpoints),
        throw=False,
        # ~1000 refreshes over a default run (~10^4 steps): no measurable cost
        progress_meter=(diffrax.TqdmProgressMeter(refresh_steps=10) if settings.progress
                        else diffrax.NoProgressMeter()),
    )

    def obs_at(theta, z):
        q, qd, t = _physical(model, theta, z)
        return observe(model, q, qd, t)

    nq = n_coordinates(params)
    obs = jax.vmap(obs_at)(sol.ts, sol.ys[:, : 2 * nq])
    return SimulationResult(
        beta=beta,
        t=sol.ts / params.omega_in,
        theta_in=sol.ts,
        irregularity=STATE_SCALE * sol.ys[:, nq + TWIST],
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
        samples_per_revolution=settings.samples_per_revolution,
        method="dynamic",
    )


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


def simulate(
    params: JointParams | None = None,
    errors: Errors | None = None,
    beta=15.0 * DEG,
    settings: "SolverSettings | QuasiStaticSettings | Method | None" = None,
    *,
    throw: bool = True,
) -> SimulationResult:
    """Simulate the joint running at constant input speed under the resisting torque.

    ``settings`` selects the solution path: ``SolverSettings`` (default) integrates the
    equations of motion in time; ``QuasiStaticSettings`` (or ``Method.QUASISTATIC``) sweeps the
    kineto-static equilibrium over one revolution (``quasistatic``), ~50x faster, with the same
    result fields.

    Pure and jit-compiled (one compilation for all error values and articulation angles; the
    static fields of ``settings`` and ``params.cage_support`` fix the program).

    Start: the static equilibrium at t = 0 (with the inertial loads of steady rotation) and the
    velocity of the quasi-static path, so the start-up transient is only the small dynamic
    correction.  It decays with the lightly damped outer-ring torsional mode (~3 kHz, about
    1.5 % of critical, time constant ~3 ms): one settle revolution (60 ms at 1000 rpm, 20 time
    constants) brings it below 1e-9 of irregularity, hence ``settle_revolutions=1``.

    Args:
        params: nominal joint (default: the paper's Table 1).
        errors: manufacturing errors (default: none).
        beta: articulation angle [rad], 0 <= beta < 2 gamma.
        settings: integrator settings (default ``SolverSettings()``).
        throw: raise ``SimulationError`` on failure (only outside jit/vmap); with False the
            result carries ``solver_result`` / ``equilibrium_result`` codes to inspect.
    """
    if isinstance(settings, Method):
        settings = settings.default_settings()
    if settings is not None and not isinstance(settings, SolverSettings):
        from .quasistatic import QuasiStaticSettings, quasistatic

        if isinstance(settings, QuasiStaticSettings):
            return quasistatic(params, errors, beta, settings, throw=throw)
        raise TypeError(
            f"settings must be SolverSettings (dynamic), QuasiStaticSettings or a Method, "
            f"got {type(settings).__name__}"
        )
    settings = SolverSettings() if settings is None else settings
    return run_checked(_simulate, params, errors, beta, settings, throw)


def _prepared(params, errors, beta, settings):
    require_x64()
    params = JointParams() if params is None else params
    errors = Errors.zeros() if errors is None else errors
    if not isinstance(beta, jax.core.Tracer):
        check_beta(beta, params)
    # Python floats would be static to filter_jit (one compilation per value): make every
    # numeric leaf an array so one program serves all parameter, error and angle values.
    as_array = lambda x: jnp.asarray(x, dtype=jnp.float64)  # noqa: E731
    params, errors, settings = jax.tree.map(as_array, (params, errors, settings))
    return params, errors, as_array(beta), settings


def _checked(res, beta, throw: bool):
    if (throw and not isinstance(beta, jax.core.Tracer)
            and not isinstance(res.irregularity, jax.core.Tracer)):
        res.check(f"beta = {float(np.asarray(beta)) / DEG:.4g} deg")
    return res


def run_checked(program, params, errors, beta, settings, throw: bool):
    """Defaults, input checks and the failure report around a jitted solution ``program``
    (shared by the dynamic and the quasi-static paths)."""
    return _checked(program(*_prepared(params, errors, beta, settings)), beta, throw)


def timed_simulate(params, errors, beta, settings):
    """simulate() plus wall times: (result, compile_s, run_s).  The program is lowered and
    compiled ahead of time (compile_s; a cache hit if this process compiled it before), then
    run once (run_s)."""
    if isinstance(settings, Method):
        settings = settings.default_settings()
    settings = SolverSettings() if settings is None else settings
    if isinstance(settings, SolverSettings):
        program = _simulate
    else:
        from .quasistatic import QuasiStaticSettings, _quasistatic

        if not isinstance(settings, QuasiStaticSettings):
            raise TypeError(f"settings must be SolverSettings or QuasiStaticSettings, got "
                            f"{type(settings).__name__}")
        program = _quasistatic
    args = _prepared(params, errors, beta, settings)
    t0 = time.perf_counter()
    compiled = program.lower(*args).compile()
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    res = jax.block_until_ready(compiled(*args))
    return _checked(res, beta, True), compile_s, time.perf_counter() - t0
