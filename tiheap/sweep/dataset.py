"""Open sweep results (or one run's directory) as an xarray Dataset.

`open_sweep` is what analysis code calls: a sweep store becomes one Dataset
indexed by the sweep axes and the shake k, with NaN wherever a run is missing
or incomplete, so a half-finished sweep can be looked at while it runs. A
single run's output directory (series.csv + params.toml, as `tiheap run`
writes it) opens the same way with dims (k,), so one analysis serves both.

Importing this module, and opening, never imports Taichi or
tiheap.simulation (analysis machines need not have Taichi working).
"""

from __future__ import annotations

import hashlib
import json
import math
import tomllib
import warnings
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import xarray as xr

from ..errors import UserError
from ..params import Params, names
from ..records import LEGACY_MISSING, OBSERVABLE_COLUMNS, column_array, read_series
from . import store as _store

#: The axis that makes the columns of a snapshot grid.
_SEED = "seed"


class DamagedRunWarning(UserWarning):
    """A run of a sweep store is damaged or incomplete and is read as missing."""


def open_sweep(path: str | Path) -> xr.Dataset:
    """A sweep store, or one run's output directory, as an xarray Dataset.

    Sweep: dims are the axes (``gamma``, ``nbar``, ``seed``, ... with sorted
    coordinates) and ``k``; every series column is a float64 variable over
    (axes..., k), NaN where a run is missing, incomplete or shorter, and in
    an observer's column (heaps, ..., q1, or one a user attached) where the
    observer skipped the shake (stores of older tiheap hold -1 there in the
    coarsening columns: read as NaN too); ``complete``,
    ``run_id`` and ``damage`` are over (axes...); a run whose group fails its
    manifest check, or whose series fail their checksums, is read as missing,
    with one `DamagedRunWarning` naming it and ``damage`` saying what is
    wrong; ``snapshots`` (lazy, dask; each snapshot checked against its
    checksum as it is read: a damaged one raises `store.RunNotComplete`, one
    line) is over (axes..., snap, x, y) with ``snapshot_k``. ``attrs`` hold the base
    parameters, ``sweep_axes`` and the spec (JSON). Run directory: dims (k,),
    attrs are its parameters and provenance; the integer core columns are
    int64, the others float64, an observer's NaN where it skipped the shake.
    """
    path = Path(path)
    if not path.exists():
        raise UserError(f"{path} does not exist")
    if (path / "series.csv").is_file():
        return open_run_dir(path)
    if (path / "zarr.json").is_file():
        return _open_store(path)
    raise UserError(f"{path} is neither a sweep store (zarr.json) nor a run directory "
                    f"(series.csv + params.toml)")


# ---- a single run's directory -------------------------------------------------


def open_run_dir(path: str | Path) -> xr.Dataset:
    """series.csv + params.toml of one run as a Dataset with dims (k,)."""
    path = Path(path)
    # An interrupted run may end in a row cut short: read_series keeps whole rows only.
    header, body = read_series(path / "series.csv")
    if not header:
        raise UserError(f"{path / 'series.csv'} is empty")
    # A core column keeps its type; an observer's is float64, NaN where the
    # observer skipped the shake (an empty cell, or -1 in an older run's
    # coarsening columns: read_series reads both as MISSING).
    cols = {name: column_array(name, [r[name] for r in body]) for name in header}
    if "k" not in cols:
        raise UserError(f"{path / 'series.csv'} has no k column")
    attrs: dict[str, Any] = {"source": str(path)}
    toml_path = path / "params.toml"
    if toml_path.is_file():
        try:
            data = tomllib.loads(toml_path.read_text())
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
            raise UserError(f"{toml_path} is not valid TOML: {e}") from None
        model = {k: v for k, v in data.items() if k in names()}
        attrs.update(Params.from_dict(model).to_dict())
        for key, value in data.get("run", {}).items():
            if isinstance(value, bool | int | float | str):
                attrs[key] = value
    k = cols.pop("k")
    timing = _read_timing(path / "timing.csv", k)
    if timing is not None and "wall_s" not in cols:
        cols["wall_s"] = timing
    return xr.Dataset({name: ("k", v) for name, v in cols.items()}, coords={"k": k},
                      attrs=attrs)


def _read_timing(path: Path, k: np.ndarray) -> np.ndarray | None:
    """wall_s per shake from timing.csv (k, wall_s), NaN where a row is missing."""
    if not path.is_file():
        return None
    wall = {r["k"]: r["wall_s"] for r in read_series(path)[1] if "k" in r and "wall_s" in r}
    return np.array([wall.get(int(kk), math.nan) for kk in k])


# ---- a sweep store ------------------------------------------------------------


def _sort_key(v: Any) -> tuple:
    return (0, v) if isinstance(v, int | float) and not isinstance(v, bool) else (1, str(v))


