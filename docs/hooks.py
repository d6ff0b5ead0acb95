"""MkDocs hooks, run when the site is built: pages that would drift if written by hand are
written from their sources instead.

- ``<!-- configuration-reference -->``: the configuration reference, from ``config_keys.KEYS``
  (the table the loader checks against).
- ``<!-- experiments-index -->``: every script in ``experiments/``, what it measures (its
  docstring's first paragraph) and the pages that quote it.
- ``<!-- section FILE | HEADING -->``: the section of a Markdown file a tutorial's command
  wrote (FILE relative to docs/generated/) under that heading, up to the next heading of the
  same level (HEADING ``*``: the whole file under its title); a missing file or heading
  fails the build.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

PLACEHOLDER = "<!-- configuration-reference -->"
EXPERIMENTS = "<!-- experiments-index -->"
ROOT = Path(__file__).resolve().parents[1]
SECTION = re.compile(r"<!-- section (.+?) \| (.+?) -->")


def section(path: str, heading: str) -> str:
    """The body under ``heading`` in docs/generated/``path`` (the heading line itself left out)."""
    text = (ROOT / "docs" / "generated" / path).read_text()  # FileNotFoundError fails the build
    lines = text.splitlines()
    if heading == "*":  # the whole file under its title
        return "\n".join(lines[1:] if lines and lines[0].startswith("# ") else lines).strip() + "\n"
    for i, line in enumerate(lines):
        m = re.match(r"^(#+) (.*)$", line)
        if m and m.group(2).strip() == heading:
            level = len(m.group(1))
            body = []
            for nxt in lines[i + 1:]:
                h = re.match(r"^(#+) ", nxt)
                if h and len(h.group(1)) <= level:
                    break
                body.append(nxt)
            return "\n".join(body).strip() + "\n"
    raise ValueError(f"docs: no heading {heading!r} in docs/generated/{path}")


def experiments_index() -> str:
    docs = {p: p.read_text() for p in sorted((ROOT / "docs").rglob("*.md"))
            if "generated" not in p.parts}
    rows = ["| script | what it measures | quoted in |", "|---|---|---|"]
    for script in sorted((ROOT / "experiments").glob("*.py")):
        doc = ast.get_docstring(ast.parse(script.read_text())) or ""
        first = " ".join(doc.split("\n\n")[0].split()).replace("|", "\\|")
        rel = f"experiments/{script.name}"
        pages = [p.relative_to(ROOT / "docs") for p, text in docs.items() if rel in text]
        # (relative to docs/: the index is on a page at the top of docs/)
        links = ", ".join(f"[{p.stem}]({p.as_posix()})" for p in pages) or "-"
        rows.append(f"| `{rel}` | {first} | {links} |")
    return "\n".join(rows) + "\n"


def on_page_markdown(markdown, page, config, files):
    if PLACEHOLDER in markdown:
        from rzeppa_jax.config_template import reference

        markdown = markdown.replace(PLACEHOLDER, reference())
    markdown = SECTION.sub(lambda m: section(m.group(1).strip(), m.group(2).strip()), markdown)
    if EXPERIMENTS in markdown:
        markdown = markdown.replace(EXPERIMENTS, experiments_index())
    return markdown
