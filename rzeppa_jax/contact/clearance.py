"""Contact with clearance and lift-off (``ClearanceContact``): beyond the paper's springs.

The paper joins the two half-balls of each ball by one two-sided spring and holds each
half-ball exactly on its groove's medial circle, so a groove made 0.3 mm too large becomes a
0.3 mm interference fit.  Here each ball is one rigid body whose centre c_j moves freely in
3D, and it touches the joint only where a real ball does:

* four groove flanks: each groove has a gothic-arch cross-section, two circular arcs of radius
  rho = conformity * R_ball whose centres lie off the medial circle so that a ball centred on
  it touches both at the pressure angle alpha.  A flank is a torus around a "spine" circle
  (the arc centre swept along the groove); the penetration of ball j into it is
  delta = dist(c_j, spine) - (rho - R_ball) - g, exact for any ball position, with
  g = radial_clearance cos(alpha) / 2 the per-flank gap.  Hertz law F = k delta^(3/2) one-sided,
  k from elliptic Hertz theory for the flank's principal curvatures (``JointParams.k_flank``,
  ``contact_mechanics``);
* the two plane faces of its cage window, one-sided, at +-window_clearance / 2 from the
  window's mid-plane (which carries the flatness error h_j as before);
* a documented, tiny regularising spring to each of its two medial circles (see
  ``ClearanceContact``), so that a fully unloaded ball has a defined position.
Damping: Hunt-Crossley form c(delta) = c_nom delta / delta_nom on every contact, equal to the
paper's 5 % of critical (eq. 8) at the nominal load and vanishing continuously at onset, so
an opening contact carries no force and every force stays continuous in time.

Generalised coordinates ``q`` (21), same first three as the paper's layout:
  q[0]      twist theta_o - theta_i (rad)
  q[1:3]    cage tilt (rad)
  q[3:21]   the six ball centres in the inner-ring frame, divided by the nominal groove
            radius R (so that, like the paper's curve angles, they are of order 1 and their
            generalised mass is m_ball R^2)
The ball's equations are Newton's in the inner-ring frame, which turns at the constant
omega_in: m (c'' + 2 omega e_z x c' + omega^2 e_z x (e_z x c)) = F.  The outer ring has only
its twist (J_o phi'' = Q_phi - T).  Forces come from the potential by autodiff as in
``dynamics``.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

import math
from typing import NamedTuple

from .._checks import concrete
from ..errors import N_BALLS
from ..geometry import Grooves, cage_normal, grooves, kinematic_u_derivatives, rot_y, rot_z
from ..hertz import one_sided_energy, one_sided_force
from ..kinematics import (
    TWIST,
    cage_accelerations,
    cartesian_forces,
    potential_forces,
    solve2,
    velocities,
)
from ..observables import Observables, RingLoads, assemble
from ..units import MM
from .base import AbstractContactModel, SolverHints

NQ = 3 + 3 * N_BALLS
BALLS = slice(3, NQ)
INNER, OUTER = -1.0, 1.0  # ring_sign: where the ring's flanks lie (radially in / out)
SIGNS = np.array([-1.0, 1.0])  # the two flanks of a groove (negative, positive side)


# ----------------------------------------------------------------------------- kinematics
def ball_centres(model, q):
    """Ball centres in the inner-ring frame (6, 3) [m]."""
    return model.params.groove_radius * q[BALLS].reshape(N_BALLS, 3)


class BallPositions(NamedTuple):
    """Ball centres (6, 3) in the inner-ring frame, the outer-ring frame and G, and the cage
    normal m (3,) in G."""

    inner_frame: jax.Array
    outer_frame: jax.Array
    world: jax.Array
    cage_normal: jax.Array


def positions(model, q, t) -> BallPositions:
    """(c in the inner-ring frame, c in the outer-ring frame, c in G, cage normal m)."""
    theta = model.params.omega_in * t
    r_in = rot_z(theta)
    r_out = rot_y(model.beta) @ rot_z(theta + q[0])
    c_in = ball_centres(model, q)
    c_w = c_in @ r_in.T
    return BallPositions(c_in, c_w @ r_out, c_w, cage_normal(model.beta, q[1:3]))


def kinematic_reference(model, theta):
    """Ideal rigid configuration (balls at the nominal groove crossings) and its first two
    theta-derivatives, in q units."""
    p = model.params
    u, du, ddu = kinematic_u_derivatives(p, model.beta, theta)
    u, du, ddu = u[:N_BALLS], du[:N_BALLS], ddu[:N_BALLS]
    zero = jnp.zeros(N_BALLS)
    g = grooves(p.groove_radius + zero, p.groove_inclination + zero)
    pt, tg = g.point(u), g.tangent(u)
    c = pt / p.groove_radius
    dc = tg * du[:, None] / p.groove_radius
    ddc = (tg * ddu[:, None] - pt * (du**2)[:, None]) / p.groove_radius  # P'' = -P on a circle
    pad = jnp.zeros(3)
    return tuple(jnp.concatenate([pad, x.reshape(-1)]) for x in (c, dc, ddc))


def residual_weights(p):
    i_d = p.cage_diametral_inertia
    return jnp.concatenate(
        [jnp.stack([p.outer_inertia, i_d, i_d]),
         jnp.full(3 * N_BALLS, p.ball_mass * p.groove_radius**2)])


def nominal_twist(p):
    """Twist of the ideal joint at beta = 0 [rad]: each loaded flank pair closes its gaps and
    compresses by 2 delta along its line of action, which a relative circumferential motion
    closes at the rate sin(alpha) cos(gamma)."""
    c = p.contact
    gap = c.radial_clearance * jnp.cos(p.pressure_angle)  # both flanks of the pair
    f = p.nominal_flank_load
    delta = (f / p.k_flank(INNER)) ** (2 / 3) + (f / p.k_flank(OUTER)) ** (2 / 3)
    return -(gap + delta) / (
        p.groove_radius * jnp.sin(p.pressure_angle) * jnp.cos(p.groove_inclination)
    )


def seat_guess(model, theta, twist):
    """Start of the equilibrium search, in q units: each ball where its two actual grooves
    seat it (on the intersection line of the inner and outer groove planes, at the mean of
    the two medial radii; the kinematic crossing for the ideal joint), the outer ring turned
    by ``twist``, the cage on the bisector plane."""
    p = model.params
    r_in = rot_z(theta)
    r_out = rot_y(model.beta) @ rot_z(theta + twist)
    n_out = model.outer.normal @ r_out.T @ r_in  # outer groove normals in the inner frame
    w = jnp.cross(model.inner.normal, n_out)
    w = w / jnp.linalg.norm(w, axis=-1, keepdims=True)
    w = w * jnp.sign(jnp.sum(w * model.inner.e_r, axis=-1))[:, None]
    c = w * (0.5 * (model.inner.radius + model.outer.radius))[:, None]
    return jnp.concatenate([jnp.stack([twist, 0.0, 0.0]), c.reshape(-1) / p.groove_radius])


# Newton's step test for the clearance model [state units, 1 urad or 4.5e-8 m].  A loaded ball
# is soft across its contact normals (only the flank conformity holds it there: ~F / (rho -
# R_ball), 1e4-1e6 N/m against 1e8 N/m along them), so the round-off of its kN-scale contact
# forces moves the root by up to ~1e-6 units, and a ball held by the regularising springs
# alone (2e-6 N m per unit) by ~1e-4 units; 1e-4 units (4.5e-12 m) is far below anything
# physical, and the last Newton step still leaves the residual at round-off.
NEWTON_ATOL = 1e-4
# The batched engine's longest Newton step [state units]: 45 um of ball travel (twice the
# default play) or 1 mrad of twist, far beyond the continuation predictor's O(dtheta^2)
# error, far below the step G / k of a ball floating in its play on the 1e3 N/m regularising
# springs, which threw a lane 15 rad to a false root (measured).  A capped step only takes
# more passes.
MAX_NEWTON_STEP = 1e3


# ----------------------------------------------------------------------------- contacts
def _spine_distance(g: Grooves, c, ring_sign, flank_sign, p):
    """Distance of ball centres c (6, 3, ring frame) from the spine circle of one flank of
    each groove, and whether the ball lies on the flank's side of it (6,) each."""
    a = (p.contact.conformity - 1.0) * p.ball_radius
    ca, sa = jnp.cos(p.pressure_angle), jnp.sin(p.pressure_angle)
    n = g.normal
    # arc centre = P - a u, u = ring_sign cos(alpha) e_rho + flank_sign sin(alpha) n
    w = c + (a * flank_sign * sa) * n
    h = jnp.sum(w * n, axis=-1)
    w_p = w - h[:, None] * n
    rho_p = jnp.sqrt(jnp.sum(w_p * w_p, axis=-1))
    radial = rho_p - (g.radius - a * ring_sign * ca)
    dist = jnp.sqrt(radial**2 + h**2)
    # the flank is an arc of the torus around the contact angle: a ball beyond the arc centre
    # (more than 90 deg away from the contact) cannot touch it
    facing = ring_sign * ca * radial + flank_sign * sa * h > 0.0
    return dist, facing, a


