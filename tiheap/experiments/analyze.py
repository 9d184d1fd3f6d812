"""`python -m tiheap analyze STORE`: the stage fits of a sweep store or of one run.

Pure NumPy on top of `tiheap.sweep.dataset.open_sweep` and `tiheap.analysis`;
importing this module or calling `analyze` never imports Taichi,
tiheap.simulation, tiheap.state or tiheap.kernels. `DEFINITIONS` (written
into analysis.json) states what every number means.
"""

from __future__ import annotations

import math
import sys
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..analysis import ensemble_fit, fit_growth, fit_stages, gamma_trends, growth_ensemble
from ..analysis.averaging import AVERAGING_DEFINITION, z_by_average
from ..analysis.censored import (
    CENSORED_CHANGE_DEFINITION,
    growth_breakdown,
    onset_censored_change,
)
from ..analysis.ensemble import EnsembleFit
from ..analysis.growth import GROWTH_QUANTITIES
from ..analysis.predictability import ONSET_CHANGE_DEFINITION, onset_change, onset_spread
from ..errors import UserError
from ..output.jsonio import to_jsonable, write_json
from . import coarsening_evidence as co
from .text import fit_line

__all__ = ["DEFINITIONS", "analyze", "analyze_command", "format_table"]

DEFINITIONS = """\
* A combination is one value of every sweep axis except seed; its runs are
  the seeds. Only complete runs are fitted, over the shakes at which every one
  of them has a finite V; missing, incomplete or damaged runs are counted
  (n_missing) and listed, never fitted.
* Growth stage (tiheap.analysis.growth.fit_growth): a continuous
  piecewise-linear fit of ln V on ln k (k >= 1, points weighted by their
  share of the ln k axis) with a flat early stage, a growth piece V ~ k^z, and
  optionally a slower crossover piece and a flat saturated piece, the number
  of pieces chosen by BIC (margin 6). k0: onset; z: growth exponent; k1: end
  of the fast growth (null when the growth lasts to K); ks: saturation.
* Per combination: k0, z, k1, ks are the medians over runs of each run's own
  fit (the typical run), with <q>_err half the 68% bootstrap interval of the
  median, <q>_iqr the interquartile range over runs, <q>_n the runs where it
  is defined; <q>_mean_fit (+- <q>_mean_fit_se) is the fit of the mean of
  ln V over runs. frac_grew: fraction of runs whose fit rises by >= ln 1.5.
* three_piece: the earlier three-piece fit (tiheap.analysis.stages: flat,
  power law, flat) of the mean of ln V, kept for comparison; its z averages
  the fast growth with the slow merging after it and so depends on K.
* Onset spread: std_log10_k0 and iqr_log10_k0 over the runs that grew.
* R_exponent (sweeps over gamma and seeds with snapshots): the slope of
  ln R against ln k, R = 2 pi / q1 of the seed-averaged S(q) of the
  snapshots, over the fast growth of the mean V; R_z_over_3 is z/3 of that
  fit: with one length scale the two agree (docs/coarsening.md).
* z_mean_V (+- z_mean_V_se), log10_k0_mean_V: the growth-stage fit of the
  arithmetic mean of V over runs (question 3's average), beside the median z
  and z_mean_fit (the mean of ln V). labels: runs whose fit found no
  resolved fast growth (tiheap.analysis.averaging.label_runs); z_resolved
  (+- z_resolved_err, n_resolved): the median z over the resolved runs only.
* Across gamma (gamma an axis with >= 2 values): z_fit, the least-squares
  line z = intercept + slope * gamma of the per-run medians of z;
  log10k0_fit, log10 k0 = intercept + slope * log10 gamma (median k0).
  z_line / log10k0_line: the same lines weighted by the medians' errors,
  with chi^2/dof, its p-value and, where rejected (p < 0.01), the curvature.
* gamma_c, with at least 4 gammas (gamma_c, gamma_c_ci68, gamma_c_model,
  censored): """ + CENSORED_CHANGE_DEFINITION + """\
* gamma_c_k0_at_K (onset): the earlier definition, kept for comparison: """ + \
    ONSET_CHANGE_DEFINITION + """\
* breakdown: the power-law goodness of fit against gamma (above).
* Averages and labels: """ + AVERAGING_DEFINITION + """\
* Undefined values are null.
"""

