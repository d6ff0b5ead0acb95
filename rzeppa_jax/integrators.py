"""The dynamic path's integrators, and the ``auto`` choice between explicit and implicit.

An explicit Runge-Kutta step is stable only while h lambda stays inside the method's stability
region for every eigenvalue lambda of the equations of motion's Jacobian: the joint's contact
modes (1-10 kHz at the paper's loads, 2-5 % of critical) put that limit at
``explicit_steps_per_revolution``, 2,000-6,000 steps per revolution at 1000 rpm, growing as
1 / speed.  An implicit (L-stable) method pays for the stability it does not need only if the
fast modes are absent from the solution; measured (``python experiments/bench_simulate.py
--speeds``, docs/performance.md "Which integrator"), they are not: the lightly damped contact
modes are excited at every ball's unloading, and Kvaerno4 at the same tolerances took 0.75-1.6
times as many steps as Tsit5's stability limit at 1000, 300 and 100 rpm and at 5 % and 30 %
damping, each 3-7 times dearer, so Tsit5 was 2.4-10x faster in every case.  ``auto`` takes the
implicit Kvaerno4 only where the explicit limit is set by modes that do not oscillate (damped
beyond critical: a stiff, decaying direction an implicit step can step over) and exceeds
``AUTO_IMPLICIT_GAIN`` times what the oscillating modes ask; else Tsit5.
"""

from __future__ import annotations

import math

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .kinematics import make_model
from .state import start_guess, vector_field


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
AUTO = "auto"
AUTO_EXPLICIT, AUTO_IMPLICIT = "tsit5", "kvaerno4"
# every name the configuration edge accepts (the CLI's --solver, [solver] integrator)
INTEGRATORS = (AUTO, *sorted(SOLVERS))
# Kvaerno4 is chosen only where Tsit5's stability limit exceeds this many times the steps the
# oscillating modes ask for: the per-step cost of Kvaerno4 over Tsit5 measured 3.2-7.5x (median
# ~5), and where the modes oscillate Kvaerno4 took >= 0.75x Tsit5's steps
AUTO_IMPLICIT_GAIN = 5.0
# the fewest steps per revolution any measured case took at the default tolerances (the ideal
# joint at 1000 rpm: 2,366): what the motion asks for accuracy where no mode oscillates
ACCURACY_STEPS = 2_000


def _stability_polynomial(tableau):
    """Coefficients (lowest first) of R(z) for an explicit Runge-Kutta tableau, y1 = R(h lambda)
    y0 on y' = lambda y: R(z) = 1 + sum_k (b . A^(k-1) 1) z^k."""
    n = len(tableau.c) + 1
    a = np.zeros((n, n))
    for i, row in enumerate(tableau.a_lower):
        a[i + 1, : len(row)] = row
    b, v, coef = np.asarray(tableau.b_sol, dtype=float), np.ones(n), [1.0]
    for _ in range(n):
        coef.append(float(b @ v))
        v = a @ v
    return np.asarray(coef)


def stable_steps(lam, tableau=None, grid: int = 2000):
    """For each mode lambda, the largest h with |R(s h lambda)| <= 1 for every s in (0, 1]:
    the step beyond which the explicit method (``tableau``; default: auto's, Tsit5) amplifies
    that mode (on a grid of 1/2000 of 8 / |lambda|, past every explicit method's stability
    interval)."""
    tableau = SOLVERS[AUTO_EXPLICIT](None).tableau if tableau is None else tableau
    lam = np.atleast_1d(np.asarray(lam, dtype=complex))
    s = np.linspace(8.0 / grid, 8.0, grid)
    z = s[None, :] * (lam / np.abs(lam))[:, None]
    amp = np.abs(np.polynomial.polynomial.polyval(z, _stability_polynomial(tableau)))
    unstable = amp > 1.0 + 1e-12
    first = np.where(unstable.any(axis=1), unstable.argmax(axis=1), grid)
    return np.where(first > 0, s[np.maximum(first - 1, 0)], 0.0) / np.abs(lam)


@eqx.filter_jit
def field_jacobian(model):
    """d(dz/dtheta)/dz at theta = 0 at the start of every equilibrium search (the ideal
    kinematics twisted by the nominal elastic twist, at rest relative to it): the contact
    stiffnesses at about the nominal loads."""
    zp = start_guess(model, jnp.zeros(()))
    z = jnp.concatenate([zp, jnp.zeros_like(zp)])
    return jax.jacfwd(lambda y: vector_field(jnp.zeros(()), y, model))(z)


def _spectrum(params, errors, beta):
    # every number an array, so that one program serves every joint (a Python float would be
    # static to filter_jit: one compilation per value)
    from . import _stored

    params, errors, beta = jax.tree.map(lambda x: jnp.asarray(x, jnp.float64),
                                        (params, errors, beta))
    lam = np.linalg.eigvals(np.asarray(_stored.call(field_jacobian,
                                                    make_model(params, errors, beta))))
    return lam[np.abs(lam) > 1e-9 * np.abs(lam).max()]  # a pinned coordinate's zero mode


def steps_per_revolution(lam) -> float:
    """2 pi / (the largest step Tsit5 is stable at for every mode in ``lam``): 0 if none."""
    lam = np.asarray(lam, dtype=complex)
    return 0.0 if lam.size == 0 else 2.0 * math.pi / float(np.min(stable_steps(lam)))


def explicit_steps_per_revolution(params, errors, beta) -> float:
    """Steps per revolution that Tsit5 needs to be stable: over the Jacobian's eigenvalues
    (``field_jacobian``, at the nominal loads), 2 pi / the smallest largest-stable-step
    (``stable_steps``).  Adaptive Tsit5 takes 0.9-1.2x this at the default tolerances
    (tests/test_integrators.py)."""
    return steps_per_revolution(_spectrum(params, errors, beta))


def choose(lam) -> tuple[str, float, float]:
    """(integrator, explicit limit over every mode, over the oscillating modes) for the
    spectrum ``lam``: Kvaerno4 where the first exceeds ``AUTO_IMPLICIT_GAIN`` times the
    larger of the second and ``ACCURACY_STEPS``, else Tsit5 (module doc)."""
    lam = np.asarray(lam, dtype=complex)
    oscillating = lam[np.abs(lam.imag) > 1e-6 * np.abs(lam)]
    n_all, n_osc = steps_per_revolution(lam), steps_per_revolution(oscillating)
    implicit = n_all > AUTO_IMPLICIT_GAIN * max(n_osc, ACCURACY_STEPS)
    return (AUTO_IMPLICIT if implicit else AUTO_EXPLICIT), n_all, n_osc


def auto_integrator(params, errors, beta) -> tuple[str, float]:
    """(the integrator ``auto`` takes for this joint, Tsit5's stability limit in steps per
    revolution): ``choose`` on the Jacobian's spectrum at the nominal loads."""
    name, n_all, _ = choose(_spectrum(params, errors, beta))
    return name, n_all
