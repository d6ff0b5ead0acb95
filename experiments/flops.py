"""How many floating-point operations one quasi-static sweep costs, and what fraction of this
machine's measured peak the batched engine reaches, in one run.

    python experiments/flops.py                 # a chunk of 16, the paper's tolerances, 15 deg
    python experiments/flops.py --chunk 64 --repeats 7

The count is XLA's own (``compiled.cost_analysis()["flops"]``: one per arithmetic operation of
the optimised program, transcendentals such as sqrt, sin and cos counted apart) of the work of
one lane (one joint, one chain) at one angle, split as the engine runs it:

- a Newton pass (``QuasiStaticSettings._value_and_state_jacobian``: G and G_z from per-ball
  derivatives; then the Levenberg-Marquardt normal equations and their Cholesky solve,
  ``qs_batched.spd_solve``, written out and so counted by XLA);
- once per angle: the angle data (kinematic reference, per-ball constants), G_theta at the
  root and the path rate z' = -G_z^{-1} G_theta.

XLA counts a LAPACK call (the path rate's 15 x 15 LU factorisation, ``jnp.linalg.solve``) as
no flops; it is added as 2/3 n^3 + 2 n^2 (LU and the two triangular solves, one right-hand
side).  Those counts times the passes the sweep ran (``qs_batched.Passes``) give two figures
per joint: the useful flops (each lane's passes until it converged) and the executed ones
(the batch iterates in lockstep: a converged lane is held, its arithmetic done and
discarded, while more than a quarter of the lanes run; the lanes left then iterate in a
batch of that quarter while more than 1/32 of the batch runs, and the last in a batch of
that 1/32, ``qs_batched.compact_sizes``, until the slowest converges).  Halved
retries are in the passes, not in the per-angle term (rare: none in most chunks of the
paper's tolerances).

The peak is measured, not taken from a data sheet: numpy's float64 matrix product (OpenBLAS
dgemm, 2000 x 2000, the best rate this machine's cores give in practice) with one thread (a
child process with ``OPENBLAS_NUM_THREADS=1``) and with all of them.  The engine's program
runs mostly on one core (XLA's CPU thunks run one after another; the run prints its CPU time
over its wall time, 1.0-1.4 measured on this 2-core machine).
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

import rzeppa_jax as rz
from rzeppa_jax import montecarlo as mc
from rzeppa_jax import qs_batched, qs_sweep
from rzeppa_jax.kinematics import make_model
from rzeppa_jax.quasistatic import _newton_atol
from rzeppa_jax.state import start_guess

N = 15  # the quasi-static state's coordinates


def lu_flops(n: int = N, rhs: int = 1) -> float:
    """LU factorisation (2/3 n^3) and a forward and back substitution per right-hand side."""
    return 2.0 / 3.0 * n**3 + 2.0 * n**2 * rhs


def xla_flops(fn, *args) -> float:
    cost = jax.jit(fn).lower(*args).compile().cost_analysis()
    cost = cost[0] if isinstance(cost, (list, tuple)) else cost
    return float(cost.get("flops", 0.0))


def lane_costs(settings, model, theta):
    """(flops of one Newton pass over the whole batch, of one over the compacted batch, of
    one angle's once-per-solve work) for one lane: the compacted batch solves its normal
    equations by LAPACK's LU (``qs_batched._compacted``), the whole batch by the written-out
    Cholesky."""
    z = start_guess(model, theta)
    data = settings._angle_data(model, theta)

    def normal_equations(g, jac):  # the pass's, at Newton's damping
        return qs_batched.normal_equations(g, jac, jnp.asarray(qs_batched.NEWTON_DAMPING))

    g, jac = settings._value_and_state_jacobian(z, theta, model, data)
    lhs, rhs = normal_equations(g, jac)
    # each part counted alone: XLA's count of the last two in one function is 73k a lane at
    # 128 lanes (measured; an optimisation barrier between them changes neither that count
    # nor the time), an artefact of how it counts the fused program, not arithmetic done
    assemble = (xla_flops(settings._value_and_state_jacobian, z, theta, model, data)
                + xla_flops(normal_equations, g, jac))
    per_pass = assemble + xla_flops(qs_batched.spd_solve, lhs, rhs)
    per_compact_pass = assemble + lu_flops()
    per_angle = (xla_flops(settings._angle_data, model, theta)
                 + xla_flops(settings._angle_rate, z, theta, model)
                 + xla_flops(lambda j, b: jnp.linalg.solve(j, b), jac, g) + lu_flops())
    return per_pass, per_compact_pass, per_angle


DGEMM = """
import time, numpy as np
n = {n}
a, b = np.random.default_rng(0).random((2, n, n))
a @ b
ts = []
for _ in range({reps}):
    t = time.perf_counter(); a @ b; ts.append(time.perf_counter() - t)
print(2 * n**3 / min(ts))
"""


def dgemm_peak(threads: int | None, n: int = 2000, reps: int = 7) -> float:
    """float64 flop/s of numpy's matrix product in a child process (``threads`` = None: the
    BLAS's default, every core); the fastest of ``reps`` (the peak is what the core can do)."""
    env = dict(os.environ)
    if threads is not None:
        env.update(OPENBLAS_NUM_THREADS=str(threads), OMP_NUM_THREADS=str(threads),
                   MKL_NUM_THREADS=str(threads))
    out = subprocess.run([sys.executable, "-c", DGEMM.format(n=n, reps=reps)], env=env,
                         capture_output=True, text=True, check=True)
    return float(out.stdout.strip())


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--chunk", type=int, default=16, help="joints solved at once")
    ap.add_argument("--repeats", type=int, default=5, help="timed runs (median reported)")
    ap.add_argument("--beta", type=float, default=15.0, help="articulation [deg]")
    args = ap.parse_args()
    rz.use_measured_cpu_flags()
    params, beta, spec = rz.JointParams(), args.beta * rz.DEG, mc.ToleranceSpec.paper()
    settings = rz.QuasiStaticSettings()
    n, chains = settings.samples_per_revolution, settings.chains

    key = jax.random.key(0)
    xi = jax.vmap(lambda i: spec.standard_sample(jax.random.fold_in(key, i)))(
        jnp.arange(args.chunk))

    def chunk(xi):
        models = jax.vmap(lambda x: make_model(params, spec.scale(x), beta))(xi)
        r, ok, passes = qs_sweep.sweep(models, settings, _newton_atol(settings, models))
        return r, ok, passes

    compiled = jax.jit(chunk).lower(xi).compile()
    jax.block_until_ready(compiled(xi))
    times, cpu = [], []
    for _ in range(args.repeats):
        t, c = time.perf_counter(), time.process_time()
        r, ok, passes = jax.block_until_ready(compiled(xi))
        times.append(time.perf_counter() - t)
        cpu.append(time.process_time() - c)
    wall = statistics.median(times)
    lockstep = int(np.sum(passes.lockstep))
    lanes = np.asarray(passes.lanes)  # (steps, joints, chains)
    # lane-passes computed: the whole batch's passes, and the two compacted batches'
    small, narrow = qs_batched.compact_sizes(args.chunk * chains)
    whole_lanes = lockstep * chains  # per joint
    compact_lanes = (int(np.sum(passes.compact)) * small
                     + int(np.sum(passes.narrow)) * narrow) / args.chunk
    computed = whole_lanes + compact_lanes

    model = make_model(params, spec.scale(jax.tree.map(lambda a: a[0], xi)), beta)
    per_pass, per_compact_pass, per_angle = lane_costs(settings, model, jnp.asarray(0.3))
    # a lane's own passes counted at the whole batch's cost (which of them ran compacted is
    # not recorded; the compacted pass's LU is 3.1k flops cheaper than the Cholesky, 6 %)
    useful = (lanes.sum() / args.chunk) * per_pass + n * per_angle
    executed = whole_lanes * per_pass + compact_lanes * per_compact_pass + n * per_angle
    rate = executed * args.chunk / wall

    one, every = dgemm_peak(1), dgemm_peak(None)
    cores = os.cpu_count()
    print(f"quasi-static sweep, {n} angles in {chains} chains, {args.beta:g} deg, the paper's "
          f"tolerances, a chunk of {args.chunk} joints ({int(np.sum(ok))} converged)")
    print(f"  one lane, XLA's count: a Newton pass {per_pass / 1e3:.1f} kflop (compacted "
          f"{per_compact_pass / 1e3:.1f}), once per angle "
          f"{per_angle / 1e3:.1f} kflop (LAPACK's LU {lu_flops() / 1e3:.2f} of it)")
    print(f"  passes per joint: useful {lanes.sum() / args.chunk:.0f} (mean per lane and angle "
          f"{lanes.sum() / lanes.size:.2f}), executed {computed:.0f} ({lockstep} passes of "
          f"the whole batch, {int(np.sum(passes.compact))} of {small} lanes and "
          f"{int(np.sum(passes.narrow))} of {narrow} per chain step sequence; "
          f"{computed * args.chunk / lanes.sum():.2f}x)")
    print(f"  flops per sweep (one joint): useful {useful / 1e6:.1f} Mflop, executed "
          f"{executed / 1e6:.1f} Mflop")
    print(f"  chunk: {wall:.3f} s median of {args.repeats} (cpu / wall "
          f"{statistics.median(cpu) / wall:.2f}), {60 * args.chunk / wall:.0f} samples/min, "
          f"{rate / 1e9:.2f} Gflop/s executed ({useful * args.chunk / wall / 1e9:.2f} useful)")
    print(f"  measured peak (numpy float64 dgemm 2000^2): 1 core {one / 1e9:.1f} Gflop/s, "
          f"{cores} cores {every / 1e9:.1f} Gflop/s")
    print(f"  fraction of peak, executed: {rate / one:.1%} of one core, {rate / every:.1%} of "
          f"the machine; useful: {useful * args.chunk / wall / one:.1%} of one core")


if __name__ == "__main__":
    main()
