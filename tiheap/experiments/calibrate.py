"""`python -m tiheap calibrate TARGETS.toml`: the readings (nbar, xi) behind observed answers.

A physicist gives observed values with one-sigma errors of any subset of the
map's answers (`readings_map.ANSWERS`: z_slope, z_intercept, k0_10, gamma_c,
depin_slope) and of two families with a parameter:

    [z_slope]            # d z / d gamma over gamma = 6-14
    value = 0.33
    err = 0.03

    [k0]                 # the onset at one of the map's gammas
    gamma = 12
    value = 6.8
    err = 0.3

    [gamma0]             # the depinning threshold (mobile criterion) at one nbar
    nbar = 1.5
    value = 3.1
    err = 0.1

    [map]                # optional: the map to use (default: the shipped one)
    path = "docs/results/map/map.json"

Method (quote this). Each answer is known on the map's grid of (nbar, xi)
points with its own error. It is interpolated linearly in (nbar, ln xi)
onto a fine grid inside the map (no extrapolation). The misfit is

    chi^2(nbar, xi) = sum_t (A_t(nbar, xi) - obs_t)^2 / (err_t^2 + err_A,t^2),

err_A the map's own error of the answer (interpolated likewise) and, in
quadrature, the interpolation's own error: between map points the answer
is only known to lie among its corners, so (1 - the largest corner weight)
x half the corners' range (0 on a map point, 3/8 of the range at a cell's
centre; a coarse map gives wide regions rather than a wrong one). gamma_c is
censored: where the map found none up to its largest gamma G, the
prediction is "above G", which costs ((G - obs) / err)^2 when obs < G and
nothing otherwise. The best reading minimises chi^2; the regions within
1 and 2 sigma are delta chi^2 <= 2.30 and 6.18 (two readings). The answers
the targets did not give are predicted at the best reading. Where a region
touches the map's edge, the map does not cover it: `refine` writes a sweep
file of points beyond that edge (run it with `tiheap sweep`, rebuild the map
with `tiheap map`, calibrate again).

Caveat: z_slope and z_intercept are the two coefficients of one line and
strongly anti-correlated; the misfit counts targets as independent, so giving
both makes the regions too small (a warning says so). Give one of them, or
k0 and gamma_c beside one.

Pure NumPy on map.json: no Taichi.
"""

from __future__ import annotations

import math
import sys
import tomllib
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import UserError
from ..output.jsonio import write_json
from ..params import XI_PHYSICAL_MM
from .readings_map import ANSWERS

#: delta chi^2 of the 1 and 2 sigma regions for two fitted readings.
DCHI2 = {"1sigma": 2.30, "2sigma": 6.18}
#: points of the fine grid along each reading.
FINE = 81
FAMILIES = ("k0", "gamma0")
DEFAULT_MAP = Path(__file__).resolve().parents[2] / "docs" / "results" / "map" / "map.json"


@dataclass(frozen=True)
class Target:
    name: str  # an ANSWERS name, or "k0" / "gamma0"
    value: float
    err: float
    at: float | None = None  # gamma of k0, nbar of gamma0

    @property
    def label(self) -> str:
        if self.name == "k0":
            return f"k0(gamma = {self.at:g})"
        if self.name == "gamma0":
            return f"gamma0(nbar = {self.at:g})"
        return self.name


def _number(d: dict, key: str, where: str) -> float:
    v = d.get(key)
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        raise UserError(f"{where}: {key} must be a finite number, got {v!r}")
    return float(v)


