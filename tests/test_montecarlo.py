"""Monte Carlo: the vmapped, sharded batch against single simulations, device-count
independence, resuming, the statistics against known distributions, and bad input."""

import io
import json
import os
import subprocess
import sys
import textwrap

import jax
import numpy as np
import pytest

import rzeppa_jax as rz
from _process import cooperating, finished, kill_when
from rzeppa_jax import cli
from rzeppa_jax import montecarlo as mc

SEED = 7
CHUNK = 4  # every test uses this chunk shape: one compilation of the batch for the session
BETA = 15 * rz.DEG
# one worker runs every test that compiles the chunk program (with tests/test_examples.py's
# Monte Carlo run): measured cold, both workers compiled it at once, ~2.3 min each
pytestmark = pytest.mark.xdist_group("montecarlo")


@pytest.fixture(scope="session")
def spec():
    # the paper's error sizes as tolerances: some balls unload, the hard case for the solver
    return mc.ToleranceSpec.paper()


@pytest.fixture(scope="session")
def mc_reference(spec, params):
    """8 samples in 2 chunks, one device, no files."""
    return mc.monte_carlo(spec, 8, SEED, BETA, params, chunk_size=CHUNK)


def test_vmapped_batch_equals_single_simulations(spec, params, mc_reference, qs_runs):
    """Each sample's metrics (the default, batched engine: qs_batched, the chunk inside the
    loops) equal those of the same errors simulated alone with rz.simulate on the per-joint
    engine (optimistix's solvers; test_quasistatic compares it with the default): 1e-10
    relative.  Two solvers of the same equations, both to 1e-8 N m with the last Newton step
    below 1e-8 + 1e-10 |z| urad, so the roots and the rates from them agree far inside that
    (measured: 7e-13 of the peak-to-peak on 16 joints, experiments/qs_engines.py)."""
    assert rz.QuasiStaticSettings().engine == "batched"
    qs_runs("ideal", 15.0)
    assert mc_reference.ok.all()
    key = jax.random.key(SEED)
    for i in (0, 5):
        res = rz.simulate(params, spec.sample(key, i), BETA,
                          rz.QuasiStaticSettings(engine="per-joint"))
        m = mc.signal_metrics(res.irregularity, res.samples_per_revolution)
        for name in mc.METRICS:
            np.testing.assert_allclose(mc_reference.samples[name][i], float(m[name]),
                                       rtol=1e-10, err_msg=name)
    # the errors really are t * xi within the tolerance: every standard sample in [-1, 1]
    assert np.all(np.abs(mc_reference.xi) <= 1.0)
    assert mc_reference.samples["peak_to_peak"].min() > 1e-4  # a real irregularity


def test_chunks_run_side_by_side_give_the_one_at_a_time_numbers(spec, params, mc_reference,
                                                                  monkeypatch):
    """The batched quasi-static engine's chunks run one a core, each from its own thread
    (``chunk_threads``: its program has no LAPACK call, whose kernels deadlock two at a time
    in jaxlib 0.10.2), and the run's numbers are the same, in the same order, as chunks run
    one at a time: exactly, each chunk is the same program on the same inputs.  Paths whose
    programs call LAPACK (the dynamic path, the per-joint engine) run one chunk at a time;
    the batched engine's programs hold no LAPACK call on either contact model (next test)."""
    from rzeppa_jax.contact import ClearanceContact

    cores = len(os.sched_getaffinity(0))
    assert mc.chunk_threads(params, rz.QuasiStaticSettings()) == cores
    assert mc.chunk_threads(rz.JointParams(contact=ClearanceContact()),
                            rz.QuasiStaticSettings()) == cores
    assert mc_reference.ok.all()
    for p, st in ((params, rz.SolverSettings()),
                  (params, rz.QuasiStaticSettings(engine="per-joint")),
                  (params, rz.QuasiStaticSettings(robust=True))):
        assert mc.chunk_threads(p, st) == 1
    monkeypatch.setattr(mc, "chunk_threads", lambda *a, **k: 1)
    serial = mc.monte_carlo(spec, 8, SEED, BETA, params, chunk_size=CHUNK)
    for name in mc.METRICS:
        np.testing.assert_array_equal(serial.samples[name], mc_reference.samples[name])
    np.testing.assert_array_equal(serial.xi, mc_reference.xi)


