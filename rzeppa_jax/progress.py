"""Progress on the terminal: the one module below the command line that writes to it.

Long library calls (the study, Monte Carlo, allocation) report progress when asked
(``progress=True``): plain lines on stderr, and in a terminal a bar with the time left
(tqdm); never in a log's way (a bar only where stderr is a terminal) and nothing otherwise.
"""

from __future__ import annotations

import sys

from tqdm import tqdm


class Log:
    """Progress lines on stderr when ``enabled``."""

    def __init__(self, enabled: bool):
        self.enabled = enabled

    def __call__(self, msg: str) -> None:
        if self.enabled:
            print(msg, file=sys.stderr, flush=True)


def bar(total: int, desc: str, unit: str, enabled: bool, **kwargs) -> tqdm:
    """A tqdm bar on stderr, shown only if ``enabled`` and stderr is a terminal."""
    return tqdm(total=total, desc=desc, unit=unit, file=sys.stderr,
                disable=not (enabled and sys.stderr.isatty()), **kwargs)


def bar_line(b: tqdm, log: Log, line: str) -> None:
    """A line above a running bar (or a plain line where the bar is not shown)."""
    if b.disable:
        log(line)
    else:
        b.write(line, file=sys.stderr)
