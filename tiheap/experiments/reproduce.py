"""`python -m tiheap reproduce`: the six standard questions, answered.

Runs the ensembles that the questions of docs/model.md need (as sweeps on
one Dask cluster, each into its own zarr store under <out>/stores, so an
interrupted `reproduce` resumes where it stopped), fits them with
`tiheap.analysis`, and writes the figures and a report (report.md, and
report.json in strict JSON: undefined values are null).

| question | runs | figure |
| --- | --- | --- |
| 1 morphology | gamma = 4 and 7, one seed, snapshots at k = 5, 10, 15, 30, 50 | fig1 |
| 2 depinning | a bisection on gamma per (nbar, seed), nbar = 0.5 .. 10 | fig2 |
| 3 coarsening | gamma = 6, 8, 10, 12, 14 x seeds, at every L of the preset | fig3 |
| 4 growth exponent | growth-stage fits of question 3's runs; z(gamma) per L | fig4 |
| 5 onset time | the same fits; log10 k0 against log10 gamma per L | fig5 |
| 6 predictability | gamma = 10 .. 20 in steps of 1 x 20 seeds: onset distribution | fig6, fig7 |

Definitions (each also in report.json under "definitions"):

* Stages: `tiheap.analysis.growth` (flat, growth V ~ k^z, optional slower
  crossover, optional saturation; BIC picks the pieces). Each answer is the
  median over runs of the runs' own fits, +- half its 68% bootstrap interval;
  the fit of the mean of ln V is given beside it, and the three-piece fit of
  `tiheap.analysis.stages` for comparison.
* Depinning: `tiheap.experiments.depinning_scan` (a threshold per seed; the
  mean over seeds, its error from seed scatter and bracket).
* Finite size: the same fits at each L, on the first `fs_seeds` seeds at
  every L (the same seeds everywhere); a quantity has converged at the
  smallest L from which on its values at every pair of L agree within twice
  their combined errors. The gas hop bound: a site emptied of grains rebounds with
  alpha(0) = n0sq / n1sq, so its hops reach Rmax = xi (alpha(0) gamma)^2; the
  smallest L listed for a gamma is the smallest L of the preset with Rmax < L/2.
* gamma_c: `tiheap.analysis.predictability.onset_change`.
"""

from __future__ import annotations

import contextlib
import math
import os
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

# (The duplicates tool pairs this import list and the constants below with
# tests/test_calibrate.py's imports by their shape alone: other names, no shared code.)
from ..analysis import (
    ensemble_fit,
    gamma_trends,
    growth_ensemble,
    mean_field_gamma0,
    onset_censored_change,
    onset_change,
    z_by_average,
)
from ..analysis.growth import GROWTH_QUANTITIES
from ..errors import UserError
from ..params import Params
from ..provenance import __version__
from . import coarsening_evidence as co
from . import coarsening_figures as cf
from . import figures
from .depinning_map import slopes
from .depinning_scan import MOBILE_FLOOR, MOBILE_LAST, measure_runs, scan_thresholds
from .report import write_report

MORPHOLOGY_K = (5, 10, 15, 30, 50)
COARSENING_GAMMAS = (6.0, 8.0, 10.0, 12.0, 14.0)
ONSET_GAMMAS = tuple(float(g) for g in range(10, 21))
DEPINNING_NBAR = (0.5, 0.75, 1.0, 1.5, 2.0, 3.0, 4.0, 6.0, 8.0, 10.0)
PRESETS = ("quick", "study")
#: The parts, in the order they run; `--parts` picks some of them.
PARTS = ("morphology", "coarsening", "structure", "onset", "depinning")
#: Sub-ranges of nbar for the depinning slope (thin, few-layer, thick layers).
DEPINNING_SUBRANGES = ((0.0, 1.0), (1.0, 3.0), (3.0, math.inf))


#: The model's readings that `reproduce --nbar/--xi` passes through to every run.
READINGS = ("nbar", "xi")


