"""Coarsening beyond V: heap census, gas fraction, structure factor, dynamic scaling.

Pure NumPy/SciPy (no Taichi). Every definition used by the per-shake columns
``heaps, mean_heap_mass, gas_fraction, q1`` and by the snapshot analysis is
here; docs/coarsening.md quotes them.

Heap census (`heap_census`)
---------------------------
A *heap site* is a site with n > threshold (strict), the threshold being by
default the mean thickness M / L^2 (total mass over sites). Heap sites are
grouped into 4-connected components *on the torus*: `scipy.ndimage.label`
labels the L x L array as a plane, then the labels that touch across the
periodic edges (row 0 with row L-1, column 0 with column L-1) are merged
(a small union-find over the at most 2L edge pairs). A
*heap* is a component of at least ``min_sites`` sites (default 2); smaller
components, and every site at or below the threshold, are *gas*.
``min_sites = 2`` is what makes a checkerboard no heap: with the mean as
threshold, the checkerboard nbar +- a has every other site above it, but
each such site is isolated (its four neighbours are below), so all
components have one site and the whole layer is gas (gas_fraction = 1).
With ``min_sites=1`` the same checkerboard is L^2 / 2 one-site heaps.

N = number of heaps; heap mass = sum of n over a heap's sites;
mean_heap_mass = (sum of heap masses) / N, 0.0 when N = 0;
gas_fraction = gas mass / total mass.

Exactness. Given integer input (the simulation's density quanta, 2^16 per
grain), the mass of every component (and of the sites at or below the
threshold) is a per-label `np.bincount`, exact because every partial sum is an
integer below 2^53 (checked); the heap mass is the sum over the heaps' entries,
the gas mass over the other, disjoint entries, and the total mass an
independent `np.sum` over all sites in int64. heap mass + gas mass == total
mass therefore holds exactly only if every site is counted in exactly one
component and no sum rounded; the tests check that identity rather than
assume it (the gas mass is never computed as total - heap). With float
input the same sums are taken in float64 and agree to the rounding of
summation: |heap + gas - total| <= 2 N eps sum|n| (N sites, eps = 2^-53),
the textbook bound for recursive summation; in practice far smaller.

Structure factor (`radial_structure_factor`)
--------------------------------------------
S(m) = |FFT(n - nbar)(m)|^2 / L^2 for the integer wave vectors
m = (mx, my), mx, my in [-L/2, L/2), nbar the mean of n; by Parseval
sum_m S(m) = sum_i (n_i - nbar)^2. The circular average puts mode m in the
integer shell s = round(|m|) (no ties are possible: |m|^2 is an integer,
(s + 1/2)^2 is not) and averages S(m) over the modes of each shell, for
s = 0 .. floor(L/2); the shell's wave number is q_s = 2 pi s / L (lattice
units). Shells beyond L/2 (|q| > pi) are left out: they exist only in the
corners of the Brillouin zone, are incomplete circles, and a circular average
over them is biased towards the lattice's diagonals. S(q_0) = 0 identically
(the mean is subtracted; it is the conserved mass mode, not structure).

First moment and length. q1 = sum_s q_s S_s / sum_s S_s over the shells
s = 1 .. floor(L/2), i.e. 2 pi / L <= q <= pi, each *shell* weighted once
(not each mode, which would weight by the shell's circumference ~ s and
pull q1 towards pi). q = 0 is left out as said; q <= pi because that is the
largest complete shell, and pi is the lattice cut-off (a wavelength of two
sites). R = 2 pi / q1. A uniform layer (S = 0 in every shell) has q1 = 0.0
(R = inf): no structure.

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
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any

import numpy as np
from numpy.typing import ArrayLike
from scipy import fft as sfft
from scipy import ndimage

from ..params import QUANTA_PER_GRAIN
from .fits import LinearFit, linear_fit
from .growth import fit_growth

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
    "ensemble_coarsening",
    "scaling_collapse",
    "shake_observables",
    "snapshot_observables",
]

#: A heap is a 4-connected component of at least this many heap sites.
DEFAULT_MIN_SITES = 2
#: x = q / q1 window in which the collapse spread is measured.
DEFAULT_COLLAPSE_WINDOW = (0.5, 2.0)
_EXACT_LIMIT = 2**53  # integer sums in float64 are exact below this


# ---- heap census ------------------------------------------------------------


def _torus_components(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    """(plane labels, lut, count): `scipy.ndimage.label` of the mask as a plane
    and the table lut[plane label] -> torus component 1..count (lut[0] = 0),
    components numbered in the order of their first site (row-major)."""
    mask = np.asarray(mask, dtype=bool)
    if mask.ndim != 2:
        raise ValueError(f"mask must be 2-D, got shape {mask.shape}")
    labels, nlab = ndimage.label(mask)  # default structure: 4-connected
    ident = np.arange(nlab + 1)
    if nlab == 0:
        return labels, ident, 0
    # Pairs of labels that touch across the periodic edges (at most 2L of
    # them), merged by a small union-find whose roots are the smallest labels.
    a = np.concatenate([labels[0, :], labels[:, 0]])
    b = np.concatenate([labels[-1, :], labels[:, -1]])
    both = (a > 0) & (b > 0) & (a != b)
    if not both.any():
        return labels, ident, nlab
    pairs = np.unique(np.stack([a[both], b[both]], axis=1), axis=0).tolist()
    parent: dict[int, int] = {}

    def root(x: int) -> int:
        while parent.get(x, x) != x:
            parent[x] = parent.get(parent[x], parent[x])  # path halving
            x = parent[x]
        return x

    for x, y in pairs:
        rx, ry = root(x), root(y)
        if rx != ry:
            parent[max(rx, ry)] = min(rx, ry)
    roots = ident.copy()
    for x in parent:
        roots[x] = root(x)
    is_root = roots == ident
    is_root[0] = False
    rank = np.cumsum(is_root)  # root label -> 1..count, in label order; rank[0] = 0
    return labels, rank[roots], int(rank[-1])


def label_torus(mask: np.ndarray) -> tuple[np.ndarray, int]:
    """4-connected components of a boolean (L, M) mask on the torus.

    Returns (labels, count): labels 1..count on the mask's sites (0 elsewhere),
    numbered in the order of their first site in row-major order.
    """
    labels, lut, count = _torus_components(mask)
    if count == lut.size - 1:  # nothing merged: the plane labels are the answer
        return labels, count
    return lut.astype(labels.dtype)[labels], count


@dataclass(frozen=True)
class HeapCensus:
    """Result of `heap_census` (definitions in the module docstring).

    Masses are in grains (input divided by ``per_grain``); with integer input
    the ``*_quanta`` fields hold the exact integer sums.
    """

    threshold: float  # in the units of the input
    min_sites: int
    heaps: int
    heap_masses: np.ndarray  # (heaps,) grains, in label order
    heap_sites: np.ndarray  # (heaps,) number of sites
    heap_mass: float  # sum of the heap masses (grains)
    gas_mass: float  # mass outside heaps (grains), summed independently
    total_mass: float  # sum of n over all sites (grains), summed independently
    exact: bool  # integer input: the three sums are exact integers
    heap_quanta: int | None = None
    gas_quanta: int | None = None
    total_quanta: int | None = None
    labels: np.ndarray | None = field(default=None, repr=False)  # heap ids 1..heaps, 0 gas

    @property
    def mean_heap_mass(self) -> float:
        """Heap mass / heaps (grains); 0.0 when there is no heap."""
        return self.heap_mass / self.heaps if self.heaps else 0.0

    @property
    def gas_fraction(self) -> float:
        """Gas mass / total mass."""
        if self.exact:
            return self.gas_quanta / self.total_quanta
        return self.gas_mass / self.total_mass


def heap_census(n: ArrayLike, threshold: float | None = None, *,
                min_sites: int = DEFAULT_MIN_SITES, per_grain: float = 1.0,
                return_labels: bool = False) -> HeapCensus:
    """Heaps of a density field on the torus: count, masses, gas.

    `n`: (L, M) density, float (grains) or integer (quanta, summed exactly;
    pass ``per_grain=65536`` to get grains). `threshold` in the units of `n`:
    default the mean thickness n.sum() / n.size. Sites with n > threshold in
    4-connected components (on the torus) of >= `min_sites` sites are heaps.
    """
    a = np.asarray(n)
    if a.ndim != 2:
        raise ValueError(f"n must be 2-D, got shape {a.shape}")
    if min_sites < 1:
        raise ValueError(f"min_sites must be >= 1, got {min_sites}")
    exact = np.issubdtype(a.dtype, np.integer)
    if exact:
        total_q = int(a.sum(dtype=np.int64))
        big = (total_q if a.min() >= 0 else int(np.abs(a.astype(np.int64)).sum()))
        if big >= _EXACT_LIMIT:
            raise ValueError("integer masses too large for exact sums (>= 2^53)")
        total = float(total_q)
    else:
        a = a.astype(np.float64, copy=False)
        total = float(a.sum())
    if not total > 0:
        raise ValueError("the layer has no mass")
    thr = total / a.size if threshold is None else float(threshold)
    labels, lut, ncomp = _torus_components(a > thr)
    flat = labels.ravel()
    if flat.dtype != np.intp:
        flat = flat.astype(np.intp)  # bincount's index type, converted once
    # Sites and mass per plane label (label 0: the sites at or below the
    # threshold), then per torus component through the small lut.
    plane_sites = np.bincount(flat, minlength=lut.size)
    plane_mass = np.bincount(flat, weights=a.ravel(), minlength=lut.size)
    sites = np.bincount(lut, weights=plane_sites, minlength=ncomp + 1).astype(np.int64)
    mass = np.bincount(lut, weights=plane_mass, minlength=ncomp + 1)
    keep = sites >= min_sites
    keep[0] = False
    nheaps = int(keep.sum())
    heap_labels = None
    if return_labels:
        hid = np.zeros(ncomp + 1, dtype=np.int64)
        hid[keep] = np.arange(1, nheaps + 1)
        heap_labels = hid[lut][labels]
    if exact:
        # Integer sums below 2^53 are exact in float64: these are integers.
        each = np.rint(mass).astype(np.int64)
        heap_q = int(each[keep].sum())
        gas_q = int(each[~keep].sum())  # component 0 (below threshold) + small ones
        res = HeapCensus(threshold=thr, min_sites=min_sites, heaps=nheaps,
                         heap_masses=each[keep] / per_grain, heap_sites=sites[keep],
                         heap_mass=heap_q / per_grain, gas_mass=gas_q / per_grain,
                         total_mass=total_q / per_grain, exact=True, heap_quanta=heap_q,
                         gas_quanta=gas_q, total_quanta=total_q, labels=heap_labels)
    else:
        res = HeapCensus(threshold=thr, min_sites=min_sites, heaps=nheaps,
                         heap_masses=mass[keep] / per_grain, heap_sites=sites[keep],
                         heap_mass=float(mass[keep].sum()) / per_grain,
                         gas_mass=float(mass[~keep].sum()) / per_grain,
                         total_mass=total / per_grain, exact=False, labels=heap_labels)
    return res


# ---- structure factor ---------------------------------------------------------


@dataclass(frozen=True)
class RadialS:
    """Circularly averaged S: shells s = 0..L//2, q = 2 pi s / L, modes per shell."""

    q: np.ndarray
    S: np.ndarray
    modes: np.ndarray
    L: int

    @property
    def q1(self) -> float:
        return first_moment(self.q, self.S)

    @property
    def R(self) -> float:
        q1 = self.q1
        return 2 * math.pi / q1 if q1 > 0 else math.inf


