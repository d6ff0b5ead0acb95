"""Exact sensitivities (issue 5): reverse mode through diffeqsolve against central finite
differences and the Taylor remainder, the six-fold symmetry of the first-order excitation at
the ideal joint, finiteness at large errors, and the CLI.

Every value and gradient comes from one compiled program (``sensitivity._value_and_grad``,
shared by all metrics through its weight vector), so this module compiles once."""

import json
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

import rzeppa_jax as rz
from rzeppa_jax import sensitivity as sz

# one worker runs every test that uses the compiled reverse-mode program (~3 min to compile)
pytestmark = pytest.mark.xdist_group("sensitivity")

BETA = 15 * rz.DEG
CASES = ("flatness", "groove_radius", "groove_inclination")
# Natural unit of each of the 30 entries (flatness and radii in mm, inclinations in deg):
# directions and steps are drawn in these units so that every entry moves comparably.
UNITS = np.concatenate([np.full(18, rz.MM), np.full(12, rz.DEG)])


@pytest.fixture(scope="module")
def base(dyn_gradient):
    """The RMS irregularity and its gradient at the paper's three error states (15 deg,
    BETA; each run once per worker, tests/conftest.py)."""
    return {c: dyn_gradient(c) for c in CASES}


# Round-off noise of one evaluation of the RMS (experiments/forward_noise.py, second
# differences along a line of 1e-13 m steps): 2.8e-17 (flatness), 3.7e-17 (radius), 1.8e-17
# (inclination), 8e-14 .. 1.3e-12 of the value.  (Before the springs were evaluated at
# ``dynamics.accurate_deflections`` it was 2.7e-14 / 7.6e-15 / 8.3e-15, 1000x more: the
# position differences' round-off in the kN spring forces.)
#
# Largest step of the Taylor test per state, in units of d (one mm or deg per entry, |d| ~ 5.5).
# Under the flatness and inclination errors one ball almost unloads (~0.2 N and ~2 N of 188 N,
# tests/test_robustness.py), where Hertz stiffness vanishes: the metric's curvature changes
# over tens of nm of error, so the remainder is quadratic only for steps below that
# (measured: inclination from 4e-6 gives ratios 1.77, 3.37, 3.92, 4.01; from 1e-6 the last
# three).  The smallest remainders (~1e-13) stay 1e3x above the noise.
TAYLOR_START = {"flatness": 4e-6, "groove_radius": 4e-6, "groove_inclination": 1e-6}


# Central-difference step per state [m or rad], from the measured trade-off
# (experiments/fd_small_entries.py, Richardson from h and h/2; worst relative deviation of the
# entries above 1e-4 of the largest at h = 5e-10 / 2e-9 / 1e-8; docs/guides/sensitivity.md):
#   flatness     2.4e-4 / 4.8e-4 / 3.3e-3 (truncation)
#   radius       1.2e-2 (round-off) / 2.7e-3 (round-off) / 5.6e-4 (round-off; the test's own
#                runs gave 6.5e-4 and 7.3e-4), and 2.6e-4 at 2e-8, 3.3e-4 at 4e-8 (this
#                test at 2e-8 with the CLI's XLA flag, rzeppa_jax/_xla.py: 3.9e-4)
#   inclination  4.5e-4 / 1.3e-4 / 4.1e-3 (truncation)
# Truncation: under the flatness and inclination errors the metric curves on the ~50 nm scale
# on which one ball unloads (above); round-off: ~1.5 x 3e-17 / h against entries down to 2e-5
# per m or rad (the radius state's metric and gradient are 10x smaller and every ball stays
# loaded, so there the step can be 10x longer).
FD_STEP = {"flatness": 2e-9, "groove_radius": 2e-8, "groove_inclination": 2e-9}
N_TAYLOR = 5  # f(x) and the four Taylor steps
N_PERTURBED = N_TAYLOR + 4 * 30  # the ``perturbed`` batch: x, Taylor steps, +-h and +-h/2


