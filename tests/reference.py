"""A slow, plain NumPy implementation of docs/model.md ("Numerical method").

This file is written from the document, not from the kernels: it is what the
Taichi code is tested against (tests/test_reference.py). It favours being
obviously right over being fast; lattices up to L ~ 16 are fine.

Conventions that make it bit-compatible with the float32 Taichi kernels:

* every float is an ``np.float32`` scalar or array and every constant is
  wrapped in ``F(...)``, so no operation is ever done in float64;
* elementwise NumPy float32 operations are single IEEE operations (no fused
  multiply-adds), evaluated in the order written in the document;
* hashes are computed on Python ints masked to 32 bits (wrapping uint32);
* mass is an exact integer count of quanta (2^16 per grain).

Where the document leaves an evaluation order open (it does not spell out
``xi u_r^2``, the ballistic ``u_r tau - tau^2/2`` or the Hermite basis), the
obvious left-to-right reading is used and marked "order:" below.

Scalar parameters reach the kernels as float32 kernel arguments converted
from the float64 ``Params`` values (round to nearest); derived numbers
(beta, 3 beta, tan^2(theta_c), the squared stop slope, eta * avalanche_dt, the most
RK4 steps of a flight) are formed in float64 first (docs/model.md,
"Parameters as the kernels see them"). `kernel_args` derives them here from
the parameters themselves, not from tiheap's ``KernelArgs.of`` or the
derived properties of ``Params``, so that a wrong derivation there cannot
pass bit for bit; tests/test_reference.py checks that the two agree.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from tiheap.params import QUANTA_PER_GRAIN

F = np.float32
MASK32 = 0xFFFFFFFF
Q = QUANTA_PER_GRAIN
INV_Q = F(1.0 / QUANTA_PER_GRAIN)  # exact power of two
STREAM_INIT = 1
STREAM_HOP = 2
GOLDEN = 0x9E3779B9
MAX_ATTEMPTS = 64
NEWTON_STEPS = 8


# ---- random numbers --------------------------------------------------------


def lowbias32(x: int) -> int:
    """Chris Wellons' lowbias32 on a uint32 (Python int, wrapping arithmetic)."""
    x &= MASK32
    x ^= x >> 16
    x = (x * 0x7FEB352D) & MASK32
    x ^= x >> 15
    x = (x * 0x846CA68B) & MASK32
    x ^= x >> 16
    return x


def combine(h: int, x: int) -> int:
    """combine(h, x) = lowbias32((h ^ x) + 0x9e3779b9)."""
    return lowbias32(((h & MASK32) ^ (x & MASK32)) + GOLDEN)


def key(seed: int, stream: int) -> int:
    return combine(lowbias32(seed), stream)


def u01(h: int) -> np.float32:
    """(h >> 8) * 2^-24: a float32 in [0, 1), exact."""
    return F((h & MASK32) >> 8) * F(2.0**-24)


# ---- parameters as the kernels see them -------------------------------------


@dataclass(frozen=True)
class Args:
    """The scalars of a run as the kernels see them (the fields of tiheap's
    KernelArgs, which `kernel_args` must equal)."""

    L: int
    seed: int
    nbar: np.float32
    delta: np.float32
    gamma: np.float32
    xi: np.float32
    n0sq: np.float32
    n1sq: np.float32
    nu: np.float32
    dt: np.float32
    dt3: np.float32  # dt / 3, the float32 division (docs/model.md, Flight)
    sc2: np.float32
    stop2: np.float32
    beta: np.float32
    beta3: np.float32
    edt: np.float32
    max_sweeps: int
    max_steps: int
    hop_nearest: bool
    launch_hops: bool


def kernel_args(p) -> Args:
    """docs/model.md's derived numbers of the parameters `p`: each formed in
    float64 from the parameters themselves, then rounded once to float32."""
    tan_c = math.tan(float(p.theta_c))  # sc = tan(theta_c)
    return Args(
        L=int(p.L), seed=int(p.seed),
        nbar=F(p.nbar), delta=F(p.delta), gamma=F(p.gamma), xi=F(p.xi),
        n0sq=F(p.n0sq), n1sq=F(p.n1sq), nu=F(p.nu), dt=F(p.dt), dt3=F(p.dt) / F(3.0),
        sc2=F(tan_c ** 2),  # flux where s^2 > tan^2(theta_c)
        stop2=F((tan_c * (1.0 + float(p.cutoff))) ** 2),  # (sc (1 + cutoff))^2
        beta=F(1.0 / tan_c ** 2),  # beta = 1 / tan^2(theta_c)
        beta3=F(3.0 * (1.0 / tan_c ** 2)),  # 3 beta
        edt=F(float(p.eta) * float(p.avalanche_dt)),  # eta dtau
        max_sweeps=int(p.max_sweeps),
        max_steps=math.ceil(float(p.max_flight_time) / float(p.dt)),
        hop_nearest=p.hop_rounding == "nearest", launch_hops=bool(p.launch_hops),
    )


