"""The model written for speed in Numba, as a performance-minded physicist
writes it in a day.

Same model and numerics as `numpy_script` (float64, RK4 with dt = 0.01,
Hermite landing, hops of floor(n) + 1 packets, explicit flux-form avalanche
with the adaptive step of `common.avalanche_dtau`), but:

* one RK4 step is one parallel pass down the rows. Stage s at row i needs
  stage s-1 at rows i-1..i+1, so the four stages are pipelined: while stage
  1 reaches row t, stage 2 works on row t-1, stage 3 on t-2 and the final
  update (with landings and bounces) on t-3. The stage values live in ring
  buffers of 3-4 rows that stay in L1/L2 cache. Each thread takes a block
  of rows and recomputes the few halo rows (3 for stage 1, 2 for stage 2,
  1 for stage 3) that its first and last rows need, so blocks never wait
  for each other; the new u, h and flying mask go to separate arrays that
  are swapped after the step. Every site gets the same arithmetic whatever
  the blocking, so the result does not depend on the thread count;
* the hops of the sites that bounced in a step are done serially after the
  step, with Numba's own np.random (seeded inside the compiled code);
* an avalanche sweep is two parallel passes: the face fluxes (and the
  steepest face, a max reduction), then the update. Steepness is decided on
  squared slopes (no sqrt; only the "limited" scheme's cap takes one).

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

# Rows of the per-block work buffer (n_blocks, _NBUF, L).
_UA, _UB, _UC = 0, 3, 6  # 3-row rings of the stage values u + c dt k
_ACCU, _ACCH, _W = 9, 13, 17  # 4-row rings: k1 + 2 k2 + 2 k3, u + 2 ua + 2 ub, flying mask
_K = 21  # one row: the current stage's k
_NBUF = 22


@njit(cache=True, inline="always")
def _lap_row(out, up, mid, down, nu):
    """out = nu Lap - 1 on one row from its three rows (periodic in j)."""
    L = mid.size
    out[0] = nu * (up[0] + down[0] + mid[L - 1] + mid[1] - 4.0 * mid[0]) - 1.0
    for j in range(1, L - 1):  # branch-free interior: vectorizes
        out[j] = nu * (up[j] + down[j] + mid[j - 1] + mid[j + 1] - 4.0 * mid[j]) - 1.0
    out[L - 1] = nu * (up[L - 1] + down[L - 1] + mid[L - 2] + mid[0] - 4.0 * mid[L - 1]) - 1.0


@njit(cache=True, inline="always")
def _land_fraction(h0, m0, h1, m1):
    """Root in (0, 1] of the cubic Hermite interpolant (safeguarded Newton)."""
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
        t = tn if lo < tn < hi else 0.5 * (lo + hi)
    return min(max(t, 1e-12), 1.0)


@njit(cache=True, parallel=True)
def _flight_step(n, u, h, w, u_out, h_out, w_out, pend_m, pend_r, row_pend, work,
                 nu, dt, xi, n0sq, n1sq):
    """One RK4 step of every site (landings and bounces included); returns
    the number of sites still flying. Bounced sites' masses go to pend_m."""
    L = n.shape[0]
    nblk = work.shape[0]
    hdt = 0.5 * dt
    dt6 = dt / 6.0
    # per-block counts: Numba does not see a reduction this deep in the loop nest
    nfly = np.zeros(nblk)
    for blk in prange(nblk):
        r0 = blk * L // nblk
        r1 = (blk + 1) * L // nblk
        wk = work[blk]
        k = wk[_K]
        for t in range(r0 - 3, r1 + 3):
            # Stage 1 at row t: k1, lift-off, ua = u + dt/2 k1.
            g = t % L
            _lap_row(k, u[(t - 1) % L], u[g], u[(t + 1) % L], nu)
            s3, s4 = t % 3, t % 4
            ua, accu, acch, wr = wk[_UA + s3], wk[_ACCU + s4], wk[_ACCH + s4], wk[_W + s4]
            ug, wg = u[g], w[g]
            for j in range(L):
                # a resting site (u = 0) lifts off where the coupling pulls it up
                wj = 1.0 if k[j] > 0.0 else wg[j]
                wr[j] = wj
                accu[j] = k[j]
                acch[j] = ug[j]
                ua[j] = wj * (ug[j] + hdt * k[j])  # resting sites feed u = 0 to every stage
            # Stage 2 at row t-1.
            b = t - 1
            if b >= r0 - 2:
                g = b % L
                _lap_row(k, wk[_UA + (b - 1) % 3], wk[_UA + b % 3], wk[_UA + (b + 1) % 3], nu)
                ua, ub = wk[_UA + b % 3], wk[_UB + b % 3]
                accu, acch, wr, ug = wk[_ACCU + b % 4], wk[_ACCH + b % 4], wk[_W + b % 4], u[g]
                for j in range(L):
                    accu[j] += 2.0 * k[j]
                    acch[j] += 2.0 * ua[j]
                    ub[j] = wr[j] * (ug[j] + hdt * k[j])
            # Stage 3 at row t-2.
            c = t - 2
            if c >= r0 - 1:
                g = c % L
                _lap_row(k, wk[_UB + (c - 1) % 3], wk[_UB + c % 3], wk[_UB + (c + 1) % 3], nu)
                ub, uc = wk[_UB + c % 3], wk[_UC + c % 3]
                accu, acch, wr, ug = wk[_ACCU + c % 4], wk[_ACCH + c % 4], wk[_W + c % 4], u[g]
                for j in range(L):
                    accu[j] += 2.0 * k[j]
                    acch[j] += 2.0 * ub[j]
                    uc[j] = wr[j] * (ug[j] + dt * k[j])
            # Stage 4 and the update at row t-3 (an own row of the block).
            d = t - 3
            if d >= r0:
                g = d % L
                _lap_row(k, wk[_UC + (d - 1) % 3], wk[_UC + d % 3], wk[_UC + (d + 1) % 3], nu)
                uc = wk[_UC + d % 3]
                accu, acch, wr = wk[_ACCU + d % 4], wk[_ACCH + d % 4], wk[_W + d % 4]
                for j in range(L):
                    wj = wr[j]
                    u0 = u[g, j]
                    h0 = h[g, j]
                    u1 = wj * (u0 + dt6 * (accu[j] + k[j]))
                    h1 = wj * (h0 + dt6 * (acch[j] + uc[j]))
                    if h1 < 0.0:  # landed in this step (only flying sites can)
                        th = _land_fraction(h0, dt * u0, h1, dt * u1)
                        speed = abs(u0 + th * (u1 - u0))
                        m = n[g, j]  # before this step's hops
                        ur = n0sq / (m * m + n1sq) * speed
                        rmax = xi * ur * ur
                        if rmax < 1.0:  # can no longer move mass: settle
                            wj, u1, h1 = 0.0, 0.0, 0.0
                        else:  # rebound, fly the rest of the step, set the mass aside
                            tau = (1.0 - th) * dt
                            h1 = ur * tau - 0.5 * tau * tau
                            u1 = ur - tau
                            pend_m[g, j] = m
                            pend_r[g, j] = rmax
                            n[g, j] = 0.0
                            row_pend[g] = 1
                    u_out[g, j] = u1
                    h_out[g, j] = h1
                    w_out[g, j] = wj
                    nfly[blk] += wj
    return int(nfly.sum())


