"""`python -m tiheap reproduce`: the six standard questions, answered.

Runs the ensembles that the questions of docs/model.md need (as sweeps on
one Dask cluster, each into its own zarr store under <out>/stores, so an
interrupted `reproduce` resumes where it stopped), fits them with
`tiheap.analysis`, and writes six figures and a report.

| question | runs | figure |
| --- | --- | --- |
| 1 morphology | gamma = 4 and 7, one seed, snapshots at k = 5, 10, 15, 30, 50 | fig1 |
| 2 depinning | bisection on gamma per nbar, `seeds` runs per evaluation | fig2 |
| 3 coarsening | gamma = 6, 8, 10, 12, 14 x `seeds` | fig3 |
| 4 growth exponent | stage fits of question 3's runs | fig4 |
| 5 onset time | stage fits of question 3's runs | fig5 |
| 6 predictability | question 3's runs at gamma = 10 and 14; spread of k0 | fig6 |

Definitions (also in the report):

* Stages: `tiheap.analysis.stages` (piecewise-linear fit of ln V on ln k,
  k >= 1: flat, power law V ~ k^z, flat). Ensemble values fit the mean of
  ln V over seeds; uncertainties are bootstrap standard errors over seeds.
* Depinning: an ensemble at (nbar, gamma) is depinned when V(K)/V(0) >= 1.1
  in more than half of its seeds; gamma_0(nbar) is bisected on that
  criterion to a relative tolerance `tol` (its uncertainty is half the final
  bracket). The slope is the least-squares slope of log gamma_0 on log nbar.
* Predictability: the spread of k0 across seeds is the standard deviation of
  log10 k0 over runs that grew; gamma_c is the smallest gamma above which
  that spread stays above SPREAD_THRESHOLD (0.2 dex, a factor 1.6) at every
  larger gamma sampled, interpolated linearly (`critical_gamma`).
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import UserError

SPREAD_THRESHOLD = 0.2  # dex of k0 across seeds; see the module docstring
MORPHOLOGY_K = (5, 10, 15, 30, 50)
COARSENING_GAMMAS = (6.0, 8.0, 10.0, 12.0, 14.0)


@dataclass(frozen=True)
class Sizes:
    """How big each part is; `QUICK` for CI, `FULL` for a paper's figures."""

    morph_L: int
    depin_L: int
    depin_shakes: int
    depin_seeds: int
    depin_nbar: tuple[float, ...]
    depin_tol: float  # relative
    coarse_L: int
    coarse_shakes: int
    coarse_seeds: int
    coarse_gammas: tuple[float, ...] = COARSENING_GAMMAS
    n_boot: int = 200


QUICK = Sizes(morph_L=32, depin_L=24, depin_shakes=15, depin_seeds=2, depin_nbar=(1.0, 2.0),
              depin_tol=0.15, coarse_L=24, coarse_shakes=30, coarse_seeds=3,
              coarse_gammas=(6.0, 10.0, 14.0), n_boot=50)
FULL = Sizes(morph_L=128, depin_L=64, depin_shakes=30, depin_seeds=4,
             depin_nbar=(0.5, 1.0, 1.5, 2.0, 3.0), depin_tol=0.03, coarse_L=64,
             coarse_shakes=300, coarse_seeds=10)


@dataclass
class Report:
    sizes: dict
    version: str
    wall_s: dict[str, float] = field(default_factory=dict)
    results: dict[str, Any] = field(default_factory=dict)


