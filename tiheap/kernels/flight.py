"""Launch, RK4 flight with the plate constraint, landing and bounce.

Between launch and the last settling every site in the air obeys
du/dt = nu Lap(u) - g, dh/dt = u (g = 1). Sites on the plate keep h = u = 0
and enter the flight only when the coupling pulls them up (du/dt > 0 at the
start of a step). A flying site whose step ends below the plate landed in
that step: the landing instant is the root of the cubic Hermite interpolant
of h (exact for a ballistic arc; found by safeguarded Newton), the landing
speed is interpolated linearly (also exact for a ballistic arc), and the site
bounces there (hop.rebound).

One RK4 step reads (u, h, flying) from one buffer and writes the other, so a
step never reads what it writes and its sites can be computed in any order
or split among threads. Its bounces scatter into one of two scatter buffers
while the step folds the other (the previous step's hops) into the density,
site by site, before any bounce of the site reads it (see hop.py).

How the steps are cut into work is a schedule; every schedule does the same
float32 operations per site, so all give the same bits:

* `steps_rows` (CPU, a run with fewer replicas than threads): a step is one
  parallel pass over the row blocks. A task runs the four RK4 stages down its
  block's rows as a pipeline (stage s of row t needs stage s-1 of rows
  t-1..t+1), keeping the stage rows in small ring buffers that stay in cache,
  and recomputes the three halo rows it needs from its neighbours. The inner
  loops over a row are straight-line float arithmetic on contiguous, padded
  rows: the code LLVM vectorises. Landers (a few per row) are handled after
  the row. Taichi's pool joins the threads after each pass (~15 us); no
  thread ever waits inside a pass for another, so a thread slowed by other
  load delays only its own blocks. (Until 0.2 a team of one task per thread
  ran all steps of a launch and spun on a counter between them: on the loaded
  2-core machine that was 1.8x slower than one task.)
* `steps_replicas` (CPU, small lattices or many replicas): each replica is
  one task that runs every step of the launch itself (the whole lattice as
  one block), so a step costs no thread hand-off at all.
* `steps_sites` (GPU): one thread per site, four passes per step.

Steps are launched in pairs, so the state is back in buffer 0 (`u`, `h`,
`flying`) after every launch. A step in which nothing flies changes nothing,
so the result does not depend on how often the host checks `flying_total`,
nor on which other replicas share the launch.
"""

import taichi as ti

from . import hop
from .lattice import laplacian

#: Loop iterations per task of the one-task-per-member (or per-replica) loops: with
#: block_dim 1 Taichi 1.7.4's CPU pool ran a loop of a few iterations on one worker.
TASK_SPAN = 512
NEWTON_STEPS = 8  # landing root: the error squares each step; 3-4 reach f32 resolution


def buffers(s, parity: int):
    """(u, h, flying) of buffer 0 or 1 (Python side: resolved at compile time)."""
    return (s.u, s.h, s.flying) if parity == 0 else (s.u_alt, s.h_alt, s.flying_alt)


def scatter_buffer(s, parity: int):
    """The scatter buffer filled by the bounces of a step of this parity (the launch
    counts as step -1, parity 1); a step folds the other one."""
    return s.inc0 if parity == 0 else s.inc1


# ---- per-site arithmetic shared by every schedule ----------------------------------------


@ti.func
def lap5(c: ti.f32, ip: ti.f32, im: ti.f32, jp: ti.f32, jm: ti.f32) -> ti.f32:
    """The 5-point Laplacian in the documented summation order (lattice.laplacian)."""
    return (((ip + im) + jp) + jm) - 4.0 * c


@ti.func
def _nested(dt: ti.f32, dt3: ti.f32) -> ti.math.vec3:
    """The stage coefficients dt/4, dt/3, dt/2 of RK4's nested form (docs/model.md).
    dt/3 comes from the host (`KernelArgs.dt3`, a correctly rounded float32
    division): a Vulkan device compiled dt / 3.0 as dt * (1/3), one ulp off at
    dt = 0.04, which was the one difference of the flight's arithmetic from the
    CPU's. The other two are exact scalings on any device."""
    return ti.math.vec3(dt * 0.25, dt3, dt * 0.5)