def _taylor_direction():
    return np.random.default_rng(1).standard_normal(30) * UNITS


def _taylor_steps(case):
    return TAYLOR_START[case] * 0.5 ** np.arange(N_TAYLOR - 1)


def rms(rows):
    return np.asarray(rows) @ np.asarray(sz.Metric("rms").weights())


def _richardson(values, h):
    """Central differences at h and h/2 of the 120 perturbed values (+-h, +-h/2 per entry),
    combined by Richardson extrapolation: the 30-entry gradient."""
    f = np.asarray(values).reshape(2, 2, 30)
    central = (f[:, 0] - f[:, 1]) / (2 * np.array([h, h / 2]))[:, None]
    return (4 * central[1] - central[0]) / 3


@pytest.fixture(scope="module")
def perturbed(params):
    """Every metric (``sz.metric_vector`` rows; ``rms`` below selects the RMS) at every point
    the Taylor and the finite-difference tests of a case need: x, the four Taylor steps, then
    x +- h e_i and x +- h/2 e_i (i = 1..30), in one call of one vmapped forward program
    (``sz.batched_metric_vector``: the very function the gradient program differentiates, the
    same constant-step simulation and metrics).  The batch shape is part of
    a compiled program, so one batch of 125 per case serves both tests with one compile.
    Constant steps run in lockstep: a batch costs about 0.2 s per member here."""
    f = sz.batched_metric_vector(params, BETA)  # every metric: one program (rows @ weights)
    cache = {}

    def get(case):
        if case not in cache:
            x0 = np.asarray(sz._flatten(rz.PAPER_CASES[case]()))
            h = FD_STEP[case]
            taylor = x0 + _taylor_steps(case)[:, None] * _taylor_direction()
            fd = x0 + np.concatenate([np.eye(30) * hh * sign for hh in (h, h / 2)
                                      for sign in (1, -1)])
            batch = np.concatenate([x0[None], taylor, fd])
            assert batch.shape == (N_PERTURBED, 30)  # the design test reuses this program
            cache[case] = np.asarray(f(jnp.asarray(batch)))
        return cache[case]

    return get


@pytest.mark.parametrize("case", CASES)
@pytest.mark.slow  # stage 2: compiles the reverse-mode program (~2.5 min cold, measured)
def test_taylor_remainder_is_quadratic(base, perturbed, case):
    """|f(x + s d) - f(x) - s d . grad f| divides by 4 (within 20 %) at each of three halvings
    of s, along a random direction d (one mm or deg per entry, normal), at the paper's three
    error states: the gradient is the derivative of the very function evaluated, to second
    order, in every direction at once."""
    g = np.asarray(sz._flatten(base[case].errors))
    d, eps = _taylor_direction(), _taylor_steps(case)
    f = rms(perturbed(case)[:N_TAYLOR])
    rem = np.abs(f[1:] - f[0] - eps * (g @ d))
    ratios = rem[:-1] / rem[1:]
    print(f"\n{case}: remainders {rem}, ratios {ratios}")
    assert np.all(np.abs(ratios - 4.0) < 0.8), ratios


@pytest.mark.parametrize("case", CASES)
@pytest.mark.slow  # stage 2: the reverse-mode program's tests go together
def test_every_gradient_entry_matches_central_differences(base, perturbed, case):
    """All 30 entries against central differences of the same metric: within 1e-3 relative,
    or 1e-9 absolute (per m or rad, the gradient's own units) where an entry is ~0.  Richardson
    extrapolation of central differences at h and h/2 (FD_STEP).  Measured: every entry within
    4.8e-4 (flatness), 1.3e-4 (inclination) relative, including the smallest, 1e-4 .. 1e-3 of
    the largest; radius 2.6e-4 .. 3.9e-4 at its step (experiments/fd_small_entries.py, and this
    test with the CLI's XLA flag; 6.5e-4 .. 7.3e-4 at 1e-8, where round-off limited).  The
    120 perturbed runs go through one vmapped program (the ``perturbed`` fixture)."""
    g = np.asarray(sz._flatten(base[case].errors))
    fd = _richardson(rms(perturbed(case)[N_TAYLOR:]), FD_STEP[case])
    dev = np.abs(fd - g)
    rel = dev / np.abs(g)
    print(f"\n{case}: max relative deviation {rel.max():.2e} (entry "
          f"{sz.entry_names()[int(np.argmax(rel))]}), smallest entry {np.abs(g).min():.3g} "
          f"per m or rad, largest {np.abs(g).max():.3g}")
    bad = dev >= np.maximum(1e-3 * np.abs(g), 1e-9)
    assert not bad.any(), [(sz.entry_names()[i], fd[i], g[i]) for i in np.flatnonzero(bad)]


