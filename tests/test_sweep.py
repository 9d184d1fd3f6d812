"""Tests for tiheap.sweep: spec parsing, the zarr store, sweeps on Dask, resume.

The Dask tests share one LocalCluster of 2 spawned worker processes (module
fixture); the interruption test runs the sweep command in subprocesses so
that its driver can be SIGKILLed.
"""

from __future__ import annotations

import json
import math
import os
import signal
import socket
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from tiheap.errors import ParameterError, UserError
from tiheap.params import Params
from tiheap.schedules import AtShakes, Every, LogSpaced
from tiheap.sweep import load_spec, open_sweep, run_sweep
from tiheap.sweep import store as st
from tiheap.sweep.dataset import DamagedRunWarning
from tiheap.sweep.lock import lock_path
from tiheap.sweep.spec import parse_spec

REPO = Path(__file__).resolve().parents[1]


def write(path: Path, text: str) -> Path:
    path.write_text(textwrap.dedent(text))
    return path


# --- (a) spec parsing ----------------------------------------------------------


def test_spec_axes_seeds_count_and_ids(tmp_path: Path) -> None:
    spec = load_spec(write(tmp_path / "s.toml", """
        [base]
        L = 16
        shakes = 3
        [axes]
        gamma = [10, 7.5]
        nbar = [1.0, 2.0]
        seeds = 3
    """))
    assert spec.axes == {"gamma": (10.0, 7.5), "nbar": (1.0, 2.0), "seed": (0, 1, 2)}
    runs = spec.runs()
    assert len(runs) == 12
    assert runs[0].coords == {"gamma": 10.0, "nbar": 1.0, "seed": 0}
    assert runs[0].params == Params(L=16, shakes=3, gamma=10.0, nbar=1.0, seed=0)
    assert runs[0].run_id.startswith("gamma=10_nbar=1_seed=0-")
    assert runs[-1].run_id.startswith("gamma=7.5_nbar=2_seed=2-")
    assert len({r.run_id for r in runs}) == 12
    # Stable across parses; a different base gives different ids for the same axes.
    assert [r.run_id for r in load_spec(tmp_path / "s.toml").runs()] == \
        [r.run_id for r in runs]
    other = parse_spec({"base": {"L": 16, "shakes": 4},
                        "axes": {"gamma": [10.0], "nbar": [1.0], "seeds": [0]}})
    assert other.runs()[0].run_id.split("-")[0] == runs[0].run_id.split("-")[0]
    assert other.runs()[0].run_id != runs[0].run_id
    assert spec.base_params["L"] == 16 and "gamma" not in spec.base_params
    assert spec.snapshots == LogSpaced(10)  # the default
    assert spec.to_dict()["snapshots"] == {"log": 10}  # as stores record it


def test_spec_seeds_list_and_snapshot_schedules() -> None:
    spec = parse_spec({"base": {"shakes": 100}, "axes": {"seeds": [3, 5]},
                       "snapshots": {"every": 30}})
    assert spec.axes == {"seed": (3, 5)}
    assert spec.snapshots == Every(30) and spec.to_dict()["snapshots"] == {"every": 30}
    assert spec.snapshots.ks(100) == [0, 30, 60, 90, 100]
    log = LogSpaced(10)
    ks = log.ks(1000)
    assert ks[0] == 0 and ks[1] == 1 and ks[-1] == 1000 and len(ks) == 10
    assert all(b > a for a, b in zip(ks, ks[1:], strict=False))
    assert log.ks(3) == [0, 1, 2, 3]  # merged on a short run
    assert log.ks(0) == [0]
    assert LogSpaced(0).ks(10) == []
    assert AtShakes((0, 5, 50)).ks(10) == [0, 5]
    at = parse_spec({"base": {"shakes": 50}, "snapshots": {"at": [50, 0, 5, 5]}})
    assert at.snapshots == AtShakes((0, 5, 50)) and at.to_dict()["snapshots"] == {"at": [0, 5, 50]}