@ti.func
def _land_fraction(h0: ti.f32, m0: ti.f32, h1: ti.f32, m1: ti.f32) -> ti.f32:
    """Root in (0, 1] of the cubic Hermite interpolant through (0, h0, slope m0) and
    (1, h1, slope m1), h0 >= 0 > h1: safeguarded Newton from the secant root,
    NEWTON_STEPS steps; a step that leaves the bracket [lo, hi] (kept by the sign of
    the cubic) is replaced by bisection. The cubic in power form:
    h0 + m0 t + a2 t^2 + a3 t^3."""
    a2 = (3.0 * (h1 - h0) - 2.0 * m0) - m1
    a3 = (2.0 * (h0 - h1) + m0) + m1
    lo = 0.0
    hi = 1.0
    t = h0 / (h0 - h1)
    for _ in range(NEWTON_STEPS):
        p = ((a3 * t + a2) * t + m0) * t + h0
        if p >= 0.0:
            lo = t
        else:
            hi = t
        dp = ((3.0 * a3) * t + 2.0 * a2) * t + m0
        tn = -1.0
        if dp != 0.0:
            tn = t - p / dp
        t_next = ti.select((tn >= lo) & (tn <= hi), tn, 0.5 * (lo + hi))
        # A step that leaves t where it was is a fixed point: every later step
        # recomputes the same p, dp, lo, hi and t, so stopping gives the bits of
        # all NEWTON_STEPS steps (tests/reference.py always takes all of them).
        # From the secant root, most landings get there after 3-5 steps.
        if t_next == t:
            break
        t = t_next
    return ti.min(ti.max(t, 1e-12), 1.0)


@ti.func
def _land(s: ti.template(), r: ti.i32, i: ti.i32, j: ti.i32, u0: ti.f32, h0: ti.f32,
          step: ti.i32, dt: ti.f32, xi: ti.f32, n0sq: ti.f32, n1sq: ti.f32,
          uo: ti.template(), ho: ti.template(), fo: ti.template(),
          target: ti.template()) -> ti.i32:
    """Site (i, j) went from (u0, h0) to the (u1, h1 < 0) now in `uo`, `ho`: it
    landed in this step. Bounce it; returns 1 if it flies on."""
    u1 = uo[r, i, j]
    h1 = ho[r, i, j]
    th = _land_fraction(h0, dt * u0, h1, dt * u1)
    u_land = u0 + th * (u1 - u0)
    t_event = (ti.cast(step, ti.f32) + th) * dt
    return hop.rebound(s, r, i, j, ti.abs(u_land), (1.0 - th) * dt, t_event, step,
                       xi, n0sq, n1sq, uo, ho, fo, target)


@ti.func
def _fold(s: ti.template(), fold: ti.template(), r: ti.i32, i: ti.i32, j: ti.i32):
    """Move the previous step's hops into site (i, j) (before it can bounce)."""
    s.nq[r, i, j] = s.nq[r, i, j] + fold[r, i, j]  # only this site's owner writes it
    fold[r, i, j] = 0


@ti.kernel
def launch(s: ti.template(), shake: ti.i32, xi: ti.f32, n0sq: ti.f32, n1sq: ti.f32):
    """Every replica's layer hits the resting plate with its speed gamma and
    rebounds (first bounce); its hops go to the parity-1 scatter buffer."""
    for r in s.seed:
        s.t_settle[r] = 0.0
        s.steps_needed[r] = 0
        s.rmax_max[r] = 0.0
        s.hop_key[r] = hop.shake_key(s, r, shake)
    for r, i in s.row_bounces:
        s.row_bounces[r, i] = 0
        s.row_hops[r, i] = 0
    for r, i, j in s.nq:
        s.nbounce[r, i, j] = 0
        hop.rebound(s, r, i, j, s.gamma[r], 0.0, 0.0, -1, xi, n0sq, n1sq,
                    s.u, s.h, s.flying, s.inc1)
    count_flying(s)


