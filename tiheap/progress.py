"""Progress: a bar over the shakes of one run, and what a sweep's driver shows.

`ProgressBar` is the callback of a single run (tqdm, on a terminal only).

`SweepProgress` follows a sweep across all its tasks, in run-shakes (one run
advanced by one shake): a tqdm bar with an ETA on a terminal ("bar"), or,
for cluster logs and pipes ("lines"), one line per completed run and every
`every` seconds a status line ``x/y runs, z run-shakes/s``. A task reports
when it starts (`started_event`, sent from the worker), while it runs (a
`TaskReporter` attached to its Simulation or Batch sends the run-shakes it
has done, at most every `REPORT_EVERY_S` seconds and at its end) and when it
ends (its future). Finished work and the last report of a running task are
exact; only a task that started and has not reported yet is estimated: its
time so far at the speed that finished tasks measured (before any finished,
`SITE_SHAKE_S`), never more than 95% of its work.
"""

from __future__ import annotations

import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from .callbacks import Callback

if TYPE_CHECKING:  # annotations only: the simulation pulls in the kernels
    from .records import ShakeRecord
    from .simulation import Simulation

#: Seconds per lattice site and shake of one replica on one CPU thread: the
#: prior of the sweep's estimates (progress of running tasks, batch sizes;
#: runner.BATCH_BUDGET_S). Measured 3.3-5.6 us at L = 64 and 128, gamma 6-14,
#: on the 2-core development machine while another job ran; the slow end is
#: taken, so estimated batches err on the short side.
SITE_SHAKE_S = 5e-6

#: How modes are named: "bar" (tqdm, terminal), "lines" (logs, pipes), "none".
MODES = ("bar", "lines", "none")

#: Seconds of wall time between two progress events of one task (plus one at
#: its end). The driver reads it when it submits a task and passes it along,
#: so setting it in the driver's process is enough (the tests make it small).
REPORT_EVERY_S = 2.0


class ProgressBar(Callback):
    def __init__(self, total: int, enabled: bool | None = None) -> None:
        self.total = total
        self.enabled = sys.stderr.isatty() if enabled is None else enabled
        self._bar = None

    def start(self, sim: Simulation) -> None:
        if self.enabled and self._bar is None:
            from tqdm import tqdm

            self._bar = tqdm(total=self.total, initial=sim.k, unit="shake",
                             dynamic_ncols=True, file=sys.stderr)

    def __call__(self, sim: Simulation, record: ShakeRecord) -> None:
        if self._bar is not None and record.k > 0:
            self._bar.update(record.k - self._bar.n)
            self._bar.set_postfix(V=f"{record.V:.3g}", sweeps=record.sweeps, refresh=False)

    def finish(self, sim: Simulation) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None


def progress_mode(progress: bool | str | None, stream: Any = None) -> str:
    """The mode for run_sweep's `progress`: True or None -> "bar" on a terminal,
    "lines" otherwise; False -> "none"; a mode's name -> itself."""
    if progress is None or progress is True:
        stream = sys.stderr if stream is None else stream
        isatty = getattr(stream, "isatty", None)
        return "bar" if isatty is not None and isatty() else "lines"
    if progress is False:
        return "none"
    if progress in MODES:
        return str(progress)
    raise ValueError(f"progress must be True, False, None or one of {', '.join(MODES)}, "
                     f"got {progress!r}")


def started_event(topic: str, key: str, fn: Callable[..., Any], *args: Any) -> Any:
    """Worker side: tell the driver (a Dask event on `topic`) that task `key`
    starts, then return ``fn(*args)``. One small message per task: it costs
    nothing the sweep can measure (see the README). Outside a worker, or if
    the event cannot be sent, the task just runs."""
    try:
        from distributed import get_worker

        get_worker().log_event(topic, {"key": key})
    except Exception:  # noqa: BLE001 - progress is never worth failing a run
        pass
    return fn(*args)


class TaskReporter(Callback):
    """Worker side: the run-shakes a sweep task has done, as Dask events on
    `topic` (``{"key": key, "done": n}``), at most one every `every_s` seconds
    of wall time and one at the end.

    `replicas` is the number of runs the Simulation or Batch advances at once,
    `base` the run-shakes the task had done before it (runs of the task that
    were complete already, or finished alone after a failed batch). Per shake
    it costs one `time.monotonic()` and a comparison: events leave only when
    due, through the worker's batched stream. Outside a Dask worker (or
    without a topic) it does nothing, so tasks run the same in-process.
    """

    def __init__(self, topic: str | None, key: str | None, replicas: int = 1, base: int = 0,
                 every_s: float | None = None) -> None:
        self.topic, self.key = topic, key
        self.replicas, self.base = replicas, base
        self.every_s = REPORT_EVERY_S if every_s is None else every_s
        self._worker: Any = None
        self._next = 0.0
        self._sent = -1

    def start(self, sim: Any) -> None:
        self._worker = None
        if self.topic is None or self.key is None:
            return
        try:
            from distributed import get_worker  # lazy: single runs use this module, not Dask

            self._worker = get_worker()
        except Exception:  # noqa: BLE001 - ValueError outside a worker; no Dask at all
            return
        self._next = time.monotonic() + self.every_s

    def __call__(self, sim: Any, record: Any) -> None:
        if self._worker is not None and time.monotonic() >= self._next:
            self._send(sim.k)
            self._next = time.monotonic() + self.every_s

    def finish(self, sim: Any) -> None:
        if self._worker is not None:
            self._send(sim.k)
            self._worker = None

    def _send(self, k: int) -> None:
        done = self.base + int(k) * self.replicas
        if done == self._sent:
            return
        try:
            self._worker.log_event(self.topic, {"key": self.key, "done": done})
            self._sent = done
        except Exception:  # noqa: BLE001 - progress is never worth failing a run
            self._worker = None


