"""What a sweep's driver shows (tiheap.progress.SweepProgress), how tasks
report their progress (progress.TaskReporter), how it reads --scheduler
(cluster.client_kwargs). How "auto" batches are cut and the ETA is made
is tests/test_sweep_plan.py's; the cost model is tests/test_cost_model.py's.
Mostly no Dask cluster, no Taichi: a fake clock, a
fake worker and a text stream; one test runs a small sweep on an embedded
LocalCluster to see the reports arrive while tasks run. The lines of a real
sweep without a terminal are checked in tests/test_cluster.py."""

from __future__ import annotations

import io
from pathlib import Path

import pytest

from tiheap import progress as pg
from tiheap.errors import UserError
from tiheap.sweep.cluster import client_kwargs


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def test_lines_one_per_run_and_a_periodic_status() -> None:
    clock, out = Clock(), io.StringIO()
    p = pg.SweepProgress("lines", runs_total=5, runs_skipped=1, shakes_skipped=10, every=30,
                         clock=clock, stream=out)
    p.add_task("a", runs=2, shakes=10, L=16)
    p.add_task("b", runs=2, shakes=10, L=16)
    p.started("a")
    clock.t += 10
    p.tick()
    assert out.getvalue() == ""  # not yet `every` seconds
    clock.t += 25
    p.tick()
    line = out.getvalue().splitlines()[-1]
    # Nothing finished: 35 s at the prior speed would be all of a's 20
    # run-shakes, but a running task is credited at most 95% of its work.
    assert line == "tiheap sweep: 1/5 runs, 0.543 run-shakes/s, about 39 s left (1 task running)"
    # With the driver's cost model (`follow`): its ETA, and the workers busy and idle.
    p.follow(lambda: 125.0, slots=2)
    assert p.status() == ("tiheap sweep: 1/5 runs, 0.543 run-shakes/s, about 2 min 05 s left "
                          "(workers: 1 busy, 1 idle)")
    p.follow(None, slots=0)
    p.task_done("a")
    p.run_done("r1", 10, 3.0)
    p.run_done("r2", 10, 3.0)
    assert out.getvalue().splitlines()[-2:] == ["tiheap sweep: done 2/5: r1 (10 shakes, 3.0 s)",
                                                "tiheap sweep: done 3/5: r2 (10 shakes, 3.0 s)"]
    p.started("b")
    p.task_done("b")
    p.run_failed("r3")
    p.run_done("r4", 10, 1.0)
    p.close()
    assert out.getvalue().splitlines()[-1] == \
        "tiheap sweep: 4/5 runs (1 failed), 1.14 run-shakes/s"


def test_estimate_learns_the_speed_and_never_goes_back() -> None:
    clock = Clock()
    p = pg.SweepProgress("none", runs_total=3, clock=clock, stream=io.StringIO())
    p.add_task("a", 1, 100, L=10)
    p.add_task("b", 2, 100, L=10)
    assert p.site_shakes_per_s() == 1 / pg.SITE_SHAKE_S  # the prior
    p.started("a")
    p.started("b")
    clock.t += 10
    p.task_done("a")  # 100 run-shakes of 100 sites in 10 s: 1000 site-shakes/s
    assert p.site_shakes_per_s() == pytest.approx(1000)
    assert p.estimate() == pytest.approx(100 + 10 * 1000 / 100)  # b: 100 of its 200
    p.task_done("b")
    p.add_task("c", 1, 100, L=10)  # a retry adds work: nothing done is taken back
    assert p.estimate() == 300 and p.work_total == 400


def test_bar_mode_writes_notes_above_the_bar() -> None:
    out = io.StringIO()
    p = pg.SweepProgress("bar", runs_total=1, stream=out)
    p.add_task("a", 1, 5, L=8)
    p.note("tiheap sweep: hello")
    p.started("a")
    p.task_done("a")
    p.run_done("r", 5, 0.1)
    p.close()
    text = out.getvalue()
    assert "tiheap sweep: hello" in text and "5/5" in text and "run-shake" in text


def test_progress_mode() -> None:
    class Tty(io.StringIO):
        def isatty(self) -> bool:
            return True

    assert pg.progress_mode(True, Tty()) == "bar"
    assert pg.progress_mode(None, io.StringIO()) == "lines"
    assert pg.progress_mode(False) == "none"
    assert pg.progress_mode("lines", Tty()) == "lines"
    with pytest.raises(ValueError, match="progress must be"):
        pg.progress_mode("loud")


