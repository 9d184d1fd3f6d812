"""The six standard figures, drawn with matplotlib from a reproduce report.

Each function reads only the report (and the morphology snapshots file), so
figures can be redrawn without rerunning anything.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def draw_all(out: Path, report) -> list[Path]:
    r = report.results
    paths = []
    if "morphology" in r:
        paths.append(fig1_morphology(out, r["morphology"]))
    if "depinning" in r:
        paths.append(fig2_depinning(out, r["depinning"]))
    if "coarsening" in r:
        c = r["coarsening"]
        paths += [fig3_coarsening(out, c), fig4_growth_exponent(out, c), fig5_onset(out, c),
                  fig6_predictability(out, c)]
    return paths


def fig1_morphology(out: Path, m: dict) -> Path:
    plt = _plt()
    z = np.load(out / m["snapshots_file"])
    snaps, ks, gammas = z["snapshots"], z["k"], z["gamma"]
    vmax = float(np.nanmax(snaps))
    fig, axes = plt.subplots(2, len(ks), figsize=(2.4 * len(ks) + 1.2, 5.0), squeeze=False,
                             layout="constrained")
    for i, g in enumerate(gammas):
        for j, k in enumerate(ks):
            ax = axes[i, j]
            im = ax.imshow(snaps[i, j].T, origin="lower", cmap="viridis", vmin=0, vmax=vmax,
                           interpolation="nearest")
            ax.set_xticks([])
            ax.set_yticks([])
            if i == 0:
                ax.set_title(f"k = {int(k)}")
            if j == 0:
                ax.set_ylabel(f"gamma = {g:g}")
    fig.colorbar(im, ax=axes, shrink=0.8, label="n (grains)")
    fig.suptitle(f"Morphology, L = {m['L']} (bright: heaplets, dark: granular gas)")
    return _save(fig, out / "fig1_morphology.png")


def fig2_depinning(out: Path, d: dict) -> Path:
    plt = _plt()
    from ..analysis import mean_field_gamma0

    rows = d["rows"]
    nb = np.array([r["nbar"] for r in rows])
    g0 = np.array([r["gamma0"] for r in rows], float)
    err = np.array([r.get("gamma0_err", math.nan) for r in rows], float)
    fig, ax = plt.subplots(figsize=(5.5, 4.2), layout="constrained")
    xs = np.linspace(0.9 * nb.min(), 1.1 * nb.max(), 200)
    ax.plot(xs, mean_field_gamma0(xs), "k--", label="mean field sqrt(1/xi)(nbar^2+n1sq)/n0sq")
    ax.errorbar(nb, g0, yerr=err, fmt="o", capsize=3, label="measured (bisection)")
    ax.set(xlabel="nbar (grains)", ylabel="gamma_0", title="Depinning threshold")
    ax.legend(loc="upper left", fontsize=8)
    ok = np.isfinite(g0)
    if ok.sum() >= 2:
        ins = ax.inset_axes([0.58, 0.1, 0.38, 0.38])
        ins.loglog(nb[ok], g0[ok], "o")
        sf = d.get("slope_fit")
        if sf:
            x = np.array([nb[ok].min(), nb[ok].max()])
            err = f"+-{sf['slope_err']:.2f}" if np.isfinite(sf["slope_err"]) else ""
            ins.loglog(x, 10 ** (sf["intercept"] + sf["slope"] * np.log10(x)), "-",
                       label=f"slope {sf['slope']:.2f}{err}")
            ins.legend(fontsize=7)
        ins.tick_params(labelsize=7)
    return _save(fig, out / "fig2_depinning.png")


def _series(c: dict):
    k = np.array(c["k"])
    V = np.array(c["V"], float)  # (gamma, seed, k)
    return k, V


def fig3_coarsening(out: Path, c: dict) -> Path:
    plt = _plt()
    k, V = _series(c)
    fig, ax = plt.subplots(figsize=(6, 4.5))
    use = k >= 1
    for i, g in enumerate(c["gammas"]):
        lv = np.log(V[i][:, use])
        mean = lv.mean(axis=0)
        se = lv.std(axis=0, ddof=1) / math.sqrt(lv.shape[0]) if lv.shape[0] > 1 else 0 * mean
        ax.plot(k[use], np.exp(mean), label=f"gamma = {g:g}")
        ax.fill_between(k[use], np.exp(mean - se), np.exp(mean + se), alpha=0.25)
    ax.set(xscale="log", yscale="log", xlabel="shake k", ylabel="V = l^3",
           title=f"Coarsening, L = {c['L']}, mean of {c['seeds']} runs (band: +-1 s.e.)")
    ax.legend(fontsize=8)
    return _save(fig, out / "fig3_coarsening.png")


def fig4_growth_exponent(out: Path, c: dict) -> Path:
    zf = c.get("z_fit")
    label = (f"z = {zf['slope']:.3f} gamma + {zf['intercept']:.2f} (R^2 {zf['r2']:.2f})"
             if zf else "")
    return _points_and_fit(out / "fig4_growth_exponent.png", c, "z", lambda g: g, zf, label,
                           "z (ensemble fit)", xlabel="gamma",
                           ylabel="growth exponent z (V ~ k^z)", title="Growth exponent")


def fig5_onset(out: Path, c: dict) -> Path:
    kf = c.get("log10k0_fit")
    label = f"slope {kf['slope']:.2f} +- {kf['slope_err']:.2f}" if kf else ""
    return _points_and_fit(out / "fig5_onset.png", c, "log10_k0", np.log10, kf, label,
                           "log10 k0 (ensemble fit)", xlabel="log10 gamma", ylabel="log10 k0",
                           title="Onset time of coarsening")


def _points_and_fit(path: Path, c: dict, name: str, xmap, fit: dict | None, fit_label: str,
                    label: str, **axes) -> Path:
    """The ensemble fit value `name` (with its bootstrap error) at each gamma,
    against xmap(gamma), and the straight line `fit` through them."""
    plt = _plt()
    g = np.array(c["gammas"])
    y = np.array([c["fits"][f"{x:g}"][name] for x in g], float)
    err = np.array([c["fits"][f"{x:g}"][f"{name}_se"] for x in g], float)
    fig, ax = plt.subplots(figsize=(5.5, 4.2))
    ax.errorbar(xmap(g), y, yerr=err, fmt="o", capsize=3, label=label)
    if fit:
        x = xmap(np.array([g.min(), g.max()]))
        ax.plot(x, fit["intercept"] + fit["slope"] * x, "-", label=fit_label)
    ax.set(**axes)
    ax.legend(fontsize=8)
    return _save(fig, path)


def fig6_predictability(out: Path, c: dict) -> Path:
    plt = _plt()
    k, V = _series(c)
    gammas = list(c["gammas"])
    pick = [g for g in (10.0, 14.0) if g in gammas] or gammas[-2:]
    fig, axes = plt.subplots(1, len(pick), figsize=(5 * len(pick), 4.2), sharey=True,
                             squeeze=False)
    use = k >= 1
    for ax, g in zip(axes[0], pick, strict=True):
        i = gammas.index(g)
        for r in V[i]:
            ax.plot(k[use], r[use], lw=0.9)
        sp = c["spread"]
        j = list(sp["gamma"]).index(g)
        std = sp["std_log10_k0"][j]
        ax.set(xscale="log", yscale="log", xlabel="shake k",
               title=f"gamma = {g:g}: {V.shape[1]} runs, std log10 k0 = "
                     f"{std:.2f}" if std == std else f"gamma = {g:g}: {V.shape[1]} runs")
    axes[0, 0].set_ylabel("V")
    gc = c.get("gamma_c")
    fig.suptitle(f"Predictability of the onset; gamma_c = {gc:.3g}" if gc == gc
                 else "Predictability of the onset; gamma_c not reached in the gammas sampled")
    return _save(fig, out / "fig6_predictability.png")


def _save(fig, path: Path) -> Path:
    if fig.get_layout_engine() is None:
        fig.tight_layout()
    fig.savefig(path, dpi=110)
    import matplotlib.pyplot as plt

    plt.close(fig)
    return path
