"""The model written as a careful physicist writes it in vectorized NumPy.

Whole-array operations only (no Python loop over sites), float64, np.roll
stencils for the periodic lattice. One shake:

* launch: every site rebounds with u_r = alpha(n) gamma; sites with
  Rmax = xi u_r^2 >= 1 fly and redistribute their mass, the others rest;
* flight: classical RK4 with dt = 0.01 on du/dt = nu Lap(u) - 1, dh/dt = u
  until every site rests; a resting site (h = u = 0, it feeds u = 0 into its
  neighbours' Laplacians) lifts off when nu Lap(u) - 1 > 0;
* landing (h < 0 at the end of a step): the landing fraction of the step is
  the root of the cubic Hermite interpolant of h (exact for a ballistic arc)
  and the landing speed is interpolated linearly; the site rebounds with
  u_r = alpha(n) |u|, flies the rest of the step ballistically and
  redistributes its mass, or settles if Rmax = xi u_r^2 < 1;
* hops: all packets of all sites that bounced in a step at once, with
  np.add.at; N = floor(n) + 1 packets, the last one the fractional leftover;
* avalanche: explicit flux-form sweeps with the adaptive pseudo-time step
  of `common.avalanche_dtau` (or tiheap's limited scheme, `Model.avalanche`),
  until every face slope is <= tan(theta_c) (1 + cutoff).

Random numbers come from numpy.random.default_rng(seed): the same model as
tiheap, not the same random stream, so only statistics agree.
NumPy's elementwise operations use one core: `threads` is accepted for a
common API and ignored.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from . import common
from .common import Model


@dataclass
class Result:
    """A finished run: V(k), mass(k) and min n(k) for k = 0..shakes, per-shake
    RK4 steps and avalanche sweeps, and the final layer."""

    V: np.ndarray
    mass: np.ndarray
    n_min: np.ndarray
    steps: np.ndarray
    sweeps: np.ndarray
    n: np.ndarray


def lap(f: np.ndarray) -> np.ndarray:
    """5-point periodic Laplacian."""
    return (np.roll(f, 1, 0) + np.roll(f, -1, 0) + np.roll(f, 1, 1) + np.roll(f, -1, 1)
            - 4.0 * f)


def alpha(n: np.ndarray, m: Model) -> np.ndarray:
    return m.n0sq / (n * n + m.n1sq)


def hop(n: np.ndarray, sites: np.ndarray, rmax: np.ndarray, rng: np.random.Generator) -> int:
    """Redistribute the whole mass of `sites` (flat indices) over hop ranges `rmax`.

    Every site sends floor(n) + 1 packets, one grain each but the last, which
    carries the fractional leftover; each lands at the site plus
    (trunc(R cos phi), trunc(R sin phi)), R uniform in [0, Rmax], phi uniform,
    wrapped periodically. Returns the number of packets.
    """
    L = n.shape[0]
    nf = n.reshape(-1)  # a view: n is C-contiguous
    mass = nf[sites]
    nf[sites] = 0.0  # set aside first: a sender may receive in the same scatter
    whole = np.floor(mass)
    count = whole.astype(np.int64) + 1
    src = np.repeat(sites, count)
    packet = np.ones(src.size)
    packet[np.cumsum(count) - 1] = mass - whole  # exact in float64: mass is conserved
    r = rng.random(src.size) * np.repeat(rmax, count)
    phi = (2.0 * np.pi) * rng.random(src.size)
    di = (r * np.cos(phi)).astype(np.int64)  # astype truncates toward zero
    dj = (r * np.sin(phi)).astype(np.int64)
    dest = ((src // L + di) % L) * L + (src % L + dj) % L
    np.add.at(nf, dest, packet)
    return int(src.size)


def land_fraction(h0: np.ndarray, m0: np.ndarray, h1: np.ndarray,
                  m1: np.ndarray) -> np.ndarray:
    """Root in (0, 1] of the cubic Hermite interpolant through (h0, m0), (h1, m1).

    m = dt u are the slopes in units of the step. h0 >= 0 > h1 brackets a
    root; Newton from the secant guess, falling back to bisection whenever a
    Newton step leaves the bracket, converges in a few iterations (the arc is
    nearly a parabola, which the cubic reproduces exactly).
    """
    a2 = 3.0 * (h1 - h0) - 2.0 * m0 - m1
    a3 = 2.0 * (h0 - h1) + m0 + m1
    lo = np.zeros_like(h0)
    hi = np.ones_like(h0)
    t = h0 / (h0 - h1)
    with np.errstate(divide="ignore", invalid="ignore"):
        for _ in range(8):
            p = ((a3 * t + a2) * t + m0) * t + h0
            above = p >= 0.0
            lo = np.where(above, t, lo)
            hi = np.where(above, hi, t)
            dp = (3.0 * a3 * t + 2.0 * a2) * t + m0
            tn = t - p / dp
            # inclusive bounds (tiheap's rule): a Newton step that has converged
            # onto the bracket's end must not be replaced by a bisection
            t = np.where((tn >= lo) & (tn <= hi), tn, 0.5 * (lo + hi))
    return np.clip(t, 1e-12, 1.0)


def launch(n: np.ndarray, gamma: float, m: Model, rng: np.random.Generator):
    """First bounce at speed gamma everywhere: (h, u, flying)."""
    ur = alpha(n, m) * gamma
    rmax = m.xi * ur * ur
    fly = rmax >= 1.0
    u = np.where(fly, ur, 0.0)
    h = np.zeros_like(n)
    sites = np.flatnonzero(fly)
    hop(n, sites, rmax.reshape(-1)[sites], rng)
    return h, u, fly


def flight_step(n: np.ndarray, h: np.ndarray, u: np.ndarray, fly: np.ndarray, m: Model,
                rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """One RK4 step with landings, bounces and hops; returns (h, u), updates n, fly."""
    dt = m.dt
    k1 = m.nu * lap(u) - 1.0
    fly |= k1 > 0.0  # resting sites (u = 0) that the coupling pulls up lift off
    w = fly.astype(np.float64)  # resting sites keep u = 0 in every stage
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
        th = land_fraction(hf[land], dt * uf[land], h1f[land], dt * u1f[land])
        speed = np.abs(uf[land] + th * (u1f[land] - uf[land]))
        ur = alpha(n.reshape(-1)[land], m) * speed  # n before this step's hops
        rmax = m.xi * ur * ur
        go = rmax >= 1.0
        rest = land[~go]
        fly.reshape(-1)[rest] = False
        h1f[rest] = 0.0
        u1f[rest] = 0.0
        bounce = land[go]
        tau = (1.0 - th[go]) * dt  # the rest of the step, in ballistic flight
        h1f[bounce] = ur[go] * tau - 0.5 * tau * tau
        u1f[bounce] = ur[go] - tau
        if bounce.size:
            hop(n, bounce, rmax[go], rng)
    return h1, u1


def face_slopes2(n: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(gx, s2x, gy, s2y): the normal difference and squared slope |grad n|^2 on
    the x-faces (i,j)|(i+1,j) and the y-faces (i,j)|(i,j+1); the transverse
    gradient at a face is the average of the central differences of its cells."""
    gx = np.roll(n, -1, 0) - n
    gy = np.roll(n, -1, 1) - n
    dx = np.roll(n, -1, 0) - np.roll(n, 1, 0)
    dy = np.roll(n, -1, 1) - np.roll(n, 1, 1)
    gtx = 0.25 * (dy + np.roll(dy, -1, 0))
    gty = 0.25 * (dx + np.roll(dx, -1, 1))
    return gx, gx * gx + gtx * gtx, gy, gy * gy + gty * gty


