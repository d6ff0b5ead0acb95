"""The dynamic path's ``auto`` integrator: the explicit stability limit it estimates, against
exact stability intervals, the physics of its scaling with speed, and the steps the solvers
actually take; and the choice it makes on each case."""

import diffrax
import jax.numpy as jnp
import numpy as np
import pytest

import rzeppa_jax as rz
from rzeppa_jax import integrators
from rzeppa_jax.integrators import (AUTO_IMPLICIT_GAIN, auto_integrator, choose,
                                    explicit_steps_per_revolution, stable_steps)

RPM = rz.RPM
GRID = 8.0 / 2000  # stable_steps' resolution in h |lambda|: it returns the last stable point


@pytest.mark.parametrize("tableau, lam, exact", [
    # Heun (explicit trapezoid), R = 1 + z + z^2/2: stable on [-2, 0] of the real axis
    (diffrax.Heun.tableau, -1.0, 2.0),
    # Bogacki-Shampine 3: R = 1 + z + z^2/2 + z^3/6, stable to 2.5127 on the negative real
    # axis (the real root of R(x) = -1) and to sqrt(3) on the imaginary axis (|R(iy)|^2 =
    # 1 + y^4 (y^2/36 - 1/12))
    (diffrax.Bosh3.tableau, -1.0, 2.512745326618),
    (diffrax.Bosh3.tableau, 1j, np.sqrt(3.0)),
])
def test_stability_limits_of_methods_with_known_intervals(tableau, lam, exact):
    h = float(stable_steps(lam, tableau)[0])
    # the grid's last stable point: at most one grid step below the exact limit
    assert exact - GRID - 1e-12 <= h <= exact


def test_tsit5_stability_polynomial_is_exp_to_fifth_order():
    """The polynomial read off the tableau: a fifth-order method's R(z) equals exp(z) to z^5
    (the order conditions; the coefficients are sums of tableau products, round-off 1e-15)."""
    c = integrators._stability_polynomial(diffrax.Tsit5.tableau)
    fact = np.cumprod([1.0, 1, 2, 3, 4, 5])
    np.testing.assert_allclose(c[:6], 1.0 / fact, rtol=1e-12)
    assert abs(c[6] - 1 / 720) > 1e-5  # not a Taylor polynomial beyond: a real tableau read


def test_explicit_limit_scales_as_one_over_the_speed():
    """In input-angle units every mode's eigenvalue is lambda / omega_in: the limit in steps
    per revolution is inversely proportional to the speed.  Only the inertial loads of steady
    rotation (centrifugal ball loads, ~1e-3 of the contact loads at 1000 rpm) change the
    contact stiffness with speed, so 1000 and 30 rpm agree with 1000/30 to 1 %."""
    beta = jnp.asarray(15 * rz.DEG)
    fast = explicit_steps_per_revolution(rz.JointParams(), rz.Errors(), beta)
    slow = explicit_steps_per_revolution(rz.JointParams(omega_in=30 * RPM), rz.Errors(), beta)
    assert slow / fast == pytest.approx(1000 / 30, rel=1e-2)


@pytest.mark.parametrize("rpm", [1000, 100])
@pytest.mark.parametrize("case", ["ideal", "flatness", "groove_radius", "groove_inclination"])
def test_auto_takes_tsit5_where_the_contact_modes_oscillate(case, rpm):
    """The paper's joint at 1000 and 100 rpm: the fastest modes are lightly damped contact
    modes (complex eigenvalues, 2-5 % of critical), which stay in the solution, so the implicit
    method takes as many steps and each dearer: Tsit5 (the measurement behind it:
    test_the_implicit_method_takes_no_fewer_steps_where_the_modes_oscillate, and
    docs/performance.md "Which integrator": Tsit5 2.4-10x faster in every such case)."""
    p = rz.JointParams(omega_in=rpm * RPM)
    name, limit = auto_integrator(p, rz.PAPER_CASES[case](), jnp.asarray(15 * rz.DEG))
    assert name == "tsit5"
    assert 1500 * 1000 / rpm < limit < 8000 * 1000 / rpm  # the 1-10 kHz modes: a few thousand


def test_auto_takes_kvaerno4_where_a_decaying_mode_limits_the_explicit_step():
    """The rule on spectra: a stiff real eigenvalue (a direction that decays, which an
    L-stable step steps over) far faster than the oscillating modes makes it implicit; the
    same eigenvalue slow enough, or an oscillating one as fast, leaves it explicit."""
    osc = np.array([-0.02 * 600 + 600j, -0.02 * 600 - 600j])  # a contact mode at 1000 rpm
    assert choose(osc)[0] == "tsit5"
    n_osc = choose(osc)[2]
    stiff = -3.5 * n_osc * AUTO_IMPLICIT_GAIN * 2 / (2 * np.pi)  # limit 2x past the gain
    assert choose(np.append(osc, stiff))[0] == "kvaerno4"
    assert choose(np.append(osc, stiff / 4))[0] == "tsit5"
    assert choose(np.append(osc, [0.02 * stiff + 1j * stiff, 0.02 * stiff - 1j * stiff]))[0] \
        == "tsit5"


@pytest.mark.slow  # stage 2: the implicit program compiles (~1 min)
def test_the_implicit_method_takes_no_fewer_steps_where_the_modes_oscillate():
    """The measurement behind ``auto``: on the paper's flatness error at 1000 rpm adaptive
    Tsit5 takes about its stability limit (0.8-1.5x: the estimate is at the nominal loads,
    the controller hovers at the limit), and Kvaerno4 at the same tolerances no fewer than
    limit / AUTO_IMPLICIT_GAIN steps, so it cannot be cheaper at its 3-7x cost a step."""
    p, e, beta = rz.JointParams(), rz.paper_flatness(), 15 * rz.DEG
    _, limit = auto_integrator(p, e, jnp.asarray(beta))
    steps = {}
    for name in ("tsit5", "kvaerno4"):
        st = rz.SolverSettings(solver=name, settle_revolutions=0, samples_per_revolution=64)
        steps[name] = int(rz.simulate(p, e, beta, st).num_steps)
    assert 0.8 * limit < steps["tsit5"] < 1.5 * limit
    assert steps["kvaerno4"] > limit / AUTO_IMPLICIT_GAIN


def test_auto_is_resolved_before_the_program_and_refused_inside_it():
    """``resolved`` names the integrator; an unresolved "auto" inside a traced solve is a clear
    error, not a silent choice; a named integrator is left alone."""
    p, e, b = rz.JointParams(), rz.Errors(), jnp.asarray(15 * rz.DEG)
    assert rz.SolverSettings().solver == "auto"
    assert rz.SolverSettings().resolved(p, e, b).solver == "tsit5"
    assert rz.SolverSettings(solver="kvaerno4").resolved(p, e, b).solver == "kvaerno4"
    with pytest.raises(ValueError, match="resolved"):
        rz.SolverSettings().solver_object()
    with pytest.raises(ValueError, match="auto"):
        rz.SolverSettings(solver="automatic")
