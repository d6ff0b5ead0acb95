"""What the clearance model's flank stiffness changes: the paper's four cases at 15 deg.

    python experiments/flank_stiffness.py --out new.json        # this checkout
    python experiments/flank_stiffness.py --compare old.json new.json

Runs the clearance contact model (defaults: 20 um radial play, 10 um window play,
conformity 1.04) on the quasi-static path (128 angles; with the inertial loads of steady
rotation, or ``--statics`` without) for the ideal joint and the paper's
three errors at 15 deg, and writes the flank stiffnesses, the irregularity's RMS, peak-to-peak
and orders 1-12, the peak contact force and (where the checkout has it) the peak contact
pressure.  Run it on two checkouts (e.g. the previous commit in a ``git worktree``) and
``--compare`` prints the relative changes; docs/guides/clearance.md quotes them.
"""

from __future__ import annotations

import argparse
import json

import numpy as np

import rzeppa_jax as rz
from rzeppa_jax import metrics, study

CASES = ("ideal", "flatness", "groove_radius", "groove_inclination")


def run(beta_deg: float, inertial: bool) -> dict:
    params = rz.JointParams(contact=rz.ClearanceContact())
    settings = rz.QuasiStaticSettings(inertial=inertial)
    out = {"k_flank_inner": float(params.k_flank(-1.0)), "k_flank_outer": float(params.k_flank(1.0))}
    for case in CASES:
        res = rz.quasistatic(params, rz.PAPER_CASES[case](), beta_deg * rz.DEG, settings)
        spr = res.samples_per_revolution
        r = np.asarray(res.irregularity)[-spr - 1:]
        rec = {
            "rms": float(metrics.rms(r)),
            "peak_to_peak": float(metrics.peak_to_peak(r)),
            "orders": np.asarray(metrics.order_amplitudes(r, spr, 12)).tolist(),
            "peak_contact_force_N": float(np.max(study.contact_forces_per_ball(params.contact, res.obs))),
        }
        if hasattr(study, "pressure_record"):
            rec.update(study.pressure_record(params, res.obs))
        out[case] = rec
        print(case, json.dumps(rec)[:160], flush=True)
    return out


def compare(old: dict, new: dict) -> None:
    def rel(a, b):
        return f"{(b / a - 1) * 100:+.1f} %" if a else "-"

    print(f"k_flank inner {old['k_flank_inner']:.3e} -> {new['k_flank_inner']:.3e} "
          f"({rel(old['k_flank_inner'], new['k_flank_inner'])}); outer "
          f"{old['k_flank_outer']:.3e} -> {new['k_flank_outer']:.3e} "
          f"({rel(old['k_flank_outer'], new['k_flank_outer'])})")
    print("| case | RMS | peak-to-peak | order 1 | order 2 | order 3 | peak force | "
          "peak pressure (new) |")
    print("|---|---|---|---|---|---|---|---|")
    for case in CASES:
        o, n = old[case], new[case]
        p = n.get("peak_contact_pressure_MPa")
        print(f"| {case} | {o['rms']:.3g} -> {n['rms']:.3g} ({rel(o['rms'], n['rms'])}) | "
              f"{rel(o['peak_to_peak'], n['peak_to_peak'])} | "
              + " | ".join(f"{rel(o['orders'][i], n['orders'][i])}" for i in (1, 2, 3))
              + f" | {o['peak_contact_force_N']:.4g} -> {n['peak_contact_force_N']:.4g} N "
              f"({rel(o['peak_contact_force_N'], n['peak_contact_force_N'])}) | "
              f"{'-' if p is None else f'{p:.0f} MPa'} |")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", help="write this checkout's figures to this JSON file")
    ap.add_argument("--beta", type=float, default=15.0, help="articulation angle [deg]")
    ap.add_argument("--statics", action="store_true",
                    help="pure statics (no inertial loads of steady rotation)")
    ap.add_argument("--compare", nargs=2, metavar=("OLD", "NEW"), help="two JSON files")
    args = ap.parse_args()
    if args.compare:
        old, new = (json.load(open(f)) for f in args.compare)
        compare(old, new)
        return
    rz.use_measured_cpu_flags()
    res = run(args.beta, inertial=not args.statics)
    if args.out:
        with open(args.out, "w") as f:
            json.dump(res, f, indent=1)


if __name__ == "__main__":
    main()
