"""Physical invariants of the model, checked on the Taichi implementation.

Expectations come from the model (docs/model.md), not from earlier runs:
exact mass conservation, the avalanche stopping rule and maximum principle,
the hop rule's displacement law, the mean-field depinning threshold, the
ballistic flight time, and reproducibility.
"""

import math

import numpy as np
import pytest
import reference as ref
from conftest import THREADS, laplacian_of, put, record_dicts, run_worker, scatter_all, small_params

from tiheap import simulation
from tiheap.kernels import avalanche
from tiheap.kernels.args import KernelArgs
from tiheap.params import QUANTA_PER_GRAIN as Q
from tiheap.simulation import Simulation

# ---- independent float64 helpers ------------------------------------------------


def face_slopes(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """|grad n| on x-faces and y-faces (float64, written out with index loops)."""
    L = n.shape[0]
    sx = np.zeros_like(n, dtype=np.float64)
    sy = np.zeros_like(n, dtype=np.float64)
    for i in range(L):
        for j in range(L):
            i1, j1, im, jm = (i + 1) % L, (j + 1) % L, (i - 1) % L, (j - 1) % L
            g = n[i1, j] - n[i, j]
            gt = (n[i, j1] - n[i, jm] + n[i1, j1] - n[i1, jm]) / 4
            sx[i, j] = math.hypot(g, gt)
            g = n[i, j1] - n[i, j]
            gt = (n[i1, j] - n[im, j] + n[i1, j1] - n[im, j1]) / 4
            sy[i, j] = math.hypot(g, gt)
    return sx, sy


def max_slope(nq: np.ndarray) -> float:
    sx, sy = face_slopes(np.asarray(nq, np.float64) / Q)
    return float(max(sx.max(), sy.max()))


#: The kernels decide "steeper than the stop slope" on float32 squares of
#: float32 differences; that is a few ulps (~1e-6 relative) away from the
#: float64 slope here, so the float64 check allows 1e-5.
SLOPE_RTOL = 1e-5


def chi2_critical(df: int, z: float = 5.0) -> float:
    """Upper critical value of chi^2(df) at a one-sided normal z (Wilson-Hilferty);
    z = 5 is a false-alarm probability of ~3e-7 for a fixed-seed test."""
    a = 2.0 / (9.0 * df)
    return df * (1.0 - a + z * math.sqrt(a)) ** 3


def chi2_stat(observed: np.ndarray, prob: np.ndarray, min_expected: float = 5.0) -> tuple:
    """Pearson chi^2 of counts against probabilities; bins with a small
    expectation are pooled. Returns (chi2, degrees of freedom)."""
    obs = observed.ravel().astype(np.float64)
    p = prob.ravel()
    exp = obs.sum() * p
    big = exp >= min_expected
    o = np.append(obs[big], obs[~big].sum())
    e = np.append(exp[big], exp[~big].sum())
    keep = e > 0
    assert np.all(o[~keep] == 0), "counts where the rule gives probability 0"
    return float(((o[keep] - e[keep]) ** 2 / e[keep]).sum()), int(keep.sum()) - 1


# ---- mass, positivity, finiteness ---------------------------------------------------


def test_mass_conservation_many_shakes():
    """30 shakes at L = 32 with hop ranges beyond L: the integer mass never
    changes, n >= 0, h and u finite (and zero once everything settled), every
    face relaxed below the stop slope, and the records agree."""
    p = small_params(32, gamma=9.0, delta=0.5, seed=11)
    sim = Simulation(p)
    nq0 = sim.quanta().astype(np.int64)
    m0 = int(nq0.sum())
    assert m0 > 0
    wrapped = False
    for _ in range(30):
        rec = sim.shake()
        nq = sim.quanta().astype(np.int64)
        h, u = sim.state.h.to_numpy()[0], sim.state.u.to_numpy()[0]
        assert int(nq.sum()) == m0, f"shake {rec.k}: mass changed"
        assert nq.min() >= 0
        assert np.all(np.isfinite(h)) and np.all(np.isfinite(u))
        assert np.all(h == 0) and np.all(u == 0)
        assert rec.mass_drift == 0 and rec.mass == m0 / Q
        assert max_slope(nq) <= p.slope_stop * (1 + SLOPE_RTOL)
        assert rec.n_max == nq.max() / Q
        n = nq / Q
        assert math.isclose(rec.l, float((n**2).sum() / n.sum()), rel_tol=1e-12)
        assert rec.hops > 0 and rec.bounces > 0
        wrapped |= rec.rmax_max > p.L
    assert wrapped
    assert not np.array_equal(nq, nq0)


# ---- avalanche ------------------------------------------------------------------------


def relax(state, p, pairs_per_check: int | None = None, each_pair=None) -> int:
    """Simulation's avalanche loop with a chosen check interval."""
    hook = None if each_pair is None else (lambda nq: each_pair(nq[0]))
    return int(simulation.relax(state, p, pairs_per_check, on_pair=hook)[0])


def _column(L: int) -> np.ndarray:
    nq = np.full((L, L), int(0.3 * Q), dtype=np.int64)
    nq[7, 8] = 50 * Q + 777
    return nq


def _rough(L: int) -> np.ndarray:
    return np.random.default_rng(1).integers(0, 6 * Q, (L, L))


@pytest.mark.parametrize("make", [_column, _rough], ids=["column", "rough"])
def test_avalanche_relaxes_steep_pile(make, pooled_state):
    L = 16
    p = small_params(L)
    nq0 = make(L)
    assert max_slope(nq0) > 3 * p.slope_c
    s = pooled_state(L)
    s.set_nq(nq0)
    m0 = int(nq0.sum())
    bounds = [nq0.min(), nq0.max()]

    def check(nq):
        assert int(nq.astype(np.int64).sum()) == m0
        assert nq.min() >= 0
        # Discrete maximum principle: new densities are convex combinations
        # of old ones, so the extremes never spread.
        assert nq.min() >= bounds[0] and nq.max() <= bounds[1]
        bounds[:] = [nq.min(), nq.max()]

    sweeps = relax(s, p, pairs_per_check=1, each_pair=check)
    final = s.nq.to_numpy()[0]
    assert sweeps > 0
    assert max_slope(final) <= p.slope_stop * (1 + SLOPE_RTOL)
    # It stops at the angle of repose, not flatter: each sweep moves a face at
    # most halfway down to tan(theta_c), and relaxation ends with the first
    # state below the stop slope.
    assert max_slope(final) >= 0.95 * p.slope_c
    assert avalanche.count_steep(s, KernelArgs.of(p).stop2) == 0


def _smooth_layer(L: int, slope: float, seed: int) -> np.ndarray:
    """A smooth periodic layer (quanta) whose steepest face has the given slope."""
    gen = np.random.default_rng(seed)
    x = np.arange(L) * 2 * np.pi / L
    f = np.zeros((L, L))
    for _ in range(6):
        kx, ky = gen.integers(-2, 3, 2)
        f += gen.normal() * np.cos(kx * x[:, None] + ky * x[None, :] + gen.uniform(0, 6.3))
    f0 = np.round((3.0 + f) * Q).astype(np.int64)
    scale = slope / max_slope(f0 - 3 * Q)
    return np.round((3.0 + f * scale) * Q).astype(np.int64)


@pytest.mark.parametrize("ratio", [0.95, 1.005], ids=["below_repose", "within_cutoff"])
def test_avalanche_leaves_gentle_layer_alone(ratio, pooled_state):
    """No face above the stop slope: nothing moves, bit for bit (also when
    faces lie between tan(theta_c) and the cutoff)."""
    L = 16
    p = small_params(L)
    nq0 = _smooth_layer(L, ratio * p.slope_c, seed=2)
    sl = max_slope(nq0)
    assert 0.9 * ratio * p.slope_c < sl < p.slope_stop * 0.999
    if ratio > 1:
        assert sl > p.slope_c
    s = pooled_state(L)
    s.set_nq(nq0)
    assert relax(s, p) == 0
    np.testing.assert_array_equal(s.nq.to_numpy()[0], nq0)
    # ...while a single steep face anywhere sets the whole layer moving.
    bumped = nq0.copy()
    bumped[3, 3] += 3 * Q
    s.set_nq(bumped)
    assert relax(s, p) > 0
    assert not np.array_equal(s.nq.to_numpy()[0], bumped)


def test_avalanche_independent_of_check_interval(pooled_state):
    L = 16
    p = small_params(L)
    s = pooled_state(L)
    results = []
    for pairs in (1, 3, None, 7):
        s.set_nq(_column(L))
        sweeps = relax(s, p, pairs_per_check=pairs)
        results.append((sweeps, s.nq.to_numpy()[0]))
    assert results[0][0] > 2 * 7  # more sweeps than one check interval
    for sweeps, nq in results[1:]:
        assert sweeps == results[0][0]
        np.testing.assert_array_equal(nq, results[0][1])


# ---- hop rule statistics --------------------------------------------------------------


def displacement_probabilities(rmax: float, nr: int = 2000, nphi: int = 4096):
    """P(trunc(R cos phi), trunc(R sin phi)) for R ~ U[0, rmax), phi ~ U[0, 2 pi),
    by midpoint quadrature in (R, phi) (float64, trigonometric: independent of
    the hash and of the rejection sampler). Returns (P, M): P[M + dx, M + dy]."""
    M = int(math.ceil(rmax))
    P = np.zeros((2 * M + 1, 2 * M + 1))
    phi = (np.arange(nphi) + 0.5) * (2 * np.pi / nphi)
    c, s = np.cos(phi), np.sin(phi)
    for r in np.array_split((np.arange(nr) + 0.5) * (rmax / nr), 8):
        dx = np.trunc(r[:, None] * c[None, :]).astype(int)
        dy = np.trunc(r[:, None] * s[None, :]).astype(int)
        np.add.at(P, (dx.ravel() + M, dy.ravel() + M), 1.0)
    return P / P.sum(), M


def p_home_exact(rmax: float) -> float:
    """P(both components truncate to 0): 1 for R < 1, 1 - (4/pi) arccos(1/R)
    for 1 <= R < sqrt 2 (the four arcs where |cos| or |sin| >= 1/R), 0 beyond."""
    top = min(rmax, math.sqrt(2.0))
    if top <= 1:
        return 1.0
    r = np.linspace(1.0, top, 20001)
    f = 1.0 - (4.0 / math.pi) * np.arccos(1.0 / r)
    integral = float(np.sum((f[1:] + f[:-1]) / 2 * np.diff(r)))
    return (min(rmax, 1.0) + integral) / rmax



def scatter_one_site(s, site, mass_q, rmax, shake, seed=17):
    """Let one site scatter `mass_q` quanta with range `rmax` on an empty
    lattice (the kernel path of a bounce); returns (quanta, hops)."""
    L = s.L
    z = np.zeros((L, L), np.int32)
    put(s.nq, z)
    pend = z.copy()
    pend[site] = mass_q
    put(s.row_hops, np.zeros(L, np.int32))
    scatter_all(s, seed, shake, pend, np.full((L, L), rmax, np.float32), z)
    return s.nq.to_numpy()[0].astype(np.int64), int(s.row_hops.to_numpy()[0].sum())


def test_hop_displacement_distribution(pooled_state):
    """R uniform in [0, Rmax], uniform direction, truncation toward zero:
    120 000 packets from one site against the exact law (chi^2), P(stay home),
    the four directions, mean |d|; all mass leaves except what lands back."""
    L, site, rmax = 16, (5, 9), 3.7
    whole, frac = 30000, Q // 3
    mass_q = whole * Q + frac
    counts = np.zeros((L, L), np.int64)
    s = pooled_state(L)
    for shake in range(1, 5):
        nq, hops = scatter_one_site(s, site, mass_q, rmax, shake)
        assert int(nq.sum()) == mass_q and nq.min() >= 0
        partial = nq % Q
        # Whole grains arrive whole; exactly one cell holds the last packet.
        assert np.count_nonzero(partial) == 1 and partial.max() == frac
        packets = nq // Q + (partial != 0)
        assert packets.sum() == whole + 1
        # Nothing stays but what lands back; every other packet is a hop.
        assert hops == whole + 1 - packets[site]
        counts += packets
    N = int(counts.sum())
    P, M = displacement_probabilities(rmax)
    # Observed counts indexed by displacement (no wrap: |d| <= 3 < L/2).
    obs = np.zeros_like(P)
    for i in range(L):
        for j in range(L):
            if counts[i, j]:
                dx, dy = i - site[0], j - site[1]
                assert abs(dx) <= M and abs(dy) <= M
                obs[dx + M, dy + M] = counts[i, j]
    chi2, df = chi2_stat(obs, P)
    assert chi2 < chi2_critical(df), (chi2, df)
    # The test has power: rules that differ in a detail fail it.
    alt_floor, Mf = _alternative_probs(rmax, rounding=np.floor)
    chi2_floor, df_floor = chi2_stat(_embed(obs, M, Mf), alt_floor)
    assert chi2_floor > 10 * chi2_critical(df_floor)
    alt_area, Ma = _alternative_probs(rmax, area=True)
    chi2_area, df_area = chi2_stat(_embed(obs, M, Ma), alt_area)
    assert chi2_area > 10 * chi2_critical(df_area)
    # P(stay home), exactly, within 5 binomial standard deviations.
    ph = p_home_exact(rmax)
    assert abs(P[M, M] - ph) < 2e-3  # the quadrature agrees with the closed form
    home = obs[M, M]
    assert home > 0  # the site itself can receive
    assert abs(home - N * ph) < 5 * math.sqrt(N * ph * (1 - ph))
    # The four directions are equally likely (and x <-> y).
    d = np.arange(-M, M + 1)
    right, left = obs[d > 0].sum(), obs[d < 0].sum()
    up, down = obs[:, d > 0].sum(), obs[:, d < 0].sum()
    for a, b in ((right, left), (up, down), (right + left, up + down)):
        assert abs(a - b) < 5 * math.sqrt(a + b)
    # Mean |d| against the law, within 5 standard errors.
    dist = np.hypot(d[:, None], d[None, :])
    mean_law = float((P * dist).sum())
    sd_law = math.sqrt(float((P * dist**2).sum()) - mean_law**2)
    mean_obs = float((obs * dist).sum() / N)
    assert abs(mean_obs - mean_law) < 5 * sd_law / math.sqrt(N)


def _alternative_probs(rmax, rounding=np.trunc, area=False, n=400000):
    """Monte Carlo law of a subtly wrong rule (for the power check)."""
    gen = np.random.default_rng(0)
    u = gen.random(n)
    r = rmax * (np.sqrt(u) if area else u)
    phi = gen.uniform(0, 2 * np.pi, n)
    dx = rounding(r * np.cos(phi)).astype(int)
    dy = rounding(r * np.sin(phi)).astype(int)
    M = int(math.ceil(rmax)) + 1
    P = np.zeros((2 * M + 1, 2 * M + 1))
    np.add.at(P, (dx + M, dy + M), 1.0)
    return P / n, M


def _embed(obs, M, Mbig):
    out = np.zeros((2 * Mbig + 1, 2 * Mbig + 1))
    o = Mbig - M
    out[o:o + obs.shape[0], o:o + obs.shape[1]] = obs
    return out


def test_hop_wraps_periodically(pooled_state):
    """Rmax = 37.3 on L = 16: packets wrap around the torus (negative
    displacements included); the folded law holds (chi^2) and hops count every
    packet displaced by a nonzero vector, even one that wraps back home."""
    L, site, rmax = 16, (3, 5), 37.3
    mass_q = 30000 * Q
    nq, hops = scatter_one_site(pooled_state(L), site, mass_q, rmax, shake=1)
    assert int(nq.sum()) == mass_q and np.all(nq % Q == 0)
    counts = nq // Q
    P, M = displacement_probabilities(rmax, nr=4000, nphi=4096)
    folded = np.zeros((L, L))
    d = np.arange(-M, M + 1)
    for a, dx in enumerate(d):
        for b, dy in enumerate(d):
            folded[(site[0] + dx) % L, (site[1] + dy) % L] += P[a, b]
    chi2, df = chi2_stat(counts, folded)
    assert df > 200
    assert chi2 < chi2_critical(df), (chi2, df)
    p0 = P[M, M]
    N = 30000
    assert abs((N - hops) - N * p0) < 5 * math.sqrt(N * p0 * (1 - p0)) + 1
    assert counts[site] > N - hops  # some packets came back around the torus


# ---- mean-field depinning -------------------------------------------------------------


@pytest.mark.parametrize("nbar", [1.0, 2.0])
def test_mean_field_depinning(nbar):
    """Uniform layer: below gamma_0 every site's first rebound has Rmax < 1,
    nothing moves; above it every site rebounds and a predictable share of
    the packets hops."""
    base = small_params(32, nbar=nbar, delta=0.0)
    g0 = base.gamma_0()
    below = Simulation(base.replace(gamma=0.99 * g0))
    nq0 = below.quanta()
    assert np.all(nq0 == nq0[0, 0])
    rec = below.shake()
    np.testing.assert_array_equal(below.quanta(), nq0)
    assert (rec.hops, rec.bounces, rec.sweeps) == (0, 0, 0)
    assert rec.flight_time == 0.0

    p = base.replace(gamma=1.05 * g0)
    above = Simulation(p)
    rec = above.shake()
    assert rec.bounces == p.L**2  # every site rebounds at the launch, once
    assert rec.hops > 0
    assert not np.array_equal(above.quanta(), nq0)
    # Rmax = xi (alpha gamma)^2 = 1.05^2 everywhere; the packets (floor(n)
    # whole grains, no zero-mass rest) hop with probability 1 - P(home).
    rmax = p.xi * (p.alpha(nbar) * p.gamma) ** 2
    assert math.isclose(rmax, 1.05**2, rel_tol=1e-9)
    npk = p.L**2 * int(nbar)
    ph = p_home_exact(rmax)
    assert abs(rec.hops - npk * (1 - ph)) < 4.5 * math.sqrt(npk * ph * (1 - ph))
    # Uniform velocities: Lap(u) = 0 exactly, a ballistic flight of 2 u_r.
    assert math.isclose(rec.flight_time, 2 * p.alpha(nbar) * p.gamma, rel_tol=1e-5)


# ---- flight -----------------------------------------------------------------------------


@pytest.mark.parametrize("delta", [0.0, 0.5])
def test_flight_time_ballistic(delta):
    """nu = 0: every site that rebounds flies once, ballistically, for 2 u_r.

    gamma is chosen so the fastest launch has u_r ~ 0.6-0.8 (Rmax >= 2)
    while any second rebound, alpha <= n0sq/n1sq = 1/2 of that, has
    Rmax <= xi 0.4^2 < 1. The flight time is then max_i 2 alpha(n_i) gamma
    over the sites with xi (alpha(n_i) gamma)^2 >= 1. Tolerance 1e-5
    relative: ~80 RK4 steps of float32 rounding (each well below 1e-7
    relative) plus the landing bisection's 2^-24 of a step.
    """
    L = 16
    nbar = 1.0
    p0 = small_params(L, nu=0.0, delta=delta, nbar=nbar)
    n_min = nbar * (1 - delta)
    # u_r = 0.586 and 0.795: landings fall mid-step, not on a step boundary.
    gamma = 0.586 / p0.alpha(nbar) if delta == 0 else 0.795 / p0.alpha(n_min)
    p = p0.replace(gamma=gamma)
    with Simulation(p) as sim:
        n = sim.density()
        ur = np.array([[p.alpha(v) * p.gamma for v in row] for row in n])
        flies = p.xi * ur**2 >= 1.0
        assert flies.sum() > L * L // 4
        assert p.xi * (0.5 * ur.max()) ** 2 < 1.0
        rec = sim.shake()
    assert rec.bounces == int(flies.sum())  # the launch only: one flight per site
    assert rec.hops > 0
    want = 2 * ur[flies].max()
    assert math.isclose(rec.flight_time, want, rel_tol=1e-5), (rec.flight_time, want)
    steps = want / p.dt
    assert 0.05 < steps % 1 < 0.95
    assert rec.flight_steps == math.ceil(steps)
    if delta == 0:
        assert math.isclose(want, 2 * p.alpha(nbar) * p.gamma)


@pytest.mark.parametrize("L", [7, 16])
def test_coupling_sums_to_zero(L):
    """sum_i Lap(u)_i = 0 on the torus: exactly for integer-valued u (no
    rounding), and to float32 rounding for random u (each site's five
    operations err by at most 5 * 2^-24 * 8 max|u|)."""
    gen = np.random.default_rng(L)
    ints = gen.integers(-1000, 1000, (L, L)).astype(np.float32)
    lap = laplacian_of(ints).astype(np.float64)
    assert lap.sum() == 0.0
    assert np.abs(lap).max() > 0
    # The stencil itself: neighbours minus four times the site.
    i, j = 1, L - 1
    want = (ints[2, j] + ints[0, j] + ints[i, 0] + ints[i, j - 1]) - 4 * ints[i, j]
    assert lap[i, j] == want
    u = gen.uniform(-3.0, 3.0, (L, L)).astype(np.float32)
    lap = laplacian_of(u).astype(np.float64)
    bound = L * L * 5 * 2.0**-24 * 8 * np.abs(u).max()
    assert abs(lap.sum()) <= bound
    assert np.abs(lap).sum() > 1000 * bound  # the cancellation is not trivial


# ---- determinism ------------------------------------------------------------------------

DET = dict(L=16, gamma=9.0, seed=3)
DET_SHAKES = 4


@pytest.fixture(scope="module")
def det_run():
    sim = Simulation(small_params(**DET))
    for _ in range(DET_SHAKES):
        sim.shake()
    return sim.quanta(), record_dicts(sim.records)


def test_same_seed_same_result(det_run):
    sim = Simulation(small_params(**DET))
    for _ in range(DET_SHAKES):
        sim.shake()
    nq, recs = det_run
    np.testing.assert_array_equal(sim.quanta(), nq)
    assert record_dicts(sim.records) == recs
    assert recs[-1]["hops"] > 0


def test_different_seed_differs(det_run):
    nq, recs = det_run
    sim = Simulation(small_params(**{**DET, "seed": DET["seed"] + 1}))
    assert not np.array_equal(sim.density(), ref.init_layer(small_params(**DET)) / Q)
    for _ in range(DET_SHAKES):
        sim.shake()
    assert not np.array_equal(sim.quanta(), nq)
    assert record_dicts(sim.records) != recs


def test_thread_count_does_not_change_result(det_run, tmp_path):
    nq, recs = det_run
    assert THREADS == 2
    for threads in (1, 2):
        out = run_worker(small_params(**DET), DET_SHAKES, threads, tmp_path, f"t{threads}")
        assert out["threads"] == threads
        np.testing.assert_array_equal(out["nq"], nq)
        assert out["records"] == recs
