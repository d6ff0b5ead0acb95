"""The paper's study (Valentini 2013): the trends it reports, checked on the dynamic runs that
the physics tests share, and `rzeppa reproduce --quick` end to end."""

import json
import math
import struct

import numpy as np
import pytest

import rzeppa_jax as rz
from rzeppa_jax import cli, metrics, report, study

BETAS_DEG = (5.0, 10.0, 15.0)


def _orders(res, max_order=24):
    return np.asarray(
        metrics.order_amplitudes(res.irregularity, res.samples_per_revolution, max_order)
    )


@pytest.mark.parametrize("case", study.ERROR_CASES)
def test_irregularity_grows_with_beta(runs, case):
    """Peak-to-peak and RMS irregularity grow with beta for every error: each step of 5 deg
    multiplies them by at least 1.3 (measured on the quasi-static path 1.6x .. 3.6x; a plain
    `<` would also pass on noise)."""
    res = [runs(case, b) for b in BETAS_DEG]
    for metric in (metrics.peak_to_peak, metrics.rms):
        v = [float(metric(r.irregularity)) for r in res]
        assert v[1] > 1.3 * v[0] and v[2] > 1.3 * v[1], (metric.__name__, v)


def test_groove_radius_error_is_order_1(runs):
    """One oversized groove: order 1 dominates at every angle, at least 3x any other order
    (measured 4.4x .. 9.8x over order 2, the next)."""
    for b in BETAS_DEG:
        a = _orders(runs("groove_radius", b), 12)
        assert a[1] > 3.0 * np.max(a[2:]), (b, a[1:4])


def test_groove_inclination_has_order_1_and_a_growing_order_2(runs):
    """One tilted groove: order 1 first, with an order-2 part whose share grows with beta
    (paper: 'more visible for a larger misalignment angle'; measured 0.44 / 0.60 / 0.77 on
    the quasi-static path).  The share must rise by at least 10 % per step and be a real
    contribution (> 20 % of order 1) at 15 deg."""
    share = []
    for b in BETAS_DEG:
        a = _orders(runs("groove_inclination", b), 12)
        assert a[1] == np.max(a[1:]), (b, a[1:4])
        share.append(a[2] / a[1])
    assert share[1] > 1.1 * share[0] and share[2] > 1.1 * share[1], share
    assert share[2] > 0.2


@pytest.mark.parametrize("beta_deg", (0.0,) + BETAS_DEG)
def test_ideal_joint_only_elastic_6x_and_constant_reactions(runs, params, beta_deg):
    """Ideal joint: irregularity only at multiples of 6 (the elastic term; every other order
    below 1e-9, the noise floor), and bearing moment |M| = T tan(beta/2) at every angle,
    constant up to the elastic 6x ripple (measured p-p below 1.1e-5 of the mean), within
    1e-3 (the inertial loads of the balls shift it by ~2e-5)."""
    res = runs("ideal", beta_deg)
    a = _orders(res)
    assert np.max([a[k] for k in range(1, 25) if k % 6]) < 1e-9
    moment = np.linalg.norm(np.asarray(res.obs.inner_bearing_moment), axis=-1)
    force = np.linalg.norm(np.asarray(res.obs.inner_bearing_force), axis=-1)
    c2 = params.torque * math.tan(0.5 * beta_deg * rz.DEG)
    if beta_deg == 0.0:
        assert np.max(moment) < 1e-6  # no secondary torque at all
    else:
        np.testing.assert_allclose(np.mean(moment[:-1]), c2, rtol=1e-3)
        assert np.ptp(moment) < 1e-4 * c2
    # the force (mostly the grooves' axial thrust, ~200-430 N) is constant too
    assert np.ptp(force) < 1e-3 * np.mean(force)
    fa = np.asarray(metrics.order_amplitudes(force, res.samples_per_revolution, 24))
    assert np.max([fa[k] for k in range(1, 25) if k % 6]) < 1e-6  # N; round-off


