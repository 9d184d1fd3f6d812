"""The growth-stage fit: known parameters from synthetic series, and K-independence.

Synthetic series have a flat early stage, fast growth, a slow merging
crossover and saturation, with 5% log-normal noise. The real-run check uses
saved V(k) of 10 simulations (tests/data, made by a sweep of this model) and
a slow test that makes them afresh.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from tiheap.analysis import fit_growth, fit_stages, growth_ensemble

DATA = Path(__file__).parent / "data" / "V_L64_gamma10_K300.npz"


def four_stage(k, k0=6.0, z=2.0, k1=20.0, zx=0.5, ks=150.0, V0=1.5):
    x = np.log(np.maximum(k, 1.0))
    f = math.log(V0) + z * (np.clip(x, math.log(k0), math.log(k1)) - math.log(k0))
    f += zx * (np.clip(x, math.log(k1), math.log(ks)) - math.log(k1))
    return np.exp(f)


def noisy(k, rng, sigma=0.05, **kw):
    return four_stage(k, **kw) * np.exp(rng.normal(0.0, sigma, k.size))


@pytest.mark.parametrize("K", [30, 50, 100, 300])
def test_recovers_growth_stage_whatever_K(K):
    """z, k0 and k1 are those of the fast growth, however far past it K goes."""
    rng = np.random.default_rng(K)
    k = np.arange(K + 1.0)
    fits = [fit_growth(k, noisy(k, rng)) for _ in range(8)]
    z = np.median([f.z for f in fits])
    k0 = np.median([f.k0 for f in fits])
    k1 = np.median([f.k1 for f in fits])
    assert z == pytest.approx(2.0, abs=0.1)
    assert k0 == pytest.approx(6.0, rel=0.1)
    assert k1 == pytest.approx(20.0, rel=0.15)
    if K == 300:  # the crossover and the plateau are both seen
        assert all(f.model == "growth+crossover+saturation" for f in fits)
        assert np.median([f.ks for f in fits]) == pytest.approx(150.0, rel=0.2)
        assert np.median([f.z_cross for f in fits]) == pytest.approx(0.5, abs=0.1)


def test_three_piece_fit_averages_growth_with_crossover():
    """Why the growth-stage fit exists: the three-piece z falls as K grows."""
    rng = np.random.default_rng(7)
    k = np.arange(301.0)
    V = noisy(k, rng)
    assert fit_stages(k[:31], V[:31]).z == pytest.approx(2.0, abs=0.15)
    assert fit_stages(k, V).z < 1.4
    assert fit_growth(k, V).z == pytest.approx(2.0, abs=0.15)


def test_pure_power_law_has_no_crossover():
    rng = np.random.default_rng(3)
    k = np.arange(101.0)
    V = four_stage(k, k0=5.0, z=1.2, k1=1e9, ks=1e9) * np.exp(rng.normal(0, 0.03, k.size))
    f = fit_growth(k, V)
    assert f.model == "growth" and f.k1 is None and not f.growth_resolved
    assert f.z == pytest.approx(1.2, abs=0.05) and f.k0 == pytest.approx(5.0, rel=0.15)


def test_flat_series_did_not_grow():
    rng = np.random.default_rng(4)
    k = np.arange(61.0)
    f = fit_growth(k, 2.0 * np.exp(rng.normal(0, 0.05, k.size)))
    assert not f.grew and f.k0 is None and f.z is None and f.model == "flat"


def test_noise_free_series_is_fitted_exactly():
    k = np.arange(301.0)
    V = four_stage(k)
    f = fit_growth(k, V, weights="k")
    assert f.model == "growth+crossover+saturation"
    assert f.predict(k[1:]) == pytest.approx(V[1:], rel=1e-3)


def test_bad_input_is_refused():
    k = np.arange(10.0)
    with pytest.raises(ValueError, match="weights"):
        fit_growth(k, np.ones(10), weights="area")
    with pytest.raises(ValueError, match="model"):
        fit_growth(k, np.ones(10), models=("growth+magic",))
    with pytest.raises(ValueError, match="> 0"):
        fit_growth(k, -np.ones(10))


def test_ensemble_medians_and_strict_json():
    rng = np.random.default_rng(5)
    k = np.arange(101.0)
    V = np.array([noisy(k, rng, k0=6.0 * math.exp(rng.normal(0, 0.1))) for _ in range(12)])
    ens = growth_ensemble(k, V, n_boot=100, n_boot_mean=10)
    assert ens["z"].median == pytest.approx(2.0, abs=0.1)
    lo, hi = ens["z"].median_ci68
    assert lo <= ens["z"].median <= hi and hi - lo < 0.3
    assert ens["k1"].n_defined == 12
    json.dumps(ens.to_dict(), allow_nan=False)


def _z_at(V: np.ndarray, k: np.ndarray, K: int) -> tuple[float, float]:
    """Median over runs of z from fits cut at K, and its bootstrap half-width."""
    ens = growth_ensemble(k[: K + 1], V[:, : K + 1], n_boot=200, n_boot_mean=0)
    return ens["z"].median, ens["z"].median_err


def _check_k_independence(k: np.ndarray, V: np.ndarray) -> None:
    z30, e30 = _z_at(V, k, 30)
    z300, e300 = _z_at(V, k, 300)
    assert abs(z30 - z300) <= 2.0 * math.hypot(e30, e300), (z30, e30, z300, e300)
    # ... while the three-piece fit of the same runs moves by far more than that.
    z3_30 = np.median([fit_stages(k[:31], r[:31]).z for r in V])
    z3_300 = np.median([fit_stages(k, r).z for r in V])
    assert z3_30 - z3_300 > 4.0 * math.hypot(e30, e300)


def test_real_runs_z_from_K30_and_K300_agree():
    """Saved runs of the model (L = 64, gamma = 10, 10 seeds, K = 300)."""
    d = np.load(DATA)
    _check_k_independence(d["k"].astype(float), d["V"])


@pytest.mark.slow
def test_fresh_runs_z_from_K30_and_K300_agree():
    """The same check on runs made now (about a minute on 2 cores)."""
    from tiheap.batch import Batch
    from tiheap.params import Params

    batch = Batch([Params(L=64, gamma=10.0, shakes=300, seed=s) for s in range(10)])
    rec = batch.run()
    V = np.array([[r.V for r in runs] for runs in rec])
    _check_k_independence(np.arange(301.0), V)
