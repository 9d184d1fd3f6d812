"""Coarsening evidence from sweep stores: observables of every saved snapshot,
and one gamma's ensemble evidence for one growing length (issue #13).

`snapshot_observables` walks an opened sweep (`tiheap.open_sweep`, an xarray
Dataset) and computes the field observables of `tiheap.analysis.fields` on
each snapshot; `ensemble_coarsening` turns them, with V(k), into the dict of
numbers that `tiheap.experiments.coarsening_figures` draws and that reproduce
and analyze report; `heap_size_distributions` pools the heap masses of one
gamma per shake. The definitions of the observables, the growth of R and the
collapse are in `tiheap.analysis.fields` and `tiheap.analysis.scaling`
(docs/coarsening.md); this module only traverses stores and assembles.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from ..analysis.fields import DEFAULT_MIN_SITES, first_moment, heap_census, radial_structure_factor
from ..analysis.fits import LinearFit, linear_fit
from ..analysis.growth import fit_growth
from ..analysis.scaling import (
    DEFAULT_COLLAPSE_WINDOW,
    heap_size_distribution,
    length_growth,
    scaling_collapse,
)

__all__ = [
    "DEFAULT_R_MAX_FRACTION",
    "ensemble_coarsening",
    "heap_size_distributions",
    "snapshot_observables",
]


# ---- from a sweep's snapshots -------------------------------------------------------


def snapshot_observables(ds, *, threshold_factor: float = 1.0,
                         min_sites: int = DEFAULT_MIN_SITES, keep_masses: bool = True):
    """S(q), q1, R and the census of every snapshot of an opened sweep.

    `ds` is what `tiheap.open_sweep` returns (dims axes..., snap, x, y for
    ``snapshots``). The threshold of each census is `threshold_factor` times
    the snapshot's mean thickness. Returns (xarray.Dataset, masses) where the
    Dataset has ``S`` over (axes..., snap, q) and ``q1``, ``R``, ``heaps``,
    ``mean_heap_mass``, ``gas_fraction`` over (axes..., snap), NaN for missing
    snapshots (float64 throughout, ``heaps`` too, as in the sweep store), with
    ``snapshot_k``; `masses` maps the index tuple of (axes..., snap) to that
    census's heap masses (grains) when `keep_masses`. S is computed here from
    the saved snapshots (nothing beside them in the store), so it needs no
    change to a store and works on old ones.
    """
    import xarray as xr

    if "snapshots" not in ds:
        raise ValueError("the dataset has no snapshots")
    snaps = ds["snapshots"]
    dims = [d for d in snaps.dims if d not in ("snap", "x", "y")]
    shape = tuple(ds.sizes[d] for d in dims)
    n_snap, L = ds.sizes["snap"], ds.sizes["x"]
    nq = L // 2 + 1
    S = np.full(shape + (n_snap, nq), np.nan)
    out = {name: np.full(shape + (n_snap,), np.nan)
           for name in ("heaps", "q1", "R", "mean_heap_mass", "gas_fraction")}
    masses: dict[tuple, np.ndarray] = {}
    for cell in np.ndindex(*shape):
        block = np.asarray(snaps.isel(dict(zip(dims, cell, strict=True))).values)
        for j in range(n_snap):
            a = block[j]
            if not np.all(np.isfinite(a)):
                continue
            rs = radial_structure_factor(a)
            S[cell + (j,)] = rs.S
            q1 = rs.q1
            out["q1"][cell + (j,)] = q1
            out["R"][cell + (j,)] = 2 * math.pi / q1 if q1 > 0 else math.inf
            a64 = a.astype(np.float64)
            c = heap_census(a64, threshold_factor * a64.mean(), min_sites=min_sites)
            out["heaps"][cell + (j,)] = c.heaps
            out["mean_heap_mass"][cell + (j,)] = c.mean_heap_mass
            out["gas_fraction"][cell + (j,)] = c.gas_fraction
            if keep_masses:
                masses[cell + (j,)] = c.heap_masses
    coords: dict[str, Any] = {d: ds[d].values for d in dims}
    coords["q"] = 2 * math.pi * np.arange(nq) / L
    data = {"S": (dims + ["snap", "q"], S)}
    data.update({k: (dims + ["snap"], v) for k, v in out.items()})
    if "snapshot_k" in ds.coords:
        coords["snapshot_k"] = ("snap", ds["snapshot_k"].values)
    elif "snapshot_k" in ds:
        data["snapshot_k"] = (ds["snapshot_k"].dims, ds["snapshot_k"].values)
    res = xr.Dataset(data, coords=coords,
                     attrs={"threshold_factor": threshold_factor, "min_sites": min_sites,
                            "L": L})
    return res, masses


def heap_size_distributions(obs, masses: dict[tuple, np.ndarray], gamma_index: int,
                            ks: Sequence[int], bins: int = 10) -> dict[str, dict[str, Any]]:
    """``{"k = K": heap_size_distribution(...)}`` for each shake K of `ks` (snapshot
    shakes): the heap masses of every run at the `gamma_index`-th gamma pooled,
    from `snapshot_observables`' (obs, masses)."""
    snap_k = np.asarray(obs["snapshot_k"].values)
    dims = [d for d in obs["S"].dims if d not in ("snap", "q")]
    dists = {}
    for kk in ks:
        j = int(np.flatnonzero(snap_k == kk)[0])
        parts = [m for idx, m in masses.items()
                 if idx[-1] == j and idx[dims.index("gamma")] == gamma_index]
        dists[f"k = {kk}"] = heap_size_distribution(parts, bins=bins)
    return dists