def test_clearance_chunk_programs_hold_no_lapack_call():
    """What lets ``chunk_threads`` run the clearance model's chunks side by side: neither the
    batched engine's Monte Carlo chunk program nor the allocation's value and gradient
    ("tangent") holds a LAPACK kernel (jaxlib 0.10.2's deadlock two at a time,
    experiments/lapack_deadlock.py): the trust-region start solves by ``qs_roots.WrittenOutLU``
    and the cage's 2 x 2 by ``kinematics.solve2`` (before them: getrf and trsm, measured).
    Lowered only (StableHLO text, where every LAPACK kernel is a custom call named lapack_*;
    a jnp.linalg.solve shows that the pattern sees one)."""
    import re

    from rzeppa_jax import allocate as al
    from rzeppa_jax.allocate.problem import _batch_value_and_grad
    from rzeppa_jax.contact import ClearanceContact
    from rzeppa_jax.kinematics import make_model

    def lapack(lowered):
        return set(re.findall(r"lapack_\w+", lowered.as_text()))

    assert lapack(jax.jit(jax.numpy.linalg.solve).lower(np.eye(3), np.ones(3)))
    params = rz.JointParams(contact=ClearanceContact())
    settings = rz.QuasiStaticSettings()
    spec = mc.ToleranceSpec.paper()
    xi = jax.vmap(lambda i: spec.standard_sample(jax.random.fold_in(jax.random.key(0), i)))(
        jax.numpy.arange(2))

    def run(x):
        models = jax.vmap(lambda e: make_model(params, spec.scale(e), 15 * rz.DEG))(x)
        return settings.irregularity_batch(models)

    assert lapack(jax.jit(run).lower(xi)) == set()
    assert lapack(_batch_value_and_grad.lower(params, 15 * rz.DEG, settings, np.zeros((2, 30)),
                                              al.metric_weights("peak_to_peak"))) == set()
    assert mc.chunk_threads(params, settings) == len(os.sched_getaffinity(0))
    assert al.SampleEvaluator(params, settings, "peak_to_peak").threads == mc.chunk_threads(
        params, settings)


@pytest.mark.slow  # stage 2: a second process compiles the batch for two devices (~2 min cold)
def test_same_numbers_on_two_forced_host_devices(tmp_path, mc_reference):
    """The same seed on 2 (forced host) devices gives the numbers of 1 device: each sample's
    errors depend only on (seed, index) (bit for bit), and its solve only on its own errors
    (to 1e-12)."""
    script = textwrap.dedent(f"""
        import jax, numpy as np
        jax.config.update("jax_enable_x64", True)
        from rzeppa_jax import montecarlo as mc
        assert len(jax.devices()) == 2, jax.devices()
        r = mc.monte_carlo(mc.ToleranceSpec.paper(), 8, {SEED}, {BETA!r}, chunk_size={CHUNK})
        np.savez({str(tmp_path / "two.npz")!r}, xi=r.xi, ok=r.ok,
                 **{{k: v for k, v in r.samples.items()}})
    """)
    # the parent's XLA flags (the suite's CPU flag, tests/conftest.py) plus two host devices
    flags = f"{os.environ.get('XLA_FLAGS', '')} --xla_force_host_platform_device_count=2"
    env = dict(os.environ, XLA_FLAGS=flags.strip(), JAX_PLATFORMS="cpu")
    proc = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True,
                          text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-3000:]
    two = np.load(tmp_path / "two.npz")
    np.testing.assert_array_equal(two["xi"], mc_reference.xi)
    # 1e-12 of each sample's signal (its peak-to-peak): the batch is split differently (2
    # per device instead of 4), so XLA's vectorised loops may round differently in the last
    # bits, and a small spectral amplitude carries the round-off of the whole signal
    # (measured: order 2 of sample 4 differs by 1.9e-16 = 1.7e-12 of itself, 1.6e-13 of p-p)
    scale = mc_reference.samples["peak_to_peak"]
    for name in mc.METRICS:
        diff = np.abs(two[name] - mc_reference.samples[name])
        assert np.all(diff <= 1e-12 * scale), (name, np.max(diff / scale))


class _Terminal(io.StringIO):
    def isatty(self):
        return True