def flank_penetrations(model, c_in, c_out):
    """Penetrations (6, 4) of each ball into [inner -, inner +, outer -, outer +] [m]."""
    p = model.params
    gap = 0.5 * p.contact.radial_clearance * jnp.cos(p.pressure_angle)
    cols = []
    for g, c, ring in ((model.inner, c_in, INNER), (model.outer, c_out, OUTER)):
        for s in (-1.0, 1.0):
            dist, facing, a = _spine_distance(g, c, ring, s, p)
            cols.append(jnp.where(facing, dist - a - gap, -1.0))
    return jnp.stack(cols, axis=-1)


def window_penetrations(model, c_w, m):
    """Penetrations (6, 2) of each ball into the [-, +] faces of its window [m]."""
    s = c_w @ m - model.errors.cage_flatness
    half = 0.5 * model.params.contact.window_clearance
    return jnp.stack([-s - half, s - half], axis=-1)


def _circle_offset(g: Grooves, c):
    """Vector from the nearest point of each medial circle to the ball centre (6, 3)."""
    h = jnp.sum(c * g.normal, axis=-1)
    w_p = c - h[:, None] * g.normal
    rho_p = jnp.sqrt(jnp.sum(w_p * w_p, axis=-1))
    return c - (g.radius / rho_p)[:, None] * w_p


