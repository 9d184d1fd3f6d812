"""The manifest of a run group: what "complete" means, and the checks against it.

A task writes its group's arrays, reads them back, and only then writes the
manifest, in the same metadata write as ``complete = True``::

    attrs["manifest"] = {
        "version": 1,
        "attrs_sha256": sha256 of the group's other attributes (canonical JSON),
        "arrays": {name: {"shape": [...], "data_type": "float64",
                          "sha256": sha256 of the decoded values (C order, little endian),
                          "chunks": {"c/0": 49, ...}}},   # stored chunk files and sizes
    }
    # and for the snapshots, one checksum per snapshot, so that a reader that
    # reads one checks it alone:
    attrs["manifest"]["arrays"]["snapshots"]["frames_sha256"] = [sha256, ...]

(Groups written before ``frames_sha256`` still verify, with a note; readers
then check all of a run's snapshots at once against the array's checksum.)

A group is also the run its name says: its directory name, its ``run_id``
attribute and the hash of its ``params`` attribute (the last part of every
run id, `tiheap.sweep.spec.run_id`) must agree, or it is damaged (a complete
group copied under another run's name is not that run).

Files that are not zarr's (``.DS_Store``, ``._*`` AppleDouble files,
``Thumbs.db``, a copy tool's debris) are ignored, with a note; a chunk file
the manifest does not list is damage.

A group is complete only when that manifest is there and matches. Two
levels of checking, both returning the problems found as short phrases:

- `check_group(full=False)`, cheap (a few stat calls and small JSON reads
  per array): the manifest is there, the name, run_id and parameter hash
  agree, every listed array is there with its shape and data type, every
  chunk file is there with its size and no other is (a chunk file that is
  missing silently reads as fill values), and the attributes hash matches.
  Catches truncation, deletion, a partial copy, a copy under another name.
- `check_group(full=True)` also decodes every array and compares the
  checksum of its values (of every snapshot, too): catches a bit flip inside
  a chunk that still decompresses, which nothing cheaper can.

Checksums are of decoded values rather than of stored bytes so that readers
check what they read for free (`open_sweep` hashes the series it loads) and
the check does not depend on the codec.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

#: Group attribute holding the manifest.
MANIFEST = "manifest"
#: Version of the manifest layout.
VERSION = 1
#: Attributes left out of the attributes hash: the manifest itself and the
#: completion mark written with it.
_UNHASHED = (MANIFEST, "complete")
#: Problems listed in full in one line; the rest are counted.
_SHOWN = 2
#: The problem of a group that was never marked complete (status "partial").
NO_MARK = "no completion mark: a write cut short, or an older tool"
#: Arrays whose manifest entry also has a checksum per entry of the first axis.
FRAMED = ("snapshots",)
#: The note of a group written before per-snapshot checksums (`check_group` notes).
WHOLE_SNAPSHOTS = ("one checksum for all its snapshots (written before per-snapshot "
                   "checksums): readers check them all at once")
#: Hex digits of the parameter hash ending a run id (`tiheap.sweep.spec.HASH_DIGITS`).
HASH_DIGITS = 10
#: A chunk file of a zarr v3 array (default chunk key encoding): c, c/0, c/0/1, ...
_CHUNK_KEY = re.compile(r"c(/[0-9]+)*")
#: Files shown by name in a note; the rest are counted.
_NAMED = 3


def values_sha256(values: np.ndarray) -> str:
    """sha256 of an array's values: C order, little endian (any machine agrees).

    Every multi-byte field is converted to little endian first, whatever the
    array's byte order: '>' arrays, native arrays of a big-endian machine and
    the fields of structured arrays alike.
    """
    a = np.ascontiguousarray(values)
    little = a.dtype.newbyteorder("<")
    if little != a.dtype:
        a = a.astype(little)
    return hashlib.sha256(a.tobytes()).hexdigest()


def params_digest(params: Mapping[str, Any], digits: int = HASH_DIGITS) -> str:
    """The hash of a run's parameters as its run id ends (`tiheap.sweep.spec.params_hash`,
    which hashes `Params.to_dict()`; this hashes the same dict as stored)."""
    canon = json.dumps({k: (repr(v) if isinstance(v, float) else v)
                        for k, v in sorted(params.items())}, separators=(",", ":"))
    return hashlib.sha256(canon.encode()).hexdigest()[:digits]


def identity_problems(name: str, attrs: Mapping[str, Any]) -> list[str]:
    """Whether a group is the run `name` says: its run_id, and its parameters' hash."""
    rid = attrs.get("run_id")
    if rid != name:
        return [f"its run_id is {rid}, not its name: a group copied or renamed from "
                f"another run"]
    params = attrs.get("params")
    if not isinstance(params, dict):
        return ["no params attribute: not the group of a sweep's run"]
    _, dash, digest = name.rpartition("-")
    if not dash or not re.fullmatch(f"[0-9a-f]{{{HASH_DIGITS}}}", digest):
        return ["its name has no parameter hash: not the group of a sweep's run"]
    got = params_digest(params)
    if got != digest:
        return [f"its parameters hash to {got}, its name says {digest}: the results of "
                f"another run"]
    return []


