"""Traced programs kept on disk (``jax.export``), beside XLA's compiled ones.

JAX's persistent compilation cache (``_cache``) stores what XLA compiled, but a warm run
still traces the Python program to a jaxpr and lowers it to StableHLO before it can ask the
cache: measured here, a warm ``rzeppa simulate`` spent ~12 s tracing and ~2 s lowering the
dynamic program (of ~30 s), every time.  ``compiled`` exports the traced, lowered program once
(``jax.export``: StableHLO, serialized) and later deserializes it in milliseconds, so a warm
run goes straight to the compiled program (which the persistent cache then loads).  The
numbers are the same: the program is the one that would have been traced (``tests/
test_stored.py`` compares them to the bit).

The key of a stored program is everything that fixes its trace: the function's qualified
name; the source of this package (every ``.py`` file's bytes) and the versions of jax, jaxlib,
equinox, diffrax, optimistix, lineax and numpy; float64 and equinox's error mode; the
arguments' structure with their static values, every non-array leaf's ``repr`` and every
array's shape and dtype.  A stale entry is therefore never used.  What the key cannot see is
not stored (the call is traced as before): a function or an argument type from outside the
package (a user's own contact model, whose source may change), a static value whose
``repr`` is not stable across processes (an object shown by its address), or arguments on
several devices (a sharded program).  Arguments on one device are stored whichever device it
is: each process of a multi-process run solves its own block on its own device, and they all
load the one-process run's program (``_cache.share_programs_across_processes``).

The programs live in ``<compilation cache>/traced/`` (only where the compilation cache is on:
``RZEPPA_CACHE_DIR``), one pickle each, written atomically; a file that cannot be read is
exported again.  Reading a pickle runs code from it, so the folder is as trusted as the
compilation cache itself (the user's own).
"""

from __future__ import annotations

import dataclasses
import hashlib
import importlib.metadata
import os
import pickle
import threading
import warnings
from functools import lru_cache
from pathlib import Path

import equinox as eqx
import jax

FORMAT = 1
PACKAGES = ("jax", "jaxlib", "equinox", "diffrax", "optimistix", "lineax", "numpy")
# the types whose code the key covers (this package's source, the libraries' versions)
KNOWN = ("rzeppa_jax", "equinox", "diffrax", "optimistix", "lineax", "jax", "jaxlib",
         "numpy", "builtins", "enum")


@lru_cache(maxsize=1)
def code_stamp() -> str:
    """Digest of this package's source and the versions of the libraries that trace it."""
    return digest(Path(__file__).parent)


def digest(root: Path) -> str:
    """sha256 of every ``.py`` file under ``root`` (names and bytes) and of the versions of
    ``PACKAGES``."""
    h = hashlib.sha256()
    for path in sorted(Path(root).rglob("*.py")):
        h.update(path.relative_to(root).as_posix().encode() + b"\0" + path.read_bytes())
    for name in PACKAGES:
        try:
            version = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            version = "none"
        h.update(f"\0{name}={version}".encode())
    return h.hexdigest()


def _known(obj) -> bool:
    return type(obj).__module__.split(".")[0] in KNOWN


def _modules_known(tree) -> bool:
    """Every equinox Module in ``tree`` (recursively, fields included) of a known type."""
    stack = [tree]
    while stack:
        x = stack.pop()
        if isinstance(x, eqx.Module):
            if not _known(x):
                return False
            stack.extend(getattr(x, f.name, None) for f in dataclasses.fields(x))
        elif isinstance(x, (list, tuple)):
            stack.extend(x)
        elif isinstance(x, dict):
            stack.extend(x.values())
    return True


def key(fn, args) -> str | None:
    """The stored program's name for ``fn(*args)``, or None where the key cannot cover what
    fixes the trace (see the module docstring)."""
    module = getattr(fn, "__module__", "") or ""
    name = getattr(fn, "__qualname__", None)
    if not module.startswith("rzeppa_jax") or name is None or not _modules_known(args):
        return None
    leaves, treedef = jax.tree.flatten(args)
    parts = [code_stamp(), module, name, str(treedef),
             str(jax.config.jax_enable_x64), _error_mode()]
    devices = set()
    for x in leaves:
        if isinstance(x, jax.core.Tracer):
            return None  # inside another trace (jit, vmap, grad): that trace holds this one
        if isinstance(x, jax.Array):
            devices |= x.sharding.device_set
            if len(devices) > 1:
                return None  # a program over several devices (sharded): not stored
        if eqx.is_array(x):
            parts.append(f"{x.shape}{x.dtype}{getattr(x, 'weak_type', False)}")
        else:
            text = repr(x)
            if " at 0x" in text or not _known(x):
                return None  # not the same text in another process, or code unseen
            parts.append(text)
    if " at 0x" in parts[3]:
        return None
    return hashlib.sha256("\0".join(parts).encode()).hexdigest()


def _error_mode() -> str:
    try:
        import equinox._errors as eqx_errors
        return str(eqx_errors.EQX_ON_ERROR)
    except (ImportError, AttributeError):
        return os.environ.get("EQX_ON_ERROR", "raise")


def folder() -> Path | None:
    """``<compilation cache>/traced``, or None when the compilation cache is off."""
    base = jax.config.jax_compilation_cache_dir
    return Path(base) / "traced" if base else None


