"""Tolerance allocation: the cheapest tolerances that meet a target irregularity.

The question a designer asks: "which tolerance on each feature keeps the P99 of the speed
irregularity below 0.1 % at 5, 10 and 15 deg, at least cost?"  Posed here as

    minimise    C(t) = sum over features of c_k(t_k)            (manufacturing cost)
    subject to  Q_p(t; beta_j) <= target      for every articulation angle beta_j
                t_lo <= t <= t_hi                                 (process limit, ISO class v)

with ``Q_p`` the p-th percentile of the irregularity over random errors uniformly (or
normally) distributed within the tolerances.  ``Q_p`` is estimated by Monte Carlo with common
random numbers: the standard samples ``xi`` are drawn once, errors are ``t * xi``, so the
estimate is a deterministic, piecewise-smooth function of ``t`` whose gradient is that of the
order statistic(s) it interpolates: one vmapped reverse pass per sample through the
quasi-static path's implicit adjoint.

Optimiser: optax (Adam by default, L-BFGS as an option; measured comparison in
``OptimiserSettings``) on ``u = log t`` (tolerances span decades; log space makes a step a
relative change) with the box projected after each step, on the augmented Lagrangian of the
inequality constraints (Powell-Hestenes-Rockafellar form)

    L(u, lam) = C(u) / C_0 + sum_j [max(0, lam_j + rho g_j(u))^2 - lam_j^2] / (2 rho),
    g_j = Q_p(t; beta_j) / target - 1,

with the multipliers updated every few steps, ``lam_j <- max(0, lam_j + rho g_j)`` (an
inexact method of multipliers: one model evaluation per iteration, the cost that counts).
Stopping rule: the last ``patience`` iterations are all feasible within ``feasibility_tol``
and changed the cost by less than ``rtol`` and every tolerance by less than ``xtol`` (in log
t); otherwise ``max_iter``.  The returned tolerances are the iterate that is cheapest once
scaled onto the constraint, so scaled (they meet it on the optimisation sample, ``g <= 0``).

Verification: a fresh, independent, larger sample (another seed) re-estimates the percentile
at every angle with its bootstrap confidence interval; the report says whether the target holds.

Cost models (per machined feature: each of the six cage windows and 2 x 6 grooves, ``t`` in
mm or deg; the coefficients are user inputs, the defaults are illustrative only):
  - reciprocal  ``c = a + b / t``          Chase, Greenwood, Loosli & Hauglund (1990), "Least
    cost tolerance allocation for mechanical assemblies with automated process selection",
    Manufacturing Review 3(1), 49-59; Chase & Greenwood (1988), Manufacturing Review 1(1).
  - exponential ``c = a + b exp(-m t)``    Speckhart (1972), "Calculation of tolerance based
    on a minimum cost approach", ASME J. Eng. Ind. 94(2), 447-453.
"""
from .costs import COST_KINDS as COST_KINDS
from .costs import ISO_2768 as ISO_2768
from .costs import MODEL_UPPER as MODEL_UPPER
from .costs import PROCESS_LIMIT as PROCESS_LIMIT
from .costs import CostModel as CostModel
from .costs import baseline_tolerances as baseline_tolerances
from .costs import default_costs as default_costs
from .costs import iso_class as iso_class
from .driver import allocate as allocate
from .optimiser import OptimiserResult as OptimiserResult
from .optimiser import OptimiserSettings as OptimiserSettings
from .optimiser import minimise as minimise
from .percentiles import quantile_weights as quantile_weights
from .problem import ALLOC_METRICS as ALLOC_METRICS
from .problem import AllocationError as AllocationError
from .problem import AllocationProblem as AllocationProblem
from .problem import AllocationResult as AllocationResult
from .problem import EvaluationStore as EvaluationStore
from .problem import InfeasibleTarget as InfeasibleTarget
from .problem import PercentileConstraint as PercentileConstraint
from .problem import SampleEvaluator as SampleEvaluator
from .problem import Variables as Variables
from .problem import metric_vector as metric_vector
from .problem import metric_weights as metric_weights
from .problem import sample_metric as sample_metric

__all__ = [
    "AllocationProblem", "AllocationResult", "AllocationError", "InfeasibleTarget",
    "CostModel", "EvaluationStore", "OptimiserSettings", "OptimiserResult",
    "PercentileConstraint", "Variables",
    "allocate", "minimise", "iso_class", "default_costs", "baseline_tolerances",
    "quantile_weights", "ISO_2768", "PROCESS_LIMIT",
]
