"""The paper's connections (eqs 5-7): one two-sided Hertz spring per ball between its two
half-balls, which sit exactly on their groove medial circles, and a two-sided ball-cage spring.

Generalised coordinates ``q`` (15), all physical (SI):
  q[0]      twist phi = theta_o - theta_i of the outer ring (rad)
  q[1:3]    cage tilt (rotations about x then y of the bisector frame, rad)
  q[3:9]    u of the six inner half-balls on their inner groove circles (rad)
  q[9:15]   u of the six outer half-balls on their outer groove circles (rad)
The inner ring is driven, theta_i = omega_in t; it has no coordinate.  The cage spin about its
own normal is left out: with no friction nothing loads it (MODEL.md), so it is a neutral mode.

Forces come from energies by autodiff: the Hertz potential V (eqs 6-7) and the Rayleigh
function of the dampers (eq. 8) are written in Cartesian positions and velocities; their
gradients are mapped to generalised forces by one vector-Jacobian product of the positions
(``kinematics.generalized_forces``).  The kinetic terms are hand-structured (a half-ball on a
circular groove has the constant generalised mass m R^2; the outer ring and its six half-balls
form an arrowhead matrix solved in closed form).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..geometry import (
    cage_normal,
    grooves,
    kinematic_u,
    kinematic_u_derivatives,
    medial_point_offset,
    rot_y,
    rot_z,
)
from .. import contact_mechanics as cm
from ..hertz import hertz_energy_scalar, hertz_energy_vec, length_rate
from ..kinematics import (
    CAGE,
    TWIST,
    Model,
    cage_accelerations,
    generalized_forces,
    velocities,
    world_accelerations,
    zx,
)
from ..observables import Observables, RingLoads, assemble
from . import paper_balls
from .base import AbstractContactModel
from .paper_balls import U_IN, U_OUT  # the layout below

NQ = 15
# Cage tilt of the equilibrium searches' start, both axes [rad] (1 nrad): on the bisector
# plane, with no window or inner-groove error, every ball-cage spring of the start is exactly
# unloaded, where Hertz stiffness is exactly zero, so the Jacobian's cage rows and columns
# vanish and the first linear solve returns NaN.  1 nrad loads them by ~4e-11 m (1e-5 of a
# working deflection): a start, not a physical offset (the root does not depend on it).
CAGE_SEAT_RAD = 1e-9


class HalfBallPositions(NamedTuple):
    """World positions of the inner and outer half-balls (6, 3) each and the cage normal (3,)."""

    inner: jax.Array
    outer: jax.Array
    cage_normal: jax.Array


# ----------------------------------------------------------------------------- deflections
def deflections(model: Model, x_in, x_out, m):
    """Ball-ball separation vectors d_j (6, 3) and signed ball-cage deflections s_j (6,)."""
    d = x_out - x_in
    s = x_in @ m - model.errors.cage_flatness  # eq. (7), zero-force offset h_j
    return d, s


def accurate_deflections(model: Model, dq, t, u_k=None):
    """Ball-ball separations d_j and ball-cage deflections s_j (as ``deflections``) from the
    deviation dq of the coordinates from the ideal rigid kinematics at theta = omega t.

    The same functions in exact arithmetic, but without cancellation: d = x_out - x_in is
    micrometres between centimetre positions, so computed from positions it carries round-off
    of ~1e-17 m (2e-12 of the Hertz deflection), which the kN spring forces turn into noise of
    the irregularity (~3e-14) that no finite difference can see through.  Here both are sums
    of small offsets from the ideal ball centre c_k, at which (nominal geometry, exact
    arithmetic) the inner and outer medial circles meet on the bisector plane, so those two
    identities are used exactly instead of being recomputed with round-off.
    ``u_k``: the ideal kinematics' (u_in, u_out) at theta, if the caller has them."""
    p, e = model.params, model.errors
    theta = p.omega_in * t
    u_in_k, u_out_k = kinematic_u(p, model.beta, theta) if u_k is None else u_k
    r_in = rot_z(theta)
    r_out = rot_y(model.beta) @ r_in
    off_in = medial_point_offset(p.groove_radius, p.groove_inclination, e.inner_groove_radius,
                           e.inner_groove_inclination, u_in_k, dq[U_IN])
    off_out = medial_point_offset(p.groove_radius, -p.groove_inclination, e.outer_groove_radius,
                            e.outer_groove_inclination, u_out_k, dq[U_OUT])
    pt_out = model.outer.point(u_out_k + dq[U_OUT])
    phi = dq[TWIST]
    c1, s1 = -2.0 * jnp.sin(0.5 * phi) ** 2, jnp.sin(phi)  # R_z(phi) - I
    twist_off = jnp.stack([c1 * pt_out[:, 0] - s1 * pt_out[:, 1],
                           s1 * pt_out[:, 0] + c1 * pt_out[:, 1], jnp.zeros(6)], -1)
    dx_in = off_in @ r_in.T
    d = (twist_off + off_out) @ r_out.T - dx_in
    # cage normal m = R_y(beta/2) R_y(t1) R_x(t0) e_z; m - m_k in differences
    t0_, t1_ = dq[CAGE][0], dq[CAGE][1]
    cm1 = lambda a: -2.0 * jnp.sin(0.5 * a) ** 2  # noqa: E731  cos a - 1
    dm_local = jnp.stack([jnp.sin(t1_) * jnp.cos(t0_), -jnp.sin(t0_),
                          cm1(t1_) * jnp.cos(t0_) + cm1(t0_)])
    dm = rot_y(0.5 * model.beta) @ dm_local
    m = cage_normal(model.beta, dq[CAGE])
    c_k = grooves(p.groove_radius + jnp.zeros(6), p.groove_inclination + jnp.zeros(6)).point(
        u_in_k) @ r_in.T
    s = c_k @ dm + dx_in @ m - e.cage_flatness
    return d, s


