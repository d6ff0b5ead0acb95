"""The command line: a real run writes what it promises; bad input exits 2 with one line."""

import json
import sys
import warnings

import numpy as np
import pytest

import rzeppa_jax as rz
from rzeppa_jax import _stored, cli, config
from rzeppa_jax.limits import CONTACT_NAMES


def test_simulate_writes_summary_and_figure(tmp_path, runs, monkeypatch):
    runs("ideal", 0.0)  # compiled program shared with the physics tests
    cfg = tmp_path / "study.toml"
    cfg.write_text("[joint]\narticulation_deg = 0.0\n[errors]\ncase = \"ideal\"\n")
    out = tmp_path / "out"
    programs, compiled = [], _stored.compiled
    monkeypatch.setattr(_stored, "compiled",
                        lambda *a, **k: programs.append(compiled(*a, **k)) or programs[-1])
    assert cli.main(["simulate", "--config", str(cfg), "--out", str(out), "--quiet"]) == 0
    # the run loaded the trace that the fixture's simulate() stored (the suite's compilation
    # cache is on): a second run of the command traces nothing (tests/test_stored.py: the
    # same numbers to the bit)
    assert [p.source for p in programs] == ["loaded"]
    s = json.loads((out / "summary.json").read_text())
    for key in [
        "beta_deg", "ripple_peak_to_peak", "ripple_harmonics", "omega_out_mean_rpm",
        "input_torque_mean_Nm", "inner_moment_inplane_mean_Nm", "outer_moment_inplane_mean_Nm",
        "compile_time_s", "run_time_s", "solver_steps",
    ]:
        assert key in s
    assert len(s["ripple_harmonics"]) == 13  # orders 0..12
    # the default solver="auto", resolved and recorded: the paper's joint takes the explicit
    # Tsit5 (its contact modes oscillate, tests/test_integrators.py)
    assert s["integrator"] == "tsit5"
    # beta = 0: rigid rotation at 1000 rpm, full torque through, no secondary moment
    assert abs(s["omega_out_mean_rpm"] - 1000.0) < 1e-6
    assert abs(s["input_torque_mean_Nm"] - 50.0) < 1e-3
    assert abs(s["inner_moment_inplane_mean_Nm"]) < 1e-6
    assert (out / "revolution.png").stat().st_size > 10_000
    run = json.loads((out / "run.json").read_text())
    assert run["config"]["joint"]["articulation_deg"] == 0.0
    # never silently overwrite a run
    assert cli.main(["simulate", "--config", str(cfg), "--out", str(out), "--quiet"]) == 2


