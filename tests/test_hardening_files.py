"""Issue 19, part A, files and errors: atomic rewrites (unique temporary
names, fsync, one rename), a movie that is never whole after an error, a
damaged series row as a one-line error naming file and line, strict JSON,
and a failed batch of a sweep reported with its cause."""

from __future__ import annotations

import json
import logging
import os
import stat
from pathlib import Path

import numpy as np
import pytest

from tiheap.errors import DataError, UserError
from tiheap.output import files, jsonio
from tiheap.output.movie import MovieWriter
from tiheap.records import read_series

# ---- item 3: atomic writes ----------------------------------------------------------


def test_atomic_write_never_shares_a_temporary_name(tmp_path):
    """Two writers of one file (or a stale temporary file of a killed one)
    must not meet in one fixed temporary name."""
    target = tmp_path / "x.csv"
    other = tmp_path / ".x.csv.tmp"  # the name a fixed-name scheme would use
    other.write_bytes(b"another writer's half file")
    files.atomic_write(target, b"new\n")
    assert target.read_bytes() == b"new\n"
    assert other.read_bytes() == b"another writer's half file"
    assert sorted(p.name for p in tmp_path.iterdir()) == [".x.csv.tmp", "x.csv"]


def test_atomic_write_gives_the_mode_of_a_plain_write(tmp_path):
    plain = tmp_path / "plain"
    plain.write_bytes(b"")
    new = files.atomic_write(tmp_path / "new", b"a")
    assert stat.S_IMODE(new.stat().st_mode) == stat.S_IMODE(plain.stat().st_mode)
    os.chmod(new, 0o640)
    files.atomic_write(new, b"b")  # a replaced file keeps its mode
    assert stat.S_IMODE(new.stat().st_mode) == 0o640


def test_atomic_write_leaves_nothing_when_the_rename_fails(tmp_path, monkeypatch):
    target = tmp_path / "x"
    target.write_bytes(b"old")

    def fail(src, dst):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(files.os, "replace", fail)
    with pytest.raises(OSError):
        files.atomic_write(target, b"new", fsync=True)
    assert target.read_bytes() == b"old" and [p.name for p in tmp_path.iterdir()] == ["x"]


SERIES = "k,V\n0,1.0\n1,2.0\n2,3.0\n3,4.0\n"


def _series_writer(path: Path, resume_at: int):
    from tiheap.output.writers import SeriesWriter

    return SeriesWriter(path, None, resume_at=resume_at)


def test_series_rewrite_on_resume_is_one_rename_of_a_synced_file(tmp_path, monkeypatch):
    """Until the rename, series.csv holds every old byte; the cut text comes
    whole, fsynced, in one os.replace."""
    path = tmp_path / "series.csv"
    path.write_text(SERIES)
    synced, renames = [], []
    real_fsync, real_replace = os.fsync, os.replace

    def fsync(fd):
        synced.append(os.readlink(f"/proc/self/fd/{fd}") if os.path.isdir("/proc/self/fd")
                      else fd)
        real_fsync(fd)

    def replace(src, dst):
        assert path.read_text() == SERIES, "series.csv changed before the rename"
        renames.append((Path(src).read_text(), Path(dst)))
        real_replace(src, dst)

    monkeypatch.setattr(files.os, "fsync", fsync)
    monkeypatch.setattr(files.os, "replace", replace)
    w = _series_writer(path, resume_at=1)
    w.start(None)
    w.finish(None)
    assert renames == [("k,V\n0,1.0\n1,2.0\n", path)]
    assert path.read_text() == "k,V\n0,1.0\n1,2.0\n"
    assert synced and synced[0] != str(path)  # the temporary file, before its rename
    assert sorted(p.name for p in tmp_path.iterdir()) == ["series.csv"]


def test_series_rewrite_killed_before_its_rename_keeps_the_series(tmp_path, monkeypatch):
    path = tmp_path / "series.csv"
    path.write_text(SERIES)

    def killed(src, dst):
        raise KeyboardInterrupt

    monkeypatch.setattr(files.os, "replace", killed)
    with pytest.raises(KeyboardInterrupt):
        _series_writer(path, resume_at=1).start(None)
    assert path.read_text() == SERIES
    assert sorted(p.name for p in tmp_path.iterdir()) == ["series.csv"]


