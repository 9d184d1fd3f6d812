"""Cost of the pure RK4 pipeline: every site flies high (no landings, no bounces).

    python scripts/pipeline_cost.py THREADS L SCHEDULE   # SCHEDULE: replicas | rows

Prints the best of 9 repeats of 128 steps: wall ns per site-step, and CPU ns per
site-step (the process CPU time: steadier than wall time on a loaded machine).
"""
import os
import sys
import time

os.environ.setdefault("TI_SKIP_VERSION_CHECK", "ON")

import numpy as np  # noqa: E402
import taichi as ti  # noqa: E402

import tiheap  # noqa: E402

threads, L, sched = int(sys.argv[1]), int(sys.argv[2]), sys.argv[3]
tiheap.init("cpu", threads)

from tiheap import state as st  # noqa: E402
from tiheap.kernels import flight, observe  # noqa: E402
from tiheap.kernels.args import KernelArgs  # noqa: E402
from tiheap.params import Params  # noqa: E402

p = Params(L=L, gamma=10.0, seed=1)
a = KernelArgs.of(p)
s = st.State(L, 1)
s.set_replicas([p.seed], [p.gamma], [p.nbar], [p.delta])
observe.init_layer(s)
s.set_options(a.hop_nearest, a.launch_hops)
kernel = getattr(flight, "steps_" + sched)
per = 4 if sched == "rows" else 32  # rows unrolls its steps: keep the compile short


def prepare() -> None:
    s.h.from_numpy(np.full((1, L, L), 1e5, np.float32))
    s.u.from_numpy(np.random.default_rng(0).normal(0, 1, (1, L, L)).astype(np.float32))
    s.flying.from_numpy(np.ones((1, L, L), np.int8))
    s.busy.from_numpy(np.ones(1, np.int32))
    s.flying_total[None] = L * L
    s.skip_rest[None] = 0


prepare()
kernel(s, per // 2, 0, *a.step)  # compile
ti.sync()
best_wall = best_cpu = float("inf")
for _ in range(9):
    prepare()
    ti.sync()
    t0, c0 = time.perf_counter(), time.process_time()
    for q in range(128 // per):
        kernel(s, per // 2, q * per, *a.step)
    ti.sync()
    best_wall = min(best_wall, time.perf_counter() - t0)
    best_cpu = min(best_cpu, time.process_time() - c0)
n = 128 * L * L
print(f"{sched}, {threads} thread(s), L = {L}: {best_wall / n * 1e9:.2f} ns per site-step "
      f"(wall), {best_cpu / n * 1e9:.2f} ns (CPU)")
