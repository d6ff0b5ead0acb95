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

from ..geometry import grooves, medial_point_offset, pitch_frames
from ..hertz import hertz_energy_scalar, hertz_energy_vec, length_rate
from ..kinematics import CAGE, TWIST, cage_mass_bias

# the paper's coordinates of the half-balls (``paper``'s layout: q[3:9] inner, q[9:15] outer)
U_IN = slice(3, 9)
U_OUT = slice(9, 15)

BALL = (TWIST, CAGE.start, CAGE.start + 1)  # the shared coordinates every ball acts on


def _rot_z(a, v):
    """R_z(a) v written out (no 3 x 3 product: XLA runs these per-ball vectors faster as
    elementwise arithmetic; the same numbers to round-off)."""
    c, s = jnp.cos(a), jnp.sin(a)
    return jnp.stack([c * v[0] - s * v[1], s * v[0] + c * v[1], v[2]])


def _rot_y(a, v):
    c, s = jnp.cos(a), jnp.sin(a)
    return jnp.stack([c * v[0] + s * v[2], v[1], c * v[2] - s * v[0]])


def _cage_normal(beta, tilt):
    """``geometry.cage_normal`` written out: R_y(beta/2) R_y(t1) R_x(t0) e_z."""
    t0, t1 = tilt[0], tilt[1]
    return _rot_y(0.5 * beta, jnp.stack([jnp.sin(t1) * jnp.cos(t0), -jnp.sin(t0),
                                         jnp.cos(t1) * jnp.cos(t0)]))


def _ball_data(model, qk, dqk):
    """Per-ball constants at one angle, arrays over the six balls (leading axis)."""
    p, e = model.params, model.errors
    e_r, e_t = pitch_frames()
    nominal = grooves(p.groove_radius + jnp.zeros(6), p.groove_inclination + jnp.zeros(6))
    return dict(
        e_r=e_r, e_t=e_t, b_in=model.inner.b, b_out=model.outer.b, b_nom=nominal.b,
        r_in=model.inner.radius, r_out=model.outer.radius,
        d_r_in=e.inner_groove_radius, d_g_in=e.inner_groove_inclination,
        d_r_out=e.outer_groove_radius, d_g_out=e.outer_groove_inclination,
        h=e.cage_flatness, uk_in=qk[U_IN], uk_out=qk[U_OUT],
        # q_dot = omega dq_kin / dtheta: the balls' rigid-kinematics rates (the twist's and
        # the cage tilt's are zero)
        ud_in=p.omega_in * dqk[U_IN], ud_out=p.omega_in * dqk[U_OUT])


