"""The clearance contact model on the batched quasi-static engine against the per-joint one,
same joints, same run; and, with ``--radius-scan``, what one groove-radius error does to it.

    python experiments/clearance_engine.py                 # 64 joints, chunks of 16, 15 deg
    python experiments/clearance_engine.py --n 128 --chunk 32
    python experiments/clearance_engine.py --radius-scan

Population: the paper's error sizes as tolerances (``ToleranceSpec.paper``), seed 0, default
play (``ClearanceContact()``).  Each engine's chunk program is compiled first (timed apart),
then the chunks run one at a time (the batched engine's clearance chunks hold LAPACK's
solves, as the per-joint engine's do: ``distributed.chunk_threads``); printed: joints a minute
of each, the ratio, the joints each could not converge, and the largest difference of the
irregularities, relative to each joint's peak-to-peak, where both converged.

``--radius-scan``: the ideal joint with one inner groove's medial radius off by +-e and one
outer groove's by -e (e = 5 um to 0.1 mm), the largest ball load and the peak-to-peak: a
shallow groove is an interference fit past the radial play, a deep one leaves its ball loose
(docs/guides/clearance.md, "The play sets the groove radius tolerance").
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np

import rzeppa_jax as rz
from rzeppa_jax import montecarlo as mc
from rzeppa_jax import study
from rzeppa_jax.contact import ClearanceContact
from rzeppa_jax.kinematics import make_model
from rzeppa_jax.units import MM


def engines(n, chunk, beta_deg):
    spec = mc.ToleranceSpec.paper()
    xi = jax.vmap(lambda i: spec.standard_sample(jax.random.fold_in(jax.random.key(0), i)))(
        jnp.arange(n))
    params = rz.JointParams(contact=ClearanceContact())
    out = {}
    for engine in ("batched", "per-joint"):
        settings = rz.QuasiStaticSettings(engine=engine)

        def run(x, settings=settings):
            models = jax.vmap(lambda e: make_model(params, spec.scale(e), beta_deg * rz.DEG))(x)
            return settings.irregularity_batch(models)

        t = time.perf_counter()
        prog = jax.jit(run).lower(jax.tree.map(lambda a: a[:chunk], xi)).compile()
        compile_s = time.perf_counter() - t
        t = time.perf_counter()
        rs, oks = [], []
        for i in range(0, n, chunk):
            r, ok = jax.block_until_ready(prog(jax.tree.map(lambda a: a[i:i + chunk], xi)))
            rs.append(np.asarray(r))
            oks.append(np.asarray(ok))
        run_s = time.perf_counter() - t
        out[engine] = (np.concatenate(rs), np.concatenate(oks), run_s)
        failed = n - int(out[engine][1].sum())
        print(f"{engine}: compile {compile_s:.1f} s, run {run_s:.1f} s, "
              f"{60 * n / run_s:.0f} joints/min, not converged {failed}", flush=True)
    (rb, okb, tb), (rp, okp, tp) = out["batched"], out["per-joint"]
    both = okb & okp
    diff = np.abs(rb - rp).max(axis=1) / np.ptp(rp, axis=1)
    print(f"batched over per-joint: {tp / tb:.2f}x; where both converged ({int(both.sum())}), "
          f"largest |r difference| / peak-to-peak {diff[both].max():.2e}; not converged: "
          f"batched {np.nonzero(~okb)[0].tolist()}, per-joint {np.nonzero(~okp)[0].tolist()}")


def radius_scan(beta_deg):
    c = ClearanceContact()
    params = rz.JointParams(contact=c)
    settings = rz.QuasiStaticSettings()
    beta = beta_deg * rz.DEG
    ideal = rz.quasistatic(params, rz.Errors(), beta, settings)
    f0 = float(np.max(study.contact_forces_per_ball(c, ideal.obs)))
    print(f"ideal: largest ball load {f0:.0f} N, p-p {np.ptp(ideal.irregularity) * 100:.4f} %")
    for field, sign, what in (("inner_groove_radius", 1, "shallow"),
                              ("outer_groove_radius", -1, "shallow"),
                              ("inner_groove_radius", -1, "deep")):
        for e in (0.005, 0.01, 0.015, 0.02, 0.025, 0.03, 0.05, 0.1):
            err = rz.Errors(**{field: jnp.zeros(6).at[0].set(sign * e * MM)})
            res = rz.quasistatic(params, err, beta, settings)
            f = float(np.max(study.contact_forces_per_ball(c, res.obs)))
            print(f"{field} {sign * e:+.3f} mm ({what}): largest ball load {f:.0f} N "
                  f"({f / f0:.2f} x), p-p {np.ptp(res.irregularity) * 100:.4f} %", flush=True)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=64)
    ap.add_argument("--chunk", type=int, default=16)
    ap.add_argument("--beta", type=float, default=15.0, help="articulation [deg]")
    ap.add_argument("--radius-scan", action="store_true")
    args = ap.parse_args()
    print(f"XLA flags set: {rz.use_measured_cpu_flags()}", flush=True)
    if args.radius_scan:
        radius_scan(args.beta)
    else:
        engines(args.n, args.chunk, args.beta)


if __name__ == "__main__":
    main()
