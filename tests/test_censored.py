"""gamma_c from the censored onset distribution and the power-law breakdown, on
synthetic data with known answers (docs/analysis.md quotes these numbers)."""

from __future__ import annotations

import json
import math
from dataclasses import asdict

import numpy as np
import pytest

from tiheap.analysis import (
    growth_breakdown,
    kaplan_meier,
    onset_censored_change,
    onset_change,
    onset_survival,
)

GAMMAS = np.arange(10.0, 21.0)
TIGHT = np.full(GAMMAS.size, 0.03)
WIDEN = np.where(GAMMAS <= 15, 0.05, 0.05 + 0.08 * (GAMMAS - 15))  # spread widens above 15
NONE_FLAT = np.zeros(GAMMAS.size)
# 15% of the runs never grow at gamma = 16, rising to all of them at 20: the ramp
# 0.2125 (gamma - 15.29) clipped at 1, whose corner is 15.29.
TRAPPED = np.where(GAMMAS <= 15, 0.0, np.minimum(1.0, 0.15 + 0.2125 * (GAMMAS - 16)))
TRAP_CORNER = 16 - 0.15 / 0.2125


def onsets(sigma, flat, seed, n=20):
    """log10 k0 ~ N(0.9, sigma) per gamma, the first round(flat n) runs never grow."""
    rng = np.random.default_rng(seed)
    out = []
    for s, f in zip(sigma, flat, strict=True):
        v = list(10 ** rng.normal(0.9, s, n))
        m = int(round(f * n))
        out.append([None] * m + v[m:])
    return out


def test_kaplan_meier_textbook_example():
    # Onsets at 1, 2, 4, 5 and one run followed to 3 without an onset.
    ev, s = kaplan_meier([1, 2, 3, 4, 5], [True, True, False, True, True])
    np.testing.assert_allclose(ev, [1, 2, 4, 5])
    np.testing.assert_allclose(s, [0.8, 0.6, 0.3, 0.0])


def test_survival_quartiles_beyond_K_and_flat_fraction():
    k0 = [10.0, 20.0, 30.0, 40.0, 50.0, None, None, None]  # 3 of 8 flat at K = 80
    s = onset_survival(k0, 80)
    assert s.n_grew == 5 and s.frac_flat == pytest.approx(3 / 8)
    assert s.q25_log10 == pytest.approx(math.log10(20.0))
    assert s.q50_log10 == pytest.approx(math.log10(40.0))
    assert s.q75_log10 is None and s.km_iqr is None  # more than 25% still flat: beyond K
    assert s.spread == pytest.approx(math.log10(40.0) - math.log10(20.0))
    p = (3 + 0.5) / 9
    assert s.frac_flat_se == pytest.approx(math.sqrt(p * (1 - p) / 9))
    every = onset_survival([None] * 10, 80)
    assert every.frac_flat == 1.0 and every.q25_log10 is None and every.spread is None
    assert every.frac_flat_se > 0  # never 0, also at 0 and 1
    assert onset_survival([5.0] * 10, 80).frac_flat_se > 0


@pytest.mark.parametrize("seed", [0, 1])
def test_a_tight_onsets_give_no_gamma_c(seed):
    oc = onset_censored_change(GAMMAS, onsets(TIGHT, NONE_FLAT, seed), 80, n_boot=60,
                               seed=seed)
    assert oc.model == "constant" and oc.gamma_c is None
    assert oc.verdict.startswith("no gamma_c")


@pytest.mark.parametrize("seed", [0, 1])
def test_b_a_spread_that_widens(seed):
    oc = onset_censored_change(GAMMAS, onsets(WIDEN, NONE_FLAT, seed), 80, n_boot=60,
                               seed=seed)
    assert oc.model == "hinge" and oc.gamma_c == pytest.approx(15.0, abs=0.75)
    assert oc.changed == ("spread",)
    assert oc.hinge_frac > 0.5


