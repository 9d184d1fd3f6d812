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

from .ensemble import _HI, _LO, _pct
from .per_gamma import by_gamma, onset_values
from .stages import StageFit

__all__ = [
    "ONSET_CHANGE_DEFINITION",
    "OnsetChange",
    "OnsetSpread",
    "critical_gamma",
    "onset_change",
    "onset_iqr",
    "onset_spread",
    "onset_spread_by_gamma",
]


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
    return onset_values([(r.k0 if r.grew else None) if isinstance(r, StageFit) else r
                         for r in runs])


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
    g, order = by_gamma(gammas, runs_by_gamma, "list of runs")
    rows = [onset_spread(runs_by_gamma[i]) for i in order]
    out: dict[str, np.ndarray] = {"gamma": g}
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


# ---- gamma_c from the onset distribution (a change point) ----------------------

ONSET_CHANGE_DEFINITION = """\
Onset distribution at one gamma: the per-run onsets k0 of the growth-stage
fit (`tiheap.analysis.growth`), with runs that never grew within K counted
as k0 = +inf (censored). Its spread s is the interquartile range of
log10 k0 over all runs, with nearest-rank quartiles (censored runs sit in
the upper tail); s is +inf when the upper quartile is a censored run (about
a quarter of the runs or more never grew),
and `frac_grew` is reported beside it. The bootstrap standard error of s
(runs resampled within each gamma) weights the fit below.

gamma_c is a change point of s(gamma): three models are fitted to the finite
s by weighted least squares (weights 1 / se^2, se floored at 0.01 dex) -
constant (p = 1), straight line (p = 2), and a hinge
s = a + b max(gamma - gamma_c, 0) with b > 0 (p = 3, gamma_c on a fine grid
between the second-lowest and second-highest gamma). With chi^2 the weighted
residual sum, BIC = chi^2 + p ln n. The hinge is chosen when its BIC is
lower than both others' by more than `bic_margin` (6); gamma_c is then its
corner, with a 68% bootstrap interval (runs resampled within each gamma, the
hinge refitted) and the fraction of resamples in which the hinge is still
chosen. Otherwise there is no gamma_c in the gammas sampled and the result
says which model won.
"""

_SE_FLOOR = 0.01  # dex: a spread is never known better than this


def onset_iqr(k0: Sequence[float | None], K: float | None = None) -> float:
    """IQR of log10 k0 over runs; a run that never grew (None / NaN / inf) counts
    as k0 = K when K is given (censored: a lower bound), else as +inf.

    Nearest-rank quartiles (NumPy's "inverted_cdf"), so a censored run is
    never interpolated with a finite one: without K, +inf when the upper
    quartile is a censored run. NaN for fewer than two runs.
    """
    never = math.inf if K is None else math.log10(K)
    v = np.array([never if (a is None or not np.isfinite(a)) else math.log10(a) for a in k0])
    if v.size < 2:
        return math.nan
    q25, q75 = np.percentile(v, [25.0, 75.0], method="inverted_cdf")
    if not np.isfinite(q75):
        return math.inf
    return float(q75 - q25)


@dataclass(frozen=True)
class OnsetChange:
    """gamma_c from the change of the onset distribution (ONSET_CHANGE_DEFINITION)."""

    gammas: tuple[float, ...]
    spread: tuple[float | None, ...]  # IQR of log10 k0 (None: +inf)
    spread_se: tuple[float | None, ...]
    frac_grew: tuple[float, ...]
    median_log10_k0: tuple[float | None, ...]
    n_runs: tuple[int, ...]
    bic: dict[str, float]
    model: str  # "hinge", "line" or "constant"
    gamma_c: float | None
    gamma_c_ci68: tuple[float, float] | None
    hinge_frac: float | None  # fraction of resamples choosing the hinge
    hinge_gamma_c: float | None  # the hinge corner even when not chosen