def _ball_terms(y, b, model, theta, inertial):
    """Ball j's share at the deviation y = (twist, tilt_0, tilt_1, du_in_j, du_out_j) from
    the rigid kinematics (rad): (generalised forces of its springs and dampers on those five
    coordinates; its inertial terms b_in, b_u, b_t and arrowhead entries m_tt_j, m_tu_j)."""
    p = model.params
    omega, beta = p.omega_in, model.beta
    t = theta / omega
    q5 = y + jnp.stack([0.0, 0.0, 0.0, b["uk_in"], b["uk_out"]])

    def point(radius, bvec, u):
        return radius * (jnp.cos(u) * b["e_r"] + jnp.sin(u) * bvec)

    def tangent(radius, bvec, u):
        return radius * (-jnp.sin(u) * b["e_r"] + jnp.cos(u) * bvec)

    def positions(q, t_):
        th = omega * t_
        x_in = _rot_z(th, point(b["r_in"], b["b_in"], q[3]))
        x_out = _rot_y(beta, _rot_z(th + q[0], point(b["r_out"], b["b_out"], q[4])))
        return x_in, x_out, _cage_normal(beta, q[1:3])

    qd5 = jnp.stack([0.0, 0.0, 0.0, b["ud_in"], b["ud_out"]])
    (x, pull) = jax.vjp(lambda q: positions(q, t), q5)
    x_in, _, m = x
    # accurate deflections (paper.accurate_deflections for this ball): sums of small offsets
    frames = (b["e_r"], b["e_t"])
    off_in = medial_point_offset(p.groove_radius, p.groove_inclination, b["d_r_in"], b["d_g_in"],
                           b["uk_in"], y[3], frames)
    off_out = medial_point_offset(p.groove_radius, -p.groove_inclination, b["d_r_out"],
                            b["d_g_out"], b["uk_out"], y[4], frames)
    pt_out = point(b["r_out"], b["b_out"], q5[4])
    c1, s1 = -2.0 * jnp.sin(0.5 * y[0]) ** 2, jnp.sin(y[0])  # R_z(phi) - I
    twist_off = jnp.stack([c1 * pt_out[0] - s1 * pt_out[1], s1 * pt_out[0] + c1 * pt_out[1],
                           0.0])
    dx_in = _rot_z(theta, off_in)
    d = _rot_y(beta, _rot_z(theta, twist_off + off_out)) - dx_in
    t0_, t1_ = y[1], y[2]
    cm1 = lambda a: -2.0 * jnp.sin(0.5 * a) ** 2  # noqa: E731  cos a - 1
    dm = _rot_y(0.5 * beta, jnp.stack([jnp.sin(t1_) * jnp.cos(t0_), -jnp.sin(t0_),
                                       cm1(t1_) * jnp.cos(t0_) + cm1(t0_)]))
    c_k = _rot_z(theta, p.groove_radius * (jnp.cos(b["uk_in"]) * b["e_r"]
                                          + jnp.sin(b["uk_in"]) * b["b_nom"]))
    s = c_k @ dm + dx_in @ m - b["h"]
    g_d = jax.grad(lambda d_: hertz_energy_vec(p.k_ball_ball, d_))(d)
    g_s = jax.grad(lambda s_: hertz_energy_scalar(p.k_ball_cage, s_))(s)
    f = (g_d - g_s * m, -g_d, -(g_s * x_in))  # paper.spring_forces
    if not inertial:
        gen = pull(f)[0]
        return gen, jnp.zeros(5)
    # dampers at the rigid kinematics' velocity (paper.rayleigh, kinematics.cartesian_forces)
    _, v = jax.jvp(positions, (q5, t), (qd5, jnp.ones_like(t)))

    def rayleigh(v_):
        rate_bb = length_rate(x[1] - x[0], v_[1] - v_[0])
        rate_bc = v_[0] @ m + x[0] @ v_[2]
        return 0.5 * p.damping_ball_groove * rate_bb**2 + 0.5 * p.damping_ball_cage * rate_bc**2

    f_damp = jax.grad(rayleigh)(v)
    gen = pull(jax.tree.map(lambda a, c: a - c, f, f_damp))[0]
    # inertial terms (paper.accelerations, paper._outer_arrowhead) of this ball
    mh = p.half_ball_mass
    p_in, t_in = point(b["r_in"], b["b_in"], q5[3]), tangent(b["r_in"], b["b_in"], q5[3])
    p_out, t_out = pt_out, tangent(b["r_out"], b["b_out"], q5[4])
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


def _scatter(blocks):
    """(6, 5, ...) per-ball rows over (shared 3, u_in_j, u_out_j) -> the shared sum (3, ...)
    and the own rows u_in (6, ...), u_out (6, ...)."""
    return jnp.sum(blocks[:, :3], axis=0), blocks[:, 3], blocks[:, 4]


def value_and_jacobian(z, theta, model, kin, scale, inertial=True):
    """G(z) and G_z (15, 15) of ``quasistatic.residual`` for the paper's contact model at a
    fixed angle, from per-ball derivatives: z the deviation in units of ``scale``, ``kin``
    the kinematic reference at theta (``state.kinematic_reference``)."""
    p = model.params
    omega = p.omega_in
    qk, dqk, ddqk = kin
    dq = scale * z
    b = _ball_data(model, qk, dqk)
    y = jnp.concatenate([jnp.broadcast_to(dq[:3], (6, 3)), dq[U_IN, None], dq[U_OUT, None]],
                        axis=1)

    def terms(yy, bb):
        out = _ball_terms(yy, bb, model, theta, inertial)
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
        m_c, b_c = cage_mass_bias(model, qk[CAGE] + dq[CAGE], jnp.zeros(2))
        cdd = jnp.linalg.solve(m_c, gen[CAGE] - b_c)
        qdd = jnp.concatenate([tdd[None], cdd, udd_in, udd_out])
        # the velocity terms and the mass matrix times q_dd, differentiated: b_in and b_u on
        # the ball's own rows, b_t, m_tt and m_tu on the twist row, m_tu on the u_out row
        d_own_in = d_gen[:, 3] - d_inert[:, 0]
        d_own_out = d_gen[:, 4] - d_inert[:, 1] - tdd * d_inert[:, 4]
        d_twist = (d_gen[:, 0] - d_inert[:, 2] - tdd * d_inert[:, 3]
                   - udd_out[:, None] * d_inert[:, 4])
        d_cage = d_gen[:, 1:3]
        cage_m = jax.jacfwd(lambda c: cage_mass_bias(model, c, jnp.zeros(2))[0] @ cdd)(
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
    a = jnp.concatenate([a_tdd[None], jnp.linalg.solve(m_c, h_c),
                         h_in / m_in[:, None], a_out])
    return g, weights[:, None] * a * scale