@pytest.mark.parametrize("seed", [0, 1])
def test_c_a_growing_fraction_that_never_grows(seed):
    k0 = onsets(TIGHT, TRAPPED, seed)
    oc = onset_censored_change(GAMMAS, k0, 80, n_boot=60, seed=seed)
    assert oc.model == "hinge" and oc.gamma_c == pytest.approx(TRAP_CORNER, abs=0.5)
    assert "frac_flat" in oc.changed
    lo, hi = oc.gamma_c_ci68
    assert lo - 0.1 <= TRAP_CORNER <= hi + 0.5
    assert oc.frac_flat[-1] == 1.0 and oc.spread[-1] is None
    # The old definition (flat runs as k0 = K) does not see it.
    assert onset_change(GAMMAS, k0, 80, n_boot=20).model != "hinge"
    json.dumps(asdict(oc), allow_nan=False)


@pytest.mark.parametrize("seed", [0, 1])
def test_d_both_at_once(seed):
    oc = onset_censored_change(GAMMAS, onsets(WIDEN, TRAPPED, seed), 80, n_boot=60,
                               seed=seed)
    assert oc.model == "hinge" and 14.5 <= oc.gamma_c <= 15.8
    assert set(oc.changed) == {"spread", "frac_flat"}


def test_the_nbar_06_pattern_of_issue_17():
    """Spread 0.02-0.06 dex at gamma 5-8, 0.2 at 10, half flat at 12, all at 14, 16
    (10 runs each): with the trapped gammas the old definition loses its hinge, the
    new one finds gamma_c between 8 and 10. Without them (gamma 5-12 only) the
    evidence for a corner over a line is weaker than the margin of 6."""
    g = np.array([5.0, 6, 7, 8, 10, 12, 14, 16])
    sig = np.array([0.02, 0.04, 0.05, 0.06, 0.2, 0.2, 0.2, 0.2])
    flat = np.array([0, 0, 0, 0, 0, 0.5, 1.0, 1.0])
    k0 = onsets(sig, flat, 4, n=10)
    full = onset_censored_change(g, k0, 80, n_boot=60)
    assert full.model == "hinge" and 8.0 <= full.gamma_c <= 10.5
    assert set(full.changed) == {"spread", "frac_flat"}
    assert onset_change(g, k0, 80, n_boot=20).model != "hinge"
    assert onset_censored_change(g[:6], k0[:6], 80, n_boot=0).model != "constant"


def test_refuses_too_few_gammas():
    with pytest.raises(ValueError, match="4 gammas"):
        onset_censored_change([10.0, 11.0, 12.0], [[5.0, 6.0]] * 3, 30)


# ---- the power law breaks down ------------------------------------------------------


def series(k, rng, A=0.0, z=2.0, k0=6.0, k1=20.0, noise=0.03):
    """Flat to k0, V ~ k^z to k1 with wiggles of amplitude A in ln V, then k^0.5."""
    x = np.log(np.maximum(k, 1.0))
    x0, x1 = math.log(k0), math.log(k1)
    f = math.log(1.5) + z * (np.clip(x, x0, x1) - x0) + 0.5 * np.maximum(x - x1, 0)
    f += np.where((x > x0) & (x < x1), A * np.sin(4 * np.pi * (x - x0) / (x1 - x0)), 0.0)
    return np.exp(f + rng.normal(0, noise, k.size))


def test_breakdown_of_the_power_law_above_a_known_gamma():
    rng = np.random.default_rng(0)
    k = np.arange(61.0)
    V = [np.array([series(k, rng, A=0.06 * max(g - 15, 0)) for _ in range(8)]) for g in GAMMAS]
    b = growth_breakdown(GAMMAS, k, V, n_boot=60)
    assert b.rms_change.model == "hinge"
    assert b.rms_change.gamma_c == pytest.approx(15.0, abs=0.75)
    # Below it the residual is the noise (0.03), above it grows with the wiggles.
    assert np.median(b.rms_median[:5]) == pytest.approx(0.03, abs=0.01)
    assert b.rms_median[-1] > 0.1


def test_spread_of_z_across_runs_above_a_known_gamma():
    rng = np.random.default_rng(1)
    k = np.arange(61.0)
    V = [np.array([series(k, rng, z=2.0 + rng.normal(0, 0.02 + 0.15 * max(g - 15, 0)))
                   for _ in range(16)]) for g in GAMMAS]
    b = growth_breakdown(GAMMAS, k, V, n_boot=60)
    assert b.z_change.model == "hinge"
    assert b.z_change.gamma_c == pytest.approx(15.0, abs=1.0)
    assert b.rms_change.model != "hinge"  # each run is still a power law
