"""The zarr v3 store of a sweep: one directory, one group per run.

Layout (a plain zarr v3 hierarchy; any zarr reader can open it)::

    sweep.zarr/
      zarr.json             root group; attrs["tiheap_sweep"]: format, spec
                            (base, axes, snapshots, run), axes, base_params, runs
      <run_id>/zarr.json    group attrs: params, coords, run_id, tiheap_version,
                            git_revision, arch, threads, wall_s, shake_wall_s,
                            created, host, series_columns, complete
      <run_id>/<column>     one 1-d array of length K+1 per series column (k, V, ...)
      <run_id>/snapshots    (n_snap, L, L) float32, density in grains
      <run_id>/snapshot_k   (n_snap,) int64, the shake of each snapshot
    .sweep.zarr.staging/    next to the store: groups being written

Why it is written this way:

- Only the driver writes the root group; each run's group is written by the
  one task that computed it, never by two writers (concurrent writers to one
  zarr array silently lose data; one group per writer was safe).
- A task writes its group in a private staging directory next to the store
  (same filesystem), checks it, sets ``complete = True`` last, and only then
  renames it into the store. A rename is atomic, so the store never shows a
  half-written run, even to a reader while the sweep runs, and a task that
  was killed leaves only staging debris. Should a group without
  ``complete = True`` still appear (an older tool, a copy cut short), it is
  treated as missing and redone.
- Series are buffered by the task and written once (appending every shake
  costs ~6 ms per append).

Reading needs neither Taichi nor tiheap.simulation: column names come from
the groups themselves.
"""

from __future__ import annotations

import datetime as _dt
import errno
import json
import os
import shutil
import socket
import uuid
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import UserError

#: Name of the root attribute holding the sweep description.
SPEC_ATTR = "tiheap_sweep"
#: Version of this layout; bump on incompatible changes.
FORMAT = 1

COMPLETE = "complete"
PARTIAL = "partial"
MISSING = "missing"


def staging_dir(store: str | Path) -> Path:
    """Where tasks write groups before renaming them into `store` (same parent)."""
    store = Path(store).absolute()
    return store.parent / f".{store.name}.staging"


def _read_json(path: Path) -> dict | None:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def is_sweep_store(path: str | Path) -> bool:
    meta = _read_json(Path(path) / "zarr.json")
    return bool(meta) and SPEC_ATTR in meta.get("attributes", {})


def read_sweep_attrs(path: str | Path) -> dict[str, Any]:
    """The root `tiheap_sweep` attribute of a store; UserError if it is not one."""
    path = Path(path)
    meta = _read_json(path / "zarr.json")
    if meta is None:
        raise UserError(f"{path} is not a zarr store (no readable zarr.json)")
    attrs = meta.get("attributes", {}).get(SPEC_ATTR)
    if attrs is None:
        raise UserError(f"{path} is a zarr store but not a tiheap sweep (no {SPEC_ATTR} attr)")
    if attrs.get("format") != FORMAT:
        raise UserError(f"{path}: sweep store format {attrs.get('format')!r} is not "
                        f"{FORMAT}, which this tiheap reads")
    return attrs


