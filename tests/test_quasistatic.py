"""The kineto-static path (issue 3): an independent solution checked against the dynamic one,
exact statics, implicit-differentiation gradients, and its failure report."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
import pytest

import rzeppa_jax as rz
from rzeppa_jax import metrics
from rzeppa_jax.errors import errors_to_flat

ERROR_CASES = ["flatness", "groove_radius", "groove_inclination"]


def _rel(a, b):
    return abs(a / b - 1.0)


@pytest.mark.parametrize("beta_deg", [5.0, 10.0, 15.0])
@pytest.mark.parametrize("case", ERROR_CASES)
def test_quasistatic_matches_dynamic(runs, qs_runs, case, beta_deg):
    """Order-1 and order-2 irregularity within 2 % and mean in-plane bearing moments within
    0.5 % of the time integration (measured over these nine: orders within 5.3e-3, at inclination 10 deg order 2; moments within
    2.6e-4).

    What remains is the dynamics of the elastic motion, which the equilibrium sweep leaves out:
    the inertia of the elastic coordinates (the excitation at orders 1-2, 17-35 Hz, against
    contact modes of 1-10 kHz: relative effect (f / f_n)^2 ~ 1e-4 .. 1e-3) and the damper forces
    of the path's own rate in the equilibrium balance (5 % of critical)."""
    dyn, sta = runs(case, beta_deg), qs_runs(case, beta_deg)
    a_d = np.asarray(metrics.order_amplitudes(dyn.irregularity, dyn.samples_per_revolution))
    a_s = np.asarray(metrics.order_amplitudes(sta.irregularity, sta.samples_per_revolution))
    for k in (1, 2):
        assert _rel(a_s[k], a_d[k]) < 0.02, (k, a_s[k], a_d[k])
    for m_d, m_s in zip(metrics.inplane_moments(dyn), metrics.inplane_moments(sta)):
        assert _rel(float(metrics.mean(m_s)), float(metrics.mean(m_d))) < 5e-3


def test_ideal_joint_only_6x_orders_and_elastic_term(runs, qs_runs):
    """Ideal joint, 15 deg: every order that is not a multiple of 6 below 1e-12 (measured
    ~1e-17: the equilibrium is solved to round-off, there is no integrator noise), and the
    elastic 6x term within 2 % of the dynamic path's (measured 0.3 %: the inertia of the
    elastic motion at order 6, 100 Hz, against kHz modes)."""
    sta, dyn = qs_runs("ideal", 15.0), runs("ideal", 15.0)
    a_s = np.asarray(metrics.order_amplitudes(sta.irregularity, sta.samples_per_revolution, 24))
    a_d = np.asarray(metrics.order_amplitudes(dyn.irregularity, dyn.samples_per_revolution, 24))
    non6 = [k for k in range(1, 25) if k % 6]
    assert np.max(a_s[non6]) < 1e-12
    assert a_s[6] > 1e-8  # the elastic term is really there (8.8e-8)
    assert _rel(a_s[6], a_d[6]) < 0.02


@pytest.fixture(scope="session")
def static_runs(params):
    """Pure statics (no inertial loads): one compilation, three articulations."""
    settings = rz.QuasiStaticSettings(inertial=False)
    return {
        b: rz.simulate(params, rz.Errors(), b * rz.DEG, settings) for b in (5.0, 10.0, 15.0)
    }


@pytest.mark.parametrize("beta_deg", [5.0, 10.0, 15.0])
@pytest.mark.xdist_group("statics")  # one worker builds static_runs (cold, both did: ~40 s each)
def test_ideal_statics_exact(params, static_runs, beta_deg):
    """Without inertial loads the global statics of the ideal joint is exact: mean in-plane
    bearing moment on each ring T tan(beta/2) and input torque T.  Asserted to 1e-9 relative
    (the issue asks 1e-6): the equilibrium residual bound, 1e-8 N m against moments of
    2-7 N m; measured 5e-13 (Newton's last step lands far inside the bound).  The
    observables of this setting are pure statics too (springs only, ``observe(...,
    inertial=False)``); evaluating them with the balls' inertial loads gave 8e-7."""
    res = static_runs[beta_deg]
    expected = float(metrics.secondary_torque(params.torque, beta_deg * rz.DEG))
    for m in metrics.inplane_moments(res):
        assert _rel(float(metrics.mean(m)), expected) < 1e-9
    assert _rel(float(metrics.mean(res.obs.input_torque)), float(params.torque)) < 1e-9


