"""Periodic-lattice helpers shared by the kernels."""

import taichi as ti


@ti.func
def laplacian(f: ti.template(), r: ti.i32, i: ti.i32, j: ti.i32, L: ti.i32) -> ti.f32:
    """5-point Laplacian of replica r with periodic wrap. The summation order is part of the
    specification (tests/reference.py repeats it) so results match bit for bit.
    """
    ip = i + 1 if i + 1 < L else 0
    im = i - 1 if i > 0 else L - 1
    jp = j + 1 if j + 1 < L else 0
    jm = j - 1 if j > 0 else L - 1
    return (((f[r, ip, j] + f[r, im, j]) + f[r, i, jp]) + f[r, i, jm]) - 4.0 * f[r, i, j]
