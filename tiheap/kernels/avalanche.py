"""Avalanche relaxation: flux-form Jacobi sweeps of dn/dt = -div J.

J = -eta (beta |grad n|^2 - 1) grad n where |grad n| > tan(theta_c), else 0.
Fluxes live on cell faces; |grad n| at an x-face combines the difference
across it with the average of the two neighbouring y-differences (and vice
versa). Sweep number m of a replica is an explicit Euler step of pseudo-time
dtau_m, and each face moves

    q = min(round(c |dq|), |dq| >> 2) quanta downhill,  c = min(eta dtau_m (beta s^2 - 1), 1/4),

where dq is the difference in quanta across the face and s the face slope
(round: to nearest, half up). The step follows the steepest face:

    eta dtau_m = 2 eta avalanche_dt / max(3 beta M - 1, 2),

with M the largest squared face slope of the input of sweep m - 1 (of sweep
0 itself for m = 0: the lagged maximum lets a sweep look at its input and
step in one pass). 3 beta s^2 - 1 is the flux's diffusivity along the slope,
so at eta avalanche_dt = 1/8 this is the explicit 5-point stability bound
1 / (4 D) and at the default 0.05 it is 0.4 of it; near repose it is about
eta avalanche_dt itself. Halving avalanche_dt halves every step, so the
scheme converges to the continuum flow as it goes to 0 (docs/model.md
measures how fast). The clamp |dq| >> 2 (a quarter of the difference, which
the stable step never reaches unless the slopes grew since the last sweep)
makes every new density a convex combination of the old ones: n never goes
negative and no cell gives away more than it holds. Rounding to nearest
(not truncation) keeps the per-face error unbiased, so refining the step
does not pile up a systematic shortfall. Both cells sharing a face evaluate
the same expression on the same operands, so what one loses the other
gains, exactly.

A sweep first looks for a face steeper than tan(theta_c)(1 + cutoff) in its
input; if there is none it copies its input unchanged and the replica is
relaxed: later sweeps skip it. Sweeps after convergence are exact no-ops, so
checking convergence every few sweeps does not change the result, and a
replica relaxes the same way whichever other replicas share the launch.
Every schedule sees every face of a sweep's input, so the maxima, the steps
and the bits are the same in all three.
"""

import taichi as ti

from .flight import TASK_SPAN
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
def face(f: ti.template(), r: ti.i32, i: ti.i32, j: ti.i32, axis: ti.template(), sc2: ti.f32,
         beta: ti.f32, edt: ti.f32) -> ti.i32:
    """Quanta moved across the face between (i, j) and its neighbour along
    `axis`, from the neighbour to (i, j) (negative: the other way)."""
    L = ti.static(f.shape[1])
    dq = f[r, _shift(i, 1 - axis, L), _shift(j, axis, L)] - f[r, i, j]
    return face_flux(dq, slope2(f, r, i, j, axis), sc2, beta, edt)


@ti.func
def face_flux(dq: ti.i32, s2: ti.f32, sc2: ti.f32, beta: ti.f32, edt: ti.f32) -> ti.i32:
    """Quanta moved across a face with quanta difference dq and squared slope s2:
    sign(dq) min(round(c |dq|), |dq| >> 2), c = min(edt (beta s2 - 1), 1/4), where
    s2 > sc2, else 0. round(x) = (trunc(2x) + 1) >> 1 (half up) has no float
    addition after the product for a device to fuse with it; c <= 1/4 first
    keeps 2x within int32. Written with selects, not branches, so that the
    row loops that call it stay vector code."""
    adq = ti.abs(dq)
    c = ti.min(edt * (beta * s2 - 1.0), 0.25)
    x2 = c * (ti.cast(adq, ti.f32) * 2.0)
    q = ti.min((ti.cast(x2, ti.i32) + 1) >> 1, adq >> 2)
    q = ti.select(dq < 0, -q, q)
    return ti.select(s2 > sc2, q, 0)


