"""Statistical agreement of the baselines with tiheap.

The baselines draw other random numbers and integrate in float64 with
another dt and avalanche step, so single runs diverge after a shake or two;
what must agree is the ensemble: the mean of ln V(k) over independent
initial layers, within its standard error. Two ensembles (tiheap's and a
baseline's seeds are independent runs) agree at k when
z = (mean_b - mean_t) / sqrt(se_b^2 + se_t^2) is of order one.

Measured (L = 32, gamma = 10, 64 seeds each, Numba baseline; mean ln V):

    k   tiheap           adaptive (z)          limited (z)
    1   0.3827 +- 0.0031  0.3985 +- 0.0026 (3.9)  0.3849 +- 0.0028 (0.5)
    2   0.4186 +- 0.0037  0.4325 +- 0.0042 (2.5)  0.4143 +- 0.0041 (-0.8)
    5   0.6211 +- 0.0126  0.5968 +- 0.0142 (-1.3) 0.6146 +- 0.0165 (-0.3)
   10   1.5019 +- 0.0389  1.3845 +- 0.0427 (-2.0) 1.4184 +- 0.0435 (-1.4)
   20   2.6229 +- 0.0389  2.6386 +- 0.0337 (0.3)  2.5810 +- 0.0365 (-0.8)

The default ("adaptive") avalanche follows the continuum flow and relaxes
to slightly larger heaplets in the first shakes than tiheap's limited
sweep; with avalanche="limited" (tiheap's discretisation) the baselines
agree with tiheap at every k. The NumPy baseline gives the same numbers
within the statistics (16 seeds).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np

IMPLS = ("tiheap", "numpy", "numba")


def ln_volumes(impl: str, L: int, gamma: float, shakes: int, seeds: Iterable[int],
               threads: int | None = None, **baseline_params: Any) -> np.ndarray:
    """ln V(k), k = 0..shakes, one row per seed, of one implementation
    ("tiheap", "numpy" or "numba"), with every other parameter at its default
    (`baseline_params`, e.g. avalanche="limited", go to the baselines only)."""
    seeds = list(seeds)
    rows = []
    if impl == "tiheap":
        from .. import backend
        from ..params import Params
        from ..simulation import Simulation

        if backend.current() is None:
            backend.init("cpu", threads)
        for s in seeds:
            with Simulation(Params(L=L, gamma=gamma, seed=s, shakes=shakes)) as sim:
                rows.append([r.V for r in sim.run()])
    elif impl in ("numpy", "numba"):
        if impl == "numpy":
            from . import numpy_script as mod
        else:
            from . import numba_script as mod
        rows = [mod.run(L, gamma, shakes, seed=s, threads=threads, **baseline_params)
                for s in seeds]
    else:
        raise ValueError(f"unknown implementation {impl!r}; choose from {IMPLS}")
    return np.log(np.asarray(rows, dtype=np.float64).reshape(len(seeds), shakes + 1))


def summarize(samples: dict[str, np.ndarray],
              ks: Sequence[int]) -> dict[str, dict[int, tuple[float, float]]]:
    """{impl: {k: (mean ln V(k), standard error)}} from `ln_volumes` arrays."""
    out: dict[str, dict[int, tuple[float, float]]] = {}
    for impl, a in samples.items():
        nseed = a.shape[0]
        out[impl] = {}
        for k in ks:
            x = a[:, k]
            se = float(x.std(ddof=1) / math.sqrt(nseed)) if nseed > 1 else math.nan
            out[impl][k] = (float(x.mean()), se)
    return out


def agreement(L: int = 32, gamma: float = 10.0, shakes: int = 20,
              seeds: Iterable[int] = range(8), ks: Sequence[int] | None = None,
              impls: Sequence[str] = IMPLS, threads: int | None = None,
              **baseline_params: Any) -> dict[str, dict[int, tuple[float, float]]]:
    """Mean ln V(k) +- standard error over `seeds` for each implementation.

    `ks` defaults to 0, 5, 10, ... up to `shakes`. Feed the result to
    `format_agreement` for a table with z-scores against tiheap.
    `baseline_params` go to the baselines (e.g. avalanche="limited", tiheap's
    avalanche scheme); tiheap runs with its defaults.
    """
    seeds = list(seeds)
    if ks is None:
        ks = sorted(set(range(0, shakes + 1, 5)) | {shakes})
    samples = {impl: ln_volumes(impl, L, gamma, shakes, seeds, threads, **baseline_params)
               for impl in impls}
    return summarize(samples, ks)


def z_score(a: tuple[float, float], b: tuple[float, float]) -> float:
    """(mean_a - mean_b) / sqrt(se_a^2 + se_b^2) of two independent ensembles."""
    se = math.hypot(a[1], b[1])
    return (a[0] - b[0]) / se if se > 0 else math.nan


def format_agreement(result: dict[str, dict[int, tuple[float, float]]]) -> str:
    """A table: k, mean ln V +- se per implementation, z of each baseline vs tiheap."""
    impls = list(result)
    ks = sorted(next(iter(result.values())))
    ref = "tiheap" if "tiheap" in result else None
    head = f"{'k':>4}" + "".join(f"  {impl:>17}" for impl in impls)
    others = [i for i in impls if i != ref] if ref else []
    head += "".join(f"  {'z(' + i + ')':>10}" for i in others)
    lines = [head]
    for k in ks:
        line = f"{k:>4}" + "".join(f"  {result[i][k][0]:8.4f} +- {result[i][k][1]:.4f}"
                                  for i in impls)
        line += "".join(f"  {z_score(result[i][k], result[ref][k]):10.2f}" for i in others)
        lines.append(line)
    return "\n".join(lines)
