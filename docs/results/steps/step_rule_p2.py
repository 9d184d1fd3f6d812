"""tiheap's avalanche step rule against one that refines steep faces more, on
the float64 NumPy baseline, paired by seed against tiheap's rule at an
eighth of the step: ln V(k) at k = 1, 2, 3.

    python step_rule_p2.py SEEDS GAMMA      (here: python step_rule_p2.py 256 6)
"""

import sys
import time

import numpy as np

from tiheap.baselines import common
from tiheap.baselines import numpy_script as ns

L, K = 32, 3
S, GAMMA = int(sys.argv[1]), float(sys.argv[2])


def p1(a: float):  # tiheap's rule: 2 a / max(3 beta s^2 - 1, 2)
    return lambda s2max, m: 2 * a / max(3 * m.beta * s2max - 1, 2.0)


def p2(a: float):  # the same up to 3 beta s^2 - 1 = 4, then ~ 1 / s^4
    def dtau(s2max: float, m: common.Model) -> float:
        x = max(3 * m.beta * s2max - 1, 2.0)
        return 2 * a / x * min(1.0, 4.0 / x)
    return dtau


CONFIGS = [("p2", 0.1, p2(0.1)), ("p1", 0.1, p1(0.1)), ("p1", 0.0125, p1(0.0125))]
res = {}
for name, a, rule in CONFIGS:
    common.avalanche_dtau = rule  # numpy_script looks it up at each sweep
    t = time.time()
    runs = [ns.simulate(L, GAMMA, K, seed=s) for s in range(S)]
    res[(name, a)] = np.log([r.V for r in runs])
    sweeps = np.mean([np.mean(r.sweeps[1:]) for r in runs])
    print(f"{name} a={a}: {time.time() - t:.1f}s sweeps/shake {sweeps:.1f}", flush=True)
ref = res[("p1", 0.0125)]
for c in list(res)[:-1]:
    d = res[c] - ref
    print(c, " ".join(f"k{k}: {d[:, k].mean():+.5f}+-{d[:, k].std(ddof=1) / np.sqrt(S):.5f}"
                      for k in (1, 2, 3)), flush=True)