def reproduce(out: Path, quick: bool = False, workers: int | None = None,
              scheduler: str | None = None, progress: bool = True) -> Report:
    """Run every part, write fig1..fig6, report.md and report.json into `out`."""
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        raise UserError("reproduce draws its figures with matplotlib, which is not "
                        "installed: pip install 'tiheap[plots]' (or pip install "
                        "matplotlib)") from None
    from .. import __version__
    from ..sweep.runner import DASK_CONFIG

    sizes = QUICK if quick else FULL
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "stores").mkdir(exist_ok=True)
    report = Report(sizes=asdict(sizes), version=__version__)
    report.results["mode"] = "quick" if quick else "full"
    import dask

    with dask.config.set(DASK_CONFIG), _client(workers, scheduler) as client:
        ctx = _Ctx(out, sizes, client, progress, report)
        for part in (_morphology, _coarsening, _depinning):
            t = time.perf_counter()
            part(ctx)
            report.wall_s[part.__name__.strip("_")] = time.perf_counter() - t
    t = time.perf_counter()
    from . import figures

    figures.draw_all(out, report)
    report.wall_s["figures"] = time.perf_counter() - t
    _write_report(out, report)
    return report


@dataclass
class _Ctx:
    out: Path
    sizes: Sizes
    client: Any
    progress: bool
    report: Report

    def sweep(self, name: str, base: dict, axes: dict, snapshots: dict | None = None):
        """Run (or resume) one sweep into stores/<name>.zarr and open it."""
        from ..sweep.dataset import open_sweep
        from ..sweep.runner import run_sweep
        from ..sweep.spec import parse_spec

        data = {"base": base, "axes": axes}
        if snapshots:
            data["snapshots"] = snapshots
        spec = parse_spec(data, source=self.out / "stores" / f"{name}.toml")
        res = run_sweep(spec, store=self.out / "stores" / f"{name}.zarr",
                        scheduler=self.client, progress=self.progress)
        if res.failed:
            raise RuntimeError(f"sweep {name}: {len(res.failed)} run(s) failed:\n{res.report()}")
        return open_sweep(self.out / "stores" / f"{name}.zarr")


class _client:
    """A Dask client: an embedded LocalCluster, or the scheduler given."""

    def __init__(self, workers: int | None, scheduler: str | None) -> None:
        self.workers, self.scheduler = workers, scheduler
        self._stack = None

    def __enter__(self):
        import contextlib

        from distributed import Client

        from ..sweep.runner import local_cluster

        self._stack = contextlib.ExitStack()
        if self.scheduler:
            s = str(self.scheduler)
            kw = {"scheduler_file": s} if s.endswith(".json") else {"address": s}
            return self._stack.enter_context(Client(**kw))
        import os

        n = self.workers or os.cpu_count() or 1
        cluster = self._stack.enter_context(local_cluster(n))
        return self._stack.enter_context(Client(cluster))

    def __exit__(self, *exc) -> None:
        self._stack.close()


# ---- the parts ---------------------------------------------------------------


def _morphology(ctx: _Ctx) -> None:
    ds = ctx.sweep("morphology", {"L": ctx.sizes.morph_L, "shakes": max(MORPHOLOGY_K)},
                   {"gamma": [4.0, 7.0], "seeds": [0]}, {"at": list(MORPHOLOGY_K)})
    snaps = ds["snapshots"].isel(seed=0).values  # (gamma, snap, x, y)
    np.savez_compressed(ctx.out / "stores" / "morphology_snapshots.npz", snapshots=snaps,
                        k=np.asarray(ds["snapshot_k"].values), gamma=ds["gamma"].values)
    V = ds["V"].isel(seed=0).values
    ctx.report.results["morphology"] = {
        "L": ctx.sizes.morph_L, "gamma": [4.0, 7.0], "k": list(MORPHOLOGY_K),
        "V_at_k": {f"{g:g}": [float(V[i, k]) for k in MORPHOLOGY_K]
                   for i, g in enumerate(ds["gamma"].values)},
        "snapshots_file": "stores/morphology_snapshots.npz"}