#: Axis whose values are the members of one ensemble.
SEED_AXIS = "seed"
#: Default number of bootstrap resamples over seeds.
DEFAULT_N_BOOT = 200
#: Resamples for the (refitted) fit of the ensemble mean.
DEFAULT_N_BOOT_MEAN = 40
#: The one-line gamma_c criterion (the whole one is in DEFINITIONS).
GAMMA_C_CRITERION = ("joint change point of the IQR of log10 k0 of the runs that grew and "
                     "of the fraction still flat at K (censored), against gamma (hinge vs "
                     "line vs constant, BIC margin 6)")

_SPREAD_KEYS = ("n_onset", "frac_no_onset", "median_log10_k0", "std_log10_k0", "iqr_log10_k0")


# ---- helpers --------------------------------------------------------------------


def _num(v: Any) -> float:
    """A float, NaN for None or anything not a number (for printing only)."""
    if v is None or isinstance(v, bool):
        return math.nan
    try:
        return float(v)
    except (TypeError, ValueError):
        return math.nan


def _finite(v: Any) -> bool:
    return math.isfinite(_num(v))


def _scalar(v: Any) -> Any:
    """A NumPy scalar as a plain Python value (for JSON and labels)."""
    return v.item() if isinstance(v, np.generic) else v


def _fit_dict(f: Any) -> dict[str, Any]:
    """A GrowthFit or StageFit as a flat dict, None where undefined."""
    if f is None:
        return {"k0": None, "log10_k0": None, "z": None, "k1": None, "ks": None,
                "grew": False, "model": None}
    k0 = f.k0 if f.grew else None
    d = {"k0": k0, "log10_k0": math.log10(k0) if k0 else None, "z": f.z,
         "ks": f.ks, "grew": bool(f.grew), "logV0": float(f.logV0),
         "logVs": float(f.logVs), "n_points": int(f.n_points)}
    if hasattr(f, "k1"):
        d.update(k1=f.k1, z_cross=f.z_cross, model=f.model)
    else:
        d.update(saturated=bool(f.saturated))
    return d


def _estimates(fit: EnsembleFit, names: Sequence[str]) -> dict[str, Any]:
    row: dict[str, Any] = {}
    for q in names:
        e = fit[q]
        row.update({q: e.median, f"{q}_err": e.median_err, f"{q}_iqr": e.iqr,
                    f"{q}_n": e.n_defined, f"{q}_mean_fit": e.mean_fit,
                    f"{q}_mean_fit_se": e.mean_fit_se})
    return row


def _empty_row(coords: dict[str, Any]) -> dict[str, Any]:
    row: dict[str, Any] = {"coords": coords, "n_runs": 0, "n_complete": 0, "n_missing": 0,
                           "missing_runs": [], "n_k": 0, "error": None, "frac_grew": None,
                           "frac_grew_se": None, "model": None, "three_piece": None}
    for q in GROWTH_QUANTITIES:
        row.update({q: None, f"{q}_err": None, f"{q}_iqr": None, f"{q}_n": 0,
                    f"{q}_mean_fit": None, f"{q}_mean_fit_se": None})
    row.update({k: (0 if k == "n_onset" else None) for k in _SPREAD_KEYS})
    row.update(z_mean_V=None, z_mean_V_se=None, log10_k0_mean_V=None, z_resolved=None,
               z_resolved_err=None, n_resolved=0,
               labels={"resolved": 0, "unresolved": [], "no_growth": []})
    row["runs"] = []
    row["_k0_runs"] = []
    row["_fits"] = None
    return row


# ---- a sweep store ---------------------------------------------------------------


