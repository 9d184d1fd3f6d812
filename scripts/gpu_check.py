"""The GPU check, prepared to run in one go on a machine with an NVIDIA GPU.

    python scripts/gpu_check.py [--seeds 8] [--L 256] [--shakes 20] [--bench-L 4096 16384]
                                [--out gpu_check.json]

1. Correctness: the same ensemble (defaults, gamma = 10, `seeds` seeds, L, K
   shakes) on the CPU and on CUDA, each in its own process. CPU and CUDA are
   not bit-identical (fused multiply-adds on the GPU), so the check is
   statistical: for every k the difference of the ensemble means of ln V,
   divided by its standard error, must stay within 4 (a z-score), and mass
   must be exact on both.
2. Timing: `tiheap bench` on CUDA at the given L (first shakes, compilation
   excluded), with the effective GB/s of the flight kernels against the
   card's datasheet bandwidth (H100 SXM 3.35 TB/s), and 50 batched replicas
   at L = 128 against the same runs one after another.

Prints a summary and writes everything to --out. Exit code 1 if the
correctness check fails, 2 if CUDA is not available.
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
    for recs in b.run():
        out["V"].append([r.V for r in recs])
        out["drift"].append(max(abs(r.mass_drift) for r in recs))
print(json.dumps(out))
"""


def ensemble(arch: str, L: int, K: int, seeds: int) -> dict:
    r = subprocess.run([sys.executable, "-c", ENSEMBLE, arch, str(L), str(K), str(seeds)],
                       capture_output=True, text=True)
    if r.returncode != 0:
        raise RuntimeError(f"{arch} ensemble failed:\n{r.stderr[-2000:]}")
    return json.loads(r.stdout.strip().splitlines()[-1])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, default=8)
    ap.add_argument("--L", type=int, default=256)
    ap.add_argument("--shakes", type=int, default=20)
    ap.add_argument("--bench-L", type=int, nargs="+", default=[4096, 16384])
    ap.add_argument("--bench-shakes", type=int, default=2)
    ap.add_argument("--card-GBps", type=float, default=3350.0, help="datasheet bandwidth")
    ap.add_argument("--out", type=Path, default=Path("gpu_check.json"))
    args = ap.parse_args()
    try:
        gpu = ensemble("cuda", args.L, args.shakes, args.seeds)
    except RuntimeError as e:
        print(f"CUDA not available or failed: {e}", file=sys.stderr)
        return 2
    cpu = ensemble("cpu", args.L, args.shakes, args.seeds)
    lc, lg = np.log(np.array(cpu["V"])), np.log(np.array(gpu["V"]))
    se = np.sqrt(lc.var(axis=0, ddof=1) / len(lc) + lg.var(axis=0, ddof=1) / len(lg))
    z = np.where(se > 0, (lg.mean(axis=0) - lc.mean(axis=0)) / np.where(se > 0, se, 1), 0.0)
    ok = bool(np.all(np.abs(z) < 4) and max(cpu["drift"]) == 0 and max(gpu["drift"]) == 0)
    result = {"ensemble": {"L": args.L, "shakes": args.shakes, "seeds": args.seeds,
                           "cpu": cpu["arch"], "gpu": gpu["arch"],
                           "mean_lnV_cpu": lc.mean(axis=0).tolist(),
                           "mean_lnV_gpu": lg.mean(axis=0).tolist(),
                           "z_max": float(np.abs(z).max()), "ok": ok,
                           "first_shake_identical": bool(np.array_equal(lc[:, 1], lg[:, 1]))}}
    print(f"ensemble L = {args.L}, {args.seeds} seeds, {args.shakes} shakes: "
          f"max |z| of mean ln V = {np.abs(z).max():.2f} -> {'OK' if ok else 'FAIL'}")
    b = subprocess.run([sys.executable, "-m", "tiheap", "bench", "--arch", "cuda", "--L",
                        *map(str, args.bench_L), "--shakes", str(args.bench_shakes),
                        "--repeats", "1", "--reference-L", "0", "--replicas", "50",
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
