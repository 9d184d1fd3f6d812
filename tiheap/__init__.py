"""tiheap: a simulator of vertically shaken granular layers on Taichi.

Public API: `Params` (the run description), `Simulation` (owns the shake loop),
`init` (choose the Taichi arch once per process).
"""

from .backend import init
from .params import Params

__version__ = "0.1.0"

__all__ = ["Params", "Simulation", "init", "__version__"]


def __getattr__(name: str):
    # Simulation pulls in Taichi; import it lazily so that `tiheap.params`
    # and the analysis code stay usable (and fast to import) without it.
    if name == "Simulation":
        from .simulation import Simulation

        return Simulation
    raise AttributeError(name)