@pytest.mark.parametrize("metric", [sz.Metric("order", order=2),
                                    sz.Metric("smooth_peak_to_peak")],
                         ids=["order_2", "smooth_peak_to_peak"])
@pytest.mark.slow  # stage 2: the reverse-mode program's tests go together
def test_other_metrics_gradients_match_central_differences(params, perturbed, metric):
    """Issue 20: the order amplitude |c_2| and the smooth peak-to-peak (soft max - soft min,
    width 1e-6), not only the RMS, against central differences of the same rows of the same
    forward runs, under the paper's flatness error (the hardest state: a ball nearly unloads).
    Same bound as the RMS's, 1e-3 relative or 1e-9 absolute per m or rad: |c_2| is smooth
    where c_2 != 0 (it is 6e-4 here) on the same 50 nm scale; the soft maximum switches its
    dominant sample over a change of the signal of ~width = 1e-6, reached at ~1e-7 m of error
    (|dr/de| ~ 10 per m), so the step 2e-9 is 1/50 of that scale and Richardson's truncation
    ~(1/50)^4 = 2e-7."""
    case = "flatness"
    g = np.asarray(sz._flatten(sz.value_and_grad(params, rz.PAPER_CASES[case](), BETA,
                                                 metric).errors))
    w = np.asarray(metric.weights())
    fd = _richardson(np.asarray(perturbed(case)[N_TAYLOR:]) @ w, FD_STEP[case])
    dev = np.abs(fd - g)
    rel = dev / np.abs(g)
    print(f"\n{metric.kind}: max relative deviation {rel.max():.2e} (entry "
          f"{sz.entry_names()[int(np.argmax(rel))]}), largest entry {np.abs(g).max():.3g}")
    bad = dev >= np.maximum(1e-3 * np.abs(g), 1e-9)
    assert not bad.any(), [(sz.entry_names()[i], fd[i], g[i]) for i in np.flatnonzero(bad)]