def _check_readings(readings: dict[str, float]) -> dict[str, float]:
    """Only READINGS, each valid as a parameter (a physicist-readable refusal)."""
    bad = sorted(set(readings) - set(READINGS))
    if bad:
        raise UserError(f"reproduce passes through only {', '.join(READINGS)}, not "
                        f"{', '.join(bad)}")
    out = {k: float(v) for k, v in readings.items() if v is not None}
    Params(**out)  # ParameterError (a UserError) for nbar <= 0, xi <= 0, ...
    return out


def _readings_tag(readings: dict[str, float]) -> str:
    """'' for the defaults, else e.g. '_nbar0.8_xi4.214' (a store name suffix)."""
    p0 = Params()
    return "".join(f"_{k}{v:.6g}" for k, v in sorted(readings.items()) if v != getattr(p0, k))


@dataclass(frozen=True)
class Sizes:
    """How big each part is: `QUICK` for CI, `STUDY` for the answers."""

    preset: str
    morph_L: int
    coarse_Ls: tuple[int, ...]
    coarse_shakes: tuple[int, ...]  # one per L
    coarse_seeds: tuple[int, ...]  # one per L
    study_L: int  # the L whose fits answer questions 3-5
    fs_seeds: int  # seeds used at every L for the finite-size table
    onset_L: int
    onset_shakes: int
    onset_seeds: int
    depin_L: int
    depin_shakes: int
    depin_seeds: int
    depin_nbar: tuple[float, ...]
    depin_tol: float  # relative to the mean-field value
    depin_mobile_shakes: int = 10  # K of the "mobile" criterion (K-independent from ~5)
    coarse_gammas: tuple[float, ...] = COARSENING_GAMMAS
    onset_gammas: tuple[float, ...] = ONSET_GAMMAS
    n_boot: int = 200


QUICK = Sizes(preset="quick", morph_L=32, coarse_Ls=(16, 24), coarse_shakes=(30, 30),
              coarse_seeds=(3, 3), study_L=24, fs_seeds=3, onset_L=24, onset_shakes=30,
              onset_seeds=4, depin_L=16, depin_shakes=15, depin_seeds=2,
              depin_nbar=(1.0, 2.0), depin_tol=0.15, coarse_gammas=(6.0, 10.0, 14.0),
              onset_gammas=(5.0, 6.0, 8.0, 10.0), n_boot=30)
#: Sizes from the finite-size study of docs/results/answers.md. Wall time on a
#: 2-core machine: about 3 h with the converged avalanche of issue #26 (1.6 h
#: before it), most of it L = 256 and 512; that page has each part's time.
STUDY = Sizes(preset="study", morph_L=128, coarse_Ls=(64, 128, 256, 512),
              coarse_shakes=(300, 200, 150, 100), coarse_seeds=(10, 10, 10, 10), study_L=512,
              fs_seeds=4, onset_L=128, onset_shakes=80, onset_seeds=20, depin_L=64,
              depin_shakes=30, depin_seeds=8, depin_nbar=DEPINNING_NBAR, depin_tol=0.02)
SIZES = {"quick": QUICK, "study": STUDY}


@dataclass
class Report:
    sizes: dict
    version: str
    wall_s: dict[str, float] = field(default_factory=dict)
    results: dict[str, Any] = field(default_factory=dict)


