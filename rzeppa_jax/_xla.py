"""XLA CPU compiler settings measured to help this package's programs.

1. XLA's newer CPU "fusion emitters" generate more, smaller kernels for our programs (the
   vector field's many scalar operations).  With them off (``--xla_cpu_use_fusion_emitters=
   false``), measured on this 2-core machine with jaxlib 0.10.2, every figure from the same
   run of each:

   - dynamic simulation (default settings, 15 deg): compile 56.4 -> 45.1 s, run 10.8 -> 9.2 s;
   - reverse-mode sensitivity program: first call 237 -> 213 s, run 9.09 -> 8.02 s;
   - memory maps held by the compiled program 8,550 -> 5,128 and 17,955 -> 10,660 (a process
     that passes Linux's vm.max_map_count, 65530 by default, aborts inside the compiler);

   with the results equal to round-off (RMS 7e-15 relative, gradient 1.5e-10 of its largest
   entry; an adaptive solve takes other steps and moves by its tolerance).

2. XLA hands the programs' small matrix products (the Newton steps' linear solves: e.g.
   f64[3, 120] dots, about 390 of them in the quasi-static sweep) to YNNPACK as
   ``__ynn_fusion`` kernels, and YNNPACK schedules each one (its ``slinky`` pipelines) when
   the program first runs: Linux ``perf`` put 472 of the 759 samples of the quasi-static
   sweep's first call in ``slinky`` (31 of 212 in its second).  With no YNNPACK fusion
   (``--xla_cpu_experimental_ynn_fusion_type=``, an empty list) XLA emits the products
   itself.  ``python experiments/first_call.py``, 2026-12-21, same run, with flag 1 on both
   sides: quasi-static sweep (the paper's flatness case, 15 deg) first call 0.276 -> 0.121 s,
   later calls 0.070 -> 0.074 s, compile 60.2 -> 58.4 s; dynamic simulation first call
   10.1 -> 7.7 s, later calls 7.6 -> 6.2 s; the reverse-mode sensitivity program compiles
   in 184.3 -> 183.3 s (``experiments/compile_times.py``); the Monte Carlo chunk of 16
   samples ran at 414 -> 499 and 701 -> 669 samples a minute in two pairs of runs (no
   difference beyond this machine's noise), its peak-to-peaks equal to 7.6e-14.

XLA reads ``XLA_FLAGS`` once, when JAX's backend starts, so this has to run before the first
computation.  The command line and the test suite call it; a library user may set the flags
in the environment themselves (importing the package changes no global setting but float64).
An explicit choice of a flag in ``XLA_FLAGS`` is left alone, and so is a jaxlib older than the
one measured (the flags do not exist in old versions, and XLA aborts on an unknown flag).
"""

from __future__ import annotations

import os

# (name, value) of each measured flag, in the order they are added
MEASURED = (("xla_cpu_use_fusion_emitters", "false"),
            ("xla_cpu_experimental_ynn_fusion_type", ""))
FLAGS = tuple(f"--{name}={value}" for name, value in MEASURED)
MIN_JAXLIB = (0, 10)


def use_measured_cpu_flags(environ=None) -> bool:
    """Add each of ``FLAGS`` to ``XLA_FLAGS`` in ``environ`` (default ``os.environ``) unless it
    already names that flag, and none if jaxlib is older than ``MIN_JAXLIB``.  Returns whether
    every measured flag is in effect for this process (not if the environment chose another
    value for one, nor if JAX's backend had started already)."""
    environ = os.environ if environ is None else environ
    current = environ.get("XLA_FLAGS", "")
    from jaxlib import version

    if getattr(version, "__version_info__", (0,)) < MIN_JAXLIB:
        return False
    given = current.split()
    named = {f.split("=", 1)[0].lstrip("-") for f in given}
    added = [flag for (name, _), flag in zip(MEASURED, FLAGS) if name not in named]
    if added:
        environ["XLA_FLAGS"] = " ".join(given + added)  # child processes get them too
    if not set(FLAGS) <= set(given + added):
        return False
    try:
        from jax._src import xla_bridge

        return not xla_bridge.backends_are_initialized()  # else XLA has read its flags
    except (ImportError, AttributeError):  # a private API: unknown, assume in time
        return True