@pytest.mark.xdist_group("statics")  # one worker builds static_runs (cold, both did: ~40 s each)
def test_inertial_loads_are_what_separates_statics(qs_runs, static_runs):
    """With the inertial loads of steady rotation (what the dynamic path sees) the mean
    in-plane moment moves from T tan(beta/2) by the balls' centrifugal moment, measured
    -2.1e-5 relative at 15 deg; tiny but not zero, so the two settings must differ by more
    than round-off (1e-9) and less than 1e-4."""
    m_in = float(metrics.mean(metrics.inplane_moments(qs_runs("ideal", 15.0))[0]))
    m_st = float(metrics.mean(metrics.inplane_moments(static_runs[15.0])[0]))
    assert 1e-7 < _rel(m_in, m_st) < 1e-4


# ----------------------------------------------------------------------------- gradients
def flat(errors):
    return np.asarray(errors_to_flat(errors))


@pytest.fixture(scope="module")
def qs_evaluator(params):
    """The tolerance allocation's compiled value-and-gradient program
    (``allocate.SampleEvaluator``, chunks of 4), for any of its metrics (a traced weight
    vector there: one program serves them all): f(flat (n, 30), metric) -> (y, g)."""
    from rzeppa_jax import allocate as al

    evaluators = {}

    def f(flat, metric="rms", with_metrics=False):
        if metric not in evaluators:
            evaluators[metric] = al.SampleEvaluator(params, rz.QuasiStaticSettings(), metric)
        y, g, ok, *m = evaluators[metric].at_errors(np.atleast_2d(flat), 15 * rz.DEG,
                                                    with_metrics=with_metrics)
        assert ok.all()
        return (y, g, *m)

    return f


@pytest.fixture(scope="module")
def qs_gradient(qs_evaluator):
    """RMS irregularity on the quasi-static path at 15 deg and its gradient w.r.t. the 30
    errors by implicit differentiation, for a batch of flat error vectors (n, 30): the
    allocation's program (above), so the suite compiles one implicit-gradient program, not
    two (each ~2.5 min)."""
    return lambda flat: qs_evaluator(flat, "rms")


H = 2e-9  # the central-difference step [m or rad] (see the test below)
HS = np.array([H, H / 2])  # the two steps the Richardson extrapolation combines


@pytest.fixture(scope="module")
def fd_batch(qs_evaluator):
    """``fd_batch(case)``: the paper's ``case`` x0 and x0 +- H, +- H/2 on each entry (121
    joints), each joint's every allocation metric (121, 4), and the RMS gradient at x0, from
    one run of the allocation's program per case: the three flatness checks (RMS, order 2,
    peak-to-peak) read their values from the same solves (CI's time: two 121-joint runs
    fewer)."""
    from rzeppa_jax.allocate.problem import ALLOC_METRICS

    done = {}

    def get(case):
        if case not in done:
            x0 = flat(rz.PAPER_CASES[case]())
            steps = np.concatenate([np.eye(30) * hh * sign for hh in HS for sign in (1, -1)])
            _, g, m = qs_evaluator(np.concatenate([x0[None], x0 + steps]), "rms", True)
            done[case] = (x0, dict(zip(ALLOC_METRICS, m.T)), g[0])
        return done[case]

    return get


def _fd_check(evaluate, batch, case, metric):
    """(y, g, fd, floor): the metric, its implicit gradient at the paper's ``case``, central
    differences at H and H/2 combined by Richardson extrapolation, and the differences'
    noise floor: f converges to ~1e-13 of itself, not to round-off (the kN spring forces
    cancel in the equilibrium residual to ~1e-13; the deviations of a run at H/4 put f's
    noise at 3-4e-14), and the extrapolation carries (4/3) sqrt(2) / (2 (H/2)) + ... ~ 2 / H
    of it.  The values from ``fd_batch``; a metric other than the RMS gets its gradient at
    x0 from a run of its own (one chunk)."""
    x0, values, g = batch(case)
    y = values[metric]
    if metric != "rms":
        g = evaluate(x0[None], metric)[1][0]
    f = y[1:].reshape(2, 2, 30)
    central = (f[:, 0] - f[:, 1]) / (2 * HS)[:, None]
    return y[0], g, (4 * central[1] - central[0]) / 3, 2 * 1e-13 * abs(y[0]) / H


