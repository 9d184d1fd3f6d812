"""Numba baseline ensemble (ln V only; it exposes steps and sweeps too).
usage: NUMBA_NUM_THREADS=1 python run_numba.py OUT.npz AVALANCHE SEED0 NSEEDS [SHAKES]"""
import sys

import numpy as np

from tiheap.baselines import numba_script as nb

out, av, s0, nseed = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4])
K = int(sys.argv[5]) if len(sys.argv) > 5 else 20
lnV, sweeps, steps, n0 = [], [], [], []
for seed in range(s0, s0 + nseed):
    r = nb.simulate(32, 10.0, K, seed=seed, threads=1, avalanche=av)
    lnV.append(np.log(r.V)); sweeps.append(r.sweeps); steps.append(r.steps)
np.savez(out, seeds=np.arange(s0, s0 + nseed), lnV=np.array(lnV),
         sweeps=np.array(sweeps, float), flight_steps=np.array(steps, float))
print("done", out)