@ti.kernel
def land_hops(s: ti.template()):
    """After the flight: the hops still in the scatter buffers join the density."""
    for r, i, j in s.nq:
        s.nq[r, i, j] += s.inc0[r, i, j] + s.inc1[r, i, j]
        s.inc0[r, i, j] = 0
        s.inc1[r, i, j] = 0


@ti.func
def count_flying(s: ti.template()):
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
    if ti.static(not s.site_parallel):
        _block_counts(s)
    _tally_flying(s, s.row_flying)


@ti.func
def _block_counts(s: ti.template()):
    """After the launch: each row block's flying sites in buffer 0, in all, in its
    first and in its last row (what `_block` decides on), from the row counts."""
    L = ti.static(s.nq.shape[1])
    nb = ti.static(s.ring_u.shape[1])
    for r, b in s.block_flying:
        i0 = b * L // nb
        i1 = (b + 1) * L // nb
        c = 0
        for i in range(i0, i1):
            c += s.row_flying[r, i]
        s.blk_fly[r, 0, b, 0] = c
        s.blk_fly[r, 0, b, 1] = s.row_flying[r, i0]
        s.blk_fly[r, 0, b, 2] = s.row_flying[r, i1 - 1]
        s.blk_clean[r, b] = 0  # buffer 1 holds the last shake's flight


@ti.func
def _tally_flying(s: ti.template(), parts: ti.template()):
    """flying_count, busy and flying_total from per-part counts parts[r, :] (rows
    or row blocks).

    CPU schedules: in one task (each top-level loop is a pass with a fixed cost
    there, and R is small). GPU schedule: a thread per replica and an integer
    atomic for the total (the same sum in any order). A one-task loop over the
    replicas ran wrongly on Vulkan (lavapipe): with 8+ replicas it stopped after
    replica 2 when it also added to a global, and summing into a local only moved
    the failure to larger batches (the avalanche's tally, at 128 replicas)."""
    if ti.static(s.site_parallel):
        s.flying_total[None] = 0
        for r in s.seed:
            c = 0
            for x in range(parts.shape[1]):
                c += parts[r, x]
            s.flying_count[r] = c
            s.busy[r] = 1 if c > 0 else 0
            ti.atomic_add(s.flying_total[None], c)
    else:
        for _ in range(1):
            total = 0
            for r in range(s.seed.shape[0]):
                c = 0
                for x in range(parts.shape[1]):
                    c += parts[r, x]
                s.flying_count[r] = c
                s.busy[r] = 1 if c > 0 else 0
                total += c
            s.flying_total[None] = total


# ---- row pipeline (CPU schedules) -------------------------------------------------------


@ti.func
def _wrap(t: ti.i32, L: ti.template()) -> ti.i32:
    """Lattice row of pipeline row t, for t in [-L, 2L)."""
    return ti.select(t < 0, t + L, ti.select(t >= L, t - L, t))


@ti.func
def _pad(buf: ti.template(), r: ti.i32, b: ti.i32, sl: ti.i32, L: ti.template()):
    """Periodic ghost cells of a padded ring row (entries 1..L hold j = 0..L-1)."""
    buf[r, b, sl, 0] = buf[r, b, sl, L]
    buf[r, b, sl, L + 1] = buf[r, b, sl, 1]


@ti.func
def _load_u(s: ti.template(), ui: ti.template(), r: ti.i32, b: ti.i32, t: ti.i32):
    L = ti.static(s.nq.shape[1])
    g = _wrap(t, L)
    sl = t & 7
    for j in range(L):
        s.ring_u[r, b, sl, j + 1] = ui[r, g, j]
    _pad(s.ring_u, r, b, sl, L)


