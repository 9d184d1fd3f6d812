"""Progress: a bar over the shakes of one run, and what a sweep's driver shows.

Three parts, one job each:

- `bar`: what is drawn. `ProgressBar`, the callback of a single run (tqdm, on
  a terminal only); `SweepProgress`, the driver's view of a sweep (a tqdm bar
  with an ETA on a terminal, or for logs and pipes one line per completed run
  and a periodic status line); `progress_mode`, `MODES`.
- `telemetry`: worker code. The Dask events a sweep task sends the driver
  when it starts (`started_event`) and as it runs (`TaskReporter`, every
  `REPORT_EVERY_S` seconds and at its end).
- `model`: the cost model (`CostModel`): seconds of a run from gamma, nbar,
  L, K and the avalanche's sweeps, with a prior refitted from what finished
  tasks measured (`TaskMeasurement`); the sweep's task sizes and ETA.
- `cost`: `SweepWork`, which counts the run-shakes done and in flight and
  estimates the progress of tasks that have not reported yet (at the rough
  `SITE_SHAKE_S`).

The names are re-exported here, so ``from tiheap.progress import X`` works as
before the split; the driver reads ``tiheap.progress.REPORT_EVERY_S`` when it
submits a task, so that is the name to set.
"""

from __future__ import annotations

from .bar import MODES, ProgressBar, SweepProgress, progress_mode
from .cost import SITE_SHAKE_S, SweepWork, TaskWork
from .model import CostModel, RunMeasurement, TaskMeasurement
from .telemetry import REPORT_EVERY_S, TaskReporter, started_event

__all__ = [
    "MODES",
    "CostModel",
    "REPORT_EVERY_S",
    "SITE_SHAKE_S",
    "ProgressBar",
    "RunMeasurement",
    "SweepProgress",
    "SweepWork",
    "TaskMeasurement",
    "TaskReporter",
    "TaskWork",
    "progress_mode",
    "started_event",
]
