"""`python -m tiheap verify STORE [--repair]`: check every run of a sweep store.

Every group is checked against its manifest, checksums included (see
`integrity`): one line per run that is damaged or incomplete, saying what
is wrong, then a summary. ``--repair`` sets those groups aside into
``STORE.damaged/`` (nothing is deleted), so that the next `tiheap sweep` of
the store redoes them; it takes the store's lock, so it never runs beside a
sweep driver.

Exit codes: 0 every group intact; 1 damage found (also with --repair, which
set it aside); 2 bad input or the store is locked (one line on stderr).
"""

from __future__ import annotations

import argparse
import contextlib
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..errors import UserError

# The store's modules (zarr's checks, the lock) are imported where they are
# used: the CLI registers `verify` with every command, a run included, and a
# run needs none of them (start-up, #27).

DESCRIPTION = (
    "Check every run group of a sweep store against its manifest (arrays, shapes, chunk "
    "sizes and the checksum of every array's values); print one line per damaged run and a "
    "summary. Exit 0 when intact, 1 when damage was found.")


@dataclass
class VerifyResult:
    """What `verify_store` found: intact, damaged (id -> "status: reason") and
    missing runs, where --repair moved the damaged ones, and notes on what was
    ignored (id -> notes: files that are not zarr's, a group with one checksum
    for all its snapshots)."""

    store: Path
    intact: list[str] = field(default_factory=list)
    damaged: dict[str, str] = field(default_factory=dict)
    missing: list[str] = field(default_factory=list)
    moved: dict[str, Path | None] = field(default_factory=dict)
    notes: dict[str, list[str]] = field(default_factory=dict)
    full: bool = True
    wall_s: float = 0.0

    @property
    def ok(self) -> bool:
        return not self.damaged

    def report(self) -> str:
        lines = []
        for rid, what in self.damaged.items():
            status, _, reason = what.partition(": ")
            line = f"{status.upper()} {rid}: {reason}"
            if rid in self.moved:
                line += f" -> set aside in {self.moved[rid]}"
            lines.append(line)
        from . import integrity
        from . import store as _store

        whole = [rid for rid, notes in self.notes.items() if integrity.WHOLE_SNAPSHOTS in notes]
        for rid, notes in self.notes.items():
            lines += [f"note: {rid}: {note}" for note in notes
                      if note != integrity.WHOLE_SNAPSHOTS]
        if whole:
            lines.append(f"note: {len(whole)} run{'s have' if len(whole) != 1 else ' has'} "
                         f"one checksum for all {'their' if len(whole) != 1 else 'its'} "
                         f"snapshots (written before per-snapshot checksums): checked, and "
                         f"readers check them all at once")
        n = len(self.intact) + len(self.damaged) + len(self.missing)
        how = "checksums of every array" if self.full else "arrays and sizes"
        lines.append(f"tiheap verify: {n} runs in {self.store}: {len(self.intact)} intact, "
                     f"{len(self.damaged)} damaged, {len(self.missing)} missing ({how}, "
                     f"{self.wall_s:.1f} s)")
        if self.damaged and self.moved:
            lines.append(f"  {len(self.moved)} damaged run{'s' if len(self.moved) != 1 else ''}"
                         f" set aside in {_store.damaged_dir(self.store)}; the next "
                         f"`tiheap sweep` of this store redoes them")
        elif self.damaged:
            lines.append(f"  `tiheap verify {self.store} --repair` sets them aside (nothing "
                         f"is deleted); the next `tiheap sweep` then redoes them")
        if self.missing:
            lines.append("  missing runs were not computed yet (or their groups were "
                         "removed): the next `tiheap sweep` computes them")
        return "\n".join(lines)


def verify_store(store: str | Path, repair: bool = False, full: bool = True) -> VerifyResult:
    """Check every run of `store` (listed in its root, or present as a zarr group).

    With `repair` the store is locked and every damaged or incomplete group
    is set aside. A path that is not a sweep store is a UserError.
    """
    from . import store as _store
    from .lock import StoreLock

    t0 = time.perf_counter()
    store = Path(store).absolute()
    if not store.exists():
        raise UserError(f"{store} does not exist")
    attrs = _store.read_sweep_attrs(store)
    listed = list(attrs.get("runs", {}))
    # Groups the root does not list are checked too, but only zarr groups:
    # other folders in the store (movies/) are not runs.
    run_ids = listed + [g for g in _store.group_names(store)
                        if g not in set(listed) and (store / g / "zarr.json").exists()]
    result = VerifyResult(store=store, full=full)
    with StoreLock(store, "verify --repair") if repair else contextlib.nullcontext() as lock:
        checks = _store.check_runs(store, run_ids, full=full, notes=result.notes)
        for rid, (status, reason) in checks.items():
            if status == _store.COMPLETE:
                result.intact.append(rid)
            elif status == _store.MISSING:
                result.missing.append(rid)
            else:
                result.damaged[rid] = f"{status}: {reason}"
                if repair:
                    lock.check()  # taken over meanwhile: stop before moving anything
                    result.moved[rid] = _store.set_aside(store, rid, reason)
    result.wall_s = time.perf_counter() - t0
    return result


def add_verify_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``verify`` on the CLI's subparsers."""
    p = subparsers.add_parser("verify", help="check a sweep store for damage (and repair it)",
                              description=DESCRIPTION)
    p.add_argument("store", type=Path, help="a sweep store (zarr directory)")
    p.add_argument("--repair", action="store_true",
                   help="set damaged runs aside into STORE.damaged/ (never deleted) so that "
                   "the next sweep redoes them")
    return p


def verify_command(args: argparse.Namespace) -> int:
    """Verify (and repair) the store of parsed `args`; print; return the exit code."""
    try:
        result = verify_store(args.store, repair=args.repair)
    except UserError as e:
        print(f"tiheap: error: {e}", file=sys.stderr)
        return 2
    print(result.report())
    return 0 if result.ok else 1
