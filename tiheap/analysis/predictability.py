"""Predictability of the onset across seeds, and the critical gamma where it is lost.

Definitions (quote these)
-------------------------
At one gamma, run n_runs seeds and fit each with `fit_stages`; a run has an
onset when it grew (k0 is not None). Over the runs with an onset:

- `std_log10_k0`: sample standard deviation (ddof = 1) of log10 k0; NaN with
  fewer than 2 onsets. This is the relative spread of k0:
  std(k0) / k0 ~ ln(10) std_log10_k0 for small spreads.
- `iqr_log10_k0`: 75th minus 25th percentile of log10 k0 (linear
  interpolation, NumPy's default); NaN with fewer than 2 onsets.
- `cv_k0`: std(k0, ddof=1) / mean(k0).
- `median_log10_k0`: median of log10 k0 (NaN with no onset).
- `frac_no_onset`: fraction of all runs without an onset within K.

Critical gamma. `critical_gamma(gammas, spread, threshold)` returns the
smallest gamma above which the spread stays above the threshold: sort by
gamma, drop points whose spread is NaN, find the first index i such that
spread > threshold at i and at every larger gamma, and interpolate linearly
between (gamma_{i-1}, spread_{i-1}) and (gamma_i, spread_i) for the gamma at
which the spread equals the threshold. With `side="below"` the mirror image:
the largest gamma below which the spread stays above the threshold (use it
when the spread grows towards *small* gamma, e.g. near depinning). NaN when
the transition is not bracketed by the data (the spread exceeds the threshold
at no sampled gamma, or at all of them).

Why this criterion: demanding that the spread stay above the threshold for
every larger gamma makes a single noisy excursion in the predictable regime
irrelevant (a first-crossing rule would report it), and linear interpolation
between the bracketing gammas gives a continuous estimate whose error is
bounded by the gamma spacing. Unbracketed data give NaN rather than the edge
of the sampled range. The recommended spread is `std_log10_k0`, a
scale-free measure (the same for k0 and c k0); a threshold such as 0.15
(about 35% relative spread) should be stated with the result. The same
function applied to `frac_no_onset` with threshold 0.5 finds where the median
run no longer starts within K (side="below": fewer onsets at small gamma);
that estimate depends on K, the spread-based one much less.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike

from .stages import StageFit

__all__ = ["OnsetSpread", "critical_gamma", "onset_spread", "onset_spread_by_gamma"]


@dataclass(frozen=True)
class OnsetSpread:
    """Spread of the onset k0 over the runs at one gamma (module docstring)."""

    n_runs: int
    n_onset: int
    frac_no_onset: float
    median_log10_k0: float
    std_log10_k0: float
    iqr_log10_k0: float
    cv_k0: float


def _k0_values(runs: Sequence[StageFit | float | None]) -> np.ndarray:
    out = []
    for r in runs:
        if isinstance(r, StageFit):
            v = r.k0 if r.grew else None
        else:
            v = r
        out.append(math.nan if v is None else float(v))
    return np.asarray(out, dtype=np.float64)


def onset_spread(runs: Sequence[StageFit | float | None]) -> OnsetSpread:
    """Spread of k0 over runs at one gamma.

    runs: one entry per run, either a StageFit (no onset when grew is False)
    or its k0 (None or NaN for no onset). k0 must be > 0.
    """
    k0 = _k0_values(runs)
    n = int(k0.size)
    if n == 0:
        raise ValueError("need at least one run")
    on = k0[np.isfinite(k0)]
    if np.any(on <= 0.0):
        raise ValueError("k0 must be > 0")
    m = int(on.size)
    lk = np.log10(on)
    if m >= 2:
        q25, q75 = np.percentile(lk, [25.0, 75.0])
        std = float(lk.std(ddof=1))
        iqr = float(q75 - q25)
        cv = float(on.std(ddof=1) / on.mean())
    else:
        std = iqr = cv = math.nan
    return OnsetSpread(
        n_runs=n,
        n_onset=m,
        frac_no_onset=(n - m) / n,
        median_log10_k0=float(np.median(lk)) if m else math.nan,
        std_log10_k0=std,
        iqr_log10_k0=iqr,
        cv_k0=cv,
    )


def onset_spread_by_gamma(
    gammas: ArrayLike, runs_by_gamma: Sequence[Sequence[StageFit | float | None]]
) -> dict[str, np.ndarray]:
    """`onset_spread` at each gamma, as arrays sorted by gamma.

    Keys: gamma and every OnsetSpread field, each an array of len(gammas).
    """
    g = np.asarray(gammas, dtype=np.float64).ravel()
    if g.size != len(runs_by_gamma):
        raise ValueError("one list of runs per gamma is needed")
    order = np.argsort(g, kind="stable")
    rows = [onset_spread(runs_by_gamma[i]) for i in order]
    out: dict[str, np.ndarray] = {"gamma": g[order]}
    for name in OnsetSpread.__dataclass_fields__:
        out[name] = np.array([getattr(r, name) for r in rows])
    return out


def critical_gamma(
    gammas: ArrayLike,
    spread: ArrayLike,
    threshold: float,
    *,
    side: Literal["above", "below"] = "above",
) -> float:
    """Critical gamma where the spread crosses `threshold` for good.

    side="above": the smallest gamma above which spread > threshold at every
    sampled gamma; side="below": the largest gamma below which it is. The
    crossing is interpolated linearly between the two bracketing gammas; NaN
    entries of spread are dropped; NaN when not bracketed (module docstring).
    """
    if side not in ("above", "below"):
        raise ValueError(f"side must be 'above' or 'below', got {side!r}")
    g = np.asarray(gammas, dtype=np.float64).ravel()
    s = np.asarray(spread, dtype=np.float64).ravel()
    if g.shape != s.shape:
        raise ValueError("gammas and spread differ in length")
    keep = np.isfinite(s) & np.isfinite(g)
    g, s = g[keep], s[keep]
    order = np.argsort(g, kind="stable")
    g, s = g[order], s[order]
    if np.any(np.diff(g) <= 0.0):
        raise ValueError("gammas must be distinct")
    if side == "below":  # mirror: scan from large gamma down
        g, s = g[::-1], s[::-1]
    above = s > threshold
    if g.size < 2 or not above[-1] or np.all(above):
        return math.nan
    i = int(np.flatnonzero(~above)[-1]) + 1  # first index of the final run of exceedances
    g0, g1, s0, s1 = g[i - 1], g[i], s[i - 1], s[i]
    return float(g0 + (threshold - s0) * (g1 - g0) / (s1 - s0))
