"""Every subcommand runs from the example studies in examples/ (issue 8), at reduced sizes
(flags override the file), and writes what it promises."""

import json
from pathlib import Path

import pytest

from rzeppa_jax import cli, config

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"


@pytest.mark.parametrize("name", sorted(p.name for p in EXAMPLES.glob("*.toml")))
def test_examples_load(name):
    study = config.load(EXAMPLES / name)
    assert study.resolved["joint"]["articulation_deg"] == 15.0


def test_example_paper_case_simulates(tmp_path, qs_runs):
    """The paper's flatness case from its file; --method quasistatic keeps CI short (the
    file's dynamic path is what the README's quick start runs)."""
    out = _simulate_example(tmp_path, qs_runs)
    s = json.loads((out / "summary.json").read_text())
    # the flatness case at 15 deg has max |r| 0.075 % (docs/validation.md, "Reproducing"), so ~0.15 %
    # peak to peak; a factor 3 either way catches a wrong case or units, not model detail
    assert 0.5e-3 < s["ripple_peak_to_peak"] < 3e-3
    assert (out / "revolution.png").stat().st_size > 10_000
    assert json.loads((out / "run.json").read_text())["config"]["errors"]


def _simulate_example(tmp_path, qs_runs):
    """The example study on the quasi-static path, into tmp_path/sim (exit code checked)."""
    qs_runs("flatness", 15.0)  # the default quasi-static program, shared with other tests
    out = tmp_path / "sim"
    code = cli.main(["simulate", "--config", str(EXAMPLES / "paper_flatness.toml"),
                     "--method", "quasistatic", "--out", str(out), "--quiet"])
    assert code == 0
    return out


def test_example_paper_case_report(tmp_path, qs_runs, open_report):
    """Issue 21 for a simulation: report.html written by default and sound in a browser, the
    answer quoting the JSON's peak-to-peak and the secondary-torque balance."""
    out = _simulate_example(tmp_path, qs_runs)
    page = open_report(out)
    assert "The output speed ripples by" in page["answer"]
    assert {"summary.json#ripple_peak_to_peak", "summary.json#secondary_torque_Nm",
            "summary.json#inner_moment_inplane_mean_Nm"} <= page["refs"]
    # the example's errors are the paper's flatness case, and the page names it
    assert "the paper's flatness error case" in page["text"]
    assert "Run manifest" in page["text"] and "cage_flatness_mm" in page["text"]
    # every figure embedded as SVG (vector: sharp when zoomed or printed)
    html = (out / "report.html").read_text()
    assert html.count('src="data:image/svg+xml;base64,') == 1 and "<script" not in html


def test_report_escapes_user_text_and_rewrites_from_the_cli(tmp_path, qs_runs, open_report):
    """A string from the user (here the case name in run.json, as a study file could set) is
    escaped, never markup; ``rzeppa report DIR --out FILE`` writes the same page."""
    import shutil

    src = _simulate_example(tmp_path / "a", qs_runs)
    dst = tmp_path / "evil"
    shutil.copytree(src, dst)
    run = json.loads((dst / "run.json").read_text())
    run["command"] = "rzeppa simulate --out '<script>alert(1)</script><img src=x>'"
    (dst / "run.json").write_text(json.dumps(run))
    assert cli.main(["report", str(dst)]) == 0
    html = (dst / "report.html").read_text()
    assert "<script>alert(1)" not in html and "&lt;script&gt;alert(1)&lt;/script&gt;" in html
    page = open_report(dst)  # also: the injected <img src=x> would be a request and an error
    assert "<script>alert(1)</script>" in page["text"]  # shown as text, verbatim
    # a contact past ISO 76's static limit (4,200 MPa) is a warning above the numbers, naming
    # the contact and the value (summary.json edited as a clearance-model run writes it)
    s = json.loads((dst / "summary.json").read_text())
    s["peak_contact_pressure_MPa"] = 5123.0
    s["peak_contact_pressure_by_contact_MPa"] = {"inner_flank": 5123.0, "cage_window": 900.0}
    (dst / "summary.json").write_text(json.dumps(s))
    assert cli.main(["report", str(dst)]) == 0
    head = open_report(dst)["text"].split("Key numbers")[0].replace("\xa0", " ")  # nbsp
    assert "inner-ring flank contact, 5123 MPa" in head and "ISO 76" in head
    assert "cage window" not in head  # 900 MPa: below the limit, no warning
    assert cli.main(["report", str(src), "--out", str(tmp_path / "copy.html")]) == 0
    # an --out that cannot be written is a usage error (one line, exit 2), not a traceback
    assert cli.main(["report", str(src), "--out", str(tmp_path / "no" / "r.html")]) == 2
    strip = lambda h: "\n".join(ln for ln in h.splitlines() if "page written" not in ln)  # noqa: E731
    assert strip((tmp_path / "copy.html").read_text()) == strip((src / "report.html").read_text())


