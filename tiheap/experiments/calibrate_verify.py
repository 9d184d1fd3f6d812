"""`tiheap calibrate --verify`: the model run at the best reading, the given answers judged.

`calibrate` reads the answers off a map interpolated between its points, with
an interpolation error that is large between them; a best reading with a
small chi^2 there can still be one that the model refutes. `--verify` runs
it.

Definitions (quote this). The model is run at the best reading (nbar, xi)
as the map's points were: its L, seeds, K (the shakes every fit of the map
is cut at) and gammas, read from map.json (flags override them), as a sweep
store (`tiheap sweep`'s machinery, resumable) under <out>/verify/. Each
given answer is computed from the simulated V(k) series by the map's own
definitions (`readings_map.make_point`: the z(gamma) line, k0 at a gamma,
gamma_c with runs that never grew censored) and read like a map point
(`calibrate.point_state`); depin_slope and gamma0 from a depinning scan at
the reading's xi with the depinning map's L, seeds, K and bracket
(`depinning_map.scan_one`, mobile criterion). Per answer, with err its
ensemble error (bootstrap over runs, as on the map),

    pull = (simulated - target) / sqrt(target_err^2 + err^2).

chi^2 is the sum of the counted pulls squared; dof is their number (the
reading is held fixed: it was chosen on the map, not on these runs), p its
chi^2 tail. Censored answers: where the model finds none up to a bound B
(gamma_c none up to the largest gamma run; k0 at a gamma where no run grew
within K: bound K), the answer lies above B, a lower bound. It misses when
target + 3 target_err < B, and is otherwise consistent; it never enters
chi^2. An answer the model does not give at the reading (gamma_c where no
run grew at any gamma, a z line with fewer than 3 gammas that grew) misses.
An answer the settings cannot measure (k0 at a gamma not run, fewer than 4
gammas for gamma_c) is not judged. The verdict is "inconsistent" when any
answer misses (|pull| > 3, a bound exceeded, no answer) or p < 0.01, else
"consistent".

Rounds (`--rounds N`): after an inconsistent verdict the verified reading is
added to the map as a new point with its answers, `calibrate` runs again on
the map so augmented, and the new best reading is verified; at most N
readings, stopping at the first consistent one, or when the best reading is
one already verified. The closest reading is the verified one with the
smallest chi^2; its misses are named.
"""

from __future__ import annotations

import json
import math
import sys
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import UserError
from ..output.jsonio import write_json
from ..params import XI_PHYSICAL_MM
from .calibrate import (
    CENSORED,
    DEFAULT_MAP,
    FINE,
    NUMBER,
    Calibration,
    Target,
    calibrate,
    figure,
    load_depinning,
    point_state,
    read_targets,
    refine_spec,
    report,
)
from .readings_map import K0_GAMMA, MAP_K, MIN_LINE_GAMMAS, Z_GAMMAS

#: an answer misses when its |pull| exceeds this, or a censored bound is passed by
#: more than this many target errors.
PULL_MAX = 3.0
#: the verdict is inconsistent when chi^2's p-value is below this.
P_MIN = 0.01
DEPIN_TARGETS = ("depin_slope", "gamma0")


@dataclass(frozen=True)
class DepinSettings:
    """The depinning scan at a verified xi (mobile criterion)."""

    L: int = 64
    seeds: int = 8
    K: int = 10
    tol: float = 0.02
    nbar: tuple[float, ...] = (0.5, 0.75, 1.0, 1.5, 2.0, 3.0)


@dataclass(frozen=True)
class VerifySettings:
    """How the model is run at a reading (module docstring)."""

    L: int
    seeds: tuple[int, ...]
    shakes: int  # K of the runs, and of every fit
    gammas: tuple[float, ...]
    n_boot: int = 100
    depin: DepinSettings = field(default_factory=DepinSettings)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def _common_gammas(m: dict[str, Any]) -> list[float]:
    own = [p for p in m["points"] if not p.get("verified")] or m["points"]
    sets = [{float(r["gamma"]) for r in p.get("gammas", ())} for p in own]
    sets = [s for s in sets if s]
    if not sets:
        return []
    common = set.intersection(*sets)
    return sorted(common or set.union(*sets))


