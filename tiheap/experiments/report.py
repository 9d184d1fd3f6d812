"""report.md and report.json of `reproduce`: every answer with its uncertainty and definition."""

from __future__ import annotations

from dataclasses import asdict
from pathlib import Path
from typing import Any

from ..output.files import atomic_write
from ..output.jsonio import to_jsonable, write_json
from .analyze import DEFINITIONS
from .text import fit_line, fmt


def _line(lf: dict | None, x: str) -> str:
    if not lf:
        return "n/a (fewer than two gammas with a value)"
    return fit_line(lf, x)


def _chi2(w: dict | None) -> str:
    """'; chi^2/dof = ..' of a weighted line, with the curvature when it is rejected."""
    if not w or w.get("chi2_dof") is None:
        return ""
    s = f"; chi^2/dof = {fmt(w['chi2_dof'])} (p = {w['p_value']:.2g})"
    if w.get("rejected") and w.get("curvature") is not None:
        s += (f": a line is rejected, curvature {fmt(w['curvature'], w['curvature_err'])}"
              " per gamma^2")
    return s


def answers(r: dict[str, Any]) -> list[tuple[str, str, str]]:
    """(question, answer, definition) rows for the summary table."""
    out = []
    c = r.get("coarsening")
    if c:
        st = c["by_L"][str(c["study_L"])]["all"]
        L = c["study_L"]
        out.append(("4. growth exponent z(gamma)", _line(st["z_fit"], "gamma") + _chi2(
                    st.get("z_line")), f"per-run growth-stage fits at L = {L}, median per "
                    "gamma; chi^2 with the medians' errors"))
        zm = st.get("z_meanV_fit")
        if zm:
            out.append(("3/4. z of the mean V(k) (question 3's average)",
                        f"({fmt(zm['slope'], zm['slope_err'])}) gamma + "
                        f"({fmt(zm['intercept'], zm['intercept_err'])}); per gamma: " + ", ".join(
                            f"{row['gamma']:g}: {fmt(row['z_by_average']['mean_V'])}"
                            for row in st["rows"]) + _chi2(zm),
                        "growth-stage fit of the arithmetic mean of V over runs"))
        out.append(("5. onset log10 k0 vs log10 gamma", _line(st["log10k0_fit"], "log10 gamma"),
                    f"the same fits at L = {L}"))
        out.append(("3. stages", ", ".join(
            f"gamma {row['gamma']:g}: k0 {fmt(row['k0']['median'], row['k0']['err'])}, "
            f"z {fmt(row['z']['median'], row['z']['err'])}, "
            f"k1 {fmt(row['k1']['median'], row['k1']['err'])}" for row in st["rows"]),
            "median over runs +- half its 68% bootstrap interval"))
    d = r.get("depinning")
    for name, dd in (("mobile", (d or {}).get("mobile")), ("heaps", d)):
        if dd and dd.get("slopes"):
            s0 = dd["slopes"][0]
            what = ("mass keeps moving" if name == "mobile" else "heaplets form within K")
            out.append((f"2. depinning slope d ln gamma_0 / d ln nbar ({what})",
                        f"{fmt(s0['measured']['slope'], s0['measured']['slope_err'])} over "
                        f"nbar {s0['nbar_range'][0]:g}-{s0['nbar_range'][1]:g} (mean field "
                        f"over the same nbar: {fmt(s0['mean_field']['slope'])})",
                        f"per-seed bisection, criterion {name}, L = {dd['L']}, "
                        f"K = {dd['shakes']}"))
    o = r.get("onset")
    if o and o["change"] is None:
        out.append(("6. predictability gamma_c", f"not fitted: {o['change_error']}", ""))
    elif o:
        ch = o["change"]
        ans = ch["verdict"]
        if ch["gamma_c"] is None:
            pct = fmt(100 * (ch["hinge_frac"] or 0), digits=2)
            ans += f" (hinge chosen in {pct}% of resamples)"
        flat = ", ".join(f"{g:g}: {f:.2f}" for g, f in zip(ch["gammas"], ch["frac_flat"],
                                                          strict=True) if f > 0)
        ans += f"; still flat at K: {flat}" if flat else "; every run grew"
        out.append(("6. predictability gamma_c", ans,
                    f"change point of the onset spread and the fraction still flat at K "
                    f"(censored onsets), L = {o['L']}, {o['seeds']} runs per gamma"))
    return out