def test_resume_gives_the_uninterrupted_result(tmp_path, spec, params, mc_reference,
                                               monkeypatch):
    out = tmp_path / "run"
    part = mc.monte_carlo(spec, 8, SEED, BETA, params, chunk_size=CHUNK, out_dir=out,
                          max_chunks=1)
    assert part.summary["n_done"] == CHUNK and not part.summary["complete"]
    with pytest.raises(FileExistsError, match="pass resume=True"):
        mc.monte_carlo(spec, 8, SEED, BETA, params, chunk_size=CHUNK, out_dir=out)
    with pytest.raises(ValueError, match="cannot resume: .* differs in seed"):
        mc.monte_carlo(spec, 8, SEED + 1, BETA, params, chunk_size=CHUNK, out_dir=out,
                       resume=True)
    tty = _Terminal()
    monkeypatch.setattr(sys, "stderr", tty)  # a terminal: the progress bar shows
    full = mc.monte_carlo(spec, 8, SEED, BETA, params, chunk_size=CHUNK, out_dir=out,
                          resume=True, progress=True)
    monkeypatch.undo()
    # the bar starts at the stored chunk and ends complete, with its time left "<..."
    assert "1/2" in tty.getvalue() and "2/2" in tty.getvalue() and "<" in tty.getvalue()
    assert full.summary["complete"]
    for name in mc.METRICS:
        np.testing.assert_array_equal(full.samples[name], mc_reference.samples[name])
    assert full.summary["statistics"] == mc_reference.summary["statistics"]


def test_the_batched_engine_flags_what_it_cannot_converge(spec, params):
    """A tolerance below round-off (atol = rtol = 1e-30: traced numbers, the same compiled
    program as the default's) cannot be met: every sample of the batched engine must come
    back failed (ok False), never a converged-looking number, however many times it halves
    its step; Monte Carlo re-solves such samples with the fallback, the per-joint engine with
    the trust region at every angle, in one chain (a start it does not check against the
    chain before, as the batched engine does where the contact model asks, is the first
    angle's only)."""
    st = rz.QuasiStaticSettings(atol=1e-30, rtol=1e-30)
    out = mc.make_evaluator(spec, params, BETA, st)(jax.random.key(SEED), np.arange(CHUNK))
    assert not np.asarray(out["ok"]).any()
    fb = st.fallback()
    assert fb.engine == "per-joint" and fb.robust and fb.max_steps == 4 * st.max_steps
    assert fb.chains == 1
    with pytest.raises(ValueError, match=r"engine = 'fast'; allowed: 'per-joint', 'batched'"):
        rz.QuasiStaticSettings(engine="fast")


# The per-joint engine (selectable, and the fallback's) against the default batched one: the
# test above compares the batched chunk with rz.simulate (the per-joint sweep, unbatched), and
# the one below the batched chunk with the fallback's chunk program (the per-joint engine
# vmapped over the chunk, robust), both to 1e-10.  A test of the per-joint chunk program at
# the default settings of its own cost 4.6 min of compile (2026-12-20) for no check the two
# do not make.


@pytest.mark.slow  # stage 2: the fallback's chunk program (one compile for it and two below)
def test_a_step_the_batched_engine_halves_lands_on_the_robust_solution(params):
    """Joint 0 of the inclination population below (seed 0) is one where plain Newton fails
    along the continuation (measured: one of its chains, at step 4 of 16, did not converge
    from the predictor) and the batched engine converges by halving the step.  It must
    converge without the fallback (n_retried = 0) and give the metrics of the fallback (the
    per-joint engine with the trust region at every angle: a different path to the same
    roots) to 1e-10, the bound above: the halved steps reach the same equilibria, not a
    neighbouring branch."""
    spec = mc.ToleranceSpec.from_engineering(inner_groove_inclination_deg=0.5,
                                             outer_groove_inclination_deg=0.5)
    res = mc.monte_carlo(spec, CHUNK, 0, BETA, params, chunk_size=CHUNK)
    assert res.ok.all() and res.summary["n_retried"] == 0
    # the fallback's own program (robust with 4x the steps: with the default 64 the robust
    # engine stops short of the tolerance at 112.5 deg on this joint, measured), on the
    # fallback's batch shape (sample 0 twice)
    fb = mc.make_evaluator(spec, params, BETA, rz.QuasiStaticSettings().fallback())
    one = fb(jax.random.key(0), np.zeros(mc.RETRY_BATCH, np.int64))
    assert np.asarray(one["ok"]).all()
    np.testing.assert_array_equal(one["xi"][0], res.xi[0])  # the same joint
    for name in mc.METRICS:
        np.testing.assert_allclose(res.samples[name][0], one[name][0], rtol=1e-10,
                                   err_msg=name)


