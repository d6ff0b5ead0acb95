"""The paper's quasi-static residual and its Jacobian one ball at a time (issue 18).

Ball j's two springs and two dampers act on five coordinates only: the shared twist and cage
tilt (q[0:3]) and its own u_in_j, u_out_j.  So its share of the generalised forces, and of the
inertial terms that depend on its coordinates, is a function of five numbers, and its
derivatives are a 5 x 5 block that five forward tangents give (``jax.jacfwd``, vmapped over
the six balls).  ``quasistatic.residual`` differentiated whole (``jax.jacfwd`` over all 15
coordinates) carries 15 tangents through every ball instead: about six times the work.

The accelerations couple the balls through the outer ring's arrowhead mass matrix A(q)
(``paper._outer_arrowhead``), but A q_dd = F(q) (F the generalised forces less the velocity
terms) gives, at the current iterate, exactly

    d q_dd / dq = A^-1 (dF/dq - (dA/dq) q_dd),

whose bracket (the force form) is ball-structured: F's and A's entries that depend on ball
j's coordinates are ball j's.  The blocks are assembled into that 15 x 15 matrix and A^-1 is
applied to its columns in closed form: the same G_z as ``jax.jacfwd`` of the residual, to
round-off (``tests/test_quasistatic.py``), so Newton's iteration is unchanged.

The residual itself comes from the same per-ball evaluation (the primal of those tangents).
What does not depend on the state (the sines and cosines of the angle, the articulation and
the grooves' inclinations, the rigid kinematics' ball positions) is computed once per solve
(``angle_data``); each ball's positions, velocities and generalised forces are written out.
Everything here mirrors ``paper.PaperContact`` (positions, ``accurate_deflections``,
``spring_forces``, ``rayleigh``, ``accelerations``) for one ball, in the quasi-static state of
``state.equilibrium_residual``: the coordinates at the rigid kinematics plus a deviation dq,
moving at the rigid kinematics' velocity (so the dampers see the deflection rates of that
motion, and the cage tilt rate is zero).  The pure statics (``inertial=False``) are the
springs' generalised forces and the torque alone, as ``kinematics.static_forces``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ..geometry import E_Z, grooves, pitch_frames
from ..hertz import RATE_EPS, hertz_energy_scalar, hertz_energy_vec, length_rate
from ..kinematics import CAGE, TWIST, solve2

# the paper's coordinates of the half-balls (``paper``'s layout: q[3:9] inner, q[9:15] outer)
U_IN = slice(3, 9)
U_OUT = slice(9, 15)


def _rz(cs, v):
    """R_z v for cs = (cos a, sin a), written out (no 3 x 3 product: XLA runs these per-ball
    vectors faster as elementwise arithmetic; the same numbers to round-off)."""
    c, s = cs
    return jnp.stack([c * v[0] - s * v[1], s * v[0] + c * v[1], v[2]])


def _ry(cs, v):
    c, s = cs
    return jnp.stack([c * v[0] + s * v[2], v[1], c * v[2] - s * v[0]])


def _ez_cross(v):
    """e_z x v written out."""
    return jnp.stack([-v[1], v[0], 0.0 * v[0]])


def _half(a):
    """(sin a, cos a, cos a - 1) from the half angle (one sine and cosine, no cancellation)."""
    sh, ch = jnp.sin(0.5 * a), jnp.cos(0.5 * a)
    return 2.0 * sh * ch, 1.0 - 2.0 * sh * sh, -2.0 * sh * sh, sh, ch


def _cage(beta_half, t0, t1):
    """Cage normal m = R_y(beta/2) R_y(t1) R_x(t0) e_z (``geometry.cage_normal``), its two
    tilt derivatives, and m - m(0) in differences (``paper.accurate_deflections``)."""
    s0, c0, cm0 = _half(t0)[:3]
    s1, c1, cm1 = _half(t1)[:3]
    m = _ry(beta_half, jnp.stack([s1 * c0, -s0, c1 * c0]))
    m_t0 = _ry(beta_half, jnp.stack([-s1 * s0, -c0, -c1 * s0]))
    m_t1 = _ry(beta_half, jnp.stack([c1 * c0, 0.0 * c0, -s1 * c0]))
    dm = _ry(beta_half, jnp.stack([s1 * c0, -s0, cm1 * c0 + cm0]))
    return m, m_t0, m_t1, dm


def angle_data(model, theta, kin):
    """What ``value_and_jacobian`` needs at one angle that does not depend on z, computed
    once per solve (the sines and cosines of the angle, the articulation, the grooves'
    inclinations and the rigid kinematics' ball positions: in each Newton pass they were
    most of its transcendental work): per-lane scalars and per-ball arrays (leading axis 6)."""
    p, e = model.params, model.errors
    qk, dqk, _ = kin
    e_r, e_t = pitch_frames()
    e_tr = jnp.cross(e_t, e_r)
    e_zr = jnp.cross(jnp.broadcast_to(E_Z, e_r.shape), e_r)
    rz_theta = (jnp.cos(theta), jnp.sin(theta))

    def ring(incl0, d_incl, radius, uk):
        # geometry.medial_point_offset's constants: b of the circle, b - b0, sin(u_k)
        half = jnp.sin(0.5 * d_incl)
        g = incl0 + d_incl
        db = ((-2.0 * jnp.sin(incl0 + 0.5 * d_incl) * half)[:, None] * e_tr
              + (2.0 * jnp.cos(incl0 + 0.5 * d_incl) * half)[:, None] * e_zr)
        b = jnp.cos(g)[:, None] * e_tr + jnp.sin(g)[:, None] * e_zr
        return dict(b=b, db=db, r=radius, cuk=jnp.cos(uk), suk=jnp.sin(uk))

    inner = ring(p.groove_inclination, e.inner_groove_inclination, model.inner.radius,
                 qk[U_IN])
    outer = ring(-p.groove_inclination, e.outer_groove_inclination, model.outer.radius,
                 qk[U_OUT])
    nominal = grooves(p.groove_radius + jnp.zeros(6), p.groove_inclination + jnp.zeros(6))
    c_k = jax.vmap(_rz, in_axes=(None, 0))(rz_theta, nominal.point(qk[U_IN]))
    balls = dict(
        e_r=e_r, c_k=c_k, h=e.cage_flatness,
        d_r_in=e.inner_groove_radius, d_r_out=e.outer_groove_radius,
        **{f"{k}_in": v for k, v in inner.items()}, **{f"{k}_out": v for k, v in outer.items()},
        # q_dot = omega dq_kin / dtheta: the balls' rigid-kinematics rates (the twist's and
        # the cage tilt's are zero)
        ud_in=p.omega_in * dqk[U_IN], ud_out=p.omega_in * dqk[U_OUT])
    lane = dict(rz=rz_theta, ry=(jnp.cos(model.beta), jnp.sin(model.beta)),
                ry_half=(jnp.cos(0.5 * model.beta), jnp.sin(0.5 * model.beta)))
    return kin, balls, lane


def _ball_terms(y, b, lane, model, inertial):
    """Ball j's share at the deviation y = (twist, tilt_0, tilt_1, du_in_j, du_out_j) from
    the rigid kinematics (rad): (generalised forces of its springs and dampers on those five
    coordinates; its inertial terms b_in, b_u, b_t and arrowhead entries m_tt_j, m_tu_j).

    The positions (``paper.PaperContact.positions``): x_in = R_z(theta) P_in(u_in), x_out =
    R_y(beta) R_z(theta + phi) P_out(u_out), m the cage normal; their derivatives in the five
    coordinates and the velocities written out (kinematics' ``velocities`` and
    ``generalized_forces`` for this ball); the deflections as ``paper.accurate_deflections``
    (sums of small offsets, ``geometry.medial_point_offset``), every angle u_k + du by the
    addition theorems from the half angle du / 2."""
    p = model.params
    omega = p.omega_in
    rz_t, ry_b = lane["rz"], lane["ry"]

    def ring(side, du):
        # the circle's point and tangent at u_k + du, and its offset from the nominal circle
        # at u_k (geometry.medial_point_offset)
        s_du, c_du, _, sh, ch = _half(du)
        cuk, suk = b[f"cuk_{side}"], b[f"suk_{side}"]
        cu, su = cuk * c_du - suk * s_du, suk * c_du + cuk * s_du
        cmid, smid = cuk * ch - suk * sh, suk * ch + cuk * sh
        e_r, bv, r = b["e_r"], b[f"b_{side}"], b[f"r_{side}"]
        unit = cu * e_r + su * bv
        d_unit = -2.0 * smid * sh * e_r + 2.0 * cmid * sh * bv + suk * b[f"db_{side}"]
        offset = b[f"d_r_{side}"] * unit + p.groove_radius * d_unit
        return r * unit, r * (-su * e_r + cu * bv), offset

    p_in, t_in, off_in = ring("in", y[3])
    p_out, t_out, off_out = ring("out", y[4])
    s1, _, c1 = _half(y[0])[:3]  # sin phi, cos phi - 1
    rz_tp = (rz_t[0] + (rz_t[0] * c1 - rz_t[1] * s1), rz_t[1] + (rz_t[1] * c1 + rz_t[0] * s1))
    x_in, x_in_u = _rz(rz_t, p_in), _rz(rz_t, t_in)
    w = _rz(rz_tp, p_out)
    x_out = _ry(ry_b, w)
    x_out_phi = _ry(ry_b, _ez_cross(w))
    x_out_u = _ry(ry_b, _rz(rz_tp, t_out))
    m, m_t0, m_t1, dm = _cage(lane["ry_half"], y[1], y[2])
    twist_off = jnp.stack([c1 * p_out[0] - s1 * p_out[1], s1 * p_out[0] + c1 * p_out[1],
                           0.0 * c1])  # (R_z(phi) - I) P_out
    dx_in = _rz(rz_t, off_in)
    d = _ry(ry_b, _rz(rz_t, twist_off + off_out)) - dx_in
    s = b["c_k"] @ dm + dx_in @ m - b["h"]
    g_d = jax.grad(lambda d_: hertz_energy_vec(p.k_ball_ball, d_))(d)
    g_s = jax.grad(lambda s_: hertz_energy_scalar(p.k_ball_cage, s_))(s)
    f_in, f_out, f_m = g_d - g_s * m, -g_d, -(g_s * x_in)  # paper.spring_forces
    if inertial:
        # dampers at the rigid kinematics' velocity (paper.rayleigh's gradient in the
        # velocities): v = omega e_z x x + (dx/du) u_dot, the cage tilt at rest (m_dot = 0)
        v_in = omega * _ez_cross(x_in) + x_in_u * b["ud_in"]
        v_out = omega * x_out_phi + x_out_u * b["ud_out"]
        sep = x_out - x_in
        norm = jnp.sqrt(jnp.sum(sep * sep) + RATE_EPS**2)
        rate_bb = length_rate(sep, v_out - v_in)
        rate_bc = v_in @ m
        push = p.damping_ball_groove * rate_bb / norm * sep
        bc = p.damping_ball_cage * rate_bc
        f_in, f_out, f_m = f_in + push - bc * m, f_out - push, f_m - bc * x_in
    gen = jnp.stack([f_out @ x_out_phi, f_m @ m_t0, f_m @ m_t1, f_in @ x_in_u, f_out @ x_out_u])
    if not inertial:
        return gen, jnp.zeros(5)
    # inertial terms (paper.accelerations, paper._outer_arrowhead) of this ball
    mh = p.half_ball_mass
    zxp_x, zxp_y = -p_out[1], p_out[0]
    big_omega = omega  # + q_dot[TWIST] = 0
    inertia = jnp.stack([
        mh * omega**2 * t_in[2] * p_in[2],  # b_in
        mh * big_omega**2 * t_out[2] * p_out[2],  # b_u
        2.0 * mh * big_omega * b["ud_out"] * (p_out[0] * t_out[0] + p_out[1] * t_out[1]),  # b_t
        mh * (zxp_x**2 + zxp_y**2),  # the ball's part of m_tt
        mh * (zxp_x * t_out[0] + zxp_y * t_out[1]),  # m_tu
    ])
    return gen, inertia


def _cage_mass(model, ry_half, tilt):
    """The cage tilt's mass matrix I_d J^T J, J = dm/d tilt (``kinematics.cage_mass_bias``;
    its velocity term vanishes with the tilt at rest)."""
    _, m_t0, m_t1, _ = _cage(ry_half, tilt[0], tilt[1])
    jac = jnp.stack([m_t0, m_t1], axis=1)
    return model.params.cage_diametral_inertia * jac.T @ jac


def _scatter(blocks):
    """(6, 5, ...) per-ball rows over (shared 3, u_in_j, u_out_j) -> the shared sum (3, ...)
    and the own rows u_in (6, ...), u_out (6, ...)."""
    return jnp.sum(blocks[:, :3], axis=0), blocks[:, 3], blocks[:, 4]


def value_and_jacobian(z, theta, model, data, scale, inertial=True):
    """G(z) and G_z (15, 15) of ``quasistatic.residual`` for the paper's contact model at a
    fixed angle, from per-ball derivatives: z the deviation in units of ``scale``, ``data``
    the angle's constants (``angle_data``)."""
    p = model.params
    omega = p.omega_in
    (qk, _, ddqk), b, lane = data
    dq = scale * z
    y = jnp.concatenate([jnp.broadcast_to(dq[:3], (6, 3)), dq[U_IN, None], dq[U_OUT, None]],
                        axis=1)

    def terms(yy, bb):
        out = _ball_terms(yy, bb, lane, model, inertial)
        return out, out

    jac, (gen_b, inert) = jax.vmap(jax.jacfwd(terms, has_aux=True), in_axes=(0, 0))(y, b)
    d_gen, d_inert = jac  # (6, 5, 5): rows (outputs) x columns (the ball's five coordinates)
    g_shared, g_in, g_out = _scatter(gen_b)
    gen = jnp.concatenate([g_shared, g_in, g_out]).at[TWIST].add(-p.torque)
    # the 15 x 15 force-form Jacobian dF/dq - (dA/dq) q_dd, from the blocks
    if inertial:
        mh = p.half_ball_mass
        b_in, b_u, b_t, m_tt_b, m_tu = inert.T
        m_in, m_uu = mh * model.inner.radius**2, mh * model.outer.radius**2
        udd_in = (g_in - b_in) / m_in
        m_tt = p.outer_inertia + jnp.sum(m_tt_b)
        f_t = gen[TWIST] - jnp.sum(b_t)
        f_u = g_out - b_u
        tdd = (f_t - jnp.sum(m_tu * f_u / m_uu)) / (m_tt - jnp.sum(m_tu**2 / m_uu))
        udd_out = (f_u - m_tu * tdd) / m_uu
        m_c = _cage_mass(model, lane["ry_half"], qk[CAGE] + dq[CAGE])
        cdd = solve2(m_c, gen[CAGE])
        qdd = jnp.concatenate([tdd[None], cdd, udd_in, udd_out])
        # the velocity terms and the mass matrix times q_dd, differentiated: b_in and b_u on
        # the ball's own rows, b_t, m_tt and m_tu on the twist row, m_tu on the u_out row
        d_own_in = d_gen[:, 3] - d_inert[:, 0]
        d_own_out = d_gen[:, 4] - d_inert[:, 1] - tdd * d_inert[:, 4]
        d_twist = (d_gen[:, 0] - d_inert[:, 2] - tdd * d_inert[:, 3]
                   - udd_out[:, None] * d_inert[:, 4])
        d_cage = d_gen[:, 1:3]
        cage_m = jax.jacfwd(lambda c: _cage_mass(model, lane["ry_half"], c) @ cdd)(
            qk[CAGE] + dq[CAGE])
    else:
        d_own_in, d_own_out, d_twist, d_cage = d_gen[:, 3], d_gen[:, 4], d_gen[:, 0], d_gen[:, 1:3]
        cage_m = jnp.zeros((2, 2))
    rows = jnp.concatenate([d_twist[:, None], d_cage, d_own_in[:, None], d_own_out[:, None]],
                           axis=1)  # (6, 5, 5)
    # the blocks in place (concatenations, not scatters: cheaper for XLA)
    sh = jnp.sum(rows[:, :3, :3], axis=0) - jnp.pad(cage_m, ((1, 0), (1, 0)))
    eye = jnp.eye(6)
    h = jnp.concatenate([
        jnp.concatenate([sh, rows[:, :3, 3].T, rows[:, :3, 4].T], axis=1),
        jnp.concatenate([rows[:, 3, :3], eye * rows[:, 3, 3], eye * rows[:, 3, 4]], axis=1),
        jnp.concatenate([rows[:, 4, :3], eye * rows[:, 4, 3], eye * rows[:, 4, 4]], axis=1),
    ], axis=0)
    if not inertial:
        return gen, h * scale
    weights = p.contact.residual_weights(p)
    force = weights * omega**2 * scale
    g = (qdd / omega**2 - ddqk) / scale * force
    # A^-1 column by column, in closed form (paper.accelerations)
    h_t, h_c, h_in, h_out = h[0], h[1:3], h[U_IN], h[U_OUT]
    a_tdd = ((h_t - jnp.sum((m_tu / m_uu)[:, None] * h_out, axis=0))
             / (m_tt - jnp.sum(m_tu**2 / m_uu)))
    a_out = (h_out - m_tu[:, None] * a_tdd) / m_uu[:, None]
    a = jnp.concatenate([a_tdd[None], solve2(m_c, h_c),
                         h_in / m_in[:, None], a_out])
    return g, weights[:, None] * a * scale
