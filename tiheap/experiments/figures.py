"""The six standard figures, drawn with matplotlib from a reproduce report.

Each function reads only the report (and the morphology snapshots file), so
figures can be redrawn without rerunning anything.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..analysis import mean_field_gamma0
from .plotting import pyplot, save_figure


def draw_all(out: Path, report) -> list[Path]:
    r = report.results
    paths = []
    if "morphology" in r:
        paths.append(fig1_morphology(out, r["morphology"]))
    if "depinning" in r:
        paths.append(fig2_depinning(out, r["depinning"]))
    if "coarsening" in r:
        c = r["coarsening"]
        paths += [fig3_coarsening(out, c), fig4_growth_exponent(out, c), fig5_onset(out, c)]
    if "onset" in r:
        paths += [fig6_predictability(out, r["onset"]), fig7_onset_distribution(out, r["onset"])]
    return paths


def fig1_morphology(out: Path, m: dict) -> Path:
    plt = pyplot()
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
    return save_figure(fig, out / "fig1_morphology.png")


def fig2_depinning(out: Path, d: dict) -> Path:
    """gamma_0(nbar) by both criteria (mass moving; heaplets within K) and mean field."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6.2, 4.6))
    xi = d.get("xi", 5.959)
    parts = [("heaps", d, "o", "C0")] + ([("mobile", d["mobile"], "s", "C3")]
                                         if d.get("mobile") else [])
    title = "Depinning threshold, slopes:"
    for name, r0, marker, color in parts:
        rows = [r for r in r0["rows"] if r["gamma0"] is not None]
        nb = np.array([r["nbar"] for r in rows])
        for r in rows:
            per = [p["gamma0"] for p in r["per_seed"] if p["found"]]
            ax.plot([r["nbar"]] * len(per), per, ".", color=color, alpha=0.4, ms=3)
        what = ("heaplets within K (V(K)/V(0) >= 1.1)" if name == "heaps"
                else "mass keeps moving (hops over the last shakes)")
        ax.errorbar(nb, [r["gamma0"] for r in rows], yerr=[r["gamma0_se"] or 0 for r in rows],
                    fmt=marker, color=color, capsize=3, mfc="none",
                    label=f"{what}; L = {r0['L']}, K = {r0['shakes']}, {r0['seeds']} seeds")
        sf = r0.get("slope_fit")
        if sf:
            title += f" {name} {sf['slope']:.2f} +- {sf['slope_err'] or 0:.2f};"
    x = np.geomspace(min(r["nbar"] for r in d["rows"]), max(r["nbar"] for r in d["rows"]), 100)
    ax.plot(x, mean_field_gamma0(x, xi=xi), "-", color="k", lw=1,
            label="mean field, uniform layer")
    ax.plot(x, mean_field_gamma0(0.9 * x, xi=xi), ":", color="k",
            label="mean field at the thinnest site, nbar (1 - delta)")
    if d.get("slope_fit_mean_field"):
        title += f" mean field {d['slope_fit_mean_field']['slope']:.2f}"
    ax.set(xscale="log", yscale="log", xlabel="nbar", ylabel="gamma_0")
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=6.5)
    return save_figure(fig, out / "fig2_depinning.png")


def fig3_coarsening(out: Path, c: dict) -> Path:
    plt = pyplot()
    st = c["by_L"][str(c["study_L"])]
    k = np.array(st["k"])
    V = np.array(st["V"], float)  # (gamma, seed, k)
    fig, ax = plt.subplots(figsize=(6, 4.5))
    use = k >= 1
    for i, g in enumerate(st["gammas"]):
        lv = np.log(V[i][:, use])
        mean = lv.mean(axis=0)
        se = lv.std(axis=0, ddof=1) / math.sqrt(lv.shape[0]) if lv.shape[0] > 1 else 0 * mean
        (line,) = ax.plot(k[use], np.exp(mean), label=f"gamma = {g:g}")
        ax.fill_between(k[use], np.exp(mean - se), np.exp(mean + se), alpha=0.25,
                        color=line.get_color())
        row = st["all"]["rows"][i]
        for q, mk in (("k0", "v"), ("k1", "^")):
            kq = row[q]["median"]
            if kq is not None:
                ax.plot([kq], [np.exp(np.interp(math.log(kq), np.log(k[use]), mean))], mk,
                        color=line.get_color(), ms=6)
    ax.set(xscale="log", yscale="log", xlabel="shake k", ylabel="V = l^3",
           title=f"Coarsening, L = {st['L']}, mean ln V of {st['seeds']} runs\nband: +-1 s.e.; "
                 "v: onset k0; ^: end of fast growth k1 (medians)")
    ax.legend(fontsize=8)
    return save_figure(fig, out / "fig3_coarsening.png")


