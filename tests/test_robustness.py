"""No NaN (values or gradients), and clear errors for bad input."""

import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import rzeppa_jax as rz
from rzeppa_jax import hertz as contact
from rzeppa_jax.dynamics import NQ, make_model
from rzeppa_jax.simulate import vector_field


def test_hertz_laws_finite_at_zero_deflection():
    """Energy, force and stiffness of both laws are finite (and zero) at zero deflection."""
    for f, x in [
        (lambda d: contact.hertz_energy_vec(1e10, d), jnp.zeros(3)),
        (lambda s: contact.hertz_energy_scalar(1e10, s), jnp.zeros(())),
    ]:
        g = jax.grad(f)(x)
        h = jax.hessian(f)(x)
        assert np.all(np.isfinite(g)) and np.all(np.isfinite(h))
        assert float(jnp.max(jnp.abs(g))) == 0.0 and float(jnp.max(jnp.abs(h))) == 0.0
    rate = jax.grad(lambda d: contact.length_rate(d, jnp.ones(3)))(jnp.zeros(3))
    assert np.all(np.isfinite(rate))


@jax.jit
def _jacobians(errors):
    """d f / d z and d f / d errors of the right-hand side at the undeformed kinematic state
    (one compiled program for both cases: op by op, the same took ~65 s)."""
    p = rz.JointParams()
    z = jnp.zeros(2 * NQ)

    def f(z_, err):
        return vector_field(0.3, z_, make_model(p, err, 15 * rz.DEG))

    return jax.jacfwd(f)(z, errors), jax.jacrev(f, argnums=1)(z, errors)


@pytest.mark.parametrize("case", ["ideal", "flatness"])
def test_vector_field_jacobian_finite_where_springs_cross_zero(case):
    """At the undeformed kinematic state every spring of the ideal joint has exactly zero
    deflection: the right-hand side and its Jacobian (what the implicit solver uses) and its
    gradient with respect to every error stay finite."""
    jac_z, jac_e = _jacobians(rz.PAPER_CASES[case]())
    assert np.all(np.isfinite(np.asarray(jac_z)))
    for leaf in jax.tree.leaves(jac_e):
        assert np.all(np.isfinite(np.asarray(leaf)))


@pytest.mark.xdist_group("sensitivity")  # shares the one reverse-mode program
@pytest.mark.slow  # stage 2: the dynamic reverse-mode program (~7 min cold, measured)
def test_gradient_through_simulation_is_finite(params, qs_runs, dyn_gradient):
    """d(irregularity metric)/d(errors) through diffeqsolve: finite at the ideal joint (where
    deflection rates of the unloaded start cross zero) and for the paper's inclination error,
    under which ball-ball forces fall to a few newtons (a ball almost fully unloads, measured
    ~2 N against 188 N nominal).  The shared constant-step Tsit5 program (one compile for
    every reverse-mode test); the model functions differentiated are the same for every
    solver."""
    for case in ("ideal", "groove_inclination"):
        s = dyn_gradient(case)  # raises SimulationError if the solve failed
        assert np.isfinite(float(s.value))
        leaves = [np.asarray(x) for x in jax.tree.leaves((s.errors, s.design))]
        assert all(np.all(np.isfinite(x)) for x in leaves)
        assert max(np.abs(x).max() for x in leaves) > 0  # a real gradient, not all zeros
    # the unloading, on the quasi-static solution (compiled in this worker already)
    f_bb = qs_runs("groove_inclination", 15.0).obs.ball_groove_force
    assert float(jnp.min(f_bb)) < 0.1 * float(params.nominal_ball_groove_load)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"ball_radius": -0.01}, r"ball_radius = -10 mm is out of range"),
        ({"groove_radius": 5.0}, r"groove_radius = 5000 mm is out of range"),
        ({"ball_radius": 0.03}, r"ball_radius = 30 mm does not fit"),
        ({"poisson_ratio": 0.7}, r"poisson_ratio = 0.7 is out of range"),
        ({"torque": 0.0}, r"torque = 0 N m is out of range"),
    ],
)
def test_bad_params_rejected(kwargs, match):
    with pytest.raises(ValueError, match=match):
        rz.JointParams(**kwargs)


