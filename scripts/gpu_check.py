"""The GPU check, prepared to run in one go on a machine with a GPU (or on a Vulkan device).

    python scripts/gpu_check.py [--arch cuda] [--seeds 8] [--L 256] [--shakes 20]
                                [--bench-L 4096 16384 | --no-bench] [--out gpu_check.json]

1. Correctness: the same seeds (defaults, gamma = 10, `seeds` seeds, L, K
   shakes, all seeds as replicas of one batch) on the CPU and on `arch`, each
   in its own process, paired by seed. For every k: how many seeds give
   exactly the CPU's ln V, and the mean and standard error of the per-seed
   difference of ln V; the check passes when mass is exact on both and every
   k's paired z-score (mean / standard error; 0 where every seed agrees) is
   within 3.
2. Timing (unless --no-bench): `tiheap bench` on `arch` at the given L (first
   shakes, compilation excluded), with the effective GB/s of the flight kernels
   against the card's datasheet bandwidth (H100 SXM 3.35 TB/s), and 50 batched
   replicas at L = 128 against the same runs one after another.

Prints a summary and writes everything to --out. Exit code 1 if the
correctness check fails, 2 if the arch is not available. The gpu set
(tests/test_gpu_runs.py) runs it on the Vulkan device at a small size.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import numpy as np

ENSEMBLE = r"""
import json, sys
import tiheap
from tiheap.batch import Batch
from tiheap.params import Params
arch, L, K, seeds = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4])
a = tiheap.init(arch)
out = {"arch": a.describe(), "V": [], "drift": []}
# All seeds as replicas of one batch: this also exercises the batched path.
with Batch([Params(L=L, gamma=10.0, shakes=K, seed=seed) for seed in range(seeds)]) as b:
    b.run(K)
    out["V"] = [[recs[k].V for recs in b.records] for k in range(K + 1)]  # (K + 1, seeds)
    out["drift"] = [max(abs(r.mass_drift) for r in recs) for recs in b.records]
print(json.dumps(out))
"""


def ensemble(arch: str, L: int, K: int, seeds: int) -> dict:
    r = subprocess.run([sys.executable, "-c", ENSEMBLE, arch, str(L), str(K), str(seeds)],
                       capture_output=True, text=True)
    if r.returncode != 0:
        raise RuntimeError(f"{arch} ensemble failed:\n{r.stderr[-2000:]}")
    return json.loads(r.stdout.strip().splitlines()[-1])


def paired(cpu: dict, gpu: dict) -> dict:
    """Per k: seeds with the CPU's exact ln V, and the mean, standard error and z of
    the per-seed difference of ln V (gpu - cpu)."""
    lc, lg = np.log(np.array(cpu["V"])), np.log(np.array(gpu["V"]))  # (K + 1, seeds)
    d = lg - lc
    se = d.std(axis=1, ddof=1) / np.sqrt(d.shape[1]) if d.shape[1] > 1 else np.zeros(len(d))
    z = np.divide(d.mean(axis=1), se, out=np.zeros(len(d)), where=se > 0)
    return {"identical": (d == 0).sum(axis=1).tolist(), "mean": d.mean(axis=1).tolist(),
            "se": se.tolist(), "z": z.tolist()}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--arch", default="cuda", choices=["cuda", "vulkan", "metal"])
    ap.add_argument("--seeds", type=int, default=8)
    ap.add_argument("--L", type=int, default=256)
    ap.add_argument("--shakes", type=int, default=20)
    ap.add_argument("--bench-L", type=int, nargs="+", default=[4096, 16384])
    ap.add_argument("--no-bench", action="store_true", help="the correctness check only")
    ap.add_argument("--bench-shakes", type=int, default=2)
    ap.add_argument("--card-GBps", type=float, default=3350.0, help="datasheet bandwidth")
    ap.add_argument("--out", type=Path, default=Path("gpu_check.json"))
    args = ap.parse_args()
    try:
        gpu = ensemble(args.arch, args.L, args.shakes, args.seeds)
    except RuntimeError as e:
        print(f"{args.arch} not available or failed: {e}", file=sys.stderr)
        return 2
    cpu = ensemble("cpu", args.L, args.shakes, args.seeds)
    pair = paired(cpu, gpu)
    z_max = float(np.abs(pair["z"]).max())
    ok = bool(z_max < 3 and max(cpu["drift"]) == 0 and max(gpu["drift"]) == 0)
    result = {"ensemble": {"L": args.L, "shakes": args.shakes, "seeds": args.seeds,
                           "cpu": cpu["arch"], "gpu": gpu["arch"], "paired": pair,
                           "z_max": z_max, "ok": ok}}
    print(f"{gpu['arch']} against {cpu['arch']}: L = {args.L}, {args.seeds} seeds paired, "
          f"{args.shakes} shakes")
    print("   k  identical  mean d lnV   s.e.      z")
    for k in range(args.shakes + 1):
        print(f"{k:4d}  {pair['identical'][k]:5d}/{args.seeds:<4d} {pair['mean'][k]:+.2e}  "
              f"{pair['se'][k]:.1e}  {pair['z'][k]:+.2f}")
    print(f"max |z| = {z_max:.2f}, mass exact on both: "
          f"{max(cpu['drift']) == 0 and max(gpu['drift']) == 0} -> {'OK' if ok else 'FAIL'}")
    if args.no_bench:
        args.out.write_text(json.dumps(result, indent=1))
        return 0 if ok else 1
    b = subprocess.run([sys.executable, "-m", "tiheap", "bench", "--arch", args.arch, "--L",
                        *map(str, args.bench_L), "--shakes", str(args.bench_shakes),
                        "--repeats", "1", "--replicas", "50",
                        "--json", "bench_gpu.json"],
                       capture_output=True, text=True)
    print(b.stdout)
    if b.returncode == 0:
        bench = json.loads(Path("bench_gpu.json").read_text())
        for row in bench["L"]:
            row["flight_fraction_of_card_bandwidth"] = row["flight_GBps"] / args.card_GBps
            print(f"L = {row['L']}: flight {row['flight_GBps']:.0f} GB/s = "
                  f"{100 * row['flight_GBps'] / args.card_GBps:.0f}% of {args.card_GBps:.0f} GB/s")
        result["bench"] = bench
    else:
        result["bench_error"] = b.stderr[-2000:]
    args.out.write_text(json.dumps(result, indent=1))
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
