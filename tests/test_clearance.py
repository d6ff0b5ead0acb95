"""The clearance contact model (issue 9): one-sided flank and window contacts with play.

Independent truths: the hand statics of one ball (the tangential load per ball T / (6 R)
resolved on the loaded flanks at the pressure angle), global statics (input torque T and the
secondary torque T tan(beta/2), eq. 10), the geometry of an oversized groove (a ball that
cannot reach the inner ring's flank carries no torque), and the paper's model for contrast.
Quasi-static solutions (one program for the statics, one with the inertial loads); the
dynamic-versus-quasi-static and gradient checks are slow (see docs/guides/clearance.md).
"""

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import rzeppa_jax as rz
from rzeppa_jax import cli, metrics, study
from rzeppa_jax.geometry import E_Z, outer_axis
from rzeppa_jax.kinematics import make_model
from rzeppa_jax.params import MM, ClearanceContact

pytestmark = pytest.mark.xdist_group("clearance")  # one worker compiles each program once

ZERO_PLAY = ClearanceContact(radial_clearance=0.0, window_clearance=0.0)
# the pure statics on the per-joint engine (optimistix's solvers): the physics tests' program
# and the reference the batched engine is checked against (``BATCHED``, the same otherwise)
STATICS = rz.QuasiStaticSettings(samples_per_revolution=32, chains=4, inertial=False,
                                 engine="per-joint")
BATCHED = dataclasses.replace(STATICS, engine="batched")
RUNNING = rz.QuasiStaticSettings()  # the default program: shared with `reproduce --quick`


def _cache(settings):
    memo = {}

    def get(contact, errors_key, beta_deg):
        key = (contact, errors_key, beta_deg)
        if key not in memo:
            params = rz.JointParams(contact=contact)
            memo[key] = rz.quasistatic(params, ERRORS[errors_key](), beta_deg * rz.DEG, settings)
        return memo[key]

    return get


ERRORS = {
    "ideal": rz.Errors,
    "flatness": rz.paper_flatness,
    "groove_inclination": rz.paper_groove_inclination,
    "outer_radius_+0.3": lambda: rz.Errors(outer_groove_radius=jnp.zeros(6).at[0].set(0.3 * MM)),
    "inner_radius_-0.3": lambda: rz.Errors(inner_groove_radius=jnp.zeros(6).at[0].set(-0.3 * MM)),
    "groove_radius": rz.paper_groove_radius,  # the paper's own: inner +0.3 mm, shallower
}


def _population_joint(i):
    """Joint i of the paper's tolerances' population (seed 0), as ``rzeppa montecarlo``
    draws it."""
    from rzeppa_jax import montecarlo as mc

    spec = mc.ToleranceSpec.paper()
    return spec.scale(spec.standard_sample(jax.random.fold_in(jax.random.key(0), i)))


ERRORS.update({f"population_{i}": (lambda i=i: _population_joint(i)) for i in (1, 2)})


@pytest.fixture(scope="session")
def statics():
    return _cache(STATICS)


@pytest.fixture(scope="session")
def running():
    return _cache(RUNNING)