def test_percentile_and_fraction_intervals_cover_the_truth():
    """On 200 synthetic data sets (exponential, n = 400) the 95 % intervals of P50, P95 and
    the fraction above a target contain the true value in 88-99 % of the sets (a 95 %
    interval should; 200 draws of a 95 % coverage land in 91-98 % with probability 0.99, and
    the percentile bootstrap is a little anti-conservative at P95)."""
    rng = np.random.default_rng(1)
    true = {"P50": np.log(2.0), "P95": np.log(20.0)}
    target = 2.0
    frac_true = np.exp(-target)
    hits = {"P50": 0, "P95": 0, "frac": 0}
    n_sets = 200
    for s in range(n_sets):
        y = rng.exponential(size=400)
        st = mc.statistics(y, target, n_boot=400, seed=s)
        for k in ("P50", "P95"):
            lo, hi = st["percentiles"][k]["ci"]
            hits[k] += lo <= true[k] <= hi
        lo, hi = st["fraction_above_target"]["ci"]
        hits["frac"] += lo <= frac_true <= hi
    for k, h in hits.items():
        assert 0.88 <= h / n_sets <= 0.99, (k, h / n_sets)


def test_contributions_recover_known_shares():
    """A response linear in the errors, r(theta) = sum_i e_i g_i(theta): the share of each
    error type in the mean square is known exactly (sum over its entries of t^2 E[xi^2]
    <g^2>); the regression on xi^2 recovers it to sampling accuracy (2000 samples: ~2 %)."""
    spec = mc.ToleranceSpec.from_engineering(cage_flatness_mm=0.1, inner_groove_radius_mm=0.2)
    rng = np.random.default_rng(0)
    n, nth = 2000, 64
    g = rng.standard_normal((nth, 30))
    xi = rng.uniform(-1, 1, (n, 30))
    t = np.concatenate([np.asarray(getattr(spec.half_width, f)) for f in mc.FIELDS])
    r = (xi * t) @ g.T
    y = np.mean(r**2, axis=1)
    est = mc.contributions(xi, y, spec)["share_of_mean"]
    term = t**2 / 3 * np.mean(g**2, axis=0)
    exact = {"cage_flatness_mm": term[:6].sum() / term.sum(),
             "inner_groove_radius_mm": term[6:12].sum() / term.sum()}
    for k, v in exact.items():
        assert abs(est[k] - v) < 0.03, (k, est[k], v)
    assert abs(est["other"]) < 0.03


@pytest.mark.parametrize(
    "make, message",
    [
        (lambda: mc.ToleranceSpec.from_engineering(cage_flatness_mm=-0.1),
         "cage_flatness_mm = .* half-widths must be finite and >= 0"),
        (lambda: mc.ToleranceSpec.from_engineering(cage_flatnes_mm=0.1),
         "unknown tolerance 'cage_flatnes_mm'; did you mean 'cage_flatness_mm'"),
        (lambda: mc.ToleranceSpec.from_engineering("triangular", cage_flatness_mm=0.1),
         "distribution of cage_flatness = 'triangular'; allowed: uniform, normal"),
        (lambda: mc.monte_carlo(mc.ToleranceSpec.paper(), 0), "n = 0; allowed: an integer >= 1"),
        (lambda: mc.monte_carlo(mc.ToleranceSpec.from_engineering(), 4),
         "no active tolerance"),
    ],
)
def test_bad_specs_are_refused(make, message):
    with pytest.raises(ValueError, match=message):
        make()


def test_montecarlo_cli_writes_results_and_resumes(tmp_path, mc_reference):
    """`rzeppa montecarlo` from a TOML file: the same numbers as the library call (same seed,
    same chunking), every promised file, and --resume of a complete run re-runs nothing."""
    cfg = tmp_path / "mc.toml"
    cfg.write_text("[joint]\narticulation_deg = 15\n[tolerances]\ndistribution = \"uniform\"\n"
                   "cage_flatness_mm = 0.2\ninner_groove_radius_mm = 0.3\n"
                   "inner_groove_inclination_deg = 0.5\n")  # the paper's sizes
    out = tmp_path / "out"
    argv = ["montecarlo", "--config", str(cfg), "--method", "quasistatic", "--n", "8",
            "--chunk-size", str(CHUNK), "--seed", str(SEED), "--target", "0.1", "--out",
            str(out), "--quiet"]
    assert cli.main(argv) == 0
    s = json.loads((out / "montecarlo.json").read_text())
    np.testing.assert_allclose(
        s["statistics"]["mean"], 100 * np.mean(mc_reference.samples["peak_to_peak"]), rtol=1e-12
    )
    assert s["unit"] == "%" and s["n_failed"] == 0
    f = s["statistics"]["fraction_above_target"]
    assert f["value"] == np.mean(100 * mc_reference.samples["peak_to_peak"] > 0.1)
    for name in ("samples.npz", "histogram.png", "run.json"):
        assert (out / name).stat().st_size > 1000, name
    z = np.load(out / "samples.npz")
    np.testing.assert_allclose(z["cage_flatness_mm"], mc_reference.xi[:, :6] * 0.2, rtol=1e-15)
    assert cli.main(argv) == 2  # never silently overwrite a run
    assert cli.main(argv + ["--resume"]) == 0


