"""The answers as functions of the readings the model text leaves open (issue #17 item 4).

MODEL.md fixes neither the initial thickness nbar ("a thin layer") nor the
grain diameter d that turns the physical hop scale into lattice units
(xi = 5.959 mm / d). This module takes sweep stores over (xi, nbar, gamma,
seed) and the depinning scans of `depinning_map`, and gives at every
(nbar, xi) point the answers of questions 2-6:

* ``z_slope``, ``z_intercept``: the least-squares line z = intercept +
  slope gamma through the per-run median z at gamma = 6..14 (`Z_GAMMAS`),
  with chi^2 per degree of freedom of the medians' errors, p and the
  curvature; the same line through the z of the arithmetic mean of V
  (question 3's average) beside it;
* ``k0_10``: the median onset at gamma = 10 (`K0_GAMMA`);
* ``gamma_c``: `tiheap.analysis.predictability` over every gamma of the
  point (runs that never grew within K are censored, not k0 = K), or none
  with the largest gamma looked at;
* ``depin_slope``: d ln gamma_0 / d ln nbar over nbar = 0.5-3 by the
  "mobile" criterion (and "heaps" beside it); it depends on xi only.

Every fit is cut at `MAP_K` shakes, so stores run longer (the default
reading's, K = 80) enter the map like the others. The map is pure NumPy on
saved series (no Taichi): `build_map` reads stores, `write_map` writes
map.json, map.md and the heat maps. map.json records the runs' L and seeds,
which `calibrate --verify` runs again at a reading (`make_point` turns those
runs into a point the way `build_map` does).
"""

from __future__ import annotations

import argparse
import json
import math
import warnings
from collections.abc import Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from ..analysis import growth_ensemble
from ..analysis.censored import onset_censored_change
from ..analysis.fits import linear_fit, weighted_line_fit
from ..analysis.growth import fit_growth
from ..output.jsonio import write_json
from ..params import XI_PHYSICAL_MM as XI_MM

#: gammas of the z(gamma) line (question 4).
Z_GAMMAS = (6.0, 8.0, 10.0, 12.0, 14.0)
#: gamma of the onset answer (question 5 at one gamma).
K0_GAMMA = 10.0
#: every fit of the map is cut at this many shakes.
MAP_K = 60
#: a z(gamma) line needs this many gammas where z is defined (two give no error).
MIN_LINE_GAMMAS = 3
#: the answers a map point gives (and `calibrate` can be given).
ANSWERS = ("z_slope", "z_intercept", "k0_10", "gamma_c", "depin_slope")


def grain_diameter(xi: float) -> float:
    """Grain diameter in mm that gives hop scale xi (lattice units)."""
    return XI_MM / xi


def _runs(ds: Any, K: int) -> tuple[np.ndarray, dict[tuple[float, float], dict[float, np.ndarray]]]:
    """k (0..K) and, per (xi, nbar), the complete runs' V at each gamma (n_runs, K + 1)."""
    k = ds["k"].values
    keep = k <= K
    V = ds["V"].transpose("xi", "nbar", "gamma", "seed", "k").values[..., keep]
    out: dict[tuple[float, float], dict[float, np.ndarray]] = {}
    for a, xi in enumerate(ds["xi"].values):
        for b, nb in enumerate(ds["nbar"].values):
            per = {}
            for c, g in enumerate(ds["gamma"].values):
                v = V[a, b, c]
                ok = np.isfinite(v).all(axis=1)
                if ok.any():
                    per[float(g)] = v[ok]
            if per:
                out[(float(xi), float(nb))] = per
    return k[keep], out


def load_points(stores: Sequence[str | Path], K: int = MAP_K):
    """Merge stores over (xi, nbar): k and {(xi, nbar): {gamma: V runs}}.

    A store without an xi or nbar axis takes the value from its base
    parameters. A store shorter than K is refused (the map would mix K).
    """
    from ..sweep.dataset import open_sweep

    points: dict[tuple[float, float], dict[float, np.ndarray]] = {}
    k_ref = None
    for s in stores:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            ds = open_sweep(s)
        for name in ("xi", "nbar"):
            if name not in ds.dims:
                ds = ds.expand_dims({name: [float(_base(ds).get(name, _default(name)))]})
        if int(ds["k"].values.max()) < K:
            raise ValueError(f"{s}: runs of {int(ds['k'].values.max())} shakes, the map "
                             f"needs {K}")
        k, pts = _runs(ds, K)
        k_ref = k if k_ref is None else k_ref
        for key, per in pts.items():
            points.setdefault(key, {}).update(per)
    if k_ref is None:
        raise ValueError("no stores given")
    return k_ref, points