def _per_L(out: Path, c: dict, q: str, xmap, ymap, fit_key: str, name: str, **axes) -> Path:
    """A quantity's per-gamma medians, one curve per L (same seeds at every L), and
    the line fit at the study L over all its seeds."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(5.8, 4.4))
    for L in sorted(int(a) for a in c["by_L"]):
        e = c["by_L"][str(L)]
        part = e["all"] if L == c["study_L"] else e["fs"]
        g = np.array([r["gamma"] for r in part["rows"]])
        y = np.array([np.nan if r[q]["median"] is None else r[q]["median"] for r in part["rows"]])
        err = np.array([np.nan if r[q]["err"] is None else r[q]["err"] for r in part["rows"]])
        lo = ymap(y) - ymap(np.maximum(y - err, 1e-12)) if ymap is np.log10 else err
        hi = ymap(y + err) - ymap(y) if ymap is np.log10 else err
        (line,) = ax.plot(xmap(g), ymap(y), "o-" if L == c["study_L"] else "o--", ms=4,
                          label=f"L = {L} ({part['n_seeds']} seeds)")
        ax.errorbar(xmap(g), ymap(y), yerr=[np.nan_to_num(lo), np.nan_to_num(hi)], fmt="none",
                    capsize=2, color=line.get_color())
    st = c["by_L"][str(c["study_L"])]["all"]
    f = st.get(fit_key)
    if f:
        g = np.array([r["gamma"] for r in st["rows"]])
        x = xmap(np.array([g.min(), g.max()]))
        ax.plot(x, f["intercept"] + f["slope"] * x, "k:", lw=1,
                label=f"fit at L = {c['study_L']}: slope {f['slope']:.3g} +- "
                      f"{f['slope_err'] or 0:.2g}")
    ax.set(**axes)
    ax.legend(fontsize=7)
    return save_figure(fig, out / f"{name}.png")


def fig4_growth_exponent(out: Path, c: dict) -> Path:
    return _per_L(out, c, "z", lambda g: g, lambda y: y, "z_fit", "fig4_growth_exponent",
                  xlabel="gamma", ylabel="growth exponent z (V ~ k^z, fast growth)",
                  title="Growth exponent (median of per-run fits)")


def fig5_onset(out: Path, c: dict) -> Path:
    return _per_L(out, c, "k0", np.log10, np.log10, "log10k0_fit", "fig5_onset",
                  xlabel="log10 gamma", ylabel="log10 k0", title="Onset of coarsening")


def fig6_predictability(out: Path, o: dict) -> Path:
    plt = pyplot()
    k = np.array(o["k"])
    shown = o["V_shown"]
    fig, axes = plt.subplots(1, max(1, len(shown)), figsize=(5 * max(1, len(shown)), 4.2),
                             sharey=True, squeeze=False)
    use = k >= 1
    ch = o["change"] or {}
    for ax, (g, runs) in zip(axes[0], shown.items(), strict=False):
        for r in runs:
            ax.plot(k[use], np.array(r)[use], lw=0.9)
        title = f"gamma = {g}: {len(runs)} runs"
        if ch:
            s = ch["spread"][ch["gammas"].index(float(g))]
            title += ", IQR log10 k0 = " + (f"{s:.2f}" if s is not None else "inf")
        ax.set(xscale="log", yscale="log", xlabel="shake k", title=title)
    axes[0, 0].set_ylabel("V")
    if not ch:
        fig.suptitle(f"Predictability of the onset (L = {o['L']}): {o['change_error']}")
        return save_figure(fig, out / "fig6_predictability.png")
    gc = ch["gamma_c"]
    fig.suptitle(f"Predictability of the onset (L = {o['L']}); gamma_c = {gc:.3g}"
                 if gc is not None else f"Predictability of the onset (L = {o['L']}); no "
                 f"change point in gamma {min(ch['gammas']):g}-{max(ch['gammas']):g}")
    return save_figure(fig, out / "fig6_predictability.png")


def fig7_onset_distribution(out: Path, o: dict) -> Path:
    plt = pyplot()
    ch = o["change"]
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 4.2))
    if ch is None:
        a2.set_title(f"no change-point fit: {o['change_error']}")
    for row in o["rows"]:
        k0 = np.array([np.nan if v is None else v for v in row["k0_runs"]])
        jit = (np.arange(k0.size) / max(k0.size - 1, 1) - 0.5) * 0.3
        a1.plot(row["gamma"] + jit, np.log10(k0), ".", color="C0", ms=4)
        n_never = int(np.sum(~np.isfinite(k0)))
        if n_never:
            a1.annotate(f"{n_never} never", (row["gamma"], a1.get_ylim()[1]), fontsize=6,
                        ha="center")
    a1.set(xlabel="gamma", ylabel="log10 k0 (one dot per run)",
           title=f"Onset distribution, L = {o['L']}, K = {o['shakes']}")
    if ch is None:
        return save_figure(fig, out / "fig7_onset_distribution.png")
    g = np.array(ch["gammas"])
    s = np.array([np.nan if v is None else v for v in ch["spread"]])
    a2.errorbar(g, s, yerr=ch["spread_se"], fmt="o", capsize=3, label="IQR of log10 k0")
    a2.plot(g, ch["frac_grew"], "s--", ms=4, label="fraction of runs that grew")
    if ch["hinge_gamma_c"] is not None:
        a2.axvline(ch["hinge_gamma_c"], color="k", ls=":" if ch["gamma_c"] is None else "-",
                   label=("gamma_c" if ch["gamma_c"] is not None else "best hinge (not chosen)"))
    a2.set(xlabel="gamma", title=f"onset spread: {ch['model']} model chosen by BIC")
    a2.legend(fontsize=7)
    return save_figure(fig, out / "fig7_onset_distribution.png")
