"""Does Taichi's CPU thread pool run the tasks of one kernel at the same time? (issue #18)

    python scripts/pool_probe.py [THREADS] [SPINS]

Launches a kernel of n = THREADS tasks (block_dim = 1). Each task checks in on
an atomic counter, then spins (at most SPINS times) until all n have checked
in. Tasks that run at the same time meet at once (spins ~0 everywhere); tasks
run one after another make every task but the last spin its full SPINS and
see only the tasks before it. Measured on the project's 2-core machine
(taichi 1.7.4, cpu_max_num_threads = 2, 3 launches): task 0 spun all 3e8
times (10-15 s) and saw 1, task 1 then saw 2 at once, i.e. the two tasks ran
one after the other on one worker; with 4 tasks, all four in sequence.
Tasks of 512 iterations (only the first working) met at once (the second
arrived after ~2e5 spins, ~10 ms on the loaded machine): what
kernels/flight.py's TASK_SPAN does.
"""
import os
import sys
import time

os.environ.setdefault("TI_SKIP_VERSION_CHECK", "ON")

import taichi as ti  # noqa: E402

threads = int(sys.argv[1]) if len(sys.argv) > 1 else 2
spins = int(sys.argv[2]) if len(sys.argv) > 2 else 300_000_000
ti.init(arch=ti.cpu, cpu_max_num_threads=threads, offline_cache=False)
arrived = ti.field(ti.i32, ())
seen = ti.field(ti.i32, 64)
waited = ti.field(ti.i32, 64)


@ti.kernel
def meet(n: ti.i32, span: ti.template(), spins: ti.i32):
    """n tasks of `span` iterations each; the first iteration of each does the work."""
    ti.loop_config(block_dim=span)
    for x in range(n * span):
        if x % span == 0:
            w = x // span
            ti.atomic_add(arrived[None], 1)
            k = 0
            while k < spins and ti.atomic_or(arrived[None], 0) < n:
                k += 1
            seen[w] = ti.atomic_or(arrived[None], 0)
            waited[w] = k


for span in (1, 1, 512, 512):
    arrived[None] = 0
    t = time.perf_counter()
    meet(threads, span, spins)
    print(f"{threads} tasks of {span} iterations: each saw {seen.to_numpy()[:threads].tolist()} "
          f"checked in, spun {waited.to_numpy()[:threads].tolist()}, "
          f"{time.perf_counter() - t:.2f} s", flush=True)
