"""Figures and evidence of coarsening beyond V (issue #13): S(q, k) and its
collapse, N(k) and the gas fraction, R(k) against V(k)^(1/3).

The drawing functions take plain arrays or the dicts of
`tiheap.experiments.coarsening_evidence.ensemble_coarsening`; `evidence` runs
the whole chain on opened sweeps (`tiheap.open_sweep`) and writes the figures
and a small JSON of numbers. From the command line:

    python -m tiheap.experiments.coarsening_figures STORE.zarr [STORE.zarr ...]
        --out DIR [--collapse-gamma G ...] [--detail-L L ...]

Definitions are those of tiheap/analysis/fields.py and scaling.py (docs/coarsening.md).
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..analysis.scaling import DEFAULT_COLLAPSE_WINDOW, scaling_collapse
from ..output.jsonio import dumps, to_jsonable
from . import coarsening_evidence as ev
from .plotting import pyplot, save_figure


def _colors(n: int):
    return pyplot().cm.viridis(np.linspace(0.0, 0.9, max(n, 1)))


# ---- S(q, k) and its collapse ---------------------------------------------------------


def fig_structure_factor(path: Path, q: np.ndarray, S: np.ndarray, ks: Sequence[int], *,
                         collapse_ks: Sequence[int] | None = None, title: str = "",
                         window: tuple[float, float] = DEFAULT_COLLAPSE_WINDOW,
                         noise: float | None = None) -> Path:
    """Left: S(q) at each snapshot k (rows of S, shells q). Middle and right:
    the collapse of the snapshots `collapse_ks` (default all with k >= 1),
    normalised by the variance (shape) and by q1^2 alone, with the spread in
    the window."""
    plt = pyplot()
    ks = np.asarray(ks)
    sel_k = ks[ks >= 1] if collapse_ks is None else np.asarray(collapse_ks)
    fig, axes = plt.subplots(1, 3, figsize=(13.5, 4.2), layout="constrained")
    cols = _colors(len(ks))
    pos = q > 0
    for j, k in enumerate(ks):
        if k < 1 or not np.any(S[j][pos] > 0):
            continue
        axes[0].loglog(q[pos], S[j][pos], color=cols[j], lw=1.2, label=f"k = {int(k)}")
    axes[0].axvline(math.pi, color="0.7", lw=0.8)
    axes[0].set(xlabel="q (1/a)", ylabel="S(q)", title="S(q, k), mean over seeds")
    axes[0].legend(fontsize=7, ncol=2)
    rows = [j for j, k in enumerate(ks) if k in set(sel_k.tolist())]
    for ax, norm, label in ((axes[1], "variance", "q1^2 S / (integral of q S dq)"),
                            (axes[2], "q1^2", "q1^2 S")):
        c = scaling_collapse(q, S[rows], normalize=norm, window=window)
        for x, F, j in zip(c.x, c.F, rows, strict=False):
            ax.loglog(x, F, color=cols[j], lw=1.2, label=f"k = {int(ks[j])}")
        ax.axvspan(*window, color="0.9", zorder=0)
        extra = f", halves of the seeds {noise:.3f}" if (noise is not None and norm ==
                                                          "variance") else ""
        ax.set(xlabel="x = q / q1", ylabel=label,
               title=f"collapse ({norm}): spread {c.spread:.3f}{extra}")
        ax.title.set_fontsize(9)
        ax.legend(fontsize=7)
    if title:
        fig.suptitle(title)
    return save_figure(fig, path)


# ---- N(k), gas fraction ------------------------------------------------------------------


def fig_census(path: Path, results: Sequence[dict[str, Any]], title: str = "") -> Path:
    """N(k) and the gas fraction against k (snapshot shakes, k >= 1) for each
    gamma's `ensemble_coarsening` dict: mean over seeds, standard-error bars."""
    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(10.5, 4.0), layout="constrained")
    for r, col in zip(results, _colors(len(results)), strict=True):
        k = np.asarray(r["k"])
        m = k >= 1
        c = r["census"]
        for ax, name in ((axes[0], "heaps"), (axes[1], "gas_fraction")):
            ax.errorbar(k[m], np.asarray(c[name])[m], yerr=np.asarray(c[name + "_err"])[m],
                        fmt="o-", ms=3, capsize=2, color=col, label=f"gamma = {r['gamma']:g}")
    axes[0].set(xscale="log", yscale="log", xlabel="k (shakes)", ylabel="N (heaps)",
                title="Heap count")
    axes[1].set(xscale="log", xlabel="k (shakes)", ylabel="gas fraction",
                title="Mass outside heaps / total mass")
    for ax in axes:
        ax.legend(fontsize=7)
    if title:
        fig.suptitle(title)
    return save_figure(fig, path)


# ---- R(k) against V(k)^(1/3) -------------------------------------------------------------


