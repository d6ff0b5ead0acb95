"""Input checks shared by the parameter pytrees (concrete values only: traced leaves pass)."""

from __future__ import annotations

import jax
import numpy as np


def concrete(x) -> float | None:
    """The value of a scalar leaf if it is concrete (not traced by jit/grad/vmap), else None."""
    if isinstance(x, jax.core.Tracer):
        return None
    arr = np.asarray(x)
    if arr.shape != ():
        return None
    return float(arr)
