"""The paper's study (Valentini 2013, Figures 6-14) and the checks it leaves out, as data.

``run_study`` simulates the ideal joint and the paper's three errors at each articulation
angle, plus the studies that explain where our numbers differ from the paper's (pressure
angle, cage support, error size, the flatness pattern's circumferential orders).  It returns
plain dicts in engineering units (%, N, N m, deg, mm); ``plots`` draws them and ``report``
writes the table and the discussion.  Everything here is orchestration in Python; each
simulation is the one jit-compiled program of ``simulate`` (one compilation for every error
value, angle and pressure angle; one more for the bisector-held cage).
"""

from __future__ import annotations

import dataclasses
import math
import time
from typing import Callable

import jax
import numpy as np

from .errors import (
    N_BALLS,
    PAPER_FLATNESS_MM,
    PAPER_FLATNESS_SEED,
    PAPER_INCLINATION_DEG,
    PAPER_RADIUS_MM,
    PAPER_CASES,
    Errors,
    paper_flatness,
)
from .contact import MODELS
from .limits import CONTACT_NAMES, STATIC_PRESSURE_LIMIT_MPA
from .params import DEG, MM, CageSupport, JointParams
from .progress import Log

MAX_ORDER = 12
ERROR_CASES = ("flatness", "groove_radius", "groove_inclination")
CASES = ("ideal",) + ERROR_CASES
TITLES = {
    "ideal": "ideal joint",
    "flatness": f"cage flatness error (window offsets uniform in ±{PAPER_FLATNESS_MM:g} mm, "
    f"seed {PAPER_FLATNESS_SEED})",
    "groove_radius": f"inner groove radius error (+{PAPER_RADIUS_MM:g} mm on groove 1)",
    "groove_inclination": f"inner groove inclination error (+{PAPER_INCLINATION_DEG:g} deg on "
    "groove 1)",
}
# The paper's figure numbers: irregularity, bearing force, bearing moment (inner ring).
PAPER_FIGURES = {"flatness": (6, 7, 8), "groove_radius": (9, 10, 11),
                 "groove_inclination": (12, 13, 14)}

# What Valentini (2013) reports, from the text of its Results section (the figures carry no
# other numbers).  "irregularity_max_pct_15deg" is "reaches a maximum of ..." at 15 deg, read
# as the largest |omega_o / omega_in - 1| (half a peak-to-peak for a pure sine).
PAPER = {
    "ideal": {
        "irregularity_max_pct_15deg": 0.0,
        "irregularity_orders": "none (constant speed)",
        "bearing_orders": "none (constant, balancing C2 = T tan(beta/2))",
        "bearing_mean": "balances the secondary torque C2",
        "beta_trend": "-",
    },
    "flatness": {
        "irregularity_max_pct_15deg": 0.3,
        "irregularity_orders": "1x",
        "bearing_orders": "2x",
        "bearing_mean": "almost the same as the ideal case",
        "beta_trend": "about linear in beta",
    },
    "groove_radius": {
        "irregularity_max_pct_15deg": 2.1e-3,
        "irregularity_orders": "1x",
        "bearing_orders": "1x",
        "bearing_mean": "differs from the ideal case",
        "beta_trend": "increasing",
    },
    "groove_inclination": {
        "irregularity_max_pct_15deg": 0.25,
        "irregularity_orders": "1x, with a 2x part growing with beta",
        "bearing_orders": "1x and 2x, same trend as the irregularity",
        "bearing_mean": "the same as the ideal case",
        "beta_trend": "increasing (both parts)",
    },
}


@dataclasses.dataclass(frozen=True)
class StudyPlan:
    """What ``run_study`` computes.  ``reference_beta_deg`` is where the side studies run."""

    betas_deg: tuple[float, ...] = (0.0, 5.0, 10.0, 15.0)
    reference_beta_deg: float = 15.0
    pressure_angles_deg: tuple[float, ...] = (30.0, 45.0, 60.0)
    error_scales: tuple[float, ...] = (0.5, 1.0, 2.0)
    cage_support: bool = True
    contact_comparison: bool = True  # the error cases with the other contact model too
    flatness_decomposition: bool = True
    flatness_seeds: int = 16  # other random flatness patterns (the paper's is not published)

    def __post_init__(self):
        for b in self.betas_deg + (self.reference_beta_deg,):
            if not 0.0 <= b < 20.0:
                raise ValueError(f"articulation angle {b:g} deg out of range; allowed [0, 20) deg")
        if self.reference_beta_deg not in self.betas_deg:
            raise ValueError(
                f"reference_beta_deg = {self.reference_beta_deg} must be one of betas_deg "
                f"{self.betas_deg}"
            )
        for a in self.pressure_angles_deg:
            if not 0.0 < a < 90.0:
                raise ValueError(f"pressure angle {a:g} deg out of range; allowed (0, 90) deg")
        if self.flatness_seeds < 0:
            raise ValueError(f"flatness_seeds must be >= 0, got {self.flatness_seeds}")
        if any(s <= 0 for s in self.error_scales):
            raise ValueError(f"error scales must be positive, got {self.error_scales}")


