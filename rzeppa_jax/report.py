"""``rzeppa reproduce``: the paper's study written out as figures, results.json and results.md.

The discussion in results.md is generated from the numbers (dominant orders, measured growth
exponents, ratios to the paper's values), so it stays true when the model changes.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from . import _io, plots
from .study import CASES, ERROR_CASES, PAPER, PAPER_FIGURES, TITLES, dominant_order

SIGNAL_FILES = ("irregularity", "bearing_force", "bearing_moment")
_SIGNAL_KEYS = dict(zip(SIGNAL_FILES, ("irregularity_pct", "bearing_force_N",
                                       "bearing_moment_Nm")))
SIDE_FIGURES = ("pressure_angle.png", "cage_support.png", "contact_model.png", "scaling.png",
                "flatness_decomposition.png", "flatness_seeds.png")


def expected_files(data: dict) -> list[str]:
    """Every file ``write`` produces for this study (the manifest the tests check)."""
    files = ["results.json", "results.md"]
    for case in data["cases"]:
        files += [f"{case}_{s}.png" for s in SIGNAL_FILES] + [f"{case}_orders.png"]
    sens = data["sensitivity"]
    present = {
        "pressure_angle.png": "pressure_angle" in sens,
        "cage_support.png": "cage_support" in sens,
        "contact_model.png": "contact_model" in sens,
        "scaling.png": "beta_growth" in sens,
        "flatness_decomposition.png": "flatness_decomposition" in sens,
        "flatness_seeds.png": "flatness_seeds" in sens,
    }
    return files + [f for f in SIDE_FIGURES if present[f]]


def _figure_title(case: str, signal: str) -> str:
    base = {"irregularity": "Speed irregularity of the outer ring",
            "bearing_force": "Inner-ring bearing reaction force",
            "bearing_moment": "Inner-ring bearing reaction moment"}[signal]
    fig = ""
    if case in PAPER_FIGURES:
        fig = f"  (cf. Valentini 2013, Fig. {PAPER_FIGURES[case][SIGNAL_FILES.index(signal)]})"
    return f"{base}{fig}\n{TITLES[case]}"


def write(data: dict, out: Path, meta: dict) -> list[str]:
    """Write every figure, results.json and results.md to ``out``; returns the file names."""
    out = Path(out)
    for case, cd in data["cases"].items():
        for s in SIGNAL_FILES:
            plots.signal_figure(cd, _SIGNAL_KEYS[s], _figure_title(case, s),
                                out / f"{case}_{s}.png")
        plots.order_figure(cd, f"Order spectra (amplitude by rotation order)\n{TITLES[case]}", out / f"{case}_orders.png")
    sens = data["sensitivity"]
    if "pressure_angle" in sens:
        plots.pressure_angle_figure(sens["pressure_angle"], ERROR_CASES, TITLES,
                                    out / "pressure_angle.png")
    if "cage_support" in sens:
        plots.cage_support_figure(sens["cage_support"], ERROR_CASES, TITLES,
                                  out / "cage_support.png")
    if "contact_model" in sens:
        plots.contact_model_figure(sens["contact_model"], TITLES, out / "contact_model.png")
    if "beta_growth" in sens:
        plots.scaling_figure(sens, ERROR_CASES, TITLES, out / "scaling.png")
    if "flatness_decomposition" in sens:
        ref = _ref_key(data)
        plots.flatness_decomposition_figure(
            sens["flatness_decomposition"], data["cases"]["flatness"]["betas"][ref],
            out / "flatness_decomposition.png",
        )
    if "flatness_seeds" in sens:
        ref = _ref_key(data)
        plots.flatness_seeds_figure(
            sens["flatness_seeds"], data["cases"]["flatness"]["betas"][ref],
            PAPER["flatness"]["irregularity_max_pct_15deg"], ref, out / "flatness_seeds.png",
        )
    payload = dict(data, meta=meta)
    _io.write_json(out / "results.json", payload, indent=1)
    _io.write_text(out / "results.md", markdown(data, meta))
    return expected_files(data)


def _ref_key(data: dict) -> str:
    return f"{data['plan']['reference_beta_deg']:g}"


def _g(x: float, digits: int = 3) -> str:
    if x == 0:
        return "0"
    return f"{x:.{digits}g}"


def case_table(data: dict, case: str) -> list[str]:
    """Markdown table of one case: a row per beta."""
    rows = [
        "| β [deg] | irregularity p-p [%] | max \\|r\\| [%] | order 1 [%] | order 2 [%] | "
        "dominant order | force mean [N] | force p-p [N] | force order | moment mean [N m] | "
        "moment p-p [N m] | moment order | paper: max \\|r\\| [%] |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    ref = _ref_key(data)
    for b, rec in data["cases"][case]["betas"].items():
        irr, f, m = rec["irregularity_pct"], rec["bearing_force_N"], rec["bearing_moment_Nm"]
        paper = ""
        if b == ref and case in PAPER:
            paper = _g(PAPER[case]["irregularity_max_pct_15deg"])
        dom = lambda s: str(dominant_order(s["orders"])) if s["peak_to_peak"] > 0 else "-"  # noqa: E731
        rows.append(
            f"| {b} | {_g(irr['peak_to_peak'])} | {_g(irr['max_abs'])} | "
            f"{_g(irr['orders'][1])} | {_g(irr['orders'][2])} | {dom(irr)} | "
            f"{f['mean']:.5g} | {_g(f['peak_to_peak'])} | {dom(f)} | {m['mean']:.5g} | "
            f"{_g(m['peak_to_peak'])} | {dom(m)} | {paper} |"
        )
    return rows


def comparison_table(data: dict) -> list[str]:
    ref = _ref_key(data)
    rows = [
        f"| case | max \\|r\\| at {ref} deg: ours [%] | paper [%] | ours / paper | "
        "irregularity orders: ours | paper | bearing orders: ours | paper |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for case in ERROR_CASES:
        rec = data["cases"][case]["betas"][ref]
        ours = rec["irregularity_pct"]["max_abs"]
        paper = PAPER[case]["irregularity_max_pct_15deg"]
        rows.append(
            f"| {case} | {_g(ours)} | {_g(paper)} | {_g(ours / paper, 2)} | "
            f"{_orders_words(rec['irregularity_pct']['orders'])} | "
            f"{PAPER[case]['irregularity_orders']} | "
            f"{_orders_words(rec['bearing_force_N']['orders'])} (force), "
            f"{_orders_words(rec['bearing_moment_Nm']['orders'])} (moment) | "
            f"{PAPER[case]['bearing_orders']} |"
        )
    return rows


def _lost_words(intervals: list) -> str:
    if not intervals:
        return "-"
    return ", ".join(f"{a:.0f}-{b:.0f}" for a, b in intervals)


def _pressure(contact: dict) -> str:
    """'1199 (inner flank)', or '-' for a model without contact geometry (the springs)."""
    peak = contact.get("peak_contact_pressure_MPa")
    if peak is None:
        return "-"
    by = contact["peak_contact_pressure_by_contact_MPa"]
    where = max(by, key=by.get).replace("_", " ")
    return f"{peak:.0f} ({where})"


def contact_table(cmp: dict) -> list[str]:
    """Both contact models side by side: a row per case, angle and model."""
    rows = [
        "| case | β [deg] | model | max \\|r\\| [%] | dominant order | bearing force mean / "
        "p-p [N] | peak contact force [N] | peak per ball 0..5 [N] | peak contact pressure "
        "[MPa] | torque share of ball 0 (mean, min) [N m] | groove contact lost (ball: input "
        "angle, deg) |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for case, per_beta in cmp["cases"].items():
        for b, by_model in per_beta.items():
            for m, rec in by_model.items():
                irr, f, c = rec["irregularity_pct"], rec["bearing_force_N"], rec["contact"]
                lost = "; ".join(f"{j}: {_lost_words(iv)}"
                                 for j, iv in enumerate(c["groove_contact_lost_deg"]) if iv)
                per_ball = " / ".join(f"{x:.3g}" for x in c["peak_contact_force_per_ball_N"])
                rows.append(
                    f"| {case} | {b} | {m} | {_g(irr['max_abs'])} | "
                    f"{dominant_order(irr['orders']) if irr['peak_to_peak'] > 0 else '-'} | "
                    f"{f['mean']:.4g} / {_g(f['peak_to_peak'])} | "
                    f"{c['peak_contact_force_N']:.4g} | {per_ball} | {_pressure(c)} | "
                    f"{c['ball_torque_mean_Nm'][0]:.3g}, {c['ball_torque_min_Nm'][0]:.3g} | "
                    f"{lost or 'none'} |"
                )
    return rows


def contact_discussion(cmp: dict) -> list[str]:
    models = cmp["models"]
    c = cmp["clearance"]
    parts = []
    for case, per_beta in cmp["cases"].items():
        b = list(per_beta)[-1]
        peaks = {m: per_beta[b][m]["contact"]["peak_contact_force_N"] for m in models}
        irr = {m: per_beta[b][m]["irregularity_pct"]["max_abs"] for m in models}
        parts.append(
            f"{case} at {b} deg: peak contact force "
            + " vs ".join(f"{peaks[m]:.4g} N ({m})" for m in models)
            + ", largest |r| " + " vs ".join(f"{_g(irr[m])} % ({m})" for m in models))
    return [
        f"- **Contact model** (clearance model: radial play {c['radial_clearance_mm']:g} mm, "
        f"window play {c['window_clearance_mm']:g} mm, flank conformity {c['conformity']:g}): "
        + "; ".join(parts) + ". Where a ball cannot reach a flank it carries nothing, where "
        "a groove is too shallow for its play it is an interference in either model (see "
        "the documentation, \"Contact with clearance\")."
    ]


def _orders_words(orders, share: float = 0.1) -> str:
    """'1x (2x: 35 %)': the dominant order and every other above ``share`` of it."""
    a = np.asarray(orders[1:])
    if a.max() <= 0:
        return "none"
    k = int(np.argmax(a))
    others = [f"{i + 1}x: {a[i] / a[k] * 100:.0f} %" for i in np.argsort(-a)
              if i != k and a[i] >= share * a[k]][:3]
    return f"{k + 1}x" + (f" ({', '.join(others)})" if others else "")


def discussion(data: dict) -> list[str]:
    ref = _ref_key(data)
    ideal = data["cases"]["ideal"]["betas"]
    sens = data["sensitivity"]
    lines = []
    b0 = [b for b in ideal if float(b) == 0.0]
    if b0:
        worst0 = max(data["cases"][c]["betas"][b0[0]]["irregularity_pct"]["peak_to_peak"]
                     for c in CASES)
        lines.append(
            f"- **β = 0 (control).** The joint turns rigidly: the largest irregularity "
            f"peak-to-peak of any case is {_g(worst0)} % (numerical noise)."
        )
    i6 = ideal[ref]["irregularity_pct"]["orders"]
    non6 = max(a for k, a in enumerate(i6) if k and k % 6)
    fm = ideal[ref]["bearing_moment_Nm"]
    lines.append(
        f"- **Ideal joint.** Only the elastic multiples-of-6 term: order 6 is {_g(i6[6])} % at "
        f"{ref} deg, every other order below {_g(max(non6, 1e-30), 2)} %. The bearing moment is "
        f"constant ({fm['mean']:.5g} N m, fluctuation {_g(fm['peak_to_peak'], 2)} N m), as the "
        "paper reports."
    )
    for case in ERROR_CASES:
        rec = data["cases"][case]["betas"][ref]
        irr = rec["irregularity_pct"]
        paper = PAPER[case]["irregularity_max_pct_15deg"]
        g = sens["beta_growth"][case]
        growth = (f"; its order {g['order']} grows as β^{g['exponent']:.2f} between "
                  f"{g['betas_deg'][0]:g} and {g['betas_deg'][-1]:g} deg (paper: "
                  f"{PAPER[case]['beta_trend']})") if g["exponent"] is not None else ""
        fmean_ideal = ideal[ref]["bearing_force_N"]["mean"]
        lines.append(
            f"- **{TITLES[case]}.** Irregularity at {ref} deg: {_orders_words(irr['orders'])} "
            f"(paper: {PAPER[case]['irregularity_orders']}){growth}. Largest |r| "
            f"{_g(irr['max_abs'])} % against the paper's {_g(paper)} % (ratio "
            f"{_g(irr['max_abs'] / paper, 2)}). Bearing force {_orders_words(rec['bearing_force_N']['orders'])}"
            f", moment {_orders_words(rec['bearing_moment_Nm']['orders'])} (paper: "
            f"{PAPER[case]['bearing_orders']}); mean bearing force {rec['bearing_force_N']['mean']:.4g} N "
            f"against {fmean_ideal:.4g} N for the ideal joint (paper: {PAPER[case]['bearing_mean']}); "
            f"ball-groove loads range {rec['min_ball_groove_force_N']:.3g} .. "
            f"{rec['max_ball_groove_force_N']:.4g} N."
        )
    return lines + _side_studies(sens)


def _side_studies(sens: dict) -> list[str]:
    """The discussion's lines on the side studies that ran (error size, pressure angle, cage
    support, contact model, the flatness pattern)."""
    lines = []
    if "error_scale" in sens:
        parts = [f"{c} p = {s['exponent']:.2f}" for c, s in sens["error_scale"].items()
                 if s["exponent"] is not None]
        lines.append(
            "- **Error size** (0.5x .. 2x at the reference angle, dominant order, amplitude ~ "
            f"size^p): {', '.join(parts)}. p = 1 is a linear response; departures come from "
            "the Hertz law's load-dependent stiffness and from balls that unload."
        )
    if "pressure_angle" in sens:
        parts = []
        for c in ERROR_CASES:
            recs = sens["pressure_angle"][c]
            a = [r["irregularity_pct"]["orders"][dominant_order(r["irregularity_pct"]["orders"])]
                 for r in recs.values()]
            parts.append(f"{c} x{max(a) / min(a):.2g}")
        keys = list(sens["pressure_angle"]["flatness"])
        lines.append(
            f"- **Pressure angle** ({keys[0]} .. {keys[-1]} deg, not published by the paper): "
            f"the dominant order's amplitude changes by {', '.join(parts)} across the range."
        )
    if "cage_support" in sens:
        parts = []
        for c in ERROR_CASES:
            (s1, r1), (s2, r2) = sens["cage_support"][c].items()
            a1, a2 = r1["irregularity_pct"]["orders"], r2["irregularity_pct"]["orders"]
            parts.append(f"{c}: order 1 {_g(a1[1])} % ({s1}) vs {_g(a2[1])} % ({s2})")
        lines.append(f"- **Cage support.** {'; '.join(parts)}.")
    if "contact_model" in sens:
        lines += contact_discussion(sens["contact_model"])
    if "flatness_decomposition" in sens:
        dec = sens["flatness_decomposition"]
        parts = []
        for n in range(4):
            r = dec[f"n={n}"]
            parts.append(f"n = {n} (amplitude {r['pattern_amplitude_mm']:.3g} mm): "
                         f"{_orders_words(r['irregularity_pct']['orders'])}")
        lines.append("- **Flatness pattern by circumferential order** (each part alone): "
                     + "; ".join(parts) + ".")
    if "flatness_seeds" in sens:
        recs = list(sens["flatness_seeds"].values())
        mx = np.array([r["irregularity_pct"]["max_abs"] for r in recs])
        dom = [dominant_order(r["irregularity_pct"]["orders"]) for r in recs]
        counts = ", ".join(f"order {k}: {dom.count(k)}" for k in sorted(set(dom)))
        lines.append(
            f"- **Other random flatness patterns** ({len(recs)} seeds, ±0.2 mm): largest |r| "
            f"{mx.min():.3g} .. {mx.max():.3g} % (median {np.median(mx):.3g} %; paper "
            f"{PAPER['flatness']['irregularity_max_pct_15deg']:g} %); dominant order {counts}."
        )
    return lines


def markdown(data: dict, meta: dict) -> str:
    lines = [
        "# Valentini (2013) reproduced with rzeppa_jax",
        "",
        f"Command: `{meta.get('command', '')}`; solution path: {meta.get('method', '')}; "
        f"{data['timing']['runs']} simulations in {data['timing']['wall_s']:.0f} s.",
        "Irregularity r = ω_o/ω_in − 1 in %; bearing force and moment: magnitudes of the "
        "inner-ring bearing reactions (ground frame; the moment perpendicular to the ring's "
        "axis); p-p = peak-to-peak over the revolution; order k = amplitude of k cycles per "
        "revolution.",
        "",
        "## Ours against the paper",
        "",
        *comparison_table(data),
        "",
        "## Discussion (generated from the numbers)",
        "",
        *discussion(data),
        "",
    ]
    for case in data["cases"]:
        lines += [f"## {TITLES[case]}", "", *case_table(data, case), ""]
    if "contact_model" in data["sensitivity"]:
        lines += ["## Contact model: the paper's springs against contact with clearance", "",
                  "Figure: contact_model.png. Peak contact force: the largest normal force "
                  "of any ball on a groove flank (the paper's model: its ball-ball spring, "
                  "eq. 6) or a cage window over the revolution. Peak contact pressure: the "
                  "Hertz pressure p_0 of the most loaded contact: the clearance model's by "
                  "elliptic Hertz theory for its geometry, the paper's springs' by their own "
                  "law (eq. 2 is Roark's general case; lambda = 0.288 is its row cos theta = "
                  "0.99, whose alpha, beta give the ellipse); ISO 76 takes 4,200 MPa as the "
                  "static limit of ball contacts. "
                  "Contact lost: the force of "
                  "the inner ring on the ball below 1 % of its nominal. Solution path: "
                  f"{data['sensitivity']['contact_model']['method']}.", "",
                  *contact_table(data["sensitivity"]["contact_model"]), ""]
    return "\n".join(lines)