def read_targets(path: str | Path) -> tuple[list[Target], Path | None]:
    """The targets of a TARGETS.toml and the map it names (None: the default)."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise UserError(f"{path} does not exist") from None
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as e:
        raise UserError(f"cannot read targets {path}: {e}") from None
    targets, mp = [], None
    for name, t in data.items():
        where = f"{path}: [{name}]"
        if not isinstance(t, dict):
            raise UserError(f"{where} must be a table with value and err")
        if name == "map":
            mp = Path(t.get("path", "")) if t.get("path") else None
            if mp is not None and not mp.is_absolute():
                mp = path.parent / mp
            continue
        if name not in ANSWERS and name not in FAMILIES:
            raise UserError(f"{where}: unknown answer; known: "
                            f"{', '.join(ANSWERS + FAMILIES)}")
        at = None
        if name in FAMILIES:
            key = "gamma" if name == "k0" else "nbar"
            at = _number(t, key, where)
        err = _number(t, "err", where)
        if err <= 0:
            raise UserError(f"{where}: err must be > 0, got {err}")
        targets.append(Target(name, _number(t, "value", where), err, at))
    if not targets:
        raise UserError(f"{path}: no targets (give at least one of "
                        f"{', '.join(ANSWERS + FAMILIES)})")
    return targets, mp


def _point_value(p: dict[str, Any], t: Target, depin: dict | None) -> tuple[float, float]:
    """(value, err) of target t's answer at one map point; NaN where undefined."""
    nan = (math.nan, math.nan)
    if t.name in ANSWERS:
        a = p["answers"][t.name]
        v, e = a["value"], a["err"]
        return (math.nan if v is None else v, 0.0 if e is None else e)
    if t.name == "k0":
        for r in p["gammas"]:
            if abs(r["gamma"] - t.at) < 1e-9 and r["k0_median"] is not None:
                return r["k0_median"], r["k0_err"] or 0.0
        return nan
    for row in (depin or {}).get(p["xi"], []):
        if abs(row["nbar"] - t.at) < 1e-9 and row["gamma0"] is not None:
            return row["gamma0"], row["gamma0_se"] or 0.0
    return nan


@dataclass
class Calibration:
    targets: list[Target]
    nbar: np.ndarray  # fine grid (FINE,)
    xi: np.ndarray  # fine grid (FINE,)
    chi2: np.ndarray  # (FINE xi, FINE nbar), NaN outside what the map defines
    best: dict[str, float]
    regions: dict[str, dict[str, Any]]
    predicted: dict[str, Any]
    map_nbar: np.ndarray
    map_xi: np.ndarray
    edges: list[str] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return {"targets": [t.__dict__ | {"label": t.label} for t in self.targets],
                "best": self.best, "regions": self.regions, "predicted": self.predicted,
                "edges_touched": self.edges, "method": __doc__.split("Method (quote this). ")
                [1].split("\n\n")[0].replace("\n", " ")}


#: a fine point takes an answer only where its defined corners carry at least this
#: share of the bilinear weight (so an answer is extended at most half a cell into
#: where the map found it undefined).
MIN_WEIGHT = 0.5


