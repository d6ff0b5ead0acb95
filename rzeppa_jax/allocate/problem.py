"""The allocation problem and its model evaluations: the decision variables, the per-sample
metric and its gradient (the implicit-function gradient at the roots of the quasi-static
sweep, no solver in the reverse pass), the evaluation
store that makes a run resumable, and the percentile constraint."""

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

from .. import _io, _stored, distributed, metrics
from ..errors import FIELDS, N_BALLS, Errors, errors_from_flat, errors_to_flat
from ..kinematics import make_model
from ..quasistatic import QuasiStaticSettings
from ..montecarlo import FIELD_KEY, SPEC_KEYS, ToleranceSpec, _to_host, model_hash
from ..units import DEG
from .costs import ISO_2768, MODEL_UPPER, PROCESS_LIMIT, default_costs
from .percentiles import quantile_weights, samples_needed

ALLOC_METRICS = ("peak_to_peak", "rms", "order_1", "order_2")


class Variables(eqx.Module):
    """Map from the decision vector u = log t (SI) to the 30 tolerance half-widths.

    fields: the allocated error types (the others are zero: made exactly); per_groove: one
    variable per window / groove (6 a type) instead of one per type.
    """

    fields: tuple[str, ...] = eqx.field(static=True)
    per_groove: bool = eqx.field(static=True)

    @property
    def n(self) -> int:
        return len(self.fields) * (N_BALLS if self.per_groove else 1)

    def names(self) -> list[str]:
        if not self.per_groove:
            return [FIELD_KEY[f] for f in self.fields]
        return [f"{FIELD_KEY[f]}[{j}]" for f in self.fields for j in range(N_BALLS)]

    def field_of(self) -> list[str]:
        return [f for f in self.fields for _ in range(N_BALLS if self.per_groove else 1)]

    def unit_factor(self) -> np.ndarray:
        """SI per engineering unit of each variable (mm or deg)."""
        return np.array([SPEC_KEYS[FIELD_KEY[f]][1] for f in self.field_of()])

    def expand(self) -> np.ndarray:
        """(30, n) 0/1 matrix: flat half-widths t_flat = E @ t_vars."""
        e = np.zeros((len(FIELDS) * N_BALLS, self.n))
        col = 0
        for f in self.fields:
            i = FIELDS.index(f)
            for j in range(N_BALLS):
                e[i * N_BALLS + j, col + (j if self.per_groove else 0)] = 1.0
            col += N_BALLS if self.per_groove else 1
        return e

    def spec(self, t_vars_si, distribution="uniform") -> ToleranceSpec:
        flat = self.expand() @ np.asarray(t_vars_si, float)
        return ToleranceSpec(errors_from_flat(flat), distribution)


def metric_vector(r, samples_per_revolution: int):
    """Every allocation metric of the irregularity r, in ``ALLOC_METRICS`` order:
    [peak-to-peak, RMS, |c_1|, |c_2|] (dimensionless; ``metrics.NAMED``, zero-safe: a row of
    weight 0 must not turn the gradient into 0 * inf = NaN where it vanishes)."""
    return metrics.metric_vector(r, samples_per_revolution, ALLOC_METRICS)


def metric_weights(metric: str) -> np.ndarray:
    """One-hot selection of ``metric`` (one of ``ALLOC_METRICS``) in ``metric_vector``."""
    return np.eye(len(ALLOC_METRICS))[ALLOC_METRICS.index(metric)]


def sample_metric(params, flat_errors, beta, settings, weights):
    """One sample's irregularity metric ``weights . metric_vector`` (dimensionless) on the
    solution path ``settings`` (its lean ``irregularity``), and ok."""
    y, (ok, _) = _sample_metrics(params, flat_errors, beta, settings, weights)
    return y, ok


def _sample_metrics(params, flat_errors, beta, settings, weights):
    """``sample_metric``'s (y, (ok, metric_vector))."""
    r, ok = settings.irregularity(make_model(params, errors_from_flat(flat_errors), beta))
    m = metric_vector(r, settings.samples_per_revolution)
    return jnp.asarray(weights) @ m, (ok & jnp.all(jnp.isfinite(r)), m)


