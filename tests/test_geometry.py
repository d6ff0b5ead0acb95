import jax.numpy as jnp
import numpy as np
import pytest

import rzeppa_jax as rz
from rzeppa_jax.dynamics import make_model, positions, potential
from rzeppa_jax.geometry import (
    bisector_normal,
    inner_grooves,
    kinematic_u,
    outer_grooves,
    rot_y,
    rot_z,
)

THETAS = np.linspace(0.0, 2 * np.pi, 37)


@pytest.mark.parametrize("beta_deg", [0.0, 5.0, 10.0, 15.0, 19.0])
def test_grooves_cross_on_bisector_plane(beta_deg):
    """Nominal inner and outer medial circles of every groove cross on the bisector plane."""
    p = rz.JointParams()
    e = rz.Errors()
    beta = beta_deg * rz.DEG
    gi, go = inner_grooves(p, e), outer_grooves(p, e)
    for th in THETAS:
        u_in, u_out = kinematic_u(p, beta, th)
        x_in = gi.point(u_in) @ rot_z(th).T
        x_out = go.point(u_out) @ (rot_y(beta) @ rot_z(th)).T  # theta_o = theta_i
        # 1e-12 m: round-off of a few operations on 45 mm coordinates is ~1e-17 m
        assert float(jnp.max(jnp.abs(x_in - x_out))) < 1e-12
        assert float(jnp.max(jnp.abs(x_in @ bisector_normal(beta)))) < 1e-12


@pytest.mark.parametrize("beta_deg", [5.0, 15.0, 19.0])
def test_theta_out_equals_theta_in(beta_deg):
    """With theta_o = theta_i the six crossings are coplanar (every spring at zero length,
    V = 0 exactly); a twist of 1 mrad breaks coplanarity, so theta_o = theta_i is the
    kinematic solution."""
    p = rz.JointParams()
    beta = beta_deg * rz.DEG
    model = make_model(p, rz.Errors(), beta)
    gi, go = model.inner, model.outer
    for th in THETAS[::6]:
        u_in, u_out = kinematic_u(p, beta, th)
        q = jnp.concatenate([jnp.zeros(3), u_in, u_out])
        v = potential(model, positions(model, q, th / p.omega_in))
        assert float(v) < 1e-30  # zero deflections -> zero energy (round-off ~1e-17 m)

        def crossings(twist):
            n_in = gi.normal @ rot_z(th).T
            n_out = go.normal @ (rot_y(beta) @ rot_z(th + twist)).T
            w = jnp.cross(n_in, n_out)
            w = w / jnp.linalg.norm(w, axis=-1, keepdims=True)
            return w * jnp.sign(jnp.sum(w * (gi.e_r @ rot_z(th).T), -1))[:, None]

        # smallest singular value of the 6 x 3 crossing directions: 0 iff coplanar with O
        s0 = np.linalg.svd(np.asarray(crossings(0.0)), compute_uv=False)[-1]
        s1 = np.linalg.svd(np.asarray(crossings(1e-3)), compute_uv=False)[-1]
        assert s0 < 1e-14  # round-off of unit vectors
        assert s1 > 1e-5  # a 1e-3 rad twist tilts crossings by ~1e-4: clearly not coplanar


def test_groove_errors_move_the_right_curve():
    """A +0.3 mm radius error grows that one circle; a +0.5 deg inclination error tilts that
    one plane by 0.5 deg (exact geometry)."""
    p = rz.JointParams()
    e = rz.paper_groove_radius()
    g = inner_grooves(p, e)
    pts = g.point(jnp.linspace(-0.3, 0.3, 6))
    r = np.linalg.norm(np.asarray(pts), axis=-1)
    np.testing.assert_allclose(r[0], 0.0453, rtol=0, atol=1e-15)
    np.testing.assert_allclose(r[1:], 0.045, rtol=0, atol=1e-15)
    e2 = rz.paper_groove_inclination()
    n0 = np.asarray(inner_grooves(p, e2).normal[0])
    n_nom = np.asarray(inner_grooves(p, rz.Errors()).normal[0])
    ang = np.degrees(np.arccos(np.clip(n0 @ n_nom, -1, 1)))
    np.testing.assert_allclose(ang, 0.5, atol=1e-9)