@njit(cache=True)
def _scatter(n, pend_m, pend_r, row_pend):
    """Hop the set-aside masses (serial: one random stream); returns packets."""
    L = n.shape[0]
    packets = 0
    for i in range(L):
        if row_pend[i] == 0:
            continue
        row_pend[i] = 0
        for j in range(L):
            rmax = pend_r[i, j]
            if rmax <= 0.0:
                continue
            pend_r[i, j] = 0.0
            m = pend_m[i, j]
            whole = math.floor(m)
            npk = int(whole) + 1
            for p in range(npk):
                dm = 1.0 if p < npk - 1 else m - whole  # the last packet: the leftover
                r = np.random.random() * rmax
                phi = 2.0 * np.pi * np.random.random()
                di = int(r * math.cos(phi))  # int() truncates toward zero
                dj = int(r * math.sin(phi))
                n[(i + di) % L, (j + dj) % L] += dm  # Python's % wraps negatives
            packets += npk
    return packets


@njit(cache=True, parallel=True)
def _launch(n, u, h, w, pend_m, pend_r, row_pend, gamma, xi, n0sq, n1sq):
    """First bounce at speed gamma everywhere."""
    L = n.shape[0]
    for i in prange(L):
        for j in range(L):
            m = n[i, j]
            ur = n0sq / (m * m + n1sq) * gamma
            rmax = xi * ur * ur
            h[i, j] = 0.0
            if rmax >= 1.0:
                u[i, j] = ur
                w[i, j] = 1.0
                pend_m[i, j] = m
                pend_r[i, j] = rmax
                n[i, j] = 0.0
                row_pend[i] = 1
            else:
                u[i, j] = 0.0
                w[i, j] = 0.0


