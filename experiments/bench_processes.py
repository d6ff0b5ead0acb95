"""Monte Carlo throughput on 1 process against N cooperating processes (jax.distributed,
Gloo over localhost), in the same run, on this machine.

    python experiments/bench_processes.py [--n 512] [--chunk 16] [--processes 2]

Each configuration runs `rzeppa montecarlo` once; the throughput after compile is read off
the times at which process 0 wrote the chunk files (one per chunk, written as it completes):
the median interval between two consecutive chunks, the first chunk (which compiles) left
out, gives the samples per minute.  ``--chunk`` is per process (each process solves that many
joints of every chunk with the one-process run's program).  The wall time of the whole
command (start-up, join, compile) is printed too.  On one 2-core machine the processes share
the same cores, so this measures the overhead of cooperating (start-up, the join, one
all-gather per chunk), not a speed-up: the speed-up of N machines is at most N times one
machine's rate, less that overhead.
"""

from __future__ import annotations

import argparse
import os
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def _port() -> int:
    with socket.socket() as s:
        s.bind(("localhost", 0))
        return s.getsockname()[1]


def run(n: int, chunk: int, processes: int, out: Path, env: dict) -> tuple[float, float]:
    """(wall time of the command [s], median seconds per chunk after the first)."""
    base = [sys.executable, "-m", "rzeppa_jax", "montecarlo", "--n", str(n), "--beta", "15",
            "--chunk-size", str(chunk), "--quiet", "--no-report", "--force", "--out", str(out)]
    t0 = time.perf_counter()
    if processes == 1:
        subprocess.run(base, env=env, check=True)
    else:
        port = _port()
        procs = [subprocess.Popen(base + ["--coordinator", f"localhost:{port}",
                                          "--num-processes", str(processes),
                                          "--process-id", str(i)], env=env)
                 for i in range(processes)]
        for p in procs:
            if p.wait() != 0:
                raise SystemExit(f"process exited {p.returncode}")
    wall = time.perf_counter() - t0
    stamps = sorted(f.stat().st_mtime for f in (out / "chunks").glob("chunk_*.npz"))
    gaps = [b - a for a, b in zip(stamps[1:], stamps[2:])]  # after the first (compiling) one
    return wall, statistics.median(gaps)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=512)
    ap.add_argument("--chunk", type=int, default=16)
    ap.add_argument("--processes", type=int, default=2)
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        # an empty compilation cache: the one-process run compiles, the N processes load its
        # program (the rate is timed after the first chunk either way)
        env = dict(os.environ, RZEPPA_CACHE_DIR=os.path.join(tmp, "cache"))
        rates = {}
        for k in (1, a.processes):
            wall, per_chunk = run(a.n, a.chunk, k, Path(tmp) / f"p{k}", env)
            rates[k] = a.chunk * k / per_chunk * 60.0  # --chunk-size is per process
            print(f"{k} process(es): {a.n} samples in {wall:.1f} s wall (compile included); "
                  f"after compile a chunk of {a.chunk * k} every {per_chunk:.3f} s (median): "
                  f"{rates[k]:.0f} samples/min", flush=True)
        for k in rates:
            if k != 1:
                print(f"ratio, {k} processes against 1 on this machine ({os.cpu_count()} "
                      f"cores): {rates[k] / rates[1]:.2f}x the samples per minute")


if __name__ == "__main__":
    main()
