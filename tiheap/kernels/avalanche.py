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

A sweep first looks for a face steeper than tan(theta_c)(1 + cutoff) in its
input; if there is none it copies its input unchanged and the replica is
relaxed: later sweeps skip it. Sweeps after convergence are exact no-ops, so
checking convergence every few sweeps does not change the result, and a
replica relaxes the same way whichever other replicas share the launch.
"""

import taichi as ti

from .hop import INV_Q
from .lattice import periodic


@ti.func
def _nf(f: ti.template(), r: ti.i32, i: ti.i32, j: ti.i32) -> ti.f32:
    return ti.cast(f[r, i, j], ti.f32) * INV_Q


@ti.func
def _shift(i: ti.i32, d: ti.template(), L: ti.template()) -> ti.i32:
    """i + d on the torus; no wrap at all when d is 0 (known at compile time)."""
    out = i
    if ti.static(d != 0):
        out = periodic(i + d, L)
    return out


@ti.func
def slope2(f: ti.template(), r: ti.i32, i: ti.i32, j: ti.i32, axis: ti.template()) -> ti.f32:
    """|grad n|^2 at the face between site a = (i, j) and its neighbour b one
    step along `axis` (0: i, 1: j) of replica r: the difference across the
    face, and the mean of the central differences along the face at a and b."""
    L = ti.static(f.shape[1])
    di, dj = ti.static(1 - axis, axis)  # across the face
    ti_, tj = ti.static(axis, 1 - axis)  # along it
    bi = _shift(i, di, L)
    bj = _shift(j, dj, L)
    g = _nf(f, r, bi, bj) - _nf(f, r, i, j)
    gt = ((_nf(f, r, _shift(i, ti_, L), _shift(j, tj, L))
           - _nf(f, r, _shift(i, -ti_, L), _shift(j, -tj, L)))
          + (_nf(f, r, _shift(bi, ti_, L), _shift(bj, tj, L))
             - _nf(f, r, _shift(bi, -ti_, L), _shift(bj, -tj, L)))) * 0.25
    return g * g + gt * gt


@ti.func
def face(f: ti.template(), r: ti.i32, i: ti.i32, j: ti.i32, axis: ti.template(), sc: ti.f32,
         sc2: ti.f32, beta: ti.f32, edt: ti.f32) -> ti.i32:
    """Quanta moved across the face between (i, j) and its neighbour along
    `axis`, from the neighbour to (i, j) (negative: the other way)."""
    L = ti.static(f.shape[1])
    dq = f[r, _shift(i, 1 - axis, L), _shift(j, axis, L)] - f[r, i, j]
    return _face_quanta(dq, slope2(f, r, i, j, axis), sc, sc2, beta, edt)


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
def _steep(f: ti.template(), r: ti.i32, i: ti.i32, j: ti.i32, stop2: ti.f32) -> ti.i32:
    """Number of faces of site (i, j) (its +x and +y faces) steeper than the stop slope."""
    c = 0
    for axis in ti.static(range(2)):
        if slope2(f, r, i, j, axis) > stop2:
            c += 1
    return c


@ti.func
def _sweep(s: ti.template(), src: ti.template(), dst: ti.template(), sc: ti.f32,
           sc2: ti.f32, stop2: ti.f32, beta: ti.f32, edt: ti.f32):
    """One sweep src -> dst of every replica not yet relaxed.

    A replica whose input has no steep face copies it and is marked relaxed;
    later sweeps skip it (its src and dst buffers are then equal)."""
    L = ti.static(src.shape[1])
    # `active` is 0 here for every unrelaxed replica (reset, or the end of
    # the previous sweep).
    for r, i, j in src:
        # Once a steep face is known the rest of the replica need not look.
        if s.relaxed[r] == 0 and s.active[r] == 0:
            if _steep(src, r, i, j, stop2) > 0:
                s.active[r] = 1
    for r, i, j in src:
        if s.relaxed[r] == 0:
            if s.active[r] != 0:
                im = periodic(i - 1, L)
                jm = periodic(j - 1, L)
                gain = (face(src, r, i, j, 0, sc, sc2, beta, edt)
                        - face(src, r, im, j, 0, sc, sc2, beta, edt)
                        + face(src, r, i, j, 1, sc, sc2, beta, edt)
                        - face(src, r, i, jm, 1, sc, sc2, beta, edt))
                dst[r, i, j] = src[r, i, j] + gain
            else:
                dst[r, i, j] = src[r, i, j]
    _tally(s)


@ti.func
def _tally(s: ti.template()):
    """Count the sweep, mark replicas that just relaxed, and reset `active`.

    One task: every top-level statement or loop of a kernel is a separate
    pass with a fixed cost, and there are only R replicas to visit."""
    for _ in range(1):
        s.unrelaxed[None] = 0
        for r in range(s.seed.shape[0]):
            if s.relaxed[r] == 0:
                if s.active[r] != 0:
                    s.sweeps[r] += 1
                    s.unrelaxed[None] += 1
                else:
                    s.relaxed[r] = 1
            s.active[r] = 0


@ti.kernel
def reset(s: ti.template()):
    for r in s.seed:
        s.sweeps[r] = 0
        s.active[r] = 0
        s.relaxed[r] = 0
    s.unrelaxed[None] = s.seed.shape[0]


@ti.kernel
def sweep_pair(s: ti.template(), sc: ti.f32, stop2: ti.f32, beta: ti.f32, edt: ti.f32):
    """Two Jacobi sweeps, nq -> nq2 -> nq; `unrelaxed` then counts the replicas
    that still had a steep face in the input of the second sweep."""
    sc2 = sc * sc
    _sweep(s, s.nq, s.nq2, sc, sc2, stop2, beta, edt)
    _sweep(s, s.nq2, s.nq, sc, sc2, stop2, beta, edt)


@ti.kernel
def count_steep(s: ti.template(), stop2: ti.f32) -> ti.i32:
    """Faces of the current density (all replicas) steeper than the stop slope."""
    total = 0
    for r, i, j in s.nq:
        total += _steep(s.nq, r, i, j, stop2)
    return total