def _interp(nb: np.ndarray, lx: np.ndarray, grid: np.ndarray, fn: np.ndarray,
            flx: np.ndarray, spread: bool = False) -> np.ndarray:
    """Bilinear interpolation of grid (len(lx), len(nb)) onto (flx, fn), (len(flx),
    len(fn)); undefined (NaN) corners are left out and the weights renormalised, NaN
    where the defined corners weigh less than MIN_WEIGHT. With `spread`, instead the
    interpolation error: (1 - the largest corner weight) x half the range of the
    defined corners (0 on a map point, 3/8 of the range at a cell's centre)."""
    def locate(axis: np.ndarray, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        i = np.clip(np.searchsorted(axis, x, side="right") - 1, 0, axis.size - 2)
        t = (x - axis[i]) / (axis[i + 1] - axis[i])
        return i, np.clip(t, 0.0, 1.0)

    ia, ta = locate(lx, flx)
    jb, tb = locate(nb, fn)
    num = np.zeros((flx.size, fn.size))
    den = np.zeros_like(num)
    wmax = np.zeros_like(num)
    lo = np.full_like(num, np.inf)
    hi = np.full_like(num, -np.inf)
    for di, wa in ((0, 1 - ta), (1, ta)):
        for dj, wb in ((0, 1 - tb), (1, tb)):
            v = grid[np.ix_(ia + di, jb + dj)]
            w = wa[:, None] * wb[None, :]
            ok = np.isfinite(v)
            num += np.where(ok, w * np.nan_to_num(v), 0.0)
            den += np.where(ok, w, 0.0)
            wmax = np.maximum(wmax, w)
            lo = np.where(ok, np.minimum(lo, v), lo)
            hi = np.where(ok, np.maximum(hi, v), hi)
    with np.errstate(invalid="ignore", divide="ignore"):
        if spread:
            return np.where(den >= MIN_WEIGHT, (1.0 - wmax) * 0.5 * (hi - lo), np.nan)
        return np.where(den >= MIN_WEIGHT, num / den, np.nan)


def _map_grid(idx: dict[tuple[float, float], dict[str, Any]], xis: np.ndarray,
              nbs: np.ndarray, t: Target, depin: dict | None) -> tuple[np.ndarray, np.ndarray]:
    """(value, error) of `t` at every (xi, nbar) of the map's rectangle, each of
    shape (xis, nbs): NaN and 0 where the map has no point."""
    val = np.full((xis.size, nbs.size), np.nan)
    err = np.zeros_like(val)
    for i, xi in enumerate(xis):
        for j, nb in enumerate(nbs):
            p = idx.get((xi, nb))
            if p is not None:
                val[i, j], err[i, j] = _point_value(p, t, depin)
    return val, err


def calibrate(targets: Sequence[Target], m: dict[str, Any],
              depinning: dict[float, list[dict[str, Any]]] | None = None) -> Calibration:
    """Fit (nbar, xi) to the targets on map `m` (map.json's content); module docstring."""
    pts = m["points"]
    # The rectangular part of the map: nbar present at every xi (extra points along
    # one line of the map, such as the default reading's, are left out).
    xis = np.array(sorted({p["xi"] for p in pts}))
    common = set.intersection(*({p["nbar"] for p in pts if p["xi"] == x} for x in xis))
    nbs = np.array(sorted(common))
    if nbs.size < 2 or xis.size < 2:
        raise UserError("the map needs at least 2 values of nbar and of xi")
    idx = {(p["xi"], p["nbar"]): p for p in pts}
    lx = np.log(xis)
    fn = np.linspace(nbs[0], nbs[-1], FINE)
    flx = np.linspace(lx[0], lx[-1], FINE)
    chi2 = np.zeros((FINE, FINE))
    gmax = max(r["gamma"] for p in pts for r in p["gammas"])
    fields: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    for t in targets:
        val, err = _map_grid(idx, xis, nbs, t, depinning)
        if t.name == "gamma_c":
            val = np.where(np.isnan(val), gmax, val)  # censored: "above gmax"
            cens = np.array([[idx.get((xi, nb), {}).get("answers", {}).get("gamma_c", {})
                              .get("value") is None for nb in nbs] for xi in xis], float)
        v = _interp(nbs, lx, val, fn, flx)
        e = np.hypot(_interp(nbs, lx, np.nan_to_num(err), fn, flx),
                     _interp(nbs, lx, val, fn, flx, spread=True))
        fields[t.label] = (v, e)
        r2 = (v - t.value) ** 2 / (t.err**2 + e**2)
        if t.name == "gamma_c":
            c = _interp(nbs, lx, cens, fn, flx)
            r2 = np.where((c > 0.5) & (t.value >= gmax), 0.0, r2)
        chi2 = chi2 + r2
    if not np.isfinite(chi2).any():
        raise UserError("no point of the map defines every target's answer")
    i, j = np.unravel_index(np.nanargmin(chi2), chi2.shape)
    cmin = float(chi2[i, j])
    best = {"nbar": float(fn[j]), "xi": float(np.exp(flx[i])),
            "grain_diameter_mm": float(XI_PHYSICAL_MM / np.exp(flx[i])), "chi2": cmin,
            "dof": max(len(targets) - 2, 0)}
    regions, edges = {}, set()
    for name, d in DCHI2.items():
        inside = np.isfinite(chi2) & (chi2 <= cmin + d)
        ii, jj = np.nonzero(inside)
        regions[name] = {"nbar": [float(fn[jj.min()]), float(fn[jj.max()])],
                         "xi": [float(np.exp(flx[ii.min()])), float(np.exp(flx[ii.max()]))],
                         "cells": int(inside.sum()), "of": int(np.isfinite(chi2).sum())}
        regions[name]["grain_diameter_mm"] = sorted(XI_PHYSICAL_MM / x
                                                    for x in regions[name]["xi"])
        for side, hit in (("nbar_min", jj.min() == 0), ("nbar_max", jj.max() == FINE - 1),
                          ("xi_min", ii.min() == 0), ("xi_max", ii.max() == FINE - 1)):
            if hit and name == "2sigma":
                edges.add(side)
    predicted = {}
    given = {t.label for t in targets}
    for name in ANSWERS:
        if name in given:
            continue
        val, err = _map_grid(idx, xis, nbs, Target(name, 0.0, 1.0), depinning)
        vf = _interp(nbs, lx, val, fn, flx)
        v = vf[i, j]
        e = _interp(nbs, lx, np.nan_to_num(err), fn, flx)[i, j]
        inside = np.isfinite(chi2) & (chi2 <= cmin + DCHI2["1sigma"])
        vr = vf[inside]
        vr = vr[np.isfinite(vr)]
        predicted[name] = {"value": float(v) if np.isfinite(v) else None,
                           "err": float(e) if np.isfinite(v) else None,
                           "range_1sigma": [float(vr.min()), float(vr.max())] if vr.size
                           else None}
    return Calibration(list(targets), fn, np.exp(flx), chi2, best, regions, predicted,
                       nbs, xis, sorted(edges))


def refine_spec(c: Calibration, base: dict[str, Any] | None = None) -> str | None:
    """A sweep file of points beyond the map's edges that the 2-sigma region touches."""
    if not c.edges:
        return None
    nb, xi = [float(v) for v in c.map_nbar], [float(v) for v in c.map_xi]
    step_nb = nb[1] - nb[0] if len(nb) > 1 else 0.25
    ratio_xi = xi[1] / xi[0] if len(xi) > 1 else math.sqrt(2)
    new_nb, new_xi = [], []
    if "nbar_min" in c.edges and nb[0] - step_nb > 0:
        new_nb.append(round(nb[0] - step_nb, 6))
    if "nbar_max" in c.edges:
        new_nb.append(round(nb[-1] + step_nb, 6))
    if "xi_min" in c.edges:
        new_xi.append(round(xi[0] / ratio_xi, 6))
    if "xi_max" in c.edges:
        new_xi.append(round(xi[-1] * ratio_xi, 6))
    nbars = sorted(set(nb) | set(new_nb)) if new_nb else nb
    xis = sorted(set(xi) | set(new_xi)) if new_xi else xi
    base = base or {"L": 128, "shakes": 60}
    lines = ["# Written by `tiheap calibrate`: the 2-sigma region touches the map's edge "
             f"({', '.join(c.edges)}).", "# Run it with `tiheap sweep`, rebuild the map with "
             "`tiheap map`, and calibrate again. Runs already in the store are skipped.",
             "[base]"] + [f"{k} = {v}" for k, v in base.items()] + [
             "", "[axes]", f"xi = {xis}", f"nbar = {nbars}",
             "gamma = [6.0, 8.0, 10.0, 12.0, 14.0, 16.0, 20.0]", "seeds = 8", "",
             "[snapshots]", f"at = [0, {base.get('shakes', 60)}]"]
    return "\n".join(lines) + "\n"


def figure(c: Calibration, path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4.6), constrained_layout=True)
    d = XI_PHYSICAL_MM / c.xi
    dchi = c.chi2 - c.best["chi2"]
    im = ax.pcolormesh(c.nbar, d, np.log10(1 + dchi), cmap="magma_r", shading="auto")
    ax.contour(c.nbar, d, dchi, levels=[DCHI2["1sigma"], DCHI2["2sigma"]],
               colors=["w", "c"], linewidths=1.5)
    N, D = np.meshgrid(c.map_nbar, XI_PHYSICAL_MM / c.map_xi)
    ax.plot(N.ravel(), D.ravel(), "k+", ms=5, label="map points")
    ax.plot([c.best["nbar"]], [c.best["grain_diameter_mm"]], "g*", ms=14, label="best")
    ax.set_yscale("log")
    ax.set_xlabel("nbar (grains)")
    ax.set_ylabel("grain diameter d (mm)")
    ax.set_title("misfit: log10(1 + delta chi^2); contours 1 and 2 sigma")
    ax.legend(loc="best", fontsize=8)
    fig.colorbar(im, ax=ax)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def load_depinning(m: dict[str, Any], path: Path | None) -> dict[float, list[dict[str, Any]]]:
    """Per xi, the mobile-criterion thresholds by nbar (from depinning_map.json)."""
    import json

    p = path if path is not None else None
    if p is None or not p.exists():
        return {}
    out: dict[float, list[dict[str, Any]]] = {}
    for r in json.loads(p.read_text()):
        if r["criterion"] == "mobile":
            out[float(r["xi"])] = [{"nbar": a, "gamma0": b, "gamma0_se": c} for a, b, c in
                                   zip(r["nbar"], r["gamma0"], r["gamma0_se"], strict=True)]
    return out