def reproduce(out: Path, quick: bool = False, workers: int | None = None,
              scheduler: str | None = None, progress: bool | str | None = True,
              preset: str | None = None, readings: dict[str, float] | None = None,
              parts: list[str] | tuple[str, ...] | None = None) -> Report:
    """Run every part (or those in `parts`, from `PARTS`), write the figures,
    report.md and report.json into `out`.

    parts: a subset runs in PARTS's order and the report says which parts it
    holds; "structure" reads the morphology and study-L coarsening stores, so it
    needs those two parts with it.

    progress: as run_sweep's (True or None: a bar on a terminal, a line per run in
    a log; False: nothing); unless it is off, each part also says when it starts
    and ends, on stderr, since the study preset runs for hours.

    readings: model parameters the text leaves open (``nbar``, ``xi``) for every
    run; nbar is not applied to the depinning scan, whose axis it is. Stores
    of a non-default reading are named after it, so readings never mix.
    """
    try:
        import matplotlib  # noqa: F401  (only to fail early, before hours of runs)
    except ImportError:
        raise UserError("reproduce draws its figures with matplotlib, which is not "
                        "installed: pip install 'tiheap[plots]' (or pip install "
                        "matplotlib)") from None
    # Lazy: Dask and the sweep runner cost ~1 s to import, and `tiheap analyze`
    # users who only read this module's sizes need neither.
    import dask

    from ..sweep.runner import DASK_CONFIG

    name = preset or ("quick" if quick else "study")
    if name not in SIZES:
        raise UserError(f"unknown preset {name!r}; choose one of {', '.join(PRESETS)}")
    sizes = SIZES[name]
    chosen = _check_parts(parts)
    out = Path(out)
    quiet = progress is False or progress == "none"

    def say(line: str) -> None:
        if not quiet:
            print(line, file=sys.stderr, flush=True)

    (out / "stores").mkdir(parents=True, exist_ok=True)
    report = Report(sizes=asdict(sizes), version=__version__)
    report.results["mode"] = name
    report.results["parts"] = list(chosen)
    report.results["parts_not_run"] = [p for p in PARTS if p not in chosen]
    readings = _check_readings(readings or {})
    report.results["readings"] = {k: readings.get(k, getattr(Params(), k)) for k in READINGS}
    with dask.config.set(DASK_CONFIG), _client(workers, scheduler) as client:
        ctx = _Ctx(out, sizes, client, progress, report, readings)
        by_name = {"morphology": _morphology, "coarsening": _coarsening,
                   "structure": _structure, "onset": _onset, "depinning": _depinning}
        parts = [by_name[p] for p in chosen]
        # Every fixed sweep first, back to back: fitting one L takes minutes of the
        # driver while the workers would wait; the parts then find their runs done.
        runs_first = [d for p in chosen for d in fixed_sweeps(sizes, p)]
        t = time.perf_counter()
        for j, spec in enumerate(runs_first, 1):
            say(f"tiheap reproduce: sweep {j} of {len(runs_first)}, {spec[0]} (every sweep "
                "runs before the fits)")
            ctx.sweep(*spec)
        if runs_first:
            report.wall_s["sweeps"] = time.perf_counter() - t
        for i, part in enumerate(parts, 1):
            t = time.perf_counter()
            label = part.__name__.strip("_")
            say(f"tiheap reproduce: part {i} of {len(parts)}, {label}")
            part(ctx)
            report.wall_s[label] = time.perf_counter() - t
            say(f"tiheap reproduce: {label} done in {report.wall_s[label]:.0f} s")
    t = time.perf_counter()
    figures.draw_all(out, report)
    report.wall_s["figures"] = time.perf_counter() - t
    write_report(out, report, __doc__ or "")
    return report


def _check_parts(parts: list[str] | tuple[str, ...] | None) -> tuple[str, ...]:
    """The parts to run, in PARTS's order; a user's mistake is one line."""
    if parts is None:
        return PARTS
    if not parts:
        raise UserError("give at least one part")
    wrong = [p for p in parts if p not in PARTS]
    if wrong:
        raise UserError(f"unknown part {', '.join(map(repr, wrong))}; choose from "
                        f"{', '.join(PARTS)}")
    if "structure" in parts and not {"morphology", "coarsening"} <= set(parts):
        raise UserError("the part 'structure' reads the morphology and coarsening stores: "
                        "give --parts morphology coarsening structure")
    return tuple(p for p in PARTS if p in parts)


