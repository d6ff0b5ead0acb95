"""Same numbers before and after a refactor: the outputs of a fixed set of runs, compared.

    python experiments/same_numbers.py write DIR      # on one commit
    python experiments/same_numbers.py compare OLD NEW

``write`` computes: summary.json's content (``cli.summarize``, timings left out) and every
array of the result (irregularity, observables, work accounts) of the four paper cases at
15 deg on both solution paths and both contact models (16 runs); one sensitivity (the
default metric's gradient with respect to every error, fixed steps); and one small Monte
Carlo (16 quasi-static joints).  ``compare`` reports, per quantity, the largest difference
relative to that quantity's own scale (max |new - old| / max |old|: a pointwise relative
difference is meaningless where a signal crosses zero) and fails above ``--rtol`` (1e-13).

It uses only the public API that both sides of a refactor keep (``simulate`` with
``SolverSettings`` / ``QuasiStaticSettings``, ``sensitivity.value_and_grad``,
``monte_carlo``), so it runs on the commit before and the commit after.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import jax
import numpy as np

import rzeppa_jax as rz

CASES = ("ideal", "flatness", "groove_radius", "groove_inclination")
TIMING = {"compile_time_s", "run_time_s"}


def _flat_arrays(prefix, tree, out):
    for path, leaf in jax.tree_util.tree_flatten_with_path(tree)[0]:
        if leaf is None:
            continue
        arr = np.asarray(leaf)
        if arr.dtype.kind in "fiu":
            out[prefix + jax.tree_util.keystr(path)] = arr.astype(float)


def write(out: Path):
    from rzeppa_jax import cli
    from rzeppa_jax import sensitivity as sens

    out.mkdir(parents=True, exist_ok=True)
    summaries, arrays = {}, {}
    beta = 15.0 * rz.DEG
    for contact in (rz.PaperContact(), rz.ClearanceContact()):
        params = rz.JointParams(contact=contact)
        for path, settings in (("quasistatic", rz.QuasiStaticSettings()),
                               ("dynamic", rz.SolverSettings())):
            for case in CASES:
                name = f"{contact.name}/{path}/{case}"
                print(name, file=sys.stderr, flush=True)
                res = rz.simulate(params, rz.PAPER_CASES[case](), beta, settings)
                s = cli.summarize(res, params, 0.0, 0.0)
                summaries[name] = {k: v for k, v in s.items() if k not in TIMING}
                _flat_arrays(name + ":", res, arrays)
    print("sensitivity", file=sys.stderr, flush=True)
    s = sens.value_and_grad(rz.JointParams(), rz.paper_flatness(), beta)
    _flat_arrays("sensitivity:", s, arrays)
    print("monte carlo", file=sys.stderr, flush=True)
    # every error type active, 20 um (and 20 urad for the inclinations) half-width
    spec = rz.ToleranceSpec(jax.tree.map(lambda x: x + 0.02 * rz.MM, rz.Errors.zeros()))
    mc = rz.monte_carlo(spec, n=16, seed=3, beta=beta, chunk_size=16)
    for k, v in mc.samples.items():
        arrays[f"montecarlo:{k}"] = np.asarray(v, dtype=float)
    arrays["montecarlo:xi"] = np.asarray(mc.xi, dtype=float)
    arrays["montecarlo:ok"] = np.asarray(mc.ok, dtype=float)
    (out / "summaries.json").write_text(json.dumps(summaries, indent=1, sort_keys=True))
    np.savez(out / "arrays.npz", **arrays)


def _scale_diff(a, b):
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    if a.shape != b.shape:
        return np.inf
    if a.size == 0:
        return 0.0
    scale = np.max(np.abs(a))
    d = np.max(np.abs(a - b))
    return 0.0 if d == 0.0 else d / (scale if scale > 0 else 1.0)


def _numbers(x, prefix=""):
    if isinstance(x, dict):
        for k, v in x.items():
            yield from _numbers(v, f"{prefix}.{k}")
    elif isinstance(x, (list, tuple)) and x and not isinstance(x[0], (dict, str)):
        yield prefix, np.asarray(x, dtype=float)
    elif isinstance(x, (int, float)) and not isinstance(x, bool):
        yield prefix, np.asarray(float(x))


def compare(old: Path, new: Path, rtol: float) -> int:
    rows = []
    so = json.loads((old / "summaries.json").read_text())
    sn = json.loads((new / "summaries.json").read_text())
    for run in so:
        o, n = dict(_numbers(so[run])), dict(_numbers(sn.get(run, {})))
        for k in o:
            rows.append((f"summary {run}{k}", _scale_diff(o[k], n[k]) if k in n else np.inf))
        for k in so[run]:
            if isinstance(so[run][k], str) and so[run][k] != sn.get(run, {}).get(k):
                rows.append((f"summary {run}.{k} (text)", np.inf))
    with np.load(old / "arrays.npz") as ao, np.load(new / "arrays.npz") as an:
        for k in ao.files:
            rows.append((k, _scale_diff(ao[k], an[k]) if k in an.files else np.inf))
    worst = max(d for _, d in rows)
    for k, d in rows:
        if d > rtol:
            print(f"DIFFERENT  {d:.3g}  {k}")
    groups = {}
    for k, d in rows:
        g = k.split(":")[0].split(".")[0]
        groups[g] = max(groups.get(g, 0.0), d)
    for g, d in sorted(groups.items()):
        print(f"{g:45s} largest scaled difference {d:.3g}")
    print(f"{len(rows)} quantities; largest scaled difference {worst:.3g} (bound {rtol:g})")
    return 0 if worst <= rtol else 1


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    w = sub.add_parser("write")
    w.add_argument("dir", type=Path)
    c = sub.add_parser("compare")
    c.add_argument("old", type=Path)
    c.add_argument("new", type=Path)
    c.add_argument("--rtol", type=float, default=1e-13)
    a = ap.parse_args(argv)
    rz.use_measured_cpu_flags()
    if a.cmd == "write":
        write(a.dir)
        return 0
    return compare(a.old, a.new, a.rtol)


if __name__ == "__main__":
    sys.exit(main())