def fig_lengths(path: Path, results: Sequence[dict[str, Any]], title: str = "") -> Path:
    """Left: R_ens = 2 pi / q1 against l = V^(1/3) at the snapshot shakes
    (k >= 1), with the slope-1 line through the last collapse point; right:
    R / l against k."""
    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(10.5, 4.0), layout="constrained")
    for r, col in zip(results, _colors(len(results)), strict=True):
        k = np.asarray(r["k"])
        m = k >= 1
        R, ll = np.asarray(r["R_ens"]), np.asarray(r["l_gm"])
        inc = np.isin(k, r["collapse"]["ks"])
        axes[0].loglog(ll[m], R[m], "-", color=col, lw=0.8)
        axes[0].loglog(ll[inc], R[inc], "o", color=col, ms=4, label=f"gamma = {r['gamma']:g}")
        axes[0].loglog(ll[m & ~inc], R[m & ~inc], "o", mfc="none", color=col, ms=4)
        axes[1].semilogx(k[m], (R / ll)[m], "o-", color=col, ms=3)
    L = results[0]["L"] if results else None
    if L:
        axes[0].axhline(L / 4, color="0.6", lw=0.8, ls=":")
    lo, hi = axes[0].get_xlim()
    xs = np.array([lo, hi])
    for c0 in (8.0, 16.0):
        axes[0].loglog(xs, c0 * xs, color="0.8", lw=0.8, ls="--", zorder=0)
    axes[0].set(xlabel="l = V^(1/3) (grains)", ylabel="R = 2 pi / q1 (a)",
                title="Lateral length vs heaplet length (dashed: slope 1)")
    axes[0].legend(fontsize=7)
    axes[1].set(xlabel="k (shakes)", ylabel="R / l",
                title="Constant when one length scale")
    for ax in axes:
        ax.title.set_fontsize(9)
    if title:
        fig.suptitle(title + " (filled: R <= L/4, used in the collapse)")
    return save_figure(fig, path)


def fig_finite_size(path: Path, by_L: dict[int, Sequence[dict[str, Any]]],
                    gammas: Sequence[float]) -> Path:
    """R_ens(k) and l(k) = V^(1/3) at the snapshot shakes for each lattice size,
    one panel per gamma: where the curves of two L agree, L does not matter."""
    plt = pyplot()
    fig, axes = plt.subplots(1, len(gammas), figsize=(4.2 * len(gammas), 3.8),
                             layout="constrained", squeeze=False)
    Ls = sorted(by_L)
    for ax, g in zip(axes[0], gammas, strict=True):
        for L, col in zip(Ls, _colors(len(Ls)), strict=True):
            r = next((x for x in by_L[L] if x["gamma"] == g), None)
            if r is None:
                continue
            k = np.asarray(r["k"])
            m = k >= 1
            ax.loglog(k[m], np.asarray(r["R_ens"])[m], "o-", ms=3, color=col,
                      label=f"R, L = {L}")
            ax.loglog(k[m], 10 * np.asarray(r["l_gm"])[m], "s--", ms=3, color=col, lw=0.8,
                      label=f"10 l, L = {L}")
            ax.axhline(L / 4, color=col, lw=0.6, ls=":")
        ax.set(xlabel="k (shakes)", ylabel="length (a)", title=f"gamma = {g:g}")
        ax.legend(fontsize=6)
    fig.suptitle("R = 2 pi / q1 and 10 V^(1/3) by lattice size (dotted: L/4)")
    return save_figure(fig, path)


# ---- heap-size distribution --------------------------------------------------------------


