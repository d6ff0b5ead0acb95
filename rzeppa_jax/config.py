"""Study configuration: TOML in engineering units (mm, deg, rpm, N m) <-> SI pytrees.

The only module besides the CLI that knows engineering units.  Every key is validated with a
one-line message naming the key, the value and what is allowed; unknown keys are rejected with
a suggestion.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import tomllib
from pathlib import Path

import numpy as np

from .allocate import ALLOC_METRICS
from .allocate.configured import CONFIG_KEY, CONFIGURED_ALLOWED
from .allocate.problem import ALLOWED
from .errors import FIELDS as ERROR_FIELDS
from .errors import N_BALLS, PAPER_CASES, Errors
from .params import _RANGES, DEG, MM, RPM, CageSupport, ClearanceContact, JointParams, PaperContact
from .quasistatic import QuasiStaticSettings
from .dynamic import LIMITS as DYNAMIC_LIMITS
from .simulate import SOLVERS, Method, SolverSettings


class ConfigError(ValueError):
    """A configuration value or key that cannot be used (message is one line)."""


# [joint] key -> (JointParams field or None for beta, SI factor, unit, default in units)
JOINT_KEYS = {
    "articulation_deg": (None, DEG, "deg", 15.0),
    "groove_radius_mm": ("groove_radius", MM, "mm", 45.0),
    "groove_inclination_deg": ("groove_inclination", DEG, "deg", 10.0),
    "ball_radius_mm": ("ball_radius", MM, "mm", 10.0),
    "youngs_modulus_GPa": ("youngs_modulus", 1e9, "GPa", 206.0),
    "poisson_ratio": ("poisson_ratio", 1.0, "-", 0.3),
    "speed_rpm": ("omega_in", RPM, "rpm", 1000.0),
    "torque_Nm": ("torque", 1.0, "N m", 50.0),
    "pressure_angle_deg": ("pressure_angle", DEG, "deg", 45.0),
    "lambda_ball_groove": ("lambda_ball_groove", 1.0, "-", 0.288),
    "lambda_ball_cage": ("lambda_ball_cage", 1.0, "-", 1.040),
    "density_kg_m3": ("density", 1.0, "kg/m^3", 7850.0),
    "outer_inertia_kg_m2": ("outer_inertia", 1.0, "kg m^2", 2e-3),
    "cage_mass_kg": ("cage_mass", 1.0, "kg", 0.25),
    "damping_ratio": ("damping_ratio", 1.0, "-", 0.05),
}
JOINT_DOC = {
    "articulation_deg": "articulation angle beta, 0 <= beta < 2 x groove inclination",
    "groove_radius_mm": "radius of the groove medial circles (ball-centre circle), Table 1",
    "groove_inclination_deg": "inclination gamma of the groove planes to the ring axis, Table 1",
    "ball_radius_mm": "ball radius, Table 1",
    "youngs_modulus_GPa": "Young's modulus of all parts, Table 1",
    "poisson_ratio": "Poisson's ratio, Table 1",
    "speed_rpm": "driven inner-ring speed, Table 1",
    "torque_Nm": "resisting torque on the outer ring, Table 1",
    "pressure_angle_deg": "ball-groove pressure angle alpha, eqs 5-6 (not in the paper)",
    "lambda_ball_groove": "Hertz coefficient lambda, ball-groove (eq. 2)",
    "lambda_ball_cage": "Hertz coefficient lambda, ball-cage (eq. 7)",
    "density_kg_m3": "ball density (half-ball mass = half the ball's)",
    "outer_inertia_kg_m2": "outer-ring polar inertia (not in the paper)",
    "cage_mass_kg": "cage mass, thin ring at the groove radius (not in the paper)",
    "damping_ratio": "damping as a fraction of critical, eq. 8",
    "cage_support": '"free" (tilts about O) or "bisector" (held on the bisector plane)',
}
ERROR_KEYS = {
    "cage_flatness_mm": ("cage_flatness", MM, "mm", 5.0),
    "inner_groove_radius_mm": ("inner_groove_radius", MM, "mm", 5.0),
    "outer_groove_radius_mm": ("outer_groove_radius", MM, "mm", 5.0),
    "inner_groove_inclination_deg": ("inner_groove_inclination", DEG, "deg", 5.0),
    "outer_groove_inclination_deg": ("outer_groove_inclination", DEG, "deg", 5.0),
}
# [contact]: model = "paper" (default: the paper's springs) | "clearance" (one-sided flank and
# window contacts with play, ``ClearanceContact``); the other keys apply to "clearance" only.
CONTACT_MODELS = ["paper", "clearance"]
CONTACT_KEYS = {  # key -> (ClearanceContact field, SI factor, unit, lower, upper)
    "radial_clearance_mm": ("radial_clearance", MM, "mm", 0.0, 1.0),
    "window_clearance_mm": ("window_clearance", MM, "mm", 0.0, 1.0),
    "conformity": ("conformity", 1.0, "-", 1.0, 1.5),
}
CONTACT_DOC = {
    "model": '"paper" (two-sided springs, zero clearance: the reproduction) or "clearance"',
    "radial_clearance_mm": "total radial play of a ball between the tracks (clearance model)",
    "window_clearance_mm": "total axial play of a ball in its cage window (clearance model)",
    "conformity": "groove flank radius / ball radius, > 1 (clearance model)",
}
SOLVER_KEYS = {
    "method": str,  # solution path: dynamic | quasistatic
    "integrator": str,  # dynamic only
    "rtol": float,  # dynamic only (step control)
    "atol": float,
    "newton_rtol": float,
    "newton_atol": float,
    "settle_revolutions": int,
    "measure_revolutions": int,
    "samples_per_revolution": int,  # both (defaults 360 dynamic, 128 quasistatic)
    "max_steps": int,  # dynamic only
    "inertial": bool,  # quasistatic only: include the inertial loads of steady rotation
}
METHODS = [m.value for m in Method]
SOLVER_DOC = {
    "method": "solution path: dynamic (time integration) or quasistatic (equilibrium sweep)",
    "integrator": "dynamic: the diffrax solver",
    "rtol": "dynamic: relative tolerance of the step-size control",
    "atol": "dynamic: absolute tolerance of the step-size control (state in 1 urad units)",
    "newton_rtol": "dynamic: relative tolerance of the implicit stages' Newton iterations",
    "newton_atol": "dynamic: absolute tolerance of the implicit stages' Newton iterations",
    "settle_revolutions": "dynamic: revolutions integrated and discarded before measuring",
    "measure_revolutions": "dynamic: revolutions measured",
    "samples_per_revolution": "output grid per revolution (default 360 dynamic, 128 "
    "quasistatic)",
    "max_steps": "dynamic: step limit of the whole run",
    "inertial": "quasistatic: include the inertial loads of steady rotation",
}
# [tolerances] (Monte Carlo, allocation): half-width per error type, one number for all six
# windows / grooves or a list of six; default: the paper's error sizes (ToleranceSpec.paper).
TOLERANCE_KEYS = {
    "cage_flatness_mm": (0.2, 5.0),  # default, upper limit
    "inner_groove_radius_mm": (0.3, 5.0),
    "outer_groove_radius_mm": (0.0, 5.0),
    "inner_groove_inclination_deg": (0.5, 5.0),
    "outer_groove_inclination_deg": (0.0, 5.0),
}
TOLERANCE_DOC = {
    "distribution": "uniform in [-t, t], or normal with t = 3 sigma",
    "cage_flatness_mm": "half-width t of the cage-window flatness errors",
    "inner_groove_radius_mm": "half-width t of the inner-ring groove-radius errors",
    "outer_groove_radius_mm": "half-width t of the outer-ring groove-radius errors",
    "inner_groove_inclination_deg": "half-width t of the inner-ring groove-inclination errors",
    "outer_groove_inclination_deg": "half-width t of the outer-ring groove-inclination errors",
}
ERROR_DOC = {
    "case": "preset errors: one of the paper's cases (explicit lists below override it)",
    "cage_flatness_mm": "flatness error of cage window j (eq. 13), six values",
    "inner_groove_radius_mm": "radius error of inner-ring groove j (eq. 11), six values",
    "outer_groove_radius_mm": "radius error of outer-ring groove j (eq. 11), six values",
    "inner_groove_inclination_deg": "inclination error of inner-ring groove j (eq. 12)",
    "outer_groove_inclination_deg": "inclination error of outer-ring groove j (eq. 12)",
}
# [allocation] (rzeppa allocate): key -> (type, default, what is allowed)
ALLOCATION_KEYS = {
    "target_pct": (float, 0.1, "target irregularity [%] at the percentile, > 0"),
    "percentile": (float, 99.0, "percentile of the joints that must meet it, (0, 100)"),
    "betas_deg": (list, [5.0, 10.0, 15.0], "articulation angles [deg] that must all meet it"),
    "metric": (str, "peak_to_peak", "the irregularity metric whose percentile is bounded"),
    "fields": (list, list(TOLERANCE_KEYS), "the tolerances allocated (others: made exactly)"),
    "per_groove": (bool, False, "one tolerance per window / groove instead of one per type"),
    "cost": (str, "reciprocal", "cost model: reciprocal (a + b/t) or exponential (a + b exp(-m t))"),
    "samples": (int, 64, "Monte Carlo samples per angle in the optimisation (common numbers)"),
    "seed": (int, 0, "PRNG seed of the optimisation samples"),
    "confidence": (float, None, "bound the percentile from above with this confidence (0, 1)"),
    "verify_samples": (int, 512, "fresh samples per angle for the verification"),
    "optimiser": (str, "adam", "the optax optimiser"),
    "max_iter": (int, 60, "iteration limit"),
}
# what each [allocation] key accepts (its error messages): AllocationProblem's own words for
# the fields it checks, under the file's names; the rest are the loader's
ALLOCATION_ALLOWED = {
    **{CONFIG_KEY.get(f, f): words for f, words in ALLOWED.items()},
    "fields": "a list of " + ", ".join(TOLERANCE_KEYS), "per_groove": "true, false",
    "cost": "reciprocal, exponential", "seed": "an integer", **CONFIGURED_ALLOWED,
}
ALLOCATION_TABLES = ("lower", "upper", "cost_coefficients")


def _range(lo, hi, lo_incl, unit):
    u = "" if unit == "-" else f" {unit}"
    return f"{'[' if lo_incl else '('}{lo:g}, {hi:g}){u}"


def _allowed_words(section: str, key: str) -> str:
    """What a key accepts, from the same range tables the loader checks against."""
    if section == "joint":
        if key == "articulation_deg":
            return "[0, 2 x groove_inclination_deg) deg (there the grooves become tangent)"
        if key == "cage_support":
            return ", ".join(c.value for c in CageSupport)
        lo, hi, lo_incl, _, disp = _RANGES[JOINT_KEYS[key][0]]
        return _range(lo * disp, hi * disp, lo_incl, JOINT_KEYS[key][2])
    if section == "contact":
        if key == "model":
            return ", ".join(CONTACT_MODELS)
        _, _, unit, lo, hi = CONTACT_KEYS[key]
        return _range(lo, hi, key != "conformity", unit)
    if section == "errors":
        if key == "case":
            return ", ".join(PAPER_CASES)
        _, _, unit, limit = ERROR_KEYS[key]
        return (f"a list of {N_BALLS} numbers in [-{limit:g}, {limit:g}] {unit} (one per "
                "window / groove, j = 0..5 at j x 60 deg)")
    if section == "solver":
        return {"method": ", ".join(METHODS), "integrator": ", ".join(sorted(SOLVERS)),
                "inertial": "true, false"}.get(key) or DYNAMIC_LIMITS[key][1]
    if section == "tolerances":
        if key == "distribution":
            return "uniform, normal"
        limit, unit = TOLERANCE_KEYS[key][1], key.rsplit("_", 1)[1]
        return f"one number or a list of {N_BALLS}, each in [0, {limit:g}] {unit} (half-widths)"
    if section == "allocation":
        if key in ALLOCATION_TABLES:
            return ("a table of [tolerances] keys = a table of a, b, m" if key ==
                    "cost_coefficients" else "a table of [tolerances] keys = numbers")
        return ALLOCATION_ALLOWED[key]
    raise KeyError((section, key))


@dataclasses.dataclass(frozen=True)
class Key:
    """One key of the study file: its unit, default (engineering units, as the loader
    resolves it; None: unset), what it accepts (the words of its error messages) and what it
    means.  ``KEYS`` holds every key the loader accepts; the messages, ``rzeppa init-config``
    and the documentation's configuration reference are all written from it."""

    section: str
    name: str
    unit: str  # "-": dimensionless or a name
    default: object
    allowed: str
    doc: str


