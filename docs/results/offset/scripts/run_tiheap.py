"""tiheap ensemble at L=32, gamma=10 with per-shake phase statistics.

Records per seed and shake: ln V after the shake, ln V before the avalanche
(after the flight, captured by wrapping tiheap.simulation.relax in this
process only), flight time, bounces, hops, sweeps, RK4 steps.

usage: python run_tiheap.py OUT.npz SEED0 NSEEDS [SHAKES]
"""
import sys

import numpy as np

import tiheap.simulation as sim_mod
from tiheap import backend
from tiheap.params import QUANTA_PER_GRAIN, Params
from tiheap.simulation import Simulation

out, s0, ns = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
K = int(sys.argv[4]) if len(sys.argv) > 4 else 20
backend.init("cpu", 1)

_pre = []
_orig_relax = sim_mod.relax


def relax(state, params, *a, **kw):
    nq = state.nq.to_numpy()[0].astype(np.float64) / QUANTA_PER_GRAIN
    _pre.append(np.log((nq * nq).sum() / nq.sum()) * 3.0)
    return _orig_relax(state, params, *a, **kw)


sim_mod.relax = relax
cols = ("flight_time", "bounces", "hops", "sweeps", "flight_steps")
res = {c: np.zeros((ns, K)) for c in cols}
res["lnV"] = np.zeros((ns, K + 1))
res["lnV_pre"] = np.zeros((ns, K))
res["n0"] = np.zeros((ns, 32, 32))
res["n1"] = np.zeros((ns, 32, 32))
res["n1_pre"] = np.zeros((ns, 32, 32))
for idx, seed in enumerate(range(s0, s0 + ns)):
    _pre.clear()
    with Simulation(Params(L=32, gamma=10.0, seed=seed, shakes=K)) as sim:
        res["n0"][idx] = sim.density()
        recs = [sim.record]
        for k in range(1, K + 1):
            recs.append(sim.shake())
            if k == 1:
                res["n1"][idx] = sim.density()
    res["lnV"][idx] = [np.log(r.V) for r in recs]
    res["lnV_pre"][idx] = _pre
    for c in cols:
        res[c][idx] = [getattr(r, c) for r in recs[1:]]
np.savez(out, seeds=np.arange(s0, s0 + ns), **res)
print("done", out)
