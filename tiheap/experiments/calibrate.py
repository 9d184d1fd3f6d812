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

Method (quote this). Each answer is known at the map's points of (nbar, xi)
with its own error. It is interpolated linearly on the Delaunay triangulation
of the points in (nbar, ln xi) (each axis scaled to the map's span) onto a
fine grid inside the map (no extrapolation), so a point off the map's
rectangle (a verified reading, a line of extra nbar) counts like the others.
The misfit is

    chi^2(nbar, xi) = sum_t (A_t(nbar, xi) - obs_t)^2 / (err_t^2 + err_A,t^2),

err_A the map's own error of the answer (interpolated likewise) and, in
quadrature, the interpolation's own error: between map points the answer
is only known to lie among its triangle's corners, so (1 - the largest
corner weight) x half the corners' range (0 on a map point, 1/3 of the
range at a triangle's centre; a coarse map gives wide regions rather than a
wrong one). Censored answers are never interpolated as numbers: gamma_c
where the map found none up to its largest gamma G, k0 at a gamma where no
run grew within K (bound K), say "above G". A fine point whose censored
corners carry at least half the weight is censored (G the weighted mean of
theirs), which costs ((G - obs) / err)^2 when obs < G and nothing
otherwise; elsewhere the answer is interpolated among the corners that have
a number only (defined where they carry at least half the weight). The best
reading minimises chi^2; the regions within 1 and 2 sigma are delta chi^2
<= 2.30 and 6.18 (two readings). The answers the targets did not give are
predicted at the best reading. Where a region touches the map's edge, the
map does not cover it: `refine` writes a sweep file of points beyond that
edge (run it with `tiheap sweep`, rebuild the map with `tiheap map`,
calibrate again). `--verify` runs the model at the best reading and says
whether the given answers agree with it (`calibrate_verify`).

Caveat: z_slope and z_intercept are the two coefficients of one line and
strongly anti-correlated; the misfit counts targets as independent, so giving
both makes the regions too small (a warning says so). Give one of them, or
k0 and gamma_c beside one.

