"""Worker side of a sweep's progress: the Dask events a task sends the driver.

A task says when it starts (`started_event` wraps the task's function) and,
while it runs, how many run-shakes it has done (a `TaskReporter` attached to
its Simulation or Batch, at most every `REPORT_EVERY_S` seconds and at its
end). Both are Dask worker events on the sweep's topic: ``{"key": key}`` for
a start, ``{"key": key, "done": n}`` for a report; the driver subscribes to
the topic and hands each message to `SweepProgress.event`. Outside a Dask
worker both do nothing but run the task, so tasks run the same in-process,
and a failure to send never fails a run.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

from ..callbacks import Callback

__all__ = ["REPORT_EVERY_S", "TaskReporter", "started_event"]

#: Seconds of wall time between two progress events of one task (plus one at
#: its end). The driver reads it (as ``tiheap.progress.REPORT_EVERY_S``, the
#: name to set) when it submits a task and passes it along, so setting it in
#: the driver's process is enough (the tests make it small); here it is only
#: the default of a `TaskReporter` made without `every_s`.
REPORT_EVERY_S = 2.0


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

