"""Periodic-lattice helpers shared by the kernels."""

import taichi as ti


@ti.func
def periodic(i: ti.i32, L: ti.template()) -> ti.i32:
    """i mod L for i in [-1, L]. L is a compile-time constant (a field's
    shape): a power of two wraps with a bit mask, any other L with a select.
    Both are branch-free, which the CPU backend needs to keep stencil loops
    fast (a Python conditional expression here made the flight ~1.3x slower)."""
    r = 0
    if ti.static(L & (L - 1) == 0):
        r = i & (L - 1)
    else:
        r = ti.select(i >= L, i - L, ti.select(i < 0, i + L, i))
    return r


@ti.func
def laplacian(f: ti.template(), r: ti.i32, i: ti.i32, j: ti.i32) -> ti.f32:
    """5-point Laplacian of replica r with periodic wrap. The summation order
    is part of the specification (tests/reference.py repeats it) so results
    match bit for bit.
    """
    L = ti.static(f.shape[1])
    ip = periodic(i + 1, L)
    im = periodic(i - 1, L)
    jp = periodic(j + 1, L)
    jm = periodic(j - 1, L)
    return (((f[r, ip, j] + f[r, im, j]) + f[r, i, jp]) + f[r, i, jm]) - 4.0 * f[r, i, j]