@dataclass
class _Ctx:
    out: Path
    sizes: Sizes
    client: Any
    progress: bool | str | None
    report: Report
    readings: dict[str, float] = field(default_factory=dict)

    def sweep(self, name: str, base: dict, axes: dict, snapshots: dict | None = None):
        """Run (or resume) one sweep into stores/<name>.zarr and open it; the readings
        go into its base, and into its name when they are not the defaults."""
        # Lazy, as in `reproduce`: the sweep modules pull in Dask and zarr.
        from ..sweep.dataset import open_sweep
        from ..sweep.runner import run_sweep
        from ..sweep.spec import parse_spec

        base = {**{k: v for k, v in self.readings.items() if k not in axes}, **base}
        name += _readings_tag(self.readings)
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
        from distributed import Client  # lazy: see `reproduce`

        from ..sweep.runner import client_kwargs, local_cluster

        self._stack = contextlib.ExitStack()
        if self.scheduler:
            return self._stack.enter_context(Client(**client_kwargs(self.scheduler)))
        n = self.workers or os.cpu_count() or 1
        cluster = self._stack.enter_context(local_cluster(n))
        return self._stack.enter_context(Client(cluster))

    def __exit__(self, *exc) -> None:
        self._stack.close()


def _V(ds) -> tuple[np.ndarray, np.ndarray, list[float]]:
    """(k, V (gamma, seed, k), gammas) of a sweep over gamma and seeds."""
    V = ds["V"].transpose("gamma", "seed", "k").values
    return ds["k"].values, np.asarray(V, dtype=np.float64), [float(g) for g in ds["gamma"].values]


# ---- the parts ---------------------------------------------------------------

#: (store name, base, axes, snapshots): one sweep whose runs do not depend on
#: any fit, so reproduce can run it before fitting anything.
SweepDef = tuple[str, dict, dict, dict]


def fixed_sweeps(sz: Sizes, part: str) -> list[SweepDef]:
    """The sweeps of a part that are fixed in advance (the depinning scan is a
    bisection, so it has none): the parts read exactly these."""
    if part == "morphology":
        return [("morphology", {"L": sz.morph_L, "shakes": max(MORPHOLOGY_K)},
                 {"gamma": [4.0, 7.0], "seeds": [0]}, {"at": list(MORPHOLOGY_K)})]
    if part == "coarsening":
        return [(f"coarsening_L{L}", {"L": L, "shakes": K},
                 {"gamma": list(sz.coarse_gammas), "seeds": seeds}, {"log": 10})
                for L, K, seeds in zip(sz.coarse_Ls, sz.coarse_shakes, sz.coarse_seeds,
                                       strict=True)]
    if part == "onset":
        return [(f"onset_L{sz.onset_L}", {"L": sz.onset_L, "shakes": sz.onset_shakes},
                 {"gamma": list(sz.onset_gammas), "seeds": sz.onset_seeds}, {"log": 4})]
    return []


def _morphology(ctx: _Ctx) -> None:
    (spec,) = fixed_sweeps(ctx.sizes, "morphology")
    ds = ctx.sweep(*spec)
    snaps = ds["snapshots"].isel(seed=0).values  # (gamma, snap, x, y)
    np.savez_compressed(ctx.out / "stores" / "morphology_snapshots.npz", snapshots=snaps,
                        k=np.asarray(ds["snapshot_k"].values), gamma=ds["gamma"].values)
    V = ds["V"].isel(seed=0).values
    ctx.report.results["morphology"] = {
        "L": ctx.sizes.morph_L, "gamma": [4.0, 7.0], "k": list(MORPHOLOGY_K),
        "V_at_k": {f"{g:g}": [float(V[i, k]) for k in MORPHOLOGY_K]
                   for i, g in enumerate(ds["gamma"].values)},
        "snapshots_file": "stores/morphology_snapshots.npz"}


def gas_hop_range(gamma: float, xi: float = 5.959, n0sq: float = 1 / 3,
                  n1sq: float = 2 / 3) -> float:
    """Rmax of an empty site's rebound, xi (alpha(0) gamma)^2 (the longest hop)."""
    return xi * (n0sq / n1sq * gamma) ** 2


