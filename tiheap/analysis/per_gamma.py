"""The inputs of the statistics against gamma, checked in one place.

`censored` and `predictability` take one entry per gamma (a list of onsets,
a set of runs) with the gammas in any order, and a run's onset k0 as a
number or None / NaN / inf for a run that never grew. `by_gamma` checks the
pairing and sorts; `onset_values` turns onsets into one array. NumPy only.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

__all__ = ["by_gamma", "onset_values"]


def by_gamma(gammas: ArrayLike, per_gamma: Sequence[Any], what: str, *, min_gammas: int = 0,
             distinct: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """(the gammas sorted, the order that sorts them) for `per_gamma`, one
    `what` ("list of onsets", "set of runs") per gamma.

    ValueError when the lengths differ, when there are fewer than
    `min_gammas` gammas (a change point needs 4), or, with `distinct`, when a
    gamma repeats. The sort is stable.
    """
    g = np.asarray(gammas, dtype=np.float64).ravel()
    if g.size != len(per_gamma):
        raise ValueError(f"one {what} per gamma is needed")
    if g.size < min_gammas:
        raise ValueError(f"a change point needs at least {min_gammas} gammas")
    order = np.argsort(g, kind="stable")
    g = g[order]
    if distinct and np.any(np.diff(g) <= 0):
        raise ValueError("gammas must be distinct")
    return g, order


def onset_values(k0: Sequence[float | None]) -> np.ndarray:
    """Each run's onset as float64, NaN for a run that never grew (None, NaN or inf)."""
    return np.array([math.nan if (v is None or not np.isfinite(v)) else float(v) for v in k0],
                    dtype=np.float64)