@eqx.filter_jit
def _batch_value_and_grad(params, beta, settings, flat_errors, weights):
    """Per-sample metric and its gradient w.r.t. the sample's 30 errors (n, 30) [m, rad], ok,
    and every allocation metric of each sample ((n, 4), ``metric_vector``: the values of the
    other metrics from the same solves, for checks that need values only).
    On the quasi-static path the chunk is solved forward (``roots_batch``: the batched engine,
    or each joint's sweep where the contact model asks for the trust region along the
    continuation) and the gradient taken at its roots (``rates_at_roots``: no solver in the
    reverse pass); another path, reverse mode through ``irregularity``.  The metric is
    selected by a traced weight vector, and the tolerance parametrisation
    (errors = t * xi, so d/dt = xi * d/d errors) is applied outside: one program serves every
    metric, tolerance vector and angle (and tests/test_quasistatic.py's check of the implicit
    gradient against finite differences)."""

    models = jax.vmap(lambda e: make_model(params, errors_from_flat(e), beta))(flat_errors)
    if isinstance(settings, QuasiStaticSettings):
        # the chunk's roots (the batched engine's, or each joint's sweep: the clearance
        # model's), then the gradient by the implicit function theorem at them: the reverse
        # pass differentiates no loop (docs/performance.md, the allocation)
        _, ok, z, jac = settings.roots_batch(models)

        def metric_at_roots(e, zz, jj):
            r = settings.rates_at_roots(make_model(params, errors_from_flat(e), beta), zz, jj)
            m = metric_vector(r, settings.samples_per_revolution)
            return jnp.asarray(weights) @ m, (r, m)

        def one_at_roots(e, zz, jj):
            (y, (r, m)), g = jax.value_and_grad(metric_at_roots, has_aux=True)(e, zz, jj)
            return y, g, jnp.all(jnp.isfinite(r)), m

        y, g, finite, m = jax.vmap(one_at_roots)(flat_errors, z, jac)
        return y, g, ok & finite, m

    def one(e):
        (y, (ok, m)), g = jax.value_and_grad(
            lambda e: _sample_metrics(params, e, beta, settings, weights), has_aux=True)(e)
        return y, g, ok, m

    return jax.vmap(one)(flat_errors)


class EvaluationStore:
    """Every model evaluation of an allocation, kept on disk as it completes, so that a
    killed run resumes where it stopped (``--resume``); without a directory, in memory only
    (a point the optimiser evaluates twice, as the final check of the returned point does,
    is then evaluated once).

    The optimiser is deterministic given the model's answers, so a resumed run replays the
    iterations already made from the stored evaluations (exactly: the arrays are stored in
    binary) and goes on with new ones; it ends with the result the uninterrupted run would
    have given.  Each evaluation is one ``eval_NNNNN.npz`` (written atomically), keyed by a
    digest of everything it depends on: the half-widths, the angle, the standard samples,
    the metric and the joint and solver settings.  ``manifest.json`` records the problem,
    the optimiser and the model, and a resume with any of them changed is refused.
    """

    def __init__(self, directory=None, manifest: dict | None = None, resume: bool = False):
        self.entries, self.loaded, self.hits, self.hits_stored = {}, 0, 0, 0
        self.dir = None if directory is None else Path(directory)
        if self.dir is None:  # in memory only: a point evaluated twice is evaluated once
            return
        # several processes: process 0 claims and writes the folder; every process reads
        # what a resumed run finds there (they replay the same iterations together)
        self.writer = distributed.is_writer()
        if self.writer:
            _io.claim(self.dir, manifest, resume, "the checkpoint of an earlier allocation",
                      "allocation")
        elif not resume:
            return
        for path in sorted(self.dir.glob("eval_*.npz")):
            with np.load(path) as z:
                self.entries[str(z["key"])] = (z["y"], z["g"], z["ok"], True)
        self.loaded = len(self.entries)

    @staticmethod
    def key(model: str, metric: str, t_flat, xi, beta) -> str:
        h = hashlib.sha256(f"{model}|{metric}|".encode())
        for a in (t_flat, xi, beta):
            h.update(np.ascontiguousarray(np.asarray(a, np.float64)).tobytes())
        return h.hexdigest()

    def get(self, key):
        """(values, gradients, ok) if evaluated before (``hits_stored`` counts those read
        from disk), else None."""
        hit = self.entries.get(key)
        if hit is None:
            return None
        self.hits += 1
        self.hits_stored += hit[3]
        return hit[:3]

    def put(self, key, y, g, ok):
        if self.dir is not None and self.writer:
            _io.savez(self.dir / f"eval_{len(self.entries):05d}.npz", key=key, y=y, g=g,
                      ok=ok)
        self.entries[key] = (y, g, ok, False)


