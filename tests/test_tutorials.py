"""Every tutorial page run as the site shows it (issue 23), in the suite's second stage.

Each page's commands run once, through ``docs/tutorials/run.py`` (the ``tutorial`` fixture),
into ``docs/generated/``, from which ``.ci/run`` then builds the site.  Two pages are run by
the tests that check their results in depth, so that their long command runs once in CI, not
once for the site and once more for the test: ``paper-study`` (``rzeppa reproduce --quick``)
by tests/test_reproduce.py, ``which-tolerance`` (``rzeppa sensitivity``) by
tests/test_sensitivity.py.  The others run here, each test checking that every output file
its page shows (figures, included command output, included sections) was written."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
TUTORIALS = ROOT / "docs" / "tutorials"
# page -> the test module that runs it (with ``tutorial("<page>")``) and checks its results
ELSEWHERE = {"paper-study": "test_reproduce.py", "which-tolerance": "test_sensitivity.py"}
HERE = ("allocation", "clearance", "one-joint", "population")

_LINK = re.compile(r"\]\(\.\./generated/([^)\s]+)\)")
_SNIPPET = re.compile(r'^--8<-- "([^"]+)"', re.M)
_SECTION = re.compile(r"<!-- section (\S+) \|")


def shown_outputs(page: Path) -> list[str]:
    """The files under docs/generated/ that a page shows: its figures (``../generated/...``
    links), the command output it includes (``--8<-- "PAGE/N.txt"``; the repository's
    ``examples/...`` are not outputs) and the sections of result files it includes."""
    text = page.read_text()
    snippets = [s for s in _SNIPPET.findall(text) if not s.startswith("examples/")]
    return _LINK.findall(text) + snippets + _SECTION.findall(text)


def test_every_page_is_run_by_exactly_one_test():
    """No page goes unrun in CI, none runs twice: the pages are this module's plus the ones
    named in ELSEWHERE, and each of those modules does run its page."""
    pages = sorted(p.stem for p in TUTORIALS.glob("*.md"))
    assert sorted(HERE + tuple(ELSEWHERE)) == pages
    assert not set(HERE) & set(ELSEWHERE)
    for stem, module in ELSEWHERE.items():
        assert f'tutorial("{stem}")' in (ROOT / "tests" / module).read_text(), (stem, module)


def test_shown_outputs_reads_every_kind_of_reference():
    """The parser the tests below rely on finds each kind of reference a page has (it would
    otherwise check nothing and pass)."""
    out = shown_outputs(TUTORIALS / "paper-study.md")
    assert "paper-study/1.txt" in out
    assert "results/paper-study/results.md" in out
    assert "results/paper-study/flatness_irregularity.png" in out
    assert not any(o.startswith("examples/") for o in shown_outputs(TUTORIALS / "clearance.md"))


@pytest.mark.slow  # stage 2: each page's commands (simulations, a population, an allocation)
@pytest.mark.parametrize("stem", HERE)
def test_tutorial_runs_and_writes_what_its_page_shows(tutorial, stem):
    generated = tutorial(stem)
    shown = shown_outputs(TUTORIALS / f"{stem}.md")
    assert shown, stem  # every page shows something of its run
    missing = [f for f in shown if not (generated / f).is_file()]
    assert not missing, missing
    for f in shown:
        if f.endswith(".png"):  # a drawn figure, not an empty canvas
            assert (generated / f).stat().st_size > 10_000, f