class ContactConstants(eqx.Module):
    """The contacts' load-independent constants, computed once per model (``make_model``):
    elliptic Hertz theory solves for each flank's ellipticity, which the equations of motion
    must not repeat at every evaluation.  Flank columns [inner -, inner +, outer -, outer +].

    k_flank (4,), k_window: Hertz stiffnesses [N/m^1.5]
    c_flank (4,), c_window: Hunt-Crossley coefficients at the nominal load [N s/m]
    d_flank (4,), d_window: the nominal deflections of the ideal joint at beta = 0 [m]
    """

    k_flank: jax.Array
    k_window: jax.Array
    c_flank: jax.Array
    c_window: jax.Array
    d_flank: jax.Array
    d_window: jax.Array


def contact_constants(p) -> ContactConstants:
    k_in, k_out, k_w = p.k_flank(INNER), p.k_flank(OUTER), p.k_window
    c_in, c_out = p.flank_damping_nominal(INNER, k_in), p.flank_damping_nominal(OUTER, k_out)
    k_f = jnp.stack([k_in, k_in, k_out, k_out])
    return ContactConstants(
        k_flank=k_f,
        k_window=k_w,
        c_flank=jnp.stack([c_in, c_in, c_out, c_out]),
        c_window=p.window_damping_nominal(k_w),
        d_flank=(p.nominal_flank_load / k_f) ** (2 / 3),
        d_window=(p.nominal_ball_cage_load / k_w) ** (2 / 3),
    )


def potential(model, x: BallPositions):
    """Hertz energy of the 24 flank and 12 window contacts plus the regularising springs [J]."""
    p, k = model.params, model.contact_constants
    c_in, c_out, c_w, m = x
    v_flank = jnp.sum(one_sided_energy(k.k_flank, flank_penetrations(model, c_in, c_out)))
    v_window = jnp.sum(one_sided_energy(k.k_window, window_penetrations(model, c_w, m)))
    k_reg = p.contact.regularising_stiffness
    v_reg = 0.5 * k_reg * (
        jnp.sum(_circle_offset(model.inner, c_in) ** 2)
        + jnp.sum(_circle_offset(model.outer, c_out) ** 2)
        + jnp.sum((c_w @ m - model.errors.cage_flatness) ** 2)
    )
    return v_flank + v_window + v_reg


