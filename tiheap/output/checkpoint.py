"""Crash-safe checkpoints of a run, and their verification.

Between shakes every site rests on the plate (h = u = 0) and the random
stream is a pure function of (seed, shake, ...), so the whole state of a run
after shake k is its density quanta and k. A checkpoint holds those, the
parameters (as TOML text), the tiheap version, the arch, and a SHA-256 of
all of it.

Writing is crash-safe: the new file is written and fsynced beside the old one
under a temporary name, renamed into place, and only then does the pointer
file CURRENT.json (itself written the same way) switch to it. The previous
checkpoint is kept, so a corrupt or truncated current one leaves a good one.
"""

from __future__ import annotations

import hashlib
import io
import json
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ..callbacks import Callback
from ..errors import UserError
from ..params import Params, split_config, to_toml
from ..provenance import __version__
from ..records import ShakeRecord
from ..schedules import Every, Schedule
from .files import atomic_write

if TYPE_CHECKING:  # annotations only: the simulation pulls in the kernels
    from ..simulation import Simulation

FORMAT = 1
POINTER = "CURRENT.json"
KEEP = 2  # checkpoints kept on disk: the current one and the one before


class CheckpointError(UserError):
    """A checkpoint that cannot be used (corrupt, truncated, from another run)."""


@dataclass(frozen=True)
class Checkpoint:
    k: int
    nq: np.ndarray
    params: Params
    version: str
    arch: str
    path: Path


def _digest(nq: np.ndarray, k: int, params_toml: str, version: str, arch: str) -> str:
    h = hashlib.sha256()
    h.update(f"tiheap-checkpoint/{FORMAT}/{k}/{version}/{arch}/{nq.shape}/".encode())
    h.update(params_toml.encode())
    h.update(np.ascontiguousarray(nq, dtype="<i4").tobytes())
    return h.hexdigest()


def write(directory: Path, sim: Simulation, arch: str) -> Path:
    """Write a checkpoint of `sim` after its current shake; returns its path."""
    directory.mkdir(parents=True, exist_ok=True)
    k = sim.k
    nq = sim.quanta()
    return _write_arrays(directory, k, nq, sim.params, __version__, arch)


def _write_arrays(directory: Path, k: int, nq: np.ndarray, params: Params, version: str,
                  arch: str) -> Path:
    ptoml = to_toml(params)
    digest = _digest(nq, k, ptoml, version, arch)
    buf = io.BytesIO()
    np.savez_compressed(buf, nq=nq.astype(np.int32), k=np.int64(k), params_toml=ptoml,
                        version=version, arch=arch, format=np.int64(FORMAT), sha256=digest)
    name = f"ckpt-{k:07d}.npz"
    path = directory / name
    atomic_write(path, buf.getvalue(), fsync=True)
    pointer = json.dumps({"file": name, "k": k, "sha256": digest}, indent=1).encode()
    atomic_write(directory / POINTER, pointer, fsync=True)
    old = sorted(p for p in directory.glob("ckpt-*.npz") if p.name != name)
    for stale in old[:-(KEEP - 1)] if KEEP > 1 else old:
        stale.unlink(missing_ok=True)
    return path


def write_last_good(directory: Path, sim: Simulation, arch: str) -> Path:
    """Checkpoint the last state that passed every guard (after a guard tripped)."""
    k, nq = sim.last_good_state()
    directory.mkdir(parents=True, exist_ok=True)  # also when checkpoints were not asked for
    return _write_arrays(directory, k, nq, sim.params, __version__, arch)


def load(path: Path) -> Checkpoint:
    """Read and verify one checkpoint file; CheckpointError if it is not sound."""
    try:
        with np.load(path, allow_pickle=False) as z:
            fmt = int(z["format"])
            if fmt != FORMAT:
                raise CheckpointError(f"checkpoint {path} has format {fmt}; this tiheap "
                                      f"reads format {FORMAT}")
            nq = z["nq"]
            k = int(z["k"])
            ptoml = str(z["params_toml"])
            version = str(z["version"])
            arch = str(z["arch"])
            digest = str(z["sha256"])
    except CheckpointError:
        raise
    except FileNotFoundError:
        raise CheckpointError(f"checkpoint {path} does not exist") from None
    except Exception as e:  # zip/npz/key errors: truncated or not a checkpoint
        raise CheckpointError(f"checkpoint {path} is unreadable (truncated or corrupt: "
                              f"{type(e).__name__})") from None
    if _digest(nq, k, ptoml, version, arch) != digest:
        raise CheckpointError(f"checkpoint {path} fails its checksum (corrupt)")
    try:
        model, _ = split_config(tomllib.loads(ptoml), source=str(path))
        params = Params.from_dict(model)
    except tomllib.TOMLDecodeError as e:
        raise CheckpointError(f"checkpoint {path} holds parameters that are not valid TOML: "
                              f"{e}") from None
    return Checkpoint(k=k, nq=nq, params=params, version=version, arch=arch, path=Path(path))


def load_current(directory: Path) -> Checkpoint:
    """The checkpoint CURRENT.json points to, verified. If it is bad, the error
    names the older checkpoints that can be used instead (resume --checkpoint)."""
    pointer = directory / POINTER
    try:
        info = json.loads(pointer.read_text())
        path = directory / info["file"]
    except FileNotFoundError:
        raise CheckpointError(f"no checkpoint in {directory} (was the run started with "
                              f"--checkpoint-every?)") from None
    except (ValueError, KeyError, TypeError):
        raise CheckpointError(f"checkpoint pointer {pointer} is corrupt") from None
    try:
        ck = load(path)
    except CheckpointError as e:
        others = sorted(p.name for p in directory.glob("ckpt-*.npz") if p != path)
        hint = f"; an older one exists: resume --checkpoint {directory / others[-1]}" \
            if others else ""
        raise CheckpointError(f"{e}{hint}") from None
    if ck.k != info.get("k"):
        raise CheckpointError(f"checkpoint pointer {pointer} does not match {path.name}")
    return ck


class Checkpointer(Callback):
    """Checkpoint on a schedule (`every`: a `tiheap.schedules.Schedule`, or n for
    `Every(n)`: every n shakes and after the last one); never at k = 0."""

    def __init__(self, directory: Path, every: int | Schedule, arch: str) -> None:
        self.directory = Path(directory)
        self.schedule = every if isinstance(every, Schedule) else Every(max(1, int(every)))
        self.arch = arch

    def __call__(self, sim: Simulation, record: ShakeRecord) -> None:
        if record.k > 0:
            write(self.directory, sim, self.arch)
