"""Run every point of a sweep on Dask distributed, resumably: the driver.

`run_sweep` checks its arguments, locks and prepares the store (`lock`,
`store`: runs whose group is complete are skipped, damaged ones set aside),
then submits the runs that are not complete yet as tasks: one run, or a
batch of compatible small runs (`plan`: with "auto" batching, pieces of
about equal estimated cost from `tiheap.progress.CostModel`, the costliest
first, one per free worker slot, the rest held and cut again at the model as
it learns from each finished task). It resubmits a failed run alone up to
`retries` times, and follows the tasks (`tiheap.progress`: a bar on a
terminal, lines in logs, with the model's ETA and the workers busy and
idle). Workers compute and write their own groups (see `task` and `store`),
so the driver holds no results and can be killed at any time: running the
same command again skips what is complete and redoes the rest.

The cluster is `cluster`'s: by default an embedded `LocalCluster` of
single-threaded worker processes; `scheduler=` connects to a running one
instead (an address such as ``tcp://host:8786`` or a scheduler file, as
dask-jobqueue or ``dask scheduler --scheduler-file`` write). The names that
lived here before the split (`DASK_CONFIG`, `WORKER_ENV`, `local_cluster`,
`client_kwargs`) are re-exported. `BATCH_BUDGET_S` is gone (#28): reading or
setting it here or in `plan` raises AttributeError naming its replacement,
`plan.TASK_BUDGET_S`.
"""

from __future__ import annotations

import contextlib
import logging
import sys
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .. import progress as _progress
from ..errors import UserError
from . import cluster as _cluster
from . import plan as _plan
from . import store as _store
from .cluster import DASK_CONFIG, WORKER_ENV, client_kwargs, local_cluster
from .lock import StoreLock
from .spec import RunSpec, SweepSpec, load_spec

__all__ = ["DASK_CONFIG", "LOCK_CHECK_S", "WORKER_ENV", "RunFailure", "SweepResult",
           "client_kwargs", "default_store", "local_cluster", "run_sweep"]

#: Names that are gone, and what to use instead: reading or setting one is an
#: AttributeError saying so (before #28, setting runner.BATCH_BUDGET_S did
#: nothing at all, silently).
REMOVED = _plan.REMOVED

sys.modules[__name__].__class__ = _plan.GuardedModule

logger = logging.getLogger("tiheap.sweep")

#: While tasks run, the driver checks at least this often (seconds) that its
#: store lock was not taken over (`StoreLock.check`); if it was, it cancels
#: what is queued and stops.
LOCK_CHECK_S = 2.0


@dataclass
class RunFailure:
    """A run that failed on every attempt, with the last error in one line."""

    run_id: str
    coords: dict[str, Any]
    error: str
    attempts: int
    traceback: str = field(default="", repr=False)


@dataclass
class SweepResult:
    """What happened to every run of a sweep: done now, skipped (complete
    before), or failed (with the error). No run is ever left out."""

    store: Path
    total: int
    done: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    failed: list[RunFailure] = field(default_factory=list)
    #: Runs whose group was there but not complete: run id -> (what was
    #: wrong, where the group was set aside). They are redone.
    damaged: dict[str, tuple[str, Path | None]] = field(default_factory=dict)
    summaries: dict[str, dict] = field(default_factory=dict, repr=False)
    wall_s: float = 0.0

    @property
    def ok(self) -> bool:
        return not self.failed

    def report(self) -> str:
        damaged = f", {len(self.damaged)} damaged and redone" if self.damaged else ""
        lines = [f"tiheap sweep: {self.total} runs in {self.store}: {len(self.done)} done, "
                 f"{len(self.skipped)} already complete, {len(self.failed)} failed{damaged} "
                 f"({self.wall_s:.1f} s)"]
        for rid, (reason, dest) in self.damaged.items():
            lines.append(f"  DAMAGED {rid}: {reason} (set aside in {dest})")
        for f in self.failed:
            lines.append(f"  FAILED {f.run_id} after {f.attempts} attempt"
                         f"{'s' if f.attempts != 1 else ''}: {f.error}")
        if self.failed:
            lines.append("  run the same command again to retry the failed runs")
        return "\n".join(lines)


def default_store(spec_path: str | Path) -> Path:
    """``<spec stem>.zarr`` next to the spec file."""
    spec_path = Path(spec_path)
    return spec_path.with_name(spec_path.stem + ".zarr")


