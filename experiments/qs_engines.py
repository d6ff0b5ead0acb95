"""The quasi-static engines of a Monte Carlo chunk side by side, in one run: how long each
program takes to trace and lower and to compile (XLA), how fast it runs, whether they agree,
and how many joints of a population each leaves unconverged before the fallback.

    python experiments/qs_engines.py                    # a chunk of 16, the paper's tolerances
    python experiments/qs_engines.py --population 160   # + first-pass failures, two populations
    python experiments/qs_engines.py --engines batched,batched-dense --chunk 64

"batched" (``QuasiStaticSettings()``, the default, ``rzeppa_jax.qs_batched``) solves the whole
chunk in one set of loops, each Newton pass's Jacobian assembled from per-ball derivatives
(``jacobian="per-ball"``, ``rzeppa_jax.contact.paper_balls``); "batched-dense" is the same
engine with ``jax.jacfwd`` of the whole residual (``jacobian="dense"``, the engine before
2026-12-21); "per-joint" vmaps the single-joint sweep (optimistix's trust region and Newton
in a scan, vmapped over chains and over the chunk).  Ratios are against ``--reference``.
No compilation cache is used: each program is built from scratch in this process.
"""

from __future__ import annotations

import argparse
import statistics
import time

import jax
import jax.numpy as jnp
import numpy as np

import rzeppa_jax as rz
from rzeppa_jax import montecarlo as mc
from rzeppa_jax.kinematics import make_model


def chunk_program(settings, params, beta):
    def run(xi, spec):
        models = jax.vmap(lambda x: make_model(params, spec.scale(x), beta))(xi)
        return settings.irregularity_batch(models)
    return jax.jit(run)


def timings(settings, params, beta, spec, xi, repeats):
    fn = chunk_program(settings, params, beta)
    t0 = time.perf_counter()
    lowered = fn.lower(xi, spec)
    t1 = time.perf_counter()
    compiled = lowered.compile()
    t2 = time.perf_counter()
    runs = []
    for _ in range(repeats + 1):
        t = time.perf_counter()
        r, ok = jax.block_until_ready(compiled(xi, spec))
        runs.append(time.perf_counter() - t)
    return t1 - t0, t2 - t1, statistics.median(runs[1:]), np.asarray(r), np.asarray(ok)


def first_pass_failures(settings, params, beta, n, chunk):
    pops = {
        "flatness U[-0.2, 0.2] mm": mc.ToleranceSpec.from_engineering(cage_flatness_mm=0.2),
        "inclination U[-0.5, 0.5] deg, both rings": mc.ToleranceSpec.from_engineering(
            inner_groove_inclination_deg=0.5, outer_groove_inclination_deg=0.5),
    }
    out = {}
    for name, spec in pops.items():
        ev = mc.make_evaluator(spec, params, beta, settings)
        ok = np.concatenate([np.asarray(ev(jax.random.key(0), np.arange(c, c + chunk))["ok"])
                             for c in range(0, n, chunk)])
        out[name] = int(np.sum(~ok))
    return out


VARIANTS = {
    "batched": {},
    "batched-dense": {"jacobian": "dense"},
    "per-joint": {"engine": "per-joint"},
    # the default engine with Monte Carlo's extrema looked for between the samples too
    # (``QuasiStaticSettings.refine``, ``rzeppa_jax.qs_extrema``): Monte Carlo's evaluator
    # only (bench_montecarlo.py); here, where the chunk is ``irregularity_batch``, it is the
    # default engine again, so not run unless asked
    "batched-refined": {"refine": True},
}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--chunk", type=int, default=16)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--population", type=int, default=0,
                    help="joints per population for the first-pass failure counts (0: skip)")
    ap.add_argument("--engines", default=",".join(v for v in VARIANTS if v != "batched-refined"),
                    help="comma-separated, of: " + ", ".join(VARIANTS))
    ap.add_argument("--reference", default="batched-dense",
                    help="the engine the ratios and the agreement are against")
    args = ap.parse_args()
    # the command line's XLA flags (rzeppa_jax._xla), before the first computation
    print(f"XLA flags set: {rz.use_measured_cpu_flags()}", flush=True)
    engines = args.engines.split(",")
    unknown = sorted(set(engines + [args.reference]) - set(VARIANTS))
    if unknown or args.reference not in engines:
        ap.error(f"--engines {args.engines} --reference {args.reference}: allowed engines "
                 + ", ".join(VARIANTS) + ", the reference among them")
    params, beta, spec = rz.JointParams(), 15 * rz.DEG, mc.ToleranceSpec.paper()
    key = jax.random.key(0)
    xi = jax.vmap(lambda i: spec.standard_sample(jax.random.fold_in(key, i)))(
        jnp.arange(args.chunk))
    rows, r = {}, {}
    for engine in engines:
        st = rz.QuasiStaticSettings(**VARIANTS[engine])
        lower, comp, run, r[engine], ok = timings(st, params, beta, spec, xi, args.repeats)
        rows[engine] = (lower, comp, run, int(ok.sum()))
        print(engine, rows[engine], flush=True)
    b = r[args.reference][:, :-1]
    ptp = np.ptp(b, axis=1, keepdims=True)
    rms = lambda x: np.sqrt(np.mean((x - x.mean(1, keepdims=True)) ** 2, axis=1))  # noqa: E731
    print(f"\nOne Monte Carlo chunk of {args.chunk} joints, the paper's tolerances, 15 deg, "
          f"128 angles; run: median of {args.repeats}\n")
    print("| engine | trace + lower s | XLA compile s | total s | run s | samples/min | "
          "converged |")
    print("|---|---|---|---|---|---|---|")
    ref = rows[args.reference]
    for engine, (lower, comp, run, nok) in rows.items():
        print(f"| {engine} | {lower:.1f} | {comp:.1f} | {lower + comp:.1f} "
              f"({(ref[0] + ref[1]) / (lower + comp):.1f}x) | {run:.2f} "
              f"({ref[2] / run:.2f}x) | {args.chunk / run * 60:.0f} | {nok}/{args.chunk} |")
    for engine in engines:
        if engine == args.reference:
            continue
        a = r[engine][:, :-1]
        print(f"\nagreement: max |r_{engine} - r_{args.reference}| / peak-to-peak = "
              f"{np.max(np.abs(a - b) / ptp):.1e}; max |RMS ratio - 1| = "
              f"{np.max(np.abs(rms(a) / rms(b) - 1)):.1e}")
    if args.population:
        print(f"\nfirst-pass failures (before the fallback), {args.population} joints, "
              f"chunks of {args.chunk}:")
        for engine in engines:
            st = rz.QuasiStaticSettings(**VARIANTS[engine])
            for name, k in first_pass_failures(st, params, beta, args.population,
                                               args.chunk).items():
                print(f"  {engine}: {name}: {k} of {args.population}", flush=True)


if __name__ == "__main__":
    main()
