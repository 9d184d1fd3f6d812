"""Where a result comes from: the tiheap version and the git revision of the code.

One place for what params.toml's [run] table, a checkpoint, a sweep store's
run groups and the reproduce report record about their origin (each records
the arch that ran next to it, from `tiheap.backend.Architecture`). Imports
nothing of tiheap, so any layer may use it.
"""

from __future__ import annotations

import functools
import subprocess
from pathlib import Path

__version__ = "0.1.0"

#: Written where the code is not a git checkout (an installed wheel) or git is missing.
UNKNOWN = "unknown"


@functools.cache
def git_revision() -> str:
    """The checkout's revision, ``abcdef123456`` (12 hex digits) plus ``-dirty``
    when tracked files differ from it; `UNKNOWN` outside a git checkout.

    Asked once per process (a sweep worker writes many runs): the code a
    process runs is the code it imported at the start."""
    here = Path(__file__).resolve().parent
    try:
        r = subprocess.run(["git", "rev-parse", "--short=12", "HEAD"], cwd=here,
                           capture_output=True, text=True, timeout=5)
        if r.returncode != 0:
            return UNKNOWN
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"],
                               cwd=here, capture_output=True, text=True,
                               timeout=5).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return UNKNOWN
    return r.stdout.strip() + ("-dirty" if dirty else "")


def stamp() -> dict[str, str]:
    """{"tiheap_version", "git_revision"}: the provenance keys every output records."""
    return {"tiheap_version": __version__, "git_revision": git_revision()}
