"""Six-fold symmetry and the cage support, checked on the quasi-static path (MODEL.md, "Known
properties"): a cage-flatness pattern of pure circumferential order n can excite only
irregularity orders that are multiples of gcd(n, 6); a pure tilt pattern (n = 1) is mostly
absorbed by a free cage, not by one held on the bisector plane."""

import math

import numpy as np
import pytest

import rzeppa_jax as rz
from rzeppa_jax import metrics

# 1 um: below the 2.6 um elastic deflection of a cage contact, so every ball stays loaded
# (lightest ball-groove load measured 32 N).  At 0.05 mm some balls unload to ~0.1 N, the
# statics of those balls becomes nearly singular and the symmetric solution is no longer the
# one found (forbidden orders then appear at 1e-3 of the allowed ones).
AMPLITUDE = 1e-3 * rz.MM


def _pattern(n, phase=0.3):
    phi = np.arange(6) * np.pi / 3
    return rz.Errors(cage_flatness=AMPLITUDE * np.cos(n * phi + phase))


def _orders(res, max_order=24):
    return np.asarray(
        metrics.order_amplitudes(res.irregularity, res.samples_per_revolution, max_order)
    )


@pytest.mark.parametrize("n", [0, 1, 2, 3])
def test_flatness_pattern_of_order_n_excites_only_multiples_of_gcd(params, n):
    """Orders that are not multiples of gcd(n, 6) stay below 1e-12 (the noise floor; measured
    below 2e-17, round-off), while the allowed ones are really excited (largest order
    measured 8e-8 .. 2.7e-6, asserted above 1e-8)."""
    res = rz.simulate(params, _pattern(n), 15 * rz.DEG, rz.QuasiStaticSettings())
    a = _orders(res)
    g = math.gcd(n, 6)
    allowed = [k for k in range(1, 25) if k % g == 0]
    forbidden = [k for k in range(1, 25) if k % g]
    largest = np.max(a[allowed])
    assert largest > 1e-8
    assert min(float(np.min(res.obs.ball_groove_force)), 1e9) > 10.0  # every ball loaded
    if forbidden:
        assert np.max(a[forbidden]) < 1e-12


@pytest.fixture(scope="session")
def bisector_params():
    return rz.JointParams(cage_support=rz.CageSupport.BISECTOR)


@pytest.mark.slow  # stage 2: two dynamic programs of their own (~1.2 min cold)
def test_free_cage_absorbs_a_tilt_pattern_a_bisector_cage_does_not(params, bisector_params):
    """Flatness of pure circumferential order 1 (the window faces lie on a tilted plane): a
    free cage tilts and absorbs most of it, a cage held on the bisector plane cannot, so its
    order-1 irregularity is much larger: measured 1.85e-6 against 8.3e-8 (22x) for a 1 um
    pattern at 15 deg; asserted at least 10x."""
    qs = rz.QuasiStaticSettings()
    free = _orders(rz.simulate(params, _pattern(1), 15 * rz.DEG, qs))
    held = _orders(rz.simulate(bisector_params, _pattern(1), 15 * rz.DEG, qs))
    assert held[1] > 10 * free[1]
