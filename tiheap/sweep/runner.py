"""Run every point of a sweep on Dask distributed, resumably.

The driver (this module) parses the spec, prepares the store, submits one
task per run that is not complete yet, or per batch of compatible small runs
(see `grouping`), and follows them with one progress bar. Workers compute
and write their own groups (see `task` and `store`), so the driver holds no
results and can be killed at any time: running the same
command again skips what is complete and redoes the rest.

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
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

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
              workers: int | None = None, scheduler: Any = None, progress: bool = True,
              retries: int = 1, verify: bool = False) -> SweepResult:
    """Run the sweep described by `spec_path` into a zarr store; resumable.

    `store` defaults to ``<spec stem>.zarr`` beside the spec. `workers` is the
    size of the embedded LocalCluster (default: one per core, at most one per
    run). `scheduler` is an address (``tcp://host:8786``), a scheduler JSON
    file, or a `distributed.Client`/cluster object, and replaces the embedded
    cluster. A failed run is resubmitted `retries` times, then listed in
    `SweepResult.failed`; bad input raises `UserError` before any work.

    A run is skipped only when its group passes the cheap check against its
    manifest (arrays, shapes, chunk sizes), or with `verify` the full
    checksum check; a group that fails is set aside (`store.set_aside`, never
    deleted) and redone. The store is locked for the whole call (`lock`): a
    second driver on the same store raises `StoreLocked`.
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
    if isinstance(retries, bool) or not isinstance(retries, int) or retries < 0:
        raise UserError(f"retries must be an integer >= 0, got {retries!r}")
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int)
                                or workers < 1):
        raise UserError(f"workers must be a positive integer, got {workers!r}")
    if workers is not None and scheduler is not None:
        raise UserError("workers applies to the embedded local cluster; with a scheduler, "
                        "size the cluster itself (e.g. cluster.scale(N))")

    runs = spec.runs()
    with StoreLock(store_path, "sweep"):
        _store.init_store(store_path, spec.to_dict(), spec.axes, spec.base_params,
                          {r.run_id: r.coords for r in runs})
        result = SweepResult(store=store_path, total=len(runs))
        checks = _store.check_runs(store_path, [r.run_id for r in runs], full=verify)
        for rid, (status, reason) in checks.items():
            if status in (_store.PARTIAL, _store.DAMAGED):
                result.damaged[rid] = (reason, _store.set_aside(store_path, rid, reason))
        result.skipped = [r.run_id for r in runs if checks[r.run_id][0] == _store.COMPLETE]
        todo = [r for r in runs if checks[r.run_id][0] != _store.COMPLETE]
        if todo:
            import dask

            with dask.config.set(DASK_CONFIG):
                _execute(spec, todo, store_path, result, workers, scheduler, progress,
                         retries)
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
             workers: int | None, scheduler: Any, progress: bool, retries: int) -> None:
    from distributed import as_completed
    from tqdm import tqdm

    from .grouping import group_runs
    from .task import run_batch, run_one

    bar = tqdm(total=result.total, initial=len(result.skipped), unit="run", desc="sweep",
               dynamic_ncols=True, file=sys.stderr, disable=not progress, smoothing=0.1)
    token = uuid.uuid4().hex[:8]
    meta: dict[str, tuple[list[RunSpec], int]] = {}

    def note(msg: str) -> None:
        # Above the bar when there is one; else a warning the caller can silence.
        if progress:
            bar.write(msg, file=sys.stderr)
        else:
            logger.warning(msg)

    with contextlib.ExitStack() as stack:
        client = _client(stack, scheduler, workers, len(todo))
        _warn_threads(client, note)

        def submit(group: list[RunSpec], attempt: int):
            key = f"tiheap-{group[0].run_id}-{token}-{attempt}"
            if len(group) > 1:
                key += f"-batch{len(group)}"
            meta[key] = (group, attempt)
            ks = spec.snapshots.ks(group[0].params.shakes)
            if len(group) == 1:
                run = group[0]
                return client.submit(run_one, run.params.to_dict(), run.run_id,
                                     str(store_path), ks, spec.arch, spec.threads, run.coords,
                                     key=key, pure=False, retries=0)
            runs = [{"params": r.params.to_dict(), "run_id": r.run_id, "coords": r.coords}
                    for r in group]
            return client.submit(run_batch, runs, str(store_path), ks, spec.arch,
                                 spec.threads, key=key, pure=False,
                                 retries=0)

        def failed(run: RunSpec, attempt: int, error: str, tb: str) -> None:
            if attempt <= retries:
                note(f"tiheap sweep: {run.run_id} failed ({error}); retrying")
                pending.add(submit([run], attempt + 1))  # a retry runs alone
            else:
                result.failed.append(RunFailure(run.run_id, run.coords, error, attempt, tb))
                bar.update(1)
                bar.set_postfix(failed=len(result.failed))

        # Tasks run one at a time per worker process (see task), whatever its
        # thread count: the worker count is what "auto" fills.
        tasks = group_runs(todo, spec.batch, max(1, len(_workers(client) or {})))
        pending = as_completed([submit(g, 1) for g in tasks])
        try:
            for fut in pending:
                group, attempt = meta.pop(fut.key)
                if fut.status == "finished":
                    outcomes = fut.result()
                    outcomes = outcomes if len(group) > 1 else [outcomes]
                    for run, out in zip(group, outcomes, strict=True):
                        if "error" in out:
                            failed(run, attempt, out["error"], out.get("traceback", ""))
                        else:
                            result.done.append(run.run_id)
                            result.summaries[run.run_id] = out
                            bar.update(1)
                else:
                    error, tb = _describe(fut)
                    for run in group:
                        failed(run, attempt, error, tb)
                fut.release()
        except BaseException:
            # Ctrl-C or a lost scheduler: cancel what is queued; what finished
            # is in the store, and the next invocation resumes from there.
            with contextlib.suppress(Exception):
                client.cancel(list(pending.futures))
            raise
        finally:
            bar.close()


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
    text = str(scheduler)
    try:
        if Path(text).is_file():
            return stack.enter_context(Client(scheduler_file=text, timeout="30s"))
        if "://" in text or ":" in text:
            return stack.enter_context(Client(text, timeout="30s"))
    except OSError as e:
        raise UserError(f"cannot connect to the dask scheduler {text}: {e}") from None
    raise UserError(f"scheduler {text!r} is neither an address (tcp://host:8786) nor an "
                    f"existing scheduler file")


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
