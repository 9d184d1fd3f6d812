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
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

__all__ = ["LinearFit", "linear_fit"]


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
