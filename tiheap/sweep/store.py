"""The zarr v3 store of a sweep: one directory, one group per run.

Layout (a plain zarr v3 hierarchy; any zarr reader can open it)::

    sweep.zarr/
      zarr.json             root group; attrs["tiheap_sweep"]: format, spec
                            (base, axes, snapshots, run), axes, base_params, runs
      <run_id>/zarr.json    group attrs: params, coords, run_id, tiheap_version,
                            git_revision, arch, device and device_type (GPU
                            archs), threads, wall_s, shake_wall_s,
                            created, host, series_columns, complete, manifest
      <run_id>/<column>     one 1-d array of length K+1 per series column (k, V, ...)
                            and wall_s: a core column as int64 or float64, an
                            observer's (heaps, ..., q1, or a user's) as float64
                            with NaN where the observer skipped the shake
      <run_id>/snapshots    (n_snap, L, L) float32, density in grains
      <run_id>/snapshot_k   (n_snap,) int64, the shake of each snapshot
    .sweep.zarr.staging/    next to the store: groups being written
    .sweep.zarr.lock        next to the store: the driver writing it (see `lock`)
    sweep.zarr.damaged/     next to the store: damaged groups set aside, never deleted

Why it is written this way:

- Only the driver writes the root group; each run's group is written by the
  one task that computed it, never by two writers (concurrent writers to one
  zarr array silently lose data; one group per writer was safe).
- A task writes its group in a private staging directory next to the store
  (same filesystem), reads every array back, writes the manifest (see
  `integrity`) together with ``complete = True`` last, syncs the files to
  disk, and only then renames the group into the store. A rename is atomic,
  so the store never shows a half-written run, even to a reader while the
  sweep runs, and a task that was killed leaves only staging debris.
- "Complete" means the manifest is there and matches (`check_run`), and the
  group is the run its name says (run_id and parameter hash). A group that
  does not (damaged afterwards by a disk, a copy, a hand; or left by an
  older tool) is set aside into the ``.damaged`` folder and redone; nothing
  is deleted.
- The root zarr.json (written by the driver only) is replaced whole: written
  under a unique temporary name beside it, synced, renamed over it, so a
  reader never sees half of it, even after a crash.
- JSON is strict: NaN and infinity are written as null.
- Series are buffered by the task and written once (appending every shake
  costs ~6 ms per append).

Reading needs neither Taichi nor tiheap.simulation: column names come from
the groups themselves.
"""

from __future__ import annotations

import datetime as _dt
import errno
import operator
import os
import shutil
import socket
import uuid
from collections.abc import Iterable, Mapping
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import UserError
from ..output.files import atomic_write, fsync_dir, fsync_tree
from ..output.jsonio import as_json, dumps
from . import integrity

#: Name of the root attribute holding the sweep description.
SPEC_ATTR = "tiheap_sweep"
#: Version of this layout; bump on incompatible changes.
FORMAT = 1

COMPLETE = "complete"
PARTIAL = "partial"  # a group that was never marked complete
DAMAGED = "damaged"  # marked complete, but its manifest is missing or does not match
MISSING = "missing"


def staging_dir(store: str | Path) -> Path:
    """Where tasks write groups before renaming them into `store` (same parent)."""
    store = Path(store).absolute()
    return store.parent / f".{store.name}.staging"


def damaged_dir(store: str | Path) -> Path:
    """Where damaged groups of `store` are set aside (same parent, never deleted)."""
    store = Path(store).absolute()
    return store.parent / f"{store.name}.damaged"



def is_sweep_store(path: str | Path) -> bool:
    meta = integrity.read_json(Path(path) / "zarr.json")
    attrs = meta.get("attributes") if meta else None
    return isinstance(attrs, dict) and SPEC_ATTR in attrs


