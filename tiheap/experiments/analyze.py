"""`python -m tiheap analyze STORE`: the stage fits of a sweep store or of one run.

Pure NumPy on top of `tiheap.sweep.dataset.open_sweep` and `tiheap.analysis`;
importing this module or calling `analyze` never imports Taichi,
tiheap.simulation, tiheap.state or tiheap.kernels.

Definitions (the same as `tiheap.experiments.reproduce`, which imports
`gamma_trends` from here):

* A *combination* is one value of every sweep axis except ``seed``; its runs
  are the seeds. Only complete runs are fitted, over the shakes k at which
  every one of them has a finite V; missing, incomplete or damaged runs are
  counted (``n_missing``) and listed, never fitted (``damaged_runs`` says
  what is wrong with each damaged one).
* Ensemble stage fit (`tiheap.analysis.ensemble_fit`): the piecewise-linear
  fit of the seed-mean of ln V on ln k (k >= 1; flat, V ~ k^z, flat) gives
  k0, z and ks; ``*_se`` are bootstrap standard errors over seeds (``n_boot``
  resamples, NumPy ``default_rng(seed)``); ``frac_grew`` is the fraction of
  runs whose own fit grew (fitted rise of ln V >= ln 1.5), ``frac_grew_se``
  its binomial standard error. Undefined values (no growth, no saturation;
  every error of a combination with a single complete run) are NaN.
* Spread of the onset (`tiheap.analysis.predictability.onset_spread`):
  ``std_log10_k0`` is the sample standard deviation (ddof = 1) of log10 k0
  over the runs that grew (NaN with fewer than two); also its IQR and median.
* Across gamma, when gamma is an axis with at least two values, for each
  combination of the other non-seed axes: ``z_fit`` is the least-squares
  line z = intercept + slope * gamma over the gammas whose ensemble z is
  defined; ``log10k0_fit`` the line log10 k0 = intercept + slope * log10
  gamma; both with standard errors and R^2 (`tiheap.analysis.linear_fit`;
  NaN with fewer than two points). ``gamma_c`` is the smallest gamma above
  which std_log10_k0 stays above `SPREAD_THRESHOLD` dex at every larger
  sampled gamma, interpolated linearly (`critical_gamma`); NaN when the data
  do not bracket it.
* A single run directory: `fit_stages` of its V(k).
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from ..analysis import StageFit, ensemble_fit, fit_stages, linear_fit
from ..analysis.predictability import OnsetSpread, critical_gamma, onset_spread
from ..errors import UserError
from .reproduce import SPREAD_THRESHOLD, _finite, _jsonable

__all__ = ["SPREAD_THRESHOLD", "analyze", "analyze_command", "format_table", "gamma_trends"]

#: The definitions paragraph of this docstring (also written into analysis.json).
_DEFINITIONS = (__doc__ or "").partition("`gamma_trends` from here):")[2].strip()
#: Axis whose values are the members of one ensemble.
SEED_AXIS = "seed"
#: Default number of bootstrap resamples over seeds.
DEFAULT_N_BOOT = 200

_NAN = math.nan
_FIT_KEYS = ("k0", "log10_k0", "z", "ks")
_LINE_KEYS = ("slope", "intercept", "slope_err", "intercept_err", "r2", "n")
_SPREAD_KEYS = ("n_onset", "frac_no_onset", "median_log10_k0", "std_log10_k0", "iqr_log10_k0")


def gamma_c_criterion(threshold: float = SPREAD_THRESHOLD) -> str:
    """The sentence that states the gamma_c criterion (as in report.json)."""
    return (f"smallest gamma above which std(log10 k0) across seeds stays > {threshold} dex "
            f"(NaN: not reached in the gammas sampled)")


def gamma_trends(gammas: Sequence[float], fits: Sequence[Mapping[str, Any]],
                 spread_std: ArrayLike, threshold: float = SPREAD_THRESHOLD) -> dict[str, Any]:
    """z(gamma), log10 k0 vs log10 gamma, and gamma_c from per-gamma ensemble fits.

    gammas: the distinct gamma values; fits: one `ensemble_fit`-like mapping
    per gamma (keys ``z`` and ``k0``, NaN or None where undefined);
    spread_std: std(log10 k0) across seeds at each gamma (same order).

    Returns ``z_fit`` (the `LinearFit` of z on gamma, as a dict) and
    ``log10k0_fit`` (log10 k0 on log10 gamma), each only when at least two
    gammas have the value defined, ``gamma_c`` (`critical_gamma` of the spread
    with `threshold`, NaN when not bracketed) and ``gamma_c_criterion``.
    """
    g = [float(x) for x in gammas]
    if len(fits) != len(g):
        raise ValueError("one fit per gamma is needed")
    res: dict[str, Any] = {}
    zg = [(a, float(f["z"])) for a, f in zip(g, fits, strict=True) if _finite(f.get("z"))]
    if len(zg) >= 2:
        res["z_fit"] = _jsonable(linear_fit(np.array([a for a, _ in zg]),
                                            np.array([b for _, b in zg])))
    kg = [(a, float(f["k0"])) for a, f in zip(g, fits, strict=True) if _finite(f.get("k0"))]
    if len(kg) >= 2:
        res["log10k0_fit"] = _jsonable(linear_fit(np.log10([a for a, _ in kg]),
                                                  np.log10([b for _, b in kg])))
    std = np.asarray(spread_std, dtype=np.float64)
    res["gamma_c"] = float(critical_gamma(np.array(g, dtype=np.float64), std, threshold))
    res["gamma_c_criterion"] = gamma_c_criterion(threshold)
    return res


# ---- helpers --------------------------------------------------------------------


def _num(v: Any) -> float:
    """A float, NaN for None or anything not a finite-or-infinite number."""
    if v is None or isinstance(v, bool):
        return _NAN
    try:
        return float(v)
    except (TypeError, ValueError):
        return _NAN


def _scalar(v: Any) -> Any:
    """A NumPy scalar as a plain Python value (for JSON and labels)."""
    return v.item() if isinstance(v, np.generic) else v


def _nan_line() -> dict[str, float]:
    return {k: (0 if k == "n" else _NAN) for k in _LINE_KEYS}


def _stage_dict(f: StageFit | None) -> dict[str, Any]:
    """A StageFit as a flat dict, NaN where undefined."""
    if f is None:
        return {"k0": _NAN, "log10_k0": _NAN, "z": _NAN, "ks": _NAN, "grew": False,
                "saturated": False, "logV0": _NAN, "logVs": _NAN, "rss": _NAN, "n_points": 0}
    k0 = _num(f.k0)
    return {"k0": k0, "log10_k0": math.log10(k0) if k0 > 0 else _NAN, "z": _num(f.z),
            "ks": _num(f.ks), "grew": bool(f.grew), "saturated": bool(f.saturated),
            "logV0": float(f.logV0), "logVs": float(f.logVs), "rss": float(f.rss),
            "n_points": int(f.n_points)}


def _empty_row(coords: dict[str, Any]) -> dict[str, Any]:
    row: dict[str, Any] = {"coords": coords, "n_runs": 0, "n_complete": 0, "n_missing": 0,
                           "missing_runs": [], "n_k": 0, "error": None}
    for name in _FIT_KEYS:
        row[name] = _NAN
        row[f"{name}_se"] = _NAN
        row[f"runs_{name}_mean"] = _NAN
        row[f"runs_{name}_sem"] = _NAN
    row.update(frac_grew=_NAN, frac_grew_se=_NAN, saturated=False, grew=False)
    row.update({k: (0 if k == "n_onset" else _NAN) for k in _SPREAD_KEYS})
    row["runs"] = []
    return row


# ---- a sweep store ---------------------------------------------------------------


def _fit_combination(k: np.ndarray, V: np.ndarray, complete: np.ndarray, run_ids: np.ndarray,
                     seeds: Sequence[Any], coords: dict[str, Any], n_boot: int,
                     seed: int) -> dict[str, Any]:
    """The ensemble fit and onset spread of one combination's runs (V: (n_seed, n_k))."""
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
    try:
        fit = ensemble_fit(kk, Vu, n_boot=n_boot, seed=seed)
    except ValueError as e:  # too few shakes, V <= 0, ...
        row["error"] = str(e)
        return row
    for name in _FIT_KEYS:
        row[name] = float(fit[name])
        row[f"{name}_se"] = float(fit[f"{name}_se"])
        row[f"runs_{name}_mean"] = float(fit[f"runs_{name}_mean"])
        row[f"runs_{name}_sem"] = float(fit[f"runs_{name}_sem"])
    row["frac_grew"] = float(fit["frac_grew"])
    row["frac_grew_se"] = float(fit["frac_grew_se"])
    if use.size < 2:  # resampling one run always gives it back: no error estimate
        for key in [f"{name}_se" for name in _FIT_KEYS] + ["frac_grew_se"]:
            row[key] = _NAN
    row["grew"] = bool(fit["fit"].grew)
    row["saturated"] = bool(fit["fit"].saturated)
    spread: OnsetSpread = onset_spread(list(fit["runs"]))
    row.update({name: getattr(spread, name) for name in _SPREAD_KEYS})
    for i, f in zip(use.tolist(), fit["runs"], strict=True):
        runs_out[i].update(_stage_dict(f))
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
        V = np.full(run_ids.shape + (0,), _NAN)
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
        "n_boot": n_boot, "boot_seed": seed, "spread_threshold": SPREAD_THRESHOLD,
        "rows": rows, "gamma_fits": [],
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
    if "gamma" in group_axes and len(axes["gamma"]) >= 2:
        res["gamma_fits"] = _gamma_fits(rows, group_axes, axes)
    return res


