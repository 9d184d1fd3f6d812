"""When something happens during a run: at which shakes k = 0 (the initial
layer), 1, ..., K (the last) a callback is called or a snapshot is kept.

One small set, used by the writers of a single run, by the snapshots of a
sweep's runs and by batches alike:

* `Every(n)`: k = 0, n, 2n, ... and the last shake;
* `AtShakes(ks)`: exactly the shakes listed (those <= K);
* `LogSpaced(m)`: m shakes log-spaced over 1..K, k = 0 included (fewer on a
  short run, where rounding merges neighbours; none for m = 0);
* `AtEnd()`: the last shake only.

`to_dict` gives the form a sweep file writes (``{"every": n}``, ``{"at": [...]}``,
``{"log": m}``) and `from_dict` reads it back. Imports nothing of tiheap.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Any


class Schedule:
    """Which shakes of a run that ends at shake `last` are due."""

    def due(self, k: int, last: int) -> bool:
        raise NotImplementedError

    def ks(self, last: int) -> list[int]:
        """Every due shake of 0..last, sorted."""
        return [k for k in range(int(last) + 1) if self.due(k, last)]

    def to_dict(self) -> dict[str, Any]:
        raise NotImplementedError


def _count(value: Any, what: str, least: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < least:
        raise ValueError(f"{what} must be an integer >= {least}, got {value!r}")
    return value


@dataclass(frozen=True)
class Every(Schedule):
    """k = 0, n, 2n, ... and the last shake."""

    n: int

    def __post_init__(self) -> None:
        _count(self.n, "Every(n)", 1)

    def due(self, k: int, last: int) -> bool:
        return k % self.n == 0 or k == last

    def ks(self, last: int) -> list[int]:
        return sorted(set(range(0, int(last) + 1, self.n)) | {int(last)})

    def to_dict(self) -> dict[str, Any]:
        return {"every": self.n}


@dataclass(frozen=True)
class AtShakes(Schedule):
    """Exactly the shakes listed (sorted, each once; those beyond the last are never due)."""

    shakes: tuple[int, ...]

    def __post_init__(self) -> None:
        for k in self.shakes:
            _count(k, "a shake of AtShakes", 0)
        object.__setattr__(self, "shakes", tuple(sorted(set(self.shakes))))

    def due(self, k: int, last: int) -> bool:
        return k <= last and k in self.shakes

    def ks(self, last: int) -> list[int]:
        return [k for k in self.shakes if k <= last]

    def to_dict(self) -> dict[str, Any]:
        return {"at": list(self.shakes)}


@dataclass(frozen=True)
class LogSpaced(Schedule):
    """k = 0 and m - 1 shakes log-spaced over 1..last (rounded; neighbours that
    round to the same shake merge, so a short run has fewer); m = 0: none."""

    m: int

    def __post_init__(self) -> None:
        _count(self.m, "LogSpaced(m)", 0)

    def due(self, k: int, last: int) -> bool:
        return k in _log_spaced(self.m, int(last))

    def ks(self, last: int) -> list[int]:
        return sorted(_log_spaced(self.m, int(last)))

    def to_dict(self) -> dict[str, Any]:
        return {"log": self.m}


@functools.lru_cache(maxsize=64)
def _log_spaced(m: int, last: int) -> frozenset[int]:
    if m <= 0:
        return frozenset()
    ks = {0}
    if m >= 2 and last >= 1:
        for i in range(m - 1):
            t = i / (m - 2) if m > 2 else 1.0
            ks.add(min(last, max(1, round(last**t))))
    return frozenset(ks)


@dataclass(frozen=True)
class AtEnd(Schedule):
    """The last shake only."""

    def due(self, k: int, last: int) -> bool:
        return k == last

    def ks(self, last: int) -> list[int]:
        return [int(last)]

    def to_dict(self) -> dict[str, Any]:
        return {"end": True}


def from_dict(d: dict[str, Any]) -> Schedule:
    """The schedule of a `to_dict` form (one key: every, at, log or end);
    ValueError for anything else."""
    if not isinstance(d, dict) or len(d) != 1:
        raise ValueError(f"a schedule is one of every, at, log, end; got {d!r}")
    (key, value), = d.items()
    if key == "every":
        return Every(value)
    if key == "at":
        if not isinstance(value, list | tuple):
            raise ValueError(f"at must be a list of shakes, got {value!r}")
        return AtShakes(tuple(value))
    if key == "log":
        return LogSpaced(value)
    if key == "end" and value is True:
        return AtEnd()
    raise ValueError(f"a schedule is one of every, at, log, end; got {d!r}")