def fig_heap_sizes(path: Path, dists: dict[str, dict[str, Any]], title: str = "") -> Path:
    """Scaled heap-mass distributions P(m / <m>), one curve per label (e.g. a shake)."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(5.5, 4.0), layout="constrained")
    for (label, d), col in zip(dists.items(), _colors(len(dists)), strict=True):
        ok = d["density"] > 0
        ax.loglog(d["centers"][ok], d["density"][ok], "o-", ms=3, color=col,
                  label=f"{label} ({d['n_heaps']} heaps)")
    ax.set(xlabel="m / <m>", ylabel="probability density", title=title or "Heap masses")
    ax.legend(fontsize=7)
    return save_figure(fig, path)


# ---- the whole chain on sweeps ----------------------------------------------------------


def _jsonable(r: dict[str, Any]) -> dict[str, Any]:
    """A result without its arrays, for coarsening.json: strict JSON, floats
    to 6 significant digits."""
    return to_jsonable({k: v for k, v in r.items() if k not in ("S_ens", "q")}, digits=6)


def evidence(stores: Sequence[str | Path], out: str | Path, *,
             collapse_gammas: Sequence[float] | None = None,
             heap_size_ks: Sequence[int] | None = None,
             detail_Ls: Sequence[int] | None = None) -> dict[str, Any]:
    """For each sweep store: snapshot observables, `ensemble_coarsening` per
    gamma, the figures (S(q, k) and collapse per gamma in `collapse_gammas`,
    default every gamma; census; lengths; heap sizes at `heap_size_ks`, default
    the last three snapshot shakes with k >= 1) and ``coarsening.json`` in `out`;
    with `detail_Ls`, the per-store figures only for those lattice sizes (the
    numbers for all). Returns the JSON's content."""
    from ..sweep.dataset import open_sweep

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    summary: dict[str, Any] = {"definitions": "docs/coarsening.md", "stores": {}}
    by_L: dict[int, list[dict[str, Any]]] = {}
    for store in stores:
        ds = open_sweep(store)
        obs, masses = ev.snapshot_observables(ds)
        L = int(obs.attrs["L"])
        tag = f"L{L}"
        gammas = [float(g) for g in obs["gamma"].values]
        results = [ev.ensemble_coarsening(obs, ds, g) for g in gammas]
        by_L[L] = results
        figs = []
        detail = detail_Ls is None or L in detail_Ls
        for r in results:
            if detail and (collapse_gammas is None or r["gamma"] in collapse_gammas):
                figs.append(fig_structure_factor(
                    out / f"sq_collapse_{tag}_gamma{r['gamma']:g}.png", r["q"],
                    np.asarray(r["S_ens"]), r["k"], collapse_ks=r["collapse"]["ks"],
                    noise=r["collapse"]["noise_split_half"],
                    title=f"L = {L}, gamma = {r['gamma']:g}, {r['seeds']} seeds"))
        if detail:
            figs.append(fig_census(out / f"census_{tag}.png", results,
                                   title=f"L = {L}, mean of {results[0]['seeds']} seeds"))
            figs.append(fig_lengths(out / f"lengths_{tag}.png", results, title=f"L = {L}"))
        ks = np.asarray(obs["snapshot_k"].values)
        hk = list(heap_size_ks) if heap_size_ks is not None else ks[ks >= 1][-3:].tolist()
        g_mid = gammas[len(gammas) // 2]
        dists = ev.heap_size_distributions(obs, masses, gammas.index(g_mid), hk, bins=10)
        if detail:
            figs.append(fig_heap_sizes(out / f"heap_sizes_{tag}_gamma{g_mid:g}.png", dists,
                                       title=f"Heap masses, L = {L}, gamma = {g_mid:g}"))
        summary["stores"][tag] = {
            "store": str(store), "L": L, "shakes": int(ds.sizes["k"]) - 1,
            "per_gamma": [_jsonable(r) for r in results],
            "heap_sizes_gamma": g_mid,
            "heap_sizes": {lab: {"centers": d["centers"].tolist(),
                                 "density": d["density"].tolist(), "n_heaps": d["n_heaps"],
                                 "mean_mass": d["mean_mass"]} for lab, d in dists.items()},
            "figures": [p.name for p in figs],
        }
    if len(by_L) > 1:
        common = sorted(set.intersection(*[{r["gamma"] for r in v} for v in by_L.values()]))
        pick = [g for g in common if collapse_gammas is None or g in collapse_gammas][:3]
        if pick:
            p = fig_finite_size(out / "finite_size.png", by_L, pick)
            summary["finite_size_figure"] = p.name
    (out / "coarsening.json").write_text(
        dumps(_jsonable(summary), indent=None, separators=(",", ":")) + "\n")
    return summary


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("stores", nargs="+")
    ap.add_argument("--out", required=True)
    ap.add_argument("--collapse-gamma", type=float, nargs="*", default=None)
    ap.add_argument("--detail-L", type=int, nargs="*", default=None,
                    help="draw the per-store figures only for these L")
    args = ap.parse_args(argv)
    s = evidence(args.stores, args.out, collapse_gammas=args.collapse_gamma,
                 detail_Ls=args.detail_L)
    def f(v, fmt=".3f"):
        return "n/a" if v is None else format(v, fmt)

    for tag, st in s["stores"].items():
        for r in st["per_gamma"]:
            c, g, one = r["collapse"], r["R_growth"]["fit"], r["lnR_vs_lnl"]
            print(f"{tag} gamma {r['gamma']:>4g}: collapse ks {c['ks']} spread "
                  f"{f(c['spread_variance'])} (q1^2: {f(c['spread_q1sq'])}, noise "
                  f"{f(c['noise_split_half'])}; early ks {c['early_ks']}: "
                  f"{f(c['early_spread_variance'])}; late ks {c['late_ks']}: "
                  f"{f(c['late_spread_variance'])}; pairs "
                  f"{[f(p['spread'], '.2f') for p in c['pairs']]}); R/l "
                  f"{f(r['R_over_l_collapse']['mean'], '.2f')}; dlnR/dlnl "
                  f"{f(one and one['slope'], '.2f')}; R exponent "
                  f"{f(g and g['slope'])} vs z/3 {f(r['R_growth']['z_over_3'])}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
