"""The Taichi kernels against the NumPy reference (tests/reference.py).

docs/model.md promises bit-identical results for the CPU backend: float32
everywhere, no fast math, a fixed operation order, correctly rounded
+ - * / sqrt only, integer mass quanta and a counter-based hash. So every
kernel-vs-reference comparison here is exact (quanta, float32 bit patterns,
counters); no tolerance is needed and none is used. (The one tolerance in
this file checks the landing bisection against the exact ballistic root.)

Stages are compared one by one (hash, initial layer, Laplacian, scatter,
RK4 trajectory, avalanche sweeps) so that a divergence points at its stage,
then whole shakes through `Simulation`.
"""

import math

import numpy as np
import pytest
import reference as ref
import taichi as ti
from conftest import SCHEDULES, laplacian_of, put, scatter_all, set_replica, small_params

from tiheap import simulation
from tiheap.kernels import avalanche, flight, observe, rng
from tiheap.kernels.args import KernelArgs
from tiheap.simulation import Simulation


def f32_bits(x) -> int:
    return int(np.float32(x).view(np.uint32))


# ---- hash -------------------------------------------------------------------


@ti.kernel
def _hash_kernel(x: ti.types.ndarray(dtype=ti.u32, ndim=1),
                 y: ti.types.ndarray(dtype=ti.u32, ndim=1),
                 out: ti.types.ndarray(dtype=ti.u32, ndim=2),
                 uf: ti.types.ndarray(dtype=ti.f32, ndim=1)):
    for t in range(x.shape[0]):
        out[t, 0] = rng.lowbias32(x[t])
        out[t, 1] = rng.combine(x[t], y[t])
        out[t, 2] = rng.key(x[t], y[t])
        uf[t] = rng.uniform01(x[t])


def test_hash_matches_reference():
    gen = np.random.default_rng(12345)
    edge = np.array([0, 1, 2, 0xFF, 0x100, 0xFFFF, 0x10000, 0x7FFFFFFF, 0x80000000,
                     0x9E3779B9, 0xFFFFFFFE, 0xFFFFFFFF], dtype=np.uint32)
    x = np.concatenate([edge, edge[::-1], gen.integers(0, 2**32, 20000, dtype=np.uint32)])
    y = np.concatenate([edge[::-1], edge, gen.integers(0, 2**32, 20000, dtype=np.uint32)])
    out = np.zeros((x.size, 3), dtype=np.uint32)
    uf = np.zeros(x.size, dtype=np.float32)
    _hash_kernel(x, y, out, uf)
    want = np.array([[ref.lowbias32(int(a)), ref.combine(int(a), int(b)), ref.key(int(a), int(b))]
                     for a, b in zip(x, y, strict=True)], dtype=np.uint32)
    want_u = np.array([ref.u01(int(a)) for a in x], dtype=np.float32)
    np.testing.assert_array_equal(out, want)
    assert np.array_equal(uf.view(np.uint32), want_u.view(np.uint32))
    # The reference's Python-int arithmetic agrees with NumPy's wrapping uint32
    # arithmetic written out independently from the document.
    v = x.copy()
    with np.errstate(over="ignore"):
        v ^= v >> np.uint32(16)
        v *= np.uint32(0x7FEB352D)
        v ^= v >> np.uint32(15)
        v *= np.uint32(0x846CA68B)
        v ^= v >> np.uint32(16)
    np.testing.assert_array_equal(v, want[:, 0])
    assert 0.0 <= want_u.min() and want_u.max() < 1.0
    assert ref.u01(0xFFFFFFFF) == np.float32(1.0 - 2.0**-24)
    assert ref.u01(0x00000100) == np.float32(2.0**-24)


# ---- initial layer ------------------------------------------------------------


@pytest.mark.parametrize("L,nbar,delta,seed", [
    (8, 1.0, 0.1, 0),
    (12, 0.37, 0.9, 7),
    (16, 3.0, 0.5, 2**32 - 1),
    (16, 2.5, 0.0, 123456789),
])
def test_initial_layer_bitwise(L, nbar, delta, seed, pooled_state):
    p = small_params(L, nbar=nbar, delta=delta, seed=seed)
    s = pooled_state(L)
    set_replica(s, p)
    observe.init_layer(s)
    got = s.nq.to_numpy()[0]
    want = ref.init_layer(p)
    np.testing.assert_array_equal(got, want)
    # The reference follows the formula: n within [nbar(1-delta), nbar(1+delta)].
    n = want / ref.Q
    assert n.min() >= nbar * (1 - delta) - 1e-4 and n.max() <= nbar * (1 + delta) + 1e-4
    if delta == 0:
        assert np.all(want == want[0, 0])


