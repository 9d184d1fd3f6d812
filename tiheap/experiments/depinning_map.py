"""Depinning thresholds over the hop-range reading xi, both criteria (issue #17 items 2, 4).

For each xi, `depinning_scan.scan_thresholds` finds gamma_0(nbar) per seed by
the "mobile" criterion (mass keeps moving over the last shakes; K_mobile
shakes) and by the "heaps" criterion (V(K)/V(0) >= 1.1 within K_heaps
shakes). Both scans of one xi share a journal per criterion and K, so an
interrupted scan resumes where it stopped. `slopes` gives the log-log slope
of gamma_0 on nbar of each, over the whole range and by sub-range, beside
the mean-field slope over the same nbar.

The scan is the expensive part and runs here; `summarize` is pure NumPy on
its rows, so the map and `calibrate` read it without Taichi.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from ..analysis.depinning import loglog_slope
from ..output.jsonio import to_jsonable, write_json

#: nbar of the depinning slope (the issue's range 0.5-3).
MAP_NBAR = (0.5, 0.75, 1.0, 1.5, 2.0, 3.0)
#: Sub-ranges of nbar for the slopes: thin (<= 1) and few-layer (1..3).
SUBRANGES = ((0.0, 1.0), (1.0, 3.0))


def journal_name(xi: float, criterion: str, K: int, L: int) -> str:
    return f"depin_xi{xi:.6g}_{criterion}_L{L}_K{K}.jsonl"


def scan_one(xi: float, criterion: str, K: int, out: str, L: int = 64,
             seeds: int = 8, nbars: Sequence[float] = MAP_NBAR, tol: float = 0.02,
             threads: int = 1) -> dict[str, Any]:
    """One xi, one criterion: the rows of `scan_thresholds`, also written as JSON."""
    from .. import backend
    from .depinning_scan import scan_thresholds

    backend.init("cpu", threads=threads)
    base = {"L": L, "shakes": K, "xi": xi}
    jpath = Path(out) / journal_name(xi, criterion, K, L)
    rows = scan_thresholds(nbars, list(range(seeds)), base, tol=tol, criterion=criterion,
                           journal=jpath)
    res = {"xi": xi, "criterion": criterion, "K": K, "L": L, "seeds": seeds, "tol": tol,
           "rows": rows}
    jpath.with_suffix(".json").write_text(json.dumps(res))
    return res


def slopes(rows: Sequence[dict[str, Any]],
           subranges: Sequence[tuple[float, float]] = SUBRANGES) -> list[dict[str, Any]]:
    """Log-log slope of gamma_0 on nbar: the whole range, then each sub-range."""
    good = [r for r in rows if r.get("gamma0") is not None]
    nb = np.array([r["nbar"] for r in good])
    g0 = np.array([r["gamma0"] for r in good])
    mf = np.array([r["gamma0_mean_field"] for r in good])
    out = []
    sels = [np.ones(nb.size, bool)] + [(nb >= lo) & (nb <= hi) for lo, hi in subranges]
    for i, sel in enumerate(sels):
        if sel.sum() >= 2 and (i == 0 or not sel.all()):
            out.append({"nbar_range": [float(nb[sel].min()), float(nb[sel].max())],
                        "measured": asdict(loglog_slope(nb[sel], g0[sel])),
                        "mean_field": asdict(loglog_slope(nb[sel], mf[sel]))})
    return out


def summarize(results: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per (xi, criterion, K): thresholds by nbar and the slopes (strict-JSON values)."""
    out = []
    for r in results:
        out.append({k: r[k] for k in ("xi", "criterion", "K", "L", "seeds", "tol")} | {
            "nbar": [row["nbar"] for row in r["rows"]],
            "gamma0": [row["gamma0"] for row in r["rows"]],
            "gamma0_se": [row["gamma0_se"] for row in r["rows"]],
            "gamma0_mean_field": [row["gamma0_mean_field"] for row in r["rows"]],
            "slopes": slopes(r["rows"])})
    return to_jsonable(out)


def run_scans(jobs: Sequence[tuple[float, str, int]], out: str | Path, workers: int = 2,
              log: Callable[[str], None] = print, **kw: Any) -> list[dict[str, Any]]:
    """Every (xi, criterion, K) of `jobs`, `workers` at a time, one process each."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    results = []
    with ProcessPoolExecutor(workers) as ex:
        futs = [ex.submit(scan_one, xi, c, K, str(out), **kw) for xi, c, K in jobs]
        for (xi, c, K), f in zip(jobs, futs, strict=True):
            results.append(f.result())
            log(f"depinning xi = {xi:g}, {c}, K = {K}: done")
    write_json(summarize(results), out / "depinning_map.json")
    return results


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tiheap.experiments.depinning_map",
                                 description=__doc__.splitlines()[0])
    ap.add_argument("--xi", type=float, nargs="+", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--K-mobile", type=int, nargs="+", default=[10])
    ap.add_argument("--K-heaps", type=int, nargs="+", default=[30])
    ap.add_argument("--L", type=int, default=64)
    ap.add_argument("--seeds", type=int, default=8)
    ap.add_argument("--workers", type=int, default=2)
    a = ap.parse_args(argv)
    jobs = [(xi, "mobile", K) for xi in a.xi for K in a.K_mobile]
    jobs += [(xi, "heaps", K) for xi in a.xi for K in a.K_heaps]
    run_scans(jobs, a.out, a.workers, L=a.L, seeds=a.seeds)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