class SampleEvaluator:
    """Per-sample metric and gradient w.r.t. the 30 half-widths for standard samples xi,
    in device-sharded chunks of ``chunk_size`` (4) a process.  On the batched quasi-static
    engine (the default) the chunk is solved forward and differentiated at its roots
    (``rates_at_roots``: 87 s to trace and compile against 417 s for reverse mode through the
    per-joint sweep, experiments/alloc_gradient.py); the clearance model's chunk is solved
    joint by joint and differentiated at its roots the same way.  One compiled program
    serves the optimisation, the bound checks and the verification."""

    def __init__(self, params, settings, metric: str, chunk_size: int = 4, devices=None,
                 store: EvaluationStore | None = None):
        self.store = EvaluationStore() if store is None else store
        self.model = model_hash(params, settings)
        as_array = lambda x: jnp.asarray(x, dtype=jnp.float64)  # noqa: E731
        self.metric = metric
        devices = jax.devices() if devices is None else list(devices)
        self.n_devices = len(devices)
        local, self.rank, self.n_proc = distributed.local_share(devices)
        self.chunk = distributed.process_chunk(chunk_size, devices)  # chunk_size a process
        mesh = Mesh(np.asarray(local), ("batch",))  # this process's devices: its own block
        self.sharding = NamedSharding(mesh, PartitionSpec("batch"))
        # traced, not baked in: one compiled program for every angle and joint
        self.replicated = NamedSharding(mesh, PartitionSpec())
        self.params, self.settings = jax.device_put(
            jax.tree.map(as_array, (params, settings)), self.replicated)
        # chunks side by side, one a core, where the program calls no LAPACK kernel (the
        # batched engine's sweep and the gradient at its roots, "tangent"; the "dense" one
        # solves by LAPACK, whose jaxlib 0.10.2 kernels deadlock two at a time)
        tangent = getattr(settings, "gradient", None) == "tangent"
        self.threads = distributed.chunk_threads(params, settings, devices) if tangent else 1
        self.calls = 0

    def __call__(self, t_flat, xi: np.ndarray, beta):
        """values (n,), gradients (n, 30), ok (n,) at half-widths t_flat (SI)."""
        key = self.store.key(self.model, self.metric, t_flat, xi, beta)
        hit = self.store.get(key)
        if hit is not None:
            return hit
        y, g, ok = self._evaluate(t_flat, xi, beta)
        self.store.put(key, y, g, ok)
        return y, g, ok

    def _evaluate(self, t_flat, xi, beta):
        xi = np.asarray(xi, np.float64)
        y, g, ok = self.at_errors(xi * np.asarray(t_flat, np.float64), beta)
        self.calls += 1
        return y, g * xi, ok  # d/dt = xi * d/d errors, for errors = t * xi

    def at_errors(self, flat_errors, beta, with_metrics: bool = False):
        """values (n,), gradients w.r.t. the errors (n, 30) [per m or rad], ok (n,) of the
        metric at explicit flat error vectors (n, 30) [m, rad]; with ``with_metrics``, also
        every allocation metric of each (n, 4) (``metric_vector``, ``ALLOC_METRICS`` order)
        from the same solves."""
        flat_errors = np.asarray(flat_errors, np.float64)
        n = flat_errors.shape[0]
        # always whole chunks, even for fewer samples (padded): one program, one compile,
        # serves every call (a batch of 1 was another program, ~3 min of compile on CI)
        chunk = self.chunk
        n_pad = int(math.ceil(n / chunk) * chunk)
        e_p = np.concatenate([flat_errors, np.repeat(flat_errors[:1], n_pad - n, axis=0)])
        b, w = jax.device_put((jnp.asarray(beta, jnp.float64),
                               jnp.asarray(metric_weights(self.metric))), self.replicated)
        def run(i):  # the padding (copies of the first) is dropped below
            # each process solves only its own block (the same numbers everywhere)
            e = jax.device_put(distributed.block(e_p[i:i + chunk], self.rank, self.n_proc),
                               self.sharding)
            return tuple(_to_host(x) for x in _stored.call(  # a stored trace if on
                _batch_value_and_grad, self.params, b, self.settings, e, w))

        ys, gs, oks, ms = zip(*distributed.side_by_side(run, range(0, n_pad, chunk),
                                                        self.threads))
        out = (np.concatenate(ys)[:n], np.concatenate(gs)[:n],
               np.concatenate(oks)[:n].astype(bool))
        return out + (np.concatenate(ms)[:n],) if with_metrics else out


