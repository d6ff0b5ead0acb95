"""An allocation problem from the study file's [allocation] (engineering units, the file's
key names): what ``rzeppa allocate`` runs and what the config loader checks up front."""

from __future__ import annotations

from .costs import COST_KINDS, CostModel, default_costs
from .optimiser import OptimiserSettings
from .problem import AllocationProblem, InvalidAllocation

# AllocationProblem's field -> the [allocation] key that sets it (where the names differ)
CONFIG_KEY = {"n_samples": "samples", "cost_kind": "cost"}
# what the keys checked here (not by AllocationProblem) accept, in the loader's messages too
CONFIGURED_ALLOWED = {"optimiser": "adam, lbfgs", "max_iter": "an integer >= 1"}


class ConfiguredAllocationError(ValueError):
    """A value of [allocation] that cannot be used: ``key`` as the file spells it, the
    ``value`` and what is ``allowed``."""

    def __init__(self, key: str, value, allowed: str):
        self.key, self.value, self.allowed = key, value, allowed
        super().__init__(f"[allocation] {key} = {value!r}; allowed: {allowed}")


def from_config(conf: dict, distribution: str):
    """(AllocationProblem, OptimiserSettings) from a resolved [allocation] dict (types already
    checked by the loader); ``ConfiguredAllocationError`` naming the key for a bad value."""
    from ..montecarlo import SPEC_KEYS

    for k in conf["fields"]:
        if k not in SPEC_KEYS:
            raise ConfiguredAllocationError("fields", k, ", ".join(SPEC_KEYS))
    if conf["cost"] not in COST_KINDS:
        raise ConfiguredAllocationError("cost", conf["cost"], ", ".join(COST_KINDS))
    costs = default_costs(conf["cost"])
    for k, coef in conf["cost_coefficients"].items():
        f, base = SPEC_KEYS[k][0], costs[SPEC_KEYS[k][0]]
        try:
            costs[f] = CostModel(conf["cost"], coef.get("a", base.a), coef.get("b", base.b),
                                 coef.get("m", base.m))
        except ValueError as e:
            raise ConfiguredAllocationError(f"cost_coefficients.{k}", coef, str(e)) from None
    if conf["optimiser"] not in ("lbfgs", "adam"):
        raise ConfiguredAllocationError("optimiser", conf["optimiser"],
                                        CONFIGURED_ALLOWED["optimiser"])
    if conf["max_iter"] < 1:
        raise ConfiguredAllocationError("max_iter", conf["max_iter"],
                                        CONFIGURED_ALLOWED["max_iter"])
    try:
        problem = AllocationProblem(
            target_pct=conf["target_pct"], percentile=conf["percentile"],
            betas_deg=tuple(conf["betas_deg"]),
            fields=tuple(SPEC_KEYS[k][0] for k in conf["fields"]),
            per_groove=conf["per_groove"], distribution=distribution, metric=conf["metric"],
            cost_kind=conf["cost"], costs=costs,
            lower={SPEC_KEYS[k][0]: v for k, v in conf["lower"].items()},
            upper={SPEC_KEYS[k][0]: v for k, v in conf["upper"].items()},
            n_samples=conf["samples"], seed=conf["seed"], confidence=conf["confidence"],
            verify_samples=conf["verify_samples"],
            max_corrections=conf["max_corrections"], slack=conf["slack"],
        )
    except InvalidAllocation as e:
        value = list(e.value) if isinstance(e.value, tuple) else e.value  # as the file has it
        raise ConfiguredAllocationError(CONFIG_KEY.get(e.field, e.field), value,
                                        e.allowed) from None
    opt = getattr(OptimiserSettings, conf["optimiser"])(max_iter=conf["max_iter"])
    return problem, opt