@ti.func
def step_of(m2: ti.f32, edt: ti.f32, beta3: ti.f32) -> ti.f32:
    """eta dtau of a sweep whose previous input's steepest squared slope is m2:
    2 edt / max(3 beta m2 - 1, 2) (edt = eta * avalanche_dt)."""
    return (edt + edt) / ti.max(beta3 * m2 - 1.0, 2.0)


@ti.func
def _face_max(f: ti.template(), r: ti.i32, i: ti.i32, j: ti.i32) -> ti.f32:
    """The larger squared slope of the +x and +y faces of site (i, j)."""
    return ti.max(slope2(f, r, i, j, 0), slope2(f, r, i, j, 1))


@ti.func
def _m2(s: ti.template(), r: ti.i32, parity: ti.template()) -> ti.f32:
    """Steepest squared slope of the last input of this parity (site schedule)."""
    return ti.bit_cast(s.av_m2bits[r, parity], ti.f32)


@ti.func
def _sweep(s: ti.template(), src: ti.template(), dst: ti.template(), parity: ti.template(),
           sc2: ti.f32, stop2: ti.f32, beta: ti.f32, beta3: ti.f32, edt: ti.f32):
    """One sweep src -> dst of every replica not yet relaxed; `parity` is that of
    the sweep's number (the first of a pair is even).

    The steepest slope of the input goes to av_m2bits[r, parity] (non-negative
    float32 bits order as integers, so an integer atomic max gives the same
    bits in any order); the step comes from the other parity's, the input of
    the sweep before. A replica whose input has no steep face copies it and is
    marked relaxed; later sweeps skip it (its src and dst buffers are then equal)."""
    L = ti.static(src.shape[1])
    for r in s.seed:
        if s.relaxed[r] == 0:
            s.av_m2bits[r, parity] = 0
    for r, i, j in src:
        if s.relaxed[r] == 0:
            ti.atomic_max(s.av_m2bits[r, parity], ti.bit_cast(_face_max(src, r, i, j), ti.i32))
    for r, i, j in src:
        if s.relaxed[r] == 0:
            if _m2(s, r, parity) > stop2:
                e = step_of(_m2(s, r, 1 - parity), edt, beta3)
                im = periodic(i - 1, L)
                jm = periodic(j - 1, L)
                gain = (face(src, r, i, j, 0, sc2, beta, e)
                        - face(src, r, im, j, 0, sc2, beta, e)
                        + face(src, r, i, j, 1, sc2, beta, e)
                        - face(src, r, i, jm, 1, sc2, beta, e))
                dst[r, i, j] = src[r, i, j] + gain
                s.active[r] = 1
            else:
                dst[r, i, j] = src[r, i, j]
    _tally(s)


@ti.func
def _tally(s: ti.template()):
    """Count the sweep, mark replicas that just relaxed, and reset `active` (the
    GPU schedule): a thread per replica, the unrelaxed ones counted with an
    integer atomic (the same count in any order). A one-task loop over the
    replicas ran wrongly on Vulkan (lavapipe) at 128 replicas: only the first
    two were ever marked relaxed (see flight._tally_flying)."""
    s.unrelaxed[None] = 0
    for r in s.seed:
        if s.relaxed[r] == 0:
            if s.active[r] != 0:
                s.sweeps[r] += 1
                ti.atomic_add(s.unrelaxed[None], 1)
            else:
                s.relaxed[r] = 1
        s.active[r] = 0