def _unit_of(key: str) -> str:
    suffix = key.rsplit("_", 1)[-1]
    return {"mm": "mm", "deg": "deg", "pct": "%"}.get(suffix, "-")


def _build_keys() -> dict:
    rows = []

    def add(section, name, unit, default, doc):
        rows.append(Key(section, name, unit, default, _allowed_words(section, name), doc))

    for key, (_, _, unit, default) in JOINT_KEYS.items():
        add("joint", key, unit, default, JOINT_DOC[key])
    add("joint", "cage_support", "-", "free", JOINT_DOC["cage_support"])
    add("contact", "model", "-", "paper", CONTACT_DOC["model"])
    cdef = ClearanceContact()
    for key, (field, fac, unit, _, _) in CONTACT_KEYS.items():
        add("contact", key, unit, float(getattr(cdef, field)) / fac, CONTACT_DOC[key])
    add("errors", "case", "-", "ideal", ERROR_DOC["case"])
    for key, (_, _, unit, _) in ERROR_KEYS.items():
        add("errors", key, unit, [0.0] * N_BALLS, ERROR_DOC[key])
    d, q = SolverSettings(), QuasiStaticSettings()
    solver_defaults = {"method": Method.DYNAMIC.value, "integrator": d.solver,
                       "inertial": q.inertial}
    for key in SOLVER_KEYS:
        add("solver", key, "-", solver_defaults.get(key, getattr(d, key, None)),
            SOLVER_DOC[key])
    add("tolerances", "distribution", "-", "uniform", TOLERANCE_DOC["distribution"])
    for key, (default, _) in TOLERANCE_KEYS.items():
        add("tolerances", key, _unit_of(key), default, TOLERANCE_DOC[key])
    for key, (_, default, what) in ALLOCATION_KEYS.items():
        add("allocation", key, "deg" if key == "betas_deg" else _unit_of(key), default, what)
    for key, what in (("lower", "per tolerance: process limit (default 0.005 mm, 0.01 deg)"),
                      ("upper", "per tolerance: upper bound (default ISO 2768-1 class v)"),
                      ("cost_coefficients", "per tolerance: the cost model's a, b, m "
                       "(illustrative defaults: a = 0.5, b = 0.5 x the ISO m limit)")):
        add("allocation", key, "-", {}, what)
    return {(k.section, k.name): k for k in rows}


