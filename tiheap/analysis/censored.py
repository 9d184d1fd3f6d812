"""Onsets seen within K as censored data, and gamma_c from how their distribution changes.

Definitions (quote these)
-------------------------
A run whose fit found no growth within its K shakes has not "an onset at K":
its onset is later than K, or never. It is right-censored at K.

Onset survival at one gamma (`onset_survival`). With t = log10 k0 for the
runs that grew and t = log10 K (censored) for those that did not, the
Kaplan-Meier estimate S(t) = prod_{t_j <= t} (1 - d_j / n_j) over the
distinct onset times t_j (d_j onsets at t_j, n_j runs still flat just before
it) is the fraction of runs still flat after 10^t shakes. Quantile q_p is the
smallest onset time with S <= 1 - p; it is None ("beyond K") when S never
falls that low within the data, i.e. when more than 1 - p of the runs are
still flat at K. (When every run has the same K, which is the case of a
sweep, the Kaplan-Meier quantiles are the nearest-rank quantiles of all runs
with the flat ones placed above K.) `frac_flat` = S(K) is the fraction still
flat at K; its error `frac_flat_se` = sqrt(p~ (1 - p~) / (n + 1)) with
p~ = (n_flat + 1/2) / (n + 1), the binomial error at one sigma that is not 0
when no run or every run is flat (Agresti-Coull with z = 1; it counts the
flat runs, exact when all runs share one K as in a sweep).

Consistency at one gamma has two parts, both needed when runs are trapped:
- `spread`: the interquartile range of log10 k0 over the runs that grew
  (nearest-rank quartiles, as `onset_iqr`; the Kaplan-Meier distribution
  conditional on an onset within K), with a bootstrap standard error
  (runs resampled, the flat ones included) floored at 0.01 dex; undefined
  (None) with fewer than 3 runs that grew.
- `frac_flat`, the trapped fraction.
A spread that widens and a fraction that stops growing are both the onset
"no longer consistent from run to run". Counting a flat run as k0 = K (the
old `onset_change`) makes the spread fall to 0 once most runs are flat.

gamma_c (`onset_censored_change`). The two statistics are fitted jointly
against gamma by weighted least squares (weights 1/se^2), N = the number of
(gamma, statistic) points. Without a corner ("smooth"), each statistic is a
constant (1 parameter) or a line (2), whichever gives the lower BIC
contribution; the model is named "constant" when both are constants, else
"line". With a corner ("hinge"), both share the corner gamma_c:
y = a + b (clip(gamma, gamma_c, gamma_s) - gamma_c) with b >= 0 (above
gamma_c the spread and the flat fraction can only grow) and an optional
upper corner gamma_s where the statistic levels off again (a flat fraction
cannot pass 1; one parameter more, used when it pays); a statistic whose
best b is negative (or whose slope lowers chi^2 by less than ln N) is a
constant at that gamma_c. p counts gamma_c, a of each statistic, b of each that rises and
each gamma_s used; BIC = chi^2 + p ln N. The hinge is
chosen when its BIC is lower than the smooth one's by more than `bic_margin`
(6). gamma_c, on a grid of 201 values between the second-lowest and the
second-highest gamma, is then the corner, with a 68% bootstrap interval
(runs resampled within each gamma, both statistics recomputed and refitted
with the original errors) and the fraction of resamples that choose the
hinge. `changed` names the statistics that rise above gamma_c by more
than twice their median error ("spread", "frac_flat" or both).

Power-law breakdown (`growth_breakdown`). Question 6's other reading: above
gamma_c "the power law breaks down". Per run that grew, the RMS residual of
ln V about the fitted growth piece over the shakes k0 <= k <= k1 (k1 = the
last shake when the growth lasts to K; at least 3 shakes); per gamma its
median over runs and the interquartile range of z over runs, each with a
bootstrap standard error of runs (floored at 0.005). Each is put through the
same change-point fit as one statistic (`change_point`): the power law
breaks down at the hinge's corner.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from .ensemble import _HI, _LO, _pct
from .per_gamma import by_gamma, onset_values

__all__ = [
    "CENSORED_CHANGE_DEFINITION",
    "ChangePoint",
    "CensoredChange",
    "GrowthBreakdown",
    "OnsetSurvival",
    "change_point",
    "growth_breakdown",
    "growth_rms",
    "kaplan_meier",
    "onset_censored_change",
    "onset_survival",
]

CENSORED_CHANGE_DEFINITION = (__doc__ or "").split("-------------------------\n", 1)[-1]

_SE_FLOOR = 0.01  # dex: a spread is never known better than this
_MIN_GREW = 3  # runs that grew, for a spread
_N_GRID = 201
_N_CAP = 41


# ---- Kaplan-Meier ----------------------------------------------------------------


def kaplan_meier(times: ArrayLike, observed: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """Kaplan-Meier survival: (distinct event times t_j, S just after each t_j).

    times: onset (observed) or censoring time of each run; observed: True
    where the event was seen. A censored run at the same time as an event
    counts as still at risk at that event (the usual convention).
    """
    t = np.asarray(times, dtype=np.float64).ravel()
    d = np.asarray(observed, dtype=bool).ravel()
    if t.shape != d.shape:
        raise ValueError("times and observed differ in length")
    ev = np.unique(t[d])
    s, out = 1.0, []
    for tj in ev:
        n_at_risk = int(np.sum(t >= tj))
        s *= 1.0 - int(np.sum(d & (t == tj))) / n_at_risk
        out.append(s)
    return ev, np.asarray(out)


def _km_quantile(ev: np.ndarray, surv: np.ndarray, p: float) -> float | None:
    hit = np.flatnonzero(surv <= 1.0 - p + 1e-12)
    return float(ev[hit[0]]) if hit.size else None


@dataclass(frozen=True)
class OnsetSurvival:
    """The Kaplan-Meier onset distribution at one gamma (module docstring).

    times_log10, survival: the curve (S just after each distinct onset,
    log10 k0); q25/q50/q75_log10: its quartiles in log10 k0, None = beyond K;
    km_iqr: q75 - q25, None when q75 is beyond K; spread: IQR of log10 k0 of
    the runs that grew (None with fewer than 3); frac_flat (+- frac_flat_se):
    still flat at K; K: the largest follow-up.
    """

    n_runs: int
    n_grew: int
    K: float
    times_log10: tuple[float, ...]
    survival: tuple[float, ...]
    q25_log10: float | None
    q50_log10: float | None
    q75_log10: float | None
    km_iqr: float | None
    spread: float | None
    frac_flat: float
    frac_flat_se: float


def _spread(lk: np.ndarray) -> float:
    """IQR of the finite entries (nearest rank); NaN with fewer than _MIN_GREW."""
    v = lk[np.isfinite(lk)]
    if v.size < _MIN_GREW:
        return math.nan
    q25, q75 = np.percentile(v, [25.0, 75.0], method="inverted_cdf")
    return float(q75 - q25)


def _flat_se(n_flat: int, n: int) -> float:
    p = (n_flat + 0.5) / (n + 1.0)
    return math.sqrt(p * (1.0 - p) / (n + 1.0))


def onset_survival(k0: Sequence[float | None], K: float | Sequence[float]) -> OnsetSurvival:
    """Kaplan-Meier onset distribution of one gamma's runs.

    k0: each run's onset, None / NaN / inf for a run that never grew; K: the
    shakes each run was followed for (one number, or one per run). A flat run
    is censored at its K. k0 and K must be > 0.
    """
    v = onset_values(k0)
    n = int(v.size)
    if n == 0:
        raise ValueError("need at least one run")
    Ks = np.broadcast_to(np.asarray(K, dtype=np.float64), v.shape).astype(np.float64)
    if np.any(Ks <= 0) or np.any(v[np.isfinite(v)] <= 0):
        raise ValueError("k0 and K must be > 0")
    grew = np.isfinite(v)
    t = np.log10(np.where(grew, v, Ks))
    ev, surv = kaplan_meier(t, grew)
    q = [_km_quantile(ev, surv, p) for p in (0.25, 0.5, 0.75)]
    Kmax = float(Ks.max())
    n_flat = n - int(grew.sum())
    # S at the largest K: the last value of the curve (1 with no onset at all).
    s_end = float(surv[-1]) if surv.size else 1.0
    sp = _spread(np.where(grew, t, np.nan))
    return OnsetSurvival(
        n_runs=n, n_grew=int(grew.sum()), K=Kmax,
        times_log10=tuple(float(a) for a in ev), survival=tuple(float(a) for a in surv),
        q25_log10=q[0], q50_log10=q[1], q75_log10=q[2],
        km_iqr=(q[2] - q[0]) if (q[0] is not None and q[2] is not None) else None,
        spread=None if not math.isfinite(sp) else sp,
        frac_flat=s_end, frac_flat_se=_flat_se(n_flat, n),
    )


# ---- change points of one or two statistics against gamma ---------------------------


def _wls_const(y, w):
    a = float(np.sum(w * y) / np.sum(w))
    return float(np.sum(w * (y - a) ** 2))


def _wls_line(g, y, w):
    if g.size < 3:
        return 0.0
    X = np.stack([np.ones(g.size), g], axis=1)
    sw = np.sqrt(w)
    beta = np.linalg.lstsq(X * sw[:, None], y * sw, rcond=None)[0]
    return float(np.sum(w * (y - X @ beta) ** 2))


def _ramp_chi2(g, y, w, h):
    """chi^2 and slope of y on [1, h] for every row of h (..., n); inf where b <= 0."""
    sw, shw, shhw = w.sum(), h @ w, (h * h) @ w
    ssw, shsw = float(w @ y), h @ (w * y)
    det = sw * shhw - shw * shw
    with np.errstate(divide="ignore", invalid="ignore"):
        b = (sw * shsw - shw * ssw) / det
        a = (ssw - b * shw) / sw
        chi = (((y - a[..., None] - b[..., None] * h) ** 2) @ w)
    ok = (det > 1e-12 * max(sw, 1e-300) ** 2) & (b > 0)
    return np.where(ok, chi, np.inf), np.where(ok, b, 0.0)


def _channel_costs(g, y, se, grid, logN, cap):
    """Per corner of `grid`: (cost, slope, gamma_s or inf) of one statistic's hinge."""
    w = 1.0 / se**2
    chi_c = _wls_const(y, w)
    h = np.maximum(g[None, :] - grid[:, None], 0.0)
    chi_h, b_h = _ramp_chi2(g, y, w, h)
    cost, b, gs = chi_h.copy(), b_h.copy(), np.full(grid.size, math.inf)
    if cap and g.size >= 4:
        caps = np.linspace(g[1], g[-1], _N_CAP)
        hc = np.clip(g[None, None, :], grid[:, None, None], caps[None, :, None]) - grid[:, None,
                                                                                        None]
        valid = caps[None, :] > grid[:, None]
        chi_r, b_r = _ramp_chi2(g, y, w, hc)
        chi_r = np.where(valid, chi_r, np.inf) + logN
        j = np.argmin(chi_r, axis=1)
        best = chi_r[np.arange(grid.size), j]
        better = best < cost
        cost = np.where(better, best, cost)
        b = np.where(better, b_r[np.arange(grid.size), j], b)
        gs = np.where(better, caps[j], gs)
    # b <= 0, or a slope that does not pay for its parameter: a constant here.
    flat = ~np.isfinite(cost) | (cost + logN >= chi_c)
    cost = np.where(flat, chi_c, cost)
    b = np.where(flat, 0.0, b)
    gs = np.where(flat, math.inf, gs)
    return cost, b, gs, chi_c, _wls_line(g, y, w)