def _coarsening(ctx: _Ctx) -> None:
    sz = ctx.sizes
    p0 = Params()
    by_L: dict[str, Any] = {}
    for L, K, seeds, spec in zip(sz.coarse_Ls, sz.coarse_shakes, sz.coarse_seeds,
                                 fixed_sweeps(sz, "coarsening"), strict=True):
        ds = ctx.sweep(*spec)
        k, V, gammas = _V(ds)
        entry: dict[str, Any] = {"L": L, "shakes": K, "seeds": seeds, "gammas": gammas}
        for label, n in (("all", seeds), ("fs", min(sz.fs_seeds, seeds))):
            rows = []
            for i, g in enumerate(gammas):
                fit = growth_ensemble(k, V[i, :n], n_boot=sz.n_boot,
                                      n_boot_mean=min(40, sz.n_boot), seed=0)
                row = {"gamma": g, "frac_grew": fit.frac_grew, "model": fit.fit.model}
                for q in GROWTH_QUANTITIES:
                    e = fit[q]
                    row[q] = {"median": e.median, "err": e.median_err, "iqr": e.iqr,
                              "n": e.n_defined, "mean_fit": e.mean_fit,
                              "mean_fit_se": e.mean_fit_se}
                # Question 3's average: the fit of the arithmetic mean of V, beside the
                # per-run medians and the fit of mean ln V; runs without a resolved
                # fast growth are labelled (tiheap.analysis.averaging).
                avg = z_by_average(k, V[i, :n], runs=fit.runs, n_boot=min(40, sz.n_boot),
                                   boot_mean_lnV=False, seed=0)
                row["z_by_average"] = asdict(avg.z)
                row["run_labels"] = avg.labels.counts
                if label == "all":
                    row["runs"] = [{"k0": f.k0, "z": f.z, "k1": f.k1, "ks": f.ks,
                                    "model": f.model, "grew": f.grew} for f in fit.runs]
                    row["three_piece"] = _three_piece(k, V[i, :n], sz.n_boot)
                rows.append(row)
            tr = gamma_trends(gammas, [r["z"]["median"] for r in rows],
                              [r["k0"]["median"] for r in rows],
                              z_err=[r["z"]["err"] for r in rows])
            tr["z_meanV_fit"] = gamma_trends(
                gammas, [r["z_by_average"]["mean_V"] for r in rows],
                [r["k0"]["median"] for r in rows],
                z_err=[r["z_by_average"]["mean_V_se"] for r in rows])["z_line"]
            entry[label] = {"n_seeds": n, "rows": rows, **tr}
        if L == sz.study_L:
            entry["V"] = V.tolist()
            entry["k"] = k.tolist()
        by_L[str(L)] = entry
    ctx.report.results["coarsening"] = {
        "study_L": sz.study_L, "by_L": by_L,
        "finite_size": _finite_size(by_L, sz, p0),
        "gas_hop_Rmax": {f"{g:g}": gas_hop_range(g, p0.xi, p0.n0sq, p0.n1sq)
                         for g in sz.coarse_gammas}}


def _three_piece(k: np.ndarray, V: np.ndarray, n_boot: int) -> dict[str, Any]:
    f = ensemble_fit(k, V, n_boot=min(40, n_boot), seed=0)
    return {q: {"mean_fit": f[q].mean_fit, "mean_fit_se": f[q].mean_fit_se,
                "median": f[q].median} for q in ("k0", "z", "ks")}


