"""Which tasks a sweep submits, and when: batches sized from the cost of a site-shake.

The runs to do are grouped into tasks (`grouping.group_runs`: batches of
compatible small runs). With batch = "auto" on the CPU a task is also cut to
about `BATCH_BUDGET_S` seconds of work, so that a kill loses little, in two
waves (`BatchPlan`): the first task per worker slot is cut at the prior cost
of a site-shake (`tiheap.progress.SITE_SHAKE_S` / threads, measured once on
the development machine), and the rest are held back and cut once one task
has finished, at the speed it measured on the workers (`measured_cost`).
Pure bookkeeping over `RunSpec` lists: no Dask, no store.
"""

from __future__ import annotations

from typing import Any

from .. import progress as _progress
from .grouping import group_runs
from .spec import RunSpec

#: batch = "auto" cuts a batch whose estimated work (runs x shakes x L^2 x
#: the cost of a site-shake) is above this many seconds into nearly equal
#: smaller ones: a killed worker or driver loses at most about this much work
#: per worker (on the CPU; GPU tasks are not cut). Batching still pays at a
#: few runs per task. The cost is the one the first finished task measured on
#: the workers (its wall time, compile included, over its site-shakes): the
#: driver submits one task per worker slot, cut at the prior
#: progress.SITE_SHAKE_S / threads, and cuts the rest once one has finished.
#: Read when a `BatchPlan` is made: set it here (``tiheap.sweep.plan``).
BATCH_BUDGET_S = 180.0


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


def measured_cost(group: list[RunSpec], outcomes: list[dict[str, Any]]) -> float | None:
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


class BatchPlan:
    """The tasks of the runs `todo`: `first` to submit now, the rest on `after`.

    `batch` and `arch` as in the spec's [run]; `slots`: how many tasks the
    cluster runs at once. Without "auto" batching on the CPU every task is in
    `first`. With it, `first` holds one piece per slot cut at the prior cost,
    and the other pieces are held until a task of the first wave finishes
    (`after`).
    """

    def __init__(self, todo: list[RunSpec], batch: int | str, arch: str | None,
                 threads: int | None, slots: int, budget_s: float | None = None) -> None:
        self.threads = threads or 1
        self.budget_s = BATCH_BUDGET_S if budget_s is None else budget_s
        tasks = group_runs(todo, batch, slots, arch=arch)
        #: (index of the group it was cut from, runs): cut again when measured.
        self.held: list[tuple[int, list[RunSpec]]] = []
        if batch == "auto" and arch == "cpu":
            pieces = [(i, g) for i, group in enumerate(tasks)
                      for g in bound_batches([group], self.budget_s, self.threads)]
            tasks, self.held = [g for _, g in pieces[:slots]], pieces[slots:]
        self.first: list[list[RunSpec]] = tasks
        #: How many tasks the plan holds at the start (the held ones may be cut
        #: into more or fewer once measured).
        self.n_tasks = len(self.first) + len(self.held)

    def after(self, group: list[RunSpec], outcomes: list[dict[str, Any]] | None,
              idle: bool) -> list[list[RunSpec]]:
        """The tasks to submit now that the task of `group` has finished.

        `outcomes`: its runs' outcomes (None when the task failed as a whole);
        `idle`: nothing else is pending. A measured speed cuts everything held
        at it; with none, an idle cluster gets everything held cut at the
        prior, and otherwise this slot gets the next prior-cut piece, so that
        none idles. Nothing once the held pieces are out.
        """
        if not self.held:
            return []
        cost = measured_cost(group, outcomes) if outcomes is not None else None
        if cost is not None or idle:
            cut = bound_batches(_merge_held(self.held), self.budget_s, self.threads,
                                site_shake_s=cost)
            self.held.clear()
            return cut
        return [self.held.pop(0)[1]]


def _merge_held(held: list[tuple[int, list[RunSpec]]]) -> list[list[RunSpec]]:
    """The held pieces put back together by the group they were cut from."""
    groups: dict[int, list[RunSpec]] = {}
    for i, runs in held:
        groups.setdefault(i, []).extend(runs)
    return list(groups.values())