def _coarsening(ctx: _Ctx) -> None:
    from ..analysis import ensemble_fit, onset_spread_by_gamma
    from .analyze import gamma_trends

    sz = ctx.sizes
    ds = ctx.sweep("coarsening", {"L": sz.coarse_L, "shakes": sz.coarse_shakes},
                   {"gamma": list(sz.coarse_gammas), "seeds": sz.coarse_seeds},
                   {"log": 6})
    k = ds["k"].values
    gammas = [float(g) for g in ds["gamma"].values]
    V = ds["V"].isel(nbar=0).values if "nbar" in ds.dims else ds["V"].values
    per_gamma, runs_by_gamma = {}, []
    for i, g in enumerate(gammas):
        runs = V[i]
        fit = ensemble_fit(k, runs, n_boot=sz.n_boot, seed=0)
        runs_by_gamma.append(list(fit.pop("runs")))  # per-seed StageFits
        per_gamma[f"{g:g}"] = _jsonable(fit)
    spread = onset_spread_by_gamma(np.array(gammas), runs_by_gamma)
    res = {"L": sz.coarse_L, "shakes": sz.coarse_shakes, "seeds": sz.coarse_seeds,
           "gammas": gammas, "fits": per_gamma, "spread": _jsonable(spread)}
    # z(gamma), log10 k0 vs log10 gamma and gamma_c (shared with `tiheap analyze`);
    # gammas are sorted (open_sweep), as spread is.
    res.update(gamma_trends(gammas, [per_gamma[f"{g:g}"] for g in gammas],
                            spread["std_log10_k0"]))
    res["V"] = V.tolist()
    res["k"] = k.tolist()
    ctx.report.results["coarsening"] = res


def _depinning(ctx: _Ctx) -> None:
    from ..analysis import bisect_threshold, grew, loglog_slope, mean_field_gamma0

    sz = ctx.sizes
    rows = []
    for nbar in sz.depin_nbar:
        g_mf = float(mean_field_gamma0(nbar))
        evals = []

        def depinned(gamma: float, nbar=nbar, evals=evals) -> bool:
            ds = ctx.sweep(f"depinning_nbar{nbar:g}_gamma{gamma:.5f}",
                           {"L": sz.depin_L, "shakes": sz.depin_shakes, "nbar": nbar,
                            "gamma": gamma}, {"seeds": sz.depin_seeds}, {"at": [0]})
            V = np.asarray(ds["V"].values).reshape(-1, ds.sizes["k"])
            ok = bool(grew(V))
            evals.append({"gamma": gamma, "depinned": ok,
                          "V_ratio": (V[:, -1] / V[:, 0]).tolist()})
            return ok

        lo, hi = 0.4 * g_mf, 1.6 * g_mf
        tol = sz.depin_tol * g_mf
        try:
            est, blo, bhi, n = bisect_threshold(depinned, lo, hi, tol)
        except ValueError as e:  # the bracket does not straddle the threshold
            rows.append({"nbar": nbar, "gamma0_mean_field": g_mf, "gamma0": math.nan,
                         "error": str(e), "evaluations": evals})
            continue
        rows.append({"nbar": nbar, "gamma0_mean_field": g_mf, "gamma0": est,
                     "gamma0_err": (bhi - blo) / 2, "bracket": [blo, bhi], "n_evals": n,
                     "evaluations": evals})
    res = {"L": sz.depin_L, "shakes": sz.depin_shakes, "seeds": sz.depin_seeds,
           "criterion": "V(K)/V(0) >= 1.1 in more than half the seeds",
           "tolerance_relative": sz.depin_tol, "rows": rows}
    good = [r for r in rows if _finite(r["gamma0"])]
    if len(good) >= 2:
        res["slope_fit"] = _jsonable(loglog_slope(np.array([r["nbar"] for r in good]),
                                                  np.array([r["gamma0"] for r in good])))
        res["slope_fit_mean_field"] = _jsonable(loglog_slope(
            np.array([r["nbar"] for r in good]),
            np.array([r["gamma0_mean_field"] for r in good])))
    ctx.report.results["depinning"] = res


# ---- report --------------------------------------------------------------------


def _finite(x) -> bool:
    return x is not None and isinstance(x, int | float) and math.isfinite(x)


def _jsonable(obj):
    if hasattr(obj, "__dataclass_fields__"):
        return _jsonable(asdict(obj))
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _jsonable(obj.tolist())
    if isinstance(obj, np.generic):
        return obj.item()
    return obj


def _fmt(x, err=None, digits=3) -> str:
    if not _finite(x):
        return "n/a"
    s = f"{x:.{digits}g}"
    return s + (f" +- {err:.2g}" if _finite(err) else "")


