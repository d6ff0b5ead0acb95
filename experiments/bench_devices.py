"""Monte Carlo samples per minute on every kind of device JAX sees (cpu, and gpu or tpu where
present), in one run.

    python experiments/bench_devices.py [--n 256] [--chunks 16,64,256]

For each device kind and chunk size: one chunk to compile (not timed), then ``--n`` samples
timed (wall clock, after a block on the result); the table gives samples per minute and the
ratio to the CPU.  float64 throughout (the package enables x64; on a GPU that is the
double-precision rate, a fraction of the single-precision one: the model needs float64, the
elastic deflections are 1e-6 of the positions).  A GPU wants large chunks (thousands of
samples in flight; memory grows linearly with the chunk), the CPU small ones (the vmapped
Newton loops run in lockstep with the slowest sample of the chunk).
"""

from __future__ import annotations

import argparse
import time

import jax

import rzeppa_jax as rz
from rzeppa_jax import montecarlo as mc


def rate(devices, n: int, chunk: int) -> float:
    spec = mc.ToleranceSpec.paper()
    params = rz.JointParams()
    mc.monte_carlo(spec, chunk, 0, 15 * rz.DEG, params, chunk_size=chunk,
                   devices=devices)  # compiles
    t0 = time.perf_counter()
    mc.monte_carlo(spec, n, 1, 15 * rz.DEG, params, chunk_size=chunk, devices=devices)
    return n / (time.perf_counter() - t0) * 60.0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=256)
    ap.add_argument("--chunks", default="16,64,256")
    a = ap.parse_args()
    chunks = [int(c) for c in a.chunks.split(",")]
    kinds = []
    for kind in ("cpu", "gpu", "tpu"):
        try:
            kinds.append((kind, jax.devices(kind)))
        except RuntimeError:  # no such backend here
            pass
    cpu = {}
    print(f"{'device':<24} {'chunk':>6} {'samples/min':>12} {'vs cpu':>8}")
    for kind, devices in kinds:
        for chunk in chunks:
            r = rate(devices, max(a.n, chunk), chunk)
            if kind == "cpu":
                cpu[chunk] = r
            ratio = r / cpu[chunk] if chunk in cpu else float("nan")
            name = f"{len(devices)} x {devices[0].device_kind}"
            print(f"{name:<24} {chunk:>6} {r:>12.0f} {ratio:>8.2f}", flush=True)


if __name__ == "__main__":
    main()
