"""What a worker runs for one point of a sweep: simulate, then write its group.

The task takes and returns plain data (Taichi fields do not pickle) and does
everything that touches Taichi itself: it initialises the backend in the
worker process on first use (later tasks in the same process reuse it, and
reuse the lattice fields through `with Simulation(...)`, which saves the
recompilation), runs, and writes its own group of the store, so nothing big
travels back to the driver. Given `report` (the driver's event topic, the
task's key and the interval), it also tells the driver how many run-shakes it
has done as it goes (`progress.TaskReporter`; nothing outside a Dask worker).
"""

from __future__ import annotations

import logging
import os
import threading
import time
import traceback
from collections.abc import Sequence
from typing import Any

import numpy as np

from .. import backend, provenance
from ..batch import Batch
from ..callbacks import Callback
from ..params import Params
from ..progress import TaskReporter
from ..records import column_array, default_observe_every
from ..schedules import AtShakes, Schedule
from ..simulation import Simulation
from . import store

logger = logging.getLogger("tiheap.sweep")


class _Snapshots(Callback):
    """Keeps the density (grains, float32) at the shakes of its schedule: of one
    run, (L, L), or of every replica of a batch, (R, L, L)."""

    def __init__(self, schedule: Schedule) -> None:
        self.schedule = schedule
        self.k: list[int] = []
        self.frames: list[np.ndarray] = []

    def __call__(self, sim: Any, record: Any) -> None:
        self.k.append(sim.k)
        self.frames.append(sim.density().astype(np.float32))


#: Taichi is not thread-safe: a worker with several threads must not run two
#: simulations at once in one process, so tasks are serialised here.
_TAICHI_LOCK = threading.Lock()

#: Lattice shapes (L, replicas) this worker process has run: a task of a new
#: one compiles the kernels for it (Taichi compiles per field shape), which the
#: driver's cost model counts apart (`progress.TaskMeasurement.compiled`).
_SHAPES_RUN: set[tuple[int, int]] = set()

#: What a task needs to report its progress: (event topic, task key, seconds
#: between events); see `progress.TaskReporter`. None: it does not report.
Report = tuple[str, str, float] | None


def _reporter(report: Report, replicas: int = 1, base: int = 0) -> TaskReporter:
    topic, key, every_s = report if report is not None else (None, None, None)
    return TaskReporter(topic, key, replicas=replicas, base=base, every_s=every_s)


def run_one(params_dict: dict[str, Any], run_id: str, store_path: str,
            snapshot_ks: list[int], arch: str = "cpu", threads: int | None = 1,
            coords: dict[str, Any] | None = None, report: Report = None) -> dict[str, Any]:
    """Simulate one run of a sweep and write its group into the store.

    Idempotent: a complete group of `run_id` already in the store is left
    alone (status "exists"); one that is not complete is set aside first.
    Raises whatever the simulation raises (a guard, a bad parameter); the
    driver reports it. Returns a small summary dict.
    """
    with _TAICHI_LOCK:
        return _run_one(params_dict, run_id, store_path, snapshot_ks, arch, threads, coords,
                        report)


def _run_one(params_dict: dict[str, Any], run_id: str, store_path: str,
             snapshot_ks: list[int], arch: str, threads: int | None,
             coords: dict[str, Any] | None, report: Report = None,
             base: int = 0) -> dict[str, Any]:
    t0 = time.perf_counter()
    done = _complete_or_cleared(store_path, run_id)
    if done is not None:
        return done
    params = Params.from_dict(dict(params_dict))
    running = backend.init(arch, threads)

    snaps = _Snapshots(AtShakes(tuple(snapshot_ks)))
    compiled = _new_shape(params.L, 1)
    with Simulation(params, [snaps, _reporter(report, 1, base)]) as sim:
        records = sim.run()
        columns = sim.columns
    return _write(store_path, run_id, params, coords, records, columns, snaps.k, snaps.frames,
                  running, t0, batch=1, compiled=compiled)


def _new_shape(L: int, replicas: int) -> bool:
    """Whether this process runs an (L, replicas) lattice for the first time."""
    new = (L, replicas) not in _SHAPES_RUN
    _SHAPES_RUN.add((L, replicas))
    return new


def _complete_or_cleared(store_path: str, run_id: str) -> dict[str, Any] | None:
    """The summary of a run already complete in the store; otherwise None,
    after setting aside any group that is not complete (tasks are idempotent;
    the driver normally did this already, and nothing is ever deleted)."""
    status, reason = store.check_run(store_path, run_id)
    if status == store.COMPLETE:
        return {"run_id": run_id, "status": "exists", "wall_s": 0.0}
    if status != store.MISSING:
        store.set_aside(store_path, run_id, reason)
    return None


