"""Deprecated: the old module of the coarsening observables (before issue #20's split).

Every name it had now lives in one of two modules, and reading one of them
from here warns with a `DeprecationWarning` naming its new home:

- `tiheap.analysis.fields`: the field observables of one density field
  (heap census, gas fraction, S(q), q1; `shake_observables`);
- `tiheap.analysis.scaling`: what is done with them across shakes and runs
  (growth of R, the scaling collapse, the heap-size distribution).

Reading sweep stores (`snapshot_observables`, `ensemble_coarsening`) is in
`tiheap.experiments.coarsening_evidence`. Pure NumPy/SciPy (no Taichi).
"""

from __future__ import annotations

import importlib
import warnings

from . import fields, scaling

#: Each old name and the module that holds it now.
MOVED = {name: module.__name__ for module in (fields, scaling) for name in module.__all__}

__all__: list[str] = []  # nothing new is imported from here


def __getattr__(name: str):
    new = MOVED.get(name)
    if new is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    warnings.warn(f"tiheap.analysis.coarsening is deprecated: import {name} from {new}",
                  DeprecationWarning, stacklevel=2)
    return getattr(importlib.import_module(new), name)