KEYS = _build_keys()
# section -> the keys it accepts
SECTIONS = {k.section: set() for k in KEYS.values()}
for _k in KEYS.values():
    SECTIONS[_k.section].add(_k.name)


@dataclasses.dataclass(frozen=True)
class Study:
    """A resolved study: SI pytrees plus the resolved config (engineering units) it came from."""

    params: JointParams
    errors: Errors
    beta: float  # rad
    settings: SolverSettings | QuasiStaticSettings
    case: str
    resolved: dict
    tolerances: "ToleranceSpec | None" = None
    allocation: dict | None = None  # resolved [allocation], engineering units


def _suggest(key, allowed):
    m = difflib.get_close_matches(key, sorted(allowed), n=1)
    return f"; did you mean '{m[0]}'?" if m else f"; allowed: {', '.join(sorted(allowed))}"


def _allowed(section: str, key: str) -> str:
    """What a key accepts, in the words of its error messages: the key table's entry."""
    k = KEYS.get((section, key))
    return k.allowed if k is not None else "a number"  # inside [allocation.lower / upper / ...]


def _bad(section, key, value, problem="", allowed=None) -> ConfigError:
    """The one form of a refused value: the key, the value as written, what is wrong (if
    more than "not allowed") and what is allowed."""
    what = f": {problem}" if problem else ""
    return ConfigError(f"[{section}] {key} = {value!r}{what}; allowed: "
                       f"{_allowed(section, key) if allowed is None else allowed}")