def settings_from_map(m: dict[str, Any], depin_path: Path | None = None, *,
                      L: int | None = None, seeds: int | None = None,
                      shakes: int | None = None, gammas: Sequence[float] | None = None,
                      n_boot: int = 100) -> VerifySettings:
    """The map's L, seeds, K and gammas (the gammas every point has), each replaced by
    the argument given; the depinning scan's from depinning_map.json (L and seeds
    replaced by the same arguments)."""
    L_arg = L
    if L is None:
        mL = m.get("L")
        if isinstance(mL, list) and len(mL) == 1:
            mL = mL[0]
        if mL is None or isinstance(mL, list):
            what = ("does not record the L of its runs (built before `tiheap map` "
                    "recorded it)" if mL is None else f"mixes runs of L = {mL}")
            raise UserError(f"the map {what}: give --verify-L")
        L = int(mL)
    if seeds is not None:
        seed_list = tuple(range(int(seeds)))
    elif m.get("seeds"):
        seed_list = tuple(int(s) for s in m["seeds"])
    else:
        n = max((r.get("n_runs", 0) for p in m["points"] for r in p.get("gammas", ())),
                default=0)
        if not n:
            raise UserError("the map does not say how many seeds its points ran: give "
                            "--verify-seeds")
        seed_list = tuple(range(n))
    K = int(shakes if shakes is not None else m.get("K", MAP_K))
    gs = tuple(float(g) for g in (gammas if gammas is not None else _common_gammas(m)))
    if not gs:
        raise UserError("the map lists no gammas: give --verify-gammas")
    for name, v in (("L", L), ("seeds", len(seed_list)), ("shakes", K)):
        if v < 1:
            raise UserError(f"--verify-{name} must be >= 1, got {v}")
    depin = DepinSettings()
    Kd = int((m.get("depin_K") or {}).get("mobile", depin.K))
    if depin_path is not None and Path(depin_path).exists():
        rows = [r for r in json.loads(Path(depin_path).read_text())
                if r.get("criterion") == "mobile"]
        rows = [r for r in rows if int(r["K"]) == Kd] or rows
        if rows:
            r = rows[0]
            depin = DepinSettings(L=int(r["L"]), seeds=int(r["seeds"]), K=int(r["K"]),
                                  tol=float(r["tol"]),
                                  nbar=tuple(float(x) for x in r["nbar"]))
    else:
        depin = DepinSettings(K=Kd)
    # --verify-L and --verify-seeds (small test runs) shrink the depinning scan too.
    depin = DepinSettings(L=depin.L if L_arg is None else int(L_arg),
                          seeds=depin.seeds if seeds is None else int(seeds), K=depin.K,
                          tol=depin.tol, nbar=depin.nbar)
    return VerifySettings(L=int(L), seeds=seed_list, shakes=K, gammas=gs, n_boot=n_boot,
                          depin=depin)


# ---- the model at a reading (the two functions tests replace) ----------------------


def store_name(nbar: float, xi: float, s: VerifySettings) -> str:
    return f"nbar{nbar:.6g}_xi{xi:.6g}_L{s.L}_K{s.shakes}"


def run_ensemble(nbar: float, xi: float, s: VerifySettings, store: Path, *,
                 workers: int | None = None, progress: bool | str = False
                 ) -> tuple[np.ndarray, dict[float, np.ndarray]]:
    """Run (or resume) the sweep of one reading into `store`: axes gamma and seed,
    L and K of `s`. Returns k (0..K) and V of the complete runs per gamma
    (`readings_map.load_points`, as the map reads its stores)."""
    from ..sweep.runner import run_sweep
    from ..sweep.spec import parse_spec
    from .readings_map import load_points

    spec = parse_spec({"base": {"L": s.L, "shakes": s.shakes},
                       "axes": {"xi": [float(xi)], "nbar": [float(nbar)],
                                "gamma": [float(g) for g in s.gammas],
                                "seeds": [int(x) for x in s.seeds]},
                       "snapshots": {"at": [0, s.shakes]}},
                      source=store.with_suffix(".toml"))
    res = run_sweep(spec, store=store, workers=workers, progress=progress)
    if res.failed:
        raise RuntimeError(f"verification sweep {store}: {len(res.failed)} run(s) "
                           f"failed:\n{res.report()}")
    k, pts = load_points([store], s.shakes)
    if len(pts) != 1:
        raise RuntimeError(f"{store}: expected one reading, found {sorted(pts)}")
    return k, next(iter(pts.values()))


def run_depinning(xi: float, d: DepinSettings, nbars: Sequence[float], out: Path
                  ) -> list[dict[str, Any]]:
    """The mobile-criterion thresholds at xi by nbar (`depinning_map.scan_one`; a
    journal under `out`, so an interrupted scan resumes)."""
    from .depinning_map import scan_one

    out.mkdir(parents=True, exist_ok=True)
    return scan_one(xi, "mobile", d.K, str(out), L=d.L, seeds=d.seeds, nbars=nbars,
                    tol=d.tol)["rows"]


