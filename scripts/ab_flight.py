"""A/B timing of flight schedules in one process, shake by shake in lockstep (issue #18).

    python scripts/ab_flight.py THREADS L K0 K1 SCHED:BLOCKS:SKIP[:VARIANT] [...]

Each configuration (schedule "rows" or "replicas", row blocks, skipping 0/1,
and a kernel variant of the bounce-parts patch, `git show
398e5ff:scripts/variants/bounce_parts.patch`, which must be applied in a
worktree for one to be named; docs/performance.md) gets its own State of the bench workload
(defaults, gamma = 10, seed 1); every shake 1..K1 is run in every
configuration in turn, so load from elsewhere hits all of them alike. Prints,
per configuration, the mean wall time of a shake and of its flight over
shakes K0..K1, the median and quartiles of its flight time over the first
configuration's, shake by shake, the process CPU time per wall time, the
fraction of row-block steps skipped, and whether the final densities agree
bit for bit.
"""
import json
import os
import sys
import time

os.environ.setdefault("TI_SKIP_VERSION_CHECK", "ON")

import numpy as np  # noqa: E402

import tiheap  # noqa: E402

threads, L, k0, k1 = (int(x) for x in sys.argv[1:5])
tiheap.init("cpu", threads)

from tiheap import simulation  # noqa: E402
from tiheap import state as st  # noqa: E402
from tiheap.kernels import observe  # noqa: E402
from tiheap.params import Params  # noqa: E402

p = Params(L=L, gamma=10.0, seed=1)
configs = []
for spec in sys.argv[5:]:
    sched, nb, skip, *variant = spec.split(":")
    s = st.State(L, 1, blocks=int(nb))
    s.schedule = sched
    s.skip = bool(int(skip))
    if variant and variant[0]:
        if not hasattr(s, "variant"):
            sys.exit(f"{spec}: kernel variants need the measurement patch applied in a "
                     f"worktree: git show 398e5ff:scripts/variants/bounce_parts.patch "
                     f"(docs/performance.md)")
        s.variant = variant[0]  # read by the patched kernels at compile time
    s.set_replicas([p.seed], [p.gamma], [p.nbar], [p.delta])
    observe.init_layer(s)
    configs.append({"spec": spec, "s": s, "wall": 0.0, "flight": 0.0, "cpu": 0.0,
                    "flights": []})
for k in range(1, k1 + 1):
    for c in configs:
        if k == k0:
            c["s"].reset_skip_stats()
        laps = {}

        def lap(phase, since, laps=laps):
            now = time.perf_counter()
            laps[phase] = now - since
            return now
        c0 = time.process_time()
        t0 = time.perf_counter()
        simulation.advance(c["s"], p, k, lap)
        if k >= k0:
            c["wall"] += time.perf_counter() - t0
            c["flight"] += laps["flight"]
            c["flights"].append(laps["flight"])
            c["cpu"] += time.process_time() - c0
n = k1 - k0 + 1
ref = configs[0]["s"].nq.to_numpy()
first = np.array(configs[0]["flights"])
for c in configs:
    ratio = np.array(c["flights"]) / first  # shake by shake: slow drifts cancel
    print(json.dumps({"threads": threads, "L": L, "config": c["spec"],
                      "shake_s": round(c["wall"] / n, 4), "flight_s": round(c["flight"] / n, 4),
                      "flight_min_s": round(min(c["flights"]), 4),
                      "flight_ratio": [round(float(x), 3)
                                       for x in np.percentile(ratio, [25, 50, 75])],
                      "cpu_per_wall": round(c["cpu"] / c["wall"], 2),
                      "skipped": round(c["s"].skip_stats()["fraction"], 3),
                      "same_bits": bool(np.array_equal(c["s"].nq.to_numpy(), ref))}))
