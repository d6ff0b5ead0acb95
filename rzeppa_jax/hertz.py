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


def one_sided_energy(k, delta):
    """V = (2/5) k max(delta, 0)^(5/2): a one-sided Hertz contact on penetration ``delta``.

    C2 at onset (force k delta^(3/2) and stiffness 1.5 k delta^(1/2) both vanish there), with
    the double-``where`` mask so that no derivative is NaN where the contact is open."""
    pos = delta > 0.0
    safe = jnp.where(pos, delta, 1.0)
    return jnp.where(pos, 0.4 * k * safe**2.5, 0.0)


def one_sided_force(k, delta):
    """F = k max(delta, 0)^(3/2)."""
    pos = delta > 0.0
    safe = jnp.where(pos, delta, 1.0)
    return jnp.where(pos, k * safe**1.5, 0.0)
