"""A custom observer: the mass of the largest heap every 5 shakes, as a new
column of the records, of series.csv and (in a sweep) of the store.

    python docs/examples/observer.py [OUT]      # OUT: default observer_example/

Small on purpose (L = 32, 20 shakes; seconds): CI runs it
(tests/test_docs_examples.py).
"""

import sys
from pathlib import Path

import numpy as np

import tiheap
from tiheap.analysis.fields import heap_census
from tiheap.observers import Observer
from tiheap.output.writers import SeriesWriter
from tiheap.params import QUANTA_PER_GRAIN
from tiheap.schedules import Every


# --8<-- [start:observer]
class LargestHeap(Observer):
    """The largest heap's mass in grains (heap census of docs/coarsening.md)."""

    columns = ("largest_heap",)
    schedule = Every(5)             # k = 0, 5, 10, ...; missing (None) in between

    def __call__(self, quanta, k, params):
        # quanta: this replica's density in mass quanta (int32, exact), (L, L)
        c = heap_census(quanta, per_grain=QUANTA_PER_GRAIN)
        return {"largest_heap": float(c.heap_masses.max(initial=0.0))}
# --8<-- [end:observer]


def main(out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    tiheap.init("cpu", threads=1)
    p = tiheap.Params(L=32, gamma=10.0, shakes=20, seed=3)

    with tiheap.Simulation(p, observers=[LargestHeap()]) as sim:
        sim.add_callback(SeriesWriter(out / "series.csv"))   # ..., q1, largest_heap
        records = sim.run()
    print([r.largest_heap for r in records[:6]])   # a number at k = 0 and 5, None between

    # series.csv has the column (empty cells where the observer skipped);
    # open_sweep reads a run directory too, NaN in those shakes.
    ds = tiheap.open_sweep(out)
    largest = ds["largest_heap"]
    print(largest.sel(k=[0, 5, 10, 15, 20]).values)
    assert np.isnan(largest.sel(k=1)) and not np.isnan(largest.sel(k=20))

    # The observer only reads: every other column is the same bits without it.
    with tiheap.Simulation(p) as plain:
        assert [r.V for r in plain.run()] == [r.V for r in records]


if __name__ == "__main__":
    main(Path(sys.argv[1]) if len(sys.argv) > 1 else Path("observer_example"))
