"""The irregularity metrics against signals whose answers are known in closed form, and their
derivatives against the analytic ones (they are the objectives of gradient work)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rzeppa_jax import metrics

SPR = 64


def _signal(amps, phases, n_rev=1, mean=0.3):
    theta = np.linspace(0.0, 2 * np.pi * n_rev, n_rev * SPR + 1)
    x = mean + sum(a * np.cos(k * theta + p) for k, (a, p) in enumerate(zip(amps, phases)) if k)
    return jnp.asarray(x)


@pytest.mark.parametrize("n_rev", [1, 3])
def test_order_components_recover_known_harmonics(n_rev):
    """c_k = a_k exp(i phi_k) exactly (DFT of whole revolutions; round-off ~1e-16)."""
    amps = [0.0, 1e-3, 4e-4, 0.0, 0.0, 0.0, 2e-5]
    phases = [0.0, 0.4, -1.1, 0.0, 0.0, 0.0, 2.0]
    c = np.asarray(metrics.order_components(_signal(amps, phases, n_rev), SPR, 12))
    want = np.zeros(13, complex)
    want[0] = 0.3
    for k in (1, 2, 6):
        want[k] = amps[k] * np.exp(1j * phases[k])
    np.testing.assert_allclose(c, want, atol=1e-15)


def test_peak_to_peak_rms_of_a_sine():
    x = _signal([0.0, 2e-3], [0.0, 0.7])
    # the sampled extremes miss the true ones by at most a (1 - cos(pi / SPR)) = 2.4e-6 each
    assert abs(float(metrics.peak_to_peak(x)) - 4e-3) < 2 * 2e-3 * (1 - np.cos(np.pi / SPR))
    np.testing.assert_allclose(float(metrics.rms(x)), 2e-3 / np.sqrt(2), rtol=1e-12)
    np.testing.assert_allclose(float(metrics.mean(x)), 0.3, rtol=1e-14)


def test_smooth_peak_to_peak_bounds_the_true_one():
    """Soft max/min exceed the true extremes by at most width * log(n) each."""
    x = _signal([0.0, 1e-3, 5e-4], [0.0, 0.2, 1.0])
    width = 1e-5
    true, soft = float(metrics.peak_to_peak(x)), float(metrics.smooth_peak_to_peak(x, width))
    assert true <= soft <= true + 2 * width * np.log(SPR) + 1e-18


def test_metric_gradients_match_analytic():
    """d rms / d a1 = 1/sqrt(2) and d Re c1 / d a1 = cos(phi1) for x = a1 cos(theta + phi1):
    the metrics are differentiable functions of the signal (tolerance: round-off)."""

    def rms_of(a1):
        theta = jnp.linspace(0.0, 2 * jnp.pi, SPR + 1)
        return metrics.rms(a1 * jnp.cos(theta + 0.4))

    def re_c1(a1):
        theta = jnp.linspace(0.0, 2 * jnp.pi, SPR + 1)
        return jnp.real(metrics.order_components(a1 * jnp.cos(theta + 0.4), SPR, 4)[1])

    np.testing.assert_allclose(float(jax.grad(rms_of)(1e-3)), 1 / np.sqrt(2), rtol=1e-12)
    np.testing.assert_allclose(float(jax.grad(re_c1)(1e-3)), np.cos(0.4), rtol=1e-12)


def test_signal_not_spanning_whole_revolutions_is_rejected():
    with pytest.raises(ValueError, match="does not span whole revolutions"):
        metrics.order_components(jnp.zeros(SPR + 11), SPR)
    with pytest.raises(ValueError, match="max_order = 40 needs more than 80 samples"):
        metrics.order_components(jnp.zeros(SPR + 1), SPR, 40)
