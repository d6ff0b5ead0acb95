"""jaxlib 0.10.2's batched LAPACK kernels on CPU can deadlock XLA's thread pool: a program with
two *independent* batched linear solves (each ``jnp.linalg.solve`` is one LAPACK FFI call over
every lane, which splits its batch over the pool and waits for it, ``ParallelBatchMap``) hangs
at random, at 0 % CPU, once both calls run at the same time on a 2-core machine.  Found on
2026-12-22 when a first version of ``qs_batched.rates_at_roots`` solved for v and lambda =
G_z^-T e independently (2,048 lanes); gdb put both stuck threads in ``lapack_dtrsm_ffi``.  The
package's programs therefore chain their solves (each depends on the one before).

This script runs each variant in ``--trials`` fresh processes with a time limit and counts the
hangs:

    python experiments/lapack_deadlock.py --trials 10

"independent": solve(A^T, b) + solve(A, b); "chained": solve(A^T, solve(A, b)), the second
solve's right-hand side from the first's answer (but its factorisation of A^T still
independent of it); "factored once": A's LU factors computed once (``lu_factor``), then the
two triangular-solve pairs one after the other (``lu_solve``, the second with trans = 1);
"one": a single solve.  No XLA flag tried here removes the
hang (``--xla_cpu_multi_thread_eigen=false`` and the package's own flags did not).
"""

from __future__ import annotations

import argparse
import subprocess
import sys

PROGRAM = """
import sys
import jax, jax.numpy as jnp, numpy as np
jax.config.update("jax_enable_x64", True)
n, variant = int(sys.argv[1]), sys.argv[2]
rng = np.random.default_rng(0)
a = jnp.asarray(rng.random((n, 15, 15)) + 15 * np.eye(15))
b = jnp.asarray(rng.random((n, 15)))
solve = jnp.linalg.solve
lu_factor, lu_solve = jax.scipy.linalg.lu_factor, jax.scipy.linalg.lu_solve
f = {"independent": lambda a, b: solve(a.T, b) + solve(a, b),
     "chained": lambda a, b: solve(a.T, solve(a, b)),
     "one": lambda a, b: 2 * solve(a, b),
     "factored once": lambda a, b: (lambda lu: lu_solve(lu, lu_solve(lu, b), trans=1))(
         lu_factor(a))}[variant]
print(float(jax.jit(jax.vmap(f))(a, b).sum()))
"""


VARIANTS = ("one", "factored once", "chained", "independent")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=10)
    ap.add_argument("--lanes", type=int, default=2048)
    ap.add_argument("--timeout", type=float, default=30.0, help="seconds before a run counts "
                    "as hung (a run takes ~2 s)")
    args = ap.parse_args()
    import jaxlib

    print(f"jaxlib {jaxlib.__version__}, {args.lanes} lanes of 15 x 15, {args.trials} "
          f"processes each, hung = no answer in {args.timeout:.0f} s")
    for variant in VARIANTS:
        hung = 0
        for _ in range(args.trials):
            try:
                subprocess.run([sys.executable, "-c", PROGRAM, str(args.lanes), variant],
                               check=True, capture_output=True, timeout=args.timeout)
            except subprocess.TimeoutExpired:
                hung += 1
        print(f"{variant:>14}: {hung} of {args.trials} hung")


if __name__ == "__main__":
    main()
