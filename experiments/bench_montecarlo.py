"""Monte Carlo throughput: the vmapped (and device-sharded) batch against a Python loop over
single jitted simulations, in the same run, for several chunk sizes; on the quasi-static path
the engines of ``experiments/qs_engines.py`` ("batched", the default, with the per-ball
Jacobian; "batched-dense", the same engine with ``jax.jacfwd`` of the whole residual, the
default before 2026-12-21; "per-joint", the vmapped single-joint sweep), with their compile
times and the ratio to "batched-dense" at the same chunk size; and the allocation's per-sample
program (value and gradient w.r.t. the 30 errors, ``allocate.SampleEvaluator``: the batched
sweep, then the gradient at its roots) with the gradient taken either way
(``QuasiStaticSettings.gradient``: "tangent", the default, or "dense", the program before
2026-12-22; "tangent" also with one chunk at a time, the evaluator's chunks otherwise running
side by side, one a core), with the ratio to "dense" at the same chunk size; the value-only
rows also with chunks side by side (one a core, as ``rzeppa montecarlo`` runs them where
the chunk's program allows, ``distributed.chunk_threads``); and the clearance contact model's
value only (``--clearance`` chunk sizes, ``--n-clearance`` joints), one chunk at a time and
side by side.

    python experiments/bench_montecarlo.py            # quasi-static n = 256, dynamic n = 16
    python experiments/bench_montecarlo.py --quick    # fewer chunk sizes
    python experiments/bench_montecarlo.py --qs-only  # the quasi-static rows alone
    python experiments/bench_montecarlo.py --qs-only --engines batched,batched-dense --chunks 16,64
    python experiments/bench_montecarlo.py --qs-only --engines batched --chunks 16 --gradients 16,64
    python experiments/bench_montecarlo.py --qs-only --engines batched --chunks 16,64 \
        --gradients 16 --clearance 16 --n-clearance 64        # issue 18's three figures

Samples: the paper's error sizes as tolerances on every window and inner groove (flatness
+-0.2 mm, inner groove radius +-0.3 mm, inclination +-0.5 deg, uniform), beta = 15 deg.
Each timing is the median of ``--repeats`` runs after a compile run (compile reported apart).
"""

from __future__ import annotations

import argparse

import equinox as eqx
import jax
import numpy as np

import rzeppa_jax as rz
from rzeppa_jax import montecarlo as mc
from rzeppa_jax.distributed import chunk_threads, side_by_side
from rzeppa_jax.quasistatic import irregularity

from bench_quasistatic import timed  # noqa: E402  (same folder; median of repeats)
from qs_engines import VARIANTS  # noqa: E402  (same folder)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=256)
    ap.add_argument("--n-dynamic", type=int, default=16)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--qs-only", action="store_true", help="skip the dynamic rows")
    ap.add_argument("--chunks", type=str, default=None,
                    help="quasi-static chunk sizes, comma-separated (default 16,64,256)")
    ap.add_argument("--engines", default=",".join(VARIANTS),
                    help="quasi-static engines, comma-separated, of: " + ", ".join(VARIANTS))
    ap.add_argument("--gradients", default="16,64",
                    help="the allocation program's chunk sizes, comma-separated ('' skips it)")
    ap.add_argument("--clearance", default="16",
                    help="the clearance model's chunk sizes, comma-separated ('' skips it)")
    ap.add_argument("--n-clearance", type=int, default=64)
    args = ap.parse_args()
    # the command line's XLA flags (rzeppa_jax._xla), before the first computation
    print(f"XLA flags set: {rz.use_measured_cpu_flags()}", flush=True)
    engines = args.engines.split(",")
    if set(engines) - set(VARIANTS):
        ap.error(f"--engines {args.engines}: allowed " + ", ".join(VARIANTS))
    params, beta, spec = rz.JointParams(), 15 * rz.DEG, mc.ToleranceSpec.paper()
    key = jax.random.key(0)
    print(f"devices: {jax.devices()}")
    rows = []

    # --- quasi-static: Python loop over the jitted single-sample function
    qs = rz.QuasiStaticSettings()
    single = jax.jit(lambda e: irregularity(params, e, beta, qs)[0])
    n_loop = min(32, args.n)
    errs = [spec.sample(key, i) for i in range(n_loop)]
    comp, med = timed(lambda: [single(e) for e in errs], repeats=args.repeats)
    loop_rate = n_loop / med * 60
    rows.append(("quasi-static", "Python loop (jit per sample)", "-", comp, loop_rate, 1.0,
                 None))

    chunks = (32, 128) if args.quick else (16, 64, 256)
    if args.chunks:
        chunks = tuple(int(c) for c in args.chunks.split(","))
    dense = {}
    for engine in sorted(engines, key=lambda e: e != "batched-dense"):  # the reference first
        st = rz.QuasiStaticSettings(**VARIANTS[engine])
        for c in chunks:
            ev = mc.make_evaluator(spec, params, beta, st)
            idx = np.arange(args.n)

            def run(ev=ev, c=c):
                return [ev(key, idx[i:i + c])["peak_to_peak"] for i in range(0, args.n, c)]

            comp, med = timed(run, repeats=args.repeats)
            rate = args.n / med * 60
            if engine == "batched-dense":
                dense[c] = rate
            rows.append(("quasi-static", f"{engine} engine, chunk {c}", c, comp, rate,
                         rate / loop_rate, rate / dense[c] if c in dense else None))
            print(rows[-1], flush=True)
            threads = chunk_threads(params, st)
            if threads > 1:  # as `rzeppa montecarlo` runs them: one chunk a core
                _, rate = _chunks_rate(ev, key, args.n, c, threads, args.repeats)
                rows.append(("quasi-static", f"{engine} engine, chunk {c}, {threads} chunks "
                             "side by side", c, 0.0, rate, rate / loop_rate,
                             rate / dense[c] if c in dense else None))
                print(rows[-1], flush=True)
    _gradient_rows(rows, args, params, beta, spec, key, loop_rate)
    _clearance_rows(rows, args, params, beta, spec, key, loop_rate)
    if args.qs_only:
        return _table(rows, args, 0)

    # --- dynamic (explicit Tsit5, the fast dynamic choice for studies): loop vs vmap
    dyn = rz.SolverSettings(solver="tsit5", samples_per_revolution=128)
    single_d = jax.jit(lambda e: rz.simulate(params, e, beta, dyn, throw=False).irregularity)
    nd = args.n_dynamic
    errs = [spec.sample(key, i) for i in range(nd)]
    comp, med = timed(lambda: [single_d(e) for e in errs], repeats=1)
    loop_d = nd / med * 60
    rows.append(("dynamic Tsit5", "Python loop (jit per sample)", "-", comp, loop_d, 1.0, None))
    for c in ((8,) if args.quick else (4, 16)):
        ev = mc.make_evaluator(spec, params, beta, dyn)
        idx = np.arange(nd)

        def run(ev=ev, c=c):
            return [ev(key, idx[i:i + c])["peak_to_peak"] for i in range(0, nd, c)]

        comp, med = timed(run, repeats=1)
        rate = nd / med * 60
        rows.append(("dynamic Tsit5", f"vmap, chunk {c}", c, comp, rate, rate / loop_d, None))
        print(rows[-1], flush=True)

    _table(rows, args, nd)


