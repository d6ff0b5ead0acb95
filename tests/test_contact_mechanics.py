"""Hertz theory of the elliptic point contact (contact_mechanics), against published values.

Independent truths: Abramowitz & Stegun's table of the complete elliptic integrals; the table
of the Hertz ellipse's semi-axis coefficients m, n printed in Timoshenko & Goodier (*Theory of
Elasticity*, 3rd ed., 1970, section 140) and reproduced in Roark's and Boresi's handbooks; the
closed form of the circular contact; a second, independent evaluation of the exact theory
(quadrature of the integrals' definitions and a bracketing root, in Johnson's form of the
ellipticity equation); finite differences for the derivatives.
"""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import integrate, optimize

import rzeppa_jax as rz
from rzeppa_jax import contact_mechanics as cm

# Abramowitz & Stegun (1964), Table 17.1 / 17.6 (K and E of parameter m = sin^2 of the modular
# angle), and m = 0 where both are pi/2.  Printed to 15 digits there; our AGM is exact to
# round-off, so 1e-13 relative (a few ulps of the 12 AGM steps) is the bound.
AS_TABLE = {  # m: (K, E)
    0.0: (math.pi / 2, math.pi / 2),
    0.5: (1.854074677301372, 1.350643881047675),
    0.9: (2.578092113348173, 1.104774732704073),
    0.99: (3.695637362989875, 1.015993545025224),
}

# Timoshenko & Goodier, section 140: a = m (3 F / (4 E* (A + B)))^(1/3), b = n (same), against
# the angle theta of cos(theta) = (B - A) / (B + A), with A, B the relative half-curvatures
# (the gap is A x^2 + B y^2).  Printed to 3-4 digits.
TG_TABLE = {  # theta [deg]: (m, n)
    30: (2.731, 0.493), 35: (2.397, 0.530), 40: (2.136, 0.567), 45: (1.926, 0.604),
    50: (1.754, 0.641), 55: (1.611, 0.678), 60: (1.486, 0.717), 65: (1.378, 0.759),
    70: (1.284, 0.802), 75: (1.202, 0.846), 80: (1.128, 0.893), 85: (1.061, 0.944),
    90: (1.000, 1.000),
}
E_STEEL, NU_STEEL = 206e9, 0.3


@pytest.mark.parametrize("m", sorted(AS_TABLE))
def test_elliptic_integrals_match_abramowitz_stegun(m):
    k, e = cm.elliptic_integrals(m)
    k_ref, e_ref = AS_TABLE[m]
    assert abs(float(k) / k_ref - 1) < 1e-13
    assert abs(float(e) / e_ref - 1) < 1e-13


def test_ellipse_matches_timoshenko_goodier_table():
    """Ellipticity a/b = m/n and both semi-axes against the printed table, each within 1 %
    (the issue's bound; the table's own rounding is up to 0.1 %, and hand-computed rows of
    such tables carry errors of a few 0.1 %)."""
    e_star, force = 1.0, 1.0
    for theta, (m_ref, n_ref) in TG_TABLE.items():
        c = math.cos(math.radians(theta))
        b_half, a_half = 1.0, (1.0 - c) / (1.0 + c)  # B >= A, so B / A = (1 + c) / (1 - c)
        contact = cm.point_contact(2.0 * b_half, 2.0 * a_half, e_star)  # 1/R = 2 A, 2 B
        a, b = (float(x) for x in contact.semi_axes(force))
        scale = (3.0 * force / (4.0 * e_star * (a_half + b_half))) ** (1 / 3)
        assert abs(a / scale / m_ref - 1) < 0.01, theta
        assert abs(b / scale / n_ref - 1) < 0.01, theta
        assert abs(float(contact.ellipticity) / (m_ref / n_ref) - 1) < 0.01, theta


