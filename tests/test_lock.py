"""The sweep store's lock (issue 19, item 4): races, dead holders, takeovers.

Drivers are threads of this process (each with its own `StoreLock`, as two
processes would have) or real processes; delays injected into the lock's
file operations widen every window between a check and an action, so a
protocol with a window loses these races often, not once in a million.
"""

from __future__ import annotations

import errno
import json
import os
import random
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from tiheap.sweep import lock as lk
from tiheap.sweep import store as st
from tiheap.sweep.lock import StoreLock, StoreLocked, lock_path

MODES = ["flock", "link"]


def use_mode(monkeypatch, mode: str) -> None:
    """"link": a filesystem without advisory locks (flock fails with ENOLCK)."""
    if mode == "link":
        class NoLocks:
            LOCK_EX, LOCK_NB, LOCK_UN, LOCK_SH = 2, 4, 8, 1

            @staticmethod
            def flock(fd, op):
                raise OSError(errno.ENOLCK, "No locks available")

        monkeypatch.setattr(lk, "fcntl", NoLocks, raising=False)


class SlowOS:
    """`os` for the lock module, sleeping a random moment before each call that
    changes or reads the lock's directory."""

    SLOW = {"rename", "replace", "link", "unlink", "open", "stat", "fstat", "read",
            "write", "utime", "close"}

    def __init__(self, rng: random.Random, most_s: float) -> None:
        self._rng, self._most = rng, most_s
        self._mutex = threading.Lock()

    def __getattr__(self, name: str):
        fn = getattr(os, name)
        if name not in self.SLOW:
            return fn

        def slow(*args, **kwargs):
            with self._mutex:
                pause = self._rng.random() * self._most
            time.sleep(pause)
            return fn(*args, **kwargs)
        return slow


class SkewedClock:
    """`time` for the lock module, with this host's clock `skew_s` off the file
    server's (which sets the files' times)."""

    def __init__(self, skew_s: float) -> None:
        self._skew = skew_s

    def time(self) -> float:
        return time.time() + self._skew

    def __getattr__(self, name: str):
        return getattr(time, name)


def dead_pid() -> int:
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


def write_stale(store: Path, pid: int) -> dict:
    info = {"host": socket.gethostname(), "pid": pid, "started": 1.0, "token": "stale",
            "what": "sweep", "since": "long ago"}
    lock_path(store).write_text(json.dumps(info) + "\n")
    return info


def race(store: Path, n: int) -> tuple[list[StoreLock], list[BaseException]]:
    """`n` drivers acquire the lock of `store` at once; (winners, refusals)."""
    barrier = threading.Barrier(n)
    winners: list[StoreLock] = []
    refused: list[BaseException] = []

    def driver() -> None:
        lock = StoreLock(store, "sweep")
        barrier.wait()
        try:
            lock.acquire()
        except StoreLocked as e:
            refused.append(e)
        else:
            winners.append(lock)

    threads = [threading.Thread(target=driver) for _ in range(n)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=60)
    assert not any(t.is_alive() for t in threads), "a driver hangs"
    return winners, refused


@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("n", [2, 3])
def test_drivers_racing_for_one_stale_lock_have_exactly_one_winner(
        tmp_path: Path, monkeypatch, mode: str, n: int) -> None:
    use_mode(monkeypatch, mode)
    monkeypatch.setattr(lk, "os", SlowOS(random.Random(19 + n), 0.004))
    store = tmp_path / "s.zarr"
    pid = dead_pid()
    for round_ in range(30 if n == 3 else 10):
        write_stale(store, pid)
        winners, refused = race(store, n)
        assert len(winners) == 1, f"round {round_}: {len(winners)} winners"
        assert len(refused) == n - 1
        (win,) = winners
        # The winner's lock is the one in place, and it still knows it holds it.
        assert json.loads(lock_path(store).read_text())["token"] == win.token
        win.check()
        for e in refused:
            assert len(str(e).splitlines()) == 1
        win.release()
        assert not lock_path(store).exists()
    leftovers = sorted(p.name for p in tmp_path.iterdir())
    assert leftovers == [], leftovers  # no temporary, probe or break files


@pytest.mark.parametrize("mode", MODES)
def test_release_never_removes_a_lock_it_does_not_hold(tmp_path: Path, monkeypatch,
                                                       mode: str) -> None:
    use_mode(monkeypatch, mode)
    store = tmp_path / "s.zarr"
    first = StoreLock(store)
    first.acquire()
    lock_path(store).unlink()  # a user deletes the lock of a driver believed dead
    second = StoreLock(store)
    second.acquire()
    first.release()
    assert json.loads(lock_path(store).read_text())["token"] == second.token
    second.release()
    assert not lock_path(store).exists()


HOLDER = """
import sys, time
from tiheap.sweep.lock import StoreLock
lock = StoreLock(sys.argv[1], "sweep")
lock.acquire()
print("held", flush=True)
time.sleep(120)
"""