def _joint(g, channels, grid, margin, cap):
    """Fit the smooth and hinge models to the channels [(mask, y, se), ...]."""
    N = sum(int(m.sum()) for m, _, _ in channels)
    logN = math.log(max(N, 2))
    total = np.full(grid.size, logN)  # the corner
    smooth, n_line, slopes, caps = 0.0, 0, [], []
    for m, y, se in channels:
        if m.sum() < 2:
            slopes.append(np.zeros(grid.size))
            caps.append(np.full(grid.size, math.inf))
            continue
        cost, b, gs, chi_c, chi_l = _channel_costs(g[m], y[m], se[m], grid, logN, cap)
        total += cost + np.where(b > 0, 2 * logN, logN)  # a and, when it rises, b
        slopes.append(b)
        caps.append(gs)
        if chi_l + 2 * logN < chi_c + logN:
            smooth += chi_l + 2 * logN
            n_line += 1
        else:
            smooth += chi_c + logN
    i = int(np.argmin(total))
    bic_h = float(total[i])
    bic = {"smooth": smooth, "hinge": bic_h}
    if bic_h < smooth - margin:
        model = "hinge"
    else:
        model = "line" if n_line else "constant"
    return model, float(grid[i]), bic, [float(s[i]) for s in slopes], [float(c[i]) for c in caps]