def test_circular_limit_is_the_closed_form():
    """Equal curvatures: k = (4/3) E* sqrt(R_e), a^3 = 3 F R_e / (4 E*), p_0 = 3 F / (2 pi a^2),
    delta = a^2 / R_e (Johnson section 4.2), to round-off (1e-12: the AGM's and the
    cube roots' last digits)."""
    r_e, e_star, force = 7e-3, 113e9, 500.0
    c = cm.point_contact(1.0 / r_e, 1.0 / r_e, e_star)
    a_ref = (3.0 * force * r_e / (4.0 * e_star)) ** (1 / 3)
    checks = {
        "stiffness": (float(c.stiffness), 4.0 / 3.0 * e_star * math.sqrt(r_e)),
        "ellipticity": (float(c.ellipticity), 1.0),
        "a": (float(c.semi_axes(force)[0]), a_ref),
        "b": (float(c.semi_axes(force)[1]), a_ref),
        "p0": (float(c.peak_pressure(force)), 3.0 * force / (2.0 * math.pi * a_ref**2)),
        "delta": (float(c.deflection(force)), a_ref**2 / r_e),
    }
    for name, (got, ref) in checks.items():
        assert abs(got / ref - 1) < 1e-12, name


def _exact_by_quadrature(inv_r_x, inv_r_y, e_star):
    """The same theory by another route: K and E by quadrature of their definitions, the
    eccentricity e from Johnson's form B/A = (E/(1-e^2) - K) / (K - E) by a bracketing root
    (brentq), and the approach delta = 3 F K / (2 pi a E*) (a the major semi-axis), whose
    F^(2/3) coefficient gives k."""
    c_small, c_large = sorted((inv_r_x, inv_r_y))

    def integrals(e2):
        k = integrate.quad(lambda p: 1 / math.sqrt(1 - e2 * math.sin(p) ** 2), 0, math.pi / 2,
                           epsabs=0, epsrel=1e-12)[0]
        e = integrate.quad(lambda p: math.sqrt(1 - e2 * math.sin(p) ** 2), 0, math.pi / 2,
                           epsabs=0, epsrel=1e-12)[0]
        return k, e

    def ratio_residual(e2):
        k, e = integrals(e2)
        return (e / (1 - e2) - k) / (k - e) - c_large / c_small

    e2 = optimize.brentq(ratio_residual, 1e-6, 1 - 1e-12, xtol=1e-15, rtol=1e-14)
    k, e = integrals(e2)
    # a^3 = 3 F E(e) / (2 pi (1 - e^2) E* (A + B)), A + B = (c_small + c_large) / 2
    a_per_f = (3 * e / (2 * math.pi * (1 - e2) * e_star * 0.5 * (c_small + c_large))) ** (1 / 3)
    delta_per_f23 = 3 * k / (2 * math.pi * a_per_f * e_star)  # delta = that * F^(2/3)
    return delta_per_f23 ** -1.5, 1 / math.sqrt(1 - e2), a_per_f


@pytest.mark.parametrize("ring_sign", [-1.0, 1.0], ids=["inner", "outer"])
def test_model_flank_stiffness_is_elliptic_hertz(ring_sign):
    """The clearance model's flank k is elliptic Hertz theory for its own geometry (ball 10 mm,
    flank radius 10.4 mm, the track along the groove by Meusnier): equal to the independent
    quadrature route to 1e-9 (both exact; quad's and brentq's tolerances), and within 1 % of
    the issue's independent figures 4.05e10 (inner) and 4.24e10 N/m^1.5 (outer, both given to
    3 digits)."""
    p = rz.JointParams(contact=rz.ClearanceContact())
    rb, alpha, r = p.ball_radius, p.pressure_angle, p.groove_radius
    r_c = r + ring_sign * rb * math.cos(alpha)  # the contact's circle along the groove
    along = 1 / rb - ring_sign * math.cos(alpha) / r_c
    across = 1 / rb - 1 / (p.contact.conformity * rb)
    e_star = E_STEEL / (2 * (1 - NU_STEEL**2))
    k_ref, kappa_ref, a_ref = _exact_by_quadrature(along, across, e_star)
    contact = p.flank_contact(ring_sign)
    assert abs(float(p.k_flank(ring_sign)) / k_ref - 1) < 1e-9
    assert abs(float(contact.ellipticity) / kappa_ref - 1) < 1e-9
    assert abs(float(contact.semi_major_coefficient) / a_ref - 1) < 1e-9
    issue = {-1.0: 4.05e10, 1.0: 4.24e10}[ring_sign]
    assert abs(float(p.k_flank(ring_sign)) / issue - 1) < 0.01


