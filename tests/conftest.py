"""Shared, session-scoped simulations: JIT compile is the cost, so every test that needs a
run of the default program reuses the same compiled function and the same results."""

from rzeppa_jax._xla import use_measured_cpu_flags

# the command line's XLA CPU flags (rzeppa_jax/_xla.py: ~20 % faster compiles, 40 % fewer
# memory maps), set before the first computation so that the suite runs the programs users get
use_measured_cpu_flags()

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

import os  # noqa: E402
import tempfile  # noqa: E402

import pytest  # noqa: E402

import rzeppa_jax as rz  # noqa: E402

# One compilation cache on disk for both xdist workers (and the in-process CLI runs): a
# program the other worker compiled loads in ~1 s instead of compiling again (measured on a
# toy program: 10.2 s -> 0.7 s; of ours only the Monte Carlo batch qualifies, see
# rzeppa_jax/_cache.py).  It persists between local runs (RZEPPA_TEST_CACHE moves it; point
# it at an empty folder to time a cold run, which is what CI measures).
rz.enable_compile_cache(os.environ.get("RZEPPA_TEST_CACHE")
                        or os.path.join(tempfile.gettempdir(), "rzeppa_jax_test_cache"))
# and, as on the command line, equinox's run-time checks as NaN poisoning instead of host
# callbacks, so that every program is storable there (rzeppa_jax/_cache.py)
rz.use_storable_checks()
from rzeppa_jax import _stored as rz_stored  # noqa: E402
from rzeppa_jax import metrics  # noqa: E402

# Each compiled XLA CPU program holds three memory maps per kernel (~16,000 for one of our
# large programs, measured from /proc/self/maps), and a process that passes Linux's
# vm.max_map_count (65530 by default) aborts inside the compiler ("Fatal Python error:
# Aborted"): CI lost a worker that way at ~64,000 maps, after it had compiled a dozen large
# programs.  So after each test, a worker near the limit drops every compiled program
# (jax.clear_caches: measured, the maps are released); a later test that needs one compiles
# it again, or loads it from the compilation cache.  The headroom is for the next test's
# compiles: the largest single test added ~14,000 maps in one measured run.
_MAP_HEADROOM = 25_000


def _count_lines(path):
    try:
        with open(path) as f:
            return sum(1 for _ in f)
    except OSError:  # not Linux
        return None


def _map_limit():
    try:
        with open("/proc/sys/vm/max_map_count") as f:
            return int(f.read())
    except (OSError, ValueError):
        return None


@pytest.fixture(autouse=True)
def _bounded_memory_maps():
    yield
    limit, used = _map_limit(), _count_lines("/proc/self/maps")
    if limit is not None and used is not None and used > limit - _MAP_HEADROOM:
        import gc

        jax.clear_caches()
        rz_stored.clear()  # the programs of stored traces this process keeps (_stored.call)
        gc.collect()


try:  # property tests (tests/test_config_fuzz.py)
    from hypothesis import settings as _hyp_settings

    # The gate must be reproducible: by default the same examples every run, so a bug the fuzzer
    # finds is met (and fixed) by whoever wrote it, not at random on a later CI run.
    # HYPOTHESIS_PROFILE=explore draws fresh ones: run it by hand to look for new bugs.
    _hyp_settings.register_profile("repro", derandomize=True, print_blob=True)
    _hyp_settings.register_profile("explore", derandomize=False, print_blob=True)
    _hyp_settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "repro"))
except ImportError:
    pass


def mean_square(res):
    """Mean square irregularity over the measured revolution (a smooth metric)."""
    return metrics.mean_square(res.irregularity)


@pytest.fixture(scope="session")
def params():
    return rz.JointParams()


@pytest.fixture(scope="session")
def settings():
    return rz.SolverSettings()


def _cached_runs(params, settings):
    cache = {}

    def get(case, beta_deg):
        key = (case, float(beta_deg))
        if key not in cache:
            errors = rz.PAPER_CASES[case]()
            cache[key] = rz.simulate(params, errors, beta_deg * rz.DEG, settings)
        return cache[key]

    return get


@pytest.fixture(scope="session")
def runs(params, settings):
    """Lazy cache of default-settings simulations keyed by (case, beta_deg)."""
    return _cached_runs(params, settings)


@pytest.fixture(scope="session")
def qs_runs(params):
    """Lazy cache of default quasi-static solutions keyed by (case, beta_deg)."""
    return _cached_runs(params, rz.QuasiStaticSettings())