def _base(ds: Any) -> dict[str, Any]:
    """The base parameters of an opened store: `open_sweep` puts them in its attrs
    (older readers kept them, JSON-encoded, under attrs["base_params"])."""
    b = ds.attrs.get("base_params")
    if isinstance(b, str):
        return json.loads(b)
    return b if isinstance(b, dict) else dict(ds.attrs)


def store_settings(stores: Sequence[str | Path]) -> dict[str, Any]:
    """What the map's runs were: the lattice sides L, the seeds and the shakes of the
    stores (sorted, each value once), so `calibrate --verify` can run the model as
    the map did."""
    from ..sweep.dataset import open_sweep

    Ls, seeds, shakes = set(), set(), set()
    for s in stores:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            ds = open_sweep(s)
        base = _base(ds)
        for name, acc in (("L", Ls), ("seed", seeds), ("shakes", shakes)):
            if name in ds.dims:
                acc.update(int(v) for v in ds[name].values)
            elif name in base:
                acc.add(int(base[name]))
    return {"L": sorted(Ls), "seeds": sorted(seeds), "shakes": sorted(shakes)}


def _default(name: str) -> float:
    from ..params import Params

    return float(getattr(Params(), name))


#: an error bar is never taken smaller than this (z is not known better than 0.01).
Z_ERR_FLOOR = 0.01


def _line_fit(x: np.ndarray, y: np.ndarray, se: np.ndarray | None) -> dict[str, Any] | None:
    """The z(gamma) line: slope and intercept by ordinary least squares (each gamma
    counts alike, as a line drawn through the points would; errors from the
    residuals, so a curved z(gamma) widens them), and, with the points' errors,
    chi^2 / dof, p, `rejected` and the curvature of the weighted fit
    (`tiheap.analysis.fits.weighted_line_fit`). When the line is rejected the
    weighted slope depends on the weights, so it is not the one quoted."""
    if x.size < 2:
        return None
    f = linear_fit(x, y)
    out = {"slope": f.slope, "intercept": f.intercept, "slope_se": f.slope_err,
           "intercept_se": f.intercept_err, "n": int(x.size)}
    if se is not None and x.size >= 3:
        se = np.where(np.isfinite(se) & (se > Z_ERR_FLOOR), se, Z_ERR_FLOOR)
        w = asdict(weighted_line_fit(x, y, se))
        out |= {k: w[k] for k in ("chi2_dof", "p_value", "rejected", "curvature",
                                  "curvature_err")}
        out["weighted_slope"] = w["slope"]
    return out