def simulate(nbar: float, xi: float, targets: Sequence[Target], s: VerifySettings,
             out: Path, *, workers: int | None = None, progress: bool | str = False
             ) -> tuple[dict[str, Any], list[dict[str, Any]] | None]:
    """A map point at (nbar, xi) made from new runs (`readings_map.make_point`), marked
    verified, and the depinning rows when a target needs them."""
    from .depinning_map import slopes
    from .readings_map import depin_slope_entry, make_point

    k, by_gamma = run_ensemble(nbar, xi, s, out / f"{store_name(nbar, xi, s)}.zarr",
                               workers=workers, progress=progress)
    extra, rows = {}, None
    if any(t.name in DEPIN_TARGETS for t in targets):
        nbars = sorted(set(s.depin.nbar) | {float(t.at) for t in targets
                                            if t.name == "gamma0"})
        rows = run_depinning(xi, s.depin, nbars, out / "depin")
        own = [r for r in rows if any(abs(r["nbar"] - x) < 1e-9 for x in s.depin.nbar)]
        sl = slopes(own, ())
        if sl:
            extra["depin_slope"] = depin_slope_entry(sl[0], s.depin.K)
    p = make_point(k, by_gamma, xi, nbar, n_boot=s.n_boot, depin=extra)
    p |= {"verified": True, "L": s.L, "seeds": list(s.seeds)}
    return p, rows


# ---- judging the given answers ------------------------------------------------------


def _not_measured(t: Target, s: VerifySettings, has_depin: bool) -> str | None:
    """Why the settings cannot measure t's answer (None: they can)."""
    gs = set(s.gammas)
    if t.name in ("z_slope", "z_intercept"):
        n = len(gs & set(Z_GAMMAS))
        if n < MIN_LINE_GAMMAS:
            return (f"the z line needs {MIN_LINE_GAMMAS} of gamma = "
                    f"{', '.join(f'{g:g}' for g in Z_GAMMAS)}; {n} run")
    if t.name in ("k0", "k0_10"):
        g = t.at if t.name == "k0" else K0_GAMMA
        if g not in gs:
            return f"gamma = {g:g} not run"
    if t.name == "gamma_c" and len(gs) < 4:
        return f"gamma_c needs 4 gammas; {len(gs)} run"
    if t.name in DEPIN_TARGETS and not has_depin:
        return "no depinning scan"
    return None


def _why_undefined(p: dict[str, Any], t: Target) -> str:
    if t.name == "gamma_c":
        b = p.get("gamma_c") or {}
        if "error" in b:
            return f"gamma_c not found: {b['error']}"
        return "no run grew at any gamma"
    if t.name in ("z_slope", "z_intercept"):
        n = sum(1 for r in p.get("gammas", ()) if r["gamma"] in Z_GAMMAS
                and r.get("z_median") is not None)
        return f"runs grew at {n} of the z line's gammas; it needs {MIN_LINE_GAMMAS}"
    return "undefined"


def judge(targets: Sequence[Target], p: dict[str, Any], depin: dict | None,
          s: VerifySettings) -> dict[str, Any]:
    """The verification of one simulated point (module docstring)."""
    from scipy.stats import chi2 as chi2_dist

    rows, chi2, dof, misses = [], 0.0, 0, []
    for t in targets:
        r: dict[str, Any] = {"answer": t.label, "name": t.name, "at": t.at,
                             "target": t.value, "target_err": t.err, "simulated": None,
                             "err": None, "pull": None, "counted": False, "miss": False}
        why = _not_measured(t, s, bool(depin))
        if why:
            r["note"] = f"not measured with these settings ({why}): not judged"
            rows.append(r)
            continue
        state, v, e = point_state(p, t, depin)
        if state == NUMBER:
            pull = (v - t.value) / math.hypot(t.err, e)
            r |= {"simulated": v, "err": e, "pull": pull, "counted": True,
                  "miss": abs(pull) > PULL_MAX}
            chi2 += pull * pull
            dof += 1
            r["note"] = f"|pull| > {PULL_MAX:g}" if r["miss"] else ""
        elif state == CENSORED:
            top = t.value + PULL_MAX * t.err
            r |= {"above": v, "bound_pull": (v - t.value) / t.err, "miss": top < v}
            r["note"] = (f"none up to {v:g}: lower bound; target + {PULL_MAX:g} sigma = "
                         f"{top:.3g} < {v:g}" if r["miss"] else
                         f"none up to {v:g}: lower bound, consistent; not counted in chi2")
        else:
            r |= {"miss": True, "note": f"the model gives none: {_why_undefined(p, t)}"}
        if r["miss"]:
            misses.append(t.label)
        rows.append(r)
    pv = float(chi2_dist.sf(chi2, dof)) if dof else None
    bad = bool(misses) or (pv is not None and pv < P_MIN)
    return {"reading": {"nbar": p["nbar"], "xi": p["xi"],
                        "grain_diameter_mm": XI_PHYSICAL_MM / p["xi"]},
            "settings": s.to_dict(), "answers": rows, "chi2": chi2, "dof": dof,
            "p_value": pv, "verdict": "inconsistent" if bad else "consistent",
            "misses": misses,
            "rule": f"inconsistent when any |pull| > {PULL_MAX:g}, a censored answer's "
                    f"target + {PULL_MAX:g} sigma lies below the bound, an answer is "
                    f"missing, or p < {P_MIN:g}; censored answers are not counted in chi2"}


