"""``rzeppa montecarlo``."""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

from .. import _io
from ..units import DEG
from ._common import (
    UsageError,
    _config_sets_method,
    _fail,
    _manifest,
    _out_dir,
    _write_json,
    abandon_if_peer_lost,
    join_processes,
    write_report,
)


def _inputs(args, writer: bool = True):
    """(study, output folder) from the configuration and the flags (UsageError if bad)."""
    from .. import config

    overrides = {"joint": {"articulation_deg": args.beta}, "solver": {"method": args.method}}
    if args.method is None and not _config_sets_method(args.config):
        overrides["solver"]["method"] = "quasistatic"  # the Monte Carlo default
    study = config.load(args.config, overrides)
    if args.n < 1:
        raise UsageError(f"--n = {args.n}; allowed: an integer >= 1")
    if args.chunk_size < 1:
        raise UsageError(f"--chunk-size = {args.chunk_size}; allowed: an integer >= 1")
    if args.target is not None and not args.target > 0:
        raise UsageError(f"--target = {args.target:g} %; allowed: > 0")
    out = Path(args.out)
    if not writer:  # process 0 checks, claims and writes the folder
        return study, out
    if args.resume:
        out.mkdir(parents=True, exist_ok=True)
    else:
        out = _out_dir(args.out, args.force)
        if args.force:
            import shutil

            shutil.rmtree(out / "chunks", ignore_errors=True)
    return study, out


def _write_outputs(args, study, out, res, summary, stats, y, linear, pct, t0):
    """montecarlo.json, samples.npz, the histogram and contribution figures, run.json and the
    report; returns the report's part of the "wrote" line."""
    from .. import montecarlo as mc
    from ..plots import contribution_figure, histogram_figure

    spec = study.tolerances
    _write_json(out / "montecarlo.json", summary)
    xi = res.xi
    _io.savez(out / "samples.npz", ok=res.ok, xi=xi, **{f"{k}_pct": v for k, v in pct.items()},
             **{key: xi[:, i * 6:(i + 1) * 6] * np.asarray(spec.to_engineering()[key])
                for i, key in enumerate(mc.SPEC_KEYS)})
    name = args.metric.replace("_", " ")
    histogram_figure(y, stats, f"speed irregularity, {name}",
                     f"Monte Carlo: {y.size} joints within tolerance, β = {study.beta / DEG:g}°",
                     out / "histogram.png")
    if res.summary["contributions"] is not None:
        contribution_figure(res.summary["contributions"]["share_of_mean"],
                            "Contribution of each tolerance to the mean-square irregularity",
                            out / "contributions.png", linear)
    manifest = _manifest(study, args, time.perf_counter() - t0)
    manifest["seed"] = args.seed
    _write_json(out / "run.json", manifest)
    return write_report(out, args)


def cmd_montecarlo(args) -> int:
    """Random errors within the tolerances: distribution of the irregularity, percentiles,
    fraction above a target, contribution of each tolerance."""
    import jax

    from .. import config, distributed
    from .. import montecarlo as mc

    cluster, code = join_processes(args)  # before anything starts JAX's backend
    if cluster is None:
        return code
    writer = distributed.is_writer()
    try:
        study, out = _inputs(args, writer)
    except (config.ConfigError, UsageError) as e:
        return _fail(str(e))
    spec = study.tolerances
    target = None if args.target is None else args.target / 100.0
    t0 = time.perf_counter()
    if not args.quiet and writer:
        where = "" if not cluster.multi else f" on {jax.process_count()} processes"
        print(f"rzeppa: Monte Carlo, {args.n} samples at beta = {study.beta / DEG:g} deg "
              f"({study.resolved['solver']['method']}, {len(jax.devices())} device(s){where}; "
              "the first chunk compiles, ~1 min) ...", file=sys.stderr)
    try:
        res = mc.monte_carlo(spec, args.n, args.seed, study.beta, study.params, study.settings,
                             chunk_size=args.chunk_size, target=target, metric=args.metric,
                             out_dir=out, resume=args.resume, progress=not args.quiet)
    except Exception as e:  # noqa: BLE001 - a lost peer surfaces as whatever XLA raises
        abandon_if_peer_lost(e, cluster, out / "chunks", "chunks")
        if isinstance(e, (ValueError, FileExistsError)):
            return _fail(str(e))
        raise
    if not writer:  # process 0 writes every file and prints the result
        return 0
    ok = res.ok
    pct = {k: v * 100.0 for k, v in res.samples.items()}
    if not ok.any():
        return _fail(f"all {args.n} samples failed to converge; try smaller tolerances", 1)
    # a sample that failed even its fallback counts above every target (+inf), never dropped
    stats = mc.statistics(np.where(ok, pct[args.metric], np.inf), args.target, seed=args.seed)
    y = pct[args.metric][ok]
    summary = {
        "metric": args.metric,
        "unit": "%",
        "beta_deg": study.beta / DEG,
        "n": args.n,
        "n_failed": res.summary["n_failed"],
        "n_retried": res.summary["n_retried"],
        "seed": args.seed,
        "tolerances": spec.to_engineering(),
        "statistics": stats,
        "contributions": res.summary["contributions"],
        "devices": res.summary["devices"],
        "chunk_size": res.summary["chunk_size"],
    }
    linear = None
    if args.linear_check:
        lin = mc.linear_contributions(spec, study.params, study.beta)
        linear = lin["share_of_mean"]
        summary["contributions_first_order"] = lin
    html = _write_outputs(args, study, out, res, summary, stats, y, linear, pct, t0)
    if not args.quiet:
        p = stats["percentiles"]
        name = args.metric.replace("_", " ")
        msg = (f"  {name}: mean {stats['mean']:.4g} %, P50 {p['P50']['value']:.4g} %, "
               f"P95 {p['P95']['value']:.4g} %, P99 {p['P99']['value']:.4g} %")
        if args.target is not None:
            f = stats["fraction_above_target"]
            msg += f"\n  above {args.target:g} %: {100 * f['value']:.1f} % of joints"
        # contributions.png only where there were enough samples to estimate them
        contrib = ", contributions.png" if summary["contributions"] is not None else ""
        print(msg + f"\n  {summary['n_retried']} re-solved by the fallback, "
              f"{summary['n_failed']} failed (counted above every target); wrote {out}/"
              f"montecarlo.json, samples.npz, histogram.png{contrib}, run.json{html}",
              file=sys.stderr)
    return 0