class PercentileConstraint:
    """Q_p(t; beta_j) for each angle from a fixed standard sample xi (common random numbers),
    with its exact gradient (that of the order statistics it weights).

    A sample whose equilibrium sweep fails is left out of that evaluation (and counted in
    ``failed``), like Monte Carlo's failed samples: measured, such failures are isolated
    and numerical (1 sample of 16 at one iterate, solved at tolerances rounded to 4 digits,
    and with a metric in the middle of the distribution), not the joints with the largest
    irregularity.  More than ``max_failed_fraction`` failing in one evaluation stops the run.
    """

    max_failed_fraction = 0.1

    def __init__(self, evaluator: SampleEvaluator, betas_deg, xi: np.ndarray,
                 percentile: float, confidence: float | None):
        self.evaluator, self.xi = evaluator, xi
        self.betas_deg = tuple(betas_deg)
        self.percentile, self.confidence = percentile, confidence
        quantile_weights(xi.shape[0], percentile, confidence)  # enough samples?
        self.evaluations = 0
        self.failed = 0

    def __call__(self, t_flat):
        """Q_p at each angle (len(betas),) and its gradient w.r.t. t_flat (len(betas), 30)."""
        qs, dq = [], []
        for b_deg in self.betas_deg:
            y, g, ok = self.evaluator(t_flat, self.xi, b_deg * DEG)
            _check_ok(ok, b_deg, t_flat, self.max_failed_fraction)
            self.failed += int(np.sum(~ok))
            y, g = y[ok], g[ok]
            try:
                ranks, weights = quantile_weights(y.size, self.percentile, self.confidence)
            except ValueError as e:
                raise AllocationError(f"after {int(np.sum(~ok))} failed samples: {e}") from None
            idx = np.argsort(y, kind="stable")[ranks]
            qs.append(float(np.dot(weights, y[idx])))
            dq.append(weights @ g[idx])
        self.evaluations += 1
        return np.asarray(qs), np.asarray(dq)


def _check_ok(ok, b_deg, t_flat, max_failed_fraction=0.0):
    if np.sum(~ok) > max_failed_fraction * ok.size:
        bad = np.flatnonzero(~ok)
        raise AllocationError(
            f"{bad.size} of {ok.size} samples did not reach equilibrium at beta = {b_deg:g} "
            f"deg (sample {bad[0]}) at the tolerances {_format_t(t_flat)}; lower the upper "
            "bounds (large radius errors are interference fits in this model) or raise "
            "[solver] max_steps"
        )


def _format_t(t_flat) -> str:
    t = np.asarray(t_flat)
    parts = []
    for i, f in enumerate(FIELDS):
        v = t[i * N_BALLS:(i + 1) * N_BALLS] / SPEC_KEYS[FIELD_KEY[f]][1]
        if np.any(v > 0):
            parts.append(f"{FIELD_KEY[f]} = {np.max(v):.4g}")
    return "(" + ", ".join(parts) + ")"


