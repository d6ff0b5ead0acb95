"""How many input angles the peak-to-peak needs: a population's quasi-static irregularity at
128 equally spaced angles against a dense sweep of the same joints, and the worst joint again
at a far denser grid (issue 18's second defect: the sharp extrema where a ball unloads).

    python experiments/dense_angles.py                       # inclination, 32 joints
    python experiments/dense_angles.py --population flatness --n 64

Each sweep is the batched engine's (``QuasiStaticSettings(samples_per_revolution=...)``), so
the coarse grids are exact subsets of the dense one (every 16th angle of 2,048 is one of the
128); a joint whose dense sweep fails is reported and left out of the statistics.  Also the
128-angle sweep with the refinement between the samples (``QuasiStaticSettings(refine=True)``).
Populations as ``experiments/ab_qs_engine.py``'s, 15 deg.
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np

import rzeppa_jax as rz
from rzeppa_jax.kinematics import make_model

from ab_qs_engine import POPULATIONS  # noqa: E402  (same folder)


def sweep(spec, xi, beta, n):
    st = rz.QuasiStaticSettings(samples_per_revolution=n)
    models = lambda xi: jax.vmap(lambda x: make_model(rz.JointParams(), spec.scale(x), beta))(  # noqa: E731
        xi)
    t = time.perf_counter()
    r, ok = jax.block_until_ready(jax.jit(lambda xi: st.irregularity_batch(models(xi)))(xi))
    print(f"  {n} angles: {time.perf_counter() - t:.1f} s with compile, "
          f"{int(ok.sum())}/{ok.size} converged", flush=True)
    return np.asarray(r)[:, :-1], np.asarray(ok)


def refined(spec, xi, beta):
    """Each joint's (hi, lo) at 128 angles with the refinement between the samples
    (``QuasiStaticSettings(refine=True)``, ``rzeppa_jax.qs_extrema``)."""
    st = rz.QuasiStaticSettings(refine=True)
    models = lambda xi: jax.vmap(lambda x: make_model(rz.JointParams(), spec.scale(x), beta))(  # noqa: E731
        xi)
    t = time.perf_counter()
    _, ok, hi, lo = jax.block_until_ready(jax.jit(lambda xi: st.extremes_batch(models(xi)))(xi))
    print(f"  128 angles refined: {time.perf_counter() - t:.1f} s with compile, "
          f"{int(ok.sum())}/{ok.size} converged", flush=True)
    return np.asarray(hi), np.asarray(lo)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--population", choices=sorted(POPULATIONS), default="inclination")
    ap.add_argument("--n", type=int, default=32, help="joints")
    ap.add_argument("--dense", type=int, default=2048, help="angles of the dense sweep")
    ap.add_argument("--fine", type=int, default=32768, help="angles for the worst joint")
    args = ap.parse_args()
    print(f"XLA flags set: {rz.use_measured_cpu_flags()}", flush=True)
    spec, beta = POPULATIONS[args.population](), 15 * rz.DEG
    xi = jax.vmap(lambda i: spec.standard_sample(jax.random.fold_in(jax.random.key(0), i)))(
        jnp.arange(args.n))
    print(f"{args.population} population, {args.n} joints, 15 deg")
    coarse, ok_c = sweep(spec, xi, beta, 128)
    dense, ok_d = sweep(spec, xi, beta, args.dense)
    step = args.dense // 128
    same = np.max(np.abs(dense[:, ::step] - coarse), axis=1) / np.ptp(coarse, axis=1)
    good = ok_c & ok_d
    print(f"dense sweep failed on joints {np.flatnonzero(~ok_d).tolist()}; at the 128 shared "
          f"angles the two sweeps differ by > 1e-6 of the peak-to-peak on joints "
          f"{np.flatnonzero(good & (same > 1e-6)).tolist()} (another root)")
    ref = np.ptp(dense[good], axis=1)
    print(f"\n| angles | peak-to-peak deficit against {args.dense}: mean | median | max |")
    print("|---|---|---|---|")
    for n in (128, 256, 512, 1024):
        d = 1 - np.ptp(dense[good][:, ::args.dense // n], axis=1) / ref
        print(f"| {n} | {d.mean():.2%} | {np.median(d):.2%} | {d.max():.2%} |")
    hi, lo = refined(spec, xi, beta)
    d = 1 - (hi - lo)[good] / ref
    print(f"| 128 refined | {d.mean():.2%} | {np.median(d):.2%} | {d.max():.2%} | "
          f"({int(np.sum(d > 0.002))} of {d.size} joints over 0.2 %)")
    worst = int(np.flatnonzero(good)[np.argmax(1 - np.ptp(coarse[good], axis=1) / ref)])
    fine, ok_f = sweep(spec, jax.tree.map(lambda x: x[worst:worst + 1], xi), beta, args.fine)
    f = fine[0]
    print(f"\nworst joint ({worst}) at {args.fine} angles (converged: {bool(ok_f[0])}): "
          f"peak-to-peak {np.ptp(f):.4e}, max {f.max():.4e}")
    for n in (128, args.dense):
        s = f[::args.fine // n]
        print(f"  {n} of them: peak-to-peak {np.ptp(s):.4e} ({1 - np.ptp(s) / np.ptp(f):.1%} "
              f"low), max {s.max():.4e} ({1 - s.max() / f.max():.1%} low)")
    k = int(np.argmax(f))
    window = f[(k - 12 + np.arange(25)) % args.fine]
    print(f"  r around its maximum (angle {360 * k / args.fine:.2f} deg, every "
          f"{360 / args.fine:.4f} deg), 1e-4: " + " ".join(f"{x * 1e4:.3f}" for x in window))


if __name__ == "__main__":
    main()
