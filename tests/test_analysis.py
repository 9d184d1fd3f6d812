"""Tests for tiheap.analysis: stage fits, bootstrap, depinning, line fits, predictability."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tiheap.analysis import (
    DEFAULT_MIN_RISE,
    StageFit,
    bisect_threshold,
    critical_gamma,
    ensemble_fit,
    fit_stages,
    grew,
    grew_fraction,
    linear_fit,
    loglog_slope,
    mean_field_gamma0,
    onset_spread,
    onset_spread_by_gamma,
)

NOISE = 0.05  # multiplicative lognormal noise: ln V += N(0, 0.05^2)


def synth(
    K: int,
    k0: float,
    z: float,
    ks: float | None,
    *,
    V0: float = 2.0,
    sigma: float = NOISE,
    rng: np.random.Generator | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """V(k), k = 0..K, from the three-stage model times lognormal noise."""
    k = np.arange(K + 1, dtype=np.float64)
    x = np.log(np.maximum(k, 1.0))
    x0 = math.log(k0)
    xs = math.log(ks) if ks is not None else math.inf
    y = math.log(V0) + z * (np.clip(x, x0, xs) - x0)
    if sigma > 0:
        assert rng is not None
        y = y + rng.normal(0.0, sigma, k.size)
    return k, np.exp(y)


# --- fit_stages ---------------------------------------------------------------

CASES = [
    # (K, k0, z, ks)
    (100, 5.0, 1.5, 40.0),
    (50, 3.0, 2.0, 20.0),
    (100, 7.5, 0.5, 60.0),
    (50, 1.0, 2.0, 15.0),  # growing from the first shake
    (100, 10.0, 1.0, None),  # no saturation within K
    (200, 20.0, 0.8, None),
    (50, 1.0, 1.0, None),
]


@pytest.mark.parametrize("K,k0,z,ks", CASES)
@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_fit_recovers_parameters_with_noise(K, k0, z, ks, seed):
    rng = np.random.default_rng(1000 * seed + K)
    f = fit_stages(*synth(K, k0, z, ks, rng=rng))
    assert f.grew
    assert f.n_points == K
    # Tolerances for 5% lognormal noise (worst over 200 trials is about half of these).
    assert abs(math.log(f.k0 / k0)) < 0.25
    assert abs(f.z / z - 1.0) < 0.15
    assert f.saturated == (ks is not None)
    if ks is None:
        assert f.ks is None
    else:
        assert abs(math.log(f.ks / ks)) < 0.15
        assert abs(f.logVs - (math.log(2.0) + z * math.log(ks / k0))) < 0.05
    # c and k0 are correlated (worst over 100 seeds: 0.11)
    assert abs(f.logV0 - math.log(2.0)) < 0.15


@pytest.mark.parametrize(
    "k0,z,ks", [(4.3, 1.2, 23.7), (4.3, 1.2, None), (1.0, 1.0, None), (2.5, 3.0, 10.0)]
)
def test_fit_noise_free_is_exact(k0, z, ks):
    f = fit_stages(*synth(50, k0, z, ks, sigma=0.0))
    assert f.grew and f.saturated == (ks is not None)
    assert f.k0 == pytest.approx(k0, rel=2e-3)
    assert f.z == pytest.approx(z, rel=2e-3)
    if ks is not None:
        assert f.ks == pytest.approx(ks, rel=2e-3)
    assert f.rss < 1e-5


def test_fit_ignores_initial_layer_and_scale():
    rng = np.random.default_rng(5)
    k, V = synth(60, 6.0, 1.3, 30.0, rng=rng)
    a = fit_stages(k, V)
    V2 = V.copy()
    V2[0] = 1e6  # the initial layer (k = 0) is not fitted
    b = fit_stages(k, V2)
    assert a == b
    c = fit_stages(k, 10.0 * V)  # V -> 10 V shifts only the levels
    assert c.k0 == pytest.approx(a.k0) and c.z == pytest.approx(a.z)
    assert c.ks == pytest.approx(a.ks)
    assert c.logV0 == pytest.approx(a.logV0 + math.log(10.0))
    # unsorted input gives the same fit
    p = rng.permutation(k.size)
    assert fit_stages(k[p], V[p]) == a


def test_predict_matches_model():
    k, V = synth(50, 4.0, 1.5, 25.0, sigma=0.0)
    f = fit_stages(k, V)
    np.testing.assert_allclose(f.predict(k[1:]), V[1:], rtol=5e-3)
    assert f.rise == pytest.approx(1.5 * math.log(25.0 / 4.0), rel=1e-3)


@pytest.mark.parametrize("seed", range(5))
def test_no_growth(seed):
    rng = np.random.default_rng(seed)
    f = fit_stages(*synth(50, 5.0, 0.0, None, rng=rng))
    assert isinstance(f, StageFit)
    assert not f.grew and not f.saturated
    assert f.k0 is None and f.z is None and f.ks is None
    assert f.logV0 == f.logVs
    assert abs(f.logV0 - math.log(2.0)) < 0.05
    # A real but small rise (V x 1.26 over the run) is below the ln 1.5 threshold.
    g = fit_stages(*synth(50, 5.0, 0.1, None, rng=rng))
    assert not g.grew
    # ... and counts as growth with a lower threshold.
    h = fit_stages(*synth(50, 5.0, 0.1, None, sigma=0.0), min_rise=0.1)
    assert h.grew and h.z == pytest.approx(0.1, rel=1e-2)


def test_decreasing_series_did_not_grow():
    f = fit_stages(*synth(50, 5.0, -1.0, 20.0, sigma=0.0))
    assert not f.grew and f.k0 is None
    assert DEFAULT_MIN_RISE == pytest.approx(math.log(1.5))


def test_saturation_false_positive_rate_is_small():
    rng = np.random.default_rng(11)
    sat = [fit_stages(*synth(60, 5.0, 1.0, None, rng=rng)).saturated for _ in range(100)]
    assert sum(sat) <= 3  # under 1% expected with bic_margin = 6


def test_short_plateau_is_not_saturation():
    # Saturation 2 shakes before K: fewer than min_plateau = 3 points.
    f = fit_stages(*synth(50, 5.0, 1.5, 49.0, sigma=0.0))
    assert f.grew and not f.saturated and f.ks is None


def test_fit_rejects_bad_input():
    with pytest.raises(ValueError):
        fit_stages([0, 1, 2, 3], [1.0, 1.0, 2.0, 3.0])  # 3 points with k >= 1
    with pytest.raises(ValueError):
        fit_stages(np.arange(10), np.r_[1.0, np.ones(8), 0.0])
    with pytest.raises(ValueError):
        fit_stages(np.arange(10), np.ones(9))
    # V(0) = 0 is fine: it is not fitted
    fit_stages(np.arange(10), np.r_[0.0, np.ones(9)])


# --- ensemble_fit -------------------------------------------------------------


def _ensemble(
    n_runs: int, rng: np.random.Generator, n_flat: int = 0, k0_scatter: float = 0.0
) -> np.ndarray:
    """Runs of K = 50 with k0 = 5, z = 1.5, ks = 30 and run-to-run scatter.

    Every run has its own level (V0 x lognormal 0.1) and exponent (z + N(0, 0.1));
    these keep the mean of ln V exactly of the model's form. A scatter of k0
    (natural-log sd `k0_scatter`) rounds the corner of the mean curve.
    """
    runs = []
    for r in range(n_runs):
        if r < n_flat:
            runs.append(synth(50, 5.0, 0.0, None, rng=rng)[1])
        else:
            k0 = 5.0 * math.exp(rng.normal(0.0, k0_scatter))
            z = 1.5 + rng.normal(0.0, 0.1)
            V0 = 2.0 * math.exp(rng.normal(0.0, 0.1))
            runs.append(synth(50, k0, z, 30.0, V0=V0, rng=rng)[1])
    return np.array(runs)


def test_ensemble_fit_bootstrap_errors_finite_and_shrink():
    rng = np.random.default_rng(21)
    k = np.arange(51.0)
    small = ensemble_fit(k, _ensemble(6, rng), n_boot=100, seed=1)
    large = ensemble_fit(k, _ensemble(96, rng), n_boot=100, seed=1)
    scattered = ensemble_fit(k, _ensemble(16, rng, k0_scatter=0.2), n_boot=100, seed=1)
    for res in (small, large, scattered):
        assert res.fit.grew and res.fit.saturated
        assert len(res.runs) == res.n_runs
        assert res.frac_grew == 1.0 and res.frac_grew_se == 0.0
        for name in ("k0", "log10_k0", "z", "ks"):
            e = res[name]
            assert math.isfinite(e.mean_fit) and e.mean_fit_se > 0
            lo, hi = e.mean_fit_ci68
            assert lo <= hi
            assert e.mean_fit_defined_frac == 1.0
            assert math.isfinite(e.mean) and e.sem > 0
            assert e.median_ci68[0] <= e.median <= e.median_ci68[1]
            assert e.n_defined == res.n_runs
        assert abs(math.log(res["k0"].mean_fit / 5.0)) < 0.2
        assert abs(res["z"].mean_fit / 1.5 - 1) < 0.1
        assert abs(math.log(res["ks"].mean_fit / 30.0)) < 0.1
    # 16x the runs: errors ~ 4x smaller; demand at least 2x (an error from 6 runs
    # is itself uncertain by ~30%).
    for name in ("log10_k0", "z", "ks"):
        assert large[name].mean_fit_se < small[name].mean_fit_se / 2.0, name
        assert large[name].sem < small[name].sem / 2.0, name
        assert large[name].median_err < small[name].median_err / 2.0, name
    # The bootstrap error of z matches the run-to-run scatter of z (0.1) / sqrt(n_runs)
    # (0.9-1.25 of it over 12 seeds).
    assert large["z"].mean_fit_se == pytest.approx(0.1 / math.sqrt(96), rel=0.35)


def test_ensemble_fit_fraction_grew_and_determinism():
    rng = np.random.default_rng(22)
    V = _ensemble(12, rng, n_flat=4)
    k = np.arange(51.0)
    a = ensemble_fit(k, V, n_boot=50, seed=3)
    b = ensemble_fit(k, V, n_boot=50, seed=3)
    assert a.frac_grew == pytest.approx(8 / 12)
    assert a.frac_grew_se == pytest.approx(math.sqrt((8 / 12) * (4 / 12) / 12))
    assert [f.grew for f in a.runs] == [False] * 4 + [True] * 8
    assert a["k0"] == b["k0"] and a["z"].mean_fit_ci68 == b["z"].mean_fit_ci68
    assert a["z"].n_defined == 8  # the flat runs have no z
    with pytest.raises(ValueError):
        ensemble_fit(k, V[:, :-1])


def test_ensemble_fit_no_growth_gives_none():
    rng = np.random.default_rng(23)
    V = np.array([synth(40, 5.0, 0.0, None, rng=rng)[1] for _ in range(6)])
    res = ensemble_fit(np.arange(41.0), V, n_boot=30)
    assert not res.fit.grew
    for name in ("k0", "z", "ks"):
        e = res[name]
        assert e.mean_fit is None and e.median is None and e.n_defined == 0
        assert e.mean_fit_se is None
    assert res["k0"].mean_fit_defined_frac == 0.0
    assert res.frac_grew == 0.0
    json.dumps(res.to_dict(), allow_nan=False)  # strict JSON



# --- depinning ----------------------------------------------------------------


def test_bisection_finds_threshold():
    calls: list[float] = []

    def crit(g: float) -> bool:
        calls.append(g)
        return g > 2.345678

    est, lo, hi, n = bisect_threshold(crit, 1.0, 4.0, 1e-3)
    assert lo <= 2.345678 <= hi and hi - lo <= 1e-3
    assert abs(est - 2.345678) <= 0.5e-3
    assert n == len(calls) == 2 + math.ceil(math.log2(3.0 / 1e-3))
    _, _, _, n2 = bisect_threshold(crit, 1.0, 4.0, 1e-3, check_bracket=False)
    assert n2 == n - 2


@settings(max_examples=50, deadline=None)
@given(
    thr=st.floats(0.0, 1.0, exclude_min=True, exclude_max=True),
    tol=st.floats(1e-6, 0.1),
)
def test_bisection_property(thr, tol):
    est, lo, hi, _ = bisect_threshold(lambda g: g >= thr, 0.0, 1.0, tol)
    assert lo <= thr <= hi and hi - lo <= tol
    assert abs(est - thr) <= tol / 2 + 1e-15


def test_bisection_rejects_unbracketed():
    with pytest.raises(ValueError):
        bisect_threshold(lambda g: g > 5.0, 6.0, 7.0, 0.1)  # True at lo
    with pytest.raises(ValueError):
        bisect_threshold(lambda g: g > 5.0, 1.0, 2.0, 0.1)  # False at hi
    with pytest.raises(ValueError):
        bisect_threshold(lambda g: g > 5.0, 1.0, 9.0, 0.0)


def test_grew_criterion():
    V = np.ones((4, 11))
    V[:2, -1] = 1.2  # 2 of 4 runs grew by 20%
    assert grew_fraction(V) == 0.5
    assert not grew(V)  # strictly more than half needed
    V[2, -1] = 1.1  # exactly the factor counts
    assert grew_fraction(V) == 0.75 and grew(V)
    assert not grew(V, factor=1.15)
    assert grew(V[0])  # a single run
    # With a synthetic V(K)/V(0) rising with gamma, the bisection lands on the threshold.
    rng = np.random.default_rng(0)

    def runs_at(g: float) -> np.ndarray:
        rise = np.exp(np.clip(g - 3.0, 0.0, None) + rng.normal(0, 0.005, 5))
        return np.stack([np.ones(5), rise], axis=1)

    # ln(1.1) = 0.0953: threshold at gamma = 3.0953 (up to the noise)
    est, _, _, _ = bisect_threshold(lambda g: grew(runs_at(g)), 2.0, 5.0, 1e-3)
    assert est == pytest.approx(3.0 + math.log(1.1), abs=0.02)


def test_mean_field_gamma0():
    assert mean_field_gamma0(1.0) == pytest.approx(2.05, abs=0.005)
    assert mean_field_gamma0(2.0) == pytest.approx(5.74, abs=0.005)
    assert mean_field_gamma0(3.0) == pytest.approx(11.88, abs=0.005)
    g = mean_field_gamma0(np.array([1.0, 2.0, 3.0]))
    assert isinstance(g, np.ndarray) and g.shape == (3,)
    assert isinstance(mean_field_gamma0(1.0), float)
    # thresholds scale as sqrt(1/xi); defaults n0sq = 1/3, n1sq = 2/3
    assert mean_field_gamma0(1.0, xi=4 * 5.959) == pytest.approx(mean_field_gamma0(1.0) / 2)
    assert mean_field_gamma0(0.0, xi=1.0) == pytest.approx(2.0)


def test_loglog_slope():
    x = np.array([2.0, 3.0, 5.0, 8.0, 13.0])
    f = loglog_slope(x, 7.0 * x**-1.7)
    assert f.slope == pytest.approx(-1.7)
    assert f.intercept == pytest.approx(math.log10(7.0))
    assert f.r2 == pytest.approx(1.0)
    with pytest.raises(ValueError):
        loglog_slope([1.0, 2.0], [1.0, -1.0])


# --- linear_fit ---------------------------------------------------------------


def test_linear_fit_exact_and_edge_cases():
    f = linear_fit([0.0, 1.0, 2.0, 3.0], [1.0, 3.0, 5.0, 7.0])
    assert (f.slope, f.intercept, f.n) == (pytest.approx(2.0), pytest.approx(1.0), 4)
    assert f.r2 == pytest.approx(1.0) and f.slope_err == pytest.approx(0.0, abs=1e-12)
    two = linear_fit([1.0, 2.0], [0.0, 1.0])
    assert math.isnan(two.slope_err) and math.isnan(two.intercept_err)
    with pytest.raises(ValueError):
        linear_fit([1.0, 1.0, 1.0], [1.0, 2.0, 3.0])
    with pytest.raises(ValueError):
        linear_fit([1.0], [1.0])
    with pytest.raises(ValueError):
        linear_fit([1.0, 2.0], [1.0, np.nan])


def test_linear_fit_known_values():
    # Hand-computed: x = 1..5, y = [2, 4, 5, 4, 5]
    f = linear_fit([1, 2, 3, 4, 5], [2, 4, 5, 4, 5])
    assert f.slope == pytest.approx(0.6)
    assert f.intercept == pytest.approx(2.2)
    # RSS = 2.4, s^2 = 0.8, Sxx = 10
    assert f.slope_err == pytest.approx(math.sqrt(0.08))
    assert f.intercept_err == pytest.approx(math.sqrt(0.8 * (1 / 5 + 9 / 10)))
    assert f.r2 == pytest.approx(1 - 2.4 / 6.0)


def test_linear_fit_standard_errors_are_calibrated():
    rng = np.random.default_rng(7)
    n, reps = 20, 2000
    x = np.linspace(0.5, 3.0, n)
    slopes, s_err, i_err, intercepts = [], [], [], []
    for _ in range(reps):
        y = 1.3 - 0.7 * x + rng.normal(0.0, 0.2, n)
        f = linear_fit(x, y)
        slopes.append(f.slope)
        intercepts.append(f.intercept)
        s_err.append(f.slope_err)
        i_err.append(f.intercept_err)
    slopes, intercepts = np.array(slopes), np.array(intercepts)
    s_err, i_err = np.array(s_err), np.array(i_err)
    assert slopes.mean() == pytest.approx(-0.7, abs=0.01)
    assert intercepts.mean() == pytest.approx(1.3, abs=0.02)
    # RMS quoted error matches the actual scatter within 5%
    assert math.sqrt(np.mean(s_err**2)) == pytest.approx(slopes.std(), rel=0.05)
    assert math.sqrt(np.mean(i_err**2)) == pytest.approx(intercepts.std(), rel=0.05)
    # +-1 error covers P(|t_18| < 1) = 0.670 of the repeats
    cover = np.mean(np.abs(slopes + 0.7) < s_err)
    assert 0.63 < cover < 0.71


# --- predictability -----------------------------------------------------------


def test_onset_spread_values():
    s = onset_spread([10.0, 100.0, None, math.nan])
    assert s.n_runs == 4 and s.n_onset == 2 and s.frac_no_onset == 0.5
    assert s.std_log10_k0 == pytest.approx(math.sqrt(0.5))
    assert s.iqr_log10_k0 == pytest.approx(0.5)
    assert s.median_log10_k0 == pytest.approx(1.5)
    assert s.cv_k0 == pytest.approx(np.std([10.0, 100.0], ddof=1) / 55.0)
    one = onset_spread([5.0, None])
    assert math.isnan(one.std_log10_k0) and one.median_log10_k0 == pytest.approx(math.log10(5))
    none = onset_spread([None, None])
    assert none.frac_no_onset == 1.0 and math.isnan(none.median_log10_k0)


def test_onset_spread_from_fits_by_gamma():
    rng = np.random.default_rng(31)
    gammas = [4.0, 3.0]  # unsorted on purpose
    runs = []
    for sd in (0.3, 0.05):
        fits = [
            fit_stages(*synth(60, 5.0 * math.exp(rng.normal(0, sd)), 1.5, None, rng=rng))
            for _ in range(10)
        ]
        fits.append(fit_stages(*synth(60, 5.0, 0.0, None, rng=rng)))  # one without onset
        runs.append(fits)
    tab = onset_spread_by_gamma(gammas, runs)
    np.testing.assert_array_equal(tab["gamma"], [3.0, 4.0])
    np.testing.assert_array_equal(tab["n_onset"], [10, 10])
    np.testing.assert_allclose(tab["frac_no_onset"], [1 / 11, 1 / 11])
    # gamma 4 had 0.3 (natural-log) scatter of k0: std of log10 k0 ~ 0.13; gamma 3 ~ 0.02
    assert tab["std_log10_k0"][1] > 3 * tab["std_log10_k0"][0]


def test_critical_gamma_linear_crossing():
    g = np.linspace(2.0, 6.0, 9)
    spread = 0.05 + 0.1 * (g - 2.0)  # crosses 0.2 at gamma = 3.5
    assert critical_gamma(g, spread, 0.2) == pytest.approx(3.5)
    # a single noisy excursion in the predictable regime is ignored
    noisy = spread.copy()
    noisy[0] = 0.5
    assert critical_gamma(g, noisy, 0.2) == pytest.approx(3.5)
    # order of input and NaN entries do not matter
    p = np.r_[8, 3, 0, 5, 1, 7, 2, 6, 4]
    s2 = spread.copy()
    s2[6] = np.nan
    assert critical_gamma(g[p], s2[p], 0.2) == pytest.approx(3.5)
    # not bracketed: NaN
    assert math.isnan(critical_gamma(g, spread, 1.0))
    assert math.isnan(critical_gamma(g, spread, 0.01))


def test_critical_gamma_sigmoid_and_below():
    g = np.linspace(1.0, 10.0, 37)
    gc = 5.3
    spread = 0.02 + 0.3 / (1.0 + np.exp(-(g - gc) / 0.4))  # midpoint 0.17 at gc
    est = critical_gamma(g, spread, 0.17)
    assert abs(est - gc) < 0.05  # interpolation error well under the spacing 0.25
    # fraction without onset falls with gamma: side="below"
    frac = 1.0 / (1.0 + np.exp((g - 3.0) / 0.3))
    est = critical_gamma(g, frac, 0.5, side="below")
    assert abs(est - 3.0) < 0.05
    with pytest.raises(ValueError):
        critical_gamma(g, frac, 0.5, side="sideways")  # type: ignore[arg-type]


# --- import hygiene -------------------------------------------------------------


def test_import_does_not_load_taichi():
    code = (
        "import sys, tiheap.analysis as a; "
        "a.fit_stages(list(range(11)), [1.0] * 11); "
        "bad = [m for m in sys.modules if m == 'taichi' or m.startswith('taichi.') "
        "or m in ('tiheap.simulation', 'tiheap.state', 'tiheap.kernels')]; "
        "print(bad); sys.exit(1 if bad else 0)"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stdout + r.stderr
