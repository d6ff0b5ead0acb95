"""Hertz theory of an elliptic point contact: ellipticity, load-deflection law, peak pressure.

Two smooth elastic bodies touch at a point where each has two principal curvatures; with the
principal directions of the two bodies aligned (true for a ball, which is a sphere, against
any surface), the gap near the point is z = x^2 / (2 R_x) + y^2 / (2 R_y) with the *relative*
curvatures 1/R_x = rho_1x + rho_2x and 1/R_y = rho_1y + rho_2y (convex positive, concave
negative).  Under a normal load F the contact patch is an ellipse; Hertz's solution
(Johnson, *Contact Mechanics*, 1985, ch. 4, section 4.2; Harris & Kotzalas, *Rolling Bearing
Analysis*, ch. 6; Hamrock & Brewe, J. Lubr. Technol. 105, 1983) gives:

* the ellipticity kappa = a / b >= 1 (a the semi-axis along the direction of the *smaller*
  relative curvature) from the curvature ratio alone,
      R_y / R_x = (kappa^2 E(m) - K(m)) / (K(m) - E(m)),    m = 1 - 1 / kappa^2,
  with K, E the complete elliptic integrals of the first and second kind (parameter m, as
  ``scipy.special.ellipk``), written here with R_y >= R_x;
* the semi-axes a^3 = 6 kappa^2 E F R / (pi E'),  b = a / kappa, with 1/R = 1/R_x + 1/R_y
  and E' = 2 E* = 2 / ((1 - nu_1^2)/E_1 + (1 - nu_2^2)/E_2)  (Hamrock & Brewe's notation);
* the approach of distant points delta = K [9 / (2 E R) (F / (pi kappa E'))^2]^(1/3), i.e. the
  load-deflection law F = k delta^(3/2) with  k = pi kappa E' sqrt(2 E R / 9) / K^(3/2);
* the peak pressure p_0 = 3 F / (2 pi a b), i.e. p_0 = c_p F^(1/3).
In the circular limit (R_x = R_y = 2 R) kappa = 1, K = E = pi/2, and these reduce to the
closed forms k = (4/3) E* sqrt(R_e), a^3 = 3 F R_e / (4 E*), with R_e = R_x = R_y.

Everything here is exact (no curve fit) and written in JAX, so that a contact stiffness is
differentiable with respect to the geometry and the material: the elliptic integrals by the
arithmetic-geometric mean (Abramowitz & Stegun 17.6), the ellipticity by Newton's method from
Hamrock & Brewe's estimate kappa ~ (R_y/R_x)^(2/pi), differentiated implicitly.
"""

from __future__ import annotations

import functools
import math

import equinox as eqx
import jax
import jax.numpy as jnp

from . import _x64  # noqa: F401  (float64 before any array is made)

# AGM iterations: the gap a_n - b_n squares each step once it is small, and from b_0 =
# sqrt(1 - m) it takes ~log2(log(1/b_0)) steps to get there; 12 reach round-off for
# m <= 1 - 1e-12 (kappa up to 1e6, far beyond any real contact).
_AGM_STEPS = 12
# Newton steps for the ellipticity: the start (R_y/R_x)^(2/pi) is within 3 % of kappa
# (Hamrock & Brewe 1983) for ratios up to 100 and within ~15 % up to 1e4; Newton in
# log(kappa) then converges quadratically (3e-2 -> 1e-3 -> 1e-6 -> 1e-12 -> round-off).
_NEWTON_STEPS = 8
# Below this relative curvature difference the contact is circular to within 1e-8:
# R_y/R_x - 1 = (3/2) (kappa - 1) + O((kappa - 1)^2) (the series of K and E in m), and
# kappa = (R_y/R_x)^(2/3) is used there, exact to O((R_y/R_x - 1)^2) ~ 1e-8.
_NEAR_CIRCULAR = 1e-4