def test_a_killed_holder_releases_at_once(tmp_path: Path, monkeypatch) -> None:
    """Under the kernel's advisory lock, a dead driver's lock is free the moment it
    dies, whatever its pid looks like afterwards (reused, or a pid of another PID
    namespace on a host of the same name, e.g. containers sharing a volume)."""
    store = tmp_path / "s.zarr"
    env = {**os.environ, "TI_SKIP_VERSION_CHECK": "ON"}
    proc = subprocess.Popen([sys.executable, "-c", HOLDER, str(store)], env=env,
                            stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "held"
        info = json.loads(lock_path(store).read_text())
        assert info["pid"] == proc.pid
        with pytest.raises(StoreLocked, match=f"pid {proc.pid}"):
            StoreLock(store).acquire()
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    # The pid looks alive and the same process: only the advisory lock can tell.
    monkeypatch.setattr(lk, "_started", lambda pid: info["started"])
    t0 = time.monotonic()
    with StoreLock(store) as lock:
        assert time.monotonic() - t0 < 5
        assert lock.took_over and "advisory lock" in lock.took_over
    assert not lock_path(store).exists()


@pytest.mark.parametrize("mode", MODES)
def test_a_driver_whose_lock_was_taken_over_stops(tmp_path: Path, monkeypatch,
                                                  mode: str) -> None:
    use_mode(monkeypatch, mode)
    monkeypatch.setattr(lk, "REFRESH_S", 0.05)
    store = tmp_path / "s.zarr"
    old = StoreLock(store, "sweep")
    old.acquire()
    old.check()  # still ours
    lock_path(store).unlink()  # deleted by hand ("delete the lock if that driver is dead")
    new = StoreLock(store, "sweep")
    new.acquire()
    with pytest.raises(lk.LockLost) as e:
        old.check()
    msg = str(e.value)
    assert len(msg.splitlines()) == 1 and "taken over" in msg and f"pid {os.getpid()}" in msg
    assert isinstance(e.value, StoreLocked)  # a UserError: one line, exit code 2
    # The refresh thread notices too, and never touches the new holder's file.
    deadline = time.monotonic() + 10
    while old.lost is None:
        assert time.monotonic() < deadline, "the refresh thread did not notice"
        time.sleep(0.02)
    old.release()
    assert json.loads(lock_path(store).read_text())["token"] == new.token
    new.check()
    # A lock file deleted and not taken again stops its driver too.
    lock_path(store).unlink()
    with pytest.raises(lk.LockLost, match="was deleted"):
        new.check()
    new.release()
    assert not lock_path(store).exists()


def test_the_sweep_driver_stops_before_its_next_write(tmp_path: Path, monkeypatch) -> None:
    """run_sweep with its lock taken over between its start and its first change
    of the store: it raises LockLost and leaves the damaged group where it is."""
    import numpy as np

    from tiheap.sweep import runner
    from tiheap.sweep.spec import parse_spec

    spec = parse_spec({"base": {"L": 8, "shakes": 6}, "axes": {"seeds": 2},
                       "snapshots": {"at": [0, 6]}})
    store = tmp_path / "s.zarr"
    st.init_store(store, spec.to_dict(), spec.axes, spec.base_params,
                  {r.run_id: r.coords for r in spec.runs()})
    ids = [r.run_id for r in spec.runs()]
    for r in spec.runs():
        series = {"k": np.arange(7), "V": np.linspace(1.0, 2.0, 7)}
        st.write_run(store, r.run_id, st.RunData(
            series=series, snapshots=np.zeros((2, 8, 8), np.float32),
            snapshot_k=np.array([0, 6]), attrs={"params": r.params.to_dict(),
                                                "coords": r.coords}))
    (store / ids[0] / "V" / "c" / "0").write_bytes(b"damaged")
    thief: list[StoreLock] = []
    real_check_runs = st.check_runs

    def check_runs_then_steal(*args, **kwargs):
        out = real_check_runs(*args, **kwargs)
        lock_path(store).unlink()
        thief.append(StoreLock(store, "sweep"))
        thief[0].acquire()
        return out

    monkeypatch.setattr(runner._store, "check_runs", check_runs_then_steal)
    monkeypatch.setattr(runner, "_execute", lambda *a, **k: pytest.fail("the driver went on"))
    with pytest.raises(lk.LockLost, match="taken over"):
        runner.run_sweep(spec, store=store, progress=False)
    assert (store / ids[0]).is_dir() and not st.damaged_dir(store).exists()
    assert json.loads(lock_path(store).read_text())["token"] == thief[0].token
    thief[0].release()


def test_cross_host_staleness_uses_the_file_servers_clock(tmp_path: Path,
                                                          monkeypatch) -> None:
    """A lock of another host refreshed a moment ago is live even when this
    host's clock runs an hour ahead of the file server's; one the server saw
    refreshed an hour ago is stale even when this host's clock lags by an hour."""
    store = tmp_path / "s.zarr"
    info = {"host": "elsewhere", "pid": 1, "token": "remote", "since": "now"}
    lock_path(store).write_text(json.dumps(info))
    monkeypatch.setattr(lk, "time", SkewedClock(+3600))
    with pytest.raises(StoreLocked, match="in use by another"):
        StoreLock(store).acquire()
    t = time.time() - 3600
    os.utime(lock_path(store), (t, t))
    monkeypatch.setattr(lk, "time", SkewedClock(-3600))
    with StoreLock(store) as lock:
        assert "not refreshed for 60 minutes" in lock.took_over
    assert sorted(p.name for p in tmp_path.iterdir()) == []
