"""Avalanche relaxation: flux-form Jacobi sweeps of dn/dt = -div J.

J = -eta (beta |grad n|^2 - 1) grad n where |grad n| > tan(theta_c), else 0.
Fluxes live on cell faces; |grad n| at an x-face combines the difference
across it with the average of the two neighbouring y-differences (and vice
versa). A face moves, per sweep of pseudo-time dtau,

    q = floor(c |dq|) quanta downhill,
    c = min(eta dtau (beta s^2 - 1), (1 - tan(theta_c)/s) / 4),

where dq is the difference in quanta across the face and s the face slope.
The cap c <= 1/4 makes every new density a convex combination of the old
ones (a discrete maximum principle): n never goes negative and no cell gives
away more than it holds. The cap also never moves a face by more than half
of its excess over the angle of repose. Both cells sharing a face evaluate
the same expression on the same operands, so what one loses the other gains,
exactly.

A sweep first counts the faces steeper than tan(theta_c)(1 + cutoff) in its
input; if there are none it copies its input unchanged, so sweeps after
convergence are exact no-ops and checking convergence every few sweeps does
not change the result.
"""

import taichi as ti

from .hop import INV_Q


@ti.func
def _nf(f: ti.template(), i: ti.i32, j: ti.i32) -> ti.f32:
    return ti.cast(f[i, j], ti.f32) * INV_Q


@ti.func
def slope2_x(f: ti.template(), i: ti.i32, j: ti.i32, L: ti.i32) -> ti.f32:
    """|grad n|^2 at the face between (i, j) and (i+1, j)."""
    i1 = (i + 1) % L
    jp = (j + 1) % L
    jm = (j + L - 1) % L
    g = _nf(f, i1, j) - _nf(f, i, j)
    gt = ((_nf(f, i, jp) - _nf(f, i, jm)) + (_nf(f, i1, jp) - _nf(f, i1, jm))) * 0.25
    return g * g + gt * gt


@ti.func
def slope2_y(f: ti.template(), i: ti.i32, j: ti.i32, L: ti.i32) -> ti.f32:
    """|grad n|^2 at the face between (i, j) and (i, j+1)."""
    j1 = (j + 1) % L
    ip = (i + 1) % L
    im = (i + L - 1) % L
    g = _nf(f, i, j1) - _nf(f, i, j)
    gt = ((_nf(f, ip, j) - _nf(f, im, j)) + (_nf(f, ip, j1) - _nf(f, im, j1))) * 0.25
    return g * g + gt * gt


@ti.func
def face_x(f: ti.template(), i: ti.i32, j: ti.i32, L: ti.i32, sc: ti.f32, sc2: ti.f32,
           beta: ti.f32, edt: ti.f32) -> ti.i32:
    """Quanta moved from (i+1, j) to (i, j) across their face (negative: the other way)."""
    i1 = (i + 1) % L
    return _face_quanta(f[i1, j] - f[i, j], slope2_x(f, i, j, L), sc, sc2, beta, edt)


@ti.func
def face_y(f: ti.template(), i: ti.i32, j: ti.i32, L: ti.i32, sc: ti.f32, sc2: ti.f32,
           beta: ti.f32, edt: ti.f32) -> ti.i32:
    """Quanta moved from (i, j+1) to (i, j) across their face (negative: the other way)."""
    j1 = (j + 1) % L
    return _face_quanta(f[i, j1] - f[i, j], slope2_y(f, i, j, L), sc, sc2, beta, edt)


@ti.func
def _face_quanta(dq: ti.i32, s2: ti.f32, sc: ti.f32, sc2: ti.f32, beta: ti.f32,
                 edt: ti.f32) -> ti.i32:
    q = 0
    if s2 > sc2:
        c = ti.min(edt * (beta * s2 - 1.0), 0.25 * (1.0 - sc / ti.sqrt(s2)))
        q = ti.cast(c * ti.cast(ti.abs(dq), ti.f32), ti.i32)
        if dq < 0:
            q = -q
    return q


@ti.func
def _count_steep(s: ti.template(), f: ti.template(), stop2: ti.f32):
    L = f.shape[0]
    for i, j in f:
        c = 0
        if slope2_x(f, i, j, L) > stop2:
            c += 1
        if slope2_y(f, i, j, L) > stop2:
            c += 1
        if c > 0:
            s.active[None] += c


@ti.func
def _sweep(s: ti.template(), src: ti.template(), dst: ti.template(), sc: ti.f32,
           sc2: ti.f32, stop2: ti.f32, beta: ti.f32, edt: ti.f32):
    L = src.shape[0]
    s.active[None] = 0
    _count_steep(s, src, stop2)
    if s.active[None] > 0:
        s.sweeps[None] += 1
    for i, j in src:
        if s.active[None] > 0:
            im = (i + L - 1) % L
            jm = (j + L - 1) % L
            gain = (face_x(src, i, j, L, sc, sc2, beta, edt)
                    - face_x(src, im, j, L, sc, sc2, beta, edt)
                    + face_y(src, i, j, L, sc, sc2, beta, edt)
                    - face_y(src, i, jm, L, sc, sc2, beta, edt))
            dst[i, j] = src[i, j] + gain
        else:
            dst[i, j] = src[i, j]


@ti.kernel
def reset(s: ti.template()):
    s.sweeps[None] = 0
    s.active[None] = 0


@ti.kernel
def sweep_pair(s: ti.template(), sc: ti.f32, stop2: ti.f32, beta: ti.f32, edt: ti.f32):
    """Two Jacobi sweeps, nq -> nq2 -> nq; `active` then counts steep faces
    left in the input of the second sweep."""
    sc2 = sc * sc
    _sweep(s, s.nq, s.nq2, sc, sc2, stop2, beta, edt)
    _sweep(s, s.nq2, s.nq, sc, sc2, stop2, beta, edt)


@ti.kernel
def count_steep(s: ti.template(), stop2: ti.f32) -> ti.i32:
    """Faces of the current density steeper than the stop slope."""
    s.active[None] = 0
    _count_steep(s, s.nq, stop2)
    return s.active[None]
