"""The NumPy and Numba baselines (tiheap/baselines): conservation, positivity,
the initial layer, the avalanche's stop criterion, the depinning threshold,
and the two baselines against each other where they are deterministic.
Tiny lattices: the whole file runs in well under a minute (Numba compiles
once and caches)."""

from __future__ import annotations

import importlib
import math
import sys
import time

import numpy as np
import pytest

from tiheap.baselines import Model
from tiheap.baselines import numpy_script as ns

L = 16
GAMMA = 10.0


@pytest.fixture(scope="module")
def nb():
    """The Numba baseline, or a clean skip where numba is not installed."""
    return pytest.importorskip("tiheap.baselines.numba_script")


def _max_face_slope2(n: np.ndarray) -> float:
    _, s2x, _, s2y = ns.face_slopes2(n)
    return max(s2x.max(), s2y.max())


def _rough_layer(seed: int) -> np.ndarray:
    """Heaps of a few grains beside empty sites: far steeper than repose."""
    rng = np.random.default_rng(seed)
    n = rng.exponential(1.0, (L, L)) * (rng.random((L, L)) < 0.4)
    n[3, 4] = 6.0
    return n


@pytest.fixture(params=["numpy", "numba"])
def impl(request):
    return ns if request.param == "numpy" else request.getfixturevalue("nb")


def test_mass_positivity_and_cutoff_over_shakes(impl):
    r = impl.simulate(L, GAMMA, 3, seed=1, threads=1)
    assert r.V.shape == r.mass.shape == (4,)
    assert np.all(np.abs(r.mass - r.mass[0]) <= 1e-12 * r.mass[0])
    assert r.n_min.min() >= 0.0
    assert np.all(r.steps > 0) and np.all(r.sweeps > 0)  # mass flew and avalanched
    assert not np.allclose(r.V, r.V[0])  # the layer did change
    assert _max_face_slope2(r.n) <= Model().stop2
    assert r.n.sum() == pytest.approx(r.mass[-1], rel=1e-14)
    assert r.V[-1] == pytest.approx(((r.n * r.n).sum() / r.n.sum()) ** 3, rel=1e-12)


def test_initial_layer_numpy():
    nbar, delta, seed = 1.5, 0.2, 7
    r = ns.simulate(L, GAMMA, 0, seed=seed, nbar=nbar, delta=delta)
    n = nbar * (1.0 + delta * (2.0 * np.random.default_rng(seed).random((L, L)) - 1.0))
    assert r.V[0] == pytest.approx(((n * n).sum() / n.sum()) ** 3, rel=1e-12)
    assert r.mass[0] == pytest.approx(n.sum(), rel=1e-12)
    assert nbar * (1 - delta) <= r.n_min[0] < nbar * (1 - 0.9 * delta)


def test_initial_layer_numba(nb):
    # Numba's np.random is a Mersenne Twister seeded like NumPy's legacy one.
    nbar, delta, seed = 1.5, 0.2, 7
    r = nb.simulate(L, GAMMA, 0, seed=seed, nbar=nbar, delta=delta, threads=1)
    x = np.random.RandomState(seed).random_sample((L, L))
    n = nbar * (1.0 + delta * (2.0 * x - 1.0))
    assert r.V[0] == pytest.approx(((n * n).sum() / n.sum()) ** 3, rel=1e-12)
    assert r.mass[0] == pytest.approx(n.sum(), rel=1e-12)


@pytest.mark.parametrize("scheme", ["adaptive", "limited"])
def test_avalanche_ends_under_cutoff(impl, scheme):
    n = _rough_layer(3)
    m = Model(avalanche=scheme)
    assert _max_face_slope2(n) > 10 * m.stop2
    mass = n.sum()
    sweeps = impl.avalanche(n, m)
    assert sweeps > 5
    assert _max_face_slope2(n) <= m.stop2
    assert abs(n.sum() - mass) <= 1e-12 * mass
    assert n.min() >= (0.0 if scheme == "adaptive" else -1e-12)
    assert n.max() < 6.0  # the spike spread out


@pytest.mark.parametrize("scheme", ["adaptive", "limited"])
def test_avalanche_same_in_both_baselines(nb, scheme):
    a = _rough_layer(4)
    b = a.copy()
    m = Model(avalanche=scheme)
    assert ns.avalanche(a, m) == nb.avalanche(b, m, threads=1)
    np.testing.assert_allclose(a, b, rtol=0, atol=1e-12)


