"""An ensemble of runs: as one `tiheap.Batch` in this process, then as a sweep
into a zarr store read back with `tiheap.open_sweep` as an xarray Dataset,
and a plot of the mean ln V(k) with its standard error.

    python docs/examples/ensemble.py [OUT]      # OUT: default ensemble_example/

Small on purpose (L = 32, 20 shakes, 2 x 4 runs; well under a minute on a
laptop): CI runs it (tests/test_docs_examples.py).
"""

import sys
from pathlib import Path

import numpy as np

import tiheap
from tiheap.sweep import run_sweep

SPEC = """\
[base]            # every run: these parameters, defaults for the rest
L = 32
shakes = 20
[axes]            # every combination is one run
gamma = [8.0, 10.0]
seeds = 4         # seeds 0..3
[snapshots]
log = 4           # 4 density frames per run, log-spaced in k
[run]
threads = 1
"""


def main(out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)

    # 1. Four seeds at gamma = 10 as replicas of one Batch: one kernel launch
    #    serves all of them, and each is bit for bit what it gives alone.
    tiheap.init("cpu", threads=1)
    base = tiheap.Params(L=32, gamma=10.0, shakes=20)
    with tiheap.Batch([base.replace(seed=s) for s in range(4)]) as batch:
        records = batch.run()                       # one list of ShakeRecords per run
    V_batch = np.array([[r.V for r in run] for run in records])   # (seed, k)
    print("Batch: ln V(20) per seed:", np.round(np.log(V_batch[:, -1]), 3))

    # 2. The same runs, and gamma = 8 beside them, as a sweep into a zarr store.
    #    (A script that calls run_sweep needs the __main__ guard below: the
    #    workers are spawned processes.)
    spec = out / "ensemble.toml"
    spec.write_text(SPEC)
    result = run_sweep(spec, workers=1, progress=False)
    assert not result.failed, result.failed

    ds = tiheap.open_sweep(out / "ensemble.zarr")   # dims (gamma, seed, k)
    print(ds[["V", "heaps", "complete"]])
    # A run in a sweep is the same run as in the Batch, to the bit.
    assert np.array_equal(ds["V"].sel(gamma=10.0).values, V_batch)

    lnV = np.log(ds["V"])
    mean = lnV.mean("seed")
    se = lnV.std("seed", ddof=1) / np.sqrt(ds.sizes["seed"])

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 3.5))
    for g in ds["gamma"].values:
        m, e = mean.sel(gamma=g), se.sel(gamma=g)
        ax.plot(ds["k"], m, label=f"gamma = {g:g}")
        ax.fill_between(ds["k"], m - e, m + e, alpha=0.3)
    ax.set_xlabel("shake k")
    ax.set_ylabel("mean ln V")
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "ensemble.png", dpi=100)
    print("wrote", out / "ensemble.png")


if __name__ == "__main__":
    main(Path(sys.argv[1]) if len(sys.argv) > 1 else Path("ensemble_example"))