@pytest.mark.slow  # stage 2: the base gradients' reverse-mode program (shared, see below)
def test_design_gradient_matches_central_differences(params, base, perturbed):
    """d RMS / d (groove inclination gamma, pressure angle alpha, articulation beta) at the
    paper's flatness state against central differences, 1e-3 relative.  h = 1e-6 rad:
    measured relative differences at h = 1e-6 / 1e-7 / 1e-8: gamma 1.3e-5 / 3.7e-6 / 6.9e-4,
    alpha 1.4e-5 / 3.7e-4 / 1.0e-2, beta 1.1e-7 / 4.1e-5 / 3.2e-4: the design variables move
    every ball together, so the metric is smooth over far larger steps than in the errors,
    and below 1e-6 the noise of f (~1e-14) over 2h takes over (the pressure-angle derivative
    is the smallest, 4e-4 per rad)."""
    import equinox as eqx
    import jax

    errors = rz.PAPER_CASES["flatness"]()
    g = base["flatness"].design
    h = 1e-6
    m = sz.Metric("rms")
    x = np.asarray(sz._flatten(errors))

    def with_(name, v):
        return eqx.tree_at(lambda p: getattr(p, name), params, jnp.asarray(v))

    # the six perturbed joints (+-h in gamma, alpha, beta) through the program the
    # ``perturbed`` fixture compiled (``sz.design_metric_vector``: the function the gradient
    # program differentiates, forward only, each member its own design and angle), padded to
    # its batch of N_PERTURBED with the unperturbed joint: no second forward program
    names = ("groove_inclination", "pressure_angle")
    points = [(with_(n, float(getattr(params, n)) + s * h), BETA) for n in names for s in (1, -1)]
    points += [(params, BETA + s * h) for s in (1, -1)]
    points += [(params, BETA)] * (N_PERTURBED - len(points))
    batch = jax.tree.map(lambda *v: jnp.stack([jnp.asarray(a) for a in v]), *points)
    rows = sz.design_metric_vector(batch[0], jnp.asarray(np.tile(x, (N_PERTURBED, 1))),
                                   batch[1], sz.Metric().width)
    assert m.width == sz.Metric().width  # the fixture's program: same width, RMS's weights
    f = rms(rows)
    # the padding is the unperturbed joint: the fixture's own x0 row, the same program and
    # inputs in another lane (which may round otherwise: vector against remainder loops), so
    # equal to the round-off of one evaluation (2.8e-17 measured above; bound 1e-15)
    f0 = rms(perturbed("flatness")[0])
    assert abs(f[-1] - f0) < 1e-15, (f[-1], f0)
    f = f[:6].reshape(3, 2)
    fd = (f[:, 0] - f[:, 1]) / (2 * h)
    for name, d in zip(names + ("beta",), fd):
        want = float(getattr(g, name))
        assert abs(d - want) < 1e-3 * abs(d), (name, d, want)


@pytest.mark.slow  # stage 2: its own reverse-mode program (~1.2 min cold)
def test_first_order_excitation_is_the_same_for_every_groove(params):
    """At the ideal joint, |d c_k / d e_j| (orders 1 and 2) is the same for each of the six
    grooves / windows j, for every error type: the joint is six-fold symmetric, and so is the
    constant step grid (8448 = 6 x 1408 steps per revolution).  In steady state groove j's
    response is groove 1's shifted by 60 deg, which leaves |c_k| unchanged; the measured
    revolution starts at theta = 0 with no settle revolution, so the small start-up transient
    differs from groove to groove: measured spread (max - min) / max 7e-6 .. 4.3e-4 over the
    ten (order, error type) pairs.  Asserted: 2e-3, 5x above that and far below the O(1)
    differences a broken symmetry (a wrong groove phase or sign) would give."""
    c, jac = sz.component_jacobian(params, None, BETA)
    # the ideal joint has no order 1 or 2 (only multiples of 6); measured |c| ~ 6e-12, the
    # constant-step solution's numerical floor, against the order-6 ripple's ~1e-7
    assert np.all(np.abs(c) < 1e-10), c
    a = np.abs(jac).reshape(2, 5, 6)  # order, error type, groove
    assert np.all(np.isfinite(a))
    big = a.max(axis=2)
    assert np.all(big > 0)  # every error type excites both orders at first order
    spread = (a.max(axis=2) - a.min(axis=2)) / big
    assert np.all(spread < 2e-3), spread


@pytest.mark.parametrize("name, errors", [  # the ideal joint: tests/test_robustness.py
    ("flatness 1 mm", rz.Errors(cage_flatness=np.array([1.0, -1.0, 0.5, 0.0, -0.5, 0.8]) * rz.MM)),
    ("radius 1 mm", rz.Errors(inner_groove_radius=np.array([1.0, 0, 0, 0, 0, 0]) * rz.MM)),
    ("inclination 2 deg", rz.Errors(inner_groove_inclination=np.array([2.0, 0, 0, 0, 0, 0])
                                    * rz.DEG)),
])
@pytest.mark.slow  # stage 2: the reverse-mode program's tests go together
def test_gradient_is_finite_at_ideal_and_large_errors(params, name, errors):
    """Value and gradient finite and NaN-free, with the design derivatives, at errors 3-5x
    the paper's (1 mm of radius is a ~300 kN interference preload of the zero-clearance
    springs, RMS 0.47 %)."""
    s = sz.value_and_grad(params, errors, BETA, sz.Metric("rms"))
    leaves = [np.asarray(x) for x in (s.value, *jnp.ravel(sz._flatten(s.errors)),
                                      s.design.groove_inclination, s.design.pressure_angle,
                                      s.design.beta)]
    assert all(np.all(np.isfinite(x)) for x in leaves)
    assert np.abs(np.asarray(sz._flatten(s.errors))).max() > 0