def test_avalanche_adaptive_step_is_tiheaps_rule():
    """2 a / max(3 beta s^2 - 1, 2), a = eta avalanche_dt: the stability bound
    1 / (4 eta (3 beta s^2 - 1)) at a = 1/8, 0.4 of it at the default 0.05."""
    from tiheap.baselines.common import avalanche_dtau
    from tiheap.params import Params

    m = Model()
    assert m.avalanche_dt == Params().avalanche_dt  # the same numerics as tiheap
    assert avalanche_dtau(m.sc2, m) == pytest.approx(0.05)  # at repose
    s2 = 4.0  # a slope of 2
    bound = 1.0 / (4.0 * (3.0 * m.beta * s2 - 1.0))
    assert avalanche_dtau(s2, m) == pytest.approx(0.4 * bound)
    assert avalanche_dtau(s2, Model(avalanche_dt=0.125)) == pytest.approx(bound)
    assert avalanche_dtau(s2, Model(avalanche_dt=0.1)) == pytest.approx(0.8 * bound)
    assert avalanche_dtau(s2, Model(avalanche="limited")) == pytest.approx(0.05)


@pytest.mark.parametrize("factor, moves", [(0.95, False), (1.05, True)])
def test_depinning_threshold_of_a_uniform_layer(impl, factor, moves):
    nbar = 1.0
    gamma = factor * Model().gamma_0(nbar)
    r = impl.simulate(L, gamma, 2, seed=0, nbar=nbar, delta=0.0, threads=1)
    if moves:
        assert np.abs(r.n - nbar).max() > 0.05 and np.all(r.steps > 0)
    else:
        assert np.all(r.n == nbar) and np.all(r.V == 1.0) and np.all(r.steps == 0)


def _flight_state(seed: int):
    """A mid-flight state: random heights, velocities and flying sites (some
    land within the step, some resting ones are pulled up), and a band of
    resting rows (rows 6-8 have no flying site in themselves or a neighbour
    row: the Numba script skips them)."""
    rng = np.random.default_rng(seed)
    n = rng.uniform(0.2, 2.5, (L, L))
    fly = rng.random((L, L)) < 0.7
    fly[5:10] = False
    u = np.where(fly, rng.uniform(-1.5, 2.0, (L, L)), 0.0)
    h = np.where(fly, rng.uniform(0.0, 0.03, (L, L)), 0.0)
    return n, u, h, fly