class AllocationError(RuntimeError):
    pass


class InfeasibleTarget(AllocationError):
    """The target cannot be met even with every tolerance at its lower bound."""

    def __init__(self, message, tightest: float):
        super().__init__(message)
        self.tightest = tightest


# what each checked field accepts: the words of the refusals here and of the config loader's
# (under the file's key names), so that the two cannot drift
ALLOWED = {
    "target_pct": "a number > 0 [%]",
    "percentile": "a number in (0, 100)",
    "betas_deg": "a list of angles in (0, 20) deg (2 x the groove inclination of 10 deg is "
    "the limit; at 0 the joint has no kinematic irregularity)",
    "metric": ", ".join(ALLOC_METRICS),
    "n_samples": "an integer >= 2",
    "verify_samples": "an integer >= 368 at P99 (in general >= log(0.025) / log(p): fewer fresh "
    "joints give the percentile's 95 % interval no upper end)",
    "confidence": "a number in (0, 1), or unset (None: the sample percentile)",
    "max_corrections": "an integer >= 0",
    "slack": "a number in (0, 1)",
}


class InvalidAllocation(ValueError):
    """A field of ``AllocationProblem`` that cannot be used: ``field``, ``value`` and what is
    ``allowed`` kept apart, so that the config loader can name the key as its file spells it."""

    def __init__(self, field: str, value, allowed: str):
        self.field, self.value, self.allowed = field, value, allowed
        super().__init__(f"AllocationProblem.{field} = {value!r}; allowed: {allowed}")


