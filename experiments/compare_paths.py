"""Dynamic (time integration) versus quasi-static (equilibrium sweep) solutions.

    python experiments/compare_paths.py [--betas 5,10,15] [--cases flatness,groove_radius,...]

For each case and articulation prints order-1, order-2 (and largest order) amplitudes of the
irregularity, the mean in-plane bearing moments and the run time of both paths, and the
relative differences.  The quasi-static path includes the inertial loads of steady rotation;
what it leaves out is the inertia and damping of the elastic motion itself, of relative order
(f_excitation / f_contact)^2 ~ 1e-4 plus the damper forces of the path's rate.
"""

from __future__ import annotations

import argparse
import time

import jax
import numpy as np

import rzeppa_jax as rz
from rzeppa_jax import metrics


def summary(res):
    amp = np.asarray(metrics.order_amplitudes(res.irregularity, res.samples_per_revolution))
    mi, mo = metrics.inplane_moments(res)
    return amp, float(metrics.mean(mi)), float(metrics.mean(mo))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--betas", default="5,10,15")
    ap.add_argument("--cases", default="ideal,flatness,groove_radius,groove_inclination")
    args = ap.parse_args()
    params = rz.JointParams()
    qs = rz.QuasiStaticSettings()
    rows = []
    for case in args.cases.split(","):
        errors = rz.PAPER_CASES[case]()
        for beta in [float(b) for b in args.betas.split(",")]:
            t0 = time.perf_counter()
            dyn = jax.block_until_ready(rz.simulate(params, errors, beta * rz.DEG))
            t1 = time.perf_counter()
            sta = jax.block_until_ready(rz.simulate(params, errors, beta * rz.DEG, qs))
            t2 = time.perf_counter()
            (ad, mid, mod), (aq, miq, moq) = summary(dyn), summary(sta)
            rows.append((case, beta, ad, aq, mid, miq, mod, moq, t1 - t0, t2 - t1))
            k = int(np.argmax(ad[1:])) + 1
            print(
                f"{case:19s} {beta:4.0f} deg | order1 {ad[1]:.4e} / {aq[1]:.4e} "
                f"({aq[1] / ad[1] - 1:+.2e}) | order2 {ad[2]:.4e} / {aq[2]:.4e} "
                f"({aq[2] / ad[2] - 1:+.2e}) | order{k} {ad[k]:.3e} / {aq[k]:.3e} "
                f"({aq[k] / ad[k] - 1:+.2e}) | M_in {mid:.5f} / {miq:.5f} ({miq / mid - 1:+.1e}) "
                f"| M_out {mod:.5f} / {moq:.5f} ({moq / mod - 1:+.1e}) "
                f"| {t1 - t0:.1f} s / {t2 - t1:.2f} s",
                flush=True,
            )


if __name__ == "__main__":
    main()
