"""gamma_c as a change point of the onset spread, on synthetic onsets with known answers."""

from __future__ import annotations

import json
import math
from dataclasses import asdict

import numpy as np
import pytest

from tiheap.analysis import onset_change, onset_iqr

GAMMAS = np.arange(10.0, 21.0)


def onsets(sigma: np.ndarray, seed: int, n: int = 20) -> list[list[float]]:
    rng = np.random.default_rng(seed)
    return [list(10 ** rng.normal(0.9, s, n)) for s in sigma]


def test_iqr_counts_runs_that_never_grew_as_late():
    assert onset_iqr([10.0, 10.0, 100.0, 100.0]) == pytest.approx(1.0)
    # One of eight never grew: it sits in the upper tail, the quartiles stay put.
    v = [10.0] * 4 + [100.0] * 3 + [None]
    assert onset_iqr(v, K=1000) == pytest.approx(1.0)
    # A quarter or more never grew: the upper quartile is censored at K (a lower
    # bound), or infinite without K.
    assert onset_iqr([10.0] * 5 + [None] * 3, K=1000) == pytest.approx(2.0)
    assert onset_iqr([10.0] * 5 + [None] * 3) == math.inf
    assert math.isnan(onset_iqr([10.0]))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_recovers_a_known_change_point(seed):
    sigma = np.where(GAMMAS <= 15, 0.05, 0.05 + 0.08 * (GAMMAS - 15))
    oc = onset_change(GAMMAS, onsets(sigma, seed), 80, n_boot=100, seed=seed)
    assert oc.model == "hinge"
    assert oc.gamma_c == pytest.approx(15.0, abs=0.75)
    lo, hi = oc.gamma_c_ci68
    assert lo <= oc.gamma_c <= hi
    assert oc.hinge_frac > 0.5
    json.dumps(asdict(oc), allow_nan=False)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_no_change_point_in_a_flat_or_gradual_spread(seed):
    flat = onset_change(GAMMAS, onsets(np.full(GAMMAS.size, 0.1), seed), 80, n_boot=50,
                        seed=seed)
    assert flat.model == "constant" and flat.gamma_c is None
    line = onset_change(GAMMAS, onsets(0.02 + 0.02 * (GAMMAS - 10), seed), 80, n_boot=50,
                        seed=seed)
    assert line.model == "line" and line.gamma_c is None


def test_runs_that_never_start_widen_the_spread():
    sig = np.full(GAMMAS.size, 0.05)
    k0 = onsets(sig, 3)
    for j, n_never in zip(range(6, 11), (2, 5, 8, 10, 12), strict=True):  # gamma 16..20
        k0[j] = k0[j][n_never:] + [None] * n_never
    oc = onset_change(GAMMAS, k0, 80, n_boot=50)
    assert oc.frac_grew[-1] == pytest.approx(0.4)
    assert oc.spread[-1] == pytest.approx(math.log10(80) - 0.9, abs=0.1)
    assert oc.model == "hinge" and 15.0 <= oc.gamma_c <= 17.0


def test_needs_enough_gammas():
    with pytest.raises(ValueError, match="4 gammas"):
        onset_change([10.0, 11.0, 12.0], [[5.0, 6.0]] * 3, 30)