def _gamma_fits(rows: list[dict], group_axes: list[str], axes: dict) -> list[dict[str, Any]]:
    """gamma_trends for each combination of the non-seed axes other than gamma."""
    others = [d for d in group_axes if d != "gamma"]
    out = []
    for cell in np.ndindex(*(len(axes[d]) for d in others)):
        fixed = {d: axes[d][i] for d, i in zip(others, cell, strict=True)}
        sel = sorted((r for r in rows if all(r["coords"][d] == v for d, v in fixed.items())),
                     key=lambda r: float(r["coords"]["gamma"]))
        gammas = [float(r["coords"]["gamma"]) for r in sel]
        tr = gamma_trends(gammas, sel, [r["std_log10_k0"] for r in sel])
        out.append({"coords": fixed, "gammas": gammas,
                    "z_fit": tr.get("z_fit", _nan_line()),
                    "log10k0_fit": tr.get("log10k0_fit", _nan_line()),
                    "gamma_c": tr["gamma_c"], "gamma_c_criterion": tr["gamma_c_criterion"]})
    return out


# ---- a single run directory ------------------------------------------------------


def _analyze_run(ds: Any) -> dict[str, Any]:
    attrs = dict(ds.attrs)
    k = np.asarray(ds["k"].values, dtype=np.float64)
    V = np.asarray(ds["V"].values, dtype=np.float64) if "V" in ds else np.full(k.shape, _NAN)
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
    res["V0"] = float(V[0]) if k.size and k[0] == 0 else _NAN
    res["V_last"] = float(V[ok][-1]) if ok.any() else _NAN
    try:
        fit: StageFit | None = fit_stages(k[ok], V[ok])
    except ValueError as e:
        res["error"] = str(e)
        fit = None
    res["fit"] = _stage_dict(fit)
    return res