def _gradient_rows(rows, args, params, beta, spec, key, loop_rate):
    """The allocation's value-and-gradient program, each way of taking the gradient at the
    roots, the reference ("dense") first."""
    from rzeppa_jax.allocate import SampleEvaluator
    from rzeppa_jax.errors import errors_to_flat

    if not args.gradients:
        return
    flat = np.stack([np.asarray(errors_to_flat(spec.sample(key, i))) for i in range(args.n)])
    dense = {}
    for how, threads in (("dense", None), ("tangent", 1), ("tangent", None)):
        st = rz.QuasiStaticSettings(gradient=how)
        for c in (int(c) for c in args.gradients.split(",")):
            ev = SampleEvaluator(params, st, "peak_to_peak", chunk_size=c)
            ev.threads = ev.threads if threads is None else threads
            comp, med = timed(lambda ev=ev: ev.at_errors(flat, beta)[1], repeats=args.repeats)
            rate = args.n / med * 60
            dense.setdefault(c, rate)
            side = f", {ev.threads} chunks side by side" if ev.threads > 1 else ""
            rows.append(("value + gradient", f"gradient at the roots: {how}, chunk {c}{side}", c,
                         comp, rate, rate / loop_rate, rate / dense[c]))
            print(rows[-1], flush=True)


def _chunks_rate(ev, key, n, c, threads, repeats):
    """(compile s, samples a minute) of the evaluator ``ev`` over samples 0..n-1 in chunks of
    c, ``threads`` chunks at a time (``distributed.side_by_side``, as a Monte Carlo runs them)."""
    idx = np.arange(n)
    blocks = [idx[i:i + c] for i in range(0, n, c)]
    comp, med = timed(lambda: side_by_side(lambda b: ev(key, b)["peak_to_peak"], blocks,
                                           threads), repeats=repeats)
    return comp, n / med * 60


def _clearance_rows(rows, args, params, beta, spec, key, loop_rate):
    """The clearance contact model's value-only Monte Carlo (the batched engine, the default
    play), one chunk at a time and side by side where its program allows (``chunk_threads``);
    "x loop" is against the springs' Python loop, as every other row."""
    from rzeppa_jax.contact import ClearanceContact

    if not args.clearance:
        return
    cl = eqx.tree_at(lambda p: p.contact, params, ClearanceContact())
    st = rz.QuasiStaticSettings()
    for c in (int(c) for c in args.clearance.split(",")):
        ev = mc.make_evaluator(spec, cl, beta, st)
        for threads in sorted({1, chunk_threads(cl, st)}):
            comp, rate = _chunks_rate(ev, key, args.n_clearance, c, threads, args.repeats)
            side = f", {threads} chunks side by side" if threads > 1 else ""
            rows.append(("clearance", f"batched engine, chunk {c}{side}", c, comp, rate,
                         rate / loop_rate, None))
            print(rows[-1], flush=True)


def _table(rows, args, nd):
    print(f"\nMonte Carlo throughput, beta 15 deg, paper's tolerances; n = {args.n} "
          f"(quasi-static), {nd} (dynamic); medians of {args.repeats} (dynamic: 1) runs; "
          "compile: the first run less the median (a chunk size's first chunk); x loop: "
          "against the Python loop of value-only solves; x reference: against batched-dense "
          "(value rows), against the dense gradient (value + gradient rows)\n")
    print("| path | evaluation | chunk | compile s | samples / min | x loop | x reference |")
    print("|---|---|---|---|---|---|---|")
    for path, how, c, comp, rate, ratio, vs_dense in rows:
        tail = "-" if vs_dense is None else f"{vs_dense:.2f}"
        print(f"| {path} | {how} | {c} | {comp:.1f} | {rate:.0f} | {ratio:.2f} | {tail} |")


if __name__ == "__main__":
    main()
