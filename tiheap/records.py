"""The record of one shake and the series.csv schema: what every writer and
reader of a run's series agrees on.

Imports neither Taichi nor the kernels, so writers, the sweep store and its
reader, and analysis code can use it on any machine.
"""

from __future__ import annotations

import csv
import io
from dataclasses import asdict, dataclass
from pathlib import Path

from .errors import DataError, read_failure


@dataclass(frozen=True)
class ShakeRecord:
    """Observables and diagnostics after shake k (k = 0: the initial layer)."""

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
    # Coarsening observables (tiheap.analysis.coarsening, docs/coarsening.md),
    # computed on the host after the shakes k with k % observe_every == 0;
    # NOT_OBSERVED (-1) in the shakes between (and in rows of older runs).
    heaps: int = -1  # heaps: 4-connected components (torus) of >= 2 sites above the mean
    mean_heap_mass: float = -1.0  # heap mass / heaps (grains); 0.0 with no heap
    gas_fraction: float = -1.0  # mass outside heaps / total mass
    q1: float = -1.0  # first moment of the radial S(q) over 0 < q <= pi (R = 2 pi / q1)

    def as_dict(self) -> dict:
        return asdict(self)


#: Column order of series.csv. Wall time is not among them (it goes to
#: timing.csv) so that series.csv is bit-identical between runs that must agree.
SERIES_COLUMNS = tuple(c for c in ShakeRecord.__dataclass_fields__ if c != "wall_s")
#: The coarsening columns, and what they hold in the shakes where they were
#: not computed (a number, so series.csv and JSON stay strict, the integer
#: column stays an integer; every real value is >= 0).
OBSERVABLE_COLUMNS = ("heaps", "mean_heap_mass", "gas_fraction", "q1")
NOT_OBSERVED = -1


def default_observe_every(L: int) -> int:
    """Shakes between coarsening observables by default: every shake where
    they cost at most 5% of a shake, every 2nd below L = 128, where a shake is
    so short that their fixed ~0.5-1 ms is 6-10% of it. Measured with
    scripts/observable_cost.py (CPU, 2 threads, gamma = 10; docs/coarsening.md):
    median cost 4.8% of a shake at L = 128, 2.4% at 512, 4.6% at 4096; 6-10% at
    L = 32 and 64. Not measured on a GPU, where shakes are faster: pass
    observe_every there."""
    return 2 if L < 128 else 1


#: Series columns that hold integers (written as such in series.csv); the others are floats.
INT_COLUMNS = frozenset(c for c, f in ShakeRecord.__dataclass_fields__.items()
                        if f.type in ("int", int))


def parse_value(column: str, text: str | int | float) -> int | float:
    """One series.csv cell as the type its column holds (ValueError if it is not)."""
    return int(text) if column in INT_COLUMNS else float(text)


def damaged_cell(path: str | Path, line: int, column: str, text: str) -> DataError:
    """The one-line error for a cell of a run's CSV file that does not parse."""
    what = "an integer" if column in INT_COLUMNS else "a number"
    return DataError(f"{path} line {line}: {column} is {text[:40]!r}, not {what}; "
                     f"the file is damaged")


def record_from_row(row: dict[str, str | int | float], wall_s: float = 0.0) -> ShakeRecord:
    """A ShakeRecord from a series.csv row, as text or as `read_series` types it
    (for resuming a run)."""
    # Rows of runs from before a column existed lack it: it keeps its default.
    vals = {c: parse_value(c, row[c]) for c in SERIES_COLUMNS if c in row}
    return ShakeRecord(**vals, wall_s=wall_s)


def read_series(path: str | Path) -> tuple[list[str], list[dict[str, int | float]]]:
    """(header, rows) of a series.csv (or timing.csv), each row a dict of typed values.

    The one parser of a run's CSV files. Rows cut short (an interrupted run's last
    line, or a last line without its newline) and blank lines are left out; a
    column this tiheap does not know is read as a float. An empty file gives
    ([], []). A file that cannot be read, or a whole row with a cell that does
    not parse, is a `DataError` naming the file (and the line).
    """
    path = Path(path)
    try:
        text = path.read_bytes().decode("utf-8")
    except OSError as e:
        raise read_failure(path, e) from None
    except UnicodeDecodeError:
        raise DataError(f"{path} is not UTF-8 text; the file is damaged") from None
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
        if len(r) != len(header) or not all(r):
            continue
        row = {}
        for c, v in zip(header, r, strict=True):
            try:
                row[c] = parse_value(c, v)
            except ValueError:
                if cut and i == len(body) - 1:
                    break  # the last line, cut short inside a number
                raise damaged_cell(path, line, c, v) from None
        else:
            rows.append(row)
    return header, rows