class _Program:
    """The compiled exported program, called with the original arguments."""

    def __init__(self, compiled, skeleton, source: str):
        self._compiled, self.source = compiled, source
        self._slots, self._treedef = jax.tree.flatten(skeleton)  # once, not every call

    def __call__(self, *args):
        dyn = [x for x in jax.tree.leaves(args) if eqx.is_array(x)]
        out = iter(self._compiled(*dyn))
        return jax.tree.unflatten(self._treedef, [
            next(out) if isinstance(s, jax.ShapeDtypeStruct) else s for s in self._slots])


def _export(fn, args):
    """(exported, skeleton): ``fn`` traced and lowered at ``args``; the skeleton is its output
    with a ShapeDtypeStruct in place of each array."""
    dyn, static = eqx.partition(args, eqx.is_array)
    leaves, treedef = jax.tree.flatten(dyn)
    holder = {}

    def flat(*xs):
        out = fn(*eqx.combine(jax.tree.unflatten(treedef, xs), static))
        holder["skeleton"] = jax.tree.map(
            lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype) if eqx.is_array(x) else x, out)
        return [x for x in jax.tree.leaves(out) if eqx.is_array(x)]

    exported = jax.export.export(jax.jit(flat))(*leaves)
    return exported, holder["skeleton"]


def _read(path: Path):
    with open(path, "rb") as f:
        stored = pickle.load(f)
    if stored.get("format") != FORMAT:
        raise ValueError(f"format {stored.get('format')!r}")
    return jax.export.deserialize(bytearray(stored["exported"])), stored["skeleton"]


def _write(path: Path, exported, skeleton) -> None:
    blob = pickle.dumps({"format": FORMAT, "exported": bytes(exported.serialize()),
                         "skeleton": skeleton})
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f"{path.name}.{os.getpid()}.part")
    try:
        tmp.write_bytes(blob)
        tmp.replace(path)
    finally:
        tmp.unlink(missing_ok=True)


_PROGRAMS: dict = {}  # this process's programs by key (as jit keeps its own in memory)
_LOCK = threading.Lock()  # chunks run in threads side by side: one compile a key


def call(fn, *args):
    """``fn(*args)``, through a stored trace where the compilation cache is on and the key
    covers the call (``compiled``; kept for the process, one per key); else ``fn(*args)``."""
    name = key(fn, args) if folder() is not None else None
    if name is None:
        return fn(*args)
    with _LOCK:
        program = _PROGRAMS.get(name)
        if program is None:
            program = _PROGRAMS[name] = compiled(fn, args)
    return program(*args)


def clear() -> None:
    """Forget this process's programs of stored traces (``call``'s), as ``jax.clear_caches``
    does jit's: their memory (and memory maps) is released once nothing else holds them."""
    with _LOCK:
        _PROGRAMS.clear()


def compiled(fn, args: tuple, directory: Path | None = None, store: bool = True):
    """``fn`` compiled ahead of time for ``args`` (a callable of the same arguments), through
    a stored trace where possible.

    ``fn`` is a jit-compiled function of this package (``eqx.filter_jit`` or ``jax.jit``).
    The result's ``source`` says which way it came: ``"loaded"`` (a stored trace, no tracing
    done), ``"stored"`` (traced now and stored for the next run) or ``"traced"`` (not
    storable, or the compilation cache is off: ``fn.lower(*args).compile()``).  ``directory``
    replaces ``folder()``; ``store=False`` where the caller knows the program holds a host
    callback (a progress bar), which jax.export cannot serialize."""
    where, name = folder() if directory is None else Path(directory), key(fn, args)
    if where is None or name is None or not store:
        return _plain(fn, args)
    path = where / f"{name}.jaxexport"
    dyn = [x for x in jax.tree.leaves(args) if eqx.is_array(x)]
    source = "loaded"
    try:
        exported, skeleton = _read(path)
    except (FileNotFoundError, NotADirectoryError):  # not stored yet (or no folder: below)
        exported = None
    except Exception as e:  # unreadable: another format or a cut file; export it again
        warnings.warn(f"stored program {path.name} unreadable ({type(e).__name__}: {e}); "
                      f"tracing it again", stacklevel=2)
        exported = None
    if exported is None:
        source = "stored"
        try:
            exported, skeleton = _export(fn, args)
        except Exception as e:  # a program jax.export cannot export: trace as before
            warnings.warn(f"program not stored ({type(e).__name__}: {e})", stacklevel=2)
            return _plain(fn, args)
        try:
            _write(path, exported, skeleton)
        except Exception as e:  # not serializable, or the folder not writable: used, not kept
            warnings.warn(f"program not stored in {where} ({type(e).__name__}: {e})",
                          stacklevel=2)
            source = "traced"
    try:
        program = jax.jit(exported.call).lower(*dyn).compile()
    except Exception as e:  # never a failed run for the want of a stored trace
        warnings.warn(f"stored program {path.name} not usable here ({type(e).__name__}: "
                      f"{e}); tracing it", stacklevel=2)
        return _plain(fn, args)
    return _Program(program, skeleton, source)


class _Plain:
    source = "traced"

    def __init__(self, compiled):
        self._compiled = compiled

    def __call__(self, *args):
        return self._compiled(*args)


def _plain(fn, args):
    return _Plain(fn.lower(*args).compile())


__all__ = ["call", "clear", "compiled", "code_stamp", "digest", "folder", "key"]
