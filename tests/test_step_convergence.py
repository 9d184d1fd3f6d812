"""The default numerical steps against finer ones, with paired seeds.

The same seeds at two steps start from the same layer and draw the same hop
numbers, so the per-seed difference of ln V(k) cancels the noise the two
runs share and shows a bias of the step that an unpaired ensemble cannot
(docs/model.md, "Choice of the two steps"). The criterion is issue #26's:
the mean paired difference must stay below a third of the standard error of
the ensemble mean, over the first two shakes, where the paired differences
are still sharp. The avalanche scheme used until issue #26 (a per-face limiter at
a fixed step) fails the first test by a factor of four: ln V(1) is 0.0139 +- 0.0013
lower than at an eighth of its step, against se_ens/3 = 0.0032.
"""

import numpy as np
import pytest

from tiheap.batch import Batch
from tiheap.params import Params

L, SEEDS, SHAKES, GAMMA = 16, 32, 2, 10.0


def _lnV(**numerics) -> np.ndarray:
    params = [Params(L=L, gamma=GAMMA, seed=s, shakes=SHAKES, **numerics) for s in range(SEEDS)]
    with Batch(params) as batch:
        return np.log([[rec.V for rec in run] for run in batch.run()])


@pytest.fixture(scope="module")
def default():
    return _lnV()


def _check(default: np.ndarray, finer: np.ndarray) -> None:
    assert np.all(np.isfinite(finer))
    for k in range(1, SHAKES + 1):
        d = default[:, k] - finer[:, k]
        se_ens = finer[:, k].std(ddof=1) / np.sqrt(SEEDS)
        se_pair = d.std(ddof=1) / np.sqrt(SEEDS)
        msg = (f"k = {k}: paired difference {d.mean():+.5f} +- {se_pair:.5f} against "
               f"se_ens/3 = {se_ens / 3:.5f}")
        # Sharp pairs (by k = 3 at L = 16 the trajectories have parted and the
        # pairs see no more than the ensemble: the test stops at k = 2).
        assert 0 < se_pair < se_ens / 3, msg  # the pairs resolve the criterion
        assert abs(d.mean()) < se_ens / 3, msg


def test_default_avalanche_step_against_an_eighth(default):
    p = Params()
    _check(default, _lnV(avalanche_dt=p.avalanche_dt / 8))


def test_default_flight_step_against_a_quarter(default):
    p = Params()
    _check(default, _lnV(dt=p.dt / 4))