@pytest.mark.parametrize("data, needle", [
    ({"base": {"L": 16}, "axes": {"gamma": [7.0]}, "extra": {}}, "unknown key 'extra'"),
    ({"base": {"Lx": 16}}, "base.Lx"),
    ({"axes": {"gama": [1.0]}}, "axes.gama"),
    ({"axes": {"gamma": 7.0}}, "must be a list"),
    ({"axes": {"gamma": []}}, "is empty"),
    ({"axes": {"seeds": 0}}, "seeds"),
    ({"axes": {"gamma": [7.0, 7]}}, "repeats"),
    ({"axes": {"gamma": ["7"]}}, "numbers"),
    ({"base": {"gamma": 7.0}, "axes": {"gamma": [8.0]}}, "both in [base] and in [axes]"),
    ({"axes": {"gamma": [7.0, -1.0]}}, "gamma=-1"),  # Params validates every combination
    ({"base": {"L": 2}}, "L must be between"),
    ({"axes": {"seeds": [0, 1.5]}}, "seed must be an integer"),
    ({"snapshots": {"every": 2, "log": 3}}, "not every and log"),
    ({"snapshots": {"every": 0}}, "snapshots.every"),
    ({"snapshots": {"at": [1, 99]}, "base": {"shakes": 10}}, "beyond"),
    ({"run": {"threads": 0}}, "run.threads"),
    ({"run": {"batch": 0}}, "run.batch"),
    ({"run": {"batch": "always"}}, "run.batch"),
    ({"run": {"batch": True}}, "run.batch"),
    ({"base": 3}, "must be a table"),
])
def test_spec_bad_input_is_one_line_user_error(data: dict, needle: str) -> None:
    with pytest.raises(UserError) as info:
        parse_spec(data, "s.toml")
    msg = str(info.value)
    assert needle in msg
    assert "\n" not in msg


def test_spec_file_errors(tmp_path: Path) -> None:
    with pytest.raises(UserError, match="does not exist"):
        load_spec(tmp_path / "nope.toml")
    with pytest.raises(UserError, match="not valid TOML"):
        load_spec(write(tmp_path / "bad.toml", "[base\nL = 1\n"))
    with pytest.raises(ParameterError, match=r"run gamma=0: gamma .* must be > 0"):
        load_spec(write(tmp_path / "neg.toml", "[axes]\ngamma = [0.0]\n"))


# --- (b) the store --------------------------------------------------------------


def fake_run(params: Params, n_snap: int = 2) -> st.RunData:
    from tiheap.records import SERIES_COLUMNS  # no Taichi needed for the names

    K = params.shakes
    rng = np.random.default_rng(params.seed)
    series = {c: (np.arange(K + 1) if c in ("k", "sweeps", "hops") else rng.random(K + 1))
              for c in SERIES_COLUMNS}
    snaps = rng.random((n_snap, params.L, params.L)).astype(np.float32)
    return st.RunData(series=series, snapshots=snaps, snapshot_k=np.array([0, K][:n_snap]),
                      attrs={"params": params.to_dict(), "coords": {"seed": params.seed},
                             "arch": "cpu", "threads": 1, "wall_s": 0.5})


def fake_store(tmp_path: Path, seeds: int = 3, written: tuple = (0, 2)) -> tuple[Path, list]:
    spec = parse_spec({"base": {"L": 8, "shakes": 4}, "axes": {"seeds": seeds},
                       "snapshots": {"at": [0, 4]}})
    runs = spec.runs()
    path = tmp_path / "fake.zarr"
    st.init_store(path, spec.to_dict(), spec.axes, spec.base_params,
                  {r.run_id: r.coords for r in runs})
    for i in written:
        assert st.write_run(path, runs[i].run_id, fake_run(runs[i].params)) == "written"
    return path, runs