def spring_forces(model: Model, x_in, m, d, s):
    """Hertz forces on (inner half-balls, outer half-balls, cage normal m) for separations d and
    ball-cage deflections s: minus the gradient of ``potential`` with respect to positions."""
    p = model.params
    g_d = jax.grad(lambda d_: jnp.sum(hertz_energy_vec(p.k_ball_ball, d_)))(d)
    g_s = jax.grad(lambda s_: jnp.sum(hertz_energy_scalar(p.k_ball_cage, s_)))(s)
    return HalfBallPositions(g_d - g_s[:, None] * m, -g_d, -(g_s @ x_in))


def deflection_rates(model: Model, x_in, x_out, m, v_in, v_out, m_dot):
    d = x_out - x_in
    rate_bb = length_rate(d, v_out - v_in)
    rate_bc = v_in @ m + x_in @ m_dot
    return rate_bb, rate_bc


def deviation(model: Model, q, t):
    """q - q_kin(theta = omega t): the coordinates' deviation from the ideal kinematics."""
    u_in, u_out = kinematic_u(model.params, model.beta, model.params.omega_in * t)
    return q - jnp.concatenate([jnp.zeros(3), u_in, u_out])


def paper_deflections(model: Model, q, t, dq=None, qk=None):
    """``accurate_deflections`` at q, from dq = q - q_kin when the caller has it (the state of
    the integration is that deviation; recomputing it from q would bring back q's round-off),
    and from the kinematic reference q_kin when the caller has computed it."""
    if dq is None:
        return accurate_deflections(model, deviation(model, q, t), t)
    return accurate_deflections(model, dq, t, None if qk is None else (qk[U_IN], qk[U_OUT]))