@dataclass
class _Task:
    runs: int
    shakes: int  # per run
    sites: int  # L * L
    started: float | None = None
    reported: int | None = None  # run-shakes done, as the task last said

    @property
    def work(self) -> int:
        return self.runs * self.shakes


def _duration(s: float) -> str:
    s = max(0.0, s)
    if s < 90:
        return f"{s:.0f} s"
    if s < 5400:
        return f"{s / 60:.0f} min"
    return f"{s / 3600:.1f} h"


class SweepProgress:
    """The driver's view of a sweep; see the module docstring.

    `runs_total` counts every run of the sweep, `runs_skipped` those complete
    before it started, `shakes_skipped` their run-shakes. Tasks are announced
    with `add_task` (retries too: they add work), marked running by `started`,
    brought up to date by `reported` (both thread-safe: Dask calls them, through
    `event`, from its event loop), and ended by `task_done`;
    `run_done`/`run_failed` count runs. Call `tick()` often (it
    draws at most every `refresh` s, and the status line every `every` s) and
    `close()` at the end (lines mode: a last status line).
    """

    def __init__(self, mode: str, runs_total: int, runs_skipped: int = 0,
                 shakes_skipped: int = 0, every: float = 30.0, refresh: float = 0.5,
                 clock: Callable[[], float] = time.monotonic, stream: Any = None) -> None:
        if mode not in MODES:
            raise ValueError(f"mode must be one of {', '.join(MODES)}, got {mode!r}")
        self.mode = mode
        self.runs_total, self.runs_complete = runs_total, runs_skipped
        self.runs_failed = 0
        self.every, self.refresh, self.clock = every, refresh, clock
        self._stream = stream
        self._lock = threading.Lock()
        self._tasks: dict[str, _Task] = {}
        self.work_total = shakes_skipped  # run-shakes: skipped + every task's
        self.work_before = shakes_skipped
        self.work_done = 0  # run-shakes of the tasks that ended (exact)
        self._measured_work = 0.0  # site-shakes and seconds of timed finished tasks
        self._measured_s = 0.0
        self._shown = 0.0  # run-shakes displayed (never goes down)
        self.t0 = clock()
        self._last_line = self.t0
        self._last_draw = -float("inf")
        self._bar = None  # drawn from the first tick, once the tasks are known

    @property
    def stream(self) -> Any:
        return sys.stderr if self._stream is None else self._stream

    # ---- events ---------------------------------------------------------
    def add_task(self, key: str, runs: int, shakes: int, L: int) -> None:
        with self._lock:
            self._tasks[key] = _Task(runs, shakes, L * L)
            self.work_total += runs * shakes
        if self._bar is not None:
            self._bar.total = self.work_total

    def _draw_bar(self) -> None:
        if self._bar is None:
            from tqdm import tqdm

            self._bar = tqdm(total=self.work_total, initial=self.work_before,
                             unit=" run-shakes", desc="sweep", dynamic_ncols=True,
                             file=self.stream, smoothing=0.05)
        self._bar.update(int(self.estimate()) - self._bar.n)
        post = f"{self.runs_complete}/{self.runs_total}"
        self._bar.set_postfix_str(f"runs {post}" + (
            f", {self.runs_failed} failed" if self.runs_failed else ""))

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

    def event(self, msg: dict[str, Any]) -> None:
        """A task's Dask event: a progress report (``done``) or its start."""
        if "done" in msg:
            self.reported(msg["key"], msg["done"])
        else:
            self.started(msg["key"])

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

    def run_done(self, run_id: str, shakes: int, wall_s: float) -> None:
        self.runs_complete += 1
        if self.mode == "lines":
            self._print(f"tiheap sweep: done {self.runs_complete}/{self.runs_total}: {run_id} "
                        f"({shakes} shakes, {wall_s:.1f} s)")

    def run_failed(self, run_id: str) -> None:
        """A run failed on its last attempt (the note saying why comes separately)."""
        self.runs_failed += 1

    def note(self, msg: str) -> None:
        if self.mode == "bar":
            from tqdm import tqdm

            tqdm.write(msg, file=self.stream)  # above the bar, if it is drawn yet
        elif self.mode == "lines":
            self._print(msg)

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

    def running(self) -> int:
        with self._lock:
            return sum(t.started is not None for t in self._tasks.values())

    def status(self) -> str:
        """``x/y runs, z run-shakes/s, about T left (n tasks running)``."""
        done = self.estimate()
        elapsed = self.clock() - self.t0
        rate = (done - self.work_before) / elapsed if elapsed > 0 else 0.0
        text = f"tiheap sweep: {self.runs_complete}/{self.runs_total} runs"
        if self.runs_failed:
            text += f" ({self.runs_failed} failed)"
        text += f", {rate:.3g} run-shakes/s"
        left = self.work_total - done
        if left > 0 and rate > 0:
            text += f", about {_duration(left / rate)} left"
        running = self.running()
        if running:
            text += f" ({running} task{'s' if running != 1 else ''} running)"
        return text

    # ---- drawing --------------------------------------------------------
    def tick(self) -> None:
        now = self.clock()
        if self.mode == "bar":
            if now - self._last_draw >= self.refresh:
                self._last_draw = now
                self._draw_bar()
        elif self.mode == "lines" and now - self._last_line >= self.every:
            self._last_line = now
            self._print(self.status())

    def close(self) -> None:
        if self.mode == "bar":
            self._draw_bar()
            self._bar.close()
            self._bar = None
        elif self.mode == "lines":
            self._print(self.status())

    def _print(self, line: str) -> None:
        print(line, file=self.stream, flush=True)
