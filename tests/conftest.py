"""Shared, session-scoped simulations: JIT compile is the cost, so every test that needs a
run of the default program reuses the same compiled function and the same results."""

import jax

jax.config.update("jax_enable_x64", True)

import os  # noqa: E402
import tempfile  # noqa: E402

import pytest  # noqa: E402

import rzeppa_jax as rz  # noqa: E402

# One compilation cache on disk for both xdist workers (and the in-process CLI runs): a
# program the other worker compiled loads in ~1 s instead of compiling again (measured on a
# toy program: 10.2 s -> 0.7 s; of ours only the Monte Carlo batch qualifies, see
# rzeppa_jax/_cache.py).  It persists between local runs (RZEPPA_TEST_CACHE moves it; point
# it at an empty folder to time a cold run, which is what CI measures).
rz.enable_compile_cache(os.environ.get("RZEPPA_TEST_CACHE")
                        or os.path.join(tempfile.gettempdir(), "rzeppa_jax_test_cache"))
from rzeppa_jax import metrics  # noqa: E402


try:  # property tests (tests/test_config_fuzz.py)
    from hypothesis import settings as _hyp_settings

    # The gate must be reproducible: by default the same examples every run, so a bug the fuzzer
    # finds is met (and fixed) by whoever wrote it, not at random on a later CI run.
    # HYPOTHESIS_PROFILE=explore draws fresh ones: run it by hand to look for new bugs.
    _hyp_settings.register_profile("repro", derandomize=True, print_blob=True)
    _hyp_settings.register_profile("explore", derandomize=False, print_blob=True)
    _hyp_settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "repro"))
except ImportError:
    pass


def mean_square(res):
    """Mean square irregularity over the measured revolution (a smooth metric)."""
    return metrics.mean_square(res.irregularity)


@pytest.fixture(scope="session")
def params():
    return rz.JointParams()


@pytest.fixture(scope="session")
def settings():
    return rz.SolverSettings()


def _cached_runs(params, settings):
    cache = {}

    def get(case, beta_deg):
        key = (case, float(beta_deg))
        if key not in cache:
            errors = rz.PAPER_CASES[case]()
            cache[key] = rz.simulate(params, errors, beta_deg * rz.DEG, settings)
        return cache[key]

    return get


@pytest.fixture(scope="session")
def runs(params, settings):
    """Lazy cache of default-settings simulations keyed by (case, beta_deg)."""
    return _cached_runs(params, settings)


@pytest.fixture(scope="session")
def qs_runs(params):
    """Lazy cache of default quasi-static solutions keyed by (case, beta_deg)."""
    return _cached_runs(params, rz.QuasiStaticSettings())


@pytest.fixture(scope="session")
def dyn_metric(params):
    """Mean-square irregularity at 15 deg and its gradient through diffeqsolve (a
    ``Sensitivity``): the sensitivity module's one compiled program (Tsit5 at constant steps,
    ``GRADIENT_SETTINGS``), shared with tests/test_sensitivity.py, so one compile serves
    every reverse-mode test.  Raises SimulationError if the solve fails."""
    from rzeppa_jax import sensitivity

    metric = sensitivity.Metric("mean_square")
    return lambda e: sensitivity.value_and_grad(params, e, 15 * rz.DEG, metric)