def _write_report(out: Path, rep: Report) -> None:
    data = _jsonable(asdict(rep))
    (out / "report.json").write_text(json.dumps(data, indent=1, allow_nan=True))
    r = rep.results
    lines = [f"# tiheap reproduce ({r['mode']})", "",
             f"tiheap {rep.version}. Wall time: "
             + ", ".join(f"{k} {v:.0f} s" for k, v in rep.wall_s.items()) + ".", "",
             "Parameters: MODEL.md defaults except as listed (xi = 5.959, i.e. grains of "
             "1 mm; every gamma scales as sqrt(1/xi)).", ""]
    m = r.get("morphology", {})
    if m:
        lines += ["## 1. Morphology (fig1_morphology.png)", "",
                  f"L = {m['L']}, seed 0. V at k = {m['k']}:", ""]
        lines += [f"- gamma = {g}: " + ", ".join(f"{v:.3g}" for v in vs)
                  for g, vs in m["V_at_k"].items()]
        lines.append("")
    d = r.get("depinning", {})
    if d:
        lines += ["## 2. Depinning (fig2_depinning.png)", "",
                  f"L = {d['L']}, K = {d['shakes']} shakes, {d['seeds']} seeds per point; "
                  f"criterion: {d['criterion']}; bisection to {100 * d['tolerance_relative']:g}%"
                  " of the mean-field value.", "",
                  "| nbar | gamma_0 measured | mean field |", "| --- | --- | --- |"]
        lines += [f"| {row['nbar']:g} | {_fmt(row['gamma0'], row.get('gamma0_err'))} | "
                  f"{row['gamma0_mean_field']:.3g} |" for row in d["rows"]]
        if "slope_fit" in d:
            sf, mf = d["slope_fit"], d["slope_fit_mean_field"]
            lines += ["", f"log-log slope of gamma_0 vs nbar: {_fmt(sf['slope'], sf['slope_err'])}"
                      f" (mean-field curve over the same nbar: {mf['slope']:.3g})"]
        lines.append("")
    c = r.get("coarsening", {})
    if c:
        lines += ["## 3-6. Coarsening, growth exponent, onset, predictability", "",
                  f"L = {c['L']}, K = {c['shakes']} shakes, {c['seeds']} seeds per gamma. "
                  "Fits of the seed-mean of ln V; +- is the bootstrap standard error over "
                  "seeds.", "",
                  "| gamma | k0 | z | ks | runs grown | std log10 k0 |",
                  "| --- | --- | --- | --- | --- | --- |"]
        spread = c["spread"]
        for i, g in enumerate(c["gammas"]):
            f = c["fits"][f"{g:g}"]
            lines.append(f"| {g:g} | {_fmt(f.get('k0'), f.get('k0_se'))} | "
                         f"{_fmt(f.get('z'), f.get('z_se'))} | {_fmt(f.get('ks'), f.get('ks_se'))}"
                         f" | {_fmt(f.get('frac_grew'))} | {_fmt(spread['std_log10_k0'][i])} |")
        if "z_fit" in c:
            z = c["z_fit"]
            lines += ["", f"z(gamma) = ({_fmt(z['slope'], z['slope_err'])}) gamma + "
                      f"({_fmt(z['intercept'], z['intercept_err'])}), R^2 = {z['r2']:.3g}"]
        if "log10k0_fit" in c:
            z = c["log10k0_fit"]
            lines += [f"log10 k0 = ({_fmt(z['slope'], z['slope_err'])}) log10 gamma + "
                      f"({_fmt(z['intercept'], z['intercept_err'])}), R^2 = {z['r2']:.3g}"]
        lines += [f"gamma_c = {_fmt(c['gamma_c'])} ({c['gamma_c_criterion']})", ""]
    lines += ["Definitions: see the docstring of tiheap/experiments/reproduce.py and "
              "tiheap/analysis/*.py.", ""]
    (out / "report.md").write_text("\n".join(lines))