def step_args(p) -> tuple:
    """The scalars of the flight step kernels, in their order: (dt, dt / 3, nu, xi,
    n0sq, n1sq), each float32; dt / 3 is the float32 division (docs/model.md)."""
    a = _args(p)
    return (a.dt, a.dt3, a.nu, a.xi, a.n0sq, a.n1sq)


def _args(p):
    """The kernel scalars of parameters `p` (`kernel_args`), or `p` itself
    when it holds them already (an `Args` or tiheap's KernelArgs)."""
    return p if hasattr(p, "stop2") else kernel_args(p)


def alpha(n: np.float32, a: Args) -> np.float32:
    """Restitution alpha(n) = n0sq / (n^2 + n1sq), float32."""
    return a.n0sq / (n * n + a.n1sq)


def n_of(q) -> np.float32:
    """Density in grains (float32) of an integer number of quanta."""
    return F(q) * INV_Q


# ---- initial layer ----------------------------------------------------------


def init_layer(p) -> np.ndarray:
    """Initial quanta, integers only: lo + floor(x24 (hi - lo) / 2^24), where lo and
    hi are the quanta nearest nbar (1 - delta) and nbar (1 + delta) (float64,
    halves up) and x24 the top 24 bits of the site's hash."""
    a = _args(p)
    L = a.L
    lo = math.floor(float(p.nbar) * (1.0 - float(p.delta)) * Q + 0.5)
    hi = math.floor(float(p.nbar) * (1.0 + float(p.delta)) * Q + 0.5)
    k = key(a.seed, STREAM_INIT)
    nq = np.zeros((L, L), dtype=np.int64)
    for i in range(L):
        for j in range(L):
            x24 = combine(k, i * L + j) >> 8
            nq[i, j] = lo + (x24 * (hi - lo)) // (1 << 24)  # Python ints: exact
    return nq


# ---- hopping ----------------------------------------------------------------


def hop_key(seed: int, shake: int, site: int, bounce: int) -> int:
    """K = combine(combine(combine(key(seed, 2), k), s), b)."""
    return combine(combine(combine(key(seed, STREAM_HOP), shake), site), bounce)


def round_nearest(x: np.float32) -> int:
    """x (float32) rounded to the nearest integer, halves away from zero
    (hop_rounding = "nearest"). Formed from trunc(x): x - trunc(x) is exact in
    float32, so no x + 0.5 rounds first."""
    t = int(x)
    f = F(x) - F(t)
    return t + 1 if f >= F(0.5) else t - 1 if f <= F(-0.5) else t


def packet_displacement(kp: int, rmax: np.float32, nearest: bool = False) -> tuple[int, int]:
    """(trunc(R cos phi), trunc(R sin phi)) of the packet with key Kp; with
    `nearest`, each component rounded to the nearest integer instead."""
    r = u01(combine(kp, 0)) * F(rmax)
    cx, cy = F(1.0), F(0.0)
    for att in range(MAX_ATTEMPTS):
        x = F(2.0) * u01(combine(kp, 2 * att + 1)) - F(1.0)
        y = F(2.0) * u01(combine(kp, 2 * att + 2)) - F(1.0)
        r2 = x * x + y * y
        if F(0.0) < r2 <= F(1.0):
            rr = np.sqrt(r2)
            cx, cy = x / rr, y / rr
            break
    dx, dy = r * cx, r * cy
    if nearest:
        return round_nearest(dx), round_nearest(dy)
    return int(dx), int(dy)  # int() truncates toward zero


def packets(mass_q: int) -> list[int]:
    """Masses (quanta) of the N = floor(n) + 1 packets; zero-mass ones kept."""
    npk = mass_q // Q + 1
    return [Q] * (npk - 1) + [mass_q - (npk - 1) * Q]