def _open_store(path: Path) -> xr.Dataset:
    meta = _store.read_sweep_attrs(path)
    axes = {name: sorted(vals, key=_sort_key) for name, vals in meta["axes"].items()}
    dims = list(axes)
    shape = tuple(len(v) for v in axes.values())
    index = {name: {v: i for i, v in enumerate(vals)} for name, vals in axes.items()}

    run_ids = np.full(shape, "", dtype=object)
    complete = np.zeros(shape, dtype=bool)
    damage = np.full(shape, "", dtype=object)
    run_wall = np.full(shape, math.nan)
    cells: dict[tuple, str] = {}
    for rid, coords in meta["runs"].items():
        try:
            cell = tuple(index[d][coords[d]] for d in dims)
        except (KeyError, TypeError):
            continue  # a run of coordinates the axes no longer list
        run_ids[cell] = rid
        cells[cell] = rid

    def load(rid: str) -> dict | _store.RunNotComplete:
        # read_run checks the group against its manifest and the series
        # against their checksums; damage comes back as a value, not a raise.
        try:
            r = _store.read_run(path, rid, snapshots=True)
        except _store.RunNotComplete as e:
            return e
        return {"run_id": rid, "series": r["series"], "snapshots": r["snapshots"],
                "snapshot_k": r["snapshot_k"], "wall_s": float(r["attrs"].get("wall_s", math.nan))}

    # Opening a group costs ~2 ms per array, mostly waiting on zarr's I/O
    # loop: a few threads overlap it (2-3x faster on large sweeps).
    with ThreadPoolExecutor(max_workers=8) as pool:
        results = dict(zip(cells, pool.map(load, cells.values()), strict=True))
    loaded: dict[tuple, dict] = {}
    for cell, run in results.items():
        if isinstance(run, dict):
            loaded[cell] = run
            complete[cell] = True
            run_wall[cell] = run["wall_s"]
        elif run.status != _store.MISSING:
            damage[cell] = f"{run.status}: {run.reason}"
            warnings.warn(DamagedRunWarning(
                f"run {run.run_id} is {run.status} ({run.reason}); read as missing "
                f"(`tiheap verify {path} --repair` sets it aside, the next sweep redoes it)"),
                stacklevel=3)

    columns: list[str] = []
    for run in loaded.values():
        columns += [c for c in run["series"] if c not in columns]
    nk = max((len(next(iter(r["series"].values()))) for r in loaded.values()), default=0)
    data_vars: dict[str, Any] = {}
    for c in columns:
        if c == "k":
            continue
        arr = np.full(shape + (nk,), math.nan)
        for cell, run in loaded.items():
            v = run["series"].get(c)
            if v is not None:
                if c in OBSERVABLE_COLUMNS:
                    # Stores of older tiheap hold -1 where the coarsening
                    # columns were not computed: missing, as NaN is now.
                    v = np.where(v == LEGACY_MISSING, math.nan, v)
                arr[cell + (slice(0, len(v)),)] = v
        data_vars[c] = (dims + ["k"], arr)
    data_vars["complete"] = (dims, complete)
    data_vars["damage"] = (dims, damage.astype(str))  # "" unless partial or damaged
    data_vars["run_id"] = (dims, run_ids.astype(str))
    data_vars["run_wall_s"] = (dims, run_wall)
    coords: dict[str, Any] = {d: np.asarray(v) for d, v in axes.items()}
    coords["k"] = np.arange(nk)
    snap_vars, snap_coords = _snapshot_vars(loaded, shape, dims, path)
    data_vars.update(snap_vars)
    coords.update(snap_coords)

    attrs: dict[str, Any] = dict(meta["base_params"])
    attrs["sweep_axes"] = dims
    attrs["spec"] = json.dumps(meta["spec"])
    attrs["store"] = str(path)
    return xr.Dataset(data_vars, coords=coords, attrs=attrs)


def _snapshot_vars(loaded: dict[tuple, dict], shape: tuple, dims: list[str],
                   path: Path) -> tuple[dict, dict]:
    """Lazy (dask) snapshots over (axes..., snap, x, y), NaN where missing.

    Lazy because they can be large (n_snap L^2 floats per run) and analysis
    usually needs a few of them. ``snapshot_k`` is a coordinate over snap
    when every run kept the same shakes, else a variable over (axes..., snap).
    """
    import dask.array as da  # Dask (~1 s): only a store with snapshots needs it

    with_snaps = {c: r for c, r in loaded.items() if r["snapshots"].shape[0] > 0}
    if not with_snaps:
        return {}, {}
    sides = {r["snapshots"].shape[1:] for r in with_snaps.values()}
    if len(sides) != 1:  # L is an axis: snapshots of different sizes do not stack
        warnings.warn("snapshots of different lattice sizes are left out of the Dataset; "
                      "read them per run with tiheap.sweep.store.read_run", stacklevel=3)
        return {}, {}
    side = sides.pop()
    n_snap = max(r["snapshots"].shape[0] for r in with_snaps.values())
    chunks = (1, *side)
    tag = hashlib.sha256(str(path.absolute()).encode()).hexdigest()[:12]
    blocks = []
    ks = np.full(shape + (n_snap,), -1, dtype=np.int64)
    for cell in np.ndindex(*shape):
        run = with_snaps.get(cell)
        if run is None:
            blocks.append(da.full((n_snap, *side), np.nan, dtype=np.float32, chunks=chunks))
            continue
        # An explicit name spares dask hashing every array (~1.5 ms each); one
        # chunk per snapshot, as stored, each checked as it is read.
        a = da.from_array(run["snapshots"], chunks=chunks, name=f"tiheap-snapshots-{tag}-"
                          f"{run['run_id']}", meta=np.empty((0, 0, 0), np.float32))
        if a.shape[0] < n_snap:
            pad = da.full((n_snap - a.shape[0], *side), np.nan, dtype=np.float32,
                          chunks=chunks)
            a = da.concatenate([a, pad])
        blocks.append(a)
        ks[cell + (slice(0, len(run["snapshot_k"])),)] = run["snapshot_k"]
    stacked = da.stack(blocks).reshape(shape + (n_snap, *side))
    out = {"snapshots": (dims + ["snap", "x", "y"], stacked)}
    mask = np.zeros(shape, dtype=bool)
    for c in with_snaps:
        mask[c] = True
    filled = ks[mask]
    if (filled == filled[0]).all():
        return out, {"snapshot_k": ("snap", filled[0])}  # one schedule for every run
    out["snapshot_k"] = (dims + ["snap"], ks)  # -1 where a run has fewer
    return out, {}