def _fit_models(g: np.ndarray, s: np.ndarray, se: np.ndarray, grid: np.ndarray):
    w = 1.0 / np.maximum(se, _SE_FLOOR) ** 2
    n = g.size
    out = {}
    a = float(np.sum(w * s) / np.sum(w))
    out["constant"] = (float(np.sum(w * (s - a) ** 2)), 1, None)
    X = np.stack([np.ones(n), g], axis=1)
    beta = np.linalg.lstsq(X * np.sqrt(w)[:, None], s * np.sqrt(w), rcond=None)[0]
    out["line"] = (float(np.sum(w * (s - X @ beta) ** 2)), 2, None)
    # The hinge for every grid corner at once: weighted LS of s on [1, max(g - gc, 0)].
    h = np.maximum(g[None, :] - grid[:, None], 0.0)  # (n_grid, n)
    sw, shw, shhw = w.sum(), h @ w, (h * h) @ w
    ssw, shsw = float(w @ s), h @ (w * s)
    det = sw * shhw - shw * shw
    with np.errstate(divide="ignore", invalid="ignore"):
        b = (sw * shsw - shw * ssw) / det
        a0 = (ssw - b * shw) / sw
    chi = ((s[None, :] - a0[:, None] - b[:, None] * h) ** 2) @ w
    chi = np.where((det > 1e-12) & (b > 0), chi, np.inf)
    i = int(np.argmin(chi))
    best = (float(chi[i]), float(grid[i])) if np.isfinite(chi[i]) else (math.inf, None)
    out["hinge"] = (best[0], 3, best[1])
    bic = {m: (c + p * math.log(n) if math.isfinite(c) else math.inf)
           for m, (c, p, _) in out.items()}
    return bic, best[1]


def _choose(bic: dict[str, float], margin: float) -> str:
    other = min(bic["constant"], bic["line"])
    if bic["hinge"] < other - margin:
        return "hinge"
    return "line" if bic["line"] < bic["constant"] - margin else "constant"


# censored.onset_censored_change takes the same arguments and starts the same way
# on purpose (the duplicates tool pairs the two): it is this with censored onsets.
def onset_change(
    gammas: ArrayLike,
    k0_by_gamma: Sequence[Sequence[float | None]],
    K: float,
    *,
    n_boot: int = 200,
    seed: int = 0,
    bic_margin: float = 6.0,
) -> OnsetChange:
    """gamma_c from per-run onsets k0 at each gamma (ONSET_CHANGE_DEFINITION); K is
    the number of shakes of the runs (where runs that never grew are censored)."""
    g, order = by_gamma(gammas, k0_by_gamma, "list of onsets", min_gammas=4)
    runs = [[None if math.isnan(v) else v for v in onset_values(k0_by_gamma[i]).tolist()]
            for i in order]
    rng = np.random.default_rng(seed)
    s = np.array([onset_iqr(r, K) for r in runs])
    boot = np.full((n_boot, g.size), np.nan)
    for j, r in enumerate(runs):
        arr = np.array([np.nan if v is None else v for v in r])
        for b in range(n_boot):
            boot[b, j] = onset_iqr(list(arr[rng.integers(0, arr.size, arr.size)]), K)
    se = np.array([float(np.std(col[np.isfinite(col)], ddof=1))
                   if np.sum(np.isfinite(col)) >= 2 else math.nan for col in boot.T])
    se = np.where(np.isfinite(se), se, _SE_FLOOR)

    def prepared(sv: np.ndarray):
        return sv if np.isfinite(sv).all() else None

    grid = np.linspace(g[1], g[-2], 201)
    sp = prepared(s)
    if sp is None:
        raise ValueError("an onset spread is undefined (fewer than two runs at a gamma)")
    bic, gc_hinge = _fit_models(g, sp, se, grid)
    model = _choose(bic, bic_margin)
    gcs, chosen = [], 0
    for b in range(n_boot):
        spb = prepared(boot[b])
        if spb is None:
            continue
        bb, gcb = _fit_models(g, spb, se, grid)
        if gcb is not None:
            gcs.append(gcb)
        chosen += _choose(bb, bic_margin) == "hinge"
    ci = _pct(np.asarray(gcs), (_LO, _HI)) if (model == "hinge" and len(gcs) >= 2) else None
    grew = [sum(v is not None for v in r) / max(len(r), 1) for r in runs]
    med = []
    for r in runs:
        fin = [math.log10(v) for v in r if v is not None]
        # The median run is censored when more than half never grew.
        med.append(float(np.median(fin + [math.inf] * (len(r) - len(fin))))
                   if 2 * len(fin) > len(r) else None)
    return OnsetChange(
        gammas=tuple(float(x) for x in g),
        spread=tuple(None if not math.isfinite(v) else float(v) for v in s),
        spread_se=tuple(float(v) for v in se),
        frac_grew=tuple(grew), median_log10_k0=tuple(med),
        n_runs=tuple(len(r) for r in runs),
        bic={m: float(v) for m, v in bic.items()}, model=model,
        gamma_c=gc_hinge if model == "hinge" else None, gamma_c_ci68=ci,
        hinge_frac=chosen / n_boot if n_boot else None, hinge_gamma_c=gc_hinge,
    )
