"""The depinning threshold gamma_0(nbar): bisection, the default criterion, mean field.

Default criterion (quote this)
------------------------------
At a given gamma, run several seeds for K shakes. A run *grew* when
V(K) / V(0) >= `factor` (default 1.1: the heaplet volume rose by at least 10%
over the run, V(0) being the initial layer). The layer is *depinned* at that
gamma when the fraction of runs that grew is strictly greater than `quorum`
(default 0.5: more than half the seeds). `grew(V_runs)` evaluates this; the
threshold gamma_0 is the gamma where it switches from False to True, found by
`bisect_threshold`. It depends on K (a slow depinning counts only if it shows
within K shakes), on nbar, delta and xi; report them with the threshold.

Mean field: a uniform layer (delta = 0) of thickness nbar first rebounds with
Rmax = xi alpha(nbar)^2 gamma^2, alpha(n) = n0sq / (n^2 + n1sq), so no mass
moves while Rmax < 1, i.e. below

    gamma_0(nbar) = sqrt(1 / xi) (nbar^2 + n1sq) / n0sq

(2.05, 5.74, 11.88 at nbar = 1, 2, 3 with the defaults; docs/model.md).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
from numpy.typing import ArrayLike

from .fits import LinearFit, linear_fit

__all__ = [
    "bisect_threshold",
    "grew",
    "grew_fraction",
    "loglog_slope",
    "mean_field_gamma0",
]


def bisect_threshold(
    criterion: Callable[[float], bool],
    lo: float,
    hi: float,
    tol: float,
    *,
    check_bracket: bool = True,
    max_evals: int = 200,
) -> tuple[float, float, float, int]:
    """Bisect a monotone criterion: False below the threshold, True above.

    Starting from the bracket [lo, hi], evaluates the criterion at the
    midpoint and keeps the half that still has False at its lower end and
    True at its upper end, until hi - lo <= tol. Returns
    (estimate, lo, hi, n_evals): the estimate is the midpoint of the final
    bracket (so it is within tol / 2 of any threshold inside it), lo and hi
    the final bracket, n_evals the number of criterion calls (including the
    two bracket checks when `check_bracket`).

    With `check_bracket` (default) the ends are evaluated first and a
    ValueError is raised unless criterion(lo) is False and criterion(hi) True;
    pass False to trust a bracket you already know (saves two evaluations,
    each possibly a set of simulations). A non-monotone criterion gives some
    point where it switches, not necessarily the lowest.
    """
    lo = float(lo)
    hi = float(hi)
    if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
        raise ValueError(f"need finite lo < hi, got [{lo}, {hi}]")
    if not (tol > 0.0):
        raise ValueError(f"tol must be > 0, got {tol}")
    n = 0
    if check_bracket:
        n += 2
        if criterion(lo):
            raise ValueError(f"criterion is already True at lo = {lo}: threshold not bracketed")
        if not criterion(hi):
            raise ValueError(f"criterion is still False at hi = {hi}: threshold not bracketed")
    while hi - lo > tol:
        if n >= max_evals:
            raise RuntimeError(f"bisection did not reach tol = {tol} in {max_evals} evaluations")
        mid = 0.5 * (lo + hi)
        if mid <= lo or mid >= hi:  # floating-point resolution reached
            break
        n += 1
        if criterion(mid):
            hi = mid
        else:
            lo = mid
    return 0.5 * (lo + hi), lo, hi, n


def grew_fraction(V_runs_at_gamma: ArrayLike, factor: float = 1.1) -> float:
    """Fraction of runs with V(K) / V(0) >= factor.

    V_runs_at_gamma: shape (n_runs, n_k) (or (n_k,) for one run), V at
    k = 0..K along the last axis; the first column is V(0), the last V(K).
    """
    v = np.asarray(V_runs_at_gamma, dtype=np.float64)
    if v.ndim == 1:
        v = v[None, :]
    if v.ndim != 2 or v.shape[0] < 1 or v.shape[1] < 2:
        raise ValueError(f"V_runs must have shape (n_runs >= 1, n_k >= 2), got {v.shape}")
    if not (np.all(np.isfinite(v[:, [0, -1]])) and np.all(v[:, 0] > 0.0)):
        raise ValueError("V(0) must be finite and > 0 and V(K) finite")
    return float(np.mean(v[:, -1] / v[:, 0] >= factor))


def grew(V_runs_at_gamma: ArrayLike, factor: float = 1.1, quorum: float = 0.5) -> bool:
    """Default depinning criterion: more than `quorum` of the runs have V(K)/V(0) >= factor.

    Strictly more: with quorum 0.5 and 4 seeds, 3 must grow (2 of 4 is not
    enough). See the module docstring.
    """
    return grew_fraction(V_runs_at_gamma, factor) > quorum


def mean_field_gamma0(
    nbar: float | ArrayLike,
    xi: float = 5.959,
    n0sq: float = 1.0 / 3.0,
    n1sq: float = 2.0 / 3.0,
) -> float | np.ndarray:
    """Mean-field depinning threshold sqrt(1/xi) (nbar^2 + n1sq) / n0sq.

    A float for a scalar nbar, else an array of nbar's shape.
    """
    nb = np.asarray(nbar, dtype=np.float64)
    g = np.sqrt(1.0 / xi) * (nb * nb + n1sq) / n0sq
    return float(g) if g.ndim == 0 else g


def loglog_slope(x: ArrayLike, y: ArrayLike) -> LinearFit:
    """OLS of log10 y on log10 x: y ~ 10^intercept * x^slope.

    x and y must be > 0. The slope (an exponent) does not depend on the base;
    the intercept is log10 of the prefactor. Errors as in `linear_fit`.
    """
    xa = np.asarray(x, dtype=np.float64).ravel()
    ya = np.asarray(y, dtype=np.float64).ravel()
    if np.any(~(xa > 0.0)) or np.any(~(ya > 0.0)):
        raise ValueError("loglog_slope needs x > 0 and y > 0")
    return linear_fit(np.log10(xa), np.log10(ya))
