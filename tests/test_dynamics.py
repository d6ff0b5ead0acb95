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


@pytest.mark.slow  # stage 2: a dynamic program of its own at beta = 0 (~1 min cold)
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


@pytest.mark.parametrize("case", ["ideal", "flatness", "groove_radius", "groove_inclination"])
def test_accurate_deflections_equal_the_position_differences(case):
    """``accurate_deflections`` (sums of micrometre offsets from the ideal ball centre) is the
    same function as x_out - x_in and x_in . m - h from the positions, at a random state away
    from equilibrium: they agree to the positions' own round-off (measured 1.1e-17 m on
    deflections of 1.5e-5 .. 2.2e-4 m; 5e-17 m allows a few roundings of 5 cm positions)."""
    from rzeppa_jax.contact.paper import accurate_deflections, deflections
    from rzeppa_jax.dynamics import positions

    p = rz.JointParams()
    model = make_model(p, rz.PAPER_CASES[case](), 15 * rz.DEG)
    th = 0.7
    dq = jax.random.normal(jax.random.key(2), (15,)) * 1e-4
    u_in, u_out = kinematic_u(p, model.beta, th)
    q = dq.at[3:].add(jnp.concatenate([u_in, u_out]))
    t = jnp.asarray(th / p.omega_in)
    d0, s0 = deflections(model, *positions(model, q, t))
    d1, s1 = accurate_deflections(model, dq, t)
    assert float(jnp.max(jnp.abs(d1 - d0))) < 5e-17
    assert float(jnp.max(jnp.abs(s1 - s0))) < 5e-17
    assert float(jnp.min(jnp.linalg.norm(d0, axis=-1))) > 1e-6  # a real test: springs loaded


def test_equations_of_motion_carry_no_position_round_off():
    """The twist acceleration of one state along a line of 1e-13 m error steps:
    the scatter of its second differences is the round-off of one evaluation.  Computed from
    position differences (d = x_out - x_in: micrometres between 5 cm points) it was 2.0e-6 ..
    8.2e-7 state units at three angles (at this state, every spring loaded), which integrated
    over a revolution made the RMS irregularity noisy by 2.7e-14 and capped every
    finite-difference check of the gradient (docs/guides/sensitivity.md); from
    ``accurate_deflections`` it is 3.7e-10 .. 4.6e-10.  The bound 2e-8 sits 40x above the new
    figure and 30x below the old."""
    from rzeppa_jax import sensitivity as sz
    from rzeppa_jax.simulate import nominal_twist_guess, vector_field

    p = rz.JointParams()
    beta = 15 * rz.DEG
    x0 = np.asarray(sz._flatten(rz.paper_flatness()))
    units = np.concatenate([np.full(18, rz.MM), np.full(12, rz.DEG)])
    d = np.random.default_rng(0).standard_normal(30) * units
    # every spring loaded (nominal elastic twist, the windows' offsets), away from equilibrium
    z0 = jnp.concatenate([nominal_twist_guess(p), jnp.zeros(15)])

    def twist_acc(x, th):
        return vector_field(th, z0, make_model(p, sz._unflatten(x), beta))[15]

    xs = jnp.asarray(x0 + 1e-13 * np.arange(32)[:, None] * d)
    f = jax.jit(jax.vmap(twist_acc, in_axes=(0, None)))
    for th in (0.3, 1.1, 2.0):
        v = np.asarray(f(xs, th))
        noise = np.std(v[2:] - 2 * v[1:-1] + v[:-2]) / np.sqrt(6.0)
        assert noise < 2e-8, (th, noise)