@dataclass(frozen=True)
class ChangePoint:
    """A change point of one statistic y(gamma) (`change_point`)."""

    gammas: tuple[float, ...]
    y: tuple[float | None, ...]
    se: tuple[float | None, ...]
    model: str  # "hinge", "line" or "constant"
    gamma_c: float | None
    gamma_c_ci68: tuple[float, float] | None
    hinge_frac: float | None
    hinge_gamma_c: float
    bic: dict[str, float]


def _se_floor(se: np.ndarray, floor: float) -> np.ndarray:
    return np.where(np.isfinite(se), np.maximum(se, floor), floor)


def change_point(gammas: ArrayLike, y: ArrayLike, se: ArrayLike, *, boot: ArrayLike | None = None,
                 bic_margin: float = 6.0, se_floor: float = _SE_FLOOR,
                 cap: bool = True) -> ChangePoint:
    """Constant vs line vs hinge for one statistic y(gamma) (module docstring).

    y, se: per gamma (NaN entries are left out); boot: optional (n_boot, n_gamma)
    resampled y, for the 68% interval of the corner and `hinge_frac`. Needs at
    least 4 gammas with a value.
    """
    g = np.asarray(gammas, dtype=np.float64).ravel()
    order = np.argsort(g, kind="stable")
    g = g[order]
    yv = np.asarray(y, dtype=np.float64).ravel()[order]
    sev = _se_floor(np.asarray(se, dtype=np.float64).ravel()[order], se_floor)
    m = np.isfinite(yv)
    if m.sum() < 4:
        raise ValueError("a change point needs at least 4 gammas with a value")
    gm = g[m]
    grid = np.linspace(gm[1], gm[-2], _N_GRID)
    model, gc, bic, _, _ = _joint(g, [(m, yv, sev)], grid, bic_margin, cap)
    ci, frac = None, None
    if boot is not None:
        bt = np.asarray(boot, dtype=np.float64)[:, order]
        gcs, chosen = [], 0
        for row in bt:
            mb = np.isfinite(row) & m
            if mb.sum() < 4:
                continue
            mod_b, gcb, _, _, _ = _joint(g, [(mb, row, sev)], grid, bic_margin, cap)
            gcs.append(gcb)
            chosen += mod_b == "hinge"
        frac = chosen / len(bt) if len(bt) else None
        if model == "hinge" and len(gcs) >= 2:
            ci = _pct(np.asarray(gcs), (_LO, _HI))
    return ChangePoint(
        gammas=tuple(float(a) for a in g),
        y=tuple(float(a) if math.isfinite(a) else None for a in yv),
        se=tuple(float(a) for a in sev), model=model,
        gamma_c=gc if model == "hinge" else None, gamma_c_ci68=ci, hinge_frac=frac,
        hinge_gamma_c=gc, bic=bic)