@pytest.mark.parametrize("case", ERROR_CASES)
@pytest.mark.xdist_group("allocation")  # the allocation's program: one worker, one compile
@pytest.mark.slow  # stage 2: the allocation's value-and-gradient program (~1.5 min cold)
def test_implicit_gradient_matches_finite_differences(qs_evaluator, fd_batch, case):
    """d(RMS irregularity)/d(each of the 30 errors) by implicit differentiation against
    finite differences, each entry against its own size (issue 20: not the largest entry's,
    which let the small entries, down to 1e-4 of the largest, go unchecked): within 1e-4 of
    itself plus the differences' noise floor (``_assert_entries``, ``_fd_check``).

    The step must be small against the shortest length scale of the metric, which is not the
    size of the errors: under the paper's flatness error one ball-groove spring unloads to
    0.17 N, a deflection of only 45 nm, and the solution's sensitivity changes over that
    distance (a 1e-7 step crossed it and gave a wrong sign).  Central differences at h and
    h/2, h = 2e-9 (m or rad), combined by Richardson extrapolation.  Measured: every entry
    within 3.8e-5 of itself (flatness; 4.0e-5 inclination, 1.7e-6 radius).  The 120
    perturbed values and the gradient come from one batched program."""
    _assert_entries(*_fd_check(qs_evaluator, fd_batch, case, "rms"), case)


def _assert_entries(y, g, fd, floor, label):
    """Each entry within 1e-4 of itself (the extrapolation's truncation, ~(H / 45 nm)^4 = 4e-6
    times its constant, up to ~25 for a curvature that changes on that scale) plus the noise
    floor (``_fd_check``)."""
    dev = np.abs(g - fd)
    print(f"\n{label}: max |grad - fd| / |grad| = {np.max(dev / np.abs(g)):.2e}, floor "
          f"{floor:.1e}; smallest entry {np.min(np.abs(g)):.2e} of the largest "
          f"{np.max(np.abs(g)):.2e}")
    assert np.max(np.abs(g)) > 0 and np.isfinite(y)
    bad = dev >= 1e-4 * np.abs(g) + floor
    assert not bad.any(), [(i, g[i], fd[i]) for i in np.flatnonzero(bad)]
    assert floor < 1e-3 * np.min(np.abs(g))  # the floor leaves the check its teeth


@pytest.mark.parametrize("metric", ["order_2", "peak_to_peak"])
@pytest.mark.xdist_group("allocation")
@pytest.mark.slow  # stage 2: the allocation's value-and-gradient program (~1.5 min cold)
def test_implicit_gradient_of_other_metrics_matches_finite_differences(qs_evaluator, fd_batch,
                                                                       metric):
    """Issue 20: not only the RMS: the order-2 amplitude and the (sampled) peak-to-peak the
    allocation constrains, under the paper's flatness error, by the same test and bound (the
    peak-to-peak is differentiable where its two extreme samples do not change within the
    step, 2e-9 m against the ~50 nm on which this state's solution changes)."""
    _assert_entries(*_fd_check(qs_evaluator, fd_batch, "flatness", metric), metric)


# slow: ~640 s in the default suite (the reverse-mode and implicit-gradient compiles it needs
# on one worker) pushed the suite past 20 min; run with -m slow (passed by hand at stop 17,
# 356 s alone)
@pytest.mark.xdist_group("allocation")
@pytest.mark.slow  # stage 2: the allocation's value-and-gradient program (~1.5 min cold)
def test_the_allocations_chunks_side_by_side_give_the_one_at_a_time_numbers(params):
    """The allocation's per-sample program (the batched sweep, then the gradient at its roots
    by the written-out elimination, ``qs_roots.rates_at_roots``: no LAPACK kernel, whose
    jaxlib 0.10.2 kernels deadlock two at a time) runs its chunks one a core, each from its
    own thread, and gives exactly the numbers of one chunk at a time (each chunk is the same
    program on the same inputs); with the "dense" gradient (LAPACK) it runs one at a time."""
    import os

    from rzeppa_jax import allocate as al
    from rzeppa_jax import montecarlo as mc

    ev = al.SampleEvaluator(params, rz.QuasiStaticSettings(), "peak_to_peak")
    assert ev.threads == len(os.sched_getaffinity(0))
    assert al.SampleEvaluator(params, rz.QuasiStaticSettings(gradient="dense"),
                              "rms").threads == 1
    spec = mc.ToleranceSpec.paper()
    flat = np.stack([np.asarray(errors_to_flat(spec.sample(jax.random.key(4), i)))
                     for i in range(3 * ev.chunk)])
    side = ev.at_errors(flat, 15 * rz.DEG)
    ev.threads = 1
    alone = ev.at_errors(flat, 15 * rz.DEG)
    assert side[2].all()
    for a, b in zip(side, alone):
        np.testing.assert_array_equal(a, b)


