"""The clearance contact model on the batched quasi-static engine against its chain starts
before 2026-12-25 and against the per-joint engine, same joints, same run; and, with
``--radius-scan``, what one groove-radius error does to it.

    python experiments/clearance_engine.py                 # 64 joints, chunks of 16, 15 deg
    python experiments/clearance_engine.py --n 128 --chunk 32 --repeats 5
    python experiments/clearance_engine.py --radius-scan

Population: the paper's error sizes as tolerances (``ToleranceSpec.paper``), seed 0, default
play (``ClearanceContact()``).  Engines: "batched" (the package's: each chain started from the
nominal joint's root, ``qs_sweep.nominal_starts``), the same with every chain started by the
per-joint trust region from the ideal kinematics (the package's before 2026-12-25,
``trust_region_starts`` below, patched in while its program is traced), and "per-joint".
Each engine's chunk program is compiled first (timed apart), then every engine runs the n
joints, one chunk at a time, in turn, ``--repeats`` rounds (the machine's speed moves all of
them); printed: joints a minute of each (median), the ratio to the per-joint engine (of the
medians), the joints each could not converge, and the largest difference of the
irregularities from the per-joint engine's, relative to each joint's peak-to-peak, where both
converged.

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
import optimistix as optx

import rzeppa_jax as rz
from rzeppa_jax import montecarlo as mc
from rzeppa_jax import qs_batched, qs_sweep, study
from rzeppa_jax.contact import ClearanceContact
from rzeppa_jax.kinematics import make_model
from rzeppa_jax.units import MM

from _timing import alternate  # noqa: E402  (same folder: programs timed round-robin)


def trust_region_starts(models, settings, theta0):
    """The batched engine's chain starts before 2026-12-25 (``qs_sweep.chain_starts`` then):
    every lane's root by the per-joint engine's trust region from the ideal kinematics, with
    the balls seated in their play (38-256 steps a lane, in lockstep)."""
    def one(model, th):
        z, result, _ = settings._start_root(model, th)
        jac = qs_batched.value_and_jacobian(settings._residual, z, th, model)[1]
        v = -qs_batched.pivoted_solve(jac[:, :-1], jac[:, -1])
        return z, v, (result == optx.RESULTS.successful) & jnp.all(jnp.isfinite(v))

    z, v, ok = jax.vmap(jax.vmap(one, in_axes=(None, 0)), in_axes=(0, None))(
        jax.lax.stop_gradient(models), theta0)
    return z, v, ok, False


ENGINES = {  # name: (QuasiStaticSettings.engine, what is patched while its program is traced)
    "batched": ("batched", {}),
    "batched before 2026-12-25 (trust-region starts)": (
        "batched", {"chain_starts": trust_region_starts}),
    "per-joint": ("per-joint", {}),
}


def _patched(patch):
    """Set the attributes of qs_sweep that ``patch`` names; returns what to restore."""
    before = {k: getattr(qs_sweep, k) for k in patch}
    for k, v in patch.items():
        setattr(qs_sweep, k, v)
    return before


def engines(n, chunk, beta_deg, repeats):
    """Each engine's chunk program compiled (timed apart), then each engine's pass over the
    n joints, the engines in turn, ``repeats`` rounds (``_timing.alternate``): medians."""
    spec = mc.ToleranceSpec.paper()
    xi = jax.vmap(lambda i: spec.standard_sample(jax.random.fold_in(jax.random.key(0), i)))(
        jnp.arange(n))
    params = rz.JointParams(contact=ClearanceContact())
    progs = {}
    for name, (engine, patch) in ENGINES.items():
        settings = rz.QuasiStaticSettings(engine=engine)

        def run(x, settings=settings):
            models = jax.vmap(lambda e: make_model(params, spec.scale(e), beta_deg * rz.DEG))(x)
            return settings.irregularity_batch(models)

        before = _patched(patch)  # traced now, in this program only
        t = time.perf_counter()
        progs[name] = jax.jit(run).lower(jax.tree.map(lambda a: a[:chunk], xi)).compile()
        _patched(before)
        print(f"{name}: compile {time.perf_counter() - t:.1f} s", flush=True)
    out = {}  # each engine's (r, ok) over the n joints, from its last timed pass

    def sweep_all(name):  # the n joints, one chunk at a time, on the host
        parts = [progs[name](jax.tree.map(lambda a: a[i:i + chunk], xi))
                 for i in range(0, n, chunk)]
        out[name] = tuple(np.concatenate([np.asarray(p[k]) for p in parts]) for k in (0, 1))
        return out[name]

    times = alternate({name: (lambda name=name: sweep_all(name)) for name in progs},
                      repeats=repeats)
    ref_r, ref_ok = out["per-joint"]
    for name, (r, ok) in out.items():
        run_s = float(np.median(times[name]))
        both = ok & ref_ok
        diff = np.abs(r - ref_r).max(axis=1) / np.ptp(ref_r, axis=1)
        print(f"{name}: {60 * n / run_s:.0f} joints/min (median of {repeats}), "
              f"{np.median(times['per-joint']) / run_s:.2f}x per-joint, "
              f"not converged {np.nonzero(~ok)[0].tolist()}, largest |r - per-joint's| / "
              f"peak-to-peak where both converged ({int(both.sum())}): "
              f"{diff[both].max():.2e}", flush=True)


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
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--radius-scan", action="store_true")
    args = ap.parse_args()
    print(f"XLA flags set: {rz.use_measured_cpu_flags()}", flush=True)
    if args.radius_scan:
        radius_scan(args.beta)
    else:
        engines(args.n, args.chunk, args.beta, args.repeats)


if __name__ == "__main__":
    main()