def scatter_site(nq: np.ndarray, i: int, j: int, mass_q: int, rmax: np.float32, K: int,
                 nearest: bool = False) -> int:
    """Add the packets of site (i, j) (key K) to nq in place; return its hop count
    (packets displaced by at least one site: landed elsewhere or wrapped around).
    `nearest`: hop_rounding = "nearest"."""
    L = nq.shape[0]
    hops = 0
    for pidx, m in enumerate(packets(mass_q)):
        if m == 0:
            continue  # packets of zero mass are not drawn
        di, dj = packet_displacement(combine(K, pidx), rmax, nearest)
        nq[(i + di) % L, (j + dj) % L] += m
        if di != 0 or dj != 0:
            hops += 1
    return hops


# ---- flight -----------------------------------------------------------------


def laplacian(f: np.ndarray) -> np.ndarray:
    """Lap(f)_ij = (((f[i+1,j] + f[i-1,j]) + f[i,j+1]) + f[i,j-1]) - 4 f[i,j], periodic."""
    f = f.astype(np.float32)
    return (((np.roll(f, -1, 0) + np.roll(f, 1, 0)) + np.roll(f, -1, 1))
            + np.roll(f, 1, 1)) - F(4.0) * f


def land_fraction(h0, m0, h1, m1) -> np.float32:
    """Root in (0, 1] of the Hermite cubic h0 + m0 t + a2 t^2 + a3 t^3 (h0 >= 0 > h1):
    safeguarded Newton from the secant root, NEWTON_STEPS steps; a step outside
    the bracket kept by the cubic's sign is replaced by bisection. Order: as written."""
    two, three = F(2.0), F(3.0)
    a2 = (three * (h1 - h0) - two * m0) - m1
    a3 = (two * (h0 - h1) + m0) + m1
    lo, hi = F(0.0), F(1.0)
    t = h0 / (h0 - h1)
    for _ in range(NEWTON_STEPS):
        p = ((a3 * t + a2) * t + m0) * t + h0
        if p >= F(0.0):
            lo = t
        else:
            hi = t
        dp = ((three * a3) * t + two * a2) * t + m0
        tn = t - p / dp if dp != F(0.0) else F(-1.0)
        t = tn if lo <= tn <= hi else F(0.5) * (lo + hi)
    return min(max(t, F(1e-12)), F(1.0))


@dataclass
class Stats:
    bounces: int = 0  # rebounds that set mass aside (launch included unless launch_hops off)
    hops: int = 0  # packets that landed on another site
    t_settle: np.float32 = F(0.0)  # time of the last settling
    rmax_max: np.float32 = F(0.0)
    steps: int = 0  # RK4 steps until nothing flies
    sweeps: int = 0
    liftoffs: int = 0  # resting sites pulled into flight by the coupling
    settles: int = 0  # impacts with Rmax < 1 (launch included)