def _num(v: float | None, e: float | None = None) -> str:
    if v is None:
        return "-"
    return f"{v:.4g}" + (f" ± {e:.2g}" if e is not None else "")


def table(v: dict[str, Any]) -> str:
    """The verification as a plain-text table."""
    rd, s = v["reading"], v["settings"]
    gs = s["gammas"]
    head = (f"verification at nbar = {rd['nbar']:.4g}, xi = {rd['xi']:.4g} (grains of "
            f"{rd['grain_diameter_mm']:.3g} mm): L = {s['L']}, {len(s['seeds'])} seeds, "
            f"K = {s['shakes']}, gamma = {', '.join(f'{g:g}' for g in gs)}")
    cols = [("answer", "target", "simulated", "pull", "note")]
    for r in v["answers"]:
        sim = (_num(r["simulated"], r["err"]) if r["simulated"] is not None else
               f"none up to {r['above']:g}" if r.get("above") is not None else "none"
               if r["miss"] else "-")
        cols.append((r["answer"], _num(r["target"], r["target_err"]), sim,
                     f"{r['pull']:+.2f}" if r["pull"] is not None else "-",
                     ("MISS " if r["miss"] else "") + (r.get("note") or "")))
    w = [max(len(c[i]) for c in cols) for i in range(4)]
    lines = [head]
    for i, c in enumerate(cols):
        lines.append("  ".join(x.ljust(w[j]) for j, x in enumerate(c[:4])) + "  " + c[4])
        if i == 0:
            lines.append("  ".join("-" * w[j] for j in range(4)) + "  ----")
    p = v["p_value"]
    lines.append(f"chi2 = {v['chi2']:.3g} for {v['dof']} dof" +
                 (f", p = {p:.3g}" if p is not None else " (no p: nothing counted)") +
                 f": {v['verdict']}" +
                 (f" (misses: {', '.join(v['misses'])})" if v["misses"] else ""))
    return "\n".join(lines)


# ---- rounds -------------------------------------------------------------------------


def _same(a: dict[str, float], b: dict[str, float], c: Calibration) -> bool:
    """Whether two readings fall in one cell of the fine grid."""
    dn = (c.nbar[-1] - c.nbar[0]) / (FINE - 1)
    dx = (math.log(c.xi[-1]) - math.log(c.xi[0])) / (FINE - 1)
    return (abs(a["nbar"] - b["nbar"]) <= 0.5 * dn
            and abs(math.log(a["xi"]) - math.log(b["xi"])) <= 0.5 * dx)


@dataclass
class Rounds:
    calibration: Calibration  # the last calibration (its best is a verified reading)
    map: dict[str, Any]  # the map with every verified point added
    verifications: list[dict[str, Any]]
    verification: dict[str, Any]  # the one at calibration's best reading
    closest: dict[str, Any]
    stop: str


