"""What the two baselines share: the model's parameters, the observable and
the timing method. Nothing here imports Taichi or Numba."""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, fields
from typing import Any

import numpy as np


@dataclass(frozen=True)
class Model:
    """Model parameters (docs/model.md's defaults) and the baselines' numerics.

    `dt` is the RK4 step: tiheap's default, 0.04 (chosen by an ensemble
    convergence study, docs/model.md; 0.02 and 0.01 give the same ensembles),
    so that a timing against tiheap compares the same numerics. Until issue
    #18 the baselines defaulted to 0.01, the step of the physicists' scripts,
    which made every ratio against them partly a ratio of step counts.

    `avalanche` chooses the relaxation scheme (both explicit, in flux form):

    * "adaptive" (default): explicit Euler of dn/dtau = -div J with the
      step of `avalanche_dtau` (from the steepest face, scaled by
      eta * avalanche_dt): tiheap's step rule since issue #26.
    * "limited": the scheme tiheap used before issue #26, a fixed
      eta dtau = eta * avalanche_dt and the per-face fraction
      c = min(eta dtau (beta s^2 - 1), 0.25 (1 - tan(theta_c) / s)). Steep
      faces move less than the continuum flux says, which changes where
      relaxation stops: ln V after one shake (L = 32, gamma = 10) was
      0.0134 lower than the continuum limit (docs/model.md).
    """

    xi: float = 5.959
    nu: float = 1.0
    eta: float = 1.0
    theta_c: float = math.pi / 6.0
    cutoff: float = 0.01
    n0sq: float = 1.0 / 3.0
    n1sq: float = 2.0 / 3.0
    dt: float = 0.04  # tiheap's Params.dt
    avalanche: str = "adaptive"  # or "limited" (tiheap's scheme)
    avalanche_dt: float = 0.05  # tiheap's; scale of dtau ("adaptive"), fixed dtau ("limited")
    max_sweeps: int = 1_000_000
    max_flight_time: float = 1.0e4

    def __post_init__(self) -> None:
        if not (self.dt > 0 and self.nu >= 0 and self.nu * self.dt <= 0.3):
            raise ValueError(f"need dt > 0, nu >= 0 and nu*dt <= 0.3 (RK4 stability), "
                             f"got dt={self.dt}, nu={self.nu}")
        if self.dt > 0.2 / math.sqrt(self.xi):
            raise ValueError("dt must resolve the shortest flight that moves mass: "
                             f"dt <= 0.2/sqrt(xi) = {0.2 / math.sqrt(self.xi):.3g}")
        if not 0 < self.avalanche_dt * self.eta <= 0.125:
            raise ValueError("eta * avalanche_dt must be in (0, 1/8] (avalanche stability)")
        if self.avalanche not in ("adaptive", "limited"):
            raise ValueError(f"avalanche must be 'adaptive' or 'limited', got {self.avalanche!r}")

    @classmethod
    def of(cls, params: dict) -> Model:
        known = {f.name for f in fields(cls)}
        unknown = set(params) - known
        if unknown:
            raise TypeError(f"unknown model parameter(s) {sorted(unknown)}; known: {sorted(known)}")
        return cls(**params)

    @property
    def beta(self) -> float:
        return 1.0 / math.tan(self.theta_c) ** 2

    @property
    def sc(self) -> float:
        """Critical slope tan(theta_c)."""
        return math.tan(self.theta_c)

    @property
    def sc2(self) -> float:
        """Squared critical slope tan^2(theta_c): flux only on steeper faces."""
        return math.tan(self.theta_c) ** 2

    @property
    def stop2(self) -> float:
        """Squared stop slope (tan(theta_c) (1 + cutoff))^2."""
        return (math.tan(self.theta_c) * (1.0 + self.cutoff)) ** 2

    def gamma_0(self, nbar: float) -> float:
        """Mean-field depinning threshold of a uniform layer."""
        return math.sqrt(1.0 / self.xi) * (nbar * nbar + self.n1sq) / self.n0sq


def avalanche_dtau(s2max: float, m: Model) -> float:
    """eta * dtau of the next avalanche sweep: for "adaptive", from the steepest face.

    The flux J = -eta (beta s^2 - 1) grad n has, along the face normal, the
    tangent diffusivity D = dJ/d|grad n| = eta (3 beta s^2 - 1); an explicit
    5-point sweep is stable for dtau <= 1 / (4 D). The step is tiheap's
    (kernels/avalanche.py): eta dtau = 2 a / max(3 beta s2max - 1, 2) with
    a = eta * `avalanche_dt`, which is that bound at a = 1/8 and 0.4 of it at
    the default 0.05, and about a near repose; halving avalanche_dt halves
    every step. (tiheap takes s2max of the previous sweep's input; here it is
    this sweep's.) Every face then moves a fraction c < 1/12 of its density
    difference, so a cell gives away at most a third of what it holds (n >= 0
    with no separate outflow limiter).
    """
    if m.avalanche == "limited":
        return m.eta * m.avalanche_dt
    return 2.0 * m.eta * m.avalanche_dt / max(3.0 * m.beta * s2max - 1.0, 2.0)


def initial_layer(rng_random: Callable[[tuple[int, int]], np.ndarray], L: int, nbar: float,
                  delta: float) -> np.ndarray:
    """n uniform in [nbar (1 - delta), nbar (1 + delta)], float64."""
    return nbar * (1.0 + delta * (2.0 * rng_random((L, L)) - 1.0))


def volume(n: np.ndarray) -> float:
    """Heaplet volume V = l^3 with l = sum n^2 / sum n."""
    return float((n * n).sum() / n.sum()) ** 3


def check_args(L: int, gamma: float, shakes: int, nbar: float, delta: float) -> None:
    if L < 3:
        raise ValueError(f"L must be >= 3, got {L}")
    if shakes < 0:
        raise ValueError(f"shakes must be >= 0, got {shakes}")
    if gamma <= 0 or nbar <= 0 or not 0 <= delta < 1:
        raise ValueError("need gamma > 0, nbar > 0 and 0 <= delta < 1")


def seconds_per_shake(run: Callable[..., np.ndarray], L: int, gamma: float, first: int,
                      last: int, seed: int = 0, threads: int | None = None,
                      repeats: int = 1, **model_params: Any) -> float:
    """Seconds per shake over shakes first+1..last of one run.

    Early shakes (a nearly flat layer, long flights) and late ones (heaps)
    cost differently, so this times a run to `last` and a run to `first` from
    the same seed (the same trajectory) and divides the difference by
    `last - first`. A tiny run first compiles / warms everything up. With
    `repeats` > 1 each of the two runs is timed that many times and the
    fastest counts (what the machine can do; noise only ever adds time).
    """
    if not 0 <= first < last:
        raise ValueError(f"need 0 <= first < last, got first={first}, last={last}")
    if repeats < 1:
        raise ValueError(f"need repeats >= 1, got {repeats}")
    run(8, gamma, 1, seed=seed, threads=threads, **model_params)  # compile, warm caches

    def timed(k: int) -> float:
        best = math.inf
        for _ in range(repeats):
            t = time.perf_counter()
            run(L, gamma, k, seed=seed, threads=threads, **model_params)
            best = min(best, time.perf_counter() - t)
        return best

    t_first = timed(first)
    return (timed(last) - t_first) / (last - first)
