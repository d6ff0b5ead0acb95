"""What every command shares: errors, the output folder, atomic writes, run.json."""

from __future__ import annotations

import dataclasses
import platform
import sys
from pathlib import Path

from .. import _io, _x64  # noqa: F401

MAX_ORDER = 12
_write_text = _io.write_text  # atomic: a killed run never leaves a half-written file
_write_json = _io.write_json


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


def _plain(v):
    """A settings value for JSON: None, bools, ints and strings as they are, numbers (also
    0-d arrays) as floats, anything else (a solver object) by its repr."""
    if v is None or isinstance(v, (bool, int, str)):
        return v
    try:
        return float(v)
    except (TypeError, ValueError):
        return repr(v)


def settings_record(settings) -> dict:
    """Every field of a solution path's settings, JSON-ready (run.json, results.json)."""
    return {f.name: _plain(getattr(settings, f.name)) for f in dataclasses.fields(settings)}


def _manifest(study, args, wall_s: float) -> dict:
    import jax

    from .. import __version__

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


def _config_sets_method(path) -> bool:
    if path is None:
        return False
    import tomllib

    try:
        return "method" in tomllib.loads(Path(path).read_text()).get("solver", {})
    except (OSError, tomllib.TOMLDecodeError):
        return False  # config.load reports it


def write_report(out: Path, args) -> str:
    """report.html beside the study's files, unless --no-report; returns the file name for the
    "wrote ..." line ("" if skipped).  A failure to render is reported, not fatal: the
    study's own files are already written."""
    if getattr(args, "no_report", False):
        return ""
    from ..htmlreport import ReportError
    from ..htmlreport import write_report as _write

    try:
        _write(out)
    except (ReportError, OSError) as e:
        print(f"rzeppa: warning: report.html not written: {e}", file=sys.stderr)
        return ""
    return ", report.html"


def join_processes(args):
    """The ``distributed.Cluster`` of this command (flags, environment, Slurm, or one
    process), joined before anything starts JAX's backend; (cluster, None), or (None, exit
    code) after printing why not (2: bad flags, 1: the processes did not all join)."""
    from .. import distributed

    try:
        cluster = distributed.resolve(args.coordinator, args.num_processes, args.process_id)
    except distributed.DistributedError as e:
        return None, _fail(str(e))
    try:
        distributed.initialize(cluster)
    except distributed.DistributedError as e:
        return None, _fail(str(e), 1)
    return cluster, None


def abandon_if_peer_lost(error, cluster, where: Path, noun: str) -> None:
    """End this process with exit 1 and one message if ``error`` is a collective that failed
    because another process went away (what is kept in ``where``, and ``--resume``)."""
    from .. import distributed

    if distributed.peer_lost(error):
        first = str(error).strip().splitlines()[0][:200]
        distributed.abandon(
            f"{cluster.describe()}: another process stopped, so this one cannot go on "
            f"({first}). The {noun} finished so far are in {where}: start every process "
            "again with the same command and --resume to complete the run.")
