"""Reports of the population studies: montecarlo, allocate."""

from __future__ import annotations

from pathlib import Path

from ._common import conditions, json_warnings
from ._model import Num, Page, Table, figures, num

M = "montecarlo.json"
A = "allocation.json"


def _percentile_keys(stats: dict) -> list[str]:
    return sorted(stats["percentiles"], key=lambda k: float(k[1:]))


def _contributors(d: dict, k: int = 3) -> list:
    share = (d.get("contributions") or {}).get("share_of_mean") or {}
    # "other": what the per-tolerance terms leave out (the nonlinear remainder), not a tolerance
    # and a negative share is a term below the regression's noise, not a contributor
    top = sorted((n for n in share if n != "other" and share[n] > 0),
                 key=lambda name: -share[name])[:k]
    parts = []
    for i, name in enumerate(top):
        parts += [("; " if i else ""), f"{name} ",
                  num(d, M, f"contributions.share_of_mean.{name}", "%", 100.0, digits=3)]
    return parts


def _mc_answer(d: dict) -> list:
    stats = d["statistics"]
    keys = _percentile_keys(stats)
    ans = [f"Of {d['n']} joints made within these tolerances, "]
    for i, key in enumerate(keys):
        sep = "" if i == 0 else (" and " if i == len(keys) - 1 else ", ")
        ans += [sep, f"{key[1:]} % run below ",
                num(d, M, f"statistics.percentiles.{key}.value", "%")]
    ans += [f" {d['metric'].replace('_', ' ')} irregularity (the ", keys[-1], " lies in ",
            num(d, M, f"statistics.percentiles.{keys[-1]}.ci.0", "%"), " .. ",
            num(d, M, f"statistics.percentiles.{keys[-1]}.ci.1", "%"),
            " with 95 % confidence)."]
    if stats.get("target") is not None:
        ans += [" A share of ", num(d, M, "statistics.fraction_above_target.value", "%", 100.0,
                                    digits=3),
                " lies above the target of ", num(d, M, "statistics.target", "%"), "."]
    top = _contributors(d)
    if top:
        ans += [" The largest contributors to the mean-square irregularity: "] + top + ["."]
    else:
        ans.append(" (Contributions by tolerance need more than 72 samples; none computed.)")
    return ans


def montecarlo(d: dict, run: dict, folder: Path) -> Page:
    stats = d["statistics"]
    beta = num(d, M, "beta_deg", "°", digits=3)
    page = Page(
        kind="montecarlo",
        title=f"Monte Carlo: {d['n']} joints within tolerance at β = {beta.text}°",
        question=[f"How is the {d['metric'].replace('_', ' ')} speed irregularity distributed "
                  "over joints made within these tolerances, at β = ", beta,
                  f" ({conditions(run)}), and which tolerance drives it?"],
        answer=_mc_answer(d), warnings=json_warnings(d))
    if d["n_failed"]:
        page.warnings.append([f"{d['n_failed']} of {d['n']} joints did not converge even on the "
                              "fallback solver; they are counted above every target (not "
                              "dropped), so the upper percentiles are conservative."])
    if d.get("n_retried"):
        page.notes.append([f"{d['n_retried']} joints were re-solved by the fallback solver "
                           "(trust region at every angle) and converged."])
    page.key_numbers = [("mean", num(d, M, "statistics.mean", "%")),
                        ("standard deviation", num(d, M, "statistics.std", "%")),
                        ("largest", num(d, M, "statistics.max", "%")),
                        ("PRNG seed", Num(d["seed"], digits=12))]
    page.tables.append(Table(
        "Percentiles", ["percentile", "value [%]", "95 % interval [%]"],
        [[k, num(d, M, f"statistics.percentiles.{k}.value"),
          f"{Num(stats['percentiles'][k]['ci'][0]).text} .. "
          f"{Num(stats['percentiles'][k]['ci'][1]).text}"] for k in _percentile_keys(stats)],
        "Intervals by bootstrap over the samples; a failed joint ranks +∞."))
    tol = d["tolerances"]
    dist = tol.get("distribution", {})
    page.tables.append(Table(
        "Tolerances (half-widths, per window or groove 1..6)",
        ["error", "half-width", "distribution"],
        [[k, ", ".join(Num(v, digits=3).text for v in tol[k]), dist.get(k, "")]
         for k in tol if k != "distribution"]))
    share = (d.get("contributions") or {}).get("share_of_mean")
    if share:
        page.tables.append(Table(
            "Contribution of each tolerance to the mean-square irregularity",
            ["tolerance", "share [%]"],
            [[k if k != "other" else "other (the nonlinear remainder)",
              num(d, M, f"contributions.share_of_mean.{k}", "", 100.0, digits=3)]
             for k in sorted(share, key=lambda k: -share[k])],
            "By regression of each sample's mean-square irregularity on its squared errors; a "
            "negative share is a term below the regression's sampling noise."))
    page.figures = figures(folder, [("histogram", "Distribution over the joints"),
                                    ("contributions", "Contribution of each tolerance")])
    return page


