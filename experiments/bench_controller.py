"""Does the step-size controller hold Tsit5's steps?  One revolution of each case at the
default tolerances with several PID coefficients: steps, rejected steps, run time and the
error against a tight reference (rtol 1e-10), from one compiled program (the coefficients are
traced inputs).

    python experiments/bench_controller.py [--cases flatness,groove_inclination]

The XLA flags of the command line are set (rzeppa_jax/_xla.py).  Results:
docs/performance.md, "Rerun with the command line's XLA flags, and the step-size controller".
"""

from __future__ import annotations

import argparse
import time

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

import rzeppa_jax as rz
from rzeppa_jax.dynamics import NQ, make_model
from rzeppa_jax.simulate import STATE_SCALE, initial_state, vector_field

from bench_simulate import REV, TS  # noqa: E402  (same folder: the same revolution and grid)

# (pcoeff, icoeff): the package's 0.3 / 0.4 first, then pure integral and nearby PI settings
SETTINGS = ((0.3, 0.4), (0.0, 1.0), (0.0, 0.7), (0.2, 0.3), (0.4, 0.3), (0.1, 0.3), (0.2, 0.4))


@eqx.filter_jit
def run(model, z0, pcoeff, icoeff, rtol, atol):
    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(vector_field), diffrax.Tsit5(), 0.0, REV, 1e-3, z0, args=model,
        saveat=diffrax.SaveAt(ts=jnp.asarray(TS)),
        stepsize_controller=diffrax.PIDController(rtol=rtol, atol=atol, pcoeff=pcoeff,
                                                  icoeff=icoeff),
        max_steps=100_000, throw=False)
    return STATE_SCALE * sol.ys[:, NQ], sol.stats["num_steps"], sol.stats["num_rejected_steps"]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--cases", default="flatness,groove_inclination")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    print(f"XLA flags set: {rz.use_measured_cpu_flags()}", flush=True)
    f64 = lambda x: jnp.asarray(x, dtype=jnp.float64)  # noqa: E731
    default = rz.SolverSettings()
    print("| joint | pcoeff / icoeff | steps | rejected | s/rev | max abs error vs rtol 1e-10 |")
    print("|---|---|---|---|---|---|")
    for case in args.cases.split(","):
        model = make_model(rz.JointParams(), rz.PAPER_CASES[case](), 15 * rz.DEG)
        z0 = jax.jit(initial_state)(model)[0]
        ref = run(model, z0, f64(0.0), f64(1.0), f64(1e-10), f64(1e-8))[0]
        for pc, ic in SETTINGS:
            a = (model, z0, f64(pc), f64(ic), f64(default.rtol), f64(default.atol))
            r, n, rej = jax.block_until_ready(run(*a))
            ts = []
            for _ in range(args.repeats):
                t = time.perf_counter()
                jax.block_until_ready(run(*a))
                ts.append(time.perf_counter() - t)
            err = float(jnp.max(jnp.abs(r - ref)))
            print(f"| {case} | {pc} / {ic} | {int(n)} | {int(rej)} | {np.median(ts):.3f} | "
                  f"{err:.1e} |", flush=True)


if __name__ == "__main__":
    main()
