"""Bounce and redistribution (hopping) of a site's grains.

A site that lands with speed |u| rebounds with u_r = alpha(n) |u|. If its hop
range Rmax = xi u_r^2 is below one lattice spacing it settles; otherwise its
whole mass leaves it at once and is scattered in N = floor(n) + 1 packets:
N - 1 whole grains, then the leftover.

The packets are added (integer atomics, which commute) to a scatter buffer
that nothing reads during the pass that fills it; the flight folds that
buffer into the density in the next step, before any bounce of that step
reads a density. So a bounce sees every hop of the earlier steps and none of
its own step, whatever the thread scheduling.

Two model options (Params.hop_rounding, Params.launch_hops) are read from the
State's 0-d fields `hop_nearest` and `launch_still` (zero: MODEL.md's reading,
bit for bit the code before the options existed).
"""

import taichi as ti

from ..params import QUANTA_PER_GRAIN
from . import rng

Q = QUANTA_PER_GRAIN
INV_Q = 1.0 / QUANTA_PER_GRAIN  # grains per quantum (a power of two: exact)
MAX_ATTEMPTS = 64  # rejection-sampling attempts for a direction (P(fail) ~ 1e-43)


@ti.func
def shake_key(s: ti.template(), r: ti.i32, shake: ti.i32) -> ti.u32:
    """The part of replica r's hop keys common to its whole shake (set once per
    shake in `s.hop_key`, not hashed again at every bounce)."""
    return rng.combine(rng.key(s.seed[r], ti.u32(rng.STREAM_HOP)), ti.cast(shake, ti.u32))


@ti.func
def _raise_to(f: ti.template(), r: ti.i32, x: ti.template()):
    """f[r] = max(f[r], x). The plain read first skips the atomic (a compare-and-swap
    loop for floats) when x is no larger: values only grow, so a stale read
    only ever lets an atomic through."""
    if x > f[r]:
        ti.atomic_max(f[r], x)


@ti.func
def alpha(n: ti.f32, n0sq: ti.f32, n1sq: ti.f32) -> ti.f32:
    return n0sq / (n * n + n1sq)


@ti.func
def rebound(s: ti.template(), r: ti.i32, i: ti.i32, j: ti.i32, speed: ti.f32, tau: ti.f32,
            t_event: ti.f32, step: ti.i32, xi: ti.f32, n0sq: ti.f32,
            n1sq: ti.f32, uo: ti.template(), ho: ti.template(), fo: ti.template(),
            target: ti.template()) -> ti.i32:
    """Site (i, j) of replica r hits the plate with `speed` at time `t_event`, in RK4 step
    `step` (-1: the launch); writes its new u, h and flying flag to `uo`, `ho`, `fo`
    and scatters its mass into `target`. Returns 1 if it flies on, 0 if it settles.

    `tau` is what is left of the current time step after the impact; a site
    that rebounds flies it ballistically (so that with nu = 0 flights are
    exact), a site that settles rests at h = u = 0.

    With `s.launch_still` set, the launch (step -1) only sets the rebound: the
    site keeps its mass, and the launch counts neither as a bounce nor in
    rmax_max; it still takes bounce index 0, so later bounces draw as before.
    """
    m = s.nq[r, i, j]
    n = ti.cast(m, ti.f32) * INV_Q
    ur = alpha(n, n0sq, n1sq) * speed
    rmax = xi * ur * ur
    flies = 0
    if rmax < 1.0:
        fo[r, i, j] = ti.i8(0)
        ho[r, i, j] = 0.0
        uo[r, i, j] = 0.0
        _raise_to(s.t_settle, r, t_event)
        _raise_to(s.steps_needed, r, step + 1)  # steps 0..step were needed
    else:
        flies = 1
        fo[r, i, j] = ti.i8(1)
        ho[r, i, j] = ur * tau - 0.5 * tau * tau
        uo[r, i, j] = ur - tau
        nb = s.nbounce[r, i, j]  # index of this bounce (0: the launch): part of the RNG key
        s.nbounce[r, i, j] = nb + 1
        if step >= 0 or s.launch_still[None] == 0:
            s.nq[r, i, j] = 0
            hops = scatter(s, r, i, j, m, rmax, nb, target)
            ti.atomic_add(s.row_bounces[r, i], 1)
            ti.atomic_add(s.row_hops[r, i], hops)
            _raise_to(s.rmax_max, r, rmax)
    return flies


@ti.func
def _nearest(x: ti.f32, t: ti.i32) -> ti.i32:
    """x rounded to the nearest integer, halves away from zero, from t = trunc(x).
    x - t is exact in float32 (|x| < 1e8 by Params' range limit), so the
    rounding is too: no x + 0.5 that could round up first."""
    f = x - ti.cast(t, ti.f32)
    out = t
    if f >= 0.5:
        out = t + 1
    elif f <= -0.5:
        out = t - 1
    return out


@ti.func
def scatter(s: ti.template(), r: ti.i32, i: ti.i32, j: ti.i32, m: ti.i32, rmax: ti.f32,
            nb: ti.i32, target: ti.template()) -> ti.i32:
    """Add the m quanta leaving site (i, j) of replica r at its bounce number nb to
    `target` in packets; returns the number of hops (packets that left the site).
    `s.hop_key[r]` must hold `shake_key` of the shake.

    Displacement: R uniform in [0, Rmax) and a uniformly random direction,
    each component of (R cos phi, R sin phi) truncated toward zero, or, with
    `s.hop_nearest` set, rounded to the nearest integer (halves away from
    zero; `_nearest`). The direction comes from rejection sampling in the
    unit disk (only +, *, / and sqrt, all correctly rounded, so the NumPy
    reference gets the same bits; sin/cos differ between libraries).
    """
    hops = 0
    if m > 0:
        nearest = s.hop_nearest[None]
        L = s.nq.shape[1]
        k = rng.combine(rng.combine(s.hop_key[r], ti.cast(i * L + j, ti.u32)),
                        ti.cast(nb, ti.u32))
        npackets = m // Q + 1
        left = m - (npackets - 1) * Q
        for p in range(npackets):
            mass = Q if p < npackets - 1 else left
            if mass > 0:
                kp = rng.combine(k, ti.cast(p, ti.u32))
                radius = rng.uniform01(rng.combine(kp, ti.u32(0))) * rmax
                cx = 1.0
                cy = 0.0
                for a in range(MAX_ATTEMPTS):
                    x = 2.0 * rng.uniform01(rng.combine(kp, ti.cast(2 * a + 1, ti.u32))) - 1.0
                    y = 2.0 * rng.uniform01(rng.combine(kp, ti.cast(2 * a + 2, ti.u32))) - 1.0
                    r2 = x * x + y * y
                    if r2 > 0.0 and r2 <= 1.0:
                        rr = ti.sqrt(r2)
                        cx = x / rr
                        cy = y / rr
                        break
                dx = radius * cx
                dy = radius * cy
                di = ti.cast(dx, ti.i32)  # truncation toward zero
                dj = ti.cast(dy, ti.i32)
                if nearest != 0:
                    di = _nearest(dx, di)
                    dj = _nearest(dy, dj)
                ti2 = (i + di) % L
                tj2 = (j + dj) % L
                ti.atomic_add(target[r, ti2, tj2], mass)
                if di != 0 or dj != 0:
                    hops += 1
    return hops
