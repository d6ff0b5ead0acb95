"""Joint parameters: Table 1 of Valentini (2013) and the defaults of MODEL.md, in SI units.

Every number the model uses lives here as a named field; nothing is a buried literal.
Fields are ordinary (differentiable) leaves, so ``jax.grad`` can go through e.g. the groove
inclination or the pressure angle.  Only the cage-support variant is static (it changes the
structure of the equations, not a value).
"""

from __future__ import annotations

import math

import equinox as eqx
import jax.numpy as jnp

from . import _x64  # noqa: F401  (float64 before any array is made)
from ._checks import concrete as _concrete
from .contact import AbstractContactModel, ClearanceContact, PaperContact
from .contact_mechanics import HertzContact, point_contact
from .kinematics import CageSupport
from .units import DEG, MM, RPM

__all__ = ["JointParams", "CageSupport", "PaperContact", "ClearanceContact", "DEG", "MM", "RPM",
           "critical_damping"]

# name -> (lower, upper, lower_inclusive, unit for messages, SI-to-display factor)
_RANGES = {
    "groove_radius": (0.0, 1.0, False, "mm", 1e3),
    "groove_inclination": (0.0, 45.0 * DEG, False, "deg", 1 / DEG),
    "ball_radius": (0.0, 1.0, False, "mm", 1e3),
    "youngs_modulus": (1e9, 1e13, False, "GPa", 1e-9),
    "poisson_ratio": (0.0, 0.5, True, "-", 1.0),
    "omega_in": (0.0, 100_000 * RPM, False, "rpm", 1 / RPM),
    "torque": (0.0, 1e5, False, "N m", 1.0),
    "pressure_angle": (0.0, 90.0 * DEG, False, "deg", 1 / DEG),
    "lambda_ball_groove": (0.0, 10.0, False, "-", 1.0),
    "lambda_ball_cage": (0.0, 10.0, False, "-", 1.0),
    "density": (0.0, 1e5, False, "kg/m^3", 1.0),
    "outer_inertia": (0.0, 1e3, False, "kg m^2", 1.0),
    "cage_mass": (0.0, 1e3, False, "kg", 1.0),
    "damping_ratio": (0.0, 1.0, True, "-", 1.0),
}


