"""``rzeppa simulate``, ``rzeppa reproduce`` and ``rzeppa init-config``."""

from __future__ import annotations

import platform
import sys
import time
from pathlib import Path

import numpy as np

from ..units import DEG, RPM
from ._common import (
    MAX_ORDER,
    UsageError,
    _fail,
    _manifest,
    _out_dir,
    _write_json,
    settings_record,
    write_report,
)


def summarize(result, params, compile_s: float, run_s: float) -> dict:
    """The summary.json content (engineering units; ripple as a fraction of omega_in)."""
    from .. import metrics, study

    r = result.irregularity
    spr = result.samples_per_revolution
    last = r[-spr - 1 :]
    inner, outer = metrics.inplane_moments(result)
    omega_out = float(metrics.mean(result.obs.omega_out))
    beta = float(result.beta)
    return {
        "beta_deg": beta / DEG,
        "ripple_peak_to_peak": float(metrics.peak_to_peak(last)),
        "ripple_rms": float(metrics.rms(last)),
        "ripple_harmonics": np.asarray(metrics.order_amplitudes(last, spr, MAX_ORDER)).tolist(),
        "omega_out_mean_rpm": omega_out / RPM,
        "input_torque_mean_Nm": float(metrics.mean(result.obs.input_torque)),
        "secondary_torque_Nm": float(params.torque) * float(np.tan(0.5 * beta)),
        "inner_moment_inplane_mean_Nm": float(metrics.mean(inner)),
        "outer_moment_inplane_mean_Nm": float(metrics.mean(outer)),
        "inner_bearing_force_mean_N": np.asarray(
            metrics.mean(result.obs.inner_bearing_force)
        ).tolist(),
        "cage_reaction_max_N": float(
            np.max(np.linalg.norm(np.asarray(result.obs.cage_reaction), axis=-1))
        ),
        "ball_groove_force_max_N": float(np.max(np.asarray(result.obs.ball_groove_force))),
        "ball_cage_force_max_N": float(np.max(np.abs(np.asarray(result.obs.ball_cage_force)))),
        "contact_model": params.contact.name,
        "peak_contact_force_N": float(np.max(study.contact_forces_per_ball(params.contact, result.obs))),
        **study.pressure_record(params, result.obs),
        "compile_time_s": compile_s,
        "run_time_s": run_s,
        "method": result.method,
        "solver_steps": int(result.num_steps),
        "solver_rejected_steps": int(result.num_rejected_steps),
    }


def _caching() -> bool:
    import jax

    return bool(jax.config.jax_compilation_cache_dir)


def cmd_simulate(args) -> int:
    from .. import config
    from ..plots import revolution_figure
    from ..simulate import SimulationError, timed_simulate

    overrides = {
        "joint": {
            "articulation_deg": args.beta,
            "torque_Nm": args.torque,
            "speed_rpm": args.speed,
            "cage_support": args.cage,
        },
        "errors": {"case": args.case},
        "solver": {
            "method": args.method,
            "integrator": args.solver,
            "measure_revolutions": args.revolutions,
            "settle_revolutions": args.settle,
        },
    }
    try:
        study = config.load(args.config, overrides)
        out = _out_dir(args.out, args.force)
    except (config.ConfigError, UsageError) as e:
        return _fail(str(e))
    t0 = time.perf_counter()
    # what was simulated: a study file's own errors are not the "ideal" joint its case
    # defaults to
    from ..htmlreport._common import has_errors

    what = ("joint with the study file's errors" if study.case == "ideal"
            and has_errors(study.resolved) else f"{study.case} joint")
    label = f"{what}, beta = {study.beta / DEG:g} deg"
    if study.resolved["solver"]["method"] != "dynamic":
        label += f" ({study.resolved['solver']['method']})"
    if not args.quiet:
        print(f"rzeppa: simulating {label} (first call compiles, ~1 min) ...", file=sys.stderr)
    settings = study.settings
    if not args.quiet and sys.stderr.isatty() and not _caching():
        # a bar with the time left, if the path has one (terminals only: quiet in logs); not
        # with the compilation cache on: the bar is a host callback inside the program, and
        # JAX cannot store such a program (a stored one saves ~40 s of compile, the bar
        # shows a run of ~8 s)
        settings = settings.with_progress()
    try:
        # "auto" made a named integrator here (as simulate() would), so the summary says which
        settings = settings.resolved(study.params, study.errors, study.beta)
        result, compile_s, run_s = timed_simulate(
            study.params, study.errors, study.beta, settings
        )
    except SimulationError as e:
        return _fail(str(e), code=1)
    summary = summarize(result, study.params, compile_s, run_s)
    summary["case"] = study.case
    if result.method == "dynamic":
        summary["integrator"] = settings.solver
    _write_json(out / "summary.json", summary)
    revolution_figure(result, f"Rzeppa joint: {label}", out / "revolution.png")
    _write_json(out / "run.json", _manifest(study, args, time.perf_counter() - t0))
    html = write_report(out, args)
    for w in summary["pressure_warnings"]:  # not progress: printed under --quiet too
        print(f"rzeppa: warning: {w}", file=sys.stderr)
    if not args.quiet:
        h = summary["ripple_harmonics"]
        k = int(np.argmax(h[1:])) + 1
        print(
            f"  ripple peak-to-peak {summary['ripple_peak_to_peak'] * 100:.4g} %  "
            f"(largest order {k}: {h[k] * 100:.3g} %)\n"
            f"  in-plane bearing moment inner {summary['inner_moment_inplane_mean_Nm']:.5g} N m,"
            f" outer {summary['outer_moment_inplane_mean_Nm']:.5g} N m "
            f"(T tan(beta/2) = {summary['secondary_torque_Nm']:.5g} N m)\n"
            f"  compile {compile_s:.1f} s, run {run_s:.2f} s, {summary['solver_steps']} steps"
            f"{' (' + summary['integrator'] + ')' if 'integrator' in summary else ''}\n"
            f"  wrote {out}/summary.json, revolution.png, run.json{html}",
            file=sys.stderr,
        )
    return 0