@ti.kernel
def reset(s: ti.template()):
    """Before a shake's first sweep: counters, and the steepest slope of the
    input of sweep 0 as that of "sweep -1" (parity 1), from which sweep 0 steps."""
    for r in s.seed:
        s.sweeps[r] = 0
        s.active[r] = 0
        s.relaxed[r] = 0
        s.final_in_nq2[r] = 0
        s.av_m2bits[r, 1] = 0
    for r, i, j in s.nq:
        ti.atomic_max(s.av_m2bits[r, 1], ti.bit_cast(_face_max(s.nq, r, i, j), ti.i32))
    if ti.static(hasattr(s, "av_m2")):
        for r, b in ti.ndrange(s.seed.shape[0], s.av_m2.shape[2]):
            s.av_m2[r, 0, b] = 0
            s.av_m2[r, 1, b] = ti.select(b == 0, s.av_m2bits[r, 1], 0)
    s.unrelaxed[None] = s.seed.shape[0]


@ti.kernel
def finish(s: ti.template()):
    """A replica that relaxed with its last state in the second buffer gets it back
    in nq (once per shake)."""
    for r, i, j in s.nq:
        if s.final_in_nq2[r] != 0:
            s.nq[r, i, j] = s.nq2[r, i, j]
    for r in s.seed:
        s.final_in_nq2[r] = 0


# ---- row pipeline (CPU schedules) ------------------------------------------------------
#
# A sweep goes down the rows of a block once, keeping the quanta and densities
# of rows t-1..t+1 in padded ring rows and the x-face fluxes of rows t-1 and t:
# every face is computed once, with straight-line (select, not branch) code that
# LLVM vectorises. The sweep computes its output while it looks for a steep face
# in its input; if there was none the output is discarded (the input is the
# result), which is the rule above, in one pass instead of two.


@ti.func
def _load(s: ti.template(), src: ti.template(), r: ti.i32, b: ti.i32, t: ti.i32):
    L = ti.static(src.shape[1])
    g = ti.select(t < 0, t + L, ti.select(t >= L, t - L, t))
    sl = t & 3
    for j in range(L):
        q = src[r, g, j]
        s.av_q[r, b, sl, j + 1] = q
        s.av_n[r, b, sl, j + 1] = ti.cast(q, ti.f32) * INV_Q
    for e in ti.static(range(2)):  # periodic ghost cells
        c, f = ti.static((0, L) if e == 0 else (L + 1, 1))
        s.av_q[r, b, sl, c] = s.av_q[r, b, sl, f]
        s.av_n[r, b, sl, c] = s.av_n[r, b, sl, f]


@ti.func
def _x_faces(s: ti.template(), r: ti.i32, b: ti.i32, t: ti.i32, sc2: ti.f32, beta: ti.f32,
             edt: ti.f32) -> ti.i32:
    """Fluxes of the faces between rows t and t+1 (into row t); the float32 bits of
    their steepest s^2 (s^2 >= 0 orders as its bits: an integer max reduction,
    which LLVM vectorises; a float one it does not without fast-math)."""
    L = ti.static(s.nq.shape[1])
    a, c = t & 3, (t + 1) & 3
    N = ti.static(s.av_n)
    m2 = 0
    for j in range(L):
        g = N[r, b, c, j + 1] - N[r, b, a, j + 1]
        gt = ((N[r, b, a, j + 2] - N[r, b, a, j]) + (N[r, b, c, j + 2] - N[r, b, c, j])) * 0.25
        s2 = g * g + gt * gt
        dq = s.av_q[r, b, c, j + 1] - s.av_q[r, b, a, j + 1]
        s.av_fx[r, b, t & 1, j] = face_flux(dq, s2, sc2, beta, edt)
        m2 = ti.max(m2, ti.bit_cast(s2, ti.i32))
    return m2