def test_flatness_components_add_up_to_a_pure_order_each():
    e = rz.paper_flatness()
    parts = study.flatness_components(e)
    total = sum(np.asarray(p.cage_flatness) for p in parts.values())
    np.testing.assert_allclose(total, np.asarray(e.cage_flatness), atol=1e-18)
    for n, p in parts.items():
        spec = np.abs(np.fft.fft(np.asarray(p.cage_flatness)))
        other = [k for k in range(6) if k not in (n, (6 - n) % 6)]
        assert np.max(spec[other]) < 1e-18  # m: only circumferential order n
        assert np.max(spec) > 1e-5  # the paper's pattern has every order, > 10 um each


def test_fit_exponent_recovers_a_power_law():
    x = np.array([5.0, 10.0, 15.0])
    assert abs(study.fit_exponent(x, 3e-4 * x**2.5) - 2.5) < 1e-12


def test_bad_study_plan_is_rejected():
    with pytest.raises(ValueError, match="pressure angle 95 deg out of range"):
        study.StudyPlan(pressure_angles_deg=(45.0, 95.0))
    with pytest.raises(ValueError, match="must be one of betas_deg"):
        study.StudyPlan(betas_deg=(5.0, 10.0), reference_beta_deg=15.0)


def test_reproduce_rejects_solver_with_quasistatic(tmp_path, capsys):
    argv = ["reproduce", "--method", "quasistatic", "--solver", "tsit5", "--out",
            str(tmp_path / "r")]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert "--solver applies to --method dynamic only" in err and "\n" not in err


@pytest.fixture(scope="session")
def quick_study(tutorial, qs_runs):
    """The paper-study tutorial's run, `rzeppa reproduce --quick --config
    examples/paper_flatness.toml` (tests/test_tutorials.py: the site shows this very run, so
    CI runs the study once): from the example study (issue 8), its [joint] and [solver]
    apply, its [errors] and angle do not (the study is the paper's cases at its angles)."""
    qs_runs("ideal", 15.0)  # the quasi-static program, compiled once for the session
    return tutorial("paper-study") / "results" / "paper-study"


def _png_size(path):
    head = path.read_bytes()[:24]
    assert head[:8] == b"\x89PNG\r\n\x1a\n", path.name
    return struct.unpack(">II", head[16:24])


@pytest.mark.xdist_group("clearance")  # the clearance program, compiled once (test_clearance.py)
@pytest.mark.slow  # stage 2: `reproduce --quick` with both contact models (~4 min cold)
def test_reproduce_report_opens_with_every_figure(quick_study, open_report):
    """Issue 21 for the paper's study: every figure the study wrote, embedded as SVG and
    decoded by the browser; the answer quotes each case's peak irregularity at 15 deg."""
    data = json.loads((quick_study / "results.json").read_text())
    page = open_report(quick_study)
    for case in data["cases"]:
        assert f"results.json#cases.{case}.betas.15.irregularity_pct.max_abs" in page["refs"]
    html = (quick_study / "report.html").read_text()
    pngs = [f for f in report.expected_files(data) if f.endswith(".png")]
    assert html.count('src="data:image/svg+xml;base64,') == len(pngs)


@pytest.mark.xdist_group("clearance")  # the clearance program, compiled once (test_clearance.py)
@pytest.mark.slow  # stage 2: uses the `reproduce --quick` run
def test_reproduce_quick_writes_every_file(quick_study):
    data = json.loads((quick_study / "results.json").read_text())
    files = report.expected_files(data)
    assert len(files) == 2 + 4 * 4 + len(report.SIDE_FIGURES)
    for name in files + ["run.json"]:
        path = quick_study / name
        assert path.is_file(), name
        if name.endswith(".png"):
            w, h = _png_size(path)
            assert w >= 800 and h >= 400, (name, w, h)
            assert path.stat().st_size > 20_000, name  # a drawn figure, not an empty canvas
    assert set(data["cases"]) == set(study.CASES)
    for case in study.CASES:
        assert set(data["cases"][case]["betas"]) == {"0", "5", "10", "15"}
    md = (quick_study / "results.md").read_text()
    for case in study.ERROR_CASES:  # the paper's value beside ours
        assert f"| {case} |" in md
        assert f"| {study.PAPER[case]['irregularity_max_pct_15deg']:.3g} |" in md
    assert "Discussion (generated from the numbers)" in md


