"""z three ways on synthetic ensembles with a known z and spread onsets, run labels,
systematics over the open choices, and the weighted z(gamma) line with chi^2."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tiheap.analysis import (
    gamma_trends,
    growth_systematics,
    label_runs,
    weighted_line_fit,
    z_by_average,
)
from tiheap.analysis.growth import fit_growth

K = np.arange(61.0)


def curve(k, shift=1.0, z=2.0, k0=6.0, k1=20.0, zx=0.5, V0=1.5):
    """Flat to k0, V ~ k^z to k1, then k^zx; the whole curve delayed by `shift`."""
    x = np.log(np.maximum(k, 1.0) / shift)
    x0, x1 = math.log(k0), math.log(k1)
    return np.exp(math.log(V0) + z * (np.clip(x, x0, x1) - x0) + zx * np.maximum(x - x1, 0))


def ensemble(sigma_dex, seed, n=8, noise=0.03):
    rng = np.random.default_rng(seed)
    return np.array([curve(K, 10 ** rng.normal(0, sigma_dex)) *
                     np.exp(rng.normal(0, noise, K.size)) for _ in range(n)])


@pytest.mark.parametrize("sigma, mean_v_bias", [(0.0, 0.02), (0.1, 0.1), (0.2, 0.25)])
def test_three_averages_on_a_known_z(sigma, mean_v_bias):
    """Per-run medians recover z = 2 whatever the onset spread; the mean-V curve's
    z falls below it as the onsets spread (about 7% at 0.1 dex, 17% at 0.2)."""
    zs = np.array([[getattr(z_by_average(K, ensemble(sigma, s), n_boot=4, seed=s).z, a)
                    for a in ("median", "mean_lnV", "mean_V")] for s in range(2)])
    med, mln, mv = zs.mean(axis=0)
    assert med == pytest.approx(2.0, abs=0.03)
    assert 2.0 - mv <= mean_v_bias
    if sigma >= 0.1:
        assert mv < 2.0 - 0.03 and mln < 2.0 - 0.03  # the mean curves are biased low
    else:
        assert mv == pytest.approx(2.0, abs=0.02) and mln == pytest.approx(2.0, abs=0.02)


def test_mean_V_error_is_a_bootstrap_of_runs():
    r = z_by_average(K, ensemble(0.1, 3), n_boot=8, seed=3)
    assert r.z.mean_V_se is not None and 0.0 < r.z.mean_V_se < 0.3
    assert r.z.median_err is not None and r.z.median_err < 0.05
    assert r.labels.counts == {"resolved": 8, "unresolved": 0, "no_growth": 0}


def test_runs_without_a_fast_growth_stage_are_labelled():
    rng = np.random.default_rng(5)
    grown = [curve(K) * np.exp(rng.normal(0, 0.03, K.size)) for _ in range(4)]
    flat = [1.5 * np.exp(rng.normal(0, 0.03, K.size))]
    late = [curve(K, shift=4.0) * np.exp(rng.normal(0, 0.03, K.size))]  # growth to K
    V = np.array(grown + flat + late)
    r = z_by_average(K, V, n_boot=0)
    assert r.labels.no_growth == (4,) and r.labels.unresolved == (5,)
    assert r.labels.resolved == (0, 1, 2, 3)
    assert "never grew: runs 4" in r.labels.summary()
    assert r.z.n_defined == 5 and r.z.n_resolved == 4
    assert r.z.median_resolved == pytest.approx(2.0, abs=0.05)
    assert label_runs([fit_growth(K, v) for v in V]).counts["unresolved"] == 1


def test_systematics_over_weights_and_K_cut_and_L():
    V = ensemble(0.05, 7)
    V_L2 = ensemble(0.05, 8) * 1.02  # "another L": same z, other runs
    s = growth_systematics(K, V, by_L={256: (K, V_L2)}, L=128)
    assert set(s.values) == {(w, f, 128) for w in ("logk", "k") for f in (0.5, 0.75, 1.0)} | {
        ("logk", 1.0, 256)}
    assert s.z["value"] == pytest.approx(2.0, abs=0.03)
    for part in ("sys_weights", "sys_K", "sys_L"):
        assert s.z[part] is not None and s.z[part] < 0.05
    assert s.z["total"] == pytest.approx(math.hypot(s.z["stat"], s.z["sys"]))
    given = growth_systematics(K, V, K_fracs=(1.0,), weights=("logk",), L=128,
                               L_values={512: {"z": 2.1, "log10_k0": 0.8}})
    assert given.z["sys_L"] == pytest.approx(0.5 * abs(2.1 - given.z["value"]))
    with pytest.raises(ValueError, match="estimator"):
        growth_systematics(K, V, estimator="mode")


def test_weighted_line_chi2_and_curvature():
    x = np.linspace(6.0, 14.0, 5)
    err = np.full(5, 0.02)
    rng = np.random.default_rng(0)
    ok = weighted_line_fit(x, 0.3 * x - 1.0 + rng.normal(0, 0.02, 5), err)
    assert ok.p_value > 0.01 and not ok.rejected and ok.slope == pytest.approx(0.3, abs=0.01)
    curved = weighted_line_fit(x, 0.02 * (x - 10) ** 2 + 0.3 * x, err)
    assert curved.rejected and curved.chi2_dof > 10
    assert curved.curvature == pytest.approx(0.02, rel=1e-6)
    assert curved.curvature_err == pytest.approx(0.02 / math.sqrt(np.sum((x - 10) ** 4) -
                                                              np.sum((x - 10) ** 2) ** 2 / 5),
                                                 rel=1e-6)
    # chi^2 of a 1-sigma scatter: p-values uniform, 1% rejected
    ps = [weighted_line_fit(x, 0.3 * x + rng.normal(0, 0.02, 5), err).p_value
          for _ in range(2000)]
    assert np.mean(np.array(ps) < 0.01) == pytest.approx(0.01, abs=0.007)


def test_gamma_trends_reports_the_line_test():
    g = [6.0, 8.0, 10.0, 12.0, 14.0]
    z = [0.884, 1.33, 1.93, 2.64, 3.55]  # the study's medians (docs/results/answers.md)
    err = [0.0018, 0.01, 0.008, 0.0089, 0.024]  # their errors (answers/report.md)
    tr = gamma_trends(g, z, [3.47, 4.32, 5.49, 6.76, 8.26], z_err=err)
    assert tr["z_fit"]["slope"] == pytest.approx(0.332, abs=1e-3)  # OLS as before
    zl = tr["z_line"]
    assert zl["chi2"] == pytest.approx(569, abs=1)  # issue 17's chi^2 for 3 dof
    assert zl["rejected"] and zl["dof"] == 3 and zl["curvature"] > 5 * zl["curvature_err"]
    assert zl["quad_p_value"] > 0.01  # a quadratic is not rejected
    assert "log10k0_line" not in tr
    assert gamma_trends(g[:2], z[:2], [3.0, 4.0], z_err=[0.1, 0.1])["z_line"] is None
