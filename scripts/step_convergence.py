"""Convergence of the observables in the two numerical steps: dt and avalanche_dt.

    python scripts/step_convergence.py [--L 64] [--seeds 64] [--shakes 30] [--gamma 10]

For each (dt, avalanche_dt) pair an ensemble of `--seeds` runs (seeds 0..S-1, one
Batch) is run to K shakes and compared with the default pair. The observable is
ln V(k) at a few k. Runs with the same seed start from the same layer and draw
the same hop numbers until their trajectories part. Two numbers per k:

* z_ens = (mean_a - mean_b) / sqrt(se_a^2 + se_b^2), as if the two ensembles
  were independent: |z_ens| < 2 at every k means a 64-seed ensemble cannot
  tell the two steps apart (the issue's criterion);
* z_pair, from the paired differences ln V_a - ln V_b of equal seeds: far more
  sensitive (shared noise cancels), it shows the step's bias even where an
  ensemble cannot see it.

A run whose avalanche does not converge within --max-sweeps is reported, not
hidden. Prints a table and the wall time per configuration.
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def ensemble_lnV(L: int, seeds: range, shakes: int, gamma: float, dt: float,
                 avalanche_dt: float, max_sweeps: int) -> tuple[np.ndarray, float, float]:
    """ln V(k), k = 0..K, of each seed (seeds x (K + 1)), the wall time and the
    mean sweeps per shake."""
    from tiheap.batch import Batch
    from tiheap.params import Params

    params = [Params(L=L, gamma=gamma, seed=s, shakes=shakes, dt=dt, avalanche_dt=avalanche_dt,
                     max_sweeps=max_sweeps) for s in seeds]
    t = time.perf_counter()
    with Batch(params) as batch:
        records = batch.run()
    wall = time.perf_counter() - t
    lnv = np.log([[rec.V for rec in run] for run in records])
    sweeps = float(np.mean([[rec.sweeps for rec in run[1:]] for run in records]))
    return lnv, wall, sweeps


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--L", type=int, default=64)
    ap.add_argument("--seeds", type=int, default=64)
    ap.add_argument("--first-seed", type=int, default=0, help="seeds first..first+S-1")
    ap.add_argument("--shakes", type=int, default=30)
    ap.add_argument("--gamma", type=float, default=10.0)
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--ks", type=int, nargs="+", default=[1, 2, 5, 10, 20, 30])
    ap.add_argument("--max-sweeps", type=int, default=100_000)
    ap.add_argument("--pairs", nargs="+", default=None, metavar="DT:AVALANCHE_DT",
                    help="the (dt, avalanche_dt) pairs to compare with the default "
                    "(default: 0.01:0.1 0.04:0.1 0.02:0.05 0.02:0.025 0.04:0.05)")
    args = ap.parse_args()

    from tiheap import backend

    backend.init("cpu", args.threads)
    default = (0.02, 0.1)
    pairs = args.pairs or ["0.01:0.1", "0.04:0.1", "0.02:0.05", "0.02:0.025", "0.04:0.05"]
    configs = [default] + [tuple(float(x) for x in c.split(":")) for c in pairs]
    ks = [k for k in args.ks if k <= args.shakes]
    from tiheap.errors import SimulationGuardError

    results = {}
    for dt, adt in configs:
        try:
            seeds = range(args.first_seed, args.first_seed + args.seeds)
            results[(dt, adt)] = ensemble_lnV(args.L, seeds, args.shakes, args.gamma, dt,
                                              adt, args.max_sweeps)
        except SimulationGuardError as e:
            print(f"dt = {dt}, avalanche_dt = {adt}: {e}", flush=True)
    base = results[default][0]
    n = np.sqrt(args.seeds)
    print(f"L = {args.L}, gamma = {args.gamma}, seeds {args.first_seed}.."
          f"{args.first_seed + args.seeds - 1}, K = {args.shakes}. Default "
          f"(dt = {default[0]}, avalanche_dt = {default[1]}): mean ln V +- se. Others: mean ln V "
          f"minus the default's, z_ens (independent ensembles), z_pair (equal seeds)")
    print(f"{'dt':>6} {'aval_dt':>7} {'wall s':>7} {'sweeps':>7} "
          + " ".join(f"{'k=' + str(k):>24}" for k in ks))
    for (dt, adt), (lnv, wall, sweeps) in results.items():
        cells = []
        for k in ks:
            a, b = lnv[:, k], base[:, k]
            if (dt, adt) == default:
                cells.append(f"{a.mean():.3f} +- {a.std(ddof=1) / n:.3f}")
                continue
            d = a - b
            se_ens = np.hypot(a.std(ddof=1), b.std(ddof=1)) / n
            se_pair = d.std(ddof=1) / n
            z_pair = d.mean() / se_pair if se_pair > 0 else 0.0
            cells.append(f"{d.mean():+.3f} ({d.mean() / se_ens:+.1f}, {z_pair:+.1f})")
        print(f"{dt:>6} {adt:>7} {wall:>7.1f} {sweeps:>7.1f} "
              + " ".join(f"{c:>24}" for c in cells))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
