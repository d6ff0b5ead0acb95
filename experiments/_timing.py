"""Shared by the A/B scripts: time compiled programs alternately on the same input."""

from __future__ import annotations

import time

import jax


def alternate(programs: dict, *args, repeats: int) -> dict:
    """{name: [seconds of each run]}: ``repeats`` rounds, each running every program once
    in turn on ``args`` (alternating, so that the machine's drift falls on all alike)."""
    times = {k: [] for k in programs}
    for _ in range(repeats):
        for k, f in programs.items():
            t = time.perf_counter()
            jax.block_until_ready(f(*args))
            times[k].append(time.perf_counter() - t)
    return times
