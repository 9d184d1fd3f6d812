"""Heap census, structure factor, R growth, collapse: synthetic data with known answers.

Pure NumPy/SciPy (tiheap.analysis.fields and .scaling import no Taichi); fast.
"""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest

from tiheap.analysis import fields, scaling
from tiheap.params import QUANTA_PER_GRAIN


def _torus_bruteforce(mask: np.ndarray) -> int:
    """Components of a mask on the torus by flood fill (the oracle)."""
    L, M = mask.shape
    seen = np.zeros_like(mask, dtype=bool)
    count = 0
    for i in range(L):
        for j in range(M):
            if mask[i, j] and not seen[i, j]:
                count += 1
                stack = [(i, j)]
                seen[i, j] = True
                while stack:
                    a, b = stack.pop()
                    for da, db in ((1, 0), (-1, 0), (0, 1), (0, -1)):
                        c, d = (a + da) % L, (b + db) % M
                        if mask[c, d] and not seen[c, d]:
                            seen[c, d] = True
                            stack.append((c, d))
    return count


# ---- heap census ----------------------------------------------------------------


def test_two_heaps_touching_across_the_periodic_edge_are_one():
    n = np.full((16, 16), 0.5)
    n[0:3, 5:8] = 3.0  # touches the top edge ...
    n[14:16, 6:7] = 2.0  # ... and continues from the bottom edge
    c = fields.heap_census(n)
    assert c.heaps == 1
    assert c.heap_sites.tolist() == [9 + 2]
    # Across the left/right edge and through a corner (all four corners 4-connected).
    m = np.full((10, 12), 0.1)
    m[4, 0] = m[4, 11] = 5.0
    m[0, 0] = m[9, 0] = m[0, 11] = m[9, 11] = 5.0
    c2 = fields.heap_census(m)
    assert c2.heaps == 2
    assert sorted(c2.heap_sites.tolist()) == [2, 4]
    # Not touching (a gap of one row at the edge): two heaps.
    n2 = np.full((16, 16), 0.5)
    n2[0:3, 5:8] = 3.0
    n2[14, 6] = 2.0
    n2[13, 6] = 2.0
    assert fields.heap_census(n2).heaps == 2


def test_checkerboard_is_no_heap_with_the_default_min_sites():
    L = 8
    i, j = np.indices((L, L))
    n = 1.0 + 0.5 * ((i + j) % 2 * 2 - 1)  # 0.5 / 1.5, mean 1
    c = fields.heap_census(n)
    assert c.threshold == 1.0
    assert c.heaps == 0 and c.gas_fraction == 1.0 and c.mean_heap_mass == 0.0
    # Every other site is above the mean, each isolated: with min_sites = 1 they
    # are L^2 / 2 one-site heaps.
    c1 = fields.heap_census(n, min_sites=1)
    assert c1.heaps == L * L // 2
    assert c1.gas_fraction == pytest.approx(0.5 * L * L / 2 / (L * L))
    # A uniform layer: nothing above its mean.
    u = fields.heap_census(np.full((8, 8), 2.0))
    assert u.heaps == 0 and u.gas_fraction == 1.0


def test_labels_match_a_flood_fill_on_the_torus():
    rng = np.random.default_rng(1)
    for p in (0.3, 0.5, 0.6):
        mask = rng.random((23, 17)) < p
        labels, count = fields.label_torus(mask)
        assert count == _torus_bruteforce(mask)
        assert set(np.unique(labels[mask])) == set(range(1, count + 1))
        assert (labels[~mask] == 0).all()
        # Every 4-neighbour pair of mask sites (periodic) carries one label.
        for ax in (0, 1):
            nb = np.roll(labels, 1, axis=ax)
            both = mask & np.roll(mask, 1, axis=ax)
            assert (labels[both] == nb[both]).all()


def test_heap_plus_gas_is_total_exactly_in_quanta():
    rng = np.random.default_rng(7)
    for _trial in range(20):
        L = int(rng.integers(4, 40))
        nq = rng.integers(0, 5 * QUANTA_PER_GRAIN, size=(L, L)).astype(np.int32)
        c = fields.heap_census(nq, per_grain=QUANTA_PER_GRAIN, min_sites=int(rng.integers(1, 4)))
        assert c.exact
        # Three independent integer sums: the identity is checked, not built in.
        assert c.heap_quanta + c.gas_quanta == c.total_quanta == int(nq.sum(dtype=np.int64))
        assert c.heap_quanta == int(np.rint(c.heap_masses * QUANTA_PER_GRAIN).sum())
        assert 0.0 <= c.gas_fraction <= 1.0
        assert c.gas_fraction == c.gas_quanta / c.total_quanta
    # Float input: the same sums in float64, within the recursive-summation bound.
    n = rng.random((64, 64)) * 3
    c = fields.heap_census(n)
    assert not c.exact
    bound = 2 * n.size * 2.0**-53 * np.abs(n).sum()
    assert abs(c.heap_mass + c.gas_mass - c.total_mass) <= bound


