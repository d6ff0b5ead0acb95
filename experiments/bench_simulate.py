"""Speed of one simulated revolution: diffrax implicit (default) vs scipy Radau (JAX Jacobian)
vs diffrax explicit Tsit5 / Dopri8, same model, same initial state, same scaled tolerances.

    python experiments/bench_simulate.py [--repeats 3] [--cases ideal,flatness]
    python experiments/bench_simulate.py --speeds 1000,300,100,30 [--cases ...]

The second form measures what ``solver="auto"`` decides on: at each input speed [rpm], the
explicit stability limit it estimates (steps per revolution), the steps and time of Tsit5 and
of the implicit Kvaerno4, which was faster, and which one ``auto`` takes.

Prints compile time, median run time per revolution, steps, and the max error of the
irregularity over the revolution against a tight Tsit5 reference (rtol 1e-10), and the ratios
to the default.  Medians, because this machine is shared and noisy.  The XLA flags of the
command line (rzeppa_jax/_xla.py) are set, so that the figures are those of ``rzeppa
simulate``, unless ``--xla-default``.
"""

from __future__ import annotations

import argparse
import statistics
import time

import diffrax
import jax
import jax.numpy as jnp
import numpy as np
import scipy.integrate

import rzeppa_jax as rz
from rzeppa_jax.dynamics import NQ, make_model
from rzeppa_jax.integrators import auto_integrator
from rzeppa_jax.simulate import SOLVERS, STATE_SCALE, initial_state, vector_field

REV = 2 * np.pi
TS = np.linspace(0.0, REV, 73)


def diffrax_run(model, z0, settings):
    solver = SOLVERS[settings.solver](settings)  # a name, not "auto"

    @jax.jit
    def run(model, z0):
        sol = diffrax.diffeqsolve(
            diffrax.ODETerm(vector_field), solver, 0.0, REV, 1e-3, z0, args=model,
            saveat=diffrax.SaveAt(ts=jnp.asarray(TS)),
            stepsize_controller=diffrax.PIDController(
                rtol=settings.rtol, atol=settings.atol, pcoeff=0.3, icoeff=0.4),
            max_steps=settings.max_steps, throw=False,
        )
        return STATE_SCALE * sol.ys[:, NQ], sol.stats["num_steps"], sol.result

    return run


def timed(fn, repeats):
    t0 = time.perf_counter()
    out = jax.block_until_ready(fn())
    first = time.perf_counter() - t0
    runs = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = jax.block_until_ready(fn())
        runs.append(time.perf_counter() - t0)
    med = statistics.median(runs)
    return out, max(first - med, 0.0), med