class Layer:
    """The state of one shake in progress."""

    def __init__(self, nq: np.ndarray, p) -> None:
        self.a = _args(p)
        L = self.a.L
        self.nq = np.array(nq, dtype=np.int64)
        assert self.nq.shape == (L, L)
        self.h = np.zeros((L, L), np.float32)
        self.u = np.zeros((L, L), np.float32)
        self.flying = np.zeros((L, L), bool)
        self.nbounce = np.zeros((L, L), np.int64)
        self.pending = np.zeros((L, L), np.int64)
        self.rmax = np.zeros((L, L), np.float32)
        self.stats = Stats()

    def bounce(self, i: int, j: int, speed, tau, t_event, hops: bool = True) -> None:
        """Impact with `speed`; `hops` False (a launch with launch_hops off): the
        site rebounds (or settles) as usual but keeps its mass, and the rebound
        is not counted as a bounce nor in rmax_max; it still uses bounce index 0."""
        a = self.a
        ur = alpha(n_of(self.nq[i, j]), a) * speed  # n before the bounce
        rmax = a.xi * ur * ur  # order: (xi u_r) u_r
        if rmax < F(1.0):
            self.flying[i, j] = False
            self.h[i, j] = F(0.0)
            self.u[i, j] = F(0.0)
            self.stats.t_settle = max(self.stats.t_settle, F(t_event))
            self.stats.settles += 1
        else:
            self.flying[i, j] = True
            self.h[i, j] = ur * tau - F(0.5) * tau * tau  # order: u_r tau - (tau/2) tau
            self.u[i, j] = ur - tau
            self.nbounce[i, j] += 1
            if hops:
                self.pending[i, j] = self.nq[i, j]
                self.nq[i, j] = 0
                self.rmax[i, j] = rmax
                self.stats.bounces += 1
                self.stats.rmax_max = max(self.stats.rmax_max, rmax)

    def scatter(self, shake: int) -> None:
        """Redistribute every set-aside mass (integer additions: order is irrelevant)."""
        a = self.a
        L = a.L
        for i in range(L):
            for j in range(L):
                m = int(self.pending[i, j])
                if m > 0:
                    K = hop_key(a.seed, shake, i * L + j, int(self.nbounce[i, j]) - 1)
                    self.stats.hops += scatter_site(self.nq, i, j, m, self.rmax[i, j], K,
                                                    a.hop_nearest)
                    self.pending[i, j] = 0

    def launch(self, shake: int) -> None:
        a = self.a
        self.stats = Stats()
        self.h[:] = 0.0
        self.u[:] = 0.0
        self.flying[:] = False
        self.nbounce[:] = 0
        self.pending[:] = 0
        for i in range(a.L):
            for j in range(a.L):
                self.bounce(i, j, a.gamma, F(0.0), F(0.0), hops=a.launch_hops)
        self.scatter(shake)

    def step(self, step: int, shake: int) -> None:
        """One RK4 step with index `step` (t = step dt)."""
        a = self.a
        nu, dt = a.nu, a.dt
        # RK4 in its nested form (exact for this affine system with the step's
        # flying set fixed): v1 = u + dt/4 f(u), v2 = u + dt/3 f(v1),
        # v3 = u + dt/2 f(v2), u1 = u + dt f(v3), h1 = h + dt v3.
        q1, q2, q3 = dt * F(0.25), a.dt3, dt * F(0.5)
        one = F(1.0)
        u, h = self.u, self.h
        # 1. Lift-off of resting sites that the coupling pulls up.
        k1 = nu * laplacian(u) - one
        lift = (~self.flying) & (k1 > F(0.0))
        self.stats.liftoffs += int(np.count_nonzero(lift))
        self.flying |= lift
        fl = self.flying
        zero = np.float32(0.0)
        # 2. The stages; resting sites have v = 0 in every stage.
        v1 = np.where(fl, u + q1 * k1, zero)
        v2 = np.where(fl, u + q2 * (nu * laplacian(v1) - one), zero)
        v3 = np.where(fl, u + q3 * (nu * laplacian(v2) - one), zero)
        k4 = nu * laplacian(v3) - one
        u1 = u + dt * k4
        h1 = h + dt * v3
        # 3-4. Update, landing and bounce, site by site.
        for i, j in zip(*np.nonzero(fl), strict=True):
            u0, h0 = u[i, j], h[i, j]
            if h1[i, j] < F(0.0):
                th = land_fraction(h0, dt * u0, h1[i, j], dt * u1[i, j])
                u_land = u0 + th * (u1[i, j] - u0)
                t_event = (F(step) + th) * dt
                self.bounce(i, j, abs(u_land), (one - th) * dt, t_event)
            else:
                u[i, j] = u1[i, j]
                h[i, j] = h1[i, j]
        # 5. Scatter the set-aside masses.
        self.scatter(shake)

    def fly(self, shake: int) -> None:
        """Steps until no site flies."""
        step = 0
        while self.flying.any():
            if step >= self.a.max_steps:
                raise RuntimeError("reference flight exceeded max_flight_time")
            self.step(step, shake)
            step += 1
        self.stats.steps = step


# ---- avalanche --------------------------------------------------------------


