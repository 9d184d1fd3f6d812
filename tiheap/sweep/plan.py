"""Which tasks a sweep submits, and when: pieces cut by estimated cost, costliest first.

Every run has an estimated cost (`tiheap.progress.CostModel`: it grows with
gamma, nbar, L, K and the avalanche's sweeps), which starts at the prior and
is refitted from every task that finishes. With batch = "auto" on the CPU
the runs of each group of compatible runs (`grouping`: those that may share
a `Batch`) are cut into pieces of about equal estimated cost, about
`PIECES_PER_SLOT` per worker slot (fewer where pieces would cost less than
`MIN_PIECE_TASKS` task starts, never fewer than the slots) and none over
`TASK_BUDGET_S` (a kill loses little), with the same number of replicas in each piece of a group
(a new lattice shape costs each worker a compilation). The driver submits
one piece per free slot, the costliest first (longest-processing-time
order), and holds the rest; each time a task finishes, the model is refitted
and the held runs are cut again at it, into at least as many pieces as there
are free slots. A task that runs over its estimate is never given more work:
held work goes only to free slots.

Without "auto" (an explicit batch size, or a GPU arch) the tasks are
`grouping.group_runs`', all submitted at once, costliest first.

The same model gives the ETA (`BatchPlan.eta`): the running tasks' remaining
estimated time, corrected by their reported progress, then the held pieces
placed costliest first on the slot that frees first. Pure bookkeeping over
`RunSpec` lists: no Dask, no store.
"""

from __future__ import annotations

import heapq
import math
import sys
import types
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from ..batch import batch_key
from ..progress.model import CostModel, TaskMeasurement, measurement_of
from .grouping import AUTO_BATCH_MAX_L, AUTO_BATCH_MAX_R, group_runs, max_batch
from .spec import RunSpec

__all__ = ["MIN_PIECE_TASKS", "PIECES_PER_SLOT", "TASK_BUDGET_S", "BatchPlan", "Running",
           "cut_by_cost", "measurement"]

#: "auto" cuts the work into about this many pieces per worker slot: enough
#: that the last wave is short, few enough that a task's start and a batch's
#: savings still count.
PIECES_PER_SLOT = 4
#: ... but no piece of fewer seconds than this many times a task's own start
#: cost (`CostModel.task_s`), where there is work enough for one per slot: a
#: sweep of small runs stays in batches, which pay there most.
MIN_PIECE_TASKS = 10.0
#: "auto" on the CPU: no piece is estimated at more than this many seconds,
#: so that a killed worker or driver loses at most about this much per worker.
TASK_BUDGET_S = 180.0


#: Names that are gone, and what to use instead: reading or setting one here
#: or in `runner` is an AttributeError saying so (#28: setting
#: runner.BATCH_BUDGET_S used to change nothing, silently).
REMOVED = {
    "BATCH_BUDGET_S": "tiheap.sweep.plan.TASK_BUDGET_S (the most estimated seconds of a "
                      "task with \"auto\" batching on the CPU)",
    "bound_batches": "tiheap.sweep.plan.BatchPlan (tasks cut by estimated cost)",
    "measured_cost": "tiheap.sweep.plan.measurement and tiheap.progress.CostModel",
}


class GuardedModule(types.ModuleType):
    """A module whose `REMOVED` names raise AttributeError on reading and on
    setting, naming what replaces them."""

    def __getattr__(self, name: str) -> Any:
        removed = self.__dict__.get("REMOVED", {})
        if name in removed:
            raise AttributeError(f"{self.__name__}.{name} was removed; use {removed[name]}")
        raise AttributeError(f"module {self.__name__!r} has no attribute {name!r}")

    def __setattr__(self, name: str, value: Any) -> None:
        removed = self.__dict__.get("REMOVED", {})
        if name in removed:
            raise AttributeError(f"{self.__name__}.{name} was removed, so setting it would "
                                 f"change nothing; use {removed[name]}")
        super().__setattr__(name, value)


sys.modules[__name__].__class__ = GuardedModule


