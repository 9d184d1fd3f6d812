"""Batched replicas: R runs that differ only in seed, gamma, nbar or delta,
advanced together in one State so that every kernel launch serves all of
them (the per-launch overhead is paid once, not R times).

Each replica gives bit for bit the records and density of the same run done
alone: every random number is a hash of (seed, shake, site, bounce, packet),
replicas never read each other's sites, a replica whose flight has ended is
skipped until the next shake, and each replica's avalanche stops at its own
convergence.

The loop itself (guards, records, observers, callbacks, the state pool) is
`tiheap.simulation.ShakeLoop`'s; a Batch is its R-replica view, as a
`Simulation` is its one-replica view.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Iterable, Sequence

import numpy as np

from .callbacks import Callback
from .errors import ParameterError
from .observers import Observer
from .params import Params
from .records import ShakeRecord
from .simulation import ShakeLoop

#: What may differ between the replicas of one batch.
REPLICA_FIELDS = ("seed", "gamma", "nbar", "delta")


def _shared(p: Params) -> dict:
    """The parameters every replica of a batch must have in common."""
    return {k: v for k, v in p.to_dict(full=True).items() if k not in REPLICA_FIELDS}


def batch_key(p: Params) -> tuple:
    """Runs with equal keys can share a batch: everything but REPLICA_FIELDS."""
    return tuple(sorted(_shared(p).items()))


def check_batchable(params: Sequence[Params]) -> None:
    """Raise ParameterError unless the runs differ only in REPLICA_FIELDS."""
    if not params:
        raise ParameterError("a batch needs at least one run")
    first = _shared(params[0])
    for n, p in enumerate(params[1:], start=1):
        diff = sorted(k for k, v in _shared(p).items() if v != first[k])
        if diff:
            raise ParameterError(
                f"run {n} of the batch differs from run 0 in {', '.join(diff)}; the runs "
                f"of one batch may differ only in {', '.join(REPLICA_FIELDS)}")


class Batch(ShakeLoop):
    """R runs advanced together; `records[r]` are replica r's ShakeRecords.

    The R-replica view of the shake loop (`tiheap.simulation.ShakeLoop`, which
    a `Simulation` views with R = 1): callbacks and observers are attached as
    to a `Simulation`, and callbacks are called on their schedules with
    (batch, the list of the replicas' records of that shake). Starts Taichi on
    the CPU if nothing started it yet.
    """

    def __init__(self, params: Sequence[Params], callbacks: Iterable[Callback] = (),
                 observe_every: int | None = None,
                 observers: Iterable[Observer] = ()) -> None:
        params = tuple(params)
        check_batchable(params)
        self.params = params
        self.R = len(params)
        super().__init__(params, callbacks, observe_every, observers)

    @property
    def records(self) -> list[list[ShakeRecord]]:
        """Each replica's records of shakes 0..k."""
        return self._records

    @property
    def record(self) -> list[ShakeRecord]:
        """The latest record of each replica."""
        return [r[-1] for r in self._records]

    @property
    def mass0(self) -> np.ndarray:
        """Each replica's initial mass in quanta."""
        return self._mass0

    def density(self) -> np.ndarray:
        """Densities in grains, shape (R, L, L)."""
        return self.state.n_numpy()

    def shake(self) -> list[ShakeRecord]:
        """One shake of every replica; returns their records."""
        return self._shake()

    def run(self, shakes: int | None = None,
            on_shake: Callable[[Batch, int], None] | None = None) -> list[list[ShakeRecord]]:
        """Advance to shake `shakes` (default: params.shakes), calling callbacks.

        `on_shake(batch, k)`, called at k = 0 and after every shake, is the older
        form of a callback and deprecated: attach a `Callback` instead."""
        last = self.params[0].shakes if shakes is None else shakes
        callbacks = list(self.callbacks)
        if on_shake is not None:
            warnings.warn("Batch.run(on_shake=...) is deprecated; attach a tiheap.callbacks."
                          "Callback (Batch(params, callbacks) or add_callback)",
                          DeprecationWarning, stacklevel=2)
            callbacks.append(_OnShake(on_shake))
        self._drive(last, callbacks)
        return self.records


class _OnShake(Callback):
    """A deprecated `on_shake(batch, k)` function as a callback of every shake."""

    def __init__(self, fn: Callable[[Batch, int], None]) -> None:
        self.fn = fn

    def __call__(self, batch: Batch, records: list[ShakeRecord]) -> None:
        self.fn(batch, batch.k)