def test_failed_samples_count_above_every_target_never_dropped():
    """A tolerance tool must not be optimistic: a sample that did not converge enters the
    statistics as +inf.  100 samples, the 99 converged ones uniform on [0, 1) (exact
    percentiles of the list by numpy's linear rule) and one failure: P50 and P95 are the
    finite list's own values (the failure ranks last), P99 reaches into the failure and is
    inf (not NaN, not the largest converged value), the fraction above 0.5 counts it (50 of
    100, exactly), and mean/std/max are over the converged 99 only (their exact values)."""
    good = np.arange(99) / 99.0
    y = np.concatenate([good, [np.inf]])
    s = mc.statistics(y, target=0.5)
    assert s["n"] == 100 and s["n_failed"] == 1
    pct = s["percentiles"]
    assert pct["P50"]["value"] == pytest.approx(np.percentile(np.append(good, 1e300), 50))
    assert np.isfinite(pct["P95"]["value"])
    assert pct["P99"]["value"] == np.inf and pct["P99"]["ci"][1] == np.inf
    assert s["fraction_above_target"]["value"] == 50 / 100  # 49 converged above 0.5 + 1
    assert s["mean"] == pytest.approx(np.mean(good), rel=1e-15)
    assert s["max"] == pytest.approx(98 / 99, rel=1e-15)
    # without the failure the P99 is finite and below the largest value
    assert mc.statistics(good)["percentiles"]["P99"]["value"] <= 98 / 99


class _Path:
    """A stand-in solution path whose fallback is another stand-in (the retry logic only)."""

    def __init__(self, robust=False):
        self.robust = robust

    def fallback(self):
        return None if self.robust else _Path(robust=True)


def test_failed_samples_are_resolved_by_the_fallback_path():
    """``_retry_failed`` re-evaluates exactly the failed samples with the fallback path's
    evaluator (in batches of one fixed size), writes its outputs in place, marks them
    ``retried``, and leaves the converged samples bit-identical; a sample the fallback
    cannot solve stays failed."""
    calls = []

    def make(path):
        assert path.robust

        def ev(key, idx):
            calls.append(np.asarray(idx))
            return {"ok": idx != 5, "peak_to_peak": 1.0 + idx, "index": idx}

        ev.n_devices = 2
        return ev

    def chunk():
        out = {"ok": np.array([True, False, True, False, True, False]),
               "peak_to_peak": np.array([0.1, np.nan, 0.3, np.nan, 0.5, np.nan]),
               "index": np.arange(6)}
        for v in out.values():  # as the evaluator's host views of device arrays are
            v.setflags(write=False)
        return out

    got = mc._retry_failed(chunk(), None, _Path(), {}, make)
    assert len(calls) == 1 and sorted(set(calls[0].tolist())) == [1, 3, 5]
    # one fixed shape (RETRY_BATCH per device, padded with copies), whatever the count: one
    # compiled fallback program for every chunk
    assert calls[0].size == mc.RETRY_BATCH * 2
    np.testing.assert_array_equal(got["ok"], [True, True, True, True, True, False])
    np.testing.assert_array_equal(got["peak_to_peak"], [0.1, 2.0, 0.3, 4.0, 0.5, 6.0])
    np.testing.assert_array_equal(got["retried"], [False, True, False, True, False, True])
    # more failures than one batch holds: several calls of that same shape, each failed
    # sample evaluated, none twice but the padding
    calls.clear()
    many = {k: np.array(v) for k, v in chunk().items()}
    many["ok"][:] = False
    got = mc._retry_failed(many, None, _Path(), {}, make)
    assert [c.size for c in calls] == [mc.RETRY_BATCH * 2] * 2
    assert sorted(set(np.concatenate(calls).tolist())) == list(range(6))
    np.testing.assert_array_equal(got["peak_to_peak"], 1.0 + np.arange(6))
    # a path with no fallback leaves failures as they are, and nothing is evaluated
    calls.clear()
    again = mc._retry_failed(chunk(), None, _Path(True), {}, make)
    assert not calls and again["ok"].sum() == 3 and not again["retried"].any()


