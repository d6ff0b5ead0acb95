"""Cost models of a machined feature and the ISO 2768-1 general tolerances they refer to
(sources in the package docstring)."""

from __future__ import annotations

import math

import equinox as eqx
import jax
import jax.numpy as jnp

from ..errors import FIELDS

# ISO 2768-1 general tolerances (permissible deviations, +-), for the nominal size range that
# matches each error: the cage windows (6-30 mm), the 45 mm groove radius (30-120 mm), the
# groove inclination with a shorter leg of 10-50 mm.  The paper's errors are the "m" column.
ISO_2768 = {
    "cage_flatness": ("linear, over 6 up to 30 mm", {"f": 0.1, "m": 0.2, "c": 0.5, "v": 1.0}),
    "inner_groove_radius": ("linear, over 30 up to 120 mm",
                            {"f": 0.15, "m": 0.3, "c": 0.8, "v": 1.5}),
    "outer_groove_radius": ("linear, over 30 up to 120 mm",
                            {"f": 0.15, "m": 0.3, "c": 0.8, "v": 1.5}),
    "inner_groove_inclination": ("angular, shorter leg over 10 up to 50 mm",
                                 {"f": 0.5, "m": 0.5, "c": 1.0, "v": 2.0}),
    "outer_groove_inclination": ("angular, shorter leg over 10 up to 50 mm",
                                 {"f": 0.5, "m": 0.5, "c": 1.0, "v": 2.0}),
}
# The lowest tolerance a production process holds (fine grinding: ~5 um, ~0.01 deg).
# Default upper bounds: ISO class v, except the groove radii: 0.3 mm (class m), because the
# zero-clearance springs turn a radius error into an interference preload (89 kN at 0.3 mm)
# and beyond ~0.4 mm some equilibria fail (measured: 1 of 16 samples at inner 0.43 / outer
# 0.34 mm).  The clearance model sets a far lower one of its own, its radial play (a shallow
# groove past it is an interference fit there too; ``groove_radius_limit``, applied by the
# allocation's driver).
MODEL_UPPER = {"inner_groove_radius": 0.3, "outer_groove_radius": 0.3}
PROCESS_LIMIT = {"cage_flatness": 0.005, "inner_groove_radius": 0.005,
                 "outer_groove_radius": 0.005, "inner_groove_inclination": 0.01,
                 "outer_groove_inclination": 0.01}
COST_KINDS = ("reciprocal", "exponential")


def iso_class(field: str, t_eng: float) -> str:
    """The coarsest ISO 2768-1 class whose general tolerance guarantees +-t_eng (its limit is
    no larger than t), or "< f" where even class f is too loose (an individual tolerance)."""
    if field not in ISO_2768:
        raise ValueError(f"no ISO 2768 table for {field!r}; allowed: {', '.join(ISO_2768)}")
    best = "< f"
    for cls, limit in ISO_2768[field][1].items():  # f, m, c, v: ascending limits
        if limit <= t_eng * (1 + 1e-9):
            best = cls
    return best


class CostModel(eqx.Module):
    """Cost of one feature made to +-t (t in mm or deg): reciprocal ``a + b / t`` or
    exponential ``a + b exp(-m t)`` (sources in the module docstring)."""

    kind: str = eqx.field(static=True)
    a: float
    b: float
    m: float = 0.0

    def __check_init__(self):
        if self.kind not in COST_KINDS:
            raise ValueError(f"cost model kind = {self.kind!r}; allowed: {', '.join(COST_KINDS)}")
        for name in ("a", "b", "m"):
            v = getattr(self, name)
            if isinstance(v, jax.core.Tracer):
                continue
            v = float(v)
            if not math.isfinite(v) or v < 0:
                raise ValueError(f"cost coefficient {name} = {v:g}; allowed: finite and >= 0")
        if not isinstance(self.b, jax.core.Tracer) and not float(self.b) > 0:
            raise ValueError(f"cost coefficient b = {float(self.b):g}; allowed: > 0 (a cost "
                             "that does not grow as the tolerance tightens allocates nothing)")
        if self.kind == "exponential" and not isinstance(self.m, jax.core.Tracer) \
                and not float(self.m) > 0:
            raise ValueError(f"exponential cost model needs m > 0 (per mm or deg), got {self.m:g}")

    def __call__(self, t_eng):
        if self.kind == "reciprocal":
            return self.a + self.b / t_eng
        return self.a + self.b * jnp.exp(-self.m * t_eng)


def default_costs(kind: str = "reciprocal") -> dict:
    """Illustrative coefficients (not industrial data; replace with your shop's): a fixed
    part of 0.5 per feature, and a tolerance-driven part equal to 0.5 at the ISO "m" limit."""
    if kind not in COST_KINDS:
        raise ValueError(f"cost model kind = {kind!r}; allowed: {', '.join(COST_KINDS)}")
    out = {}
    for f in FIELDS:
        tm = ISO_2768[f][1]["m"]
        if kind == "reciprocal":
            out[f] = CostModel("reciprocal", 0.5, 0.5 * tm)
        else:  # b exp(-m t_m) = 0.5 with m t_m = 1
            out[f] = CostModel("exponential", 0.5, 0.5 * math.e, 1.0 / tm)
    return out


def baseline_tolerances() -> dict:
    """The paper's medium-class tolerances (ISO 2768-1 "m") of every allocated type [mm, deg]."""
    return {f: ISO_2768[f][1]["m"] for f in FIELDS}