def attrs_sha256(attrs: Mapping[str, Any]) -> str:
    """sha256 of a group's attributes other than the manifest and the mark."""
    rest = {k: v for k, v in attrs.items() if k not in _UNHASHED}
    text = json.dumps(rest, sort_keys=True, separators=(",", ":"), allow_nan=True)
    return hashlib.sha256(text.encode()).hexdigest()


def read_json(path: Path) -> dict | None:
    """A JSON object from `path`, or None if it is missing or not valid JSON."""
    try:
        data = json.loads(path.read_bytes())
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def array_files(array_dir: Path) -> tuple[dict[str, int], list[str]]:
    """The chunk files of an array (relative path -> bytes), and the other files
    that are not zarr's (relative paths; its zarr.json is neither)."""
    chunks: dict[str, int] = {}
    stray: list[str] = []
    for root, _dirs, files in os.walk(array_dir):
        for f in files:
            p = Path(root) / f
            rel = p.relative_to(array_dir).as_posix()
            if rel == "zarr.json":
                continue
            if not _CHUNK_KEY.fullmatch(rel):
                stray.append(rel)
                continue
            try:
                chunks[rel] = p.stat().st_size
            except FileNotFoundError:
                pass  # gone between listing and stat: reported as missing
    return dict(sorted(chunks.items())), sorted(stray)


def chunk_sizes(array_dir: Path) -> dict[str, int]:
    """Every chunk file of an array: relative path -> bytes."""
    return array_files(array_dir)[0]


def build_manifest(group_dir: Path, expected: Mapping[str, np.ndarray],
                   framed: Iterable[str] = FRAMED) -> dict[str, Any]:
    """The manifest of a freshly written group, read back from disk.

    Every array of `expected` is decoded again and must equal what was meant
    to be written (an OSError otherwise): the checksums then describe values
    that are known to be right, not merely what happened to land on disk.
    The arrays named in `framed` also get a checksum per entry of their first
    axis (each snapshot).
    """
    import zarr

    g = zarr.open_group(str(group_dir), mode="r", zarr_format=3)
    arrays: dict[str, Any] = {}
    for name, want in expected.items():
        got = g[name][...]
        if got.dtype != want.dtype or got.shape != want.shape or \
                got.tobytes() != np.ascontiguousarray(want).tobytes():
            raise OSError(f"array {name} of {group_dir.name} reads back differently "
                          f"from what was written")
        meta = read_json(group_dir / name / "zarr.json") or {}
        arrays[name] = {"shape": list(got.shape), "data_type": meta.get("data_type"),
                        "sha256": values_sha256(got),
                        "chunks": chunk_sizes(group_dir / name)}
        if name in framed and got.ndim >= 1:
            arrays[name]["frames_sha256"] = [values_sha256(f) for f in got]
    attrs = (read_json(group_dir / "zarr.json") or {}).get("attributes", {})
    return {"version": VERSION, "attrs_sha256": attrs_sha256(attrs), "arrays": arrays}


def check_group(group_dir: Path, full: bool = False, name: str | None = None,
                notes: list[str] | None = None) -> list[str]:
    """The problems of a group against its manifest ([] when it is complete).

    `name` is the run id the group must be (default: its directory's name).
    What is ignored but worth saying (files that are not zarr's, a group with
    one checksum for all its snapshots) is appended to `notes`.
    """
    notes = [] if notes is None else notes
    name = group_dir.name if name is None else name
    if not group_dir.is_dir():
        return ["not a directory"]
    meta = read_json(group_dir / "zarr.json")
    if meta is None:
        what = "missing" if not (group_dir / "zarr.json").exists() else "unreadable"
        return [f"group zarr.json {what}"]
    attrs = meta.get("attributes")
    if not isinstance(attrs, dict) or attrs.get("complete") is not True:
        return [NO_MARK]
    manifest = attrs.get(MANIFEST)
    if not isinstance(manifest, dict) or not isinstance(manifest.get("arrays"), dict):
        return ["no manifest: written by a tiheap without checksums"]
    problems = identity_problems(name, attrs)
    if manifest.get("attrs_sha256") != attrs_sha256(attrs):
        problems.append("attributes changed since written")
    stray: list[str] = []
    for array, entry in manifest["arrays"].items():
        problems += _check_array(group_dir / array, array, entry, stray)
    with os.scandir(group_dir) as it:
        stray += sorted(e.name for e in it
                        if e.name != "zarr.json" and e.name not in manifest["arrays"])
    if stray:
        shown = ", ".join(stray[:_NAMED]) + (f" (+{len(stray) - _NAMED} more)"
                                              if len(stray) > _NAMED else "")
        notes.append(f"ignored {len(stray)} file{'s' if len(stray) != 1 else ''} that "
                     f"{'are' if len(stray) != 1 else 'is'} not zarr's: {shown}")
    if any(a in manifest["arrays"] and "frames_sha256" not in manifest["arrays"][a]
           for a in FRAMED):
        notes.append(WHOLE_SNAPSHOTS)
    if full and not problems:
        problems += _check_values(group_dir, manifest["arrays"])
    return problems


