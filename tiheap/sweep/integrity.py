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

A group is complete only when that manifest is there and matches. Two
levels of checking, both returning the problems found as short phrases:

- `check_group(full=False)`, cheap (a few stat calls and small JSON reads
  per array): the manifest is there, every listed array is there with its
  shape and data type, every chunk file is there with its size and no other
  is (a chunk file that is missing silently reads as fill values), and the
  attributes hash matches. Catches truncation, deletion, a partial copy.
- `check_group(full=True)` also decodes every array and compares the
  checksum of its values: catches a bit flip inside a chunk that still
  decompresses, which nothing cheaper can.

Checksums are of decoded values rather than of stored bytes so that readers
check what they read for free (`open_sweep` hashes the series it loads) and
the check does not depend on the codec.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Mapping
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


def values_sha256(values: np.ndarray) -> str:
    """sha256 of an array's values: C order, little endian (any machine agrees)."""
    a = np.ascontiguousarray(values)
    if a.dtype.byteorder == ">":
        a = a.astype(a.dtype.newbyteorder("<"))
    return hashlib.sha256(a.tobytes()).hexdigest()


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


def chunk_sizes(array_dir: Path) -> dict[str, int]:
    """Every stored file of an array except its zarr.json: relative path -> bytes."""
    out: dict[str, int] = {}
    for root, _dirs, files in os.walk(array_dir):
        for f in files:
            p = Path(root) / f
            rel = p.relative_to(array_dir).as_posix()
            if rel != "zarr.json":
                try:
                    out[rel] = p.stat().st_size
                except FileNotFoundError:
                    pass  # gone between listing and stat: reported as missing
    return dict(sorted(out.items()))


def build_manifest(group_dir: Path, expected: Mapping[str, np.ndarray]) -> dict[str, Any]:
    """The manifest of a freshly written group, read back from disk.

    Every array of `expected` is decoded again and must equal what was meant
    to be written (an OSError otherwise): the checksums then describe values
    that are known to be right, not merely what happened to land on disk.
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
    attrs = (read_json(group_dir / "zarr.json") or {}).get("attributes", {})
    return {"version": VERSION, "attrs_sha256": attrs_sha256(attrs), "arrays": arrays}


def check_group(group_dir: Path, full: bool = False) -> list[str]:
    """The problems of a group against its manifest ([] when it is complete)."""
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
    problems = []
    if manifest.get("attrs_sha256") != attrs_sha256(attrs):
        problems.append("attributes changed since written")
    for name, entry in manifest["arrays"].items():
        problems += _check_array(group_dir / name, name, entry)
    if full and not problems:
        problems += _check_values(group_dir, manifest["arrays"])
    return problems


def _check_array(array_dir: Path, name: str, entry: Mapping[str, Any]) -> list[str]:
    meta = read_json(array_dir / "zarr.json")
    if meta is None:
        if not array_dir.exists():
            return [f"array {name} missing"]
        what = "missing" if not (array_dir / "zarr.json").exists() else "unreadable"
        return [f"{name}: zarr.json {what}"]
    if meta.get("shape") != entry.get("shape") or meta.get("data_type") != entry.get("data_type"):
        return [f"{name}: shape {meta.get('shape')} {meta.get('data_type')}, manifest says "
                f"{entry.get('shape')} {entry.get('data_type')}"]
    want, got = entry.get("chunks", {}), chunk_sizes(array_dir)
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
        if values_sha256(values) != entry.get("sha256"):
            problems.append(f"{name}: checksum mismatch, values changed since written")
    return problems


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