def _fit_combination(k: np.ndarray, V: np.ndarray, complete: np.ndarray, run_ids: np.ndarray,
                     seeds: Sequence[Any], coords: dict[str, Any], n_boot: int,
                     seed: int) -> dict[str, Any]:
    """The growth-stage ensemble of one combination's runs (V: (n_seed, n_k))."""
    row = _empty_row(coords)
    listed = run_ids != ""
    row["n_runs"] = int(listed.sum())
    row["n_complete"] = int((complete & listed).sum())
    row["n_missing"] = row["n_runs"] - row["n_complete"]
    row["missing_runs"] = [str(r) for r, c in zip(run_ids, complete, strict=True)
                           if r and not c]
    use = np.flatnonzero(complete & listed)
    runs_out = {i: {"seed": _scalar(seeds[i]), "run_id": str(run_ids[i]),
                    "complete": bool(complete[i])} for i in np.flatnonzero(listed).tolist()}
    row["runs"] = list(runs_out.values())
    if use.size == 0:
        row["error"] = "no complete run"
        return row
    Vu = V[use]
    cols = np.all(np.isfinite(Vu), axis=0)
    kk, Vu = k[cols], Vu[:, cols]
    row["n_k"] = int(kk.size)
    n_mean = min(n_boot, DEFAULT_N_BOOT_MEAN)
    try:
        fit = growth_ensemble(kk, Vu, n_boot=n_boot, n_boot_mean=n_mean, seed=seed)
        three = ensemble_fit(kk, Vu, n_boot=n_mean, seed=seed)
    except ValueError as e:  # too few shakes, V <= 0, ...
        row["error"] = str(e)
        return row
    row.update(_estimates(fit, GROWTH_QUANTITIES))
    row["frac_grew"] = fit.frac_grew
    # Resampling one run always gives it back: no error estimate.
    row["frac_grew_se"] = fit.frac_grew_se if use.size >= 2 else None
    row["model"] = fit.fit.model
    row["three_piece"] = {q: three[q].mean_fit for q in ("k0", "z", "ks")}
    row["three_piece"].update({f"{q}_se": three[q].mean_fit_se for q in ("k0", "z", "ks")})
    avg = z_by_average(kk, Vu, n_boot=n_mean, seed=seed, runs=fit.runs, boot_mean_lnV=False)
    row.update(z_mean_V=avg.z.mean_V, z_mean_V_se=avg.z.mean_V_se,
               log10_k0_mean_V=avg.log10_k0.mean_V, z_resolved=avg.z.median_resolved,
               z_resolved_err=avg.z.median_resolved_err, n_resolved=avg.z.n_resolved)
    ids = [str(run_ids[i]) for i in use.tolist()]
    row["labels"] = {"resolved": len(avg.labels.resolved),
                     "unresolved": [ids[i] for i in avg.labels.unresolved],
                     "no_growth": [ids[i] for i in avg.labels.no_growth]}
    row["_fits"] = (kk, Vu, fit.runs)
    row["_k0_runs"] = [f.k0 if f.grew else None for f in fit.runs]
    row["_K"] = float(kk[-1])
    spread = onset_spread(row["_k0_runs"])
    row.update({name: getattr(spread, name) for name in _SPREAD_KEYS})
    for i, f in zip(use.tolist(), fit.runs, strict=True):
        runs_out[i].update(_fit_dict(f))
    return row


