"""Convergence of the observables in the two numerical steps, dt and avalanche_dt,
with paired seeds.

    python scripts/step_convergence.py --L 32 --seeds 256 --shakes 20 --gammas 10 \\
        --configs 0.04:0.1 0.04:0.05 0.04:0.025 0.04:0.0125 [--fits] [--json out.json]

Each (dt, avalanche_dt) configuration runs the same seeds (first..first+S-1,
one Batch per gamma). Runs with the same seed start from the same layer and
draw the same hop numbers, so the per-seed difference of an observable
between two configurations cancels the noise the two share. The reference is
`--against` (default: the last configuration, meant to be the finest).

Per configuration and observable (ln V(k) at `--ks`; with `--fits` also the
growth exponent z and ln k0 of each run's growth fit, tiheap.analysis.growth):

* the ensemble mean and its standard error se_ens = std / sqrt(S): the
  statistical error of an answer from S seeds;
* the paired difference to the reference, mean +- its standard error.

A step is converged for an observable when |mean difference| < se_ens / 3
(issue #26's criterion). A run whose avalanche does not converge within
--max-sweeps is reported, not hidden. Prints a table and the wall time and
mean sweeps per shake of each configuration.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np


def ensemble(L: int, seeds: range, shakes: int, gamma: float, dt: float, avalanche_dt: float,
             max_sweeps: int) -> tuple[np.ndarray, float, float]:
    """V(k), k = 0..K, of each seed (seeds x (K + 1)), the wall time and the mean
    avalanche sweeps per shake."""
    from tiheap.batch import Batch
    from tiheap.params import Params

    params = [Params(L=L, gamma=gamma, seed=s, shakes=shakes, dt=dt, avalanche_dt=avalanche_dt,
                     max_sweeps=max_sweeps) for s in seeds]
    t = time.perf_counter()
    with Batch(params) as batch:
        records = batch.run()
    wall = time.perf_counter() - t
    V = np.array([[rec.V for rec in run] for run in records])
    sweeps = float(np.mean([[rec.sweeps for rec in run[1:]] for run in records]))
    return V, wall, sweeps


def observables(V: np.ndarray, ks: list[int], fits: bool) -> dict[str, np.ndarray]:
    """Per-seed observables: ln V(k) at each k, and z, ln k0 of the growth fit
    (NaN where a run did not grow)."""
    out = {f"lnV({k})": np.log(V[:, k]) for k in ks}
    if fits:
        from tiheap.analysis.growth import fit_growth

        k = np.arange(V.shape[1])
        z, lk0 = [], []
        for v in V:
            f = fit_growth(k, v)
            z.append(f.z if f.grew and f.z is not None else np.nan)
            lk0.append(np.log(f.k0) if f.grew and f.k0 is not None else np.nan)
        out["z"] = np.array(z)
        out["ln k0"] = np.array(lk0)
    return out


def compare(obs: dict[str, dict[str, np.ndarray]], against: str) -> dict:
    """Per configuration and observable: mean, se_ens, and the paired
    difference to `against` (mean, se), over the seeds where both are finite."""
    table: dict = {}
    for name, o in obs.items():
        row = {}
        for q, x in o.items():
            ok = np.isfinite(x)
            cell = {"mean": float(np.mean(x[ok])), "se_ens": float(np.std(x[ok], ddof=1)
                                                                      / np.sqrt(ok.sum())),
                    "n": int(ok.sum())}
            if name != against:
                y = obs[against][q]
                both = ok & np.isfinite(y)
                d = x[both] - y[both]
                cell["diff"] = float(d.mean())
                cell["diff_se"] = float(d.std(ddof=1) / np.sqrt(both.sum()))
                cell["pairs"] = int(both.sum())
                cell["converged"] = bool(abs(cell["diff"]) < cell["se_ens"] / 3)
            row[q] = cell
        table[name] = row
    return table


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--L", type=int, default=32)
    ap.add_argument("--seeds", type=int, default=64)
    ap.add_argument("--first-seed", type=int, default=0, help="seeds first..first+S-1")
    ap.add_argument("--shakes", type=int, default=20)
    ap.add_argument("--gammas", type=float, nargs="+", default=[10.0])
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--ks", type=int, nargs="+", default=[1, 2, 5, 10, 20])
    ap.add_argument("--fits", action="store_true", help="also z and ln k0 of each run's fit")
    ap.add_argument("--max-sweeps", type=int, default=400_000)
    ap.add_argument("--configs", nargs="+", metavar="DT:AVALANCHE_DT",
                    default=["0.04:0.1", "0.04:0.05", "0.04:0.025", "0.04:0.0125"],
                    help="the (dt, avalanche_dt) configurations")
    ap.add_argument("--against", default=None, metavar="DT:AVALANCHE_DT",
                    help="the reference configuration (default: the last of --configs)")
    ap.add_argument("--json", default=None, help="write the table here as JSON")
    args = ap.parse_args()

    from tiheap import backend
    from tiheap.errors import SimulationGuardError

    backend.init("cpu", args.threads)
    configs = list(dict.fromkeys(args.configs + ([args.against] if args.against else [])))
    against = args.against or configs[-1]
    ks = [k for k in args.ks if k <= args.shakes]
    seeds = range(args.first_seed, args.first_seed + args.seeds)
    report: dict = {"L": args.L, "seeds": [seeds.start, seeds.stop - 1], "shakes": args.shakes,
                    "against": against, "gammas": {}}
    for gamma in args.gammas:
        obs, cost = {}, {}
        for c in configs:
            dt, adt = (float(x) for x in c.split(":"))
            try:
                V, wall, sweeps = ensemble(args.L, seeds, args.shakes, gamma, dt, adt,
                                           args.max_sweeps)
            except SimulationGuardError as e:
                print(f"gamma = {gamma}, dt = {dt}, avalanche_dt = {adt}: {e}", flush=True)
                continue
            obs[c] = observables(V, ks, args.fits)
            cost[c] = {"wall_s": wall, "sweeps_per_shake": sweeps}
            print(f"gamma = {gamma}  {c}: {wall:.1f} s, {sweeps:.1f} sweeps/shake", flush=True)
        if against not in obs:
            print(f"gamma = {gamma}: the reference {against} did not finish")
            continue
        table = compare(obs, against)
        report["gammas"][str(gamma)] = {"table": table, "cost": cost}
        names = list(next(iter(table.values())))
        print(f"\nL = {args.L}, gamma = {gamma}, seeds {seeds.start}..{seeds.stop - 1}, "
              f"K = {args.shakes}; reference {against}: mean (se_ens); others: "
              f"paired difference +- se [* where |diff| >= se_ens/3]")
        print(f"{'dt:avalanche_dt':>16} " + " ".join(f"{q:>22}" for q in names))
        for c, row in table.items():
            cells = []
            for q in names:
                x = row[q]
                if c == against:
                    cells.append(f"{x['mean']:.4f} ({x['se_ens']:.4f})")
                else:
                    flag = "" if x["converged"] else "*"
                    cells.append(f"{x['diff']:+.4f} +- {x['diff_se']:.4f}{flag}")
            print(f"{c:>16} " + " ".join(f"{s:>22}" for s in cells))
        print(flush=True)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(report, f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
