"""Wall time of the reproduce coarsening ensemble, extrapolated from a timed subset.

    python scripts/reproduce_cost.py [--L 512] [--gammas 6 8 10 12 14] [--seeds 2]
                                     [--shakes 30] [--workers 2] [--full-seeds 10]
                                     [--full-shakes 300]

Runs `--seeds` seeds of each gamma for `--shakes` shakes the way a sweep does
(`--workers` processes with one Taichi thread each, one run per task), records
every shake's wall time and RK4 step count, and extrapolates to the full
ensemble (`--full-seeds` seeds x `--full-shakes` shakes per gamma): each run's
measured shakes count as they are, and the shakes after them at the mean cost
of the last third of the measured ones. That assumes the cost per shake stops
changing once the heaps have formed, which the printed step counts (the cost
driver: the longest flight sets the steps of a shake) let you check.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np


def one_run(L: int, gamma: float, seed: int, shakes: int) -> dict:
    import os

    os.environ.setdefault("TI_SKIP_VERSION_CHECK", "ON")
    from tiheap import backend

    backend.init("cpu", 1)
    from tiheap.params import Params
    from tiheap.simulation import Simulation

    with Simulation(Params(L=L, gamma=gamma, seed=seed, shakes=shakes)) as sim:
        sim.shake()  # compiles; timed again below as part of the run
        walls, steps = [], []
        for _ in range(shakes - 1):
            t = time.perf_counter()
            rec = sim.shake()
            walls.append(time.perf_counter() - t)
            steps.append(rec.flight_steps)
    return {"gamma": gamma, "seed": seed, "walls": walls, "steps": steps}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--L", type=int, default=512)
    ap.add_argument("--gammas", type=float, nargs="+", default=[6, 8, 10, 12, 14])
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--shakes", type=int, default=30)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--full-seeds", type=int, default=10)
    ap.add_argument("--full-shakes", type=int, default=300)
    args = ap.parse_args()
    jobs = [(args.L, g, s, args.shakes) for g in args.gammas for s in range(args.seeds)]
    t0 = time.perf_counter()
    with ProcessPoolExecutor(args.workers, mp_context=mp.get_context("spawn")) as ex:
        runs = list(ex.map(one_run, *zip(*jobs, strict=True)))
    wall = time.perf_counter() - t0
    measured = sum(sum(r["walls"]) for r in runs)
    print(f"L = {args.L}: {len(runs)} runs x {args.shakes - 1} timed shakes on {args.workers} "
          f"workers in {wall:.0f} s wall ({measured:.0f} s of shakes; parallel efficiency "
          f"{measured / wall / args.workers:.2f})")
    print(f"{'gamma':>6} {'s/shake k=2..':>14} {'last third':>11} {'steps k=2..':>12} "
          f"{'steps last third':>17}")
    total = 0.0
    for g in args.gammas:
        rs = [r for r in runs if r["gamma"] == g]
        w = np.array([r["walls"] for r in rs])
        st = np.array([r["steps"] for r in rs])
        third = max(1, w.shape[1] // 3)
        late = w[:, -third:].mean()
        per_run = w.sum(axis=1).mean() + late * (args.full_shakes - w.shape[1])
        total += per_run * args.full_seeds
        print(f"{g:>6g} {w.mean():>14.3f} {late:>11.3f} {st.mean():>12.0f} "
              f"{st[:, -third:].mean():>17.0f}")
    # The runs' total CPU time, spread over the workers with the efficiency measured here.
    eff = measured / wall / args.workers
    hours = total / (args.workers * eff) / 3600
    print(f"full ensemble ({len(args.gammas)} gammas x {args.full_seeds} seeds x "
          f"{args.full_shakes} shakes): {total / 3600:.2f} h of shakes, {hours:.2f} h wall on "
          f"{args.workers} workers")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