def _alloc_answer(d: dict) -> list:
    ans = ["Put on the drawing: "]
    for i, r in enumerate(d["tolerances"]):
        ans += [("; " if i else ""), f"{r['name']} ±", num(d, A, f"tolerances.{i}.tolerance",
                                                            r["unit"]),
                f" (ISO 2768-1 class {r['iso_2768_class']})"]
    ans += [". Cost ", num(d, A, "cost_ratio_to_baseline", "", digits=3),
            " × that of the ISO 2768 m baseline."]
    ver = d.get("verification") or []
    if ver:
        g = max(range(len(ver)), key=lambda i: ver[i]["ci95_pct"][1])
        v = ver[g]
        verdict = "holds" if d["target_holds_on_fresh_sample"] else "does NOT hold"
        ans += [f" The target {verdict} on {v['n']} fresh joints per angle: at the governing "
                "angle, β = ", Num(v["beta_deg"], "°", digits=3), ", the fresh ",
                f"P{d['problem']['percentile']:g} is ",
                num(d, A, f"verification.{g}.percentile_pct", "%"), " (95 % interval ",
                num(d, A, f"verification.{g}.ci95_pct.0", "%"), " .. ",
                num(d, A, f"verification.{g}.ci95_pct.1", "%"), ") against the target ",
                num(d, A, "problem.target_pct", "%"),
                " (it holds where the interval's upper end is under the target)"
                + (f", after {d['corrections']} correction(s) of the tolerances"
                   if d.get("corrections") else "") + "."]
    return ans


def _alloc_warnings(d: dict) -> list:
    w = json_warnings(d)
    if d.get("verification") and not d["target_holds_on_fresh_sample"]:
        w.append(["The target does NOT hold on the fresh joints: the upper end of the "
                  "percentile's 95 % interval exceeds it at one angle at least (table below), "
                  "after every correction allowed; raise max_corrections or loosen the target."])
    if not d.get("converged", True):
        w.append([f"The optimiser did not converge ({d.get('stopping')}); the tolerances are "
                  "the best feasible iterate found, not the optimum."])
    failed = sum(v.get("n_failed", 0) for v in d.get("verification") or [])
    if failed:
        w.append([f"{failed} fresh joints did not converge; the check counts them above "
                  "every value (never left out)."])
    return w


def _alloc_tables(d: dict) -> list:
    pb = d["problem"]
    rows = [[r["name"], num(d, A, f"tolerances.{i}.tolerance", r["unit"]),
             f"{r['iso_2768_class']} ({r['iso_2768_range']})",
             Num(r["baseline"], r["unit"], digits=3),
             f"{r['lower']:.3g} .. {r['upper']:.3g} {r['unit']}" + (f" (at {r['at_bound']})"
                                                        if r["at_bound"] else ""),
             Num(r["cost"], digits=3)] for i, r in enumerate(d["tolerances"])]
    tables = [Table("Tolerances for the drawing",
                    ["tolerance", "allocated ±", "ISO 2768-1 class", "baseline (class m)",
                     "bounds", "cost"], rows,
                    f"Cost model: {pb['cost_kind']}; {pb['n_samples']} common-random-number "
                    f"samples per angle (seed {pb['seed']}).")]
    ver = d.get("verification") or []
    if ver:
        p = f"P{pb['percentile']:g}"
        tables.append(Table(
            f"Verification on fresh joints (seed {ver[0].get('seed', pb['verify_seed'])})",
            ["β [°]", "joints", f"fresh {p} [%]", "95 % interval [%]", "holds (upper end)",
             "share above target"],
            [[Num(v["beta_deg"], digits=3), str(v["n"]),
              num(d, A, f"verification.{i}.percentile_pct"),
              f"{Num(v['ci95_pct'][0]).text} .. {Num(v['ci95_pct'][1]).text}",
              "yes" if v["holds"] else "NO",
              Num(100 * v["fraction_above_target"], "%", digits=3)]
             for i, v in enumerate(ver)]))
    return tables


def allocate(d: dict, run: dict, folder: Path) -> Page:
    if d.get("infeasible"):
        return Page(kind="allocate", title="Tolerance allocation: target not reachable",
                    question=["Which tolerances keep the irregularity under the target?"],
                    answer=["None within the bounds: ", d["message"]],
                    warnings=[["The target cannot be met within the tolerance bounds; the "
                               "tightest achievable is ",
                               num(d, A, "tightest_achievable_pct", "%"), "."]])
    pb = d["problem"]
    betas = ", ".join(f"{b:g}" for b in pb["betas_deg"])
    page = Page(
        kind="allocate",
        title=f"Tolerance allocation: P{pb['percentile']:g} ≤ {pb['target_pct']:g} % at "
              f"β = {betas}°",
        question=["Which tolerances, at least cost, keep the ", f"P{pb['percentile']:g}",
                  f" of the {pb['metric'].replace('_', ' ')} speed irregularity at or below ",
                  num(d, A, "problem.target_pct", "%"), f" at β = {betas}° ({conditions(run)})?"],
        answer=_alloc_answer(d), warnings=_alloc_warnings(d))
    page.key_numbers = [("cost", num(d, A, "cost", digits=4)),
                        ("baseline cost (ISO 2768 m)", num(d, A, "baseline_cost", digits=4)),
                        ("cost ratio", num(d, A, "cost_ratio_to_baseline", digits=3)),
                        ("iterations", Num(d["iterations"], digits=6)),
                        ("wall time", num(d, A, "wall_time_s", "s", digits=3))]
    page.tables = _alloc_tables(d)
    page.figures = figures(folder, [("convergence", "Convergence of cost and constraint"),
                                    ("histogram", "Baseline against allocated tolerances on "
                                     "the fresh joints")])
    return page
