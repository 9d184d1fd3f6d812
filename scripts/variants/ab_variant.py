"""Lockstep A/B of flight kernel variants: what the parts of a bounce cost (issue #18).

    git worktree add /tmp/wt HEAD && cd /tmp/wt && git apply scripts/variants/bounce_parts.patch
    PYTHONPATH=/tmp/wt python scripts/variants/ab_variant.py 1 512 2 25 base A B D E base

The patch gives `State` a `variant` attribute that the flight kernels read at
compile time (each State compiles its own kernels), with variants that do a
part of the bounce twice, so that its cost shows with the same dynamics and
the same bits: A scatters every bounce's packets a second time (into
nq_prev, unread during a flight), B finds every landing root twice, D counts
each row's landers once more over the whole row; C counts bounces and hops
per row without atomics; E scans every row to its end for landers, as the
flight did before 6b79721 (which stops at the last one). Every
configuration gets its own State of the bench workload (defaults, gamma = 10,
seed 1, one task per replica) and each shake runs in every configuration in
turn, so slow drifts of the machine's speed hit all alike. Prints, per
variant, the mean flight time per shake over shakes K0..K1, the median and
quartiles of its ratio to the first configuration shake by shake, and
whether the final densities agree bit for bit.
"""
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
for name in sys.argv[5:]:
    s = st.State(L, 1)
    s.schedule = "replicas"
    s.variant = "" if name == "base" else name
    s.set_replicas([p.seed], [p.gamma], [p.nbar], [p.delta])
    observe.init_layer(s)
    configs.append({"name": name, "s": s, "flights": []})
for k in range(1, k1 + 1):
    for c in configs:
        laps: dict[str, float] = {}

        def lap(phase, since, laps=laps):
            now = time.perf_counter()
            laps[phase] = now - since
            return now
        simulation.advance(c["s"], p, k, lap)
        if k >= k0:
            c["flights"].append(laps["flight"])
first = np.array(configs[0]["flights"])
for c in configs:
    f = np.array(c["flights"])
    ratio = f / first
    same = bool((c["s"].nq.to_numpy() == configs[0]["s"].nq.to_numpy()).all())
    q1, q3 = np.percentile(ratio, [25, 75])
    print(f"{c['name']:5s} flight {f.mean():.4f} s per shake; ratio to {configs[0]['name']}: "
          f"median {np.median(ratio):.3f} (quartiles {q1:.3f}-{q3:.3f}); same bits {same}")
