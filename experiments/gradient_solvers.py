"""Why the sensitivities integrate with constant explicit steps: the reverse-mode gradient
of the RMS irregularity through the default implicit solver (adaptive Kvaerno4), against the
checked one (``sensitivity.GRADIENT_SETTINGS``: Tsit5 at 8448 constant steps per revolution,
every entry within 1e-3 of central differences, tests/test_sensitivity.py), in the same run.

    python experiments/gradient_solvers.py [--rtol 1e-8] [--case flatness] [--beta 15]

Prints both gradients entry by entry and their largest deviation.  ``value_and_grad`` now
refuses adaptive settings; this script reaches the program directly to measure what they
would give.  Measured (2-core CPU, paper flatness, 15 deg, rtol 1e-8, atol 1e-6 in 1 urad
units, 27,800 steps): values equal to 1.6e-6, gradients apart by up to 2.6 % of the largest
entry and 14 % of a mid-sized one; compile and run 223-397 s against 43-45 s.  Constant-step
Kvaerno4 was tried too: its chord iteration diverged (diffrax "Nonlinear solve diverged") at
2112 and 8448 steps per revolution with the default Newton tolerances, and at the first step
with tighter ones (1e-4 .. 1e-7 relative), where the iteration reaches round-off.
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np

import rzeppa_jax as rz
from rzeppa_jax import sensitivity as sz


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rtol", type=float, default=1e-8)
    ap.add_argument("--case", default="flatness", choices=sorted(rz.PAPER_CASES))
    ap.add_argument("--beta", type=float, default=15.0, help="deg")
    args = ap.parse_args()
    rz.use_measured_cpu_flags()
    rz.enable_compile_cache()
    rz.use_storable_checks()
    p, e = rz.JointParams(), rz.PAPER_CASES[args.case]()
    beta, m = args.beta * rz.DEG, sz.Metric("rms")
    adaptive = dataclasses.replace(sz.GRADIENT_SETTINGS, solver="kvaerno4", fixed_steps=None,
                                   rtol=args.rtol, atol=100 * args.rtol, max_steps=60000)
    out = {}
    for name, settings in (("kvaerno4 adaptive", adaptive), ("tsit5 constant", None)):
        t = time.perf_counter()
        if settings is None:
            s = sz.value_and_grad(p, e, beta, m)
        else:  # past value_and_grad's refusal, to measure what it refuses
            s = sz._run(p, e, beta, m.weights(), m.width, settings, constant_steps_only=False)
        out[name] = s
        print(f"{name}: {time.perf_counter() - t:.0f} s (compile and run), RMS "
              f"{float(s.value):.10g}, {int(s.num_steps)} steps", flush=True)
    gk = np.asarray(sz._flatten(out["kvaerno4 adaptive"].errors))
    gr = np.asarray(sz._flatten(out["tsit5 constant"].errors))
    for n, a, b in zip(sz.entry_names(), gk, gr):
        print(f"  {n:28s} {a:+.6e} {b:+.6e}  {abs(a / b - 1):.2e}")
    v = float(out["kvaerno4 adaptive"].value) / float(out["tsit5 constant"].value) - 1
    print(f"values apart by {abs(v):.2e}; gradients by {np.abs(gk - gr).max() / np.abs(gr).max():.2e}"
          f" of the largest entry, {np.max(np.abs(gk - gr) / np.abs(gr)):.2e} of an entry at most")


if __name__ == "__main__":
    main()