def run_sweep(spec_path: str | Path | SweepSpec, store: str | Path | None = None,
              workers: int | None = None, scheduler: Any = None,
              progress: bool | str | None = True, retries: int = 1, verify: bool = False,
              report_every: float = 30.0, cost_log: str | Path | None = None) -> SweepResult:
    """Run the sweep described by `spec_path` into a zarr store; resumable.

    `store` defaults to ``<spec stem>.zarr`` beside the spec. `workers` is the
    size of the embedded LocalCluster (default: one per core, at most one per
    run). `scheduler` is an address (``tcp://host:8786``), a scheduler JSON
    file (see `client_kwargs`), or a `distributed.Client`/cluster object, and
    replaces the embedded cluster. A failed run is resubmitted `retries`
    times, then listed in `SweepResult.failed`; bad input raises `UserError`
    before any work.

    `progress` (on stderr): True or None shows a bar of run-shakes with an
    ETA on a terminal, and otherwise one line per completed run plus a status
    line (``x/y runs, z run-shakes/s, about T left (workers: b busy, i
    idle)``, T from the cost model) every `report_every` seconds and at the
    end; "bar" or "lines" force one; False shows nothing (notes such as
    retries then go to the ``tiheap.sweep`` logger).

    `cost_log`: a file to write, one JSON object a line, what the cost model
    learns (``{"t", "event": "task", "wall_s", "compiled", "shake_wall",
    "runs": [...]}`` per finished task) and the ETA every 2 s (``{"t",
    "event": "eta", "eta_s", "runs_done"}``; t in seconds since the tasks
    were first submitted), and ``{"t", "event": "end"}`` last: the record
    behind tests/data/sweep_costs.jsonl and the ETA's check against the real
    time left.

    A run is skipped only when its group passes the cheap check against its
    manifest (arrays, shapes, chunk sizes), or with `verify` the full
    checksum check; a group that fails is set aside (`store.set_aside`, never
    deleted) and redone. The store is locked for the whole call (`lock`): a
    second driver on the same store raises `StoreLocked`, and a driver whose
    lock another one took over raises `LockLost` before its next write
    (cancelling its queued tasks).
    """
    t0 = time.perf_counter()
    _cluster.check_not_spawned_child()
    if isinstance(spec_path, SweepSpec):
        spec = spec_path
        if store is None:
            if spec.source is None:
                raise UserError("give store= for a sweep spec that has no file")
            store = default_store(spec.source)
    else:
        spec = load_spec(spec_path)
    store_path = Path(store if store is not None else default_store(spec_path)).absolute()
    try:
        mode = _progress.progress_mode(progress)
    except ValueError as e:
        raise UserError(str(e)) from None
    if isinstance(retries, bool) or not isinstance(retries, int) or retries < 0:
        raise UserError(f"retries must be an integer >= 0, got {retries!r}")
    _cluster.check_cluster_args(workers, scheduler)

    runs = spec.runs()
    # lock.check() before each write of the driver: one whose lock was taken
    # over stops there (LockLost, one line), the other driver carries on.
    with StoreLock(store_path, "sweep") as lock:
        result = _prepare_store(spec, runs, store_path, verify, lock)
        skipped = set(result.skipped)
        todo = [r for r in runs if r.run_id not in skipped]
        if todo:
            # distributed before dask.config.set: importing it adds its defaults to the
            # config, and a set() that made the "distributed" key deletes all of it on
            # exit, so a second sweep in one process found no distributed.comm.*.
            import dask
            import distributed  # noqa: F401

            lock.check()
            with dask.config.set(DASK_CONFIG):
                _execute(spec, todo, store_path, result, workers, scheduler, mode,
                         retries, report_every, lock, cost_log)
        lock.check()
        _store.cleanup_staging(store_path)
    result.wall_s = time.perf_counter() - t0
    return result


