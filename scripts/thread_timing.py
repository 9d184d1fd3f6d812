"""Per-shake time of the flight and the avalanche on 1 or 2 threads (issue #18).

    python scripts/thread_timing.py L K0 K1 THREADS [schedule|-] [blocks|-] [skip 0/1]

Runs shakes 1..K1 of the bench workload (defaults, gamma = 10, seed 1) and
prints one JSON line: median per-shake wall time and the mean per-phase
times over shakes K0..K1, the schedule and row blocks used, the ratio of
process CPU time to wall time (about the thread count when the cores were
ours: lower means something else ran), and a digest of the final density.
"""
import hashlib
import json
import os
import sys
import time

os.environ.setdefault("TI_SKIP_VERSION_CHECK", "ON")

import tiheap  # noqa: E402
from tiheap import simulation  # noqa: E402
from tiheap import state as _state  # noqa: E402
from tiheap.params import Params  # noqa: E402
from tiheap.simulation import Simulation  # noqa: E402

L, k0, k1, threads = (int(x) for x in sys.argv[1:5])
arg = sys.argv[5:] + ["-"] * 3
schedule = None if arg[0] == "-" else arg[0]
if arg[1] != "-":
    _state.row_blocks = lambda L, nb=int(arg[1]): nb
tiheap.init("cpu", threads)
p = Params(L=L, gamma=10.0, seed=1, shakes=k1)
sim = Simulation(p, observe_every=0)
if schedule:
    sim.state.schedule = schedule
if arg[2] != "-" and hasattr(sim.state, "skip"):
    sim.state.skip = bool(int(arg[2]))
walls, phases, cpu, steps = [], [], 0.0, 0
for k in range(1, k1 + 1):
    before = dict(sim.phase_seconds)
    c0 = time.process_time()
    t = time.perf_counter()
    rec = sim.shake()
    w = time.perf_counter() - t
    if k >= k0:
        cpu += time.process_time() - c0
        walls.append(w)
        steps += rec.flight_steps
        phases.append({ph: sim.phase_seconds[ph] - before.get(ph, 0.0)
                       for ph in sim.phase_seconds})
wall = sum(walls)
walls.sort()
tot = {ph: sum(x[ph] for x in phases) / len(phases) for ph in phases[0]}
out = {"L": L, "threads": threads, "schedule": simulation.kernel_schedule(sim.state),
       "blocks": sim.state.blocks, "median_s": round(walls[len(walls) // 2], 4),
       "min_s": round(walls[0], 4), "max_s": round(walls[-1], 4),
       "mean_phase_s": {k: round(v, 4) for k, v in tot.items()},
       "steps_per_shake": steps / len(walls), "cpu_per_wall": round(cpu / wall, 2),
       "nq_sha": hashlib.sha1(sim.quanta().tobytes()).hexdigest()[:12]}
if hasattr(sim.state, "skip_stats"):
    out["skipped"] = sim.state.skip_stats()
print(json.dumps(out))