@ti.func
def _stage1(s: ti.template(), fi: ti.template(), r: ti.i32, b: ti.i32, t: ti.i32, nu: ti.f32,
            q1: ti.f32):
    """k1 = nu Lap(u) - 1, lift-off, and v1 = u + (dt/4) k1 of pipeline row t."""
    L = ti.static(s.nq.shape[1])
    g = _wrap(t, L)
    sl = t & 3
    c, n, so = t & 7, (t - 1) & 7, (t + 1) & 7
    U = ti.static(s.ring_u)
    for j in range(L):
        uc = U[r, b, c, j + 1]
        k1 = nu * lap5(uc, U[r, b, so, j + 1], U[r, b, n, j + 1], U[r, b, c, j + 2],
                       U[r, b, c, j]) - 1.0
        fl = ti.select(fi[r, g, j] != 0, 1, ti.select(k1 > 0.0, 1, 0))
        s.ring_fly[r, b, sl, j] = fl
        s.ring_s1[r, b, sl, j + 1] = ti.select(fl != 0, uc + q1 * k1, 0.0)
    _pad(s.ring_s1, r, b, sl, L)


@ti.func
def _stage_mid(s: ti.template(), src: ti.template(), dst: ti.template(), r: ti.i32, b: ti.i32,
               t: ti.i32, nu: ti.f32, c: ti.f32):
    """RK4 stage 2 or 3 of pipeline row t (nested form): the next stage velocity
    u + c (nu Lap(src) - 1), 0 on the plate."""
    L = ti.static(s.nq.shape[1])
    sl = t & 3
    up, dn = (t - 1) & 3, (t + 1) & 3
    uc = t & 7
    for j in range(L):
        a = src[r, b, sl, j + 1]
        k = nu * lap5(a, src[r, b, dn, j + 1], src[r, b, up, j + 1], src[r, b, sl, j + 2],
                      src[r, b, sl, j]) - 1.0
        dst[r, b, sl, j + 1] = ti.select(s.ring_fly[r, b, sl, j] != 0,
                                         s.ring_u[r, b, uc, j + 1] + c * k, 0.0)
    _pad(dst, r, b, sl, L)


@ti.func
def _stage4(s: ti.template(), hi: ti.template(), uo: ti.template(), ho: ti.template(),
            fo: ti.template(), fold: ti.template(), r: ti.i32, b: ti.i32, t: ti.i32, nu: ti.f32,
            dt: ti.f32) -> ti.math.ivec2:
    """Stage 4 and the update of (owned) row t, and the previous step's hops folded
    into its density; returns (sites flying, sites landed) in the row."""
    L = ti.static(s.nq.shape[1])
    sl = t & 3
    up, dn = (t - 1) & 3, (t + 1) & 3
    uc = t & 7
    S = ti.static(s.ring_s3)
    flying = 0
    landed = 0
    for j in range(L):
        a = S[r, b, sl, j + 1]
        k4 = nu * lap5(a, S[r, b, dn, j + 1], S[r, b, up, j + 1], S[r, b, sl, j + 2],
                       S[r, b, sl, j]) - 1.0
        u0 = s.ring_u[r, b, uc, j + 1]
        h0 = hi[r, t, j]
        u1 = u0 + dt * k4
        h1 = h0 + dt * a
        fl = s.ring_fly[r, b, sl, j]
        uo[r, t, j] = ti.select(fl != 0, u1, u0)
        ho[r, t, j] = ti.select(fl != 0, h1, h0)
        fo[r, t, j] = ti.cast(fl, ti.i8)
        flying += fl
        landed += ti.select((fl != 0) & (h1 < 0.0), 1, 0)
        # Unconditional (no branch, so the loop stays vector code): the
        # scatter buffer is zero almost everywhere. (A separate loop that writes
        # only where it is not was 1 ns per site-step slower at L = 512.)
        s.nq[r, t, j] = s.nq[r, t, j] + fold[r, t, j]
        fold[r, t, j] = 0
    return ti.math.ivec2(flying, landed)