@pytest.mark.xdist_group("montecarlo")  # the chunk program of tests/test_montecarlo.py
@pytest.mark.slow  # stage 2: the CLI's chunk program and a browser (~2.5 min cold)
def test_example_montecarlo_runs(tmp_path, open_report):
    out = tmp_path / "mc"
    # chunks of 4: the batch program of tests/test_montecarlo.py (compiled once, or loaded
    # from the shared compilation cache)
    assert cli.main(["montecarlo", "--config", str(EXAMPLES / "montecarlo_paper_tolerances.toml"),
                     "--n", "16", "--chunk-size", "4", "--target", "0.1", "--out", str(out),
                     "--quiet"]) == 0
    s = json.loads((out / "montecarlo.json").read_text())
    assert s["n"] == 16 and s["n_failed"] == 0
    assert s["tolerances"]["cage_flatness_mm"] == [0.2] * 6
    # the paper's tolerances at 15 deg: mean p-p 0.103 % over 1000 samples (docs/guides/montecarlo.md); 16
    # samples give it within ~+-15 %
    assert 0.07 < s["statistics"]["mean"] < 0.14
    # issue 21: report.html, the answer giving the percentiles, their interval and the share
    # above target, each equal to montecarlo.json's
    page = open_report(out)
    need = {f"montecarlo.json#statistics.percentiles.{k}.value" for k in ("P50", "P95", "P99")}
    need |= {"montecarlo.json#statistics.fraction_above_target.value",
             "montecarlo.json#statistics.percentiles.P99.ci.1"}
    assert need <= page["refs"], need - page["refs"]
    assert "Of 16 joints made within these tolerances" in page["answer"]
    # 16 samples are too few for contributions: the page says so instead of a figure
    assert "need more than 72 samples" in page["answer"]
    assert "Warnings" not in page["text"]  # nothing failed (n_failed == 0 above)
    # a run with failed samples: the warning stands out above the numbers (the JSON edited,
    # as a run with failures would have written it; the forced failure itself is
    # tests/test_montecarlo.py's)
    import shutil

    bad = tmp_path / "failed"
    shutil.copytree(out, bad)
    s = json.loads((bad / "montecarlo.json").read_text())
    s["n_failed"] = 2
    (bad / "montecarlo.json").write_text(json.dumps(s))
    assert cli.main(["report", str(bad)]) == 0
    page = open_report(bad)
    head = page["text"].split("Key numbers")[0]
    assert "Warnings" in head and "2 of 16 joints did not converge" in head


@pytest.mark.xdist_group("allocation")
@pytest.mark.slow  # stage 2: the allocation's value-and-gradient program (~1.5 min cold)
def test_example_allocation_runs(tmp_path, open_report):
    out = tmp_path / "al"
    args = ["allocate", "--config", str(EXAMPLES / "allocation.toml"), "--beta", "15",
            "--percentile", "80", "--samples", "16", "--confidence", "0.9",
            "--verify-samples", "20", "--max-iter", "3", "--out", str(out), "--quiet"]
    assert cli.main(args) == 0
    rep = json.loads((out / "allocation.json").read_text())
    # the file's bounds and cost coefficients reached the problem
    rows = {r["name"]: r for r in rep["tolerances"]}
    assert rows["inner_groove_radius_mm"]["upper"] == 0.8
    assert rows["cage_flatness_mm"]["cost_model"]["b"] == 0.1
    assert rep["problem"]["percentile"] == 80.0
    md = (out / "allocation.md").read_text()
    assert "ISO 2768-1 class" in md and "fresh joints" in md
    for name in ("convergence.png", "histogram.png"):
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert (out / name).stat().st_size > 10_000
    assert json.loads((out / "run.json").read_text())["command"].startswith("rzeppa")
    # --resume on the finished run replays every model evaluation from out/checkpoint (no
    # new one) and writes the same allocation: the run is reproducible from its files
    first = json.loads((out / "allocation.json").read_text())
    stored = sorted((out / "checkpoint").glob("eval_*.npz"))
    assert stored and first["evaluations_from_checkpoint"] == 0  # kept as they completed
    assert cli.main(args + ["--resume"]) == 0
    again = json.loads((out / "allocation.json").read_text())
    assert sorted((out / "checkpoint").glob("eval_*.npz")) == stored  # none new
    assert again["evaluations_from_checkpoint"] >= len(stored)
    for key in ("tolerances", "cost", "verification", "history"):
        assert again[key] == first[key], key
    # issue 21: report.html with the tolerances for the drawing, the cost against the
    # baseline and whether the target holds on fresh joints, with its interval
    page = open_report(out)
    rep = again
    need = {f"allocation.json#tolerances.{i}.tolerance" for i in range(len(rep["tolerances"]))}
    need |= {"allocation.json#cost_ratio_to_baseline", "allocation.json#problem.target_pct"}
    g = max(range(len(rep["verification"])), key=lambda i: rep["verification"][i]["ci95_pct"][1])
    need |= {f"allocation.json#verification.{g}.percentile_pct",
             f"allocation.json#verification.{g}.ci95_pct.1"}
    assert need <= page["refs"], need - page["refs"]
    assert "Put on the drawing" in page["answer"]
    verdict = "holds" if rep["target_holds_on_fresh_sample"] else "does NOT hold"
    assert f"The target {verdict} on 20 fresh joints" in page["answer"]
    # three iterations cannot converge: the page says so where it stands out
    assert rep["converged"] or "did not converge" in page["text"].split("Key numbers")[0]