def _finite_size(by_L: dict[str, Any], sz: Sizes, p0) -> dict[str, Any]:
    """Which answers converge with L (on the same seeds at every L), and where gas
    hops fit in half the lattice."""
    Ls = sorted(int(a) for a in by_L)
    table = []
    for q in ("z", "k0", "k1"):
        for i, g in enumerate(sz.coarse_gammas):
            vals = []
            for L in Ls:
                r = by_L[str(L)]["fs"]["rows"][i][q]
                vals.append((L, r["median"], r["err"]))
            conv = None
            for j in range(len(vals) - 1):
                tail = vals[j:]
                if any(None in (a, ea) for _, a, ea in tail):
                    continue
                if all(abs(a - b) <= 2.0 * math.hypot(ea, eb)
                       for i, (_, a, ea) in enumerate(tail) for _, b, eb in tail[i + 1:]):
                    conv = vals[j][0]
                    break
            table.append({"quantity": q, "gamma": g, "values": vals, "converged_at_L": conv})
    gas = {}
    for g in sz.coarse_gammas:
        R = gas_hop_range(g, p0.xi, p0.n0sq, p0.n1sq)
        ok = [L for L in Ls if R < L / 2]
        gas[f"{g:g}"] = {"Rmax": R, "smallest_L": ok[0] if ok else None,
                         "needs_L_above": 2 * R}
    return {"Ls": Ls, "table": table, "gas_hops_below_half_L": gas,
            "criterion": "the smallest L from which on the values at all pairs of L agree "
                         "within 2 combined errors (errors: half the 68% bootstrap "
                         "interval of the median over the same seeds)"}


def _structure(ctx: _Ctx) -> None:
    """Issue #13's figures from the saved snapshots: S(q, k) and its collapse at
    gamma = 7 (the morphology run) and 10 (the study L), N(k) and the gas
    fraction for every coarsening gamma, and R against V^(1/3)."""
    from ..sweep.dataset import open_sweep  # lazy: zarr and xarray, as in _Ctx.sweep

    sz = ctx.sizes
    stores = ctx.out / "stores"
    ds = open_sweep(stores / f"coarsening_L{sz.study_L}.zarr")
    obs, _ = co.snapshot_observables(ds, keep_masses=False)
    gammas = [float(g) for g in obs["gamma"].values]
    results = [co.ensemble_coarsening(obs, ds, g) for g in gammas]
    figs = [cf.fig_census(ctx.out / "fig9_census.png", results,
                          title=f"L = {sz.study_L}, mean over seeds"),
            cf.fig_lengths(ctx.out / "fig10_lengths.png", results,
                           title=f"L = {sz.study_L}: R = 2 pi / q1 against l = V^(1/3)")]
    shown = [(f"L = {sz.study_L}", r) for r in results if r["gamma"] == 10.0]
    dm = open_sweep(stores / "morphology.zarr")
    om, _ = co.snapshot_observables(dm, keep_masses=False)
    shown.insert(0, (f"L = {sz.morph_L}, one run", co.ensemble_coarsening(om, dm, 7.0)))
    for where, r in shown:
        figs.append(cf.fig_structure_factor(
            ctx.out / f"fig8_structure_factor_gamma{r['gamma']:g}.png", r["q"], r["S_ens"],
            r["k"], collapse_ks=r["collapse"]["ks"], noise=r["collapse"]["noise_split_half"],
            title=f"gamma = {r['gamma']:g}, {where}"))

    def summary(r: dict[str, Any]) -> dict[str, Any]:
        g = r["R_growth"]
        return {"gamma": r["gamma"], "L": r["L"], "seeds": r["seeds"],
                "R_exponent": g["fit"]["slope"] if g["fit"] else None,
                "R_exponent_err": g["fit"]["slope_err"] if g["fit"] else None,
                "z_over_3": g["z_over_3"], "R_window": g["window"],
                "collapse_spread": r["collapse"]["spread_variance"],
                "collapse_noise": r["collapse"]["noise_split_half"],
                "R_over_l_late": r["late"]["R_over_l"],
                "R_over_l_late_rel_spread": r["late"]["R_over_l_rel_spread"],
                "heaps_last": r["census"]["heaps"][-1],
                "gas_fraction_last": r["census"]["gas_fraction"][-1]}

    ctx.report.results["structure"] = {
        "definitions": "docs/coarsening.md", "figures": [p.name for p in figs],
        "by_gamma": [summary(r) for r in results],
        "gamma7_morphology": summary(shown[0][1])}