def _periodic(x):
    return np.asarray(x)[:-1]


def _orders(x, spr: int) -> np.ndarray:
    """Amplitude of rotation orders 0..MAX_ORDER (0: the mean) of a whole-revolution signal."""
    from . import metrics

    return np.asarray(metrics.order_amplitudes(np.asarray(x), spr, MAX_ORDER))


def _signal_stats(x, spr: int, scale: float = 1.0) -> dict:
    x = np.asarray(x) * scale
    p = _periodic(x)
    return {
        "mean": float(np.mean(p)),
        "peak_to_peak": float(np.max(p) - np.min(p)),
        "orders": _orders(x, spr).tolist(),
    }


LOST_FRACTION = 0.01  # a ball "has lost contact" below 1 % of its nominal load


def _intervals(mask, theta_deg) -> list[list[float]]:
    """[start, end] input angles [deg] of the runs where ``mask`` holds (periodic samples)."""
    out, start = [], None
    for i, m in enumerate(mask):
        if m and start is None:
            start = theta_deg[i]
        if not m and start is not None:
            out.append([float(start), float(theta_deg[i])])
            start = None
    if start is not None:
        out.append([float(start), float(theta_deg[-1])])
    return out


def contact_forces_per_ball(contact, obs, sl=slice(None)) -> np.ndarray:
    """Largest normal contact force of each ball, groove or cage, over the samples ``sl``
    (6,) [N]: the contact model's groove contact forces (the clearance model's flanks, the
    paper's ball-ball spring, eq. 6, on each of the ball's two groove contacts) and the
    ball-cage force."""
    groove = contact.groove_contact_forces(obs)[sl]
    cage = np.abs(np.asarray(obs.ball_cage_force)[sl])
    return np.maximum(groove.max(axis=(0, 2)), cage.max(axis=0))


def contact_record(result, params: JointParams) -> dict:
    """Contact loads of one run (last revolution): the peak contact force (largest ball-groove
    or ball-cage normal force), per ball and overall [N]; each ball's share of the torque
    [N m] (mean, min); and where each ball loses contact (its force from the inner ring, or
    from the cage, below 1 % of the nominal), as input-angle intervals [deg]."""
    spr = result.samples_per_revolution
    sl = slice(-spr - 1, None)
    obs = result.obs
    cage = np.abs(np.asarray(obs.ball_cage_force)[sl])
    per_ball = contact_forces_per_ball(params.contact, obs, sl)
    torque = np.asarray(obs.ball_torque)[sl]
    theta = np.asarray(result.theta_in)[sl]
    theta_deg = (theta - theta[0]) / DEG
    inner = np.asarray(obs.ball_groove_force)[sl]  # force of the inner ring on the ball
    f_groove_nom = float(params.contact.nominal_groove_load(params))
    f_cage_nom = float(params.nominal_ball_cage_load)
    return {
        "model": params.contact.name,
        "peak_contact_force_N": float(per_ball.max()),
        "peak_contact_force_per_ball_N": per_ball.tolist(),
        "ball_torque_mean_Nm": torque[:-1].mean(axis=0).tolist(),
        "ball_torque_min_Nm": torque.min(axis=0).tolist(),
        "groove_contact_lost_deg": [
            _intervals(inner[:, j] < LOST_FRACTION * f_groove_nom, theta_deg)
            for j in range(N_BALLS)],
        "cage_contact_lost_deg": [
            _intervals(cage[:, j] < LOST_FRACTION * f_cage_nom, theta_deg)
            for j in range(N_BALLS)],
        **pressure_record(params, obs, sl),
    }


