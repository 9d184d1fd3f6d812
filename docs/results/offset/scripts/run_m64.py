"""Ensemble of the instrumented float64 model m64.
usage: python run_m64.py OUT.npz RNG(default|hash) AVALANCHE(limited|adaptive) SEED0 NSEEDS [SHAKES [INIT]]
RNG: hop random numbers; INIT (default: RNG): the initial layer."""
import sys

import numpy as np
from m64 import Model64

out, mode, av, s0, nseed = sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4]), int(sys.argv[5])
K = int(sys.argv[6]) if len(sys.argv) > 6 else 20
init = sys.argv[7] if len(sys.argv) > 7 else None
cols = ("bounces", "hops", "hop_mass", "hop_r2", "flight_time", "steps", "sweeps", "settles",
        "lnV_pre")
res = {c: np.zeros((nseed, K)) for c in cols}
res["lnV"] = np.zeros((nseed, K + 1))
res["n1"] = np.zeros((nseed, 32, 32))
for idx, seed in enumerate(range(s0, s0 + nseed)):
    mm = Model64(32, 10.0, seed, rng=mode, avalanche=av, init=init)
    res["lnV"][idx, 0] = np.log(float((mm.n ** 2).sum() / mm.n.sum()) ** 3)
    for k in range(1, K + 1):
        st = mm.shake()
        if k == 1:
            res["n1"][idx] = mm.n
        res["lnV"][idx, k] = st["lnV"]
        for c in cols:
            res[c][idx, k - 1] = st[c]
np.savez(out, seeds=np.arange(s0, s0 + nseed), **res)
print("done", out)