def avalanche(n: np.ndarray, m: Model | None = None, **model_params: Any) -> int:
    """Relax n in place until every face slope is <= tan(theta_c)(1 + cutoff);
    returns the number of sweeps.

    Explicit sweeps of dn/dtau = -div J, J = -eta (beta s^2 - 1) grad n on
    faces steeper than tan(theta_c): each face flux is added to one cell and
    subtracted from the other (mass conserved to rounding). With the default
    "adaptive" scheme the step comes from the current steepest face
    (`common.avalanche_dtau`), which also keeps n >= 0; "limited" is
    tiheap's scheme (see `Model`).
    """
    m = m or Model.of(model_params)
    limited = m.avalanche == "limited"
    sweeps = 0
    while True:
        gx, s2x, gy, s2y = face_slopes2(n)
        s2max = max(s2x.max(), s2y.max())
        if s2max <= m.stop2:
            return sweeps
        if sweeps >= m.max_sweeps:
            raise RuntimeError(f"avalanche did not converge in {m.max_sweeps} sweeps")
        edt = common.avalanche_dtau(s2max, m)
        cx = edt * (m.beta * s2x - 1.0)  # fraction of the difference moved per sweep
        cy = edt * (m.beta * s2y - 1.0)
        if limited:  # no face moves more than halfway to the angle of repose
            cx = np.minimum(cx, 0.25 * (1.0 - m.sc / np.sqrt(np.maximum(s2x, m.sc2))))
            cy = np.minimum(cy, 0.25 * (1.0 - m.sc / np.sqrt(np.maximum(s2y, m.sc2))))
        fx = np.where(s2x > m.sc2, cx * gx, 0.0)  # into (i,j) from (i+1,j)
        fy = np.where(s2y > m.sc2, cy * gy, 0.0)
        n += (fx - np.roll(fx, 1, 0)) + (fy - np.roll(fy, 1, 1))
        sweeps += 1