def _rates(model, x, v):
    """Penetrations and their rates, flanks (6, 4) and windows (6, 2)."""
    (df, dfd) = jax.jvp(lambda a, b: flank_penetrations(model, a, b), (x[0], x[1]), (v[0], v[1]))
    (dw, dwd) = jax.jvp(lambda a, b: window_penetrations(model, a, b), (x[2], x[3]), (v[2], v[3]))
    return df, dfd, dw, dwd


def _damping_coefficients(model, df, dw):
    """Hunt-Crossley coefficients c_nom max(delta, 0) / delta_nom (flanks, windows)."""
    k = model.contact_constants
    return (
        k.c_flank * jnp.maximum(df, 0.0) / k.d_flank,
        k.c_window * jnp.maximum(dw, 0.0) / k.d_window,
    )


def rayleigh(model, x, v):
    """1/2 sum c(delta) delta_dot^2 over the contacts, plus critical damping of the
    regularising springs (so that an unloaded ball does not ring) [W/2]."""
    p = model.params
    df, dfd, dw, dwd = _rates(model, x, v)
    c_f, c_w = _damping_coefficients(model, df, dw)
    c_reg = 2.0 * jnp.sqrt(p.contact.regularising_stiffness * p.ball_mass)
    e_in = jax.jvp(lambda a: _circle_offset(model.inner, a), (x[0],), (v[0],))[1]
    e_out = jax.jvp(lambda a: _circle_offset(model.outer, a), (x[1],), (v[1],))[1]
    s_dot = v[2] @ x[3] + x[2] @ v[3]
    return 0.5 * (
        jnp.sum(c_f * dfd**2)
        + jnp.sum(c_w * dwd**2)
        + c_reg * (jnp.sum(e_in**2) + jnp.sum(e_out**2) + jnp.sum(s_dot**2))
    )


def contact_forces(model, x, v, inertial=True):
    """Normal forces (6, 4) on the flanks and (6, 2) on the window faces [N] (elastic +
    damper if ``inertial``, i.e. in a dynamic state; elastic only for pure statics)."""
    k = model.contact_constants
    df, dfd, dw, dwd = _rates(model, x, v)
    f_f = one_sided_force(k.k_flank, df)
    f_w = one_sided_force(k.k_window, dw)
    if inertial:
        c_f, c_w = _damping_coefficients(model, df, dw)
        f_f, f_w = f_f + c_f * dfd, f_w + c_w * dwd
    return f_f, f_w


# ----------------------------------------------------------------------------- dynamics
def kinetic_energy(model, q, qd, t):
    p = model.params
    _, (_, _, v_w, m_dot) = velocities(model, q, qd, t)
    omega_o = p.omega_in + qd[0]
    return (
        0.5 * p.ball_mass * jnp.sum(v_w**2)
        + 0.5 * p.outer_inertia * omega_o**2
        + 0.5 * p.cage_diametral_inertia * jnp.sum(m_dot**2)
    )


def accelerations(model, q, qd, gen):
    """q_ddot from the generalised forces ``gen`` (springs, dampers and -T included)."""
    p = model.params
    omega = p.omega_in
    r = p.groove_radius
    qb = q[BALLS].reshape(N_BALLS, 3)
    qbd = qd[BALLS].reshape(N_BALLS, 3)
    zx = lambda w: jnp.stack([-w[:, 1], w[:, 0], jnp.zeros_like(w[:, 0])], -1)  # noqa: E731
    f = gen[BALLS].reshape(N_BALLS, 3) / (p.ball_mass * r**2)
    qbdd = f - 2.0 * omega * zx(qbd) - omega**2 * zx(zx(qb))
    tdd = gen[0] / p.outer_inertia
    cdd = cage_accelerations(model, q, qd, gen, solve=solve2)  # no LAPACK in its programs
    return jnp.concatenate([tdd[None], cdd, qbdd.reshape(-1)])


def ring_loads(model, x, f, t, q):
    """Loads of the balls on the inner and outer rings (6, 3) each, in G, with their lever
    arms (the ball centres: every contact force is normal to the ball, through its centre)."""
    p = model.params
    r_in = rot_z(p.omega_in * t)
    r_out = rot_y(model.beta) @ rot_z(p.omega_in * t + q[0])
    load_in = -(f[0] @ r_in.T)  # f[0]: force of the inner ring on the ball, inner frame
    load_out = -(f[1] @ r_out.T)
    return load_in, load_out, x[2]


