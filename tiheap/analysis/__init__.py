"""Analysis of tiheap observables: pure NumPy, importable without Taichi.

- `stages`: onset k0, growth exponent z and saturation ks of V(k)
  (`fit_stages`, `ensemble_fit`, `StageFit`).
- `depinning`: the depinning threshold gamma_0(nbar) (`bisect_threshold`,
  `grew`, `grew_fraction`, `mean_field_gamma0`, `loglog_slope`).
- `fits`: ordinary least-squares lines with standard errors (`linear_fit`,
  `LinearFit`).
- `predictability`: spread of k0 across seeds and the critical gamma
  (`onset_spread`, `onset_spread_by_gamma`, `critical_gamma`, `OnsetSpread`).

Each module's docstring states the exact definitions.
"""

from __future__ import annotations

from .depinning import bisect_threshold, grew, grew_fraction, loglog_slope, mean_field_gamma0
from .fits import LinearFit, linear_fit
from .predictability import OnsetSpread, critical_gamma, onset_spread, onset_spread_by_gamma
from .stages import DEFAULT_MIN_RISE, StageFit, ensemble_fit, fit_stages

__all__ = [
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