Pure NumPy (and SciPy's Delaunay) on map.json: no Taichi; only `--verify` runs the model.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import UserError
from ..params import XI_PHYSICAL_MM
from .readings_map import ANSWERS, K0_GAMMA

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


#: what a map point says about one answer (`point_state`).
NUMBER, CENSORED, UNDEFINED = "number", "censored", "undefined"


def point_state(p: dict[str, Any], t: Target, depin: dict | None
                ) -> tuple[str, float, float]:
    """What map point `p` (or a verified reading) says about target t's answer:
    (NUMBER, value, err); (CENSORED, bound, 0): the answer lies above the bound,
    gamma_c where none was found up to the largest gamma looked at, k0 at a gamma
    where no run grew within the point's K; (UNDEFINED, NaN, NaN): not measured, or
    undefined (gamma_c where no run grew at any gamma; a z line without 3 gammas)."""
    nan = (UNDEFINED, math.nan, math.nan)
    if t.name == "gamma0":
        for row in (depin or {}).get(p["xi"], []):
            if abs(row["nbar"] - t.at) < 1e-9 and row["gamma0"] is not None:
                return NUMBER, row["gamma0"], row["gamma0_se"] or 0.0
        return nan
    if t.name in ANSWERS:
        a = p.get("answers", {}).get(t.name) or {"value": None}
        if a["value"] is not None:
            return NUMBER, a["value"], a.get("err") or 0.0
    if t.name == "gamma_c":
        block = p.get("gamma_c")
        gs = [r["gamma"] for r in p.get("gammas", ())]
        if block is not None:
            flat = block.get("frac_flat") or ()
            if "error" in block or (flat and all(f >= 1.0 for f in flat)):
                return nan  # not measured, or no run grew anywhere: not "above G"
            gs = block.get("gammas") or gs
        return (CENSORED, float(max(gs)), 0.0) if gs else nan
    if t.name in ("k0", "k0_10"):
        g = t.at if t.name == "k0" else K0_GAMMA
        for r in p.get("gammas", ()):
            if abs(r["gamma"] - g) < 1e-9:
                if r.get("k0_median") is not None:
                    return NUMBER, r["k0_median"], r.get("k0_err") or 0.0
                if r.get("frac_grew") == 0.0 and p.get("K"):
                    return CENSORED, float(p["K"]), 0.0
        return nan
    return nan


def _point_value(p: dict[str, Any], t: Target, depin: dict | None) -> tuple[float, float]:
    """(value, err) of target t's answer at one map point; NaN where it has no number."""
    state, v, e = point_state(p, t, depin)
    return (v, e) if state == NUMBER else (math.nan, math.nan)


@dataclass
class Calibration:
    targets: list[Target]
    nbar: np.ndarray  # fine grid (FINE,)
    xi: np.ndarray  # fine grid (FINE,)
    chi2: np.ndarray  # (FINE xi, FINE nbar), NaN outside what the map defines
    best: dict[str, float]
    regions: dict[str, dict[str, Any]]
    predicted: dict[str, Any]
    map_nbar: np.ndarray  # the rectangle of the map's own points (refine, figure)
    map_xi: np.ndarray
    edges: list[str] = field(default_factory=list)
    #: every point interpolated: (nbar, xi, verified)
    points: list[tuple[float, float, bool]] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        method = __doc__.split("Method (quote this). ")[1].split("\n\nCaveat")[0]
        return {"targets": [t.__dict__ | {"label": t.label} for t in self.targets],
                "best": self.best, "regions": self.regions, "predicted": self.predicted,
                "edges_touched": self.edges, "n_points": len(self.points),
                "verified_points": [[a, b] for a, b, v in self.points if v],
                "method": " ".join(method.split())}


#: a fine point takes an answer only where its defined corners carry at least this
#: share of the interpolation weight (so an answer is extended at most half way into
#: where the map found it undefined); censored corners make it censored from there.
MIN_WEIGHT = 0.5


@dataclass(frozen=True)
class _Mesh:
    """The fine grid inside the triangulated map: for each fine point (FINE xi x
    FINE nbar, flattened) its triangle's corners and barycentric weights."""

    fn: np.ndarray  # fine nbar (FINE,)
    flx: np.ndarray  # fine ln xi (FINE,)
    verts: np.ndarray  # (FINE**2, 3) point indices (0 outside the map)
    w: np.ndarray  # (FINE**2, 3) weights (0 outside)
    inside: np.ndarray  # (FINE**2,)

    @property
    def shape(self) -> tuple[int, int]:
        return self.flx.size, self.fn.size


def _mesh(nb: np.ndarray, lx: np.ndarray) -> _Mesh:
    """Delaunay triangulation of the points (nbar, ln xi), each axis scaled to [0, 1]."""
    from scipy.spatial import Delaunay, QhullError

    lo = np.array([nb.min(), lx.min()])
    span = np.array([nb.max(), lx.max()]) - lo
    P = (np.column_stack([nb, lx]) - lo) / span
    try:
        tri = Delaunay(P)
    except QhullError:
        raise UserError("the map's points lie on one line: calibrate needs points that "
                        "span both nbar and xi") from None
    fn = np.linspace(nb.min(), nb.max(), FINE)
    flx = np.linspace(lx.min(), lx.max(), FINE)
    X, N = np.meshgrid(flx, fn, indexing="ij")
    Q = (np.column_stack([N.ravel(), X.ravel()]) - lo) / span
    s = tri.find_simplex(Q, tol=1e-9)
    inside = s >= 0
    T = tri.transform[np.where(inside, s, 0)]
    b = np.einsum("nij,nj->ni", T[:, :2, :], Q - T[:, 2, :])
    w = np.clip(np.column_stack([b, 1.0 - b.sum(axis=1)]), 0.0, 1.0)
    inside &= np.isfinite(w).all(axis=1)
    w = np.where(inside[:, None], w / np.where(inside, w.sum(axis=1), 1.0)[:, None], 0.0)
    return _Mesh(fn, flx, tri.simplices[np.where(inside, s, 0)], w, inside)


@dataclass(frozen=True)
class _Field:
    """One answer on the fine grid, each (FINE xi, FINE nbar): the interpolated number
    (NaN where censored or undefined), its error (the map's, with the interpolation's
    in quadrature), and where it is censored with its bound."""

    value: np.ndarray
    err: np.ndarray
    censored: np.ndarray
    bound: np.ndarray


def _field(mesh: _Mesh, states: Sequence[tuple[str, float, float]]) -> _Field:
    """Interpolate one answer's point states (`point_state`) onto the fine grid:
    censored corners never enter a number (module docstring)."""
    st = np.array([s for s, _, _ in states])
    v = np.array([x for _, x, _ in states], float)
    e = np.array([x for _, _, x in states], float)
    num, cen = st == NUMBER, st == CENSORED
    V, E, S = (a[mesh.verts] for a in (v, e, num))
    C = cen[mesh.verts]
    w = mesh.w
    wn = np.where(S, w, 0.0).sum(axis=1)
    wc = np.where(C, w, 0.0).sum(axis=1)
    is_c = mesh.inside & (wc >= MIN_WEIGHT)
    is_n = mesh.inside & ~is_c & (wn >= MIN_WEIGHT)
    with np.errstate(invalid="ignore", divide="ignore"):
        val = np.where(S, w * np.nan_to_num(V), 0.0).sum(axis=1) / wn
        err = np.where(S, w * np.nan_to_num(E), 0.0).sum(axis=1) / wn
        hi = np.where(S, V, -np.inf).max(axis=1)
        lo = np.where(S, V, np.inf).min(axis=1)
        spread = (1.0 - w.max(axis=1)) * 0.5 * (hi - lo)
        bnd = np.where(C, w * np.nan_to_num(V), 0.0).sum(axis=1) / wc
    shape = mesh.shape
    return _Field(value=np.where(is_n, val, np.nan).reshape(shape),
                  err=np.where(is_n, np.hypot(err, spread), np.nan).reshape(shape),
                  censored=is_c.reshape(shape),
                  bound=np.where(is_c, bnd, np.nan).reshape(shape))


def _cost(f: _Field, t: Target) -> np.ndarray:
    """chi^2 term of target t over the fine grid (NaN where the answer is undefined)."""
    r2 = (f.value - t.value) ** 2 / (t.err**2 + f.err**2)
    cens = np.where(t.value < f.bound, ((f.bound - t.value) / t.err) ** 2, 0.0)
    return np.where(f.censored, cens, r2)


def map_points(m: dict[str, Any]) -> list[dict[str, Any]]:
    """The map's points, one per (xi, nbar): a later one (a verified reading) replaces
    an earlier one at the same reading."""
    out: dict[tuple[float, float], dict[str, Any]] = {}
    for p in m["points"]:
        out[(round(float(p["xi"]), 9), round(float(p["nbar"]), 9))] = p
    return list(out.values())


def _rectangle(pts: Sequence[dict[str, Any]]) -> tuple[np.ndarray, np.ndarray]:
    """nbar and xi of the map's rectangle (the nbar present at every xi) of its own
    points (not the verified ones), for refine.toml and the figure."""
    own = [p for p in pts if not p.get("verified")] or list(pts)
    xis = sorted({p["xi"] for p in own})
    common = set.intersection(*({p["nbar"] for p in own if p["xi"] == x} for x in xis))
    nbs = sorted(common) if len(common) >= 2 else sorted({p["nbar"] for p in own})
    return np.array(nbs, float), np.array(xis, float)


def calibrate(targets: Sequence[Target], m: dict[str, Any],
              depinning: dict[float, list[dict[str, Any]]] | None = None) -> Calibration:
    """Fit (nbar, xi) to the targets on map `m` (map.json's content); module docstring."""
    pts = map_points(m)
    nb = np.array([p["nbar"] for p in pts], float)
    xi = np.array([p["xi"] for p in pts], float)
    if np.unique(nb).size < 2 or np.unique(xi).size < 2:
        raise UserError("the map needs at least 2 values of nbar and of xi")
    mesh = _mesh(nb, np.log(xi))
    fn, flx = mesh.fn, mesh.flx
    chi2 = np.where(mesh.inside.reshape(mesh.shape), 0.0, np.nan)
    for t in targets:
        chi2 = chi2 + _cost(_field(mesh, [point_state(p, t, depinning) for p in pts]), t)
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
    in1 = np.isfinite(chi2) & (chi2 <= cmin + DCHI2["1sigma"])
    for name in ANSWERS:
        if name in given:
            continue
        tn = Target(name, 0.0, 1.0)
        f = _field(mesh, [point_state(p, tn, depinning) for p in pts])
        v, e = f.value[i, j], f.err[i, j]
        vr = f.value[in1]
        vr = vr[np.isfinite(vr)]
        predicted[name] = {"value": float(v) if np.isfinite(v) else None,
                           "err": float(e) if np.isfinite(v) else None,
                           "range_1sigma": [float(vr.min()), float(vr.max())] if vr.size
                           else None}
        if f.censored[i, j]:
            predicted[name]["above"] = float(f.bound[i, j])  # none found up to this
    rn, rx = _rectangle(pts)
    return Calibration(list(targets), fn, np.exp(flx), chi2, best, regions, predicted,
                       rn, rx, sorted(edges),
                       [(float(p["nbar"]), float(p["xi"]), bool(p.get("verified")))
                        for p in pts])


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
    own = [(a, XI_PHYSICAL_MM / x) for a, x, v in c.points if not v]
    ver = [(a, XI_PHYSICAL_MM / x) for a, x, v in c.points if v]
    if own:
        ax.plot(*zip(*own, strict=True), "k+", ms=5, label="map points")
    if ver:
        ax.plot(*zip(*ver, strict=True), "bx", ms=7, label="verified readings")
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
    """Per xi, the mobile-criterion thresholds by nbar (from depinning_map.json): the
    scan of the map's K (`depin_K`, default 10) where an xi has scans of several K."""
    import json

    p = path if path is not None else None
    if p is None or not p.exists():
        return {}
    Kd = int((m.get("depin_K") or {}).get("mobile", 10))
    out: dict[float, list[dict[str, Any]]] = {}
    rows = [r for r in json.loads(p.read_text()) if r["criterion"] == "mobile"]
    for r in sorted(rows, key=lambda r: int(r["K"]) == Kd):  # the map's K last: it wins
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
        if p["value"] is None and p.get("above") is not None:
            lines.append(f"predicted {name}: none up to {p['above']:.3g} at the best reading")
        elif p["value"] is None:
            lines.append(f"predicted {name}: undefined at the best reading")
        else:
            rng = p["range_1sigma"]
            lines.append(f"predicted {name}: {p['value']:.3g} ± {p['err']:.2g}" +
                         (f" (over the 1-sigma region {rng[0]:.3g}-{rng[1]:.3g})" if rng
                          else ""))
    return "\n".join(lines)
