"""Shared, session-scoped simulations: JIT compile is the cost, so every test that needs a
run of the default program reuses the same compiled function and the same results."""

import jax

jax.config.update("jax_enable_x64", True)

import pytest  # noqa: E402

import rzeppa_jax as rz  # noqa: E402
from rzeppa_jax import metrics  # noqa: E402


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
    """Jitted value_and_grad of the mean square irregularity through diffeqsolve, at 15 deg,
    with aux (solver result, ball-groove forces).  Explicit Tsit5 and no settle revolution
    keep the compile short: the start is already on the quasi-static path with its dynamic
    correction, so the transient is tiny; 64 samples resolve the mean square of content up
    to order 31 exactly."""
    settings = rz.SolverSettings(
        settle_revolutions=0, measure_revolutions=1, samples_per_revolution=64, solver="tsit5",
        max_steps=20_000,
    )

    def metric(e):
        res = rz.simulate(params, e, 15 * rz.DEG, settings, throw=False)
        return mean_square(res), (res.solver_result, res.obs.ball_groove_force)

    return jax.jit(jax.value_and_grad(metric, has_aux=True))
