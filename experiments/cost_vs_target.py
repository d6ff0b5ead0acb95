"""A designer's question: how much does a 0.05 % target cost over 0.2 %?

Allocates the five tolerance types (cage flatness, inner / outer groove radius, inner / outer
groove inclination) for a range of targets on the P-th percentile of the peak-to-peak speed
irregularity at the given angles, with the illustrative reciprocal costs, and plots the cost
(relative to the paper's ISO 2768 m baseline) and each allocated tolerance against the
target.  Each allocation is verified on fresh samples; the table says whether each held.

    PYTHONPATH=.. python cost_vs_target.py [--quick] [--out results/cost_vs_target]

--quick: P90 at 15 deg with 32 samples (~10 min on 2 cores); default P95 at 10 and 15 deg
with 64 samples.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from rzeppa_jax import _x64  # noqa: E402,F401
import rzeppa_jax.allocate as al  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--out", default="results/cost_vs_target")
    ap.add_argument("--targets", default="0.05,0.075,0.1,0.15,0.2")
    args = ap.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    targets = [float(x) for x in args.targets.split(",")]
    if args.quick:
        kw = dict(percentile=90.0, betas_deg=(15.0,), n_samples=32, verify_samples=128)
    else:
        kw = dict(percentile=95.0, betas_deg=(10.0, 15.0), n_samples=64, verify_samples=256)
    rows = []
    for target in targets:
        t0 = time.perf_counter()
        res = al.allocate(al.AllocationProblem(target_pct=target, **kw),
                          optimiser=al.OptimiserSettings(max_iter=40))
        rep = res.report
        rows.append({
            "target_pct": target,
            "cost": rep["cost"],
            "cost_ratio_to_baseline": rep["cost_ratio_to_baseline"],
            "tolerances": {r["name"]: r["tolerance"] for r in rep["tolerances"]},
            "classes": {r["name"]: r["iso_2768_class"] for r in rep["tolerances"]},
            "holds": rep["target_holds_on_fresh_sample"],
            "fresh_pct": [v["percentile_pct"] for v in rep["verification"]],
            "iterations": rep["iterations"],
            "converged": rep["converged"],
            "wall_s": time.perf_counter() - t0,
        })
        r = rows[-1]
        print(f"target {target:6.3g} %: cost {r['cost']:.3f} ({r['cost_ratio_to_baseline']:.3f}"
              f" x baseline), fresh P{kw['percentile']:g} {r['fresh_pct']} % "
              f"{'holds' if r['holds'] else 'DOES NOT HOLD'}, {r['iterations']} its "
              f"({'converged' if r['converged'] else 'not converged'}), {r['wall_s']:.0f} s",
              flush=True)
        print("    " + ", ".join(f"{k} {v:.3g} ({r['classes'][k]})"
                                 for k, v in r["tolerances"].items()), flush=True)
    (out / "cost_vs_target.json").write_text(json.dumps({"problem": kw, "rows": rows},
                                                        indent=1) + "\n")
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4.2), constrained_layout=True)
    x = [r["target_pct"] for r in rows]
    a1.plot(x, [r["cost_ratio_to_baseline"] for r in rows], "o-")
    a1.axhline(1.0, color="0.5", ls=":", label="ISO 2768 m baseline")
    a1.set_xlabel(f"target P{kw['percentile']:g} of peak-to-peak irregularity [%]")
    a1.set_ylabel("cost / baseline cost")
    a1.grid(alpha=0.3)
    a1.legend(fontsize=8)
    names = list(rows[0]["tolerances"])
    for n in names:
        a2.plot(x, [r["tolerances"][n] for r in rows], "o-", label=n)
    a2.set_xlabel(a1.get_xlabel())
    a2.set_ylabel("allocated tolerance [mm or deg]")
    a2.set_yscale("log")
    a2.grid(alpha=0.3, which="both")
    a2.legend(fontsize=7)
    fig.suptitle(f"Cost of a tighter target (β = {', '.join(f'{b:g}' for b in kw['betas_deg'])}"
                 "°, illustrative reciprocal costs)", fontsize=10)
    fig.savefig(out / "cost_vs_target.png", dpi=130)
    lo = min(rows, key=lambda r: r["target_pct"])
    hi = max(rows, key=lambda r: r["target_pct"])
    print(f"cost at {lo['target_pct']:g} % / cost at {hi['target_pct']:g} %: "
          f"{lo['cost'] / hi['cost']:.3f}")


if __name__ == "__main__":
    main()
