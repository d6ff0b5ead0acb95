"""Run every tutorial's commands, as the pages show them, and keep what they print and write
for the site: ``python docs/tutorials/run.py [PAGE ...]`` (every page, or the pages named).

A tutorial page's commands are the lines starting with ``rzeppa `` inside its ```bash blocks.
Each runs in this process through the command line's entry point (``rzeppa_jax.cli.main``,
so later commands reuse the programs earlier ones compiled), with ``docs/generated/`` as the
working directory: ``--out results/NAME`` lands in ``docs/generated/results/NAME``, where the
page's figures point, and ``examples/`` is the repository's.  What a command prints (stdout
and stderr, in order) goes to ``docs/generated/PAGE/N.txt``, which the page includes.  A
command that exits non-zero fails the run (exit code 1), so CI fails with it.

CI runs the pages from its test suite's second stage (``tests/test_tutorials.py``: each page
once, through ``run_page``, and the tests check what the runs wrote), then builds the site.
"""

from __future__ import annotations

import contextlib
import io
import re
import shlex
import shutil
import sys
import time
from pathlib import Path

DOCS = Path(__file__).resolve().parents[1]
ROOT = DOCS.parent
GENERATED = DOCS / "generated"
FENCE = re.compile(r"^```bash\n(.*?)^```", re.S | re.M)


def commands(page: Path) -> list[str]:
    """The ``rzeppa ...`` lines of a page's ```bash blocks, in order."""
    return [line.strip() for block in FENCE.findall(page.read_text())
            for line in block.splitlines() if line.strip().startswith("rzeppa ")]


def pages() -> list[Path]:
    return sorted(p for p in (DOCS / "tutorials").glob("*.md"))


def prepare() -> None:
    """``docs/generated/`` with its link to the repository's ``examples/`` (the pages'
    commands name ``examples/...`` from there).  Several processes may call it at once (the
    test suite's two workers run pages side by side)."""
    GENERATED.mkdir(exist_ok=True)
    link = GENERATED / "examples"
    try:
        link.symlink_to(ROOT / "examples", target_is_directory=True)
    except FileExistsError:
        pass


def run_page(page: Path) -> bool:
    """Run one page's commands in ``docs/generated/`` (the working directory is restored
    after), their output kept for the page; True if every command exited 0."""
    from rzeppa_jax import cli

    out = GENERATED / page.stem
    shutil.rmtree(out, ignore_errors=True)
    out.mkdir(parents=True)
    with contextlib.chdir(GENERATED):
        return _run_commands(page, out, cli)


def _run_commands(page: Path, out: Path, cli) -> bool:
    ok = True
    for n, line in enumerate(commands(page), 1):
        argv = shlex.split(line)[1:]
        for i, a in enumerate(argv[:-1]):  # a fresh output folder per build
            if a == "--out":
                shutil.rmtree(GENERATED / argv[i + 1], ignore_errors=True)
        buf = io.StringIO()
        t0 = time.perf_counter()
        with contextlib.redirect_stdout(buf), contextlib.redirect_stderr(buf):
            try:
                code = cli.main(argv)
            except SystemExit as e:  # argparse
                code = e.code
        wall = time.perf_counter() - t0
        text = f"$ {line}\n{buf.getvalue().rstrip()}\n"
        (out / f"{n}.txt").write_text(text)
        print(f"[{page.stem} {n}] exit {code}, {wall:.1f} s: {line}", flush=True)
        if code != 0:
            print(text, file=sys.stderr)
            ok = False
    return ok


def main(argv=None) -> int:
    names = sys.argv[1:] if argv is None else list(argv)
    prepare()
    chosen = [p for p in pages() if not names or p.stem in names]
    ok = all([run_page(p) for p in chosen])
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
