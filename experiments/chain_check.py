"""The batched engine's chain-start check (``qs_sweep``, ``SolverHints.check_chain_starts``) on
against off, on the clearance model, same joints, same process, calls alternating:

    python experiments/chain_check.py            # 16 joints of the paper's tolerances, 15 deg

Prints each program's compile time, whether the two agree (where neither chain disagrees they
are the same roots), and the median time of each and of the pairwise ratio (this shared
machine's speed moves both).  The check's price where no chain disagrees is one more angle per
chain; where one does, that chain runs again.
"""

import argparse
import dataclasses
import time

import jax
import jax.numpy as jnp
import numpy as np

import rzeppa_jax as rz
from rzeppa_jax import montecarlo as mc
from rzeppa_jax.contact import ClearanceContact
from rzeppa_jax.kinematics import make_model
from _timing import alternate  # experiments/_timing.py (run as a script)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--chunk", type=int, default=16)
    ap.add_argument("--repeats", type=int, default=5, help="pairs of calls")
    ap.add_argument("--beta", type=float, default=15.0, help="articulation [deg]")
    args = ap.parse_args()
    print(f"XLA flags set: {rz.use_measured_cpu_flags()}", flush=True)
    params, spec = rz.JointParams(contact=ClearanceContact()), mc.ToleranceSpec.paper()
    settings = rz.QuasiStaticSettings()
    xi = jax.vmap(lambda i: spec.standard_sample(jax.random.fold_in(jax.random.key(0), i)))(
        jnp.arange(args.chunk))
    hints, programs = ClearanceContact.hints, {}
    try:
        for name, check in (("checked", True), ("unchecked", False)):
            # the hints are read while tracing: each program keeps the ones it was traced with
            ClearanceContact.hints = dataclasses.replace(hints, check_chain_starts=check)

            def run(xi):
                models = jax.vmap(lambda x: make_model(params, spec.scale(x),
                                                       args.beta * rz.DEG))(xi)
                return settings.irregularity_batch(models)
            t = time.perf_counter()
            programs[name] = jax.jit(run).lower(xi).compile()
            print(f"{name}: compile {time.perf_counter() - t:.0f} s", flush=True)
    finally:
        ClearanceContact.hints = hints
    (r0, ok0), (r1, ok1) = (jax.block_until_ready(f(xi)) for f in programs.values())
    r0, r1, both = np.asarray(r0), np.asarray(r1), np.asarray(ok0 & ok1)
    diff = (np.abs(r0 - r1).max(axis=1) / np.ptp(r0, axis=1))[both]
    print(f"converged {int(np.sum(ok0))} / {int(np.sum(ok1))} of {args.chunk}; largest |r "
          f"difference| / peak-to-peak where both converged {diff.max() if diff.size else 0:.2e}")
    times = alternate(programs, xi, repeats=args.repeats)
    ratio = np.array(times["checked"]) / np.array(times["unchecked"])
    print(", ".join(f"{k} median {np.median(v):.2f} s" for k, v in times.items())
          + f"; checked / unchecked median {np.median(ratio):.3f} (quartiles "
          f"{np.percentile(ratio, 25):.3f} .. {np.percentile(ratio, 75):.3f})")


if __name__ == "__main__":
    main()
