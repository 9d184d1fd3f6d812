"""How much of a sweep is done, in run-shakes; the cost of a run is `model`'s.

`SITE_SHAKE_S` is a rough cost of one lattice site advanced by one shake,
used only for the bar's count of tasks that started and have not reported
yet; the ETA and the sizes of the tasks come from the cost model
(`tiheap.progress.model.CostModel`), which knows gamma, nbar, L and K.

`SweepWork` counts a sweep's work in run-shakes (one run advanced by one
shake): the tasks in flight (`TaskWork`), the work of the tasks that ended
(exact), the speed those tasks measured, and from these the estimate of the
work done so far and the rate that the ETA is read from. Finished work and
the last report of a running task are exact; only a task that started and
has not reported yet is estimated: its time so far at the speed that
finished tasks measured (before any finished, `SITE_SHAKE_S`), never more
than 95% of its work. Its methods are thread-safe: Dask calls `started` and
`reported` from its event loop. It draws nothing; `tiheap.progress.bar`
shows it.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

__all__ = ["SITE_SHAKE_S", "SweepWork", "TaskWork"]

#: Seconds per lattice site and shake of one replica on one CPU thread, for
#: the bar's count of a task that has not reported yet. Measured 3.3-5.6 us
#: at L = 64 and 128, gamma 6-14, on the 2-core development machine while
#: another job ran; the slow end is taken.
SITE_SHAKE_S = 5e-6


@dataclass
class TaskWork:
    runs: int
    shakes: int  # per run
    sites: int  # L * L
    started: float | None = None
    reported: int | None = None  # run-shakes done, as the task last said
    # (time, run-shakes) of its first report with shakes done, and of its last
    first_report: tuple[float, int] | None = None
    last_report: tuple[float, int] | None = None

    @property
    def work(self) -> int:
        return self.runs * self.shakes


class SweepWork:
    """A sweep's run-shakes: total, done, in flight; see the module docstring.

    `shakes_skipped` are the run-shakes of the runs complete before the sweep
    started. Tasks are announced with `add_task` (retries too: they add
    work), marked running by `started`, brought up to date by `reported`, and
    ended by `task_done`.
    """

    def __init__(self, shakes_skipped: int = 0,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.clock = clock
        self._lock = threading.Lock()
        self._tasks: dict[str, TaskWork] = {}
        self.work_total = shakes_skipped  # run-shakes: skipped + every task's
        self.work_before = shakes_skipped
        self.work_done = 0  # run-shakes of the tasks that ended (exact)
        self._measured_work = 0.0  # site-shakes and seconds of timed finished tasks
        self._measured_s = 0.0
        self._shown = 0.0  # run-shakes displayed (never goes down)
        self.t0 = clock()

    # ---- events ---------------------------------------------------------
    def add_task(self, key: str, runs: int, shakes: int, L: int) -> None:
        with self._lock:
            self._tasks[key] = TaskWork(runs, shakes, L * L)
            self.work_total += runs * shakes

    def started(self, key: str) -> None:
        with self._lock:
            task = self._tasks.get(key)
            if task is not None and task.started is None:
                task.started = self.clock()

    def reported(self, key: str, done: int) -> None:
        """A running task says it has done `done` run-shakes (thread-safe)."""
        with self._lock:
            task = self._tasks.get(key)
            if task is None:
                return  # it ended already: its work is counted exactly
            if task.started is None:
                task.started = self.clock()
            task.reported = max(task.reported or 0, min(int(done), task.work))
            if task.reported > 0:
                now = self.clock()
                if task.first_report is None:
                    task.first_report = (now, task.reported)
                task.last_report = (now, task.reported)

    def task_done(self, key: str) -> None:
        """The task ended, well or not: its work is no longer in flight."""
        with self._lock:
            task = self._tasks.pop(key, None)
            if task is None:
                return
            self.work_done += task.work
            if task.started is not None:
                self._measured_work += task.work * task.sites
                self._measured_s += max(1e-9, self.clock() - task.started)

    # ---- numbers --------------------------------------------------------
    def site_shakes_per_s(self) -> float:
        """Speed of one task, in site-shakes per second (measured, else the prior)."""
        with self._lock:
            if self._measured_s > 0:
                return self._measured_work / self._measured_s
        return 1.0 / SITE_SHAKE_S

    def estimate(self) -> float:
        """Run-shakes done: finished tasks exactly, running ones as they last
        reported, and only those that have not reported yet estimated."""
        speed = self.site_shakes_per_s()
        now = self.clock()
        with self._lock:
            flying = sum(t.reported if t.reported is not None else
                         min(0.95 * t.work, (now - t.started) * speed / t.sites)
                         for t in self._tasks.values() if t.started is not None)
            done = self.work_before + self.work_done + flying
        self._shown = max(self._shown, min(done, self.work_total))
        return self._shown

    def rate(self, done: float) -> float:
        """Run-shakes per second since the sweep started, `done` being `estimate()`."""
        elapsed = self.clock() - self.t0
        return (done - self.work_before) / elapsed if elapsed > 0 else 0.0

    def running(self) -> int:
        with self._lock:
            return sum(t.started is not None for t in self._tasks.values())

    def task_state(self, key: str) -> tuple[float | None, float, float | None, float]:
        """Of task `key`: (seconds since it started, or None if it has not; the
        fraction of its run-shakes it last reported done; the fraction per
        second between its first and its last report with shakes done, or
        None; the seconds between those two reports). The rate leaves out
        the start and compilation, and averages over the delays of the
        reports (a worker's events leave between kernel launches)."""
        now = self.clock()
        with self._lock:
            task = self._tasks.get(key)
            if task is None or task.started is None or not task.work:
                return None, 0.0, None, 0.0
            frac = (task.reported or 0) / task.work
            rate, span = None, 0.0
            if task.first_report and task.last_report:
                span = task.last_report[0] - task.first_report[0]
                if span > 0 and task.last_report[1] > task.first_report[1]:
                    rate = (task.last_report[1] - task.first_report[1]) / task.work / span
            return now - task.started, frac, rate, span