@ti.func
def _bounce_row(s: ti.template(), hi: ti.template(), uo: ti.template(), ho: ti.template(),
                fo: ti.template(), target: ti.template(), r: ti.i32, b: ti.i32, t: ti.i32,
                step: ti.i32, dt: ti.f32, xi: ti.f32, n0sq: ti.f32,
                n1sq: ti.f32, landed: ti.i32) -> ti.i32:
    """Bounce the `landed` landers of row t (a few per row, counted by `_stage4`);
    returns how many settled.

    The scan stops at the last lander (a bounce writes only its own site, so
    the count stays right): about 2% less flight time at L = 512 than
    scanning the whole row, same bits (scripts/variants/README.md, variant E)."""
    L = ti.static(s.nq.shape[1])
    uc = t & 7
    settled = 0
    left = landed
    j = 0
    while left > 0 and j < L:  # j < L: never past the row, whatever the count says
        if fo[r, t, j] != 0 and ho[r, t, j] < 0.0:
            settled += 1 - _land(s, r, t, j, s.ring_u[r, b, uc, j + 1], hi[r, t, j], step, dt,
                                 xi, n0sq, n1sq, uo, ho, fo, target)
            left -= 1
        j += 1
    return settled


@ti.func
def _advance_rows(s: ti.template(), parity: ti.template(), r: ti.i32, b: ti.i32, i0: ti.i32,
                  i1: ti.i32, step: ti.i32, dt: ti.f32, dt3: ti.f32, nu: ti.f32,
                  xi: ti.f32, n0sq: ti.f32, n1sq: ti.f32) -> ti.math.ivec3:
    """RK4 step `step` of rows i0..i1-1 of replica r, with the ring buffers of block b.
    Returns how many of those sites fly at its end: in all, in row i0, in row i1 - 1."""
    ui, hi, fi = ti.static(buffers(s, parity))
    uo, ho, fo = ti.static(buffers(s, 1 - parity))
    target = ti.static(scatter_buffer(s, parity))
    fold = ti.static(scatter_buffer(s, 1 - parity))
    q1, q2, q3 = _nested(dt, dt3)
    for t in range(i0 - 4, i0 - 2):
        _load_u(s, ui, r, b, t)
    flying = 0
    first = 0
    last = 0
    # Iteration t: stage 1 of row t, 2 of t-1, 3 of t-2, 4 of t-3 (each needs the
    # previous stage on the rows around it, computed in the iterations before).
    for t in range(i0 - 3, i1 + 3):
        _load_u(s, ui, r, b, t + 1)
        _stage1(s, fi, r, b, t, nu, q1)
        if t - 1 >= i0 - 2:
            _stage_mid(s, s.ring_s1, s.ring_s2, r, b, t - 1, nu, q2)
        if t - 2 >= i0 - 1:
            _stage_mid(s, s.ring_s2, s.ring_s3, r, b, t - 2, nu, q3)
        if t - 3 >= i0:
            row = t - 3
            fl = _stage4(s, hi, uo, ho, fo, fold, r, b, row, nu, dt)
            n = fl[0]
            if fl[1] > 0:
                n -= _bounce_row(s, hi, uo, ho, fo, target, r, b, row, step, dt, xi,
                                 n0sq, n1sq, fl[1])
            flying += n
            if row == i0:
                first = n
            if row == i1 - 1:
                last = n
    return ti.math.ivec3(flying, first, last)


@ti.func
def _rest_rows(s: ti.template(), parity: ti.template(), r: ti.i32, i0: ti.i32, i1: ti.i32,
               clean: ti.i32):
    """Step of rows i0..i1-1 of replica r where nothing flies and nothing can lift off:
    it only folds the previous step's hops into the density. Every site there rests
    with h = u = 0 in the input buffer; the output buffer holds the same unless the
    block computed the step before (`clean` 0), when it is written."""
    L = ti.static(s.nq.shape[1])
    uo, ho, fo = ti.static(buffers(s, 1 - parity))
    fold = ti.static(scatter_buffer(s, 1 - parity))
    for t in range(i0, i1):
        for j in range(L):
            f = fold[r, t, j]
            if f != 0:
                s.nq[r, t, j] = s.nq[r, t, j] + f
                fold[r, t, j] = 0
        if clean == 0:
            for j in range(L):
                uo[r, t, j] = 0.0
                ho[r, t, j] = 0.0
                fo[r, t, j] = ti.i8(0)


