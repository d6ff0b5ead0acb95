"""Every subcommand runs from the example studies in examples/ (issue 8), at reduced sizes
(flags override the file), and writes what it promises."""

import json
from pathlib import Path

import pytest

from rzeppa_jax import cli, config

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"


@pytest.mark.parametrize("name", ["paper_flatness.toml", "montecarlo_paper_tolerances.toml",
                                  "allocation.toml"])
def test_examples_load(name):
    study = config.load(EXAMPLES / name)
    assert study.resolved["joint"]["articulation_deg"] == 15.0


def test_example_paper_case_simulates(tmp_path, qs_runs):
    """The paper's flatness case from its file; --method quasistatic keeps CI short (the
    file's dynamic path is what the README's quick start runs)."""
    qs_runs("flatness", 15.0)  # the default quasi-static program, shared with other tests
    out = tmp_path / "sim"
    assert cli.main(["simulate", "--config", str(EXAMPLES / "paper_flatness.toml"),
                     "--method", "quasistatic", "--out", str(out), "--quiet"]) == 0
    s = json.loads((out / "summary.json").read_text())
    # the flatness case at 15 deg has max |r| 0.075 % (README, "Reproducing"), so ~0.15 %
    # peak to peak; a factor 3 either way catches a wrong case or units, not model detail
    assert 0.5e-3 < s["ripple_peak_to_peak"] < 3e-3
    assert (out / "revolution.png").stat().st_size > 10_000
    assert json.loads((out / "run.json").read_text())["config"]["errors"]


def test_example_montecarlo_runs(tmp_path):
    out = tmp_path / "mc"
    # chunks of 4: the batch program of tests/test_montecarlo.py (compiled once, or loaded
    # from the shared compilation cache)
    assert cli.main(["montecarlo", "--config", str(EXAMPLES / "montecarlo_paper_tolerances.toml"),
                     "--n", "16", "--chunk-size", "4", "--out", str(out), "--quiet"]) == 0
    s = json.loads((out / "montecarlo.json").read_text())
    assert s["n"] == 16 and s["n_failed"] == 0
    assert s["tolerances"]["cage_flatness_mm"] == [0.2] * 6
    # the paper's tolerances at 15 deg: mean p-p 0.103 % over 1000 samples (README); 16
    # samples give it within ~+-15 %
    assert 0.07 < s["statistics"]["mean"] < 0.14


@pytest.mark.xdist_group("allocation")
def test_example_allocation_runs(tmp_path):
    out = tmp_path / "al"
    args = ["allocate", "--config", str(EXAMPLES / "allocation.toml"), "--beta", "15",
            "--percentile", "80", "--samples", "16", "--confidence", "0.9",
            "--verify-samples", "16", "--max-iter", "3", "--out", str(out), "--quiet"]
    assert cli.main(args) == 0
    rep = json.loads((out / "allocation.json").read_text())
    # the file's bounds and cost coefficients reached the problem
    rows = {r["name"]: r for r in rep["tolerances"]}
    assert rows["inner_groove_radius_mm"]["upper"] == 0.8
    assert rows["cage_flatness_mm"]["cost_model"]["b"] == 0.1
    assert rep["problem"]["percentile"] == 80.0
    md = (out / "allocation.md").read_text()
    assert "ISO 2768-1 class" in md and "fresh samples" in md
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
