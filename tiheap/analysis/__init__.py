"""Analysis of tiheap observables: pure NumPy, importable without Taichi.

- `stages`: onset k0, growth exponent z and saturation ks of V(k)
  (`fit_stages`, `ensemble_fit`, `StageFit`).
- `depinning`: the depinning threshold gamma_0(nbar) (`bisect_threshold`,
  `grew`, `grew_fraction`, `mean_field_gamma0`, `loglog_slope`).
- `fits`: ordinary least-squares lines with standard errors (`linear_fit`,
  `LinearFit`).
- `predictability`: spread of k0 across seeds and the critical gamma
  (`onset_spread`, `onset_spread_by_gamma`, `critical_gamma`, `OnsetSpread`).
- `coarsening`: heap census and gas fraction on the torus, radial structure
  factor S(q), q1 and R = 2 pi / q1, growth of R, scaling collapse with its
  spread, heap-size distribution (`heap_census`, `radial_structure_factor`,
  `length_growth`, `scaling_collapse`, `heap_size_distribution`,
  `snapshot_observables`, ...). Needs SciPy.

Each module's docstring states the exact definitions.
"""

from __future__ import annotations

from .coarsening import (
    Collapse,
    HeapCensus,
    RadialS,
    first_moment,
    heap_census,
    heap_size_distribution,
    label_torus,
    length_growth,
    radial_structure_factor,
    scaling_collapse,
    shake_observables,
    snapshot_observables,
)
from .depinning import bisect_threshold, grew, grew_fraction, loglog_slope, mean_field_gamma0
from .fits import LinearFit, linear_fit
from .predictability import OnsetSpread, critical_gamma, onset_spread, onset_spread_by_gamma
from .stages import DEFAULT_MIN_RISE, StageFit, ensemble_fit, fit_stages

__all__ = [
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
    "snapshot_observables",
    "DEFAULT_MIN_RISE",
    "LinearFit",
    "OnsetSpread",
    "StageFit",
    "bisect_threshold",
    "critical_gamma",
    "ensemble_fit",
    "fit_stages",
    "grew",
    "grew_fraction",
    "linear_fit",
    "loglog_slope",
    "mean_field_gamma0",
    "onset_spread",
    "onset_spread_by_gamma",
]