@pytest.mark.parametrize(
    "toml, message",
    [
        ("[joint]\narticulaton_deg = 5\n", "did you mean 'articulation_deg'"),
        ("[joint]\narticulation_deg = 22\n",
         "articulation_deg = 22: out of range for groove_inclination_deg = 10.0; allowed: [0, 20)"),
        ("[joint]\nball_radius_mm = -4\n", "ball_radius_mm = -4: out of range; allowed: (0, 1000) mm"),
        ("[errors]\ncage_flatness_mm = [0.1, 0.2]\n", "= [0.1, 0.2]: not a list of 6; allowed: a list of 6 numbers"),
        ("[errors]\ninner_groove_radius_mm = [9, 0, 0, 0, 0, 0]\n", "[9, 0, 0, 0, 0, 0]: out of range; allowed: a list of 6 numbers in [-5, 5] mm"),
        ("[solver]\nintegrator = \"euler\"\n", "allowed: auto, dopri8"),
        ("[solver]\nmethod = \"static\"\n", "allowed: dynamic, quasistatic"),
        ("[jiont]\n", "unknown section [jiont]; did you mean 'joint'"),
        ("[joint\n", "is not valid TOML"),
        ("[tolerances]\ncage_flatness_mm = -0.2\n",
         "[tolerances] cage_flatness_mm = -0.2: out of range; allowed: one number or a list of 6, "
         "each in [0, 5] mm"),
        ("[tolerances]\ncage_flat_mm = 0.2\n", "did you mean 'cage_flatness_mm'"),
        ("[tolerances]\ndistribution = \"gauss\"\n", "allowed: uniform, normal"),
        ("[tolerances]\ninner_groove_radius_mm = [1, 2]\n", "a list of 6"),
        ("[contact]\nmodel = \"hertz\"\n", "[contact] model = 'hertz'; allowed: paper, clearance"),
        ("[contact]\nradial_clearance_mm = 0.02\n", 'radial_clearance_mm = 0.02: a key of the clearance model; allowed: only with model = '
         '"clearance"'),
        ("[contact]\nmodel = \"clearance\"\nradial_clearance_mm = -0.01\n",
         "[contact] radial_clearance_mm = -0.01: out of range; allowed: [0, 1) mm"),
        ("[contact]\nmodel = \"clearance\"\nconformity = 0.98\n",
         "[contact] conformity = 0.98: out of range; allowed: (1, 1.5)"),
        ("[contact]\nmodel = \"clearance\"\nwindow_clearence_mm = 0.01\n",
         "did you mean 'window_clearance_mm'"),
    ],
)
def test_bad_config_exits_2_with_one_line(tmp_path, capsys, toml, message):
    cfg = tmp_path / "bad.toml"
    cfg.write_text(toml)
    code = cli.main(["simulate", "--config", str(cfg), "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert message in err
    assert "\n" not in err and "Traceback" not in err


def test_init_config_template_round_trips(capsys):
    assert cli.main(["init-config"]) == 0
    text = capsys.readouterr().out
    import tomllib

    study = config.resolve(tomllib.loads(text))
    assert study.case == "ideal"
    assert abs(study.beta - 15.0 * 3.141592653589793 / 180) < 1e-15
    assert float(study.params.torque) == 50.0


def test_quasistatic_method_writes_the_same_summary(tmp_path, qs_runs):
    """`--method quasistatic` writes the same summary keys, from the same program that the
    quasi-static tests use (its figures are those of qs_runs exactly)."""
    ref = qs_runs("flatness", 15.0)
    out = tmp_path / "qs"
    argv = ["simulate", "--method", "quasistatic", "--case", "flatness", "--beta", "15",
            "--out", str(out), "--quiet"]
    assert cli.main(argv) == 0
    s = json.loads((out / "summary.json").read_text())
    dyn_keys = set(cli.summarize(ref, config.resolve().params, 0.0, 0.0))
    assert set(s) - {"case"} == dyn_keys
    assert s["method"] == "quasistatic"
    from rzeppa_jax import metrics

    amp = metrics.order_amplitudes(ref.irregularity, ref.samples_per_revolution)
    assert abs(s["ripple_harmonics"][2] / float(amp[2]) - 1) < 1e-12  # same numbers
    assert (out / "revolution.png").stat().st_size > 10_000


class _Terminal:
    """stderr as a terminal (isatty) that keeps what is written."""

    def __init__(self, tty=True):
        self.text, self.tty = [], tty

    def write(self, s):
        self.text.append(s)

    def flush(self):
        pass

    def isatty(self):
        return self.tty


@pytest.mark.parametrize("tty, quiet, cache, shown", [
    (True, False, False, True), (True, True, False, False), (False, False, False, False),
    (True, False, True, False)])
def test_simulate_progress_bar_only_in_a_terminal(tmp_path, monkeypatch, tty, quiet, cache,
                                                  shown):
    """The dynamic integration gets its progress meter (diffrax.TqdmProgressMeter: a bar
    with the time left) in a terminal, never in a log or with --quiet, and not with the
    compilation cache on (the bar is a host callback in the program: JAX would not store
    it).  The solve itself is stubbed here: the meter is diffrax's (shown working in the slow
    test below)."""
    import importlib
    import sys

    from rzeppa_jax.cli import simulate as cli_simulate

    simulate = importlib.import_module("rzeppa_jax.simulate")  # the module, not the function
    monkeypatch.setattr(cli_simulate, "_caching", lambda: cache)
    seen = {}

    def stub(params, errors, beta, settings):
        seen["progress"] = settings.progress
        raise simulate.SimulationError("stub: not run")

    monkeypatch.setattr(simulate, "timed_simulate", stub)
    monkeypatch.setattr(sys, "stderr", _Terminal(tty))
    argv = ["simulate", "--out", str(tmp_path / "o")] + (["--quiet"] if quiet else [])
    assert cli.main(argv) == 1  # the stub's failure, reported
    assert seen["progress"] is shown


@pytest.mark.slow  # a program of its own (~40 s compile with Tsit5)
def test_simulate_progress_bar_reaches_the_end(tmp_path, monkeypatch):
    import sys

    from rzeppa_jax.cli import simulate as cli_simulate

    term = _Terminal()
    monkeypatch.setattr(sys, "stderr", term)
    monkeypatch.setattr(cli_simulate, "_caching", lambda: False)  # the bar: cache off only
    assert cli.main(["simulate", "--solver", "tsit5", "--beta", "15", "--out",
                     str(tmp_path / "o")]) == 0
    text = "".join(term.text)
    assert "100.00%" in text and "<" in text, text[-500:]


@pytest.mark.parametrize("settings", [rz.SolverSettings(), rz.QuasiStaticSettings(),
                                      rz.SolverSettings(fixed_steps=1024, checkpoints=8)])
def test_settings_record_is_json(settings):
    """run.json / results.json record every field of the solution path: the dynamic path's
    None fields (checkpoints, fixed_steps) once broke ``rzeppa reproduce`` at its very end
    (float(None)); the record must survive a JSON round trip with every value as given."""
    import json

    from rzeppa_jax.cli._common import settings_record

    rec = json.loads(json.dumps(settings_record(settings)))
    for k, v in rec.items():
        want = getattr(settings, k)
        assert v == (want if want is None or isinstance(want, (bool, str)) else float(want)), k


def test_progress_line_names_what_was_simulated(tmp_path, capsys, qs_runs):
    """Issue 20: a study file with its own errors (case left at its default, "ideal") is not
    announced as the ideal joint; the paper's preset is announced by its name."""
    qs_runs("ideal", 15.0)  # the default quasi-static program, shared with other tests
    cfg = tmp_path / "study.toml"
    cfg.write_text("[errors]\ncage_flatness_mm = [0.1, 0, 0, 0, 0, 0]\n"
                   "[solver]\nmethod = \"quasistatic\"\n")
    assert cli.main(["simulate", "--config", str(cfg), "--out", str(tmp_path / "a"),
                     "--no-report"]) == 0
    err = capsys.readouterr().err
    assert "simulating joint with the study file's errors, beta = 15 deg" in err
    assert "ideal joint" not in err
    assert not (tmp_path / "a" / "report.html").exists()  # --no-report
    assert cli.main(["simulate", "--case", "flatness", "--method", "quasistatic", "--out",
                     str(tmp_path / "b"), "--no-report"]) == 0
    assert "simulating flatness joint, beta = 15 deg" in capsys.readouterr().err


# Issue 20: inputs the model accepts but cannot answer physically.  Hertz pressure past ISO
# 76's static limit (4,200 MPa) is a warning on stderr (also under --quiet), in summary.json
# and in the report, naming the contact and the value.
BAD_JOINTS = {
    # an inner groove radius error of 3 mm on groove 0 (ten times the paper's): the ball is
    # forced 3 mm into its springs, 2.8 MN; under the paper's own Roark law 13,300 MPa
    "inner_groove_radius_3mm_15deg": ("inner_groove_radius_mm = [3.0, 0, 0, 0, 0, 0]", 15.0),
    # the paper's flatness pattern scaled to 2 mm at 19.9 deg (near the 20 deg limit):
    # 250 kN on a groove spring and 15,000 MPa at a cage window
    "flatness_2mm_19.9deg": ("cage_flatness_mm = [{}]", 19.9),
}


@pytest.mark.parametrize("name", sorted(BAD_JOINTS))
def test_pressure_past_the_static_limit_is_a_warning(tmp_path, capsys, qs_runs, name):
    qs_runs("ideal", 15.0)  # the default quasi-static program, shared with other tests
    line, beta = BAD_JOINTS[name]
    flat = np.asarray(rz.paper_flatness().cage_flatness) / rz.MM * 10.0
    cfg = tmp_path / "study.toml"
    cfg.write_text(f"[joint]\narticulation_deg = {beta}\n[errors]\n"
                   + line.format(", ".join(repr(float(x)) for x in flat))
                   + "\n[solver]\nmethod = \"quasistatic\"\n")
    assert cli.main(["simulate", "--config", str(cfg), "--out", str(tmp_path / "o"),
                     "--quiet", "--no-report"]) == 0
    err = capsys.readouterr().err.strip().splitlines()
    s = json.loads((tmp_path / "o" / "summary.json").read_text())
    print(name, s["peak_contact_pressure_by_contact_MPa"])
    # the limit is passed by 40 % or more (Hertz p ~ F^(1/3): forces of 3x the limit's)
    assert s["peak_contact_pressure_MPa"] > 1.4 * 4200
    assert s["pressure_warnings"] and len(err) == len(s["pressure_warnings"])
    for w, e in zip(s["pressure_warnings"], err):
        assert e == f"rzeppa: warning: {w}"
        kind = next(k for k, v in s["peak_contact_pressure_by_contact_MPa"].items()
                    if f"{v:.0f} MPa" in w)  # names the value ...
        assert f"at the {CONTACT_NAMES[kind]} contact" in w and "ISO 76: 4200 MPa" in w


def test_paper_cases_pressure_against_the_static_limit(qs_runs, params):
    """The paper's cases at 15 deg (printed): the ideal joint and the inclination error stay
    well below the limit (a warning there would be a false alarm); the two cases that force
    the zero-clearance springs are at or past it, as the clearance model says too (docs/guides/clearance.md,
    "Peak contact pressure"): the shallow inner groove (+0.3 mm, an 88 kN interference) reaches
    4,203 MPa under the paper's law (4,911 MPa in the clearance model) and the flatness case
    4,634 MPa at a cage window (the windows of a zero-clearance cage offset by up to 0.2 mm)."""
    from rzeppa_jax import study

    got = {}
    for case in ("ideal", "groove_inclination", "groove_radius", "flatness"):
        rec = study.pressure_record(params, qs_runs(case, 15.0).obs)
        got[case] = rec
        print(case, rec["peak_contact_pressure_by_contact_MPa"], rec["pressure_warnings"])
    # below by a factor 1.5 or more (Hertz p ~ F^(1/3): 3.4x in force), not marginal
    for case in ("ideal", "groove_inclination"):
        assert got[case]["peak_contact_pressure_MPa"] < 4200 / 1.5
        assert got[case]["pressure_warnings"] == []
    # the flatness case's window: 10 % past (4 kN against the 3.1 kN of the limit): a real
    # excess, not the round-off of the pressure model
    assert got["flatness"]["peak_contact_pressure_by_contact_MPa"]["cage_window"] > 4200 * 1.05
    assert any("cage window" in w for w in got["flatness"]["pressure_warnings"])


def test_a_closed_pipe_ends_the_command_quietly(monkeypatch, capsys):
    """`rzeppa check study.toml | head`: when the reader goes away, the command stops with
    exit code 1 and no traceback (it raised BrokenPipeError from json.dump before)."""

    class _Closed:
        def write(self, text):
            raise BrokenPipeError(32, "Broken pipe")

        def flush(self):
            pass

    monkeypatch.setattr(sys, "stdout", _Closed())
    assert cli.main(["init-config"]) == 1
    assert "Traceback" not in capsys.readouterr().err


def test_a_warning_during_a_command_is_one_line_on_stderr(tmp_path, monkeypatch, capsys):
    """A warning the package raises while a command runs (e.g. a joint solved again on the
    quasi-static fallback) reaches the user as one ``rzeppa: warning:`` line, as the
    command's own messages, not Python's file-and-line display; and the interpreter's own
    display is back once the command returns."""
    real = config.load

    def load(path):
        warnings.warn("the batched engine did not converge", RuntimeWarning)
        return real(path)

    monkeypatch.setattr(config, "load", load)
    study = tmp_path / "study.toml"
    study.write_text("[joint]\narticulation_deg = 15\n")
    before = warnings.showwarning
    assert cli.main(["check", str(study), "--quiet"]) == 0
    err = capsys.readouterr().err
    assert err == "rzeppa: warning: the batched engine did not converge\n"
    assert warnings.showwarning is before
