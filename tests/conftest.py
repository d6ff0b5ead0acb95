"""Shared, session-scoped simulations: JIT compile is the cost, so every test that needs a
run of the default program reuses the same compiled function and the same results."""

import jax

jax.config.update("jax_enable_x64", True)

import pytest  # noqa: E402

import rzeppa_jax as rz  # noqa: E402





@pytest.fixture(scope="session")
def params():
    return rz.JointParams()


@pytest.fixture(scope="session")
def settings():
    return rz.SolverSettings()


@pytest.fixture(scope="session")
def runs(params, settings):
    """Lazy cache of default-settings simulations keyed by (case, beta_deg)."""
    cache = {}

    def get(case, beta_deg):
        key = (case, float(beta_deg))
        if key not in cache:
            errors = rz.PAPER_CASES[case]()
            cache[key] = rz.simulate(params, errors, beta_deg * rz.DEG, settings)
        return cache[key]

    return get