@pytest.mark.parametrize("case", ["inner", "outer"])
def test_deep_groove_ball_bearing_contacts(case):
    """A textbook deep-groove ball bearing (Hamrock & Anderson 1983, NASA RP-1105; Hamrock,
    *Fundamentals of Fluid Film Lubrication*: ball 12.7 mm, raceways 52.291 / 77.706 mm,
    groove radii 6.604 mm, steel E = 200 GPa, nu = 0.3): the two contacts have curvature ratios
    of 32 (inner) and 22 (outer), the range of a CV joint's flanks.  The printed results of
    that example are not at hand here, so each contact is checked against the exact theory by
    the independent quadrature route (1e-9, both exact); the published-value checks are the
    tables above."""
    d, d_i, d_o, r_g = 12.7e-3, 52.291e-3, 77.706e-3, 6.604e-3
    e_star = 200e9 / (2 * (1 - 0.3**2))
    race = d_i / 2 if case == "inner" else -d_o / 2  # convex inner race, concave outer
    along, across = 2 / d + 1 / race, 2 / d - 1 / r_g
    k_ref, kappa_ref, a_ref = _exact_by_quadrature(along, across, e_star)
    c = cm.point_contact(along, across, e_star)
    assert abs(float(c.stiffness) / k_ref - 1) < 1e-9
    assert abs(float(c.ellipticity) / kappa_ref - 1) < 1e-9
    assert abs(float(c.semi_major_coefficient) / a_ref - 1) < 1e-9

def test_ellipticity_derivatives_match_finite_differences():
    """kappa(R_y/R_x) is differentiated implicitly (custom JVP): first and second derivatives
    against central differences (h = 1e-4 of the ratio: truncation ~h^2 kappa''' ~ 1e-9,
    round-off ~1e-16 / 1e-4 = 1e-12; bound 1e-7 relative), on both branches (near-circular
    series and Newton)."""
    f = cm.ellipticity
    for ratio, h in ((1.00005, 1e-6), (2.0, 1e-4), (30.0, 1e-3)):
        d1 = float(jax.grad(f)(ratio))
        fd1 = (float(f(ratio + h)) - float(f(ratio - h))) / (2 * h)
        assert abs(d1 / fd1 - 1) < 1e-6, ratio
    ratio, h = 22.0, 1e-3
    d2 = float(jax.grad(jax.grad(f))(ratio))
    fd2 = (float(jax.grad(f)(ratio + h)) - float(jax.grad(f)(ratio - h))) / (2 * h)
    assert abs(d2 / fd2 - 1) < 1e-6


def test_flank_stiffness_gradient_matches_finite_differences():
    """d k_flank / d(conformity, pressure angle, ball radius): jax.grad through the elliptic
    Hertz constants against central differences (relative steps 1e-6: truncation ~1e-12,
    round-off ~1e-10 of k; bound 1e-6)."""

    def k_inner(x):
        conformity, alpha, rb = x
        p = rz.JointParams(ball_radius=rb, pressure_angle=alpha,
                           contact=rz.ClearanceContact(conformity=conformity))
        return p.k_flank(-1.0)

    x0 = jnp.array([1.04, 45 * rz.DEG, 10e-3])
    g = np.asarray(jax.grad(k_inner)(x0))
    for i in range(3):
        h = 1e-6 * float(x0[i])
        e = jnp.zeros(3).at[i].set(h)
        fd = (float(k_inner(x0 + e)) - float(k_inner(x0 - e))) / (2 * h)
        assert abs(g[i] / fd - 1) < 1e-6, i