def _number(section, key, value, allowed=None):
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise _bad(section, key, value, "not a number", allowed)
    v = float(value)
    if not math.isfinite(v):
        raise _bad(section, key, value, "not a finite number", allowed)
    return v


def _choice(section, key, value, allowed):
    """A named option: a string among ``allowed`` (any other type is refused by name, not by
    a TypeError from hashing a list)."""
    if not isinstance(value, str) or value not in allowed:
        raise _bad(section, key, value, allowed=", ".join(allowed))
    return value


def _check_unknown(raw: dict):
    for section, body in raw.items():
        if section not in SECTIONS:
            raise ConfigError(f"unknown section [{section}]{_suggest(section, SECTIONS)}")
        if not isinstance(body, dict):
            raise ConfigError(f"[{section}] = {body!r}: not a table; allowed: a table of the "
                              f"keys {', '.join(sorted(SECTIONS[section]))}")
        for key in body:
            if key not in SECTIONS[section]:
                raise ConfigError(
                    f"unknown key [{section}] {key}{_suggest(key, SECTIONS[section])}"
                )


def _joint(joint: dict, contact_body: dict):
    """[joint] and [contact] -> (JointParams, resolved dict in engineering units)."""
    kwargs, resolved_joint = {}, {}
    for key, (field, fac, unit, default) in JOINT_KEYS.items():
        raw = joint.get(key, default)
        v = _number("joint", key, raw)
        resolved_joint[key] = v
        if field is not None:
            lo, hi, lo_incl, _, disp = _RANGES[field]
            si = v * fac
            if not ((si >= lo if lo_incl else si > lo) and si < hi):
                raise _bad("joint", key, raw, "out of range")
            kwargs[field] = si
    rb, rg = resolved_joint["ball_radius_mm"], resolved_joint["groove_radius_mm"]
    if not rb < rg / 2:  # JointParams checks it too, in SI and its field names
        raise _bad("joint", "groove_radius_mm", joint.get("groove_radius_mm", rg),
                   f"six balls of ball_radius_mm = {rb!r} overlap on that circle",
                   f"groove_radius_mm > 2 x ball_radius_mm = {2 * rb:g} mm")
    support = _choice("joint", "cage_support", joint.get("cage_support", "free"),
                      [c.value for c in CageSupport])
    resolved_joint["cage_support"] = support
    contact, resolved_contact = _contact(contact_body)
    try:
        params = JointParams(**kwargs, cage_support=CageSupport(support), contact=contact)
    except ValueError as e:
        raise ConfigError(f"[joint] {e}") from None
    resolved_joint["contact"] = resolved_contact  # (moved to its own section by resolve)
    beta_deg = resolved_joint["articulation_deg"]
    gamma2 = 2.0 * resolved_joint["groove_inclination_deg"]
    if not 0.0 <= beta_deg < gamma2:
        gamma = joint.get("groove_inclination_deg", resolved_joint["groove_inclination_deg"])
        raise _bad("joint", "articulation_deg", joint.get("articulation_deg", beta_deg),
                   f"out of range for groove_inclination_deg = {gamma!r}",
                   f"[0, {gamma2:g}) deg (2 x groove_inclination_deg: there the grooves become "
                   "tangent)")
    return params, resolved_joint