def test_store_round_trip(tmp_path: Path) -> None:
    path, runs = fake_store(tmp_path)
    r0 = runs[0]
    back = st.read_run(path, r0.run_id)
    want = fake_run(r0.params)
    assert Params.from_dict(back["attrs"]["params"]) == r0.params
    assert back["attrs"]["coords"] == {"seed": 0}
    assert back["attrs"]["complete"] is True
    assert back["attrs"]["series_columns"] == list(want.series)
    for c, v in want.series.items():
        np.testing.assert_array_equal(back["series"][c], v)
        assert back["series"][c].dtype == v.dtype
    np.testing.assert_array_equal(back["snapshots"][:], want.snapshots)
    np.testing.assert_array_equal(back["snapshot_k"], [0, 4])
    assert st.complete_runs(path) == {runs[0].run_id, runs[2].run_id}
    assert st.run_status(path, runs[1].run_id) == st.MISSING
    # A second writer of a complete run changes nothing.
    assert st.write_run(path, r0.run_id, fake_run(r0.params.replace(delta=0.2))) == "exists"
    assert st.read_run(path, r0.run_id)["attrs"]["params"]["delta"] == r0.params.delta
    assert not st.staging_dir(path).exists()
    # The sweep attr names the axes; a store of another base is refused.
    assert st.read_sweep_attrs(path)["axes"] == {"seed": [0, 1, 2]}
    other = parse_spec({"base": {"L": 8, "shakes": 5}, "axes": {"seeds": 3}})
    with pytest.raises(UserError, match="shakes differ"):
        st.init_store(path, other.to_dict(), other.axes, other.base_params, {})


def test_store_partial_groups_are_not_complete(tmp_path: Path) -> None:
    import zarr

    path, runs = fake_store(tmp_path, written=())
    rid = runs[1].run_id
    # A group without complete = True (a writer killed mid-way) is partial...
    g = zarr.open_group(str(path / rid), mode="w", attributes={"run_id": rid})
    g.create_array("V", data=np.zeros(5))
    assert st.run_status(path, rid) == st.PARTIAL
    with pytest.warns(DamagedRunWarning, match=f"run {rid} is partial"):
        assert open_sweep(path)["complete"].values.tolist() == [False, False, False]
    # ...set aside (never deleted) and replaced by the next writer.
    assert st.write_run(path, rid, fake_run(runs[1].params)) == "written"
    assert st.run_status(path, rid) == st.COMPLETE
    (aside,) = (p for p in st.damaged_dir(path).iterdir() if p.is_dir())
    assert aside.name.rsplit(".", 1)[0] == rid and (aside / "V" / "zarr.json").is_file()
    # A write that fails before the end leaves nothing in the store.
    rid2 = runs[2].run_id
    bad = fake_run(runs[2].params)
    bad.series["V"] = bad.series["V"][:-1]
    with pytest.raises(ValueError, match="differ in length"):
        st.write_run(path, rid2, bad)
    assert st.run_status(path, rid2) == st.MISSING
    assert not st.staging_dir(path).exists()


def test_open_fake_store(tmp_path: Path) -> None:
    path, runs = fake_store(tmp_path)
    ds = open_sweep(path)
    assert dict(ds.sizes) == {"seed": 3, "k": 5, "snap": 2, "x": 8, "y": 8}
    assert ds["complete"].values.tolist() == [True, False, True]
    assert np.isnan(ds["V"].sel(seed=1)).all()
    np.testing.assert_array_equal(ds["V"].sel(seed=2), fake_run(runs[2].params).series["V"])
    assert np.isnan(ds["snapshots"].sel(seed=1)).all()
    np.testing.assert_array_equal(ds["snapshots"].sel(seed=0),
                                  fake_run(runs[0].params).snapshots)
    assert ds["snapshot_k"].values.tolist() == [0, 4]
    assert ds.attrs["L"] == 8 and ds.attrs["sweep_axes"] == ["seed"]


def fresh_run(params: Params) -> list:
    """The records of a single Simulation in this process (bit-identical on any
    thread count, so comparable with a sweep worker's one-thread run)."""
    import tiheap.backend
    from tiheap.simulation import Simulation

    tiheap.backend.current() or tiheap.backend.init("cpu", 1)
    with Simulation(params) as sim:
        return sim.run()


# --- Dask sweeps ----------------------------------------------------------------


@pytest.fixture(scope="module")
def client():
    """One LocalCluster (2 spawned single-threaded workers) for the module."""
    import dask
    from distributed import Client

    from tiheap.sweep.runner import DASK_CONFIG, local_cluster

    with dask.config.set(DASK_CONFIG):
        with local_cluster(2) as cluster, Client(cluster) as c:
            yield c


#: The 2 x 2 x 1 sweep of the end-to-end test.
AXES_2x2x1 = "gamma = [6.0, 9.0]\nnbar = [1.0, 2.0]\nseeds = 1"


