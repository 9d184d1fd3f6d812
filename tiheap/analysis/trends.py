"""Trends across gamma: z(gamma) and log10 k0 against log10 gamma.

Definitions (quote this)
------------------------
Given one value of z and of k0 per gamma (by default the per-run medians of
the growth-stage fit, `tiheap.analysis.growth`), `z_fit` is the ordinary
least-squares line z = intercept + slope * gamma over the gammas where z is
defined, and `log10k0_fit` the line log10 k0 = intercept + slope * log10
gamma, each with standard errors and R^2 (`tiheap.analysis.fits.linear_fit`);
a line needs two gammas (with two, it is exact and its errors are None).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict
from typing import Any

import numpy as np

from .fits import linear_fit

__all__ = ["gamma_trends"]


def _ok(v: Any) -> bool:
    return v is not None and isinstance(v, int | float) and math.isfinite(v)


def _line(x: list[float], y: list[float]) -> dict[str, Any] | None:
    if len(x) < 2:
        return None
    d = asdict(linear_fit(np.array(x), np.array(y)))
    return {k: (None if isinstance(v, float) and not math.isfinite(v) else v)
            for k, v in d.items()}


def gamma_trends(gammas: Sequence[float], z: Sequence[float | None],
                 k0: Sequence[float | None]) -> dict[str, Any]:
    """{"z_fit": ..., "log10k0_fit": ...}: LinearFit dicts, None with < 2 gammas."""
    g = [float(a) for a in gammas]
    if not (len(z) == len(k0) == len(g)):
        raise ValueError("one z and one k0 per gamma are needed")
    zg = [(a, float(b)) for a, b in zip(g, z, strict=True) if _ok(b)]
    kg = [(a, float(b)) for a, b in zip(g, k0, strict=True) if _ok(b) and b > 0]
    return {"z_fit": _line([a for a, _ in zg], [b for _, b in zg]),
            "log10k0_fit": _line([math.log10(a) for a, _ in kg],
                                 [math.log10(b) for _, b in kg])}