@pytest.mark.slow
@pytest.mark.parametrize("case, scale", [("groove_radius", 1.0), ("groove_inclination", 0.1)])
@pytest.mark.xdist_group("sensitivity")  # shares the one reverse-mode program
def test_implicit_gradient_matches_dynamic_gradient(params, qs_gradient, dyn_gradient, case,
                                                   scale):
    """The same gradient of the RMS irregularity through the time integration (reverse mode
    through diffeqsolve) within 2 % (norm of the difference over the norm; measured 1.1e-3 and
    4.2e-4; of the mean square, before the allocation's program replaced the test's own,
    2.2e-3 and 8.0e-4), at 15 deg,
    where every ball stays loaded (asserted: the lightest ball-groove load above 2 N).

    Where a ball unloads completely the two paths' gradients differ, and must: under the
    paper's flatness and inclination errors (and under flatness errors of only 0.02 mm) one
    ball's ball-groove and ball-cage loads both pass within 1 N of zero, Hertz stiffness
    vanishes with load, the statics of that ball becomes singular and its equilibrium
    hypersensitive on a 50 nm scale, while in the dynamic solution the ball's inertia carries
    it through and rings the lightly damped contact modes.  Measured there: gradients 80-160 %
    apart although the irregularity amplitudes agree to 0.5 % (docs/guides/quasistatic.md)."""
    errors = jax.tree.map(lambda x: scale * x, rz.PAPER_CASES[case]())
    res = rz.simulate(params, errors, 15 * rz.DEG, rz.QuasiStaticSettings())
    assert float(jnp.min(res.obs.ball_groove_force)) > 2.0
    # the dynamic gradient first: this group's worker compiles its program (minutes) while
    # the allocation group's worker compiles the quasi-static one, which this worker then
    # loads from the shared compilation cache instead of compiling it at the same time
    # (measured on a cold run: 799 s for the first of these two tests, both compiled here)
    g_d = flat(dyn_gradient(case, scale).errors)  # the reverse-mode program, metric RMS
    g_s = qs_gradient(flat(errors))[1][0]
    rel = np.linalg.norm(g_s - g_d) / np.linalg.norm(g_d)
    print(f"\n{case} x {scale}: |g_qs - g_dyn| / |g_dyn| = {rel:.2e}")
    assert rel < 0.02


# ----------------------------------------------------------------------------- failure
def test_non_convergence_is_reported_with_angle_and_residual(params, monkeypatch):
    """An equilibrium that cannot meet its tolerance raises SimulationError naming the input
    angle and the residual (an unreachable atol, below round-off, stands in for an error so
    large that Newton cannot converge; same compiled program as the default).  The batched
    engine fails first, and ``simulate`` says so and solves the joint again on the path's
    ``fallback()``, which fails too.  Here the fallback is the per-joint engine at the same
    settings (the program ``test_a_single_joint_takes_the_batched_engine_and_its_roots``
    compiles): the real one (robust, one chain, 4x the steps: test_montecarlo checks those
    settings) is a program of its own, ~2 min here to compile and to run to its step limit
    at every angle."""
    monkeypatch.setattr(rz.QuasiStaticSettings, "fallback", lambda self: (
        dataclasses.replace(self, engine="per-joint") if self.engine == "batched" else None))
    settings = rz.QuasiStaticSettings(atol=1e-30, rtol=1e-30)
    with pytest.raises(
        rz.SimulationError, match=r"quasi-static equilibrium did not converge.*at input angle "
        r"[0-9.]+ deg.*max residual"
    ), pytest.warns(RuntimeWarning, match="solving the joint again with the fallback"):
        rz.simulate(params, rz.paper_flatness(), 15 * rz.DEG, settings)
    with pytest.warns(RuntimeWarning, match="fallback"):
        res = rz.simulate(params, rz.paper_flatness(), 15 * rz.DEG, settings, throw=False)
    assert not bool(res.equilibrium_result == optx.RESULTS.successful)