def small_spec(tmp_path: Path, name: str = "sweep", shakes: int = 3,
               axes: str = AXES_2x2x1) -> Path:
    return write(tmp_path / f"{name}.toml",
                 f"[base]\nL = 16\nshakes = {shakes}\n[axes]\n{axes}\n")


def test_sweep_end_to_end(tmp_path: Path, client) -> None:
    spec = small_spec(tmp_path)
    res = run_sweep(spec, scheduler=client, progress=False)
    assert res.ok and len(res.done) == 4 and not res.skipped and res.total == 4
    assert res.store == (tmp_path / "sweep.zarr").absolute()  # the default store
    assert all(s["status"] == "written" for s in res.summaries.values())
    ds = open_sweep(res.store)
    assert dict(ds.sizes) == {"gamma": 2, "nbar": 2, "seed": 1, "k": 4, "snap": 4,
                              "x": 16, "y": 16}
    assert ds["gamma"].values.tolist() == [6.0, 9.0]
    assert np.isfinite(ds["V"]).all() and (ds["V"] > 0).all()
    assert ds["complete"].all()
    assert (ds["mass_drift"] == 0).all() and (ds["wall_s"].isel(k=slice(1, None)) > 0).all()
    np.testing.assert_allclose(ds["mass"].isel(k=-1), ds["mass"].isel(k=0), rtol=0)
    np.testing.assert_allclose(ds["mass"].isel(k=0).sel(seed=0),
                               [[256, 512], [256, 512]], rtol=1e-2)
    np.testing.assert_array_equal(ds["snapshot_k"], [0, 1, 2, 3])
    snaps = ds["snapshots"].values
    assert np.isfinite(snaps).all()
    np.testing.assert_allclose(snaps.sum(axis=(-2, -1)), ds["mass"].values, rtol=1e-5)
    assert ds.attrs["L"] == 16 and ds.attrs["shakes"] == 3
    attrs = st.read_run(res.store, ds["run_id"].values.flat[0])["attrs"]
    assert attrs["arch"] == "cpu" and attrs["threads"] == 1 and attrs["wall_s"] > 0
    # Resume: nothing left to do, nothing rewritten.
    again = run_sweep(spec, scheduler=client, progress=False)
    assert again.ok and not again.done and sorted(again.skipped) == sorted(res.done)


def test_failing_run_is_retried_and_reported(tmp_path: Path, client, caplog) -> None:
    # max_flight_time = 0.01 trips the flight guard inside the task.
    spec = small_spec(tmp_path, "fail", axes="max_flight_time = [0.01, 10000.0]")
    with caplog.at_level("WARNING", logger="tiheap.sweep"):
        res = run_sweep(spec, scheduler=client, progress=False, retries=1)
    retried = [r.getMessage() for r in caplog.records if "retrying" in r.getMessage()]
    assert len(retried) == 1 and "max_flight_time=0.01" in retried[0]
    assert not res.ok and len(res.done) == 1 and len(res.failed) == 1
    (f,) = res.failed
    assert f.coords == {"max_flight_time": 0.01}
    assert f.attempts == 2
    assert f.error.startswith("SimulationGuardError") and "max_flight_time" in f.error
    assert "\n" not in f.error
    assert "FAILED " + f.run_id in res.report()
    ds = open_sweep(res.store)
    assert ds["complete"].values.tolist() == [False, True]
    assert np.isnan(ds["V"].sel(max_flight_time=0.01)).all()
    assert np.isfinite(ds["V"].sel(max_flight_time=1e4)).all()
    again = run_sweep(spec, scheduler=client, progress=False, retries=0)
    assert again.skipped == res.done and [x.attempts for x in again.failed] == [1]
    # A worker that ran the failed run hands clean lattice fields to the next one.
    stored = st.read_run(res.store, res.done[0])["series"]["V"]
    np.testing.assert_array_equal(stored, [r.V for r in fresh_run(Params(L=16, shakes=3))])


def test_sweep_bad_arguments(tmp_path: Path) -> None:
    spec = small_spec(tmp_path)
    with pytest.raises(UserError, match="retries"):
        run_sweep(spec, retries=-1)
    with pytest.raises(UserError, match="neither an address"):
        run_sweep(spec, scheduler="no-such-file.json")
    (tmp_path / "notzarr").mkdir()
    (tmp_path / "notzarr" / "x.txt").write_text("x")
    with pytest.raises(UserError, match="not a zarr store"):
        run_sweep(spec, store=tmp_path / "notzarr")


