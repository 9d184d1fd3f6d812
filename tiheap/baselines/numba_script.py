"""The model written for speed in Numba, as a performance-minded physicist
writes it in a day: the baseline every tiheap ratio is measured against.

Same model as `numpy_script` (float64, RK4 at the same dt as tiheap, Hermite
landing, bounces and settling as docs/model.md, hops of floor(n) + 1 packets,
explicit flux-form avalanche with the adaptive step of
`common.avalanche_dtau` or tiheap's limited one), with the work organised
for speed:

* **Flight: one pass per RK4 step.** Within a step the flying mask W is
  fixed, so the step integrates the affine system u' = W (A u - 1) with
  A = nu Lap. Classical RK4 of an affine system equals its nested (Horner)
  form, exactly in real arithmetic:

      v1 = u + dt/4 f(u),  v2 = u + dt/3 f(v1),  v3 = u + dt/2 f(v2),
      u1 = u + dt f(v3),   h1 = h + dt v3,

  with f(v) = W (nu Lap v - 1) (h1 = h + dt/6 (u + 2 ua + 2 ub + uc) of the
  classical tableau equals h + dt v3). That is four stencils and no
  accumulators per site. Stage s at row i needs stage s-1 at rows i-1..i+1,
  so the four stages are pipelined down the rows: while stage 1 reaches row
  t, stage 2 works on t-1, stage 3 on t-2 and the update (with landings and
  bounces) on t-3; stage values live in 3-row rings that stay in L1/L2. Each
  thread takes a block of rows and recomputes the few halo rows (3, 2, 1)
  its edges need, so blocks never wait for each other (`prange` over
  blocks). Rows with no flying site in themselves or a neighbour row cannot
  change (nothing can pull them up), so they are skipped (per-row flying
  counts). Every site gets the same arithmetic whatever the blocking: the
  result does not depend on the thread count.
* **Hops: serial, after each step**, in row-major order of the sites that
  bounced (each block lists its bouncers), with splitmix64 random numbers
  and the direction by rejection in the unit disk (no sin/cos).
* **Avalanche: one fused pass per sweep.** A block computes each row's face
  fluxes, the new row, and the steepest face of the *new* field (one halo
  row each side), which decides the next sweep's adaptive step and whether
  there is one. The sweeps are exactly `numpy_script.avalanche`'s.

Every compiled function uses `cache=True`: only the first run on a machine
compiles (tens of seconds).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

try:
    import numba
    from numba import njit, prange
except ImportError as e:  # numba is an optional dependency of tiheap
    raise ImportError('the Numba baseline needs numba: pip install -e ".[baselines]"') from e

from . import common
from .common import Model
from .numpy_script import Result

# Rows of the per-block flight work buffer (n_blocks, _NBUF, L).
_V1, _V2, _V3 = 0, 3, 6  # 3-row rings of the stage values v1, v2, v3
_W = 9  # 4-row ring of the step's flying mask (float 0/1)
_K = 13  # one row: the current stage's nu Lap v - 1
_NBUF = 14
_SMAX = 6  # avalanche: the work row of the per-site steepest slopes

_M1 = np.uint64(0x9E3779B97F4A7C15)
_M2 = np.uint64(0xBF58476D1CE4E5B9)
_M3 = np.uint64(0x94D049BB133111EB)
_S27, _S30, _S31, _S32 = np.uint64(27), np.uint64(30), np.uint64(31), np.uint64(32)
_S11 = np.uint64(11)
_LO32 = np.uint64(0xFFFFFFFF)
_TWO_M32 = 2.0 ** -32
_TWO_M53 = 2.0 ** -53


@njit(cache=True, inline="always")
def _splitmix(state):
    """splitmix64: (next state, 64 random bits)."""
    state = state + _M1
    z = state
    z = (z ^ (z >> _S30)) * _M2
    z = (z ^ (z >> _S27)) * _M3
    return state, z ^ (z >> _S31)


# ---- flight -------------------------------------------------------------------------------
#
# A site rests exactly when u = h = 0 (the model's rest state; a flying site
# is above the plate or moving), so no flag array is stored. The row loops
# below are kept to few arrays each (LLVM vectorises a loop only when it can
# check at run time that its stores alias none of its loads, up to a few
# pairs), and counts are integers (a float sum is not reordered, so it would
# stay scalar).


@njit(cache=True, inline="always")
def _lap_row(k, a, b, c, nu):
    """k = nu Lap v - 1 on one row from the v rows a, b, c (i-1, i, i+1)."""
    L = b.size
    k[0] = nu * (a[0] + c[0] + b[L - 1] + b[1] - 4.0 * b[0]) - 1.0
    for j in range(1, L - 1):  # branch-free interior: vector code
        k[j] = nu * (a[j] + c[j] + b[j - 1] + b[j + 1] - 4.0 * b[j]) - 1.0
    k[L - 1] = nu * (a[L - 1] + c[L - 1] + b[L - 2] + b[0] - 4.0 * b[L - 1]) - 1.0


@njit(cache=True, inline="always")
def _stage1(v1, wr, k, ur, hr, q):
    """Stage 1 of a row from k = nu Lap u - 1: the step's mask W (flying, or pulled
    up: k > 0) and v1 = W (u + q k)."""
    for j in range(ur.size):
        w = 1.0 if (k[j] > 0.0) | (ur[j] != 0.0) | (hr[j] != 0.0) else 0.0
        wr[j] = w
        v1[j] = w * (ur[j] + q * k[j])


@njit(cache=True, inline="always")
def _stage(out, a, b, c, wr, ur, nu, q):
    """out = W (u + q (nu Lap v - 1)) on one row from the v rows a, b, c."""
    L = b.size
    out[0] = wr[0] * (ur[0] + q * (nu * (a[0] + c[0] + b[L - 1] + b[1] - 4.0 * b[0]) - 1.0))
    for j in range(1, L - 1):
        out[j] = wr[j] * (ur[j] + q * (nu * (a[j] + c[j] + b[j - 1] + b[j + 1] - 4.0 * b[j])
                                       - 1.0))
    out[L - 1] = wr[L - 1] * (ur[L - 1] + q * (nu * (a[L - 1] + c[L - 1] + b[L - 2] + b[0]
                                                     - 4.0 * b[L - 1]) - 1.0))


@njit(cache=True, inline="always")
def _update(uo, ho, a, b, c, wr, ur, hr, nu, dt):
    """The step's end on one row from the v3 rows a, b, c: u1 = u + dt (nu Lap v3 - 1),
    h1 = h + dt v3 where the mask is set (resting sites keep u = h = 0).
    Returns (flying, landed)."""
    L = ur.size
    _stage(uo, a, b, c, wr, ur, nu, dt)
    nland = 0
    nfly = 0
    for j in range(L):
        h1 = wr[j] * (hr[j] + dt * b[j])
        ho[j] = h1
        nland += 1 if h1 < 0.0 else 0
        nfly += 1 if wr[j] > 0.0 else 0
    return nfly, nland


@njit(cache=True, inline="always")
def _land_fraction(h0, m0, h1, m1):
    """Root in (0, 1] of the cubic Hermite interpolant through (0, h0, slope m0)
    and (1, h1, slope m1), h0 >= 0 > h1: safeguarded Newton from the secant root
    (tiheap's rule, kernels/flight.py)."""
    a2 = 3.0 * (h1 - h0) - 2.0 * m0 - m1
    a3 = 2.0 * (h0 - h1) + m0 + m1
    lo, hi = 0.0, 1.0
    t = h0 / (h0 - h1)
    for _ in range(8):
        p = ((a3 * t + a2) * t + m0) * t + h0
        if p >= 0.0:
            lo = t
        else:
            hi = t
        dp = (3.0 * a3 * t + 2.0 * a2) * t + m0
        tn = t - p / dp if dp != 0.0 else -1.0
        t = tn if lo <= tn <= hi else 0.5 * (lo + hi)
    return min(max(t, 1e-12), 1.0)


@njit(cache=True, inline="always")
def _land_row(g, L, n, ur, hr, uo, ho, bsite, bmass, brmax, pos, dt, xi, n0sq, n1sq):
    """Bounce (or settle) the sites of row g that landed in this step; their
    masses are set aside in the block's bounce list from `pos`. Returns
    (new pos, sites that settled)."""
    settled = 0
    for j in range(L):
        h1 = ho[j]
        if h1 < 0.0:  # only flying sites can have h1 < 0
            u0, h0, u1 = ur[j], hr[j], uo[j]
            th = _land_fraction(h0, dt * u0, h1, dt * u1)
            speed = abs(u0 + th * (u1 - u0))
            m = n[g, j]  # before this step's hops
            vr = n0sq / (m * m + n1sq) * speed
            rmax = xi * vr * vr
            if rmax < 1.0:  # can no longer move mass: settle
                uo[j], ho[j] = 0.0, 0.0
                settled += 1
            else:  # rebound, fly the rest of the step ballistically, hop
                tau = (1.0 - th) * dt
                ho[j] = vr * tau - 0.5 * tau * tau
                uo[j] = vr - tau
                bsite[pos] = g * L + j
                bmass[pos] = m
                brmax[pos] = rmax
                pos += 1
                n[g, j] = 0.0
    return pos, settled


@njit(cache=True, inline="always")
def _wrap(t, L):
    """Lattice row of pipeline row t, for -L <= t < 2L (no integer division)."""
    return t + L if t < 0 else (t - L if t >= L else t)


@njit(cache=True, inline="always")
def _active(cnt, t, L):
    """Row t can change in this step: it or a neighbour row has a flying site
    (otherwise nothing pulls it up, its mask and stages are 0)."""
    return cnt[_wrap(t - 1, L)] + cnt[_wrap(t, L)] + cnt[_wrap(t + 1, L)] > 0


@njit(cache=True, parallel=True)
def _flight_step(n, u, h, cnt, uo, ho, cnto, bsite, bmass, brmax, bcount, work,
                 nu, dt, xi, n0sq, n1sq):
    """One RK4 step of every site, landings and bounces included, from (u, h, cnt)
    (cnt: flying sites per row) to (uo, ho, cnto). Bouncers' masses are set
    aside in per-block lists (bcount[b] entries from b's first site). Returns
    the number of sites flying at the end of the step."""
    L = n.shape[0]
    nblk = work.shape[0]
    q1, q2, q3 = 0.25 * dt, dt / 3.0, 0.5 * dt
    nfly = np.zeros(nblk, np.int64)  # per block: Numba sees no reduction this deep
    for blk in prange(nblk):
        r0 = blk * L // nblk
        r1 = (blk + 1) * L // nblk
        wk = work[blk]
        k = wk[_K]
        pos = r0 * L
        flying = 0
        for t in range(r0 - 3, r1 + 3):
            g = _wrap(t, L)
            if _active(cnt, t, L):
                _lap_row(k, u[_wrap(t - 1, L)], u[g], u[_wrap(t + 1, L)], nu)
                _stage1(wk[_V1 + t % 3], wk[_W + t % 4], k, u[g], h[g], q1)
            else:
                wk[_V1 + t % 3, :] = 0.0
                wk[_W + t % 4, :] = 0.0
            b = t - 1
            if b >= r0 - 2:
                g = _wrap(b, L)
                if _active(cnt, b, L):
                    _stage(wk[_V2 + b % 3], wk[_V1 + (b - 1) % 3], wk[_V1 + b % 3],
                           wk[_V1 + (b + 1) % 3], wk[_W + b % 4], u[g], nu, q2)
                else:
                    wk[_V2 + b % 3, :] = 0.0
            c = t - 2
            if c >= r0 - 1:
                g = _wrap(c, L)
                if _active(cnt, c, L):
                    _stage(wk[_V3 + c % 3], wk[_V2 + (c - 1) % 3], wk[_V2 + c % 3],
                           wk[_V2 + (c + 1) % 3], wk[_W + c % 4], u[g], nu, q3)
                else:
                    wk[_V3 + c % 3, :] = 0.0
            d = t - 3
            if d >= r0:  # an own row of the block
                g = _wrap(d, L)
                if _active(cnt, d, L):
                    nf, nland = _update(uo[g], ho[g], wk[_V3 + (d - 1) % 3], wk[_V3 + d % 3],
                                        wk[_V3 + (d + 1) % 3], wk[_W + d % 4], u[g], h[g], nu,
                                        dt)
                    if nland > 0:
                        pos, settled = _land_row(g, L, n, u[g], h[g], uo[g], ho[g],
                                                 bsite, bmass, brmax, pos, dt, xi, n0sq, n1sq)
                        nf -= settled
                    cnto[g] = nf
                    flying += nf
                else:  # at rest: u = h = 0
                    if cnto[g] != 0:
                        uo[g, :] = 0.0
                        ho[g, :] = 0.0
                    cnto[g] = 0
        bcount[blk] = pos - r0 * L
        nfly[blk] = flying
    return nfly.sum()


@njit(cache=True, parallel=True)
def _launch(n, gamma, u, h, cnt, bsite, bmass, brmax, bcount, xi, n0sq, n1sq):
    """First bounce at speed gamma everywhere (bounce lists as in _flight_step)."""
    L = n.shape[0]
    nblk = bcount.size
    for blk in prange(nblk):
        r0 = blk * L // nblk
        r1 = (blk + 1) * L // nblk
        pos = r0 * L
        for i in range(r0, r1):
            c = 0
            for j in range(L):
                m = n[i, j]
                vr = n0sq / (m * m + n1sq) * gamma
                rmax = xi * vr * vr
                h[i, j] = 0.0
                if rmax >= 1.0:
                    u[i, j] = vr
                    c += 1
                    bsite[pos] = i * L + j
                    bmass[pos] = m
                    brmax[pos] = rmax
                    pos += 1
                    n[i, j] = 0.0
                else:
                    u[i, j] = 0.0
            cnt[i] = c
        bcount[blk] = pos - r0 * L


@njit(cache=True)
def _scatter(n, bsite, bmass, brmax, bcount, rng):
    """Hop the set-aside masses, serially in the blocks' (row-major) order with
    the splitmix64 stream in rng[0]. Each site sends floor(m) + 1 packets, one
    grain each but the last (the leftover; not drawn when it is empty), to
    site + (trunc(R cos phi), trunc(R sin phi)), R uniform in [0, Rmax], phi
    uniform. Returns the number of packets."""
    L = n.shape[0]
    nblk = bcount.size
    state = rng[0]
    packets = 0
    for blk in range(nblk):
        off = (blk * L // nblk) * L
        for q in range(off, off + bcount[blk]):
            s = bsite[q]
            i = s // L
            j = s - i * L
            m = bmass[q]
            rmax = brmax[q]
            whole = math.floor(m)
            npk = int(whole) + 1
            for p in range(npk):
                dm = 1.0 if p < npk - 1 else m - whole
                if dm == 0.0:
                    continue
                state, z = _splitmix(state)
                r = (z >> _S11) * _TWO_M53 * rmax
                while True:  # a uniform direction: a point of the unit disk
                    state, z = _splitmix(state)
                    x = (z >> _S32) * (2.0 * _TWO_M32) - 1.0
                    y = (z & _LO32) * (2.0 * _TWO_M32) - 1.0
                    r2 = x * x + y * y
                    if 0.0 < r2 <= 1.0:
                        break
                sc = r / math.sqrt(r2)
                di = int(x * sc)  # int() truncates toward zero
                dj = int(y * sc)
                n[(i + di) % L, (j + dj) % L] += dm  # Python's % wraps negatives
                packets += 1
        bcount[blk] = 0
    rng[0] = state
    return packets


# ---- avalanche ----------------------------------------------------------------------------


@njit(cache=True, inline="always")
def _max(a, b):
    return a if a > b else b  # a select (the builtin max branches on NaN: scalar code)


@njit(cache=True, inline="always")
def _flux(s2, g, beta, sc, sc2, lim_edt, limited):
    """Flux across a face with difference g and squared slope s2, per unit of the
    sweep's multiplier: (beta s^2 - 1) g ("adaptive": times eta dtau in the
    update), or with tiheap's min(eta dtau (beta s^2 - 1), 0.25 (1 - sc / s))
    where lim_edt = eta dtau ("limited"); 0 unless s > tan(theta_c). Both
    values are computed and one selected: no branch in the row loop."""
    c = beta * s2 - 1.0
    if limited:  # a compile-time constant in each of _faces_row's loops
        lim = 0.25 * (1.0 - sc / math.sqrt(s2))  # inf or NaN where s2 = 0: not selected
        c = lim_edt * c if lim_edt * c < lim else lim
    return c * g if s2 > sc2 else 0.0


@njit(cache=True, inline="always")
def _xface_at(j, jm, jp, b, c, fxr, beta, sc, sc2, lim_edt, limited):
    gx = c[j] - b[j]
    gt = 0.25 * ((b[jp] - b[jm]) + (c[jp] - c[jm]))
    fxr[j] = _flux(gx * gx + gt * gt, gx, beta, sc, sc2, lim_edt, limited)


@njit(cache=True, inline="always")
def _yface_at(j, jm, jp, b, c, a, fyr, beta, sc, sc2, lim_edt, limited):
    gy = b[jp] - b[j]
    gt = 0.25 * ((c[j] - a[j]) + (c[jp] - a[jp]))
    fyr[j] = _flux(gy * gy + gt * gt, gy, beta, sc, sc2, lim_edt, limited)


@njit(cache=True, inline="always")
def _faces_loops(b, c, a, fxr, fyr, beta, sc, sc2, lim_edt, limited):
    # one store per loop, so that LLVM's alias checks stay few and it vectorises
    L = b.size
    _xface_at(0, L - 1, 1, b, c, fxr, beta, sc, sc2, lim_edt, limited)
    for j in range(1, L - 1):  # no periodic branches in the interior
        _xface_at(j, j - 1, j + 1, b, c, fxr, beta, sc, sc2, lim_edt, limited)
    _xface_at(L - 1, L - 2, 0, b, c, fxr, beta, sc, sc2, lim_edt, limited)
    for j in range(L - 1):
        _yface_at(j, j - 1, j + 1, b, c, a, fyr, beta, sc, sc2, lim_edt, limited)
    _yface_at(L - 1, L - 2, 0, b, c, a, fyr, beta, sc, sc2, lim_edt, limited)


@njit(cache=True, inline="always")
def _faces_row(b, c, a, fxr, fyr, beta, sc, lim_edt):
    """Face fluxes (up to the sweep's multiplier) of row i from rows a, b, c
    (i-1, i, i+1): fxr[j] on the x-face (i,j)|(i+1,j), fyr[j] on the y-face
    (i,j)|(i,j+1); lim_edt > 0: the "limited" scheme. The transverse gradient
    averages the face's two cells; steepness is decided on squared slopes."""
    sc2 = sc * sc
    if lim_edt > 0.0:
        _faces_loops(b, c, a, fxr, fyr, beta, sc, sc2, lim_edt, True)
    else:
        _faces_loops(b, c, a, fxr, fyr, beta, sc, sc2, lim_edt, False)


@njit(cache=True, inline="always")
def _steepest_at(j, jm, jp, b, c, a):
    gx = c[j] - b[j]
    gt = 0.25 * ((b[jp] - b[jm]) + (c[jp] - c[jm]))
    sx = gx * gx + gt * gt
    gy = b[jp] - b[j]
    gt = 0.25 * ((c[j] - a[j]) + (c[jp] - a[jp]))
    sy = gy * gy + gt * gt
    return _max(sx, sy)


@njit(cache=True, inline="always")
def _steepest_row(smax, b, c, a):
    """smax[j] = max(smax[j], the larger squared slope of the two faces of site j
    of row i) from rows a, b, c (i-1, i, i+1), as `_faces_row` measures them.
    (Per site, not a reduction: that stays vector code.)"""
    L = b.size
    smax[0] = _max(smax[0], _steepest_at(0, L - 1, 1, b, c, a))
    for j in range(1, L - 1):
        smax[j] = _max(smax[j], _steepest_at(j, j - 1, j + 1, b, c, a))
    smax[L - 1] = _max(smax[L - 1], _steepest_at(L - 1, L - 2, 0, b, c, a))


@njit(cache=True, parallel=True)
def _steepest(n, work):
    """The largest squared face slope of n (work: per block, row 6 is scratch)."""
    L = n.shape[0]
    nblk = work.shape[0]
    part = np.zeros(nblk)
    for blk in prange(nblk):
        smax = work[blk, _SMAX]
        smax[:] = 0.0
        for i in range(blk * L // nblk, (blk + 1) * L // nblk):
            _steepest_row(smax, n[i], n[_wrap(i + 1, L)], n[_wrap(i - 1, L)])
        part[blk] = smax.max()
    return part.max()


@njit(cache=True, parallel=True)
def _sweep(n, out, work, edt, beta, sc, lim_edt):
    """One avalanche sweep n -> out, fused with the steepest face of out (returned).

    A block owning rows r0..r1-1 computes, going down the rows, the faces of row
    t (from n rows t-1..t+1), the new row t (from the x-faces of rows t-1, t
    and the y-faces of row t), and the steepest face of row t-1 of the new field
    (new rows t-2..t); it computes the new rows r0-1 and r1 too (halo), so it
    needs no other block's output."""
    L = n.shape[0]
    nblk = work.shape[0]
    part = np.zeros(nblk)
    for blk in prange(nblk):
        r0 = blk * L // nblk
        r1 = (blk + 1) * L // nblk
        wk = work[blk]  # rows 0-1: x-faces (ring), 2: y-faces, 3-5: new rows (ring)
        smax = wk[_SMAX]
        smax[:] = 0.0
        for t in range(r0 - 2, r1 + 1):
            g = _wrap(t, L)
            _faces_row(n[g], n[_wrap(t + 1, L)], n[_wrap(t - 1, L)], wk[t % 2], wk[2], beta, sc,
                       lim_edt)
            if t >= r0 - 1:
                nr, fxr, fxm, fyr = n[g], wk[t % 2], wk[(t - 1) % 2], wk[2]
                o = wk[3 + t % 3]
                o[0] = nr[0] + edt * ((fxr[0] - fxm[0]) + (fyr[0] - fyr[L - 1]))
                for j in range(1, L):
                    o[j] = nr[j] + edt * ((fxr[j] - fxm[j]) + (fyr[j] - fyr[j - 1]))
                if r0 <= t < r1:
                    out[g, :] = o
                if t - 1 >= r0:
                    _steepest_row(smax, wk[3 + (t - 1) % 3], o, wk[3 + (t - 2) % 3])
        part[blk] = smax.max()
    return part.max()


@njit(cache=True)
def _avalanche(n, buf, work, beta, sc, stop2, edt_max, limited, max_sweeps):
    """Relax n in place; returns the sweep count (-1: max_sweeps exceeded)."""
    a, b = n, buf
    lim_edt = edt_max if limited else 0.0
    s2max = _steepest(a, work)
    sweeps = 0
    while s2max > stop2:
        if sweeps >= max_sweeps:
            sweeps = -1
            break
        # common.avalanche_dtau: eta dtau from the steepest face
        # ("limited": the faces apply the fixed eta dtau themselves)
        edt = 1.0 if limited else 2.0 * edt_max / max(3.0 * beta * s2max - 1.0, 2.0)
        s2max = _sweep(a, b, work, edt, beta, sc, lim_edt)
        a, b = b, a
        sweeps += 1
    if sweeps > 0 and sweeps % 2 == 1:  # the result sits in buf
        n[:, :] = a
    return sweeps


# ---- the run ------------------------------------------------------------------------------


@njit(cache=True)
def _volume(n):
    s1 = 0.0
    s2 = 0.0
    for x in n.flat:
        s1 += x
        s2 += x * x
    return (s2 / s1) ** 3, s1


@njit(cache=True)
def _run(L, gamma, shakes, seed, nbar, delta, prm, nblk):
    """The whole run compiled: (n, V, mass, n_min, steps, sweeps)."""
    xi, nu, n0sq, n1sq, dt = prm[0], prm[1], prm[2], prm[3], prm[4]
    beta, sc, stop2, edt_max = prm[5], prm[6], prm[7], prm[8]
    max_sweeps, max_steps, limited = int(prm[9]), int(prm[10]), prm[11] > 0.0
    np.random.seed(seed)
    n = nbar * (1.0 + delta * (2.0 * np.random.random((L, L)) - 1.0))
    rng = np.zeros(1, np.uint64)
    rng[0] = np.uint64(seed) * _M2 + _M1  # the hop stream
    u, h, u2, h2 = np.zeros((L, L)), np.zeros((L, L)), np.zeros((L, L)), np.zeros((L, L))
    cnt, cnt2 = np.zeros(L, np.int64), np.zeros(L, np.int64)
    bsite = np.zeros(L * L, np.int64)
    bmass, brmax = np.zeros(L * L), np.zeros(L * L)
    bcount = np.zeros(nblk, np.int64)
    work = np.zeros((nblk, _NBUF, L))
    buf = np.zeros((L, L))
    V, mass, n_min = np.empty(shakes + 1), np.empty(shakes + 1), np.empty(shakes + 1)
    steps, sweeps = np.zeros(shakes, np.int64), np.zeros(shakes, np.int64)
    V[0], mass[0] = _volume(n)
    n_min[0] = n.min()
    for k in range(1, shakes + 1):
        _launch(n, gamma, u, h, cnt, bsite, bmass, brmax, bcount, xi, n0sq, n1sq)
        _scatter(n, bsite, bmass, brmax, bcount, rng)
        cnt2[:] = L  # the other buffer's rows are not known to be zero
        nfly = cnt.sum()
        step = 0
        while nfly > 0:
            if step >= max_steps:
                steps[k - 1] = -1
                return n, V[:k], mass[:k], n_min[:k], steps[:k], sweeps[:k]
            nfly = _flight_step(n, u, h, cnt, u2, h2, cnt2, bsite, bmass, brmax, bcount,
                                work, nu, dt, xi, n0sq, n1sq)
            u, u2 = u2, u
            h, h2 = h2, h
            cnt, cnt2 = cnt2, cnt
            _scatter(n, bsite, bmass, brmax, bcount, rng)
            step += 1
        steps[k - 1] = step
        sweeps[k - 1] = _avalanche(n, buf, work, beta, sc, stop2, edt_max, limited,
                                   max_sweeps)
        if sweeps[k - 1] < 0:
            return n, V[:k], mass[:k], n_min[:k], steps[:k], sweeps[:k]
        V[k], mass[k] = _volume(n)
        n_min[k] = n.min()
    return n, V, mass, n_min, steps, sweeps


def _prm(m: Model) -> np.ndarray:
    return np.array([m.xi, m.nu, m.n0sq, m.n1sq, m.dt, m.beta, m.sc, m.stop2,
                     m.eta * m.avalanche_dt, m.max_sweeps,
                     math.ceil(m.max_flight_time / m.dt), m.avalanche == "limited"],
                    dtype=np.float64)


def blocks(L: int, threads: int) -> int:
    """Row blocks of a parallel pass: one per thread, each at least 8 rows."""
    return max(1, min(threads, L // 8))


class _Threads:
    """numba.set_num_threads for the duration of a call (restored after)."""

    def __init__(self, threads: int | None) -> None:
        self.threads = threads

    def __enter__(self) -> int:
        self.old = numba.get_num_threads()
        if self.threads is not None:
            numba.set_num_threads(self.threads)
        return numba.get_num_threads()

    def __exit__(self, *exc) -> None:
        numba.set_num_threads(self.old)


def simulate(L: int, gamma: float, shakes: int, seed: int = 0, nbar: float = 1.0,
             delta: float = 0.1, threads: int | None = None, **model_params: Any) -> Result:
    """A whole run from the initial layer; see `numpy_script.Result`.
    `threads`: Numba threads for this call (default: Numba's current setting)."""
    common.check_args(L, gamma, shakes, nbar, delta)
    m = Model.of(model_params)
    with _Threads(threads) as nthreads:
        n, V, mass, n_min, steps, sweeps = _run(L, float(gamma), shakes, seed, float(nbar),
                                                float(delta), _prm(m), blocks(L, nthreads))
    if len(V) < shakes + 1:
        what = "flight" if steps[-1] < 0 else "avalanche"
        raise RuntimeError(f"shake {len(V)}: {what} exceeded its guard "
                           f"(max_flight_time / max_sweeps)")
    return Result(V=V, mass=mass, n_min=n_min, steps=steps, sweeps=sweeps, n=n)


def run(L: int, gamma: float, shakes: int, seed: int = 0, nbar: float = 1.0,
        delta: float = 0.1, threads: int | None = None, **model_params: Any) -> np.ndarray:
    """Heaplet volume V(k), k = 0..shakes (k = 0: the initial layer)."""
    return simulate(L, gamma, shakes, seed, nbar, delta, threads, **model_params).V


def avalanche(n: np.ndarray, m: Model | None = None, threads: int | None = None,
              **model_params: Any) -> int:
    """Relax n (float64, C-contiguous, L x L) in place; returns the sweep count."""
    m = m or Model.of(model_params)
    if n.dtype != np.float64 or not n.flags.c_contiguous:
        raise TypeError("n must be a C-contiguous float64 array")
    with _Threads(threads) as nthreads:
        work = np.zeros((blocks(n.shape[0], nthreads), 7, n.shape[1]))
        sweeps = _avalanche(n, np.empty_like(n), work, m.beta, m.sc, m.stop2,
                            m.eta * m.avalanche_dt, m.avalanche == "limited", m.max_sweeps)
    if sweeps < 0:
        raise RuntimeError(f"avalanche did not converge in {m.max_sweeps} sweeps")
    return int(sweeps)


def seconds_per_shake(L: int, gamma: float, first: int, last: int, seed: int = 0,
                      threads: int | None = None, repeats: int = 1,
                      **model_params: Any) -> float:
    """Seconds per shake over shakes first+1..last (see `common.seconds_per_shake`)."""
    return common.seconds_per_shake(run, L, gamma, first, last, seed, threads, repeats,
                                    **model_params)
