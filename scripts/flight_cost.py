"""Flight and avalanche time per shake of real shakes, and the flight's cost per site-step.

    python scripts/flight_cost.py THREADS L K0 K1 [SCHEDULE]

Runs shakes 1..K1 of the bench workload (defaults, gamma = 10, seed 1) and prints,
over shakes K0..K1, the flight's wall time per shake and per site-step (RK4 steps
as the kernels count them), the avalanche's, and the process CPU time per shake.
"""
import os
import sys
import time

os.environ.setdefault("TI_SKIP_VERSION_CHECK", "ON")

import tiheap  # noqa: E402

threads, L, k0, k1 = (int(x) for x in sys.argv[1:5])
tiheap.init("cpu", threads)

from tiheap import simulation  # noqa: E402
from tiheap import state as st  # noqa: E402
from tiheap.kernels import observe  # noqa: E402
from tiheap.params import Params  # noqa: E402

p = Params(L=L, gamma=10.0, seed=1)
s = st.State(L, 1)
s.schedule = sys.argv[5] if len(sys.argv) > 5 else None
s.set_replicas([p.seed], [p.gamma], [p.nbar], [p.delta])
observe.init_layer(s)
flight = avalanche = cpu = 0.0
steps = 0
for k in range(1, k1 + 1):
    laps: dict[str, float] = {}

    def lap(phase, since, laps=laps):
        now = time.perf_counter()
        laps[phase] = now - since
        return now
    c0 = time.process_time()
    n = simulation.advance(s, p, k, lap)
    if k >= k0:
        cpu += time.process_time() - c0
        flight += laps["flight"]
        avalanche += laps["avalanche"]
        steps += int(n[0])
m = k1 - k0 + 1
print(f"L = {L}, {threads} thread(s), {simulation.kernel_schedule(s)}: flight {flight / m:.4f} s "
      f"per shake ({flight / steps / L**2 * 1e9:.2f} ns per site-step, {steps / m:.0f} steps), "
      f"avalanche {avalanche / m:.4f} s, CPU {cpu / m:.4f} s per shake")