@pytest.fixture(scope="session")
def dyn_gradient(params):
    """``dyn_gradient(case, scale=1.0, metric="rms")``: the metric of the irregularity at
    15 deg and its gradient through diffeqsolve (a ``Sensitivity``) under ``scale`` times the
    paper's error ``case`` ("ideal": none), each computed once per worker: the sensitivity
    module's one compiled program (Tsit5 at constant steps, ``GRADIENT_SETTINGS``), whose run
    is ~1 min on a slow CI machine, shared by tests/test_sensitivity.py, test_quasistatic.py
    and test_robustness.py (the same states there).  Raises SimulationError if the solve
    fails."""
    import jax

    from rzeppa_jax import sensitivity

    done = {}

    def get(case, scale=1.0, metric="rms"):
        key = (case, float(scale), metric)
        if key not in done:
            errors = None if case == "ideal" else jax.tree.map(
                lambda x: scale * x, rz.PAPER_CASES[case]())
            done[key] = sensitivity.value_and_grad(params, errors, 15 * rz.DEG,
                                                   sensitivity.Metric(metric))
        return done[key]

    return get


# ----------------------------------------------------------------------------- report.html
def _chromium():
    import shutil

    return (os.environ.get("RZEPPA_CHROMIUM") or shutil.which("chromium")
            or shutil.which("chromium-browser"))


def _browser_or_skip():
    """The system Chromium's path, or skip with the reason; on CI (CI set) a missing browser
    fails instead, so a landing never passes without the report tests (issue 21)."""
    reason = None
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        reason = "playwright is not installed (pip install -e '.[test]')"
    if reason is None and _chromium() is None:
        reason = ("no Chromium to open report.html in (apt-get install chromium, or set "
                  "RZEPPA_CHROMIUM to its path)")
    if reason is not None:
        if os.environ.get("CI"):
            pytest.fail(f"CI must run the report tests in a real browser: {reason}")
        pytest.skip(reason)
    return _chromium()


def _json_entry(folder, ref):
    import json

    file, _, path = ref.partition("#")
    v = json.loads((folder / file).read_text())
    for key in path.split("."):
        v = v[int(key)] if isinstance(v, list) else v[key]
    return v


def _shown_equals(text, expected, scale):
    """Whether the page's number ``text`` is ``scale * expected`` rounded to the digits shown:
    within half a unit of its last digit (so a wrong number, unit or scale fails)."""
    import decimal
    import math

    if expected is None or (isinstance(expected, float) and math.isinf(expected)):
        return text in ("∞", "-∞")  # a failed sample ranks +inf (JSON null or Infinity)
    shown = decimal.Decimal(text.replace("−", "-"))
    half_ulp = decimal.Decimal(5) * decimal.Decimal(10) ** (shown.as_tuple().exponent - 1)
    return abs(float(shown) - scale * float(expected)) <= float(half_ulp) * (1 + 1e-9) + 1e-300


@pytest.fixture(scope="session")
def open_report():
    """open_report(folder) -> {"text", "answer", "refs"}: report.html of ``folder`` in headless
    Chromium, after asserting what issue 21 asks of every report: no console error or page
    error, every image decoded (natural width > 0), no request outside the file itself (each
    is also blocked), and every number that names its source (data-json) equal to the JSON's
    entry to the digits shown.  refs: the data-json sources in the answer sentence."""

    def run(folder):
        # checked at the call, not at set-up: a test's checks before it run without a browser
        chromium = _browser_or_skip()
        from playwright.sync_api import sync_playwright

        path = (folder / "report.html").resolve()
        url = path.as_uri()
        errors, outside = [], []
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=chromium, args=["--no-sandbox"])
            try:
                page = browser.new_page()
                page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
                page.on("pageerror", lambda e: errors.append(str(e)))

                def gate(route):
                    if route.request.url == url or route.request.url.startswith("data:"):
                        return route.continue_()
                    outside.append(route.request.url)
                    return route.abort()

                page.route("**/*", gate)
                page.on("request", lambda r: None if r.url == url or r.url.startswith("data:")
                        else outside.append(r.url))
                page.goto(url, wait_until="load")
                widths = page.evaluate(
                    "Promise.all(Array.from(document.images).map(i => i.decode().then("
                    "() => i.naturalWidth, () => 0)))")
                nums = page.evaluate(
                    "Array.from(document.querySelectorAll('[data-json]')).map(e => "
                    "[e.dataset.json, parseFloat(e.dataset.scale), e.textContent, "
                    "!!e.closest('#answer')])")
                text = page.inner_text("body")
                answer = page.inner_text("#answer")
            finally:
                browser.close()
        assert not errors, errors
        assert not outside, outside
        assert widths and all(w > 0 for w in widths), widths
        for ref, scale, shown, _ in nums:
            expected = _json_entry(folder, ref)
            assert _shown_equals(shown, expected, scale), (ref, shown, expected, scale)
        return {"text": text, "answer": answer, "refs": {r for r, _, _, a in nums if a}}

    return run


