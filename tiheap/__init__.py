"""tiheap: a simulator of vertically shaken granular layers on Taichi.

Public API: `Params` (the run description), `Simulation` (a run: the shake
loop's one-replica view), `Batch` (R runs advanced together: its R-replica
view), `Observer` (a plug-in adding per-shake columns; needs no Taichi),
`open_sweep` (a sweep store as an xarray Dataset; needs no Taichi), `init`
(choose the Taichi arch once per process).
"""

from .backend import init
from .params import Params
from .provenance import __version__

__all__ = ["Batch", "Observer", "Params", "Simulation", "init", "open_sweep", "__version__"]

#: Lazy names and their modules: Simulation and Batch pull in Taichi, open_sweep
#: xarray and zarr; importing them on first use keeps `import tiheap` (and the
#: analysis code) fast and usable without either.
_LAZY = {"Simulation": ".simulation", "Batch": ".batch", "Observer": ".observers",
         "open_sweep": ".sweep.dataset"}


def __getattr__(name: str):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name], __name__), name)
    raise AttributeError(f"module 'tiheap' has no attribute {name!r}")
