"""Skipping resting row blocks in the CPU flight (kernels/flight.py `_block`) changes
no bit: every schedule with skipping on and off, step by step and shake by shake,
against each other and against the NumPy reference (tests/reference.py)."""

import numpy as np
import pytest
import reference as ref
from conftest import set_replica, small_params

from tiheap import simulation
from tiheap import state as _state
from tiheap.kernels import flight, observe


def _state_for(p, schedule, blocks, skip):
    s = _state.acquire(p.L, blocks=blocks)
    s.schedule = schedule
    s.skip = skip
    set_replica(s, p)
    observe.init_layer(s)
    s.reset_skip_stats()
    return s


def _fields(s):
    return {"nq": s.nq.to_numpy(), "h": s.h.to_numpy().view(np.uint32),
            "u": s.u.to_numpy().view(np.uint32), "flying": s.flying.to_numpy(),
            "nbounce": s.nbounce.to_numpy(), "inc0": s.inc0.to_numpy(),
            "inc1": s.inc1.to_numpy()}


# ("rows", 5) and ("rows", 3): uneven blocks, the same code path as 8 and 6 with a
# ragged last block; ("replicas", 8) runs the same _block code one block after
# another; all three slow (-m slow) to keep the default suite inside its budget.
SLOW = pytest.mark.slow


@pytest.mark.parametrize("schedule,blocks", [pytest.param("replicas", 8, marks=SLOW),
                                             ("rows", 8),
                                             pytest.param("rows", 5, marks=SLOW)])
def test_flight_steps_same_bits_with_and_without_skipping(schedule, blocks):
    """After every launch of RK4 steps the whole flight state (h and u bits, flags,
    quanta, both scatter buffers, bounce counters) is the same with skipping on
    and off, and skipping did skip."""
    p = small_params(40, gamma=10.0, delta=0.3, seed=2)
    kernel = {"rows": flight.steps_rows, "replicas": flight.steps_replicas}[schedule]
    on, off = (_state_for(p, schedule, blocks, skip) for skip in (True, False))
    try:
        for k in (1, 2):
            for s in (on, off):
                flight.launch(s, k, p.xi, p.n0sq, p.n1sq)
            step = 0
            while off.flying_total[None] > 0 or on.flying_total[None] > 0:
                assert step < 20000
                for s in (on, off):
                    kernel(s, 2, step, *ref.step_args(p))
                step += 4
                a, b = _fields(on), _fields(off)
                for name in a:
                    assert np.array_equal(a[name], b[name]), f"shake {k} step {step}: {name}"
                assert on.flying_total[None] == off.flying_total[None]
            for s in (on, off):
                flight.land_hops(s)
                assert s.steps_needed[0] == off.steps_needed[0]
                assert s.t_settle[0] == off.t_settle[0]
        assert on.skip_stats()["fraction"] > 0.02
        assert off.skip_stats()["skipped"] == 0
    finally:
        _state.release(on)
        _state.release(off)


# Skipping off is the code path test_reference checks in every schedule: slow here.
@pytest.mark.parametrize("schedule,blocks,skip", [
    ("replicas", 6, True), ("rows", 6, True),
    pytest.param("rows", 3, True, marks=SLOW),
    pytest.param("replicas", 6, False, marks=SLOW), pytest.param("rows", 6, False, marks=SLOW),
    pytest.param("rows", 3, False, marks=SLOW)])
def test_shakes_match_reference_with_and_without_skipping(schedule, blocks, skip):
    """Whole shakes, skipping on or off, bit for bit against the reference."""
    p = small_params(24, gamma=11.0, delta=0.4, seed=8)
    s = _state_for(p, schedule, blocks, skip)
    try:
        nq = ref.init_layer(p)
        mass0 = simulation.mass_quanta(s)
        for k in range(1, 4):
            steps = simulation.advance(s, p, k)
            rec = simulation.observe_replicas(s, k, mass0, steps, 0.0)[0]
            nq, stats = ref.shake(nq, p, k)
            np.testing.assert_array_equal(s.nq.to_numpy()[0], nq, err_msg=f"shake {k}")
            assert (rec.bounces, rec.hops, rec.sweeps, rec.flight_steps) == (
                stats.bounces, stats.hops, stats.sweeps, stats.steps)
            assert np.float32(rec.flight_time) == np.float32(stats.t_settle)
        assert (s.skip_stats()["skipped"] > 0) == skip
    finally:
        _state.release(s)
