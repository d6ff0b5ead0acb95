"""XLA's compiled programs kept on disk (JAX's persistent compilation cache).

Compilation is most of the cost of a first run here (a dynamic simulation compiles for about
a minute, a reverse-mode sensitivity for three); with the cache a program compiled once, by
an earlier run or by another process, loads in about a second.  The cache key covers the
program, the JAX/XLA versions, the backend and the compile options, so a stale entry is
never used.  The command line turns it on; library users call ``enable_compile_cache``
themselves (importing the package changes no global setting but float64).

Measured limit: JAX does not store programs that contain host callbacks, and on CPU
equinox's runtime checks (``eqx.error_if``) are host callbacks.  The quasi-static programs
have none (their angle check poisons with NaN instead, their linear solves run with
``throw=False`` and report through result codes), so they are stored; the dynamic ones keep
diffrax's run-time check of ``SaveAt(ts=...)`` and the gradient programs optimistix's
implicit-derivative solve (lineax with its checks on), so those compile on every run.
"""

from __future__ import annotations

import os
import warnings
from pathlib import Path

import jax

ENV = "RZEPPA_CACHE_DIR"


def default_cache_dir() -> Path | None:
    """``$RZEPPA_CACHE_DIR`` ("off" or empty: none), else ``$XDG_CACHE_HOME/rzeppa_jax/xla``
    (``~/.cache/rzeppa_jax/xla``)."""
    env = os.environ.get(ENV)
    if env is not None:
        return None if env.strip().lower() in ("", "off", "0", "none") else Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "rzeppa_jax" / "xla"


def enable_compile_cache(directory: str | Path | None = None) -> Path | None:
    """Turn JAX's persistent compilation cache on in ``directory`` (default:
    ``default_cache_dir()``) unless a cache directory is already set; returns the directory
    in use, or None if off.  An unusable directory gives a warning, never an error."""
    current = jax.config.jax_compilation_cache_dir
    if current:
        return Path(current)
    path = default_cache_dir() if directory is None else Path(directory)
    if path is None:
        return None
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        warnings.warn(f"compilation cache off: cannot create {str(path)!r} ({e}); set "
                      f"{ENV} to a writable folder or to 'off'", stacklevel=2)
        return None
    jax.config.update("jax_compilation_cache_dir", str(path))
    return path