def _errors(errs: dict):
    """[errors] -> (Errors, resolved dict, case name): an optional preset case, then
    explicit arrays override it."""
    case = _choice("errors", "case", errs.get("case", "ideal"), list(PAPER_CASES))
    base = PAPER_CASES[case]()
    values, resolved_err = {}, {"case": case}
    for key, (field, fac, unit, limit) in ERROR_KEYS.items():
        if key in errs:
            v = errs[key]
            if not isinstance(v, (list, tuple)) or len(v) != N_BALLS:
                raise _bad("errors", key, v, f"not a list of {N_BALLS}")
            arr = np.array([_number("errors", key, x) for x in v])
            if np.any(np.abs(arr) > limit):
                raise _bad("errors", key, v, "out of range")
            values[field] = arr * fac
        else:
            values[field] = np.asarray(getattr(base, field))
        resolved_err[key] = (np.asarray(values[field]) / fac).tolist()
    errors = Errors(**{f: values[f] for f in ERROR_FIELDS})
    if case != "ideal" and any(k in errs for k in ERROR_KEYS):
        case = "custom"
    return errors, resolved_err, case


def _solver(solver: dict):
    """[solver] -> (solution path object, resolved dict): the method picks the path."""
    method = _choice("solver", "method", solver.get("method", Method.DYNAMIC.value), METHODS)
    dyn, qs = SolverSettings(), QuasiStaticSettings()
    resolved_solver = {"method": method}
    skw, qkw = {}, {}
    for key, typ in SOLVER_KEYS.items():
        if key == "method":
            continue
        if key == "integrator":
            v = _choice("solver", key, solver.get(key, dyn.solver), sorted(SOLVERS))
            skw["solver"] = v
        elif key == "inertial":
            v = solver.get(key, qs.inertial)
            if not isinstance(v, bool):
                raise _bad("solver", key, v)
            qkw[key] = v
        else:
            default = getattr(qs if (method == "quasistatic" and key == "samples_per_revolution")
                              else dyn, key)
            v = solver.get(key, default)
            if typ is float:
                v = _number("solver", key, v)
            if not DYNAMIC_LIMITS[key][0](v):
                raise _bad("solver", key, v)
            skw[key] = v
            if key == "samples_per_revolution":
                qkw[key] = v
        resolved_solver[key] = v
    try:
        # the dynamic keys are validated whichever path runs: a bad value is an error even
        # where a command (montecarlo, allocate) runs the quasi-static path and ignores it
        dyn_settings = SolverSettings(**{k: v for k, v in skw.items()
                                         if k != "samples_per_revolution"})
        if method == "dynamic":
            dyn_settings = SolverSettings(**skw)
        settings = dyn_settings if method == "dynamic" else QuasiStaticSettings(**qkw)
    except ValueError as e:
        raise ConfigError(f"[solver] {e}") from None
    return settings, resolved_solver