class PaperContact(AbstractContactModel):
    """The paper's connections (eqs 5-7): one two-sided Hertz spring per ball between its two
    half-balls, which sit exactly on their groove medial circles, and a two-sided ball-cage
    spring, all with zero clearance.  The reproduction default."""

    name = "paper"

    def n_coordinates(self) -> int:
        return NQ

    # ------------------------------------------------------------------ coordinates
    def positions(self, model, q, t):
        theta = model.params.omega_in * t
        r_in = rot_z(theta)
        r_out = rot_y(model.beta) @ rot_z(theta + q[TWIST])
        x_in = model.inner.point(q[U_IN]) @ r_in.T
        x_out = model.outer.point(q[U_OUT]) @ r_out.T
        return HalfBallPositions(x_in, x_out, cage_normal(model.beta, q[CAGE]))

    def kinematic_reference(self, model, theta):
        u, du, ddu = kinematic_u_derivatives(model.params, model.beta, theta)
        pad = jnp.zeros(3)
        return (jnp.concatenate([pad, u]), jnp.concatenate([pad, du]),
                jnp.concatenate([pad, ddu]))

    def residual_weights(self, p):
        i_d = p.cage_diametral_inertia
        mu = p.half_ball_mass * p.groove_radius**2
        return jnp.concatenate([jnp.stack([p.outer_inertia, i_d, i_d]), jnp.full(12, mu)])

    def nominal_twist_guess(self, p, scale):
        d_nom = (p.nominal_ball_groove_load / p.k_ball_ball) ** (2.0 / 3.0)
        twist0 = -d_nom / (p.groove_radius * jnp.cos(p.groove_inclination))
        return jnp.zeros(NQ).at[TWIST].set(twist0 / scale).at[CAGE].set(CAGE_SEAT_RAD / scale)

    def start_guess(self, model, theta, scale):
        return self.nominal_twist_guess(model.params, scale)

    def ball_angle_data(self, model, theta, kin):
        return paper_balls.angle_data(model, theta, kin)

    def ball_jacobian(self, model, z, theta, data, scale, inertial: bool):
        return paper_balls.value_and_jacobian(z, theta, model, data, scale, inertial)

    # ------------------------------------------------------------------ energies, forces
    def potential(self, model, x):
        """Hertz potential energy of the 12 springs, V = (2/5) k |x|^(5/2) (eqs 6-7) [J]."""
        p = model.params
        d, s = deflections(model, *x)
        return jnp.sum(hertz_energy_vec(p.k_ball_ball, d)) + jnp.sum(
            hertz_energy_scalar(p.k_ball_cage, s))

    def elastic_forces(self, model, q, t, x, dq=None, qk=None):
        # at the accurate deflections, not at differences of the positions x
        return spring_forces(model, x[0], x[2], *paper_deflections(model, q, t, dq, qk))

    def rayleigh(self, model, x, v):
        """1/2 sum c (rate of deflection)^2 (eq. 8) [W/2]."""
        p = model.params
        rate_bb, rate_bc = deflection_rates(model, *x, *v)
        return (0.5 * p.damping_ball_groove * jnp.sum(rate_bb**2)
                + 0.5 * p.damping_ball_cage * jnp.sum(rate_bc**2))

    def kinetic_energy(self, model, q, qd, t):
        p = model.params
        _, (v_in, v_out, m_dot) = velocities(model, q, qd, t)
        omega_o = p.omega_in + qd[TWIST]
        return (
            0.5 * p.half_ball_mass * (jnp.sum(v_in**2) + jnp.sum(v_out**2))
            + 0.5 * p.outer_inertia * omega_o**2
            + 0.5 * p.cage_diametral_inertia * jnp.sum(m_dot**2)
        )

    def accelerations(self, model, q, qd, t, gen):
        p = model.params
        mh = p.half_ball_mass
        omega = p.omega_in
        # inner half-balls: ring turning at constant omega about z (ring-frame Kane equations);
        # m R^2 u_dd + m omega^2 T_z P_z = Q  (T = dP/du, T.P = 0 on a circle)
        p_in = model.inner.point(q[U_IN])
        t_in = model.inner.tangent(q[U_IN])
        b_in = mh * omega**2 * t_in[:, 2] * p_in[:, 2]
        udd_in = (gen[U_IN] - b_in) / (mh * model.inner.radius**2)
        tdd, udd_out = _outer_arrowhead(model, q, qd, gen)
        cdd = cage_accelerations(model, q, qd, gen)
        return jnp.concatenate([tdd[None], cdd, udd_in, udd_out])

    def input_torque(self, model, q, qd, qdd, t, x, f):
        # groove reactions on the inner half-balls, m a - F_springs in the ring frame
        p = model.params
        omega = p.omega_in
        u, ud, udd = q[U_IN], qd[U_IN], qdd[U_IN]
        pt = model.inner.point(u)
        tg = model.inner.tangent(u)
        a_ring = (
            tg * udd[:, None]
            - pt * (ud**2)[:, None]
            + 2.0 * omega * zx(tg) * ud[:, None]
            + omega**2 * zx(zx(pt))
        )
        f_ring = f[0] @ rot_z(omega * t)  # world -> inner-ring frame
        load = f_ring - p.half_ball_mass * a_ring
        return -jnp.sum(pt[:, 0] * load[:, 1] - pt[:, 1] * load[:, 0])

    def observe(self, model, q, qd, t, inertial: bool) -> Observables:
        p = model.params
        mh = p.half_ball_mass
        x, v = velocities(model, q, qd, t)
        defl = paper_deflections(model, q, t)
        if inertial:
            gen, _, _, _ = generalized_forces(model, q, qd, t)
            qdd = self.accelerations(model, q, qd, t, gen)
            a_in, a_out, _ = world_accelerations(model, q, qd, qdd, t)
            f_damp = jax.grad(lambda v_: self.rayleigh(model, x, v_))(v)
            f_el = spring_forces(model, x[0], x[2], *defl)
            f_in, f_out, _ = jax.tree.map(lambda a, b: a - b, f_el, f_damp)
        else:
            a_in = a_out = jnp.zeros_like(x[0])
            f_in, f_out, _ = spring_forces(model, x[0], x[2], *defl)
        x_in, x_out, m = x
        # cage force on each ball, along m: -(dV/ds + c s_dot)
        _, s = defl
        _, rate_bc = deflection_rates(model, *x, *v)
        f_cage = -(jax.grad(lambda s_: jnp.sum(hertz_energy_scalar(p.k_ball_cage, s_)))(s)
                   + (p.damping_ball_cage * rate_bc if inertial else 0.0))
        loads = RingLoads(arm_in=x_in, arm_out=x_out,
                          load_in=f_in - mh * a_in,  # -(groove force on half-ball) = F - m a
                          load_out=f_out - mh * a_out, cage_normal=m, cage_force=f_cage,
                          groove_force=jnp.sqrt(jnp.sum(f_out**2, axis=-1)))
        return assemble(model, q, qd, t, inertial, x, v, loads)

    # ------------------------------------------------------------------ outputs
    def groove_contact_forces(self, obs):
        # the ball-ball spring force acts on each of the ball's two groove contacts (eq. 6)
        return np.asarray(obs.ball_groove_force)[..., None]

    def nominal_groove_load(self, params):
        return params.nominal_ball_groove_load

    def peak_pressures(self, params, obs, sl=slice(None)) -> dict[str, np.ndarray]:
        """Largest Hertz pressure of each ball at its groove contacts and its cage window over
        the samples ``sl`` [Pa], by the paper's own contact law: eq. (2) is Roark's general
        case of two bodies in contact (``contact_mechanics.roark_row``), whose lambda = 0.288
        is the table's row cos(theta) = 0.99, and the same row's alpha = 7.77, beta = 0.287
        give the contact ellipse c, d = (alpha, beta) (F K_D C_E)^(1/3) and the pressure
        1.5 F / (pi c d), with the paper's K_D (eq. 4) and C_E (eq. 3).  The window (eq. 7,
        lambda = 1.040) is Hertz's circular contact of the ball on a plane.  The springs'
        forces include the dampers'; a pulling spring carries no pressure."""
        alpha, beta, _ = cm.roark_coefficients(cm.roark_row(float(params.lambda_ball_groove)))
        k_d = 1.5 / (1.0 / float(params.ball_radius) + 1.0 / float(params.groove_radius))
        groove = np.maximum(np.asarray(obs.ball_groove_force)[sl], 0.0).max(axis=0)  # (6,)
        axes = alpha * beta * np.cbrt(groove * k_d * float(params.c_e)) ** 2
        window = np.abs(np.asarray(obs.ball_cage_force)[sl]).max(axis=0)
        return {
            "groove": np.divide(1.5 * groove, np.pi * axes, out=np.zeros(6), where=axes > 0),
            "cage_window": float(params.window_contact.pressure_coefficient) * np.cbrt(window),
        }


