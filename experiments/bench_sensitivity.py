"""Cost of exact sensitivities: value-and-gradient (one reverse pass through diffeqsolve)
against a forward simulation and against central finite differences over all 30 errors, in
the same run; and the reverse pass's memory for several checkpoint counts.

    python experiments/bench_sensitivity.py [--repeats 9] [--checkpoints none,max,64]
        [--no-accuracy] [--xla-default]

The paper's flatness error at 15 deg, ``sensitivity.GRADIENT_SETTINGS`` (Tsit5, 8448
constant steps per revolution). The forward run is the same simulation and metric without
the gradient. Finite differences: 60 forward runs (central, one pair per error), timed as
one loop. Memory: XLA's own accounting of the compiled program (``memory_analysis``:
temporaries + arguments + outputs), which is the peak the reverse pass needs on top of the
process. Medians of ``--repeats`` rounds after the compile run, each round running the
forward program and every value-and-gradient program once (round-robin: this machine's speed
drifts by up to 2x within minutes, and blocks of repeats per program had put the same two
programs 1.8x apart either way in three runs; interleaved they were equal).
``--checkpoints``: "none" is diffrax's default (about sqrt(2 max_steps) stored states, each
step recomputed at most once), "max" stores every step. The XLA flag of the command line
(rzeppa_jax/_xla.py) is set unless ``--xla-default``.
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import time

import equinox as eqx
import jax
import jax.numpy as jnp

import rzeppa_jax as rz
from rzeppa_jax import sensitivity as sz
from rzeppa_jax.simulate import _simulate

from _timing import alternate  # noqa: E402  (same folder: programs timed round-robin)


def _mib(compiled) -> float:
    m = compiled.compiled.memory_analysis()  # equinox's Compiled wraps jax's
    total = m.temp_size_in_bytes + m.argument_size_in_bytes + m.output_size_in_bytes
    return total / 2**20


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=9)
    ap.add_argument("--checkpoints", default="none,max")
    ap.add_argument("--no-accuracy", action="store_true",
                    help="skip the comparison with the adaptive rtol-1e-10 reference")
    ap.add_argument("--xla-default", action="store_true",
                    help="leave XLA's CPU flags at their defaults")
    args = ap.parse_args()
    if not args.xla_default:
        print(f"XLA flag set: {rz.use_measured_cpu_flags()}", flush=True)
    params, beta, errors = rz.JointParams(), 15 * rz.DEG, rz.paper_flatness()
    base = sz.GRADIENT_SETTINGS
    w = sz.Metric("rms").weights()
    spr = base.samples_per_revolution
    print(f"devices: {jax.devices()}", flush=True)

    def forward(e, settings):
        res = _simulate(params, e, beta, settings)
        return sz.metric_vector(res.irregularity[-spr - 1:], spr, 1e-6) @ w

    fwd = eqx.filter_jit(forward)
    t0 = time.perf_counter()
    fwd_c = fwd.lower(errors, base).compile()
    fwd_compile = time.perf_counter() - t0
    print(f"forward: compile {fwd_compile:.1f} s, memory {_mib(fwd_c):.1f} MiB", flush=True)

    # Accuracy of the constant-step solution: the metric against adaptive Tsit5 at rtol 1e-10
    # (same start, same output grid), for the paper's three errors and errors 3-5x larger.
    ref = dataclasses.replace(base, fixed_steps=None, rtol=1e-10, atol=1e-10, max_steps=200_000)
    big = {
        "flatness 1 mm": rz.Errors(cage_flatness=jnp.array([1, -1, 0.5, 0, -0.5, 0.8]) * rz.MM),
        "radius 1 mm": rz.Errors(inner_groove_radius=jnp.array([1.0, 0, 0, 0, 0, 0]) * rz.MM),
        "inclination 2 deg": rz.Errors(
            inner_groove_inclination=jnp.array([2.0, 0, 0, 0, 0, 0]) * rz.DEG),
    }
    accuracy = []
    ref_c = None if args.no_accuracy else fwd.lower(errors, ref).compile()
    for name, e in ({} if args.no_accuracy else
                    {**{k: f() for k, f in rz.PAPER_CASES.items()}, **big}).items():
        a, b = float(fwd_c(e, base)), float(ref_c(e, ref))
        accuracy.append((name, a, b))
        print(f"accuracy {name}: RMS {a:.6e} (constant steps) vs {b:.6e} (rtol 1e-10): "
              f"{abs(a - b) / b:.1e} relative", flush=True)

    x0 = sz._flatten(errors)

    def fd_all():
        out = []
        for i in range(30):
            e = jnp.zeros(30).at[i].set(1e-9)
            out.append((fwd_c(sz._unflatten(x0 + e), base) - fwd_c(sz._unflatten(x0 - e), base))
                       / 2e-9)
        return jnp.stack(out)

    t0 = time.perf_counter()
    jax.block_until_ready(fd_all())
    fd_t = time.perf_counter() - t0
    print(f"finite differences (60 forward runs): {fd_t:.1f} s", flush=True)

    design = sz.Design(params.groove_inclination, params.pressure_angle, jnp.asarray(beta))
    programs = {"forward": lambda: fwd_c(errors, base)}
    compiled = {}
    for ck in args.checkpoints.split(","):
        k = None if ck == "none" else base.max_steps if ck == "max" else int(ck)
        settings = dataclasses.replace(base, checkpoints=k)
        t0 = time.perf_counter()
        vg = sz._value_and_grad.lower(params, errors, design, settings, w, 1e-6).compile()
        compiled[ck] = (time.perf_counter() - t0, _mib(vg))
        programs[ck] = lambda vg=vg, settings=settings: vg(params, errors, design, settings,
                                                           w, 1e-6)
        print(f"value and gradient, checkpoints {ck}: compile {compiled[ck][0]:.1f} s",
              flush=True)
    for f in programs.values():  # the first call of each, outside the timing
        jax.block_until_ready(f())
    runs = alternate(programs, repeats=args.repeats)  # round-robin; medians over the rounds
    fwd_t = statistics.median(runs["forward"])
    rows = [(ck, comp, statistics.median(runs[ck]), mem) for ck, (comp, mem) in compiled.items()]
    for name, r in runs.items():
        print(f"{name}: median {statistics.median(r):.2f} s, runs {[round(x, 2) for x in r]}",
              flush=True)

    print(f"\nSensitivities, paper's flatness error, beta 15 deg, Tsit5 {base.fixed_steps} "
          f"constant steps; medians of {args.repeats} runs\n")
    print("| program | checkpoints | compile s | run s | x forward | x FD (60 runs) | memory MiB |")
    print("|---|---|---|---|---|---|---|")
    print(f"| forward (metric only) | - | {fwd_compile:.0f} | {fwd_t:.2f} | 1.00 | - | "
          f"{_mib(fwd_c):.2f} |")
    print(f"| central differences, 30 errors | - | - | {fd_t:.1f} | {fd_t / fwd_t:.1f} | 1.00 | "
          f"{_mib(fwd_c):.2f} |")
    for ck, comp, t, mem in rows:
        print(f"| value and gradient (30 errors + 3 design) | {ck} | {comp:.0f} | {t:.2f} | "
              f"{t / fwd_t:.2f} | {t / fd_t:.3f} ({fd_t / t:.0f}x faster) | {mem:.2f} |")

    print(f"\nConstant {base.fixed_steps} steps vs adaptive Tsit5 rtol 1e-10, RMS irregularity\n")
    print("| errors | RMS constant steps | RMS reference | relative difference |")
    print("|---|---|---|---|")
    for name, a, b in accuracy:
        print(f"| {name} | {a * 100:.6g} % | {b * 100:.6g} % | {abs(a - b) / b:.1e} |")


if __name__ == "__main__":
    main()