def cmd_reproduce(args) -> int:
    """The paper's whole study (Valentini 2013, Figs. 6-14) and the side studies that explain
    the differences; figures, results.json and results.md in one folder."""
    from .. import config, report, study
    from ..params import JointParams
    from ..quasistatic import QuasiStaticSettings
    from ..simulate import SimulationError, SolverSettings, simulate

    params, resolved, ignored = JointParams(), None, []
    try:
        if args.quick:
            method = "quasistatic"
            plan = study.StudyPlan(flatness_seeds=8)
        else:
            method = args.method or "dynamic"
            plan = study.StudyPlan()
        if method == "quasistatic" and args.solver:
            raise UsageError("--solver applies to --method dynamic only")
        if args.config is not None:
            # the joint ([joint], but the paper's angles) and the solver ([solver]) from the
            # file; the errors are the paper's three cases
            st = config.load(args.config, {"solver": {
                "method": "quasistatic" if args.quick else args.method,
                "integrator": args.solver}})
            params, settings, resolved = st.params, st.settings, st.resolved
            method = resolved["solver"]["method"]
            raw = config.tomllib.loads(Path(args.config).read_text())
            ignored = [f"[{s}]" for s in ("errors", "tolerances", "allocation") if s in raw]
            if "articulation_deg" in raw.get("joint", {}):
                ignored.append("[joint] articulation_deg")
        elif method == "quasistatic":
            settings = QuasiStaticSettings()
        else:
            settings = SolverSettings(solver=args.solver or "auto")
        out = _out_dir(args.out, args.force)
    except (config.ConfigError, UsageError, ValueError) as e:
        return _fail(str(e))
    if ignored and not args.quiet:
        print(f"rzeppa: reproduce runs the paper's cases at its angles; ignoring "
              f"{', '.join(ignored)} of {args.config}", file=sys.stderr)
    if not args.quiet:
        what = "quick study on the quasi-static path" if args.quick else f"full study ({method})"
        print(f"rzeppa: reproducing Valentini (2013), {what}; the first run of each program "
              "compiles (~1 min) ...", file=sys.stderr)
    t0 = time.perf_counter()
    try:
        # the contact-model comparison always on the quasi-static path: the clearance model's
        # time integration needs three settle revolutions and ~3x the steps (docs/validation.md)
        contact_fn = None
        if method != "quasistatic":
            qs_settings = QuasiStaticSettings()
            contact_fn = lambda p, e, b: simulate(p, e, b, qs_settings)  # noqa: E731
        data = study.run_study(lambda p, e, b: simulate(p, e, b, settings), plan,
                               params, progress=not args.quiet, contact_fn=contact_fn)
    except SimulationError as e:
        return _fail(str(e), code=1)
    meta = _reproduce_manifest(args, method, settings, resolved)
    files = report.write(data, out, meta)
    meta["wall_time_s"] = time.perf_counter() - t0
    _write_json(out / "run.json", meta)
    html = write_report(out, args)
    if not args.quiet:
        print(f"  {data['timing']['runs']} simulations, {meta['wall_time_s']:.0f} s; wrote "
              f"{len(files) + 1 + bool(html)} files to {out} (start with "
              f"{'report.html' if html else 'results.md'})", file=sys.stderr)
    return 0


def _reproduce_manifest(args, method, settings, resolved) -> dict:
    import jax

    from .. import __version__
    from ..errors import PAPER_FLATNESS_SEED

    return {
        "command": "rzeppa " + " ".join(sys.argv[1:] if args.argv is None else args.argv),
        "method": method,
        "settings": settings_record(settings),
        "quick": bool(args.quick),
        "config_file": args.config,
        "config": resolved,
        "flatness_seed": PAPER_FLATNESS_SEED,
        "rzeppa_jax": __version__,
        "jax": jax.__version__,
        "python": platform.python_version(),
        "devices": [str(d) for d in jax.devices()],
    }


def cmd_init_config(args) -> int:
    from .. import config_template

    sys.stdout.write(config_template.template())
    return 0