# ---- entry points ----------------------------------------------------------------


def analyze(path: str | Path, *, n_boot: int = DEFAULT_N_BOOT, seed: int = 0,
            json_path: str | Path | None = None, write: bool = True) -> dict[str, Any]:
    """Fit a sweep store (per combination, and across gamma) or one run directory.

    Returns the results as a dict (definitions in the module docstring; NaN
    where undefined). With `write` (default) they are also written as JSON to
    `json_path`, by default ``analysis.json`` inside the store or run
    directory; the path written is under the key ``json``. A path that is
    neither a store nor a run directory is a UserError.
    """
    from ..sweep.dataset import open_sweep

    if n_boot < 0:
        raise UserError(f"the number of bootstrap resamples must be >= 0, got {n_boot}")
    path = Path(path)
    ds = open_sweep(path)
    res = _analyze_run(ds) if "sweep_axes" not in ds.attrs else _analyze_sweep(ds, n_boot, seed)
    res["source"] = str(path)
    res["definitions"] = _DEFINITIONS
    if write:
        out = Path(json_path) if json_path is not None else path / "analysis.json"
        res["json"] = str(out)
        write_json(res, out)
    return res


def write_json(res: Mapping[str, Any], path: str | Path) -> Path:
    """Write `res` as JSON (NaN written as NaN, as in report.json); returns the path."""
    path = Path(path)
    if path.parent != Path(""):
        path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(_jsonable(dict(res)), indent=1, allow_nan=True))
    tmp.replace(path)
    return path