def _prepare_store(spec: SweepSpec, runs: list[RunSpec], store_path: Path, verify: bool,
                   lock: StoreLock) -> SweepResult:
    """Create (or check) the store under `lock`, set aside the groups that are
    there but not complete, and say which runs are complete already."""
    lock.check()
    _store.init_store(store_path, spec.to_dict(), spec.axes, spec.base_params,
                      {r.run_id: r.coords for r in runs})
    result = SweepResult(store=store_path, total=len(runs))
    checks = _store.check_runs(store_path, [r.run_id for r in runs], full=verify)
    for rid, (status, reason) in checks.items():
        if status in (_store.PARTIAL, _store.DAMAGED):
            lock.check()
            result.damaged[rid] = (reason, _store.set_aside(store_path, rid, reason))
    result.skipped = [r.run_id for r in runs if checks[r.run_id][0] == _store.COMPLETE]
    return result


def _execute(spec: SweepSpec, todo: list[RunSpec], store_path: Path, result: SweepResult,
             workers: int | None, scheduler: Any, mode: str, retries: int,
             report_every: float, lock: StoreLock | None = None,
             cost_log: str | Path | None = None) -> None:
    from distributed import as_completed

    from .task import run_batch, run_one

    token = uuid.uuid4().hex[:8]
    # The tasks' events: their start (progress.started_event) and the run-shakes
    # they have done as they go (progress.TaskReporter).
    topic = f"tiheap-sweep-{token}"
    meta: dict[str, tuple[list[RunSpec], int]] = {}
    done_before = [r for r in spec.runs() if r.run_id in set(result.skipped)]
    prog = _progress.SweepProgress(mode, result.total, len(result.skipped),
                                   sum(r.params.shakes for r in done_before),
                                   every=report_every)

    def note(msg: str) -> None:
        # Above the bar, or a line of the log; else a warning the caller can silence.
        if mode == "none":
            logger.warning(msg)
        else:
            prog.note(msg)

    with contextlib.ExitStack() as stack:
        stack.callback(prog.close)
        client = _cluster.connect(stack, scheduler, workers, len(todo))
        _cluster.warn_threads(client, note)
        if mode != "none":
            client.subscribe_topic(topic, lambda event: prog.event(event[1]))
            stack.callback(_quietly, client.unsubscribe_topic, topic)
            link = _cluster.dashboard(client)
            if link:
                prog.note(f"tiheap sweep: Dask dashboard at {link}")

        def submit(group: list[RunSpec], attempt: int):
            key = f"tiheap-{group[0].run_id}-{token}-{attempt}"
            if len(group) > 1:
                key += f"-batch{len(group)}"
            meta[key] = (group, attempt)
            prog.add_task(key, len(group), group[0].params.shakes, group[0].params.L)
            ks = spec.snapshots.ks(group[0].params.shakes)
            # Read here, not in the worker: the driver's process decides the interval.
            report = (topic, key, _progress.REPORT_EVERY_S) if mode != "none" else None
            if len(group) == 1:
                run = group[0]
                fn, args = run_one, (run.params.to_dict(), run.run_id, str(store_path), ks,
                                     spec.arch, spec.threads, run.coords, report)
            else:
                runs = [{"params": r.params.to_dict(), "run_id": r.run_id, "coords": r.coords}
                        for r in group]
                fn, args = run_batch, (runs, str(store_path), ks, spec.arch, spec.threads,
                                       report)
            if mode != "none":  # the same task, saying when it starts
                fn, args = _progress.started_event, (topic, key, fn, *args)
            return client.submit(fn, *args, key=key, pure=False, retries=0)

        def failed(run: RunSpec, attempt: int, error: str, tb: str) -> None:
            if attempt <= retries:
                note(f"tiheap sweep: {run.run_id} failed ({error}); retrying")
                pending.add(submit([run], attempt + 1))  # a retry runs alone
            else:
                result.failed.append(RunFailure(run.run_id, run.coords, error, attempt, tb))
                prog.run_failed(run.run_id)

        def finished(fut: Any) -> None:
            group, attempt = meta.pop(fut.key)
            prog.task_done(fut.key)
            outcomes = None
            if fut.status == "finished":
                outcomes = fut.result()
                outcomes = outcomes if len(group) > 1 else [outcomes]
                for run, out in zip(group, outcomes, strict=True):
                    if "error" in out:
                        failed(run, attempt, out["error"], out.get("traceback", ""))
                    else:
                        result.done.append(run.run_id)
                        result.summaries[run.run_id] = out
                        prog.run_done(run.run_id, run.params.shakes, out.get("wall_s", 0.0))
            else:
                error, tb = _describe(fut)
                for run in group:
                    failed(run, attempt, error, tb)
            fut.release()
            # Held work, cut again at the model refitted with what this task
            # measured, for the slots now free (retries above hold one each).
            for g in plan.after(group, outcomes, free=plan.slots - len(meta)):
                pending.add(submit(g, 1))
            if log is not None and plan.last_measurement is not None:
                log.task(plan.last_measurement)

        # Tasks run one at a time per worker process (see task), whatever its
        # thread count: the worker count is what "auto" fills.
        plan = _plan.BatchPlan(todo, spec.batch, spec.arch, spec.threads,
                               _cluster.slots(client, spec.batch, note))
        n_tasks = plan.n_tasks

        def eta() -> float:
            """The model's seconds left: tasks in flight as they reported, then held."""
            return plan.eta([_plan.Running(group, *prog.task_state(key))
                             for key, (group, _) in list(meta.items())])

        prog.follow(eta, plan.slots)
        log = stack.enter_context(CostLog(cost_log)) if cost_log is not None else None
        prog.note(f"tiheap sweep: {len(todo)} of {result.total} runs to do, in {n_tasks}"
                  f"{' or more' if plan.held else ''} task{'s' if n_tasks != 1 else ''}, "
                  f"into {store_path}")
        if lock is not None:
            lock.check()
        pending = as_completed([submit(g, 1) for g in plan.first])
        checked = logged = time.monotonic()
        if log is not None:
            log.start(checked)
        try:
            while not pending.is_empty():
                if lock is not None and time.monotonic() - checked >= LOCK_CHECK_S:
                    lock.check()  # lost: cancel what is queued (below) and stop
                    checked = time.monotonic()
                batch = pending.next_batch(block=False)
                for fut in batch:
                    finished(fut)
                prog.tick()
                if log is not None and time.monotonic() - logged >= 2.0:
                    logged = time.monotonic()
                    log.eta(eta(), prog.runs_complete)
                if not batch:
                    time.sleep(0.1)
        except BaseException:
            # Ctrl-C or a lost scheduler: cancel what is queued; what finished
            # is in the store, and the next invocation resumes from there.
            with contextlib.suppress(Exception):
                client.cancel(list(pending.futures))
            raise


