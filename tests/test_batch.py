"""Batched replicas: R runs in one State give, bit for bit, what each gives alone."""

import pickle

import numpy as np
import pytest
from conftest import record_dicts, small_params

from tiheap.batch import Batch, batch_key, check_batchable
from tiheap.callbacks import Callback
from tiheap.errors import ParameterError, SimulationGuardError
from tiheap.simulation import Simulation

#: Replicas chosen so that they finish their flights and avalanches at very
#: different times: one barely above depinning (short flights), one violent
#: (long, wrapping hops), a thick layer and a flat one.
REPLICAS = [
    dict(seed=0, gamma=10.0),
    dict(seed=5, gamma=2.3, nbar=1.0, delta=0.05),
    dict(seed=3, gamma=40.0),
    dict(seed=3, gamma=12.0, nbar=2.5, delta=0.5),
    dict(seed=9, gamma=7.0, delta=0.0),
]


def _alone(p, shakes):
    with Simulation(p) as sim:
        sim.run(shakes)
        return record_dicts(sim.records), sim.quanta()


def test_batch_bitwise_equals_single_runs():
    L, shakes = 16, 4
    params = [small_params(L, **kw) for kw in REPLICAS]
    with Batch(params) as batch:
        batch.run(shakes)
        got_records = [record_dicts(r) for r in batch.records]
        got_nq = batch.state.nq.to_numpy()
    flight_steps = []
    for r, p in enumerate(params):
        records, nq = _alone(p, shakes)
        assert got_records[r] == records, f"replica {r}"
        np.testing.assert_array_equal(got_nq[r], nq, err_msg=f"replica {r}")
        flight_steps.append([rec["flight_steps"] for rec in records[1:]])
    # The replicas really did finish at different times, so the gating of
    # finished replicas was exercised.
    assert len({tuple(f) for f in flight_steps}) == len(params)
    sweeps = [tuple(rec["sweeps"] for rec in rr[1:]) for rr in got_records]
    assert len(set(sweeps)) > 1


def test_batch_order_does_not_matter():
    L, shakes = 12, 2
    params = [small_params(L, **kw) for kw in REPLICAS[:3]]
    with Batch(params) as a:
        a.run(shakes)
        ra = [record_dicts(r) for r in a.records]
    with Batch(params[::-1]) as b:
        b.run(shakes)
        rb = [record_dicts(r) for r in b.records]
    assert ra == rb[::-1]


def test_batch_refuses_runs_that_differ_in_shared_parameters():
    with pytest.raises(ParameterError, match="differs from run 0 in L, nu"):
        check_batchable([small_params(16), small_params(12, nu=2.0)])
    with pytest.raises(ParameterError, match="at least one"):
        check_batchable([])
    assert batch_key(small_params(16, seed=1, gamma=3.0)) == batch_key(small_params(16, nbar=2.0))
    assert batch_key(small_params(16)) != batch_key(small_params(16, dt=0.01))


def test_batch_guard_names_the_replica():
    """A replica whose flight never ends trips the guard; the error says which."""
    p_ok = small_params(8, gamma=2.3, delta=0.05, max_flight_time=2.0)  # flies ~0.94
    p_bad = p_ok.replace(gamma=60.0)  # flies ~31
    with Batch([p_ok, p_bad]) as batch:
        with pytest.raises(SimulationGuardError, match="replica 1: flight still going") as e:
            batch.run(1)
    assert e.value.replica == 1
    # The replica index survives the trip between processes (sweep workers).
    again = pickle.loads(pickle.dumps(e.value))
    assert again.replica == 1 and str(again) == str(e.value)


def test_grouping_memory_estimate_matches_the_fields(pooled_state):
    """The sweep driver caps a batch's memory without Taichi, from a constant:
    it must be what the State's fields really take per site."""
    from tiheap.sweep.grouping import BYTES_PER_SITE

    assert pooled_state(8).bytes_per_site() == BYTES_PER_SITE


class _Frames(Callback):
    """Keeps (k, density) at the shakes of its schedule, of a run or a batch."""

    def __init__(self, schedule):
        self.schedule = schedule
        self.got = []

    def __call__(self, sim, record):
        self.got.append((sim.k, sim.density().copy()))


def test_batch_callbacks_on_schedules_match_single_runs():
    """A Batch calls callbacks as a Simulation does: same shakes, and each
    replica's slice of the batch density is what the run alone gives."""
    from tiheap.schedules import AtShakes, Every

    params = [small_params(12, **kw) for kw in REPLICAS[:2]]
    at, every = _Frames(AtShakes((0, 2, 3))), _Frames(Every(2))
    ends = []

    class _End(Callback):
        def finish(self, sim):
            ends.append(sim.k)

    with Batch(params, [at, every, _End()]) as batch:
        batch.run(3)
    assert [k for k, _ in at.got] == [0, 2, 3] and [k for k, _ in every.got] == [0, 2, 3]
    assert ends == [3]
    for r, p in enumerate(params):
        alone = _Frames(AtShakes((0, 2, 3)))
        with Simulation(p, [alone]) as sim:
            sim.run(3)
        for (k, a), (k1, b) in zip(at.got, alone.got, strict=True):
            assert k == k1
            np.testing.assert_array_equal(a[r], b)


def test_batch_on_shake_still_works_but_is_deprecated():
    seen = []
    with Batch([small_params(8)]) as batch:
        with pytest.warns(DeprecationWarning, match="on_shake"):
            batch.run(2, on_shake=lambda b, k: seen.append(k))
    assert seen == [0, 1, 2]