@ti.func
def _y_faces(s: ti.template(), r: ti.i32, b: ti.i32, t: ti.i32, sc2: ti.f32, beta: ti.f32,
             edt: ti.f32) -> ti.i32:
    """Fluxes of the faces between columns j and j+1 of row t (into column j); the
    float32 bits of their steepest s^2 (as `_x_faces`)."""
    L = ti.static(s.nq.shape[1])
    a, up, dn = t & 3, (t - 1) & 3, (t + 1) & 3
    N = ti.static(s.av_n)
    m2 = 0
    for j in range(L):
        g = N[r, b, a, j + 2] - N[r, b, a, j + 1]
        gt = ((N[r, b, dn, j + 1] - N[r, b, up, j + 1])
              + (N[r, b, dn, j + 2] - N[r, b, up, j + 2])) * 0.25
        s2 = g * g + gt * gt
        dq = s.av_q[r, b, a, j + 2] - s.av_q[r, b, a, j + 1]
        s.av_fy[r, b, j + 1] = face_flux(dq, s2, sc2, beta, edt)
        m2 = ti.max(m2, ti.bit_cast(s2, ti.i32))
    s.av_fy[r, b, 0] = s.av_fy[r, b, L]
    return m2


@ti.func
def _sweep_rows(s: ti.template(), src: ti.template(), dst: ti.template(), r: ti.i32,
                b: ti.i32, i0: ti.i32, i1: ti.i32, sc2: ti.f32, beta: ti.f32,
                edt: ti.f32) -> ti.i32:
    """One sweep src -> dst of rows i0..i1-1 of replica r (ring buffers of block b)
    with step edt; returns the float32 bits of the steepest s^2 of the faces the
    block looked at."""
    L = ti.static(s.nq.shape[1])
    _load(s, src, r, b, i0 - 1)
    _load(s, src, r, b, i0)
    m2 = _x_faces(s, r, b, i0 - 1, sc2, beta, edt)
    for t in range(i0, i1):
        _load(s, src, r, b, t + 1)
        m2 = ti.max(m2, _y_faces(s, r, b, t, sc2, beta, edt))
        m2 = ti.max(m2, _x_faces(s, r, b, t, sc2, beta, edt))
        a, now, before = t & 3, t & 1, (t - 1) & 1
        for j in range(L):
            dst[r, t, j] = (s.av_q[r, b, a, j + 1]
                            + (s.av_fx[r, b, now, j] - s.av_fx[r, b, before, j])
                            + (s.av_fy[r, b, j + 1] - s.av_fy[r, b, j]))
    return m2


@ti.kernel
def sweeps_replicas(s: ti.template(), npairs: ti.i32, sc2: ti.f32, stop2: ti.f32,
                    beta: ti.f32, beta3: ti.f32, edt: ti.f32):
    """Up to 2 npairs sweeps of each unrelaxed replica, each replica one task that
    sweeps its whole lattice until it relaxes (no hand-off between sweeps). The
    steepest slope of each sweep's input is kept in av_m2[r, parity, 0]."""
    L = ti.static(s.nq.shape[1])
    ti.loop_config(block_dim=1)
    for r in range(s.seed.shape[0]):
        p = 0
        while p < npairs and s.relaxed[r] == 0:
            m2 = _sweep_rows(s, s.nq, s.nq2, r, 0, 0, L, sc2, beta,
                             step_of(ti.bit_cast(s.av_m2[r, 1, 0], ti.f32), edt, beta3))
            s.av_m2[r, 0, 0] = m2
            if ti.bit_cast(m2, ti.f32) <= stop2:
                s.relaxed[r] = 1  # nq was relaxed; nq2 is discarded
            else:
                s.sweeps[r] += 1
                m2 = _sweep_rows(s, s.nq2, s.nq, r, 0, 0, L, sc2, beta,
                                 step_of(ti.bit_cast(m2, ti.f32), edt, beta3))
                s.av_m2[r, 1, 0] = m2
                if ti.bit_cast(m2, ti.f32) <= stop2:
                    s.relaxed[r] = 1
                    s.final_in_nq2[r] = 1
                else:
                    s.sweeps[r] += 1
            p += 1
    for _ in range(1):
        unrelaxed = 0
        for r in range(s.seed.shape[0]):
            unrelaxed += 1 - s.relaxed[r]
        s.unrelaxed[None] = unrelaxed