# ---- snapshots of a store or a run directory, run by run -------------------------


@dataclass
class SnapshotRun:
    """One run's density snapshots, read one at a time: a zarr array (sweep store)
    or a list of .npy files (run directory). What `tiheap movie` draws."""

    name: str
    coords: dict[str, Any]
    k: np.ndarray
    arrays: Any = None  # store.CheckedSnapshots (n_snap, L, L): checked as read
    files: Sequence[Path] | None = None
    side: int = 0

    @property
    def n_snap(self) -> int:
        return len(self.k)

    def snapshot(self, i: int) -> np.ndarray:
        if self.files is not None:
            return np.load(self.files[i])
        return np.asarray(self.arrays[i])


def sweep_snapshot_grid(path: str | Path) -> tuple[list[str], list[dict], list[Any],
                                                   list[SnapshotRun | None], str]:
    """The runs of a sweep store on a grid: (row axes, row coords, seeds, runs in
    row-major order with None where a run is missing or incomplete, note).

    Columns are the seeds (one column, seed None, when seed is not an axis);
    rows are the combinations of the other axes, gamma first when it is one.
    `note` says how many runs were missing.
    """
    path = Path(path)
    ds = open_sweep(path)
    dims = [str(d) for d in ds.attrs["sweep_axes"]]
    group = [d for d in dims if d != _SEED]
    if "gamma" in group:
        group.remove("gamma")
        group.insert(0, "gamma")
    axes = {d: [v.item() if isinstance(v, np.generic) else v for v in ds[d].values]
            for d in dims}
    seeds: list[Any] = axes[_SEED] if _SEED in dims else [None]
    run_ids = ds["run_id"].transpose(*group, *([_SEED] if _SEED in dims else [])).values
    complete = ds["complete"].transpose(*group, *([_SEED] if _SEED in dims else [])).values
    if _SEED not in dims:
        run_ids, complete = run_ids[..., None], complete[..., None]
    rows, runs = [], []
    n_missing = 0
    for cell in np.ndindex(*(len(axes[d]) for d in group)):
        coords = {d: axes[d][i] for d, i in zip(group, cell, strict=True)}
        rows.append(coords)
        for j, s in enumerate(seeds):
            rid = str(run_ids[cell + (j,)])
            if not rid or not bool(complete[cell + (j,)]):
                n_missing += bool(rid)
                runs.append(None)
                continue
            r = _store.read_run(path, rid, snapshots=True)
            arr = r["snapshots"]
            c = dict(coords, **({_SEED: s} if s is not None else {}))
            runs.append(SnapshotRun(name=rid, coords=c, k=np.asarray(r["snapshot_k"]), arrays=arr,
                                    side=int(max(arr.shape[1:])) if arr.ndim == 3 else 0))
    note = f"{n_missing} run(s) missing or incomplete" if n_missing else ""
    return group, rows, seeds, runs, note


def run_dir_snapshots(path: str | Path) -> SnapshotRun:
    """The snapshots/n_KKKKK.npy of a run directory (as FrameWriter saves them),
    labelled with the run's gamma, seed and L when its params.toml reads."""
    path = Path(path)
    snap_dir = path / "snapshots"
    files = sorted(snap_dir.glob("n_*.npy"), key=lambda p: int(p.stem.split("_")[1]))
    files = [f for f in files if f.stem.split("_")[1].isdigit()]
    if not files:
        raise UserError(f"{path} has no snapshots ({snap_dir}/n_KKKKK.npy); "
                        f"run with frames to get them")
    coords: dict[str, Any] = {}
    try:
        attrs = open_run_dir(path).attrs
        coords = {k: attrs[k] for k in ("gamma", "seed", "L") if k in attrs}
    except (UserError, OSError, ValueError):
        pass  # labels without parameters
    first = np.load(files[0], mmap_mode="r")
    return SnapshotRun(name=path.name, coords=coords,
                       k=np.array([int(f.stem.split("_")[1]) for f in files]),
                       files=files, side=int(max(first.shape)))
