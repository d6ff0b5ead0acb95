"""Child processes of the tests: killing one at a chosen moment (what a killed run leaves),
and the cooperating processes of one multi-process run of the command line (issue 22)."""

import os
import signal
import socket
import subprocess
import sys
import time


def kill_when(proc, ready, timeout: float, poll: float) -> None:
    """SIGKILL ``proc`` as soon as ``ready()`` holds (checked every ``poll`` s), or after
    ``timeout`` s; wait for it to die, and never leave it running."""
    try:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and not ready():
            time.sleep(poll)
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()


def cooperating(argv, n: int = 2) -> list:
    """Start the ``n`` processes of one multi-process run: ``python -m rzeppa_jax *argv``
    with a coordinator on a free localhost port and ``--process-id 0 .. n-1``, on this
    session's compilation cache (so they load what the tests compiled)."""
    import jax

    with socket.socket() as s:
        s.bind(("localhost", 0))
        port = s.getsockname()[1]
    env = dict(os.environ, RZEPPA_CACHE_DIR=jax.config.jax_compilation_cache_dir or "off")
    base = [sys.executable, "-m", "rzeppa_jax", *argv, "--coordinator", f"localhost:{port}",
            "--num-processes", str(n)]
    return [subprocess.Popen(base + ["--process-id", str(i)], env=env, text=True,
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE) for i in range(n)]


def finished(procs, timeout: float = 1800) -> list:
    """[(exit code, stderr)] of each process, once all have ended."""
    outs = [p.communicate(timeout=timeout) for p in procs]
    return [(p.returncode, err) for p, (_, err) in zip(procs, outs)]