def resolve(raw: dict | None = None, overrides: dict | None = None) -> Study:
    """Validate a config dict (as read from TOML) with flag overrides {section: {key: v}}."""
    raw = {} if raw is None else raw
    if not isinstance(raw, dict):
        raise ConfigError(f"configuration must be a table, got {type(raw).__name__}")
    merged = {s: dict(raw.get(s, {}) or {}) if isinstance(raw.get(s, {}), dict) else raw[s]
              for s in raw}
    for s, body in (overrides or {}).items():
        merged.setdefault(s, {})
        merged[s].update({k: v for k, v in body.items() if v is not None})
    _check_unknown(merged)
    joint = merged.get("joint", {})
    errs = merged.get("errors", {})
    solver = merged.get("solver", {})

    params, resolved_joint = _joint(joint, merged.get("contact", {}))
    beta_deg = resolved_joint["articulation_deg"]
    errors, resolved_err, case = _errors(errs)
    settings, resolved_solver = _solver(solver)
    tolerances, resolved_tol = _tolerances(merged.get("tolerances", {}))
    allocation = _allocation(merged.get("allocation", {}), tolerances.distribution[0])
    resolved_contact = resolved_joint.pop("contact")
    resolved = {"joint": resolved_joint, "contact": resolved_contact,
                "errors": resolved_err, "solver": resolved_solver,
                "tolerances": resolved_tol, "allocation": allocation}
    return Study(params, errors, beta_deg * DEG, settings, case if errs else "ideal", resolved,
                 tolerances, allocation)


def _contact(body: dict):
    """[contact] -> (PaperContact() | ClearanceContact(...), resolved dict in mm)."""
    model = _choice("contact", "model", body.get("model", "paper"), CONTACT_MODELS)
    defaults = ClearanceContact()
    resolved = {"model": model}
    if model == "paper":
        extra = sorted(k for k in body if k != "model")
        if extra:
            raise _bad("contact", extra[0], body[extra[0]], "a key of the clearance model",
                       'only with model = "clearance" (the paper\'s springs have no clearance)')
        return PaperContact(), resolved
    kw = {}
    for key, (field, fac, unit, lo, hi) in CONTACT_KEYS.items():
        raw = body.get(key, getattr(defaults, field) / fac)
        v = _number("contact", key, raw)
        if not ((v > lo if field == "conformity" else v >= lo) and v < hi):
            raise _bad("contact", key, raw, "out of range")
        kw[field] = v * fac
        resolved[key] = v
    return ClearanceContact(**kw), resolved