def _analyze_sweep(ds: Any, n_boot: int, seed: int) -> dict[str, Any]:
    dims = [str(d) for d in ds.attrs.get("sweep_axes", [])]
    group_axes = [d for d in dims if d != SEED_AXIS]
    axes = {d: [_scalar(v) for v in ds[d].values] for d in dims}
    run_ids = np.asarray(ds["run_id"].values).astype(str)
    complete = np.asarray(ds["complete"].values, dtype=bool)
    if "V" in ds and ds.sizes.get("k", 0) > 0:
        V = np.asarray(ds["V"].transpose(*dims, "k").values, dtype=np.float64)
        k = np.asarray(ds["k"].values, dtype=np.float64)
    else:  # no complete run at all: no series in the Dataset
        V = np.full(run_ids.shape + (0,), math.nan)
        k = np.zeros(0)
    # Put the seed axis last so each combination is one (n_seed, n_k) block.
    if SEED_AXIS in dims:
        order = [dims.index(d) for d in group_axes] + [dims.index(SEED_AXIS)]
        seeds = axes[SEED_AXIS]
    else:
        order = list(range(len(dims)))
        seeds = [None]
    run_ids = np.transpose(run_ids, order)
    complete = np.transpose(complete, order)
    V = np.transpose(V, order + [len(dims)])
    if SEED_AXIS not in dims:
        run_ids, complete, V = run_ids[..., None], complete[..., None], V[..., None, :]
    shape = tuple(len(axes[d]) for d in group_axes)
    rows = []
    for cell in np.ndindex(*shape):
        coords = {d: axes[d][i] for d, i in zip(group_axes, cell, strict=True)}
        rows.append(_fit_combination(k, V[cell], complete[cell], run_ids[cell], seeds,
                                     coords, n_boot, seed))
    listed = run_ids != ""
    res: dict[str, Any] = {
        "kind": "sweep", "source": str(ds.attrs.get("store", "")), "axes": axes,
        "group_axes": group_axes, "seed_axis": SEED_AXIS if SEED_AXIS in dims else None,
        "n_runs": int(listed.sum()), "n_complete": int((complete & listed).sum()),
        "n_boot": n_boot, "boot_seed": seed, "rows": rows, "gamma_fits": [],
    }
    res["n_missing"] = res["n_runs"] - res["n_complete"]
    res["missing_runs"] = [r for row in rows for r in row["missing_runs"]]
    # Damaged runs are among the missing ones (open_sweep reads them as such).
    if "damage" in ds:
        damage = np.asarray(ds["damage"].values).astype(str)
        res["damaged_runs"] = {str(r): str(d) for r, d in
                               zip(np.asarray(ds["run_id"].values).astype(str).flat,
                                   damage.flat, strict=True) if d}
    else:
        res["damaged_runs"] = {}
    _length_exponents(ds, rows, group_axes)
    if "gamma" in group_axes and len(axes["gamma"]) >= 2:
        res["gamma_fits"] = _gamma_fits(rows, group_axes, axes, n_boot, seed)
    for row in rows:
        del row["_k0_runs"]
        row.pop("_K", None)
        row.pop("_fits", None)
    return res


def _length_exponents(ds: Any, rows: list[dict], group_axes: list[str]) -> None:
    """R = 2 pi / q1's exponent over the fast growth beside z, from the snapshots
    (docs/coarsening.md), for sweeps over gamma and seeds only; None otherwise."""
    for row in rows:
        row.update(R_exponent=None, R_exponent_err=None, R_z_over_3=None)
    if group_axes != ["gamma"] or "snapshots" not in ds:
        return
    try:
        obs, _ = co.snapshot_observables(ds, keep_masses=False)
    except (ValueError, KeyError):
        return
    for row in rows:
        if row["error"] is not None:
            continue
        try:
            g = co.ensemble_coarsening(obs, ds, float(row["coords"]["gamma"]))["R_growth"]
        except (ValueError, KeyError, IndexError):
            continue
        if g["fit"]:
            row.update(R_exponent=g["fit"]["slope"], R_exponent_err=g["fit"]["slope_err"])
        row["R_z_over_3"] = g["z_over_3"]


def _gamma_fits(rows: list[dict], group_axes: list[str], axes: dict, n_boot: int,
                seed: int) -> list[dict[str, Any]]:
    """Trends and gamma_c for each combination of the non-seed axes other than gamma."""
    others = [d for d in group_axes if d != "gamma"]
    out = []
    for cell in np.ndindex(*(len(axes[d]) for d in others)):
        fixed = {d: axes[d][i] for d, i in zip(others, cell, strict=True)}
        sel = sorted((r for r in rows if all(r["coords"][d] == v for d, v in fixed.items())),
                     key=lambda r: float(r["coords"]["gamma"]))
        gammas = [float(r["coords"]["gamma"]) for r in sel]
        entry: dict[str, Any] = {"coords": fixed, "gammas": gammas,
                                 **gamma_trends(gammas, [r["z"] for r in sel],
                                                [r["k0"] for r in sel],
                                                z_err=[r["z_err"] for r in sel],
                                                log10k0_err=[r["log10_k0_err"] for r in sel]),
                                 "gamma_c": None, "gamma_c_ci68": None, "gamma_c_model": None,
                                 "gamma_c_criterion": GAMMA_C_CRITERION, "censored": None,
                                 "gamma_c_k0_at_K": None, "onset": None, "breakdown": None}
        usable = [r for r in sel if r["error"] is None and len(r["_k0_runs"]) >= 2]
        if len(usable) >= 4:
            gu = [float(r["coords"]["gamma"]) for r in usable]
            K = max(r["_K"] for r in usable)
            k0s = [r["_k0_runs"] for r in usable]
            try:
                cc = onset_censored_change(gu, k0s, K, n_boot=n_boot, seed=seed)
                d = to_jsonable(cc)
                d.pop("survival", None)  # the quartiles and fractions are kept
                entry.update(gamma_c=cc.gamma_c, gamma_c_ci68=cc.gamma_c_ci68,
                             gamma_c_model=cc.model, censored=d, gamma_c_verdict=cc.verdict)
            except ValueError as e:
                entry["gamma_c_model"] = f"no change-point fit: {e}"
            try:
                oc = onset_change(gu, k0s, K, n_boot=n_boot, seed=seed)
                entry.update(gamma_c_k0_at_K=oc.gamma_c, onset=to_jsonable(oc))
            except ValueError:
                pass
            try:
                bd = growth_breakdown(gu, None, [r["_fits"][1] for r in usable],
                                      k_by_gamma=[r["_fits"][0] for r in usable],
                                      fits_by_gamma=[r["_fits"][2] for r in usable],
                                      n_boot=n_boot, seed=seed)
                entry["breakdown"] = to_jsonable(bd)
            except ValueError:
                pass
        else:
            entry["gamma_c_model"] = "not fitted: needs at least 4 gammas with 2 or more runs"
        out.append(entry)
    return out