def cut_by_cost(runs: Sequence[RunSpec], pieces: int, size: int,
                cost: dict[str, float]) -> list[list[RunSpec]]:
    """`runs` (one group of compatible runs) in `pieces` pieces of at most
    `size` runs, of about equal cost: runs costliest first, each into the
    cheapest piece that has room. Pieces come costliest first; a piece keeps
    its runs in the sweep's order."""
    pieces = max(1, min(pieces, len(runs)))
    size = max(size, -(-len(runs) // pieces))
    order = {r.run_id: i for i, r in enumerate(runs)}
    bins: list[list[RunSpec]] = [[] for _ in range(pieces)]
    load = [0.0] * pieces
    for run in sorted(runs, key=lambda r: (-cost[r.run_id], order[r.run_id])):
        i = min((i for i in range(pieces) if len(bins[i]) < size), key=lambda i: load[i])
        bins[i].append(run)
        load[i] += cost[run.run_id]
    done = [(sorted(b, key=lambda r: order[r.run_id]), c)
            for b, c in zip(bins, load, strict=True) if b]
    done.sort(key=lambda bc: -bc[1])
    return [b for b, _ in done]


def measurement(group: Sequence[RunSpec], outcomes: Sequence[dict[str, Any]] | None
                ) -> TaskMeasurement | None:
    """What a finished task measured, for the cost model; None when it failed
    or ran nothing (a batch that failed ran its runs again alone, which says
    nothing of a batch's cost)."""
    if not outcomes or any("error" in o or "batch_error" in o for o in outcomes):
        return None
    ran = [(r, o) for r, o in zip(group, outcomes, strict=True)
           if o.get("status") != "exists" and "cost" in o]
    if not ran:
        return None
    first = ran[0][1]["cost"]
    runs = tuple(measurement_of(r.params, o["cost"]["steps"], o["cost"]["sweeps"])
                 for r, o in ran)
    wall = max(float(o.get("wall_s", 0.0)) for _, o in ran)
    return TaskMeasurement(runs, tuple(first["shake_wall"]), wall, bool(first["compiled"]))


@dataclass
class Running:
    """A task in flight, as the ETA sees it: its runs, the seconds since it
    started (None: queued, not started), the fraction of its run-shakes it
    reported done, and the fraction per second its reports show over the
    `span` seconds between its first and last (None: not yet)."""

    group: list[RunSpec]
    elapsed: float | None = None
    fraction: float = 0.0
    rate: float | None = None
    span: float = 0.0


class BatchPlan:
    """The tasks of the runs `todo`: `first` to submit now, the rest on `after`.

    `batch`, `arch` and `threads` as in the spec's [run]; `slots`: how many
    tasks the cluster runs at once; `model`: the cost model (default: the
    prior for `threads`); `budget_s`: the most estimated seconds of a piece
    (default `TASK_BUDGET_S`).
    """

    def __init__(self, todo: list[RunSpec], batch: int | str, arch: str | None,
                 threads: int | None, slots: int, budget_s: float | None = None,
                 model: CostModel | None = None) -> None:
        self.model = model if model is not None else CostModel.prior(threads)
        self.slots = max(1, int(slots))
        self.budget_s = TASK_BUDGET_S if budget_s is None else float(budget_s)
        self.auto = batch == "auto" and arch == "cpu"
        self.arch = arch
        #: Tasks started per lattice shape (L, R): the first `slots` compile.
        self._shape_tasks: dict[tuple[int, int], int] = {}
        #: Estimated seconds of each task submitted, by the id of its first run.
        self.estimates: dict[str, float] = {}
        #: What the task `after` was last told of measured (None: nothing).
        self.last_measurement: TaskMeasurement | None = None
        #: The running tasks' speed over the model's as last seen in their
        #: reports: the ETA's guess while no running task has reported a rate
        #: yet (just after a wave of tasks started).
        self._speed = 1.0
        if self.auto:
            self._groups: dict[tuple, list[RunSpec]] = {}
            for run in todo:
                self._groups.setdefault(batch_key(run.params), []).append(run)
            self._size = self._sizes()
            self.held: list[list[RunSpec]] = self._cut()
            self.first = self.take(self.slots)
        else:
            tasks = group_runs(todo, batch, self.slots, arch=arch)
            self.held = []
            self.first = sorted(tasks, key=lambda t: -self.piece_cost(t))
            for t in self.first:
                self._note_submitted(t)
        #: How many tasks the plan holds at the start (the held ones may be cut
        #: into more or fewer as the model learns).
        self.n_tasks = len(self.first) + len(self.held)

    # ---- estimates --------------------------------------------------------
    def piece_cost(self, runs: Sequence[RunSpec], started: bool = False) -> float:
        """Estimated seconds of a task of `runs`, a compilation included where
        its shape has not yet run on every slot (`started`: it is counted)."""
        if not runs:
            return 0.0
        shape = (runs[0].params.L, len(runs))
        seen = self._shape_tasks.get(shape, 0) - (1 if started else 0)
        return self.model.task_cost([r.params for r in runs], compiles=seen < self.slots)

    def total_cost(self) -> float:
        """Estimated seconds of all the work held (not yet submitted)."""
        return sum(self.piece_cost(p) for p in self.held)

    def _run_costs(self, runs: Sequence[RunSpec]) -> dict[str, float]:
        return {r.run_id: self.model.run_s(r.params) for r in runs}

    # ---- cutting ------------------------------------------------------------
    def _sizes(self) -> dict[tuple, int]:
        """Runs per piece of each group: its share of the estimated work over
        `slots * PIECES_PER_SLOT` pieces, within the budget and the batch caps."""
        costs = {k: sum(self.model.run_s(r.params) for r in g) for k, g in self._groups.items()}
        total = sum(costs.values())
        target = max(total / (self.slots * PIECES_PER_SLOT), MIN_PIECE_TASKS * self.model.task_s)
        target = min(self.budget_s, target, total / self.slots)
        sizes = {}
        for key, members in self._groups.items():
            L = members[0].params.L
            cap = 1 if L > AUTO_BATCH_MAX_L else min(AUTO_BATCH_MAX_R, max_batch(L, self.arch))
            n = max(1, round(costs[key] / target)) if target > 0 else 1
            sizes[key] = max(1, min(cap, math.ceil(len(members) / n)))
        return sizes

    def _cut(self, free: int = 0) -> list[list[RunSpec]]:
        """The held runs of every group cut at the current model, costliest
        piece first; at least `free` pieces where there are enough runs."""
        pieces: list[list[RunSpec]] = []
        for key, members in self._groups.items():
            if not members:
                continue
            size = self._size[key]
            pieces.extend(cut_by_cost(members, math.ceil(len(members) / size), size,
                                      self._run_costs(members)))
        while len(pieces) < free:
            big = max(pieces, key=len, default=None)
            if big is None or len(big) < 2:
                break
            pieces.remove(big)
            pieces.extend(cut_by_cost(big, 2, len(big), self._run_costs(big)))
        pieces.sort(key=lambda p: -self.piece_cost(p))
        return pieces

    def take(self, free: int) -> list[list[RunSpec]]:
        """Up to `free` held pieces to submit now, the costliest first."""
        if free <= 0 or not self.held:
            return []
        if self.auto:
            self.held = self._cut(free)
        out, self.held = self.held[:free], self.held[free:]
        for piece in out:
            ids = {r.run_id for r in piece}
            for key, members in self._groups.items():
                self._groups[key] = [r for r in members if r.run_id not in ids]
            self._note_submitted(piece)
        return out

    def _note_submitted(self, piece: list[RunSpec]) -> None:
        self.estimates[piece[0].run_id] = self.piece_cost(piece)
        shape = (piece[0].params.L, len(piece))
        self._shape_tasks[shape] = self._shape_tasks.get(shape, 0) + 1

    def after(self, group: list[RunSpec], outcomes: list[dict[str, Any]] | None,
              free: int) -> list[list[RunSpec]]:
        """The tasks to submit now that the task of `group` has finished:
        its measurement refits the model (None: the task failed as a whole),
        and the held runs are cut again at it for the `free` slots."""
        m = measurement(group, outcomes)
        self.last_measurement = m
        if m is not None:
            self.model.refit(m)
        return self.take(free)

    # ---- the ETA --------------------------------------------------------------
    def remaining(self, task: Running) -> float:
        """Estimated seconds left of a task in flight."""
        return self._remaining(task)[0]

    def _remaining(self, task: Running) -> tuple[float, float | None, float]:
        """(seconds left of a task in flight; its speed over the model's, from
        its reports, or None; how much that speed is believed, 0-1)."""
        est = self.estimates.get(task.group[0].run_id) or self.piece_cost(task.group, True)
        if task.elapsed is None:
            return est, None, 0.0
        f = min(1.0, max(0.0, task.fraction))
        # The shakes' part of the estimate; the writes come after them, the
        # start (and any compilation) before.
        writes = len(task.group) * self.model.write_s
        shakes_part = max(1e-9, self.model.task_cost([r.params for r in task.group])
                          - self.model.task_s - writes)
        overhead = max(0.0, est - shakes_part - writes)
        if f == 0:  # nothing reported yet: still starting (compiling) or in shake 1
            return shakes_part + writes + max(0.0, overhead - task.elapsed), None, 0.0
        left = (1.0 - f) * shakes_part
        if task.rate is None or task.rate <= 0:
            return left + writes, None, 0.0
        # Its own rate between reports (start and compilation left out), believed
        # more as the reports span more time.
        ratio = min(4.0, max(0.25, 1.0 / (task.rate * shakes_part)))
        w = min(1.0, task.span / 20.0)
        return left * (1.0 + w * (ratio - 1.0)) + writes, ratio, w

    def eta(self, in_flight: Sequence[Running]) -> float:
        """Estimated seconds until the sweep ends: the tasks in flight (running,
        or queued on the cluster), then the held pieces, costliest first, each
        on the slot that frees first."""
        running = [self._remaining(t) for t in in_flight if t.elapsed is not None]
        queued = [self.remaining(t) for t in in_flight if t.elapsed is None]
        # What has not started is estimated at the speed the running tasks show now
        # over the model's (the machine may be busier or quieter than when it was
        # fitted), as far as their reports are believed.
        w = sum(wt for _, r, wt in running if r is not None)
        speed = self._speed
        if w > 0:
            mean = sum(wt * r for _, r, wt in running if r is not None) / w
            speed = speed + min(1.0, w) * (min(3.0, max(1 / 3, mean)) - speed)
            self._speed = speed
        # A running task without a rate yet is also taken at that speed.
        free = [left if r is not None else left * speed for left, r, _ in running]
        free.sort()
        free = free[-self.slots:] if len(free) > self.slots else free
        free += [0.0] * (self.slots - len(free))
        heapq.heapify(free)
        for cost in [*queued, *sorted((self.piece_cost(p) for p in self.held), reverse=True)]:
            heapq.heappush(free, heapq.heappop(free) + speed * cost)
        return max(free) if free else 0.0
