"""Every key of a study file, in one table: ``KEYS`` (unit, default, what it accepts, what it
means), and the per-section conversion tables the loader (``config``) reads them with.  The
loader's refusal messages, ``rzeppa init-config`` and the documentation's configuration
reference are all written from here, so none of them can drift from what is checked."""

from __future__ import annotations

import dataclasses

from .allocate.configured import CONFIG_KEY, CONFIGURED_ALLOWED
from .allocate.problem import ALLOWED
from .dynamic import LIMITS as DYNAMIC_LIMITS
from .errors import N_BALLS, PAPER_CASES
from .params import _RANGES, DEG, MM, RPM, CageSupport, ClearanceContact
from .quasistatic import QuasiStaticSettings
from .simulate import INTEGRATORS, Method, SolverSettings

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
    "refine": bool,  # quasistatic only: Monte Carlo's extrema looked for between the samples
}
METHODS = [m.value for m in Method]
SOLVER_DOC = {
    "method": "solution path: dynamic (time integration) or quasistatic (equilibrium sweep)",
    "integrator": "dynamic: the diffrax solver (auto: explicit Tsit5, or implicit Kvaerno4 "
                  "where a stiff mode that does not oscillate limits it)",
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
    "refine": "quasistatic: Monte Carlo's peak-to-peak and max |r| also between the samples "
    "(slower)",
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
    "verify_samples": (int, 10_000, "fresh joints per angle in each round of the check"),
    "max_corrections": (int, 3, "rounds of the correction loop after the first check"),
    "slack": (float, 0.05, "loosen a check that holds with the percentile under 1 - slack of "
              "the target"),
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
ALLOCATION_UNITS = {"target_pct": "%", "betas_deg": "deg"}  # the others: none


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
        return {"method": ", ".join(METHODS), "integrator": ", ".join(INTEGRATORS),
                "inertial": "true, false", "refine": "true, false"}.get(key) \
            or DYNAMIC_LIMITS[key][1]
    if section == "tolerances":
        if key == "distribution":
            return "uniform, normal"
        limit, unit = TOLERANCE_KEYS[key][1], ERROR_KEYS[key][2]  # the same keys, units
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
                       "inertial": q.inertial, "refine": q.refine}
    for key in SOLVER_KEYS:
        add("solver", key, "-", solver_defaults.get(key, getattr(d, key, None)),
            SOLVER_DOC[key])
    add("tolerances", "distribution", "-", "uniform", TOLERANCE_DOC["distribution"])
    for key, (default, _) in TOLERANCE_KEYS.items():
        add("tolerances", key, ERROR_KEYS[key][2], default, TOLERANCE_DOC[key])
    for key, (_, default, what) in ALLOCATION_KEYS.items():
        add("allocation", key, ALLOCATION_UNITS.get(key, "-"), default, what)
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


def keys_of(section: str) -> list[Key]:
    """The keys of one section, in the table's order."""
    return [k for k in KEYS.values() if k.section == section]