# ---- a single run directory ------------------------------------------------------


def _analyze_run(ds: Any) -> dict[str, Any]:
    attrs = dict(ds.attrs)
    k = np.asarray(ds["k"].values, dtype=np.float64)
    V = np.asarray(ds["V"].values, dtype=np.float64) if "V" in ds else np.full(k.shape, math.nan)
    params = {name: _scalar(attrs[name]) for name in ("L", "gamma", "nbar", "delta", "seed",
                                                      "shakes", "xi") if name in attrs}
    shakes = attrs.get("shakes")
    k_last = int(k[-1]) if k.size else -1
    complete = shakes is not None and k_last >= int(shakes)
    res: dict[str, Any] = {"kind": "run", "source": str(attrs.get("source", "")),
                           "params": params, "k_last": k_last, "complete": bool(complete),
                           "n_missing_shakes": max(0, int(shakes) - k_last) if shakes else 0,
                           "error": None}
    ok = np.isfinite(V)
    res["V0"] = float(V[0]) if k.size and k[0] == 0 else None
    res["V_last"] = float(V[ok][-1]) if ok.any() else None
    fit = three = None
    try:
        fit = fit_growth(k[ok], V[ok])
        three = fit_stages(k[ok], V[ok])
    except ValueError as e:
        res["error"] = str(e)
    res["fit"] = _fit_dict(fit)
    res["three_piece"] = _fit_dict(three)
    return res


# ---- entry points ----------------------------------------------------------------


def analyze(path: str | Path, *, n_boot: int = DEFAULT_N_BOOT, seed: int = 0,
            json_path: str | Path | None = None, write: bool = True) -> dict[str, Any]:
    """Fit a sweep store (per combination, and across gamma) or one run directory.

    Returns the results as a dict (definitions in `DEFINITIONS`; None where
    undefined). With `write` (default) they are also written as strict JSON
    to `json_path`, by default ``analysis.json`` inside the store or run
    directory; the path written is under the key ``json``. A path that is
    neither a store nor a run directory is a UserError.
    """
    from ..sweep.dataset import open_sweep  # lazy: zarr and xarray only when reading

    if n_boot < 0:
        raise UserError(f"the number of bootstrap resamples must be >= 0, got {n_boot}")
    path = Path(path)
    ds = open_sweep(path)
    res = _analyze_run(ds) if "sweep_axes" not in ds.attrs else _analyze_sweep(ds, n_boot, seed)
    res["source"] = str(path)
    res["definitions"] = DEFINITIONS
    res = to_jsonable(res)
    if write:
        out = Path(json_path) if json_path is not None else path / "analysis.json"
        res["json"] = str(out)
        write_json(res, out)
    return res


def _cell(v: Any, width: int, digits: int = 4) -> str:
    """A number right-aligned in `width` characters; '-' where undefined."""
    if isinstance(v, str):
        return f"{v:>{width}}"
    x = _num(v)
    if not math.isfinite(x):
        return f"{'-':>{width}}"
    text = f"{x:.{digits}g}"
    while len(text) > width and digits > 1:  # keep the table's columns aligned
        digits -= 1
        text = f"{x:.{digits}g}"
    return f"{text:>{width}}"


