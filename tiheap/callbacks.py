"""The callback protocol of the shake loop: what a writer, a progress bar or a
check implements to be attached to a `Simulation` or a `Batch`. (What adds
columns to the record is an observer instead: `tiheap.observers`.)

Imports no Taichi (writers and their tests can use it anywhere).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, Protocol

from .schedules import Every, Schedule

if TYPE_CHECKING:  # annotations only
    from .records import ShakeRecord


class Loop(Protocol):
    """What a callback is handed: a `tiheap.simulation.Simulation` (one run) or a
    `tiheap.batch.Batch` (R replicas), the two views of the shake loop.

    Named by this protocol rather than imported: the loop imports this module
    (no import cycle, TYPE_CHECKING blocks included; scripts/import_graph.py).
    """

    k: int  # the shake just done (0: the initial layer)
    params: Any  # Params of a Simulation; a tuple of them for a Batch

    def density(self) -> Any:  # grains: (L, L) for a Simulation, (R, L, L) for a Batch
        ...


class Callback:
    """Something called at the shakes its `schedule` says (default: every shake,
    k = 0 included; see `tiheap.schedules`).

    Subclasses override any of `start`, `__call__` and `finish`. Attached to a
    `Batch`, `__call__` gets the batch and the list of its replicas' records.
    """

    schedule: Schedule = Every(1)

    def start(self, sim: Loop) -> None:  # noqa: B027 - optional hook
        pass

    def __call__(self, sim: Loop, record: ShakeRecord) -> None:  # noqa: B027
        pass

    def finish(self, sim: Loop) -> None:  # noqa: B027
        pass

    def due(self, k: int, last: int) -> bool:
        return self.schedule.due(k, last)

    @property
    def every(self) -> int | None:
        """The older spelling of ``schedule = Every(n)``: n, or None for another schedule."""
        return self.schedule.n if isinstance(self.schedule, Every) else None

    @every.setter
    def every(self, n: int) -> None:
        self.schedule = Every(int(n))
