"""Hertz laws of the penalty connections (eqs 2-8) with gradient-safe powers.

F = k |x|^(3/2)  <=>  V = (2/5) k |x|^(5/2).  The energies are written as powers of x^2 with the
double-``where`` mask (as in jax-md), so value, gradient and Hessian stay finite (and exact: all
three vanish) at zero deflection, where an unloaded ball sits.
"""

from __future__ import annotations

import jax.numpy as jnp

# Below this length the direction of a ball-ball deflection is undefined; the deflection *rate*
# d|d|/dt = (d . d_dot)/|d| is faded to zero there.  1e-10 m is 1e-5 of the nominal Hertz
# deflection (about 5 um), so it changes nominal damping forces by < 1e-9 relative.
RATE_EPS = 1e-10


def _safe_pow_sq(x2, p):
    """(x2)^p for x2 >= 0 with finite derivatives at x2 = 0 (value 0 there)."""
    pos = x2 > 0.0
    safe = jnp.where(pos, x2, 1.0)
    return jnp.where(pos, safe**p, 0.0)


def hertz_energy_vec(k, d):
    """V = (2/5) k |d|^(5/2) for deflection vectors d (..., 3)."""
    return 0.4 * k * _safe_pow_sq(jnp.sum(d * d, axis=-1), 1.25)


def hertz_energy_scalar(k, s):
    """V = (2/5) k |s|^(5/2) for signed scalar deflections s (two-sided spring)."""
    return 0.4 * k * _safe_pow_sq(s * s, 1.25)


def hertz_force_magnitude(k, x2):
    """|F| = k |x|^(3/2) from the squared deflection."""
    return k * _safe_pow_sq(x2, 0.75)


def length_rate(d, d_dot):
    """d|d|/dt, faded to zero for |d| << RATE_EPS where the direction is undefined."""
    return jnp.sum(d * d_dot, axis=-1) / jnp.sqrt(jnp.sum(d * d, axis=-1) + RATE_EPS**2)


def _smoothstep(x):
    """C3 smoothstep on [0, 1] (0 -> 1 with zero 1st-3rd derivatives at both ends)."""
    return x**4 * (35.0 - 84.0 * x + 70.0 * x**2 - 20.0 * x**3)


def _smoothstep_slope(x):
    return 140.0 * x**3 * (1.0 - x) ** 3


def one_sided_energy(k, delta, width):
    """V = (2/5) k max(delta, 0)^(5/2), faded in over the first ``width`` of penetration.

    The plain one-sided Hertz law is only C1 in its force: its stiffness 1.5 k delta^(1/2) has
    an infinite slope at onset, so a ball that lifts off gives the irregularity (a derivative
    of the equilibrium) a square-root cusp in the input angle and in every error, and finite
    differences of any metric stop converging near such an event.  The fade S(delta / width)
    (a C3 smoothstep) makes the energy C3, the stiffness C1; above ``width`` it is exactly
    Hertz.  The double-``where`` mask keeps every derivative finite where the contact is open.
    """
    pos = delta > 0.0
    safe = jnp.where(pos, delta, 1.0)
    x = jnp.clip(safe / width, 0.0, 1.0)
    return jnp.where(pos, 0.4 * k * safe**2.5 * _smoothstep(x), 0.0)


def one_sided_force(k, delta, width):
    """F = dV/d delta of ``one_sided_energy``: k delta^(3/2) above ``width``."""
    pos = delta > 0.0
    safe = jnp.where(pos, delta, 1.0)
    x = jnp.clip(safe / width, 0.0, 1.0)
    f = k * safe**1.5 * _smoothstep(x) + 0.4 * k * safe**2.5 * _smoothstep_slope(x) / width
    return jnp.where(pos, f, 0.0)


def fade(delta, width):
    """S(max(delta, 0) / width): 0 where open, 1 beyond ``width`` (C3)."""
    return _smoothstep(jnp.clip(delta / width, 0.0, 1.0))
