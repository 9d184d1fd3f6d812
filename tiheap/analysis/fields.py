"""Field observables of one density field: heap census, gas fraction, S(q), q1.

Pure NumPy/SciPy (no Taichi). These are what the shake loop computes (the
per-shake columns ``heaps, mean_heap_mass, gas_fraction, q1``, through
`shake_observables`) and what the snapshot analysis computes on each saved
field; docs/coarsening.md quotes the definitions below. What is done with
them across shakes and runs -- the growth of R, the scaling collapse, the
heap-size distribution -- is in `tiheap.analysis.scaling`.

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

__all__ = [
    "DEFAULT_MIN_SITES",
    "HeapCensus",
    "RadialS",
    "first_moment",
    "heap_census",
    "label_torus",
    "radial_structure_factor",
    "shake_observables",
]

#: A heap is a 4-connected component of at least this many heap sites.
DEFAULT_MIN_SITES = 2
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