def point_answers(k: np.ndarray, by_gamma: dict[float, np.ndarray], *,
                  n_boot: int = 100, seed: int = 0) -> dict[str, Any]:
    """Every answer of one (nbar, xi) point from its runs (module docstring)."""
    K = int(k.max())
    rows = []
    k0_by_gamma, gammas = [], []
    for g in sorted(by_gamma):
        Vr = by_gamma[g]
        fit = growth_ensemble(k, Vr, n_boot=n_boot, n_boot_mean=0, seed=seed)
        z = fit["z"]
        k0 = fit["k0"]
        resolved = [bool(f.grew and f.z is not None) for f in fit.runs]
        mean_fit = fit_growth(k[1:], Vr[:, 1:].mean(axis=0))
        rows.append({
            "gamma": g, "n_runs": int(Vr.shape[0]), "frac_grew": fit.frac_grew,
            "n_no_growth": int(len(resolved) - sum(resolved)),
            "z_median": z.median, "z_err": z.median_err, "z_iqr": z.iqr,
            "k0_median": k0.median, "k0_err": k0.median_err,
            "z_meanV": mean_fit.z if mean_fit.grew else None,
            "k0_meanV": mean_fit.k0 if mean_fit.grew else None,
        })
        k0_by_gamma.append([f.k0 if f.grew else None for f in fit.runs])
        gammas.append(g)
    res: dict[str, Any] = {"K": K, "gammas": rows}
    zr = [r for r in rows if r["gamma"] in Z_GAMMAS and r["z_median"] is not None]
    if len(zr) >= MIN_LINE_GAMMAS:
        x = np.array([r["gamma"] for r in zr])
        se = np.array([r["z_err"] if r["z_err"] else math.nan for r in zr])
        res["z_line"] = _line_fit(x, np.array([r["z_median"] for r in zr]), se)
    zm = [r for r in rows if r["gamma"] in Z_GAMMAS and r["z_meanV"] is not None]
    if len(zm) >= MIN_LINE_GAMMAS:
        res["z_line_meanV"] = _line_fit(np.array([r["gamma"] for r in zm]),
                                        np.array([r["z_meanV"] for r in zm]), None)
    r10 = [r for r in rows if r["gamma"] == K0_GAMMA]
    res["k0_10"] = ({"value": r10[0]["k0_median"], "err": r10[0]["k0_err"]} if r10
                    else None)
    if len(gammas) >= 4:
        try:
            c = onset_censored_change(gammas, k0_by_gamma, K, n_boot=n_boot, seed=seed)
            res["gamma_c"] = {k: v for k, v in asdict(c).items() if k != "survival"} | {
                "verdict": c.verdict}
        except ValueError as e:
            res["gamma_c"] = {"error": str(e)}
    else:  # not measured: not "none found" (calibrate reads that as censored)
        res["gamma_c"] = {"error": f"{len(gammas)} gamma(s); the change point needs 4"}
    return res


def make_point(k: np.ndarray, by_gamma: dict[float, np.ndarray], xi: float, nbar: float, *,
               n_boot: int = 100, seed: int = 0, depin: dict[str, Any] | None = None
               ) -> dict[str, Any]:
    """One map point: `point_answers` of its runs, its reading, the depinning slopes
    given (``{"depin_slope": ..., "depin_slope_heaps": ...}``) and `answers` (the
    (value, err) of every ANSWERS name, None where undefined)."""
    a = point_answers(k, by_gamma, n_boot=n_boot, seed=seed)
    a |= dict(depin or {})
    a |= {"xi": float(xi), "nbar": float(nbar), "grain_diameter_mm": grain_diameter(xi)}
    a["answers"] = {n: dict(zip(("value", "err"), _value(a, n), strict=True))
                    for n in ANSWERS}
    return a


def _value(a: Any, name: str) -> tuple[float | None, float | None]:
    """(value, error) of one answer of a point's result, None where undefined."""
    if name in ("z_slope", "z_intercept"):
        f = a.get("z_line")
        if not f:
            return None, None
        key = "slope" if name == "z_slope" else "intercept"
        return f.get(key), f.get(key + "_se")
    if name == "k0_10":
        v = a.get("k0_10") or {}
        return v.get("value"), v.get("err")
    if name == "gamma_c":
        v = a.get("gamma_c") or {}
        if v.get("gamma_c") is None:
            return None, None
        # A corner between two sampled gammas is not known better than half their
        # spacing, however tight its bootstrap interval (the data do not move it).
        ci = v.get("gamma_c_ci68")
        gs = np.asarray(v.get("gammas", ()), dtype=float)
        half = 0.5 * float(np.min(np.diff(gs))) if gs.size >= 2 else 0.0
        return v["gamma_c"], max(0.5 * (ci[1] - ci[0]) if ci else 0.0, half)
    if name == "depin_slope":
        v = a.get("depin_slope") or {}
        return v.get("slope"), v.get("slope_se")
    raise KeyError(name)