def test_metric_selection_and_bad_input(params):
    """Wrong metric names, orders and widths are refused with what is allowed."""
    with pytest.raises(ValueError, match="allowed: rms, mean_square, order"):
        sz.Metric("peak")
    with pytest.raises(ValueError, match=r"order = 13; allowed 1 \.\. 12"):
        sz.Metric("order", order=13)
    with pytest.raises(ValueError, match="width"):
        sz.Metric("smooth_peak_to_peak", width=0.0)
    with pytest.raises(ValueError, match="articulation"):
        sz.value_and_grad(params, None, 80 * rz.DEG)
    # adaptive steps (the dynamic default, implicit Kvaerno4) are refused before anything is
    # compiled: their reverse pass is not the derivative of the metric (measured 2.6 % off the
    # checked gradient at rtol 1e-8, experiments/gradient_solvers.py)
    with pytest.raises(ValueError, match="fixed_steps = None.*allowed: constant steps"):
        sz.value_and_grad(params, None, 15 * rz.DEG, settings=rz.SolverSettings())


@pytest.mark.slow  # stage 2: the CLI's reverse-mode program (~1.4 min cold)
def test_sensitivity_cli_writes_tables_consistent_with_the_library(tutorial, params, base,
                                                                  open_report):
    """`rzeppa sensitivity`: every promised file, the perturbed-state gradient equal to the
    library call's (same program, 1e-12), the ideal-joint table in % per mm / per deg, and
    no silent overwrite.  The run is the which-tolerance tutorial's (tests/test_tutorials.py:
    the site shows this very run, so CI runs it once): `rzeppa sensitivity --config
    examples/paper_flatness.toml`, the paper's flatness case at 15 deg from the example
    study (issue 8)."""
    from rzeppa_jax import cli

    out = tutorial("which-tolerance") / "results" / "sensitivity"
    example = Path(__file__).resolve().parent.parent / "examples" / "paper_flatness.toml"
    argv = ["sensitivity", "--config", str(example), "--out", str(out), "--quiet"]
    tab = json.loads((out / "sensitivity.json").read_text())
    g = tab["perturbed"]["gradient"]["cage_flatness"]
    assert g["unit"] == "% per mm"
    np.testing.assert_allclose(
        g["gradient"], np.asarray(base["flatness"].errors.cage_flatness) * rz.MM * 100,
        rtol=1e-12)
    exc = tab["ideal"]["excitation"]["inner_groove_inclination"]
    assert exc["unit"] == "% per deg" and min(exc["order_1"]) > 0
    for name in ("sensitivity.md", "sensitivity.png", "run.json"):
        assert (out / name).stat().st_size > 500, name
    assert "| inner_groove_radius | % per mm |" in (out / "sensitivity.md").read_text()
    assert cli.main(argv) == 2  # never silently overwrite a run
    # issue 21: report.html, its answer the three largest excitations at tolerance, each
    # equal to sensitivity.json's
    page = open_report(out)
    ranked = sorted(tab["ideal"]["excitation"].items(),
                    key=lambda kv: -max(kv[1].get("order_1_at_tolerance_pct") or 0,
                                        kv[1].get("order_2_at_tolerance_pct") or 0))
    for name, _ in ranked[:3]:
        assert f"sensitivity.json#ideal.excitation.{name}.order_1_at_tolerance_pct" in page["refs"]
        assert name in page["answer"]
    assert ranked[3][0] not in page["answer"]  # three, not all
