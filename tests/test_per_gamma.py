"""analysis.per_gamma: the input checks `censored` and `predictability` share
(#20 item 4), and that both estimators still raise them."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tiheap.analysis.censored import onset_censored_change
from tiheap.analysis.per_gamma import by_gamma, onset_values
from tiheap.analysis.predictability import onset_change, onset_spread_by_gamma


def test_by_gamma_sorts_and_checks() -> None:
    g, order = by_gamma([9.0, 6.0, 12.0], ["a", "b", "c"], "list of onsets")
    assert g.tolist() == [6.0, 9.0, 12.0] and order.tolist() == [1, 0, 2]
    with pytest.raises(ValueError, match="one set of runs per gamma is needed"):
        by_gamma([1.0, 2.0], [[]], "set of runs")
    with pytest.raises(ValueError, match="at least 4 gammas"):
        by_gamma([1.0, 2.0, 3.0], [[], [], []], "list of onsets", min_gammas=4)
    with pytest.raises(ValueError, match="gammas must be distinct"):
        by_gamma([1.0, 2.0, 2.0, 3.0], [[]] * 4, "list of onsets", distinct=True)
    assert by_gamma([2.0, 2.0], [[], []], "x")[0].tolist() == [2.0, 2.0]  # allowed by default


def test_onset_values_marks_runs_that_never_grew() -> None:
    v = onset_values([10, None, math.nan, math.inf, 3.5])
    assert v.dtype == np.float64 and v[0] == 10.0 and v[4] == 3.5
    assert np.isnan(v[1:4]).all()


def test_both_estimators_raise_the_shared_checks() -> None:
    onsets = [[10.0, 20.0]] * 3
    for fn in (onset_change, onset_censored_change):
        with pytest.raises(ValueError, match="one list of onsets per gamma is needed"):
            fn([1.0, 2.0], onsets, 100.0)
        with pytest.raises(ValueError, match="at least 4 gammas"):
            fn([1.0, 2.0, 3.0], onsets, 100.0)
    with pytest.raises(ValueError, match="gammas must be distinct"):
        onset_censored_change([1.0, 2.0, 2.0, 3.0], onsets + onsets[:1], 100.0)
    with pytest.raises(ValueError, match="one list of runs per gamma is needed"):
        onset_spread_by_gamma([1.0], [[1.0], [2.0]])
    out = onset_spread_by_gamma([9.0, 6.0], [[10.0, None], [5.0, 7.0]])
    assert out["gamma"].tolist() == [6.0, 9.0] and out["n_onset"].tolist() == [2, 1]