def scipy_radau(model, z0, rtol, atol):
    f = jax.jit(lambda th, z: vector_field(th, z, model))
    jac = jax.jit(jax.jacfwd(lambda th, z: vector_field(th, z, model), argnums=1))
    f(0.0, z0), jac(0.0, z0)  # compile outside the timing of the solve

    def run():
        sol = scipy.integrate.solve_ivp(
            lambda th, z: np.asarray(f(th, z)), (0.0, REV), np.asarray(z0), method="Radau",
            t_eval=TS, rtol=rtol, atol=atol, jac=lambda th, z: np.asarray(jac(th, z)),
        )
        return STATE_SCALE * sol.y[NQ], sol.nfev, sol.status

    return run


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--cases", default="ideal,flatness,groove_radius,groove_inclination")
    ap.add_argument("--beta", type=float, default=15.0)
    ap.add_argument("--no-scipy", action="store_true")
    ap.add_argument("--speeds", default=None,
                    help="comma-separated input speeds [rpm]: the auto choice's measurement")
    ap.add_argument("--damping", default="0.05",
                    help="with --speeds: comma-separated contact damping ratios (default the "
                    "paper's 0.05)")
    ap.add_argument("--xla-default", action="store_true",
                    help="leave XLA's CPU flags at their defaults (the command line sets them)")
    args = ap.parse_args()
    if not args.xla_default:
        print(f"XLA flags set: {rz.use_measured_cpu_flags()}", flush=True)
    if args.speeds:
        return speeds(args)
    params = rz.JointParams()
    implicit = rz.SolverSettings(solver="kvaerno4")
    for case in args.cases.split(","):
        # the default, solver="auto", made the integrator it takes for this joint
        default = rz.SolverSettings().resolved(params, rz.PAPER_CASES[case](),
                                               jnp.asarray(args.beta * rz.DEG))
        model = make_model(params, rz.PAPER_CASES[case](), args.beta * rz.DEG)
        z0, _, _ = jax.jit(initial_state)(model)
        ref_settings = rz.SolverSettings(rtol=1e-10, atol=1e-8, solver="tsit5",
                                         max_steps=400_000)
        (r_ref, _, _) = jax.block_until_ready(diffrax_run(model, z0, ref_settings)(model, z0))
        rows = []
        for name, st in [
            (f"diffrax auto (default: {default.solver})", default),
            ("diffrax Kvaerno4 (implicit)", implicit),
            ("diffrax Tsit5 (explicit)", rz.SolverSettings(solver="tsit5", max_steps=100_000)),
            ("diffrax Dopri8 (explicit)", rz.SolverSettings(solver="dopri8", max_steps=100_000)),
        ]:
            run = diffrax_run(model, z0, st)
            (r, steps, res), comp, med = timed(lambda: run(model, z0), args.repeats)
            rows.append((name, comp, med, int(steps), float(np.max(np.abs(r - r_ref)))))
        if not args.no_scipy:
            run = scipy_radau(model, z0, default.rtol, default.atol)
            t0 = time.perf_counter()
            r, nfev, status = run()
            med = time.perf_counter() - t0  # one run: it is slow
            rows.append(("scipy Radau + JAX Jacobian", float("nan"), med, int(nfev),
                         float(np.max(np.abs(r - r_ref)))))
        base = rows[0][2]
        print(f"\n{case} joint, beta = {args.beta:g} deg, one revolution "
              f"(rtol {default.rtol:g}, atol {default.atol:g} in 1 urad units)")
        print(f"{'method':30s} {'compile s':>9s} {'run s/rev':>9s} {'x default':>9s} "
              f"{'steps/nfev':>10s} {'max |dr|':>9s}")
        for name, comp, med, steps, err in rows:
            print(f"{name:30s} {comp:9.1f} {med:9.3f} {med / base:9.2f} {steps:10d} {err:9.1e}")


def speeds(args):
    """Tsit5 against Kvaerno4 at each speed, with auto's estimate and choice (medians)."""
    beta = args.beta * rz.DEG
    runs = {name: diffrax_run(None, None, rz.SolverSettings(solver=name, max_steps=600_000))
            for name in ("tsit5", "kvaerno4")}
    start = jax.jit(initial_state)
    print("| speed rpm | damping | joint | explicit limit steps/rev | Tsit5 steps | Tsit5 s | "
          "Kvaerno4 steps | Kvaerno4 s | faster | auto takes | max |dr| between |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for rpm, zeta, case in ((float(v), float(d), c) for v in args.speeds.split(",")
                            for d in args.damping.split(",") for c in args.cases.split(",")):
        params = rz.JointParams(omega_in=rpm * rz.RPM, damping_ratio=zeta)
        errors = rz.PAPER_CASES[case]()
        choice, limit = auto_integrator(params, errors, jnp.asarray(beta))
        model = make_model(params, errors, beta)
        z0, _, _ = start(model)
        out = {}
        for name, run in runs.items():
            (r, steps, res), _, med = timed(lambda: run(model, z0), args.repeats)
            assert bool(res == diffrax.RESULTS.successful), (rpm, case, name, res)
            out[name] = (np.asarray(r), int(steps), med)
        faster = min(out, key=lambda k: out[k][2])
        diff = float(np.max(np.abs(out["tsit5"][0] - out["kvaerno4"][0])))
        print(f"| {rpm:g} | {zeta:g} | {case} | {limit:.0f} | {out['tsit5'][1]} | "
              f"{out['tsit5'][2]:.2f} | {out['kvaerno4'][1]} | {out['kvaerno4'][2]:.2f} | "
              f"{faster} | {choice} | {diff:.1e} |", flush=True)


if __name__ == "__main__":
    main()