def face_slopes2(nq: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """s^2 on the x-faces ((i,j)|(i+1,j)) and y-faces ((i,j)|(i,j+1)), float32."""
    n = nq.astype(np.float32) * INV_Q
    xp = np.roll(n, -1, 0)  # n[i+1, j]
    yp = np.roll(n, -1, 1)  # n[i, j+1]
    # x-face: g across, gt from the y-differences of both cells.
    g = xp - n
    gt = ((np.roll(n, -1, 1) - np.roll(n, 1, 1)) + (np.roll(xp, -1, 1) - np.roll(xp, 1, 1))) \
        * F(0.25)
    sx = g * g + gt * gt
    g = yp - n
    gt = ((np.roll(n, -1, 0) - np.roll(n, 1, 0)) + (np.roll(yp, -1, 0) - np.roll(yp, 1, 0))) \
        * F(0.25)
    sy = g * g + gt * gt
    return sx, sy


def face_quanta(dq: np.ndarray, s2: np.ndarray, edt: np.float32, a: Args) -> np.ndarray:
    """Quanta moved toward the lower cell where s^2 > tan^2(theta_c):
    sign(dq) min(round(c |dq|), |dq| // 4), c = min(edt (beta s^2 - 1), 1/4),
    round(x) = (trunc(2 x) + 1) // 2 with 2 x = c (|dq| 2) in float32."""
    adq = np.abs(dq)
    c = np.minimum(edt * (a.beta * s2 - F(1.0)), F(0.25))
    x2 = c * (adq.astype(np.float32) * F(2.0))
    q = (np.trunc(x2).astype(np.int64) + 1) // 2
    q = np.minimum(q, adq // 4)
    q = np.where(dq < 0, -q, q)
    return np.where(s2 > a.sc2, q, 0)


def step_of(m2: np.float32, a: Args) -> np.float32:
    """eta dtau of a sweep whose previous input's steepest s^2 is m2:
    2 eta avalanche_dt / max(3 beta m2 - 1, 2)."""
    return (a.edt + a.edt) / max(a.beta3 * F(m2) - F(1.0), F(2.0))


def steepest2(nq: np.ndarray, slopes=None) -> np.float32:
    """The largest squared face slope of the lattice (of `slopes`, its
    face_slopes2, when given)."""
    sx, sy = slopes if slopes is not None else face_slopes2(nq)
    return F(max(sx.max(), sy.max()))


def count_steep(nq: np.ndarray, p) -> int:
    a = _args(p)
    sx, sy = face_slopes2(nq)
    return int(np.count_nonzero(sx > a.stop2) + np.count_nonzero(sy > a.stop2))


def sweep(nq: np.ndarray, p, m2_before: np.float32) -> tuple[np.ndarray, bool, np.float32]:
    """One Jacobi sweep in flux form whose step follows `m2_before`, the steepest
    s^2 of the previous sweep's input; (new quanta, whether it was active, the
    steepest s^2 of this input)."""
    a = _args(p)
    sx, sy = face_slopes2(nq)
    m2 = steepest2(nq, (sx, sy))
    if not m2 > a.stop2:
        return nq.copy(), False, m2
    edt = step_of(m2_before, a)
    fx = face_quanta(np.roll(nq, -1, 0) - nq, sx, edt, a)  # from (i+1,j) into (i,j)
    fy = face_quanta(np.roll(nq, -1, 1) - nq, sy, edt, a)  # from (i,j+1) into (i,j)
    gain = (fx - np.roll(fx, 1, 0)) + (fy - np.roll(fy, 1, 1))
    return nq + gain, True, m2


def avalanche(nq: np.ndarray, p) -> tuple[np.ndarray, int]:
    """Sweeps until no face is steeper than the stop slope; (quanta, sweeps done).
    Sweep 0 steps from its own input's steepest slope, every later one from
    its predecessor's input."""
    a = _args(p)
    nq = np.array(nq, dtype=np.int64)
    m2_before = steepest2(nq)
    sweeps = 0
    while True:
        nq, active, m2_before = sweep(nq, a, m2_before)
        if not active:
            return nq, sweeps
        sweeps += 1
        if sweeps > a.max_sweeps:
            raise RuntimeError("reference avalanche did not converge")


# ---- a whole shake and the observables ---------------------------------------


def shake(nq: np.ndarray, p, k: int) -> tuple[np.ndarray, Stats]:
    """Shake number k (k = 1 first): launch, flight and bounces, avalanche."""
    layer = Layer(nq, p)
    layer.launch(k)
    layer.fly(k)
    out, sweeps = avalanche(layer.nq, layer.a)
    layer.stats.sweeps = sweeps
    return out, layer.stats


def flight_phase(nq: np.ndarray, p, k: int) -> Layer:
    """Launch and flight only (the state the avalanche starts from)."""
    layer = Layer(nq, p)
    layer.launch(k)
    layer.fly(k)
    return layer


def heaplet_length(nq: np.ndarray) -> float:
    """l = sum n^2 / sum n, rows summed serially in float64, then rows by NumPy."""
    nq = np.asarray(nq)
    mass_rows, n2_rows = [], []
    for row in nq:
        m = 0.0
        n2 = 0.0
        for q in row:
            m += float(q)
            nf = float(q) * 2.0**-16
            n2 += nf * nf
        mass_rows.append(m)
        n2_rows.append(n2)
    mass = float(np.array(mass_rows).sum()) / QUANTA_PER_GRAIN
    return float(np.array(n2_rows).sum()) / mass if mass > 0 else 0.0


def heaplet_volume(nq: np.ndarray) -> float:
    return heaplet_length(nq) ** 3
