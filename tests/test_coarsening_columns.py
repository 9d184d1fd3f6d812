"""The coarsening columns of the shake record (heaps, mean_heap_mass, gas_fraction, q1):
the default observer's, computed where the record is made, every observe_every shakes,
without changing a bit of any other column; MISSING (None, an empty cell, NaN) in the
shakes between, never -1."""

from __future__ import annotations

import csv
import math

import numpy as np
import pytest

from tiheap.analysis.fields import shake_observables
from tiheap.batch import Batch
from tiheap.job import RunOptions, run_job
from tiheap.output.writers import SeriesWriter
from tiheap.records import (
    CORE_COLUMNS,
    MISSING,
    OBSERVABLE_COLUMNS,
    SERIES_COLUMNS,
    ShakeRecord,
    default_observe_every,
    read_series,
    record_from_row,
)
from tiheap.simulation import Simulation
from tiheap.sweep.dataset import open_run_dir

OLD_COLUMNS = [c for c in SERIES_COLUMNS if c not in OBSERVABLE_COLUMNS]
NONE4 = [MISSING] * 4


def test_schema():
    assert SERIES_COLUMNS[-4:] == OBSERVABLE_COLUMNS  # appended: old columns keep their place
    assert OLD_COLUMNS == list(CORE_COLUMNS)
    assert OLD_COLUMNS[:2] == ["k", "V"] and "wall_s" not in SERIES_COLUMNS
    base = dict(k=0, V=1.0, l=1.0, mass=1.0, mass_drift=0, n_max=1.0, flight_time=0.0,
                flight_steps=0, bounces=0, hops=0, sweeps=0, rmax_max=0.0, wall_s=0.0)
    r = ShakeRecord(**base)
    assert r.observed == {} and not hasattr(r, "heaps")
    # A row of a run from before the columns existed still makes a record.
    old = {c: str(getattr(r, c)) for c in OLD_COLUMNS}
    assert record_from_row(old) == r
    # Observer columns: keywords, attributes, as_dict, and back.
    o = ShakeRecord(**base, heaps=3, mean_heap_mass=None, gas_fraction=0.5, q1=0.25)
    assert o.heaps == 3 and o.mean_heap_mass is None and o.observed["q1"] == 0.25
    assert list(o.as_dict())[-5:] == ["wall_s", *OBSERVABLE_COLUMNS]
    assert ShakeRecord(**o.as_dict()) == o and hash(o) == hash(ShakeRecord(**o.as_dict()))
    # Empty cells and an older run's -1 are MISSING; a real value is typed.
    row = {**old, "heaps": "", "mean_heap_mass": "-1.0", "gas_fraction": "-1", "q1": "0.5"}
    got = record_from_row(row)
    assert got.observed == {"heaps": None, "mean_heap_mass": None, "gas_fraction": None,
                            "q1": 0.5}
    assert type(record_from_row({**old, "heaps": "7"}).heaps) is int


def test_observables_change_no_other_column_by_a_bit(params):
    p = params(L=16, gamma=10.0, shakes=6, seed=3)
    with Simulation(p, observe_every=0) as off:
        rec_off = off.run()
        n_off = off.quanta()
    with Simulation(p, observe_every=1) as on:
        rec_on = on.run()
        n_on = on.quanta()
    assert np.array_equal(n_off, n_on)
    for a, b in zip(rec_off, rec_on, strict=True):
        for c in OLD_COLUMNS:
            va, vb = getattr(a, c), getattr(b, c)
            assert type(va) is type(vb) and (va == vb or (math.isnan(va) and math.isnan(vb))), c
        assert [getattr(a, c) for c in OBSERVABLE_COLUMNS] == NONE4
        assert b.heaps >= 0 and b.q1 > 0 and 0 <= b.gas_fraction <= 1
    # The values are those of the analysis on the final density.
    last = shake_observables(n_on)
    assert {c: getattr(rec_on[-1], c) for c in OBSERVABLE_COLUMNS} == last