def test_flank_forces_match_hand_statics(statics):
    """Ideal joint, beta = 0, zero play, pure statics: each ball's loaded inner and outer
    flanks carry F = T / (6 R sin(alpha) cos(gamma)) and its window 2 F sin(alpha) sin(gamma),
    within 1 % (the issue's tolerance).  Measured 0.84 % (0.5 % with the earlier, 2x stiffer
    flanks): under load the ball rolls up the conforming flanks (the outer ring twists by 239
    urad, 11 um at the ball, against a flank radius only 0.4 mm larger than the ball's), so the
    contact angle moves from alpha, which the hand statics of the rigid geometry leave out."""
    p = rz.JointParams(contact=ZERO_PLAY)
    res = statics(ZERO_PLAY, "ideal", 0.0)
    f_hand = float(p.nominal_flank_load)
    flank = np.asarray(res.obs.flank_force)  # (n, 6, [inner -, inner +, outer -, outer +])
    np.testing.assert_allclose(flank[..., 0], f_hand, rtol=1e-2)
    np.testing.assert_allclose(flank[..., 3], f_hand, rtol=1e-2)
    # the other flanks open: with zero play they touch, but the load moves the ball away (to
    # second order at alpha = 45 deg), so they carry nothing measurable
    assert np.max(flank[..., [1, 2]]) < 1e-3 * f_hand
    cage_hand = 2 * f_hand * np.sin(p.pressure_angle) * np.sin(p.groove_inclination)
    np.testing.assert_allclose(-np.asarray(res.obs.ball_cage_force), cage_hand, rtol=1e-2)
    # each ball carries a sixth of the torque: exact by symmetry (round-off only)
    np.testing.assert_allclose(np.asarray(res.obs.ball_torque), p.torque / 6, rtol=1e-9)


@pytest.mark.parametrize("case", ["ideal", "flatness"])
def test_global_statics(statics, case):
    """Default play, beta = 15 deg, pure statics.  The whole joint's moment balance
    M_inner + M_outer + T_in e_z - T a = 0 holds at every angle (the bearings, the cage's
    spherical joint and every contact force act through O or between parts, so nothing else
    enters) within 1e-8 N m, the Newton residual (measured 2e-10 against loads of 50 N m);
    over the revolution the mean input torque is T (the stored energy returns; measured
    5e-8 relative, allowed 1e-6) and the mean in-plane bearing moments are T tan(beta/2),
    eq. 10 (measured 1.6e-6 relative under the flatness error, allowed 1e-5; the paper's
    model is held to 1e-3 on its dynamic path, tests/test_physics.py)."""
    c = ClearanceContact()
    res = statics(c, case, 15.0)
    p = rz.JointParams(contact=c)
    t_in = np.asarray(res.obs.input_torque)
    balance = (np.asarray(res.obs.inner_bearing_moment) + np.asarray(res.obs.outer_bearing_moment)
               + t_in[:, None] * np.asarray(E_Z) - p.torque * np.asarray(outer_axis(res.beta)))
    assert np.max(np.linalg.norm(balance, axis=-1)) < 1e-8
    np.testing.assert_allclose(float(metrics.mean(res.obs.input_torque)), p.torque, rtol=1e-6)
    inner, outer = metrics.inplane_moments(res)
    c2 = p.torque * np.tan(7.5 * rz.DEG)
    np.testing.assert_allclose(float(metrics.mean(inner)), c2, rtol=1e-5)
    np.testing.assert_allclose(float(metrics.mean(outer)), c2, rtol=1e-5)