@pytest.mark.parametrize("beta_deg", [-1.0, 20.0, 25.0, float("nan")])
def test_articulation_outside_range_rejected(beta_deg):
    with pytest.raises(ValueError, match=r"allowed \[0, 20\) deg"):
        rz.simulate(beta=beta_deg * rz.DEG)


def test_error_arrays_of_wrong_length_rejected():
    with pytest.raises(ValueError, match=r"cage_flatness must have 6 values.*shape \(5,\)"):
        rz.Errors(cage_flatness=np.zeros(5))
    with pytest.raises(ValueError, match=r"non-finite"):
        rz.Errors(inner_groove_radius=[0, 0, np.nan, 0, 0, 0])


@pytest.mark.slow  # 104 s (compiles a second dynamic program: max_steps is static); the
# quasi-static failure report stays in the default suite (test_quasistatic)
def test_solver_failure_is_reported_with_advice(params):
    """A solver that runs out of steps raises SimulationError naming the case and what to try
    (same static program as the default apart from max_steps)."""
    settings = rz.SolverSettings(max_steps=50)
    with pytest.raises(rz.SimulationError, match=r"beta = 15 deg.*max_steps"):
        rz.simulate(params, rz.Errors(), 15 * rz.DEG, settings)


def test_measured_cpu_flag_respects_the_users_choice(monkeypatch):
    """The command line's XLA flags (rzeppa_jax/_xla.py) are added to an empty XLA_FLAGS, keep
    the other flags, leave an explicit choice of one of them alone (the others still added),
    and are not set for a jaxlib older than the one measured (XLA aborts on a flag it does
    not know)."""
    from rzeppa_jax import _xla

    assert len(_xla.FLAGS) == 2 and _xla.FLAGS[1] == "--xla_cpu_experimental_ynn_fusion_type="
    env = {}
    _xla.use_measured_cpu_flags(env)
    assert env["XLA_FLAGS"].split() == list(_xla.FLAGS)
    env = {"XLA_FLAGS": "--xla_force_host_platform_device_count=2"}
    _xla.use_measured_cpu_flags(env)
    assert env["XLA_FLAGS"].split() == ["--xla_force_host_platform_device_count=2",
                                        *_xla.FLAGS]
    env = {"XLA_FLAGS": f"--{_xla.MEASURED[0][0]}=true"}
    assert _xla.use_measured_cpu_flags(env) is False
    assert env["XLA_FLAGS"].split() == [f"--{_xla.MEASURED[0][0]}=true", _xla.FLAGS[1]]
    monkeypatch.setattr(_xla, "MIN_JAXLIB", (99, 0))
    env = {}
    assert _xla.use_measured_cpu_flags(env) is False and "XLA_FLAGS" not in env


def test_import_starts_no_jax_backend():
    """Importing the package computes nothing (no jnp constant at module level): XLA reads
    its flags when the backend starts, so a user can still set them after the import."""
    import subprocess
    import sys

    code = ("import rzeppa_jax\nfrom jax._src import xla_bridge\n"
            "assert not xla_bridge.backends_are_initialized()\n")
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)


def test_every_failure_code_has_a_message_that_formats():
    """Each ``RESULTS`` code becomes a one-paragraph ``SimulationError`` naming the context
    and what to try (the templates and ``raise_for``'s figures must agree: a KeyError here
    would replace the message by a traceback)."""
    import diffrax
    import optimistix as optx

    from rzeppa_jax.state import RESULTS, raise_for

    raise_for(RESULTS.successful, "x", optx.RESULTS.successful, diffrax.RESULTS.successful)
    expect = {"start_not_converged": "try smaller errors or a larger torque",
              "equilibrium_not_converged": "at input angle 12 deg",
              "integration_failed": "after 7 steps (2 rejected)",
              "nonfinite": "non-finite values (beta = 15 deg)"}
    for name, text in expect.items():
        with pytest.raises(rz.SimulationError, match=re.escape(text)):
            raise_for(getattr(RESULTS, name), "beta = 15 deg", optx.RESULTS.max_steps_reached,
                      diffrax.RESULTS.max_steps_reached, residual=1.5, angle=12.0, steps=7,
                      rejected=2)