def read_sweep_attrs(path: str | Path) -> dict[str, Any]:
    """The root `tiheap_sweep` attribute of a store; UserError if it is not one,
    or if it is damaged (one line saying what is wrong)."""
    path = Path(path)
    meta = integrity.read_json(path / "zarr.json")
    if meta is None:
        raise UserError(f"{path} is not a zarr store (no readable zarr.json)")
    group_attrs = meta.get("attributes", {})
    attrs = group_attrs.get(SPEC_ATTR) if isinstance(group_attrs, dict) else None
    if attrs is None:
        raise UserError(f"{path} is a zarr store but not a tiheap sweep (no {SPEC_ATTR} attr)")
    if not isinstance(attrs, dict):
        raise _damaged_root(path, "it is not a mapping")
    if attrs.get("format") != FORMAT:
        raise UserError(f"{path}: sweep store format {attrs.get('format')!r} is not "
                        f"{FORMAT}, which this tiheap reads")
    for key in ("spec", "axes", "base_params", "runs"):
        if key not in attrs:
            raise _damaged_root(path, f"{key!r} is missing")
        if not isinstance(attrs[key], dict):
            raise _damaged_root(path, f"{key!r} is not a mapping")
    for axis, values in attrs["axes"].items():
        if not isinstance(values, list):
            raise _damaged_root(path, f"axis {axis!r} is not a list")
    for rid, coords in attrs["runs"].items():
        if not isinstance(coords, dict):
            raise _damaged_root(path, f"the coordinates of run {rid} are not a mapping")
    return attrs


def _damaged_root(path: Path, what: str) -> UserError:
    return UserError(f"{path}: the root's {SPEC_ATTR} attribute is damaged: {what} (the run "
                     f"groups are not affected; restore {path / 'zarr.json'} from a copy, "
                     f"or sweep into a new store)")


def init_store(path: str | Path, spec_dict: dict[str, Any], axes: Mapping[str, Iterable],
               base_params: dict[str, Any], runs: Mapping[str, dict[str, Any]]) -> dict:
    """Create the store (driver only) or check that it holds the same sweep.

    Resuming is only safe when the stored runs mean the same thing: the base
    parameters, the snapshot choice and the axis names must match. Axis values
    may change (extending a sweep); the store then lists the union of the old
    and new runs, so nothing already computed disappears from `open_sweep`.
    Returns the root attribute as written.
    """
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
        _write_root(path, as_json(new))
    except OSError as e:
        raise UserError(f"cannot write store {path}: {e.strerror or e}") from None
    return new


def _write_root(path: Path, attrs: dict[str, Any]) -> None:
    """Set the root group's `SPEC_ATTR` (creating the group): the whole zarr.json
    is written beside itself under a unique name, synced, and renamed over the
    old one, so a reader sees the old root or the new one, never a mix."""
    root = path / "zarr.json"
    meta = integrity.read_json(root) if root.exists() else None
    if meta is None:
        meta = {"attributes": {}, "zarr_format": 3, "node_type": "group"}
    if not isinstance(meta.get("attributes"), dict):
        meta["attributes"] = {}
    meta["attributes"][SPEC_ATTR] = attrs
    data = dumps(meta, indent=2).encode()
    path.mkdir(parents=True, exist_ok=True)
    atomic_write(root, data, fsync=True)  # mkstemp beside it, fsync, rename, fsync the dir


def _check_compatible(path: Path, old: dict, new: dict) -> None:
    hint = "; use another --store for a different sweep"
    if list(old["axes"]) != list(new["axes"]):
        raise UserError(f"store {path} holds a sweep over axes {list(old['axes'])}, "
                        f"not {list(new['axes'])}{hint}")
    if old["base_params"] != as_json(new["base_params"]):
        diff = sorted(k for k in set(old["base_params"]) | set(new["base_params"])
                      if old["base_params"].get(k) != new["base_params"].get(k))
        raise UserError(f"store {path} holds a sweep with other base parameters "
                        f"({', '.join(diff)} differ){hint}")
    if old["spec"].get("snapshots") != new["spec"].get("snapshots"):
        raise UserError(f"store {path} holds snapshots {old['spec'].get('snapshots')}, "
                        f"not {new['spec'].get('snapshots')}{hint}")


# ---- run groups -------------------------------------------------------------


