"""The documentation (README.md, docs/, mkdocs.yml) against the code, without building the
site or running the tutorials (``.ci/run`` does both: the tutorials in the suite's second
stage, tests/test_tutorials.py, then ``mkdocs build --strict``): the README's length and
quick start, every tutorial command a command line the CLI accepts, every file a page names
present, and the configuration page generated from the loader's table."""

from __future__ import annotations

import importlib.util
import re
import shlex
from pathlib import Path

import pytest

from rzeppa_jax import cli
from rzeppa_jax.config_template import reference

ROOT = Path(__file__).resolve().parent.parent
DOCS = ROOT / "docs"
QUICK_START = [
    'pip install . && rzeppa simulate --case flatness --beta 15 --out results/flatness_15deg',
    'pip install -e ".[test]" && python -m pytest -q',
]


def _load(path: Path, name: str):
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


RUNNER = _load(DOCS / "tutorials" / "run.py", "tutorial_runner")
PAGES = sorted(DOCS.rglob("*.md"))


def test_readme_is_short_and_keeps_the_two_command_quick_start():
    text = (ROOT / "README.md").read_text()
    assert len(text.splitlines()) <= 200  # the "at most ~200 lines"
    block = re.search(r"## Quick start.*?```bash\n(.*?)```", text, re.S).group(1)
    assert block.strip().splitlines() == QUICK_START


@pytest.mark.parametrize("page", RUNNER.pages(), ids=lambda p: p.stem)
def test_every_tutorial_command_is_one_the_cli_accepts(page, tmp_path):
    commands = RUNNER.commands(page)
    assert commands, f"{page.name} runs nothing"
    outs = []
    for line in commands:
        argv = shlex.split(line)[1:]
        args = cli.build_parser().parse_args(argv)  # exits 2 on a wrong flag
        if getattr(args, "config", None):
            assert (ROOT / args.config).is_file(), args.config
        outs.append(args.out)
        # the text the page includes and the figures it shows come from these commands
    text = page.read_text()
    for n in range(1, len(commands) + 1):
        assert f'--8<-- "{page.stem}/{n}.txt"' in text
    for img in re.findall(r"\]\(\.\./generated/(results/[^/]+)/[^)]+\)", text):
        assert img in outs, f"{page.name} shows a figure of {img}, which no command writes"


def _named_paths(text: str):
    """Repository files a page names in code spans or links (experiments/x.py,
    tests/x.py, examples/x.toml, rzeppa_jax/...)."""
    pat = r"(?:experiments|tests|examples|rzeppa_jax)/[\w/.-]+\.(?:py|toml|md)"
    return set(re.findall(pat, text))


@pytest.mark.parametrize("page", PAGES + [ROOT / "README.md"],
                         ids=lambda p: str(p.relative_to(ROOT)))
def test_every_file_a_page_names_exists(page):
    # a figure quoted in the docs names the benchmark or test it comes from: that source
    # must exist (a renamed script leaves no stale reference)
    text = page.read_text()
    for rel in _named_paths(text):
        assert (ROOT / rel).exists(), f"{page.name} names {rel}, which does not exist"
    for rel, name in re.findall(r"(tests/\w+\.py)::(\w+)", text):  # a test a figure cites
        assert f"def {name}(" in (ROOT / rel).read_text(), f"{page.name} cites {rel}::{name}"
    for link in re.findall(r"\]\(([^)#:]+\.(?:md|png))(?:#[^)]*)?\)", page.read_text()):
        target = (page.parent / link).resolve()
        if "generated/" in link:  # written when the site is built (docs/tutorials/run.py)
            continue
        assert target.exists(), f"{page.name} links {link}, which does not exist"


def test_configuration_page_is_written_from_the_loaders_table():
    hooks = _load(DOCS / "hooks.py", "docs_hooks")
    page = (DOCS / "configuration.md").read_text()
    assert hooks.PLACEHOLDER in page
    built = hooks.on_page_markdown(page, None, None, None)
    assert reference() in built and hooks.PLACEHOLDER not in built


def test_every_page_is_in_the_navigation():
    nav = (ROOT / "mkdocs.yml").read_text()
    listed = set(re.findall(r":\s+([\w/.-]+\.md)\s*$", nav, re.M))
    have = {str(p.relative_to(DOCS)) for p in PAGES if "generated" not in p.parts}
    assert listed == have


def test_the_tutorial_runner_fails_when_a_command_fails(tmp_path, monkeypatch):
    """CI fails with a tutorial: a command that exits non-zero makes the runner report
    failure (a bad value exits 2 before anything is compiled), and what it printed is kept
    for the page."""
    page = tmp_path / "broken.md"
    page.write_text("```bash\nrzeppa simulate --beta 99 --out results/broken\n```\n")
    monkeypatch.setattr(RUNNER, "GENERATED", tmp_path / "generated")
    monkeypatch.chdir(tmp_path)
    assert RUNNER.run_page(page) is False
    text = (tmp_path / "generated" / "broken" / "1.txt").read_text()
    assert text.startswith("$ rzeppa simulate --beta 99") and "articulation_deg = 99" in text