@ti.func
def _block(s: ti.template(), parity: ti.template(), r: ti.i32, b: ti.i32, step: ti.i32,
           dt: ti.f32, dt3: ti.f32, nu: ti.f32, xi: ti.f32, n0sq: ti.f32,
           n1sq: ti.f32) -> ti.i32:
    """RK4 step `step` of row block b of replica r (rows b L / nb .. (b + 1) L / nb - 1);
    returns how many of its sites fly at its end.

    Skipping (`s.skip_rest` set): a site that rests (h = u = 0) lifts off only if
    a neighbour's u makes nu Lap(u) - 1 > 0, so not when it and its four
    neighbours rest. A block none of whose sites fly, and in which neither the
    last row of the block above nor the first row of the block below flies, thus
    computes the step to exactly what it had: it only folds (`_rest_rows`). The
    counts of the input buffer's blocks and edge rows (`s.blk_fly[r, parity]`)
    decide; this step writes those of the output buffer."""
    L = ti.static(s.nq.shape[1])
    nb = ti.static(s.ring_u.shape[1])
    i0 = b * L // nb
    i1 = (b + 1) * L // nb
    bm = (b + nb - 1) % nb
    bp = (b + 1) % nb
    F = ti.static(s.blk_fly)
    wake = F[r, parity, b, 0] + F[r, parity, bm, 2] + F[r, parity, bp, 1]
    out = ti.math.ivec3(0, 0, 0)
    if wake > 0 or s.skip_rest[None] == 0:
        out = _advance_rows(s, parity, r, b, i0, i1, step, dt, dt3, nu, xi, n0sq, n1sq)
        s.blk_clean[r, b] = 0
        s.blk_work[r, b] = s.blk_work[r, b] + 1
    else:
        _rest_rows(s, parity, r, i0, i1, s.blk_clean[r, b])
        s.blk_clean[r, b] = 1
        s.blk_skip[r, b] = s.blk_skip[r, b] + 1
    for c in ti.static(range(3)):
        F[r, 1 - parity, b, c] = out[c]
    return out[0]


@ti.kernel
def steps_rows(s: ti.template(), npairs: ti.template(), step0: ti.i32, dt: ti.f32, dt3: ti.f32,
               nu: ti.f32, xi: ti.f32, n0sq: ti.f32, n1sq: ti.f32):
    """2 npairs RK4 steps from step index `step0` (even), one parallel pass per step
    over the (replica, row block) pairs: Taichi's pool hands the blocks of a
    step to its threads and joins them before the next pass (about 15 us a pass
    on CPU), so no thread ever waits for another inside a pass (nothing spins:
    a thread descheduled by other load delays its own blocks only). Blocks of
    replicas in which nothing flew at the launch's start are skipped; a step
    after the last landing only folds hops (skipping) or recomputes the rest
    state, so its bits do not depend on how many steps a launch holds."""
    nb = ti.static(s.ring_u.shape[1])
    for k in ti.static(range(2 * npairs)):
        ti.loop_config(block_dim=TASK_SPAN)  # one task per block (TASK_SPAN)
        for x in range(s.seed.shape[0] * nb * TASK_SPAN):
            if x % TASK_SPAN == 0:
                rb = x // TASK_SPAN
                r = rb // nb
                b = rb % nb
                n = 0
                if s.busy[r] != 0:
                    n = _block(s, k % 2, r, b, step0 + k, dt, dt3, nu, xi, n0sq, n1sq)
                s.block_flying[r, b] = n
    _tally_flying(s, s.block_flying)


