"""Trends across gamma: z(gamma) and log10 k0 against log10 gamma.

Definitions (quote this)
------------------------
Given one value of z and of k0 per gamma (by default the per-run medians of
the growth-stage fit, `tiheap.analysis.growth`), `z_fit` is the ordinary
least-squares line z = intercept + slope * gamma over the gammas where z is
defined, and `log10k0_fit` the line log10 k0 = intercept + slope * log10
gamma, each with standard errors and R^2 (`tiheap.analysis.fits.linear_fit`);
a line needs two gammas (with two, it is exact and its errors are None).

With the points' errors (`z_err`, and `log10k0_err` in dex), `z_line` and
`log10k0_line` are the weighted lines of the same points
(`tiheap.analysis.fits.weighted_line_fit`): chi^2 per degree of freedom
with those errors, its p-value, `rejected` when p < 0.01, and then the
curvature (the weighted quadratic's second coefficient with its error). A
gamma whose value has no error is left out of the weighted line.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict
from typing import Any

import numpy as np

from .fits import linear_fit, weighted_line_fit

__all__ = ["gamma_trends"]


def _ok(v: Any) -> bool:
    return v is not None and isinstance(v, int | float) and math.isfinite(v)


def _line(x: list[float], y: list[float]) -> dict[str, Any] | None:
    if len(x) < 2:
        return None
    d = asdict(linear_fit(np.array(x), np.array(y)))
    return {k: (None if isinstance(v, float) and not math.isfinite(v) else v)
            for k, v in d.items()}


def _wline(pts: list[tuple[float, float, float]]) -> dict[str, Any] | None:
    pts = [p for p in pts if _ok(p[2]) and p[2] > 0]
    if len(pts) < 3:  # a line through 2 points has no chi^2
        return None
    d = asdict(weighted_line_fit(*(np.array(c) for c in zip(*pts, strict=True))))
    return {k: (None if isinstance(v, float) and not math.isfinite(v) else v)
            for k, v in d.items()}


def gamma_trends(gammas: Sequence[float], z: Sequence[float | None],
                 k0: Sequence[float | None], *, z_err: Sequence[float | None] | None = None,
                 log10k0_err: Sequence[float | None] | None = None) -> dict[str, Any]:
    """{"z_fit": ..., "log10k0_fit": ...}: LinearFit dicts, None with < 2 gammas.

    With z_err / log10k0_err (one per gamma, None where unknown) also
    "z_line" / "log10k0_line": WeightedLine dicts (chi2_dof, p_value,
    rejected, curvature +- curvature_err), None with fewer than 3 points.
    """
    g = [float(a) for a in gammas]
    if not (len(z) == len(k0) == len(g)):
        raise ValueError("one z and one k0 per gamma are needed")
    zg = [(a, float(b)) for a, b in zip(g, z, strict=True) if _ok(b)]
    kg = [(a, float(b)) for a, b in zip(g, k0, strict=True) if _ok(b) and b > 0]
    out = {"z_fit": _line([a for a, _ in zg], [b for _, b in zg]),
           "log10k0_fit": _line([math.log10(a) for a, _ in kg],
                                [math.log10(b) for _, b in kg])}
    if z_err is not None:
        if len(z_err) != len(g):
            raise ValueError("one z_err per gamma is needed")
        out["z_line"] = _wline([(a, float(b), e) for a, b, e in zip(g, z, z_err, strict=True)
                                if _ok(b)])
    if log10k0_err is not None:
        if len(log10k0_err) != len(g):
            raise ValueError("one log10k0_err per gamma is needed")
        out["log10k0_line"] = _wline([(math.log10(a), math.log10(float(b)), e) for a, b, e
                                      in zip(g, k0, log10k0_err, strict=True)
                                      if _ok(b) and b > 0])
    return out
