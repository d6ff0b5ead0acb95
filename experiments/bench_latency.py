"""Latency of the command line, cold and warm compilation cache, in the same run (issue 19).

    python experiments/bench_latency.py                       # every command below
    python experiments/bench_latency.py --only simulate simulate-qs

Each command of docs/guides/commands.md runs twice in a fresh process: first with an
empty compilation cache (a new ``RZEPPA_CACHE_DIR``), then with the cache that run left and
other numbers (another angle or seed: the same programs, other inputs).  Printed per run: the
wall time, and from JAX's own compile-time events (``jax.monitoring``) the seconds spent
tracing to jaxprs, lowering to MLIR and in the backend compiler (with a warm cache the last is
the time to load the stored program), and the cache hits.  One run per command and state: the
cold run cannot be repeated without redoing the compile it measures; the machine is shared, so
rerun before reading small differences.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

# (name, arguments of the cold run, arguments of the warm run: other numbers, same shapes)
COMMANDS = {
    "simulate": (["simulate", "--case", "flatness", "--beta", "15"],
                 ["simulate", "--case", "flatness", "--beta", "10"]),
    "simulate-qs": (["simulate", "--method", "quasistatic", "--case", "flatness", "--beta", "15"],
                    ["simulate", "--method", "quasistatic", "--case", "flatness", "--beta", "10"]),
    "montecarlo": (["montecarlo", "--config", "examples/montecarlo_paper_tolerances.toml",
                    "--n", "256"],
                   ["montecarlo", "--config", "examples/montecarlo_paper_tolerances.toml",
                    "--n", "256", "--seed", "7"]),
    "sensitivity": (["sensitivity", "--beta", "15"], ["sensitivity", "--beta", "12"]),
    "allocate": (["allocate", "--config", "examples/allocation.toml", "--beta", "15",
                  "--samples", "32", "--percentile", "90", "--max-iter", "20",
                  "--verify-samples", "128"],
                 ["allocate", "--config", "examples/allocation.toml", "--beta", "12",
                  "--samples", "32", "--percentile", "90", "--max-iter", "20",
                  "--verify-samples", "128"]),
    "reproduce": (["reproduce", "--quick"], ["reproduce", "--quick"]),
}

# run inside the child: the CLI's main with JAX's compile-time events summed, then one JSON
# line on stderr (the CLI's own exit code is kept)
CHILD = r"""
import atexit, json, sys
from collections import defaultdict
import jax.monitoring as mon
sums, counts = defaultdict(float), defaultdict(int)
def on_duration(event, secs, **kw):
    sums[event] += secs
def on_event(event, **kw):
    counts[event] += 1
mon.register_event_duration_secs_listener(on_duration)
mon.register_event_listener(on_event)
atexit.register(lambda: print("LATENCY " + json.dumps({"durations": sums, "events": counts}),
                              file=sys.stderr))
from rzeppa_jax.cli import main
sys.exit(main(sys.argv[1:]))
"""

EVENTS = {"trace": "/jax/core/compile/jaxpr_trace_duration",
          "lower": "/jax/core/compile/jaxpr_to_mlir_module_duration",
          "compile": "/jax/core/compile/backend_compile_duration"}


def run(args, cache: Path, out: Path) -> dict:
    env = dict(os.environ, RZEPPA_CACHE_DIR=str(cache))
    cmd = [sys.executable, "-c", CHILD, *args, "--out", str(out), "--quiet"]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    line = [x for x in proc.stderr.splitlines() if x.startswith("LATENCY ")]
    stats = json.loads(line[-1][len("LATENCY "):]) if line else {"durations": {}, "events": {}}
    row = {"rc": proc.returncode, "wall": wall}
    row.update({k: stats["durations"].get(e, 0.0) for k, e in EVENTS.items()})
    row["hits"] = stats["events"].get("/jax/compilation_cache/cache_hits", 0)
    if proc.returncode != 0:
        row["stderr"] = proc.stderr[-2000:]
    return row


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--only", nargs="*", choices=list(COMMANDS), default=list(COMMANDS))
    args = ap.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for name in args.only:
            cold, warm = COMMANDS[name]
            cache = Path(tmp) / f"cache-{name}"
            for state, argv in (("cold", cold), ("warm", warm)):
                row = run(argv, cache, Path(tmp) / f"out-{name}-{state}")
                rows.append((name, state, row))
                print(name, state, {k: (round(v, 1) if isinstance(v, float) else v)
                                    for k, v in row.items() if k != "stderr"}, flush=True)
                if row["rc"] != 0:
                    print(row["stderr"], file=sys.stderr)
    print("\n| command | cache | wall s | trace s | lower s | compile (or load) s | hits | rc |")
    print("|---|---|---|---|---|---|---|---|")
    for name, state, r in rows:
        print(f"| {name} | {state} | {r['wall']:.1f} | {r['trace']:.1f} | {r['lower']:.1f} | "
              f"{r['compile']:.1f} | {r['hits']} | {r['rc']} |")


if __name__ == "__main__":
    main()
