"""Why the quasi-static peak-to-peak has no dense-grid limit at some angles (issue 18).

    python experiments/qs_extrema.py        # ~1 min on 2 cores

Joint 15 of the inclination population of issue 18 (every groove of both rings
U[-0.5, 0.5] deg, seed 0), 15 deg.  Near 279.804 deg one ball's contacts pass through zero
load; there the equilibrium is solved at angles log-spaced around that point, each from
the ideal kinematics (``quasistatic.equilibrium``: trust region, then Newton; no
continuation, so no memory of the neighbouring angles).  Printed per angle: the twist [urad],
the path rate r = d twist / d theta from the implicit function theorem [%], the solver's
result code, max |G| [N m], and the extreme singular values of G_z.

What it shows (measured 2026-12-18): the twist is continuous (the converged twists lie on
one smooth path: from -1e-4 rad to the centre it rises by 0.058 urad, i.e. r = 0.058 %
times 1e-4 rad), but r has a spike about 1e-6 rad wide (1e-8 s at 1000 rpm) in which it
reaches 0.079 %, 35 % above the neighbouring smooth maximum (0.059 %), while the largest
singular value of G_z doubles (1.25 -> 2.45); between +-3e-7 and +-3e-5 rad the trust region
from the ideal kinematics fails (result 7), where continuation from a neighbouring angle
converges.  So the largest r of a quasi-static sweep has no useful dense-grid limit: an
extremum search climbs such spikes (a golden-section search on r, or on the twist secant
over 2e-6 rad, found 0.06-0.6 % here, partly at unconverged points), and a denser grid finds
ever more of them.  A feature 1e-8 s long is filtered out by the contact modes (1-10 kHz)
of a real joint and of the dynamic path; the peak-to-peak of the quasi-static path has to be
defined at a physical resolution (the open decision of issue 18).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

import rzeppa_jax as rz
from rzeppa_jax import montecarlo as mc
from rzeppa_jax.kinematics import TWIST, make_model
from rzeppa_jax.quasistatic import equilibrium, path_derivative, residual


def main():
    params, beta = rz.JointParams(), 15 * rz.DEG
    spec = mc.ToleranceSpec.from_engineering(inner_groove_inclination_deg=0.5,
                                             outer_groove_inclination_deg=0.5)
    errors = spec.sample(jax.random.key(0), 15)
    model = make_model(params, errors, beta)
    centre = np.deg2rad(279.80442)
    offsets = np.concatenate([-np.logspace(-3, -9, 13), np.logspace(-9, -3, 13)])
    theta = centre + offsets
    z, res, norm = jax.jit(lambda t: equilibrium(params, errors, beta, t))(theta)
    v = jax.vmap(lambda zz, t: path_derivative(model, zz, t))(z, theta)

    def singular_values(zz, t):
        return jnp.linalg.svd(jax.jacfwd(lambda x: residual(x, t, model))(zz), compute_uv=False)

    s = jax.vmap(singular_values)(z, theta)
    print("theta - 279.80442 deg [rad] | twist [urad] | r [%] | result | max |G| [N m] | "
          "sigma_min | sigma_max")
    for d, zz, vv, rr, nn, ss in zip(offsets, np.asarray(z), np.asarray(v),
                                     np.asarray(res._value), np.asarray(norm), np.asarray(s)):
        print(f"{d:+.1e} | {zz[TWIST]:.6f} | {vv[TWIST] * 1e-4:.5f} | {rr} | {nn:.1e} | "
              f"{ss[-1]:.2e} | {ss[0]:.2e}")


if __name__ == "__main__":
    main()