# ---- an ensemble's evidence for one length scale ------------------------------------


#: Snapshots enter the collapse only while R <= this fraction of L: beyond it a
#: lattice holds a handful of heaps and S(q) a handful of shells (finite size).
DEFAULT_R_MAX_FRACTION = 0.25


def _gm(values: np.ndarray, axis: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Geometric mean over `axis` (NaN-skipping) and the standard error of its log."""
    with np.errstate(divide="ignore", invalid="ignore"):
        lg = np.log(values)
        lg = np.where(np.isfinite(lg), lg, np.nan)
        n = np.sum(np.isfinite(lg), axis=axis)
        m = np.nanmean(lg, axis=axis)
        se = np.nanstd(lg, axis=axis, ddof=1) / np.sqrt(n)
    return np.exp(m), se


def _mean_se(values: np.ndarray, axis: int = 0) -> tuple[np.ndarray, np.ndarray]:
    with np.errstate(invalid="ignore", divide="ignore"):
        n = np.sum(np.isfinite(values), axis=axis)
        return np.nanmean(values, axis=axis), np.nanstd(values, axis=axis, ddof=1) / np.sqrt(n)


def _fit_dict(f: LinearFit | None) -> dict[str, float] | None:
    if f is None:
        return None
    return {"slope": f.slope, "slope_err": f.slope_err, "intercept": f.intercept,
            "intercept_err": f.intercept_err, "r2": f.r2, "n": f.n}


def ensemble_coarsening(obs, ds, gamma: float, *, seed_dim: str = "seed",
                        window: tuple[float, float] = DEFAULT_COLLAPSE_WINDOW,
                        r_max_fraction: float = DEFAULT_R_MAX_FRACTION,
                        collapse_ks: ArrayLike | None = None) -> dict[str, Any]:
    """Length scales, census and collapse of one gamma's ensemble (JSON-able dict).

    `obs` is `snapshot_observables(ds)[0]`, `ds` the opened sweep (for V(k)).
    Definitions (docs/coarsening.md):

    - S_ens(q, k): S averaged over the seeds at each snapshot; q1_ens, R_ens
      from it. R_runs: geometric mean over seeds of each run's R (with the
      standard error of ln R).
    - l(k) = V(k)^(1/3) at the snapshot shakes, geometric mean over seeds.
    - one-scale test: the ratio R_ens / l, and the slope of ln R_ens against
      ln l over the collapse snapshots (1 when the two lengths are proportional).
    - growth: the growth-stage fit of the ensemble mean ln V (`fit_growth` on
      the geometric-mean V) gives z and the fast growth [k0, k1]; R's exponent
      is fitted over the snapshots inside it (`length_growth`), compared with z/3.
    - collapse: the snapshots after the onset (k >= k0 of the stage fit, k >= 1)
      with R_ens <= r_max_fraction L (or the shakes `collapse_ks`), both
      normalisations; ``early``: the same measure over the snapshots
      1 <= k < k0 (before the onset), for contrast; ``pairs``: the measure of
      each two consecutive collapse snapshots (where scaling sets in);
      ``late``: the last three collapse snapshots; ``noise``: the measure
      between the means of two halves of the seeds at one snapshot, rms over
      the collapse snapshots, i.e. the spread that sampling alone gives.
    - census: heaps, gas_fraction and mean_heap_mass, mean and standard error
      over seeds at each snapshot.
    """

    o = obs.sel(gamma=gamma)
    L = int(obs.attrs["L"])
    q = o["q"].values
    ks = np.asarray(o["snapshot_k"].values, dtype=np.int64)
    S_runs = o["S"].transpose(seed_dim, "snap", "q").values  # (seed, snap, q)
    ok_runs = np.all(np.isfinite(S_runs), axis=(1, 2))
    S_runs = S_runs[ok_runs]
    S_ens = S_runs.mean(axis=0)
    q1_ens = np.array([first_moment(q, s) for s in S_ens])
    with np.errstate(divide="ignore"):
        R_ens = np.where(q1_ens > 0, 2 * math.pi / q1_ens, np.inf)
    R_runs = o["R"].transpose(seed_dim, "snap").values[ok_runs]
    R_gm, R_se = _gm(R_runs)
    V = ds["V"].sel(gamma=gamma).transpose(seed_dim, "k").values[ok_runs]
    kV = ds["k"].values
    l_runs = V[:, ks] ** (1 / 3)
    l_gm, l_se = _gm(l_runs)
    Vgm = np.exp(np.nanmean(np.log(V), axis=0))
    good = np.isfinite(Vgm)
    sf = fit_growth(kV[good], Vgm[good])
    growth = length_growth(ks, R_ens, V=Vgm[good], k_V=kV[good])
    k0 = sf.k0 if sf.grew and sf.k0 is not None else math.inf
    small = R_ens <= r_max_fraction * L
    if collapse_ks is None:
        csel = (ks >= max(k0, 1.0)) & small
    else:
        csel = np.isin(ks, np.asarray(collapse_ks))
    esel = (ks >= 1) & (ks < k0) & small
    coll = {}
    for norm in ("variance", "q1^2"):
        coll[norm] = scaling_collapse(q, S_ens[csel], normalize=norm, window=window).spread
        coll["early " + norm] = scaling_collapse(q, S_ens[esel], normalize=norm,
                                                 window=window).spread
    # Local collapse: each pair of consecutive collapse snapshots; late: the
    # last three of them (where the pair spreads say whether scaling set in).
    cj = np.flatnonzero(csel)
    pairs = [{"ks": [int(ks[a]), int(ks[b])],
              "spread": scaling_collapse(q, S_ens[[a, b]], window=window).spread}
             for a, b in zip(cj[:-1], cj[1:], strict=True)]
    late = cj[-3:]
    late_spread = (scaling_collapse(q, S_ens[late], window=window).spread
                   if late.size >= 2 else math.nan)
    late_q1sq = (scaling_collapse(q, S_ens[late], normalize="q1^2", window=window).spread
                 if late.size >= 2 else math.nan)
    half = S_runs.shape[0] // 2
    noise = []
    for j in np.flatnonzero(csel):
        if half >= 1:
            pair = [S_runs[:half, j].mean(axis=0), S_runs[half:2 * half, j].mean(axis=0)]
            noise.append(scaling_collapse(q, pair, window=window).spread)
    noise_rms = float(np.sqrt(np.nanmean(np.square(noise)))) if noise else math.nan
    lsel = csel & np.isfinite(R_ens) & np.isfinite(l_gm)
    one_scale = (linear_fit(np.log(l_gm[lsel]), np.log(R_ens[lsel]))
                 if lsel.sum() >= 2 else None)
    census = {}
    for name in ("heaps", "gas_fraction", "mean_heap_mass"):
        v = o[name].transpose(seed_dim, "snap").values[ok_runs].astype(np.float64)
        m, se = _mean_se(v)
        census[name] = m.tolist()
        census[name + "_err"] = se.tolist()
    gfit = growth["fit"]
    return {
        "gamma": float(gamma), "L": L, "seeds": int(ok_runs.sum()), "k": ks.tolist(),
        "q1_ens": q1_ens.tolist(), "R_ens": R_ens.tolist(),
        "R_runs_gm": R_gm.tolist(), "R_runs_lnerr": R_se.tolist(),
        "l_gm": l_gm.tolist(), "l_lnerr": l_se.tolist(),
        "R_over_l": (R_ens / l_gm).tolist(),
        "stage_fit": {"k0": sf.k0, "z": sf.z, "k1": sf.k1, "ks": sf.ks, "grew": sf.grew,
                      "saturated": sf.saturated},
        "R_growth": {"fit": _fit_dict(gfit), "window": list(growth["window"]),
                     "n": growth["n"], "source": growth["source"],
                     "z_over_3": sf.z / 3 if sf.z is not None else None},
        "collapse": {"ks": ks[csel].tolist(), "window_x": list(window),
                     "r_max_fraction": r_max_fraction, "spread_variance": coll["variance"],
                     "spread_q1sq": coll["q1^2"], "noise_split_half": noise_rms,
                     "early_ks": ks[esel].tolist(),
                     "early_spread_variance": coll["early variance"],
                     "early_spread_q1sq": coll["early q1^2"],
                     "pairs": pairs, "late_ks": ks[late].tolist(),
                     "late_spread_variance": late_spread, "late_spread_q1sq": late_q1sq},
        "R_over_l_collapse": {
            "mean": float(np.mean((R_ens / l_gm)[csel])) if csel.any() else math.nan,
            "rel_spread": (float(np.std((R_ens / l_gm)[csel]) / np.mean((R_ens / l_gm)[csel]))
                           if csel.any() else math.nan)},
        "lnR_vs_lnl": _fit_dict(one_scale),
        "late": {
            "ks": ks[late].tolist(),
            "R_over_l": (R_ens / l_gm)[late].tolist(),
            "R_over_l_rel_spread": (float(np.std((R_ens / l_gm)[late])
                                          / np.mean((R_ens / l_gm)[late]))
                                    if late.size else math.nan),
            "lnR_vs_lnl": _fit_dict(linear_fit(np.log(l_gm[late]), np.log(R_ens[late]))
                                    if late.size >= 2 else None),
            "R_vs_k": _fit_dict(linear_fit(np.log(ks[late]), np.log(R_ens[late]))
                                if late.size >= 2 else None)},
        "census": census,
        "S_ens": S_ens, "q": q,  # arrays for the figures (not JSON)
    }
