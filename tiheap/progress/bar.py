"""What progress looks like: the bar of one run, and what a sweep's driver shows.

`ProgressBar` is the callback of a single run (tqdm, on a terminal only).

`SweepProgress` follows a sweep across all its tasks, in run-shakes (one run
advanced by one shake): a tqdm bar on a terminal ("bar"), or, for cluster
logs and pipes ("lines"), one line per completed run and every `every`
seconds a status line ``x/y runs, z run-shakes/s, about T left (workers: b
busy, i idle)``. The time left is the cost model's (the driver hands it
over with `follow`: the plan's ETA from the estimated cost of what is held
and of what runs), not the rate of run-shakes so far, which a sweep's
costlier gammas make wrong. The tasks' Dask
events (`tiheap.progress.telemetry`) arrive through `SweepProgress.event`;
the counting and the estimate are `tiheap.progress.cost.SweepWork`'s.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from ..callbacks import Callback
from .cost import SweepWork

if TYPE_CHECKING:  # annotations only: the simulation pulls in the kernels
    from ..records import ShakeRecord
    from ..simulation import Simulation

__all__ = ["MODES", "ProgressBar", "SweepProgress", "progress_mode"]

#: How modes are named: "bar" (tqdm, terminal), "lines" (logs, pipes), "none".
MODES = ("bar", "lines", "none")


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


def _duration(s: float) -> str:
    s = max(0.0, s)
    if s < 90:
        return f"{s:.0f} s"
    if s < 600:
        return f"{int(s // 60)} min {int(s % 60):02d} s"
    if s < 5400:
        return f"{s / 60:.0f} min"
    return f"{s / 3600:.1f} h"


class SweepProgress(SweepWork):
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
        super().__init__(shakes_skipped, clock)
        self.mode = mode
        self.runs_total, self.runs_complete = runs_total, runs_skipped
        self.runs_failed = 0
        self.every, self.refresh = every, refresh
        self._stream = stream
        self._last_line = self.t0
        self._last_draw = -float("inf")
        self._bar = None  # drawn from the first tick, once the tasks are known
        self._eta: Callable[[], float] | None = None
        self.slots = 0

    def follow(self, eta: Callable[[], float] | None, slots: int) -> None:
        """Show `eta()` (seconds left, from the cost model) as the time left, and
        the workers busy and idle of `slots` (None, 0: the rate and the tasks
        running, as without a driver's model)."""
        self._eta, self.slots = eta, int(slots)

    def seconds_left(self) -> float | None:
        """The time left: the cost model's where `follow` gave one, else the
        run-shakes left at the rate so far (None before any is done)."""
        if self._eta is not None:
            try:
                return max(0.0, float(self._eta()))
            except Exception:  # noqa: BLE001 - a progress line is never worth failing a sweep
                return None
        done = self.estimate()
        rate = self.rate(done)
        left = self.work_total - done
        return left / rate if left > 0 and rate > 0 else None

    def workers(self) -> str:
        """``workers: b busy, i idle`` (with `follow`), else ``n tasks running``."""
        running = self.running()
        if self.slots:
            busy = min(running, self.slots)
            return f"workers: {busy} busy, {self.slots - busy} idle"
        return f"{running} task{'s' if running != 1 else ''} running" if running else ""

    @property
    def stream(self) -> Any:
        return sys.stderr if self._stream is None else self._stream

    # ---- events ---------------------------------------------------------
    def add_task(self, key: str, runs: int, shakes: int, L: int) -> None:
        super().add_task(key, runs, shakes, L)
        if self._bar is not None:
            self._bar.total = self.work_total

    def _draw_bar(self) -> None:
        if self._bar is None:
            from tqdm import tqdm

            self._bar = tqdm(total=self.work_total, initial=self.work_before,
                             unit=" run-shakes", desc="sweep", dynamic_ncols=True,
                             file=self.stream, smoothing=0.05)
            if self._eta is not None:  # the model's time left, not tqdm's rate
                self._bar.bar_format = "{l_bar}{bar}| {n_fmt}/{total_fmt} [{elapsed}{postfix}]"
        self._bar.update(int(self.estimate()) - self._bar.n)
        post = f"runs {self.runs_complete}/{self.runs_total}"
        if self.runs_failed:
            post += f", {self.runs_failed} failed"
        left = self.seconds_left() if self.runs_complete < self.runs_total else None
        if self._eta is not None and left is not None:
            post = f"about {_duration(left)} left, {post}"
        workers = self.workers()
        self._bar.set_postfix_str(post + (f", {workers}" if workers else ""))

    def event(self, msg: dict[str, Any]) -> None:
        """A task's Dask event: a progress report (``done``) or its start."""
        if "done" in msg:
            self.reported(msg["key"], msg["done"])
        else:
            self.started(msg["key"])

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
    def status(self) -> str:
        """``x/y runs, z run-shakes/s, about T left (workers: b busy, i idle)``."""
        done = self.estimate()
        rate = self.rate(done)
        text = f"tiheap sweep: {self.runs_complete}/{self.runs_total} runs"
        if self.runs_failed:
            text += f" ({self.runs_failed} failed)"
        text += f", {rate:.3g} run-shakes/s"
        if self.runs_complete + self.runs_failed < self.runs_total:
            left = self.seconds_left()
            if left is not None and (left > 0 or self._eta is not None):
                text += f", about {_duration(left)} left"
        workers = self.workers()
        if workers:
            text += f" ({workers})"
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
