"""The gpu set's work on one arch, in a process of its own (tests/gpu_support.run_py).

    python tests/gpu_worker.py batch ARCH
        batches of 7, 8 and 16 replicas against the same runs alone; prints JSON
        {"R": [replicas whose records or final density differ from alone]}
    python tests/gpu_worker.py ensemble ARCH L SHAKES SEEDS OUT.npz
        ln V(k) (k = 0..SHAKES) of seeds 0..SEEDS-1 at gamma = 10 as one batch,
        each replica's flight steps, sweeps and hops per shake, its final quanta
        and its largest mass drift
"""

import json
import sys

import numpy as np

from tiheap import backend


def _records(recs) -> list[dict]:
    return [{k: v for k, v in r.as_dict().items() if k != "wall_s"} for r in recs]


def batch(arch: str) -> None:
    backend.init(arch)
    from tiheap.batch import Batch
    from tiheap.params import Params
    from tiheap.simulation import Simulation

    L, shakes = 16, 2
    # Seeds and gammas that fly and relax for different times (the gating of
    # finished replicas is exercised).
    params = [Params(L=L, seed=s, gamma=(4.0, 10.0, 25.0)[s % 3]) for s in range(16)]
    alone = []
    for p in params:
        with Simulation(p) as sim:
            sim.run(shakes)
            alone.append((_records(sim.records), sim.quanta()))
    out = {}
    for R in (7, 8, 16):
        with Batch(params[:R]) as b:
            b.run(shakes)
            recs = [_records(r) for r in b.records]
            nq = b.state.nq.to_numpy()
        out[R] = [r for r in range(R)
                  if recs[r] != alone[r][0] or not np.array_equal(nq[r], alone[r][1])]
    print(json.dumps(out))


def ensemble(arch: str, L: int, shakes: int, seeds: int, out: str) -> None:
    backend.init(arch)
    from tiheap.batch import Batch
    from tiheap.params import Params

    with Batch([Params(L=L, gamma=10.0, shakes=shakes, seed=s) for s in range(seeds)]) as b:
        b.run(shakes)
        lnV = np.log([[r.V for r in recs] for recs in b.records])
        drift = np.array([max(abs(r.mass_drift) for r in recs) for recs in b.records])
        counts = {c: np.array([[getattr(r, c) for r in recs] for recs in b.records])
                  for c in ("flight_steps", "sweeps", "hops")}
        np.savez(out, lnV=lnV, drift=drift, nq=b.state.nq.to_numpy(), **counts)


if __name__ == "__main__":
    what, *args = sys.argv[1:]
    if what == "batch":
        batch(*args)
    else:
        ensemble(args[0], int(args[1]), int(args[2]), int(args[3]), args[4])