def test_census_threshold_and_masses():
    n = np.zeros((12, 12))
    n[2:4, 2:4] = 2.0  # a heap of 4 sites, mass 8
    n[8, 8:11] = 1.0  # a heap of 3 sites, mass 3
    n[6, 0] = 0.5  # gas
    c = fields.heap_census(n, threshold=0.4)
    assert c.heaps == 2
    assert sorted(c.heap_masses.tolist()) == [3.0, 8.0]
    assert c.mean_heap_mass == 5.5
    assert c.gas_mass == 0.5 and c.gas_fraction == 0.5 / 11.5
    assert fields.heap_census(n, threshold=1.5).heaps == 1  # strict: n = 1 is not above 1
    with pytest.raises(ValueError):
        fields.heap_census(np.zeros((4, 4)))


# ---- structure factor -------------------------------------------------------------


def test_q1_of_a_sine_pattern_is_its_wave_number():
    L = 64
    x, y = np.indices((L, L))
    for m in (1, 4, 8, 16, 32):
        n = 1.0 + 0.5 * np.cos(2 * np.pi * m * x / L + 0.3)  # the phase keeps m = L/2
        rs = fields.radial_structure_factor(n)
        assert rs.q1 == pytest.approx(2 * np.pi * m / L, rel=1e-10)
        assert rs.R == pytest.approx(L / m, rel=1e-10)
    # A diagonal wave vector (3, 4): |m| = 5, found in the shell s = 5.
    n = 2.0 + np.cos(2 * np.pi * (3 * x + 4 * y) / L)
    rs = fields.radial_structure_factor(n)
    assert rs.q1 == pytest.approx(2 * np.pi * 5 / L, rel=1e-10)
    assert int(np.argmax(rs.S)) == 5