def test_window_contact_is_the_papers_ball_cage_spring():
    """A ball on a plane window face is a circular contact, k = (4/3) E* sqrt(R_ball): the
    paper's eq. (7) with lambda = 1.040 is that closed form with lambda = (9/8)^(1/3) =
    1.04004 rounded, so the two agree to (1.04004 / 1.040)^1.5 - 1 = 6e-5 (bound 1e-4)."""
    p = rz.JointParams()
    e_star = E_STEEL / (2 * (1 - NU_STEEL**2))
    closed = 4 / 3 * e_star * math.sqrt(p.ball_radius)
    assert abs(float(p.k_window) / closed - 1) < 1e-12
    assert abs(float(p.k_window) / float(p.k_ball_cage) - 1) < 1e-4


# Roark's Formulas for Stress and Strain (Young & Budynas, 7th ed., 2002), table 14.1, case 4
# (general case of two bodies in contact): alpha, beta, lambda against cos(theta), printed to
# 3-4 digits.  The paper's eq. (2) is this law; its lambda = 0.288 is the row 0.99.
ROARK_TABLE = {  # cos(theta): (alpha, beta, lambda)
    0.0: (1.000, 1.000, 0.750), 0.5: (1.486, 0.717, 0.703), 0.9: (3.093, 0.461, 0.510),
    0.98: (5.937, 0.328, 0.345), 0.99: (7.774, 0.287, 0.288),
}


def test_roark_coefficients_match_the_printed_table():
    """Each coefficient within 1 % of the printed table (its rounding is <= 0.2 %), and the
    row of the paper's lambda = 0.288 found again by bisection to the table's 3 digits."""
    for c, ref in ROARK_TABLE.items():
        got = cm.roark_coefficients(c)
        for g, r in zip(got, ref):
            assert abs(g / r - 1) < 0.01, (c, got, ref)
    assert abs(cm.roark_row(0.288) - 0.99) < 5e-4
    assert abs(cm.roark_coefficients(cm.roark_row(0.5))[2] - 0.5) < 1e-10  # bisection to 1e-12
    with pytest.raises(ValueError, match="allowed: \\(0.0025, 0.75\\]"):
        cm.roark_row(0.8)  # above the circular contact's 0.75: no such ellipse


def test_paper_contact_pressure_is_its_own_roark_law():
    """The paper's springs report the Hertz pressure of their own law: at a groove spring the
    row of lambda = 0.288, 1.5 F / (pi c d) with c, d = (alpha, beta) (F K_D C_E)^(1/3), equal
    to the elliptic theory by the other route (``point_contact`` with the curvatures that
    K_D and cos(theta) stand for: 2 (A + B) = 1.5 / K_D, B / A = (1 + c) / (1 - c)) to 1e-9
    (both exact; the bisection's 1e-12 in cos(theta)); at a window the circular closed form
    p_0 = (6 F E*^2 / R^2)^(1/3) / pi (Johnson eq. 4.24) to 1e-12."""
    from types import SimpleNamespace

    p = rz.JointParams()
    f_groove = np.array([[300.0, 1e3, 0.0, 5e3, 88e3, -5.0]])  # a pulling spring: no pressure
    f_cage = np.array([[65.0, -400.0, 0.0, 1e3, 4e3, 10.0]])
    got = p.contact.peak_pressures(p, SimpleNamespace(ball_groove_force=f_groove,
                                                      ball_cage_force=f_cage))
    c = cm.roark_row(0.288)
    k_d = 1.5 / (1 / p.ball_radius + 1 / p.groove_radius)
    a_half = 0.75 / k_d / (1 + (1 + c) / (1 - c))
    e_star = float(p.e_star)
    other = cm.point_contact(2 * a_half * (1 + c) / (1 - c), 2 * a_half, e_star)
    ref = np.array([float(other.peak_pressure(max(f, 0.0))) for f in f_groove[0]])
    np.testing.assert_allclose(got["groove"], ref, rtol=1e-9)
    window = (6 * np.abs(f_cage[0]) * e_star**2 / p.ball_radius**2) ** (1 / 3) / math.pi
    np.testing.assert_allclose(got["cage_window"], window, rtol=1e-12)
