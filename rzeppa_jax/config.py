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

from .errors import FIELDS as ERROR_FIELDS
from .errors import N_BALLS, PAPER_CASES, Errors
from .params import _RANGES, DEG, CageSupport, ClearanceContact, JointParams, PaperContact
from .quasistatic import QuasiStaticSettings
from .simulate import INTEGRATORS, Method, SolverSettings
from .config_keys import (  # the loader's tables (KEYS, SECTIONS also read as config.*)
    JOINT_KEYS,
    ERROR_KEYS,
    CONTACT_MODELS,
    CONTACT_KEYS,
    SOLVER_KEYS,
    METHODS,
    TOLERANCE_KEYS,
    ALLOCATION_KEYS,
    ALLOCATION_TABLES,  # noqa: F401  (read as config.ALLOCATION_TABLES)
    KEYS,
    SECTIONS,
    DYNAMIC_LIMITS,
)


class ConfigError(ValueError):
    """A configuration value or key that cannot be used (message is one line)."""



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
            v = _choice("solver", key, solver.get(key, dyn.solver), INTEGRATORS)
            skw["solver"] = v
        elif key in ("inertial", "refine"):
            v = solver.get(key, getattr(qs, key))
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