def check_run(store: str | Path, run_id: str, full: bool = False,
              notes: list[str] | None = None) -> tuple[str, str]:
    """(status, what is wrong) of a run's group: COMPLETE, PARTIAL, DAMAGED or MISSING.

    The cheap check (`full` False) compares the group with its manifest by
    array shapes and chunk file sizes, and its run_id and parameter hash with
    its name; `full` also decodes every array and compares its checksum. The
    reason is one line, "" when complete or missing. What was ignored but is
    worth saying (files that are not zarr's) is appended to `notes`.
    """
    group = Path(store) / run_id
    if not os.path.lexists(group):
        return MISSING, ""
    try:
        problems = integrity.check_group(group, full=full, name=run_id, notes=notes)
    except OSError as e:  # unreadable files, or the group moved away while we looked
        if not os.path.lexists(group):
            return MISSING, ""
        problems = [f"cannot read: {integrity.one_line(e)}"]
    if not problems:
        return COMPLETE, ""
    if problems == [integrity.NO_MARK]:
        return PARTIAL, problems[0]
    return DAMAGED, integrity.summary(problems)


def run_status(store: str | Path, run_id: str, full: bool = False) -> str:
    """COMPLETE, PARTIAL, DAMAGED or MISSING (see `check_run`)."""
    return check_run(store, run_id, full)[0]


def check_runs(store: str | Path, run_ids: Iterable[str], full: bool = False,
               notes: dict[str, list[str]] | None = None) -> dict[str, tuple[str, str]]:
    """`check_run` of every run: (status, reason) by run id; `notes` gets the
    notes of the runs that have some.

    A few threads overlap the file reads (and, with `full`, the decoding and
    hashing, which release the GIL).
    """
    run_ids = list(run_ids)
    found: dict[str, list[str]] = {r: [] for r in run_ids}
    with ThreadPoolExecutor(max_workers=8) as pool:
        out = pool.map(lambda r: check_run(store, r, full, found[r]), run_ids)
        result = dict(zip(run_ids, out, strict=True))
    if notes is not None:
        notes.update({r: n for r, n in found.items() if n})
    return result


def statuses(store: str | Path, run_ids: Iterable[str]) -> dict[str, str]:
    return {r: run_status(store, r) for r in run_ids}


def complete_runs(store: str | Path, run_ids: Iterable[str] | None = None) -> set[str]:
    """Ids of the complete runs in `store` (of `run_ids`, or of every group)."""
    store = Path(store)
    if run_ids is None:
        run_ids = group_names(store)
    return {r for r in run_ids if run_status(store, r) == COMPLETE}


def group_names(store: str | Path) -> list[str]:
    """Names of the run groups present in `store` (every subdirectory)."""
    store = Path(store)
    return sorted(p.name for p in store.iterdir() if p.is_dir()) if store.is_dir() else []


def set_aside(store: str | Path, run_id: str, reason: str) -> Path | None:
    """Move the group of `run_id` out of the store into `damaged_dir`; never delete it.

    A file ``<name>.reason.txt`` beside it says why. Returns where it went
    (None if it was already gone: another task or driver moved it first).
    """
    store = Path(store).absolute()
    dest_root = damaged_dir(store)
    dest_root.mkdir(exist_ok=True)
    stamp = _dt.datetime.now().strftime("%Y%m%dT%H%M%S")
    dest = dest_root / f"{run_id}.{stamp}-{uuid.uuid4().hex[:6]}"
    try:
        os.rename(store / run_id, dest)  # same filesystem: atomic, nothing copied
    except FileNotFoundError:
        return None
    (dest_root / f"{dest.name}.reason.txt").write_text(f"{reason}\n")
    return dest


@dataclass
class RunData:
    """What a task hands to `write_run`: the buffered results of one run."""

    series: dict[str, np.ndarray]
    snapshots: np.ndarray  # (n_snap, L, L) float32
    snapshot_k: np.ndarray  # (n_snap,) int64
    attrs: dict[str, Any] = field(default_factory=dict)


