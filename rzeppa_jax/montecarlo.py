"""Monte Carlo tolerance analysis: random errors within tolerances, vmapped and sharded.

Sampling is reparameterised, ``errors = half_width * xi``, with ``xi`` drawn from a standard
distribution by a key folded from the run's key and the sample's global index.  A sample's
errors therefore depend only on (key, index): the same seed gives the same numbers whatever
the chunk size, the device count or where an interrupted run resumed, and gradients with
respect to the half-widths go through ``sample`` (the allocation issue uses that).

Each chunk of sample indices is laid out over a one-axis device mesh ("batch") and the
vmapped evaluation is jit-compiled with that sharding, so XLA partitions the batch over the
devices.  (``shard_map``, where every device would run its own loops without waiting for the
others' slowest sample, fails inside lineax's linear solves, lineax issue #185; with jit
partitioning the devices agree on each Newton iteration count, which costs little because a
chunk's samples take similar iteration counts.)  On several hosts the same code
runs after ``jax.distributed.initialize()``: each process solves its own contiguous block
of every chunk on its own devices (``distributed.local_share``), the per-sample metrics are
gathered with ``process_allgather``, and only process 0 writes files.
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from . import _io, _stored, distributed, metrics
from .distributed import chunk_threads
from . import progress as _progress
from .errors import FIELDS, N_BALLS, Errors, errors_from_flat, errors_to_flat
from .kinematics import make_model
from .mc_statistics import bootstrap_percentiles, statistics, wilson_interval
from .params import DEG, MM, JointParams

DISTRIBUTIONS = ("uniform", "normal")
MAX_ORDER = 12
# engineering name of each error field -> (Errors field, SI per unit, unit)
SPEC_KEYS = {
    "cage_flatness_mm": ("cage_flatness", MM, "mm"),
    "inner_groove_radius_mm": ("inner_groove_radius", MM, "mm"),
    "outer_groove_radius_mm": ("outer_groove_radius", MM, "mm"),
    "inner_groove_inclination_deg": ("inner_groove_inclination", DEG, "deg"),
    "outer_groove_inclination_deg": ("outer_groove_inclination", DEG, "deg"),
}
FIELD_KEY = {field: key for key, (field, _, _) in SPEC_KEYS.items()}
METRICS = ("peak_to_peak", "rms", "max_abs", "order_1", "order_2")


class ToleranceSpec(eqx.Module):
    """Tolerance half-widths t (SI, one per window / groove, an ``Errors`` pytree of
    differentiable leaves) and the distribution of each error type (static).

    "uniform": error uniform in [-t, t]; "normal": normal with t = 3 sigma.  A field whose
    half-widths are all zero is inactive (its errors are exactly zero).
    """

    half_width: Errors
    distribution: tuple[str, ...] = eqx.field(static=True)

    def __init__(self, half_width: Errors, distribution="uniform"):
        if isinstance(distribution, str):
            distribution = (distribution,) * len(FIELDS)
        distribution = tuple(distribution)
        if len(distribution) != len(FIELDS):
            raise ValueError(
                f"ToleranceSpec needs one distribution per error type ({len(FIELDS)}), got "
                f"{len(distribution)}"
            )
        for f, d in zip(FIELDS, distribution):
            if d not in DISTRIBUTIONS:
                raise ValueError(
                    f"ToleranceSpec distribution of {f} = {d!r}; allowed: {', '.join(DISTRIBUTIONS)}"
                )
        for f in FIELDS:
            v = getattr(half_width, f)
            if not isinstance(v, jax.core.Tracer) and np.any(np.asarray(v) < 0):
                raise ValueError(
                    f"tolerance half-width of {FIELD_KEY[f]} must be >= 0, got "
                    f"{(np.asarray(v) / SPEC_KEYS[FIELD_KEY[f]][1]).tolist()}"
                )
        self.half_width = half_width
        self.distribution = distribution

    @classmethod
    def from_engineering(cls, distribution="uniform", **half_widths) -> "ToleranceSpec":
        """Half-widths in mm / deg by engineering name (``cage_flatness_mm=0.2``; a number
        applies to all six windows / grooves, a list gives one each); others are zero."""
        values = {}
        for key, v in half_widths.items():
            if key not in SPEC_KEYS:
                import difflib

                m = difflib.get_close_matches(key, SPEC_KEYS, n=1)
                hint = f"; did you mean '{m[0]}'?" if m else f"; allowed: {', '.join(SPEC_KEYS)}"
                raise ValueError(f"unknown tolerance {key!r}{hint}")
            field, fac, unit = SPEC_KEYS[key]
            arr = np.broadcast_to(np.asarray(v, dtype=float), (N_BALLS,)) if np.ndim(v) == 0 \
                else np.asarray(v, dtype=float)
            if arr.shape != (N_BALLS,):
                raise ValueError(f"tolerance {key} needs 1 or {N_BALLS} values, got {arr.shape}")
            if not np.all(np.isfinite(arr)) or np.any(arr < 0):
                raise ValueError(
                    f"tolerance {key} = {arr.tolist()} {unit}: half-widths must be finite and >= 0"
                )
            values[field] = arr * fac
        return cls(Errors(**values), distribution)

    @classmethod
    def paper(cls) -> "ToleranceSpec":
        """The paper's error sizes as tolerances on every window and inner groove,
        independently: flatness +-0.2 mm, inner groove radius +-0.3 mm, inclination +-0.5 deg."""
        return cls.from_engineering(
            cage_flatness_mm=0.2, inner_groove_radius_mm=0.3, inner_groove_inclination_deg=0.5
        )

    @property
    def active(self) -> tuple[str, ...]:
        return tuple(f for f in FIELDS if np.any(np.asarray(getattr(self.half_width, f)) > 0))

    def standard_sample(self, key) -> Errors:
        """xi: uniform in [-1, 1] or normal with sigma 1/3, for each of the 30 entries."""
        keys = jax.random.split(key, len(FIELDS))
        xi = {}
        for f, d, k in zip(FIELDS, self.distribution, keys):
            if d == "uniform":
                xi[f] = jax.random.uniform(k, (N_BALLS,), jnp.float64, -1.0, 1.0)
            else:
                xi[f] = jax.random.normal(k, (N_BALLS,), jnp.float64) / 3.0
        return Errors(**xi)

    def variance_factor(self) -> Errors:
        """E[xi^2] of each entry: 1/3 (uniform on [-1, 1]) or 1/9 (normal, t = 3 sigma)."""
        return Errors(**{f: jnp.full(N_BALLS, 1 / 3 if d == "uniform" else 1 / 9)
                         for f, d in zip(FIELDS, self.distribution)})

    def scale(self, xi: Errors) -> Errors:
        return jax.tree.map(lambda t, x: t * x, self.half_width, xi)

    def sample(self, key, index) -> Errors:
        """The errors of sample ``index`` of the run keyed ``key`` (differentiable in t)."""
        return self.scale(self.standard_sample(jax.random.fold_in(key, index)))

    def to_engineering(self) -> dict:
        out = {}
        for key, (field, fac, _) in SPEC_KEYS.items():
            out[key] = (np.asarray(getattr(self.half_width, field)) / fac).tolist()
        out["distribution"] = dict(zip((FIELD_KEY[f] for f in FIELDS), self.distribution))
        return out


# ----------------------------------------------------------------------------- evaluation
def signal_metrics(r, samples_per_revolution: int) -> dict:
    """Per-sample irregularity metrics (dimensionless; % only at the edges): the named ones of
    ``METRICS`` (``metrics.NAMED``) and the order amplitudes 0..12."""
    out = {k: metrics.NAMED[k](r, samples_per_revolution) for k in METRICS}
    out["orders"] = jnp.abs(metrics.order_components(r, samples_per_revolution, MAX_ORDER))
    return out


@eqx.filter_jit
def _evaluate_batch(params, spec: ToleranceSpec, beta, settings, key_data, idx):
    """Per-sample metrics and standard samples of the global sample indices ``idx``, the
    joints solved together (the path's ``irregularity_batch``; compiled once per chunk
    shape, settings and device layout)."""
    key = jax.random.wrap_key_data(key_data)
    xi = jax.vmap(lambda i: spec.standard_sample(jax.random.fold_in(key, i)))(idx)
    models = jax.vmap(lambda x: make_model(params, spec.scale(x), beta))(xi)
    r, ok, hi, lo = settings.extremes_batch(models)
    out = jax.vmap(lambda rr: signal_metrics(rr, settings.samples_per_revolution))(r)
    out["peak_to_peak"], out["max_abs"] = hi - lo, jnp.maximum(hi, -lo)  # between samples too
    out["ok"] = ok & jnp.all(jnp.isfinite(r), axis=-1)
    out["xi"] = jax.vmap(errors_to_flat)(xi)
    return out


def make_evaluator(spec: ToleranceSpec, params: JointParams, beta, settings, devices=None):
    """(key, global sample indices of one chunk) -> per-sample metrics and the standard
    samples xi (host arrays), the chunk partitioned over ``devices`` (default: all)."""
    devices = jax.devices() if devices is None else list(devices)
    local, rank, n_proc = distributed.local_share(devices)  # this process's block, its devices
    mesh = Mesh(np.asarray(local), ("batch",))
    sharding = NamedSharding(mesh, PartitionSpec("batch"))
    replicated = NamedSharding(mesh, PartitionSpec())
    as_array = lambda x: jnp.asarray(x, dtype=jnp.float64)  # noqa: E731
    consts = jax.device_put(jax.tree.map(as_array, (params, spec, beta, settings)), replicated)

    def evaluate(key, indices: np.ndarray) -> dict:
        indices = np.asarray(indices, dtype=np.int64)
        if indices.size % len(devices):
            raise ValueError(f"a chunk of {indices.size} samples does not split over "
                             f"{len(devices)} devices")
        idx = jax.device_put(distributed.block(indices, rank, n_proc), sharding)
        kd = jax.device_put(jax.random.key_data(key), replicated)
        out = _stored.call(_evaluate_batch, *consts, kd, idx)  # a stored trace if on
        return {k: _to_host(v) for k, v in out.items()}

    evaluate.n_devices = len(devices)
    return evaluate


def _to_host(x):
    if jax.process_count() > 1:
        from jax.experimental import multihost_utils

        x = multihost_utils.process_allgather(x, tiled=True)
    return np.asarray(x)


# ----------------------------------------------------------------------------- statistics
def contributions(xi: np.ndarray, y: np.ndarray, spec: ToleranceSpec) -> dict:
    """Share of each tolerance in the mean of y (a mean-square irregularity), by regression
    of y on the squared standard samples xi_i^2 of the active entries.

    For independent zero-mean errors and a response r linear in them, E[ms(r)] =
    sum_i sigma_i^2 <g_i^2>: each entry adds its own term and the cross terms average out, so
    the regression coefficient of xi_i^2 times E[xi_i^2] is entry i's part of E[y].  What the
    entries leave out (the intercept) is the nonlinear remainder, reported as "other".
    """
    var = np.concatenate([np.asarray(getattr(spec.variance_factor(), f)) for f in FIELDS])
    cols = [j for j, f in enumerate(np.repeat(FIELDS, N_BALLS)) if f in spec.active]
    X = np.column_stack([np.ones(len(y))] + [xi[:, j] ** 2 for j in cols])
    coef, *_ = np.linalg.lstsq(X, y, rcond=None)
    total = float(np.mean(y))
    share = {}
    for f in spec.active:
        js = [i for i, j in enumerate(cols) if FIELDS[j // N_BALLS] == f]
        share[FIELD_KEY[f]] = float(sum(coef[1 + i] * var[cols[i]] for i in js) / total)
    share["other"] = float(coef[0] / total)
    pred = X @ coef
    r2 = 1 - np.sum((y - pred) ** 2) / np.sum((y - np.mean(y)) ** 2)
    return {"share_of_mean": share, "r2": float(r2)}


def linear_contributions(spec: ToleranceSpec, params, beta, settings=None) -> dict:
    """The same shares from the first-order response at zero error: the Jacobian G of the
    irregularity trace with respect to the 30 errors (implicit differentiation of the
    quasi-static path, exact where every ball stays loaded), E[ms] = sum_i t_i^2 E[xi_i^2]
    <G_i^2>.  The cross-check of ``contributions`` for small tolerances."""
    from .quasistatic import QuasiStaticSettings, irregularity

    settings = QuasiStaticSettings() if settings is None else settings
    flat0 = jnp.zeros(len(FIELDS) * N_BALLS)

    def trace(flat):
        return irregularity(params, errors_from_flat(flat), beta, settings)[0][:-1]

    g = np.asarray(jax.jit(jax.jacfwd(trace))(flat0))  # (n_theta, 30)
    t = np.concatenate([np.asarray(getattr(spec.half_width, f)) for f in FIELDS])
    var = np.concatenate([np.asarray(getattr(spec.variance_factor(), f)) for f in FIELDS])
    term = t**2 * var * np.mean(g**2, axis=0)
    total = float(np.sum(term))
    share = {FIELD_KEY[f]: float(np.sum(term[i * N_BALLS:(i + 1) * N_BALLS]) / total)
             for i, f in enumerate(FIELDS) if f in spec.active}
    return {"share_of_mean": share, "mean_square": total}


# ----------------------------------------------------------------------------- the run
@dataclasses.dataclass
class MonteCarloResult:
    """Per-sample metrics (dimensionless) and standard samples xi (n, 30), plus summary."""

    samples: dict
    ok: np.ndarray
    xi: np.ndarray
    summary: dict


def model_hash(params, settings) -> str:
    """A short digest of the joint and solver settings (every leaf and the tree structure):
    what a resumed run must share with the run it continues."""
    leaves = jax.tree.leaves((params, settings))
    h = hashlib.sha256()
    for x in leaves:
        h.update(np.asarray(x, dtype=float).tobytes())
    h.update(repr((type(settings).__name__, jax.tree.structure((params, settings)))).encode())
    return h.hexdigest()[:16]


def _manifest(spec, n, seed, beta, chunk_size, params, settings) -> dict:
    return {
        "spec": spec.to_engineering(),
        "n": int(n),
        "seed": int(seed),
        "beta_deg": float(beta) / DEG,
        "chunk_size": int(chunk_size),
        "model_hash": model_hash(params, settings),
    }


def _write_npz(path: Path, **arrays):
    _io.savez(path, **arrays)  # atomic: a killed run never leaves a half-written chunk


def _claimed(out_dir, manifest, resume) -> Path | None:
    """The run's chunk folder (None without ``out_dir``), claimed for this run by process 0
    (the only one that writes; a resumed run's manifest must match)."""
    if out_dir is None:
        return None
    chunk_dir = Path(out_dir) / "chunks"
    if distributed.is_writer():
        _io.claim(chunk_dir, manifest, resume, "chunks of an earlier run", "run")
    return chunk_dir


def _check_request(spec, n, chunk_size, metric) -> None:
    if not isinstance(n, (int, np.integer)) or isinstance(n, bool) or n < 1:
        raise ValueError(f"number of samples n = {n!r}; allowed: an integer >= 1")
    if not isinstance(chunk_size, (int, np.integer)) or chunk_size < 1:
        raise ValueError(f"chunk_size = {chunk_size!r}; allowed: an integer >= 1")
    if metric not in METRICS:
        raise ValueError(f"metric = {metric!r}; allowed: {', '.join(METRICS)}")
    if not spec.active:
        raise ValueError("the tolerance specification has no active tolerance (all zero)")


def _run_chunks(spec, params, beta, settings, devices, key, chunk, n_chunks, chunk_dir,
                max_chunks, progress) -> list[dict]:
    """Every chunk's per-sample outputs: read where stored, else evaluated (and stored)."""
    evaluate = None
    fallbacks = {}  # the fallback path's evaluator, compiled only if a sample needs it
    parts, new = [], 0
    # a bar with the time left, in a terminal only (quiet in logs); the first new chunk's
    # time is mostly compilation, which tqdm's smoothed rate soon forgets
    # which chunks are stored: process 0's listing on every process (several processes
    # must agree on which chunks they evaluate together; one writes them)
    writer = distributed.is_writer()
    have = np.zeros(n_chunks, bool)
    if chunk_dir is not None and writer:
        have = np.array([(chunk_dir / f"chunk_{c:05d}.npz").exists() for c in range(n_chunks)])
    stored = set(np.flatnonzero(distributed.broadcast(have)).tolist())
    bar = _progress.bar(n_chunks, "  Monte Carlo", "chunk", progress and writer,
                        initial=len(stored), smoothing=0.1)
    threads = chunk_threads(params, settings, devices)
    pending = []  # new chunks (position in parts, path, indices), evaluated `threads` at once

    def flush():
        run = lambda p: evaluate(key, p[2])  # noqa: E731
        outs = distributed.side_by_side(run, pending, threads)
        # the fallback (the per-joint engine, which calls LAPACK) and the writes one at a time
        for (pos, path, idx), out in zip(pending, outs):
            out["index"] = idx
            out = _retry_failed(out, key, settings, fallbacks,
                                lambda st: make_evaluator(spec, params, beta, st, devices))
            if path is not None and writer:
                _write_npz(path, **out)
            parts[pos] = out
            bar.update(1)
        pending.clear()

    for c in range(n_chunks):
        path = None if chunk_dir is None else chunk_dir / f"chunk_{c:05d}.npz"
        if c in stored:  # every process reads it (a shared folder on several hosts)
            with np.load(path) as z:
                parts.append({k: z[k] for k in z.files})
            continue
        if max_chunks is not None and new >= max_chunks:
            break
        if evaluate is None:
            evaluate = make_evaluator(spec, params, beta, settings, devices)
        parts.append(None)
        pending.append((len(parts) - 1, path, np.arange(c * chunk, (c + 1) * chunk)))
        new += 1
        if len(pending) == threads:
            flush()
    flush()
    bar.close()
    return parts


# samples per device in one call of the fallback (a chunk rarely has more failures: 2 of 160
# inclination joints and 1 of 160 flatness joints reach it, docs/performance.md)
RETRY_BATCH = 2


def _retry_failed(out: dict, key, settings, cache: dict, make) -> dict:
    """Re-solve the samples of a chunk that failed with the path's ``fallback()`` (slower,
    more robust), in place; ``out["retried"]`` marks them.  A sample the fallback cannot
    solve either stays failed (and counts above every target in the statistics)."""
    out["retried"] = np.zeros(out["ok"].shape, bool)
    bad = np.nonzero(~out["ok"].astype(bool))[0]
    fb = settings.fallback()
    if bad.size == 0 or fb is None:
        return out
    out = {k: np.array(v) for k, v in out.items()}  # host views of device arrays are read-only
    if "evaluate" not in cache:
        cache["evaluate"] = make(fb)
    ev = cache["evaluate"]
    # in batches of one fixed size (the last padded with copies of its first sample), so
    # that one compiled fallback program serves every chunk: the shape is part of the
    # program, and chunks fail in different numbers (a compile of minutes for each count)
    size = RETRY_BATCH * ev.n_devices
    for i in range(0, bad.size, size):
        part = bad[i:i + size]
        sel = np.concatenate([part, np.repeat(part[:1], size - part.size)])
        again = ev(key, out["index"][sel])
        for k, v in again.items():
            out[k][part] = v[: part.size]
    out["retried"][bad] = True
    return out


def monte_carlo(
    spec: ToleranceSpec,
    n: int,
    seed: int = 0,
    beta: float = 15.0 * DEG,
    params: JointParams | None = None,
    settings=None,
    chunk_size: int = 16,
    target: float | None = None,
    metric: str = "peak_to_peak",
    out_dir: str | Path | None = None,
    resume: bool = False,
    max_chunks: int | None = None,
    devices=None,
    progress: bool = False,
) -> MonteCarloResult:
    """Draw ``n`` error sets within ``spec`` and evaluate their irregularity.

    Args:
        spec: tolerances.  seed: the run's PRNG seed (sample i uses fold_in(key(seed), i)).
        beta: articulation angle [rad].  settings: ``QuasiStaticSettings`` (default, fast) or
            ``SolverSettings`` (time integration).
        chunk_size: samples per evaluation in each process (rounded up to a multiple of its
            device count); memory grows linearly with it.
        target: irregularity threshold (dimensionless, for ``metric``) for the fraction above.
        out_dir: if given, each chunk is saved there as it completes (atomically), with a
            manifest; ``resume=True`` reuses the chunks already there (the manifest must match).
        max_chunks: stop after this many new chunks (for tests of resuming).
    A sample that fails (equilibrium or integration not converged) is re-solved with the
    path's ``fallback()``; one that still fails is kept, flagged in ``ok``, and counted in the
    percentiles and the fraction above target as above every value (+inf: never dropped,
    which could make a tail percentile optimistic); mean and std are over the converged
    samples.  ``summary`` reports both counts (``n_retried``, ``n_failed``).
    """
    from .quasistatic import QuasiStaticSettings
    from .simulate import check_beta

    _check_request(spec, n, chunk_size, metric)
    params = JointParams() if params is None else params
    settings = QuasiStaticSettings() if settings is None else settings
    check_beta(beta, params)
    # the dynamic path's solver="auto" chosen once, from the nominal joint
    settings = settings.resolved(params, Errors.zeros(), jnp.asarray(beta, jnp.float64))
    devices = jax.devices() if devices is None else list(devices)
    chunk = distributed.process_chunk(chunk_size, devices)  # chunk_size a process
    n_chunks = int(math.ceil(n / chunk))
    key = jax.random.key(seed)
    manifest = _manifest(spec, n, seed, beta, chunk, params, settings)

    chunk_dir = _claimed(out_dir, manifest, resume)
    parts = _run_chunks(spec, params, beta, settings, devices, key, chunk, n_chunks,
                        chunk_dir, max_chunks, progress)
    if not parts:
        raise RuntimeError("no chunk was evaluated")
    cat = {k: np.concatenate([p[k] for p in parts])[:n] for k in parts[0]}
    done = int(cat["index"].size)
    ok = cat.pop("ok").astype(bool)
    retried = cat.pop("retried", np.zeros_like(ok)).astype(bool)
    xi = cat.pop("xi")
    cat.pop("index")
    y = np.where(ok, cat[metric], np.inf)
    summary = {
        "manifest": manifest,
        "metric": metric,
        "n_requested": int(n),
        "n_done": done,
        "complete": done == n,
        "n_failed": int(np.sum(~ok)),
        "n_retried": int(np.sum(retried)),
        "devices": len(devices),
        "processes": jax.process_count(),
        "chunk_size": chunk,
        "statistics": statistics(y, target, seed=seed) if np.any(ok) else None,
        "contributions": contributions(xi[ok], cat["rms"][ok] ** 2, spec)
        if np.sum(ok) > 4 * len(spec.active) * N_BALLS else None,
    }
    return MonteCarloResult(samples=cat, ok=ok, xi=xi, summary=summary)


__all__ = [
    "ToleranceSpec",
    "MonteCarloResult",
    "monte_carlo",
    "make_evaluator",
    "statistics",
    "contributions",
    "linear_contributions",
    "wilson_interval",
    "bootstrap_percentiles",
]