def test_a_single_joint_takes_the_batched_engine_and_its_roots(params, qs_runs):
    """``rz.simulate`` on the quasi-static path solves one joint with the batched engine (a
    batch of one: issue 18's single-joint path, ~2x faster than the per-joint sweep) and
    gives the per-joint engine's answers (optimistix's solvers, another path to the same
    roots): the irregularity to 1e-9 of its peak-to-peak and every observable to 1e-9 of its
    largest magnitude.  Both meet G = 0 to 1e-8 N m with the last Newton step below
    1e-8 + 1e-10 |z| urad, so the roots agree far inside that (measured: 7e-13 of the
    peak-to-peak, 5e-12 of the observables, the flatness case at 15 deg)."""
    assert rz.QuasiStaticSettings().engine == "batched"
    batched = qs_runs("flatness", 15.0)
    single = rz.simulate(params, rz.paper_flatness(), 15 * rz.DEG,
                         rz.QuasiStaticSettings(engine="per-joint"))
    r_b, r_s = np.asarray(batched.irregularity), np.asarray(single.irregularity)
    assert np.max(np.abs(r_b - r_s)) < 1e-9 * np.ptp(r_s)
    for (where, a), b in zip(jax.tree_util.tree_leaves_with_path(batched.obs),
                             jax.tree.leaves(single.obs)):
        a, b = np.asarray(a), np.asarray(b)
        assert np.max(np.abs(a - b)) <= 1e-9 * np.max(np.abs(b)), jax.tree_util.keystr(where)
    assert bool(batched.ok) and int(batched.num_steps) > 0


@pytest.mark.parametrize("inertial", [True, False])
@pytest.mark.parametrize("support", [rz.CageSupport.FREE, rz.CageSupport.BISECTOR])
def test_per_ball_jacobian_equals_the_dense_one(inertial, support):
    """Issue 18: the batched engine's Newton pass takes G and G_z from each ball's
    five-coordinate derivatives (``contact.paper_balls``) instead of ``jax.jacfwd`` of the
    whole residual over 15 coordinates.  Both are the same functions; at points away from a
    root (where every term is loaded: 3 urad off the start, errors of every kind) they agree
    to 1e-13 of the largest entry.  The bound: the same arithmetic summed in another order
    (six balls, the arrowhead solve), ~1e-15 measured; the smallest physical term, the
    dampers at the rigid kinematics' velocity, is 7e-8 of G and 3e-5 of G_z there
    (measured with damping_ratio = 0), so a term left out or mis-signed fails by orders of
    magnitude."""
    from rzeppa_jax import montecarlo as mc
    from rzeppa_jax.kinematics import make_model
    from rzeppa_jax.quasistatic import residual
    from rzeppa_jax.state import start_guess

    params = rz.JointParams(cage_support=support)
    settings = rz.QuasiStaticSettings(inertial=inertial)
    assert settings.jacobian == "per-ball"  # the default
    spec = mc.ToleranceSpec.from_engineering(
        cage_flatness_mm=0.2, inner_groove_radius_mm=0.05, outer_groove_radius_mm=0.05,
        inner_groove_inclination_deg=0.5, outer_groove_inclination_deg=0.5)

    @jax.jit
    def both(z, theta, model):
        data = settings._angle_data(model, theta)
        assert data[1] is not None  # the paper's model has the per-ball Jacobian
        per_ball = settings._value_and_state_jacobian(z, theta, model, data)
        dense = (residual(z, theta, model, inertial),
                 jax.jacfwd(lambda x: residual(x, theta, model, inertial))(z))
        return per_ball, dense

    for i, theta in enumerate([0.3, 2.0]):
        model = make_model(params, spec.sample(jax.random.key(7), i), 15 * rz.DEG)
        z = start_guess(model, theta) + 3.0 * jax.random.normal(jax.random.key(i), (15,))
        (g1, j1), (g0, j0) = both(z, theta, model)
        assert float(jnp.max(jnp.abs(g1 - g0))) <= 1e-13 * float(jnp.max(jnp.abs(g0)))
        assert float(jnp.max(jnp.abs(j1 - j0))) <= 1e-13 * float(jnp.max(jnp.abs(j0)))


@pytest.mark.parametrize("field, allowed", [("jacobian", "'per-ball', 'dense'"),
                                            ("gradient", "'tangent', 'dense'")])
