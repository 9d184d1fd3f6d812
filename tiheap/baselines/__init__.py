"""Baselines: the model of docs/model.md written without tiheap, to benchmark against.

They are what a careful physicist would write instead of installing tiheap,
not slow on purpose:

* `numpy_script`: vectorized NumPy, float64, np.roll stencils, RK4;
* `numba_script`: compiled Numba loops, one pipelined pass per RK4 step
  (the nested form of RK4 for the step's affine system) over parallel row
  blocks that skip resting rows, serial hops with splitmix64, a one-pass
  avalanche sweep (needs the optional dependency numba:
  ``pip install -e ".[baselines]"``).

Both expose ``run(L, gamma, shakes, seed=0, nbar=1.0, delta=0.1,
threads=None, **model_params) -> V(k)`` for k = 0..shakes, ``simulate(...)``
(V, mass, min n, steps and sweeps per shake, final layer), ``avalanche(n)``
and ``seconds_per_shake(L, gamma, first, last, seed=0, threads=None)``.

They integrate in float64 at tiheap's dt (0.04) with their own random
numbers and an adaptive avalanche step, so they agree with tiheap
statistically (ensemble means of ln V(k), see `agreement`), not bitwise.
"""

from .agreement import agreement, format_agreement, ln_volumes
from .common import Model

__all__ = ["Model", "agreement", "format_agreement", "ln_volumes"]
