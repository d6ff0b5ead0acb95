"""An XLA CPU compiler setting measured to help this package's programs.

XLA's newer CPU "fusion emitters" generate more, smaller kernels for our programs (the
vector field's many scalar operations).  With them off (``--xla_cpu_use_fusion_emitters=false``),
measured on this 2-core machine with jaxlib 0.10.2, every figure from the same run of each:

- dynamic simulation (default settings, 15 deg): compile 56.4 -> 45.1 s, run 10.8 -> 9.2 s;
- reverse-mode sensitivity program: first call 237 -> 213 s, run 9.09 -> 8.02 s;
- memory maps held by the compiled program 8,550 -> 5,128 and 17,955 -> 10,660 (a process
  that passes Linux's vm.max_map_count, 65530 by default, aborts inside the compiler);

with the results equal to round-off (RMS 7e-15 relative, gradient 1.5e-10 of its largest
entry; an adaptive solve takes other steps and moves by its tolerance).

XLA reads ``XLA_FLAGS`` once, when JAX's backend starts, so this has to run before the first
computation.  The command line and the test suite call it; a library user may set the flag
in the environment themselves (importing the package changes no global setting but float64).
An explicit choice in ``XLA_FLAGS`` is left alone, and so is a jaxlib older than the one
measured (the flag does not exist in old versions, and XLA aborts on an unknown flag).
"""

from __future__ import annotations

import os

FLAG_NAME = "xla_cpu_use_fusion_emitters"
FLAG = f"--{FLAG_NAME}=false"
MIN_JAXLIB = (0, 10)


def use_measured_cpu_flags(environ=None) -> bool:
    """Add ``FLAG`` to ``XLA_FLAGS`` in ``environ`` (default ``os.environ``) unless it
    already names the flag or jaxlib is older than ``MIN_JAXLIB``.  Returns whether the flag
    is in effect for this process (not if JAX's backend had started already)."""
    environ = os.environ if environ is None else environ
    current = environ.get("XLA_FLAGS", "")
    if FLAG_NAME in current:
        return FLAG in current.split()
    from jaxlib import version

    if getattr(version, "__version_info__", (0,)) < MIN_JAXLIB:
        return False
    environ["XLA_FLAGS"] = f"{current} {FLAG}".strip()  # child processes get it too
    try:
        from jax._src import xla_bridge

        return not xla_bridge.backends_are_initialized()  # else XLA has read its flags
    except (ImportError, AttributeError):  # a private API: unknown, assume in time
        return True