def shake(n: np.ndarray, gamma: float, m: Model, rng: np.random.Generator) -> tuple[int, int]:
    """One shake in place: launch, flight until every site rests, avalanche.
    Returns (RK4 steps, avalanche sweeps)."""
    h, u, fly = launch(n, gamma, m, rng)
    steps = 0
    max_steps = int(np.ceil(m.max_flight_time / m.dt))
    while fly.any():
        if steps >= max_steps:
            raise RuntimeError(f"flight lasted longer than max_flight_time = {m.max_flight_time}")
        h, u = flight_step(n, h, u, fly, m, rng)
        steps += 1
    return steps, avalanche(n, m)


def simulate(L: int, gamma: float, shakes: int, seed: int = 0, nbar: float = 1.0,
             delta: float = 0.1, threads: int | None = None, **model_params: Any) -> Result:
    """A whole run from the initial layer; see `Result`."""
    common.check_args(L, gamma, shakes, nbar, delta)
    m = Model.of(model_params)
    rng = np.random.default_rng(seed)
    n = common.initial_layer(rng.random, L, nbar, delta)
    V, mass, n_min = (np.empty(shakes + 1) for _ in range(3))
    steps, sweeps = (np.zeros(shakes, np.int64) for _ in range(2))
    V[0], mass[0], n_min[0] = common.volume(n), n.sum(), n.min()
    for k in range(1, shakes + 1):
        steps[k - 1], sweeps[k - 1] = shake(n, gamma, m, rng)
        V[k], mass[k], n_min[k] = common.volume(n), n.sum(), n.min()
    return Result(V=V, mass=mass, n_min=n_min, steps=steps, sweeps=sweeps, n=n)


def run(L: int, gamma: float, shakes: int, seed: int = 0, nbar: float = 1.0,
        delta: float = 0.1, threads: int | None = None, **model_params: Any) -> np.ndarray:
    """Heaplet volume V(k), k = 0..shakes (k = 0: the initial layer)."""
    return simulate(L, gamma, shakes, seed, nbar, delta, threads, **model_params).V


def seconds_per_shake(L: int, gamma: float, first: int, last: int, seed: int = 0,
                      threads: int | None = None, repeats: int = 1,
                      **model_params: Any) -> float:
    """Seconds per shake over shakes first+1..last (see `common.seconds_per_shake`)."""
    return common.seconds_per_shake(run, L, gamma, first, last, seed, threads, repeats,
                                    **model_params)
