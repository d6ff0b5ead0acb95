"""``rzeppa allocate``: the problem from the configuration and flags, the report."""

from __future__ import annotations

import sys
import time
from pathlib import Path

from ._common import (
    UsageError,
    _fail,
    _manifest,
    _out_dir,
    _write_json,
    _write_text,
    abandon_if_peer_lost,
    join_processes,
    write_report,
)


def allocation_markdown(rep: dict) -> str:
    """The allocation report as markdown (what an engineer puts on the drawing)."""
    from ..allocate.verify import governing

    pb = rep["problem"]
    lines = [
        f"# Tolerance allocation: P{pb['percentile']:g} of the {pb['metric'].replace('_', ' ')}"
        f" irregularity <= {pb['target_pct']:g} % at beta = "
        f"{', '.join(f'{b:g}' for b in pb['betas_deg'])} deg",
        "",
        f"Cost model: {pb['cost_kind']} (illustrative coefficients unless configured); "
        f"{pb['distribution']} errors within +-t; {pb['n_samples']} common-random-number "
        f"samples per angle (seed {pb['seed']})"
        + (f", percentile bounded from above with {100 * pb['confidence']:g} % confidence"
           if pb["confidence"] else "") + ".",
        "",
        "| tolerance | allocated +- | ISO 2768-1 class that holds it | baseline (class m) "
        "| bounds | cost |",
        "|---|---|---|---|---|---|",
    ]
    for r in rep["tolerances"]:
        bound = f" (at {r['at_bound']} bound)" if r["at_bound"] else ""
        lines.append(
            f"| {r['name']} | {r['tolerance']:.4g} {r['unit']}{bound} | {r['iso_2768_class']}"
            f" ({r['iso_2768_range']}) | {r['baseline']:.3g} {r['unit']} | "
            f"{r['lower']:.3g} .. {r['upper']:.3g} | {r['cost']:.3f} |"
        )
    lines += [
        "",
        f"Cost {rep['cost']:.4g} against {rep['baseline_cost']:.4g} for the paper's medium "
        f"class (ratio {rep['cost_ratio_to_baseline']:.3f}).",
        "",
        "| beta [deg] | on the optimisation sample [%] | active |",
        "|---|---|---|",
    ]
    for b, q in rep["constraint_pct"].items():
        act = "yes" if float(b) in rep["active_constraints_beta_deg"] else "no"
        lines.append(f"| {b} | {q:.4g} | {act} |")
    if rep["verification"]:
        last = rep["verification_rounds"][-1]
        lines += [
            "",
            f"Verification on {rep['verification'][0]['n']} fresh joints per angle (round "
            f"{last['round']}, seed {last['seed']}; joints the optimisation never saw), the "
            f"percentile with its distribution-free {100 * rep['confidence_level']:g} % "
            "interval; the target holds where the interval's upper end is under it:",
            "",
            f"| beta [deg] | P{pb['percentile']:g} [%] | 95 % interval [%] | holds | "
            "share above target (allowed) | failed joints |",
            "|---|---|---|---|---|---|",
        ]
        for v in rep["verification"]:
            lines.append(
                f"| {v['beta_deg']:g} | {v['percentile_pct']:.4g} | {v['ci95_pct'][0]:.4g} .. "
                f"{v['ci95_pct'][1]:.4g} | {'yes' if v['holds'] else 'NO'} | "
                f"{100 * v['fraction_above_target']:.2f} % ({100 * v['allowed_fraction_above']:.2g}"
                f" %) | {v['n_failed']} |"
            )
        m = rep["margin"]
        verdict = "holds" if rep["target_holds_on_fresh_sample"] else "does NOT hold"
        lines += ["", f"The target {verdict} on the fresh joints. Margin at the governing "
                  f"angle ({m['beta_deg']:g} deg): P{pb['percentile']:g} = "
                  f"{m['percentile_over_target']:.3f} x the target, its interval's upper end "
                  f"{m['upper_over_target']:.3f} x."]
        if len(rep["verification_rounds"]) > 1:
            lines += ["", "Rounds of the check (each on joints of its own seed; a correction "
                      "scales the free tolerances by what the round before it measured):", "",
                      "| round | seed | scale | why | cost | governing P [%] | upper end [%] |",
                      "|---|---|---|---|---|---|---|"]
            for r in rep["verification_rounds"]:
                why = r["reason"] or "the optimiser's answer"
                g = governing(r["verification"])
                lines.append(f"| {r['round']} | {r['seed']} | {r['scale']:.4f} | "
                             f"{why} | {r['cost']:.4g} | "
                             f"{g['percentile_pct']:.4g} | {g['ci95_pct'][1]:.4g} |")
    lines += ["", f"Stopping: {rep['stopping']} ({rep['iterations']} iterations, "
              f"{rep['model_evaluations']} model evaluations, {rep['wall_time_s']:.0f} s)."]
    return "\n".join(lines) + "\n"


