"""An instrumented float64 copy of tiheap.baselines.numpy_script (same model,
same arithmetic) with switchable random numbers, for the offset investigation.

rng="default": numpy.random.default_rng(seed) exactly as numpy_script (initial
    layer, then per hop call R then phi); the V series equals numpy_script's
    bit for bit (checked by check_m64.py).
rng="hash": tiheap's counter-based hash (docs/model.md "Random numbers"):
    the initial layer is tiheap's (float32 formula, rounded to quanta) and
    every packet draws R and its direction by rejection in the unit disk from
    the same hash keys (seed, shake, site, bounce, packet) as tiheap. The
    flight, bounces and avalanche stay float64 (as numpy_script). This is a
    float64 twin of tiheap: it differs only in float32 vs float64 arithmetic
    and the mass quanta.

Per-shake statistics are returned (bounces, hops, flight time, steps, sweeps,
ln V before and after the avalanche, mass moved by hops).
"""
from __future__ import annotations

import numpy as np

from tiheap.baselines import numpy_script as ns
from tiheap.baselines.common import Model

U32 = np.uint32
GOLDEN = U32(0x9E3779B9)
Q = 65536


def lowbias32(x):
    x = np.asarray(x, dtype=U32).copy()
    with np.errstate(over="ignore"):
        x ^= x >> U32(16)
        x *= U32(0x7FEB352D)
        x ^= x >> U32(15)
        x *= U32(0x846CA68B)
        x ^= x >> U32(16)
    return x


def combine(h, x):
    with np.errstate(over="ignore"):
        return lowbias32((np.asarray(h, dtype=U32) ^ np.asarray(x, dtype=U32)) + GOLDEN)


def key(seed, stream):
    return combine(lowbias32(U32(seed)), U32(stream))


def u01(h):
    return (np.asarray(h, dtype=U32) >> U32(8)).astype(np.float64) * 2.0 ** -24


def hash_init(seed, L, nbar=1.0, delta=0.1):
    """tiheap's initial layer in grains (float64 of the quanta)."""
    F = np.float32
    x = u01(combine(key(seed, 1), np.arange(L * L, dtype=U32))).astype(F)
    n = F(nbar) * (F(1.0) + F(delta) * (F(2.0) * x - F(1.0)))
    q = np.floor(n * F(Q) + F(0.5)).astype(np.int64)
    return (q.astype(np.float64) / Q).reshape(L, L)


def hash_directions(kp):
    """(R fraction, cos, sin) for packet keys kp, tiheap's draws (float64 of the
    exact u01 values; direction normalised in float64)."""
    r = u01(combine(kp, 0))
    cx = np.ones(kp.size)
    cy = np.zeros(kp.size)
    todo = np.arange(kp.size)
    for a in range(64):
        if todo.size == 0:
            break
        k = kp[todo]
        x = 2.0 * u01(combine(k, 2 * a + 1)) - 1.0
        y = 2.0 * u01(combine(k, 2 * a + 2)) - 1.0
        r2 = x * x + y * y
        ok = (r2 > 0.0) & (r2 <= 1.0)
        rr = np.sqrt(r2[ok])
        cx[todo[ok]] = x[ok] / rr
        cy[todo[ok]] = y[ok] / rr
        todo = todo[~ok]
    return r, cx, cy


