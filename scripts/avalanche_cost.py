"""The avalanche's cost per site-sweep, and whether skipping quiet regions could help.

    python scripts/avalanche_cost.py [L] [SHAKES]

Runs shakes 1..SHAKES of the bench workload (defaults, gamma = 10, seed 1, one
thread, one task per replica) and prints, per shake, the avalanche's sweeps
and wall time per site-sweep; then, over the sweeps of the last shake, the
fraction of faces steeper than the angle of repose (the faces with a flux)
and the fraction of 8-, 16- and 64-site row segments that hold at least one
such face. A vector loop computes the flux formula on a segment unless no
face in it is steep, so the last fractions bound what skipping flat
segments could save.
"""
import os
import sys
import time

os.environ.setdefault("TI_SKIP_VERSION_CHECK", "ON")

import numpy as np  # noqa: E402

import tiheap  # noqa: E402

L = int(sys.argv[1]) if len(sys.argv) > 1 else 512
shakes = int(sys.argv[2]) if len(sys.argv) > 2 else 3
tiheap.init("cpu", 1)

from tiheap import simulation  # noqa: E402
from tiheap import state as st  # noqa: E402
from tiheap.kernels import observe  # noqa: E402
from tiheap.kernels.args import KernelArgs  # noqa: E402
from tiheap.params import QUANTA_PER_GRAIN, Params  # noqa: E402

p = Params(L=L, gamma=10.0, seed=1)
sc2 = float(KernelArgs.of(p).sc2)  # faces steeper than this carry flux
s = st.State(L, 1)
s.schedule = "replicas"
s.set_replicas([p.seed], [p.gamma], [p.nbar], [p.delta])
observe.init_layer(s)


def face_slopes2(q: np.ndarray) -> list[np.ndarray]:
    """|grad n|^2 at the +x and +y faces of every site (kernels/avalanche.slope2)."""
    n = q.astype(np.float32) / QUANTA_PER_GRAIN
    out = []
    for ax in (0, 1):
        along = 1 - ax
        b = np.roll(n, -1, ax)
        g = b - n
        gt = ((np.roll(n, -1, along) - np.roll(n, 1, along))
              + (np.roll(b, -1, along) - np.roll(b, 1, along))) * 0.25
        out.append(g * g + gt * gt)
    return out


orig = simulation.relax
aval_s: list[float] = []


def relax_timed(state, params, shake=None, **kw):
    t0 = time.perf_counter()
    out = orig(state, params, shake=shake)
    aval_s.append(time.perf_counter() - t0)
    return out


simulation.relax = relax_timed
for k in range(1, shakes + 1):
    simulation.advance(s, p, k)
    sweeps = int(s.sweeps.to_numpy()[0])
    print(f"shake {k}: {sweeps} sweeps, avalanche {aval_s[-1]:.4f} s = "
          f"{aval_s[-1] / max(sweeps, 1) / L**2 * 1e9:.2f} ns per site-sweep")

# The last shake again, pair by pair, for the slopes each sweep pair starts from.
snaps: list[np.ndarray] = []


def relax_recording(state, params, shake=None, **kw):
    snaps.append(state.nq.to_numpy()[0].copy())
    return orig(state, params, on_pair=lambda q: snaps.append(q[0].copy()), shake=shake)


simulation.relax = relax_recording
simulation.advance(s, p, shakes + 1)
simulation.relax = orig
last = max(i for i in range(1, len(snaps)) if (snaps[i] != snaps[i - 1]).any())
steep, seg = [], {8: [], 16: [], 64: []}
for q in snaps[:last]:
    for s2 in face_slopes2(q):
        flux = s2 > sc2
        steep.append(flux.mean())
        for w in seg:
            if L % w == 0:
                seg[w].append(flux.reshape(L, L // w, w).any(axis=2).mean())
print(f"shake {shakes + 1}, {last} sweep pairs: {np.mean(steep):.3f} of faces steeper than "
      f"repose; segments holding one: "
      + ", ".join(f"{w} sites {np.mean(v):.3f}" for w, v in seg.items() if v))
