"""Manufacturing errors: deviations per cage window and per groove of both rings (SI units).

All zeros is the ideal joint.  Every field is an ordinary array leaf, so one compiled
simulation serves every error value and ``jax.grad`` / ``jax.vmap`` go through them.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from . import _x64  # noqa: F401
from .units import DEG, MM

N_BALLS = 6

FIELDS = (
    "cage_flatness",
    "inner_groove_radius",
    "outer_groove_radius",
    "inner_groove_inclination",
    "outer_groove_inclination",
)


class Errors(eqx.Module):
    """Deviations from nominal geometry (ball / groove / window j = 0..5, at pitch j*60 deg).

    cage_flatness: zero-force offset h_j of the ball-cage spring of window j [m] (eq. 7).
    inner_groove_radius, outer_groove_radius: change of groove j's medial-circle radius [m].
    inner_groove_inclination, outer_groove_inclination: change of groove j's plane
        inclination gamma_jk [rad] (inner nominal +gamma, outer nominal -gamma).
    Leading batch dimensions are allowed (for vmap); the last axis must have length 6.
    """

    cage_flatness: Float[Array, "... 6"]
    inner_groove_radius: Float[Array, "... 6"]
    outer_groove_radius: Float[Array, "... 6"]
    inner_groove_inclination: Float[Array, "... 6"]
    outer_groove_inclination: Float[Array, "... 6"]

    def __init__(
        self,
        cage_flatness=None,
        inner_groove_radius=None,
        outer_groove_radius=None,
        inner_groove_inclination=None,
        outer_groove_inclination=None,
    ):
        values = (
            cage_flatness,
            inner_groove_radius,
            outer_groove_radius,
            inner_groove_inclination,
            outer_groove_inclination,
        )
        for name, v in zip(FIELDS, values):
            if v is None:
                v = jnp.zeros(N_BALLS)
            elif not isinstance(v, jax.core.Tracer):
                arr = np.asarray(v)
                if arr.dtype.kind not in "fiu":
                    raise ValueError(f"Errors.{name} must be numeric, got {arr.dtype}")
                if arr.ndim < 1 or arr.shape[-1] != N_BALLS:
                    raise ValueError(
                        f"Errors.{name} must have {N_BALLS} values (one per groove/window), "
                        f"got shape {arr.shape}"
                    )
                if not np.all(np.isfinite(arr)):
                    raise ValueError(f"Errors.{name} holds a non-finite value: {arr.tolist()}")
                v = jnp.asarray(arr, dtype=jnp.float64)
            setattr(self, name, v)

    @classmethod
    def zeros(cls) -> "Errors":
        """The ideal joint."""
        return cls()

    @classmethod
    def from_engineering(
        cls,
        cage_flatness_mm=None,
        inner_groove_radius_mm=None,
        outer_groove_radius_mm=None,
        inner_groove_inclination_deg=None,
        outer_groove_inclination_deg=None,
    ) -> "Errors":
        """Build from mm and degrees (the units of the config file)."""

        def conv(v, f):
            return None if v is None else np.asarray(v, dtype=float) * f

        return cls(
            conv(cage_flatness_mm, MM),
            conv(inner_groove_radius_mm, MM),
            conv(outer_groove_radius_mm, MM),
            conv(inner_groove_inclination_deg, DEG),
            conv(outer_groove_inclination_deg, DEG),
        )

    def to_engineering(self) -> dict:
        """mm and degrees, as plain lists (for summaries and configs)."""
        return {
            "cage_flatness_mm": (np.asarray(self.cage_flatness) / MM).tolist(),
            "inner_groove_radius_mm": (np.asarray(self.inner_groove_radius) / MM).tolist(),
            "outer_groove_radius_mm": (np.asarray(self.outer_groove_radius) / MM).tolist(),
            "inner_groove_inclination_deg": (
                np.asarray(self.inner_groove_inclination) / DEG
            ).tolist(),
            "outer_groove_inclination_deg": (
                np.asarray(self.outer_groove_inclination) / DEG
            ).tolist(),
        }


# The paper's three error cases (Valentini 2013, "Ideal configuration and errors").
PAPER_FLATNESS_SEED = 2013  # fixed, recorded seed for the +-0.2 mm window offsets
PAPER_FLATNESS_MM = 0.2
PAPER_RADIUS_MM = 0.3
PAPER_INCLINATION_DEG = 0.5


def errors_from_flat(flat) -> Errors:
    """The Errors of a flat vector of 30 entries (FIELDS order, six each): the layout of the
    Monte Carlo samples xi and of the allocation's half-widths."""
    return Errors(**{f: flat[..., i * N_BALLS:(i + 1) * N_BALLS] for i, f in enumerate(FIELDS)})


def errors_to_flat(e: Errors):
    """The inverse of ``errors_from_flat`` (leading batch axes kept)."""
    return jnp.concatenate([jnp.asarray(getattr(e, f)) for f in FIELDS], axis=-1)


def paper_flatness(key=None) -> Errors:
    """Cage flatness: h_j uniform in [-0.2, +0.2] mm for the six windows (explicit PRNG key)."""
    if key is None:
        key = jax.random.key(PAPER_FLATNESS_SEED)
    h = jax.random.uniform(key, (N_BALLS,), minval=-1.0, maxval=1.0, dtype=jnp.float64)
    return Errors(cage_flatness=np.asarray(h) * PAPER_FLATNESS_MM * MM)


def paper_groove_radius() -> Errors:
    """Radius of inner groove 0's medial circle +0.3 mm."""
    return Errors(inner_groove_radius=np.eye(N_BALLS)[0] * PAPER_RADIUS_MM * MM)


def paper_groove_inclination() -> Errors:
    """Inclination of inner groove 0's plane +0.5 deg."""
    return Errors(inner_groove_inclination=np.eye(N_BALLS)[0] * PAPER_INCLINATION_DEG * DEG)


PAPER_CASES = {
    "ideal": Errors.zeros,
    "flatness": paper_flatness,
    "groove_radius": paper_groove_radius,
    "groove_inclination": paper_groove_inclination,
}