# ----------------------------------------------------------------------------- tutorials
def _tutorial_runner():
    """docs/tutorials/run.py, the script that runs a tutorial page's commands for the site."""
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parent.parent / "docs" / "tutorials" / "run.py"
    spec = importlib.util.spec_from_file_location("tutorial_runner", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="session")
def tutorial():
    """``tutorial(stem)``: run the tutorial page docs/tutorials/STEM.md once (its commands,
    as the page shows them, in docs/generated/, as the site's build needs them: .ci/run builds
    the site from these runs) and return docs/generated/, where its ``--out results/NAME``
    folders are.  A command exiting non-zero fails the test, with what it printed."""
    runner, done = _tutorial_runner(), {}

    def run(stem):
        if stem not in done:
            page = runner.DOCS / "tutorials" / f"{stem}.md"
            runner.prepare()
            if not runner.run_page(page):
                printed = "\n".join(p.read_text() for p in
                                    sorted((runner.GENERATED / stem).glob("*.txt")))
                pytest.fail(f"a command of {page.name} failed:\n{printed[-3000:]}")
            done[stem] = runner.GENERATED
        return done[stem]

    return run


def pytest_collection_modifyitems(config, items):
    """The tutorial pages first among the single tests: xdist (--dist loadgroup) hands out
    the groups first, largest first, then single tests in this order, so that a page's run
    (minutes: an allocation, a dynamic clearance run) is not the last thing a worker
    starts while the other waits."""
    items.sort(key=lambda item: 0 if item.path.name == "test_tutorials.py" else 1)


# ----------------------------------------------------------------------------- timing log
# RZEPPA_TEST_TIMES=1 (.ci/run sets it): a line per finished test as it finishes (on xdist's
# controller: the workers' reports), with the run's elapsed time, the worker and the test's
# setup + call + teardown time, so that a run cut off by CI's limit still says where its time
# went (pytest's --durations prints only at the end).  Each line also says how much of that
# was XLA compiling (JAX's backend-compile events in the worker: seconds and programs) and how
# many programs came from the compilation cache instead, so that a slow test says whether to
# cut its compiles or its runs.
_TIMES = {"t0": None, "config": None, "parts": {}, "compile": [0.0, 0, 0]}


def _on_duration(event, duration, **_):
    if event == "/jax/core/compile/backend_compile_duration":
        _TIMES["compile"][0] += duration
        _TIMES["compile"][1] += 1


def _on_event(event, **_):
    if event == "/jax/compilation_cache/cache_hits":
        _TIMES["compile"][2] += 1


def pytest_configure(config):
    import time

    _TIMES["t0"], _TIMES["config"] = time.monotonic(), config
    if os.environ.get("RZEPPA_TEST_TIMES"):
        jax.monitoring.register_event_duration_secs_listener(_on_duration)
        jax.monitoring.register_event_listener(_on_event)


@pytest.hookimpl(trylast=True)
def pytest_runtest_teardown(item):
    """The test's compile figures onto its teardown report (xdist sends them to the
    controller), counted from zero for the next test."""
    if os.environ.get("RZEPPA_TEST_TIMES"):
        item.user_properties.append(("compile", tuple(_TIMES["compile"])))
        _TIMES["compile"] = [0.0, 0, 0]


def pytest_runtest_logreport(report):
    if not os.environ.get("RZEPPA_TEST_TIMES"):
        return
    import time

    parts = _TIMES["parts"]
    parts[report.nodeid] = parts.get(report.nodeid, 0.0) + report.duration
    if report.when != "teardown":
        return
    worker = getattr(getattr(getattr(report, "node", None), "gateway", None), "id", "-")
    reporter = _TIMES["config"].pluginmanager.get_plugin("terminalreporter")
    comp = dict(report.user_properties).get("compile")
    comp = "" if comp is None else (f" (compile {comp[0]:.0f} s, {comp[1]} programs, "
                                    f"{comp[2]} cached)")
    line = (f"ci-time {time.monotonic() - _TIMES['t0']:6.0f} s {worker} "
            f"{parts.pop(report.nodeid):6.1f} s {report.nodeid}{comp}")
    if reporter is not None:
        reporter.ensure_newline()
        reporter.write_line(line)
