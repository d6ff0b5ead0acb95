"""The package's structure (issue 17): no branch on the contact model's type outside the
contact package, no import cycle, and the size limits that keep a module readable.

These read the source (``ast``, text), not the running program: they are the architecture's
invariants, checked on every landing."""

import ast
import re
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parents[1] / "rzeppa_jax"
MODULES = sorted(PKG.rglob("*.py"))


def _name(path: Path) -> str:
    rel = path.relative_to(PKG.parent).with_suffix("")
    parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
    return ".".join(parts)


def _is_package(path: Path) -> bool:
    return path.name == "__init__.py"


# --- 1. the contact model's behaviour lives in its own module --------------------------------
TYPE_BRANCHES = [
    re.compile(r"\bis_clearance\b"),
    re.compile(r"isinstance\([^)]*\b(PaperContact|ClearanceContact)\b"),
    re.compile(r"flank_force\s+is\s+(not\s+)?None"),
]


def test_no_branch_on_the_contact_model_outside_the_contact_package():
    """Every question to a contact model is a method of ``AbstractContactModel``: the core
    never asks which model it holds (a hit names the file and line)."""
    hits = []
    for path in MODULES:
        if "contact" in path.relative_to(PKG).parts[:-1]:
            continue
        for n, line in enumerate(path.read_text().splitlines(), 1):
            code = line.split("#", 1)[0]
            if any(p.search(code) for p in TYPE_BRANCHES):
                hits.append(f"{path.relative_to(PKG.parent)}:{n}: {line.strip()}")
    assert not hits, "\n".join(hits)


def test_the_grep_finds_a_planted_branch(tmp_path):
    """The patterns above do match the forms they forbid (else the test could not fail)."""
    planted = ["if params.is_clearance:", "isinstance(c, (PaperContact, ClearanceContact))",
               "x = obs.flank_force if obs.flank_force is not None else 0"]
    for line in planted:
        assert any(p.search(line) for p in TYPE_BRANCHES), line


# --- 2. no import cycle -------------------------------------------------------------------------
def _imports(path: Path) -> set[str]:
    """Modules of the package that ``path`` imports (anywhere in it, also inside functions:
    a lazy import is still a dependency), leaving out ``if TYPE_CHECKING:`` blocks."""
    tree = ast.parse(path.read_text())
    here = _name(path).split(".")
    base = here if _is_package(path) else here[:-1]
    skip = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            skip.update(id(n) for n in ast.walk(node))
    found = set()
    for node in ast.walk(tree):
        if id(node) in skip:
            continue
        if isinstance(node, ast.ImportFrom):
            if node.level:
                pkg = base[: len(base) - (node.level - 1)]
                mod = pkg + (node.module.split(".") if node.module else [])
            else:
                mod = (node.module or "").split(".")
            if mod[0] != "rzeppa_jax":
                continue
            target = ".".join(mod)
            for alias in node.names:  # ``from . import x``: x may be a module itself
                sub = f"{target}.{alias.name}"
                found.add(sub if sub in KNOWN else target)
        elif isinstance(node, ast.Import):
            found.update(a.name for a in node.names if a.name.startswith("rzeppa_jax"))
    return {m for m in found if m in KNOWN and m != "rzeppa_jax"}


KNOWN = {_name(p) for p in MODULES}


def _graph():
    return {_name(p): _imports(p) for p in MODULES if _name(p) != "rzeppa_jax"}


def _cycle(graph):
    state, stack = {}, []

    def visit(u):
        state[u] = 1
        stack.append(u)
        for v in sorted(graph.get(u, ())):
            if state.get(v) == 1:
                return stack[stack.index(v):] + [v]
            if v not in state:
                c = visit(v)
                if c:
                    return c
        state[u] = 2
        stack.pop()
        return None

    for u in sorted(graph):
        if u not in state:
            c = visit(u)
            if c:
                return c
    return None


def test_import_graph_is_acyclic():
    """Data flows one way (params -> contact -> dynamics -> state -> paths -> simulate ->
    uses -> cli): no module imports one that imports it back (the top-level ``__init__``,
    the re-export layer, left out)."""
    graph = _graph()
    assert "rzeppa_jax.state" in graph["rzeppa_jax.quasistatic"]  # the parser sees imports
    cycle = _cycle(graph)
    assert cycle is None, " -> ".join(cycle)


def test_cycle_finder_finds_a_cycle():
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert _cycle({"a": {"b"}, "b": set()}) is None


# --- 4. size limits -----------------------------------------------------------------------------
MAX_FUNCTION_LINES = 80
MAX_MODULE_LINES = 500
# Known exceptions, recorded with their size: each may shrink, none may grow, nothing may
# join them (none today).  The CLI's parser is exempt by the issue's own terms (a table of
# options).
OVER_MODULE: dict[str, int] = {}
OVER_FUNCTION: dict[str, int] = {}
EXEMPT = {"rzeppa_jax/cli/__init__.py:build_parser"}


def _sizes():
    modules, functions = {}, {}
    for path in MODULES:
        rel = str(path.relative_to(PKG.parent))
        text = path.read_text()
        modules[rel] = len(text.splitlines())
        for node in ast.walk(ast.parse(text)):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                functions[f"{rel}:{node.name}"] = node.end_lineno - node.lineno + 1
    return modules, functions


@pytest.mark.parametrize("kind", ["module", "function"])
def test_size_limits(kind):
    modules, functions = _sizes()
    sizes, limit, known = ((modules, MAX_MODULE_LINES, OVER_MODULE) if kind == "module"
                           else (functions, MAX_FUNCTION_LINES, OVER_FUNCTION))
    over = {k: v for k, v in sizes.items() if v > limit and k not in EXEMPT}
    new = {k: v for k, v in over.items() if k not in known}
    grown = {k: (v, known[k]) for k, v in over.items() if k in known and v > known[k]}
    stale = {k for k in known if k not in over}
    assert not new, f"over {limit} lines: {new}"
    assert not grown, f"grew past the recorded size (now, recorded): {grown}"
    assert not stale, f"now within {limit} lines: remove from the list: {stale}"


def test_every_subpackage_is_installed():
    """``pip install .`` (the README's quick start) installs what pyproject selects: every
    subpackage (contact/, allocate/, cli/) must be in it, or a plain install imports the top
    level and fails on the first ``from .contact import``."""
    import tomllib

    setuptools = pytest.importorskip("setuptools")  # in every Python 3.11 venv (ensurepip)
    root = PKG.parent
    cfg = tomllib.loads((root / "pyproject.toml").read_text())["tool"]["setuptools"]
    include = cfg["packages"]["find"]["include"]
    selected = set(setuptools.find_packages(where=str(root), include=include))
    present = {_name(p) for p in MODULES if _is_package(p)}
    assert {"rzeppa_jax.contact", "rzeppa_jax.allocate", "rzeppa_jax.cli"} <= present
    assert present <= selected, present - selected