def _check_array(array_dir: Path, name: str, entry: Mapping[str, Any],
                 stray: list[str]) -> list[str]:
    meta = read_json(array_dir / "zarr.json")
    if meta is None:
        if not array_dir.exists():
            return [f"array {name} missing"]
        what = "missing" if not (array_dir / "zarr.json").exists() else "unreadable"
        return [f"{name}: zarr.json {what}"]
    if meta.get("shape") != entry.get("shape") or meta.get("data_type") != entry.get("data_type"):
        return [f"{name}: shape {meta.get('shape')} {meta.get('data_type')}, manifest says "
                f"{entry.get('shape')} {entry.get('data_type')}"]
    frames = entry.get("frames_sha256")
    if frames is not None and (not isinstance(frames, list) or
                               len(frames) != (entry.get("shape") or [0])[0]):
        return [f"{name}: the manifest's checksums per snapshot do not match its shape"]
    want, (got, others) = entry.get("chunks", {}), array_files(array_dir)
    stray += [f"{name}/{f}" for f in others]
    for key, size in want.items():
        if key not in got:
            return [f"{name}: chunk {key} missing"]
        if got[key] != size:
            return [f"{name}: chunk {key} is {got[key]} bytes, manifest says {size}"]
    extra = sorted(set(got) - set(want))
    if extra:
        return [f"{name}: unexpected file {extra[0]}"]
    return []


def _check_values(group_dir: Path, arrays: Mapping[str, Any]) -> list[str]:
    import zarr

    problems = []
    try:
        g = zarr.open_group(str(group_dir), mode="r", zarr_format=3)
    except Exception as e:  # noqa: BLE001 - whatever zarr raises, the group is unreadable
        return [f"group does not open: {one_line(e)}"]
    for name, entry in arrays.items():
        try:
            values = g[name][...]
        except Exception as e:  # noqa: BLE001 - any codec's decode error is damage
            problems.append(f"{name}: does not decode: {one_line(e)}")
            continue
        frames = entry.get("frames_sha256")
        bad = [i for i, (f, want) in enumerate(zip(values, frames or [], strict=False))
               if values_sha256(f) != want]
        if values_sha256(values) != entry.get("sha256"):
            where = (f" in snapshot{'s' if len(bad) > 1 else ''} "
                     f"{', '.join(map(str, bad[:_NAMED]))}{' ...' if len(bad) > _NAMED else ''} "
                     f"(of {len(values)})" if bad else "")
            problems.append(f"{name}: checksum mismatch{where}, values changed since written")
        elif bad:  # what readers check a snapshot against must be right too
            problems.append(f"{name}: the manifest's checksum of snapshot {bad[0]} does not "
                            f"match (the manifest was changed)")
    return problems


def check_frame(entry: Mapping[str, Any], i: int, values: np.ndarray) -> bool:
    """Whether entry `i` of a framed array (snapshot `i`) has its checksum."""
    frames = entry.get("frames_sha256")
    return frames is not None and 0 <= i < len(frames) and values_sha256(values) == frames[i]


def check_values(manifest: Mapping[str, Any], name: str, values: np.ndarray) -> str | None:
    """The problem of one array read by a reader, or None when its checksum matches."""
    entry = manifest.get("arrays", {}).get(name)
    if entry is None:
        return f"array {name} not in the manifest"
    if values_sha256(values) != entry.get("sha256"):
        return f"{name}: checksum mismatch, values changed since written"
    return None


def one_line(e: BaseException) -> str:
    """An exception as ``Type: message`` on one line."""
    text = " ".join(str(e).split())
    return f"{type(e).__name__}: {text}" if text else type(e).__name__


def summary(problems: list[str]) -> str:
    """Problems as one line: the first few, then how many more."""
    text = "; ".join(problems[:_SHOWN])
    if len(problems) > _SHOWN:
        text += f" (+{len(problems) - _SHOWN} more)"
    return text