def _cell(v: Any, width: int, digits: int = 4) -> str:
    """A number right-aligned in `width` characters; 'nan' where undefined."""
    if isinstance(v, str):
        return f"{v:>{width}}"
    x = _num(v)
    if not math.isfinite(x):
        return f"{'nan':>{width}}"
    return f"{x:>{width}.{digits}g}"


def _line_text(name: str, lf: Mapping[str, Any], x: str) -> str:
    def pm(a: Any, b: Any) -> str:
        s = f"{_num(a):.4g}"
        return s + (f" +- {_num(b):.2g}" if _finite(b) else "")

    return (f"  {name} = ({pm(lf['slope'], lf['slope_err'])}) {x} + "
            f"({pm(lf['intercept'], lf['intercept_err'])}), R^2 = {_num(lf['r2']):.4g}, "
            f"{int(lf['n'])} points")


def format_table(res: Mapping[str, Any]) -> str:
    """A fixed-width text table of `analyze`'s result, one row per combination."""
    lines: list[str] = []
    if res["kind"] == "run":
        p = res["params"]
        f = res["fit"]
        lines.append(f"run {res['source']}: " + ", ".join(f"{k} = {v:g}" if isinstance(
            v, int | float) else f"{k} = {v}" for k, v in p.items()))
        head = ["k_last", "V0", "V_last", "k0", "z", "ks", "grew", "saturated"]
        lines.append(" ".join(f"{h:>10}" for h in head))
        vals = [res["k_last"], res["V0"], res["V_last"], f["k0"], f["z"], f["ks"],
                "yes" if f["grew"] else "no", "yes" if f["saturated"] else "no"]
        lines.append(" ".join(_cell(v, 10) for v in vals))
        if not res["complete"]:
            lines.append(f"incomplete run: {res['n_missing_shakes']} of "
                         f"{p.get('shakes', '?')} shakes missing")
        if res.get("error"):
            lines.append(f"no fit: {res['error']}")
        return "\n".join(lines)

    gax = list(res["group_axes"])
    lines.append(f"sweep {res['source']}: {res['n_complete']} of {res['n_runs']} runs "
                 f"complete, ensemble fits over {res['seed_axis'] or 'runs'} "
                 f"({res['n_boot']} bootstrap resamples)")
    widths = [max(8, len(a)) for a in gax]
    head = [f"{a:>{w}}" for a, w in zip(gax, widths, strict=True)]
    cols = [("runs", 6), ("k0", 9), ("+-", 8), ("z", 8), ("+-", 8), ("ks", 9), ("+-", 8),
            ("grew", 6), ("sd_lgk0", 8)]
    head += [f"{c:>{w}}" for c, w in cols]
    lines.append(" ".join(head))
    lines.append("-" * len(lines[-1]))
    for row in res["rows"]:
        parts = [_cell(row["coords"][a], w) for a, w in zip(gax, widths, strict=True)]
        parts.append(f"{row['n_complete']}/{row['n_runs']}".rjust(6))
        for (name, w), v in zip(cols[1:], (row["k0"], row["k0_se"], row["z"], row["z_se"],
                                           row["ks"], row["ks_se"], row["frac_grew"],
                                           row["std_log10_k0"]), strict=True):
            parts.append(_cell(v, w, 3 if name in ("+-", "grew") else 4))
        text = " ".join(parts)
        if row.get("error"):
            text += f"   ({row['error']})"
        lines.append(text)
    for gf in res.get("gamma_fits", []):
        where = ", ".join(f"{a} = {v:g}" for a, v in gf["coords"].items())
        lines.append("")
        lines.append("across gamma" + (f" at {where}" if where else "") + ":")
        lines.append(_line_text("z", gf["z_fit"], "gamma"))
        lines.append(_line_text("log10 k0", gf["log10k0_fit"], "log10 gamma"))
        gc = gf["gamma_c"]
        lines.append(f"  gamma_c = {gc:.4g}" if math.isfinite(gc) else "  gamma_c = nan")
        lines.append(f"    ({gf['gamma_c_criterion']})")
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
    import sys
    import warnings

    from ..sweep.dataset import DamagedRunWarning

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