@pytest.mark.slow  # stage 2: the fallback's chunk program (one compile for three tests)
def test_a_forced_failure_is_flagged_and_counted(spec, params):
    """The fallback's own settings (the per-joint engine, the trust region at every angle, 4x
    the steps) with a tolerance below round-off (atol = rtol = 1e-30, traced: the very
    program that re-solves failed samples, RETRY_BATCH of them at a time) cannot converge,
    and they have no fallback left, so both samples fail for good: each must come back
    flagged (ok False), counted (n_failed = 2, none re-solved) and with no statistics
    computed from nothing; never a number that looks like a joint."""
    st = rz.QuasiStaticSettings(atol=1e-30, rtol=1e-30).fallback()
    assert st.fallback() is None and st.robust and st.engine == "per-joint"
    res = mc.monte_carlo(spec, 2, SEED, BETA, params, settings=st,
                         chunk_size=mc.RETRY_BATCH, target=1e-9)
    assert not res.ok.any()
    s = res.summary
    assert s["n_failed"] == 2 and s["n_retried"] == 0
    assert s["statistics"] is None


# slow: 400 joints.  Measured alone here, one process, 2026-12-21: 602 s in chunks of 100
# (with the fallback's compile), then 173 s in the default chunks of 16 (with the chunk's
# compile; the fallback's program then in memory).  A chunk runs in lockstep with its slowest
# lane, and a larger chunk holds more halved steps; CI's stage 2 had taken 647 s in chunks
# of 100.
@pytest.mark.slow
def test_no_sample_of_an_inclination_population_is_lost():
    """Every groove of both rings U[-0.5, 0.5] deg at 15 deg, 400 joints in the default chunks
    (the population in which 10 samples failed and were dropped before the fallback existed):
    every sample converges, the ones that failed their first solve through the fallback, so
    the statistics hold all 400 (n_failed = 0 is the claim; n_retried > 0 shows the fallback
    was exercised, and each retried value is finite and within the population's range).  The
    chunk size does not choose the joints (sample i is fold_in(key, i) in any chunking)."""
    spec = mc.ToleranceSpec.from_engineering(inner_groove_inclination_deg=0.5,
                                             outer_groove_inclination_deg=0.5)
    res = mc.monte_carlo(spec, 400, 0, BETA)
    s = res.summary
    assert s["n_failed"] == 0 and res.ok.all()
    assert s["n_retried"] >= 1
    assert s["statistics"]["n"] == 400 and s["statistics"]["n_failed"] == 0
    assert np.all(np.isfinite(res.samples["peak_to_peak"]))


@pytest.mark.slow  # ~4 min: three `rzeppa montecarlo` processes (each loads the batch program)
def test_killed_montecarlo_resumes_to_a_fresh_runs_numbers(tmp_path):
    """Issue 20: `rzeppa montecarlo` SIGKILLed midway (not stopped cleanly) and run again with
    --resume gives, bit for bit, the numbers of an uninterrupted run from scratch in another
    process (determinism across processes, and no chunk lost or half-written by the kill:
    each chunk file the kill left loads whole)."""
    env = dict(os.environ, RZEPPA_CACHE_DIR=os.environ.get(
        "RZEPPA_TEST_CACHE", os.path.join(__import__("tempfile").gettempdir(),
                                          "rzeppa_jax_test_cache")))
    # 12 chunks of CHUNK, the batch program the other tests compiled (each process loads it
    # from the shared compilation cache instead of compiling a shape of its own); the kill
    # lands once 3 are written (polled every 50 ms; a chunk takes ~1 s), so 12 leave it
    # midway as 24 did, at half the joints (CI's time)
    base = [sys.executable, "-m", "rzeppa_jax", "montecarlo", "--method", "quasistatic",
            "--n", str(12 * CHUNK), "--chunk-size", str(CHUNK), "--seed", "3", "--quiet",
            "--no-report"]
    fresh = subprocess.run(base + ["--out", str(tmp_path / "a")], env=env, capture_output=True,
                           text=True, timeout=900)
    assert fresh.returncode == 0, fresh.stderr[-3000:]
    out = tmp_path / "b"
    chunks = out / "chunks"
    proc = subprocess.Popen(base + ["--out", str(out)], env=env, stderr=subprocess.DEVNULL)
    kill_when(proc, lambda: len(list(chunks.glob("chunk_*.npz"))) >= 3, timeout=900, poll=0.05)
    done = sorted(chunks.glob("chunk_*.npz"))
    assert 3 <= len(done) < 12, len(done)  # killed midway, not after the end
    for f in done:
        with np.load(f) as z:  # whole: a kill during a write leaves only a .part
            assert len(z.files) > 0
    assert not (out / "montecarlo.json").exists()
    resumed = subprocess.run(base + ["--out", str(out), "--resume"], env=env,
                             capture_output=True, text=True, timeout=900)
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    a, b = np.load(tmp_path / "a" / "samples.npz"), np.load(out / "samples.npz")
    assert sorted(a.files) == sorted(b.files)
    for k in a.files:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    sa = json.loads((tmp_path / "a" / "montecarlo.json").read_text())
    sb = json.loads((out / "montecarlo.json").read_text())
    assert sa["statistics"] == sb["statistics"]


