"""Launch, RK4 flight with the plate constraint, landing and bounce.

Between launch and the last settling every site in the air obeys
du/dt = nu Lap(u) - g, dh/dt = u (g = 1). Sites on the plate keep h = u = 0
and enter the flight only when the coupling pulls them up (du/dt > 0 at the
start of a step). A flying site whose step ends below the plate landed in
that step: the landing instant is the root of the cubic Hermite interpolant
of h (exact for a ballistic arc), the landing speed is interpolated linearly
(also exact for a ballistic arc), and the site bounces there (hop.bounce).

`steps` advances `nsteps` RK4 steps in one kernel launch (unrolled at compile
time) for every replica of the State. A step in which nothing flies changes
nothing, so the result does not depend on how often the host checks
`flying_total`, nor on which other replicas share the launch.
"""

import taichi as ti

from . import hop
from .lattice import laplacian

BISECTIONS = 40  # root of the landing cubic to f32 resolution


@ti.kernel
def launch(s: ti.template(), shake: ti.i32, xi: ti.f32, n0sq: ti.f32, n1sq: ti.f32):
    """Every replica's layer hits the resting plate with its speed gamma and
    rebounds (first bounce)."""
    for r in s.seed:
        s.t_settle[r] = 0.0
        s.steps_needed[r] = 0
        s.rmax_max[r] = 0.0
    for r, i in s.row_bounces:
        s.row_bounces[r, i] = 0
        s.row_hops[r, i] = 0
    for r, i, j in s.nq:
        s.nbounce[r, i, j] = 0
        s.pending[r, i, j] = 0
        hop.bounce(s, r, i, j, s.gamma[r], 0.0, 0.0, -1, xi, n0sq, n1sq)
    for r, i, j in s.nq:
        hop.scatter_site(s, r, i, j, shake)
    _count_flying(s)


@ti.func
def _count_flying(s: ti.template()):
    """flying_count per replica, their total, and which replicas are busy.

    Rows are counted serially and then summed, so no two threads ever add to
    the same counter (per-replica atomics would contend on every site)."""
    L = s.nq.shape[1]
    for r, i in s.row_flying:
        c = 0
        for j in range(L):
            if s.flying[r, i, j] != 0:
                c += 1
        s.row_flying[r, i] = c
    for _ in range(1):  # one task (each top-level statement would be a pass)
        s.flying_total[None] = 0
        for r in range(s.seed.shape[0]):
            c = 0
            for i in range(L):
                c += s.row_flying[r, i]
            s.flying_count[r] = c
            s.busy[r] = 1 if c > 0 else 0
            s.flying_total[None] += c


@ti.func
def _hermite(h0: ti.f32, m0: ti.f32, h1: ti.f32, m1: ti.f32, th: ti.f32) -> ti.f32:
    """Cubic Hermite interpolant on [0, 1] with end values h and slopes m."""
    t2 = th * th
    t3 = t2 * th
    return ((2.0 * t3 - 3.0 * t2 + 1.0) * h0 + (t3 - 2.0 * t2 + th) * m0
            + (3.0 * t2 - 2.0 * t3) * h1 + (t3 - t2) * m1)


@ti.func
def _land_fraction(h0: ti.f32, m0: ti.f32, h1: ti.f32, m1: ti.f32) -> ti.f32:
    """First crossing of h = 0 in [0, 1] given h0 >= 0 > h1 (bisection)."""
    lo = 0.0
    hi = 1.0
    for _ in range(BISECTIONS):
        mid = 0.5 * (lo + hi)
        if _hermite(h0, m0, h1, m1, mid) >= 0.0:
            lo = mid
        else:
            hi = mid
    return hi


@ti.func
def _middle_stage(s: ti.template(), src: ti.template(), dst: ti.template(), r: ti.i32,
                  i: ti.i32, j: ti.i32, nu: ti.f32, c: ti.f32):
    """RK4 stage 2 or 3 at one site: k = nu Lap(src) - 1 joins the accumulators
    with weight 2, and the next stage velocity is u + c k (0 on the plate)."""
    k = nu * laplacian(src, r, i, j) - 1.0
    s.acc_u[r, i, j] += 2.0 * k
    s.acc_h[r, i, j] += 2.0 * src[r, i, j]
    dst[r, i, j] = ti.select(s.flying[r, i, j] != 0, s.u[r, i, j] + c * k, 0.0)


@ti.kernel
def steps(s: ti.template(), nsteps: ti.template(), step0: ti.i32, dt: ti.f32, nu: ti.f32,
          shake: ti.i32, xi: ti.f32, n0sq: ti.f32, n1sq: ti.f32):
    """Advance `nsteps` RK4 steps starting at step index `step0` (t = step0 dt).

    Replicas in which nothing flew at the start are skipped: their steps would
    be exact no-ops. The stages compute every site of a busy replica and mask
    the result (a select, not a branch: the flying pattern is random, so a
    branch mispredicts); the accumulators of resting sites hold finite values
    that nothing reads. Mass set aside by the bounces of one step is scattered
    in the first pass of the next (nothing in between reads the density), and
    once more after the last step.
    """
    half = 0.5 * dt
    sixth = dt / 6.0
    for k in ti.static(range(nsteps)):
        # Stage 1, lift-off of resting sites pulled up by their neighbours,
        # and the hops of the previous step's bounces.
        for r, i, j in s.u:
            if s.busy[r] != 0:
                if ti.static(k > 0):
                    hop.scatter_site(s, r, i, j, shake)
                u0 = s.u[r, i, j]
                k1 = nu * laplacian(s.u, r, i, j) - 1.0
                fly = s.flying[r, i, j] != 0
                if not fly and k1 > 0.0:
                    s.flying[r, i, j] = ti.i8(1)
                    fly = True
                s.acc_u[r, i, j] = k1
                s.acc_h[r, i, j] = u0
                s.ua[r, i, j] = ti.select(fly, u0 + half * k1, 0.0)
        for r, i, j in s.u:
            if s.busy[r] != 0:
                _middle_stage(s, s.ua, s.ub, r, i, j, nu, half)  # stage 2
        for r, i, j in s.u:
            if s.busy[r] != 0:
                _middle_stage(s, s.ub, s.ua, r, i, j, nu, dt)  # stage 3
        # Stage 4, the update, and landing. Only this site's own u, h, nq are
        # written here; neighbours read ua only.
        for r, i, j in s.u:
            if s.busy[r] != 0:
                fly = s.flying[r, i, j] != 0
                k4 = nu * laplacian(s.ua, r, i, j) - 1.0
                u0 = s.u[r, i, j]
                h0 = s.h[r, i, j]
                u1 = u0 + sixth * (s.acc_u[r, i, j] + k4)
                h1 = h0 + sixth * (s.acc_h[r, i, j] + s.ua[r, i, j])
                if fly and h1 < 0.0:
                    th = _land_fraction(h0, dt * u0, h1, dt * u1)
                    u_land = u0 + th * (u1 - u0)
                    t_event = (ti.cast(step0 + k, ti.f32) + th) * dt
                    hop.bounce(s, r, i, j, ti.abs(u_land), (1.0 - th) * dt, t_event,
                               step0 + k, xi, n0sq, n1sq)
                else:
                    s.u[r, i, j] = ti.select(fly, u1, u0)
                    s.h[r, i, j] = ti.select(fly, h1, h0)
    for r, i, j in s.nq:
        if s.busy[r] != 0:
            hop.scatter_site(s, r, i, j, shake)
    _count_flying(s)
