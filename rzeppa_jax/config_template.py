"""``rzeppa init-config``: a commented TOML template of every parameter with its unit and
default, written from ``config``'s tables."""

from __future__ import annotations

from .config import (
    ALLOCATION_KEYS,
    CONTACT_DOC,
    CONTACT_KEYS,
    ERROR_KEYS,
    JOINT_DOC,
    JOINT_KEYS,
    SOLVER_KEYS,
    TOLERANCE_KEYS,
)
from .params import ClearanceContact
from .quasistatic import QuasiStaticSettings
from .simulate import SOLVERS, SolverSettings


def template() -> str:
    """A commented TOML template holding every parameter with its unit and default."""
    lines = ["# rzeppa_jax study configuration (engineering units; SI inside)", "", "[joint]"]
    for key, (_, _, unit, default) in JOINT_KEYS.items():
        lines.append(f"{key} = {default!r:<10} # [{unit}] {JOINT_DOC[key]}")
    lines.append(f'cage_support = "free"      # {JOINT_DOC["cage_support"]}')
    lines += ["", "[contact]", f'model = "paper"            # {CONTACT_DOC["model"]}']
    cdef = ClearanceContact()
    for key, (field, fac, unit, _, _) in CONTACT_KEYS.items():
        v = getattr(cdef, field) / fac
        lines.append(f"# {key} = {v:<8g} # [{unit}] {CONTACT_DOC[key]}")
    lines += [
        "",
        "[errors]",
        '# case = "flatness"   # preset: ideal | flatness | groove_radius | groove_inclination',
        "# one value per cage window / groove j = 0..5 (at j x 60 deg); explicit lists override",
    ]
    for key, (_, _, unit, limit) in ERROR_KEYS.items():
        lines.append(f"{key} = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]  # [{unit}], |value| <= {limit:g}")
    d, q = SolverSettings(), QuasiStaticSettings()
    values = {"method": "dynamic", "integrator": d.solver, "inertial": q.inertial}
    notes = {
        "method": "dynamic (time integration) | quasistatic (equilibrium sweep, ~50x faster)",
        "integrator": f"dynamic: {' | '.join(sorted(SOLVERS))}",
        "rtol": "dynamic: step-size control (state in 1 urad units)",
        "samples_per_revolution": f"output grid (default {d.samples_per_revolution} dynamic, "
        f"{q.samples_per_revolution} quasistatic)",
        "inertial": "quasistatic: include the inertial loads of steady rotation",
    }
    lines += [
        "",
        "[tolerances]",
        "# Monte Carlo / allocation: half-width t of each error type (one number for all six",
        "# windows / grooves, or a list of six); uniform in [-t, t], or normal with t = 3 sigma",
        'distribution = "uniform"         # uniform | normal',
    ]
    for key, (default, limit) in TOLERANCE_KEYS.items():
        unit = key.rsplit("_", 1)[1]
        lines.append(f"{key} = {default!r:<10} # [{unit}] half-width, 0 .. {limit:g}")
    lines += [
        "",
        "[allocation]",
        "# rzeppa allocate: the cheapest tolerances meeting the target (flags override these)",
    ]
    for key, (_, default, what) in ALLOCATION_KEYS.items():
        if default is None:
            text = f"# {key} = 0.9"
        elif isinstance(default, bool):
            text = f"{key} = {str(default).lower()}"
        elif isinstance(default, str):
            text = f'{key} = "{default}"'
        elif isinstance(default, list) and default and isinstance(default[0], str):
            text = f"{key} = [" + ", ".join(f'"{x}"' for x in default) + "]"
        else:
            text = f"{key} = {default!r}"
        lines.append(f"{text:<32} # {what}" if len(text) < 32 else f"{text}\n{'':<32} # {what}")
    lines += [
        "# [allocation.lower]   per tolerance: process limit (default 0.005 mm, 0.01 deg)",
        "# cage_flatness_mm = 0.005",
        "# [allocation.upper]   per tolerance: default ISO 2768-1 class v",
        "# inner_groove_radius_mm = 1.5",
        "# [allocation.cost_coefficients.cage_flatness_mm]   per feature, t in mm / deg;",
        "# a = 0.5                                          illustrative defaults: a = 0.5,",
        "# b = 0.1                                          b = 0.5 x the ISO m limit",
        "# m = 5.0                                          (exponential only)",
    ]
    lines += ["", "[solver]"]
    for key in SOLVER_KEYS:
        v = values.get(key, getattr(d, key, None))
        text = f"{key} = {str(v).lower()}" if isinstance(v, bool) else (
            f'{key} = "{v}"' if isinstance(v, str) else f"{key} = {v!r}")
        lines.append(f"{text:<32} # {notes[key]}" if key in notes else text)
    return "\n".join(lines) + "\n"
