"""Observers as plug-ins (tiheap.observers): a user's observer adds its own
columns to the records, series.csv and the sweep store, MISSING (None, an
empty cell, NaN) in the shakes its schedule skips, and changes no other bit."""

from __future__ import annotations

import numpy as np
import pytest

from tiheap.analysis.fields import heap_census
from tiheap.batch import Batch
from tiheap.observers import CoarseningObserver, Observer
from tiheap.output.writers import SeriesWriter
from tiheap.params import QUANTA_PER_GRAIN
from tiheap.records import CORE_COLUMNS, SERIES_COLUMNS, read_series, record_from_row
from tiheap.schedules import AtEnd, AtShakes, Every, LogSpaced
from tiheap.simulation import Simulation


class LargestHeap(Observer):
    """The README's example: the largest heap's mass (grains) every 3rd shake."""

    columns = ("largest_heap",)
    schedule = Every(3)

    def __init__(self) -> None:
        self.calls: list[int] = []

    def __call__(self, quanta, k, params):
        self.calls.append(k)
        assert quanta.shape == (params.L, params.L) and quanta.dtype == np.int32
        c = heap_census(quanta, per_grain=QUANTA_PER_GRAIN)
        return {"largest_heap": float(c.heap_masses.max(initial=0.0))}


class Count(Observer):
    """Two columns, an int and a NumPy scalar, at chosen shakes."""

    columns = ("sites_above", "k_seen")
    schedule = AtShakes((1, 4))

    def __call__(self, quanta, k, params):
        return {"sites_above": np.int64((quanta > quanta.mean()).sum()), "k_seen": k}


def test_a_custom_observer_adds_its_column_and_changes_no_bit(params, tmp_path):
    p = params(L=16, gamma=10.0, shakes=7, seed=2)
    with Simulation(p) as plain:
        base = plain.run()
        nq = plain.quanta()
    obs = LargestHeap()
    with Simulation(p, observers=[obs]) as sim:
        sim.add_callback(SeriesWriter(tmp_path / "series.csv"))
        recs = sim.run()
        assert sim.columns == (*SERIES_COLUMNS, "largest_heap")
        assert np.array_equal(sim.quanta(), nq)
    assert obs.calls == [0, 3, 6]  # Every(3) without the last shake: a record never
    for a, b in zip(base, recs, strict=True):  # depends on where the run stops
        da, db = a.as_dict(), b.as_dict()
        assert {c: da[c] for c in SERIES_COLUMNS} == {c: db[c] for c in SERIES_COLUMNS}
        if b.k % 3:
            assert b.largest_heap is None
        else:
            assert b.largest_heap >= 0 and isinstance(b.largest_heap, float)
    assert recs[6].largest_heap > 0
    # series.csv: the column last, empty where skipped; read back as missing.
    lines = (tmp_path / "series.csv").read_text().splitlines()
    assert lines[0].endswith(",q1,largest_heap")
    assert lines[2].endswith(",,,,,") and not lines[4].endswith(",")  # k = 1; k = 3
    header, rows = read_series(tmp_path / "series.csv")
    assert header[-1] == "largest_heap" and len(rows) == 8
    assert [r["largest_heap"] for r in rows] == [r.largest_heap for r in recs]
    assert [record_from_row(r) for r in rows] == [
        type(r)(**{**r.as_dict(), "wall_s": 0.0}) for r in recs]
    pd = pytest.importorskip("pandas")
    frame = pd.read_csv(tmp_path / "series.csv")
    assert frame["largest_heap"].isna().tolist() == [k % 3 != 0 for k in range(8)]


def test_observers_in_a_batch_as_alone_and_in_the_store(params, tmp_path):
    from tiheap.sweep import store
    from tiheap.sweep.spec import run_id
    from tiheap.sweep.task import series_arrays

    ps = [params(L=16, gamma=g, shakes=5, seed=s) for g, s in ((8.0, 0), (12.0, 1))]
    with Batch(ps, observers=[Count()], observe_every=0) as b:
        recs = b.run()
        columns = b.columns
    assert columns == (*SERIES_COLUMNS, "sites_above", "k_seen")
    for r, p in enumerate(ps):
        with Simulation(p, observers=[Count()], observe_every=0) as sim:
            alone = sim.run()
        assert [x.as_dict() | {"wall_s": 0} for x in recs[r]] == [
            x.as_dict() | {"wall_s": 0} for x in alone]
    got = [(x.sites_above, x.k_seen) for x in recs[0]]
    assert [g[1] for g in got] == [None, 1, None, None, 4, None]
    assert type(got[1][0]) is int  # a NumPy scalar became a Python int
    assert all(x.heaps is None for x in recs[0])  # observe_every = 0: empty columns
    # The store: observer columns float64 with NaN where skipped, core ones typed.
    arrays = series_arrays(recs[0], columns)
    assert arrays["k"].dtype == np.int64 and arrays["hops"].dtype == np.int64
    assert arrays["heaps"].dtype == np.float64 and np.isnan(arrays["heaps"]).all()
    assert np.isnan(arrays["k_seen"]).tolist() == [True, False, True, True, False, True]
    assert "wall_s" in arrays
    path, rid = tmp_path / "s.zarr", run_id(ps[0], {})
    path.mkdir()
    store.write_run(path, rid, store.RunData(
        series=arrays, snapshots=np.zeros((0, 16, 16), np.float32),
        snapshot_k=np.zeros(0, np.int64), attrs={"params": ps[0].to_dict()}))
    back = store.read_run(path, rid, snapshots=False)["series"]
    assert np.array_equal(back["k_seen"], arrays["k_seen"], equal_nan=True)
    assert back["hops"].dtype == np.int64


def test_an_observer_is_checked(params):
    class Bad(Observer):
        columns = ("x",)

        def __call__(self, quanta, k, params):
            return {"y": 1.0}

    p = params(L=16, shakes=1)
    with pytest.raises(ValueError, match="returned y"):
        Simulation(p, observers=[Bad()])
    for cols, what in ((("V",), "record's own"), (("heaps",), "CoarseningObserver's"),
                       (("a b",), "identifier")):
        o = Observer()
        o.columns = cols
        with pytest.raises(ValueError, match=what):
            Simulation(p, observers=[o])
    for s in (LogSpaced(4), AtEnd()):
        o = LargestHeap()
        o.schedule = s
        with pytest.raises(TypeError, match="where the run"):
            Simulation(p, observers=[o])


def test_the_default_observer_is_the_coarsening_one(params):
    with Simulation(params(L=16, shakes=1), observe_every=3) as sim:
        first = sim.observers[0]
        assert isinstance(first, CoarseningObserver) and first.schedule == Every(3)
        assert sim.columns == SERIES_COLUMNS and sim.observes(3) and not sim.observes(4)
    assert CoarseningObserver(0).schedule == AtShakes(())
    assert CORE_COLUMNS == SERIES_COLUMNS[:-4]


def test_observers_import_without_taichi():
    import subprocess
    import sys

    code = ("import sys, tiheap.observers; "
            "bad = [m for m in ('taichi', 'tiheap.simulation', 'tiheap.kernels', 'scipy') "
            "if m in sys.modules]; print(bad); sys.exit(1 if bad else 0)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 0, r.stdout + r.stderr
