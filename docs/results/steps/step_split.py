"""Which avalanche steps carry the bias: the float64 NumPy baseline with
eta dtau = min(late, cfl / (4 (3 beta s^2 - 1))) for several (late, cfl),
paired by seed against the finest, ln V(k) at k = 1, 2, 3.

    python step_split.py SEEDS GAMMA      (here: python step_split.py 256 6)
"""

import sys
import time

import numpy as np

from tiheap.baselines import common
from tiheap.baselines import numpy_script as ns

L, K = 32, 3
S, GAMMA = int(sys.argv[1]), float(sys.argv[2])
CONFIGS = [(0.1, 0.8), (0.1, 0.4), (0.05, 0.8), (0.05, 0.4), (0.1, 0.2), (0.0125, 0.1)]


def rule(late: float, cfl: float):
    def dtau(s2max: float, m: common.Model) -> float:
        return min(late, cfl / (4.0 * (3.0 * m.beta * s2max - 1.0)))
    return dtau


res = {}
for late, cfl in CONFIGS:
    common.avalanche_dtau = rule(late, cfl)  # numpy_script looks it up at each sweep
    t = time.time()
    runs = [ns.simulate(L, GAMMA, K, seed=s) for s in range(S)]
    res[(late, cfl)] = np.log([r.V for r in runs])
    sweeps = np.mean([np.mean(r.sweeps[1:]) for r in runs])
    print(f"late={late} cfl={cfl}: {time.time() - t:.1f}s sweeps/shake {sweeps:.1f}", flush=True)
ref = res[CONFIGS[-1]]
for c in CONFIGS[:-1]:
    d = res[c] - ref
    print(c, " ".join(f"k{k}: {d[:, k].mean():+.5f}+-{d[:, k].std(ddof=1) / np.sqrt(S):.5f}"
                      for k in (1, 2, 3)), flush=True)
print("se_ens", " ".join(f"k{k}: {ref[:, k].std(ddof=1) / np.sqrt(S):.5f}" for k in (1, 2, 3)))
