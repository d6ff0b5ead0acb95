"""The allocation's per-sample value and gradient, two ways side by side, in one run: how long
each program takes to trace and lower and to compile (XLA), how fast it runs, and whether they
agree (and with central differences of the forward engine).

    python experiments/alloc_gradient.py             # a chunk of 4, the paper's tolerances
    python experiments/alloc_gradient.py --only batched

"per-joint" is reverse mode through the single-joint sweep (optimistix's root finds with
``ImplicitAdjoint`` inside a scan over the angles, vmapped over chains and the chunk);
"batched" solves the chunk with the batched engine (``rzeppa_jax.qs_batched``), forward only,
then differentiates one Newton correction and the path rate at the roots
(``QuasiStaticSettings.rates_at_roots``): the same implicit-function gradient, no loop in the
reverse pass.  No compilation cache is used: each program is built in this process.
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
from rzeppa_jax.allocate import problem
from rzeppa_jax.errors import errors_to_flat


def timings(settings, params, beta, flat, weights, repeats):
    fn = problem._batch_value_and_grad
    t0 = time.perf_counter()
    lowered = fn.lower(params, beta, settings, flat, weights)
    t1 = time.perf_counter()
    compiled = lowered.compile()
    t2 = time.perf_counter()
    runs = []
    for _ in range(repeats + 1):
        t = time.perf_counter()
        y, g, ok, _ = jax.block_until_ready(compiled(params, beta, settings, flat, weights))
        runs.append(time.perf_counter() - t)
    return (t1 - t0, t2 - t1, statistics.median(runs[1:]), np.asarray(y), np.asarray(g),
            np.asarray(ok))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--chunk", type=int, default=4)
    ap.add_argument("--beta", type=float, default=15.0, help="articulation [deg]")
    ap.add_argument("--metric", default="peak_to_peak", choices=problem.ALLOC_METRICS)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--only", choices=("batched", "per-joint"))
    args = ap.parse_args()
    params = rz.JointParams()
    beta = jnp.asarray(args.beta * rz.DEG)
    spec = mc.ToleranceSpec.paper()
    keys = jax.random.split(jax.random.key(0), args.chunk)
    flat = jnp.stack([errors_to_flat(spec.scale(spec.standard_sample(k))) for k in keys])
    weights = jnp.asarray(problem.metric_weights(args.metric))
    engines = ("batched", "per-joint") if args.only is None else (args.only,)
    out = {}
    print(f"chunk of {args.chunk}, {args.beta} deg, metric {args.metric}, "
          f"{jax.devices()[0].platform}")
    print(f"{'engine':>10} {'trace+lower':>12} {'XLA compile':>12} {'run (median)':>13}")
    for eng in engines:
        settings = rz.QuasiStaticSettings(engine=eng)
        tl, tc, tr, y, g, ok = timings(settings, params, beta, flat, weights, args.repeats)
        out[eng] = (y, g, ok)
        print(f"{eng:>10} {tl:11.1f}s {tc:11.1f}s {tr:12.2f}s   ok {ok.sum()}/{ok.size}")
    if len(out) == 2:
        (yb, gb, okb), (yp, gp, okp) = out["batched"], out["per-joint"]
        both = okb & okp
        dy = np.max(np.abs(yb - yp)[both] / np.abs(yp[both]))
        gscale = np.max(np.abs(gp[both]), axis=1, keepdims=True)
        dg = np.max(np.abs(gb - gp)[both] / gscale)
        print(f"agreement on {both.sum()} joints: value {dy:.1e} relative, gradient {dg:.1e} "
              "of each joint's largest entry")
    # one entry of the gradient against a central difference of the batched forward program
    settings = rz.QuasiStaticSettings(engine="batched")
    y0, g0, _ = out.get("batched", out.get("per-joint"))[:3]
    i = int(np.argmax(np.abs(g0[0])))
    h = 1e-7 * max(float(jnp.max(jnp.abs(flat[0]))), 1e-6)
    e = np.asarray(flat)
    ep, em = e.copy(), e.copy()
    ep[:, i] += h
    em[:, i] -= h
    yp_, *_ = problem._batch_value_and_grad(params, beta, settings, jnp.asarray(ep), weights)
    ym_, *_ = problem._batch_value_and_grad(params, beta, settings, jnp.asarray(em), weights)
    fd = (np.asarray(yp_)[0] - np.asarray(ym_)[0]) / (2 * h)
    print(f"entry {i} of joint 0: gradient {g0[0, i]:.6e}, central difference {fd:.6e} "
          f"(h = {h:.1e})")


if __name__ == "__main__":
    main()
