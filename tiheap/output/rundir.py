"""Run directories: a fresh name per run, never overwriting, with provenance
(`tiheap.provenance`) in params.toml."""

from __future__ import annotations

import datetime as _dt
import os
from pathlib import Path

from .. import provenance
from ..errors import UserError
from ..params import Params, to_toml
from .files import atomic_write


def default_run_dir(p: Params, root: Path = Path("runs")) -> Path:
    stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    base = root / f"{stamp}_L{p.L}_gamma{p.gamma:g}_nbar{p.nbar:g}_seed{p.seed}"
    path, i = base, 1
    while path.exists():
        i += 1
        path = base.with_name(f"{base.name}-{i}")
    return path


def check_writable(out: Path) -> None:
    """Fail before any work if `out` exists (non-empty) or cannot be created."""
    if out.exists():
        if not out.is_dir():
            raise UserError(f"output path {out} exists and is not a directory")
        if any(out.iterdir()):
            raise UserError(f"output directory {out} already exists and is not empty; "
                            f"choose another --out (runs are never overwritten)")
    parent = out.parent if not out.exists() else out
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    if not os.access(parent, os.W_OK | os.X_OK):
        raise UserError(f"cannot create output directory {out}: {parent} is not writable")


def create(out: Path) -> Path:
    check_writable(out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise UserError(f"cannot create output directory {out}: {e.strerror}") from None
    return out


def write_params(out: Path, p: Params, run: dict) -> Path:
    """params.toml: the parameters, and in [run] the options `run`, the
    provenance (`tiheap.provenance.stamp`) and the time."""
    meta = dict(run)
    meta.update(provenance.stamp())
    meta["created"] = _dt.datetime.now().astimezone().isoformat(timespec="seconds")
    return atomic_write(out / "params.toml", to_toml(p, meta).encode())