def observe(model, q, qd, t, inertial: bool) -> Observables:
    """Every contact force acts through a ball centre, and the balls are free bodies, so the
    rings feel the contact forces alone."""
    x, v = velocities(model, q, qd, t)
    f = cartesian_forces(model, q, t, x, v) if inertial else potential_forces(model, x)
    load_in, load_out, c_w = ring_loads(model, x, f, t, q)
    m = x[3]
    flank, _ = contact_forces(model, x, v, inertial)
    loads = RingLoads(arm_in=c_w, arm_out=c_w, load_in=load_in, load_out=load_out,
                      cage_normal=m,
                      cage_force=f[2] @ m,  # of the cage on each ball along m (windows only)
                      groove_force=jnp.sqrt(jnp.sum(f[0] ** 2, axis=-1)),  # of the inner ring
                      flank_force=flank)
    return assemble(model, q, qd, t, inertial, x, v, loads)


_RANGES = {  # name -> (lower, upper, unit, SI-to-display factor, allowed)
    "radial_clearance": (0.0, 1e-3, "mm", 1e3, "[0, 1) mm"),
    "window_clearance": (0.0, 1e-3, "mm", 1e3, "[0, 1) mm"),
    "conformity": (1.0, 1.5, "", 1.0, "(1, 1.5)"),
    "regularising_stiffness": (0.0, 1e8, "N/m", 1.0, "(0, 1e8) N/m"),
}


