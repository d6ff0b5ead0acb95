"""Where a single quasi-static run's time goes: its first call against its later ones, under
the package's XLA flags and with XLA's YNNPACK fusions off (issue 18, the single-joint path).

    python experiments/first_call.py             # quasi-static and dynamic, ~8 min on 2 cores
    python experiments/first_call.py --qs-only   # the quasi-static rows alone, ~4 min

``rzeppa simulate`` reports the first call of the compiled program as its run time (what a
user waits for once the program is built). On this machine that first call of the
quasi-static sweep (the paper's flatness case, 15 deg, 128 angles, every observable) costs
several times its later calls: the program is the same and nothing is recompiled, but XLA
hands the sweep's small matrix products (the Newton steps' linear solves, e.g. f64[3, 120]
dots) to YNNPACK as ``__ynn_fusion`` kernels, about 390 of them, and YNNPACK schedules each
one (its ``slinky`` pipeline) when it first runs. Linux ``perf`` over the first call put
472 of its 759 samples in ``slinky``, 31 of 212 in the second call (measured 2026-12-21).
``--xla_cpu_experimental_ynn_fusion_type=`` (an empty list: no YNNPACK fusion) leaves the
products to XLA's own emitters.

Each setting runs in a fresh process (XLA reads its flags once) with the compilation cache
off; per program: compile (lowered and compiled ahead of time, as ``rzeppa simulate``), the
first call, then the median of ``--repeats`` more calls, and the peak-to-peak (equal across
the settings to round-off: the same program, other kernels).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys

from rzeppa_jax._xla import FLAGS  # the package's measured flags (no JAX backend started)

YNN = "--xla_cpu_experimental_ynn_fusion_type="
assert YNN in FLAGS
# the first setting is the reference of the ratios
SETTINGS = {"fusion-emitter flag only": " ".join(f for f in FLAGS if f != YNN),
            "package flags (no YNNPACK fusion)": " ".join(FLAGS)}
REFERENCE = next(iter(SETTINGS))


def _child(programs: list[str], repeats: int) -> None:
    import statistics
    import time

    import jax
    import numpy as np

    import rzeppa_jax as rz
    from rzeppa_jax.simulate import prepared, solve_program

    for name in programs:
        path = rz.QuasiStaticSettings() if name == "quasistatic" else rz.SolverSettings()
        args = prepared(rz.JointParams(), rz.paper_flatness(), 15 * rz.DEG, path)
        t0 = time.perf_counter()
        compiled = solve_program.lower(*args).compile()
        compile_s = time.perf_counter() - t0
        times = []
        for _ in range(1 + repeats):
            t0 = time.perf_counter()
            res = jax.block_until_ready(compiled(*args))
            times.append(time.perf_counter() - t0)
        r = np.asarray(res.irregularity)
        print(json.dumps({"program": name, "compile_s": compile_s, "first_s": times[0],
                          "later_s": statistics.median(times[1:]),
                          "p2p": float(r.max() - r.min())}), flush=True)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--qs-only", action="store_true", help="skip the dynamic program")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--child", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        return _child(args.child.split(","), args.repeats)
    programs = ["quasistatic"] + ([] if args.qs_only else ["dynamic"])
    rows = []
    for label, flags in SETTINGS.items():
        env = dict(os.environ, XLA_FLAGS=flags, RZEPPA_CACHE_DIR="off")
        out = subprocess.run([sys.executable, __file__, "--child", ",".join(programs),
                              "--repeats", str(args.repeats)], env=env, check=True,
                             capture_output=True, text=True).stdout
        for line in out.splitlines():
            if line.startswith("{"):
                rows.append((label, json.loads(line)))
                print(label, rows[-1][1], flush=True)
    first = {r["program"]: r for label, r in rows if label == REFERENCE}
    print("\n| XLA flags | program | compile s | first call s | later calls s (median) "
          f"| first / later | first call x {REFERENCE}'s | peak-to-peak |")
    print("|---|---|---|---|---|---|---|---|")
    for label, r in rows:
        ref = first[r["program"]]
        print(f"| {label} | {r['program']} | {r['compile_s']:.1f} | {r['first_s']:.3f} | "
              f"{r['later_s']:.3f} | {r['first_s'] / r['later_s']:.2f} | "
              f"{r['first_s'] / ref['first_s']:.2f} | {r['p2p']:.12e} |")
    if not args.qs_only:
        for label in SETTINGS:
            got = {r["program"]: r for lab, r in rows if lab == label}
            print(f"{label}: dynamic first call / quasi-static first call = "
                  f"{got['dynamic']['first_s'] / got['quasistatic']['first_s']:.1f}x")


if __name__ == "__main__":
    main()
