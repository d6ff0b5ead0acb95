"""Run every tutorial's commands, as the pages show them, and keep what they print and write
for the site: ``python docs/tutorials/run.py [--shard K/N] [PAGE ...]`` (``--shard``: the
K-th of N disjoint sets of the pages, for N processes side by side).

A tutorial page's commands are the lines starting with ``rzeppa `` inside its ```bash blocks.
Each runs in this process through the command line's entry point (``rzeppa_jax.cli.main``,
so later commands reuse the programs earlier ones compiled), with ``docs/generated/`` as the
working directory: ``--out results/NAME`` lands in ``docs/generated/results/NAME``, where the
page's figures point, and ``examples/`` is the repository's.  What a command prints (stdout
and stderr, in order) goes to ``docs/generated/PAGE/N.txt``, which the page includes.  A
command that exits non-zero fails the run (exit code 1), so CI fails with it.
"""

from __future__ import annotations

import contextlib
import io
import os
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


def run_page(page: Path) -> bool:
    from rzeppa_jax import cli

    out = GENERATED / page.stem
    shutil.rmtree(out, ignore_errors=True)
    out.mkdir(parents=True)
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


# Each page's commands' wall time in seconds, for ``--shard`` to balance the shards by; a page
# missing here counts as 60 s (none is measured in this form yet: the pages split by name).
WEIGHTS: dict[str, float] = {}


def shard(chosen: list[Path], k: int, n: int) -> list[Path]:
    """Shard k of n (1-based) of the pages: heaviest first, each to the lightest shard so far,
    so that n processes (``--shard K/N``) run every page once, their times about equal."""
    loads, shards = [0.0] * n, [[] for _ in range(n)]
    for p in sorted(chosen, key=lambda p: (-WEIGHTS.get(p.stem, 60.0), p.stem)):
        i = loads.index(min(loads))
        shards[i].append(p)
        loads[i] += WEIGHTS.get(p.stem, 60.0)
    return sorted(shards[k - 1])


def main(argv=None) -> int:
    names = sys.argv[1:] if argv is None else list(argv)
    part = None
    if names and names[0].startswith("--shard"):
        spec = names.pop(0).partition("=")[2] or names.pop(0)
        k, _, n = spec.partition("/")
        if not (k.isdigit() and n.isdigit() and 1 <= int(k) <= int(n)):
            print(f"--shard {spec}: allowed K/N with 1 <= K <= N", file=sys.stderr)
            return 2
        part = (int(k), int(n))
    GENERATED.mkdir(exist_ok=True)
    link = GENERATED / "examples"
    try:  # (two runs of disjoint pages may start together: .ci/run)
        link.symlink_to(ROOT / "examples", target_is_directory=True)
    except FileExistsError:
        pass
    chosen = [p for p in pages() if not names or p.stem in names]
    if part is not None:
        chosen = shard(chosen, *part)
    os.chdir(GENERATED)
    ok = all([run_page(p) for p in chosen])
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