def _one_type_config(tmp_path):
    cfg = tmp_path / "mc.toml"
    cfg.write_text("[tolerances]\ncage_flatness_mm = 0\ninner_groove_radius_mm = 0.3\n"
                   "inner_groove_inclination_deg = 0\n")
    return cfg


def test_contributions_figure_only_where_estimated(tmp_path, capsys):
    """The regression contributions need > 4 samples per active entry: 32 samples of one
    tolerance type (six entries) have them, and contributions.png is written and named in the
    "wrote" line; 8 samples of the paper's three types (18 entries) do not, and neither the
    figure nor the line's mention appears (issue 20: the line named it anyway)."""
    out = tmp_path / "one"
    assert cli.main(["montecarlo", "--config", str(_one_type_config(tmp_path)), "--method",
                     "quasistatic", "--n", "32", "--chunk-size", str(CHUNK), "--seed", str(SEED),
                     "--out", str(out), "--no-report"]) == 0
    err = capsys.readouterr().err
    s = json.loads((out / "montecarlo.json").read_text())
    assert s["contributions"] is not None and (out / "contributions.png").stat().st_size > 1000
    assert "contributions.png" in err
    out8 = tmp_path / "eight"
    assert cli.main(["montecarlo", "--method", "quasistatic", "--n", "8", "--chunk-size",
                     str(CHUNK), "--seed", str(SEED), "--out", str(out8), "--no-report"]) == 0
    err8 = capsys.readouterr().err
    assert "wrote" in err8 and "contributions.png" not in err8
    assert not (out8 / "contributions.png").exists()


@pytest.mark.slow  # ~3 min: compiles jax.jacfwd through the quasi-static solve
def test_linear_check_matches_finite_differences(tmp_path):
    """`--linear-check` (issue 20: never run before): the first-order mean square
    sum_i t_i^2 E[xi_i^2] <G_i^2>, G the Jacobian of the irregularity trace by implicit
    differentiation (jax.jacfwd through the quasi-static solve), equals the same sum with G
    by central differences of the solve itself (h = 1e-7 m, 1/3000 of the tolerance:
    truncation ~(h / 0.3 mm)^2 ~ 1e-7, the solve's round-off ~1e-12 / (2 h G) ~ 1e-6; bound
    1e-4), through the command line."""
    out = tmp_path / "lin"
    assert cli.main(["montecarlo", "--config", str(_one_type_config(tmp_path)), "--method",
                     "quasistatic", "--n", "8", "--chunk-size", str(CHUNK), "--seed", str(SEED),
                     "--linear-check", "--out", str(out), "--quiet", "--no-report"]) == 0
    lin = json.loads((out / "montecarlo.json").read_text())["contributions_first_order"]
    # the one active type carries the whole first-order mean square (its share is two sums of
    # the same six terms divided: 1 to round-off)
    assert list(lin["share_of_mean"]) == ["inner_groove_radius_mm"]
    assert abs(lin["share_of_mean"]["inner_groove_radius_mm"] - 1) < 1e-14
    params, h, t = rz.JointParams(), 1e-7, 0.3 * rz.MM

    def trace(errors):
        """the irregularity trace of one joint on the quasi-static path: the same sweep
        (``quasistatic._sweep``) as the Jacobian's, through ``rz.simulate``'s program (the
        default suite compiled it: loaded from the compilation cache, not compiled again)"""
        return rz.simulate(params, errors, BETA, rz.QuasiStaticSettings()).irregularity[:-1]

    total = 0.0
    for j in range(6):
        step = np.zeros(6)
        step[j] = h
        g = (np.asarray(trace(rz.Errors(inner_groove_radius=step)))
             - np.asarray(trace(rz.Errors(inner_groove_radius=-step)))) / (2 * h)
        total += t**2 / 3 * np.mean(g**2)
    assert abs(lin["mean_square"] / total - 1) < 1e-4, (lin["mean_square"], total)