# ---- gamma_c from the censored onset distribution -----------------------------------


@dataclass(frozen=True)
class CensoredChange:
    """gamma_c from the spread and the flat fraction of the onsets (module docstring).

    Per gamma (sorted): spread (+- spread_se; None with < 3 runs that grew),
    frac_flat (+- frac_flat_se), the Kaplan-Meier quartiles of log10 k0
    (None: beyond K), n_runs. model: "hinge", "line" or "constant"; gamma_c
    (None without a hinge) with gamma_c_ci68 and hinge_frac (bootstrap);
    hinge_gamma_c: the best corner even when the hinge is not chosen;
    changed: the statistics that rise above gamma_c; slopes / caps: each
    statistic's slope above the corner and its upper corner (None: none);
    survival: the OnsetSurvival of each gamma; K: the censoring shake.
    """

    gammas: tuple[float, ...]
    spread: tuple[float | None, ...]
    spread_se: tuple[float, ...]
    frac_flat: tuple[float, ...]
    frac_flat_se: tuple[float, ...]
    q25_log10: tuple[float | None, ...]
    q50_log10: tuple[float | None, ...]
    q75_log10: tuple[float | None, ...]
    n_runs: tuple[int, ...]
    model: str
    gamma_c: float | None
    gamma_c_ci68: tuple[float, float] | None
    hinge_frac: float | None
    hinge_gamma_c: float
    changed: tuple[str, ...]
    slopes: dict[str, float]
    caps: dict[str, float | None]
    bic: dict[str, float]
    K: float
    survival: tuple[OnsetSurvival, ...]

    @property
    def verdict(self) -> str:
        """One line: gamma_c with its interval and what changed, or why there is none."""
        if self.gamma_c is None:
            return f"no gamma_c in gamma = {self.gammas[0]:g}-{self.gammas[-1]:g} ({self.model})"
        ci = (f" (68%: {self.gamma_c_ci68[0]:.4g}-{self.gamma_c_ci68[1]:.4g})"
              if self.gamma_c_ci68 else "")
        return f"gamma_c = {self.gamma_c:.4g}{ci}: {' and '.join(self.changed)} rise above it"


