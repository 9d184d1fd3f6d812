"""Depinning thresholds per seed: a bisection on gamma for every (nbar, seed).

Definitions (quote these)
-------------------------
Two criteria say whether one run depinned; each gives its own threshold.

* ``"mobile"`` (mass keeps moving): the mean number of hops per site and
  shake over the last `MOBILE_LAST` shakes of the run is at least
  `MOBILE_FLOOR` (1e-3: one packet per thousand sites and shake). `hops`
  counts packets of mass that left their site, so it is zero exactly when
  no mass moves. Looking at the last shakes, not the first, asks whether
  motion is sustained: just above the thinnest-site bound a few thin sites
  hop at the first launch, their mass lands on sites that are then too
  heavy to move, and the layer is pinned again after a shake or two.
* ``"heaps"`` (heaplets formed within K): V(K) / V(0) >= `factor` (1.1: the
  heaplet volume rose by at least 10% within K shakes, V(0) being the
  initial layer). This one depends on K for thick layers, where mass moves
  from the mean-field threshold on but V grows slowly.

For one initial layer (nbar, seed), its threshold gamma_0 is where the
criterion switches from False to True as gamma grows, found by bisection to
a relative bracket `tol` of the mean-field value: each seed has its own
threshold, so the seed-to-seed scatter is measured rather than hidden in a
majority vote. The starting bracket is [lo, hi] x gamma_0^MF(nbar) (with the
run's xi, n0sq and n1sq); it is widened (lo / 1.5, hi x 1.5) for a seed whose
layer already depins at lo or still does not at hi.

The threshold of an nbar is the mean of its seeds' thresholds; its standard
error combines the seed scatter and the bisection bracket,

    se^2 = var_seeds / n_seeds + (w / 2)^2 / 3,

var_seeds the sample variance (ddof = 1) of the per-seed thresholds and w the
mean final bracket width (a threshold uniform within a bracket of width w has
variance w^2 / 12).

Each round evaluates every unfinished (nbar, seed) at its bracket's midpoint
in one `tiheap.batch.Batch` per task (runs that differ only in gamma, nbar
and seed share kernel launches). Every evaluation (both measures of the run)
is appended to a journal (JSON lines): a later call with the same journal
replays them and goes on where it stopped, so an interrupted scan loses at
most one round.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..analysis.depinning import mean_field_gamma0

DEFAULT_FACTOR = 1.1
#: The "mobile" criterion: hops per site and shake, averaged over the last shakes.
MOBILE_FLOOR = 1e-3
MOBILE_LAST = 3
CRITERIA = ("heaps", "mobile")


def depinned(measure: dict[str, float], criterion: str = "heaps",
             factor: float = DEFAULT_FACTOR, floor: float = MOBILE_FLOOR) -> bool:
    """Whether one run depinned by `criterion` (module docstring), from `measure_runs`."""
    if criterion == "heaps":
        return measure["ratio"] >= factor
    if criterion == "mobile":
        return measure["hops_per_site"] >= floor
    raise ValueError(f"unknown depinning criterion {criterion!r}; choose one of "
                     f"{', '.join(CRITERIA)}")


@dataclass
class _Bracket:
    nbar: float
    seed: int
    lo: float
    hi: float
    lo_ok: bool = False  # lo evaluated and not depinned
    hi_ok: bool = False  # hi evaluated and depinned
    widenings: int = 0

    def next_gamma(self) -> float:
        if not self.lo_ok:
            return self.lo
        if not self.hi_ok:
            return self.hi
        return 0.5 * (self.lo + self.hi)


def measure_runs(runs: Sequence[dict[str, Any]], last: int = MOBILE_LAST) -> list[dict[str, float]]:
    """Both depinning measures of each run (one Batch); `runs` are Params keyword dicts.

    ``ratio`` is V(K) / V(0); ``hops_per_site`` the mean of hops / L^2 over the
    last `last` shakes (all of them if the run is shorter). Runs inside a
    Dask worker or in-process; initialises Taichi on the CPU if needed (the
    task's first call pays for it).
    """
    # Lazy: a Batch starts Taichi; the scan's driver (and its tests with a fake
    # submit) must not.
    from ..batch import Batch
    from ..params import Params

    params = [Params(**r) for r in runs]
    records = Batch(params).run()
    out = []
    for p, rec in zip(params, records, strict=True):
        tail = rec[1:][-last:]
        hops = float(np.mean([r.hops for r in tail])) if tail else 0.0
        out.append({"ratio": float(rec[-1].V / rec[0].V), "hops_per_site": hops / p.L**2})
    return out


def evaluate_runs(runs: Sequence[dict[str, Any]], factor: float = DEFAULT_FACTOR) -> list[float]:
    """V(K) / V(0) of each run (one Batch); see `measure_runs`."""
    return [m["ratio"] for m in measure_runs(runs)]


def _key(nbar: float, seed: int, gamma: float) -> str:
    return f"{nbar:.12g}|{seed}|{gamma:.12g}"


def _as_measure(v: Any) -> dict[str, float]:
    """A submit result or journal entry as a measure dict (a bare float is V(K)/V(0))."""
    if isinstance(v, dict):
        return {k: float(x) for k, x in v.items() if k in ("ratio", "hops_per_site")}
    return {"ratio": float(v)}


def _mean_field(nbar: float, base: dict[str, Any]) -> float:
    from ..params import Params

    p = Params()
    return float(mean_field_gamma0(nbar, xi=float(base.get("xi", p.xi)),
                                   n0sq=float(base.get("n0sq", p.n0sq)),
                                   n1sq=float(base.get("n1sq", p.n1sq))))


def scan_thresholds(
    nbars: Sequence[float],
    seeds: Sequence[int],
    base: dict[str, Any],
    *,
    tol: float = 0.01,
    lo: float = 0.5,
    hi: float = 1.5,
    factor: float = DEFAULT_FACTOR,
    criterion: str = "heaps",
    floor: float = MOBILE_FLOOR,
    journal: str | Path | None = None,
    submit: Callable[[list[list[dict[str, Any]]]], list[list[Any]]] | None = None,
    tasks: int = 1,
    max_rounds: int = 60,
    log: Callable[[str], None] | None = None,
) -> list[dict[str, Any]]:
    """Per-seed thresholds for every nbar; returns one row per nbar.

    base: Params keywords shared by every run (L, shakes, delta, xi, ...).
    tol, lo, hi: relative to gamma_0^MF(nbar) at base's xi, n0sq, n1sq.
    criterion: "heaps" or "mobile" (module docstring). submit(task_lists)
    runs each list of run dicts as one batch and returns, per run, the dict
    of `measure_runs` (or a bare V(K)/V(0), enough for "heaps"); default:
    in-process, one list after the other. `tasks` is how many lists a round
    is split into (the number of workers). A journal may be shared by both
    criteria: it keeps both measures of every run.
    """
    depinned(  # refuse an unknown criterion before any run
        {"ratio": 0.0, "hops_per_site": 0.0}, criterion, factor, floor)
    if submit is None:
        def submit(task_lists):
            return [measure_runs(t) for t in task_lists]
    done: dict[str, dict[str, float]] = {}
    jpath = Path(journal) if journal is not None else None
    if jpath is not None and jpath.exists():
        for line in jpath.read_text().splitlines():
            try:
                e = json.loads(line)
                m = _as_measure({k: e[k] for k in ("ratio", "hops_per_site") if k in e})
                if "ratio" not in m:
                    raise KeyError("ratio")
                done[_key(e["nbar"], e["seed"], e["gamma"])] = m
            except (ValueError, KeyError, TypeError):
                continue  # a line cut short by a kill: evaluated again
    mf = {float(nb): _mean_field(float(nb), base) for nb in nbars}
    brackets = [_Bracket(float(nb), int(s), lo * mf[float(nb)], hi * mf[float(nb)])
                for nb in nbars for s in seeds]
    evals: dict[tuple[float, int], list[dict[str, Any]]] = {
        (b.nbar, b.seed): [] for b in brackets}

    def finished(b: _Bracket) -> bool:
        return b.lo_ok and b.hi_ok and (b.hi - b.lo) <= tol * mf[b.nbar]

    def usable(key: str) -> bool:
        return key in done and (criterion == "heaps" or "hops_per_site" in done[key])

    for rnd in range(max_rounds):
        todo = [b for b in brackets if not finished(b) and b.widenings < 8]
        if not todo:
            break
        need = [(b, b.next_gamma()) for b in todo]
        fresh = [(b, g) for b, g in need if not usable(_key(b.nbar, b.seed, g))]
        if fresh:
            runs = [dict(base, nbar=b.nbar, seed=b.seed, gamma=g) for b, g in fresh]
            n = max(1, min(tasks, len(runs)))
            bounds = [round(i * len(runs) / n) for i in range(n + 1)]
            lists = [runs[a:c] for a, c in zip(bounds, bounds[1:], strict=False)]
            measures = [_as_measure(m) for out in submit(lists) for m in out]
            lines = []
            for (b, g), m in zip(fresh, measures, strict=True):
                done[_key(b.nbar, b.seed, g)] = m
                lines.append(json.dumps({"nbar": b.nbar, "seed": b.seed, "gamma": g, **m}))
            if jpath is not None:
                with jpath.open("a") as fh:
                    fh.write("\n".join(lines) + "\n")
        for b, g in need:
            m = done[_key(b.nbar, b.seed, g)]
            dep = depinned(m, criterion, factor, floor)
            evals[(b.nbar, b.seed)].append({"gamma": g, **m, "depinned": dep})
            if not b.lo_ok and g == b.lo:
                if dep:
                    b.lo, b.widenings = b.lo / 1.5, b.widenings + 1
                else:
                    b.lo_ok = True
            elif not b.hi_ok and g == b.hi:
                if dep:
                    b.hi_ok = True
                else:
                    b.hi, b.widenings = b.hi * 1.5, b.widenings + 1
            elif dep:
                b.hi = g
            else:
                b.lo = g
        if log is not None:
            log(f"depinning ({criterion}) round {rnd + 1}: {len(fresh)} runs evaluated, "
                f"{sum(finished(b) for b in brackets)}/{len(brackets)} thresholds found")
    rows = []
    for nb in nbars:
        mine = [b for b in brackets if b.nbar == float(nb)]
        ok = [b for b in mine if finished(b)]
        th = np.array([0.5 * (b.lo + b.hi) for b in ok])
        w = float(np.mean([b.hi - b.lo for b in ok])) if ok else math.nan
        n = th.size
        var = float(th.var(ddof=1)) if n >= 2 else math.nan
        se = math.sqrt(var / n + (w / 2) ** 2 / 3) if n >= 2 else math.nan
        rows.append({
            "nbar": float(nb), "criterion": criterion, "gamma0_mean_field": mf[float(nb)],
            "gamma0": float(th.mean()) if n else None, "gamma0_se": se if n >= 2 else None,
            "seed_std": math.sqrt(var) if n >= 2 else None, "bracket_width": w if ok else None,
            "per_seed": [{"seed": b.seed, "gamma0": 0.5 * (b.lo + b.hi), "lo": b.lo,
                          "hi": b.hi, "found": finished(b),
                          "evaluations": evals[(b.nbar, b.seed)]} for b in mine],
            "n_found": n, "n_seeds": len(mine)})
    return rows
