"""Speed of the quasi-static path against the dynamic one, in the same run.

    python experiments/bench_quasistatic.py [--repeats 5] [--batch 64]

For the paper's flatness case at 15 deg: compile and median run time of one revolution's
irregularity (128 angles) and of its value-and-gradient with respect to all 30 errors, for the
quasi-static path and for the dynamic path (default Kvaerno4, and Tsit5); then Monte Carlo
throughput of the quasi-static irregularity vmapped over a batch of random error samples.
Medians, because this machine is shared and noisy.
"""

from __future__ import annotations

import argparse
import statistics
import time

import jax
import jax.numpy as jnp
import numpy as np

import rzeppa_jax as rz
from rzeppa_jax import metrics
from rzeppa_jax.quasistatic import irregularity


def timed(fn, *args, repeats=5):
    t0 = time.perf_counter()
    jax.block_until_ready(fn(*args))
    first = time.perf_counter() - t0
    runs = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        runs.append(time.perf_counter() - t0)
    med = statistics.median(runs)
    return max(first - med, 0.0), med


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--no-dynamic-grad", action="store_true")
    ap.add_argument("--mc-only", action="store_true", help="only the Monte Carlo throughput")
    args = ap.parse_args()
    params = rz.JointParams()
    beta = 15 * rz.DEG
    errors = rz.paper_flatness()
    qs = rz.QuasiStaticSettings()

    def qs_metric(e):
        r, _ = irregularity(params, e, beta, qs)
        return metrics.mean_square(r)

    rows = []
    if not args.mc_only:
        single_path_table(rows, qs_metric, params, errors, beta, args)
    monte_carlo(params, beta, qs, args)


def single_path_table(rows, qs_metric, params, errors, beta, args):
    f = jax.jit(qs_metric)
    rows.append(("quasi-static, value", *timed(f, errors, repeats=args.repeats)))
    vg = jax.jit(jax.value_and_grad(qs_metric))
    rows.append(("quasi-static, value+grad", *timed(vg, errors, repeats=args.repeats)))
    for name, st in [
        ("dynamic Kvaerno4", rz.SolverSettings(samples_per_revolution=128)),
        ("dynamic Tsit5", rz.SolverSettings(samples_per_revolution=128, solver="tsit5")),
    ]:
        def dyn_metric(e, st=st):
            return metrics.mean_square(rz.simulate(params, e, beta, st, throw=False).irregularity)

        rows.append((f"{name}, value", *timed(jax.jit(dyn_metric), errors, repeats=3)))
        if not args.no_dynamic_grad and st.solver == "tsit5":
            rows.append((f"{name}, value+grad",
                         *timed(jax.jit(jax.value_and_grad(dyn_metric)), errors, repeats=3)))
    base = rows[0][2]
    print("\nflatness joint, beta = 15 deg: one revolution's mean square irregularity "
          "(dynamic: settle + measure revolution)")
    print(f"{'path':34s} {'compile s':>9s} {'run s':>8s} {'x quasi-static value':>21s}")
    for name, comp, med in rows:
        print(f"{name:34s} {comp:9.1f} {med:8.3f} {med / base:21.1f}")



def monte_carlo(params, beta, qs, args):
    """Uniform random errors at the paper's magnitudes, vmapped."""
    key = jax.random.key(0)
    k1, k2, k3 = jax.random.split(key, 3)
    b = args.batch
    samples = rz.Errors(
        cage_flatness=jax.random.uniform(k1, (b, 6), minval=-0.2, maxval=0.2) * rz.MM,
        inner_groove_radius=jax.random.uniform(k2, (b, 6), minval=-0.1, maxval=0.1) * rz.MM,
        inner_groove_inclination=jax.random.uniform(k3, (b, 6), minval=-0.2, maxval=0.2)
        * rz.DEG,
        outer_groove_radius=jnp.zeros((b, 6)),
        outer_groove_inclination=jnp.zeros((b, 6)),
    )

    @jax.jit
    def batch(e):
        r, res = jax.vmap(lambda e_: irregularity(params, e_, beta, qs))(e)
        return jax.vmap(lambda x: metrics.order_amplitudes(x, qs.samples_per_revolution))(r), res

    comp, med = timed(batch, samples, repeats=max(2, args.repeats // 2))
    amps, res = batch(samples)

    one = jax.jit(lambda e_: irregularity(params, e_, beta, qs)[0])
    first = jax.tree.map(lambda x: x[0], samples)
    jax.block_until_ready(one(first))
    n_loop = min(b, 16)
    t0 = time.perf_counter()
    for i in range(n_loop):
        jax.block_until_ready(one(jax.tree.map(lambda x, i=i: x[i], samples)))
    loop = (time.perf_counter() - t0) / n_loop
    print(f"\nPython loop over jitted single samples: {loop:.3f} s per sample = "
          f"{60 / loop:.0f} samples per minute; vmap is {loop * b / med:.1f}x faster")
    n_ok = int(np.sum(np.asarray(res._value) == 0))
    print(f"\nMonte Carlo (quasi-static, vmap over {b} random error samples): compile {comp:.1f} s, "
          f"{med:.2f} s per batch = {60 * b / med:.0f} samples per minute "
          f"({n_ok}/{b} converged; largest order-1 amplitude {float(jnp.max(amps[:, 1])):.3g})")


if __name__ == "__main__":
    main()