def run_batch(runs: list[dict[str, Any]], store_path: str, snapshot_ks: list[int],
              arch: str = "cpu", threads: int | None = 1,
              report: Report = None) -> list[dict[str, Any]]:
    """Simulate several runs of a sweep in one `Batch` and write each one's group.

    `runs` are dicts with params, run_id and coords; the runs must differ only
    in seed, gamma, nbar and delta. Returns one outcome per run: its summary,
    or ``{"run_id", "error", "traceback"}`` when it failed. When the batch as a
    whole fails (a guard tripped in one replica), its error is logged as a
    warning (logger "tiheap.sweep", with its traceback) and every run is done
    again on its own, so the good ones still land and the bad one reports its
    own error; each outcome then also holds the batch's error as
    ``"batch_error"``.
    """
    with _TAICHI_LOCK:
        try:
            return _run_batch(runs, store_path, snapshot_ks, arch, threads, report)
        except Exception as e:  # noqa: BLE001 - reported here, then each run is retried alone
            cause = _one_line(e)
            logger.warning("tiheap sweep: a batch of %d runs (%s ...) failed (%s); running "
                           "each alone", len(runs), runs[0]["run_id"] if runs else "-", cause,
                           exc_info=True)
        outcomes = []
        for i, run in enumerate(runs):
            base = i * int(run["params"]["shakes"])  # the runs of a batch share `shakes`
            try:
                outcomes.append(_run_one(run["params"], run["run_id"], store_path, snapshot_ks,
                                         arch, threads, run.get("coords"), report, base))
            except Exception as e:  # noqa: BLE001 - reported per run to the driver
                outcomes.append({"run_id": run["run_id"], "error": _one_line(e),
                                 "traceback": traceback.format_exc()})
            outcomes[-1]["batch_error"] = cause  # why it ran alone, for the driver's record
        return outcomes


def _one_line(e: BaseException) -> str:
    return f"{type(e).__name__}: {' '.join(str(e).split())}"


def _run_batch(runs: list[dict[str, Any]], store_path: str, snapshot_ks: list[int],
               arch: str, threads: int | None, report: Report = None) -> list[dict[str, Any]]:
    t0 = time.perf_counter()
    outcomes: dict[str, dict[str, Any]] = {}
    todo = []
    for run in runs:
        done = _complete_or_cleared(store_path, run["run_id"])
        if done is not None:
            outcomes[run["run_id"]] = done
        else:
            todo.append(run)
    if todo:
        params = [Params.from_dict(dict(run["params"])) for run in todo]
        running = backend.init(arch, threads)

        snaps = _Snapshots(AtShakes(tuple(snapshot_ks)))  # frames of all replicas
        # Runs complete already count as done (the runs of a batch share `shakes`).
        reporter = _reporter(report, len(todo), (len(runs) - len(todo)) * params[0].shakes)
        compiled = _new_shape(params[0].L, len(todo))
        with Batch(params, [snaps, reporter]) as batch:
            records = batch.run()
            columns = batch.columns
        for r, run in enumerate(todo):
            outcomes[run["run_id"]] = _write(
                store_path, run["run_id"], params[r], run.get("coords"), records[r], columns,
                snaps.k, [f[r] for f in snaps.frames], running, t0, batch=len(todo),
                compiled=compiled)
    return [outcomes[run["run_id"]] for run in runs]


def series_arrays(records: list, columns: Sequence[str]) -> dict[str, np.ndarray]:
    """The store's arrays of a run's records: one per column of `columns`, and
    wall_s (not reproducible, but what a performance look at a sweep needs).
    A core column keeps its type (int64 or float64); an observer's column is
    float64 with NaN where the observer skipped the shake (MISSING)."""
    cols = [*columns, *(["wall_s"] if "wall_s" not in columns else [])]
    d = [r.as_dict() for r in records]
    return {c: column_array(c, [x.get(c) for x in d]) for c in cols}


def _write(store_path: str, run_id: str, params: Any, coords: dict[str, Any] | None,
           records: list, columns: Sequence[str], snap_k: list[int],
           frames: list[np.ndarray], running: Any, t0: float, batch: int,
           compiled: bool = True) -> dict[str, Any]:
    """Write one run's group (series, snapshots, attributes); returns its summary,
    with what the driver's cost model learns from (`cost`: the run's flight
    steps and sweeps of shakes 1..K, its task's wall time of each of those
    shakes, and whether the task compiled for a new lattice shape)."""
    series = series_arrays(records, columns)
    L = params.L
    snaps = np.stack(frames) if frames else np.zeros((0, L, L), np.float32)
    wall = (time.perf_counter() - t0) / batch  # a batched run's share of the batch
    attrs = {
        "params": params.to_dict(),
        "coords": dict(coords or {}),
        **provenance.stamp(),
        "arch": running.name,
        **running.device_record(),  # device, device_type: on a GPU arch only
        "threads": running.threads or 0,
        "batch": batch,  # replicas simulated together with this run (1: alone)
        # Coarsening columns every this many shakes (the runs above use the default).
        "observe_every": default_observe_every(L),
        "wall_s": wall,
        "shake_wall_s": float(sum(r.wall_s for r in records[1:])),
    }
    status = store.write_run(store_path, run_id, store.RunData(
        series=series, snapshots=snaps, snapshot_k=np.asarray(snap_k, np.int64), attrs=attrs))
    return {"run_id": run_id, "status": status, "wall_s": time.perf_counter() - t0,
            "arch": running.describe(), "shakes": records[-1].k, "V_final": records[-1].V,
            "host": os.uname().nodename, "pid": os.getpid(), "batch": batch,
            "cost": {"steps": [int(r.flight_steps) for r in records[1:]],
                     "sweeps": [int(r.sweeps) for r in records[1:]],
                     # A record's wall_s is its share of the batch's shake.
                     "shake_wall": [float(r.wall_s) * batch for r in records[1:]],
                     "compiled": bool(compiled)}}
