"""Killing a child process at a chosen moment (the tests of what a killed run leaves)."""

import signal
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
