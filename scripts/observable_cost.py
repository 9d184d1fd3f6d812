"""Cost of the coarsening observables (heaps, mean_heap_mass, gas_fraction, q1)
against a shake at the same L, in one run.

    python scripts/observable_cost.py [--L 128 512 4096] [--shakes 10] [--big-shakes 2]
                                      [--gamma 10] [--threads 2] [--json FILE]

For each L: one Simulation (seed 0, the per-shake observables switched off,
observe_every = 0) shakes once untimed (that compiles the kernels for this L),
then `--shakes` times (`--big-shakes` times for L >= 2048, where a shake
takes a minute); after each timed shake the observables are computed on
the host the way the shake loop does it (the density quanta copied from the
device with to_numpy, then `tiheap.analysis.fields.shake_observables`).
Prints the median seconds of a shake and of the observables and the ratio of
the medians, the ratio of the fastest of each (the least disturbed by other
load on a shared machine) and the range of the per-shake ratios.
"""

from __future__ import annotations

import argparse
import inspect
import json
import os
import statistics
import time


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--L", type=int, nargs="+", default=[128, 512, 4096])
    ap.add_argument("--shakes", type=int, default=10)
    ap.add_argument("--big-shakes", type=int, default=2)
    ap.add_argument("--gamma", type=float, default=10.0)
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--arch", default="cpu")
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    os.environ.setdefault("TI_SKIP_VERSION_CHECK", "ON")
    from tiheap import backend

    arch = backend.init(args.arch, args.threads)
    from tiheap.analysis.fields import shake_observables
    from tiheap.params import Params
    from tiheap.simulation import Simulation

    off = ({"observe_every": 0}
           if "observe_every" in inspect.signature(Simulation).parameters else {})
    load0 = os.getloadavg()[0]
    print(f"arch {arch.describe()}; load average {load0:.1f}; gamma = {args.gamma:g}, seed 0, "
          f"{args.shakes} timed shakes per L ({args.big_shakes} for L >= 2048) after one "
          f"untimed")
    print(f"{'L':>6} {'shake s':>10} {'observables s':>14} {'ratio':>8} {'of mins':>8} "
          f"{'per-shake range':>16}")
    rows = []
    for L in args.L:
        shakes = args.big_shakes if L >= 2048 else args.shakes
        with Simulation(Params(L=L, gamma=args.gamma, shakes=shakes + 1), **off) as sim:
            sim.shake()
            shake_observables(sim.quanta())  # untimed too: builds the shell table of this L
            shake_s, obs_s = [], []
            for _ in range(shakes):
                t = time.perf_counter()
                sim.shake()
                shake_s.append(time.perf_counter() - t)
                t = time.perf_counter()
                shake_observables(sim.quanta())
                obs_s.append(time.perf_counter() - t)
        ratios = [o / s for o, s in zip(obs_s, shake_s, strict=True)]
        row = {"L": L, "shake_s": statistics.median(shake_s),
               "observables_s": statistics.median(obs_s),
               "ratio": statistics.median(obs_s) / statistics.median(shake_s),
               "ratio_of_mins": min(obs_s) / min(shake_s),
               "ratio_min": min(ratios), "ratio_max": max(ratios),
               "shake_s_all": shake_s, "observables_s_all": obs_s}
        rows.append(row)
        print(f"{L:>6} {row['shake_s']:>10.4g} {row['observables_s']:>14.4g} "
              f"{row['ratio']:>8.2%} {row['ratio_of_mins']:>8.2%} "
              f"{row['ratio_min']:>7.2%}-{row['ratio_max']:<7.2%}",
              flush=True)
    load1 = os.getloadavg()[0]
    print(f"load average at the end {load1:.1f} (other processes share the cores; "
          f"only the ratios within this run mean much)")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"arch": arch.describe(), "gamma": args.gamma, "shakes": args.shakes,
                       "big_shakes": args.big_shakes, "load_average": [load0, load1],
                       "rows": rows}, f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