# The signature and the set-up of predictability.onset_change on purpose (the
# duplicates tool pairs the two): this is that statistic with the runs that never
# grew censored, and callers switch between them by name, with the same arguments.
def onset_censored_change(
    gammas: ArrayLike,
    k0_by_gamma: Sequence[Sequence[float | None]],
    K: float,
    *,
    n_boot: int = 200,
    seed: int = 0,
    bic_margin: float = 6.0,
) -> CensoredChange:
    """gamma_c from per-run onsets k0 at each gamma, runs that never grew (None,
    NaN or inf) censored at K (CENSORED_CHANGE_DEFINITION). Needs >= 4 gammas."""
    g, order = by_gamma(gammas, k0_by_gamma, "list of onsets", min_gammas=4, distinct=True)
    runs = [onset_values(k0_by_gamma[i]) for i in order]
    if any(r.size < 2 for r in runs):
        raise ValueError("every gamma needs at least 2 runs")
    surv = tuple(onset_survival(list(r), K) for r in runs)
    lk = [np.log10(r) for r in runs]  # NaN: flat
    s = np.array([_spread(v) for v in lk])
    f = np.array([1.0 - np.isfinite(v).mean() for v in lk])
    f_se = np.array([_flat_se(int((~np.isfinite(v)).sum()), v.size) for v in lk])
    rng = np.random.default_rng(seed)
    bs = np.full((n_boot, g.size), np.nan)
    bf = np.full((n_boot, g.size), np.nan)
    for j, v in enumerate(lk):
        picks = v[rng.integers(0, v.size, (n_boot, v.size))]
        bf[:, j] = 1.0 - np.isfinite(picks).mean(axis=1)
        bs[:, j] = [_spread(p) for p in picks]
    s_se = np.array([float(np.nanstd(c, ddof=1)) if np.isfinite(c).sum() >= 2 else math.nan
                     for c in bs.T])
    s_se = _se_floor(s_se, _SE_FLOOR)
    grid = np.linspace(g[1], g[-2], _N_GRID)
    ones = np.ones(g.size, bool)

    def fit(sv, fv):
        return _joint(g, [(np.isfinite(sv), sv, s_se), (ones, fv, f_se)], grid, bic_margin,
                      True)

    model, gc, bic, slopes, caps = fit(s, f)
    gcs, chosen = [], 0
    for b in range(n_boot):
        mb, gcb, _, _, _ = fit(bs[b], bf[b])
        gcs.append(gcb)
        chosen += mb == "hinge"
    ci = _pct(np.asarray(gcs), (_LO, _HI)) if (model == "hinge" and len(gcs) >= 2) else None
    names = ("spread", "frac_flat")
    # A statistic changed when its rise above gamma_c exceeds twice its typical error.
    top = [min(c, g[-1]) for c in caps]
    rise = [b * max(t - gc, 0.0) for b, t in zip(slopes, top, strict=True)]
    errs = (float(np.median(s_se)), float(np.median(f_se)))
    changed = tuple(nm for nm, r, e in zip(names, rise, errs, strict=True) if r > 2.0 * e)
    return CensoredChange(
        gammas=tuple(float(a) for a in g),
        spread=tuple(float(a) if math.isfinite(a) else None for a in s),
        spread_se=tuple(float(a) for a in s_se),
        frac_flat=tuple(float(a) for a in f), frac_flat_se=tuple(float(a) for a in f_se),
        q25_log10=tuple(x.q25_log10 for x in surv), q50_log10=tuple(x.q50_log10 for x in surv),
        q75_log10=tuple(x.q75_log10 for x in surv), n_runs=tuple(int(r.size) for r in runs),
        model=model, gamma_c=gc if model == "hinge" else None, gamma_c_ci68=ci,
        hinge_frac=chosen / n_boot if n_boot else None, hinge_gamma_c=gc,
        changed=changed if model == "hinge" else (),
        slopes=dict(zip(names, slopes, strict=True)),
        caps={nm: (c if math.isfinite(c) else None) for nm, c in zip(names, caps, strict=True)},
        bic={k: float(v) for k, v in bic.items()}, K=float(K), survival=surv,
    )


