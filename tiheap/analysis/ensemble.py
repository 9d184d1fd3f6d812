"""Ensemble estimates of a per-series fit: per-run statistics and the fit of the mean.

Definitions (quote this)
-------------------------
Given V(k) of n_runs runs and a fit (`fit_growth` or `fit_stages`), each
quantity q (k0, log10_k0, z, k1, ks, ...) is reported two ways:

* Per run. Each run is fitted on its own; over the runs where q is defined
  (a run that did not grow has no k0, an unsaturated one no ks): the
  `median`, the interquartile range `iqr` = (25th, 75th percentile), the
  `mean` with its standard error `sem` = std(ddof=1) / sqrt(n), and
  `median_ci68`, the 15.9th and 84.1th percentiles of the median over
  `n_boot` bootstrap resamples of the runs (runs drawn with replacement;
  NumPy `default_rng(seed)`). `n_defined` counts the runs where q is defined.
  "The typical run" is the median.
* Fit of the ensemble mean. The mean over runs of ln V at each k (the
  geometric-mean V) is fitted; `mean_fit` is q of that fit and `mean_fit_se`,
  `mean_fit_ci68` its bootstrap standard error and 68% interval, refitting
  the mean of each of `n_boot_mean` resamples (`mean_fit_defined_frac`: the
  fraction of resamples where q is defined). When k0 scatters from run to
  run the mean curve has a rounded corner and its exponent is that of the
  average, not of a run.

Undefined values are None (JSON null), never NaN.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

__all__ = ["EnsembleFit", "Estimate", "ensemble"]

_LO, _HI = 15.865525393145708, 84.13447460685429  # a 68% interval


def _f(v: Any) -> float | None:
    if v is None:
        return None
    v = float(v)
    return v if math.isfinite(v) else None


@dataclass(frozen=True)
class Estimate:
    """One quantity over an ensemble (module docstring); None where undefined."""

    median: float | None = None
    iqr: tuple[float, float] | None = None
    median_ci68: tuple[float, float] | None = None
    mean: float | None = None
    sem: float | None = None
    n_defined: int = 0
    mean_fit: float | None = None
    mean_fit_se: float | None = None
    mean_fit_ci68: tuple[float, float] | None = None
    mean_fit_defined_frac: float | None = None

    @property
    def median_err(self) -> float | None:
        """Half the width of median_ci68 (a one-sigma error of the median)."""
        if self.median_ci68 is None:
            return None
        return 0.5 * (self.median_ci68[1] - self.median_ci68[0])


@dataclass(frozen=True)
class EnsembleFit:
    """Per-run fits, the fit of the mean, and an `Estimate` per quantity."""

    fit: Any  # the fit of the ensemble-mean ln V
    runs: tuple[Any, ...]
    estimates: dict[str, Estimate]
    frac_grew: float
    frac_grew_se: float
    n_runs: int
    n_boot: int
    seed: int
    quantities: tuple[str, ...] = field(default=())

    def __getitem__(self, name: str) -> Estimate:
        return self.estimates[name]

    def to_dict(self) -> dict[str, Any]:
        """Plain, strict-JSON-able values (the fits as dicts, undefined as None)."""
        return {
            "fit": _fit_dict(self.fit),
            "estimates": {k: asdict(v) for k, v in self.estimates.items()},
            "frac_grew": self.frac_grew, "frac_grew_se": self.frac_grew_se,
            "n_runs": self.n_runs, "n_boot": self.n_boot, "seed": self.seed,
            "runs": [_fit_dict(r) for r in self.runs],
        }


def _fit_dict(f: Any) -> dict[str, Any]:
    d = asdict(f)
    for name in ("k0", "z", "ks", "k1"):
        if name in d:
            d[name] = _f(d[name])
    k0 = d.get("k0")
    d["log10_k0"] = math.log10(k0) if k0 else None
    return d


def quantity(f: Any, name: str) -> float | None:
    """q of one fit: an attribute, or log10_k0; None where undefined."""
    if not f.grew:
        return None
    if name == "log10_k0":
        return None if f.k0 is None else math.log10(f.k0)
    return _f(getattr(f, name, None))


def _pct(v: np.ndarray, q: Sequence[float]) -> tuple[float, ...]:
    return tuple(float(a) for a in np.percentile(v, q))


def ensemble(
    k: ArrayLike,
    V_runs: ArrayLike,
    fitter: Callable[..., Any],
    quantities: Sequence[str],
    *,
    n_boot: int = 200,
    n_boot_mean: int | None = None,
    seed: int = 0,
    **fit_options: Any,
) -> EnsembleFit:
    """Fit every run and the ensemble mean of ln V with `fitter(k, V, **fit_options)`.

    k: shakes (n_k,); V_runs: (n_runs, n_k), finite and > 0 at every k >= 1.
    n_boot resamples for the per-run medians (cheap: no refits), n_boot_mean
    (default n_boot) for the fit of the mean (each one a refit).
    """
    ka = np.asarray(k, dtype=np.float64).ravel()
    vr = np.asarray(V_runs, dtype=np.float64)
    if vr.ndim == 1:
        vr = vr[None, :]
    if vr.ndim != 2 or vr.shape[1] != ka.size:
        raise ValueError(f"V_runs must have shape (n_runs, {ka.size}), got {vr.shape}")
    n_runs = vr.shape[0]
    if n_runs < 1:
        raise ValueError("need at least one run")
    if n_boot < 0 or (n_boot_mean is not None and n_boot_mean < 0):
        raise ValueError("n_boot must be >= 0")
    n_boot_mean = n_boot if n_boot_mean is None else n_boot_mean
    use = ka >= 1.0
    if not (np.all(np.isfinite(vr[:, use])) and np.all(vr[:, use] > 0.0)):
        raise ValueError("V must be finite and > 0 at every fitted shake (k >= 1)")
    kf = ka[use]
    logv = np.log(vr[:, use])

    runs = tuple(fitter(kf, vr[r, use], **fit_options) for r in range(n_runs))
    main = fitter(kf, np.exp(logv.mean(axis=0)), **fit_options)
    rng = np.random.default_rng(seed)
    picks = [rng.integers(0, n_runs, n_runs) for _ in range(n_boot_mean)]
    boots = [fitter(kf, np.exp(logv[p].mean(axis=0)), **fit_options) for p in picks]
    rng_med = np.random.default_rng([seed, 1])

    est: dict[str, Estimate] = {}
    for name in quantities:
        per = np.array([np.nan if (v := quantity(f, name)) is None else v for f in runs])
        ok = np.isfinite(per)
        vals = per[ok]
        m = int(vals.size)
        kw: dict[str, Any] = {"n_defined": m}
        if m:
            kw["median"] = float(np.median(vals))
            kw["iqr"] = _pct(vals, (25.0, 75.0))
            kw["mean"] = float(vals.mean())
        if m >= 2:
            kw["sem"] = float(vals.std(ddof=1) / math.sqrt(m))
            if n_boot:
                meds = np.median(vals[rng_med.integers(0, m, (n_boot, m))], axis=1)
                kw["median_ci68"] = _pct(meds, (_LO, _HI))
        kw["mean_fit"] = quantity(main, name)
        bv = np.array([np.nan if (v := quantity(b, name)) is None else v for b in boots])
        bv = bv[np.isfinite(bv)]
        if n_boot_mean:
            kw["mean_fit_defined_frac"] = bv.size / n_boot_mean
        if bv.size >= 2 and n_runs >= 2:
            kw["mean_fit_se"] = float(bv.std(ddof=1))
            kw["mean_fit_ci68"] = _pct(bv, (_LO, _HI))
        est[name] = Estimate(**kw)
    p = sum(bool(f.grew) for f in runs) / n_runs
    return EnsembleFit(fit=main, runs=runs, estimates=est, frac_grew=p,
                       frac_grew_se=math.sqrt(p * (1.0 - p) / n_runs), n_runs=n_runs,
                       n_boot=n_boot, seed=seed, quantities=tuple(quantities))
