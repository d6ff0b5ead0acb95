"""How well can finite differences check the small entries of the RMS gradient?

Reverse-mode gradient at one of the paper's error states (15 deg) against Richardson central
differences (h and h/2) at several steps h, all 30 entries in one vmapped forward program of
the gradient's own constant-step simulation.  Prints, per h, the deviation of the smallest
entries (per mm or deg) and the largest relative deviation of the others: the measurements
behind the steps tests/test_sensitivity.py uses (docs/guides/sensitivity.md).

    python experiments/fd_small_entries.py --case flatness --steps 5e-10,2e-9,1e-8   # ~6 min
"""

import argparse
import time

import jax.numpy as jnp
import numpy as np

import rzeppa_jax as rz
from rzeppa_jax import sensitivity as sz


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--case", default="flatness", choices=["flatness", "groove_radius",
                                                           "groove_inclination"])
    ap.add_argument("--steps", default="5e-10,2e-9,1e-8", help="h values [m or rad]")
    args = ap.parse_args()
    hs = [float(x) for x in args.steps.split(",")]
    params, beta = rz.JointParams(), 15 * rz.DEG
    units = np.concatenate([np.full(18, rz.MM), np.full(12, rz.DEG)])
    t0 = time.perf_counter()
    s = sz.value_and_grad(params, rz.PAPER_CASES[args.case](), beta, sz.Metric("rms"))
    g = np.asarray(sz._flatten(s.errors))
    print(f"gradient: {time.perf_counter() - t0:.0f} s (with compile)", flush=True)
    rms_batch = sz.batched_metric(params, beta)  # the gradient's own forward program

    f = rms_batch
    x0 = np.asarray(sz._flatten(rz.PAPER_CASES[args.case]()))
    names = sz.entry_names()
    gu = g * units
    small = np.zeros(30, bool)
    small[np.argsort(np.abs(gu))[:8]] = True  # the eight smallest entries
    print(f"{args.case}: RMS {float(s.value):.4e}, largest entry {np.abs(gu).max():.3e} per mm "
          f"or deg; eight smallest {np.abs(gu[small]).min():.2e} .. {np.abs(gu[small]).max():.2e}")
    for h in hs:
        t0 = time.perf_counter()
        steps = np.concatenate([np.eye(30) * hh * sign for hh in (h, h / 2) for sign in (1, -1)])
        fv = np.asarray(f(jnp.asarray(x0 + steps))).reshape(2, 2, 30)
        central = (fv[:, 0] - fv[:, 1]) / (2 * np.array([h, h / 2]))[:, None]
        fd = (4 * central[1] - central[0]) / 3
        dev = np.abs(fd - g) * units
        rel = np.abs(fd - g) / np.abs(g)
        above = np.abs(gu) >= 1e-4 * np.abs(gu).max()  # where the slow test asks 1e-3
        print(f"h = {h:.0e} ({time.perf_counter() - t0:.0f} s): the eight smallest deviate "
              f"{dev[small].min():.1e} .. {dev[small].max():.1e} per mm or deg; the "
              f"{above.sum()} entries above 1e-4 of the largest up to {rel[above].max():.1e} "
              "relative", flush=True)
        for i in np.flatnonzero(small)[np.argsort(np.abs(gu[small]))]:
            print(f"   {names[i]:30s} gradient {gu[i]: .3e}  FD {fd[i] * units[i]: .3e}")


if __name__ == "__main__":
    main()