def pressure_record(params: JointParams, obs, sl=slice(None)) -> dict:
    """Peak Hertz contact pressure over the samples ``sl`` [MPa]: overall and by kind of
    contact (clearance model: inner flank, outer flank, cage window; the paper's springs:
    ball-groove and cage window, by the paper's own Roark law), and a warning for each kind
    past ISO 76's static limit; None where a contact model defines no contact geometry."""
    by_contact = params.contact.peak_pressures(params, obs, sl)
    if by_contact is None:
        return {"peak_contact_pressure_MPa": None, "peak_contact_pressure_by_contact_MPa": None,
                "pressure_warnings": []}
    peaks = {k: float(np.max(v)) / 1e6 for k, v in by_contact.items()}
    return {"peak_contact_pressure_MPa": max(peaks.values()),
            "peak_contact_pressure_by_contact_MPa": peaks,
            "pressure_warnings": pressure_warnings(peaks)}


def pressure_warnings(peaks_mpa: dict) -> list[str]:
    """One line per kind of contact whose peak Hertz pressure [MPa] passes the static limit
    of ball-bearing practice (ISO 76): the steel yields there, and the elastic model's answer
    (forces, irregularity) no longer describes the joint."""
    return [f"peak contact pressure {p:.0f} MPa at the {CONTACT_NAMES.get(k, k)} contact "
            f"passes the static limit of ball contacts (ISO 76: "
            f"{STATIC_PRESSURE_LIMIT_MPA:.0f} MPa): the steel yields there and the elastic "
            "(Hertz) model no longer describes the joint"
            for k, p in peaks_mpa.items() if p > STATIC_PRESSURE_LIMIT_MPA]


def record(result) -> dict:
    """Engineering-unit summary of one run (last measured revolution): irregularity in %,
    inner-ring bearing force |F| [N] and moment |M| [N m] (magnitudes of the reactions in the
    ground frame; the moment is the bearing's, perpendicular to the ring's axis), their means,
    peak-to-peak fluctuations and order amplitudes 0..12, and the traces for the figures."""
    spr = result.samples_per_revolution
    sl = slice(-spr - 1, None)
    r = np.asarray(result.irregularity)[sl]
    force = np.linalg.norm(np.asarray(result.obs.inner_bearing_force)[sl], axis=-1)
    moment = np.linalg.norm(np.asarray(result.obs.inner_bearing_moment)[sl], axis=-1)
    theta = np.asarray(result.theta_in)[sl]
    irr = _signal_stats(r, spr, 100.0)
    irr["max_abs"] = float(np.max(np.abs(_periodic(r)))) * 100.0
    irr["rms"] = float(np.sqrt(np.mean((_periodic(r) - np.mean(_periodic(r))) ** 2))) * 100.0
    return {
        "irregularity_pct": irr,
        "bearing_force_N": _signal_stats(force, spr),
        "bearing_moment_Nm": _signal_stats(moment, spr),
        "min_ball_groove_force_N": float(np.min(np.asarray(result.obs.ball_groove_force)[sl])),
        "max_ball_groove_force_N": float(np.max(np.asarray(result.obs.ball_groove_force)[sl])),
        "trace": {
            "rotation_deg": ((theta - theta[0]) / DEG).tolist(),
            "irregularity_pct": (r * 100.0).tolist(),
            "bearing_force_N": force.tolist(),
            "bearing_moment_Nm": moment.tolist(),
        },
    }


def scaled(errors: Errors, factor: float) -> Errors:
    return jax.tree.map(lambda x: factor * x, errors)


def flatness_components(errors: Errors) -> dict[int, Errors]:
    """The cage-flatness pattern split into its circumferential orders n = 0..3 (DFT over the
    six windows at pitch 60 deg); the four patterns add up to the original exactly."""
    h = np.asarray(errors.cage_flatness)
    c = np.fft.fft(h)
    parts = {}
    for n in range(4):
        keep = np.zeros(N_BALLS, complex)
        keep[n] = c[n]
        keep[-n] = c[-n]
        parts[n] = Errors(cage_flatness=np.real(np.fft.ifft(keep)))
    return parts


def fit_exponent(x, y) -> float:
    """Least-squares slope of log y against log x (the measured power law y ~ x^p)."""
    lx, ly = np.log(np.asarray(x, float)), np.log(np.asarray(y, float))
    return float(np.polyfit(lx, ly, 1)[0])


def dominant_order(orders) -> int:
    a = np.asarray(orders)[1:]
    return int(np.argmax(a)) + 1


Simulator = Callable[[JointParams, Errors, float], object]


