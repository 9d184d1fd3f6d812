"""A sweep store that knows when it is damaged (issue #12).

Each kind of damage of the issue's table (and a few more) is applied to one
run group of a small store; the cheap check, the full checksum check,
`open_sweep`, `analyze` and `tiheap verify [--repair]` must each name it in
one line, and never raise. Then the store lock (a second driver refuses, a
dead driver's lock is taken over), and on Dask: a rerun of `sweep` (and
`verify --repair` then `sweep`) restores a damaged store bit for bit to a
fresh sweep. tests/test_sweep.py's killed-driver test covers the lock across
real processes.
"""

from __future__ import annotations

import json
import os
import shutil
import socket
import subprocess
import sys
import time
import warnings
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from tiheap import cli
from tiheap.errors import UserError
from tiheap.experiments.analyze import analyze
from tiheap.params import Params
from tiheap.sweep import open_sweep, run_sweep
from tiheap.sweep import store as st
from tiheap.sweep.dataset import DamagedRunWarning
from tiheap.sweep.lock import StoreLock, StoreLocked, lock_path
from tiheap.sweep.spec import parse_spec

K = 6


def fake_data(seed: int, L: int = 8) -> st.RunData:
    """The results of run `seed` of `fake_store` (its parameters: the run id's hash)."""
    rng = np.random.default_rng(seed)
    V = 1.0 + np.cumsum(rng.random(K + 1))
    series = {"k": np.arange(K + 1), "V": V, "mass": np.full(K + 1, 64.0),
              "wall_s": rng.random(K + 1)}
    snaps = rng.random((2, L, L)).astype(np.float32)
    return st.RunData(series=series, snapshots=snaps, snapshot_k=np.array([0, K]),
                      attrs={"params": Params(L=L, shakes=K, seed=seed).to_dict(),
                             "coords": {"seed": seed}, "wall_s": 0.1})


def fake_store(tmp_path: Path, seeds: int = 3) -> tuple[Path, list[str]]:
    spec = parse_spec({"base": {"L": 8, "shakes": K}, "axes": {"seeds": seeds},
                       "snapshots": {"at": [0, K]}})
    runs = spec.runs()
    path = tmp_path / "s.zarr"
    st.init_store(path, spec.to_dict(), spec.axes, spec.base_params,
                  {r.run_id: r.coords for r in runs})
    for i, r in enumerate(runs):
        assert r.params == Params(L=8, shakes=K, seed=i)
        st.write_run(path, r.run_id, fake_data(i))
    return path, [r.run_id for r in runs]


# ---- damage, one function each: (group directory) -> None ------------------------


