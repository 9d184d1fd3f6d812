"""Schedules, the callback protocol and the record schema (no Taichi needed)."""

from __future__ import annotations

import subprocess
import sys

import pytest

from tiheap import schedules
from tiheap.callbacks import Callback
from tiheap.records import INT_COLUMNS, SERIES_COLUMNS, ShakeRecord, read_series, record_from_row
from tiheap.schedules import AtEnd, AtShakes, Every, LogSpaced


@pytest.mark.parametrize("s", [Every(1), Every(3), Every(7), AtShakes((0, 2, 5, 40)),
                               LogSpaced(0), LogSpaced(1), LogSpaced(2), LogSpaced(10),
                               AtEnd()])
@pytest.mark.parametrize("last", [0, 1, 3, 10, 37])
def test_ks_are_exactly_the_due_shakes(s, last):
    assert s.ks(last) == [k for k in range(last + 1) if s.due(k, last)]
    assert schedules.from_dict(s.to_dict()) == s


def test_the_shakes_each_schedule_names():
    assert Every(30).ks(100) == [0, 30, 60, 90, 100]  # the last shake too
    assert Every(1).ks(3) == [0, 1, 2, 3]
    assert AtShakes((50, 0, 5, 5)).ks(10) == [0, 5]  # sorted, once, none beyond the end
    assert AtEnd().ks(12) == [12]
    ks = LogSpaced(10).ks(1000)
    assert ks[0] == 0 and ks[1] == 1 and ks[-1] == 1000 and len(ks) == 10
    assert LogSpaced(10).ks(3) == [0, 1, 2, 3]  # neighbours merge on a short run
    assert LogSpaced(0).ks(10) == [] and LogSpaced(1).ks(10) == [0]


def test_to_dict_is_the_sweep_file_form():
    """A sweep store records these dicts; they must not change (stores resume on them)."""
    assert Every(20).to_dict() == {"every": 20}
    assert LogSpaced(10).to_dict() == {"log": 10}
    assert AtShakes((100, 0, 10)).to_dict() == {"at": [0, 10, 100]}
    for bad in ({}, {"every": 0}, {"log": -1}, {"at": 3}, {"at": [1.5]}, {"sometimes": 1},
                {"every": 2, "log": 3}, {"every": True}):
        with pytest.raises(ValueError):
            schedules.from_dict(bad)


def test_callbacks_are_due_on_their_schedule():
    cb = Callback()
    assert cb.schedule == Every(1) and cb.every == 1
    cb.every = 4  # the older spelling
    assert cb.schedule == Every(4) and [k for k in range(10) if cb.due(k, 9)] == [0, 4, 8, 9]
    cb.schedule = AtEnd()
    assert cb.every is None and [k for k in range(10) if cb.due(k, 9)] == [9]


def test_the_writers_use_schedules(tmp_path):
    from tiheap.output.checkpoint import Checkpointer
    from tiheap.output.writers import FinalStateWriter, FrameWriter, SeriesWriter

    assert FinalStateWriter(tmp_path / "f.npz").schedule == AtEnd()
    assert FrameWriter(tmp_path, tmp_path, 5).schedule == Every(5)
    assert FrameWriter(tmp_path, tmp_path, LogSpaced(4)).schedule == LogSpaced(4)
    assert Checkpointer(tmp_path, 3, "cpu").schedule == Every(3)
    assert SeriesWriter(tmp_path / "s.csv").schedule == Every(1)


def test_record_schema():
    assert SERIES_COLUMNS[:3] == ("k", "V", "l") and "wall_s" not in SERIES_COLUMNS
    fields = ShakeRecord.__dataclass_fields__
    assert INT_COLUMNS == {c for c in fields if fields[c].type == "int"}
    assert {"k", "mass_drift", "flight_steps", "bounces", "hops", "sweeps"} <= INT_COLUMNS


def test_read_series_types_values_and_drops_a_cut_row(tmp_path):
    path = tmp_path / "series.csv"
    path.write_text("k,V,hops,extra\n0,1.5,0,2\n1,2.25,7,3\n2,3.0\n\n")
    header, rows = read_series(path)
    assert header == ["k", "V", "hops", "extra"]
    assert rows == [{"k": 0, "V": 1.5, "hops": 0, "extra": 2.0},
                    {"k": 1, "V": 2.25, "hops": 7, "extra": 3.0}]
    assert type(rows[1]["hops"]) is int and type(rows[1]["extra"]) is float
    (tmp_path / "empty.csv").write_text("")
    assert read_series(tmp_path / "empty.csv") == ([], [])
    full = {c: ("3" if c in INT_COLUMNS else "0.1") for c in SERIES_COLUMNS}
    rec = record_from_row(full, wall_s=2.0)
    assert rec.k == 3 and rec.V == 0.1 and rec.wall_s == 2.0


def test_schema_callbacks_and_schedules_import_without_taichi():
    code = ("import sys, tiheap.records, tiheap.callbacks, tiheap.schedules, "
            "tiheap.provenance; "
            "bad = [m for m in ('taichi', 'tiheap.simulation', 'tiheap.kernels') "
            "if m in sys.modules]; print(bad); sys.exit(1 if bad else 0)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 0, r.stdout + r.stderr


def test_kernel_args_are_the_float32_the_kernels_see():
    """One place derives the kernels' scalars from Params (tiheap.kernels.args,
    no Taichi); each is the float32 of the float64 number."""
    import math

    import numpy as np

    from tiheap.kernels.args import KernelArgs
    from tiheap.params import Params

    p = Params(L=16, gamma=7.5, cutoff=0.05, dt=0.03)
    a = KernelArgs.of(p)
    assert a.stop2 == np.float32(p.slope_stop**2) and a.edt == np.float32(p.eta * p.avalanche_dt)
    assert a.avalanche == (a.sc2, a.stop2, a.beta, a.beta3, a.edt)
    assert a.sc2 == np.float32(p.slope_c**2) and a.beta3 == np.float32(3.0 * p.beta)
    assert a.step == (a.dt, a.dt3, a.nu, a.xi, a.n0sq, a.n1sq)
    assert a.launch == (a.xi, a.n0sq, a.n1sq)
    assert a.dt3 == np.float32(a.dt) / np.float32(3.0)
    assert all(type(v) is np.float32 for v in a.avalanche + a.step)
    assert a.max_steps == math.ceil(p.max_flight_time / p.dt) and a.max_sweeps == p.max_sweeps
