"""Analysis of tiheap observables: pure NumPy, importable without Taichi.

- `growth`: the growth stage of V(k): onset k0, growth exponent z, end of
  the fast growth k1, crossover and saturation (`fit_growth`,
  `growth_ensemble`, `GrowthFit`). The answers use this fit.
- `stages`: the three-piece fit (flat, power law, flat) kept for comparison
  (`fit_stages`, `ensemble_fit`, `StageFit`).
- `ensemble`: per-run medians and the fit of the ensemble mean, with
  bootstrap intervals (`ensemble`, `EnsembleFit`, `Estimate`).
- `trends`: z(gamma) and log10 k0 against log10 gamma (`gamma_trends`).
- `depinning`: the depinning threshold gamma_0(nbar) (`bisect_threshold`,
  `grew`, `grew_fraction`, `mean_field_gamma0`, `loglog_slope`).
- `fits`: ordinary least-squares lines with standard errors (`linear_fit`,
  `LinearFit`).
- `predictability`: spread of k0 across seeds and the critical gamma
  (`onset_spread`, `onset_spread_by_gamma`, `critical_gamma`, `OnsetSpread`),
  and gamma_c as a change point of the onset distribution (`onset_change`,
  `OnsetChange`, `onset_iqr`).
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
from .ensemble import EnsembleFit, Estimate, ensemble
from .fits import LinearFit, linear_fit
from .growth import GrowthFit, fit_growth, growth_ensemble
from .predictability import (
    OnsetChange,
    OnsetSpread,
    critical_gamma,
    onset_change,
    onset_iqr,
    onset_spread,
    onset_spread_by_gamma,
)
from .stages import DEFAULT_MIN_RISE, StageFit, ensemble_fit, fit_stages
from .trends import gamma_trends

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
    "EnsembleFit",
    "Estimate",
    "GrowthFit",
    "OnsetChange",
    "ensemble",
    "fit_growth",
    "gamma_trends",
    "growth_ensemble",
    "onset_change",
    "onset_iqr",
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