def truncate_group_json(g: Path) -> None:
    f = g / "zarr.json"
    f.write_bytes(f.read_bytes()[: f.stat().st_size // 2])


def overwrite_chunk_10_random_bytes(g: Path) -> None:
    (g / "V" / "c" / "0").write_bytes(os.urandom(10))


def delete_array(g: Path) -> None:
    shutil.rmtree(g / "V")


def delete_chunk_file(g: Path) -> None:
    (g / "V" / "c" / "0").unlink()  # zarr would read fill values, silently


def flip_bit_in_chunk(g: Path) -> None:
    """Flip the top bit of the last byte of V's chunk: the zstd frame (a raw
    block of incompressible floats) still decodes, to a different V."""
    f = g / "V" / "c" / "0"
    b = bytearray(f.read_bytes())
    b[-1] ^= 0x40
    f.write_bytes(bytes(b))


def edit_params(g: Path) -> None:
    meta = json.loads((g / "zarr.json").read_text())
    meta["attributes"]["params"]["seed"] = 99
    (g / "zarr.json").write_text(json.dumps(meta))


def drop_manifest(g: Path) -> None:
    meta = json.loads((g / "zarr.json").read_text())
    del meta["attributes"]["manifest"]
    (g / "zarr.json").write_text(json.dumps(meta))


def edit_array_shape(g: Path) -> None:
    meta = json.loads((g / "snapshots" / "zarr.json").read_text())
    meta["shape"][0] = 1
    (g / "snapshots" / "zarr.json").write_text(json.dumps(meta))


#: (damage, the phrase that names it, whether the cheap check sees it)
DAMAGE: list[tuple[Callable[[Path], None], str, bool]] = [
    (truncate_group_json, "group zarr.json unreadable", True),
    (overwrite_chunk_10_random_bytes, "V: chunk c/0 is 10 bytes, manifest says", True),
    (delete_array, "array V missing", True),
    (delete_chunk_file, "V: chunk c/0 missing", True),
    (flip_bit_in_chunk, "V: checksum mismatch", False),
    (edit_params, "attributes changed since written", True),
    (drop_manifest, "no manifest", True),
    (edit_array_shape, "snapshots: shape [1, 8, 8]", True),
]


@pytest.mark.parametrize("damage, phrase, cheap", DAMAGE, ids=[d[0].__name__ for d in DAMAGE])
def test_damage_is_detected_named_and_repaired(tmp_path: Path, capsys, damage, phrase,
                                               cheap) -> None:
    store, ids = fake_store(tmp_path)
    bad = ids[1]
    V_before = open_sweep(store)["V"].values.copy()
    damage(store / bad)
    if damage is flip_bit_in_chunk:  # only a checksum catches this one
        import zarr

        V = zarr.open_group(str(store / bad), mode="r")["V"][:]
        assert V.shape == (K + 1,) and not np.array_equal(V, V_before[1])

    # The cheap check (what a sweep rerun does) and the full one.
    status, reason = st.check_run(store, bad)
    assert (status, phrase in reason) == ((st.DAMAGED, True) if cheap else (st.COMPLETE, False))
    status, reason = st.check_run(store, bad, full=True)
    assert status == st.DAMAGED and phrase in reason and "\n" not in reason
    assert st.check_run(store, ids[0], full=True) == (st.COMPLETE, "")

    # Readers: NaN, one warning naming the run and the damage, never a traceback.
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        ds = open_sweep(store)
        res = analyze(store, n_boot=0, write=False)
    # (Readers check the checksums of the series they load: a flipped V too.)
    damaged = [str(w.message) for w in caught if w.category is DamagedRunWarning]
    assert len(damaged) == 2, damaged  # open_sweep, and analyze's open_sweep
    assert f"run {bad} is damaged" in damaged[0] and phrase in damaged[0]
    assert len(damaged[0].splitlines()) == 1
    assert ds["complete"].values.tolist() == [True, False, True]
    assert np.isnan(ds["V"].values[1]).all()
    np.testing.assert_array_equal(ds["V"].values[[0, 2]], V_before[[0, 2]])
    assert phrase in str(ds["damage"].values[1])
    assert res["n_missing"] == 1 and res["missing_runs"] == [bad]
    assert phrase in res["damaged_runs"][bad]

    # verify: one line per damaged run, a summary, exit 1; --repair sets it aside.
    assert cli.main(["verify", str(store)]) == 1
    out = capsys.readouterr().out.splitlines()
    assert out[0].startswith(f"DAMAGED {bad}: ") and phrase in out[0]
    assert "3 runs in" in out[1] and "2 intact, 1 damaged, 0 missing" in out[1]
    assert cli.main(["verify", str(store), "--repair"]) == 1
    out = capsys.readouterr().out
    assert "set aside in" in out and "the next `tiheap sweep` of this store redoes" in out
    assert st.check_run(store, bad) == (st.MISSING, "")
    (aside,) = [p for p in st.damaged_dir(store).iterdir() if p.is_dir()]
    assert aside.name.startswith(bad + ".")  # moved, never deleted
    assert phrase in (aside.parent / f"{aside.name}.reason.txt").read_text()
    assert cli.main(["verify", str(store)]) == 0
    assert "2 intact, 0 damaged, 1 missing" in capsys.readouterr().out
    # The next writer of the run (a sweep task) puts a complete group back.
    st.write_run(store, bad, fake_data(1))
    assert st.check_run(store, bad, full=True) == (st.COMPLETE, "")


def test_analyze_command_prints_damage_as_one_line(tmp_path: Path, capsys) -> None:
    store, ids = fake_store(tmp_path)
    size = (store / ids[2] / "V" / "c" / "0").stat().st_size
    overwrite_chunk_10_random_bytes(store / ids[2])
    assert cli.main(["analyze", str(store), "--boot", "0"]) == 0
    cap = capsys.readouterr()
    assert cap.err.splitlines() == [
        f"tiheap: warning: run {ids[2]} is damaged (V: chunk c/0 is 10 bytes, manifest says "
        f"{size}); read as missing (`tiheap verify {store} --repair` sets it aside, the next "
        f"sweep redoes it)"]
    assert "1 of 3 runs missing or incomplete (not fitted; 1 of them damaged" in cap.out


def test_read_run_names_the_damage(tmp_path: Path) -> None:
    store, ids = fake_store(tmp_path)
    flip_bit_in_chunk(store / ids[0])
    with pytest.raises(UserError, match=f"run {ids[0]} is damaged in .*: V: checksum mismatch"):
        st.read_run(store, ids[0])


@pytest.mark.parametrize("make, needle", [
    (lambda p: p / "nope.zarr", "does not exist"),
    (lambda p: p, "not a zarr store"),
])
def test_verify_bad_path_is_one_line_exit_2(tmp_path: Path, capsys, make, needle) -> None:
    assert cli.main(["verify", str(make(tmp_path))]) == 2
    err = capsys.readouterr().err
    assert err.startswith("tiheap: error: ") and needle in err and err.count("\n") == 1


# ---- issue 19: snapshots by checksum, byte order, stray files, the root, strict JSON --


def flip_bit_in_snapshot(g: Path, frame: int = 1) -> None:
    """Like flip_bit_in_chunk, in the chunk of one snapshot (a raw zstd block: it
    still decodes, to other densities; its size does not change)."""
    f = g / "snapshots" / "c" / str(frame) / "0" / "0"
    b = bytearray(f.read_bytes())
    b[-1] ^= 0x40
    f.write_bytes(bytes(b))


def test_a_bit_flip_in_a_snapshot_is_caught_by_every_reader(tmp_path: Path) -> None:
    import zarr

    from tiheap.sweep.dataset import sweep_snapshot_grid

    store, ids = fake_store(tmp_path)
    bad = ids[1]
    want = fake_data(1).snapshots
    flip_bit_in_snapshot(store / bad)
    raw = zarr.open_group(str(store / bad), mode="r")["snapshots"][1]
    assert raw.shape == want[1].shape and not np.array_equal(raw, want[1])
    assert st.check_run(store, bad) == (st.COMPLETE, "")  # sizes alone cannot see it
    status, reason = st.check_run(store, bad, full=True)
    assert status == st.DAMAGED and "snapshots: checksum mismatch" in reason
    assert "snapshot 1" in reason and "\n" not in reason

    def one_line_damage(read) -> None:
        with pytest.raises(UserError, match=f"run {bad} is damaged in .*: snapshots: checksum "
                           f"mismatch in snapshot 1 ") as e:
            read()
        assert len(str(e.value).splitlines()) == 1

    # read_run: every snapshot is checked as it is read (the intact one reads).
    snaps = st.read_run(store, bad)["snapshots"]
    np.testing.assert_array_equal(snaps[0], want[0])
    np.testing.assert_array_equal(snaps[:1, 2:4], want[:1, 2:4])
    one_line_damage(lambda: snaps[1])
    one_line_damage(lambda: snaps[:, 0, 0])
    one_line_damage(lambda: np.asarray(snaps))
    # open_sweep's lazy snapshots: intact runs read, the damaged one raises.
    ds = open_sweep(store)
    np.testing.assert_array_equal(ds["snapshots"].isel(seed=0).values, fake_data(0).snapshots)
    np.testing.assert_array_equal(ds["snapshots"].isel(seed=1, snap=0).values, want[0])
    one_line_damage(lambda: ds["snapshots"].values)
    # The movie's reader, snapshot by snapshot.
    runs = sweep_snapshot_grid(store)[3]
    np.testing.assert_array_equal(runs[1].snapshot(0), want[0])
    one_line_damage(lambda: runs[1].snapshot(1))


def test_a_store_without_snapshot_checksums_still_verifies(tmp_path: Path, capsys) -> None:
    """Stores written before per-snapshot checksums: intact (with a note), and
    readers then check all of a run's snapshots at once against the array's
    checksum."""
    store, ids = fake_store(tmp_path)
    for rid in ids:
        f = store / rid / "zarr.json"
        meta = json.loads(f.read_text())
        del meta["attributes"]["manifest"]["arrays"]["snapshots"]["frames_sha256"]
        f.write_text(json.dumps(meta))
    assert cli.main(["verify", str(store)]) == 0
    out = capsys.readouterr().out
    assert "3 intact, 0 damaged" in out
    assert "note: 3 runs have one checksum for all their snapshots" in out
    np.testing.assert_array_equal(st.read_run(store, ids[0])["snapshots"][1],
                                  fake_data(0).snapshots[1])
    flip_bit_in_snapshot(store / ids[1])
    assert st.check_run(store, ids[1], full=True)[0] == st.DAMAGED
    snaps = st.read_run(store, ids[1])["snapshots"]
    with pytest.raises(UserError, match="snapshots: checksum mismatch"):
        snaps[0]  # not the flipped one: the whole array's checksum fails


@pytest.mark.parametrize("dtype", ["f8", "f4", "i8", "i4", "u2", "c16",
                                   [("a", "i4"), ("b", "f8")]])
def test_hashes_are_of_little_endian_bytes(dtype) -> None:
    from tiheap.sweep import integrity

    rng = np.random.default_rng(3)
    values = (rng.random(12) * 1000).astype("f8")
    little = np.dtype(dtype).newbyteorder("<")
    a = np.zeros(12, little)
    if a.dtype.names:
        a["a"], a["b"] = values.astype("i4"), values
    else:
        a[...] = values.astype(little)
    want = integrity.hashlib.sha256(a.tobytes()).hexdigest()
    for order in ("<", ">", "="):
        b = a.astype(a.dtype.newbyteorder(order))
        assert integrity.values_sha256(b) == want, order
        assert integrity.values_sha256(b.reshape(3, 4).T.copy().T) == want, order


def test_files_that_are_not_zarrs_are_ignored_with_a_note(tmp_path: Path, capsys) -> None:
    from tiheap.sweep import integrity

    store, ids = fake_store(tmp_path)
    g = store / ids[0]
    (g / ".DS_Store").write_bytes(b"\0\0\0\1Bud1")
    (g / "V" / ".DS_Store").write_bytes(b"\0\0\0\1Bud1")
    (g / "snapshots" / "c" / "._0").write_bytes(b"\0\5\26\7")  # AppleDouble
    (g / "V" / "Thumbs.db").write_bytes(b"x")
    assert st.check_run(store, ids[0]) == (st.COMPLETE, "")
    assert st.check_run(store, ids[0], full=True) == (st.COMPLETE, "")
    notes: list[str] = []
    assert integrity.check_group(g, full=True, notes=notes) == []
    assert len(notes) == 1 and "ignored 4 files that are not zarr's" in notes[0]
    assert ".DS_Store" in notes[0]
    assert cli.main(["verify", str(store)]) == 0
    out = capsys.readouterr().out
    assert "3 intact, 0 damaged" in out
    assert f"note: {ids[0]}: ignored 4 files that are not zarr's" in out
    assert open_sweep(store)["complete"].values.all()
    # A chunk file the manifest does not list is still damage.
    shutil.copy(g / "V" / "c" / "0", g / "V" / "c" / "1")
    status, reason = st.check_run(store, ids[0])
    assert status == st.DAMAGED and "V: unexpected file c/1" in reason


def _extend(store: Path, seeds: int) -> None:
    spec = parse_spec({"base": {"L": 8, "shakes": K}, "axes": {"seeds": seeds},
                       "snapshots": {"at": [0, K]}})
    st.init_store(store, spec.to_dict(), spec.axes, spec.base_params,
                  {r.run_id: r.coords for r in spec.runs()})


def test_the_root_is_written_whole_synced_and_never_seen_half(tmp_path: Path,
                                                              monkeypatch) -> None:
    import threading

    store, ids = fake_store(tmp_path)
    root = store / "zarr.json"
    events: list[tuple] = []
    real_fsync, real_replace = os.fsync, os.replace

    def fsync(fd: int) -> None:
        events.append(("fsync", os.readlink(f"/proc/self/fd/{fd}")))
        real_fsync(fd)

    def replace(a, b) -> None:
        events.append(("replace", os.fspath(a), os.fspath(b)))
        real_replace(a, b)

    monkeypatch.setattr(os, "fsync", fsync)
    monkeypatch.setattr(os, "replace", replace)
    _extend(store, 4)  # the root now lists 4 runs: rewritten
    (i, (_, tmp, dest)), = [(i, e) for i, e in enumerate(events) if e[0] == "replace"]
    assert dest == str(root) and Path(tmp).parent == store and tmp != dest
    assert ("fsync", tmp) in events[:i]  # its bytes reach the disk before it is the root
    assert ("fsync", str(store)) in events[i:]  # and then the rename
    assert len(st.read_sweep_attrs(store)["runs"]) == 4
    assert sorted(p.name for p in store.iterdir() if p.is_file()) == ["zarr.json"]
    monkeypatch.setattr(os, "fsync", real_fsync)
    monkeypatch.setattr(os, "replace", real_replace)

    # A reader beside a driver that keeps rewriting the root never sees a bad one.
    stop, seen, bad = threading.Event(), [0], []

    def reader() -> None:
        while not stop.is_set():
            try:
                json.loads(root.read_bytes())["attributes"][st.SPEC_ATTR]["runs"]
            except (ValueError, KeyError, OSError) as e:
                bad.append(repr(e))
            seen[0] += 1

    t = threading.Thread(target=reader)
    t.start()
    try:
        for n in range(5, 45):
            _extend(store, n)
    finally:
        stop.set()
        t.join()
    assert not bad and seen[0] > 0, bad[:3]
    # A write cut short (here: the rename refused) leaves the old root, and no debris.
    before = root.read_bytes()

    def refuse(a, b) -> None:
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "replace", refuse)
    with pytest.raises(UserError, match="cannot write store .*No space left"):
        _extend(store, 50)
    assert root.read_bytes() == before
    assert sorted(p.name for p in store.iterdir() if p.is_file()) == ["zarr.json"]


@pytest.mark.parametrize("breakit, needle", [
    (lambda a: a.pop("axes"), "'axes' is missing"),
    (lambda a: a.__setitem__("runs", [1, 2]), "'runs' is not a mapping"),
    (lambda a: a.pop("base_params"), "'base_params' is missing"),
    (lambda a: a.__setitem__("spec", None), "'spec' is not a mapping"),
    (lambda a: a["axes"].__setitem__("seed", 3), "axis 'seed' is not a list"),
    (lambda a: a["runs"].__setitem__(next(iter(a["runs"])), "x"), "the coordinates of run"),
])
def test_a_broken_root_attribute_is_one_line(tmp_path: Path, capsys, breakit, needle) -> None:
    store, ids = fake_store(tmp_path)
    root = store / "zarr.json"
    meta = json.loads(root.read_text())
    breakit(meta["attributes"][st.SPEC_ATTR])
    root.write_text(json.dumps(meta))
    for call in (lambda: open_sweep(store), lambda: _extend(store, 3),
                 lambda: st.read_sweep_attrs(store)):
        with pytest.raises(UserError, match=f"{st.SPEC_ATTR} attribute is damaged: {needle}") \
                as e:
            call()
        assert len(str(e.value).splitlines()) == 1
    assert cli.main(["verify", str(store)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("tiheap: error: ") and needle in err and err.count("\n") == 1


def test_the_store_writes_strict_json(tmp_path: Path) -> None:
    """NaN and infinity become null: every zarr.json parses with a parser that
    refuses them (as jq, JavaScript and most others do)."""
    import math

    def strict(text: str) -> dict:
        def refuse(name: str):
            raise ValueError(f"not strict JSON: {name}")
        return json.loads(text, parse_constant=refuse)

    spec = parse_spec({"base": {"L": 8, "shakes": K}, "axes": {"seeds": 1}})
    store = tmp_path / "s.zarr"
    (run,) = spec.runs()
    st.init_store(store, {**spec.to_dict(), "note": math.nan}, spec.axes, spec.base_params,
                  {run.run_id: {**run.coords, "weight": math.inf}})
    data = fake_data(0)
    data.attrs.update(wall_s=math.nan, extra=[1.0, -math.inf, {"x": math.nan}])
    assert st.write_run(store, run.run_id, data) == "written"
    for f in store.rglob("zarr.json"):
        strict(f.read_text())
    attrs = st.read_run(store, run.run_id)["attrs"]
    assert attrs["wall_s"] is None and attrs["extra"] == [1.0, None, {"x": None}]
    assert st.read_sweep_attrs(store)["spec"]["note"] is None
    assert st.check_run(store, run.run_id, full=True) == (st.COMPLETE, "")


# ---- the lock --------------------------------------------------------------------


def spec_file(tmp_path: Path, axes: str = "seeds = 2") -> Path:
    # batch = 1: every task is one Simulation, compiled once per worker
    # (a batch of another size would compile again).
    path = tmp_path / "s.toml"
    path.write_text(f"[base]\nL = 16\nshakes = 3\n[axes]\n{axes}\n[run]\nbatch = 1\n")
    return path


def test_second_driver_refuses_while_a_live_one_holds_the_lock(tmp_path: Path,
                                                               capsys) -> None:
    spec = spec_file(tmp_path)
    store, ids = fake_store(tmp_path)
    overwrite_chunk_10_random_bytes(store / ids[0])
    with StoreLock(store, "sweep"):
        info = json.loads(lock_path(store).read_text())
        assert info["host"] == socket.gethostname() and info["pid"] == os.getpid()
        with pytest.raises(StoreLocked, match=f"in use by another tiheap sweep "
                           f"\\(pid {os.getpid()} on {socket.gethostname()}"):
            run_sweep(spec, store=store)
        assert cli.main(["sweep", str(spec), "--store", str(store)]) == 2
        err = capsys.readouterr().err
        assert err.startswith(f"tiheap: error: store {store} is in use by another tiheap "
                              f"sweep (pid {os.getpid()}") and err.count("\n") == 1
        assert cli.main(["verify", str(store), "--repair"]) == 2  # it moves groups: refused
        assert "in use by another tiheap sweep" in capsys.readouterr().err
        assert cli.main(["verify", str(store)]) == 1  # reading needs no lock
        assert st.check_run(store, ids[0])[0] == st.DAMAGED  # nothing was touched
    assert not lock_path(store).exists()  # released


def _write_lock(store: Path, **info) -> None:
    lock_path(store).write_text(json.dumps({"host": socket.gethostname(), "pid": 1,
                                            "token": "old", "since": "then", **info}))


def test_stale_locks_are_taken_over(tmp_path: Path, caplog) -> None:
    store = tmp_path / "s.zarr"
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    cases = [
        ({"pid": dead.pid}, f"pid {dead.pid} is not running"),
        ({"pid": os.getpid(), "started": 1.0}, "is another process now"),  # pid reused
        ({"host": "elsewhere", "pid": 1, "age": 3600}, "not refreshed for 60 minutes"),
        ({"text": "garbage", "age": 60}, "unreadable lock file"),
    ]
    for info, reason in cases:
        age = info.pop("age", 0)
        if "text" in info:
            lock_path(store).write_text(info["text"])
        else:
            _write_lock(store, **info)
        t = time.time() - age
        os.utime(lock_path(store), (t, t))
        with caplog.at_level("WARNING", logger="tiheap.sweep"):
            with StoreLock(store) as lock:
                assert reason in lock.took_over
                assert json.loads(lock_path(store).read_text())["token"] == lock.token
        assert reason in caplog.records[-1].getMessage()
        assert not lock_path(store).exists()
    # A fresh lock of another host (or a fresh unreadable one) is not stale.
    for write in (lambda: _write_lock(store, host="elsewhere"),
                  lambda: lock_path(store).write_text("")):
        write()
        with pytest.raises(StoreLocked, match="delete the lock if that driver is dead"):
            StoreLock(store).acquire()
    assert list(tmp_path.iterdir()) == [lock_path(store)]  # no temporary files left


def test_a_held_lock_is_refreshed(tmp_path: Path, monkeypatch) -> None:
    from tiheap.sweep import lock as lk

    monkeypatch.setattr(lk, "REFRESH_S", 0.05)
    store = tmp_path / "s.zarr"
    with StoreLock(store):
        os.utime(lock_path(store), (1.0, 1.0))  # as if not refreshed since 1970
        deadline = time.monotonic() + 10
        while lock_path(store).stat().st_mtime < 2.0:
            assert time.monotonic() < deadline, "the lock was not refreshed"
            time.sleep(0.02)
    assert not lock_path(store).exists()


def test_sweep_verify_flag() -> None:
    ap = cli.build_parser()
    assert ap.parse_args(["sweep", "s.toml", "--verify"]).verify is True
    assert ap.parse_args(["sweep", "s.toml"]).verify is False


# ---- on Dask: a rerun repairs; bit for bit a fresh sweep -------------------------


@pytest.fixture(scope="module")
def client():
    import dask
    from distributed import Client

    from tiheap.sweep.runner import DASK_CONFIG, local_cluster

    with dask.config.set(DASK_CONFIG):
        with local_cluster(2) as cluster, Client(cluster) as c:
            yield c


@pytest.fixture(scope="module")
def fresh(tmp_path_factory, client) -> tuple[Path, Path, list[str]]:
    """(spec, store, run ids) of a fresh 4-run sweep; tests work on copies."""
    tmp = tmp_path_factory.mktemp("fresh")
    spec = spec_file(tmp, "gamma = [6.0, 9.0]\nseeds = 2")
    res = run_sweep(spec, scheduler=client, progress=False)
    assert res.ok and len(res.done) == 4
    return spec, res.store, sorted(res.done)


def copy_store(fresh: tuple, tmp_path: Path) -> Path:
    store = tmp_path / "s.zarr"
    shutil.copytree(fresh[1], store)
    return store


def assert_same_bits(store: Path, fresh_store: Path) -> None:
    """Every file of the store equals the fresh one, except what is not
    reproducible: the per-shake wall_s array and the run attributes that
    record time, host and pid (and the manifest entry of wall_s)."""
    def files(root: Path) -> dict[str, bytes]:
        return {p.relative_to(root).as_posix(): p.read_bytes() for p in root.rglob("*")
                if p.is_file() and "/wall_s/" not in f"/{p.relative_to(root).as_posix()}"}

    def group_attrs(raw: bytes) -> dict:
        attrs = json.loads(raw)["attributes"]
        attrs["manifest"]["arrays"].pop("wall_s")
        for key in ("wall_s", "shake_wall_s", "created", "host", "pid", "batch"):
            attrs.pop(key)
        attrs["manifest"].pop("attrs_sha256")
        return attrs

    got, want = files(store), files(fresh_store)
    assert sorted(got) == sorted(want)
    for name, data in want.items():
        if name.count("/") == 1 and name.endswith("/zarr.json"):  # a run group's attrs
            assert group_attrs(got[name]) == group_attrs(data), name
        else:
            assert got[name] == data, name


def test_sweep_rerun_sets_aside_and_redoes_damaged_runs(fresh, client, tmp_path) -> None:
    spec, fresh_store, ids = fresh
    store = copy_store(fresh, tmp_path)
    table = [truncate_group_json, overwrite_chunk_10_random_bytes, delete_array,
             flip_bit_in_chunk]
    for damage, rid in zip(table, ids, strict=True):
        damage(store / rid)
    # The cheap check redoes the first three; only --verify finds the bit flip.
    again = run_sweep(spec, store=store, scheduler=client, progress=False)
    assert sorted(again.done) == ids[:3] and again.skipped == [ids[3]]
    assert sorted(again.damaged) == ids[:3]
    report = again.report().splitlines()
    assert "3 done, 1 already complete, 0 failed, 3 damaged and redone" in report[0]
    assert report[2].startswith(f"  DAMAGED {ids[1]}: V: chunk c/0 is 10 bytes, manifest "
                                f"says ") and "(set aside in " in report[2]
    verified = run_sweep(spec, store=store, scheduler=client, progress=False, verify=True)
    assert verified.done == [ids[3]] and list(verified.damaged) == [ids[3]]
    assert "V: checksum mismatch" in verified.damaged[ids[3]][0]
    assert_same_bits(store, fresh_store)
    assert len([p for p in st.damaged_dir(store).iterdir() if p.is_dir()]) == 4
    assert not lock_path(store).exists()


def test_verify_repair_then_sweep_restores_a_fresh_sweep_bit_for_bit(
        fresh, client, tmp_path, capsys) -> None:
    spec, fresh_store, ids = fresh
    store = copy_store(fresh, tmp_path)
    for damage, rid in zip([delete_chunk_file, flip_bit_in_chunk, edit_params, drop_manifest],
                           ids, strict=True):
        damage(store / rid)
    assert cli.main(["verify", str(store), "--repair"]) == 1
    out = capsys.readouterr().out.splitlines()
    assert [line.split(":")[0] for line in out[:4]] == [f"DAMAGED {r}" for r in ids]
    assert "4 runs in" in out[4] and "0 intact, 4 damaged, 0 missing" in out[4]
    res = run_sweep(spec, store=store, scheduler=client, progress=False)
    assert sorted(res.done) == ids and not res.damaged
    assert cli.main(["verify", str(store)]) == 0
    assert "4 intact, 0 damaged, 0 missing" in capsys.readouterr().out
    assert_same_bits(store, fresh_store)
