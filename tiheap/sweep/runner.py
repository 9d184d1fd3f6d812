"""Run every point of a sweep on Dask distributed, resumably.

The driver (this module) parses the spec, prepares the store, submits one
task per run that is not complete yet, or per batch of compatible small runs
(see `grouping`; "auto" batches are also cut to about BATCH_BUDGET_S of
work, so that a kill loses little), and follows them (`tiheap.progress`: a
bar on a terminal, lines in logs). Workers compute and write their own
groups (see `task` and `store`), so the driver holds no results and can be
killed at any time: running the same command again skips what is complete
and redoes the rest.

By default an embedded `LocalCluster` of single-threaded worker processes is
started; `scheduler=` connects to a running cluster instead (an address such
as ``tcp://host:8786`` or a scheduler file, as dask-jobqueue or
``dask scheduler --scheduler-file`` write).
"""

from __future__ import annotations

import contextlib
import logging
import os
import sys
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .. import progress as _progress
from ..errors import UserError
from . import store as _store
from .lock import StoreLock
from .spec import RunSpec, SweepSpec, load_spec

logger = logging.getLogger("tiheap.sweep")

#: Environment of the worker processes of the embedded cluster: no version
#: check, no banner, single-threaded BLAS. The Taichi thread count is not set
#: here: each task passes `threads` to ti.init (cpu_max_num_threads), which
#: also works on clusters whose environment we do not control, and Taichi
#: prints a warning on every worker when TI_CPU_MAX_NUM_THREADS (or
#: TI_LOG_LEVEL) is set as well.
WORKER_ENV = {
    "TI_SKIP_VERSION_CHECK": "ON",
    "ENABLE_TAICHI_HEADER_PRINT": "False",
    "OMP_NUM_THREADS": "1",
    "OPENBLAS_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
}

#: Dask settings for the whole sweep. Worker processes must be *spawned*:
#: Taichi can hang in a process forked after it started. "spawn" is
#: distributed's default, set here explicitly so that a user's dask config
#: cannot change it (the nanny also uses it when it restarts a dead worker,
#: hence for the whole sweep, not only at start-up).
DASK_CONFIG = {
    "distributed.worker.multiprocessing-method": "spawn",
    "distributed.worker.daemon": True,
}

