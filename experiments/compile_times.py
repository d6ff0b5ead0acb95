"""Compile time of the main programs, for a before/after comparison of a refactor.

    python experiments/compile_times.py [--repeats 1] [--programs qs_paper,qs_clearance,...]

Each program is lowered and compiled ahead of time in a fresh process (no compilation cache,
nothing compiled before it), so the figure is the whole cost a first call pays: tracing,
lowering and XLA. Programs: the quasi-static sweep (paper and clearance contact), the dynamic
integration (paper), and the reverse-mode sensitivity program. It uses only the API both
sides of the refactor keep (``simulate.timed_simulate``, ``sensitivity._value_and_grad``).
Prints one JSON line per program: {"program", "compile_s" (median), "all_s"}.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys

PROGRAMS = ("qs_paper", "qs_clearance", "dynamic_paper", "sensitivity")


def _one(name: str) -> float:
    import time

    import jax.numpy as jnp

    import importlib

    import rzeppa_jax as rz

    sim = importlib.import_module("rzeppa_jax.simulate")  # the module (rz.simulate: the function)

    rz.use_measured_cpu_flags()
    beta = 15 * rz.DEG
    if name == "sensitivity":
        from rzeppa_jax import sensitivity as sz

        f64 = lambda x: jnp.asarray(x, dtype=jnp.float64)  # noqa: E731
        import jax

        params, errors, settings = jax.tree.map(
            f64, (rz.JointParams(), rz.paper_flatness(), sz.GRADIENT_SETTINGS))
        design = sz.Design(params.groove_inclination, params.pressure_angle, f64(beta))
        metric = sz.Metric()
        t0 = time.perf_counter()
        sz._value_and_grad.lower(params, errors, design, settings, f64(metric.weights()),
                                 f64(metric.width)).compile()
        return time.perf_counter() - t0
    contact = rz.ClearanceContact() if name == "qs_clearance" else rz.PaperContact()
    settings = rz.SolverSettings() if name == "dynamic_paper" else rz.QuasiStaticSettings()
    _, compile_s, _ = sim.timed_simulate(rz.JointParams(contact=contact), rz.paper_flatness(),
                                         beta, settings)
    return compile_s


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--programs", default=",".join(PROGRAMS))
    ap.add_argument("--one", help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.one:
        print(json.dumps({"compile_s": _one(a.one)}))
        return 0
    env = dict(os.environ, RZEPPA_CACHE_DIR="off")
    for name in a.programs.split(","):
        times = []
        for _ in range(a.repeats):
            out = subprocess.run([sys.executable, __file__, "--one", name], env=env,
                                 capture_output=True, text=True, check=True).stdout
            times.append(json.loads(out.strip().splitlines()[-1])["compile_s"])
        print(json.dumps({"program": name, "compile_s": statistics.median(times),
                          "all_s": times}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
