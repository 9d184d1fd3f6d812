"""Observers: plug-ins that add columns to the record of a shake.

An observer owns some columns of the record (and so of series.csv and the
sweep store). At the shakes its schedule says, the shake loop calls it with
each replica's density after the shake, in mass quanta (an exact (L, L)
int32 array; `tiheap.params.QUANTA_PER_GRAIN` quanta to a grain), the shake
k and the replica's `Params`; it returns a dict of its columns. In the other
shakes its columns are MISSING: None in the record, an empty cell in
series.csv (pandas reads NaN), NaN in the sweep store. An observer reads the
density and writes nothing back, so no other column and no bit of the state
depends on it.

Every run has the default observer, `CoarseningObserver` (the heap census
and S(q), docs/coarsening.md), on `Every(observe_every)`; more are attached
with ``Simulation(params, observers=[...])`` or ``Batch(params,
observers=[...])``. A sketch (the README has it whole)::

    class LargestHeap(Observer):
        columns = ("largest_heap",)
        schedule = Every(5)

        def __call__(self, quanta, k, params):
            return {"largest_heap": float(heap_census(quanta).heap_masses.max(initial=0.0))}

The schedule is a `tiheap.schedules` one, read without the run's end: a
record must not depend on where the run stops (a resumed run may stop later
than the first part meant to, and its series must still be the one an
uninterrupted run writes). So `Every(n)` is due at k = 0, n, 2n, ... only
(not also at the last shake, as for a callback), `AtShakes` at its shakes;
`LogSpaced` and `AtEnd` depend on the end and are refused.

Imports no Taichi; the default observer imports SciPy when first called.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from .records import MISSING, OBSERVABLE_COLUMNS, REQUIRED_COLUMNS, Value
from .schedules import AtShakes, Every, Schedule

if TYPE_CHECKING:  # annotations only
    from .params import Params

__all__ = ["CoarseningObserver", "Observer", "check_observers", "observe_columns"]


class Observer:
    """A plug-in that computes `columns` at the shakes of its `schedule`.

    Subclasses set `columns` (names for series.csv: identifiers, none of the
    core columns) and `schedule` (default: every shake), and override
    `__call__`, which returns a dict with a value per column (a column left
    out is MISSING for that shake; a NumPy scalar becomes a Python number).
    """

    columns: tuple[str, ...] = ()
    schedule: Schedule = Every(1)

    def __call__(self, quanta: np.ndarray, k: int, params: Params | None) -> Mapping[str, Any]:
        raise NotImplementedError

    def due(self, k: int) -> bool:
        """Whether shake k is observed (its schedule, without the run's end)."""
        s = self.schedule
        if isinstance(s, Every):
            return k % s.n == 0
        if isinstance(s, AtShakes):
            return k in s.shakes
        raise TypeError(f"{type(self).__name__}: an observer's schedule is Every or "
                        f"AtShakes, not {s!r} (a record must not depend on where the run "
                        f"ends)")

    def observe(self, quanta: np.ndarray, k: int, params: Params | None) -> dict[str, Value]:
        """Its columns at shake k: the values `__call__` returns, checked."""
        got = dict(self(quanta, k, params))
        extra = sorted(set(got) - set(self.columns))
        if extra:
            raise ValueError(f"{type(self).__name__} returned {', '.join(extra)}, not among "
                             f"its columns {list(self.columns)}")
        return {c: _plain(got.get(c, MISSING)) for c in self.columns}

    def skipped(self) -> dict[str, Value]:
        """Its columns in a shake it does not observe: all MISSING."""
        return dict.fromkeys(self.columns, MISSING)


def _plain(v: Any) -> Value:
    """A Python int or float (series.csv writes repr), or MISSING."""
    if v is None:
        return MISSING
    if isinstance(v, np.generic):
        v = v.item()
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise TypeError(f"an observer's value must be a number or None, got {v!r}")
    return v


class CoarseningObserver(Observer):
    """The default observer: heaps, mean_heap_mass, gas_fraction, q1
    (`tiheap.analysis.fields.shake_observables`, docs/coarsening.md), after the
    shakes k with k % every == 0; every = 0: never (the columns stay, empty)."""

    columns = OBSERVABLE_COLUMNS

    def __init__(self, every: int) -> None:
        self.every = every
        self.schedule = Every(every) if every > 0 else AtShakes(())

    def __call__(self, quanta: np.ndarray, k: int, params: Params | None) -> Mapping[str, Any]:
        from .analysis.fields import shake_observables  # SciPy (~0.3 s), when first due

        return shake_observables(quanta)


def check_observers(observers: Sequence[Observer]) -> None:
    """ValueError unless every column is a new identifier, owned by one observer,
    and every schedule is one an observer can have."""
    seen: dict[str, str] = {}
    for o in observers:
        name = type(o).__name__
        o.due(0)  # refuses a schedule that depends on the run's end
        for c in o.columns:
            if not isinstance(c, str) or not c.isidentifier():
                raise ValueError(f"{name}: a column name is an identifier, got {c!r}")
            if c in REQUIRED_COLUMNS or c == "observed":
                raise ValueError(f"{name}: column {c!r} is one of the record's own")
            if c in seen:
                raise ValueError(f"{name}: column {c!r} is {seen[c]}'s already")
            seen[c] = name


def observe_columns(observers: Iterable[Observer], k: int, quanta, params: Sequence) -> list[dict]:
    """The observer columns of shake k of every replica, in the observers' order.

    `quanta()` gives the (R, L, L) density quanta; it is called only when some
    observer is due. `params[r]` is replica r's Params (None when not known)."""
    observers = list(observers)
    due = [o.due(k) for o in observers]
    R = len(params)
    if not any(due):
        return [{c: v for o in observers for c, v in o.skipped().items()} for _ in range(R)]
    nq = quanta()
    out = []
    for r in range(R):
        cols: dict[str, Value] = {}
        for o, d in zip(observers, due, strict=True):
            cols.update(o.observe(nq[r], k, params[r]) if d else o.skipped())
        out.append(cols)
    return out
