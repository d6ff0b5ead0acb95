"""What the paper monitors (and more) at one instant, assembled from the loads of the balls
on the two rings, which each contact model computes its own way (``observe``)."""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Float

from .geometry import E_Z, outer_axis
from .kinematics import TWIST, Model, dissipation_power


class Observables(eqx.Module):
    """Everything the paper monitors (and more) at one instant, world frame G, SI units."""

    omega_out: Float[Array, ""]
    twist: Float[Array, ""]
    input_torque: Float[Array, ""]
    inner_bearing_force: Float[Array, "3"]
    inner_bearing_moment: Float[Array, "3"]
    outer_bearing_force: Float[Array, "3"]
    outer_bearing_moment: Float[Array, "3"]
    cage_reaction: Float[Array, "3"]
    ball_groove_force: Float[Array, "6"]  # ball-ball spring force magnitude (elastic + damper)
    ball_cage_force: Float[Array, "6"]  # signed force of the cage on ball j along m
    cage_normal: Float[Array, "3"]
    input_power: Float[Array, ""]
    output_power: Float[Array, ""]
    dissipation: Float[Array, ""]
    energy: Float[Array, ""]  # kinetic + potential
    ball_torque: Float[Array, "6"]  # share of the input torque carried by ball j [N m]
    # clearance model only (None for the paper's springs): normal force on each flank,
    # columns [inner -, inner +, outer -, outer +] (- / + : the side of the groove) [N]
    flank_force: Float[Array, "6 4"] | None = None


class RingLoads(eqx.Module):
    """What a contact model's ``ring_loads`` gives ``assemble``: the loads of the balls on the
    inner and outer rings (6, 3) each, in G, acting at the points ``arm_in`` / ``arm_out``;
    the cage normal; the signed cage force on each ball (6,); the groove force magnitude of
    each ball (6,); and the flank forces (6, 4), None for a model without flanks."""

    arm_in: Array
    arm_out: Array
    load_in: Array
    load_out: Array
    cage_normal: Array
    cage_force: Array
    groove_force: Array
    flank_force: Array | None = None


def assemble(model: Model, q, qd, t, inertial, x, v, loads: RingLoads) -> Observables:
    """Observables from the loads of the balls on the rings, shared by every contact model."""
    p = model.params
    arm, arm_out, load_in, load_out = loads.arm_in, loads.arm_out, loads.load_in, loads.load_out
    mom_in = jnp.sum(jnp.cross(arm, load_in), axis=0)
    mom_out = jnp.sum(jnp.cross(arm_out, load_out), axis=0)
    axis = outer_axis(model.beta)
    input_torque = -mom_in @ E_Z
    omega_out = p.omega_in + qd[TWIST]
    m = loads.cage_normal
    return Observables(
        omega_out=omega_out,
        twist=q[TWIST],
        input_torque=input_torque,
        inner_bearing_force=-jnp.sum(load_in, axis=0),
        inner_bearing_moment=-(mom_in - (mom_in @ E_Z) * E_Z),
        outer_bearing_force=-jnp.sum(load_out, axis=0),
        outer_bearing_moment=-(mom_out - (mom_out @ axis) * axis),
        cage_reaction=jnp.sum(loads.cage_force) * m,  # spherical joint balances the balls' push
        ball_groove_force=loads.groove_force,
        ball_cage_force=loads.cage_force,
        cage_normal=m,
        input_power=input_torque * p.omega_in,
        output_power=p.torque * omega_out,
        dissipation=dissipation_power(model, x, v) if inertial else jnp.zeros(()),
        energy=model.contact.kinetic_energy(model, q, qd, t) + model.contact.potential(model, x),
        ball_torque=-(arm[:, 0] * load_in[:, 1] - arm[:, 1] * load_in[:, 0]),
        flank_force=loads.flank_force,
    )