# ---- Laplacian ------------------------------------------------------------------


@pytest.mark.parametrize("L", [5, 16])
def test_laplacian_bitwise(L):
    gen = np.random.default_rng(L)
    u = (gen.standard_normal((L, L)) * 3).astype(np.float32)
    got = laplacian_of(u)
    want = ref.laplacian(u)
    assert np.array_equal(got.view(np.uint32), want.view(np.uint32))
    # And the reference is the 5-point stencil (checked in float64, loosely).
    i, j = 2, L - 1
    five = u[(i + 1) % L, j] + u[i - 1, j] + u[i, (j + 1) % L] + u[i, j - 1] - 4.0 * u[i, j]
    assert math.isclose(float(want[i, j]), float(five), rel_tol=1e-5, abs_tol=1e-5)


# ---- hop scatter ------------------------------------------------------------------



def test_scatter_bitwise_with_wrap(pooled_state):
    """Random set-aside masses (whole and fractional, multi-packet) and hop
    ranges from < 1 site to many times L (wrapping), on a lattice with L not
    a power of two."""
    L, seed, shake = 12, 99, 5
    s = pooled_state(L)
    gen = np.random.default_rng(3)
    nq0 = gen.integers(0, 3 * ref.Q, (L, L))
    pend = gen.integers(0, 4 * ref.Q, (L, L))
    pend[gen.random((L, L)) < 0.3] = 0
    pend[0, 0] = 2 * ref.Q  # whole number: its last packet has zero mass
    pend[1, 1] = 17  # less than a grain: a single packet
    rmax = np.exp(gen.uniform(0.0, np.log(500.0), (L, L))).astype(np.float32)
    nb = gen.integers(1, 6, (L, L))
    put(s.nq, nq0.astype(np.int32))
    put(s.row_hops, np.zeros(L, np.int32))
    scatter_all(s, seed, shake, pend, rmax, nb - 1)

    want = nq0.copy()
    hops = 0
    for i in range(L):
        for j in range(L):
            if pend[i, j] > 0:
                K = ref.hop_key(seed, shake, i * L + j, int(nb[i, j]) - 1)
                hops += ref.scatter_site(want, i, j, int(pend[i, j]), rmax[i, j], K)
    np.testing.assert_array_equal(s.nq.to_numpy()[0], want)
    assert int(s.row_hops.to_numpy()[0].sum()) == hops
    assert want.sum() == nq0.sum() + pend.sum()


# ---- landing and avalanche face flux, elementwise --------------------------------


@ti.kernel
def _land_kernel(h0: ti.types.ndarray(dtype=ti.f32, ndim=1),
                 m0: ti.types.ndarray(dtype=ti.f32, ndim=1),
                 h1: ti.types.ndarray(dtype=ti.f32, ndim=1),
                 m1: ti.types.ndarray(dtype=ti.f32, ndim=1),
                 th: ti.types.ndarray(dtype=ti.f32, ndim=1)):
    for t in range(h0.shape[0]):
        th[t] = flight._land_fraction(h0[t], m0[t], h1[t], m1[t])


