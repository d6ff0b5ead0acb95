"""Equations of motion: hand-structured vs the autodiff Lagrangian, and static loads vs the
analytic load sharing of the ideal joint."""

import jax
import optimistix as optx
import jax.numpy as jnp
import numpy as np
import pytest

import rzeppa_jax as rz
from rzeppa_jax.dynamics import accelerations, lagrangian_accelerations, make_model
from rzeppa_jax.geometry import kinematic_u
from rzeppa_jax.simulate import initial_state, _physical
from rzeppa_jax.dynamics import observe


@pytest.mark.parametrize("case", ["ideal", "flatness", "groove_inclination"])
def test_hand_structured_eom_matches_autodiff_lagrangian(case):
    """M q_dd = Q - b written by hand equals eq. (9) derived by jax.hessian of L = T - V, at a
    random state far from equilibrium (all Coriolis and centripetal terms active)."""
    p = rz.JointParams()
    model = make_model(p, rz.PAPER_CASES[case](), 15 * rz.DEG)
    th = 0.7
    u_in, u_out = kinematic_u(p, model.beta, th)
    q = jax.random.normal(jax.random.key(0), (15,)) * 1e-4
    q = q.at[3:].add(jnp.concatenate([u_in, u_out]))
    qd = jax.random.normal(jax.random.key(1), (15,)) * 0.1
    t = jnp.asarray(th / p.omega_in)
    a = jax.jit(accelerations)(model, q, qd, t)
    ref = jax.jit(lagrangian_accelerations)(model, q, qd, t)
    # two exact derivations of the same equations: agreement to round-off (1e-16 relative,
    # 1e-12 leaves room for the 15x15 solve's conditioning)
    np.testing.assert_allclose(a, ref, rtol=1e-12, atol=1e-12 * float(jnp.max(jnp.abs(ref))))


def test_static_loads_at_zero_articulation_match_analytic_sharing():
    """beta = 0: every ball carries F_bb = T/(6 R cos gamma) and the cage 2 F_bb sin gamma
    (global statics of one ball; derived in params.py), to the equilibrium's accuracy, up to
    the centrifugal load which the analytic value leaves out (< 1e-3 relative here)."""
    p = rz.JointParams()
    model = make_model(p, rz.Errors(), 0.0)
    z0, result, _ = jax.jit(initial_state)(model)
    assert bool(result == optx.RESULTS.successful)
    q, qd, t = _physical(model, 0.0, z0)
    obs = jax.jit(observe)(model, q, qd, t)
    f_bb = np.asarray(obs.ball_groove_force)
    f_bc = np.asarray(obs.ball_cage_force)
    np.testing.assert_allclose(f_bb, float(p.nominal_ball_groove_load), rtol=1e-3)
    np.testing.assert_allclose(np.abs(f_bc), float(p.nominal_ball_cage_load), rtol=1e-3)
    # six-fold symmetry: all balls equal to solver precision
    assert np.ptp(f_bb) < 1e-8 * f_bb.mean()