@dataclasses.dataclass(frozen=True)
class AllocationProblem:
    """What to allocate and what must hold (engineering units at this edge).

    target_pct: the irregularity target [%] for ``metric`` at ``percentile``.
    betas_deg: articulation angles that must all meet it (the worst governs).
    fields: error types allocated (the others are made exactly: zero error).
    lower / upper: bounds per type [mm or deg] (default: process limit / ISO 2768 class v,
        the groove radii 0.3 mm: ``MODEL_UPPER``).
    costs: CostModel per type (default: ``default_costs(cost_kind)``).
    n_samples, seed: the optimisation's common random numbers.
    confidence: None (the sample percentile) or c in (0, 1): the order statistic that bounds
        the percentile from above with confidence c (conservative; needs more samples).
    verify_samples, verify_seed: the fresh check: joints per angle (a P99's 95 % interval
        on 10,000 spans ranks 9,880-9,920), round k on seed ``verify_seed + k`` (``verify``).
    max_corrections: rounds of the correction loop after the first check (each scales the
        free tolerances by what the previous round measured and checks them on fresh joints).
    slack: a round that holds is still corrected (loosened) when its percentile at the
        governing angle is under (1 - slack) x the target: needlessly tight.
    """

    target_pct: float = 0.1
    percentile: float = 99.0
    betas_deg: tuple = (15.0,)
    fields: tuple = FIELDS
    per_groove: bool = False
    distribution: str = "uniform"
    metric: str = "peak_to_peak"
    cost_kind: str = "reciprocal"
    costs: dict | None = None
    lower: dict | None = None
    upper: dict | None = None
    n_samples: int = 64
    seed: int = 0
    confidence: float | None = None
    verify_samples: int = 10_000
    verify_seed: int | None = None
    max_corrections: int = 3
    slack: float = 0.05

    def __post_init__(self):
        def bad(what, v, allowed):
            raise InvalidAllocation(what, v, allowed)

        if not (isinstance(self.target_pct, (int, float)) and math.isfinite(self.target_pct)
                and self.target_pct > 0):
            bad("target_pct", self.target_pct, ALLOWED["target_pct"])
        if not 0 < self.percentile < 100:
            bad("percentile", self.percentile, ALLOWED["percentile"])
        betas = tuple(float(b) for b in np.atleast_1d(self.betas_deg))
        if not betas or any(not (0 < b < 20.0) for b in betas):
            bad("betas_deg", self.betas_deg, ALLOWED["betas_deg"])
        object.__setattr__(self, "betas_deg", betas)
        for f in self.fields:
            if f not in FIELDS:
                bad("fields", f, ", ".join(FIELDS))
        if not self.fields:
            bad("fields", self.fields, "at least one error type")
        if self.metric not in ALLOC_METRICS:
            bad("metric", self.metric, ALLOWED["metric"])
        if self.distribution not in ("uniform", "normal"):
            bad("distribution", self.distribution, "uniform, normal")
        costs = default_costs(self.cost_kind) if self.costs is None else dict(self.costs)
        lower = dict(PROCESS_LIMIT, **(self.lower or {}))
        upper = dict({f: MODEL_UPPER.get(f, ISO_2768[f][1]["v"]) for f in FIELDS},
                     **(self.upper or {}))
        for f in self.fields:
            if f not in costs:
                bad("costs", None, "a CostModel for every allocated type")
            lo, hi = lower[f], upper[f]
            if not (math.isfinite(lo) and math.isfinite(hi) and 0 < lo < hi):
                bad(f"lower / upper of {FIELD_KEY[f]}", [lo, hi], "0 < lower < upper, finite")
        object.__setattr__(self, "costs", costs)
        object.__setattr__(self, "lower", lower)
        object.__setattr__(self, "upper", upper)
        if not isinstance(self.n_samples, int) or self.n_samples < 2:
            bad("n_samples", self.n_samples, ALLOWED["n_samples"])
        if not isinstance(self.verify_samples, int) or self.verify_samples < 2:
            bad("verify_samples", self.verify_samples, ALLOWED["verify_samples"])
        if self.confidence is not None and not 0 < self.confidence < 1:
            bad("confidence", self.confidence, ALLOWED["confidence"])
        if not isinstance(self.max_corrections, int) or self.max_corrections < 0:
            bad("max_corrections", self.max_corrections, ALLOWED["max_corrections"])
        if not (isinstance(self.slack, (int, float)) and 0 < self.slack < 1):
            bad("slack", self.slack, ALLOWED["slack"])
        vs = self.seed + 1_000_003 if self.verify_seed is None else self.verify_seed
        if vs <= self.seed <= vs + self.max_corrections:
            bad("verify_seed", vs, f"a seed other than the optimisation's ({self.seed}) for "
                f"each of the {self.max_corrections + 1} rounds of the check (seeds "
                "verify_seed .. verify_seed + max_corrections): an independent check")
        object.__setattr__(self, "verify_seed", vs)
        fresh = samples_needed(self.percentile, 0.975)  # for the interval to have an upper end
        if self.verify_samples < fresh:
            bad("verify_samples", self.verify_samples, f"an integer >= {fresh} (fewer fresh "
                f"joints give P{self.percentile:g}'s 95 % interval no upper end, so the check "
                "could never hold)")
        need = samples_needed(self.percentile, self.confidence)
        if self.n_samples < need:
            bad("n_samples", self.n_samples, f"an integer >= {need} (fewer cannot bound "
                f"P{self.percentile:g} from above with {100 * self.confidence:g} % confidence)")

    @property
    def target(self) -> float:
        return self.target_pct / 100.0

    @property
    def betas(self) -> tuple:
        return tuple(b * DEG for b in self.betas_deg)


@dataclasses.dataclass
class AllocationResult:
    report: dict  # everything allocation.json holds
    spec: ToleranceSpec  # the allocated tolerances
    baseline: ToleranceSpec  # ISO "m" tolerances of the same types
    history: list
    verification: dict  # per angle: fresh-sample values (%), for the histogram
    baseline_samples: dict | None


def _standard_samples(n: int, seed: int, distribution: str) -> np.ndarray:
    """(n, 30) standard samples xi of sample indices 0..n-1 (those of ``monte_carlo``)."""
    spec = ToleranceSpec(Errors(), distribution)
    key = jax.random.key(seed)
    xi = jax.vmap(lambda i: spec.standard_sample(jax.random.fold_in(key, i)))(jnp.arange(n))
    return np.asarray(errors_to_flat(xi))

