"""``AbstractContactModel``: everything the core asks of a contact model, in one place.

In the manner of diffrax's ``AbstractSolver``: an abstract ``eqx.Module`` whose methods the
equations of motion (``dynamics``), the scaled relative state (``state``), the quasi-static
residual (``quasistatic``), ``observe`` and the study call, without ever asking which model
they hold.  A concrete model is a frozen ``eqx.Module`` whose fields are its parameters
(differentiable leaves) and which implements every abstract method below; see
docs/ARCHITECTURE.md, "Adding a contact model".
"""

from __future__ import annotations

import abc
from typing import Any, ClassVar

import equinox as eqx
import numpy as np


class SolverHints(eqx.Module):
    """What a contact model tells the equilibrium searches about itself (all static).

    newton_atol: a floor under the step test of Newton's iteration [state units], for a model
        with directions so soft that round-off moves the root by more than the requested
        tolerance (None: the settings' tolerance as given).
    trust_region_atol: the step test of the globalising trust region [state units].
    trust_region_steps: the trust region's step budget, in multiples of ``max_steps``.
    continuation_trust_region: run the trust region from each continuation predictor too
        (for contacts that open and close between two angles), not only from the start.
    nominal_start: the batched quasi-static engine starts each chain from the nominal
        joint's root (the per-joint engine's trust region, its linear solves written out,
        ``qs_roots.WrittenOutLU``: no LAPACK), by Newton (``qs_sweep.nominal_starts``),
        instead of its own damped search from the ideal kinematics.
    max_newton_step: the longest step the batched quasi-static engine's Newton passes take, in
        state units in any coordinate (``qs_batched``; None: no limit), for a model where a
        linearisation can be nearly singular (a ball floating in its play).
    check_chain_starts: the batched quasi-static engine checks each chain's start against
        the chain before it continued to that angle, and runs a chain that disagrees again
        from there (``qs_sweep``), for a model with more than one equilibrium at an angle.
    """

    newton_atol: float | None = eqx.field(static=True, default=None)
    trust_region_atol: float = eqx.field(static=True, default=1e-4)
    trust_region_steps: int = eqx.field(static=True, default=1)
    continuation_trust_region: bool = eqx.field(static=True, default=False)
    nominal_start: bool = eqx.field(static=True, default=False)
    max_newton_step: float | None = eqx.field(static=True, default=None)
    check_chain_starts: bool = eqx.field(static=True, default=False)


class AbstractContactModel(eqx.Module):
    """How the balls connect the rings and the cage.  Methods take the ``kinematics.Model``
    (params, errors, articulation, derived grooves and ``constants``), coordinates ``q`` (SI,
    ``n_coordinates`` of them; q[0] the twist and q[1:3] the cage tilt in every model) and the
    time ``t``; positions are one pytree of the model's own (``positions``)."""

    name: ClassVar[str]
    hints: ClassVar[SolverHints] = SolverHints()

    # --- coordinates and reference -----------------------------------------------------
    @abc.abstractmethod
    def n_coordinates(self) -> int:
        """Number of generalised coordinates."""

    def constants(self, params) -> Any:
        """Load-independent constants computed once per model (``make_model``); None if none."""
        return None

    @abc.abstractmethod
    def positions(self, model, q, t):
        """World (or ring-frame) positions of the contact points the forces act on: a pytree."""

    @abc.abstractmethod
    def kinematic_reference(self, model, theta):
        """The ideal rigid configuration q_kin(theta) and its first two theta-derivatives."""

    @abc.abstractmethod
    def residual_weights(self, params):
        """Generalised masses (n_coordinates,) that turn accelerations into forces."""

    @abc.abstractmethod
    def nominal_twist_guess(self, params, scale):
        """Ideal kinematics twisted by the nominal elastic twist, in units of ``scale``."""

    @abc.abstractmethod
    def start_guess(self, model, theta, scale):
        """Where every equilibrium search at input angle ``theta`` starts, in units of
        ``scale`` relative to ``kinematic_reference``."""

    def ball_angle_data(self, model, theta, kin):
        """What ``ball_jacobian`` needs at the angle theta that does not depend on the state
        (``kin`` the kinematic reference there), computed once per solve; None where the
        model has no per-ball Jacobian (the engine then differentiates the whole residual)."""
        return None

    def ball_jacobian(self, model, z, theta, data, scale, inertial: bool):
        """The quasi-static residual G and its Jacobian G_z at a fixed angle from per-ball
        derivatives (``data`` from ``ball_angle_data``, z in units of ``scale``)."""
        raise NotImplementedError(f"{self.name}: no per-ball Jacobian")

    # --- energies and forces -----------------------------------------------------------
    @abc.abstractmethod
    def potential(self, model, x):
        """Elastic energy at the positions ``x`` [J]."""

    @abc.abstractmethod
    def elastic_forces(self, model, q, t, x, dq=None, qk=None):
        """Spring forces on the positions ``x`` (minus the gradient of ``potential``, however
        evaluated); ``dq`` = q - q_kin and ``qk`` = q_kin if the caller has them."""

    @abc.abstractmethod
    def rayleigh(self, model, x, v):
        """Rayleigh dissipation function at positions ``x`` moving at ``v`` [W / 2]."""

    @abc.abstractmethod
    def kinetic_energy(self, model, q, qd, t):
        """Kinetic energy of the moving bodies (the driven inner ring's constant part left
        out) [J]."""

    @abc.abstractmethod
    def accelerations(self, model, q, qd, t, gen):
        """q_ddot from the generalised forces ``gen`` (springs, dampers and -T included)."""

    @abc.abstractmethod
    def input_torque(self, model, q, qd, qdd, t, x, f):
        """The driving torque on the inner ring [N m] from the state and the Cartesian forces
        ``f`` (the power balance's independent input)."""

    @abc.abstractmethod
    def observe(self, model, q, qd, t, inertial: bool):
        """``observables.Observables`` at one instant (``inertial=False``: pure statics)."""

    # --- outputs in engineering terms (host side, numpy) --------------------------------
    @abc.abstractmethod
    def groove_contact_forces(self, obs) -> np.ndarray:
        """Normal force on each groove contact (n, 6, k) of the observables' samples [N]."""

    @abc.abstractmethod
    def nominal_groove_load(self, params):
        """Normal force of one groove contact in the ideal joint at beta = 0 [N]."""

    def peak_pressures(self, params, obs, sl=slice(None)) -> dict[str, np.ndarray] | None:
        """Largest Hertz pressure of each ball at each kind of its contacts [Pa], or None for
        a model with no contact geometry of its own."""
        return None

    def groove_radius_limit(self) -> float | None:
        """The largest sum of the inner and outer groove-radius tolerances [m] that no joint
        of a population turns into an interference fit (None: the model sets none; the
        allocation's bounds then hold alone)."""
        return None

    def describe(self) -> dict:
        """The model's parameters in engineering units (for reports)."""
        return {}
