"""Contact models: how the balls connect the rings and the cage.

``AbstractContactModel`` (base.py) declares everything the core asks of a contact model;
``PaperContact`` (paper.py, the paper's two-sided springs between half-balls) and
``ClearanceContact`` (clearance.py, one-sided flank and window contacts with play) implement
it.  A new model is one new module here (docs/ARCHITECTURE.md, "Adding a contact model").
"""

from .base import AbstractContactModel as AbstractContactModel
from .base import SolverHints as SolverHints
from .clearance import ClearanceContact as ClearanceContact
from .paper import PaperContact as PaperContact

# every model the package ships, for choices at the configuration edge and for comparisons
MODELS = {m.name: m for m in (PaperContact, ClearanceContact)}