def _line_text(name: str, lf: Mapping[str, Any] | None, x: str) -> str:
    if lf is None:
        return f"  {name}: fewer than two gammas with a value"
    return f"  {name} = " + fit_line(lf, x, digits=4, count="points")


def _wline_text(wl: Mapping[str, Any] | None) -> str:
    if wl is None:
        return "    weighted by the errors: fewer than 3 points with an error"
    p = wl["p_value"]
    text = (f"    weighted by the errors: chi^2/dof = {_num(wl['chi2_dof']):.3g} "
            f"({int(wl['dof'])} dof, p = {_num(p):.2g})")
    if wl["rejected"]:
        text += "; the line is rejected"
        if wl.get("curvature") is not None:
            text += (f", curvature (quadratic's x^2 coefficient) = "
                     f"{_num(wl['curvature']):.3g} +- {_num(wl['curvature_err']):.2g}")
    return text


def format_table(res: Mapping[str, Any]) -> str:
    """A fixed-width text table of `analyze`'s result, one row per combination."""
    lines: list[str] = []
    if res["kind"] == "run":
        p = res["params"]
        f = res["fit"]
        lines.append(f"run {res['source']}: " + ", ".join(f"{k} = {v:g}" if isinstance(
            v, int | float) else f"{k} = {v}" for k, v in p.items()))
        head = ["k_last", "V0", "V_last", "k0", "z", "k1", "ks", "grew"]
        lines.append(" ".join(f"{h:>10}" for h in head))
        vals = [res["k_last"], res["V0"], res["V_last"], f["k0"], f["z"], f["k1"], f["ks"],
                "yes" if f["grew"] else "no"]
        lines.append(" ".join(_cell(v, 10) for v in vals))
        if f.get("model"):
            lines.append(f"stages: flat + {f['model']}")
        if not res["complete"]:
            lines.append(f"incomplete run: {res['n_missing_shakes']} of "
                         f"{p.get('shakes', '?')} shakes missing")
        if res.get("error"):
            lines.append(f"no fit: {res['error']}")
        return "\n".join(lines)

    gax = list(res["group_axes"])
    lines.append(f"sweep {res['source']}: {res['n_complete']} of {res['n_runs']} runs "
                 f"complete; medians over {res['seed_axis'] or 'runs'} of each run's "
                 f"growth-stage fit, +- from {res['n_boot']} bootstrap resamples")
    widths = [max(8, len(a)) for a in gax]
    head = [f"{a:>{w}}" for a, w in zip(gax, widths, strict=True)]
    cols = [("runs", 6), ("k0", 8), ("+-", 7), ("z", 7), ("+-", 7), ("z_meanV", 7), ("k1", 8),
            ("ks", 8), ("grew", 6), ("noFG", 4), ("iqr_lgk0", 8), ("z_3piece", 8),
            ("R_exp", 7), ("z/3", 7)]
    head += [f"{c:>{w}}" for c, w in cols]
    lines.append(" ".join(head))
    lines.append("-" * len(lines[-1]))
    for row in res["rows"]:
        parts = [_cell(row["coords"][a], w) for a, w in zip(gax, widths, strict=True)]
        parts.append(f"{row['n_complete']}/{row['n_runs']}".rjust(6))
        three = row.get("three_piece") or {}
        lab = row.get("labels") or {}
        no_fg = (len(lab.get("unresolved", [])) + len(lab.get("no_growth", []))
                 if row["error"] is None and row["n_complete"] else None)
        vals = (row["k0"], row["k0_err"], row["z"], row["z_err"], row.get("z_mean_V"),
                row["k1"], row["ks"], row["frac_grew"], no_fg, row["iqr_log10_k0"],
                three.get("z"), row.get("R_exponent"), row.get("R_z_over_3"))
        for (name, w), v in zip(cols[1:], vals, strict=True):
            parts.append(_cell(v, w, 3 if name in ("+-", "grew") else 4))
        text = " ".join(parts)
        if row.get("error"):
            text += f"   ({row['error']})"
        lines.append(text)
    labelled = [(row, row.get("labels") or {}) for row in res["rows"]]
    labelled = [(row, lab) for row, lab in labelled
                if lab.get("unresolved") or lab.get("no_growth")]
    if labelled:
        lines.append("")
        lines.append("runs whose fit finds no fast-growth stage (noFG; z_res leaves them out):")
        for row, lab in labelled:
            where = ", ".join(f"{a} = {row['coords'][a]:g}" if isinstance(row["coords"][a], (
                int, float)) else f"{a} = {row['coords'][a]}" for a in gax)
            zr = (f"z_res = {_num(row.get('z_resolved')):.4g} over {row.get('n_resolved', 0)}"
                  if _finite(row.get("z_resolved")) else "z_res: none")
            parts = []
            if lab.get("unresolved"):
                parts.append("growth to K, end not seen: " + ", ".join(lab["unresolved"]))
            if lab.get("no_growth"):
                parts.append("never grew: " + ", ".join(lab["no_growth"]))
            lines.append(f"  {where}: {zr}; " + "; ".join(parts))
    for gf in res.get("gamma_fits", []):
        where = ", ".join(f"{a} = {v:g}" for a, v in gf["coords"].items())
        lines.append("")
        lines.append("across gamma" + (f" at {where}" if where else "") + ":")
        lines.append(_line_text("z", gf["z_fit"], "gamma"))
        lines.append(_wline_text(gf.get("z_line")))
        lines.append(_line_text("log10 k0", gf["log10k0_fit"], "log10 gamma"))
        lines.append(_wline_text(gf.get("log10k0_line")))
        cc = gf.get("censored")
        if cc is not None:
            lines.append(f"  {gf.get('gamma_c_verdict')}")
            flat = ", ".join(f"{g:g}: {round(f * n)}/{n}" for g, f, n in
                             zip(cc["gammas"], cc["frac_flat"], cc["n_runs"], strict=True))
            lines.append(f"    runs still flat at K = {cc['K']:g} (censored), by gamma: {flat}")
            sp = ", ".join(f"{g:g}: " + ("-" if v is None else f"{v:.3g}")
                           for g, v in zip(cc["gammas"], cc["spread"], strict=True))
            lines.append(f"    IQR of log10 k0 of the runs that grew: {sp}")
        else:
            lines.append(f"  gamma_c: none ({gf['gamma_c_model']})")
        lines.append(f"    ({gf['gamma_c_criterion']})")
        if gf.get("onset") is not None:
            old = gf["gamma_c_k0_at_K"]
            lines.append("  earlier definition (flat runs as k0 = K): " +
                         (f"gamma_c = {old:.4g}" if old is not None
                          else f"none ({gf['onset']['model']})"))
        bd = gf.get("breakdown")
        if bd is not None:
            for key, name in (("rms_change", "RMS residual of the growth piece"),
                              ("z_change", "IQR of z over runs")):
                c = bd.get(key)
                if c is not None:
                    txt = (f"change at gamma = {c['gamma_c']:.4g}" if c["gamma_c"] is not None
                           else f"no change ({c['model']})")
                    lines.append(f"  power law, {name}: {txt}")
    if res["n_missing"]:
        lines.append("")
        n_bad = len(res.get("damaged_runs", {}))
        bad = f"; {n_bad} of them damaged, see `tiheap verify`" if n_bad else ""
        lines.append(f"{res['n_missing']} of {res['n_runs']} runs missing or incomplete "
                     f"(not fitted{bad})")
    return "\n".join(lines)


def analyze_command(path: str | Path, json_path: str | Path | None = None,
                    n_boot: int = DEFAULT_N_BOOT) -> int:
    """What `python -m tiheap analyze` does: fit, print the table, write the JSON.

    A damaged run is one line on stderr (``tiheap: warning: run ... is
    damaged (...)``), not Python's two-line warning format.
    """
    from ..sweep.dataset import DamagedRunWarning  # lazy: as in `analyze`

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", DamagedRunWarning)
        res = analyze(path, n_boot=n_boot, json_path=json_path)
    for w in caught:
        if issubclass(w.category, DamagedRunWarning):
            print(f"tiheap: warning: {w.message}", file=sys.stderr)
        else:
            warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
    print(format_table(res))
    print(f"\nresults in {res['json']}")
    return 0