def test_the_nominal_joint_is_the_batchs_first_without_its_errors():
    """``qs_sweep.nominal``, where the batched engine's chains start on this model: the
    batch's first joint with every error zero is the ideal joint of the same params and
    articulation, leaf for leaf (the same arithmetic on the same inputs: exactly)."""
    from rzeppa_jax import qs_sweep

    params = rz.JointParams(contact=ClearanceContact())
    beta = 12.0 * rz.DEG
    models = jax.tree.map(lambda *x: jnp.stack(x), *[
        make_model(params, ERRORS[k](), beta) for k in ("flatness", "population_1")])
    got, want = qs_sweep.nominal(models), make_model(params, rz.Errors(), beta)
    assert jax.tree.structure(got) == jax.tree.structure(want)
    for a, b in zip(jax.tree.leaves(got), jax.tree.leaves(want)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_batched_engine_finds_the_per_joint_roots(statics):
    """Monte Carlo's batched engine (``qs_batched``: each chain started by Newton from the
    nominal joint's root there, then Newton with steps capped at ``MAX_NEWTON_STEP``) on the
    ideal joint,
    the paper's flatness error (balls lifting off in their play) and two joints of the
    paper's tolerances' population (where the engine's own damped start "converged" to
    points 0.2-3.8 peak-to-peaks off, measured), default play, 15 deg, pure statics: the
    irregularity of the per-joint engine's sweep (the same equations by
    optimistix's solvers, trust region from every predictor) at every angle to 1e-6 of its
    peak-to-peak.  Both stop at Newton's step test, 1e-4 units (``NEWTON_ATOL``) in the
    balls' soft directions, against a twist that moves by ~1e2 units over the revolution
    (the flatness case): the rates at two such roots agree to ~1e-6 of the excursion
    (measured 3e-9 on 64 joints of the paper's tolerances, inertial loads on).  Without the
    cap a loose ball's step (G over the 1e3 N/m of its regularising springs) threw a lane to
    a false root 15 rad away; without the trust-region start the damped search stopped at
    |G| = 0.5 N m.  The same for the refined extrema's sweep (below)."""
    c = ClearanceContact()
    params = rz.JointParams(contact=c)
    cases = ("ideal", "flatness", "population_1", "population_2")
    models = jax.tree.map(lambda *x: jnp.stack(x), *[
        make_model(params, ERRORS[k](), 15.0 * rz.DEG) for k in cases])
    assert BATCHED.batched_engine(models)
    r, ok = jax.jit(BATCHED.irregularity_batch)(models)
    assert np.all(np.asarray(ok))
    refs = [np.asarray(statics(c, k, 15.0).irregularity) for k in cases]
    # and the refined extrema's sweep (``qs_extrema``, the allocation's check), which starts
    # its chains itself: with the damped start it read 212 % for a joint of 0.035 % (measured)
    refined = dataclasses.replace(BATCHED, refine=True)
    r_x, ok_x, hi, lo = jax.jit(refined.extremes_batch)(models)
    assert np.all(np.asarray(ok_x))
    for i, case in enumerate(cases):
        scale = np.ptp(refs[max(i, 1)])  # the ideal joint's is round-off: the flatness case's
        for got in (r, r_x):
            np.testing.assert_allclose(np.asarray(got[i]), refs[i], rtol=0, atol=1e-6 * scale,
                                       err_msg=case)
    # the flatness case's refined extrema are those of the per-joint sweep at the refinement's
    # 8 steps an interval (256 angles) where its extrema lie in a refined interval (they do:
    # within refine_margin of the sampled extreme), to the same 1e-6 (Newton's tolerance)
    dense = np.asarray(rz.quasistatic(params, ERRORS["flatness"](), 15.0 * rz.DEG,
                                      dataclasses.replace(STATICS, samples_per_revolution=256)
                                      ).irregularity)
    np.testing.assert_allclose([float(hi[1]), float(lo[1])], [dense.max(), dense.min()],
                               rtol=0, atol=1e-6 * np.ptp(refs[1]))


# a fresh joint of the clearance allocation's check (P99 <= 0.1 % at 15 deg, default play,
# seed 1000003, joint 733): its tolerances (U[-t, t] in each error) and standard sample
CHAIN_START_TOLERANCES = dict(
    cage_flatness_mm=0.06806218947200945, inner_groove_radius_mm=0.01,
    outer_groove_radius_mm=0.01, inner_groove_inclination_deg=0.1260654438422184,
    outer_groove_inclination_deg=0.14198921564494643)
CHAIN_START_XI = [
    0.02670668, -0.77265239, -0.94417538, 0.82530811, -0.30692045, 0.74290674, -0.9978274,
    -0.93588893, -0.61775907, 0.03748643, -0.14871746, -0.8265459, 0.9823694, -0.50495131,
    0.92493294, 0.54490247, -0.2046463, 0.2341953, 0.56497213, -0.81244446, 0.59992329,
    0.13935829, 0.14072385, 0.80269378, 0.75726326, 0.46737257, -0.2093843, 0.03866423,
    -0.74345379, -0.8409404]


@pytest.mark.slow  # stage 2: two batched and two per-joint clearance programs (~6 min cold)
def test_each_chain_start_agrees_with_the_chain_before_it():
    """A joint with two equilibria at a chain start (270 deg, default settings: 128 angles, 8
    chains, inertial loads): started from the ideal kinematics there, the chain landed on the
    other one (measured before ``qs_sweep``'s check: the batched sweep flagged the joint, its
    refined sweep read a peak-to-peak of 3.2 % and the per-joint engine 16.7 %, at 128 and at
    1,024 angles).  With the check, the batched sweep and the refined one converge and read,
    at every angle, the irregularity of one chain turning through the whole revolution from
    0 deg (the per-joint engine, optimistix's solvers, chains = 1: no start but the first),
    to 1e-6 of its peak-to-peak (Newton's step test in the balls' soft directions, as in
    ``test_batched_engine_finds_the_per_joint_roots``); so does the per-joint engine at its
    default settings, which runs one chain where the contact model asks for the check."""
    from rzeppa_jax import montecarlo as mc
    from rzeppa_jax.errors import errors_from_flat

    params = rz.JointParams(contact=ClearanceContact())
    spec = mc.ToleranceSpec.from_engineering(**CHAIN_START_TOLERANCES)
    errors = spec.scale(errors_from_flat(jnp.asarray(CHAIN_START_XI)))
    models = jax.tree.map(lambda x: jnp.stack([x]), make_model(params, errors, 15.0 * rz.DEG))
    r, ok = jax.jit(RUNNING.irregularity_batch)(models)
    r_x, ok_x, _, _ = jax.jit(dataclasses.replace(RUNNING, refine=True).extremes_batch)(
        models)
    ref = np.asarray(rz.quasistatic(params, errors, 15.0 * rz.DEG,
                                    dataclasses.replace(RUNNING, chains=1, engine="per-joint")
                                    ).irregularity)
    # and the per-joint engine asked for its default 8 chains runs one on this model
    per_joint = rz.quasistatic(params, errors, 15.0 * rz.DEG,
                               dataclasses.replace(RUNNING, engine="per-joint")).irregularity
    assert bool(ok[0]) and bool(ok_x[0])
    for got in (r[0], r_x[0], per_joint):
        np.testing.assert_allclose(np.asarray(got), ref, rtol=0, atol=1e-6 * np.ptp(ref))


@pytest.mark.slow  # stage 2: the running clearance sweep's program (~3.5 min cold)
def test_oversized_groove_carries_no_preload(running):
    """An outer groove 0.3 mm deeper (its medial radius +0.3 mm) or an inner groove 0.3 mm
    deeper (-0.3 mm) leaves its ball loose.  Not the paper's own case (inner +0.3 mm, which is
    shallower: an interference, next test): the sign that opens the groove.  With the paper's
    springs it is a 0.3 mm interference fit (88 kN, measured).  Here (bounds from what a
    preload would be, not from the measured values):
    - the peak contact force of any ball stays below what a penetration of only 10 um of one
      inner flank carries, k (10 um)^(3/2) = 1.3 kN (measured 1.49 x the ideal joint's peak,
      the five remaining balls sharing the torque): whatever preload is left is under 10 um
      of the 280 um the springs take up;
    - the loose ball carries < 1 % of a sixth of the torque (measured 0.05 %): held only by
      the regularising spring of 1e3 N/m, whose force over the whole error and play
      (0.32 mm) is 0.32 N, 0.014 N m at the groove radius, 0.17 % of a sixth;
    - the other five carry the whole torque (1 %: the loose ball's share and the inertial
      loads of steady rotation, 2e-5, docs/guides/clearance.md)."""
    c = ClearanceContact()
    p = rz.JointParams(contact=c)
    ideal = running(c, "ideal", 15.0)
    peak_ideal = float(np.max(study.contact_forces_per_ball(c, ideal.obs)))
    for case in ("outer_radius_+0.3", "inner_radius_-0.3"):
        res = running(c, case, 15.0)
        per_ball = study.contact_forces_per_ball(c, res.obs)
        assert np.max(per_ball) < float(p.k_flank(-1.0)) * (10e-6) ** 1.5, (
            case, np.max(per_ball), np.max(per_ball) / peak_ideal)
        share = np.abs(np.asarray(res.obs.ball_torque)[:, 0])
        assert np.max(share) < 0.01 * 50.0 / 6, (case, np.max(share))
        # ... and the other five carry the whole torque between them
        others = np.mean(np.sum(np.asarray(res.obs.ball_torque)[:-1, 1:], axis=-1))
        np.testing.assert_allclose(others, 50.0, rtol=1e-2)


def test_papers_shallow_groove_is_an_interference(statics):
    """The paper's groove radius case (inner groove 0, medial radius +0.3 mm) is the sign
    that makes the groove shallower: 0.3 mm against 20 um of play, an interference fit.  At
    beta = 0, pure statics, the ball's four flank forces follow from the gothic-arch geometry
    alone: the ball centre moves radially by v until the two inner flanks (their centres
    moved out by 0.3 mm) and the two outer ones balance, each flank's penetration the exact
    |ball - flank centre| - (rho - R_ball) - gap and its force k delta^(3/2) (the model's k).
    The mean of each ring's two flanks (the torque's +-340 N cancels in it to second order,
    (340 / 47,700)^2 ~ 5e-5) equals that hand statics within 1e-3: measured 47.7 kN per flank
    (the issue's ~102 kN was with the earlier flanks, twice as stiff: F ~ k at a given
    penetration)."""
    from scipy.optimize import brentq

    c = ClearanceContact()
    p = rz.JointParams(contact=c)
    res = statics(c, "groove_radius", 0.0)
    ff = np.asarray(res.obs.flank_force)[:, 0, :]  # ball 0: [inner -, inner +, outer -, outer +]
    al, rb = float(p.pressure_angle), float(p.ball_radius)
    a = (float(c.conformity) - 1.0) * rb  # rho - R_ball
    gap = 0.5 * float(c.radial_clearance) * np.cos(al)
    k_in, k_out, d = float(p.k_flank(-1.0)), float(p.k_flank(1.0)), 0.3e-3

    def forces(v):  # radial offset v of the ball centre: inner / outer flank force, balance
        d_in = np.hypot(a * np.sin(al), a * np.cos(al) + d - v)
        d_out = np.hypot(a * np.sin(al), a * np.cos(al) + v)
        f_in = k_in * max(d_in - a - gap, 0.0) ** 1.5
        f_out = k_out * max(d_out - a - gap, 0.0) ** 1.5
        return f_in, f_out, (f_in * (a * np.cos(al) + d - v) / d_in
                             - f_out * (a * np.cos(al) + v) / d_out)

    f_in, f_out, _ = forces(brentq(lambda v: forces(v)[2], 0.0, d, xtol=1e-15))
    np.testing.assert_allclose(ff[:, :2].mean(axis=1), f_in, rtol=1e-3)
    np.testing.assert_allclose(ff[:, 2:].mean(axis=1), f_out, rtol=1e-3)
    assert f_in > 100 * float(p.nominal_flank_load)  # an interference, not a load share


@pytest.mark.parametrize("case", ["flatness", "groove_inclination"])
@pytest.mark.slow  # stage 2: uses the running clearance sweep
def test_lift_off_is_smooth(running, case):
    """Under the paper's flatness and inclination errors balls lose contact with the inner
    ring (its force below 1 % of the nominal) over parts of the revolution, and they unload
    continuously.  The bounds are those of a Hertz contact F = k delta^(3/2) whose approach
    varies as one harmonic of order n <= 4 over the revolution (these joints' loads vary
    mostly at orders 1-3), sampled at d = 2 pi / 128:
    - one sample from an onset the force is below (n d)^(3/2) = 8.8 % of the ball's peak
      (delta rises from zero at most as delta_peak n d); measured <= 3.4 %;
    - no step between neighbours exceeds 0.93 n d = 18 % of the peak (the largest slope of
      (sin)^(3/2) relative to its peak, 1.5 max(sqrt(s) cos) = 0.93, for an approach that just
      reaches zero or below); measured <= 8.6 %.
    A contact law with a jump at onset fails the first."""
    c = ClearanceContact()
    p = rz.JointParams(contact=c)
    res = running(c, case, 15.0)
    g = np.asarray(res.obs.ball_groove_force)
    closed = g > study.LOST_FRACTION * float(p.nominal_flank_load)
    n_edges = 0
    for j in range(6):
        peak = g[:, j].max()
        edges = np.flatnonzero(closed[:-1, j] != closed[1:, j])
        n, d = 4, 2 * np.pi / res.samples_per_revolution
        for i in edges:
            assert max(g[i, j], g[i + 1, j]) < (n * d) ** 1.5 * peak, (j, i, g[i : i + 2, j])
        assert np.max(np.abs(np.diff(g[:, j]))) < 0.93 * n * d * peak
        n_edges += len(edges)
    assert n_edges >= 4  # measured 14 (flatness), 8 (inclination): lift-off does happen
    # and the contact record names the same intervals
    rec = study.contact_record(res, p)
    assert sum(len(iv) for iv in rec["groove_contact_lost_deg"]) >= 2


@pytest.mark.slow  # stage 2: uses the running clearance sweep
def test_clearance_from_config_in_summary(tmp_path, running):
    """`[contact] model = "clearance"` from TOML reaches the model (the summary's peak contact
    force is the one of the same quasi-static program's run, to round-off) and the summary
    names the model; the paper's default reports its own peak (spring forces)."""
    ref = running(ClearanceContact(), "outer_radius_+0.3", 15.0)
    cfg = tmp_path / "clearance.toml"
    cfg.write_text('[joint]\narticulation_deg = 15\n[contact]\nmodel = "clearance"\n'
                   "radial_clearance_mm = 0.02\nwindow_clearance_mm = 0.01\nconformity = 1.04\n"
                   "[errors]\nouter_groove_radius_mm = [0.3, 0, 0, 0, 0, 0]\n"
                   '[solver]\nmethod = "quasistatic"\n')
    out = tmp_path / "run"
    assert cli.main(["simulate", "--config", str(cfg), "--out", str(out), "--quiet"]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["contact_model"] == "clearance"
    expected = float(np.max(study.contact_forces_per_ball(ClearanceContact(), ref.obs)))
    assert abs(s["peak_contact_force_N"] / expected - 1) < 1e-9
    # the peak Hertz pressure p_0 = 3 F / (2 pi a b) of the most loaded contact of each kind,
    # its ellipse from that contact's own force (round-off only: same program, same forces)
    p = rz.JointParams(contact=ClearanceContact())
    flank = np.asarray(ref.obs.flank_force)
    forces = {"inner_flank": (p.flank_contact(-1.0), flank[..., :2].max()),
              "outer_flank": (p.flank_contact(1.0), flank[..., 2:].max()),
              "cage_window": (p.window_contact, np.abs(np.asarray(ref.obs.ball_cage_force)).max())}
    p0 = {}
    for name, (contact, force) in forces.items():
        a, b = (float(x) for x in contact.semi_axes(force))
        p0[name] = 3 * force / (2 * np.pi * a * b) / 1e6
    assert abs(s["peak_contact_pressure_MPa"] / max(p0.values()) - 1) < 1e-9
    run = json.loads((out / "run.json").read_text())
    assert run["config"]["contact"] == {"model": "clearance", "radial_clearance_mm": 0.02,
                                        "window_clearance_mm": 0.01, "conformity": 1.04}


@pytest.mark.parametrize("case", ["ideal", "flatness"])
def test_clearance_eom_matches_autodiff_lagrangian(case):
    """The clearance model's hand-written equations (Newton for each free ball in the turning
    inner-ring frame, J_o for the twist, the cage's tilt) equal eq. (9) derived by jax.hessian
    of L = T - V, at a random state with contacts closed and open and every Coriolis and
    centripetal term active: two exact derivations, round-off agreement (1e-12, as for the
    paper's model in tests/test_dynamics.py)."""
    from rzeppa_jax.contact import clearance
    from rzeppa_jax.dynamics import accelerations, lagrangian_accelerations, make_model

    p = rz.JointParams(contact=ClearanceContact())
    model = make_model(p, rz.PAPER_CASES[case](), 15 * rz.DEG)
    th = 0.7
    qk, _, _ = clearance.kinematic_reference(model, th)
    q = qk + jax.random.normal(jax.random.key(0), (clearance.NQ,)) * 2e-4  # ~9 um at the balls
    qd = jax.random.normal(jax.random.key(1), (clearance.NQ,)) * 0.1
    t = jnp.asarray(th / p.omega_in)
    a = jax.jit(accelerations)(model, q, qd, t)
    ref = jax.jit(lagrangian_accelerations)(model, q, qd, t)
    np.testing.assert_allclose(a, ref, rtol=1e-12, atol=1e-12 * float(jnp.max(jnp.abs(ref))))
    # the state does mix open and closed flanks
    x = clearance.positions(model, q, t)
    pen = np.asarray(clearance.flank_penetrations(model, x[0], x[1]))
    assert np.any(pen > 0) and np.any(pen < 0)


@pytest.mark.slow  # ~4 min: a dynamic run of the clearance model over 4 revolutions (run by hand)
@pytest.mark.skip(reason=(
    "open (issue 25): since the flanks got their elliptic Hertz stiffness the dynamic run never "
    "becomes periodic (8 revolutions from the start: mean speed offset -1.3e-6 .. +2.5e-5 per "
    "revolution, orders 1-3 scatter +-3 %, order 4 +-50 %; averaged over them order 3 is 5 % "
    "and order 4 25 % below the quasi-static path), so a one-revolution comparison passes or "
    "fails with the round-off: it failed (+3.2 / -5.3 / -43 %) and, after a change that only "
    "reordered floating-point operations, passed in CI. A check of a non-periodic motion needs "
    "another form; see docs/guides/clearance.md"))
def test_dynamic_matches_quasistatic_under_lift_off(running):
    """Paper's flatness error, 15 deg, where balls lose and regain contact: the time
    integration agrees with the quasi-static path on the dominant orders 2, 3 and 4 within 4 %
    (measured 1.5 %, 0.5 %, 2.6 %) once the start-up transient has died out.  That takes
    longer than with the paper's springs: the revolution-to-revolution change in order 2 was
    10 % between the 3rd and 4th revolution, so three settle revolutions, not one (a loaded
    ball is held across its contact normals only by the flank conformity, undamped in a
    frictionless model)."""
    c = ClearanceContact()
    p = rz.JointParams(contact=c)
    qs = running(c, "flatness", 15.0)
    dyn = rz.simulate(p, rz.paper_flatness(), 15 * rz.DEG,
                      rz.SolverSettings(samples_per_revolution=128, settle_revolutions=3,
                                        max_steps=80_000))
    a_d = np.asarray(metrics.order_amplitudes(dyn.irregularity, 128, 6))
    a_q = np.asarray(metrics.order_amplitudes(qs.irregularity, 128, 6))
    np.testing.assert_allclose(a_d[2:5], a_q[2:5], rtol=0.04)
    # smooth lift-off does not break the integrator: no step-size collapse
    assert int(dyn.num_rejected_steps) < 0.1 * int(dyn.num_steps)


@pytest.mark.slow  # stage 2: the allocation's program on the clearance model (its own compile)
def test_implicit_gradient_matches_finite_differences():
    """d(RMS irregularity)/d(cage flatness) of the clearance model, by implicit
    differentiation as the allocation computes it (``SampleEvaluator``: the batched engine's
    sweep, then the gradient at its roots), at the ideal joint (15 deg, every contact in one
    state over the whole revolution), against central differences of the per-joint engine's
    values combined by Richardson extrapolation from h = 2e-9 and 1e-9 m.  The per-joint
    engine's Newton ends one step past its step test (roots to round-off); the batched
    engine's contraction test stops within ~1e-5 units of the root, noise that h = 1e-9 m (a
    change of the state of ~0.02 units) turns into ~5e-4 of a difference (measured with the
    batched engine's values: 1.3e-5 and 5.9e-5 of the largest entry after the extrapolation,
    past the 2e-5 allowed), while the gradient at such a root moves by ~1e-7 (root error over
    the path's 1e2 units).  Plain central differences
    converge as h^2 here (measured on a variant of the contact law faded in over 100 nm, since
    reverted: 1.3e-4 at 1e-9, 5.1e-4 at 2e-9 of the largest component, ~1e-6 after the
    extrapolation); allowed 2e-5.  And under the paper's flatness error, where balls lift off
    (below)."""
    from rzeppa_jax import allocate as al
    from rzeppa_jax.errors import errors_to_flat

    p = rz.JointParams(contact=ClearanceContact())
    ev = al.SampleEvaluator(p, rz.QuasiStaticSettings(), "rms")
    values = al.SampleEvaluator(p, rz.QuasiStaticSettings(engine="per-joint"), "rms")

    def check(x0, h, entries=range(6)):
        """gradient w.r.t. the flatness ``entries``, and Richardson-combined central
        differences from h and h / 2, from one batch: x0, then +-h, +-h/2 on each entry."""
        entries = list(entries)
        rows = [x0]
        for step in (h, h / 2):
            for sign in (1, -1):
                for i in entries:
                    x = x0.copy()
                    x[i] += sign * step  # cage_flatness: the first six entries
                    rows.append(x)
        _, g, ok = ev.at_errors(np.stack(rows[:1]), 15 * rz.DEG)
        y, _, ok_fd = values.at_errors(np.stack(rows), 15 * rz.DEG)
        assert ok.all() and ok_fd.all()
        f = y[1:].reshape(2, 2, len(entries))
        central = (f[:, 0] - f[:, 1]) / (2 * np.array([h, h / 2]))[:, None]
        return g[0, entries], (4 * central[1] - central[0]) / 3

    # the ideal joint is six-fold symmetric (each window's error is another's turned by
    # 60 deg), so two windows stand for all six there: 9 joints (3 chunks), not 25 (7), of
    # the clearance model's slowest program (CI's time); the lift-off state, where the
    # windows differ, keeps all six
    g, fd = check(np.zeros(30), 2e-9, entries=(0, 1))
    scale = np.max(np.abs(g))
    assert scale > 0
    assert np.max(np.abs(fd - g)) < 2e-5 * scale, np.abs(fd - g) / scale
    # under lift-off (the paper's flatness error): one sampled angle sits within nanometres
    # of a contact onset, where the irregularity is ~1e5 x more sensitive than elsewhere and
    # curves sharply (per-angle JVP against central differences: 0.14 % off at h = 1e-9,
    # 2.3 % at 4e-9, i.e. ~h^2 on a nm scale), so the steps are halved again: Richardson from
    # h = 1e-9 and 5e-10 (noise ~1e-14 relative / h: far below): measured 2.1e-5 of the
    # largest entry (of the mean square; four entries below 2e-6); allowed 1e-4
    g_flat, fd = check(np.asarray(errors_to_flat(rz.paper_flatness())), 1e-9)
    assert np.all(np.isfinite(g_flat))
    scale = np.max(np.abs(g_flat))
    err = np.abs(fd - g_flat) / scale
    print("lift-off state: |FD - gradient| / largest =", err)
    assert np.max(err) < 1e-4, err