class JointParams(eqx.Module):
    """Nominal (error-free) joint: geometry, material, load and inertias, SI units.

    Table 1 (Valentini 2013): ``groove_radius`` 45 mm, ``groove_inclination`` 10 deg,
    ``ball_radius`` 10 mm, ``youngs_modulus`` 206 GPa, ``poisson_ratio`` 0.3, ``omega_in``
    1000 rpm, ``torque`` 50 N m.  MODEL.md defaults (not given by the paper): pressure angle
    45 deg, steel density 7850 kg/m^3, outer-ring polar inertia 2e-3 kg m^2, cage mass 0.25 kg
    (thin ring at the groove radius), 5 % of critical damping.
    """

    groove_radius: float = 45.0 * MM  # R_groove, ball-centre circle [m]
    groove_inclination: float = 10.0 * DEG  # gamma [rad]; inner +gamma, outer -gamma
    ball_radius: float = 10.0 * MM  # R_ball [m]
    youngs_modulus: float = 206e9  # E [Pa]
    poisson_ratio: float = 0.3  # nu [-]
    omega_in: float = 1000.0 * RPM  # driven inner-ring speed [rad/s]
    torque: float = 50.0  # resisting torque T on the outer ring [N m]
    pressure_angle: float = 45.0 * DEG  # alpha in eq. (5)-(6) [rad]
    lambda_ball_groove: float = 0.288  # lambda of eq. (2) for ball-groove contact
    lambda_ball_cage: float = 1.040  # lambda of eq. (7) for ball-cage contact
    density: float = 7850.0  # ball steel [kg/m^3]
    outer_inertia: float = 2e-3  # J_o, outer ring polar inertia [kg m^2]
    cage_mass: float = 0.25  # [kg]
    damping_ratio: float = 0.05  # fraction of critical damping, eq. (8)
    cage_support: CageSupport = eqx.field(static=True, default=CageSupport.FREE)
    contact: AbstractContactModel = eqx.field(default_factory=PaperContact)

    def __check_init__(self):
        for name, (lo, hi, lo_incl, unit, fac) in _RANGES.items():
            v = _concrete(getattr(self, name))
            if v is None:
                continue
            ok_lo = v >= lo if lo_incl else v > lo
            if not (math.isfinite(v) and ok_lo and v < hi):
                bracket = "[" if lo_incl else "("
                u = "" if unit == "-" else f" {unit}"
                raise ValueError(
                    f"JointParams.{name} = {v * fac:.6g}{u} is out of range; allowed "
                    f"{bracket}{lo * fac:.6g}, {hi * fac:.6g}){u}"
                )
        rb, rg = _concrete(self.ball_radius), _concrete(self.groove_radius)
        if rb is not None and rg is not None and not rb < 0.5 * rg:
            # Six balls on a circle of radius R are R apart (chord of 60 deg): they must not overlap.
            raise ValueError(
                f"JointParams.ball_radius = {rb * 1e3:.6g} mm does not fit groove_radius = "
                f"{rg * 1e3:.6g} mm: six balls on that circle overlap; allowed: ball_radius "
                f"< groove_radius / 2 = {0.5 * rg * 1e3:.6g} mm"
            )
        if not isinstance(self.contact, AbstractContactModel):
            raise ValueError(
                f"JointParams.contact = {self.contact!r}; allowed: a contact model "
                "(rzeppa_jax.contact.AbstractContactModel), e.g. PaperContact() or "
                "ClearanceContact(...)"
            )
        if not isinstance(self.cage_support, CageSupport):
            raise ValueError(
                f"JointParams.cage_support = {self.cage_support!r}; allowed: "
                f"{[c.value for c in CageSupport]}"
            )

    # --- derived material and contact constants (eqs 3-7) -------------------------------
    @property
    def c_e(self):
        """C_E = 2 (1 - nu^2) / E, eq. (3) [1/Pa]."""
        return 2.0 * (1.0 - self.poisson_ratio**2) / self.youngs_modulus

    @property
    def k_ball_ball(self):
        """Stiffness of F = k |d|^(3/2) for the ball-ball spring, eq. (6) inverted [N/m^1.5].

        |d| = (2/sin alpha) lambda (F^2 C_E^2 / K_D)^(1/3), K_D = 1.5/(1/R_ball + 1/R_groove)
        (eq. 4)  =>  F = (|d| sin alpha / (2 lambda))^(3/2) sqrt(K_D) / C_E.
        """
        k_d = 1.5 / (1.0 / self.ball_radius + 1.0 / self.groove_radius)
        s = jnp.sin(self.pressure_angle) / (2.0 * self.lambda_ball_groove)
        return s**1.5 * jnp.sqrt(k_d) / self.c_e

    @property
    def k_ball_cage(self):
        """Stiffness of F = k |s|^(3/2) for the ball-cage spring, eq. (7), K_D = 2 R_ball."""
        k_d = 2.0 * self.ball_radius
        return (1.0 / self.lambda_ball_cage) ** 1.5 * jnp.sqrt(k_d) / self.c_e

    @property
    def half_ball_mass(self):
        """Mass of one equivalent (half) ball: half of rho 4/3 pi R_ball^3 [kg]."""
        return 0.5 * self.density * (4.0 / 3.0) * jnp.pi * self.ball_radius**3

    @property
    def cage_diametral_inertia(self):
        """Thin ring at the groove radius: m R^2 / 2 [kg m^2]."""
        return 0.5 * self.cage_mass * self.groove_radius**2

    # --- nominal operating loads and damping (eq. 8) --------------------------------------
    @property
    def nominal_ball_groove_load(self):
        """Ball-ball spring force of the ideal joint at beta = 0: T / (6 R cos gamma) [N].

        Each outer half-ball can only push along the outer groove plane normal n_o, whose
        circumferential component cos(gamma) gives the torque arm R.
        """
        return self.torque / (6.0 * self.groove_radius * jnp.cos(self.groove_inclination))

    @property
    def nominal_ball_cage_load(self):
        """Ball-cage force of the ideal joint at beta = 0: 2 F_bb sin(gamma) [N].

        The cage balances the component of the ball-ball force along the inner groove tangent.
        """
        return 2.0 * self.nominal_ball_groove_load * jnp.sin(self.groove_inclination)

    @property
    def damping_ball_groove(self):
        """c = zeta 2 sqrt(k_lin m_half), k_lin = dF/dd at the nominal load, eq. (8) [N s/m]."""
        return _damping(self.k_ball_ball, self.nominal_ball_groove_load, self)

    @property
    def damping_ball_cage(self):
        return _damping(self.k_ball_cage, self.nominal_ball_cage_load, self)


    # --- the clearance contact model's contacts (``ClearanceContact``) -------------------
    @property
    def ball_mass(self):
        return 2.0 * self.half_ball_mass

    @property
    def e_star(self):
        """Effective modulus of a steel-on-steel contact E* = 1 / C_E = E / (2 (1 - nu^2)) [Pa]."""
        return 1.0 / self.c_e

    def flank_contact(self, ring_sign) -> HertzContact:
        """Elliptic Hertz contact of a ball on one groove flank (``ClearanceContact``).

        Relative principal curvatures at the contact of a ball centred on the medial circle:
        across the groove 1/R_ball - 1/rho (the flank's cross-section is concave, radius rho
        = conformity R_ball); along the groove 1/R_ball - ring_sign cos(alpha) / r_c, the
        track's normal curvature by Meusnier's theorem (the contact point runs on a circle of
        radius r_c = R_groove + ring_sign R_ball cos(alpha), whose principal normal is at
        alpha to the surface normal; convex on the inner ring, ring_sign -1, concave on the
        outer, +1).  Hertz theory of the elliptic contact (``contact_mechanics``: Johnson,
        *Contact Mechanics*, ch. 4; Hamrock & Brewe 1983), E* of steel on steel.
        """
        rb, alpha = self.ball_radius, self.pressure_angle
        rho = self.contact.conformity * rb
        r_c = self.groove_radius + ring_sign * rb * jnp.cos(alpha)
        across = 1.0 / rb - 1.0 / rho
        along = 1.0 / rb - ring_sign * jnp.cos(alpha) / r_c
        return point_contact(along, across, self.e_star)

    def k_flank(self, ring_sign):
        """Stiffness of F = k delta^(3/2) of one flank contact [N/m^1.5]: elliptic Hertz
        theory for the flank's geometry (``flank_contact``).  The default joint's contacts
        are ellipses of a/b = 9.0 (inner) and 7.4 (outer): k = 4.05e10 and 4.24e10."""
        return self.flank_contact(ring_sign).stiffness

    @property
    def window_contact(self) -> HertzContact:
        """Hertz contact of a ball on a plane face of its cage window (circular, R_e = R_ball).

        Equal to eq. (7) with lambda = 1.040 (``k_ball_cage``) to 4e-5: the paper's lambda
        is the circular closed form (9/8)^(1/3) = 1.0400 rounded."""
        inv_r = 1.0 / self.ball_radius
        return point_contact(inv_r, inv_r, self.e_star)

    @property
    def k_window(self):
        """Stiffness of F = k delta^(3/2) of a ball on a window face [N/m^1.5]:
        (4/3) E* sqrt(R_ball)."""
        return self.window_contact.stiffness

    @property
    def nominal_flank_load(self):
        """Normal force on the loaded flank of each groove, ideal joint at beta = 0 (hand
        statics of one ball): T / (6 R sin(alpha) cos(gamma)) [N]."""
        return self.torque / (
            6.0 * self.groove_radius * jnp.sin(self.pressure_angle)
            * jnp.cos(self.groove_inclination)
        )

    def flank_damping_nominal(self, ring_sign, k=None):
        """Eq. (8) for a flank: 5 % of critical at the nominal flank load, whole-ball mass
        (``k``: the flank's stiffness, if already at hand)."""
        k = self.k_flank(ring_sign) if k is None else k
        return critical_damping(k, self.nominal_flank_load, self.ball_mass, self.damping_ratio)

    def window_damping_nominal(self, k=None):
        """Eq. (8) for a window face: 5 % of critical at the nominal window load."""
        k = self.k_window if k is None else k
        return critical_damping(k, self.nominal_ball_cage_load, self.ball_mass,
                                self.damping_ratio)


def critical_damping(k, load, mass, ratio):
    """``ratio`` of critical damping of a Hertz contact F = k d^1.5 at ``load``, eq. (8):
    dF/dd = 1.5 k d^0.5 = 1.5 k^(2/3) F^(1/3), c = ratio 2 sqrt(k_lin m)."""
    k_lin = 1.5 * k ** (2.0 / 3.0) * load ** (1.0 / 3.0)
    return ratio * 2.0 * jnp.sqrt(k_lin * mass)


def _damping(k, load, p: JointParams):
    return critical_damping(k, load, p.half_ball_mass, p.damping_ratio)