def _infeasible(e, study, args, out, t0) -> int:
    _write_json(out / "allocation.json", {"infeasible": True, "message": str(e),
                                          "tightest_achievable_pct": e.tightest})
    _write_json(out / "run.json", _manifest(study, args, time.perf_counter() - t0))
    write_report(out, args)  # the report says so too
    return _fail(str(e), 1)


def _problem(args, study, writer: bool = True):
    """(AllocationProblem, OptimiserSettings, output folder) from the study's [allocation]
    and the flags; UsageError / ValueError for bad input."""
    from ..allocate.configured import from_config

    conf = dict(study.allocation)
    flags = {"target_pct": args.target, "percentile": args.percentile,
             "samples": args.samples, "verify_samples": args.verify_samples,
             "max_corrections": args.max_corrections,
             "seed": args.seed, "confidence": args.confidence, "cost": args.cost,
             "optimiser": args.optimiser, "max_iter": args.max_iter,
             "metric": args.metric}
    conf.update({k: v for k, v in flags.items() if v is not None})
    if args.per_groove:
        conf["per_groove"] = True
    if args.beta is not None:
        try:
            conf["betas_deg"] = [float(x) for x in args.beta.split(",") if x.strip()]
        except ValueError:
            raise UsageError(f"--beta {args.beta!r}: expected angles in deg separated by "
                             "commas, e.g. 5,10,15") from None
    if args.fields is not None:
        conf["fields"] = [x.strip() for x in args.fields.split(",") if x.strip()]
    problem, opt = from_config(conf, study.tolerances.distribution[0])
    if not writer:  # process 0 checks, claims and writes the folder
        return problem, opt, Path(args.out)
    if args.resume:
        out = Path(args.out)
        if not (out / "checkpoint" / "manifest.json").exists():
            raise UsageError(f"--resume: {str(out)!r} holds no allocation checkpoint "
                             "(out/checkpoint/manifest.json) to continue")
    else:
        out = _out_dir(args.out, args.force)
        if args.force:
            import shutil

            shutil.rmtree(out / "checkpoint", ignore_errors=True)
    return problem, opt, out


def cmd_allocate(args) -> int:
    """The cheapest tolerances meeting a target irregularity (optax on a Monte Carlo
    percentile with common random numbers), verified on a fresh sample."""
    from .. import allocate as al
    from .. import config, distributed
    from ..plots import before_after_figure, convergence_figure

    cluster, code = join_processes(args)  # before anything starts JAX's backend
    if cluster is None:
        return code
    writer = distributed.is_writer()
    try:
        study = config.load(args.config, {"solver": {"method": "quasistatic"}})
        problem, opt, out = _problem(args, study, writer)
    except (config.ConfigError, UsageError, ValueError) as e:
        return _fail(str(e))
    t0 = time.perf_counter()
    try:
        res = al.allocate(problem, study.params, study.settings, opt,
                          progress=not args.quiet and writer, baseline_histogram=True,
                          checkpoint_dir=out / "checkpoint", resume=args.resume)
    except Exception as e:  # noqa: BLE001 - a lost peer surfaces as whatever XLA raises
        abandon_if_peer_lost(e, cluster, out / "checkpoint", "model evaluations")
        if not writer:  # process 0 reports (and writes) what went wrong
            return 1
        if isinstance(e, al.InfeasibleTarget):
            return _infeasible(e, study, args, out, t0)
        if isinstance(e, al.AllocationError):
            return _fail(str(e), 1)
        if isinstance(e, (FileExistsError, ValueError)):  # a checkpoint of another problem
            return _fail(str(e))
        raise
    if not writer:  # process 0 writes every file and prints the result
        return 0
    rep = res.report
    rep["history"] = res.history
    _write_json(out / "allocation.json", rep)
    _write_text(out / "allocation.md", allocation_markdown(rep))
    if res.history:
        convergence_figure(res.history, problem.betas_deg, problem.target_pct,
                           out / "convergence.png")
    if res.baseline_samples:
        (b_deg, before), = res.baseline_samples.items()
        before_after_figure(before, res.verification[b_deg], problem.percentile,
                            problem.target_pct, b_deg, problem.metric.replace("_", " ")
                            + " irregularity", out / "histogram.png")
    manifest = _manifest(study, args, time.perf_counter() - t0)
    _write_json(out / "run.json", manifest)
    html = write_report(out, args)
    if not args.quiet:
        rows = ", ".join(f"{r['name']} {r['tolerance']:.3g} ({r['iso_2768_class']})"
                         for r in rep["tolerances"])
        verdict = ("holds" if rep["target_holds_on_fresh_sample"] else "does NOT hold")
        print(f"  {rows}\n  cost {rep['cost']:.4g} = {rep['cost_ratio_to_baseline']:.3f} x the "
              f"ISO m baseline; the target {verdict} on {problem.verify_samples} fresh joints "
              f"per angle (upper end of the 95 % interval; {rep['corrections']} correction(s))"
              f"\n  wrote {out}/allocation.json, allocation.md, convergence.png, histogram.png, "
              f"run.json{html}", file=sys.stderr)
    return 0