@pytest.mark.xdist_group("clearance")  # the clearance program, compiled once (test_clearance.py)
@pytest.mark.slow  # stage 2: uses the `reproduce --quick` run
def test_paper_flatness_pattern_decomposed_obeys_the_gcd_rule(quick_study):
    """Each circumferential part of the paper's pattern alone, at its full size (0.04-0.11 mm),
    excites only multiples of gcd(n, 6) (others below 1e-9, measured < 1e-15), n = 1 with
    order 1 first."""
    dec = json.loads((quick_study / "results.json").read_text())["sensitivity"][
        "flatness_decomposition"]
    for n in range(4):
        a = np.asarray(dec[f"n={n}"]["irregularity_pct"]["orders"]) / 100.0
        g = math.gcd(n, 6)
        allowed = [k for k in range(1, 13) if k % g == 0]
        forbidden = [k for k in range(1, 13) if k % g]
        assert np.max(a[allowed]) > 1e-6
        if forbidden:
            assert np.max(a[forbidden]) < 1e-9
    a1 = np.asarray(dec["n=1"]["irregularity_pct"]["orders"])
    assert np.argmax(a1[1:]) == 0


@pytest.mark.xdist_group("clearance")  # the clearance program, compiled once (test_clearance.py)
@pytest.mark.slow  # stage 2: uses the `reproduce --quick` run
def test_reproduce_compares_the_contact_models(quick_study):
    """Issue 9: the paper's cases at 5/10/15 deg with both contact models side by side (the
    irregularity, bearing loads, peak contact force per ball, where balls lose contact), in
    results.json, results.md and contact_model.png.  The clearance model's numbers are its
    own program's (not the paper's copied): under the flatness error its peak contact force
    differs from the springs' (measured 4.9 kN against 7.6 kN at 15 deg) and some balls lose
    contact, which two-sided springs never report as an open contact."""
    data = json.loads((quick_study / "results.json").read_text())
    cmp = data["sensitivity"]["contact_model"]
    assert cmp["models"] == ["paper", "clearance"]
    assert set(cmp["cases"]) == set(study.CASES)
    for case, per_beta in cmp["cases"].items():
        assert set(per_beta) == {"5", "10", "15"}
        for b, by_model in per_beta.items():
            for m in ("paper", "clearance"):
                c = by_model[m]["contact"]
                assert c["model"] == m
                assert len(c["peak_contact_force_per_ball_N"]) == 6
                assert c["peak_contact_force_N"] == max(c["peak_contact_force_per_ball_N"])
                assert len(c["groove_contact_lost_deg"]) == 6
                assert by_model[m]["irregularity_pct"]["max_abs"] >= 0
                # Hertz pressure of each kind of contact (the springs: by the paper's own
                # Roark law); 1 GPa at a few hundred N is the scale of the nominal flank
                # contact (867 MPa at 266 N), so any loaded joint is above 100 MPa
                by = c["peak_contact_pressure_by_contact_MPa"]
                kinds = ({"inner_flank", "outer_flank", "cage_window"} if m == "clearance"
                         else {"groove", "cage_window"})
                assert set(by) == kinds
                assert c["peak_contact_pressure_MPa"] == max(by.values()) > 100
    flat = cmp["cases"]["flatness"]["15"]
    paper_peak = flat["paper"]["contact"]["peak_contact_force_N"]
    cl_peak = flat["clearance"]["contact"]["peak_contact_force_N"]
    assert abs(cl_peak / paper_peak - 1) > 0.1, (cl_peak, paper_peak)
    assert any(flat["clearance"]["contact"]["groove_contact_lost_deg"])
    md = (quick_study / "results.md").read_text()
    assert "## Contact model: the paper's springs against contact with clearance" in md
    assert "| flatness | 15 | clearance |" in md
