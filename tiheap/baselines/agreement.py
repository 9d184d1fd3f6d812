"""Statistical agreement of the baselines with tiheap.

The baselines draw other random numbers and integrate in float64 (with an
adaptive avalanche step by default), so single runs diverge after a shake or
two; what must agree is the ensemble: the mean of ln V(k) over independent
initial layers, within its standard error. Two ensembles (tiheap's and a
baseline's seeds are independent runs) agree at k when
z = (mean_b - mean_t) / sqrt(se_b^2 + se_t^2) is of order one.

Measured after issue #18's rewrite of the Numba script, every implementation
at dt = 0.04 (L = 32, gamma = 10; tiheap seeds 0-63, Numba 64 seeds each,
NumPy 16; mean ln V, z against tiheap):

    k   tiheap            Numba adaptive (z)      Numba limited (z)       NumPy (z)
    1   0.3826 +- 0.0031  0.3973 +- 0.0025 (3.7)  0.3823 +- 0.0031 (-0.1) 0.4077 +- 0.0092 (2.6)
    2   0.4186 +- 0.0038  0.4294 +- 0.0034 (2.1)  0.4094 +- 0.0035 (-1.8) 0.4381 +- 0.0088 (2.0)
    5   0.6140 +- 0.0130  0.5709 +- 0.0125 (-2.4) 0.5569 +- 0.0112 (-3.3) 0.5636 +- 0.0323 (-1.5)
   10   1.5173 +- 0.0349  1.3282 +- 0.0394 (-3.6) 1.2846 +- 0.0420 (-4.3) 1.3023 +- 0.0887 (-2.3)
   20   2.6723 +- 0.0334  2.5916 +- 0.0341 (-1.7) 2.5570 +- 0.0423 (-2.1) 2.6296 +- 0.0620 (-0.6)

The two baselines agree with each other (NumPy against Numba: |z| <= 1.1 at
every k). The first shakes show the known avalanche difference (the default
"adaptive" sweep relaxes to slightly larger heaplets than tiheap's limited
one; with avalanche="limited" k = 1, 2 agree). In the growth stage (k = 5-15)
both baselines sit below tiheap: the onset comes later in them. That is not
new with the rewrite: with 256 seeds each at dt = 0.04, the previous Numba
script (Mersenne Twister hops and cos/sin directions, the classical RK4
tableau, two-pass sweeps) and the new one agree at every k (k = 10:
1.3418 +- 0.0186 and 1.3430 +- 0.0191; k = 5: 0.5875 / 0.5816 +- 0.006;
k = 20: 2.6262 / 2.6266 +- 0.016). The previous script gave 1.385 +- 0.044
at k = 10 on seeds 1000-1063 at dt = 0.04 and at 0.01 alike, and tiheap gives
the same at both steps (seeds 100-163: 1.458 / 1.454 +- 0.04 at k = 10; seeds
0-63: 1.517). So the gap (about 0.1-0.15 in ln V(10) at L = 32, 2-4 standard
errors with 64 seeds) is between tiheap and both baselines, whatever their
step; where it comes from (float32 flights, the mass quanta, tiheap's hop
stream) is open.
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
