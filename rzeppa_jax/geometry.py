"""Frames, groove curves (eq. 1) and the ideal kinematics: pure functions of params and errors."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .errors import N_BALLS, Errors
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # annotations only: geometry sits below params
    from .params import JointParams

# numpy, not jnp: a jnp constant at import would start the JAX backend (and fix its flags)
E_Z = np.array([0.0, 0.0, 1.0])


def rot_y(a):
    c, s = jnp.cos(a), jnp.sin(a)
    z, o = jnp.zeros_like(a), jnp.ones_like(a)
    return jnp.array([[c, z, s], [z, o, z], [-s, z, c]])


def rot_z(a):
    c, s = jnp.cos(a), jnp.sin(a)
    z, o = jnp.zeros_like(a), jnp.ones_like(a)
    return jnp.array([[c, -s, z], [s, c, z], [z, z, o]])


def pitch_frames():
    """Radial and tangential unit vectors of the six grooves, phi_j = j pi/3, each (6, 3)."""
    phi = jnp.arange(N_BALLS) * (jnp.pi / 3.0)
    e_r = jnp.stack([jnp.cos(phi), jnp.sin(phi), jnp.zeros(N_BALLS)], axis=-1)
    e_t = jnp.stack([-jnp.sin(phi), jnp.cos(phi), jnp.zeros(N_BALLS)], axis=-1)
    return e_r, e_t


class Grooves(eqx.Module):
    """Medial circles of the six grooves of one ring, in that ring's frame (eq. 1).

    P_j(u) = R_j (cos u e_r + sin u b_j), with b_j = n_j x e_r and the plane normal
    n_j = cos(gamma_j) e_t + sin(gamma_j) e_z; u = 0 is the ring's mid-plane.
    """

    radius: Float[Array, "6"]
    e_r: Float[Array, "6 3"]
    b: Float[Array, "6 3"]
    normal: Float[Array, "6 3"]

    def point(self, u):
        return self.radius[:, None] * (
            jnp.cos(u)[:, None] * self.e_r + jnp.sin(u)[:, None] * self.b
        )

    def tangent(self, u):
        """dP/du (|dP/du| = R_j: the curve is a circle)."""
        return self.radius[:, None] * (
            -jnp.sin(u)[:, None] * self.e_r + jnp.cos(u)[:, None] * self.b
        )


def medial_point_offset(radius0, incl0, d_radius, d_incl, u_k, du, frames=None):
    """P(u_k + du) - P0(u_k) for the six medial circles of one ring (ring frame), where P has
    radius radius0 + d_radius and inclination incl0 + d_incl and P0 is the nominal circle.
    Written in differences (half-angle sines), so its round-off is relative to the offset
    (micrometres), not to the point (centimetres).  ``frames``: (e_r, e_t) if not the six
    grooves' (``pitch_frames``); one ball's, with scalar angles, gives that ball's offset."""
    e_r, e_t = pitch_frames() if frames is None else frames
    e_tr = jnp.cross(e_t, e_r)
    e_zr = jnp.cross(jnp.broadcast_to(E_Z, e_r.shape), e_r)
    g = incl0 + d_incl
    half = jnp.sin(0.5 * d_incl)
    db = (-2.0 * jnp.sin(incl0 + 0.5 * d_incl) * half)[..., None] * e_tr + (
        2.0 * jnp.cos(incl0 + 0.5 * d_incl) * half)[..., None] * e_zr  # b - b0
    b = jnp.cos(g)[..., None] * e_tr + jnp.sin(g)[..., None] * e_zr
    u = u_k + du
    mid, sh = u_k + 0.5 * du, jnp.sin(0.5 * du)
    unit = jnp.cos(u)[..., None] * e_r + jnp.sin(u)[..., None] * b
    d_unit = ((-2.0 * jnp.sin(mid) * sh)[..., None] * e_r
              + (2.0 * jnp.cos(mid) * sh)[..., None] * b + jnp.sin(u_k)[..., None] * db)
    return d_radius[..., None] * unit + radius0 * d_unit


def grooves(radius, inclination) -> Grooves:
    e_r, e_t = pitch_frames()
    n = jnp.cos(inclination)[:, None] * e_t + jnp.sin(inclination)[:, None] * E_Z
    b = jnp.cross(n, e_r)
    return Grooves(radius=radius, e_r=e_r, b=b, normal=n)


def inner_grooves(params: JointParams, errors: Errors) -> Grooves:
    return grooves(
        params.groove_radius + errors.inner_groove_radius,
        params.groove_inclination + errors.inner_groove_inclination,
    )


def outer_grooves(params: JointParams, errors: Errors) -> Grooves:
    return grooves(
        params.groove_radius + errors.outer_groove_radius,
        -params.groove_inclination + errors.outer_groove_inclination,
    )


def outer_axis(beta):
    """Outer-ring axis a = R_y(beta) e_z."""
    return rot_y(beta) @ E_Z


def bisector_normal(beta):
    """Normal of the bisector (homokinetic) plane: R_y(beta/2) e_z."""
    return rot_y(0.5 * beta) @ E_Z


def cage_normal(beta, tilt):
    """Cage normal m for the two tilt coordinates (rotations about x then y of the bisector
    frame).  tilt = 0 puts the cage on the bisector plane, where the ideal joint holds it."""
    return rot_y(0.5 * beta) @ (rot_y(tilt[1]) @ (rot_x(tilt[0]) @ E_Z))


def rot_x(a):
    c, s = jnp.cos(a), jnp.sin(a)
    z, o = jnp.zeros_like(a), jnp.ones_like(a)
    return jnp.array([[o, z, z], [z, c, -s], [z, s, c]])


def kinematic_u(params: JointParams, beta, theta):
    """Ideal (rigid, error-free) curve coordinates of the six balls at input angle theta.

    With nominal geometry the two medial circles of groove j are great circles of the same
    sphere; the ball centre is their intersection, along N_in x N_out (theta_o = theta_i).
    Returns (u_inner (6,), u_outer (6,)).
    """
    zero = jnp.zeros(N_BALLS)
    gi = grooves(params.groove_radius + zero, params.groove_inclination + zero)
    go = grooves(params.groove_radius + zero, -params.groove_inclination + zero)
    r_in = rot_z(theta)
    r_out = rot_y(beta) @ r_in
    n_in = gi.normal @ r_in.T
    n_out = go.normal @ r_out.T
    w = jnp.cross(n_in, n_out)
    w = w / jnp.linalg.norm(w, axis=-1, keepdims=True)
    # the intersection on the groove's own side (near e_r of the inner ring)
    sign = jnp.sign(jnp.sum(w * (gi.e_r @ r_in.T), axis=-1))
    w = w * sign[:, None]
    w_in = w @ r_in  # into the inner-ring frame
    w_out = w @ r_out
    u_in = jnp.arctan2(jnp.sum(w_in * gi.b, -1), jnp.sum(w_in * gi.e_r, -1))
    u_out = jnp.arctan2(jnp.sum(w_out * go.b, -1), jnp.sum(w_out * go.e_r, -1))
    return u_in, u_out


def kinematic_u_derivatives(params: JointParams, beta, theta):
    """u(theta), du/dtheta, d2u/dtheta2 of the ideal kinematics (each a pair inner, outer)."""

    def f(th):
        return jnp.concatenate(kinematic_u(params, beta, th))

    def df(th):
        return jax.jvp(f, (th,), (jnp.ones_like(th),))

    (u, du), (_, ddu) = jax.jvp(df, (theta,), (jnp.ones_like(theta),))
    return u, du, ddu