def test_landing_fraction_bitwise():
    """The landing root (safeguarded Newton on the Hermite cubic) on random end
    states (h >= 0 > h1), bit for bit; on ballistic arcs it finds the exact
    landing time."""
    gen = np.random.default_rng(8)
    n = 3000
    dt = np.float32(0.02)
    h0 = gen.uniform(0.0, 0.05, n).astype(np.float32)
    h0[:50] = 0.0
    u0 = gen.uniform(-4.0, 2.0, n).astype(np.float32)
    u1 = (u0 - gen.uniform(0.0, 0.1, n)).astype(np.float32)
    h1 = -gen.uniform(1e-9, 0.08, n).astype(np.float32)
    m0, m1 = dt * u0, dt * u1
    th = np.zeros(n, np.float32)
    _land_kernel(h0, m0, h1, m1, th)
    want = np.array([ref.land_fraction(*v) for v in zip(h0, m0, h1, m1, strict=True)],
                    dtype=np.float32)
    assert np.array_equal(th.view(np.uint32), want.view(np.uint32))
    assert np.all((want > 0) & (want <= 1))
    # On a ballistic arc (g = 1) that lands at t_L = T dt with speed w the
    # cubic is exact, so th = T up to float32 rounding of the inputs: errors
    # of a few ulps of h (~1e-9) against a slope dt w >= 6e-3 per unit th,
    # i.e. ~1e-6; 1e-5 is the tolerance.
    T = gen.uniform(0.02, 0.98, 500)
    w = gen.uniform(0.3, 3.0, 500)
    tl = T * 0.02
    rest = 0.02 - tl
    bh0 = (w * tl - tl**2 / 2).astype(np.float32)
    bu0 = (tl - w).astype(np.float32)
    bh1 = (-w * rest - rest**2 / 2).astype(np.float32)
    bu1 = (-w - rest).astype(np.float32)
    thb = np.array([ref.land_fraction(*v) for v in
                    zip(bh0, dt * bu0, bh1, dt * bu1, strict=True)], dtype=np.float64)
    np.testing.assert_allclose(thb, T, rtol=0, atol=1e-5)


@ti.kernel
def _face_kernel(dq: ti.types.ndarray(dtype=ti.i32, ndim=1),
                 s2: ti.types.ndarray(dtype=ti.f32, ndim=1),
                 m2: ti.types.ndarray(dtype=ti.f32, ndim=1),
                 q: ti.types.ndarray(dtype=ti.i32, ndim=1),
                 sc2: ti.f32, beta: ti.f32, beta3: ti.f32, edt: ti.f32):
    for t in range(dq.shape[0]):
        q[t] = avalanche.face_flux(dq[t], s2[t], sc2, beta,
                                   avalanche.step_of(m2[t], edt, beta3))


