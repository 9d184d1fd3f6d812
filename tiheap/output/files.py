"""Writing files so that a crash or a full disk never leaves a half file.

Data goes to a temporary file beside the target, which replaces the target
only when complete; on any error the temporary file is removed.
"""

from __future__ import annotations

import io
import os
from pathlib import Path

import numpy as np


def atomic_write(path: Path, data: bytes, fsync: bool = False) -> Path:
    """Write `data` to `path` all or nothing (fsync: also survive a power cut)."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp")
    try:
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            if fsync:
                os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    if fsync:
        try:
            fd = os.open(path.parent, os.O_RDONLY)
            try:
                os.fsync(fd)
            finally:
                os.close(fd)
        except OSError:
            pass  # directory fsync is not available everywhere
    return path


def npy_bytes(a: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, a)
    return buf.getvalue()
