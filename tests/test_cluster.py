"""A real Dask cluster: `dask scheduler` and two `dask worker` processes on
127.0.0.1, started from the venv's `dask` command as a cluster would be, and
`python -m tiheap sweep --scheduler ...` run against it in a subprocess
without a terminal (so its progress is the lines of a log).

The cluster is shared by the module (workers compile their kernels once) and
always torn down, also when a test fails. The worker-kill test comes last:
it leaves one worker.
"""

from __future__ import annotations

import os
import re
import signal
import socket
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from tiheap.sweep import load_spec, open_sweep
from tiheap.sweep import store as st
from tiheap.sweep.runner import WORKER_ENV

REPO = Path(__file__).resolve().parents[1]
DASK = Path(sys.executable).with_name("dask")
ENV = {**os.environ, **WORKER_ENV, "PYTHONPATH": str(REPO)}

pytestmark = pytest.mark.skipif(not DASK.exists(), reason="no dask command beside python")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _stop(procs: list[subprocess.Popen]) -> None:
    """SIGTERM, then SIGKILL what is still running after 10 s."""
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
    deadline = time.monotonic() + 10
    for p in procs:
        try:
            p.wait(timeout=max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(timeout=10)


class Cluster:
    def __init__(self, root: Path) -> None:
        self.root = root
        self.file = root / "scheduler.json"
        self.address = f"tcp://127.0.0.1:{_free_port()}"
        self.scheduler: subprocess.Popen | None = None
        self.workers: list[subprocess.Popen] = []
        self.client = None

    def _spawn(self, args: list[str], log: str) -> subprocess.Popen:
        with open(self.root / log, "wb") as out:  # the child keeps its own descriptor
            return subprocess.Popen([str(DASK), *args], env=ENV, cwd=self.root, stdout=out,
                                    stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)

    def start(self) -> None:
        from distributed import Client

        port = self.address.rsplit(":", 1)[1]
        self.scheduler = self._spawn(["scheduler", "--host", "127.0.0.1", "--port", port,
                                      "--no-dashboard", "--scheduler-file", str(self.file)],
                                     "scheduler.log")
        for i in range(2):
            # No nanny: a killed worker stays dead, as when a node is lost.
            self.workers.append(self._spawn(
                ["worker", self.address, "--nthreads", "1", "--no-nanny", "--no-dashboard",
                 "--name", f"w{i}", "--memory-limit", "0", "--death-timeout", "60",
                 "--local-directory", str(self.root / f"w{i}")], f"worker{i}.log"))
        self.client = Client(self.address, timeout="60s")
        self.client.wait_for_workers(2, timeout=60)

    def stop(self) -> None:
        if self.client is not None:
            self.client.close(timeout=10)
        _stop(self.workers)
        _stop([self.scheduler] if self.scheduler else [])

    def logs(self) -> str:
        return "\n".join(f"--- {p.name}\n{p.read_text(errors='replace')[-2000:]}"
                         for p in sorted(self.root.glob("*.log")))


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    c = Cluster(tmp_path_factory.mktemp("cluster"))
    try:
        c.start()
        yield c
    finally:
        c.stop()


def _spec(path: Path, axes: str, shakes: int, extra: str = "") -> Path:
    path.write_text(textwrap.dedent(f"""\
        [base]
        L = 16
        shakes = {shakes}
        [axes]
        {axes}
        {extra}"""))
    return path


def _sweep(spec: Path, scheduler: str, **popen) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "tiheap", "sweep", str(spec), "--scheduler",
                             scheduler], cwd=spec.parent, env=ENV, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, **popen)


def _finish(proc: subprocess.Popen, cluster: Cluster, timeout: float = 120) -> tuple[str, str]:
    try:
        out, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, err = proc.communicate()
        pytest.fail(f"sweep did not finish in {timeout} s:\n{out}\n{err}\n{cluster.logs()}")
    assert proc.returncode == 0, f"{out}\n{err}\n{cluster.logs()}"
    return out, err


def _check_store(spec: Path) -> list[str]:
    """Every run of the spec complete, once, nothing else in the store."""
    ids = [r.run_id for r in load_spec(spec).runs()]
    store = spec.with_suffix(".zarr")
    assert st.complete_runs(store, ids) == set(ids)
    assert sorted(p.name for p in store.iterdir() if p.is_dir()) == sorted(ids)
    assert not st.staging_dir(store).exists()
    assert not store.with_name(store.name + ".damaged").exists()
    ds = open_sweep(store)
    assert ds["complete"].all() and np.isfinite(ds["V"]).all()
    return ids


def _done_lines(err: str) -> list[str]:
    """Run ids of the per-run lines of the sweep's log output."""
    return re.findall(r"^tiheap sweep: done \d+/\d+: (\S+) \(", err, flags=re.M)


def test_sweep_on_a_cluster_by_address_logs_lines(tmp_path: Path, cluster: Cluster) -> None:
    spec = _spec(tmp_path / "tcp.toml", "gamma = [6.0, 9.0]\nseeds = 2", shakes=6)
    out, err = _finish(_sweep(spec, cluster.address), cluster)
    assert "4 done, 0 already complete, 0 failed" in out, out
    ids = _check_store(spec)
    # Not a terminal: one line per completed run and a last status line.
    assert sorted(_done_lines(err)) == sorted(ids), err
    assert re.search(r"^tiheap sweep: 4/4 runs, [\d.e+]+ run-shakes/s", err, re.M), err
    assert "\r" not in err  # no bar drawn into a log


@pytest.mark.slow  # the same sweep as by address, through a scheduler file (~20 s)
def test_sweep_on_a_cluster_by_scheduler_file(tmp_path: Path, cluster: Cluster) -> None:
    spec = _spec(tmp_path / "file.toml", "gamma = [7.0, 8.0]\nseeds = 1", shakes=6)
    out, err = _finish(_sweep(spec, str(cluster.file)), cluster)
    assert "2 done, 0 already complete, 0 failed" in out, out
    _check_store(spec)


def test_killed_worker_every_run_once(tmp_path: Path, cluster: Cluster) -> None:
    # One run per task (~0.5 s each here), so that the worker killed has one.
    spec = _spec(tmp_path / "kill.toml", "gamma = [6.0, 7.0, 8.0]\nseeds = 2",
                 shakes=150, extra="[run]\nbatch = 1\n")
    ids = [r.run_id for r in load_spec(spec).runs()]
    store = spec.with_suffix(".zarr")
    by_pid = {w.pid: w for w in cluster.workers}
    driver = _sweep(spec, cluster.address)
    try:
        deadline = time.monotonic() + 90
        victim = None
        while victim is None:
            assert driver.poll() is None, driver.communicate()
            assert time.monotonic() < deadline, "no run completed in time"
            if store.exists() and st.complete_runs(store, ids):
                busy = [a for a, keys in cluster.client.processing().items() if keys]
                pids = cluster.client.run(os.getpid, workers=busy) if busy else {}
                victim = next((by_pid[p] for p in pids.values() if p in by_pid), None)
            time.sleep(0.05)
        before = st.complete_runs(store, ids)
        victim.kill()
        victim.wait(timeout=10)
        out, err = _finish(driver, cluster)
    finally:
        if driver.poll() is None:
            driver.kill()
            driver.communicate()
    assert len(before) < len(ids), "the sweep ended before the kill"
    assert "6 done, 0 already complete, 0 failed" in out, f"{out}\n{err}"
    _check_store(spec)
    lines = _done_lines(err)
    assert sorted(lines) == sorted(ids), err  # each run reported done exactly once
    assert len(cluster.client.scheduler_info()["workers"]) == 1
