"""The batched quasi-static engine against an earlier revision of itself, in one process,
calls alternating: the speed ratio this noisy machine can resolve.

    python experiments/ab_qs_engine.py --rev 7e27526                  # chunk of 16, paper's
    python experiments/ab_qs_engine.py --rev 7e27526 --chunk 64 --population inclination

``rzeppa_jax/qs_batched.py`` as it was at ``--rev`` (``git show``; run from a clone) is loaded
into the installed package as a second module, beside the current one, and from 2026-12-24 on
(the sweep moved to ``qs_sweep``) the revision's ``qs_sweep.py`` too, importing that
``qs_batched``, so both sweep the same joints with the same residual and settings; only the
engine's loops differ (a revision whose engine needs other modules than today's cannot be
compared this way).  Each call of one
is followed by a call of the other: the shared machine's speed, which moves 1.5-3x within
minutes, moves both, and the median of the pairwise time ratios is the figure (with its
quartiles); minima and medians of each are printed too.  Also printed: the largest difference
of the irregularities, relative to each joint's peak-to-peak, and the Newton passes per lane
and angle.

Populations: the paper's error sizes as tolerances (``ToleranceSpec.paper``), cage flatness
U[-0.2, 0.2] mm per window, or every groove's inclination U[-0.5, 0.5] deg (issue 18's two).
"""

from __future__ import annotations

import argparse
import importlib.util
import pathlib
import subprocess
import sys
import tempfile
import time

import jax
import jax.numpy as jnp
import numpy as np

import rzeppa_jax as rz
from rzeppa_jax import montecarlo as mc
from rzeppa_jax import qs_sweep
from rzeppa_jax.kinematics import make_model
from rzeppa_jax.quasistatic import _newton_atol
from _timing import alternate  # experiments/_timing.py (run as a script)

POPULATIONS = {
    "paper": lambda: mc.ToleranceSpec.paper(),
    "flatness": lambda: mc.ToleranceSpec.from_engineering(cage_flatness_mm=0.2),
    "inclination": lambda: mc.ToleranceSpec.from_engineering(
        inner_groove_inclination_deg=0.5, outer_groove_inclination_deg=0.5),
}


def _load(rev: str, module: str, replace=()):
    """rzeppa_jax/<module>.py at ``rev``, as the module rzeppa_jax.<module>_<rev>, with the
    source's strings ``replace`` (old, new) replaced first."""
    root = pathlib.Path(__file__).resolve().parents[1]
    source = subprocess.run(["git", "-C", str(root), "show", f"{rev}:rzeppa_jax/{module}.py"],
                            check=True, capture_output=True, text=True).stdout
    for old, new in replace:
        source = source.replace(old, new)
    path = pathlib.Path(tempfile.mkdtemp()) / f"{module}.py"
    path.write_text(source)
    name = f"rzeppa_jax.{module}_{rev.replace('~', '_').replace('^', '_')}"
    spec = importlib.util.spec_from_file_location(name, path)
    loaded = importlib.util.module_from_spec(spec)
    sys.modules[name] = loaded
    spec.loader.exec_module(loaded)
    return loaded


def load_revision(rev: str):
    """The sweep at ``rev``: its qs_batched (up to 2026-12-23, the sweep was there), or from
    2026-12-24 on its qs_sweep, which imports the revision's qs_batched."""
    batched = _load(rev, "qs_batched")
    if hasattr(batched, "sweep"):
        return batched
    suffix = batched.__name__.rsplit(".", 1)[1]
    return _load(rev, "qs_sweep", [("from .qs_batched import", f"from .{suffix} import")])


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--rev", required=True, help="the earlier revision (git)")
    ap.add_argument("--chunk", type=int, default=16)
    ap.add_argument("--repeats", type=int, default=30, help="pairs of calls")
    ap.add_argument("--population", choices=sorted(POPULATIONS), default="paper")
    ap.add_argument("--beta", type=float, default=15.0, help="articulation [deg]")
    args = ap.parse_args()
    print(f"XLA flags set: {rz.use_measured_cpu_flags()}", flush=True)
    params, beta, spec = rz.JointParams(), args.beta * rz.DEG, POPULATIONS[args.population]()
    settings = rz.QuasiStaticSettings()
    xi = jax.vmap(lambda i: spec.standard_sample(jax.random.fold_in(jax.random.key(0), i)))(
        jnp.arange(args.chunk))
    engines = {args.rev: load_revision(args.rev), "current": qs_sweep}
    programs = {}
    for name, module in engines.items():
        def run(xi, module=module):
            models = jax.vmap(lambda x: make_model(params, spec.scale(x), beta))(xi)
            return module.sweep(models, settings, _newton_atol(settings, models))
        t = time.perf_counter()
        programs[name] = jax.jit(run).lower(xi).compile()
        print(f"{name}: compile {time.perf_counter() - t:.1f} s", flush=True)
    out = {k: jax.block_until_ready(f(xi)) for k, f in programs.items()}
    (r0, ok0, _), (r1, ok1, _) = out[args.rev], out["current"]
    r0, r1 = np.asarray(r0), np.asarray(r1)
    print(f"{args.population}, {args.chunk} joints, {args.beta:g} deg: converged "
          f"{int(np.sum(ok0))} / {int(np.sum(ok1))}; largest |r difference| / peak-to-peak "
          f"{np.max(np.abs(r1 - r0).max(axis=1) / np.ptp(r0, axis=1)):.2e}")
    for name, (_, _, p) in out.items():
        lanes = np.asarray(p.lanes)
        print(f"  {name}: Newton passes per lane and angle {lanes.mean():.2f}")
    times = alternate(programs, xi, repeats=args.repeats)
    for k, ts in times.items():
        print(f"  {k}: min {min(ts):.4f} s, median {np.median(ts):.4f} s: "
              f"{60 * args.chunk / np.median(ts):.0f} samples/min at the median")
    ratio = np.asarray(times[args.rev]) / np.asarray(times["current"])
    q25, q75 = np.percentile(ratio, [25, 75])
    print(f"  speed-up, current over {args.rev} (median of {args.repeats} pairwise ratios): "
          f"{np.median(ratio):.3f}x (quartiles {q25:.3f}, {q75:.3f})")


if __name__ == "__main__":
    main()
