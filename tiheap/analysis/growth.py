"""The growth stage of V(k): onset k0, growth exponent z, end of fast growth k1.

Definition (quote this)
-----------------------
Question 3 of docs/model.md looks for an early stage where V barely changes,
a growing stage and a saturated stage; its last paragraph adds that the
growth stage is the *fast* rise after the onset, and that the slow merging of
several metastable heaps before saturation belongs to a crossover, not to the
growth. So z must not depend on how far past the growth stage a run goes.
The three-piece fit of `tiheap.analysis.stages` has one power-law piece and
averages the fast rise with the slow merging whenever K covers both. This
module's fit has a piece for each:

With x = ln k and y = ln V over the shakes k >= 1, the model is a continuous
piecewise-linear function of x whose first piece is flat (the early stage),
whose second piece is the growth, V ~ k^z, and which may go on with

    a crossover piece of smaller slope z_x < z (slow merging), and/or
    a flat saturated piece,

that is four candidate models, named by what follows the flat early stage:

    growth                           breaks x0            p = 3
    growth+saturation                breaks x0 < xs       p = 4
    growth+crossover                 breaks x0 < x1       p = 5
    growth+crossover+saturation      breaks x0 < x1 < xs  p = 6

(p counts the early level c, the slopes and the breaks). k0 = exp(x0) is the
onset; k1, the end of the fast growth, is exp(x1) for the crossover models,
exp(xs) for growth+saturation and None for `growth` (the growth goes on to
K: its end is not seen, `growth_resolved` is False); ks = exp(xs) or None.

Fitting. Points are weighted by `weights`: "k" gives every shake the same
weight (the convention of `stages`), "logk" weights each shake by its share
of the ln k axis (trapezoid rule), so that the fit treats every decade of k
alike and 270 late shakes do not outweigh the 20 in which the growth
happens; the default is chosen in docs/analysis.md from the validation
there. Given the breaks, (c, slopes) follow by weighted least squares. The
breaks minimise the weighted RSS: an exhaustive search over `n_grid`
candidate positions evenly spaced in ln k between the first and last shake
(snapped to data points), then three local zoom passes with continuous
breaks. Each sloped piece must hold at least `min_points` (3) shakes, a
saturated piece at least `min_plateau` (3), and in the crossover models the
growth piece must be the steeper (z > z_x), else that candidate is invalid.

Choice of model. For each fitted model,
BIC = n_eff ln(RSS_w / W) + p ln n_eff, with W the sum of the weights,
RSS_w the weighted residual sum of squares and n_eff = W^2 / sum w^2 the
effective number of points (n_eff = n for equal weights). Among the models
whose BIC is within `bic_margin` (6, "strong evidence" on the Kass-Raftery
scale) of the lowest, the one with the fewest parameters is chosen: a piece
is added only when the data ask for it clearly.

A series *grew* when the chosen fit rises by at least `min_rise` (ln 1.5)
between the early level and its last value; otherwise the reported fit is
flat and k0 = z = k1 = ks = None, as in `stages`.

Ensembles. `growth_ensemble` reports each quantity two ways:
per run (median, interquartile range and a bootstrap 68% interval of the
median over runs, with runs where it is undefined left out) and the fit of
the ensemble mean of ln V with a bootstrap over runs; see
`tiheap.analysis.ensemble`.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from .ensemble import EnsembleFit, ensemble
from .stages import DEFAULT_MIN_RISE, _prepare  # the same input checks as fit_stages

__all__ = ["GROWTH_QUANTITIES", "MODELS", "GrowthFit", "fit_growth", "growth_ensemble"]

#: What `growth_ensemble` estimates.
GROWTH_QUANTITIES = ("k0", "log10_k0", "z", "k1", "ks")

#: name -> (number of breaks, ends in a saturated piece)
MODELS: dict[str, tuple[int, bool]] = {
    "growth": (1, False),
    "growth+saturation": (2, True),
    "growth+crossover": (2, False),
    "growth+crossover+saturation": (3, True),
}

_RSS_FLOOR = 1e-20  # weighted mean square residual: a noise-free fit's BIC stays finite
_ZOOM_N = 9  # candidates per break per zoom pass
_ZOOM_PASSES = 3
_BLOCK = 4096  # candidate break sets solved at once


@dataclass(frozen=True)
class GrowthFit:
    """Result of `fit_growth` (definitions in the module docstring).

    k0: onset; z: growth exponent; k1: end of the fast growth (None when the
    growth lasts to the last shake); z_cross: slope of the crossover piece
    (None without one); ks: saturation shake (None if not saturated).
    logV0: the early level; logVs: ln V of the last piece's end (saturated
    level, or the fit at the last shake). model: the chosen model's name.
    """

    k0: float | None
    z: float | None
    k1: float | None
    z_cross: float | None
    ks: float | None
    logV0: float
    logVs: float
    rss: float
    n_points: int
    model: str
    grew: bool
    breaks: tuple[float, ...] = ()
    slopes: tuple[float, ...] = ()

    @property
    def rise(self) -> float:
        return self.logVs - self.logV0

    @property
    def growth_resolved(self) -> bool:
        """The fast growth ended within the series (k1 is known)."""
        return self.k1 is not None

    @property
    def saturated(self) -> bool:
        return self.ks is not None

    def predict(self, k: ArrayLike) -> np.ndarray:
        """The fitted V at shakes k."""
        ka = np.asarray(k, dtype=np.float64)
        x = np.log(np.maximum(ka, 1e-300))
        if not self.grew:
            return np.full(ka.shape, math.exp(self.logV0))
        f = np.full(x.shape, self.logV0)
        t = list(self.breaks) + [math.inf]
        for j, s in enumerate(self.slopes):
            f += s * (np.clip(x, t[j], t[j + 1]) - t[j])
        return np.exp(f)


def log_weights(x: np.ndarray) -> np.ndarray:
    """Trapezoid weights of sorted points x on their own axis (each point's share)."""
    if x.size == 1:
        return np.ones(1)
    d = np.diff(x)
    w = np.empty_like(x)
    w[0], w[-1] = d[0] / 2, d[-1] / 2
    w[1:-1] = (d[:-1] + d[1:]) / 2
    return w


def _basis(x: np.ndarray, t: np.ndarray, saturated: bool) -> np.ndarray:
    """Design matrices (m, n, p) for break sets t (m, nb): [1, piece_0, piece_1, ...]."""
    m, nb = t.shape
    ns = nb - 1 if saturated else nb
    cols = [np.ones((m, x.size))]
    for j in range(ns):
        hi = t[:, j + 1 : j + 2] if j + 1 < nb else np.full((m, 1), np.inf)
        cols.append(np.clip(x[None, :], t[:, j : j + 1], hi) - t[:, j : j + 1])
    return np.stack(cols, axis=2)


def _solve(x, y, w, t, saturated, crossover, min_points, min_plateau):
    """(rss, coef) for break sets t; rss = inf where invalid."""
    m, nb = t.shape
    ok = np.all(np.diff(t, axis=1) > 0, axis=1) if nb > 1 else np.ones(m, bool)
    ns = nb - 1 if saturated else nb
    for j in range(ns):
        lo = t[:, j]
        hi = t[:, j + 1] if j + 1 < nb else np.full(m, np.inf)
        cnt = np.searchsorted(x, hi, side="right") - np.searchsorted(x, lo, side="left")
        ok &= cnt >= min_points
    if saturated:
        ok &= x.size - np.searchsorted(x, t[:, -1], side="left") >= min_plateau
    rss = np.full(m, np.inf)
    coef = np.zeros((m, ns + 1))
    idx = np.flatnonzero(ok)
    if idx.size == 0:
        return rss, coef
    B = _basis(x, t[idx], saturated)
    Bw = B * w[None, :, None]
    A = np.matmul(Bw.transpose(0, 2, 1), B)
    b = Bw.transpose(0, 2, 1) @ y
    # Drop (near-)singular systems rather than let lstsq pick an arbitrary answer.
    det_ok = np.abs(np.linalg.det(A)) > 1e-14 * np.prod(np.einsum("mpp->mp", A), axis=1)
    A[~det_ok] = np.eye(ns + 1)
    beta = np.linalg.solve(A, b[..., None])[..., 0]
    # At the least-squares solution, RSS = y'Wy - beta.b (no residuals needed).
    rr = float(y @ (w * y)) - np.einsum("mp,mp->m", beta, b)
    rr = np.maximum(rr, 0.0)
    valid = det_ok
    if crossover:
        valid &= beta[:, 1] > beta[:, 2]
    rr[~valid] = np.inf
    rss[idx], coef[idx] = rr, beta
    return rss, coef


def _fit_model(x, y, w, name, n_grid, min_points, min_plateau):
    nb, saturated = MODELS[name]
    crossover = "crossover" in name
    n = x.size
    cand_idx = np.unique(np.searchsorted(x, np.linspace(x[0], x[-1], n_grid), side="left"))
    cand_idx = cand_idx[cand_idx < n]
    cand = x[cand_idx]
    combos = np.array(list(itertools.combinations(range(cand.size), nb)), dtype=np.int64)
    if combos.size == 0:
        return None
    best = (math.inf, None)
    for s in range(0, len(combos), _BLOCK):
        t = cand[combos[s : s + _BLOCK]]
        rss, _ = _solve(x, y, w, t, saturated, crossover, min_points, min_plateau)
        i = int(np.argmin(rss))
        if rss[i] < best[0]:
            best = (float(rss[i]), t[i].copy())
    if best[1] is None:
        return None
    t_best, r_best = best[1], best[0]
    step = (x[-1] - x[0]) / max(n_grid - 1, 1)
    for _ in range(_ZOOM_PASSES):
        axes = [np.clip(np.linspace(tb - step, tb + step, _ZOOM_N), x[0], x[-1])
                for tb in t_best]
        t = np.array(list(itertools.product(*axes)))
        t = np.vstack([t, t_best[None, :]])
        rss, _ = _solve(x, y, w, t, saturated, crossover, min_points, min_plateau)
        i = int(np.argmin(rss))
        if rss[i] <= r_best:
            t_best, r_best = t[i].copy(), float(rss[i])
        step *= 2.0 / (_ZOOM_N - 1) * 1.5
    rss, coef = _solve(x, y, w, t_best[None, :], saturated, crossover, min_points, min_plateau)
    return t_best, coef[0], float(rss[0])


def fit_growth(
    k: ArrayLike,
    V: ArrayLike,
    *,
    weights: str = "logk",
    min_rise: float = DEFAULT_MIN_RISE,
    min_points: int = 3,
    min_plateau: int = 3,
    bic_margin: float = 6.0,
    n_grid: int = 40,
    models: tuple[str, ...] = tuple(MODELS),
) -> GrowthFit:
    """Fit the flat / growth / crossover / saturated stages of one series V(k).

    The definition is in the module docstring. Raises ValueError for fewer
    than min_points + 1 shakes with k >= 1, or an unknown weights/model name.
    """
    if weights not in ("k", "logk"):
        raise ValueError(f"weights must be 'k' or 'logk', got {weights!r}")
    unknown = [m for m in models if m not in MODELS]
    if unknown or not models:
        raise ValueError(f"unknown model(s) {unknown}; choose from {list(MODELS)}")
    if min_points < 2 or min_plateau < 1:
        raise ValueError("min_points must be >= 2 and min_plateau >= 1")
    x, y = _prepare(k, V, min_points)
    n = int(x.size)
    w = log_weights(x) if weights == "logk" else np.ones(n)
    w = w * (n / w.sum())  # scale-free: BIC uses ratios only
    W = float(w.sum())
    n_eff = W * W / float(w @ w)

    fits = []
    for name in models:
        res = _fit_model(x, y, w, name, n_grid, min_points, min_plateau)
        if res is None:
            continue
        t, coef, rss = res
        nb, _ = MODELS[name]
        p = 1 + (coef.size - 1) + nb
        bic = n_eff * math.log(max(rss / W, _RSS_FLOOR)) + p * math.log(n_eff)
        fits.append((bic, p, name, t, coef, rss))
    if not fits:
        raise ValueError("no model fits these points (too few shakes per piece)")
    bic_min = min(f[0] for f in fits)
    bic, p, name, t, coef, rss = min((f for f in fits if f[0] <= bic_min + bic_margin),
                                     key=lambda f: (f[1], f[0]))
    nb, saturated = MODELS[name]
    c = float(coef[0])
    slopes = tuple(float(s) for s in coef[1:])
    tt = list(t) + [math.inf]
    x_end = min(tt[len(slopes)], x[-1])
    logVs = c + sum(s * (min(x_end, tt[j + 1]) - tt[j]) for j, s in enumerate(slopes))
    if logVs - c >= min_rise and slopes[0] > 0:
        crossover = "crossover" in name
        return GrowthFit(
            k0=math.exp(t[0]),
            z=slopes[0],
            k1=math.exp(t[1]) if nb >= 2 else None,
            z_cross=slopes[1] if crossover else None,
            ks=math.exp(t[-1]) if saturated else None,
            logV0=c, logVs=float(logVs), rss=rss, n_points=n, model=name, grew=True,
            breaks=tuple(float(v) for v in t), slopes=slopes,
        )
    cm = float(np.average(y, weights=w))
    r = y - cm
    return GrowthFit(k0=None, z=None, k1=None, z_cross=None, ks=None, logV0=cm, logVs=cm,
                     rss=float(w @ (r * r)), n_points=n, model="flat", grew=False)


def growth_ensemble(k: ArrayLike, V_runs: ArrayLike, *, n_boot: int = 200,
                    n_boot_mean: int = 50, seed: int = 0, **options) -> EnsembleFit:
    """`fit_growth` of every run and of the ensemble mean of ln V, with bootstraps.

    Estimates k0, log10_k0, z, k1 and ks (`tiheap.analysis.ensemble`): per-run
    medians with `n_boot` resamples (cheap) and the fit of the mean with
    `n_boot_mean` refits (each ~0.3 s at K = 300). `options` go to fit_growth.
    """
    return ensemble(k, V_runs, fit_growth, GROWTH_QUANTITIES, n_boot=n_boot,
                    n_boot_mean=n_boot_mean, seed=seed, **options)