class _Runner:
    """Runs one case and records it, counting and (if ``progress``) reporting each run."""

    def __init__(self, simulate_fn: Simulator, progress: bool):
        self.simulate_fn, self.log, self.done = simulate_fn, Log(progress), 0

    def __call__(self, p, e, beta_deg, label, fn=None):
        t0 = time.perf_counter()
        result = (self.simulate_fn if fn is None else fn)(p, e, beta_deg * DEG)
        rec = record(result)
        rec["contact"] = contact_record(result, p)
        self.done += 1
        self.log(f"  [{self.done:3d}] {label:<58s} {time.perf_counter() - t0:6.1f} s")
        return rec


def _strip(rec):
    return {k: v for k, v in rec.items() if k != "trace"}


def _beta_growth(out, plan: StudyPlan) -> dict:
    """Measured exponent of the dominant order's growth over the non-zero angles."""
    growth, ref_key = {}, f"{plan.reference_beta_deg:g}"
    for case in ERROR_CASES:
        bs = [b for b in plan.betas_deg if b > 0]
        recs = out["cases"][case]["betas"]
        k = dominant_order(recs[ref_key]["irregularity_pct"]["orders"])
        amps = [recs[f"{b:g}"]["irregularity_pct"]["orders"][k] for b in bs]
        growth[case] = {"order": k, "betas_deg": bs, "amplitude_pct": amps,
                        "exponent": fit_exponent(bs, amps) if len(bs) > 1 else None}
    return growth


def _error_scale(run, out, plan: StudyPlan, params, errors) -> dict:
    b_ref = plan.reference_beta_deg
    scaling = {}
    for case in ERROR_CASES:
        recs = {}
        for s in plan.error_scales:
            if s == 1.0:
                recs[f"{s:g}"] = _strip(out["cases"][case]["betas"][f"{b_ref:g}"])
            else:
                recs[f"{s:g}"] = _strip(run(params, scaled(errors[case], s), b_ref,
                                            f"{case} x {s:g}, beta {b_ref:g} deg"))
        k = dominant_order(recs["1"]["irregularity_pct"]["orders"]) if "1" in recs else 1
        amps = [recs[f"{s:g}"]["irregularity_pct"]["orders"][k] for s in plan.error_scales]
        scaling[case] = {"order": k, "scales": list(plan.error_scales), "runs": recs,
                         "exponent": fit_exponent(plan.error_scales, amps)
                         if len(plan.error_scales) > 1 else None}
    return scaling


def _pressure_angle(run, out, plan: StudyPlan, params, errors) -> dict:
    b_ref, pa = plan.reference_beta_deg, {}
    for case in CASES:
        recs = {}
        for a in plan.pressure_angles_deg:
            if math.isclose(a * DEG, float(params.pressure_angle)):
                recs[f"{a:g}"] = _strip(out["cases"][case]["betas"][f"{b_ref:g}"])
            else:
                p = dataclasses.replace(params, pressure_angle=a * DEG)
                recs[f"{a:g}"] = _strip(
                    run(p, errors[case], b_ref, f"{case}, pressure angle {a:g} deg"))
        pa[case] = recs
    return pa


def _cage_support(run, out, plan: StudyPlan, params, errors) -> dict:
    b_ref = plan.reference_beta_deg
    other = (CageSupport.BISECTOR if params.cage_support is CageSupport.FREE
             else CageSupport.FREE)
    p_other = dataclasses.replace(params, cage_support=other)
    return {case: {
        params.cage_support.value: _strip(out["cases"][case]["betas"][f"{b_ref:g}"]),
        other.value: _strip(run(p_other, errors[case], b_ref, f"{case}, cage {other.value}")),
    } for case in CASES}


