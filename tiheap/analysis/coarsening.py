"""Coarsening beyond V, as it was imported before the split (issue #20).

A compatibility module: it holds no code, only the old public names, from
where they live now --

- `tiheap.analysis.fields`: the field observables of one density field
  (heap census, gas fraction, S(q), q1; `shake_observables`, the per-shake
  columns of the shake loop);
- `tiheap.analysis.scaling`: what is done with them across shakes and runs
  (growth of R, the scaling collapse, the heap-size distribution);
- `tiheap.experiments.coarsening_evidence`: `snapshot_observables` and
  `ensemble_coarsening`, which read sweep stores and assemble the evidence.
  They are not re-exported here: analysis is below experiments and does not
  import it (scripts/import_graph.py).

Pure NumPy/SciPy (no Taichi). New code imports from the modules above.
"""

from __future__ import annotations

from .fields import (
    DEFAULT_MIN_SITES,
    HeapCensus,
    RadialS,
    first_moment,
    heap_census,
    label_torus,
    radial_structure_factor,
    shake_observables,
)
from .scaling import (
    DEFAULT_COLLAPSE_WINDOW,
    Collapse,
    heap_size_distribution,
    length_growth,
    scaling_collapse,
)

__all__ = [
    "DEFAULT_COLLAPSE_WINDOW",
    "DEFAULT_MIN_SITES",
    "Collapse",
    "HeapCensus",
    "RadialS",
    "first_moment",
    "heap_census",
    "heap_size_distribution",
    "label_torus",
    "length_growth",
    "radial_structure_factor",
    "scaling_collapse",
    "shake_observables",
]