def write_run(store: str | Path, run_id: str, data: RunData) -> str:
    """Write one run's group: staged, read back, manifest and mark, synced, renamed in.

    Returns "written", or "exists" when a complete group of the same id was
    already there (another task won; ours is discarded, the results being
    identical for identical parameters).
    """
    import zarr  # zarr (~0.6 s): see init_store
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
        snaps = np.ascontiguousarray(data.snapshots, dtype=np.float32)
        if snaps.ndim != 3:
            raise ValueError(f"snapshots must be (n_snap, L, L), got shape {snaps.shape}")
        arrays = {name: np.ascontiguousarray(v) for name, v in data.series.items()}
        arrays["snapshots"] = snaps
        arrays["snapshot_k"] = np.asarray(data.snapshot_k, dtype=np.int64)
        attrs = {**data.attrs, "run_id": run_id, "series_columns": cols,
                 "host": socket.gethostname(), "pid": os.getpid(),
                 "created": _dt.datetime.now().astimezone().isoformat(timespec="seconds"),
                 "complete": False}
        g = zarr.open_group(LocalStore(str(tmp)), mode="w-", zarr_format=3,
                            attributes=as_json(attrs))
        for name, values in arrays.items():
            chunks = (1, *snaps.shape[1:]) if name == "snapshots" else "auto"
            g.create_array(name, data=values, chunks=chunks)
        manifest = integrity.build_manifest(tmp, arrays)
        # Last, in one metadata write: the manifest and the mark appear together.
        g.update_attributes({integrity.MANIFEST: manifest, "complete": True})
        problems = integrity.check_group(tmp, name=run_id)
        if problems:
            raise OSError(f"staged group of {run_id} fails its own check: "
                          f"{integrity.summary(problems)}")
        fsync_tree(tmp)  # the data reaches the disk before the group is visible
        status = _install(tmp, final)
        fsync_dir(store)
        return status
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
        try:
            stage_root.rmdir()  # only when empty: another task may be staging
        except OSError:
            pass


def _install(tmp: Path, final: Path) -> str:
    for _ in range(3):
        try:
            os.rename(tmp, final)  # atomic within one filesystem
            return "written"
        except OSError as e:
            if e.errno not in (errno.ENOTEMPTY, errno.EEXIST):
                raise
        status, reason = check_run(final.parent, final.name)
        if status == COMPLETE:
            return "exists"
        set_aside(final.parent, final.name, reason)  # a damaged leftover: kept, not deleted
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


class RunNotComplete(UserError):
    """`read_run` of a run that is missing, partial or damaged; `reason` says why."""

    def __init__(self, run_id: str, store: str | Path, status: str, reason: str) -> None:
        self.run_id, self.status, self.reason = run_id, status, reason
        super().__init__(f"run {run_id} is {status} in {store}" + (f": {reason}" if reason else ""))


