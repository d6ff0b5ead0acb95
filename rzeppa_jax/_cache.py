"""XLA's compiled programs kept on disk (JAX's persistent compilation cache).

Compilation is most of the cost of a first run here (a dynamic simulation compiles for about
a minute, a reverse-mode sensitivity for three); with the cache a program compiled once, by
an earlier run or by another process, loads in about a second.  The cache key covers the
program, the JAX/XLA versions, the backend and the compile options, so a stale entry is
never used.  The command line turns it on; library users call ``enable_compile_cache``
themselves (importing the package changes no global setting but float64).

Measured limit: JAX does not store programs that contain host callbacks, and on CPU
equinox's runtime checks (``eqx.error_if``, which diffrax, optimistix and lineax use inside
every program: diffrax's check of ``SaveAt(ts=...)``, lineax's checks of a linear solve in
optimistix's implicit derivative) are host callbacks by default.  ``use_storable_checks``
turns them into NaN poisoning (equinox's ``on_error="nan"``: a failed check fills the value
with NaN instead of raising from a callback), which keeps them in the program without a
callback, so every program is stored.  Nothing here relies on those checks raising: every
solve runs with ``throw=False`` and reports through result codes, and a NaN that a check
left is caught after the call (``SimulationResult.result`` flags a non-finite irregularity,
the sensitivity and allocation refuse a non-finite gradient, a Monte Carlo sample with one
counts as failed).  The command line and the test suite call it; a library user who wants
stored programs calls it too.  One callback remains by choice: diffrax's progress bar
(``with_progress``), which the command line therefore shows only with the cache off.

Several processes (``share_programs_across_processes``): on the GPU, JAX keys a program
without the ids of the devices it runs on, so every process of a multi-process run loads the
program one of them compiled; on the CPU it keeps them (the compile options' device
assignment and the devices' topology), and process 1 of two, whose device has another id,
compiled every program again: 1.5-3 minutes of a two-process allocation on this machine.
The same program compiled for device 0 runs on any CPU device (JAX loads it with the
loading process's own compile options, as it does on the GPU; measured, the result is the
same to the bit), so on the CPU the key is made the GPU's way.
"""

from __future__ import annotations

import functools
import os
import threading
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
    share_programs_across_processes()
    if "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS" not in os.environ:
        # every program, not only those compiling for over a second (JAX's default): a
        # command's ~80 small eager operations (its summary's means and spectra) compiled
        # again on every run, ~2 s of a warm `rzeppa simulate`; read back they take ms
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    return path


def use_storable_checks(environ=None) -> bool:
    """Make equinox's run-time checks poison with NaN instead of raising through a host
    callback, so that JAX's persistent cache can store every program (see the module
    docstring); affects programs traced after the call.  An explicit ``EQX_ON_ERROR`` in the
    environment is left alone.  Returns whether the NaN mode is in effect."""
    environ = os.environ if environ is None else environ
    if "EQX_ON_ERROR" in environ:
        return environ["EQX_ON_ERROR"] == "nan"
    try:
        import equinox._errors as eqx_errors
    except ImportError:  # a private module of equinox: unknown layout, leave it
        return False
    if not hasattr(eqx_errors, "EQX_ON_ERROR"):
        return False
    eqx_errors.EQX_ON_ERROR = "nan"  # read when each check is traced
    return True


def share_programs_across_processes() -> bool:
    """Key CPU programs in JAX's persistent cache without the ids of their devices (the
    device assignment of the compile options reduced to its shape, the topology to the
    devices' kind and the host's processor), as JAX does for GPUs, so that a program
    compiled by one process (or by a one-process run) loads in every process of a
    multi-process run.  Other platforms' keys are unchanged.  A JAX whose private key
    functions look otherwise is left alone (the processes then compile their own programs,
    as before).  Returns whether CPU keys are shared."""
    try:
        from jax._src import cache_key
    except ImportError:
        return False
    if getattr(cache_key.get, "rzeppa_shared", False):  # done already in this process
        return True
    names = ("get", "_hash_serialized_compile_options", "_hash_accelerator_config",
             "_hash_devices", "_hash_string")
    if not all(callable(getattr(cache_key, n, None)) for n in names):
        return False
    get, options, accelerators = (cache_key.get, cache_key._hash_serialized_compile_options,
                                  cache_key._hash_accelerator_config)
    cpu = threading.local()

    def keyed(module, devices, compile_options, backend, *args, **kwargs):
        cpu.on = getattr(backend, "platform", None) == "cpu"
        try:
            return get(module, devices, compile_options, backend, *args, **kwargs)
        finally:
            cpu.on = False

    def compile_options_hash(hash_obj, compile_options_obj, strip_device_assignment=False):
        strip = strip_device_assignment or getattr(cpu, "on", False)
        return options(hash_obj, compile_options_obj, strip_device_assignment=strip)

    def accelerator_hash(hash_obj, devices):
        if not getattr(cpu, "on", False):
            return accelerators(hash_obj, devices)
        cache_key._hash_devices(hash_obj, devices)  # each device's kind, not its id
        cache_key._hash_string(hash_obj, _processor())

    keyed.rzeppa_shared = True
    cache_key.get = keyed
    cache_key._hash_serialized_compile_options = compile_options_hash
    cache_key._hash_accelerator_config = accelerator_hash
    return True


@functools.lru_cache(maxsize=1)
def _processor() -> str:
    """The host processor's model and instruction set extensions (a compiled CPU program
    uses them): /proc/cpuinfo's first "model name" and "flags", else ``platform``'s."""
    import platform

    fields = {}
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                name, _, value = line.partition(":")
                fields.setdefault(name.strip(), value.strip())
                if "model name" in fields and "flags" in fields:
                    break
    except OSError:
        pass
    return "|".join((platform.machine(), fields.get("model name", platform.processor()),
                     fields.get("flags", "")))