class CostLog:
    """`run_sweep(cost_log=...)`: one JSON object a line (see there)."""

    def __init__(self, path: str | Path) -> None:
        try:
            self._f = open(path, "w", encoding="utf-8")  # noqa: SIM115 - closed in __exit__
        except OSError as e:
            raise UserError(f"cannot write the cost log {path}: {e.strerror}") from None
        self.t0 = time.monotonic()

    def start(self, t0: float) -> None:
        self.t0 = t0

    def _write(self, obj: dict[str, Any]) -> None:
        import json

        obj = {"t": round(time.monotonic() - self.t0, 3), **obj}
        self._f.write(json.dumps(obj) + "\n")
        self._f.flush()

    def task(self, m: Any) -> None:
        self._write({"event": "task", "wall_s": m.wall_s, "compiled": m.compiled,
                     "shake_wall": [round(w, 5) for w in m.shake_wall],
                     "runs": [{"L": r.L, "gamma": r.gamma, "nbar": r.nbar, "dt": r.dt,
                               "alpha": r.alpha, "steps": list(r.steps),
                               "sweeps": list(r.sweeps)} for r in m.runs]})

    def eta(self, eta_s: float, runs_done: int) -> None:
        self._write({"event": "eta", "eta_s": round(float(eta_s), 2), "runs_done": runs_done})

    def __enter__(self) -> CostLog:
        return self

    def __exit__(self, *exc: Any) -> None:
        self._write({"event": "end"})
        self._f.close()


def _describe(fut: Any) -> tuple[str, str]:
    """The error of a failed future as one line, plus its traceback text."""
    import traceback as _tb

    try:
        exc = fut.exception()
    except BaseException as e:  # cancelled futures raise here
        exc = e
    text = " ".join(str(exc).split()) or "(no message)"
    tb = ""
    with contextlib.suppress(Exception):
        tb = "".join(_tb.format_tb(fut.traceback()))
    return f"{type(exc).__name__}: {text}", tb


def _quietly(fn: Any, *args: Any) -> None:
    with contextlib.suppress(Exception):
        fn(*args)