def elliptic_integrals(m):
    """Complete elliptic integrals (K(m), E(m)) of parameter m in [0, 1) (A&S 17.3).

    By the arithmetic-geometric mean (A&S 17.6.3-4): a_0 = 1, b_0 = sqrt(1 - m),
    c_0^2 = m; K = pi / (2 a_N), E = K (1 - sum_n 2^(n-1) c_n^2).  Exact to round-off,
    differentiable, and vmappable (a fixed number of steps)."""
    m = jnp.asarray(m, dtype=float)
    a, b = jnp.ones_like(m), jnp.sqrt(1.0 - m)
    series = 0.5 * m  # the n = 0 term, 2^-1 c_0^2
    weight = 1.0
    for _ in range(_AGM_STEPS):
        c = 0.5 * (a - b)
        a, b = 0.5 * (a + b), jnp.sqrt(a * b)
        series = series + weight * c * c
        weight *= 2.0
    k = 0.5 * math.pi / a
    return k, k * (1.0 - series)


def curvature_ratio(kappa):
    """R_y / R_x >= 1 of the contact whose ellipticity is ``kappa`` = a / b > 1 (exact)."""
    m = 1.0 - 1.0 / kappa**2
    k, e = elliptic_integrals(m)
    return (kappa**2 * e - k) / (k - e)


@jax.custom_jvp
def ellipticity(ratio):
    """Ellipticity kappa = a / b >= 1 of a Hertz contact with curvature ratio R_y/R_x >= 1.

    Newton's method on log(curvature_ratio(kappa)) = log(ratio) in log(kappa), from Hamrock
    & Brewe's kappa ~ ratio^(2/pi); near the circular limit the series kappa = ratio^(2/3).
    Its derivative is the implicit one, d kappa / d ratio = 1 / curvature_ratio'(kappa)."""
    ratio = jnp.asarray(ratio, dtype=float)
    near = ratio - 1.0 < _NEAR_CIRCULAR
    r = jnp.where(near, 2.0, ratio)  # a safe value on the branch not taken (double where)
    log_r = jnp.log(r)

    def residual(u):
        return jnp.log(curvature_ratio(jnp.exp(u))) - log_r

    def step(_, u):
        g, dg = jax.jvp(residual, (u,), (jnp.ones_like(u),))
        return u - g / dg

    u = jax.lax.fori_loop(0, _NEWTON_STEPS, step, (2.0 / math.pi) * log_r)
    return jnp.where(near, ratio ** (2.0 / 3.0), jnp.exp(u))


@ellipticity.defjvp
def _ellipticity_jvp(primals, tangents):
    (ratio,), (d_ratio,) = primals, tangents
    kappa = ellipticity(ratio)
    near = ratio - 1.0 < _NEAR_CIRCULAR
    safe = jnp.where(near, 2.0, kappa)
    d_kappa = jnp.where(
        near,
        (2.0 / 3.0) * jnp.where(near, ratio, 2.0) ** (-1.0 / 3.0),
        1.0 / jax.grad(curvature_ratio)(safe),
    )
    return kappa, d_kappa * d_ratio


class HertzContact(eqx.Module):
    """An elliptic Hertz point contact, load-independent constants (SI units).

    ellipticity: kappa = a / b >= 1 [-]
    stiffness: k of F = k delta^(3/2) [N/m^1.5]
    pressure_coefficient: c_p of the peak pressure p_0 = c_p F^(1/3) [Pa/N^(1/3)]
    semi_major_coefficient: c_a of a = c_a F^(1/3) [m/N^(1/3)] (b = a / kappa)
    """

    ellipticity: jax.Array
    stiffness: jax.Array
    pressure_coefficient: jax.Array
    semi_major_coefficient: jax.Array

    def deflection(self, force):
        """Approach delta [m] under the normal force ``force`` [N]."""
        return (force / self.stiffness) ** (2.0 / 3.0)

    def semi_axes(self, force):
        """(a, b) [m], a >= b, under ``force`` [N]."""
        a = self.semi_major_coefficient * jnp.cbrt(force)
        return a, a / self.ellipticity

    def peak_pressure(self, force):
        """p_0 = 3 F / (2 pi a b) [Pa] under ``force`` >= 0 [N]."""
        return self.pressure_coefficient * jnp.cbrt(force)


