"""The record of one shake and the series.csv schema: what every writer and
reader of a run's series agrees on.

A record has the core columns, measured in every shake (`CORE_COLUMNS`),
and the columns of the observers attached to the run (`tiheap.observers`),
which are MISSING (None) in the shakes an observer skips: an empty cell in
series.csv, NaN in the sweep store and in `open_sweep` / `open_run_dir`.

Imports neither Taichi nor the kernels, so writers, the sweep store and its
reader, and analysis code can use it on any machine.
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import DataError, read_failure

#: An observer column in a shake its observer skipped (empty in series.csv).
MISSING = None
#: What older tiheap wrote in the coarsening columns of the shakes it did not
#: observe (every real value is >= 0): `read_series` reads it as MISSING there.
LEGACY_MISSING = -1

Value = int | float | None


@dataclass(frozen=True, init=False)
class ShakeRecord:
    """Observables and diagnostics after shake k (k = 0: the initial layer).

    `observed` holds the observers' columns in order, MISSING (None) where an
    observer skipped the shake; each is also an attribute (``record.heaps``)
    and a keyword of the constructor (``ShakeRecord(..., heaps=3)``), so
    ``ShakeRecord(**record.as_dict())`` gives the record back.
    """

    k: int
    V: float  # heaplet volume l^3
    l: float  # heaplet length sum n^2 / sum n  # noqa: E741
    mass: float  # total mass in grains
    mass_drift: int  # mass minus initial mass, in quanta (must be 0)
    n_max: float  # largest density
    flight_time: float  # time from launch to the last settling (U0/g)
    flight_steps: int  # RK4 steps taken until every site settled
    bounces: int  # rebounds that redistributed mass, launch included
    hops: int  # packets displaced by >= 1 lattice spacing (a full wrap home counts)
    sweeps: int  # avalanche sweeps until the cutoff was met
    rmax_max: float  # largest hop range met (lattice units)
    wall_s: float  # wall-clock seconds for this shake
    # The observers' columns (tiheap.observers): the default coarsening
    # observer's heaps, mean_heap_mass, gas_fraction, q1 (docs/coarsening.md),
    # then those of any observer the user attached.
    observed: Mapping[str, Value]

    def __init__(self, observed: Mapping[str, Value] | None = None, **values: Value) -> None:
        missing = [f for f in _FIELDS if f not in values]
        if missing:
            raise TypeError(f"ShakeRecord() missing {', '.join(missing)}")
        for f in _FIELDS:
            object.__setattr__(self, f, values.pop(f))
        cols = dict(observed or {})
        clash = sorted(set(cols) & set(values))
        if clash:
            raise TypeError(f"ShakeRecord() got {', '.join(clash)} twice")
        cols.update(values)  # observer columns given as keywords
        object.__setattr__(self, "observed", cols)

    def __getattr__(self, name: str) -> Value:
        # Only called when normal lookup fails: the observer columns.
        cols = self.__dict__.get("observed")
        if cols is not None and not name.startswith("_") and name in cols:
            return cols[name]
        raise AttributeError(f"ShakeRecord has no column {name!r}")

    def __hash__(self) -> int:
        return hash((*(getattr(self, f) for f in _FIELDS), *self.observed.items()))

    def as_dict(self) -> dict[str, Value]:
        """Every column by name (the core ones, wall_s, then the observers')."""
        return {**{f: getattr(self, f) for f in _FIELDS}, **self.observed}


_FIELDS = tuple(f for f in ShakeRecord.__dataclass_fields__ if f != "observed")
#: The columns every record has, in every shake (never MISSING).
CORE_COLUMNS = tuple(f for f in _FIELDS if f != "wall_s")
#: The columns of the default observer (`tiheap.observers.CoarseningObserver`):
#: the heap census and the first moment of S(q) (docs/coarsening.md).
OBSERVABLE_COLUMNS = ("heaps", "mean_heap_mass", "gas_fraction", "q1")
#: Column order of series.csv of a run with the default observer only (an
#: attached observer appends its columns). Wall time is not among them (it
#: goes to timing.csv) so that series.csv is bit-identical between runs that
#: must agree.
SERIES_COLUMNS = CORE_COLUMNS + OBSERVABLE_COLUMNS
#: Columns a row must have a value in (those of timing.csv too); any other
#: column belongs to an observer and may be empty.
REQUIRED_COLUMNS = frozenset(_FIELDS)


def default_observe_every(L: int) -> int:
    """Shakes between coarsening observables by default: every shake where
    they cost at most 5% of a shake, every 2nd below L = 128, where a shake is
    so short that their fixed ~0.5-1 ms is 6-10% of it. Measured with
    scripts/observable_cost.py (CPU, 2 threads, gamma = 10; docs/coarsening.md):
    median cost 4.8% of a shake at L = 128, 2.4% at 512, 4.6% at 4096; 6-10% at
    L = 32 and 64. Not measured on a GPU, where shakes are faster: pass
    observe_every there."""
    return 2 if L < 128 else 1


#: Core columns that hold integers (written as such, int64 in the datasets);
#: the other core columns are floats.
INT_COLUMNS = frozenset(c for c, f in ShakeRecord.__dataclass_fields__.items()
                        if f.type in ("int", int))
#: Columns whose cells are integers in series.csv: the core ones and the heap
#: count (read as an int when the cell is one). An observer column may be
#: MISSING, so the datasets hold it as float64 (NaN where missing); a column
#: this tiheap does not know is read as a float.
_INT_CELLS = INT_COLUMNS | {"heaps"}


def column_array(column: str, values: Iterable[Value]) -> np.ndarray:
    """One series column as the store and the datasets hold it: an integer core
    column (`INT_COLUMNS`) as int64, any other as float64 with NaN for MISSING
    (a shake its observer skipped)."""
    if column in INT_COLUMNS:
        return np.array(list(values), dtype=np.int64)
    return np.array([math.nan if v is MISSING else v for v in values], dtype=np.float64)


def parse_value(column: str, text: str | int | float | None) -> Value:
    """One series.csv cell as the type its column holds (ValueError if it is not).

    An empty cell of an observer column is MISSING, and so is the LEGACY_MISSING
    (-1) older tiheap wrote in the coarsening columns."""
    if column not in REQUIRED_COLUMNS:
        if text is None or text == "":
            return MISSING
        if column in OBSERVABLE_COLUMNS and float(text) == LEGACY_MISSING:
            return MISSING
    if text is None:
        raise ValueError(f"{column} has no value")
    if column in INT_COLUMNS:
        return int(text)
    if column in _INT_CELLS:  # an observer's integer column: a float reads as one
        try:
            return int(text)
        except ValueError:
            pass
    return float(text)


def damaged_cell(path: str | Path, line: int, column: str, text: str) -> DataError:
    """The one-line error for a cell of a run's CSV file that does not parse."""
    what = "an integer" if column in INT_COLUMNS else "a number"
    return DataError(f"{path} line {line}: {column} is {text[:40]!r}, not {what}; "
                     f"the file is damaged")


def record_from_row(row: Mapping[str, str | Value], wall_s: float = 0.0) -> ShakeRecord:
    """A ShakeRecord from a series.csv row, as text or as `read_series` types it
    (for resuming a run); an empty observer cell stays MISSING."""
    # Rows of runs from before a column existed lack it: the record does too.
    core = {c: parse_value(c, row[c]) for c in CORE_COLUMNS if c in row}
    observed = {c: parse_value(c, v) for c, v in row.items() if c not in REQUIRED_COLUMNS}
    return ShakeRecord(observed, **core, wall_s=wall_s)


def read_text(path: str | Path) -> str:
    """A run's text file (series.csv, timing.csv) as UTF-8; a `DataError`
    naming the file when it cannot be read or is not UTF-8 text."""
    try:
        return Path(path).read_bytes().decode("utf-8")
    except OSError as e:
        raise read_failure(path, e) from None
    except UnicodeDecodeError:
        raise DataError(f"{path} is not UTF-8 text; the file is damaged") from None


def whole_row(header: list[str], cells: list[str], last_cut: bool) -> bool:
    """Whether a row of a run's CSV file is whole: one cell per column, each
    required column (`REQUIRED_COLUMNS`) with a value. An observer's column
    may be empty, except on a last line without its newline (`last_cut`),
    where an empty cell may be one cut short."""
    if len(cells) != len(header):
        return False
    if last_cut:
        return all(cells)
    return all(v or c not in REQUIRED_COLUMNS for c, v in zip(header, cells, strict=True))


def read_series(path: str | Path) -> tuple[list[str], list[dict[str, Value]]]:
    """(header, rows) of a series.csv (or timing.csv), each row a dict of typed values.

    The one parser of a run's CSV files. Rows cut short (an interrupted run's last
    line, or a last line without its newline) and blank lines are left out (see
    `whole_row`); an empty observer cell is MISSING (None), as is the -1 older
    tiheap wrote in the coarsening columns; a column this tiheap does not know
    is read as a float. An empty file gives ([], []). A file that cannot be
    read, or a whole row with a cell that does not parse, is a `DataError`
    naming the file (and the line).
    """
    path = Path(path)
    text = read_text(path)
    try:
        reader = csv.reader(io.StringIO(text, newline=""))
        lines = [(reader.line_num, r) for r in reader]
    except csv.Error as e:
        raise DataError(f"{path} line {reader.line_num}: {e}; the file is damaged") from None
    if not lines:
        return [], []
    header, body = lines[0][1], lines[1:]
    cut = not text.endswith(("\n", "\r"))  # the last line was cut short
    rows = []
    for i, (line, r) in enumerate(body):
        last_cut = cut and i == len(body) - 1
        if not whole_row(header, r, last_cut):
            continue
        row = {}
        for c, v in zip(header, r, strict=True):
            try:
                row[c] = parse_value(c, v)
            except ValueError:
                if last_cut:
                    break  # the last line, cut short inside a number
                raise damaged_cell(path, line, c, v) from None
        else:
            rows.append(row)
    return header, rows
