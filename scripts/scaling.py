"""Large-L scaling study: time per shake and memory against L.

    python scripts/scaling.py [--L 256 512 ... 8192] [--shakes 2] [--threads N]
                              [--arch cpu] [--out scaling]

Each L runs in its own process (so peak memory is that L's alone) on the
bench workload (defaults, gamma = 10, seed 0). Time per shake is taken at
fixed k (the mean over shakes 1..K, compilation excluded), so every L does
the same physics. Writes <out>/scaling.csv, <out>/scaling.json and, when
matplotlib is installed, <out>/scaling.png (log-log, with the fitted
exponents of time and memory against L).
"""

from __future__ import annotations

import argparse
import csv
import json
import subprocess
import sys
from pathlib import Path

import numpy as np

CHILD = r"""
import json, resource, sys, time
import tiheap
from tiheap.params import Params
from tiheap.simulation import Simulation
L, K, arch, threads = int(sys.argv[1]), int(sys.argv[2]), sys.argv[3], sys.argv[4]
tiheap.init(arch, None if threads == "auto" else int(threads))
p = Params(L=L, gamma=10.0, seed=0, shakes=K)
t0 = time.perf_counter()
sim = Simulation(p)
t_setup = time.perf_counter() - t0
walls, recs = [], []
for k in range(K):
    r = sim.shake()
    walls.append(r.wall_s)
    recs.append(r.as_dict())
rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
print(json.dumps({"L": L, "shakes": K, "setup_s": t_setup, "walls": walls,
                  "peak_rss_bytes": rss, "records": recs}))
"""


def fit_exponent(L: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    """Slope of log y against log L and its standard error."""
    x, v = np.log(L), np.log(y)
    A = np.vstack([x, np.ones_like(x)]).T
    coef, res, *_ = np.linalg.lstsq(A, v, rcond=None)
    n = len(x)
    if n > 2:
        s2 = float(np.sum((v - A @ coef) ** 2)) / (n - 2)
        se = float(np.sqrt(s2 / np.sum((x - x.mean()) ** 2)))
    else:
        se = float("nan")
    return float(coef[0]), se


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--L", type=int, nargs="+", default=[256, 512, 1024, 2048, 4096, 8192])
    ap.add_argument("--shakes", type=int, default=2)
    ap.add_argument("--arch", default="cpu")
    ap.add_argument("--threads", default="auto")
    ap.add_argument("--out", type=Path, default=Path("scaling"))
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    rows = []
    print(f"{'L':>6} {'s/shake':>10} {'site-steps/s':>13} {'peak RSS GiB':>13} "
          f"{'B/site':>8}", flush=True)
    for L in args.L:
        r = subprocess.run([sys.executable, "-c", CHILD, str(L), str(args.shakes), args.arch,
                            str(args.threads)], capture_output=True, text=True)
        if r.returncode != 0:
            print(f"L = {L} failed:\n{r.stderr}", file=sys.stderr)
            return 1
        d = json.loads(r.stdout.strip().splitlines()[-1])
        # The first shake also compiles; at fixed k the kernels are the same,
        # so take shakes 2..K when there are any, else shake 1.
        walls = d["walls"][1:] or d["walls"]
        steps = [rec["flight_steps"] for rec in d["records"]][-len(walls):]
        row = {"L": L, "seconds_per_shake": float(np.mean(walls)),
               "site_steps_per_s": float(L * L * np.mean(steps) / np.mean(walls)),
               "peak_rss_bytes": d["peak_rss_bytes"],
               "bytes_per_site": d["peak_rss_bytes"] / (L * L), "setup_s": d["setup_s"],
               "first_shake_s": d["walls"][0], "V_last": d["records"][-1]["V"]}
        rows.append(row)
        print(f"{L:>6} {row['seconds_per_shake']:>10.3f} {row['site_steps_per_s']:>13.3e} "
              f"{row['peak_rss_bytes'] / 2**30:>13.2f} {row['bytes_per_site']:>8.1f}",
              flush=True)
    Ls = np.array([r["L"] for r in rows], float)
    t = np.array([r["seconds_per_shake"] for r in rows])
    m = np.array([r["peak_rss_bytes"] for r in rows], float)
    zt, zt_se = fit_exponent(Ls, t)
    zm, zm_se = fit_exponent(Ls, m)
    print(f"time per shake ~ L^{zt:.3f} +- {zt_se:.3f};  peak memory ~ L^{zm:.3f} +- {zm_se:.3f} "
          f"(fit over L = {int(Ls[0])}..{int(Ls[-1])})")
    with (args.out / "scaling.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]), lineterminator="\n")
        w.writeheader()
        w.writerows(rows)
    (args.out / "scaling.json").write_text(json.dumps(
        {"rows": rows, "time_exponent": zt, "time_exponent_se": zt_se,
         "memory_exponent": zm, "memory_exponent_se": zm_se,
         "arch": args.arch, "threads": args.threads, "shakes": args.shakes}, indent=1))
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        print("matplotlib not installed: no plot (pip install matplotlib)")
        return 0
    fig, ax = plt.subplots(1, 2, figsize=(9, 3.8))
    ax[0].loglog(Ls, t, "o-", label=f"measured, slope {zt:.2f}")
    ax[0].loglog(Ls, t[0] * (Ls / Ls[0]) ** 2, "k--", lw=0.8, label="L^2")
    ax[0].set(xlabel="L", ylabel="seconds per shake", title="cost per shake")
    ax[1].loglog(Ls, m / 2**30, "s-", color="C1", label=f"peak RSS, slope {zm:.2f}")
    ax[1].set(xlabel="L", ylabel="GiB", title="memory")
    for a in ax:
        a.legend()
        a.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    fig.savefig(args.out / "scaling.png", dpi=120)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