def test_a_wrong_jacobian_or_gradient_setting_is_refused(field, allowed):
    with pytest.raises(ValueError, match=f"{field} = 'sparse'; allowed: {allowed}"):
        rz.QuasiStaticSettings(**{field: "sparse"})


def test_the_gradient_at_the_roots_equals_the_implicit_function_theorems():
    """The allocation's gradient at the roots (``qs_roots.rates_at_roots``: reverse mode
    through one Jacobian-vector product of the residual and two linear solves, with values
    held by stop-gradients) against the implicit function theorem written out in forward
    mode: dz/dp = -G_z^-1 G_p, and with H(z, p) = G_z v + G_theta (v held), dr/dp = -s e^T
    G_z^-1 (H_z dz/dp + H_p), every matrix by ``jax.jacfwd``; for a random weighting of the
    irregularity at every angle (any cotangent the allocation's metrics give), w.r.t. the 30
    errors of a joint of the paper's tolerances.  Both are exact first derivatives at the
    same roots, so they differ by the round-off of the linear algebra (G_z's condition
    number times 1e-16; measured 4.4e-14 of the largest entry against the dense program it
    replaced, 16 joints at 128 angles), far inside the 1e-7 of the largest entry issue 18
    asks of a new engine; a missing term (the root's motion, or G_z's change along the
    rate) changes entries by O(1) of their size.  The values of r equal the sweep's."""
    from rzeppa_jax import montecarlo as mc
    from rzeppa_jax import qs_batched, qs_roots
    from rzeppa_jax.errors import errors_from_flat
    from rzeppa_jax.kinematics import TWIST, make_model
    from rzeppa_jax.state import STATE_SCALE

    params, spec = rz.JointParams(), mc.ToleranceSpec.paper()
    settings = rz.QuasiStaticSettings(samples_per_revolution=32, chains=4)
    beta = 15 * rz.DEG
    flat = errors_to_flat(spec.sample(jax.random.key(11), 0))
    weights = jax.random.normal(jax.random.key(12), (32,))
    theta = qs_batched.angles(settings).reshape(-1)
    g = settings._residual
    model_of = lambda e: make_model(params, errors_from_flat(e), beta)  # noqa: E731

    @jax.jit
    def both(flat):
        r_sweep, ok, z, jac = settings.roots_batch(jax.vmap(model_of)(flat[None]))
        z, jac = z[0], jac[0]

        def y(e):
            r = qs_roots.rates_at_roots(g, model_of(e), theta, z, jac)
            return weights @ r, r

        (_, r), grad = jax.value_and_grad(y, has_aux=True)(flat)

        def forward(th, zz, jj):  # the theorem, forward mode only
            gz = jj[:, :-1]
            v = -jnp.linalg.solve(gz, jj[:, -1])
            h = lambda x, e: jax.jvp(lambda q: g(q, th, model_of(e)), (x,), (v,))[1] + \
                jax.jvp(lambda t: g(x, t, model_of(e)), (th,), (jnp.ones_like(th),))[1]  # noqa
            g_p = jax.jacfwd(lambda e: g(zz, th, model_of(e)))(flat)
            dz = -jnp.linalg.solve(gz, g_p)
            h_z, h_p = jax.jacfwd(h, argnums=(0, 1))(zz, flat)
            return -STATE_SCALE * jnp.linalg.solve(gz, h_z @ dz + h_p)[TWIST]

        reference = weights @ jax.vmap(forward)(theta, z, jac)
        return r_sweep[0, :-1], ok, r, grad, reference

    r_sweep, ok, r, grad, reference = both(flat)
    assert bool(ok.all())
    scale = float(jnp.max(jnp.abs(reference)))
    assert scale > 0
    assert float(jnp.max(jnp.abs(grad - reference))) <= 1e-7 * scale
    assert float(jnp.max(jnp.abs(r - r_sweep))) <= 1e-12 * float(jnp.max(jnp.abs(r_sweep)))