def depinning_slopes(path: str | Path | None) -> dict[tuple[float, str, int], dict[str, Any]]:
    """{(xi, criterion, K): slope over the whole nbar range} from depinning_map.json."""
    if path is None or not Path(path).exists():
        return {}
    out = {}
    for r in json.loads(Path(path).read_text()):
        if r["slopes"]:
            out[(float(r["xi"]), r["criterion"], int(r["K"]))] = r["slopes"][0]
    return out


def build_map(stores: Sequence[str | Path], depinning: str | Path | None = None, *,
              K: int = MAP_K, n_boot: int = 100, seed: int = 0,
              depin_K: dict[str, int] | None = None) -> dict[str, Any]:
    """The map: one entry per (xi, nbar) with its answers (module docstring)."""
    depin_K = depin_K or {"mobile": 10, "heaps": 30}
    k, pts = load_points(stores, K)
    dep = depinning_slopes(depinning)
    points = []
    for (xi, nb) in sorted(pts):
        extra = {}
        for crit, Kd in depin_K.items():
            s = dep.get((xi, crit, Kd))
            if s:
                extra["depin_slope" if crit == "mobile" else "depin_slope_heaps"] = \
                    depin_slope_entry(s, Kd)
        points.append(make_point(k, pts[(xi, nb)], xi, nb, n_boot=n_boot, seed=seed,
                                 depin=extra))
    runs = store_settings(stores)
    return {"K": K, "z_gammas": list(Z_GAMMAS), "k0_gamma": K0_GAMMA,
            "answers": list(ANSWERS), "points": points,
            # The runs behind the map (what `calibrate --verify` runs by default).
            "L": runs["L"][0] if len(runs["L"]) == 1 else runs["L"], "seeds": runs["seeds"],
            "depin_K": dict(depin_K)}


def depin_slope_entry(s: dict[str, Any], K: int) -> dict[str, Any]:
    """A point's depinning slope from one `depinning_map.slopes` entry."""
    m = s["measured"]
    return {"slope": m["slope"], "slope_se": m.get("slope_se"),
            "mean_field": s["mean_field"]["slope"], "nbar_range": s["nbar_range"], "K": K}