class Model64:
    def __init__(self, L, gamma, seed, rng="default", avalanche="limited", nbar=1.0,
                 delta=0.1, init=None, **model_params):
        """`rng` chooses the hop random numbers; `init` (default: the same as
        `rng`) the initial layer, so the two can be swapped separately."""
        init = init or rng
        if rng not in ("default", "hash") or init not in ("default", "hash"):
            raise ValueError((rng, init))
        self.L, self.gamma, self.seed, self.mode = L, gamma, seed, rng
        self.m = Model.of(dict(avalanche=avalanche, **model_params))
        self.rng = np.random.default_rng(seed)
        if init == "default":
            self.n = ns.common.initial_layer(self.rng.random, L, nbar, delta)
        else:
            self.n = hash_init(seed, L, nbar, delta)
        self.hop_base = key(seed, 2)
        self.k = 0

    # ---- hops ---------------------------------------------------------
    def hop(self, sites, rmax):
        L = self.L
        nf = self.n.reshape(-1)
        mass = nf[sites].copy()
        nf[sites] = 0.0
        whole = np.floor(mass)
        count = whole.astype(np.int64) + 1
        src = np.repeat(sites, count)
        packet = np.ones(src.size)
        last = np.cumsum(count) - 1
        packet[last] = mass - whole
        rm = np.repeat(rmax, count)
        if self.mode == "default":
            r = self.rng.random(src.size) * rm
            phi = (2.0 * np.pi) * self.rng.random(src.size)
            dx, dy = r * np.cos(phi), r * np.sin(phi)
        else:
            b = np.repeat(self.nbounce[sites] - 1, count)  # index of this bounce
            p = np.arange(src.size) - np.repeat(last - count + 1, count)
            kk = combine(combine(self.shake_key, src.astype(U32)), b.astype(U32))
            kp = combine(kk, p.astype(U32))
            fr, cx, cy = hash_directions(kp)
            r = fr * rm
            dx, dy = r * cx, r * cy
        di = dx.astype(np.int64)
        dj = dy.astype(np.int64)
        dest = ((src // L + di) % L) * L + (src % L + dj) % L
        np.add.at(nf, dest, packet)
        moved = (di != 0) | (dj != 0)
        live = packet > 0
        self.st["hops"] += int(np.count_nonzero(moved & live))
        self.st["hop_mass"] += float(packet[moved].sum())
        self.st["bounces"] += int(sites.size)
        self.st["hop_r2"] += float((packet * (di * di + dj * dj))[live].sum())

    # ---- one shake ----------------------------------------------------
    def shake(self):
        m, n = self.m, self.n
        self.k += 1
        self.st = dict(bounces=0, hops=0, hop_mass=0.0, hop_r2=0.0, flight_time=0.0,
                       steps=0, sweeps=0, settles=0)
        L = self.L
        self.nbounce = np.zeros(L * L, np.int64)
        if self.mode == "hash":
            self.shake_key = combine(self.hop_base, U32(self.k))
        ur = ns.alpha(n, m) * self.gamma
        rmax = m.xi * ur * ur
        fly = rmax >= 1.0
        u = np.where(fly, ur, 0.0)
        h = np.zeros_like(n)
        sites = np.flatnonzero(fly)
        self.nbounce[sites] += 1
        self.hop(sites, rmax.reshape(-1)[sites])
        steps = 0
        while fly.any():
            h, u = self.flight_step(h, u, fly, steps)
            steps += 1
        self.st["steps"] = steps
        self.st["lnV_pre"] = float(np.log(ns.common.volume(n)))
        self.st["sweeps"] = ns.avalanche(n, m)
        self.st["lnV"] = float(np.log(ns.common.volume(n)))
        return self.st

    def flight_step(self, h, u, fly, step):
        m, n = self.m, self.n
        dt = m.dt
        # numpy_script's RK4 step line for line (the duplicates tool pairs the two):
        # this copy differs only in the statistics it keeps and its random numbers.
        lap = ns.lap
        k1 = m.nu * lap(u) - 1.0
        fly |= k1 > 0.0
        w = fly.astype(np.float64)
        ua = w * (u + 0.5 * dt * k1)
        k2 = m.nu * lap(ua) - 1.0
        ub = w * (u + 0.5 * dt * k2)
        k3 = m.nu * lap(ub) - 1.0
        uc = w * (u + dt * k3)
        k4 = m.nu * lap(uc) - 1.0
        u1 = w * (u + (dt / 6.0) * (k1 + 2.0 * (k2 + k3) + k4))
        h1 = w * (h + (dt / 6.0) * (u + 2.0 * (ua + ub) + uc))
        land = np.flatnonzero(h1 < 0.0)
        if land.size:
            hf, uf, h1f, u1f = h.reshape(-1), u.reshape(-1), h1.reshape(-1), u1.reshape(-1)
            th = ns.land_fraction(hf[land], dt * uf[land], h1f[land], dt * u1f[land])
            speed = np.abs(uf[land] + th * (u1f[land] - uf[land]))
            ur = ns.alpha(n.reshape(-1)[land], m) * speed
            rmax = m.xi * ur * ur
            go = rmax >= 1.0
            rest = land[~go]
            if rest.size:
                self.st["flight_time"] = max(self.st["flight_time"],
                                             float(((step + th[~go]) * dt).max()))
                self.st["settles"] += int(rest.size)
            fly.reshape(-1)[rest] = False
            h1f[rest] = 0.0
            u1f[rest] = 0.0
            bounce = land[go]
            tau = (1.0 - th[go]) * dt
            h1f[bounce] = ur[go] * tau - 0.5 * tau * tau
            u1f[bounce] = ur[go] - tau
            if bounce.size:
                self.nbounce[bounce] += 1
                self.hop(bounce, rmax[go])
        return h1, u1
