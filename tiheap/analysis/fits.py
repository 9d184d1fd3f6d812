"""Ordinary least-squares straight lines with standard errors.

`linear_fit(x, y)` fits y = intercept + slope * x by ordinary least squares
(every point weighted equally). With n points, x̄ and ȳ the means,
Sxx = sum (x - x̄)^2, Sxy = sum (x - x̄)(y - ȳ) and RSS the residual sum of
squares:

    slope         = Sxy / Sxx
    intercept     = ȳ - slope * x̄
    s^2           = RSS / (n - 2)                 (unbiased residual variance)
    slope_err     = sqrt(s^2 / Sxx)
    intercept_err = sqrt(s^2 * (1/n + x̄^2 / Sxx))
    r2            = 1 - RSS / Syy                 (1.0 when Syy = 0, a perfect line)

These are the textbook (homoscedastic, Gaussian-error) standard errors, the
same as `scipy.stats.linregress`'s `stderr` and `intercept_stderr`. A 68%
interval is estimate +- err for large n; for small n multiply err by the
Student-t quantile with n - 2 degrees of freedom. With n = 2 the line is exact
and the errors are NaN (undefined). Used for z(gamma) and for
log10 k0 against log10 gamma (see `tiheap.analysis.depinning.loglog_slope`).

`weighted_line_fit(x, y, yerr)` fits the same line with weights 1/yerr^2
and tests it: chi^2 = sum ((y - line) / yerr)^2 with n - 2 degrees of
freedom, its p-value P(chi^2_{n-2} >= chi^2), and, where the line is
rejected (p < 0.01, `LINE_REJECT_P`), the curvature: the second coefficient
of the weighted quadratic in x - x̄_w with its error. Its slope errors take
the points' errors as true; `scale` = sqrt(chi^2/dof) (when > 1) is how much
they would have to grow for the line to fit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

__all__ = ["LINE_REJECT_P", "LinearFit", "WeightedLine", "chi2_sf", "linear_fit",
           "weighted_line_fit"]


@dataclass(frozen=True)
class LinearFit:
    """Result of `linear_fit`: y = intercept + slope * x.

    `slope_err` and `intercept_err` are one-standard-error uncertainties
    (NaN when n = 2); `r2` is the coefficient of determination; `n` the
    number of points used.
    """

    slope: float
    intercept: float
    slope_err: float
    intercept_err: float
    r2: float
    n: int

    def predict(self, x: ArrayLike) -> np.ndarray:
        """The fitted line at x."""
        return self.intercept + self.slope * np.asarray(x, dtype=np.float64)


def linear_fit(x: ArrayLike, y: ArrayLike) -> LinearFit:
    """Ordinary least-squares fit of y = intercept + slope * x.

    x and y are 1-D of equal length with finite values; at least two points
    and at least two distinct x are required (else ValueError). See the module
    docstring for the exact definitions of the errors and r2.
    """
    xa = np.asarray(x, dtype=np.float64).ravel()
    ya = np.asarray(y, dtype=np.float64).ravel()
    if xa.shape != ya.shape:
        raise ValueError(f"x and y differ in length: {xa.size} vs {ya.size}")
    if not (np.all(np.isfinite(xa)) and np.all(np.isfinite(ya))):
        raise ValueError("x and y must be finite")
    n = int(xa.size)
    if n < 2:
        raise ValueError(f"a line needs at least 2 points, got {n}")
    xm = float(xa.mean())
    ym = float(ya.mean())
    dx = xa - xm
    dy = ya - ym
    sxx = float(dx @ dx)
    if sxx <= 0.0 or sxx <= 1e-24 * max(1.0, xm * xm) * n:
        raise ValueError("x must take at least two distinct values")
    sxy = float(dx @ dy)
    syy = float(dy @ dy)
    slope = sxy / sxx
    intercept = ym - slope * xm
    resid = dy - slope * dx
    rss = float(resid @ resid)
    r2 = 1.0 - rss / syy if syy > 0.0 else 1.0
    if n > 2:
        s2 = rss / (n - 2)
        slope_err = math.sqrt(s2 / sxx)
        intercept_err = math.sqrt(s2 * (1.0 / n + xm * xm / sxx))
    else:
        slope_err = intercept_err = math.nan
    return LinearFit(
        slope=slope,
        intercept=intercept,
        slope_err=slope_err,
        intercept_err=intercept_err,
        r2=r2,
        n=n,
    )


# ---- weighted lines: chi^2 with the points' errors, and the curvature ---------------

#: A line whose chi^2 has a p-value below this is rejected.
LINE_REJECT_P = 0.01


@dataclass(frozen=True)
class WeightedLine:
    """Result of `weighted_line_fit`: y = intercept + slope * x, weights 1/yerr^2.

    slope_err / intercept_err: from the weights alone (the points' errors
    taken as true); chi2, dof = n - 2, chi2_dof, p_value = P(chi^2_dof >= chi2);
    rejected: p_value < LINE_REJECT_P; scale: sqrt(chi2_dof) when > 1 (the
    factor by which the errors would have to grow for the line to fit), else 1.
    curvature / curvature_err: the second coefficient c2 of the weighted
    quadratic y = c0 + c1 x + c2 x^2 with its error from the weights (None
    with fewer than 4 points); quad_chi2_dof / quad_p_value: that quadratic's.
    """

    slope: float
    intercept: float
    slope_err: float
    intercept_err: float
    chi2: float
    dof: int
    chi2_dof: float | None
    p_value: float | None
    rejected: bool
    scale: float
    curvature: float | None
    curvature_err: float | None
    quad_chi2_dof: float | None
    quad_p_value: float | None
    n: int


def chi2_sf(chi2: float, dof: int) -> float:
    """P(X >= chi2) for X ~ chi^2 with dof degrees of freedom."""
    from scipy.special import chdtrc  # lazy: SciPy only when a p-value is asked for

    return float(chdtrc(dof, chi2))


def _wls(X: np.ndarray, y: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    A = (X * w[:, None]).T @ X
    cov = np.linalg.inv(A)
    beta = cov @ ((X * w[:, None]).T @ y)
    r = y - X @ beta
    return beta, cov, float(np.sum(w * r * r))


def weighted_line_fit(x: ArrayLike, y: ArrayLike, yerr: ArrayLike) -> WeightedLine:
    """Weighted least-squares line with chi^2/dof, its p-value and the curvature.

    x, y, yerr: 1-D, finite, yerr > 0; at least 2 points with 2 distinct x.
    x is centred on its weighted mean for the quadratic (so c2 does not
    depend on where x = 0 is); the line's slope and intercept are in x as given.
    """
    xa, ya, ea = (np.asarray(a, dtype=np.float64).ravel() for a in (x, y, yerr))
    if not (xa.shape == ya.shape == ea.shape):
        raise ValueError("x, y and yerr differ in length")
    if not (np.all(np.isfinite(xa)) and np.all(np.isfinite(ya)) and np.all(np.isfinite(ea))):
        raise ValueError("x, y and yerr must be finite")
    if np.any(ea <= 0):
        raise ValueError("yerr must be > 0")
    n = int(xa.size)
    if n < 2 or np.ptp(xa) <= 0:
        raise ValueError("a line needs at least 2 points with 2 distinct x")
    w = 1.0 / ea**2
    beta, cov, chi2 = _wls(np.stack([np.ones(n), xa], axis=1), ya, w)
    dof = n - 2
    p = chi2_sf(chi2, dof) if dof > 0 else None
    c2 = c2e = qcd = qp = None
    if n >= 4:
        xc = xa - float(np.sum(w * xa) / np.sum(w))
        bq, cq, chq = _wls(np.stack([np.ones(n), xc, xc * xc], axis=1), ya, w)
        c2, c2e = float(bq[2]), float(math.sqrt(cq[2, 2]))
        qcd, qp = chq / (n - 3), chi2_sf(chq, n - 3)
    return WeightedLine(
        slope=float(beta[1]), intercept=float(beta[0]),
        slope_err=float(math.sqrt(cov[1, 1])), intercept_err=float(math.sqrt(cov[0, 0])),
        chi2=chi2, dof=dof, chi2_dof=chi2 / dof if dof > 0 else None, p_value=p,
        rejected=bool(p is not None and p < LINE_REJECT_P),
        scale=max(1.0, math.sqrt(chi2 / dof)) if dof > 0 else 1.0,
        curvature=c2, curvature_err=c2e, quad_chi2_dof=qcd, quad_p_value=qp, n=n)
