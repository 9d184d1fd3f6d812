"""The three stages of the heaplet volume V(k): onset k0, growth exponent z, saturation ks.

Definition (quote this)
-----------------------
The series is V(k) for shakes k = 0..K, V(0) being the initial layer. Only
the shakes k >= 1 are fitted (the initial layer is not a relaxed state, and
log k is -inf at k = 0); V(0) plays no part in `fit_stages`. With
x = ln k and y = ln V, the model is the continuous piecewise-linear function

    f(x) = c                          for x <= x0          (early, flat)
    f(x) = c + z (x - x0)             for x0 < x < xs      (growth, V ~ k^z)
    f(x) = c + z (xs - x0)            for x >= xs          (saturated, flat)

with k0 = exp(x0) and ks = exp(xs). Equivalently f = c + z (clip(x, x0, xs) - x0).
Given (x0, xs) the model is linear in (c, z), which are found by least
squares; (x0, xs) minimise the residual sum of squares RSS = sum (y - f)^2
over all fitted points (every point weighted equally in log V):

1. Grid: x0 and xs are searched exhaustively over the fitted data points
   (x0 = ln k_i, xs = ln k_j), subject to at least `min_growth_points` (3)
   points with k0 <= k <= ks and at least `min_plateau` (3) points with
   k >= ks.
2. Refinement: around the grid optimum, x0 and xs are searched on a fine
   grid (three zoom passes of 33 x 33 values) within the neighbouring data
   points, under the same constraints. k0 and ks are therefore real numbers,
   not integers. k0 is confined to [k_min, k_max] of the fitted points: k0 = 1
   means growth is already under way at the first shake (onset at or before
   k = 1, which the data cannot resolve). The grid step is global (O(n^2)
   pairs, about 1 s for K = 3000), the refinement local: RSS as a function of
   a continuous breakpoint can have local minima at the data points, so when
   the corner is rounded (e.g. an ensemble mean over runs with scattered k0)
   estimates can jump by a fraction of a shake between nearby data sets.

Saturation. The same fit is made without the saturated piece (xs = +inf,
two pieces: c, z, x0). The three-piece model is chosen, `saturated=True`, when
its Bayesian information criterion is lower by more than `bic_margin`
(default 6, "strong evidence" on the Kass-Raftery scale),

    BIC = n ln(max(RSS, n 1e-20) / n) + p ln n,   p = 3 (two pieces), 4 (three),
    saturated  <=>  BIC2 - BIC3 > bic_margin  <=>  n ln(RSS2 / RSS3) > ln n + bic_margin,

and a plateau of at least `min_plateau` points (k >= ks) exists, so a series
that levels off within the last 2 shakes is not called saturated. Otherwise
ks = None (no saturation within K). With independent 5% noise on a pure power
law the margin of 6 gives < 1% false saturations for K = 50..400 (margin 0,
plain BIC: 2-4%); a true plateau over the last 20% of the shakes is detected
essentially always, one over the last 10% only sometimes at K = 50. The
criterion assumes independent residuals; the fluctuations of one trajectory
are correlated from shake to shake, which makes single-run saturation calls
less reliable than those on an ensemble mean.

Growth. The total rise of the chosen fit is logVs - logV0, where
logV0 = c and logVs = f(xs) (saturated) or f(ln k_max), the fitted value at
the last shake (unsaturated). The series grew, `grew=True`, when the rise is
at least `min_rise` = ln 1.5 (the fitted V increases by at least 50%).
Otherwise `grew=False` and the fit reported is the flat one: k0 = z = ks = None
(no onset within K), logV0 = logVs = mean of ln V, RSS of that constant.
Using the fitted rise, not V(K)/V(1), makes the decision insensitive to the
noise of single points.

`ensemble_fit` fits every run and the ensemble mean of ln V over runs (the
log of the geometric-mean V) with the same definition, with bootstrap
intervals over runs (`tiheap.analysis.ensemble`). This three-piece fit is
kept for comparison: its single power-law piece averages the fast growth
with the slow merging that follows it, so its z and k0 move with K; the
growth-stage fit of `tiheap.analysis.growth` separates them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from .ensemble import EnsembleFit, ensemble

__all__ = ["DEFAULT_MIN_RISE", "StageFit", "ensemble_fit", "fit_stages"]

DEFAULT_MIN_RISE = math.log(1.5)
"""Default `min_rise`: a fitted rise of ln V below ln 1.5 is 'did not grow'."""

_RSS_FLOOR = 1e-20  # per point, in (ln V)^2: the BIC of a noise-free fit stays finite
_REFINE_N = 33  # points per axis per zoom pass
_REFINE_PASSES = 3
_GRID_BLOCK = 1 << 20  # breakpoint pairs evaluated at once


@dataclass(frozen=True)
class StageFit:
    """Result of `fit_stages` (definitions in the module docstring).

    k0: onset shake (real), None if `grew` is False.
    z: growth exponent, d ln V / d ln k in the growth stage; None if not grew.
    ks: saturation shake (real), None if unsaturated within K or not grew.
    logV0: ln V of the early flat stage (c).
    logVs: ln V of the saturated stage, or the fitted ln V at the last shake
        when unsaturated; equal to logV0 when not grew.
    rss: residual sum of squares of the reported fit, in (ln V)^2.
    n_points: number of points fitted (shakes k >= 1).
    saturated: the three-piece model was chosen.
    grew: logVs - logV0 >= min_rise.
    """

    k0: float | None
    z: float | None
    ks: float | None
    logV0: float
    logVs: float
    rss: float
    n_points: int
    saturated: bool
    grew: bool

    @property
    def rise(self) -> float:
        """logVs - logV0, the fitted total rise of ln V."""
        return self.logVs - self.logV0

    def predict(self, k: ArrayLike) -> np.ndarray:
        """The fitted V at shakes k (k >= 1; k < 1 gives the early level)."""
        ka = np.asarray(k, dtype=np.float64)
        if not self.grew:
            return np.full(ka.shape, math.exp(self.logV0))
        assert self.k0 is not None and self.z is not None
        x = np.log(np.maximum(ka, 1e-300))
        x0 = math.log(self.k0)
        xs = math.log(self.ks) if self.ks is not None else math.inf
        return np.exp(self.logV0 + self.z * (np.clip(x, x0, xs) - x0))


@dataclass(frozen=True)
class _Piecewise:
    x0: float
    xs: float  # +inf for the two-piece model
    c: float
    z: float
    rss: float


def _prefix(a: np.ndarray) -> np.ndarray:
    return np.concatenate(([0.0], np.cumsum(a)))


def _grid_rss(x: np.ndarray, y: np.ndarray, i: np.ndarray, j: np.ndarray) -> np.ndarray:
    """RSS for breakpoints at data points x0 = x[i], xs = x[j] (j == n: no plateau).

    O(1) per pair from prefix sums. Points 0..i have b = 0, points i+1..j-1
    have b = x - x0, points j..n-1 have b = xs - x0; y is regressed on [1, b].
    """
    n = x.size
    yc = y - y.mean()
    syy = float(yc @ yc)
    p1, p2, py, pxy = _prefix(x), _prefix(x * x), _prefix(yc), _prefix(x * yc)
    a = i + 1
    nm = (j - a).astype(np.float64)
    sx = p1[j] - p1[a]
    sxx = p2[j] - p2[a]
    sy = py[j] - py[a]
    sxy = pxy[j] - pxy[a]
    nt = (n - j).astype(np.float64)
    syt = py[n] - py[j]
    x0 = x[i]
    d = np.where(j < n, x[np.minimum(j, n - 1)] - x0, 0.0)
    sb = sx - nm * x0 + nt * d
    sbb = sxx - 2.0 * x0 * sx + nm * x0 * x0 + nt * d * d - sb * sb / n
    sby = sxy - x0 * sy + d * syt
    with np.errstate(divide="ignore", invalid="ignore"):
        rss = syy - sby * sby / sbb
    return np.where(sbb > 1e-12, rss, np.inf)


def _direct(x: np.ndarray, y: np.ndarray, x0: np.ndarray, xs: np.ndarray):
    """(rss, c, z) for arrays of continuous breakpoints, by regression on [1, b]."""
    n = x.size
    ybar = y.mean()
    yc = y - ybar
    syy = float(yc @ yc)
    b = np.clip(x[None, :], x0[:, None], xs[:, None]) - x0[:, None]
    sb = b.sum(axis=1)
    sbb = np.einsum("pi,pi->p", b, b) - sb * sb / n
    sby = b @ yc
    with np.errstate(divide="ignore", invalid="ignore"):
        z = sby / sbb
        rss = syy - sby * z
    ok = sbb > 1e-12
    rss = np.where(ok, rss, np.inf)
    z = np.where(ok, z, 0.0)
    c = ybar - z * sb / n
    return rss, c, z


def _valid(x: np.ndarray, x0: np.ndarray, xs: np.ndarray, min_growth: int, min_plateau: int):
    n = x.size
    n_le_xs = np.searchsorted(x, xs, side="right")
    n_lt_x0 = np.searchsorted(x, x0, side="left")
    n_ge_xs = n - np.searchsorted(x, xs, side="left")
    growth = n_le_xs - n_lt_x0
    ok = (x0 < xs) & (growth >= min_growth)
    if min_plateau > 0:
        ok &= (n_ge_xs >= min_plateau) | ~np.isfinite(xs)
    return ok


def _fit_piecewise(
    x: np.ndarray, y: np.ndarray, saturated: bool, min_growth: int, min_plateau: int
) -> _Piecewise | None:
    """Best continuous piecewise-linear fit (two or three pieces), or None if none fits."""
    n = x.size
    ib = jb = -1
    best_rss = math.inf
    if saturated:
        # All pairs (i, j), in blocks of i to bound the memory (O(n^2) work).
        block = max(1, _GRID_BLOCK // max(n, 1))
        for start in range(0, n, block):
            ii, jj = np.meshgrid(
                np.arange(start, min(start + block, n)), np.arange(n), indexing="ij"
            )
            keep = (jj - ii + 1 >= min_growth) & (n - jj >= min_plateau)
            i, j = ii[keep], jj[keep]
            if i.size == 0:
                continue
            rss = _grid_rss(x, y, i, j)
            m = int(np.argmin(rss))
            if rss[m] < best_rss:
                best_rss, ib, jb = float(rss[m]), int(i[m]), int(j[m])
    else:
        i = np.arange(0, n - min_growth + 1)
        if i.size:
            rss = _grid_rss(x, y, i, np.full(i.shape, n))
            m = int(np.argmin(rss))
            best_rss, ib, jb = float(rss[m]), int(i[m]), n
    if not math.isfinite(best_rss):
        return None

    # Refinement: continuous breakpoints between the neighbouring data points.
    lo0, hi0 = x[max(ib - 1, 0)], x[min(ib + 1, n - 1)]
    if saturated:
        los, his = x[jb - 1], x[min(jb + 1, n - 1)]
    else:
        los = his = math.inf
    bx0, bxs = float(x[ib]), (float(x[jb]) if saturated else math.inf)
    brss = math.inf
    for _ in range(_REFINE_PASSES):
        g0 = np.linspace(lo0, hi0, _REFINE_N)
        if saturated:
            gs = np.linspace(los, his, _REFINE_N)
            c0, cs = (a.ravel() for a in np.meshgrid(g0, gs, indexing="ij"))
        else:
            c0, cs = g0, np.full(g0.shape, math.inf)
        # Always keep the grid optimum itself as a candidate.
        c0 = np.append(c0, bx0)
        cs = np.append(cs, bxs)
        ok = _valid(x, c0, cs, min_growth, min_plateau)
        c0, cs = c0[ok], cs[ok]
        r, _, _ = _direct(x, y, c0, cs)
        k = int(np.argmin(r))
        if r[k] <= brss:
            bx0, bxs, brss = float(c0[k]), float(cs[k]), float(r[k])
        step0 = (hi0 - lo0) / (_REFINE_N - 1)
        lo0, hi0 = max(bx0 - 1.5 * step0, x[0]), min(bx0 + 1.5 * step0, x[-1])
        if saturated:
            steps = (his - los) / (_REFINE_N - 1)
            los, his = max(bxs - 1.5 * steps, x[0]), min(bxs + 1.5 * steps, x[-1])

    _, c, z = _direct(x, y, np.array([bx0]), np.array([bxs]))
    cc, zz = float(c[0]), float(z[0])
    resid = y - (cc + zz * (np.clip(x, bx0, bxs) - bx0))
    return _Piecewise(x0=bx0, xs=bxs, c=cc, z=zz, rss=float(resid @ resid))


def _bic(rss: float, n: int, p: int) -> float:
    return n * math.log(max(rss, n * _RSS_FLOOR) / n) + p * math.log(n)


def _prepare(k: ArrayLike, V: ArrayLike, min_points: int) -> tuple[np.ndarray, np.ndarray]:
    """(ln k, ln V) of the shakes k >= 1, sorted; ValueError for bad input or fewer
    than min_points + 1 such shakes (the one input check of every V(k) fit)."""
    ka = np.asarray(k, dtype=np.float64).ravel()
    va = np.asarray(V, dtype=np.float64).ravel()
    if ka.shape != va.shape:
        raise ValueError(f"k and V differ in length: {ka.size} vs {va.size}")
    if not np.all(np.isfinite(ka)):
        raise ValueError("k must be finite")
    use = ka >= 1.0
    ka, va = ka[use], va[use]
    if not (np.all(np.isfinite(va)) and np.all(va > 0.0)):
        raise ValueError("V must be finite and > 0 at every fitted shake (k >= 1)")
    order = np.argsort(ka, kind="stable")
    ka, va = ka[order], va[order]
    if np.any(np.diff(ka) <= 0.0):
        raise ValueError("k must not repeat")
    if ka.size < min_points + 1:
        raise ValueError(f"need at least {min_points + 1} shakes with k >= 1, got {ka.size}")
    return np.log(ka), np.log(va)


def fit_stages(
    k: ArrayLike,
    V: ArrayLike,
    *,
    min_rise: float = DEFAULT_MIN_RISE,
    min_plateau: int = 3,
    min_growth_points: int = 3,
    bic_margin: float = 6.0,
) -> StageFit:
    """Fit the flat / power-law / saturated stages of one series V(k).

    k: shakes (k = 0..K usually; points with k < 1 are not fitted).
    V: heaplet volume at each k, > 0.
    min_rise: a fitted rise of ln V below this is `grew=False` (default ln 1.5).
    min_plateau: fewest points at k >= ks for a saturated stage.
    min_growth_points: fewest points with k0 <= k <= ks.
    bic_margin: the three-piece BIC must be lower by more than this.

    The exact definition is in the module docstring. Raises ValueError when
    fewer than `min_growth_points + 1` shakes with k >= 1 are given.
    """
    if min_plateau < 1 or min_growth_points < 2:
        raise ValueError("min_plateau must be >= 1 and min_growth_points >= 2")
    x, y = _prepare(k, V, min_growth_points)
    n = int(x.size)

    two = _fit_piecewise(x, y, False, min_growth_points, min_plateau)
    three = _fit_piecewise(x, y, True, min_growth_points, min_plateau)
    assert two is not None  # n >= min_growth_points + 1 guarantees a two-piece candidate
    saturated = three is not None and _bic(two.rss, n, 3) - _bic(three.rss, n, 4) > bic_margin
    best = three if saturated else two
    assert best is not None
    x_end = best.xs if saturated else float(x[-1])
    logV0 = best.c
    logVs = best.c + best.z * (x_end - best.x0)

    if logVs - logV0 >= min_rise:
        return StageFit(
            k0=math.exp(best.x0),
            z=best.z,
            ks=math.exp(best.xs) if saturated else None,
            logV0=logV0,
            logVs=logVs,
            rss=best.rss,
            n_points=n,
            saturated=saturated,
            grew=True,
        )
    c = float(y.mean())
    r = y - c
    return StageFit(
        k0=None,
        z=None,
        ks=None,
        logV0=c,
        logVs=c,
        rss=float(r @ r),
        n_points=n,
        saturated=False,
        grew=False,
    )


def ensemble_fit(
    k: ArrayLike,
    V_runs: ArrayLike,
    n_boot: int = 200,
    seed: int = 0,
    *,
    min_rise: float = DEFAULT_MIN_RISE,
    min_plateau: int = 3,
    min_growth_points: int = 3,
    bic_margin: float = 6.0,
) -> EnsembleFit:
    """Three-piece stage fits of an ensemble: every run and the mean of ln V.

    k: shakes, shape (n_k,). V_runs: V of each run, shape (n_runs, n_k).
    Returns an `EnsembleFit` with an `Estimate` for k0, log10_k0, z and ks
    (definitions in `tiheap.analysis.ensemble`); the fit of the mean is
    bootstrapped over runs with `n_boot` resamples (NumPy `default_rng(seed)`).
    Kept for comparison with the growth-stage fit of `tiheap.analysis.growth`.
    """
    return ensemble(k, V_runs, fit_stages, ("k0", "log10_k0", "z", "ks"), n_boot=n_boot,
                    seed=seed, min_rise=min_rise, min_plateau=min_plateau,
                    min_growth_points=min_growth_points, bic_margin=bic_margin)