@ti.kernel
def steps_replicas(s: ti.template(), npairs: ti.i32, step0: ti.i32, dt: ti.f32, dt3: ti.f32,
                   nu: ti.f32, xi: ti.f32, n0sq: ti.f32, n1sq: ti.f32):
    """Up to 2 npairs RK4 steps from step index `step0`: each replica is one task
    that steps its lattice, row block after row block, until nothing flies (no
    hand-off between steps)."""
    nb = ti.static(s.ring_u.shape[1])
    ti.loop_config(block_dim=TASK_SPAN)  # one task per replica (see steps_rows)
    for x in range(s.seed.shape[0] * TASK_SPAN):
        r = x // TASK_SPAN
        if x % TASK_SPAN == 0 and s.busy[r] != 0:
            flying = 1
            p = 0
            while p < npairs and flying > 0:
                k = step0 + 2 * p
                for b in range(nb):
                    _block(s, 0, r, b, k, dt, dt3, nu, xi, n0sq, n1sq)
                flying = 0
                for b in range(nb):
                    flying += _block(s, 1, r, b, k + 1, dt, dt3, nu, xi, n0sq, n1sq)
                p += 1
            s.flying_count[r] = flying
            s.busy[r] = 1 if flying > 0 else 0
    for _ in range(1):
        total = 0
        for r in range(s.seed.shape[0]):
            total += s.flying_count[r]
        s.flying_total[None] = total


# ---- one thread per site (GPU schedule) -------------------------------------------------


@ti.func
def _site_stage1(s: ti.template(), ui: ti.template(), fi: ti.template(), r: ti.i32, i: ti.i32,
                 j: ti.i32, nu: ti.f32, q1: ti.f32):
    u0 = ui[r, i, j]
    k1 = nu * laplacian(ui, r, i, j) - 1.0
    fl = ti.select(fi[r, i, j] != 0, 1, ti.select(k1 > 0.0, 1, 0))
    s.stage_fly[r, i, j] = ti.cast(fl, ti.i8)
    s.ua[r, i, j] = ti.select(fl != 0, u0 + q1 * k1, 0.0)


@ti.func
def _site_stage_mid(s: ti.template(), ui: ti.template(), src: ti.template(), dst: ti.template(),
                    r: ti.i32, i: ti.i32, j: ti.i32, nu: ti.f32, c: ti.f32):
    k = nu * laplacian(src, r, i, j) - 1.0
    dst[r, i, j] = ti.select(s.stage_fly[r, i, j] != 0, ui[r, i, j] + c * k, 0.0)


@ti.kernel
def steps_sites(s: ti.template(), npairs: ti.template(), step0: ti.i32, dt: ti.f32, dt3: ti.f32,
                nu: ti.f32, xi: ti.f32, n0sq: ti.f32, n1sq: ti.f32):
    """2 npairs RK4 steps from step index `step0`, one thread per site and four
    passes per step (stage 4 also folds the previous hops and bounces)."""
    q1, q2, q3 = _nested(dt, dt3)
    for k in ti.static(range(2 * npairs)):
        ui, hi, fi = ti.static(buffers(s, k % 2))
        uo, ho, fo = ti.static(buffers(s, 1 - k % 2))
        target = ti.static(scatter_buffer(s, k % 2))
        fold = ti.static(scatter_buffer(s, 1 - k % 2))
        for r, i, j in s.nq:
            if s.busy[r] != 0:
                _site_stage1(s, ui, fi, r, i, j, nu, q1)
        for r, i, j in s.nq:
            if s.busy[r] != 0:
                _site_stage_mid(s, ui, s.ua, s.ub, r, i, j, nu, q2)
        for r, i, j in s.nq:
            if s.busy[r] != 0:
                _site_stage_mid(s, ui, s.ub, s.ua, r, i, j, nu, q3)
        for r, i, j in s.nq:
            if s.busy[r] != 0:
                fl = s.stage_fly[r, i, j] != 0
                k4 = nu * laplacian(s.ua, r, i, j) - 1.0
                u0 = ui[r, i, j]
                h0 = hi[r, i, j]
                u1 = u0 + dt * k4
                h1 = h0 + dt * s.ua[r, i, j]
                uo[r, i, j] = ti.select(fl, u1, u0)
                ho[r, i, j] = ti.select(fl, h1, h0)
                fo[r, i, j] = ti.cast(fl, ti.i8)
                _fold(s, fold, r, i, j)
                if fl and h1 < 0.0:
                    _land(s, r, i, j, u0, h0, step0 + k, dt, xi, n0sq, n1sq,
                          uo, ho, fo, target)
    count_flying(s)
