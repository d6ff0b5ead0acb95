"""The single-joint path a user meets first: `rzeppa simulate` on the quasi-static path, by
the batched engine (the default since 2026-12-25) and by the per-joint one, against the
dynamic default, in one process (issue 18, must-show 6).

    python experiments/bench_single.py [--repeats 7] [--beta 15]

Per path: the compile (lowered and compiled ahead of time, ``simulate.timed_simulate``, as
the command line; once per path, every case shares the program) and, per case (the ideal
joint and the paper's three errors), the first call of the compiled program (what
`rzeppa simulate` reports as its run time), then the later calls timed round-robin across
the three paths (``_timing.alternate``; medians: this machine is shared and noisy), and the
peak-to-peak.  The ratios are the dynamic default's time over each quasi-static engine's.
The command line's XLA flags are set (``rzeppa_jax._xla``), as `rzeppa simulate` does.
"""

from __future__ import annotations

import argparse
import statistics

import numpy as np

from rzeppa_jax import _xla  # noqa: F401  (the command line's XLA flags, before JAX starts)
import rzeppa_jax as rz  # noqa: E402
from rzeppa_jax.simulate import timed_simulate  # noqa: E402

from _timing import alternate  # noqa: E402

CASES = {"ideal": rz.Errors.zeros, "flatness": rz.paper_flatness,
         "groove radius": rz.paper_groove_radius,
         "groove inclination": rz.paper_groove_inclination}
PATHS = {"dynamic default": rz.SolverSettings(),
         "quasi-static, batched engine": rz.QuasiStaticSettings(),
         "quasi-static, per-joint engine": rz.QuasiStaticSettings(engine="per-joint")}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--beta", type=float, default=15.0, help="articulation [deg]")
    args = ap.parse_args()
    params, beta = rz.JointParams(), args.beta * rz.DEG
    print("| case | path | compile s | first call s | later calls s (median) | "
          "x dynamic, first call | x dynamic, later | peak-to-peak % |")
    print("|---|---|---|---|---|---|---|---|")
    compiled = set()  # the paths whose program is built: each compiles at its first case only
    for case, errors in CASES.items():
        errors = errors()
        rows = {}
        for name, path in PATHS.items():
            res, compile_s, first = timed_simulate(params, errors, beta, path)
            rows[name] = (None if name in compiled else compile_s, first,
                          100 * float(np.ptp(np.asarray(res.irregularity))))
            compiled.add(name)
        later = alternate({k: (lambda p: lambda: rz.simulate(params, errors, beta, p))(p)
                           for k, p in PATHS.items()}, repeats=args.repeats)
        med = {k: statistics.median(v) for k, v in later.items()}
        dyn_first, dyn_later = rows["dynamic default"][1], med["dynamic default"]
        for name, (compile_s, first, pp) in rows.items():
            c = "-" if compile_s is None else f"{compile_s:.1f}"
            print(f"| {case} | {name} | {c} | {first:.3f} | {med[name]:.4f} | "
                  f"{dyn_first / first:.1f} | {dyn_later / med[name]:.1f} | {pp:.4f} |",
                  flush=True)


if __name__ == "__main__":
    main()