@njit(cache=True, inline="always")
def _coef(s2, beta, sc, lim_edt):
    """Fraction of the density difference a face moves, per unit of the
    sweep's multiplier: beta s^2 - 1 ("adaptive": times eta dtau in pass 2),
    or tiheap's min(eta dtau (beta s^2 - 1), 0.25 (1 - sc / s)) when
    lim_edt = eta dtau > 0 ("limited")."""
    c = beta * s2 - 1.0
    if lim_edt > 0.0:
        c = min(lim_edt * c, 0.25 * (1.0 - sc / math.sqrt(s2)))
    return c


@njit(cache=True, inline="always")
def _faces_at(a, b, c, fxr, fyr, j, jm, jp, beta, sc, lim_edt):
    """The x-face (i,j)|(i+1,j) and y-face (i,j)|(i,j+1) of cell j of row b
    (a, c: rows i-1, i+1): f = coef * grad n where s > tan(theta_c), else 0
    (squared slopes compared: no sqrt in the test). The transverse gradient
    is the average over the face's two cells. Returns the larger s^2."""
    sc2 = sc * sc
    gx = c[j] - b[j]
    gt = 0.25 * ((b[jp] - b[jm]) + (c[jp] - c[jm]))
    sx = gx * gx + gt * gt
    fxr[j] = _coef(sx, beta, sc, lim_edt) * gx if sx > sc2 else 0.0
    gy = b[jp] - b[j]
    gt = 0.25 * ((c[j] - a[j]) + (c[jp] - a[jp]))
    sy = gy * gy + gt * gt
    fyr[j] = _coef(sy, beta, sc, lim_edt) * gy if sy > sc2 else 0.0
    return max(sx, sy)


@njit(cache=True, parallel=True)
def _faces_pass(n, fx, fy, beta, sc, lim_edt):
    """Pass 1 of a sweep: the face fluxes fx, fy (up to the sweep's
    multiplier) of every face; returns the largest squared face slope."""
    L = n.shape[0]
    s2max = 0.0
    for i in prange(L):
        a, b, c = n[(i - 1) % L], n[i], n[(i + 1) % L]
        fxr, fyr = fx[i], fy[i]
        rowmax = _faces_at(a, b, c, fxr, fyr, 0, L - 1, 1, beta, sc, lim_edt)
        for j in range(1, L - 1):  # no periodic branches in the interior
            rowmax = max(rowmax, _faces_at(a, b, c, fxr, fyr, j, j - 1, j + 1, beta, sc,
                                           lim_edt))
        rowmax = max(rowmax, _faces_at(a, b, c, fxr, fyr, L - 1, L - 2, 0, beta, sc, lim_edt))
        s2max = max(s2max, rowmax)
    return s2max


@njit(cache=True, parallel=True)
def _update_pass(n, n_out, fx, fy, edt):
    """Pass 2 of a sweep: each face's flux enters one cell and leaves the other."""
    L = n.shape[0]
    for i in prange(L):
        nr, out, fxr, fxm, fyr = n[i], n_out[i], fx[i], fx[(i - 1) % L], fy[i]
        out[0] = nr[0] + edt * ((fxr[0] - fxm[0]) + (fyr[0] - fyr[L - 1]))
        for j in range(1, L):
            out[j] = nr[j] + edt * ((fxr[j] - fxm[j]) + (fyr[j] - fyr[j - 1]))


@njit(cache=True)
def _avalanche(n, buf, fx, fy, beta, sc, stop2, edt_max, limited, max_sweeps):
    """Relax n in place; returns the sweep count (-1: max_sweeps exceeded)."""
    a, b = n, buf
    lim_edt = edt_max if limited else 0.0
    sweeps = 0
    while True:
        s2max = _faces_pass(a, fx, fy, beta, sc, lim_edt)
        if s2max <= stop2:
            break
        if sweeps >= max_sweeps:
            sweeps = -1
            break
        # common.avalanche_dtau: eta dtau from the steepest face, capped
        # ("limited": pass 1 has applied the fixed eta dtau already)
        edt = 1.0 if limited else min(edt_max, 1.0 / (4.0 * (3.0 * beta * s2max - 1.0)))
        _update_pass(a, b, fx, fy, edt)
        a, b = b, a
        sweeps += 1
    if sweeps % 2 == 1:  # the result sits in buf
        n[:, :] = a
    return sweeps


