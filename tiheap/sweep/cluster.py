"""The Dask side of a sweep: which cluster runs it, and what the driver reads of it.

By default `connect` starts an embedded `LocalCluster` of single-threaded,
spawned worker processes (`local_cluster`, with `WORKER_ENV` and, around the
whole sweep, `DASK_CONFIG`); `scheduler=` connects to a running cluster
instead: an address such as ``tcp://host:8786`` or a scheduler file, as
dask-jobqueue or ``dask scheduler --scheduler-file`` write (`client_kwargs`
is the one rule for a scheduler named by text), or a `distributed.Client` or
cluster object. The rest reads the scheduler: how many tasks it runs at once
(`slots`), whether its workers waste threads (`warn_threads`), where its
dashboard is (`dashboard`). Nothing here plans tasks or writes the store.
"""

from __future__ import annotations

import contextlib
import logging
import os
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from ..errors import UserError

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


def check_cluster_args(workers: int | None, scheduler: Any) -> None:
    """`UserError` for a bad `workers` or `scheduler` of run_sweep, before any work."""
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int)
                                or workers < 1):
        raise UserError(f"workers must be a positive integer, got {workers!r}")
    if workers is not None and scheduler is not None:
        raise UserError("workers applies to the embedded local cluster; with a scheduler, "
                        "size the cluster itself (e.g. cluster.scale(N))")
    if isinstance(scheduler, str | os.PathLike):
        client_kwargs(scheduler)  # a bad name is bad input: say so before any work


def check_not_spawned_child() -> None:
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


def connect(stack: contextlib.ExitStack, scheduler: Any, workers: int | None,
            n_runs: int) -> Any:
    """A Client on the embedded cluster (`workers` processes; default one per
    core, at most one per run) or on the one `scheduler` names; what it starts
    is closed by `stack`. A Client passed in is used as it is and left open."""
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


def workers_info(client: Any) -> dict | None:
    """The scheduler's view of its workers, or None if it cannot be read."""
    try:
        return client.scheduler_info()["workers"]
    except Exception:
        return None


def slots(client: Any, batch: int | str, note: Callable[[str], None]) -> int:
    """How many tasks the cluster runs at once (its workers), for "auto" batching.

    When the scheduler does not say (or has no worker yet), one slot is assumed,
    and with "auto" batching the driver says so, once: the batches are then as
    large as "auto" allows, and the work may spread over fewer workers than
    there are.
    """
    info = workers_info(client)
    n = len(info) if info is not None else 0
    if n < 1 and batch == "auto":
        why = ("cannot read the scheduler's worker count" if info is None else
               "the scheduler has no worker yet")
        note(f"tiheap sweep: {why}; \"auto\" batching assumes one worker slot (large "
             f"batches, possibly fewer tasks than workers; set [run] batch to choose)")
    return max(1, n)


def warn_threads(client: Any, note: Callable[[str], None]) -> None:
    """Taichi is not thread-safe: tasks are serialised per process (see task),
    so workers with several threads waste them. Say so once."""
    info = workers_info(client)
    if info is None:
        return
    if not info:
        note("tiheap sweep: no workers connected yet; tasks wait for them")
    elif any(w.get("nthreads", 1) > 1 for w in info.values()):
        note("tiheap sweep: some workers have several threads; runs are serialised per "
             "process (Taichi is not thread-safe): start workers with --nthreads 1")


def dashboard(client: Any) -> str | None:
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