def test_sweep_command_parser_and_exit_codes(tmp_path: Path, capsys) -> None:
    import argparse

    from tiheap.sweep.command import add_sweep_parser

    ap = argparse.ArgumentParser(prog="tiheap")
    add_sweep_parser(ap.add_subparsers(dest="command"))
    args = ap.parse_args(["sweep", "s.toml", "--workers", "3", "--store", "x.zarr"])
    assert (args.spec, args.workers, args.scheduler, args.store) == \
        (Path("s.toml"), 3, None, Path("x.zarr"))
    with pytest.raises(SystemExit):
        ap.parse_args(["sweep", "s.toml", "--workers", "2", "--scheduler", "tcp://h:1"])
    capsys.readouterr()
    bad = write(tmp_path / "bad.toml", "[axes]\ngamma = [-1.0]\n")
    assert args.func(ap.parse_args(["sweep", str(bad)])) == 2
    err = capsys.readouterr().err
    assert err.startswith("tiheap: error: ") and err.count("\n") == 1 and "gamma" in err


# --- (d) interruption -----------------------------------------------------------


def _sweep_cmd(spec: Path) -> list[str]:
    return [sys.executable, "-m", "tiheap.sweep.command", str(spec), "--workers", "2",
            "--no-progress"]


def _wait_gone(procs: list, timeout: float) -> list:
    """Processes of `procs` still running (zombies count as gone) after `timeout` s."""
    import psutil

    def running(p) -> bool:
        try:
            return p.status() != psutil.STATUS_ZOMBIE
        except psutil.NoSuchProcess:
            return False

    deadline = time.monotonic() + timeout
    while (alive := [p for p in procs if running(p)]) and time.monotonic() < deadline:
        time.sleep(0.1)
    return alive