@ti.func
def _m2_before(s: ti.template(), r: ti.i32, parity: ti.i32) -> ti.f32:
    """Steepest s^2 the blocks of replica r saw in the last sweep of this parity."""
    m2 = 0
    for b in range(s.av_m2.shape[2]):
        m2 = ti.max(m2, s.av_m2[r, parity, b])
    return ti.bit_cast(m2, ti.f32)


@ti.func
def _relaxed_before(s: ti.template(), r: ti.i32, n: ti.i32):
    """Sweep n - 1 of replica r found no steep face: its input, which sweep n would
    overwrite, is the result (in nq2 when n - 1 is odd)."""
    s.relaxed[r] = 1
    s.sweeps[r] = n - 1
    s.final_in_nq2[r] = (n - 1) & 1


@ti.kernel
def sweeps_rows(s: ti.template(), npairs: ti.template(), sweep0: ti.i32, sc2: ti.f32,
                stop2: ti.f32, beta: ti.f32, beta3: ti.f32, edt: ti.f32):
    """2 npairs sweeps from sweep number `sweep0` (even), one pass each: every
    (replica, row block) is a task. A sweep learns from the blocks' maxima of the
    sweep before whether its replica had relaxed there, and its step."""
    L = ti.static(s.nq.shape[1])
    nb = ti.static(s.av_m2.shape[2])
    for k in ti.static(range(2 * npairs)):
        src, dst = ti.static((s.nq, s.nq2) if k % 2 == 0 else (s.nq2, s.nq))
        # One task per block: with block_dim 1 Taichi 1.7.4's CPU pool ran a loop of
        # a few iterations on one worker (flight.TASK_SPAN).
        ti.loop_config(block_dim=TASK_SPAN)
        for x in range(s.seed.shape[0] * nb * TASK_SPAN):
            r = x // TASK_SPAN // nb
            b = x // TASK_SPAN % nb
            if x % TASK_SPAN == 0 and s.relaxed[r] == 0:
                n = sweep0 + k
                m2 = _m2_before(s, r, 1 - k % 2)  # sweep n - 1's input (or the reset's scan)
                if n > 0 and m2 <= stop2:
                    _relaxed_before(s, r, n)  # every block of r writes the same
                else:
                    s.av_m2[r, k % 2, b] = _sweep_rows(
                        s, src, dst, r, b, b * L // nb, (b + 1) * L // nb, sc2, beta,
                        step_of(m2, edt, beta3))
    for _ in range(1):  # one task: the last sweep's maxima, and the count
        unrelaxed = 0
        for r in range(s.seed.shape[0]):
            if s.relaxed[r] == 0:
                n = sweep0 + 2 * npairs
                if _m2_before(s, r, 1) <= stop2:
                    _relaxed_before(s, r, n)
                else:
                    s.sweeps[r] = n
                    unrelaxed += 1
        s.unrelaxed[None] = unrelaxed


@ti.kernel
def sweep_pair_sites(s: ti.template(), sc2: ti.f32, stop2: ti.f32, beta: ti.f32,
                     beta3: ti.f32, edt: ti.f32):
    """Two Jacobi sweeps, nq -> nq2 -> nq, one thread per site (GPU schedule);
    `unrelaxed` then counts the replicas that still had a steep face in the
    input of the second sweep."""
    _sweep(s, s.nq, s.nq2, 0, sc2, stop2, beta, beta3, edt)
    _sweep(s, s.nq2, s.nq, 1, sc2, stop2, beta, beta3, edt)


@ti.kernel
def count_steep(s: ti.template(), stop2: ti.f32) -> ti.i32:
    """Faces of the current density (all replicas) steeper than the stop slope."""
    total = 0
    for r, i, j in s.nq:
        for axis in ti.static(range(2)):
            if slope2(s.nq, r, i, j, axis) > stop2:
                total += 1
    return total