def _contact_comparison(run, out, plan: StudyPlan, params, errors, contact_fn,
                        contact_method) -> dict:
    """The same cases at the same angles with the other contact model (the paper's springs
    or the clearance model): irregularity, loads, peak contact forces, lift-off
    (``contact_fn``, if given, runs both: the full dynamic study compares on the
    quasi-static path, see docs/guides/clearance.md)."""
    other = next(m() for name, m in MODELS.items() if name != params.contact.name)
    p_other = dataclasses.replace(params, contact=other)
    cmp: dict = {"models": [params.contact.name, other.name],
                 "clearance": params.contact.describe() or other.describe(),
                 "method": "same as the study" if contact_fn is None else contact_method,
                 "cases": {}}
    for case in CASES:
        per_beta = {}
        for b in [b for b in plan.betas_deg if b > 0]:
            key = f"{b:g}"
            label = f"{case}, beta {b:g} deg"
            if contact_fn is None:
                this = _strip(out["cases"][case]["betas"][key])
                that = _strip(run(p_other, errors[case], b, f"{label}, {other.name} contact"))
            else:
                this = _strip(run(params, errors[case], b,
                                  f"{label}, {params.contact.name} contact, {contact_method}",
                                  contact_fn))
                that = _strip(run(p_other, errors[case], b,
                                  f"{label}, {other.name} contact, {contact_method}",
                                  contact_fn))
            per_beta[key] = {params.contact.name: this, other.name: that}
        cmp["cases"][case] = per_beta
    return cmp


def _flatness_decomposition(run, plan: StudyPlan, params, errors) -> dict:
    dec = {"pattern_mm": (np.asarray(errors["flatness"].cage_flatness) / MM).tolist()}
    for n, e in flatness_components(errors["flatness"]).items():
        rec = _strip(run(params, e, plan.reference_beta_deg,
                         f"flatness pattern order n = {n} alone"))
        rec["pattern_mm"] = (np.asarray(e.cage_flatness) / MM).tolist()
        rec["pattern_amplitude_mm"] = float(np.max(np.abs(e.cage_flatness)) / MM)
        dec[f"n={n}"] = rec
    return dec


def _flatness_seeds(run, plan: StudyPlan, params) -> dict:
    seeds = {}
    for i in range(plan.flatness_seeds):
        seed = PAPER_FLATNESS_SEED + 1 + i
        e = paper_flatness(jax.random.key(seed))
        rec = _strip(run(params, e, plan.reference_beta_deg, f"flatness, seed {seed}"))
        rec["pattern_mm"] = (np.asarray(e.cage_flatness) / MM).tolist()
        seeds[str(seed)] = rec
    return seeds


def run_study(
    simulate_fn: Simulator,
    plan: StudyPlan = StudyPlan(),
    params: JointParams | None = None,
    progress: bool = True,
    contact_fn: Simulator | None = None,
    contact_method: str = "quasistatic",
) -> dict:
    """Run the whole study with ``simulate_fn(params, errors, beta_rad) -> SimulationResult``.

    ``contact_fn`` (optional) runs the contact-model comparison, both models (by default the
    study's own runs serve for the study's model); ``contact_method`` names its path.

    Returns {"cases": {case: {"errors": ..., "betas": {beta: record}}}, "paper": PAPER,
    "sensitivity": {...}, "timing": {...}}, engineering units throughout.
    """
    params = JointParams() if params is None else params
    t_start = time.perf_counter()
    run = _Runner(simulate_fn, progress)
    errors = {c: PAPER_CASES[c]() for c in CASES}
    out: dict = {"cases": {}, "paper": PAPER, "sensitivity": {}}
    for case in CASES:
        betas = {}
        for b in plan.betas_deg:
            betas[f"{b:g}"] = run(params, errors[case], b, f"{case}, beta {b:g} deg")
        out["cases"][case] = {"errors": errors[case].to_engineering(), "betas": betas}
    sens = out["sensitivity"]
    sens["beta_growth"] = _beta_growth(out, plan)
    if plan.error_scales:
        sens["error_scale"] = _error_scale(run, out, plan, params, errors)
    if plan.pressure_angles_deg:
        sens["pressure_angle"] = _pressure_angle(run, out, plan, params, errors)
    if plan.cage_support:
        sens["cage_support"] = _cage_support(run, out, plan, params, errors)
    if plan.contact_comparison:
        sens["contact_model"] = _contact_comparison(run, out, plan, params, errors, contact_fn,
                                                    contact_method)
    if plan.flatness_decomposition:
        sens["flatness_decomposition"] = _flatness_decomposition(run, plan, params, errors)
    if plan.flatness_seeds:
        sens["flatness_seeds"] = _flatness_seeds(run, plan, params)
    out["plan"] = dataclasses.asdict(plan)
    out["timing"] = {"runs": run.done, "wall_s": time.perf_counter() - t_start}
    return out


__all__ = [
    "CASES",
    "ERROR_CASES",
    "PAPER",
    "StudyPlan",
    "record",
    "run_study",
    "flatness_components",
    "fit_exponent",
    "dominant_order",
    "scaled",
]