def _allocation(body: dict, distribution: str) -> dict:
    """Validate [allocation] (types and names here; the ranges as ``AllocationProblem``
    checks them, under the file's key names) -> the resolved dict."""
    out = {}
    for key, (typ, default, what) in ALLOCATION_KEYS.items():
        v = body.get(key, default)
        if v is None:
            out[key] = None
            continue
        if typ is float:
            v = _number("allocation", key, v)
        elif typ is list:
            v = list(v) if isinstance(v, (list, tuple)) else [v]
            if key == "betas_deg":
                v = [_number("allocation", key, x) for x in v]
            else:
                for x in v:
                    if not isinstance(x, str) or x not in TOLERANCE_KEYS:
                        m = difflib.get_close_matches(str(x), TOLERANCE_KEYS, n=1)
                        raise _bad("allocation", key, x, "not a tolerance"
                                   + (f" (did you mean '{m[0]}'?)" if m else ""))
        elif not isinstance(v, typ) or (typ is int and isinstance(v, bool)):
            raise _bad("allocation", key, v)
        out[key] = v
    for table in ("lower", "upper"):
        t = body.get(table, {})
        if not isinstance(t, dict):
            raise ConfigError(f"[allocation.{table}] = {t!r}: not a table; allowed: a table "
                              "of tolerance keys")
        for k, v in t.items():
            if k not in TOLERANCE_KEYS:
                raise ConfigError(f"unknown key [allocation.{table}] {k}"
                                  f"{_suggest(k, TOLERANCE_KEYS)}")
            _number(f"allocation.{table}", k, v)
        out[table] = {k: float(v) for k, v in t.items()}
    cc = body.get("cost_coefficients", {})
    if not isinstance(cc, dict):
        raise ConfigError(f"[allocation.cost_coefficients] = {cc!r}: not a table; allowed: "
                          "one table of a, b, m per tolerance key")
    out["cost_coefficients"] = {}
    for k, coef in cc.items():
        if k not in TOLERANCE_KEYS:
            raise ConfigError(f"unknown key [allocation.cost_coefficients] {k}"
                              f"{_suggest(k, TOLERANCE_KEYS)}")
        if not isinstance(coef, dict):
            raise ConfigError(f"[allocation.cost_coefficients.{k}] = {coef!r}: not a table; "
                              "allowed: a table of a, b, m")
        for c in coef:
            if c not in ("a", "b", "m"):
                raise ConfigError(f"unknown key [allocation.cost_coefficients.{k}] {c}; "
                                  "allowed: a, b, m")
        out["cost_coefficients"][k] = {c: _number(f"allocation.cost_coefficients.{k}", c, x)
                                       for c, x in coef.items()}
    from .allocate.configured import ConfiguredAllocationError, from_config

    try:  # the ranges, as the allocation problem checks them (nothing is computed)
        from_config(out, distribution)
    except ConfiguredAllocationError as e:
        raise ConfigError(str(e)) from None
    return out


def _tolerances(body: dict):
    from .montecarlo import DISTRIBUTIONS, ToleranceSpec

    dist = _choice("tolerances", "distribution", body.get("distribution", "uniform"),
                   list(DISTRIBUTIONS))
    values, resolved = {}, {"distribution": dist}
    for key, (default, limit) in TOLERANCE_KEYS.items():
        v = body.get(key, default)
        if isinstance(v, (list, tuple)):
            if len(v) != N_BALLS:
                raise _bad("tolerances", key, v, f"not one number or a list of {N_BALLS}")
            arr = np.array([_number("tolerances", key, x) for x in v])
        else:
            arr = np.full(N_BALLS, _number("tolerances", key, v))
        if np.any(arr < 0) or np.any(arr > limit):
            raise _bad("tolerances", key, v, "out of range")
        values[key] = arr
        resolved[key] = arr.tolist() if isinstance(v, (list, tuple)) else float(arr[0])
    return ToleranceSpec.from_engineering(dist, **values), resolved


def load(path: str | Path | None, overrides: dict | None = None) -> Study:
    """Read a TOML study file (or none) and apply flag overrides."""
    raw = {}
    if path is not None:
        path = Path(path)
        if not path.is_file():
            raise ConfigError(f"config file {str(path)!r} does not exist")
        try:
            raw = tomllib.loads(path.read_text())
        except tomllib.TOMLDecodeError as e:
            raise ConfigError(f"config file {str(path)!r} is not valid TOML: {e}") from None
    return resolve(raw, overrides)
