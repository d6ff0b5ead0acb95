"""rzeppa_jax: a differentiable multibody model of the Rzeppa constant-velocity joint.

Model: Valentini (2013), penalty (Hertz-spring) connections in place of redundant constraints,
integrated with diffrax in float64.  See docs/model.md for the physics.
"""

from . import _x64  # noqa: F401  (float64 before anything else)
from ._cache import enable_compile_cache as enable_compile_cache
from ._cache import use_storable_checks as use_storable_checks
from ._x64 import require_x64 as require_x64
from ._xla import use_measured_cpu_flags as use_measured_cpu_flags
from .allocate import AllocationProblem as AllocationProblem
from .allocate import CostModel as CostModel
from .allocate import InfeasibleTarget as InfeasibleTarget
from .allocate import OptimiserSettings as OptimiserSettings
from .contact import AbstractContactModel as AbstractContactModel
from .observables import Observables as Observables
from .errors import PAPER_CASES as PAPER_CASES
from .errors import Errors as Errors
from .errors import paper_flatness as paper_flatness
from .errors import paper_groove_inclination as paper_groove_inclination
from .errors import paper_groove_radius as paper_groove_radius
from .montecarlo import ToleranceSpec as ToleranceSpec
from .montecarlo import monte_carlo as monte_carlo
from .params import DEG as DEG
from .params import MM as MM
from .params import PaperContact as PaperContact
from .params import RPM as RPM
from .params import CageSupport as CageSupport
from .params import ClearanceContact as ClearanceContact
from .params import JointParams as JointParams
from .quasistatic import QuasiStaticSettings as QuasiStaticSettings
from .quasistatic import equilibrium as equilibrium
from .simulate import RESULTS as RESULTS
from .simulate import Dynamic as Dynamic
from .simulate import Method as Method
from .simulate import QuasiStatic as QuasiStatic
from .simulate import quasistatic as quasistatic
from .simulate import SimulationError as SimulationError
from .simulate import SimulationResult as SimulationResult
from .simulate import SolverSettings as SolverSettings
from .simulate import simulate as simulate

__version__ = "0.1.0"