def write_report(out: Path, rep, definitions: str) -> None:
    """Write report.json (strict JSON) and report.md into `out`; `definitions`
    (reproduce's own) go into report.json beside the analysis ones."""
    data = asdict(rep)
    data["definitions"] = {"analysis": DEFINITIONS, "reproduce": definitions}
    write_json(to_jsonable(data), out / "report.json")
    r = rep.results
    rd = r.get("readings") or {}
    lines = [f"# tiheap reproduce ({r['mode']})", "",
             f"tiheap {rep.version}. Wall time: "
             + ", ".join(f"{k} {v:.0f} s" for k, v in rep.wall_s.items()) + ".", "",
             f"Model reading: nbar = {rd.get('nbar', 1.0):g}, xi = {rd.get('xi', 5.959):g} "
             "(docs/model.md's defaults are nbar = 1, 'a thin layer', and xi = 5.959, "
             "grains of 1 mm). How strongly each answer depends on them "
             "(docs/results/map/): depinning thresholds scale exactly as sqrt(1/xi) and "
             "their slope does not depend on xi; z(gamma), k0 and gamma_c depend on both "
             "nbar and xi, far more than a rescaling of gamma (the lateral coupling nu "
             "breaks it): at nbar = 1 the z slope is 0.57, 0.34, 0.16 for grains of "
             "0.5, 1, 2 mm, and 0.63, 0.34, 0.15 for nbar = 0.8, 1, 1.25 at 1 mm; "
             "gamma_c exists below gamma = 20 only for thin layers (nbar <= 0.8 at 1 mm).",
             ""]
    if r.get("parts_not_run"):
        lines += [f"**A partial report**: parts {', '.join(r['parts'])} only; not run: "
                  f"{', '.join(r['parts_not_run'])}, so their answers are absent.", ""]
    lines += ["## Answers", "", "| question | answer | definition |", "| --- | --- | --- |"]
    lines += [f"| {q} | {a} | {d} |" for q, a, d in answers(r)]
    lines.append("")
    m = r.get("morphology")
    if m:
        lines += ["## 1. Morphology (fig1_morphology.png)", "",
                  f"L = {m['L']}, seed 0. V at k = {m['k']}:", ""]
        lines += [f"- gamma = {g}: " + ", ".join(f"{v:.3g}" for v in vs)
                  for g, vs in m["V_at_k"].items()]
        lines.append("")
    d = r.get("depinning")
    if d:
        lines += ["## 2. Depinning (fig2_depinning.png)", "",
                  f"L = {d['L']}, K = {d['shakes']} shakes, {d['seeds']} seeds per nbar, "
                  f"criterion {d['criterion']}, bracket {100 * d['tolerance_relative']:g}% of "
                  "the mean-field value. +- combines seed scatter and bracket.", "",
                  "| nbar | gamma_0 | seed std | mean field | thinnest site nbar(1-delta) |",
                  "| --- | --- | --- | --- | --- |"]
        lines += [f"| {row['nbar']:g} | {fmt(row['gamma0'], row['gamma0_se'], 4)} | "
                  f"{fmt(row['seed_std'], digits=2)} | {row['gamma0_mean_field']:.4g} | "
                  f"{row['gamma0_first_site']:.4g} |" for row in d["rows"]]
        lines += ["", "| nbar range | log-log slope, measured | mean field |",
                  "| --- | --- | --- |"]
        lines += [f"| {s['nbar_range'][0]:g}-{s['nbar_range'][1]:g} | "
                  f"{fmt(s['measured']['slope'], s['measured']['slope_err'])} | "
                  f"{fmt(s['mean_field']['slope'])} |" for s in d["slopes"]]
        lines.append("")
    c = r.get("coarsening")
    if c:
        st = c["by_L"][str(c["study_L"])]
        lines += ["## 3-5. Coarsening, growth exponent, onset (fig3, fig4, fig5)", "",
                  f"L = {st['L']}, K = {st['shakes']}, {st['seeds']} runs per gamma. Medians "
                  "over runs of each run's growth-stage fit, +- half the 68% bootstrap "
                  "interval of the median; 'mean fit' is the fit of the mean of ln V; "
                  "'3-piece' the three-piece fit of the mean for comparison.", "",
                  "| gamma | k0 | z | k1 (end of fast growth) | ks | grew | z mean fit | "
                  "z 3-piece |", "| --- | --- | --- | --- | --- | --- | --- | --- |"]
        for row in st["all"]["rows"]:
            lines.append(
                f"| {row['gamma']:g} | {fmt(row['k0']['median'], row['k0']['err'])} | "
                f"{fmt(row['z']['median'], row['z']['err'])} | "
                f"{fmt(row['k1']['median'], row['k1']['err'])} | "
                f"{fmt(row['ks']['median'], row['ks']['err'])} | {fmt(row['frac_grew'])} | "
                f"{fmt(row['z']['mean_fit'], row['z']['mean_fit_se'])} | "
                f"{fmt(row['three_piece']['z']['mean_fit'])} |")
        lines += ["", f"z(gamma) = {_line(st['all']['z_fit'], 'gamma')}",
                  f"log10 k0 = {_line(st['all']['log10k0_fit'], 'log10 gamma')}", ""]
        fs = c["finite_size"]
        lines += ["### Finite size (fig4: one curve per L)", "",
                  f"The same first seeds at every L; converged: {fs['criterion']}.", "",
                  "| quantity | gamma | " + " | ".join(f"L = {L}" for L in fs["Ls"])
                  + " | converged at L |", "| --- " * (3 + len(fs["Ls"])) + "|"]
        for t in fs["table"]:
            lines.append(f"| {t['quantity']} | {t['gamma']:g} | "
                         + " | ".join(fmt(v, e) for _, v, e in t["values"])
                         + f" | {t['converged_at_L'] or 'not within the Ls run'} |")
        lines += ["", "Gas hops (an emptied site: Rmax = xi (alpha(0) gamma)^2):", "",
                  "| gamma | Rmax | smallest L run with Rmax < L/2 |", "| --- | --- | --- |"]
        lines += [f"| {g} | {v['Rmax']:.0f} | {v['smallest_L'] or 'none (needs L > '}"
                  f"{'' if v['smallest_L'] else format(v['needs_L_above'], '.0f') + ')'} |"
                  for g, v in fs["gas_hops_below_half_L"].items()]
        lines.append("")
    st = r.get("structure")
    if st:
        lines += ["## Coarsening beyond V (fig8_structure_factor_*, fig9_census, fig10_lengths)",
                  "", "From the saved snapshots (definitions: docs/coarsening.md). R = 2 pi / "
                  "q1; its exponent over the fast growth against z/3 (one length scale: "
                  "equal); the collapse spread of S(q/q1) normalised by its variance "
                  "against the split-half sampling floor; R/l over the last snapshots.", "",
                  "| gamma | R exponent | z/3 | collapse spread | floor | R/l (late) | "
                  "heaps (last) | gas fraction (last) |",
                  "| --- | --- | --- | --- | --- | --- | --- | --- |"]
        for row in st["by_gamma"]:
            late = row["R_over_l_late"]
            lines.append(
                f"| {row['gamma']:g} | {fmt(row['R_exponent'], row['R_exponent_err'])} | "
                f"{fmt(row['z_over_3'])} | {fmt(row['collapse_spread'], digits=2)} | "
                f"{fmt(row['collapse_noise'], digits=2)} | "
                f"{', '.join(fmt(v) for v in late) if late else 'n/a'} | "
                f"{fmt(row['heaps_last'])} | {fmt(row['gas_fraction_last'], digits=2)} |")
        lines.append("")
    o = r.get("onset")
    if o and o["change"] is None:
        lines += ["## 6. Predictability", "", f"No change-point fit: {o['change_error']}", ""]
    elif o:
        ch = o["change"]
        lines += ["## 6. Predictability (fig6_predictability.png, fig7_onset_distribution.png)",
                  "", f"L = {o['L']}, K = {o['shakes']}, {o['seeds']} runs per gamma.", "",
                  "| gamma | runs grown | median log10 k0 | IQR log10 k0 |",
                  "| --- | --- | --- | --- |"]
        for i, g in enumerate(ch["gammas"]):
            s = ch["spread"][i]
            lines.append(f"| {g:g} | {fmt(ch['frac_grew'][i])} | "
                         f"{fmt(ch['median_log10_k0'][i])} | "
                         f"{fmt(s, ch['spread_se'][i]) if s is not None else 'inf'} |")
        lines += ["", "BIC: " + ", ".join(f"{k} {v:.1f}" for k, v in ch["bic"].items())
                  + f"; chosen: {ch['model']}."]
        if ch["gamma_c"] is not None:
            lines.append(f"gamma_c = {fmt(ch['gamma_c'])}, 68% interval {ch['gamma_c_ci68']}.")
        else:
            lines.append("No gamma_c: the onset spread shows no change point in the gammas "
                         f"sampled (the best hinge would sit at {fmt(ch['hinge_gamma_c'])}).")
        lines.append("")
    lines += ["Definitions: report.json ('definitions'), tiheap/experiments/reproduce.py and "
              "the docstrings of tiheap/analysis/*.py; docs/analysis.md.", ""]
    atomic_write(out / "report.md", "\n".join(lines).encode())
