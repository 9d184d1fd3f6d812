"""Across shakes and runs: growth of R, the scaling collapse of S(q), heap sizes.

Pure NumPy/SciPy (no Taichi). The field observables these take (S(q) on its
shells, q1, R = 2 pi / q1, the heap census) are defined in
`tiheap.analysis.fields`; docs/coarsening.md quotes the definitions below.

Growth exponent of R (`length_growth`): the least-squares slope of ln R
against ln k over a stated window of shakes [k_lo, k_hi] (inclusive); by
default the fast growth [k0, k1] of the growth-stage fit of V(k)
(tiheap.analysis.growth, the stage whose exponent is z) when V is given,
else every k >= 1. With one length scale and
l = V^(1/3) proportional to R, the slope is z / 3.

Scaling collapse (`scaling_collapse`)
-------------------------------------
For curves S_k(q) with first moments q1_k, x = q / q1_k and either

- ``normalize="q1^2"``: F_k(x) = q1_k^2 S_k(q), the dynamic-scaling form in
  two dimensions (S = R^2 F(qR)), which also tests that the amplitude
  (the variance of n) stays fixed; or
- ``normalize="variance"`` (default): F_k(x) = q1_k^2 S_k(q) / I_k with
  I_k = sum_s q_s S_k,s (2 pi / L) ~ the integral of q S dq, which is the
  variance of n up to a constant: a test of the *shape* alone. In this model
  the heaps grow in height with their size (the slope is the angle of
  repose), so the variance grows and only the shape can collapse.

The collapse measure is the spread of ln F between curves in a scaling
window x in [x_lo, x_hi] (default [0.5, 2.0], the peak region): ln F_k is
interpolated linearly in ln x onto ``n_grid`` (default 25) log-spaced points
of the window (only within each curve's sampled range, and only where
S > 0), the population standard deviation over curves is taken at each point
that at least two curves cover, and the measure is the root mean square of
those standard deviations over the points: ``spread`` = sqrt(mean_x var_k
ln F_k(x)). It is in natural-log units: 0.1 means the curves scatter by about
10% about their mean shape. Self-similar curves give ~0 (up to sampling of
the shells), curves that change shape give clearly more.

Heap-size distribution (`heap_size_distribution`): the heap masses of one or
several censuses (e.g. the seeds of one gamma at one shake) pooled, scaled
by their mean when ``scaled`` (m / <m>), histogrammed on log-spaced bins as
a probability density.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from .fields import HeapCensus, first_moment
from .fits import LinearFit, linear_fit
from .growth import fit_growth

__all__ = [
    "DEFAULT_COLLAPSE_WINDOW",
    "Collapse",
    "heap_size_distribution",
    "length_growth",
    "scaling_collapse",
]

#: x = q / q1 window in which the collapse spread is measured.
DEFAULT_COLLAPSE_WINDOW = (0.5, 2.0)


# ---- growth of R ------------------------------------------------------------------


def length_growth(k: ArrayLike, R: ArrayLike, window: tuple[float, float] | None = None,
                  V: ArrayLike | None = None, k_V: ArrayLike | None = None) -> dict[str, Any]:
    """Growth exponent of R(k): slope of ln R against ln k over the window.

    `window` = (k_lo, k_hi), inclusive. Default: the fast growth [k0, k1]
    (k1 = the last shake when the growth lasts to it) of the growth-stage fit
    `fit_growth(k_V, V)` if V is given (k_V defaults to 0..len(V)-1), the
    stage whose exponent is z; else every k >= 1. Points with
    R not finite or k < 1 are dropped. Returns {"fit": LinearFit | None,
    "window": (k_lo, k_hi), "n": points used, "source": how the window was chosen}.
    """
    k = np.asarray(k, dtype=np.float64)
    R = np.asarray(R, dtype=np.float64)
    source = "given"
    if window is None:
        if V is not None:
            Va = np.asarray(V, dtype=np.float64)
            kv = np.arange(Va.size) if k_V is None else np.asarray(k_V, dtype=np.float64)
            sf = fit_growth(kv, Va)
            if sf.grew:
                window = (sf.k0, sf.k1 if sf.k1 is not None else float(kv.max()))
                source = "fast growth of V (fit_growth: k0 to k1)"
        if window is None:
            window = (1.0, float(np.max(k)) if k.size else 1.0)
            source = "all k >= 1"
    lo, hi = window
    sel = (k >= max(lo, 1.0)) & (k <= hi) & np.isfinite(R) & (R > 0)
    fit: LinearFit | None = None
    if sel.sum() >= 2 and np.unique(k[sel]).size >= 2:
        fit = linear_fit(np.log(k[sel]), np.log(R[sel]))
    return {"fit": fit, "window": (float(lo), float(hi)), "n": int(sel.sum()), "source": source}


# ---- scaling collapse -------------------------------------------------------------


@dataclass(frozen=True)
class Collapse:
    """Result of `scaling_collapse`: scaled curves and how well they collapse."""

    x: list[np.ndarray]  # per curve: q / q1 (shells 1..L//2)
    F: list[np.ndarray]  # per curve: the scaled S
    q1: np.ndarray  # per curve
    spread: float  # rms over the window of the std of ln F between curves (NaN if none)
    grid: np.ndarray  # the window's x points
    spread_x: np.ndarray  # std of ln F between curves at each grid point (NaN: < 2 curves)
    window: tuple[float, float]
    normalize: str


def scaling_collapse(q: ArrayLike, curves: ArrayLike, *, normalize: str = "variance",
                     window: tuple[float, float] = DEFAULT_COLLAPSE_WINDOW,
                     n_grid: int = 25) -> Collapse:
    """Collapse of S_k(q) curves (rows of `curves`, on the shells `q`) by q1.

    See the module docstring for F_k(x) and the spread. Curves that are zero
    (q1 = 0) are left out.
    """
    q = np.asarray(q, dtype=np.float64)
    C = np.atleast_2d(np.asarray(curves, dtype=np.float64))
    if normalize not in ("variance", "q1^2"):
        raise ValueError(f"normalize must be 'variance' or 'q1^2', got {normalize!r}")
    sel = (q > 0) & (q <= math.pi * (1 + 1e-12))
    qs = q[sel]
    dq = float(qs[0]) if qs.size else 1.0  # shells are 2 pi / L apart, the first at 2 pi / L
    grid = np.exp(np.linspace(math.log(window[0]), math.log(window[1]), n_grid))
    xs, Fs, q1s, logs = [], [], [], []
    for row in C:
        S = row[sel]
        q1 = first_moment(qs, S)
        if not q1 > 0 or not np.all(np.isfinite(S)):
            continue
        F = q1**2 * S
        if normalize == "variance":
            F = F / float((qs * S).sum() * dq)
        x = qs / q1
        xs.append(x)
        Fs.append(F)
        q1s.append(q1)
        pos = F > 0
        lx, lF = np.log(x[pos]), np.log(F[pos])
        g = np.log(grid)
        v = np.full(grid.shape, np.nan)
        if lx.size >= 2:
            inside = (g >= lx.min()) & (g <= lx.max())
            v[inside] = np.interp(g[inside], lx, lF)
        logs.append(v)
    if len(logs) >= 2:
        M = np.array(logs)
        fin = np.isfinite(M)
        cnt = fin.sum(axis=0)
        with np.errstate(invalid="ignore", divide="ignore"):
            mean = np.where(fin, M, 0.0).sum(axis=0) / cnt
            var = np.where(fin, (M - mean) ** 2, 0.0).sum(axis=0) / cnt
        spread_x = np.where(cnt >= 2, np.sqrt(var), np.nan)
        ok = np.isfinite(spread_x)
        spread = float(np.sqrt(np.mean(spread_x[ok] ** 2))) if ok.any() else math.nan
    else:
        spread_x = np.full(grid.shape, np.nan)
        spread = math.nan
    return Collapse(x=xs, F=Fs, q1=np.array(q1s), spread=spread, grid=grid,
                    spread_x=spread_x, window=(float(window[0]), float(window[1])),
                    normalize=normalize)


# ---- heap-size distribution ---------------------------------------------------------


def heap_size_distribution(masses: ArrayLike | list, bins: int | ArrayLike = 12, *,
                           scaled: bool = True) -> dict[str, Any]:
    """Pooled heap masses (an array, or a list of arrays / HeapCensus) as a
    probability density on log-spaced bins of m (or m / <m> when `scaled`).

    Returns {"edges", "centers" (geometric), "density", "n_heaps", "mean_mass"}.
    """
    if isinstance(masses, list | tuple):
        parts = [m.heap_masses if isinstance(m, HeapCensus) else np.asarray(m, float)
                 for m in masses]
        m = np.concatenate(parts) if parts else np.zeros(0)
    else:
        m = np.asarray(masses, dtype=np.float64).ravel()
    m = m[np.isfinite(m) & (m > 0)]
    mean = float(m.mean()) if m.size else math.nan
    v = m / mean if scaled and m.size else m
    if np.ndim(bins) == 0:
        if v.size:
            lo, hi = float(v.min()), float(v.max())
            hi = hi * (1 + 1e-9) if hi > lo else lo * 2
            edges = np.exp(np.linspace(math.log(lo), math.log(hi), int(bins) + 1))
        else:
            edges = np.exp(np.linspace(-3, 3, int(bins) + 1))
    else:
        edges = np.asarray(bins, dtype=np.float64)
    hist, edges = np.histogram(v, bins=edges)
    density = hist / (max(v.size, 1) * np.diff(edges))
    return {"edges": edges, "centers": np.sqrt(edges[:-1] * edges[1:]), "density": density,
            "n_heaps": int(m.size), "mean_mass": mean}