def report(c: Calibration) -> str:
    b = c.best
    lines = [f"best reading: nbar = {b['nbar']:.3g}, xi = {b['xi']:.4g} (grains of "
             f"{b['grain_diameter_mm']:.3g} mm); chi2 = {b['chi2']:.3g} for {b['dof']} dof"]
    for name, r in c.regions.items():
        lines.append(f"{name}: nbar {r['nbar'][0]:.3g}-{r['nbar'][1]:.3g}, d "
                     f"{r['grain_diameter_mm'][0]:.3g}-{r['grain_diameter_mm'][1]:.3g} mm "
                     f"(xi {r['xi'][0]:.4g}-{r['xi'][1]:.4g}); {r['cells']} of {r['of']} "
                     f"cells of the map")
    if c.edges:
        lines.append(f"the 2-sigma region reaches the map's edge ({', '.join(c.edges)}): "
                     "the map does not cover it (see refine.toml)")
    for name, p in c.predicted.items():
        if p["value"] is None:
            lines.append(f"predicted {name}: undefined at the best reading")
        else:
            rng = p["range_1sigma"]
            lines.append(f"predicted {name}: {p['value']:.3g} ± {p['err']:.2g}" +
                         (f" (over the 1-sigma region {rng[0]:.3g}-{rng[1]:.3g})" if rng
                          else ""))
    return "\n".join(lines)


