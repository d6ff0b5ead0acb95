"""The front door: ``simulate(params, errors, beta, settings)`` on either solution path.

A solution path is an object (``state.AbstractSolutionPath``): ``SolverSettings`` (alias
``Dynamic``, ``dynamic``) integrates the equations of motion in time; ``QuasiStaticSettings``
(alias ``QuasiStatic``, ``quasistatic``) sweeps the kineto-static equilibrium.  Both run in
the one jit-compiled program ``solve_program``; ``Method`` names them at the configuration
edge.
"""

from __future__ import annotations

import enum
import time
import warnings

import equinox as eqx
import jax

from . import _stored
from .integrators import INTEGRATORS as INTEGRATORS
from .integrators import SOLVERS as SOLVERS
from .dynamic import SolverSettings as SolverSettings
from .dynamic import initial_state as initial_state
from .errors import Errors
from .kinematics import make_model
from .params import JointParams
from .quasistatic import QuasiStaticSettings as QuasiStaticSettings
from .state import RESULTS as RESULTS
from .state import STATE_SCALE as STATE_SCALE
from .state import AbstractSolutionPath
from .state import SimulationError as SimulationError
from .state import SimulationResult as SimulationResult
from .state import check_beta as check_beta
from .state import checked, poisoned_beta, prepared
from .state import nominal_twist_guess as nominal_twist_guess
from .state import physical as _physical  # noqa: F401  (tests)
from .state import vector_field as vector_field
from .units import DEG

Dynamic = SolverSettings
QuasiStatic = QuasiStaticSettings


class Method(enum.Enum):
    """Solution path by name (the configuration edge): time integration of the equations of
    motion, or the kineto-static equilibrium swept over the input angle."""

    DYNAMIC = "dynamic"
    QUASISTATIC = "quasistatic"

    def default_settings(self) -> AbstractSolutionPath:
        return {Method.DYNAMIC: SolverSettings, Method.QUASISTATIC: QuasiStaticSettings}[self]()


@eqx.filter_jit
def solve_program(params: JointParams, errors: Errors, beta, path: AbstractSolutionPath):
    """The one jit boundary of a simulation: model, then the path's solve (an angle outside
    [0, 2 gamma) becomes NaN, which the result's code reports)."""
    return path.solve(make_model(params, errors, poisoned_beta(beta, params)))


_simulate = solve_program  # the historical name (sensitivity, tests)


def _path(settings) -> AbstractSolutionPath:
    if settings is None:
        return SolverSettings()
    if isinstance(settings, Method):
        return settings.default_settings()
    if not isinstance(settings, AbstractSolutionPath):
        raise TypeError(
            f"settings must be a solution path (SolverSettings for the dynamic path, "
            f"QuasiStaticSettings for the quasi-static one) or a Method, got "
            f"{type(settings).__name__}")
    return settings


def simulate(
    params: JointParams | None = None,
    errors: Errors | None = None,
    beta: float = 15.0 * DEG,
    settings: AbstractSolutionPath | Method | None = None,
    *,
    throw: bool = True,
) -> SimulationResult:
    """Simulate the joint running at constant input speed under the resisting torque.

    ``settings`` selects the solution path: ``SolverSettings`` (default) integrates the
    equations of motion in time; ``QuasiStaticSettings`` (or ``Method.QUASISTATIC``) sweeps the
    kineto-static equilibrium over one revolution (``quasistatic``), ~40x faster, with the same
    result fields.

    Pure and jit-compiled (one compilation for all error values and articulation angles; the
    static fields of ``settings`` and ``params.cage_support`` fix the program).

    Start (dynamic path): the static equilibrium at t = 0 (with the inertial loads of steady
    rotation) and the velocity of the quasi-static path, so the start-up transient is only the
    small dynamic correction.  It decays with the lightly damped outer-ring torsional mode
    (~3 kHz, about 1.5 % of critical, time constant ~3 ms): one settle revolution (60 ms at
    1000 rpm, 20 time constants) brings it below 1e-9 of irregularity, hence
    ``settle_revolutions=1``.

    Args:
        params: nominal joint (default: the paper's Table 1).
        errors: manufacturing errors (default: none).
        beta: articulation angle [rad], 0 <= beta < 2 gamma.
        settings: the solution path (default ``SolverSettings()``).
        throw: raise ``SimulationError`` on failure (only outside jit/vmap); with False the
            result carries its ``result`` code (and the solvers' own) to inspect.
    """
    args = prepared(params, errors, beta, _path(settings))
    # through a stored trace where the compilation cache is on (_stored), as the CLI's runs
    run = lambda a: _stored.call(solve_program, *a)  # noqa: E731
    return checked(_or_fallback(run(args), args, run), beta, throw)


def _or_fallback(res, args, run):
    """``res``; or, where it did not converge and its path has a ``fallback()`` (the
    quasi-static batched engine's: the per-joint engine with the trust region at every angle,
    as Monte Carlo re-solves a failed sample), ``run`` of the same inputs on that path.
    Concrete results only (under jit or vmap the result's code is the answer)."""
    fallback, ok = args[-1].fallback(), res.ok
    if fallback is None or isinstance(ok, jax.core.Tracer) or bool(ok):
        return res
    warnings.warn(f"{res.method} path: the solve did not converge at every angle; solving "
                  "the joint again with the fallback (the per-joint engine, the trust region "
                  "at every angle)", RuntimeWarning, stacklevel=3)
    return run(args[:-1] + (fallback,))


def quasistatic(
    params: JointParams | None = None,
    errors: Errors | None = None,
    beta=15.0 * DEG,
    settings: QuasiStaticSettings | None = None,
    *,
    throw: bool = True,
) -> SimulationResult:
    """Kineto-static solution over one revolution, as a ``SimulationResult`` (same fields and
    metrics as ``simulate``): ``simulate`` with ``QuasiStaticSettings``.

    The irregularity is d twist*/d theta by implicit differentiation at every angle; the
    observables (bearing reactions, contact forces, powers) are evaluated on the equilibrium
    path moving at its own rate dz*/dtheta, so dampers see the elastic rates as in the
    dynamic solution (with ``inertial=False``: the pure statics, springs only).  With
    ``throw`` (outside jit), an angle where the equilibrium does not converge raises
    ``SimulationError`` naming the angle and the residual.
    """
    settings = QuasiStaticSettings() if settings is None else settings
    return simulate(params, errors, beta, settings, throw=throw)


def timed_simulate(params, errors, beta, settings):
    """simulate() plus wall times: (result, compile_s, run_s).  The program is lowered and
    compiled ahead of time (compile_s; a cache hit if this process compiled it before; with
    the compilation cache on, its trace is stored too, ``_stored``: a later run loads it
    instead of tracing), then run once (run_s); a fallback's (``_or_fallback``) added to
    both."""
    args = prepared(params, errors, beta, _path(settings))
    times = [0.0, 0.0]

    def run(a):
        t0 = time.perf_counter()
        compiled = _stored.compiled(solve_program, a,  # a bar is a host callback: not stored
                                    store=not getattr(a[-1], "progress", False))
        t1 = time.perf_counter()
        out = jax.block_until_ready(compiled(*a))
        times[0], times[1] = times[0] + t1 - t0, times[1] + time.perf_counter() - t1
        return out

    res = _or_fallback(run(args), args, run)
    return checked(res, beta, True), times[0], times[1]