# ---- does the power law break down? ----------------------------------------------------


@dataclass(frozen=True)
class GrowthBreakdown:
    """Goodness of the growth-stage power law against gamma (module docstring).

    Per gamma: rms_median (+- rms_se) of the per-run RMS residual of ln V
    over the growth piece, z_iqr (+- z_iqr_se) over runs, n_grew, and the
    per-run RMS values; rms_change and z_change: `ChangePoint` of each.
    """

    gammas: tuple[float, ...]
    rms_median: tuple[float | None, ...]
    rms_se: tuple[float | None, ...]
    z_iqr: tuple[float | None, ...]
    z_iqr_se: tuple[float | None, ...]
    n_grew: tuple[int, ...]
    rms_runs: tuple[tuple[float | None, ...], ...]
    rms_change: ChangePoint | None
    z_change: ChangePoint | None


def growth_rms(k: ArrayLike, V: ArrayLike, fit) -> float | None:
    """RMS residual of ln V about `fit` (a GrowthFit) over k0 <= k <= k1 (or the
    last shake); None when the run did not grow or the piece has < 3 shakes."""
    if not fit.grew or fit.k0 is None:
        return None
    ka = np.asarray(k, dtype=np.float64).ravel()
    va = np.asarray(V, dtype=np.float64).ravel()
    hi = fit.k1 if fit.k1 is not None else math.inf
    sel = (ka >= 1) & (ka >= fit.k0) & (ka <= hi)
    if sel.sum() < 3:
        return None
    r = np.log(va[sel]) - np.log(fit.predict(ka[sel]))
    return float(math.sqrt(np.mean(r * r)))