def init_store(path: str | Path, spec_dict: dict[str, Any], axes: Mapping[str, Iterable],
               base_params: dict[str, Any], runs: Mapping[str, dict[str, Any]]) -> dict:
    """Create the store (driver only) or check that it holds the same sweep.

    Resuming is only safe when the stored runs mean the same thing: the base
    parameters, the snapshot choice and the axis names must match. Axis values
    may change (extending a sweep); the store then lists the union of the old
    and new runs, so nothing already computed disappears from `open_sweep`.
    Returns the root attribute as written.
    """
    import zarr

    path = Path(path)
    if path.exists() and not path.is_dir():
        raise UserError(f"store {path} exists and is not a directory")
    if path.exists() and any(path.iterdir()) and not (path / "zarr.json").exists():
        raise UserError(f"store {path} exists, is not empty and is not a zarr store; "
                        f"choose another --store")
    axes = {k: list(v) for k, v in axes.items()}
    runs = {k: dict(v) for k, v in runs.items()}
    new = {"format": FORMAT, "spec": spec_dict, "axes": axes, "base_params": base_params,
           "runs": runs}
    if (path / "zarr.json").exists():
        old = read_sweep_attrs(path)
        _check_compatible(path, old, new)
        merged_axes = {k: list(old["axes"][k]) for k in old["axes"]}
        for k, vals in axes.items():
            merged_axes[k] += [v for v in vals if v not in merged_axes[k]]
        new = {**new, "axes": merged_axes, "runs": {**old["runs"], **runs}}
        if new == old:
            return old
    try:
        root = zarr.open_group(str(path), mode="a", zarr_format=3)
        root.attrs[SPEC_ATTR] = _jsonable(new)
    except OSError as e:
        raise UserError(f"cannot write store {path}: {e.strerror}") from None
    return new


def _check_compatible(path: Path, old: dict, new: dict) -> None:
    hint = "; use another --store for a different sweep"
    if list(old["axes"]) != list(new["axes"]):
        raise UserError(f"store {path} holds a sweep over axes {list(old['axes'])}, "
                        f"not {list(new['axes'])}{hint}")
    if old["base_params"] != _jsonable(new["base_params"]):
        diff = sorted(k for k in set(old["base_params"]) | set(new["base_params"])
                      if old["base_params"].get(k) != new["base_params"].get(k))
        raise UserError(f"store {path} holds a sweep with other base parameters "
                        f"({', '.join(diff)} differ){hint}")
    if old["spec"].get("snapshots") != new["spec"].get("snapshots"):
        raise UserError(f"store {path} holds snapshots {old['spec'].get('snapshots')}, "
                        f"not {new['spec'].get('snapshots')}{hint}")


def _jsonable(obj: Any) -> Any:
    return json.loads(json.dumps(obj))


# ---- run groups -------------------------------------------------------------


def run_status(store: str | Path, run_id: str) -> str:
    """COMPLETE, PARTIAL (a group without complete = True) or MISSING."""
    group = Path(store) / run_id
    if not group.exists():
        return MISSING
    meta = _read_json(group / "zarr.json")
    if meta and meta.get("attributes", {}).get("complete") is True:
        return COMPLETE
    return PARTIAL


def statuses(store: str | Path, run_ids: Iterable[str]) -> dict[str, str]:
    return {r: run_status(store, r) for r in run_ids}


def complete_runs(store: str | Path, run_ids: Iterable[str] | None = None) -> set[str]:
    """Ids of the complete runs in `store` (of `run_ids`, or of every group)."""
    store = Path(store)
    if run_ids is None:
        run_ids = [p.name for p in store.iterdir() if p.is_dir()] if store.is_dir() else []
    return {r for r in run_ids if run_status(store, r) == COMPLETE}


def delete_partial(store: str | Path, run_id: str) -> bool:
    """Remove a group of `run_id` that is not complete; True if one was removed."""
    if run_status(store, run_id) == PARTIAL:
        shutil.rmtree(Path(store) / run_id, ignore_errors=True)
        return True
    return False


@dataclass
class RunData:
    """What a task hands to `write_run`: the buffered results of one run."""

    series: dict[str, np.ndarray]
    snapshots: np.ndarray  # (n_snap, L, L) float32
    snapshot_k: np.ndarray  # (n_snap,) int64
    attrs: dict[str, Any] = field(default_factory=dict)