def test_each_lanes_pass_count_is_its_own_and_the_slow_lanes_finish_compacted():
    """The sweep's pass counts (``qs_batched.Passes``, what ``experiments/flops.py``'s flop
    count and its lockstep factor rest on): a lane's Newton iterates do not depend on the
    other lanes (a converged lane is held, a compacted one iterates as it would have in the
    whole batch), so its passes are the same whichever joint shares its batch -- exactly,
    they are integers.  The whole batch's passes and the compacted batch's together are at
    least the slowest lane's, exactly as many where no lane retried in halves and one
    compacted round took the lanes left (one solve: each loop stops when its last lane
    converges); and the compaction ran: the whole batch stopped before its slowest lane
    converged.  A counter of the batch's passes instead of the lane's fails the first
    check, one of nothing the second and third, a sweep without compaction the last."""
    from rzeppa_jax import montecarlo as mc
    from rzeppa_jax import qs_batched, qs_sweep
    from rzeppa_jax.kinematics import make_model
    from rzeppa_jax.quasistatic import _newton_atol

    params, spec = rz.JointParams(), mc.ToleranceSpec.from_engineering(
        cage_flatness_mm=0.2, inner_groove_inclination_deg=0.5)
    settings = rz.QuasiStaticSettings(samples_per_revolution=32, chains=4)
    xi = jax.vmap(lambda i: spec.standard_sample(jax.random.fold_in(jax.random.key(3), i)))(
        jnp.arange(2))

    @jax.jit
    def passes(xi):
        models = jax.vmap(lambda x: make_model(params, spec.scale(x), 15 * rz.DEG))(xi)
        _, ok, p = qs_sweep.sweep(models, settings, _newton_atol(settings, models))
        return ok, p

    ok_a, a = passes(xi)  # joints 1 and 2
    ok_b, b = passes(jax.tree.map(lambda x: x[jnp.array([0, 0])], xi))  # joint 1 twice
    assert bool(ok_a.all()) and bool(ok_b.all())
    lanes_a, lanes_b = np.asarray(a.lanes), np.asarray(b.lanes)  # (steps, joints, chains)
    np.testing.assert_array_equal(lanes_a[:, 0], lanes_b[:, 0])
    np.testing.assert_array_equal(lanes_b[:, 0], lanes_b[:, 1])
    for p, lanes in ((a, lanes_a), (b, lanes_b)):
        slowest = lanes.max(axis=(1, 2))
        both = np.asarray(p.lockstep) + np.asarray(p.compact) + np.asarray(p.narrow)
        assert np.all(both >= slowest) and np.all(lanes >= 2)
    # joint 2 differs from joint 1: the two batches wait for different lanes somewhere
    assert not np.array_equal(lanes_a[:, 1], lanes_a[:, 0])
    # the start of each batch (no retry there; 8 lanes, compacted into 2 once at most 2 run,
    # and into 1 once 1 does, one round each then) ran its slowest lane's passes
    assert qs_batched.compact_sizes(8) == (2, 1)
    for p, lanes in ((a, lanes_a), (b, lanes_b)):
        assert int(p.lockstep[0]) + int(p.compact[0]) + int(p.narrow[0]) == lanes[0].max()
    # and somewhere the whole batch stopped before its slowest lane converged
    assert np.any(np.asarray(a.lockstep) < lanes_a.max(axis=(1, 2)))


def _fresh_sweep(xi):
    """``qs_sweep.sweep`` of the paper's tolerances' joints ``xi`` (32 angles, 4 chains, 15
    deg), traced anew each call (jax.jit caches the trace of a function: a monkeypatched
    setting must reach a new trace) and run; the contraction and chain-start tests' program."""
    from rzeppa_jax import montecarlo as mc
    from rzeppa_jax import qs_sweep
    from rzeppa_jax.kinematics import make_model
    from rzeppa_jax.quasistatic import _newton_atol

    params, spec = rz.JointParams(), mc.ToleranceSpec.paper()
    settings = rz.QuasiStaticSettings(samples_per_revolution=32, chains=4)

    def run(xi):
        models = jax.vmap(lambda x: make_model(params, spec.scale(x), 15 * rz.DEG))(xi)
        return qs_sweep.sweep(models, settings, _newton_atol(settings, models))
    return jax.jit(run)(xi)


def _paper_joints(key, n):
    """n joints of the paper's tolerances' population (standard samples, key ``key``)."""
    from rzeppa_jax import montecarlo as mc

    spec = mc.ToleranceSpec.paper()
    return jax.vmap(lambda i: spec.standard_sample(jax.random.fold_in(jax.random.key(key), i)))(
        jnp.arange(n))