def _outer_arrowhead(model: Model, q, qd, gen):
    """Outer ring + outer half-balls: the arrowhead mass matrix solved in closed form."""
    p = model.params
    mh = p.half_ball_mass
    big_omega = p.omega_in + qd[TWIST]
    p_out = model.outer.point(q[U_OUT])
    t_out = model.outer.tangent(q[U_OUT])
    ud_out = qd[U_OUT]
    zxp_x, zxp_y = -p_out[:, 1], p_out[:, 0]  # e_z x P
    m_tt = p.outer_inertia + mh * jnp.sum(zxp_x**2 + zxp_y**2)
    m_tu = mh * (zxp_x * t_out[:, 0] + zxp_y * t_out[:, 1])
    m_uu = mh * model.outer.radius**2
    b_u = mh * big_omega**2 * t_out[:, 2] * p_out[:, 2]
    b_t = 2.0 * mh * big_omega * jnp.sum(
        ud_out * (p_out[:, 0] * t_out[:, 0] + p_out[:, 1] * t_out[:, 1]))
    f_t = gen[TWIST] - b_t
    f_u = gen[U_OUT] - b_u
    tdd = (f_t - jnp.sum(m_tu * f_u / m_uu)) / (m_tt - jnp.sum(m_tu**2 / m_uu))
    return tdd, (f_u - m_tu * tdd) / m_uu