class ClearanceContact(AbstractContactModel):
    """One-sided flank and window contacts with clearance (beyond the paper; module docstring).

    Each ball is one rigid body (its centre free in 3D, no half-balls).  Each groove has a
    gothic-arch cross-section: two flanks, circular arcs of radius ``conformity * R_ball``,
    that touch a ball centred on the medial circle at the pressure angle alpha; each flank is
    a one-sided Hertz contact on its actual penetration, with the stiffness of elliptic Hertz
    theory for its local curvatures (``JointParams.flank_contact``).  Each cage window has
    two plane faces, one-sided (``JointParams.window_contact``).

    radial_clearance: total radial play of a ball between the inner and outer tracks [m]
        (a per-flank gap of radial_clearance cos(alpha) / 2).  Default 20 um: the order of the
        radial play of automotive ball joints; Valentini gives none.
    window_clearance: total axial play of a ball between the two faces of its window [m].
        Default 10 um (windows are ground to a small play or a light press fit; no value in
        the paper).
    conformity: flank radius over ball radius.  Default 1.04: ball bearings use 1.03-1.06
        (groove curvature ratio f = 0.515-0.53, Harris & Kotzalas, Rolling Bearing Analysis);
        the joint's own value is not published in the paper.
    regularising_stiffness: a linear spring [N/m] from each ball centre to each of its two
        medial circles and to its window's mid-plane (forces between ball and ring or cage, so
        global statics stay exact), critically damped.  It only matters where a ball (or the
        cage) would otherwise float freely in its play (singular statics): 1e3 N/m is 1e-5 of
        a loaded flank's stiffness (~1e8 N/m) and gives at most 0.3 N for a ball 0.3 mm off
        its circles.
    """

    radial_clearance: float = 20e-6
    window_clearance: float = 10e-6
    conformity: float = 1.04
    regularising_stiffness: float = 1e3
    name = "clearance"
    # soft across the contact normals (NEWTON_ATOL); seated balls need a looser trust region
    # and 4x its steps (40-70 at 15 deg, against 10-25 for the springs); lift-off between two
    # angles can throw plain Newton off: the per-joint engine runs the trust region from each
    # predictor (2-5 steps more), the batched one from the nominal root, capping its steps; a
    # ball loose in its play leaves more than one equilibrium at an angle: each chain's start
    # is checked against the chain before it (``qs_sweep``)
    hints = SolverHints(newton_atol=NEWTON_ATOL, trust_region_atol=1e-2, trust_region_steps=4,
                        continuation_trust_region=True, nominal_start=True,
                        max_newton_step=MAX_NEWTON_STEP, check_chain_starts=True)

    def __check_init__(self):
        for name, (lo, hi, unit, fac, allowed) in _RANGES.items():
            v = concrete(getattr(self, name))
            if v is None:
                continue
            ok_lo = v >= lo if allowed.startswith("[") else v > lo
            if not (math.isfinite(v) and ok_lo and v < hi):
                raise ValueError(
                    f"ClearanceContact.{name} = {v * fac:.6g}{(' ' + unit) if unit else ''} "
                    f"is out of range; allowed {allowed}"
                )

    def n_coordinates(self) -> int:
        return NQ

    def constants(self, params) -> ContactConstants:
        return contact_constants(params)

    def positions(self, model, q, t):
        return positions(model, q, t)

    def kinematic_reference(self, model, theta):
        return kinematic_reference(model, theta)

    def residual_weights(self, params):
        return residual_weights(params)

    def nominal_twist_guess(self, params, scale):
        return jnp.zeros(NQ).at[TWIST].set(nominal_twist(params) / scale)

    def start_guess(self, model, theta, scale):
        # each ball also seated by its actual grooves (``seat_guess``)
        guess = self.nominal_twist_guess(model.params, scale)
        qk, _, _ = kinematic_reference(model, theta)
        q = seat_guess(model, theta, scale * guess[TWIST])
        return (q - qk) / scale

    def potential(self, model, x):
        return potential(model, x)

    def elastic_forces(self, model, q, t, x, dq=None, qk=None):
        return potential_forces(model, x)

    def rayleigh(self, model, x, v):
        return rayleigh(model, x, v)

    def kinetic_energy(self, model, q, qd, t):
        return kinetic_energy(model, q, qd, t)

    def accelerations(self, model, q, qd, t, gen):
        return accelerations(model, q, qd, gen)

    def input_torque(self, model, q, qd, qdd, t, x, f):
        # f[0]: force of the inner ring on each ball (inner-ring frame), through its centre
        return jnp.sum(x[0][:, 0] * f[0][:, 1] - x[0][:, 1] * f[0][:, 0])

    def observe(self, model, q, qd, t, inertial: bool) -> Observables:
        return observe(model, q, qd, t, inertial)

    def groove_contact_forces(self, obs):
        return np.asarray(obs.flank_force)

    def nominal_groove_load(self, params):
        return params.nominal_flank_load

    def peak_pressures(self, params, obs, sl=slice(None)) -> dict[str, np.ndarray]:
        """Largest Hertz pressure p_0 = c_p F^(1/3) of each ball at each kind of its contacts,
        over the samples ``sl`` of the observables ``obs`` [Pa]: ``inner_flank``,
        ``outer_flank`` and ``cage_window``, (6,) each (the normal forces include the
        dampers' in a dynamic run; a force below zero, a damper pulling at an opening
        contact, carries no pressure)."""
        flank = np.maximum(np.asarray(obs.flank_force)[sl], 0.0)  # (n, 6, 4)
        window = np.abs(np.asarray(obs.ball_cage_force)[sl])  # one face at a time: play >= 0
        coeff = {
            "inner_flank": float(params.flank_contact(INNER).pressure_coefficient),
            "outer_flank": float(params.flank_contact(OUTER).pressure_coefficient),
            "cage_window": float(params.window_contact.pressure_coefficient),
        }
        force = {
            "inner_flank": flank[..., :2].max(axis=(0, 2)),
            "outer_flank": flank[..., 2:].max(axis=(0, 2)),
            "cage_window": window.max(axis=0),
        }
        return {k: coeff[k] * np.cbrt(force[k]) for k in coeff}

    def groove_radius_limit(self) -> float:
        # a shallower groove (inner +e, outer -e) closes both lines of action by e cos(alpha)
        # against their play radial_clearance cos(alpha): past it a preload (docs/guides/
        # clearance.md, "The play sets the groove radius tolerance"); deeper, the ball is loose
        return self.radial_clearance

    def describe(self) -> dict:
        return {"radial_clearance_mm": float(self.radial_clearance) / MM,
                "window_clearance_mm": float(self.window_clearance) / MM,
                "conformity": float(self.conformity),
                "regularising_stiffness_N_per_m": float(self.regularising_stiffness)}