def verify_rounds(targets: Sequence[Target], m: dict[str, Any],
                  depin: dict[float, list[dict[str, Any]]] | None, s: VerifySettings,
                  out: Path, rounds: int = 1, *, workers: int | None = None,
                  progress: bool | str = False, log: Callable[[str], None] = print
                  ) -> Rounds:
    """Calibrate, verify the best reading, and with rounds > 1 add it to the map and
    calibrate again until consistent (module docstring)."""
    if rounds < 1:
        raise UserError(f"--rounds must be >= 1, got {rounds}")
    m = {**m, "points": list(m["points"])}
    depin = dict(depin or {})
    c = calibrate(targets, m, depin)
    done: list[dict[str, Any]] = []
    stop = f"the rounds ran out ({rounds}) before a consistent reading"
    current = None
    for r in range(1, rounds + 1):
        best = {"nbar": c.best["nbar"], "xi": c.best["xi"]}
        log((f"round {r}: " if rounds > 1 else "") + report(c) + (
            f"\n(on the map with {len(done)} verified reading(s) added)" if done else ""))
        seen = [v for v in done if _same(v["reading"], best, c)]
        if seen:
            current = seen[0]
            stop = (f"calibrate's best reading is the one verified in round "
                    f"{seen[0]['round']}: the map has no better reading")
            log(stop)
            break
        p, rows = simulate(best["nbar"], best["xi"], targets, s, out, workers=workers,
                           progress=progress)
        dv = dict(depin)
        if rows is not None:
            dv[p["xi"]] = rows
        v = judge(targets, p, dv, s) | {"round": r, "map_chi2": c.best["chi2"],
                                        "map_dof": c.best["dof"]}
        done.append(v)
        current = v
        log(table(v))
        m["points"].append(p)
        depin = dv
        if v["verdict"] == "consistent":
            stop = f"consistent in round {r}"
            break
        if r < rounds:
            c = calibrate(targets, m, depin)
    closest = min(done, key=lambda v: v["chi2"])
    miss = [{"answer": a["answer"], "target": a["target"], "simulated": a["simulated"],
             "above": a.get("above"), "pull": a["pull"], "note": a.get("note")}
            for a in closest["answers"] if a["miss"]]
    return Rounds(c, m, done, current, {"round": closest["round"],
                                        "reading": closest["reading"],
                                        "chi2": closest["chi2"], "dof": closest["dof"],
                                        "p_value": closest["p_value"],
                                        "verdict": closest["verdict"], "misses": miss}, stop)


def closest_line(rd: Rounds) -> str:
    c = rd.closest
    r = c["reading"]
    s = (f"closest reading (smallest chi2 of {len(rd.verifications)} verified): nbar = "
         f"{r['nbar']:.4g}, xi = {r['xi']:.4g} (d = {r['grain_diameter_mm']:.3g} mm), "
         f"chi2 = {c['chi2']:.3g} for {c['dof']} dof, {c['verdict']}")
    if c["misses"]:
        s += "; it misses " + "; ".join(
            f"{a['answer']} (target {a['target']:.4g}, simulated " +
            (f"{a['simulated']:.4g}, pull {a['pull']:+.1f})" if a["simulated"] is not None
             else f"none up to {a['above']:g})" if a["above"] is not None else "none)")
            for a in c["misses"])
    return s + f" [{rd.stop}]"


# ---- the command ------------------------------------------------------------------


def calibrate_command(targets_path: str | Path, out: str | Path | None = None,
                      map_path: str | Path | None = None, *, verify: bool = False,
                      rounds: int | None = None, verify_L: int | None = None,
                      verify_seeds: int | None = None, verify_shakes: int | None = None,
                      verify_gammas: Sequence[float] | None = None,
                      workers: int | None = None, n_boot: int = 100,
                      progress: bool | str = False) -> int:
    """`tiheap calibrate`: calibrate (`calibrate.calibrate`), and with `verify` (or
    `rounds`) run the model at the best reading (module docstring)."""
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
    out = Path(out) if out is not None else Path(targets_path).with_suffix("")
    verify = verify or rounds is not None
    extra: dict[str, Any] = {}
    if verify:
        s = settings_from_map(m, mp.parent / "depinning_map.json", L=verify_L,
                                 seeds=verify_seeds, shakes=verify_shakes,
                                 gammas=verify_gammas, n_boot=n_boot)
        out.mkdir(parents=True, exist_ok=True)
        rd = verify_rounds(targets, m, dep, s, out / "verify", rounds or 1,
                              workers=workers, progress=progress)
        c = rd.calibration
        extra = {"verification": rd.verification, "closest": rd.closest,
                 "rounds": rd.verifications, "stop": rd.stop,
                 "verified_map": "map_verified.json"}
        write_json(rd.map, out / "map_verified.json")
    else:
        c = calibrate(targets, m, dep)
    out.mkdir(parents=True, exist_ok=True)
    write_json(c.to_dict() | extra, out / "calibration.json")
    spec = refine_spec(c)
    if spec:
        (out / "refine.toml").write_text(spec)
    try:
        figure(c, out / "misfit.png")
    except ImportError:
        print("misfit.png not drawn: matplotlib is not installed")
    if verify:
        if rounds:
            print(closest_line(rd))
    else:
        print(report(c))
    print(f"written: {out}/calibration.json, misfit.png" + (", refine.toml" if spec else "")
          + (", map_verified.json" if verify else ""))
    return 0