@lru_cache(maxsize=4)
def _shells(L: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For the rfft2 half plane of an L x L field: the shell of each mode (flat,
    intp; shells above L//2 go to the extra bin L//2 + 1, dropped), the weight
    of each column (2 for a column that stands for a conjugate pair), and the
    modes per shell 0..L//2."""
    mx = np.rint(np.fft.fftfreq(L) * L).astype(np.int64)
    my = np.arange(L // 2 + 1, dtype=np.int64)
    s = np.rint(np.sqrt(mx[:, None] ** 2 + my[None, :] ** 2)).astype(np.intp)
    np.minimum(s, L // 2 + 1, out=s)
    w = np.full(my.shape, 2.0)
    w[0] = 1.0
    if L % 2 == 0:
        w[-1] = 1.0  # the Nyquist column is its own conjugate
    shell = s.ravel()
    modes = np.bincount(shell, weights=np.broadcast_to(w, s.shape).ravel(),
                        minlength=L // 2 + 2)[: L // 2 + 1]
    return shell, w, modes


def radial_structure_factor(n: ArrayLike, workers: int = -1) -> RadialS:
    """Circularly averaged S(q) of a square (L, L) density (module docstring).

    `workers`: threads of the FFT (scipy.fft; -1: all cores); the result does
    not depend on it."""
    a = np.asarray(n)
    if a.ndim != 2 or a.shape[0] != a.shape[1]:
        raise ValueError(f"n must be a square 2-D array, got shape {a.shape}")
    L = a.shape[0]
    d = a.astype(np.float64)  # a copy: the mean is subtracted in place
    d -= d.mean()
    f = sfft.rfft2(d, workers=workers, overwrite_x=True)
    del d
    power = np.abs(f)
    del f
    power *= power
    shell, w, modes = _shells(L)
    power *= w  # conjugate pairs count twice
    sums = np.bincount(shell, weights=power.ravel(), minlength=L // 2 + 2)[: L // 2 + 1]
    S = sums / modes / L**2
    S[0] = 0.0  # the mean mode: zero up to rounding
    q = 2 * math.pi * np.arange(L // 2 + 1) / L
    return RadialS(q=q, S=S, modes=modes, L=L)


def first_moment(q: ArrayLike, S: ArrayLike) -> float:
    """q1 = sum q S / sum S over the shells with 0 < q <= pi; 0.0 if S = 0 there."""
    q = np.asarray(q, dtype=np.float64)
    S = np.asarray(S, dtype=np.float64)
    sel = (q > 0) & (q <= math.pi * (1 + 1e-12))
    tot = float(S[sel].sum())
    return float((q[sel] * S[sel]).sum() / tot) if tot > 0 else 0.0


# ---- per-shake observables ------------------------------------------------------


def shake_observables(nq: np.ndarray, *, per_grain: float = QUANTA_PER_GRAIN,
                      threshold: float | None = None,
                      min_sites: int = DEFAULT_MIN_SITES) -> dict[str, Any]:
    """The per-shake columns from a density field (quanta, int: exact census):
    ``heaps`` (int), ``mean_heap_mass`` (grains), ``gas_fraction``, ``q1``."""
    c = heap_census(nq, threshold, min_sites=min_sites, per_grain=per_grain)
    return {"heaps": c.heaps, "mean_heap_mass": float(c.mean_heap_mass),
            "gas_fraction": float(c.gas_fraction),
            "q1": radial_structure_factor(nq).q1}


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


# ---- from a sweep's snapshots -------------------------------------------------------


def snapshot_observables(ds, *, threshold_factor: float = 1.0,
                         min_sites: int = DEFAULT_MIN_SITES, keep_masses: bool = True):
    """S(q), q1, R and the census of every snapshot of an opened sweep.

    `ds` is what `tiheap.open_sweep` returns (dims axes..., snap, x, y for
    ``snapshots``). The threshold of each census is `threshold_factor` times
    the snapshot's mean thickness. Returns (xarray.Dataset, masses) where the
    Dataset has ``S`` over (axes..., snap, q) and ``q1``, ``R``, ``heaps``,
    ``mean_heap_mass``, ``gas_fraction`` over (axes..., snap), NaN (heaps: -1)
    for missing snapshots, with ``snapshot_k``; `masses` maps the index tuple
    of (axes..., snap) to that census's heap masses (grains) when `keep_masses`.
    S is computed here from the saved snapshots (nothing beside them in the
    store), so it needs no change to a store and works on old ones.
    """
    import xarray as xr

    if "snapshots" not in ds:
        raise ValueError("the dataset has no snapshots")
    snaps = ds["snapshots"]
    dims = [d for d in snaps.dims if d not in ("snap", "x", "y")]
    shape = tuple(ds.sizes[d] for d in dims)
    n_snap, L = ds.sizes["snap"], ds.sizes["x"]
    nq = L // 2 + 1
    S = np.full(shape + (n_snap, nq), np.nan)
    out = {name: np.full(shape + (n_snap,), np.nan)
           for name in ("q1", "R", "mean_heap_mass", "gas_fraction")}
    heaps = np.full(shape + (n_snap,), -1, dtype=np.int64)
    masses: dict[tuple, np.ndarray] = {}
    for cell in np.ndindex(*shape):
        block = np.asarray(snaps.isel(dict(zip(dims, cell, strict=True))).values)
        for j in range(n_snap):
            a = block[j]
            if not np.all(np.isfinite(a)):
                continue
            rs = radial_structure_factor(a)
            S[cell + (j,)] = rs.S
            q1 = rs.q1
            out["q1"][cell + (j,)] = q1
            out["R"][cell + (j,)] = 2 * math.pi / q1 if q1 > 0 else math.inf
            a64 = a.astype(np.float64)
            c = heap_census(a64, threshold_factor * a64.mean(), min_sites=min_sites)
            heaps[cell + (j,)] = c.heaps
            out["mean_heap_mass"][cell + (j,)] = c.mean_heap_mass
            out["gas_fraction"][cell + (j,)] = c.gas_fraction
            if keep_masses:
                masses[cell + (j,)] = c.heap_masses
    coords: dict[str, Any] = {d: ds[d].values for d in dims}
    coords["q"] = 2 * math.pi * np.arange(nq) / L
    data = {"S": (dims + ["snap", "q"], S), "heaps": (dims + ["snap"], heaps)}
    data.update({k: (dims + ["snap"], v) for k, v in out.items()})
    if "snapshot_k" in ds.coords:
        coords["snapshot_k"] = ("snap", ds["snapshot_k"].values)
    elif "snapshot_k" in ds:
        data["snapshot_k"] = (ds["snapshot_k"].dims, ds["snapshot_k"].values)
    res = xr.Dataset(data, coords=coords,
                     attrs={"threshold_factor": threshold_factor, "min_sites": min_sites,
                            "L": L})
    return res, masses


# ---- an ensemble's evidence for one length scale ------------------------------------


#: Snapshots enter the collapse only while R <= this fraction of L: beyond it a
#: lattice holds a handful of heaps and S(q) a handful of shells (finite size).
DEFAULT_R_MAX_FRACTION = 0.25


def _gm(values: np.ndarray, axis: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Geometric mean over `axis` (NaN-skipping) and the standard error of its log."""
    with np.errstate(divide="ignore", invalid="ignore"):
        lg = np.log(values)
        lg = np.where(np.isfinite(lg), lg, np.nan)
        n = np.sum(np.isfinite(lg), axis=axis)
        m = np.nanmean(lg, axis=axis)
        se = np.nanstd(lg, axis=axis, ddof=1) / np.sqrt(n)
    return np.exp(m), se


def _mean_se(values: np.ndarray, axis: int = 0) -> tuple[np.ndarray, np.ndarray]:
    with np.errstate(invalid="ignore", divide="ignore"):
        n = np.sum(np.isfinite(values), axis=axis)
        return np.nanmean(values, axis=axis), np.nanstd(values, axis=axis, ddof=1) / np.sqrt(n)


def _fit_dict(f: LinearFit | None) -> dict[str, float] | None:
    if f is None:
        return None
    return {"slope": f.slope, "slope_err": f.slope_err, "intercept": f.intercept,
            "intercept_err": f.intercept_err, "r2": f.r2, "n": f.n}


def ensemble_coarsening(obs, ds, gamma: float, *, seed_dim: str = "seed",
                        window: tuple[float, float] = DEFAULT_COLLAPSE_WINDOW,
                        r_max_fraction: float = DEFAULT_R_MAX_FRACTION,
                        collapse_ks: ArrayLike | None = None) -> dict[str, Any]:
    """Length scales, census and collapse of one gamma's ensemble (JSON-able dict).

    `obs` is `snapshot_observables(ds)[0]`, `ds` the opened sweep (for V(k)).
    Definitions (docs/coarsening.md):

    - S_ens(q, k): S averaged over the seeds at each snapshot; q1_ens, R_ens
      from it. R_runs: geometric mean over seeds of each run's R (with the
      standard error of ln R).
    - l(k) = V(k)^(1/3) at the snapshot shakes, geometric mean over seeds.
    - one-scale test: the ratio R_ens / l, and the slope of ln R_ens against
      ln l over the collapse snapshots (1 when the two lengths are proportional).
    - growth: the growth-stage fit of the ensemble mean ln V (`fit_growth` on
      the geometric-mean V) gives z and the fast growth [k0, k1]; R's exponent
      is fitted over the snapshots inside it (`length_growth`), compared with z/3.
    - collapse: the snapshots after the onset (k >= k0 of the stage fit, k >= 1)
      with R_ens <= r_max_fraction L (or the shakes `collapse_ks`), both
      normalisations; ``early``: the same measure over the snapshots
      1 <= k < k0 (before the onset), for contrast; ``pairs``: the measure of
      each two consecutive collapse snapshots (where scaling sets in);
      ``late``: the last three collapse snapshots; ``noise``: the measure
      between the means of two halves of the seeds at one snapshot, rms over
      the collapse snapshots, i.e. the spread that sampling alone gives.
    - census: heaps, gas_fraction and mean_heap_mass, mean and standard error
      over seeds at each snapshot.
    """

    o = obs.sel(gamma=gamma)
    L = int(obs.attrs["L"])
    q = o["q"].values
    ks = np.asarray(o["snapshot_k"].values, dtype=np.int64)
    S_runs = o["S"].transpose(seed_dim, "snap", "q").values  # (seed, snap, q)
    ok_runs = np.all(np.isfinite(S_runs), axis=(1, 2))
    S_runs = S_runs[ok_runs]
    S_ens = S_runs.mean(axis=0)
    q1_ens = np.array([first_moment(q, s) for s in S_ens])
    with np.errstate(divide="ignore"):
        R_ens = np.where(q1_ens > 0, 2 * math.pi / q1_ens, np.inf)
    R_runs = o["R"].transpose(seed_dim, "snap").values[ok_runs]
    R_gm, R_se = _gm(R_runs)
    V = ds["V"].sel(gamma=gamma).transpose(seed_dim, "k").values[ok_runs]
    kV = ds["k"].values
    l_runs = V[:, ks] ** (1 / 3)
    l_gm, l_se = _gm(l_runs)
    Vgm = np.exp(np.nanmean(np.log(V), axis=0))
    good = np.isfinite(Vgm)
    sf = fit_growth(kV[good], Vgm[good])
    growth = length_growth(ks, R_ens, V=Vgm[good], k_V=kV[good])
    k0 = sf.k0 if sf.grew and sf.k0 is not None else math.inf
    small = R_ens <= r_max_fraction * L
    if collapse_ks is None:
        csel = (ks >= max(k0, 1.0)) & small
    else:
        csel = np.isin(ks, np.asarray(collapse_ks))
    esel = (ks >= 1) & (ks < k0) & small
    coll = {}
    for norm in ("variance", "q1^2"):
        coll[norm] = scaling_collapse(q, S_ens[csel], normalize=norm, window=window).spread
        coll["early " + norm] = scaling_collapse(q, S_ens[esel], normalize=norm,
                                                 window=window).spread
    # Local collapse: each pair of consecutive collapse snapshots; late: the
    # last three of them (where the pair spreads say whether scaling set in).
    cj = np.flatnonzero(csel)
    pairs = [{"ks": [int(ks[a]), int(ks[b])],
              "spread": scaling_collapse(q, S_ens[[a, b]], window=window).spread}
             for a, b in zip(cj[:-1], cj[1:], strict=True)]
    late = cj[-3:]
    late_spread = (scaling_collapse(q, S_ens[late], window=window).spread
                   if late.size >= 2 else math.nan)
    late_q1sq = (scaling_collapse(q, S_ens[late], normalize="q1^2", window=window).spread
                 if late.size >= 2 else math.nan)
    half = S_runs.shape[0] // 2
    noise = []
    for j in np.flatnonzero(csel):
        if half >= 1:
            pair = [S_runs[:half, j].mean(axis=0), S_runs[half:2 * half, j].mean(axis=0)]
            noise.append(scaling_collapse(q, pair, window=window).spread)
    noise_rms = float(np.sqrt(np.nanmean(np.square(noise)))) if noise else math.nan
    lsel = csel & np.isfinite(R_ens) & np.isfinite(l_gm)
    one_scale = (linear_fit(np.log(l_gm[lsel]), np.log(R_ens[lsel]))
                 if lsel.sum() >= 2 else None)
    census = {}
    for name in ("heaps", "gas_fraction", "mean_heap_mass"):
        v = o[name].transpose(seed_dim, "snap").values[ok_runs].astype(np.float64)
        if name == "heaps":
            v = np.where(v < 0, np.nan, v)
        m, se = _mean_se(v)
        census[name] = m.tolist()
        census[name + "_err"] = se.tolist()
    gfit = growth["fit"]
    return {
        "gamma": float(gamma), "L": L, "seeds": int(ok_runs.sum()), "k": ks.tolist(),
        "q1_ens": q1_ens.tolist(), "R_ens": R_ens.tolist(),
        "R_runs_gm": R_gm.tolist(), "R_runs_lnerr": R_se.tolist(),
        "l_gm": l_gm.tolist(), "l_lnerr": l_se.tolist(),
        "R_over_l": (R_ens / l_gm).tolist(),
        "stage_fit": {"k0": sf.k0, "z": sf.z, "k1": sf.k1, "ks": sf.ks, "grew": sf.grew,
                      "saturated": sf.saturated},
        "R_growth": {"fit": _fit_dict(gfit), "window": list(growth["window"]),
                     "n": growth["n"], "source": growth["source"],
                     "z_over_3": sf.z / 3 if sf.z is not None else None},
        "collapse": {"ks": ks[csel].tolist(), "window_x": list(window),
                     "r_max_fraction": r_max_fraction, "spread_variance": coll["variance"],
                     "spread_q1sq": coll["q1^2"], "noise_split_half": noise_rms,
                     "early_ks": ks[esel].tolist(),
                     "early_spread_variance": coll["early variance"],
                     "early_spread_q1sq": coll["early q1^2"],
                     "pairs": pairs, "late_ks": ks[late].tolist(),
                     "late_spread_variance": late_spread, "late_spread_q1sq": late_q1sq},
        "R_over_l_collapse": {
            "mean": float(np.mean((R_ens / l_gm)[csel])) if csel.any() else math.nan,
            "rel_spread": (float(np.std((R_ens / l_gm)[csel]) / np.mean((R_ens / l_gm)[csel]))
                           if csel.any() else math.nan)},
        "lnR_vs_lnl": _fit_dict(one_scale),
        "late": {
            "ks": ks[late].tolist(),
            "R_over_l": (R_ens / l_gm)[late].tolist(),
            "R_over_l_rel_spread": (float(np.std((R_ens / l_gm)[late])
                                          / np.mean((R_ens / l_gm)[late]))
                                    if late.size else math.nan),
            "lnR_vs_lnl": _fit_dict(linear_fit(np.log(l_gm[late]), np.log(R_ens[late]))
                                    if late.size >= 2 else None),
            "R_vs_k": _fit_dict(linear_fit(np.log(ks[late]), np.log(R_ens[late]))
                                if late.size >= 2 else None)},
        "census": census,
        "S_ens": S_ens, "q": q,  # arrays for the figures (not JSON)
    }