def write_run(store: str | Path, run_id: str, data: RunData) -> str:
    """Write one run's group: staged, checked, marked complete, renamed in.

    Returns "written", or "exists" when a complete group of the same id was
    already there (another task won; ours is discarded, the results being
    identical for identical parameters).
    """
    import zarr
    from zarr.storage import LocalStore

    store = Path(store).absolute()
    final = store / run_id
    if run_status(store, run_id) == COMPLETE:
        return "exists"
    stage_root = staging_dir(store)
    stage_root.mkdir(parents=True, exist_ok=True)
    tmp = stage_root / f"{run_id}.{uuid.uuid4().hex[:12]}"
    try:
        cols = list(data.series)
        lengths = {len(v) for v in data.series.values()}
        if len(lengths) != 1:
            raise ValueError(f"series columns of {run_id} differ in length: {sorted(lengths)}")
        attrs = {**data.attrs, "run_id": run_id, "series_columns": cols,
                 "host": socket.gethostname(), "pid": os.getpid(),
                 "created": _dt.datetime.now().astimezone().isoformat(timespec="seconds"),
                 "complete": False}
        g = zarr.open_group(LocalStore(str(tmp)), mode="w-", zarr_format=3,
                            attributes=_jsonable(attrs))
        for name, values in data.series.items():
            g.create_array(name, data=np.ascontiguousarray(values))
        snaps = np.ascontiguousarray(data.snapshots, dtype=np.float32)
        if snaps.ndim != 3:
            raise ValueError(f"snapshots must be (n_snap, L, L), got shape {snaps.shape}")
        side = snaps.shape[1:]
        g.create_array("snapshots", data=snaps, chunks=(1, *side))
        g.create_array("snapshot_k", data=np.asarray(data.snapshot_k, dtype=np.int64))
        _verify(tmp, cols, lengths.pop(), snaps.shape)
        g.attrs["complete"] = True  # last: only after every array is on disk
        return _install(tmp, final)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
        try:
            stage_root.rmdir()  # only when empty: another task may be staging
        except OSError:
            pass


def _verify(path: Path, cols: list[str], n: int, snap_shape: tuple) -> None:
    import zarr

    g = zarr.open_group(str(path), mode="r", zarr_format=3)
    for c in cols:
        if g[c].shape != (n,):
            raise OSError(f"staged array {c} has shape {g[c].shape}, expected {(n,)}")
    if g["snapshots"].shape != snap_shape:
        raise OSError(f"staged snapshots have shape {g['snapshots'].shape}")


def _install(tmp: Path, final: Path) -> str:
    for _ in range(3):
        try:
            os.rename(tmp, final)  # atomic within one filesystem
            return "written"
        except OSError as e:
            if e.errno not in (errno.ENOTEMPTY, errno.EEXIST):
                raise
        if run_status(final.parent, final.name) == COMPLETE:
            return "exists"
        shutil.rmtree(final, ignore_errors=True)  # an incomplete leftover
    raise OSError(f"could not move the group of {final.name} into {final.parent}")


def cleanup_staging(store: str | Path) -> None:
    """Remove staging debris of runs that are complete in the store.

    Debris of other runs is kept: it might belong to a task that is still
    writing (a worker of an earlier driver on a shared cluster).
    """
    stage_root = staging_dir(store)
    if not stage_root.is_dir():
        return
    for p in stage_root.iterdir():
        rid = p.name.rsplit(".", 1)[0]
        if run_status(store, rid) == COMPLETE:
            shutil.rmtree(p, ignore_errors=True)
    try:
        stage_root.rmdir()
    except OSError:
        pass


def read_run(store: str | Path, run_id: str, snapshots: bool = True) -> dict[str, Any]:
    """One complete run: {"attrs", "series": {col: array}, "snapshots", "snapshot_k"}.

    `snapshots` is the zarr array itself (read lazily), or None if not asked
    for. A run that is not complete is a UserError.
    """
    import zarr

    status = run_status(store, run_id)
    if status != COMPLETE:
        raise UserError(f"run {run_id} is {status} in {store}")
    g = zarr.open_group(str(Path(store) / run_id), mode="r", zarr_format=3)
    attrs = dict(g.attrs)
    series = {c: g[c][:] for c in attrs["series_columns"]}
    return {"attrs": attrs, "series": series,
            "snapshots": g["snapshots"] if snapshots else None,
            "snapshot_k": g["snapshot_k"][:]}