def grid(m: dict[str, Any], name: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """nbar (n,), xi (m,), value and error (m, n) of one answer; NaN where undefined.

    Only the rectangular part of the map: the nbar present at every xi (extra
    points along one line, such as the default reading's, are in the table)."""
    xis = sorted({p["xi"] for p in m["points"]})
    nbs = sorted(set.intersection(*({p["nbar"] for p in m["points"] if p["xi"] == x}
                                    for x in xis)))
    m = {"points": [p for p in m["points"] if p["nbar"] in nbs]}
    val = np.full((len(xis), len(nbs)), np.nan)
    err = np.full_like(val, np.nan)
    for p in m["points"]:
        a = p["answers"][name]
        i, j = xis.index(p["xi"]), nbs.index(p["nbar"])
        if a["value"] is not None:
            val[i, j] = a["value"]
        if a["err"] is not None:
            err[i, j] = a["err"]
    return np.array(nbs), np.array(xis), val, err


def _fmt(v: Any, e: Any = None, d: int = 3) -> str:
    if v is None:
        return "none"
    s = f"{v:.{d}g}"
    return s + (f" ± {e:.2g}" if e is not None else "")


def table(m: dict[str, Any]) -> str:
    """A Markdown table of every point's answers."""
    head = ("| nbar | d (mm) | xi | z slope | z intercept | chi2/dof | z slope (mean V) | "
            "k0(10) | gamma_c | trapped at 20 | depin slope (mobile) | depin slope (heaps) |")
    lines = [head, "|" + " --- |" * 12]
    for p in sorted(m["points"], key=lambda p: (p["nbar"], -p["xi"])):
        a = p["answers"]
        zl = p.get("z_line") or {}
        zm = p.get("z_line_meanV") or {}
        gc = p.get("gamma_c") or {}
        g20 = [r for r in p["gammas"] if r["gamma"] == max(r2["gamma"] for r2 in p["gammas"])]
        trapped = f"{1 - g20[0]['frac_grew']:.2f}" if g20 else "-"
        gcs = _fmt(a["gamma_c"]["value"], a["gamma_c"]["err"])
        if a["gamma_c"]["value"] is None and "error" in gc:
            gcs = "not measured"
        if a["gamma_c"]["value"] is None and "model" in gc:
            gcs = f"none ({gc['model']})"
            if all(f >= 1.0 for f in gc["frac_flat"]):
                gcs = f"none: no run grew at any gamma (below {min(gc['gammas']):g}?)"
        dh = p.get("depin_slope_heaps") or {}
        lines.append(
            f"| {p['nbar']:g} | {p['grain_diameter_mm']:.3g} | {p['xi']:.4g} | "
            f"{_fmt(a['z_slope']['value'], a['z_slope']['err'])} | "
            f"{_fmt(a['z_intercept']['value'], a['z_intercept']['err'])} | "
            f"{_fmt(zl.get('chi2_dof'))} | {_fmt(zm.get('slope'))} | "
            f"{_fmt(a['k0_10']['value'], a['k0_10']['err'])} | {gcs} | {trapped} | "
            f"{_fmt(a['depin_slope']['value'], a['depin_slope']['err'])} | "
            f"{_fmt(dh.get('slope'), dh.get('slope_se'))} |")
    return "\n".join(lines) + "\n"


LABELS = {"z_slope": "dz/dgamma", "z_intercept": "z intercept", "k0_10": "k0 at gamma = 10",
          "gamma_c": "gamma_c", "depin_slope": "depinning slope (mobile)"}


def figures(m: dict[str, Any], out: Path) -> list[Path]:
    """One heat map per answer over (nbar, grain diameter); gamma_c's existence contoured."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    nbs, xis, gc, _ = grid(m, "gamma_c")
    exists = np.isfinite(gc).astype(float)
    d = XI_MM / xis
    fig, axs = plt.subplots(1, len(ANSWERS), figsize=(4.2 * len(ANSWERS), 3.8),
                            constrained_layout=True)
    for ax, name in zip(axs, ANSWERS, strict=True):
        nb, xi, val, _ = grid(m, name)
        im = ax.pcolormesh(np.arange(nb.size + 1) - 0.5, np.arange(xi.size + 1) - 0.5, val,
                           cmap="viridis", shading="flat")
        for i in range(xi.size):
            for j in range(nb.size):
                v = val[i, j]
                ax.text(j, i, "none" if not np.isfinite(v) else f"{v:.3g}", ha="center",
                        va="center", fontsize=7, color="w" if np.isfinite(v) else "k")
        if exists.any() and not exists.all():
            ax.contour(np.arange(nb.size), np.arange(xi.size), exists, levels=[0.5],
                       colors="r", linewidths=1.5)
        ax.set_xticks(range(nb.size), [f"{v:g}" for v in nb])
        ax.set_yticks(range(xi.size), [f"{v:.3g}" for v in d])
        ax.set_xlabel("nbar (grains)")
        ax.set_ylabel("grain diameter d (mm); xi = 5.959/d")
        ax.set_title(LABELS[name])
        fig.colorbar(im, ax=ax, shrink=0.8)
    fig.suptitle(f"Answers over the readings (L from the stores, K = {m['K']}); red: where "
                 "gamma_c first exists")
    p = out / "map.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    paths.append(p)
    return paths


def write_map(m: dict[str, Any], out: str | Path) -> list[Path]:
    """map.json (strict), map.md (the table) and map.png into `out`."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    paths = [write_json(m, out / "map.json")]
    (out / "map.md").write_text(table(m))
    paths.append(out / "map.md")
    try:
        paths += figures(m, out)
    except ImportError:
        print("map.png not drawn: matplotlib is not installed")
    return paths


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tiheap.experiments.readings_map",
                                 description=__doc__.splitlines()[0])
    ap.add_argument("stores", nargs="+")
    ap.add_argument("--depinning", help="depinning_map.json of `depinning_map`")
    ap.add_argument("--out", required=True)
    ap.add_argument("--K", type=int, default=MAP_K)
    ap.add_argument("--n-boot", type=int, default=100)
    a = ap.parse_args(argv)
    m = build_map(a.stores, a.depinning, K=a.K, n_boot=a.n_boot)
    for p in write_map(m, a.out):
        print(p)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
