"""The Taichi fields of one lattice, and their conversion to NumPy.

Density is held as integer mass quanta (`QUANTA_PER_GRAIN` per grain, i32):
hops and avalanche fluxes then move whole quanta, so total mass is conserved
exactly and atomic additions give the same bits in any order (float atomics
do not). Heights and velocities are f32.
"""

from __future__ import annotations

import numpy as np
import taichi as ti

from .params import QUANTA_PER_GRAIN


class State:
    """Fields of an L x L periodic lattice. Kernels receive it as a template."""

    def __init__(self, L: int) -> None:
        self.L = L
        shape = (L, L)
        # Physical state.
        self.nq = ti.field(ti.i32, shape)  # density in quanta
        self.h = ti.field(ti.f32, shape)  # height above the plate
        self.u = ti.field(ti.f32, shape)  # vertical velocity
        self.flying = ti.field(ti.i8, shape)  # 1 in flight, 0 resting on the plate
        # Per-shake bookkeeping.
        self.nbounce = ti.field(ti.i32, shape)  # bounces of this site this shake (RNG key)
        self.pending = ti.field(ti.i32, shape)  # quanta waiting to be redistributed
        self.rmax = ti.field(ti.f32, shape)  # hop range of the pending redistribution
        # Work space: RK stage velocities and accumulators; avalanche buffer.
        self.ua = ti.field(ti.f32, shape)
        self.ub = ti.field(ti.f32, shape)
        self.acc_u = ti.field(ti.f32, shape)
        self.acc_h = ti.field(ti.f32, shape)
        self.nq2 = ti.field(ti.i32, shape)
        self.nq_prev = ti.field(ti.i32, shape)  # density after the last good shake
        # Per-row counters: each stays far below 2^31 even at L = 46340, and
        # summing rows on the host in int64 never overflows.
        self.row_bounces = ti.field(ti.i32, L)
        self.row_hops = ti.field(ti.i32, L)
        self.row_mass = ti.field(ti.f64, L)  # exact: integer sums < 2^53
        self.row_n2 = ti.field(ti.f64, L)
        self.row_nmax = ti.field(ti.i32, L)
        self.row_bad = ti.field(ti.i32, L)
        # Scalars.
        self.flying_count = ti.field(ti.i32, ())
        self.t_settle = ti.field(ti.f32, ())  # time of the last settling this shake
        self.steps_needed = ti.field(ti.i32, ())  # RK4 steps until the last settling
        self.rmax_max = ti.field(ti.f32, ())  # largest hop range this shake
        self.active = ti.field(ti.i32, ())  # faces steeper than the stop slope
        self.sweeps = ti.field(ti.i32, ())  # avalanche sweeps done this shake

    def bytes_per_site(self) -> int:
        """Bytes of Taichi memory per lattice site: the sum over the L x L fields."""
        from taichi.lang.util import to_numpy_type

        return sum(np.dtype(to_numpy_type(f.dtype)).itemsize for f in vars(self).values()
                   if isinstance(f, ti.Field) and f.shape == (self.L, self.L))

    # ---- NumPy views ------------------------------------------------------
    def n_numpy(self) -> np.ndarray:
        """Density in grains (float64: exact for every quantum)."""
        return self.nq.to_numpy().astype(np.float64) / QUANTA_PER_GRAIN

    def arrays(self) -> dict[str, np.ndarray]:
        """The physical state as NumPy arrays (n in grains, h, u)."""
        return {"n": self.n_numpy(), "h": self.h.to_numpy(), "u": self.u.to_numpy()}

    def set_nq(self, nq: np.ndarray) -> None:
        nq = np.asarray(nq)
        if nq.shape != (self.L, self.L):
            raise ValueError(f"density array has shape {nq.shape}, expected {(self.L, self.L)}")
        self.nq.from_numpy(nq.astype(np.int32))


# Taichi compiles a kernel once per distinct set of fields it is given, so a
# fresh State per run would recompile everything (seconds). Runs in one
# process (tests, sweep workers) therefore reuse released States of the same L.
_pool: dict[int, list[State]] = {}


def acquire(L: int) -> State:
    """A State for an L x L lattice: a released one if there is one, else new."""
    free = _pool.get(L)
    return free.pop() if free else State(L)


def release(state: State) -> None:
    """Give a State back for reuse; its contents are overwritten by the next user."""
    _pool.setdefault(state.L, []).append(state)
