"""Command line: ``rzeppa simulate``, ``rzeppa init-config``.

Engineering units at this edge; exit code 2 for bad input (one-line message, no traceback),
1 for a simulation that failed, 0 otherwise.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import numpy as np

from . import _x64  # noqa: F401
from .params import DEG, RPM

MAX_ORDER = 12


class UsageError(Exception):
    pass


def _fail(msg: str, code: int = 2):
    print(f"rzeppa: error: {msg}", file=sys.stderr)
    return code


def _out_dir(path: str, force: bool) -> Path:
    out = Path(path)
    if out.exists() and any(out.iterdir()) and not force:
        raise UsageError(
            f"output folder {str(out)!r} exists and is not empty; pass --force to overwrite"
        )
    out.mkdir(parents=True, exist_ok=True)
    return out


def _write_json(path: Path, data: dict):
    tmp = path.with_suffix(path.suffix + ".part")
    tmp.write_text(json.dumps(data, indent=2) + "\n")
    tmp.replace(path)  # atomic: a killed run never leaves a half-written file


def summarize(result, params, compile_s: float, run_s: float) -> dict:
    """The summary.json content (engineering units; ripple as a fraction of omega_in)."""
    from . import metrics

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
        "compile_time_s": compile_s,
        "run_time_s": run_s,
        "method": result.method,
        "solver_steps": int(result.num_steps),
        "solver_rejected_steps": int(result.num_rejected_steps),
    }


def _manifest(study, args, wall_s: float) -> dict:
    import jax

    from . import __version__

    return {
        "command": "rzeppa " + " ".join(sys.argv[1:]),
        "config": study.resolved,
        "case": study.case,
        "rzeppa_jax": __version__,
        "jax": jax.__version__,
        "python": platform.python_version(),
        "devices": [str(d) for d in jax.devices()],
        "wall_time_s": wall_s,
    }


def cmd_simulate(args) -> int:
    from . import config
    from .plots import revolution_figure
    from .simulate import SimulationError, timed_simulate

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
    label = f"{study.case} joint, beta = {study.beta / DEG:g} deg"
    if study.resolved["solver"]["method"] != "dynamic":
        label += f" ({study.resolved['solver']['method']})"
    if not args.quiet:
        print(f"rzeppa: simulating {label} (first call compiles, ~1 min) ...", file=sys.stderr)
    try:
        result, compile_s, run_s = timed_simulate(
            study.params, study.errors, study.beta, study.settings
        )
    except SimulationError as e:
        return _fail(str(e), code=1)
    summary = summarize(result, study.params, compile_s, run_s)
    summary["case"] = study.case
    _write_json(out / "summary.json", summary)
    revolution_figure(result, f"Rzeppa joint: {label}", out / "revolution.png")
    _write_json(out / "run.json", _manifest(study, args, time.perf_counter() - t0))
    if not args.quiet:
        h = summary["ripple_harmonics"]
        k = int(np.argmax(h[1:])) + 1
        print(
            f"  ripple peak-to-peak {summary['ripple_peak_to_peak'] * 100:.4g} %  "
            f"(largest order {k}: {h[k] * 100:.3g} %)\n"
            f"  in-plane bearing moment inner {summary['inner_moment_inplane_mean_Nm']:.5g} N m,"
            f" outer {summary['outer_moment_inplane_mean_Nm']:.5g} N m "
            f"(T tan(beta/2) = {summary['secondary_torque_Nm']:.5g} N m)\n"
            f"  compile {compile_s:.1f} s, run {run_s:.2f} s, {summary['solver_steps']} steps\n"
            f"  wrote {out}/summary.json, revolution.png, run.json",
            file=sys.stderr,
        )
    return 0


def cmd_init_config(args) -> int:
    from . import config

    sys.stdout.write(config.template())
    return 0


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2 (argparse's convention)
        self.exit(2, f"rzeppa: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    from .errors import PAPER_CASES
    from .config import METHODS
    from .simulate import SOLVERS

    p = _Parser(prog="rzeppa", description="Rzeppa CV-joint simulator with manufacturing errors")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)
    s = sub.add_parser("simulate", help="simulate one joint; writes summary.json and a figure")
    s.add_argument("--config", help="TOML study file (see `rzeppa init-config`)")
    s.add_argument("--beta", type=float, help="articulation angle [deg] (default 15)")
    s.add_argument("--case", choices=sorted(PAPER_CASES), help="the paper's error presets")
    s.add_argument("--torque", type=float, help="resisting torque [N m] (default 50)")
    s.add_argument("--speed", type=float, help="input speed [rpm] (default 1000)")
    s.add_argument("--cage", choices=["free", "bisector"], help="cage support variant")
    s.add_argument(
        "--method", choices=METHODS,
        help="solution path: dynamic time integration (default) or the quasistatic "
        "equilibrium sweep (~50x faster, same summary keys)",
    )
    s.add_argument("--solver", choices=sorted(SOLVERS), help="dynamic integrator (default kvaerno4)")
    s.add_argument("--revolutions", type=int, help="measured revolutions (default 1)")
    s.add_argument("--settle", type=int, help="revolutions discarded first (default 1)")
    s.add_argument("--out", default="results/simulate", help="output folder")
    s.add_argument("--force", action="store_true", help="overwrite a non-empty output folder")
    s.add_argument("--quiet", action="store_true", help="no progress messages")
    s.set_defaults(func=cmd_simulate)
    c = sub.add_parser("init-config", help="print a commented TOML template")
    c.set_defaults(func=cmd_init_config)
    return p


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