def _onset(ctx: _Ctx) -> None:
    sz = ctx.sizes
    (spec,) = fixed_sweeps(sz, "onset")
    ds = ctx.sweep(*spec)
    k, V, gammas = _V(ds)
    k0s, rows = [], []
    for i, g in enumerate(gammas):
        fit = growth_ensemble(k, V[i], n_boot=sz.n_boot, n_boot_mean=0, seed=0)
        k0 = [f.k0 if f.grew else None for f in fit.runs]
        k0s.append(k0)
        rows.append({"gamma": g, "k0_runs": k0, "z_median": fit["z"].median,
                     "k0_median": fit["k0"].median, "frac_grew": fit.frac_grew})
    try:
        # Runs that never grew within K are censored, not k0 = K (issue #17 item 1).
        c = onset_censored_change(gammas, k0s, sz.onset_shakes, n_boot=sz.n_boot, seed=0)
        change = {k: v for k, v in asdict(c).items() if k != "survival"} | {
            "verdict": c.verdict, "frac_grew": [1.0 - f for f in c.frac_flat],
            "median_log10_k0": c.q50_log10}
        why = None
    except ValueError as e:  # e.g. too few gammas
        change, why = None, str(e)
    try:
        old = asdict(onset_change(gammas, k0s, sz.onset_shakes, n_boot=sz.n_boot, seed=0))
    except ValueError:
        old = None
    show = {}
    for g in (10.0, 14.0):
        if g in gammas:
            show[f"{g:g}"] = V[gammas.index(g), :10].tolist()
    ctx.report.results["onset"] = {"L": sz.onset_L, "shakes": sz.onset_shakes,
                                   "seeds": sz.onset_seeds, "rows": rows,
                                   "change": change, "change_error": why, "k": k.tolist(),
                                   "change_k0_at_K": old,
                                   "V_shown": show}


def _depinning(ctx: _Ctx) -> None:
    """Both thresholds per seed: "heaps" (V(K)/V(0) >= 1.1 within depin_shakes) and
    "mobile" (mass still moving over the last shakes of depin_mobile_shakes);
    `depinning_scan`. The report's "depinning" is the heaps result, as before,
    with the mobile one under "mobile"."""
    sz = ctx.sizes
    client = ctx.client
    n_workers = max(1, len(client.scheduler_info().get("workers", {})))

    def submit(lists):
        return client.gather(client.map(measure_runs, lists, pure=False))

    xi = ctx.readings.get("xi", Params().xi)
    tag = _readings_tag({"xi": xi})
    out = {}
    for criterion, K in (("heaps", sz.depin_shakes), ("mobile", sz.depin_mobile_shakes)):
        journal = ctx.out / "stores" / f"depinning_L{sz.depin_L}_K{K}{tag}.jsonl"
        rows = scan_thresholds(sz.depin_nbar, list(range(sz.depin_seeds)),
                               {"L": sz.depin_L, "shakes": K, "xi": xi}, tol=sz.depin_tol,
                               criterion=criterion, journal=journal, submit=submit,
                               tasks=n_workers)
        p0 = Params()
        for r in rows:
            # The noise bound: the thinnest initial site, nbar (1 - delta), depins first.
            r["gamma0_first_site"] = float(mean_field_gamma0(r["nbar"] * (1 - p0.delta),
                                                             xi=xi))
        what = ("V(K)/V(0) >= 1.1" if criterion == "heaps" else
                f"hops per site >= {MOBILE_FLOOR:g} over the last {MOBILE_LAST} shakes")
        res: dict[str, Any] = {"L": sz.depin_L, "shakes": K, "seeds": sz.depin_seeds,
                               "tolerance_relative": sz.depin_tol, "xi": xi,
                               "criterion": f"{criterion}: {what}, per seed; bisection on "
                               "gamma", "rows": rows,
                               "slopes": slopes(rows, DEPINNING_SUBRANGES)}
        if res["slopes"]:
            res["slope_fit"] = res["slopes"][0]["measured"]
            res["slope_fit_mean_field"] = res["slopes"][0]["mean_field"]
        out[criterion] = res
    ctx.report.results["depinning"] = out["heaps"] | {"mobile": out["mobile"]}
