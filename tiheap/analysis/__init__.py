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
- `censored`: onsets not seen within K as right-censored: Kaplan-Meier onset
  distribution per gamma (`onset_survival`, `kaplan_meier`), gamma_c from the
  joint change of the onset spread and the fraction still flat at K
  (`onset_censored_change`, `CensoredChange`), a change point of any one
  statistic (`change_point`), and whether the power law breaks down
  (`growth_breakdown`, `growth_rms`).
- `averaging`: z and k0 as per-run medians, fit of the mean ln V and fit of
  the mean V (`z_by_average`), labels of runs without a resolved fast growth
  (`label_runs`, `RunLabels`), and the systematic spread over weights, K cut
  and L (`growth_systematics`, `Systematics`).
- `fits` also has `weighted_line_fit` (chi^2/dof, p-value, curvature).
- `fields`: the field observables of one density field, computed in the
  shake loop and on snapshots: heap census and gas fraction on the torus,
  radial structure factor S(q), q1 and R = 2 pi / q1 (`heap_census`,
  `label_torus`, `radial_structure_factor`, `first_moment`,
  `shake_observables`). Needs SciPy.
- `scaling`: across shakes and runs: growth of R, scaling collapse with its
  spread, heap-size distribution (`length_growth`, `scaling_collapse`,
  `heap_size_distribution`).
- `coarsening`: deprecated; its names warn and say which of the two above
  holds them now. Reading sweep stores (`snapshot_observables`, `ensemble_coarsening`) is in
  `tiheap.experiments.coarsening_evidence`.

Each module's docstring states the exact definitions.
"""

from __future__ import annotations

from .averaging import (
    Averaged,
    RunLabels,
    Systematics,
    ZByAverage,
    growth_systematics,
    label_runs,
    z_by_average,
)
from .censored import (
    CensoredChange,
    ChangePoint,
    GrowthBreakdown,
    OnsetSurvival,
    change_point,
    growth_breakdown,
    growth_rms,
    kaplan_meier,
    onset_censored_change,
    onset_survival,
)
from .depinning import bisect_threshold, grew, grew_fraction, loglog_slope, mean_field_gamma0
from .ensemble import EnsembleFit, Estimate, ensemble
from .fields import (
    HeapCensus,
    RadialS,
    first_moment,
    heap_census,
    label_torus,
    radial_structure_factor,
    shake_observables,
)
from .fits import LinearFit, WeightedLine, chi2_sf, linear_fit, weighted_line_fit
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
from .scaling import Collapse, heap_size_distribution, length_growth, scaling_collapse
from .stages import DEFAULT_MIN_RISE, StageFit, ensemble_fit, fit_stages
from .trends import gamma_trends

__all__ = [
    "Averaged",
    "CensoredChange",
    "ChangePoint",
    "GrowthBreakdown",
    "OnsetSurvival",
    "RunLabels",
    "Systematics",
    "WeightedLine",
    "ZByAverage",
    "change_point",
    "chi2_sf",
    "growth_breakdown",
    "growth_rms",
    "growth_systematics",
    "kaplan_meier",
    "label_runs",
    "onset_censored_change",
    "onset_survival",
    "weighted_line_fit",
    "z_by_average",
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
