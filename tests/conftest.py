"""Shared, session-scoped simulations: JIT compile is the cost, so every test that needs a
run of the default program reuses the same compiled function and the same results."""

from rzeppa_jax._xla import use_measured_cpu_flags

# the command line's XLA CPU flag (rzeppa_jax/_xla.py: ~20 % faster compiles, 40 % fewer
# memory maps), set before the first computation so that the suite runs the programs users get
use_measured_cpu_flags()

import jax  # noqa: E402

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

# Each compiled XLA CPU program holds three memory maps per kernel (~16,000 for one of our
# large programs, measured from /proc/self/maps), and a process that passes Linux's
# vm.max_map_count (65530 by default) aborts inside the compiler ("Fatal Python error:
# Aborted"): CI lost a worker that way at ~64,000 maps, after it had compiled a dozen large
# programs.  So after each test, a worker near the limit drops every compiled program
# (jax.clear_caches: measured, the maps are released); a later test that needs one compiles
# it again, or loads it from the compilation cache.  The headroom is for the next test's
# compiles: the largest single test added ~14,000 maps in one measured run.
_MAP_HEADROOM = 25_000


def _count_lines(path):
    try:
        with open(path) as f:
            return sum(1 for _ in f)
    except OSError:  # not Linux
        return None


def _map_limit():
    try:
        with open("/proc/sys/vm/max_map_count") as f:
            return int(f.read())
    except (OSError, ValueError):
        return None


@pytest.fixture(autouse=True)
def _bounded_memory_maps():
    yield
    limit, used = _map_limit(), _count_lines("/proc/self/maps")
    if limit is not None and used is not None and used > limit - _MAP_HEADROOM:
        import gc

        jax.clear_caches()
        gc.collect()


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
