"""What several kinds of report say alike: the joint, the conditions, the pressure check."""

from __future__ import annotations

from ._model import Num

from ..limits import CONTACT_NAMES, STATIC_PRESSURE_LIMIT_MPA


def has_errors(config: dict) -> bool:
    """Whether the run's configuration has any nonzero manufacturing error."""
    errs = (config or {}).get("errors") or {}
    return any(isinstance(v, list) and any(float(x) != 0.0 for x in v) for v in errs.values())


def largest_excitations(excitation: dict, k: int = 3) -> list[str]:
    """The ``k`` error types whose one window / groove at its tolerance limit excites order 1
    or 2 most (``sensitivity.json``'s ideal-joint table; types without a tolerance left out):
    the answer the command prints and the report states."""
    amp = {name: max(row.get("order_1_at_tolerance_pct") or 0.0,
                     row.get("order_2_at_tolerance_pct") or 0.0)
           for name, row in excitation.items() if row.get("tolerance")}
    return sorted(amp, key=lambda name: -amp[name])[:k]


def joint_label(run: dict) -> str:
    """What was simulated, in words: the paper's case, or the study file's own errors (a
    study file with errors names its case "ideal" although the joint is not)."""
    case = run.get("case") or (run.get("config") or {}).get("errors", {}).get("case", "ideal")
    if case == "ideal":
        return ("a joint with the errors given in the study file" if has_errors(run.get("config"))
                else "the ideal joint (no manufacturing error)")
    return f"the paper's {case} error case"


def conditions(run: dict) -> str:
    """The operating point from the run's configuration: speed, torque, contact model."""
    joint = (run.get("config") or {}).get("joint") or {}
    contact = ((run.get("config") or {}).get("contact") or {}).get("model", "paper")
    bits = []
    if "speed_rpm" in joint:
        bits.append(f"{joint['speed_rpm']:g} rpm")
    if "torque_Nm" in joint:
        bits.append(f"{joint['torque_Nm']:g} N m resisting torque")
    bits.append(f"{contact} contact model")
    return ", ".join(bits)


def pressure_warnings(data: dict, file: str) -> list:
    """A warning per kind of contact whose peak Hertz pressure passes the static limit (the
    same test as ``study.pressure_warnings``, with the number linked to its JSON entry)."""
    by = data.get("peak_contact_pressure_by_contact_MPa") or {}
    out = []
    for contact, p in by.items():
        if p is not None and p > STATIC_PRESSURE_LIMIT_MPA:
            out.append([f"The peak contact pressure at the {CONTACT_NAMES.get(contact, contact)} "
                        "contact, ",
                        Num(p, "MPa", f"{file}#peak_contact_pressure_by_contact_MPa.{contact}"),
                        ", passes the static limit of ball-bearing practice (ISO 76: ",
                        Num(STATIC_PRESSURE_LIMIT_MPA, "MPa"), "): the steel yields there, and "
                        "the elastic (Hertz) model no longer describes the joint."])
    return out


def json_warnings(data: dict) -> list:
    """Warnings the study itself recorded (a top-level ``warnings`` list of strings)."""
    return [[str(w)] for w in data.get("warnings") or []]
