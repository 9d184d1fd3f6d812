"""Initial layer and per-row reductions for the observables.

Each row is summed serially by one thread, so the float sums are the same on
any thread count; the host adds each replica's L row sums in NumPy.
"""

import taichi as ti

from . import rng
from .hop import INV_Q


@ti.kernel
def init_layer(s: ti.template()):
    """n uniform in [nbar(1 - delta), nbar(1 + delta)] to the quantum, with each
    replica's own seed, nbar and delta (`state.initial_quanta`); at rest.

    Integer arithmetic only: the float formula floor(nbar (1 + delta (2x - 1))
    Q + 0.5) it replaces gave other quanta on Vulkan at about 1 site in 600
    (those where n Q is a half-integer: the device may fuse and reassociate
    the multiply-adds, which SPIR-V allows and Taichi does not forbid)."""
    L = s.nq.shape[1]
    for r, i, j in s.nq:
        k = rng.key(s.seed[r], ti.u32(rng.STREAM_INIT))
        x24 = rng.combine(k, ti.cast(i * L + j, ti.u32)) >> 8
        part = (ti.cast(x24, ti.i64) * ti.cast(s.init_span[r], ti.i64)) >> 24
        s.nq[r, i, j] = s.init_lo[r] + ti.cast(part, ti.i32)
        _at_rest(s, r, i, j)


@ti.kernel
def init_rest(s: ti.template()):
    """Every site at rest on the plate (the state between shakes)."""
    for r, i, j in s.nq:
        _at_rest(s, r, i, j)


@ti.func
def _at_rest(s: ti.template(), r: ti.i32, i: ti.i32, j: ti.i32):
    s.h[r, i, j] = 0.0
    s.u[r, i, j] = 0.0
    s.flying[r, i, j] = ti.i8(0)
    s.inc0[r, i, j] = 0
    s.inc1[r, i, j] = 0
    s.nbounce[r, i, j] = 0


@ti.kernel
def row_sums(s: ti.template()):
    """Per row: mass in quanta (exact in f64), sum of n^2, max quanta, and
    the number of sites with a non-finite h or u or a negative density."""
    L = s.nq.shape[1]
    for r, i in s.row_mass:
        m = ti.f64(0.0)
        n2 = ti.f64(0.0)
        mx = 0
        bad = 0
        for j in range(L):
            q = s.nq[r, i, j]
            m += ti.cast(q, ti.f64)
            nf = ti.cast(q, ti.f64) * INV_Q
            n2 += nf * nf
            mx = ti.max(mx, q)
            hv = s.h[r, i, j]
            uv = s.u[r, i, j]
            if q < 0 or not (hv == hv and uv == uv) or ti.abs(hv) > 1e30 or ti.abs(uv) > 1e30:
                bad += 1
        s.row_mass[r, i] = m
        s.row_n2[r, i] = n2
        s.row_nmax[r, i] = mx
        s.row_bad[r, i] = bad


@ti.kernel
def save_previous(s: ti.template()):
    """Keep a device-side copy of the density: the last good state for guards."""
    for r, i, j in s.nq:
        s.nq_prev[r, i, j] = s.nq[r, i, j]
