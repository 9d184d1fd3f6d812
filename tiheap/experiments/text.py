"""Numbers as the reports print them: a value with its error, a fitted line.

`reproduce`'s report.md (`tiheap.experiments.report`) and `analyze`'s table
(`tiheap.experiments.analyze.format_table`) both write fitted lines with
these, at 3 and 4 significant digits.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

__all__ = ["fit_line", "fmt"]


def _ok(x: Any) -> bool:
    return isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x)


def fmt(x: Any, err: Any = None, digits: int = 3) -> str:
    """`x +- err` to `digits` significant digits (the error to 2); 'n/a' where
    x is undefined, x alone where the error is."""
    if not _ok(x):
        return "n/a"
    s = f"{x:.{digits}g}"
    return s + (f" +- {err:.2g}" if _ok(err) else "")


def fit_line(lf: Mapping[str, Any], x: str, *, digits: int = 3, count: str = "gammas") -> str:
    """``(slope +- err) x + (intercept +- err), R^2 = r2, n gammas``: a straight
    line fitted against `x`, from the dict of a `tiheap.analysis.fits.LinearFit`
    (slope, slope_err, intercept, intercept_err, r2, n), `count` naming what
    its n points are."""
    slope = fmt(lf["slope"], lf["slope_err"], digits)
    icpt = fmt(lf["intercept"], lf["intercept_err"], digits)
    return f"({slope}) {x} + ({icpt}), R^2 = {fmt(lf['r2'], digits=digits)}, {int(lf['n'])} {count}"