def test_solver_is_an_object_or_its_name():
    """A diffrax solver object is the solver itself; a name is the configuration edge's
    spelling of the same object (with the path's Newton tolerances); anything else is refused
    by name."""
    import diffrax

    from rzeppa_jax.simulate import SOLVERS

    named = rz.SolverSettings(solver="kvaerno4", newton_rtol=0.02, newton_atol=0.5)
    obj = diffrax.Kvaerno4(root_finder=diffrax.VeryChord(rtol=0.02, atol=0.5))
    assert named.solver_object() == obj
    assert rz.SolverSettings(solver=obj).solver_object() is obj
    assert rz.SolverSettings(solver="tsit5").solver_object() == SOLVERS["tsit5"](named)
    with pytest.raises(ValueError, match=r"solver = 'rk4'; allowed: a diffrax solver object"):
        rz.SolverSettings(solver="rk4")


@pytest.mark.slow  # stage 2: two reverse-mode programs through the start (~3 min cold)
def test_the_starts_reverse_pass_equals_differentiating_through_the_solvers():
    """``initial_state``'s own reverse rule (the implicit function theorem stage by stage,
    dynamic._start) against JAX differentiating the same four solves through optimistix's
    implicit adjoints and the materialised Jacobian: the same derivative, so equal to
    round-off of the solves (relative 1e-8: the residuals' 1e-12 rtol amplified by the
    Jacobian's condition, ~1e4 here)."""
    from rzeppa_jax import dynamic
    from rzeppa_jax.errors import errors_from_flat, errors_to_flat

    p = rz.JointParams()
    x0 = errors_to_flat(rz.PAPER_CASES["flatness"]())
    beta = jnp.asarray(15 * rz.DEG)

    def own(x, b):
        return initial_state(make_model(p, errors_from_flat(x), b))[0]

    def through_solvers(x, b):
        model = make_model(p, errors_from_flat(x), b)
        (_, zvel, _, zpos), _, _ = dynamic._solve_start(model, jnp.zeros(()), 1e-12, 1e-9, 256)
        return jnp.concatenate([zpos, zvel])

    w = jax.random.normal(jax.random.key(3), own(x0, beta).shape)
    grads = [jax.jit(jax.grad(lambda x, b: f(x, b) @ w, argnums=(0, 1)))(x0, beta)
             for f in (own, through_solvers)]
    for a, b in zip(*grads):
        np.testing.assert_allclose(a, b, rtol=1e-8, atol=1e-8 * float(jnp.max(jnp.abs(b))))


def test_the_starts_path_acceleration_is_the_second_derivative_of_the_path():
    """z'' of the start (dynamic._path_terms: G_z z'' = -G_ss with G_ss the central difference
    of the exact first derivative along the path, step h = PATH_STEP) against the exact second
    derivative (nested forward-mode), on the ideal joint and the groove-radius error (the
    largest difference of the paper's cases).  Bound: the central difference's truncation
    h^2/6 |G_ssss| / |G_ss|, with the path's content up to order 12 of the input angle
    (|G_ssss| <= 12^2 |G_ss|): 2.4e-9 relative at h = 1e-5; round-off eps |G_s| / h is
    ~1e-11 of it."""
    from rzeppa_jax import dynamic

    bound = dynamic.PATH_STEP**2 * 12**2 / 6

    @jax.jit
    def both(errors):
        model = make_model(rz.JointParams(), errors, jnp.asarray(15 * rz.DEG))
        th = jnp.zeros(())
        (x1, zvel, zacc, _), _, lu = dynamic._solve_start(model, th, 1e-12, 1e-9, 256)

        def along(s):
            return dynamic._g(model, th + s, x1 + s * zvel)

        g_ss = jax.jvp(lambda s: jax.jvp(along, (s,), (1.0,))[1], (0.0,), (1.0,))[1]
        return zacc, -jax.scipy.linalg.lu_solve(lu, g_ss)

    for case in ("ideal", "groove_radius"):
        zacc, exact = both(rz.PAPER_CASES[case]())
        rel = float(jnp.max(jnp.abs(zacc - exact)) / jnp.max(jnp.abs(exact)))
        assert rel < bound, (case, rel)
