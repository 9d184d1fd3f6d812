"""Writing files so that a crash or a full disk never leaves a half file.

Data goes to a temporary file beside the target (a unique name from
`tempfile.mkstemp`, so two writers of one file never share it), which
replaces the target with `os.replace` only when complete; on any error the
temporary file is removed. With `fsync` the data and then the directory
entry are flushed to the disk, so the new file also survives a power cut
(the default for results rewritten in place, `atomic_rewrite`).
"""

from __future__ import annotations

import contextlib
import io
import os
import tempfile
from pathlib import Path

import numpy as np


def _umask() -> int:
    """The process's umask, read without changing it where Linux allows."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError):
        pass
    mask = os.umask(0o022)  # elsewhere: read by setting it, and set it back at once
    os.umask(mask)
    return mask


def atomic_write(path: Path, data: bytes, fsync: bool = False) -> Path:
    """Write `data` to `path` all or nothing (fsync: also survive a power cut).

    The file gets the mode of the file it replaces, or the one a plain
    `open(path, "w")` would give it (mkstemp's own is 0600).
    """
    path = Path(path)
    tmp = temp_beside(path)
    try:
        with open(tmp, "wb") as f:
            f.write(data)
        publish(tmp, path, fsync=fsync)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


def temp_beside(path: Path, suffix: str = ".tmp") -> Path:
    """A new empty file with a unique hidden name in `path`'s directory, for
    writing what `publish` then puts at `path`."""
    path = Path(path)
    fd, name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix, dir=path.parent)
    os.close(fd)
    return Path(name)


def publish(tmp: Path, path: Path, fsync: bool = True) -> Path:
    """Put the complete file `tmp` (from `temp_beside`) at `path` in one rename,
    with the mode `atomic_write` gives; `fsync`: data first, then the directory
    entry. `tmp` is left in place if this fails (the caller removes it)."""
    try:
        mode = Path(path).stat().st_mode & 0o7777
    except OSError:
        mode = 0o666 & ~_umask()
    os.chmod(tmp, mode)
    if fsync:
        with open(tmp, "rb") as f:
            os.fsync(f.fileno())
    os.replace(tmp, path)
    if fsync:
        fsync_dir(Path(path).parent)
    return Path(path)


def atomic_rewrite(path: Path, data: bytes) -> Path:
    """Replace a file that holds results (series.csv cut back on resume, a
    finished movie): atomically and durably, so a kill or a power cut leaves
    either the old file or the new one, never a part."""
    return atomic_write(path, data, fsync=True)


def fsync_dir(directory: Path) -> None:
    """Flush a directory's entries (a rename in it) to the disk, where the
    system allows it (not on Windows, nor on some network file systems)."""
    with contextlib.suppress(OSError):
        fd = os.open(directory, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def fsync_tree(root: Path) -> None:
    """Flush every file, then every directory, below `root` (and itself) to
    the disk: a staged tree that a rename then makes visible."""
    for dirpath, _dirs, files in os.walk(root, topdown=False):
        for name in files:
            fd = os.open(os.path.join(dirpath, name), os.O_RDONLY)
            try:
                os.fsync(fd)
            finally:
                os.close(fd)
        fsync_dir(Path(dirpath))


def npy_bytes(a: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, a)
    return buf.getvalue()