@njit(cache=True)
def _run(L, gamma, shakes, seed, nbar, delta, prm, nblk):
    """The whole run compiled: (n, V, mass, n_min, steps, sweeps)."""
    xi, nu, n0sq, n1sq, dt = prm[0], prm[1], prm[2], prm[3], prm[4]
    beta, sc, stop2, edt_max = prm[5], prm[6], prm[7], prm[8]
    max_sweeps, max_steps, limited = int(prm[9]), int(prm[10]), prm[11] > 0.0
    np.random.seed(seed)
    n = nbar * (1.0 + delta * (2.0 * np.random.random((L, L)) - 1.0))
    u, h, w = np.zeros((L, L)), np.zeros((L, L)), np.zeros((L, L))
    u2, h2, w2 = np.zeros((L, L)), np.zeros((L, L)), np.zeros((L, L))
    pend_m, pend_r = np.zeros((L, L)), np.zeros((L, L))
    row_pend = np.zeros(L, np.int64)
    work = np.zeros((nblk, _NBUF, L))
    buf, fx, fy = np.zeros((L, L)), np.zeros((L, L)), np.zeros((L, L))
    V, mass, n_min = np.empty(shakes + 1), np.empty(shakes + 1), np.empty(shakes + 1)
    steps, sweeps = np.zeros(shakes, np.int64), np.zeros(shakes, np.int64)
    M = n.sum()
    V[0], mass[0], n_min[0] = ((n * n).sum() / M) ** 3, M, n.min()
    for k in range(1, shakes + 1):
        _launch(n, u, h, w, pend_m, pend_r, row_pend, gamma, xi, n0sq, n1sq)
        _scatter(n, pend_m, pend_r, row_pend)
        nfly = int(w.sum())
        step = 0
        while nfly > 0:
            if step >= max_steps:
                steps[k - 1] = -1
                return n, V[:k], mass[:k], n_min[:k], steps[:k], sweeps[:k]
            nfly = _flight_step(n, u, h, w, u2, h2, w2, pend_m, pend_r, row_pend, work,
                                nu, dt, xi, n0sq, n1sq)
            u, u2 = u2, u
            h, h2 = h2, h
            w, w2 = w2, w
            _scatter(n, pend_m, pend_r, row_pend)
            step += 1
        steps[k - 1] = step
        sweeps[k - 1] = _avalanche(n, buf, fx, fy, beta, sc, stop2, edt_max, limited,
                                     max_sweeps)
        if sweeps[k - 1] < 0:
            return n, V[:k], mass[:k], n_min[:k], steps[:k], sweeps[:k]
        M = n.sum()
        V[k], mass[k], n_min[k] = ((n * n).sum() / M) ** 3, M, n.min()
    return n, V, mass, n_min, steps, sweeps


def _prm(m: Model) -> np.ndarray:
    return np.array([m.xi, m.nu, m.n0sq, m.n1sq, m.dt, m.beta, m.sc, m.stop2,
                     m.eta * m.avalanche_dt, m.max_sweeps,
                     math.ceil(m.max_flight_time / m.dt), m.avalanche == "limited"],
                    dtype=np.float64)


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
        nblk = max(1, min(nthreads, L // 4))  # one row block per thread
        n, V, mass, n_min, steps, sweeps = _run(L, float(gamma), shakes, seed, float(nbar),
                                                float(delta), _prm(m), nblk)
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
    bufs = [np.empty_like(n) for _ in range(3)]
    with _Threads(threads):
        sweeps = _avalanche(n, *bufs, m.beta, m.sc, m.stop2,
                            m.eta * m.avalanche_dt, m.avalanche == "limited", m.max_sweeps)
    if sweeps < 0:
        raise RuntimeError(f"avalanche did not converge in {m.max_sweeps} sweeps")
    return int(sweeps)


def seconds_per_shake(L: int, gamma: float, first: int, last: int, seed: int = 0,
                      threads: int | None = None, **model_params: Any) -> float:
    """Seconds per shake over shakes first+1..last (see `common.seconds_per_shake`)."""
    return common.seconds_per_shake(run, L, gamma, first, last, seed, threads, **model_params)