#: batch = "auto" cuts a batch whose estimated work (runs x shakes x L^2 x
#: the cost of a site-shake) is above this many seconds into nearly equal
#: smaller ones: a killed worker or driver loses at most about this much work
#: per worker (on the CPU; GPU tasks are not cut). Batching still pays at a
#: few runs per task. The cost is the one the first finished task measured on
#: the workers (its wall time, compile included, over its site-shakes): the
#: driver submits one task per worker slot, cut at the prior
#: progress.SITE_SHAKE_S / threads, and cuts the rest once one has finished.
BATCH_BUDGET_S = 180.0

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
              report_every: float = 30.0) -> SweepResult:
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
    line (``x/y runs, z run-shakes/s``) every `report_every` seconds and at
    the end; "bar" or "lines" force one; False shows nothing (notes such as
    retries then go to the ``tiheap.sweep`` logger).

    A run is skipped only when its group passes the cheap check against its
    manifest (arrays, shapes, chunk sizes), or with `verify` the full
    checksum check; a group that fails is set aside (`store.set_aside`, never
    deleted) and redone. The store is locked for the whole call (`lock`): a
    second driver on the same store raises `StoreLocked`, and a driver whose
    lock another one took over raises `LockLost` before its next write
    (cancelling its queued tasks).
    """
    t0 = time.perf_counter()
    _check_not_spawned_child()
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
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int)
                                or workers < 1):
        raise UserError(f"workers must be a positive integer, got {workers!r}")
    if workers is not None and scheduler is not None:
        raise UserError("workers applies to the embedded local cluster; with a scheduler, "
                        "size the cluster itself (e.g. cluster.scale(N))")
    if isinstance(scheduler, str | os.PathLike):
        client_kwargs(scheduler)  # a bad name is bad input: say so before any work

    runs = spec.runs()
    # lock.check() before each write of the driver: one whose lock was taken
    # over stops there (LockLost, one line), the other driver carries on.
    with StoreLock(store_path, "sweep") as lock:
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
        todo = [r for r in runs if checks[r.run_id][0] != _store.COMPLETE]
        if todo:
            import dask

            lock.check()
            with dask.config.set(DASK_CONFIG):
                _execute(spec, todo, store_path, result, workers, scheduler, mode,
                         retries, report_every, lock)
        lock.check()
        _store.cleanup_staging(store_path)
    result.wall_s = time.perf_counter() - t0
    return result


def _check_not_spawned_child() -> None:
    """Worker processes are spawned: they re-import the driver's main script.

    A script that calls run_sweep at top level would then start a cluster in
    every worker; stop that with a clear message instead of a nanny traceback.
    """
    import multiprocessing

    if multiprocessing.parent_process() is not None and \
            getattr(sys.modules.get("__main__"), "__name__", "") == "__mp_main__":
        raise RuntimeError("run_sweep was called while a worker process imported the main "
                           "script; call it under `if __name__ == \"__main__\":` (worker "
                           "processes are spawned, which re-imports the main module)")


def _execute(spec: SweepSpec, todo: list[RunSpec], store_path: Path, result: SweepResult,
             workers: int | None, scheduler: Any, mode: str, retries: int,
             report_every: float, lock: StoreLock | None = None) -> None:
    from distributed import as_completed

    from .grouping import group_runs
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
        client = _client(stack, scheduler, workers, len(todo))
        _warn_threads(client, note)
        if mode != "none":
            client.subscribe_topic(topic, lambda event: prog.event(event[1]))
            stack.callback(_quietly, client.unsubscribe_topic, topic)
            link = _dashboard(client)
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
            if held:  # the first wave: cut the rest at the speed measured here
                cost = _measured_cost(group, outcomes) if fut.status == "finished" else None
                if cost is not None or pending.is_empty():
                    cut = bound_batches(_merge_held(held), BATCH_BUDGET_S, spec.threads or 1,
                                        site_shake_s=cost)
                    held.clear()
                    for g in cut:
                        pending.add(submit(g, 1))
                else:  # nothing measured: keep this slot busy with a piece cut by the prior
                    pending.add(submit(held.pop(0)[1], 1))

        # Tasks run one at a time per worker process (see task), whatever its
        # thread count: the worker count is what "auto" fills.
        slots = _slots(client, spec.batch, note)
        tasks = group_runs(todo, spec.batch, slots, arch=spec.arch)
        held: list[tuple[int, list[RunSpec]]] = []  # (group, runs): cut again when measured
        if spec.batch == "auto" and spec.arch == "cpu":
            pieces = [(i, g) for i, group in enumerate(tasks)
                      for g in bound_batches([group], BATCH_BUDGET_S, spec.threads or 1)]
            tasks, held = [g for _, g in pieces[:slots]], pieces[slots:]
        n_tasks = len(tasks) + len(held)
        prog.note(f"tiheap sweep: {len(todo)} of {result.total} runs to do, in {n_tasks}"
                  f"{' or more' if held else ''} task{'s' if n_tasks != 1 else ''}, into "
                  f"{store_path}")
        if lock is not None:
            lock.check()
        pending = as_completed([submit(g, 1) for g in tasks])
        checked = time.monotonic()
        try:
            while not pending.is_empty():
                if lock is not None and time.monotonic() - checked >= LOCK_CHECK_S:
                    lock.check()  # lost: cancel what is queued (below) and stop
                    checked = time.monotonic()
                batch = pending.next_batch(block=False)
                for fut in batch:
                    finished(fut)
                prog.tick()
                if not batch:
                    time.sleep(0.1)
        except BaseException:
            # Ctrl-C or a lost scheduler: cancel what is queued; what finished
            # is in the store, and the next invocation resumes from there.
            with contextlib.suppress(Exception):
                client.cancel(list(pending.futures))
            raise


def bound_batches(tasks: list[list[RunSpec]], budget_s: float, threads: int = 1,
                  site_shake_s: float | None = None) -> list[list[RunSpec]]:
    """Cut every task whose estimated work is above `budget_s` seconds into
    nearly equal tasks that are not (a single run is never cut).

    The estimate is runs x shakes x L^2 x `site_shake_s`, the seconds per
    site-shake a task measured (with its threads); before any measurement
    (None) the prior `progress.SITE_SHAKE_S` / threads, a CPU figure. Order
    is kept.
    """
    if site_shake_s is None:
        site_shake_s = _progress.SITE_SHAKE_S / max(1, threads)
    out: list[list[RunSpec]] = []
    for group in tasks:
        p = group[0].params
        per_run = p.shakes * p.L * p.L * site_shake_s
        size = max(1, int(budget_s // per_run)) if per_run > 0 else len(group)
        n = -(-len(group) // size)
        bounds = [round(i * len(group) / n) for i in range(n + 1)]
        out.extend(group[a:b] for a, b in zip(bounds, bounds[1:], strict=False))
    return out


def _measured_cost(group: list[RunSpec], outcomes: list[dict[str, Any]]) -> float | None:
    """Seconds per site-shake of one finished task: its wall time (the last
    run's `wall_s`, counted from the task's start) over the site-shakes it
    simulated; None when nothing ran or the task failed (a batch that failed
    ran its runs again alone, which says nothing of a batch's speed)."""
    if any("error" in o or "batch_error" in o for o in outcomes):
        return None
    work = sum(r.params.shakes * r.params.L ** 2
               for r, o in zip(group, outcomes, strict=True) if o.get("status") != "exists")
    wall = max((float(o.get("wall_s", 0.0)) for o in outcomes), default=0.0)
    return wall / work if work > 0 and wall > 0 else None


def _merge_held(held: list[tuple[int, list[RunSpec]]]) -> list[list[RunSpec]]:
    """The held pieces put back together by the group they were cut from."""
    groups: dict[int, list[RunSpec]] = {}
    for i, runs in held:
        groups.setdefault(i, []).extend(runs)
    return list(groups.values())


def _quietly(fn: Any, *args: Any) -> None:
    with contextlib.suppress(Exception):
        fn(*args)


def _dashboard(client: Any) -> str | None:
    """The scheduler's dashboard address, if it serves one: its HTTP port
    answers 404 unless bokeh is installed where the scheduler runs."""
    with contextlib.suppress(Exception):
        if client.scheduler_info().get("services", {}).get("dashboard") and \
                client.run_on_scheduler(_has_bokeh):
            return client.dashboard_link
    return None


def _has_bokeh() -> bool:
    """Run on the scheduler: whether it can draw the dashboard."""
    import importlib.util

    return importlib.util.find_spec("bokeh") is not None


def _slots(client: Any, batch: int | str, note: Callable[[str], None]) -> int:
    """How many tasks the cluster runs at once (its workers), for "auto" batching.

    When the scheduler does not say (or has no worker yet), one slot is assumed,
    and with "auto" batching the driver says so, once: the batches are then as
    large as "auto" allows, and the work may spread over fewer workers than
    there are.
    """
    info = _workers(client)
    n = len(info) if info is not None else 0
    if n < 1 and batch == "auto":
        why = ("cannot read the scheduler's worker count" if info is None else
               "the scheduler has no worker yet")
        note(f"tiheap sweep: {why}; \"auto\" batching assumes one worker slot (large "
             f"batches, possibly fewer tasks than workers; set [run] batch to choose)")
    return max(1, n)


def _workers(client: Any) -> dict | None:
    """The scheduler's view of its workers, or None if it cannot be read."""
    try:
        return client.scheduler_info()["workers"]
    except Exception:
        return None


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


def local_cluster(n_workers: int) -> Any:
    """The embedded cluster: `n_workers` single-threaded, spawned worker processes.

    Call inside ``dask.config.set(DASK_CONFIG)`` (run_sweep does) so that
    workers are spawned, also when the nanny restarts one. No dashboard; the
    scheduler's HTTP endpoint takes a free local port (by default it tries
    8787 and warns when another cluster holds it).
    """
    from distributed import LocalCluster

    return LocalCluster(n_workers=n_workers, threads_per_worker=1, processes=True,
                        env=dict(WORKER_ENV), dashboard_address=None,
                        scheduler_kwargs={"dashboard_address": "127.0.0.1:0"},
                        silence_logs=logging.ERROR)


def client_kwargs(scheduler: str | os.PathLike[str]) -> dict[str, Any]:
    """The `distributed.Client` keywords for a scheduler named by text: the
    one rule of every command that takes ``--scheduler``.

    An existing file is a scheduler file (as ``dask scheduler
    --scheduler-file`` and dask-jobqueue's ``write_scheduler_file`` write
    them), whatever its name; otherwise text with ``://`` or of the form
    ``host:port`` is an address. Anything else is a `UserError`. A timeout of
    30 s applies to connecting.
    """
    text = os.fspath(scheduler).strip()
    if text and Path(text).is_file():
        return {"scheduler_file": text, "timeout": "30s"}
    host, _, port = text.rpartition(":")
    if "://" in text or (host and port.isdigit()):
        return {"address": text, "timeout": "30s"}
    raise UserError(f"scheduler {text!r} is neither an address (tcp://host:8786) nor an "
                    f"existing scheduler file")


def _client(stack: contextlib.ExitStack, scheduler: Any, workers: int | None,
            n_runs: int) -> Any:
    """A Client on the embedded cluster or on the one `scheduler` names."""
    from distributed import Client
    from distributed.deploy import Cluster

    if scheduler is None:
        n = workers or max(1, min(os.cpu_count() or 1, n_runs))
        cluster = stack.enter_context(local_cluster(n))
        return stack.enter_context(Client(cluster))
    if isinstance(scheduler, Client):
        return scheduler
    if isinstance(scheduler, Cluster):
        return stack.enter_context(Client(scheduler))
    kwargs = client_kwargs(scheduler)
    try:
        return stack.enter_context(Client(**kwargs))
    except OSError as e:
        raise UserError(f"cannot connect to the dask scheduler {scheduler}: {e}") from None


def _warn_threads(client: Any, note: Any) -> None:
    """Taichi is not thread-safe: tasks are serialised per process (see task),
    so workers with several threads waste them. Say so once."""
    info = _workers(client)
    if info is None:
        return
    if not info:
        note("tiheap sweep: no workers connected yet; tasks wait for them")
    elif any(w.get("nthreads", 1) > 1 for w in info.values()):
        note("tiheap sweep: some workers have several threads; runs are serialised per "
             "process (Taichi is not thread-safe): start workers with --nthreads 1")
