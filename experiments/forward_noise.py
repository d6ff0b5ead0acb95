"""Round-off noise of the forward metric, the floor of every finite-difference check.

The RMS irregularity of the gradient's own constant-step simulation (``sz.GRADIENT_SETTINGS``)
is evaluated along a line x0 + k h d (random direction d, one mm or deg per entry, k = 0..N-1,
h tiny, so that the metric itself is a straight line to far below round-off); the scatter of
the second differences f[k+1] - 2 f[k] + f[k-1] is sqrt(6) times the noise of one evaluation.
All N runs go through one vmapped forward program.

    python experiments/forward_noise.py --case flatness --h 1e-13 --n 16     # ~2 min
"""

import argparse
import time

import jax.numpy as jnp
import numpy as np

import rzeppa_jax as rz
from rzeppa_jax import sensitivity as sz


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--case", default="flatness", choices=list(rz.PAPER_CASES))
    ap.add_argument("--h", type=float, default=1e-13, help="step along the line [m or rad]")
    ap.add_argument("--n", type=int, default=16, help="points on the line")
    ap.add_argument("--beta", type=float, default=15.0, help="articulation [deg]")
    args = ap.parse_args()
    params, beta = rz.JointParams(), args.beta * rz.DEG
    rms_batch = sz.batched_metric(params, beta)  # the gradient's own forward program

    units = np.concatenate([np.full(18, rz.MM), np.full(12, rz.DEG)])
    d = np.random.default_rng(0).standard_normal(30) * units
    x0 = np.asarray(sz._flatten(rz.PAPER_CASES[args.case]()))
    xs = x0 + args.h * np.arange(args.n)[:, None] * d
    t0 = time.perf_counter()
    f = np.asarray(rms_batch(jnp.asarray(xs)))
    second = f[2:] - 2 * f[1:-1] + f[:-2]
    noise = np.std(second) / np.sqrt(6.0)
    print(f"{args.case}, beta = {args.beta:g} deg: RMS {f[0]:.6e}; noise of one evaluation "
          f"{noise:.2e} ({noise / abs(f[0]):.1e} relative), from {args.n - 2} second "
          f"differences at h = {args.h:.0e} ({time.perf_counter() - t0:.0f} s with compile)")


if __name__ == "__main__":
    main()
