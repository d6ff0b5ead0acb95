"""Contact-agnostic equations of motion of the penalty (Hertz-spring) joint, eq. (9), and its
reactions.

The contact model (``model.params.contact``, an ``contact.AbstractContactModel``) supplies the
coordinates, positions, energies, forces and the structured mass matrix; this module composes
them: accelerations M(q) q_ddot = Q - b(q, q_dot), the power flows that check them, and the
observables.  ``lagrangian_accelerations`` derives the same equations from the Lagrangian by
``jax.hessian`` and is the reference the tests compare with.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from .contact.paper import NQ as NQ  # the paper's layout (dynamics' historical constant)
from .kinematics import CAGE as CAGE
from .kinematics import TWIST as TWIST
from .kinematics import Model as Model
from .kinematics import dissipation_power, generalized_forces, velocities
from .kinematics import make_model as make_model
from .kinematics import positions as positions
from .kinematics import world_accelerations as world_accelerations
from .observables import Observables as Observables


def n_coordinates(params) -> int:
    """Number of generalised coordinates of the joint's contact model (15 for the paper's
    half-balls, 21 for the clearance model's free balls)."""
    return params.contact.n_coordinates()


def potential(model: Model, x):
    """Elastic energy of the contact model at the positions pytree ``x`` [J]."""
    return model.contact.potential(model, x)


def rayleigh(model: Model, x, v):
    """Rayleigh dissipation function of the contact model's dampers (eq. 8) [W/2]."""
    return model.contact.rayleigh(model, x, v)


def kinetic_energy(model: Model, q, qd, t):
    """Kinetic energy of the moving bodies (the driven inner ring's constant part left out)."""
    return model.contact.kinetic_energy(model, q, qd, t)


def _accelerations(model: Model, q, qd, t, dq=None, qk=None):
    gen, x, v, f = generalized_forces(model, q, qd, t, dq, qk)
    return model.contact.accelerations(model, q, qd, t, gen), x, v, f


def accelerations(model: Model, q, qd, t, dq=None, qk=None):
    """q_ddot from the hand-structured equations of motion M(q) q_ddot = Q - b(q, q_dot).

    ``dq``, ``qk``: q - q_kin and q_kin, if the caller has them (the paper's springs are then
    evaluated from the deviation without the round-off of differences of positions)."""
    return _accelerations(model, q, qd, t, dq, qk)[0]


def accelerations_and_powers(model: Model, q, qd, t, dq=None, qk=None):
    """q_ddot and the power flows (input, output, dissipated) [W] at one instant.

    Input power is omega_in times the driving torque, computed from the contact forces on the
    inner ring (``AbstractContactModel.input_torque``); the work-energy balance
    dE/dt = P_in - P_out - P_diss is then an independent check of the equations of motion.
    """
    p = model.params
    qdd, x, v, f = _accelerations(model, q, qd, t, dq, qk)
    omega = p.omega_in
    torque_in = model.contact.input_torque(model, q, qd, qdd, t, x, f)
    p_out = p.torque * (omega + qd[TWIST])
    return qdd, torque_in * omega, p_out, dissipation_power(model, x, v)


def lagrangian_accelerations(model: Model, q, qd, t):
    """Reference: the same equations from L = T - V by autodiff (jax.hessian mass matrix).

    Slow (about an order of magnitude per call); used only by tests to check
    ``accelerations``.  The cage is free here (compare with CageSupport.FREE).
    """

    def lag(q_, qd_, t_):
        x = positions(model, q_, t_)
        return kinetic_energy(model, q_, qd_, t_) - potential(model, x)

    mass = jax.hessian(lag, argnums=1)(q, qd, t)
    dl_dq = jax.grad(lag, argnums=0)(q, qd, t)
    _, mixed = jax.jvp(
        lambda q_, t_: jax.grad(lag, argnums=1)(q_, qd, t_), (q, t), (qd, jnp.ones_like(t))
    )
    x, v = velocities(model, q, qd, t)
    damp = jax.grad(lambda qd_: rayleigh(model, x, velocities(model, q, qd_, t)[1]))(qd)
    q_nc = -damp
    q_nc = q_nc.at[TWIST].add(-model.params.torque)
    return jnp.linalg.solve(mass, dl_dq + q_nc - mixed)


def observe(model: Model, q, qd, t, inertial: bool = True) -> Observables:
    """Reactions, contact forces and powers at one instant.  ``inertial=False`` gives the
    pure statics of the same configuration (springs only: no inertial loads, no damper
    forces), consistent with a pure-statics equilibrium."""
    return model.contact.observe(model, q, qd, t, inertial)
