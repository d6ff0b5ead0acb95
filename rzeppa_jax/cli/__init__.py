"""Command line: ``rzeppa simulate | reproduce | montecarlo | sensitivity | allocate | report |
init-config | check``.

Engineering units at this edge; exit code 2 for bad input (one-line message, no traceback),
1 for a simulation that failed, 0 otherwise.  One module per command; this one holds the
parser (a table of options) and ``main``.
"""

from __future__ import annotations

import argparse
import os
import sys
import warnings

from .. import _x64  # noqa: F401
from ._common import MAX_ORDER as MAX_ORDER
from ._common import UsageError as UsageError
from .allocate import allocation_markdown as allocation_markdown
from .allocate import cmd_allocate
from .check import cmd_check
from .montecarlo import cmd_montecarlo
from .report import cmd_report
from .sensitivity import cmd_sensitivity
from .sensitivity import sensitivity_tables as sensitivity_tables
from .simulate import cmd_init_config, cmd_reproduce, cmd_simulate
from .simulate import summarize as summarize


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2 (argparse's convention)
        self.exit(2, f"rzeppa: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    from ..allocate import ALLOC_METRICS, COST_KINDS
    from ..config import METHODS
    from ..errors import PAPER_CASES
    from ..montecarlo import METRICS as MC_METRICS
    from ..sensitivity import METRIC_KINDS
    from ..simulate import INTEGRATORS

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
    s.add_argument("--solver", choices=INTEGRATORS,
                   help="dynamic integrator (default auto: explicit Tsit5, or implicit Kvaerno4 "
                   "where a stiff mode that does not oscillate limits it)")
    s.add_argument("--revolutions", type=int, help="measured revolutions (default 1)")
    s.add_argument("--settle", type=int, help="revolutions discarded first (default 1)")
    s.add_argument("--out", default="results/simulate", help="output folder")
    s.add_argument("--force", action="store_true", help="overwrite a non-empty output folder")
    s.add_argument("--quiet", action="store_true", help="no progress messages")
    s.set_defaults(func=cmd_simulate)
    r = sub.add_parser(
        "reproduce", help="the paper's whole study: figures, order spectra, results.md"
    )
    r.add_argument("--out", default="results/reproduce", help="output folder")
    r.add_argument(
        "--quick", action="store_true",
        help="the same study on the quasi-static path (~2 min with compile; a smoke test)",
    )
    r.add_argument("--config", help="TOML study file: its [joint] (not the angle) and [solver] "
                   "apply; the errors are the paper's")
    r.add_argument("--method", choices=METHODS, help="solution path (default dynamic)")
    r.add_argument("--solver", choices=INTEGRATORS,
                   help="dynamic integrator (default auto: explicit Tsit5, or implicit Kvaerno4 "
                   "where a stiff mode that does not oscillate limits it)")
    r.add_argument("--force", action="store_true", help="overwrite a non-empty output folder")
    r.add_argument("--quiet", action="store_true", help="no progress messages")
    r.set_defaults(func=cmd_reproduce)
    m = sub.add_parser("montecarlo", help="random errors within tolerances: distribution, "
                       "percentiles, contributions")
    m.add_argument("--config", help="TOML study file; [tolerances] gives the half-widths")
    m.add_argument("--n", type=int, default=1000, help="number of samples (default 1000)")
    m.add_argument("--beta", type=float, help="articulation angle [deg] (default 15)")
    m.add_argument("--target", type=float, help="target irregularity [%%] for the fraction above")
    m.add_argument("--metric", default="peak_to_peak", choices=MC_METRICS,
                   help="irregularity metric (default p-p)")
    m.add_argument("--seed", type=int, default=0, help="PRNG seed (default 0)")
    m.add_argument("--chunk-size", type=int, default=16,
                   help="samples per chunk, each process (default 16: the fastest measured, "
                        "docs/guides/montecarlo.md)")
    m.add_argument("--method", choices=METHODS, help="solution path (default quasistatic)")
    m.add_argument("--linear-check", action="store_true",
                   help="also the first-order (gradient) estimate of the contributions")
    m.add_argument("--out", default="results/montecarlo", help="output folder")
    m.add_argument("--resume", action="store_true", help="continue an interrupted run in --out")
    m.add_argument("--force", action="store_true", help="overwrite a non-empty output folder")
    m.add_argument("--quiet", action="store_true", help="no progress messages")
    m.set_defaults(func=cmd_montecarlo)
    g = sub.add_parser("sensitivity", help="gradient of the irregularity w.r.t. every error")
    g.add_argument("--config", help="TOML study file ([errors] = the perturbed state)")
    g.add_argument("--beta", type=float, help="articulation angle [deg] (default 15)")
    g.add_argument("--case", choices=sorted(PAPER_CASES),
                   help="perturbed state preset (default: the paper's flatness error)")
    g.add_argument("--metric", default="rms", choices=METRIC_KINDS,
                   help="metric at the perturbed state (default rms)")
    g.add_argument("--order", type=int, default=1, help="rotation order for --metric order")
    g.add_argument("--out", default="results/sensitivity", help="output folder")
    g.add_argument("--force", action="store_true", help="overwrite a non-empty output folder")
    g.add_argument("--quiet", action="store_true", help="no progress messages")
    g.set_defaults(func=cmd_sensitivity)
    a = sub.add_parser("allocate", help="the cheapest tolerances that meet a target "
                       "irregularity (verified on a fresh sample)")
    a.add_argument("--target", type=float, help="target irregularity [%%] (default 0.1)")
    a.add_argument("--percentile", type=float, help="percentile that must meet it (default 99)")
    a.add_argument("--beta", help="articulation angles [deg], comma separated (default 5,10,15)")
    a.add_argument("--config", help="TOML study file; [allocation] holds bounds and costs")
    a.add_argument("--fields", help="tolerances to allocate, comma separated (default all five)")
    a.add_argument("--per-groove", action="store_true",
                   help="one tolerance per window / groove instead of one per type")
    a.add_argument("--cost", choices=COST_KINDS, help="cost model")
    a.add_argument("--metric", choices=ALLOC_METRICS,
                   help="irregularity metric (default peak_to_peak)")
    a.add_argument("--samples", type=int, help="optimisation samples per angle (default 64)")
    a.add_argument("--confidence", type=float,
                   help="bound the percentile from above with this confidence, e.g. 0.9")
    a.add_argument("--verify-samples", type=int,
                   help="fresh joints per angle in each round of the check (default 10000)")
    a.add_argument("--max-corrections", type=int,
                   help="rounds of the correction loop after the first check (default 3)")
    a.add_argument("--seed", type=int, help="PRNG seed of the optimisation samples (default 0)")
    a.add_argument("--optimiser", choices=["adam", "lbfgs"], help="optax method (default adam)")
    a.add_argument("--max-iter", type=int, help="iteration limit (default 60)")
    a.add_argument("--out", default="results/allocate", help="output folder")
    a.add_argument("--force", action="store_true", help="overwrite a non-empty output folder")
    a.add_argument("--quiet", action="store_true", help="no progress messages")
    a.add_argument("--resume", action="store_true",
                   help="continue a killed run in --out from its stored model evaluations")
    a.set_defaults(func=cmd_allocate)
    for population_parser in (m, a):
        cl = population_parser.add_argument_group(
            "several processes (jax.distributed; docs/guides/montecarlo.md)")
        cl.add_argument("--coordinator", metavar="HOST:PORT",
                        help="process 0's address, the same for every process "
                        "(or $RZEPPA_COORDINATOR; under Slurm's srun: found by JAX)")
        cl.add_argument("--num-processes", type=int, metavar="N",
                        help="how many processes run this command (or $RZEPPA_NUM_PROCESSES)")
        cl.add_argument("--process-id", type=int, metavar="I",
                        help="this process, 0 to N-1; 0 writes the files (or $RZEPPA_PROCESS_ID)")
    for study_parser in (s, r, m, g, a):
        study_parser.add_argument(
            "--no-report", action="store_true",
            help="skip report.html (the one-file HTML report; `rzeppa report` writes it later)")
    h = sub.add_parser("report", help="write report.html, one self-contained HTML file, for a "
                       "results folder")
    h.add_argument("results_dir", metavar="RESULTS_DIR",
                   help="a folder a study command wrote (simulate, reproduce, sensitivity, "
                   "montecarlo, allocate)")
    h.add_argument("--out", help="where to write it (default RESULTS_DIR/report.html)")
    h.set_defaults(func=cmd_report)
    c = sub.add_parser("init-config", help="print a commented TOML template")
    c.set_defaults(func=cmd_init_config)
    k = sub.add_parser("check", help="validate a TOML study file without running it; prints "
                       "the resolved study (defaults filled in) as JSON")
    k.add_argument("config", metavar="FILE", help="TOML study file")
    k.add_argument("--quiet", action="store_true", help="no 'valid' line on stderr")
    k.set_defaults(func=cmd_check)
    return p


def _one_line(message, category, filename, lineno, file=None, line=None):
    """A warning raised while a command runs (a joint solved again on the fallback, a
    compilation cache it cannot use) as one line on stderr, as the command's own messages,
    not Python's file-and-line display."""
    print(f"rzeppa: warning: {message}", file=sys.stderr if file is None else file)


def main(argv=None) -> int:
    from .._cache import enable_compile_cache, use_storable_checks
    from .._xla import use_measured_cpu_flags

    # before the first computation: XLA reads its flags when the backend starts (faster
    # compiles and runs here, measured: rzeppa_jax/_xla.py)
    use_measured_cpu_flags()
    args = build_parser().parse_args(argv)
    args.argv = None if argv is None else list(argv)
    # compiled programs kept on disk: a second run of a command loads them in seconds
    # ($RZEPPA_CACHE_DIR, default ~/.cache/rzeppa_jax/xla; "off" to disable)
    enable_compile_cache()
    # and every program storable there: equinox's run-time checks as NaN poisoning, not host
    # callbacks (a second run of any command loads its programs instead of compiling them)
    use_storable_checks()
    try:
        with warnings.catch_warnings():  # restores the interpreter's own display afterwards
            warnings.showwarning = _one_line
            return args.func(args)
    except BrokenPipeError:
        # the reader went away (`rzeppa check study.toml | head`): nothing to report; point
        # stdout at /dev/null so that the interpreter's final flush does not raise again
        try:
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, sys.stdout.fileno())
        except (OSError, ValueError, AttributeError):  # not a file (tests capture stdout)
            pass
        return 1


if __name__ == "__main__":
    sys.exit(main())
