"""One driver per sweep store: a lock file beside it, with host and pid.

``.<store>.lock`` (next to ``sweep.zarr``) is created atomically (written
in full under a temporary name, then hard-linked into place, which fails
if the lock exists) and holds JSON: host, pid, the process's start time,
a random token and when it was taken. A second driver refuses with one
line naming the holder; nothing is computed twice.

A lock is stale, and is taken over with a warning, when

- its host is this host and its pid is not running, or is running but
  started at another time (the pid was reused): the driver was killed;
- its host is another one and the file has not been refreshed for
  `STALE_AFTER_S` (the holder touches it every `REFRESH_S` from a thread;
  a pid on another machine cannot be checked directly);
- it cannot be read (not written by this code).

Taking over moves the stale file to a unique name first and checks that the
moved file is the one judged stale, so two drivers breaking the same stale
lock at once do not both win.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import errno
import json
import logging
import os
import socket
import threading
import time
import uuid
from pathlib import Path
from typing import Any

from ..errors import UserError

logger = logging.getLogger("tiheap.sweep")

#: How often the holder refreshes the lock file's time (seconds).
REFRESH_S = 60.0
#: A lock of another host not refreshed for this long is stale (seconds).
STALE_AFTER_S = 600.0


class StoreLocked(UserError):
    """Another live driver holds the store's lock."""


def lock_path(store: str | Path) -> Path:
    store = Path(store).absolute()
    return store.parent / f".{store.name}.lock"


def _started(pid: int) -> float | None:
    """Start time of process `pid` (seconds since the epoch), None if not running."""
    import psutil

    try:
        return psutil.Process(pid).create_time()
    except (psutil.NoSuchProcess, psutil.ZombieProcess):
        return None
    except psutil.Error:
        return -1.0  # running, but we may not look at it (another user's process)


def _read(path: Path) -> dict[str, Any] | None:
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def _stale_reason(info: dict[str, Any] | None, mtime: float) -> str | None:
    """Why a lock is stale, or None when its holder may be alive."""
    if info is None:
        # Written complete in one step (see _create), so an unreadable lock
        # is not ours; give a driver on a filesystem without hard links a
        # moment to finish writing it.
        return "unreadable lock file" if time.time() - mtime > 10 else None
    if info.get("host") == socket.gethostname():
        try:
            pid = int(info["pid"])
        except (KeyError, TypeError, ValueError):
            return "lock file without a pid"
        started = _started(pid)
        if started is None:
            return f"pid {pid} is not running"
        want = info.get("started")
        if started >= 0 and isinstance(want, int | float) and abs(started - want) > 1.0:
            return f"pid {pid} is another process now"
        return None
    age = time.time() - mtime
    if age > STALE_AFTER_S:
        return f"not refreshed for {age / 60:.0f} minutes"
    return None


def describe(info: dict[str, Any] | None) -> str:
    if not info:
        return "an unknown driver"
    return f"pid {info.get('pid')} on {info.get('host')} since {info.get('since')}"


class StoreLock:
    """The lock of one store, held from `acquire` to `release` (or as a context).

    ``with StoreLock(store, "sweep"):`` refuses with `StoreLocked` (a
    UserError: one line, exit code 2) while another live driver holds it.
    """

    def __init__(self, store: str | Path, what: str = "sweep") -> None:
        self.path = lock_path(store)
        self.store = Path(store).absolute()
        self.what = what
        self.token = uuid.uuid4().hex
        self.took_over: str | None = None  # the stale holder we replaced, if any
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def __enter__(self) -> StoreLock:
        self.acquire()
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()

    def _info(self) -> dict[str, Any]:
        pid = os.getpid()
        return {"host": socket.gethostname(), "pid": pid, "started": _started(pid),
                "token": self.token, "what": self.what,
                "since": _dt.datetime.now().astimezone().isoformat(timespec="seconds")}

    def acquire(self) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        for _ in range(5):
            if self._create():
                self._thread = threading.Thread(target=self._refresh, daemon=True,
                                                name=f"tiheap-lock-{self.store.name}")
                self._thread.start()
                return
            info = _read(self.path)
            try:
                mtime = self.path.stat().st_mtime
            except FileNotFoundError:
                continue  # released meanwhile: try again
            reason = _stale_reason(info, mtime)
            if reason is None:
                held = info or {}
                dead_hint = ("" if held.get("host") == socket.gethostname() else
                             ", or delete the lock if that driver is dead")
                raise StoreLocked(f"store {self.store} is in use by another tiheap "
                                  f"{held.get('what', 'driver')} ({describe(info)}; lock "
                                  f"{self.path}); wait for it to finish{dead_hint}")
            if self._break(info):
                self.took_over = f"{describe(info)}: {reason}"
                logger.warning("tiheap %s: took over the stale lock of %s (%s)", self.what,
                               describe(info), reason)
        raise StoreLocked(f"could not take the lock {self.path} of store {self.store}; "
                          f"another driver keeps taking it")

    def _create(self) -> bool:
        """Create the lock file, complete, in one step; False if one exists."""
        tmp = self.path.with_name(f"{self.path.name}.{self.token}.tmp")
        tmp.write_text(json.dumps(self._info()) + "\n")
        try:
            os.link(tmp, self.path)  # atomic, fails if the lock exists (also on NFS)
            return True
        except FileExistsError:
            return False
        except OSError as e:
            if e.errno not in (errno.EPERM, errno.EOPNOTSUPP, errno.ENOTSUP):
                raise
            # No hard links here (some FUSE and SMB mounts): exclusive create.
            try:
                fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
            except FileExistsError:
                return False
            with os.fdopen(fd, "w") as f:
                f.write(tmp.read_text())
            return True
        finally:
            tmp.unlink(missing_ok=True)

    def _break(self, stale: dict[str, Any] | None) -> bool:
        """Remove the stale lock `stale`; False if it was not that one any more."""
        moved = self.path.with_name(f"{self.path.name}.stale-{self.token}")
        try:
            os.rename(self.path, moved)
        except FileNotFoundError:
            return False
        if _read(moved) == stale:
            moved.unlink(missing_ok=True)
            return True
        # Another driver replaced the stale lock between our read and our
        # rename: put its live lock back (unless yet another one appeared).
        with contextlib.suppress(OSError):
            os.link(moved, self.path)
        moved.unlink(missing_ok=True)
        return False

    def _refresh(self) -> None:
        while not self._stop.wait(REFRESH_S):
            info = _read(self.path)
            if not info or info.get("token") != self.token:
                logger.warning("tiheap %s: the lock %s was taken by %s while this driver ran",
                               self.what, self.path, describe(info))
                return
            with contextlib.suppress(OSError):
                os.utime(self.path)

    def release(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5)
            self._thread = None
        info = _read(self.path)
        if info and info.get("token") == self.token:
            self.path.unlink(missing_ok=True)