def test_killed_driver_resumes_exactly_once(tmp_path: Path) -> None:
    import psutil

    spec_path = small_spec(tmp_path, "kill", shakes=30,
                           axes="gamma = [6.0, 7.0, 8.0]\nseeds = 2")
    runs = load_spec(spec_path).runs()
    ids = [r.run_id for r in runs]
    store = tmp_path / "kill.zarr"
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    lock = lock_path(store)
    driver = subprocess.Popen(_sweep_cmd(spec_path), cwd=tmp_path, env=env,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 150
        while not lock.exists():
            assert driver.poll() is None, driver.communicate()
            assert time.monotonic() < deadline, "the driver took no lock"
            time.sleep(0.05)
        # A second driver of the same sweep refuses, in one line: nothing twice.
        second = subprocess.run(_sweep_cmd(spec_path), cwd=tmp_path, env=env,
                                capture_output=True, text=True, timeout=120)
        assert second.returncode == 2, second
        assert second.stderr.startswith(f"tiheap: error: store {store} is in use by another "
                                        f"tiheap sweep (pid {driver.pid} on "
                                        f"{socket.gethostname()} since ")
        assert second.stderr.count("\n") == 1 and not second.stdout
        while not (store.exists() and st.complete_runs(store, ids)):
            assert driver.poll() is None, driver.communicate()
            assert time.monotonic() < deadline, "no run completed in time"
            time.sleep(0.05)
        workers = psutil.Process(driver.pid).children(recursive=True)
        cmdlines = [" ".join(w.cmdline()) for w in workers]
    finally:
        driver.send_signal(signal.SIGKILL)
        driver.communicate()
    # Worker processes were spawned (not forked) and die with their driver.
    assert any("spawn_main" in c for c in cmdlines), cmdlines
    alive = _wait_gone(workers, timeout=20)
    for p in alive:
        p.kill()
    assert not alive, "worker processes outlived their killed driver"

    before = st.complete_runs(store, ids)
    assert 1 <= len(before) < len(ids), before
    # The store never shows a half-written group; debris is only in staging.
    assert {p.name for p in store.iterdir() if p.is_dir()} == before
    kept = sorted(before)[0]
    kept_attrs = st.read_run(store, kept)["attrs"]
    stale = json.loads(lock.read_text())
    assert stale["pid"] == driver.pid

    rerun = subprocess.run(_sweep_cmd(spec_path), cwd=tmp_path, env=env,
                           capture_output=True, text=True, timeout=240)
    assert rerun.returncode == 0, rerun.stderr
    assert (f"{len(ids) - len(before)} done, {len(before)} already complete, 0 failed"
            in rerun.stdout), rerun.stdout
    # The killed driver's lock is stale (its pid is gone): taken over, said in
    # one line; workers print nothing.
    assert rerun.stderr.splitlines() == [
        f"tiheap sweep: took over the stale lock of pid {driver.pid} on "
        f"{socket.gethostname()} since {stale['since']} (pid {driver.pid} is not running)"]
    assert not lock.exists()
    assert sorted(p.name for p in store.iterdir() if p.is_dir()) == sorted(ids)
    assert st.complete_runs(store, ids) == set(ids)
    assert not st.staging_dir(store).exists()
    assert st.read_run(store, kept)["attrs"] == kept_attrs  # skipped, not rewritten
    ds = open_sweep(store)
    assert ds["complete"].all() and np.isfinite(ds["V"]).all()

    # The kept run equals a fresh single run of the same parameters.
    records = fresh_run(next(r.params for r in runs if r.run_id == kept))
    stored = st.read_run(store, kept)["series"]
    np.testing.assert_array_equal(stored["V"], [r.V for r in records])
    np.testing.assert_array_equal(stored["hops"], [r.hops for r in records])


# --- (f) reading without Taichi -------------------------------------------------


def test_open_without_taichi(tmp_path: Path) -> None:
    import tiheap.backend
    from tiheap.job import RunOptions, run_job

    store, _ = fake_store(tmp_path)
    arch = tiheap.backend.current() or tiheap.backend.init("cpu", 1)
    run_dir = tmp_path / "one"
    res = run_job(Params(L=16, shakes=3, gamma=8.0),
                  RunOptions(threads=arch.threads, out=run_dir, movie="none", quiet=True))
    code = textwrap.dedent(f"""
        import json, sys
        import tiheap.sweep
        from tiheap.sweep import open_sweep
        from tiheap.sweep.store import read_run, complete_runs
        a = open_sweep({str(store)!r})
        b = open_sweep({str(run_dir)!r})
        rid = sorted(complete_runs({str(store)!r}))[0]
        read_run({str(store)!r}, rid)["snapshots"][:]
        print(json.dumps({{"taichi": "taichi" in sys.modules,
                          "sim": "tiheap.simulation" in sys.modules,
                          "a": dict(a.sizes), "b": dict(b.sizes),
                          "V": b["V"].values.tolist(), "gamma": b.attrs["gamma"],
                          "vars": sorted(b.data_vars)}}))
    """)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120, env={**os.environ, "PYTHONPATH": str(REPO)})
    assert out.returncode == 0, out.stderr
    got = json.loads(out.stdout)
    assert got["taichi"] is False and got["sim"] is False
    assert got["a"] == {"seed": 3, "k": 5, "snap": 2, "x": 8, "y": 8}
    assert got["b"] == {"k": 4}
    assert got["V"] == [r.V for r in res.records] and got["gamma"] == 8.0
    assert {"V", "l", "mass", "hops", "sweeps", "wall_s"} <= set(got["vars"])
    assert all(math.isfinite(v) for v in got["V"])


def test_batched_runs_equal_runs_alone_and_a_failing_replica_is_isolated(
        tmp_path: Path, client) -> None:
    """With [run] batch = 3 the three runs share one task (one Batch). Each
    stored series equals the run done alone; the replica whose flight never
    ends fails on its own, the others land."""
    spec = write(tmp_path / "b.toml", "[base]\nL = 16\nshakes = 3\ndelta = 0.05\n"
                 "max_flight_time = 2.0\n[axes]\ngamma = [2.3, 60.0, 3.0]\n[run]\nbatch = 3\n")
    res = run_sweep(spec, scheduler=client, progress=False, retries=0)
    assert len(res.done) == 2 and len(res.failed) == 1
    (f,) = res.failed
    assert f.coords == {"gamma": 60.0} and "flight still going" in f.error
    base = Params(L=16, shakes=3, delta=0.05, max_flight_time=2.0)
    for run_id in res.done:
        got = st.read_run(res.store, run_id)
        gamma = got["attrs"]["params"]["gamma"]
        want = fresh_run(base.replace(gamma=gamma))
        np.testing.assert_array_equal(got["series"]["V"], [r.V for r in want])
        np.testing.assert_array_equal(got["series"]["flight_steps"],
                                      [r.flight_steps for r in want])


