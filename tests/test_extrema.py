"""The extrema of the irregularity between the sample angles (``rzeppa_jax.qs_extrema``,
issue 18's second defect: where a ball nearly unloads, r has spikes that equal angles miss)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import rzeppa_jax as rz
from rzeppa_jax import montecarlo as mc
from rzeppa_jax.kinematics import make_model

# every groove of both rings U[-0.5, 0.5] deg: the population whose peak-to-peak 128 equal
# angles under-estimate most (qs_extrema's docstring)
SPEC = mc.ToleranceSpec.from_engineering(inner_groove_inclination_deg=0.5,
                                         outer_groove_inclination_deg=0.5)
BETA = 15 * rz.DEG
JOINTS = 8


def _extremes(settings, dense):
    """The refined coarse sweep's (r, ok, hi, lo), a sweep's at ``dense`` angles (r, ok)
    without refinement, and the intervals the refinement swept (their first coarse angle
    indices and whether each ran, maxima first: ``qs_extrema._regions``), for the same
    joints."""
    from rzeppa_jax import qs_extrema, qs_sweep
    from rzeppa_jax.quasistatic import _newton_atol

    xi = jax.vmap(lambda i: SPEC.standard_sample(jax.random.fold_in(jax.random.key(5), i)))(
        jnp.arange(JOINTS))
    models = jax.vmap(lambda x: make_model(rz.JointParams(), SPEC.scale(x), BETA))
    ref = rz.QuasiStaticSettings(samples_per_revolution=dense)
    n, c = settings.samples_per_revolution, settings.chains

    @jax.jit
    def run(xi):
        m = models(xi)
        r, ok, hi, lo = settings.extremes_batch(m)
        rd, okd = ref.irregularity_batch(m)
        rs, _, _, z, v = qs_sweep.sweep(m, settings, _newton_atol(settings, m), path=True)
        theta, _, _, active = qs_extrema._regions(rs, z, v, c, n // c, settings.refine_margin)
        first = jnp.round(theta[..., 0] / (2 * jnp.pi / n)).astype(int)
        return r[:, :-1], ok, hi, lo, rd[:, :-1], okd, first, active

    return [np.asarray(x) for x in run(xi)]


@pytest.fixture(scope="module")
def refined():
    # 32 angles in 8 chains, so 4 steps an interval refined, against 128 angles: the same
    # roots as 2,048 against 128 (issue 18's reference) at an eighth of the work; the chains
    # start at the same angles in both
    settings = rz.QuasiStaticSettings(samples_per_revolution=32, refine=True)
    return _extremes(settings, 128)


@pytest.mark.slow  # stage 2: two chunk programs, ~90 s of compile (the refinement is opt-in)
def test_the_refined_extrema_are_the_dense_sweeps(refined):
    """Each refined value is a root of the dense sweep (the same angle, continued from the
    same root at the interval's first angle in the dense sweep's steps; the chains start at
    the same angles in both), so the refined extrema lie between the samples' and the dense
    sweep's, and where the dense extremum lies in a refined interval they equal it, to the
    solver's tolerance: two Newton solves of one root agree to 1e-11 of the peak-to-peak
    (docs/performance.md), and 1e-9 is issue 18's bound for the same angles.  Here the
    samples alone are up to 12 % low: a refinement that swept the wrong angles, stopped a
    step short, or read a step that did not converge would miss by that much."""
    r, ok, hi, lo, rd, okd, first, active = refined
    assert ok.all() and okd.all()
    p2p = np.ptp(rd, axis=1)
    tol = 1e-9 * p2p
    assert np.all(hi >= r.max(axis=1)) and np.all(lo <= r.min(axis=1))
    assert np.all(hi <= rd.max(axis=1) + tol) and np.all(lo >= rd.min(axis=1) - tol)
    step = rd.shape[1] // r.shape[1]
    c = first.shape[1]
    caught = 0
    for j in range(len(r)):
        for value, where, lanes in ((hi[j], np.argmax(rd[j]), range(c - c // 2)),
                                    (lo[j], np.argmin(rd[j]), range(c - c // 2, c))):
            inside = any(active[j, k] and 0 <= (where - step * first[j, k]) % rd.shape[1] <= step
                         for k in lanes)
            if inside:
                caught += 1
                assert abs(value - rd[j, where]) <= tol[j]
    # the premises: the samples miss the spikes here by more than 1 % somewhere, and the
    # equality was checked on most of the 16 dense extrema (15 here: the one missed, a joint's
    # maximum in the interval beside the one the hidden-area test chose, is 0.04 % higher)
    assert np.max(1 - np.ptp(r, axis=1) / p2p) > 0.01
    assert caught >= JOINTS


@pytest.mark.parametrize("value", [-0.1, 1.5])
def test_a_wrong_refinement_margin_is_refused(value):
    with pytest.raises(ValueError, match=f"refine_margin = {value}; allowed: a fraction of the "
                       "peak-to-peak in \\[0, 1\\]"):
        rz.QuasiStaticSettings(refine_margin=value)


def test_without_refinement_the_extrema_are_the_samples():
    """A path without its own refinement, and the quasi-static one without ``refine`` (the
    default), read the extrema off the samples (``AbstractSolutionPath.extremes_batch``):
    Monte Carlo's peak-to-peak and max |r| exactly as before the refinement."""
    from types import SimpleNamespace

    from rzeppa_jax.state import AbstractSolutionPath

    r = jnp.array([[0.0, 2.0, -1.0, 0.5, 0.0], [1.0, 1.0, 3.0, -2.0, 1.0]])
    path = SimpleNamespace(irregularity_batch=lambda models: (r, jnp.array([True, True])))
    _, _, hi, lo = AbstractSolutionPath.extremes_batch(path, None)
    np.testing.assert_array_equal(hi, [2.0, 3.0])
    np.testing.assert_array_equal(lo, [-1.0, -2.0])
    assert rz.QuasiStaticSettings().refine is False


def test_the_config_file_turns_the_refinement_on():
    """``[solver] refine = true`` reaches the quasi-static settings Monte Carlo runs with (the
    loader's check of a wrong type is the reference test's, tests/test_config_reference.py)."""
    from rzeppa_jax import config

    on = config.resolve({"solver": {"method": "quasistatic", "refine": True}})
    assert on.settings.refine is True
    assert config.resolve({"solver": {"method": "quasistatic"}}).settings.refine is False
    with pytest.raises(config.ConfigError, match="refine"):
        config.resolve({"solver": {"method": "quasistatic", "refine": "yes"}})