def test_started_event_outside_a_worker_just_runs() -> None:
    assert pg.started_event("topic", "key", divmod, 7, 2) == (3, 1)


def test_reported_counts_replace_the_estimate() -> None:
    clock, out = Clock(), io.StringIO()
    p = pg.SweepProgress("lines", runs_total=3, every=30, clock=clock, stream=out)
    p.add_task("a", runs=2, shakes=100, L=10)
    p.add_task("b", runs=1, shakes=100, L=10)
    p.event({"key": "a"})
    p.event({"key": "b"})
    clock.t += 10  # at the prior (2e5 site-shakes/s) both would be at 95%
    assert p.estimate() == pytest.approx(0.95 * 200 + 0.95 * 100)
    p.event({"key": "a", "done": 30})  # a says 30 of its 200: believed over the prior
    assert p.estimate() == pytest.approx(0.95 * 200 + 0.95 * 100)  # the bar never goes back
    p._shown = 0.0
    assert p.estimate() == pytest.approx(30 + 95)  # b has not reported: still estimated
    p.event({"key": "b", "done": 40})
    p.event({"key": "a", "done": 10_000})  # capped at the task's work
    p.event({"key": "a", "done": 20})  # an older count never lowers a newer one
    assert p.estimate() == pytest.approx(200 + 40)
    p.task_done("b")
    p.event({"key": "b", "done": 50})  # late: the task ended, its work is exact
    assert p.estimate() == pytest.approx(200 + 100)
    clock.t += 20
    p.tick()
    assert out.getvalue().splitlines()[-1] == \
        "tiheap sweep: 0/3 runs, 10 run-shakes/s (1 task running)"
    p.event({"key": "c", "done": 5})  # a key never announced is ignored
    assert p.work_total == 300


def test_task_state_rate_between_reports_leaves_the_start_out() -> None:
    """The ETA's view of a running task: elapsed, fraction done, and the rate
    between its first and last report (a long compilation before the first
    report does not slow it)."""
    clock = Clock()
    p = pg.SweepProgress("none", runs_total=2, clock=clock, stream=io.StringIO())
    p.add_task("a", runs=2, shakes=50, L=8)
    assert p.task_state("a") == (None, 0.0, None, 0.0)
    p.started("a")
    clock.t += 60  # compiling
    p.reported("a", 0)
    assert p.task_state("a") == (60, 0.0, None, 0.0)
    p.reported("a", 10)
    clock.t += 8
    p.reported("a", 50)
    elapsed, frac, rate, span = p.task_state("a")
    assert (elapsed, frac, span) == (68, 0.5, 8) and rate == pytest.approx(0.4 / 8)
    p.task_done("a")
    assert p.task_state("a") == (None, 0.0, None, 0.0)


class FakeWorker:
    def __init__(self) -> None:
        self.events: list[tuple[str, dict]] = []

    def log_event(self, topic: str, msg: dict) -> None:
        self.events.append((topic, msg))


class FakeSim:
    k = 0


def _drive(reporter: pg.TaskReporter, last: int) -> None:
    sim = FakeSim()
    reporter.start(sim)
    for k in range(last + 1):
        sim.k = k
        reporter(sim, None)
    reporter.finish(sim)


def test_task_reporter_throttles_and_says_the_end(monkeypatch) -> None:
    import distributed

    worker = FakeWorker()
    monkeypatch.setattr(distributed, "get_worker", lambda: worker)
    _drive(pg.TaskReporter("t", "key", replicas=3, base=10, every_s=3600), last=50)
    assert worker.events == [("t", {"key": "key", "done": 160})]  # only the end: 10 + 50 x 3
    worker.events.clear()
    _drive(pg.TaskReporter("t", "key", every_s=0.0), last=4)  # every shake, each count once
    assert [m["done"] for _, m in worker.events] == [0, 1, 2, 3, 4]