def test_series_cut_drops_a_row_cut_short_and_names_a_damaged_one(tmp_path):
    from tiheap.output.writers import cut_rows

    path = tmp_path / "series.csv"
    path.write_text("k,V\n0,1.0\n1,2.0\n3")  # "3": the start of "3x,..." cut short
    assert cut_rows(path, 5) == "k,V\n0,1.0\n1,2.0\n"
    path.write_text("k,V\n0,1.0\n1,2.0")  # a whole last row without its newline
    assert cut_rows(path, 5) == "k,V\n0,1.0\n1,2.0\n"
    path.write_text("k,V\n0,1.0\nl,2.0\n2,3.0\n")
    with pytest.raises(DataError, match=r"series.csv line 3: k is 'l', not an integer"):
        cut_rows(path, 5)


# ---- item 3: movies -----------------------------------------------------------------


def _frame(i: int) -> np.ndarray:
    return np.full((16, 16, 3), 40 * i, np.uint8)


@pytest.mark.parametrize("fmt", ["gif", "mp4"])
def test_movie_after_an_error_is_named_partial_and_said_so(tmp_path, fmt, capsys):
    path = tmp_path / f"movie.{fmt}"
    with pytest.raises(RuntimeError, match="render failed"), MovieWriter(path, fmt) as mw:
        for i in range(3):
            mw.append(_frame(i))
        raise RuntimeError("render failed")
    assert not path.exists(), "a movie cut by an error looks whole"
    assert sorted(p.name for p in tmp_path.iterdir()) == [f"movie.partial.{fmt}"]
    assert (tmp_path / f"movie.partial.{fmt}").stat().st_size > 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "3 frames" in err[0] and f"movie.partial.{fmt}" in err[0], err


@pytest.mark.parametrize("fmt", ["gif", "mp4"])
def test_movie_appears_at_its_path_only_when_whole(tmp_path, fmt, monkeypatch):
    """Encoded under another name, then put at its path by one rename."""
    path = tmp_path / f"movie.{fmt}"
    renames = []
    real_replace = os.replace

    def replace(src, dst):
        renames.append((Path(src).name, Path(dst), Path(src).stat().st_size))
        real_replace(src, dst)

    monkeypatch.setattr(files.os, "replace", replace)
    mw = MovieWriter(path, fmt)
    for i in range(3):
        mw.append(_frame(i))
        assert not path.exists()
    assert mw.close() == path and path.stat().st_size > 0
    ((src, dst, size),) = renames
    assert dst == path and src.startswith(f".movie.{fmt}.") and size == path.stat().st_size
    assert sorted(p.name for p in tmp_path.iterdir()) == [f"movie.{fmt}"]  # no temporaries


def test_movie_whose_encoding_fails_leaves_nothing(tmp_path, monkeypatch):
    import tiheap.output.movie as movie

    def broken(*a, **kw):
        raise OSError(28, "No space left on device")

    # The one frame is held back until close (it might repeat), so the GIF's
    # encoding of it fails there.
    monkeypatch.setattr(movie.GifImagePlugin, "getdata", broken)
    mw = MovieWriter(tmp_path / "m.gif", "gif")
    mw.append(_frame(1))
    with pytest.raises(OSError):
        mw.close()
    assert list(tmp_path.iterdir()) == []


# ---- item 4: a damaged series is a one-line user error ------------------------------


def test_read_series_names_the_file_and_line_of_a_damaged_cell(tmp_path):
    path = tmp_path / "series.csv"
    path.write_text("k,V,hops\n0,1.5,0\n1,2.5,x\n2,3.5,4\n")
    with pytest.raises(DataError) as e:
        read_series(path)
    msg = str(e.value)
    assert isinstance(e.value, UserError) and "\n" not in msg
    assert f"{path} line 3: hops is 'x', not an integer" in msg, msg
    path.write_text("k,V,hops\n0,1.5,0\n1,2.5,")  # cut short: left out, as before
    assert read_series(path)[1] == [{"k": 0, "V": 1.5, "hops": 0}]
    path.write_text("k,V,hops\n0,1.5,0\n1,2.5,7e")  # cut inside the last number
    assert read_series(path)[1] == [{"k": 0, "V": 1.5, "hops": 0}]


