"""z and k0 three ways (per-run median, fit of mean ln V, fit of mean V), run labels,
and the systematic spread over the choices the definition leaves open.

Definitions (quote these)
-------------------------
Run labels (`label_runs`). Each run's growth-stage fit (`fit_growth`) is
labelled "resolved" (it grew and the fast growth ended within K: k1 is
known), "unresolved" (it grew, but the growth piece lasts to the last shake,
so the fit has not seen the end of the fast growth and its z may be the slow
merging's), or "no_growth" (the fit rises by less than ln 1.5). z(gamma) is
reported over the resolved runs (`z_resolved`) beside the median over all
runs that grew, with the counts and the indices of each label.

Three averages (`z_by_average`), each of the growth-stage fit:
- `median`: the median over runs of each run's own z (k0, ...), error = half
  the 68% bootstrap interval of the median (runs resampled);
- `mean_lnV`: the fit of the mean of ln V over runs (geometric-mean curve);
- `mean_V`: the fit of the arithmetic mean of V over runs, the curve
  question 3 reads z from ("V(k) ... averaged over 10 runs").
The two mean-curve fits get a bootstrap standard error from refitting the
mean of `n_boot` resamples of the runs (the same resamples for both).
When onsets scatter, a mean curve's corner is rounded and its slope is not
that of any run.

Systematics (`growth_systematics`). The definition leaves open: the
weights of the fit ("logk", the default, or "k"), where the fit is cut (K:
the fit over k <= f K for f in `K_fracs`, default 0.5, 0.75, 1) and the
lattice size L (runs at other L, if given, fitted with the default choices).
For each choice the estimator (`estimator`: "median", "mean_lnV" or
"mean_V") of z and log10 k0 is computed. The systematic error of each
open choice is half the range of the values over that choice with the
others at the default; `sys` adds them in quadrature, `total` adds `sys` and
the statistical error of the default in quadrature.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from .ensemble import _HI, _LO, _pct
from .growth import GrowthFit, fit_growth

__all__ = [
    "AVERAGING_DEFINITION",
    "Averaged",
    "RunLabels",
    "Systematics",
    "ZByAverage",
    "growth_systematics",
    "label_runs",
    "z_by_average",
]

AVERAGING_DEFINITION = (__doc__ or "").split("-------------------------\n", 1)[-1]

ESTIMATORS = ("median", "mean_lnV", "mean_V")


@dataclass(frozen=True)
class RunLabels:
    """Which runs' fits found a resolved fast growth (module docstring); indices
    are positions in the runs given."""

    resolved: tuple[int, ...]
    unresolved: tuple[int, ...]
    no_growth: tuple[int, ...]

    @property
    def counts(self) -> dict[str, int]:
        return {"resolved": len(self.resolved), "unresolved": len(self.unresolved),
                "no_growth": len(self.no_growth)}

    @property
    def unlabelled_ok(self) -> bool:
        """Every run has a resolved fast growth."""
        return not self.unresolved and not self.no_growth

    def summary(self) -> str:
        """'10 resolved', or e.g. '7 resolved; no end of fast growth: runs 2, 5; ...'."""
        parts = [f"{len(self.resolved)} resolved"]
        if self.unresolved:
            parts.append("no end of fast growth: runs " + ", ".join(map(str, self.unresolved)))
        if self.no_growth:
            parts.append("never grew: runs " + ", ".join(map(str, self.no_growth)))
        return "; ".join(parts)


def label_runs(fits: Sequence[Any]) -> RunLabels:
    """Label GrowthFits "resolved", "unresolved" or "no_growth" (module docstring)."""
    res, unres, none = [], [], []
    for i, f in enumerate(fits):
        if not f.grew:
            none.append(i)
        elif getattr(f, "k1", None) is None:
            unres.append(i)
        else:
            res.append(i)
    return RunLabels(tuple(res), tuple(unres), tuple(none))


@dataclass(frozen=True)
class Averaged:
    """One quantity by the three averages; None where undefined."""

    median: float | None
    median_err: float | None
    n_defined: int
    median_resolved: float | None
    median_resolved_err: float | None
    n_resolved: int
    mean_lnV: float | None
    mean_lnV_se: float | None
    mean_V: float | None
    mean_V_se: float | None

    def get(self, estimator: str) -> tuple[float | None, float | None]:
        """(value, error) of "median", "median_resolved", "mean_lnV" or "mean_V"."""
        if estimator == "median":
            return self.median, self.median_err
        if estimator == "median_resolved":
            return self.median_resolved, self.median_resolved_err
        if estimator == "mean_lnV":
            return self.mean_lnV, self.mean_lnV_se
        if estimator == "mean_V":
            return self.mean_V, self.mean_V_se
        raise ValueError(f"unknown estimator {estimator!r}")


@dataclass(frozen=True)
class ZByAverage:
    """`z_by_average`'s result: z and log10_k0 as `Averaged`, the run labels, the
    fits of each run and of the two mean curves."""

    z: Averaged
    log10_k0: Averaged
    labels: RunLabels
    runs: tuple[GrowthFit, ...]
    fit_mean_lnV: GrowthFit
    fit_mean_V: GrowthFit
    n_runs: int
    n_boot: int


def _q(f: GrowthFit, name: str) -> float | None:
    if not f.grew:
        return None
    if name == "log10_k0":
        return None if f.k0 is None else math.log10(f.k0)
    v = getattr(f, name)
    return None if v is None or not math.isfinite(v) else float(v)


def _median_and_err(vals: np.ndarray, rng, n_boot: int) -> tuple[float | None, float | None]:
    if vals.size == 0:
        return None, None
    med = float(np.median(vals))
    if vals.size < 2 or n_boot < 2:
        return med, None
    meds = np.median(vals[rng.integers(0, vals.size, (n_boot, vals.size))], axis=1)
    lo, hi = _pct(meds, (_LO, _HI))
    return med, 0.5 * (hi - lo)


def _se(vals: list[float | None]) -> float | None:
    v = np.array([x for x in vals if x is not None])
    return float(v.std(ddof=1)) if v.size >= 2 else None


def z_by_average(k: ArrayLike, V_runs: ArrayLike, *, n_boot: int = 50,
                 n_boot_median: int = 200, seed: int = 0,
                 runs: Sequence[GrowthFit] | None = None, boot_mean_lnV: bool = True,
                 **options: Any) -> ZByAverage:
    """Per-run medians and the fits of the mean ln V and of the mean V (module docstring).

    k: shakes (n_k,); V_runs: (n_runs, n_k), > 0 at k >= 1; runs: the runs'
    fits if already made. n_boot resamples for the mean-curve fits (each a refit,
    ~0.03 s at K = 100), n_boot_median for the medians (no refits); options go
    to `fit_growth`.
    """
    ka = np.asarray(k, dtype=np.float64).ravel()
    vr = np.atleast_2d(np.asarray(V_runs, dtype=np.float64))
    if vr.shape[1] != ka.size:
        raise ValueError(f"V_runs must have shape (n_runs, {ka.size}), got {vr.shape}")
    use = ka >= 1.0
    kf, vf = ka[use], vr[:, use]
    if not (np.all(np.isfinite(vf)) and np.all(vf > 0)):
        raise ValueError("V must be finite and > 0 at every fitted shake (k >= 1)")
    n = vf.shape[0]
    fits = tuple(runs) if runs is not None else tuple(fit_growth(kf, v, **options) for v in vf)
    if len(fits) != n:
        raise ValueError("one fit per run is needed")
    logv = np.log(vf)
    f_ln = fit_growth(kf, np.exp(logv.mean(axis=0)), **options)
    f_v = fit_growth(kf, vf.mean(axis=0), **options)
    rng = np.random.default_rng(seed)
    picks = [rng.integers(0, n, n) for _ in range(n_boot)] if n >= 2 else []
    b_ln = ([fit_growth(kf, np.exp(logv[p].mean(axis=0)), **options) for p in picks]
            if boot_mean_lnV else [])
    b_v = [fit_growth(kf, vf[p].mean(axis=0), **options) for p in picks]
    labels = label_runs(fits)
    rng_m = np.random.default_rng([seed, 1])
    out = {}
    for name in ("z", "log10_k0"):
        per = np.array([np.nan if (v := _q(f, name)) is None else v for f in fits])
        ok = np.isfinite(per)
        med, err = _median_and_err(per[ok], rng_m, n_boot_median)
        res = np.array([per[i] for i in labels.resolved])
        med_r, err_r = _median_and_err(res, rng_m, n_boot_median)
        out[name] = Averaged(
            median=med, median_err=err, n_defined=int(ok.sum()),
            median_resolved=med_r, median_resolved_err=err_r, n_resolved=int(res.size),
            mean_lnV=_q(f_ln, name), mean_lnV_se=_se([_q(b, name) for b in b_ln]),
            mean_V=_q(f_v, name), mean_V_se=_se([_q(b, name) for b in b_v]))
    return ZByAverage(z=out["z"], log10_k0=out["log10_k0"], labels=labels, runs=fits,
                      fit_mean_lnV=f_ln, fit_mean_V=f_v, n_runs=n, n_boot=n_boot)


@dataclass(frozen=True)
class Systematics:
    """`growth_systematics`' result for one quantity set (module docstring).

    values: choice -> {"z": (value, stat_err), "log10_k0": (value, stat_err)},
    a choice being (weights, K_frac, L); default: the default choice;
    z / log10_k0: {"value", "stat", "sys_weights", "sys_K", "sys_L", "sys",
    "total"} (None where undefined).
    """

    estimator: str
    default: tuple[str, float, Any]
    values: dict[tuple[str, float, Any], dict[str, tuple[float | None, float | None]]]
    z: dict[str, float | None] = field(default_factory=dict)
    log10_k0: dict[str, float | None] = field(default_factory=dict)


def _half_range(v: list[float | None]) -> float | None:
    a = [x for x in v if x is not None]
    if len(a) < 2:
        return None
    return 0.5 * (max(a) - min(a))


def growth_systematics(
    k: ArrayLike,
    V_runs: ArrayLike,
    *,
    weights: Sequence[str] = ("logk", "k"),
    K_fracs: Sequence[float] = (0.5, 0.75, 1.0),
    by_L: Mapping[Any, tuple[ArrayLike, ArrayLike]] | None = None,
    L_values: Mapping[Any, Mapping[str, float | None]] | None = None,
    L: Any = None,
    estimator: str = "median",
    n_boot: int = 20,
    seed: int = 0,
    **options: Any,
) -> Systematics:
    """z and log10 k0 over the open choices: weights x K cut (x L), with the statistical
    error of each and the systematic spread (module docstring).

    k, V_runs: the runs at the main size L (a label); by_L: {L': (k', V_runs')}
    at other sizes, fitted with the first weights and K fraction 1 (the default
    choice is (weights[0], 1.0 or the largest K_frac, L)); L_values: {L':
    {"z": z, "log10_k0": v}} already measured at other sizes with the same
    estimator (used like by_L, without a refit; their errors are unknown). estimator:
    "median", "median_resolved", "mean_lnV" or "mean_V" (the mean-curve
    estimators refit n_boot resamples per choice). options go to `fit_growth`.
    """
    if estimator not in ESTIMATORS + ("median_resolved",):
        raise ValueError(f"unknown estimator {estimator!r}")
    ka = np.asarray(k, dtype=np.float64).ravel()
    vr = np.atleast_2d(np.asarray(V_runs, dtype=np.float64))
    K = float(ka.max())
    nb = n_boot if estimator.startswith("mean") else 0
    values: dict[tuple[str, float, Any], dict[str, tuple[float | None, float | None]]] = {}

    def run(kk, VV, w, key):
        r = z_by_average(kk, VV, n_boot=nb, seed=seed, weights=w, **options)
        values[key] = {"z": r.z.get(estimator), "log10_k0": r.log10_k0.get(estimator)}

    for w in weights:
        for fr in K_fracs:
            cut = ka <= fr * K + 1e-9
            run(ka[cut], vr[:, cut], w, (w, float(fr), L))
    default = (weights[0], float(max(K_fracs)), L)
    for L2, (k2, V2) in (by_L or {}).items():
        k2a = np.asarray(k2, dtype=np.float64).ravel()
        run(k2a, np.atleast_2d(np.asarray(V2, dtype=np.float64)), weights[0],
            (weights[0], default[1], L2))

    for L2, vals in (L_values or {}).items():
        values[(weights[0], default[1], L2)] = {q: (vals.get(q), None)
                                                for q in ("z", "log10_k0")}
    others = [key[2] for key in values if key[2] != L]

    def summary(name):
        val, stat = values[default][name]
        sw = _half_range([values[(w, default[1], L)][name][0] for w in weights])
        sk = _half_range([values[(default[0], float(fr), L)][name][0] for fr in K_fracs])
        sl = _half_range([values[(default[0], default[1], L2)][name][0]
                          for L2 in [L, *others]]) if others else None
        parts = [x for x in (sw, sk, sl) if x is not None]
        sys = math.sqrt(sum(x * x for x in parts)) if parts else None
        tot = (math.hypot(stat or 0.0, sys or 0.0) if (stat is not None or sys is not None)
               else None)
        return {"value": val, "stat": stat, "sys_weights": sw, "sys_K": sk, "sys_L": sl,
                "sys": sys, "total": tot}

    return Systematics(estimator=estimator, default=default, values=values,
                       z=summary("z"), log10_k0=summary("log10_k0"))
