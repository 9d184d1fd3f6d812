"""The ensemble evidence and its figures on a synthetic sweep with known answers:
self-similar snapshots whose length R grows like k^(1/2) from an onset, and
V = (R / 10)^3, so R / l = 10 exactly and R's exponent is z / 3."""

from __future__ import annotations

import json

import numpy as np
import pytest
import xarray as xr

from tiheap.experiments import coarsening_evidence as co
from tiheap.experiments import coarsening_figures as cf

L = 128
KS = np.array([0, 1, 2, 4, 8, 16, 32, 64])
K = 64


def _R(k):
    return 4.0 * np.sqrt(np.maximum(k, 3.0) / 3.0)  # flat to k = 3, then k^(1/2)


def _field(R: float, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    w = np.fft.fft2(rng.standard_normal((L, L)))
    mx = np.fft.fftfreq(L) * L
    s = np.rint(np.hypot(mx[:, None], mx[None, :]))
    x = s / (L / R)
    amp = np.sqrt(R**2 * 1e-3 * x**2 * np.exp(-(x**2)) * L**2)
    f = w / np.abs(w) * amp
    f[0, 0] = 0.0
    return 1.0 + np.fft.ifft2(f).real


@pytest.fixture(scope="module")
def sweep():
    gammas, seeds = [8.0, 12.0], [0, 1, 2, 3]
    snaps = np.zeros((len(gammas), len(seeds), len(KS), L, L), np.float32)
    V = np.zeros((len(gammas), len(seeds), K + 1))
    for i in range(len(gammas)):
        for j in range(len(seeds)):
            for m, k in enumerate(KS):
                snaps[i, j, m] = _field(_R(k), 1000 * i + 100 * j + m)
            V[i, j] = (_R(np.arange(K + 1)) / 10.0) ** 3
    return xr.Dataset(
        {"V": (("gamma", "seed", "k"), V),
         "snapshots": (("gamma", "seed", "snap", "x", "y"), snaps)},
        coords={"gamma": gammas, "seed": seeds, "k": np.arange(K + 1),
                "snapshot_k": ("snap", KS)})


@pytest.fixture(scope="module")
def observed(sweep):
    return co.snapshot_observables(sweep)


def test_ensemble_evidence_recovers_one_length_scale(sweep, observed):
    obs, masses = observed
    assert obs["S"].shape == (2, 4, len(KS), L // 2 + 1)
    assert (obs["heaps"].values >= 0).all() and len(masses) == 2 * 4 * len(KS)
    r = co.ensemble_coarsening(obs, sweep, 8.0)
    R = np.array(r["R_ens"])
    # R is proportional to the imposed length (q1 of S = R^2 F(qR) scales as 1/R).
    ratio = R[1:] / _R(KS[1:])
    assert np.ptp(ratio) / ratio.mean() < 0.05
    c = r["collapse"]
    assert c["ks"] and min(c["ks"]) >= 3 and all(R[np.isin(KS, c["ks"])] <= L / 4)
    assert c["spread_variance"] < 0.05  # self-similar: collapses
    assert r["lnR_vs_lnl"]["slope"] == pytest.approx(1.0, abs=0.1)
    assert r["R_over_l_collapse"]["rel_spread"] < 0.05
    assert r["stage_fit"]["z"] == pytest.approx(1.5, abs=0.05)
    g = r["R_growth"]
    assert g["fit"]["slope"] == pytest.approx(g["z_over_3"], abs=0.05)
    assert r["census"]["heaps"][0] > 0


def test_missing_snapshot_is_nan_never_minus_one(sweep):
    """A snapshot the store lacks (NaN field) gives NaN in every census column,
    heaps included (float64, as in the sweep store), and the others are kept."""
    part = sweep.isel(gamma=[0], seed=[0], snap=[0, 1]).copy(deep=True)
    part["snapshots"][0, 0, 1] = np.nan
    obs, masses = co.snapshot_observables(part)
    assert obs["heaps"].dtype == np.float64
    for name in ("heaps", "q1", "R", "mean_heap_mass", "gas_fraction"):
        v = obs[name].values[0, 0]
        assert np.isfinite(v[0]) and np.isnan(v[1]), name
    assert list(masses) == [(0, 0, 0)]


def test_figures_and_strict_json(sweep, observed, tmp_path):
    obs, masses = observed
    results = [co.ensemble_coarsening(obs, sweep, g) for g in (8.0, 12.0)]
    r = results[0]
    paths = [
        cf.fig_structure_factor(tmp_path / "sq.png", r["q"], r["S_ens"], r["k"],
                                collapse_ks=r["collapse"]["ks"], title="synthetic"),
        cf.fig_census(tmp_path / "census.png", results),
        cf.fig_lengths(tmp_path / "lengths.png", results),
        cf.fig_heap_sizes(tmp_path / "sizes.png",
                          {"k = 64": co.heap_size_distribution(list(masses.values()))}),
    ]
    for p in paths:
        assert p.is_file() and 1000 < p.stat().st_size < 300_000
    text = json.dumps([cf._jsonable(x) for x in results], allow_nan=False)
    assert "S_ens" not in text