@pytest.mark.parametrize("nblk", [1, 3])
@pytest.mark.parametrize("dt", [0.01, 0.04])
def test_flight_step_same_in_both_baselines(nb, nblk, dt):
    """One RK4 step of the Numba script (the nested form of RK4 for the step's
    affine system, row skipping, bounce lists) against the NumPy script's
    classical tableau: the same u, h, flying sites and set-aside masses."""
    m = Model(dt=dt)
    n, u, h, fly = _flight_state(5)
    n1, fly1 = n.copy(), fly.copy()
    h1, u1 = ns.flight_step(n1, h.copy(), u.copy(), fly1, m, np.random.default_rng(0))
    n2 = n.copy()
    cnt = fly.sum(axis=1).astype(np.int64)
    u2, h2 = np.full((L, L), 7.0), np.full((L, L), 7.0)  # stale values must be overwritten
    cnt2 = np.full(L, L, np.int64)
    bsite, bmass, brmax = np.zeros(L * L, np.int64), np.zeros(L * L), np.zeros(L * L)
    bcount = np.zeros(nblk, np.int64)
    work = np.zeros((nblk, nb._NBUF, L))
    nfly = nb._flight_step(n2, u.copy(), h.copy(), cnt, u2, h2, cnt2, bsite, bmass, brmax,
                           bcount, work, m.nu, m.dt, m.xi, m.n0sq, m.n1sq)
    landed = (h + m.dt * u < 0) & fly
    assert landed.sum() > 5 and (fly1 & ~fly).any()  # landings and lift-offs happened
    assert not fly1[6:9].any()  # the skipped rows stayed at rest
    np.testing.assert_allclose(u2, u1, rtol=0, atol=1e-13)
    np.testing.assert_allclose(h2, h1, rtol=0, atol=1e-13)
    assert np.array_equal((u2 != 0) | (h2 != 0), fly1) and nfly == fly1.sum()  # rest: u = h = 0
    np.testing.assert_array_equal(cnt2, fly1.sum(axis=1))
    sites = np.concatenate([bsite[(b * L // nblk) * L:][:bcount[b]] for b in range(nblk)])
    masses = np.concatenate([bmass[(b * L // nblk) * L:][:bcount[b]] for b in range(nblk)])
    assert sites.size > 0 and np.all(np.diff(sites) > 0)  # row-major order
    bounced = np.zeros(L * L, bool)
    bounced[sites] = True
    bounced = bounced.reshape(L, L)
    assert np.all(n2[bounced] == 0.0) and np.array_equal(n2[~bounced], n[~bounced])
    np.testing.assert_array_equal(masses, n.reshape(-1)[sites])
    # the NumPy script's bouncers are the sites that landed and still fly
    assert np.array_equal(bounced, landed & fly1)


def test_numba_hops_conserve_mass_and_stay_in_range(nb):
    """The serial scatter: every packet lands within trunc(Rmax) of its site
    (periodically), whole grains first and the leftover last, mass exact."""
    n = np.zeros((L, L))
    bsite = np.zeros(L * L, np.int64)
    bmass, brmax = np.zeros(L * L), np.zeros(L * L)
    bsite[:2], bmass[:2], brmax[:2] = [0, 5 * L + 5], [2.75, 3.0], [3.5, 2.0]
    bcount = np.array([2], np.int64)
    rng = np.array([12345], np.uint64)
    packets = nb._scatter(n, bsite, bmass, brmax, bcount, rng)
    assert packets == 3 + 3  # floor(m) + 1, without the empty leftover of m = 3
    assert n.sum() == pytest.approx(5.75, abs=1e-15) and bcount[0] == 0
    i, j = np.nonzero(n)
    di = np.minimum(i, L - i)  # periodic distance from site (0, 0) ...
    near0 = (di <= 3) & (np.minimum(j, L - j) <= 3)
    near5 = (np.abs(i - 5) <= 2) & (np.abs(j - 5) <= 2)  # ... and from (5, 5)
    assert np.all(near0 | near5)
    assert rng[0] != 12345  # the stream advanced


def test_numba_result_does_not_depend_on_threads(nb):
    numba = pytest.importorskip("numba")
    if numba.config.NUMBA_NUM_THREADS < 2:
        pytest.skip("needs 2 Numba threads")
    a = nb.run(L, GAMMA, 2, seed=2, threads=1)
    b = nb.run(L, GAMMA, 2, seed=2, threads=2)
    assert np.array_equal(a, b)
    assert numba.get_num_threads() == numba.config.NUMBA_NUM_THREADS  # restored


def test_seconds_per_shake(impl):
    # A difference of two timings: each the fastest of 3 (noise only adds
    # time), 7 shakes apart at L = 16 (about 20 ms of Numba work, 0.6 s of
    # NumPy), so noise cannot make it negative, and a sign error or timing the
    # wrong run would; the arithmetic is checked below.
    t = impl.seconds_per_shake(L, GAMMA, 1, 8, threads=1, repeats=3)
    assert math.isfinite(t) and 0.0 < t < 30.0


def test_seconds_per_shake_is_the_difference_per_shake():
    from tiheap.baselines import common

    calls = []

    def fake_run(L, gamma, shakes, seed=0, threads=None):
        calls.append(shakes)
        time.sleep(0.02 * shakes)
        return np.zeros((L, L))

    t = common.seconds_per_shake(fake_run, 8, GAMMA, 2, 7)
    assert calls == [1, 2, 7]  # warm-up, first, last
    assert 0.015 < t < 0.2  # 0.02 s per shake, plus whatever the machine adds


def test_unknown_parameter_is_refused():
    with pytest.raises(TypeError, match="unknown model parameter"):
        ns.run(8, GAMMA, 1, gama=3.0)
    with pytest.raises(ValueError, match="avalanche"):
        Model(avalanche="implicit")


def test_missing_numba_is_a_clear_import_error(monkeypatch):
    monkeypatch.setitem(sys.modules, "numba", None)  # import numba now raises ImportError
    monkeypatch.delitem(sys.modules, "tiheap.baselines.numba_script", raising=False)
    importlib.reload(importlib.import_module("tiheap.baselines"))  # still imports
    with pytest.raises(ImportError, match=r'pip install -e "\.\[baselines\]"'):
        importlib.import_module("tiheap.baselines.numba_script")


def test_agreement_summary_and_table():
    from tiheap.baselines.agreement import format_agreement, ln_volumes, summarize

    a = ln_volumes("numpy", 8, GAMMA, 2, [0, 1, 2])
    assert a.shape == (3, 3) and np.all(np.isfinite(a))
    res = summarize({"tiheap": a, "numpy": a + 0.1}, ks=[0, 2])
    mean, se = res["numpy"][2]
    assert mean == pytest.approx(a[:, 2].mean() + 0.1)
    assert se == pytest.approx(a[:, 2].std(ddof=1) / np.sqrt(3))
    table = format_agreement(res)
    assert "z(numpy)" in table and len(table.splitlines()) == 3
    with pytest.raises(ValueError, match="unknown implementation"):
        ln_volumes("fortran", 8, GAMMA, 1, [0])


def test_baselines_default_to_tiheaps_dt():
    """Equal numerics by default: a timing against tiheap compares the same step."""
    from tiheap.params import Params

    assert Model().dt == Params().dt