class CheckedSnapshots:
    """A run's snapshots, read lazily from its zarr array, each checked against
    its checksum in the manifest as it is read.

    Indexes like a NumPy array of shape (n_snap, L, L) (an int, a slice or a
    list of snapshots first, then anything NumPy takes); ``np.asarray`` reads
    them all. A snapshot that fails its checksum raises `RunNotComplete` (a
    UserError, one line naming the run and the snapshot). A group written
    before per-snapshot checksums has one checksum for the array: the first
    read then reads all the snapshots and checks them at once.
    """

    def __init__(self, array: Any, entry: Mapping[str, Any], run_id: str,
                 store: str | Path, snapshot_k: np.ndarray) -> None:
        self.array = array
        self.shape = tuple(array.shape)
        self.dtype = array.dtype
        self.ndim = len(self.shape)
        self.run_id, self.store = run_id, store
        self._entry = entry
        self._frames = entry.get("frames_sha256")
        self._k = snapshot_k
        self._good: set[int] = set()  # snapshots whose checksum matched
        self._whole_good = False

    def __len__(self) -> int:
        return self.shape[0]

    def __array__(self, dtype: Any = None, copy: Any = None) -> np.ndarray:
        a = self[:]
        return a if dtype is None else a.astype(dtype)

    def __getitem__(self, key: Any) -> np.ndarray:
        key = key if isinstance(key, tuple) else (key,)
        if any(k is Ellipsis for k in key):
            i = next(i for i, k in enumerate(key) if k is Ellipsis)
            key = key[:i] + (slice(None),) * (self.ndim - len(key) + 1) + key[i + 1:]
        first, rest = (key[0], key[1:]) if key else (slice(None), ())
        n = self.shape[0]
        if isinstance(first, int | np.integer):
            i = operator.index(first)
            if not -n <= i < n:
                raise IndexError(f"snapshot {i} out of range for {n} snapshots")
            return self._read([i % n])[0][rest]
        which = range(n)[first] if isinstance(first, slice) else np.arange(n)[first]
        return self._read([int(i) for i in np.atleast_1d(which)])[(slice(None), *rest)]

    def _damaged(self, reason: str) -> RunNotComplete:
        return RunNotComplete(self.run_id, self.store, DAMAGED, reason)

    def _read(self, which: list[int]) -> np.ndarray:
        if not which:
            return np.empty((0, *self.shape[1:]), self.dtype)
        if self._frames is None and not self._whole_good:
            # A group without per-snapshot checksums: check them all, once.
            problem = integrity.check_values({"arrays": {"snapshots": self._entry}},
                                             "snapshots", np.asarray(self.array[...]))
            if problem:
                raise self._damaged(problem)
            self._whole_good = True
        lo, hi = min(which), max(which) + 1
        try:
            block = np.asarray(self.array[lo:hi])
        except Exception as e:  # noqa: BLE001 - any decode error of any codec is damage
            raise self._damaged(f"snapshots: {integrity.one_line(e)}") from None
        out = block if which == list(range(lo, hi)) else block[[i - lo for i in which]]
        if self._frames is not None:
            for i, frame in zip(which, out, strict=True):
                if i not in self._good:
                    if not integrity.check_frame(self._entry, i, frame):
                        k = self._k[i] if i < len(self._k) else "?"
                        raise self._damaged(f"snapshots: checksum mismatch in snapshot {i} "
                                            f"(k = {k}), values changed since written")
                    self._good.add(i)
        return out


def read_run(store: str | Path, run_id: str, snapshots: bool = True) -> dict[str, Any]:
    """One complete run: {"attrs", "series": {col: array}, "snapshots", "snapshot_k"}.

    `snapshots` is a `CheckedSnapshots` (read lazily, every snapshot checked
    against its checksum as it is read), or None if not asked for. The series
    and snapshot_k are checked against the manifest's checksums as they are
    read. A run that is not complete, or is damaged, is a UserError saying
    what is wrong.
    """
    import zarr  # zarr (~0.6 s): see init_store

    status, reason = check_run(store, run_id)
    if status != COMPLETE:
        raise RunNotComplete(run_id, store, status, reason)
    try:
        g = zarr.open_group(str(Path(store) / run_id), mode="r", zarr_format=3)
        attrs = dict(g.attrs)
        series = {c: g[c][:] for c in attrs["series_columns"]}
        snapshot_k = g["snapshot_k"][:]
    except Exception as e:  # noqa: BLE001 - any decode error of any codec is damage
        raise RunNotComplete(run_id, store, DAMAGED, integrity.one_line(e)) from None
    for name, values in [*series.items(), ("snapshot_k", snapshot_k)]:
        problem = integrity.check_values(attrs[integrity.MANIFEST], name, values)
        if problem:
            raise RunNotComplete(run_id, store, DAMAGED, problem)
    checked = None
    if snapshots:
        entry = attrs[integrity.MANIFEST]["arrays"].get("snapshots")
        if entry is None:
            raise RunNotComplete(run_id, store, DAMAGED, "array snapshots not in the manifest")
        checked = CheckedSnapshots(g["snapshots"], entry, run_id, store, snapshot_k)
    return {"attrs": attrs, "series": series, "snapshots": checked, "snapshot_k": snapshot_k}
