"""Run one Simulation in its own process (Taichi is initialised once per
process, so a different thread count needs a new one).

Usage: python tests/sim_worker.py CONFIG.json, where the JSON holds
{"params": {...}, "shakes": K, "threads": T, "out": "result.npz"}. Writes the
final quanta, the records (without wall-clock times) and the thread count.
"""

from __future__ import annotations

import json
import sys

import numpy as np


def main(path: str) -> None:
    cfg = json.loads(open(path).read())
    import tiheap.backend

    arch = tiheap.backend.init("cpu", int(cfg["threads"]))
    from tiheap.params import Params
    from tiheap.simulation import Simulation

    sim = Simulation(Params.from_dict(cfg["params"]))
    for _ in range(int(cfg["shakes"])):
        sim.shake()
    records = []
    for r in sim.records:
        d = r.as_dict()
        d.pop("wall_s")
        records.append(d)
    np.savez(cfg["out"], nq=sim.quanta(), records=np.array(json.dumps(records)),
             threads=np.array(arch.threads))


if __name__ == "__main__":
    main(sys.argv[1])