# ----------------------------------------------------------------------------- processes
# Issue 22: `rzeppa montecarlo` as two cooperating processes (jax.distributed, Gloo over
# localhost), against one process.  64 samples, 4 a process: 8 chunks of 8, so that a kill
# lands midway.
N_PROC = 64


def _processes(out, *extra):
    """Start both processes of one run (the same command, --process-id 0 and 1)."""
    return cooperating(["montecarlo", "--n", str(N_PROC), "--chunk-size", str(CHUNK),
                        "--seed", str(SEED), "--beta", "15", "--quiet", "--no-report",
                        "--out", str(out), *extra])


@pytest.fixture(scope="module")
def two_process_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("two") / "run"
    results = finished(_processes(out))
    for rc, err in results:
        assert rc == 0, err[-3000:]
    return out


# default suite (issue 22 asks it there): both processes load the one-process chunk program
# (the keys of the compilation cache are shared across processes, rzeppa_jax._cache)
def test_two_processes_give_one_processs_numbers(two_process_run, spec, params, mc_reference):
    """Two processes (one CPU device each) give each sample's metrics of one process, bit
    for bit: the errors depend only on (seed, index), and each process solves its block of 4
    with the one-process run's program (the same batch shape, the same samples side by side
    in it: vectorised loops round alike); the statistics are then the same numbers."""
    z = np.load(two_process_run / "samples.npz")
    summary = json.loads((two_process_run / "montecarlo.json").read_text())
    assert summary["n"] == N_PROC and summary["n_failed"] == 0 and summary["devices"] == 2
    one = mc.monte_carlo(spec, N_PROC, SEED, BETA, params, chunk_size=CHUNK)  # 1 process
    np.testing.assert_array_equal(one.xi[:8], mc_reference.xi)  # the same 8 first samples
    np.testing.assert_array_equal(z["xi"], one.xi)
    for name in mc.METRICS:
        np.testing.assert_array_equal(z[f"{name}_pct"], one.samples[name] * 100.0, name)
    stats = mc.statistics(np.where(one.ok, one.samples["peak_to_peak"] * 100, np.inf), None,
                          seed=SEED)
    for k, v in stats["percentiles"].items():
        got = summary["statistics"]["percentiles"][k]
        assert (got["value"], got["ci"]) == (v["value"], list(v["ci"])), k


def test_a_killed_process_stops_the_other_with_a_message_and_resume_completes(
        two_process_run, tmp_path):
    """Process 1 SIGKILLed midway: process 0 does not hang, it exits 1 within a bounded time
    with one message that says what happened and what to do (no traceback, no C++ abort);
    both started again with --resume complete the run to the uninterrupted numbers, bit for
    bit (the chunks process 0 wrote are whole and reused)."""
    out = tmp_path / "run"
    chunks = out / "chunks"
    p0, p1 = _processes(out)
    kill_when(p1, lambda: len(list(chunks.glob("chunk_*.npz"))) >= 2, timeout=900, poll=0.05)
    killed_at = __import__("time").monotonic()
    # bound: the next collective of process 0 fails at once (the peer's socket closes); at
    # worst the coordination service's heartbeat time-out (distributed.HEARTBEAT_S = 30 s)
    # plus the chunk in flight (~1 s) -- 60 s leaves it twice that
    _, err = p0.communicate(timeout=60)
    waited = __import__("time").monotonic() - killed_at
    assert p0.returncode == 1, err[-3000:]
    assert waited < 60.0
    lines = [ln for ln in err.splitlines() if ln.startswith("rzeppa:")]
    assert len(lines) == 1, err[-3000:]
    assert "another process stopped" in lines[0] and "--resume" in lines[0], lines[0]
    assert "Traceback" not in err and "Check failure" not in err, err[-3000:]
    done = sorted(chunks.glob("chunk_*.npz"))
    assert 2 <= len(done) < N_PROC // (2 * CHUNK), len(done)  # midway, not after the end
    assert not (out / "montecarlo.json").exists()
    for rc, e in finished(_processes(out, "--resume")):
        assert rc == 0, e[-3000:]
    a, b = np.load(two_process_run / "samples.npz"), np.load(out / "samples.npz")
    assert sorted(a.files) == sorted(b.files)
    for k in a.files:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