def test_read_series_turns_unreadable_and_binary_files_into_one_line(tmp_path):
    d = tmp_path / "series.csv"
    d.mkdir()
    with pytest.raises(DataError, match="cannot read .*series.csv"):
        read_series(d)
    f = tmp_path / "bin.csv"
    f.write_bytes(b"k,V\n0,\xff\n")
    with pytest.raises(DataError, match="not UTF-8"):
        read_series(f)
    f.write_bytes(b"k,V\n0,1\x00\n")
    with pytest.raises(DataError, match="line 2"):
        read_series(f)


def test_a_restore_that_does_not_fit_is_a_user_error():
    """simulation.restore's two refusals are DataErrors (one line, exit 2 in
    the CLI), still ValueErrors for callers that catch those."""
    from tiheap.params import Params
    from tiheap.records import ShakeRecord
    from tiheap.simulation import Simulation

    with Simulation(Params(L=8, shakes=2)) as sim:
        nq = sim.quanta()
        r0 = sim.record
        with pytest.raises(DataError, match="records of shakes 0..1"):
            sim.restore(nq, 1, [r0])
        bad = ShakeRecord(**{**r0.as_dict(), "mass": r0.mass + 1.0})
        with pytest.raises(DataError, match="mass") as e:
            sim.restore(nq, 0, [bad])
        assert isinstance(e.value, ValueError)


# ---- item 5: strict JSON ------------------------------------------------------------


def test_json_helpers_write_null_and_refuse_nan():
    obj = {"nan": float("nan"), "inf": np.float32("inf"), "a": np.array([1.0, -np.inf]),
           "ok": 1.5}
    text = jsonio.dumps(obj)
    assert jsonio.loads(text) == {"nan": None, "inf": None, "a": [1.0, None], "ok": 1.5}
    for bad in ('{"x": NaN}', "[Infinity]", "[-Infinity]"):
        assert json.loads(bad) is not None  # the standard parser takes them ...
        with pytest.raises(ValueError, match="not strict JSON"):
            jsonio.loads(bad)  # ... the project's does not


# ---- item 2: a failed batch is reported with its cause ------------------------------


def test_a_failed_batch_is_logged_with_its_cause_then_run_alone(monkeypatch, caplog):
    from tiheap.sweep import task

    def batch(*a, **kw):
        raise RuntimeError("replica 1 tripped a guard in the batch")

    alone = []

    def one(params, run_id, *a, **kw):
        alone.append(run_id)
        if run_id == "b":
            raise ValueError("b's own error")
        return {"run_id": run_id, "status": "written"}

    monkeypatch.setattr(task, "_run_batch", batch)
    monkeypatch.setattr(task, "_run_one", one)
    runs = [{"params": {"L": 8, "shakes": 2}, "run_id": rid} for rid in ("a", "b")]
    with caplog.at_level(logging.WARNING, logger="tiheap.sweep"):
        outcomes = task.run_batch(runs, "store.zarr", [])
    assert alone == ["a", "b"]
    warned = [r for r in caplog.records if r.name == "tiheap.sweep"
              and r.levelno == logging.WARNING]
    assert len(warned) == 1
    msg = warned[0].getMessage()
    assert "RuntimeError: replica 1 tripped a guard in the batch" in msg and "alone" in msg
    assert warned[0].exc_info is not None  # with its traceback
    cause = "RuntimeError: replica 1 tripped a guard in the batch"
    assert outcomes[0] == {"run_id": "a", "status": "written", "batch_error": cause}
    assert outcomes[1]["error"] == "ValueError: b's own error"
    assert outcomes[1]["batch_error"] == cause
