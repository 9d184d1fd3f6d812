"""The callback protocol of the shake loop: what a writer, a progress bar or a
check implements to be attached to a `Simulation`.

Imports no Taichi (writers and their tests can use it anywhere).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:  # annotations only: the simulation pulls in the kernels
    from .records import ShakeRecord
    from .simulation import Simulation


class Callback:
    """Something called after every `every`-th shake (and once at k = 0).

    Subclasses override any of `start`, `__call__` and `finish`.
    """

    every: int = 1

    def start(self, sim: Simulation) -> None:  # noqa: B027 - optional hook
        pass

    def __call__(self, sim: Simulation, record: ShakeRecord) -> None:  # noqa: B027
        pass

    def finish(self, sim: Simulation) -> None:  # noqa: B027
        pass

    def due(self, k: int, last: int) -> bool:
        return k % self.every == 0 or k == last