def _boot_stat(v: np.ndarray, stat, rng, n_boot: int) -> float:
    if v.size < 2 or n_boot < 2:
        return math.nan
    bs = [stat(v[rng.integers(0, v.size, v.size)]) for _ in range(n_boot)]
    return float(np.std(bs, ddof=1))


def _iqr(v: np.ndarray) -> float:
    q25, q75 = np.percentile(v, [25.0, 75.0], method="inverted_cdf")
    return float(q75 - q25)


def growth_breakdown(gammas: ArrayLike, k: ArrayLike | None, V_by_gamma: Sequence[ArrayLike],
                     *, k_by_gamma: Sequence[ArrayLike] | None = None,
                     fits_by_gamma: Sequence[Sequence] | None = None, n_boot: int = 200,
                     seed: int = 0, bic_margin: float = 6.0, **fit_options) -> GrowthBreakdown:
    """Per-run goodness of the growth-stage fit, and the spread of z, against gamma.

    V_by_gamma: one (n_runs, n_k) array per gamma over shakes k (or over
    k_by_gamma[i] when the gammas have different shakes); fits_by_gamma: the
    runs' GrowthFits if already made (else `fit_growth(k, V, **fit_options)`).
    The change points need >= 4 gammas where the statistic is defined (else None).
    """
    from .growth import fit_growth

    gs, order = by_gamma(gammas, V_by_gamma, "set of runs")
    if (k is None) == (k_by_gamma is None):
        raise ValueError("give either k or k_by_gamma")
    ks = ([np.asarray(k, dtype=np.float64).ravel()] * gs.size if k_by_gamma is None
          else [np.asarray(a, dtype=np.float64).ravel() for a in k_by_gamma])
    rng = np.random.default_rng(seed)
    rms_med, rms_se, z_iqr, z_se, n_grew, rms_runs = [], [], [], [], [], []
    boot_r = np.full((n_boot, gs.size), np.nan)
    boot_z = np.full((n_boot, gs.size), np.nan)
    for jj, i in enumerate(order):
        Vg = np.atleast_2d(np.asarray(V_by_gamma[i], dtype=np.float64))
        ka = ks[i]
        fits = (fits_by_gamma[i] if fits_by_gamma is not None
                else [fit_growth(ka, v, **fit_options) for v in Vg])
        rr = [growth_rms(ka, v, f) for v, f in zip(Vg, fits, strict=True)]
        rms_runs.append(tuple(rr))
        r = np.array([x for x in rr if x is not None])
        z = np.array([f.z for f in fits if f.grew and f.z is not None])
        n_grew.append(int(sum(bool(f.grew) for f in fits)))
        rms_med.append(float(np.median(r)) if r.size else math.nan)
        rms_se.append(_boot_stat(r, np.median, rng, n_boot) if r.size >= 2 else math.nan)
        z_iqr.append(_iqr(z) if z.size >= _MIN_GREW else math.nan)
        z_se.append(_boot_stat(z, _iqr, rng, n_boot) if z.size >= _MIN_GREW else math.nan)
        for b in range(n_boot):
            if r.size >= 2:
                boot_r[b, jj] = np.median(r[rng.integers(0, r.size, r.size)])
            if z.size >= _MIN_GREW:
                boot_z[b, jj] = _iqr(z[rng.integers(0, z.size, z.size)])

    def cp(y, se, bt, floor):
        try:
            return change_point(gs, y, se, boot=bt if n_boot else None, bic_margin=bic_margin,
                                se_floor=floor)
        except ValueError:
            return None

    def opt(a):
        return tuple(float(x) if math.isfinite(x) else None for x in a)

    return GrowthBreakdown(
        gammas=tuple(float(a) for a in gs), rms_median=opt(rms_med), rms_se=opt(rms_se),
        z_iqr=opt(z_iqr), z_iqr_se=opt(z_se), n_grew=tuple(n_grew), rms_runs=tuple(rms_runs),
        rms_change=cp(np.array(rms_med), np.array(rms_se), boot_r, 0.005),
        z_change=cp(np.array(z_iqr), np.array(z_se), boot_z, 0.005),
    )
