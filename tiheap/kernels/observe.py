"""Initial layer and per-row reductions for the observables.

Each row is summed serially by one thread, so the float sums are the same on
any thread count; the host adds the L row sums in NumPy.
"""

import taichi as ti

from . import rng
from .hop import INV_Q


@ti.kernel
def init_layer(s: ti.template(), seed: ti.u32, nbar: ti.f32, delta: ti.f32):
    """n uniform in [nbar(1 - delta), nbar(1 + delta)], rounded to quanta; at rest."""
    L = s.nq.shape[0]
    k = rng.key(seed, ti.u32(rng.STREAM_INIT))
    for i, j in s.nq:
        x = rng.uniform01(rng.combine(k, ti.cast(i * L + j, ti.u32)))
        n = nbar * (1.0 + delta * (2.0 * x - 1.0))
        s.nq[i, j] = ti.cast(ti.floor(n * 65536.0 + 0.5), ti.i32)
        _at_rest(s, i, j)


@ti.kernel
def init_rest(s: ti.template()):
    """Every site at rest on the plate (the state between shakes)."""
    for i, j in s.nq:
        _at_rest(s, i, j)


@ti.func
def _at_rest(s: ti.template(), i: ti.i32, j: ti.i32):
    s.h[i, j] = 0.0
    s.u[i, j] = 0.0
    s.flying[i, j] = ti.i8(0)
    s.pending[i, j] = 0
    s.nbounce[i, j] = 0


@ti.kernel
def row_sums(s: ti.template()):
    """Per row: mass in quanta (exact in f64), sum of n^2, max quanta, and
    the number of sites with a non-finite h or u or a negative density."""
    L = s.nq.shape[0]
    for i in range(L):
        m = ti.f64(0.0)
        n2 = ti.f64(0.0)
        mx = 0
        bad = 0
        for j in range(L):
            q = s.nq[i, j]
            m += ti.cast(q, ti.f64)
            nf = ti.cast(q, ti.f64) * INV_Q
            n2 += nf * nf
            mx = ti.max(mx, q)
            hv = s.h[i, j]
            uv = s.u[i, j]
            if q < 0 or not (hv == hv and uv == uv) or ti.abs(hv) > 1e30 or ti.abs(uv) > 1e30:
                bad += 1
        s.row_mass[i] = m
        s.row_n2[i] = n2
        s.row_nmax[i] = mx
        s.row_bad[i] = bad


@ti.kernel
def save_previous(s: ti.template()):
    """Keep a device-side copy of the density: the last good state for guards."""
    for i, j in s.nq:
        s.nq_prev[i, j] = s.nq[i, j]