def test_face_flux_bitwise():
    """The flux formula and the step on random faces, with |dq| up to 2^28
    quanta so that rounding resolves the last bits of c, and the previous
    sweep's steepest slope anywhere from flat to 8 times the stable one."""
    p = small_params(8)
    a = KernelArgs.of(p)
    gen = np.random.default_rng(9)
    n = 20000
    dq = (gen.choice([-1, 1], n) * np.exp(gen.uniform(0, np.log(2.0**28), n))).astype(np.int64)
    s2 = (a.sc2 * np.exp(gen.uniform(-0.2, 6.0, n))).astype(np.float32)
    # Mostly the stable case (the previous input at least as steep), some not.
    m2 = (s2 * np.exp(gen.uniform(-2.0, 3.0, n))).astype(np.float32)
    q = np.zeros(n, np.int32)
    _face_kernel(dq.astype(np.int32), s2, m2, q, a.sc2, a.beta, a.beta3, a.edt)
    want = np.array([ref.face_quanta(np.array([d]), np.array([x]), ref.step_of(m, a), a)[0]
                     for d, x, m in zip(dq, s2, m2, strict=True)])
    np.testing.assert_array_equal(q, want)
    assert np.all(np.abs(want) <= np.abs(dq) // 4)  # the convex-combination clamp
    assert np.all(want[s2 <= a.sc2] == 0)
    assert np.all(np.sign(want) * np.sign(dq) >= 0)  # downhill
    # Where the step is stable (m2 >= s2) the clamp never bites, and the flux
    # is c |dq| to the nearest quantum.
    ok = (m2 >= s2) & (s2 > a.sc2)
    c = np.array([ref.step_of(m, a) for m in m2[ok]], np.float64) * (
        a.beta * s2[ok].astype(np.float64) - 1.0)
    assert np.all(np.abs(np.abs(want[ok]) - c * np.abs(dq[ok])) <= 0.5 + 1e-6 * np.abs(dq[ok]))


# ---- flight trajectory -----------------------------------------------------------


def _flight_fields(s):
    # Hops of the last step wait in the scatter buffers until the next step.
    nq = s.nq.to_numpy()[0] + s.inc0.to_numpy()[0] + s.inc1.to_numpy()[0]
    return {"nq": nq, "h": s.h.to_numpy()[0].view(np.uint32),
            "u": s.u.to_numpy()[0].view(np.uint32), "flying": s.flying.to_numpy()[0] != 0,
            "nbounce": s.nbounce.to_numpy()[0]}


def _ref_fields(layer):
    return {"nq": layer.nq, "h": layer.h.view(np.uint32), "u": layer.u.view(np.uint32),
            "flying": layer.flying, "nbounce": layer.nbounce}


def _assert_same(got, want, where):
    for name in want:
        bad = np.argwhere(np.asarray(got[name]) != np.asarray(want[name]))
        assert bad.size == 0, (f"{where}: {name} differs at {len(bad)} sites, first {bad[0]}: "
                               f"taichi {got[name][tuple(bad[0])]} ref {want[name][tuple(bad[0])]}")


@pytest.mark.parametrize("schedule", SCHEDULES)
@pytest.mark.parametrize("kw", [
    dict(L=16),  # defaults: coupled flight, lift-offs, several bounces
    dict(L=8, gamma=25.0, nu=2.0, dt=0.01, delta=0.6),  # strong coupling, long wrapping hops
])
def test_flight_trajectory_bitwise(kw, schedule, pooled_state):
    """Launch, then every launch of RK4 steps of each schedule: h, u (float32
    bits), flying, quanta and bounce counters identical; then the per-shake
    counters."""
    p = small_params(**kw)
    s = pooled_state(p.L, schedule)
    kernel = {"rows": flight.steps_rows, "replicas": flight.steps_replicas,
              "sites": flight.steps_sites}[schedule]
    npairs = 2
    k = 1
    set_replica(s, p)
    observe.init_layer(s)
    layer = ref.Layer(s.nq.to_numpy()[0], p)
    flight.launch(s, k, p.xi, p.n0sq, p.n1sq)
    layer.launch(k)
    _assert_same(_flight_fields(s), _ref_fields(layer), "after launch")
    step = ended = 0
    while s.flying_count[0] > 0:
        assert step < 20000
        kernel(s, npairs, step, *ref.step_args(p))
        for _ in range(2 * npairs):
            if layer.flying.any():
                layer.step(step, k)
                ended = step + 1
            step += 1
        _assert_same(_flight_fields(s), _ref_fields(layer), f"after step {step}")
        assert s.flying_count[0] == int(layer.flying.sum())
    st = layer.stats
    assert s.steps_needed[0] == ended  # the step in which the last site settled, + 1
    assert int(s.row_bounces.to_numpy()[0].sum()) == st.bounces
    assert int(s.row_hops.to_numpy()[0].sum()) == st.hops
    assert f32_bits(s.t_settle[0]) == f32_bits(st.t_settle)
    assert f32_bits(s.rmax_max[0]) == f32_bits(st.rmax_max)
    # The case exercises what it is meant to: rebounds after the launch,
    # lift-offs of resting sites, settling in flight, hops beyond the lattice.
    assert st.bounces > p.L**2 // 2
    assert st.liftoffs > 0 and st.settles > 0
    assert layer.nbounce.max() >= 2
    if p.L == 8:
        assert st.rmax_max > 4 * p.L


# ---- avalanche ----------------------------------------------------------------


def _sweep_pair(s, p, done: int) -> None:
    """One avalanche sweep pair of the state's schedule (`done` sweeps so far)."""
    args = KernelArgs.of(p).avalanche
    if s.schedule == "replicas":
        avalanche.sweeps_replicas(s, 1, *args)
    elif s.schedule == "rows":
        avalanche.sweeps_rows(s, 1, done, *args)
    else:
        avalanche.sweep_pair_sites(s, *args)


@pytest.mark.parametrize("schedule", SCHEDULES)
@pytest.mark.parametrize("case", ["rough", "column"])
def test_avalanche_sweeps_bitwise(case, schedule, pooled_state):
    """Every sweep pair of the kernel equals two reference sweeps, and the
    active-face count and sweep counter agree, in each schedule."""
    L = 12
    p = small_params(L)
    gen = np.random.default_rng(5)
    if case == "rough":
        nq0 = gen.integers(0, 6 * ref.Q, (L, L))
    else:
        nq0 = np.full((L, L), ref.Q // 2)
        nq0[4, 7] = 60 * ref.Q + 12345
    s = pooled_state(L, schedule)
    s.set_nq(nq0)
    avalanche.reset(s)
    want = nq0.astype(np.int64)
    sweeps = 0
    pairs = 0
    m2 = ref.steepest2(want)
    while True:
        _sweep_pair(s, p, 2 * pairs)
        pairs += 1
        want, act1, m2 = ref.sweep(want, p, m2)
        active_second = ref.count_steep(want, p)
        want, act2, m2 = ref.sweep(want, p, m2)
        sweeps += act1 + act2
        np.testing.assert_array_equal(simulation.current_quanta(s)[0], want,
                                      err_msg=f"pair {pairs}")
        # The replica is still unrelaxed exactly when the input of the second
        # sweep had a steep face.
        assert s.unrelaxed[None] == (1 if active_second else 0)
        assert s.sweeps[0] == sweeps
        if not act2:
            break
        assert pairs < 100000
    assert sweeps > 10  # a real relaxation happened
    avalanche.finish(s)
    np.testing.assert_array_equal(s.nq.to_numpy()[0], want)
    final, nsw = ref.avalanche(nq0, p)
    np.testing.assert_array_equal(final, want)
    assert nsw == sweeps


# ---- whole shakes through Simulation -------------------------------------------------


def _compare_shake(sim, nq_ref, stats, k):
    rec = sim.record
    assert rec.k == k
    np.testing.assert_array_equal(sim.quanta(), nq_ref, err_msg=f"shake {k}")
    assert (rec.bounces, rec.hops, rec.sweeps) == (stats.bounces, stats.hops, stats.sweeps)
    assert f32_bits(rec.flight_time) == f32_bits(stats.t_settle)
    assert f32_bits(rec.rmax_max) == f32_bits(stats.rmax_max)
    assert rec.flight_steps == stats.steps
    assert rec.l == ref.heaplet_length(nq_ref)
    assert rec.V == ref.heaplet_volume(nq_ref)
    assert rec.n_max == nq_ref.max() / ref.Q
    assert rec.mass_drift == 0
    assert np.all(sim.state.h.to_numpy()[0] == 0) and np.all(sim.state.u.to_numpy()[0] == 0)


SHAKE_CASES = {
    "default": dict(L=16),
    "wrap": dict(L=8, gamma=40.0),  # hop ranges of hundreds of sites on L = 8
    "nu0": dict(L=12, nu=0.0, delta=0.3),
    "thick": dict(L=16, nbar=2.5, gamma=12.0, delta=0.5, seed=31),
}


@pytest.mark.parametrize("name", list(SHAKE_CASES))
def test_one_shake_bitwise(name):
    p = small_params(**SHAKE_CASES[name])
    sim = Simulation(p)
    nq0 = ref.init_layer(p)
    np.testing.assert_array_equal(sim.quanta(), nq0)
    assert sim.record.l == ref.heaplet_length(nq0)
    sim.shake()
    nq1, stats = ref.shake(nq0, p, 1)
    _compare_shake(sim, nq1, stats, 1)
    assert stats.hops > 0 and stats.sweeps > 0
    if name == "wrap":
        assert stats.rmax_max > 10 * p.L


@pytest.mark.parametrize("name", ["default", "wrap"])
def test_consecutive_shakes_bitwise(name):
    p = small_params(**SHAKE_CASES[name], seed=4)
    sim = Simulation(p)
    nq = ref.init_layer(p)
    for k in range(1, 5):
        sim.shake()
        nq, stats = ref.shake(nq, p, k)
        _compare_shake(sim, nq, stats, k)


@pytest.mark.parametrize("schedule", SCHEDULES)
def test_shakes_bitwise_in_every_schedule(schedule, pooled_state):
    """Whole shakes (launch, flight, avalanche) of each kernel schedule against
    the reference, on an L that is not a power of two (the wrap by select, and
    3 row blocks of 4 rows for "rows"), with counters and the flight's steps."""
    p = small_params(12, gamma=11.0, delta=0.4, seed=8)
    s = pooled_state(p.L, schedule)
    set_replica(s, p)
    observe.init_layer(s)
    nq = ref.init_layer(p)
    np.testing.assert_array_equal(s.nq.to_numpy()[0], nq)
    mass0 = simulation.mass_quanta(s)
    for k in range(1, 4):
        steps = simulation.advance(s, p, k)
        rec = simulation.observe_replicas(s, k, mass0, steps, 0.0)[0]
        nq, stats = ref.shake(nq, p, k)
        np.testing.assert_array_equal(s.nq.to_numpy()[0], nq, err_msg=f"shake {k}")
        assert (rec.bounces, rec.hops, rec.sweeps, rec.flight_steps) == (
            stats.bounces, stats.hops, stats.sweeps, stats.steps)
        assert f32_bits(rec.flight_time) == f32_bits(stats.t_settle)
        assert np.all(s.inc0.to_numpy() == 0) and np.all(s.inc1.to_numpy() == 0)
    assert stats.hops > 0 and stats.sweeps > 0


def _landings_on_step_boundaries(dt: float, nsteps: int, span: int = 20):
    """Uniform layer, nu = 0: every site flies once for 2 u_r (u_r <= 0.81, so
    no second rebound reaches Rmax = 1). Scan the float32
    gammas around a flight of `nsteps` steps with the reference and keep those
    whose landing falls within 1e-5 of a step boundary (just before or after).
    Returns [(gamma, steps the flight needed, t_settle)]."""
    base = small_params(4, nu=0.0, delta=0.0, nbar=1.0, dt=dt)
    g = np.float32(nsteps * dt / 2 / base.alpha(1.0))
    for _ in range(span):
        g = np.nextafter(g, np.float32(0))
    found = []
    for _ in range(2 * span):
        p = base.replace(gamma=float(g))
        layer = ref.flight_phase(ref.init_layer(p), p, 1)
        t = layer.stats.t_settle
        x = float(t) / float(np.float32(dt))
        assert layer.stats.bounces == p.L**2  # the launch only
        if abs(x - round(x)) < 1e-5:
            found.append((float(g), layer.stats.steps, t))
        g = np.nextafter(g, np.float32(10))
    return found


@pytest.mark.parametrize("dt,nsteps", [(0.02, 73), (0.02, 81)])
def test_flight_steps_counts_the_landing_step(dt, nsteps):
    """ShakeRecord.flight_steps must be the number of RK4 steps until the last
    site settled. It is derived from the float32 landing time as
    int(t_settle / dt) + 1, which is off by one when the landing falls within
    float32 rounding of a step boundary: (step + th) rounds to an integer and
    (step + th) dt to either side of it. The flights here are identical in
    both codes (same t_settle bits); only the step count differs.

    KNOWN FAILURE (tiheap/simulation.py `_flight_steps`), at the default
    dt = 0.02: gamma = 3.6499993801 lands 2e-6 of a step into step 73 and is
    reported as 73 steps instead of 74; gamma = 4.0499987602 lands at the very
    end of step 80 and is reported as 82 instead of 81.
    """
    cases = _landings_on_step_boundaries(dt, nsteps)
    assert cases, "no landing near a step boundary in the scan"
    wrong = []
    for gamma, steps, t in cases:
        p = small_params(8, nu=0.0, delta=0.0, nbar=1.0, dt=dt, gamma=gamma)
        with Simulation(p) as sim:
            rec = sim.shake()
        assert f32_bits(rec.flight_time) == f32_bits(t)  # the same flight
        if rec.flight_steps != steps:
            wrong.append((gamma, float(t), rec.flight_steps, steps))
    assert not wrong, f"(gamma, t_settle, reported flight_steps, steps run): {wrong}"


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1])
def test_long_run_bitwise(seed):
    """25 consecutive shakes at gamma = 10 (wrapping hops), bit for bit."""
    p = small_params(16, gamma=10.0, seed=seed)
    with Simulation(p) as sim:
        nq = ref.init_layer(p)
        for k in range(1, 26):
            sim.shake()
            nq, stats = ref.shake(nq, p, k)
            _compare_shake(sim, nq, stats, k)