def calibrate_command(targets_path: str | Path, out: str | Path | None = None,
                      map_path: str | Path | None = None) -> int:
    import json

    targets, mp = read_targets(targets_path)
    mp = Path(map_path) if map_path is not None else (mp or DEFAULT_MAP)
    if not mp.exists():
        raise UserError(f"map {mp} does not exist; build one with `tiheap map`")
    try:
        m = json.loads(mp.read_text())
    except (OSError, ValueError) as e:
        raise UserError(f"cannot read map {mp}: {e}") from None
    dep = load_depinning(m, mp.parent / "depinning_map.json")
    if any(t.name == "gamma0" for t in targets) and not dep:
        raise UserError(f"a gamma0 target needs {mp.parent / 'depinning_map.json'}")
    names = {t.name for t in targets}
    if {"z_slope", "z_intercept"} <= names:
        print("calibrate: warning: z_slope and z_intercept come from one line and are "
              "correlated; counted as independent, the regions below are too small",
              file=sys.stderr)
    c = calibrate(targets, m, dep)
    out = Path(out) if out is not None else Path(targets_path).with_suffix("")
    out.mkdir(parents=True, exist_ok=True)
    write_json(c.to_dict(), out / "calibration.json")
    spec = refine_spec(c)
    if spec:
        (out / "refine.toml").write_text(spec)
    try:
        figure(c, out / "misfit.png")
    except ImportError:
        print("misfit.png not drawn: matplotlib is not installed")
    print(report(c))
    print(f"written: {out}/calibration.json, misfit.png" + (", refine.toml" if spec else ""))
    return 0