def point_contact(inv_r_x, inv_r_y, e_star) -> HertzContact:
    """Hertz constants of a point contact with relative principal curvatures ``inv_r_x``,
    ``inv_r_y`` [1/m] (each the sum of the two bodies' curvatures in that direction, convex
    positive; both must be > 0) and effective modulus ``e_star`` = E* [Pa]."""
    c_small = jnp.minimum(inv_r_x, inv_r_y)  # 1/R_y: the direction of the major axis a
    c_large = jnp.maximum(inv_r_x, inv_r_y)  # 1/R_x
    kappa = ellipticity(c_large / c_small)
    k, e = elliptic_integrals(1.0 - 1.0 / kappa**2)
    r = 1.0 / (c_small + c_large)
    e_prime = 2.0 * e_star
    stiffness = math.pi * kappa * e_prime * jnp.sqrt(2.0 * e * r / 9.0) / k**1.5
    c_a = jnp.cbrt(6.0 * kappa**2 * e * r / (math.pi * e_prime))
    c_p = 3.0 * kappa / (2.0 * math.pi * c_a**2)  # 3 F / (2 pi a b), b = a / kappa
    return HertzContact(
        ellipticity=kappa,
        stiffness=stiffness,
        pressure_coefficient=c_p,
        semi_major_coefficient=c_a,
    )


# --- Roark's tabulated form of the same theory (Young & Budynas, *Roark's Formulas for Stress
# and Strain*, 7th ed., 2002, table 14.1, case 4, "general case of two bodies in contact") ----
# With K_D = 1.5 / (sum of the four principal curvatures) and C_E = 1 / E*, the contact
# ellipse c = alpha (P K_D C_E)^(1/3), d = beta (P K_D C_E)^(1/3), the peak pressure
# sigma = 1.5 P / (pi c d) and the approach y = lambda (P^2 C_E^2 / K_D)^(1/3), where alpha,
# beta, lambda are tabulated against cos(theta) = (B - A) / (B + A) (the gap A x^2 + B y^2).
# The paper's eq. (2) is this law; its lambda = 0.288 is the table's row cos(theta) = 0.99.

@jax.jit
def _roark(c):
    a_half = (1.0 - c) / (1.0 + c)  # A, with B = 1
    k_d = 0.75 / (a_half + 1.0)  # 1.5 / (2 A + 2 B)
    contact = point_contact(2.0, 2.0 * a_half, 1.0)  # E* = 1 / C_E = 1, P = 1
    a, b = contact.semi_axes(1.0)
    scale = jnp.cbrt(k_d)  # (P K_D C_E)^(1/3)
    return jnp.stack([a / scale, b / scale, contact.deflection(1.0) * scale])


def roark_coefficients(cos_theta: float) -> tuple[float, float, float]:
    """Roark's (alpha, beta, lambda) at ``cos_theta`` in [0, 1), from the exact theory above
    (host floats).  At 0 the contact is circular: (1, 1, 0.75)."""
    c = float(cos_theta)
    if not 0.0 <= c < 1.0:
        raise ValueError(f"cos_theta = {c!r}; allowed: [0, 1)")
    return tuple(float(x) for x in _roark(jnp.asarray(c)))


_ROW_MAX = 1.0 - 1e-9  # a / b ~ 2.5e5 there, lambda 0.0025: beyond any real contact


@functools.lru_cache(maxsize=64)  # a pure function of one float: bisect once per lambda
def roark_row(lam: float) -> float:
    """cos(theta) of the row of Roark's table whose lambda is ``lam``, in (0.0025, 0.75]
    (lambda falls monotonically from 0.75, the circular contact, as the ellipse lengthens):
    bisection to 1e-12 in cos(theta)."""
    lo, hi = 0.0, _ROW_MAX
    lam = float(lam)
    if not roark_coefficients(hi)[2] < lam <= 0.75:
        raise ValueError(f"lambda = {lam!r} has no row in Roark's general case; allowed: "
                         "(0.0025, 0.75] (0.75: a circular contact)")
    while hi - lo > 1e-12:
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if roark_coefficients(mid)[2] > lam else (lo, mid)
    return 0.5 * (lo + hi)