def test_batched_sweep_records_the_batch(tmp_path: Path, client) -> None:
    spec = small_spec(tmp_path, "auto", axes="gamma = [6.0, 9.0]\nseeds = 2")
    res = run_sweep(spec, scheduler=client, progress=False)
    assert res.ok and len(res.done) == 4
    # "auto" on 2 worker slots: two batches of two.
    assert sorted(s["batch"] for s in res.summaries.values()) == [2, 2, 2, 2]
    for run_id in res.done:
        got = st.read_run(res.store, run_id)
        p = got["attrs"]["params"]
        assert got["attrs"]["batch"] == 2
        want = fresh_run(Params(L=16, shakes=3, gamma=p["gamma"], seed=p["seed"]))
        np.testing.assert_array_equal(got["series"]["V"], [r.V for r in want])
        np.testing.assert_array_equal(got["snapshots"][-1].sum(), np.float32(want[-1].mass))


def test_tasks_report_what_the_cost_model_learns_and_the_cost_log_keeps_it(
        tmp_path: Path, client) -> None:
    """#27: every finished task reports its runs' flight steps and sweeps per
    shake and its wall time per shake (the store's own series say the same),
    the plan cuts "auto" work into pieces of one size, and the cost log holds
    one line per finished task, ETAs, and an end line."""
    import json

    spec = small_spec(tmp_path, "measured", shakes=4, axes="gamma = [6.0, 9.0]\nseeds = 4")
    log = tmp_path / "cost.jsonl"
    res = run_sweep(spec, scheduler=client, progress="lines", report_every=3600,
                    cost_log=log)
    assert res.ok and len(res.done) == 8
    sizes = {s["batch"] for s in res.summaries.values()}
    assert len(sizes) == 1, sizes  # equal pieces: each worker compiles one shape
    for run_id, summary in res.summaries.items():
        got = st.read_run(res.store, run_id, snapshots=False)["series"]
        assert summary["cost"]["steps"] == list(got["flight_steps"][1:])
        assert summary["cost"]["sweeps"] == list(got["sweeps"][1:])
        assert len(summary["cost"]["shake_wall"]) == 4
        assert all(w > 0 for w in summary["cost"]["shake_wall"])
    lines = [json.loads(x) for x in log.read_text().splitlines()]
    tasks = [x for x in lines if x["event"] == "task"]
    assert sum(len(t["runs"]) for t in tasks) == 8
    assert {len(r["steps"]) for t in tasks for r in t["runs"]} == {4}
    assert lines[-1]["event"] == "end" and all(x["t"] >= 0 for x in lines)


def test_auto_batching_says_once_when_the_worker_count_cannot_be_read() -> None:
    """cluster.slots: "auto" fills the cluster's workers; when the scheduler does
    not say how many (or has none yet), one slot is assumed and said, once."""
    from tiheap.sweep import cluster

    class Client:
        def __init__(self, workers) -> None:
            self.workers = workers

        def scheduler_info(self) -> dict:
            if self.workers is None:
                raise OSError("the scheduler went away")
            return {"workers": self.workers}

    notes: list[str] = []
    assert cluster.slots(Client(None), "auto", notes.append) == 1
    assert len(notes) == 1 and "cannot read the scheduler's worker count" in notes[0]
    assert "assumes one worker slot" in notes[0] and "\n" not in notes[0]
    assert cluster.slots(Client({}), "auto", notes.append) == 1
    assert len(notes) == 2 and "no worker yet" in notes[1]
    assert cluster.slots(Client({"a": {}, "b": {}, "c": {}}), "auto", notes.append) == 3
    assert cluster.slots(Client(None), 4, notes.append) == 1  # an explicit size needs no count
    assert len(notes) == 2