def test_every_F_shakes_in_a_batch_as_alone(params):
    ps = [params(L=16, gamma=g, shakes=5, seed=s) for g, s in ((8.0, 0), (12.0, 1))]
    with Batch(ps, observe_every=2) as b:
        recs = b.run()
    for r, p in enumerate(ps):
        with Simulation(p, observe_every=1) as sim:
            alone = sim.run()
        for k, (x, y) in enumerate(zip(recs[r], alone, strict=True)):
            assert [getattr(x, c) for c in OLD_COLUMNS] == [getattr(y, c) for c in OLD_COLUMNS]
            got = [getattr(x, c) for c in OBSERVABLE_COLUMNS]
            want = [getattr(y, c) for c in OBSERVABLE_COLUMNS] if k % 2 == 0 else NONE4
            assert got == want, k
    with pytest.raises(ValueError):
        Simulation(ps[0], observe_every=-1)


def test_run_dir_series_and_params(tmp_path, params):
    out = tmp_path / "run"
    run_job(params(L=16, gamma=10.0, shakes=3),
            RunOptions(out=out, movie="none", quiet=True, progress=False))
    header, rows = read_series(out / "series.csv")
    assert tuple(header) == SERIES_COLUMNS
    assert default_observe_every(16) == 2  # small lattices: every 2nd shake
    assert [r["k"] for r in rows] == [0, 1, 2, 3]  # rows with empty cells are kept
    for r in rows:
        if r["k"] % 2:
            assert [r[c] for c in OBSERVABLE_COLUMNS] == NONE4
        else:
            assert isinstance(r["heaps"], int)
            assert r["heaps"] >= 0 and r["q1"] > 0 and 0 <= r["gas_fraction"] <= 1
    text = (out / "series.csv").read_text()
    assert "nan" not in text.lower() and "inf" not in text.lower() and ",-1" not in text
    assert text.splitlines()[2].endswith(",,,,")  # k = 1: four empty cells
    assert "observe_every = 2" in (out / "params.toml").read_text()
    ds = open_run_dir(out)
    assert ds["heaps"].dtype == np.float64 and ds["k"].dtype == np.int64
    assert ds["hops"].dtype == np.int64 and ds.attrs["observe_every"] == 2
    assert ds["heaps"].values[0] == rows[0]["heaps"] and np.isnan(ds["heaps"].values[1])
    pd = pytest.importorskip("pandas")
    frame = pd.read_csv(out / "series.csv")
    assert frame["q1"].isna().tolist() == [False, True, False, True]


def test_an_old_series_with_minus_one_reads_as_missing(tmp_path):
    """series.csv of older tiheap held -1 in the skipped coarsening columns: read
    (series, open_run_dir, resume) as missing, not as data."""
    out = tmp_path / "old"
    out.mkdir()
    core = "1.0,1.0,1.0,0,1.0,0.0,0,0,0,0,0.0"
    (out / "series.csv").write_text(
        ",".join(SERIES_COLUMNS) + "\n"
        f"0,{core},3,2.5,0.25,0.5\n"
        f"1,{core},-1,-1.0,-1.0,-1.0\n")
    _, rows = read_series(out / "series.csv")
    assert [r["heaps"] for r in rows] == [3, None]
    assert record_from_row(rows[1]).observed == dict.fromkeys(OBSERVABLE_COLUMNS)
    ds = open_run_dir(out)
    assert ds["heaps"].values[0] == 3 and np.isnan(ds["q1"].values[1])


def test_resume_keeps_an_old_header(tmp_path):
    path = tmp_path / "series.csv"
    base = dict(V=1.0, l=1.0, mass=1.0, mass_drift=0, n_max=1.0, flight_time=0.0,
                flight_steps=0, bounces=0, hops=0, sweeps=0, rmax_max=0.0, wall_s=0.0)
    with path.open("w", newline="") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(OLD_COLUMNS)
        for k in range(4):
            w.writerow([k] + [base[c] for c in OLD_COLUMNS[1:]])
    writer = SeriesWriter(path, resume_at=2)
    writer.start(None)
    writer(None, ShakeRecord(k=3, **base, heaps=5, mean_heap_mass=2.0, gas_fraction=0.5,
                             q1=None))
    writer.finish(None)
    header, rows = read_series(path)
    assert header == OLD_COLUMNS and [r["k"] for r in rows] == [0, 1, 2, 3]
