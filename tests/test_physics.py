"""The simulator against independent truths: symmetry (noise floor), axisymmetry at beta = 0,
global statics (eq. 10), the power balance, and convergence under tighter tolerances."""

import numpy as np
import pytest

import rzeppa_jax as rz
from rzeppa_jax import metrics

CASES = ("ideal", "flatness", "groove_radius", "groove_inclination")
BETAS_DEG = (5.0, 10.0, 15.0)


def _amps(res, max_order=60):
    return np.asarray(
        metrics.order_amplitudes(res.irregularity, res.samples_per_revolution, max_order)
    )


def test_noise_floor_ideal_joint_15deg(runs):
    """Ideal joint: only orders that are multiples of 6 (six-fold symmetry) and nothing above
    order 24 (no integrator noise).  The elastic 6x term is real and far above the floor."""
    res = runs("ideal", 15.0)
    amps = _amps(res)
    non6 = [k for k in range(1, 61) if k % 6]
    assert amps[non6].max() < 1e-9  # MODEL.md noise floor
    assert amps[25:].max() < 1e-9
    # elastic 6x ripple of the compliant ideal joint (value in docs/validation.md): ~1e-7 at 15 deg, so
    # the 1e-9 floor above is a real separation of two orders of magnitude
    assert 1e-8 < amps[6] < 1e-6


def test_elastic_6x_grows_with_beta(runs):
    a = [_amps(runs("ideal", b))[6] for b in BETAS_DEG]
    assert a[0] < a[1] < a[2]


@pytest.mark.parametrize("case", ["flatness", "groove_radius", "groove_inclination"])
def test_axisymmetry_beta_zero(runs, case):
    """beta = 0: the whole joint turns rigidly; any error only gives a constant twist."""
    res = runs(case, 0.0)
    assert float(metrics.peak_to_peak(res.irregularity)) < 1e-9
    # the error does change the twist (so the test is not vacuous)
    ideal = runs("ideal", 0.0)
    assert abs(float(res.obs.twist[0] - ideal.obs.twist[0])) > 1e-7


@pytest.mark.parametrize("case", CASES)
@pytest.mark.parametrize("beta_deg", BETAS_DEG)
def test_global_statics(runs, params, case, beta_deg):
    """Mean in-plane bearing moment on each ring = T tan(beta/2) and mean input torque = T,
    within 0.1 % (the issue's tolerance; the means are exact up to the tiny dissipation and
    transients, measured ~1e-7 relative)."""
    res = runs(case, beta_deg)
    t_in = float(metrics.mean(res.obs.input_torque))
    np.testing.assert_allclose(t_in, params.torque, rtol=1e-3)
    inner, outer = metrics.inplane_moments(res)
    c2 = params.torque * np.tan(0.5 * beta_deg * rz.DEG)
    np.testing.assert_allclose(float(metrics.mean(inner)), c2, rtol=1e-3)
    np.testing.assert_allclose(float(metrics.mean(outer)), c2, rtol=1e-3)


@pytest.mark.parametrize("case", ["ideal", "flatness"])
def test_power_balance(runs, case):
    """Over a steady revolution input - output power = damper dissipation (+ dE/dt, ~0)."""
    res = runs(case, 15.0)
    net, diss, de = (float(x) for x in metrics.energy_balance(res))
    tol = max(0.01 * max(abs(net), diss), 1e-6)  # the criterion
    assert abs(net - diss - de) < tol
    assert abs(net - diss) < tol  # steady: the energy change over the revolution is ~0


@pytest.mark.slow  # 153 s (a tight-tolerance dynamic run); moved out of the 20-min default suite
def test_convergence_flatness_15deg(runs, params):
    """Tightening rtol/atol tenfold moves the largest order amplitude by < 0.5 %."""
    base = runs("flatness", 15.0)
    s = rz.SolverSettings()
    tight = rz.SolverSettings(
        rtol=s.rtol / 10, atol=s.atol / 10, newton_rtol=s.newton_rtol, newton_atol=s.newton_atol
    )
    res = rz.simulate(params, rz.paper_flatness(), 15 * rz.DEG, tight)
    a0, a1 = _amps(base, 12), _amps(res, 12)
    k = int(np.argmax(a0[1:])) + 1
    assert abs(a1[k] - a0[k]) < 5e-3 * a0[k]
