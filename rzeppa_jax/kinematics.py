"""The model bundle and the contact-agnostic mechanics every contact model builds on.

``Model`` holds the parameters, the errors, the articulation and what is derived from them
once (the groove circles, the contact model's constants).  The functions here ask the contact
model (``model.params.contact``, an ``AbstractContactModel``) for its positions, forces and
energies and never ask which model it is: velocities and accelerations of the positions by
forward-mode differentiation, generalised forces by one vector-Jacobian product (virtual
work), the cage's tilt inertia.
"""

from __future__ import annotations

import enum
from typing import TYPE_CHECKING, Any

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from .errors import Errors
from .geometry import Grooves, cage_normal, inner_grooves, outer_grooves

if TYPE_CHECKING:  # annotations only: kinematics sits below params
    from .params import JointParams

TWIST = 0  # q[0]: twist theta_o - theta_i of the outer ring, in both contact models
CAGE = slice(1, 3)  # q[1:3]: cage tilt, in both contact models


class CageSupport(enum.Enum):
    """How the cage is held (MODEL.md, "Bodies and frames" and "Known properties").

    FREE: the cage is a rigid body centred at O, free to tilt about O (two tilt coordinates of
      its unit normal ``m``; its spin about ``m`` is left out: with no friction nothing loads it).
    BISECTOR: the cage normal is held on the bisector (homokinetic) plane normal; the tilt
      coordinates are frozen at zero.  This is the variant the paper's 1x flatness finding may
      come from.
    """

    FREE = "free"
    BISECTOR = "bisector"


class Model(eqx.Module):
    """Params, errors and articulation bundled with the derived groove circles and the contact
    model's load-independent constants (``AbstractContactModel.constants``)."""

    params: "JointParams"
    errors: Errors
    beta: Float[Array, ""]
    inner: Grooves
    outer: Grooves
    contact_constants: Any = None

    @property
    def contact(self):
        return self.params.contact


def make_model(params: "JointParams", errors: Errors, beta) -> Model:
    beta = jnp.asarray(beta, dtype=jnp.float64)
    return Model(params, errors, beta, inner_grooves(params, errors),
                 outer_grooves(params, errors), params.contact.constants(params))


def positions(model: Model, q, t):
    """The contact model's positions pytree (``AbstractContactModel.positions``)."""
    return model.contact.positions(model, q, t)


def velocities(model: Model, q, qd, t):
    """(positions, their time derivatives) along q_dot, including the driven rotation."""
    return jax.jvp(lambda q_, t_: positions(model, q_, t_), (q, t), (qd, jnp.ones_like(t)))


def world_accelerations(model: Model, q, qd, qdd, t):
    """Second time derivative of the positions along (q_dot, q_ddot)."""

    def path(s):
        return positions(model, q + s * qd + 0.5 * s * s * qdd, t + s)

    def first(s):
        return jax.jvp(path, (s,), (jnp.ones_like(s),))[1]

    zero = jnp.zeros_like(t)
    return jax.jvp(first, (zero,), (jnp.ones_like(zero),))[1]


def cage_mass_bias(model: Model, c, cd):
    """Cage tilt: M_c = I_d J^T J and bias I_d J^T (dJ/dt c_dot), J = dm/dc (3 x 2)."""
    jac = jax.jacfwd(lambda c_: cage_normal(model.beta, c_))(c)

    def mdot(s):
        return jax.jvp(lambda c_: cage_normal(model.beta, c_), (c + s * cd,), (cd,))[1]

    m_ddot = jax.jvp(mdot, (jnp.zeros(()),), (jnp.ones(()),))[1]
    i_d = model.params.cage_diametral_inertia
    return i_d * jac.T @ jac, i_d * jac.T @ m_ddot


def solve2(a, rhs):
    """a^-1 rhs for a 2 x 2 matrix, in closed form: cheaper than a LAPACK call per lane, and
    no LAPACK kernel in the program (jaxlib 0.10.2's deadlock two at a time, which would keep
    a Monte Carlo's chunks from running side by side: ``distributed.chunk_threads``)."""
    det = a[0, 0] * a[1, 1] - a[0, 1] * a[1, 0]
    inv = jnp.stack([jnp.stack([a[1, 1], -a[0, 1]]), jnp.stack([-a[1, 0], a[0, 0]])]) / det
    return inv @ rhs


def cage_accelerations(model: Model, q, qd, gen, solve=jnp.linalg.solve):
    """Cage tilt accelerations from its generalised forces (zero for a bisector-held cage);
    ``solve``: the 2 x 2 solve (``solve2`` keeps LAPACK out of a program)."""
    if model.params.cage_support is CageSupport.FREE:
        m_c, b_c = cage_mass_bias(model, q[CAGE], qd[CAGE])
        return solve(m_c, gen[CAGE] - b_c)
    return jnp.zeros(2)


def potential_forces(model: Model, x):
    """Minus the gradient of the contact model's potential with respect to the positions."""
    return jax.tree.map(jnp.negative, jax.grad(lambda x_: model.contact.potential(model, x_))(x))


def cartesian_forces(model: Model, q, t, x, v, dq=None, qk=None):
    """Spring + damper forces on the positions ``x`` (a pytree like them).

    ``dq``, ``qk``: q - q_kin and q_kin if the caller has them (a contact model may evaluate
    its springs from them without the round-off of differences of positions)."""
    f_el = model.contact.elastic_forces(model, q, t, x, dq, qk)
    f_damp = jax.grad(lambda v_: model.contact.rayleigh(model, x, v_))(v)
    return jax.tree.map(lambda a, b: a - b, f_el, f_damp)


def dissipation_power(model: Model, x, v):
    """Power dissipated by the dampers, sum c rate^2 = 2 R [W]."""
    return 2.0 * model.contact.rayleigh(model, x, v)


def generalized_forces(model: Model, q, qd, t, dq=None, qk=None):
    """Q = J^T F of springs and dampers, plus the resisting torque -T on the twist.

    Returns (Q, positions, velocities, Cartesian forces) so callers reuse them."""
    (x, v) = velocities(model, q, qd, t)
    f = cartesian_forces(model, q, t, x, v, dq, qk)
    _, vjp = jax.vjp(lambda q_: positions(model, q_, t), q)
    (gen,) = vjp(f)
    return gen.at[TWIST].add(-model.params.torque), x, v, f


def static_forces(model: Model, q, t, dq=None, qk=None):
    """Generalised forces of the springs and the resisting torque alone [N m]."""
    x, vjp = jax.vjp(lambda q_: positions(model, q_, t), q)
    gen = vjp(model.contact.elastic_forces(model, q, t, x, dq, qk))[0]
    return gen.at[TWIST].add(-model.params.torque)


def zx(w):
    """e_z x w for rows w (..., 3)."""
    return jnp.stack([-w[:, 1], w[:, 0], jnp.zeros_like(w[:, 0])], -1)