def test_radial_S_parseval_and_mode_counts():
    rng = np.random.default_rng(3)
    for L in (16, 17, 32):
        n = rng.random((L, L))
        rs = fields.radial_structure_factor(n)
        # Shells 0..L//2 hold the modes with round(|m|) <= L//2 of the full plane.
        mx = np.fft.fftfreq(L) * L
        s = np.rint(np.hypot(mx[:, None], mx[None, :])).astype(int)
        assert rs.modes.tolist() == np.bincount(s[s <= L // 2].ravel()).tolist()
        full = np.abs(np.fft.fft2(n - n.mean())) ** 2 / L**2
        ref = np.bincount(s[s <= L // 2], weights=full[s <= L // 2]) / rs.modes
        ref[0] = 0.0
        np.testing.assert_allclose(rs.S, ref, rtol=1e-10, atol=1e-14)
        # With all shells (to the corners), Parseval: sum_m S = sum (n - nbar)^2.
        assert full.sum() == pytest.approx(((n - n.mean()) ** 2).sum(), rel=1e-10)
    assert fields.radial_structure_factor(np.full((8, 8), 3.0)).q1 == 0.0


def test_shake_observables_from_quanta():
    L = 32
    x, _ = np.indices((L, L))
    n = 1.0 + 0.8 * np.sin(2 * np.pi * 4 * x / L)
    nq = np.rint(n * QUANTA_PER_GRAIN).astype(np.int32)
    obs = fields.shake_observables(nq)
    assert set(obs) == {"heaps", "mean_heap_mass", "gas_fraction", "q1"}
    assert isinstance(obs["heaps"], int) and obs["heaps"] == 4  # four stripes round the torus
    assert obs["q1"] == pytest.approx(2 * np.pi * 4 / L, rel=1e-6)
    above = nq > nq.mean()
    assert obs["mean_heap_mass"] == nq[above].sum() / QUANTA_PER_GRAIN / 4
    assert obs["gas_fraction"] == nq[~above].sum() / nq.sum()


# ---- growth of R ------------------------------------------------------------------------


def test_length_growth_slope_and_window():
    k = np.arange(0, 101)
    R = 3.0 * np.maximum(k, 1) ** 0.4
    g = scaling.length_growth(k, R)
    assert g["fit"].slope == pytest.approx(0.4, abs=1e-12) and g["source"] == "all k >= 1"
    g2 = scaling.length_growth(k, R, window=(10, 50))
    assert g2["n"] == 41 and g2["fit"].slope == pytest.approx(0.4, abs=1e-12)
    # Window from V: flat to k0 = 10, V ~ k^1.2 to ks = 60, then flat; R = V^(1/3).
    kk = np.maximum(k, 1).astype(float)
    V = np.clip(kk, 10, 60) ** 1.2
    g3 = scaling.length_growth(k, V ** (1 / 3), V=V)
    assert g3["source"].startswith("fast growth")
    assert g3["window"][0] == pytest.approx(10, rel=0.05)
    assert g3["window"][1] == pytest.approx(60, rel=0.05)
    assert g3["fit"].slope == pytest.approx(0.4, abs=0.02)


# ---- scaling collapse ---------------------------------------------------------------------


def _field_with_spectrum(L: int, spectrum, seed: int) -> np.ndarray:
    """A real field whose |FFT|^2 / L^2 is spectrum(shell) exactly (random phases)."""
    rng = np.random.default_rng(seed)
    w = np.fft.fft2(rng.standard_normal((L, L)))
    mx = np.fft.fftfreq(L) * L
    s = np.rint(np.hypot(mx[:, None], mx[None, :]))
    amp = np.sqrt(spectrum(s) * L**2)
    f = w / np.abs(w) * amp
    f[0, 0] = 0.0
    return 1.0 + np.fft.ifft2(f).real


def test_collapse_is_zero_for_self_similar_and_positive_otherwise():
    L = 256

    def shape(x, a=2.0):
        return x**a * np.exp(-(x**2))

    curves_ss, curves_not = [], []
    for i, s_R in enumerate((6.0, 9.0, 13.5, 20.0)):  # R = L / s_R grows 3.3x
        # Self-similar: S = R^2 F(q R) (amplitude and shape fixed).
        n = _field_with_spectrum(L, lambda s, s_R=s_R: (L / s_R) ** 2 * 1e-6
                                 * shape(s / s_R), seed=i)
        curves_ss.append(fields.radial_structure_factor(n).S)
        # Not self-similar: the low-q side sharpens as R grows.
        n2 = _field_with_spectrum(L, lambda s, s_R=s_R, a=1.0 + 1.5 * i: 1e-6
                                  * shape(s / s_R, a), seed=10 + i)
        curves_not.append(fields.radial_structure_factor(n2).S)
    q = 2 * np.pi * np.arange(L // 2 + 1) / L
    for norm in ("variance", "q1^2"):
        ss = scaling.scaling_collapse(q, curves_ss, normalize=norm)
        assert ss.spread < 0.02, (norm, ss.spread)
        assert np.isfinite(ss.spread_x).all()
    bad = scaling.scaling_collapse(q, curves_not)
    assert bad.spread > 0.2
    # q1^2 S also sees an amplitude that changes: same shapes, variance x 4 each time.
    amp = [c * 4.0**i for i, c in enumerate(curves_ss)]
    assert scaling.scaling_collapse(q, amp, normalize="variance").spread < 0.02
    assert scaling.scaling_collapse(q, amp, normalize="q1^2").spread > 1.0


# ---- heap-size distribution -----------------------------------------------------------------


def test_heap_size_distribution_is_a_density():
    rng = np.random.default_rng(0)
    parts = [rng.exponential(5.0, 200), rng.exponential(5.0, 300)]
    d = scaling.heap_size_distribution(parts, bins=10)
    assert d["n_heaps"] == 500
    assert (d["density"] * np.diff(d["edges"])).sum() == pytest.approx(1.0)
    assert d["mean_mass"] == pytest.approx(np.concatenate(parts).mean())
    c = fields.heap_census(np.pad(np.full((3, 3), 4.0), 5))
    d2 = scaling.heap_size_distribution([c], bins=3, scaled=False)
    assert d2["n_heaps"] == 1 and math.isclose(d2["mean_mass"], 36.0)


def test_importable_without_taichi():
    code = ("import sys, tiheap.analysis.fields, tiheap.analysis.scaling; "
            "assert 'taichi' not in sys.modules, 'taichi imported'")
    subprocess.run([sys.executable, "-c", code], check=True)


def test_the_old_module_name_warns_and_names_the_new_home():
    """tiheap.analysis.coarsening (before issue #20's split) still answers every
    old name, with a DeprecationWarning that says where the name lives now."""
    import warnings

    from tiheap.analysis import coarsening

    with pytest.warns(DeprecationWarning, match="import heap_census from tiheap.analysis.fields"):
        assert coarsening.heap_census is fields.heap_census
    with pytest.warns(DeprecationWarning, match="tiheap.analysis.scaling"):
        assert coarsening.scaling_collapse is scaling.scaling_collapse
    assert set(coarsening.MOVED) == set(fields.__all__) | set(scaling.__all__)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(AttributeError):
            coarsening.no_such_name  # noqa: B018