def test_newtons_contraction_test_ends_earlier_at_the_same_roots(monkeypatch):
    """The batched engine's Newton iteration also stops where the error bound of a
    contraction (``qs_batched.CONTRACTION`` of the tolerance) holds: against the step test
    alone (CONTRACTION = 0 never holds), the same irregularity to 1e-10 of its
    peak-to-peak (both stop within the tolerance, 1e-8 urad, of the root, where round-off of
    G already moves r by ~1e-12 relative), in fewer passes: the step test needs one pass
    after a step of about the tolerance's size only to confirm it, and the contraction test
    drops it wherever the step before contracted, at most of a lane's angles (asserted: at
    a third of them at least; 0 if the test never fires)."""
    from rzeppa_jax import qs_batched

    xi = _paper_joints(5, 2)
    r, ok, p = _fresh_sweep(xi)
    monkeypatch.setattr(qs_batched, "CONTRACTION", 0.0)
    r0, ok0, p0 = _fresh_sweep(xi)
    assert bool(ok.all()) and bool(ok0.all())
    p2p = np.ptp(np.asarray(r0), axis=1)
    assert np.max(np.abs(np.asarray(r) - np.asarray(r0)), axis=1).max() <= 1e-10 * p2p.min()
    lanes = np.asarray(p.lanes)  # (steps, joints, chains): one entry a lane and angle
    assert int(np.sum(p0.lanes)) - int(np.sum(lanes)) >= lanes.size / 3


def test_a_capped_newton_step_is_shortened_to_the_cap():
    """``SolverHints.max_newton_step``: on G(z) = z - z* with the root 1e6 units away, one
    plain Newton pass of the batched engine moves every coordinate by the cap (1e3) in
    proportion, the direction kept (the root's components 1e6 and -5e5: steps 1e3 and -5e2,
    exactly: a linear G has the exact Newton step, scaled once); without the cap, the root."""
    from rzeppa_jax import qs_batched as qb

    root = jnp.array([[1e6, -5e5]])

    def evaluate(z):
        return z - root, jnp.broadcast_to(jnp.eye(2), z.shape + (2,))

    def one_pass(cap):
        z0 = jnp.zeros((1, 2))
        g, jac = evaluate(z0)
        s = qb._PassState(z0, g, jac, jnp.full(1, qb.NEWTON_DAMPING), jnp.ones(1),
                          jnp.zeros(1, bool), jnp.ones(1, jnp.int32), jnp.full(1, jnp.inf))
        return qb._pass(evaluate, True, 8, 1e-10, 1e-8, qb.pivoted_solve, cap)(s).z

    np.testing.assert_allclose(np.asarray(one_pass(1e3)), [[1e3, -5e2]], rtol=1e-9)
    np.testing.assert_allclose(np.asarray(one_pass(None)), np.asarray(root), rtol=1e-9)


def test_a_chain_whose_start_disagrees_is_run_again_from_the_chain_before(monkeypatch):
    """``qs_sweep``'s check of each chain's start (``SolverHints.check_chain_starts``, the
    clearance model's), here forced on for the paper's model (one equilibrium at each angle:
    its chains agree) with chain 2's start reported as not found (``chain_starts``'
    ``started``; unchecked, such a joint is flagged): the check runs chain 2 again from chain
    1's root continued to chain 2's first angle, and the joint converges, with the
    irregularity of the plain sweep (unchecked, no defect) at every angle to 1e-10 of its
    peak-to-peak (two continuations of one root, each within Newton's tolerance, 1e-8 urad,
    of it: r moves by ~1e-12 relative).  The joints and program of the contraction test
    above (one compile, where the persistent cache holds it)."""
    from rzeppa_jax import qs_sweep
    from rzeppa_jax.contact import PaperContact

    xi = _paper_joints(5, 2)
    good_starts = qs_sweep.chain_starts

    def lost_start(models, settings, theta0):
        z, v, started, damped = good_starts(models, settings, theta0)
        return z, v, started.at[:, 2].set(False), damped

    r0, ok0, _ = _fresh_sweep(xi)
    monkeypatch.setattr(PaperContact, "hints", dataclasses.replace(PaperContact.hints,
                                                                   check_chain_starts=True))
    monkeypatch.setattr(qs_sweep, "chain_starts", lost_start)
    r1, ok1, _ = _fresh_sweep(xi)
    assert bool(ok0.all()) and bool(ok1.all())
    np.testing.assert_allclose(np.asarray(r1), np.asarray(r0), rtol=0,
                               atol=1e-10 * float(np.ptp(np.asarray(r0), axis=1).min()))