def test_task_reporter_is_a_no_op_outside_a_worker(monkeypatch) -> None:
    import distributed

    def no_worker():
        raise ValueError("No worker found")

    _drive(pg.TaskReporter("t", "key", every_s=0.0), last=3)  # the real get_worker: no error
    monkeypatch.setattr(distributed, "get_worker", no_worker)
    _drive(pg.TaskReporter("t", "key", every_s=0.0), last=3)
    worker = FakeWorker()
    monkeypatch.setattr(distributed, "get_worker", lambda: worker)
    _drive(pg.TaskReporter(None, None, every_s=0.0), last=3)  # no topic: not asked to report
    assert worker.events == []

    tries = []

    def broken(topic: str, msg: dict) -> None:
        tries.append(msg["done"])
        raise OSError("stream closed")

    worker.log_event = broken
    reporter = pg.TaskReporter("t", "key", every_s=0.0)
    _drive(reporter, last=3)  # a failed send fails nothing (_drive would raise) ...
    assert tries == [0]  # ... and the reporter stops at once: no send per shake after it
    worker.log_event = FakeWorker.log_event.__get__(worker)
    _drive(reporter, last=2)  # a new run (start) of the same reporter sends again
    assert [m["done"] for _, m in worker.events] == [0, 1, 2]


@pytest.mark.slow  # a real Dask sweep (~20 s); the reporter unit tests stay
def test_tasks_report_progress_before_they_end(tmp_path: Path, monkeypatch) -> None:
    """A real sweep (one spawned worker): a batch of 2 runs and a run alone,
    each reporting at every shake (REPORT_EVERY_S = 0, read by the driver),
    and counts below a task's work reach the driver before the task ends."""
    import threading
    import time

    import dask
    from distributed import Client

    from tiheap.sweep.runner import DASK_CONFIG, local_cluster, run_sweep

    spec = tmp_path / "prog.toml"
    spec.write_text("[base]\nL = 12\nshakes = 40\n[axes]\ngamma = [6.0, 7.0, 8.0]\n"
                    "seeds = 1\n[run]\nbatch = 2\n")
    seen: list[tuple[str, str, int]] = []
    work: dict[str, int] = {}
    lock = threading.Lock()
    reported, task_done, add_task = (pg.SweepProgress.reported, pg.SweepProgress.task_done,
                                     pg.SweepProgress.add_task)

    def spy_reported(self, key: str, done: int) -> None:
        with lock:
            seen.append(("report", key, done))
        reported(self, key, done)

    def spy_task_done(self, key: str) -> None:
        with lock:
            seen.append(("done", key, 0))
        task_done(self, key)

    def spy_add_task(self, key: str, runs: int, shakes: int, L: int) -> None:
        work[key] = runs * shakes
        add_task(self, key, runs, shakes, L)

    monkeypatch.setattr(pg, "REPORT_EVERY_S", 0.0)
    monkeypatch.setattr(pg.SweepProgress, "reported", spy_reported)
    monkeypatch.setattr(pg.SweepProgress, "task_done", spy_task_done)
    monkeypatch.setattr(pg.SweepProgress, "add_task", spy_add_task)
    with dask.config.set(DASK_CONFIG), local_cluster(1) as cluster, Client(cluster) as client:
        res = run_sweep(spec, scheduler=client, progress="lines", report_every=3600)
        time.sleep(0.2)  # let any last event land before the spies go
    assert len(res.done) == 3 and not res.failed
    assert sorted(work.values()) == [40, 80]  # a run alone and a batch of two
    for key, total in work.items():
        ended = seen.index(("done", key, 0))
        before = [d for kind, k, d in seen[:ended] if kind == "report" and k == key]
        assert any(0 < d < total for d in before), (key, seen)
        assert before == sorted(before)
        assert all(d <= total for kind, k, d in seen if k == key)


def test_client_kwargs_one_rule(tmp_path: Path) -> None:
    f = tmp_path / "sched"  # any existing file is a scheduler file, whatever its name
    f.write_text("{}")
    assert client_kwargs(str(f)) == {"scheduler_file": str(f), "timeout": "30s"}
    assert client_kwargs(f)["scheduler_file"] == str(f)
    assert client_kwargs("tcp://10.0.0.1:8786")["address"] == "tcp://10.0.0.1:8786"
    assert client_kwargs("node7:8786")["address"] == "node7:8786"
    for bad in ("missing.json", "node7", "", str(tmp_path)):
        with pytest.raises(UserError, match="neither an address"):
            client_kwargs(bad)
