"""One driver per sweep store: a lock file beside it, with host and pid.

``.<store>.lock`` (next to ``sweep.zarr``) holds JSON: host, pid, the
process's start time, a random token, whether it is held by an advisory
lock, and when it was taken. It is always written in full under a unique
temporary name first and then put in place in one step (a hard link, which
fails if a lock exists, also on NFS; or a rename over a stale one), so a
reader never sees half of it. A second driver refuses with one line naming
the holder; nothing is computed twice.

**Advisory locks.** Where the filesystem has them (``flock``: local disks,
and NFS with its lock manager), the holder keeps the lock file open with the
kernel's exclusive advisory lock on it, taken on the temporary file before it
is linked into place, so the lock is held from the first moment the file is
visible. The kernel drops it the moment the holder dies, however it dies: a
driver of this host that finds the advisory lock free (and the file says it
was held by one) takes the lock over at once, whatever the pid looks like
now (reused, or of another PID namespace with the same host name). A takeover
holds the stale file's advisory lock while it renames its own, already
locked, file over it: the path never names nothing, and two drivers breaking
one stale lock cannot both win (the second finds the advisory lock held).

**Without advisory locks** (some FUSE and SMB mounts; flock fails), the
hard-link protocol alone: a lock is stale when

- its host is this host and its pid is not running, or is running but
  started at another time (the pid was reused): the driver was killed;
- its host is another one and the file has not been refreshed for
  `STALE_AFTER_S` (the holder touches it every `REFRESH_S` from a thread; a
  pid on another machine cannot be checked directly);
- it cannot be read (not written by this code).

Every change of a lock file that is present (a takeover, a release) is then
made under a short-lived second lock, ``.<store>.lock.break`` (hard-linked,
held for a few milliseconds): the stale file is read again under it and
replaced by a rename over it, so no other driver can slip in between and the
live lock is never deleted. The only window left is a breaker killed inside
those milliseconds, whose ``.break`` file is taken over after
`BREAK_STALE_S`.

A lock of another host is judged by the same staleness rule with advisory
locks too (NFS mounted with local locks would not show a remote holder's).
The age of a lock file is measured on the file server's clock, never this
host's: a probe file is written beside it and the two modification times
compared.

**Takeover.** A driver whose lock file was replaced (taken over by a driver
that judged it stale, or deleted by hand and taken by another) stops: `check`
raises `LockLost` (one line), and the driver calls it before each of its
writes; the refresh thread notices too.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import errno
import json
import logging
import os
import random
import socket
import tempfile
import threading
import time
import uuid
from collections.abc import Callable
from pathlib import Path
from typing import Any

from ..errors import UserError

try:
    import fcntl
except ImportError:  # not POSIX: the hard-link protocol alone
    fcntl = None  # type: ignore[assignment]

logger = logging.getLogger("tiheap.sweep")

#: How often the holder refreshes the lock file's time and checks it still holds it (s).
REFRESH_S = 60.0
#: A lock of another host not refreshed for this long is stale (seconds).
STALE_AFTER_S = 600.0
#: A ``.break`` file (held for milliseconds) older than this is a killed breaker's (s).
BREAK_STALE_S = 30.0
#: How long `acquire` waits for a takeover in progress elsewhere to settle (s).
WAIT_S = 5.0
#: errno values of a filesystem without advisory locks.
_NO_LOCKS = {errno.ENOLCK, errno.EOPNOTSUPP, errno.ENOTSUP, errno.ENOSYS, errno.EINVAL}
#: errno values of a hard link the filesystem refuses (not: the name exists).
_NO_LINKS = {errno.EPERM, errno.EOPNOTSUPP, errno.ENOTSUP, errno.EXDEV}


class StoreLocked(UserError):
    """Another live driver holds the store's lock."""


class LockLost(StoreLocked):
    """This driver's lock was taken over: it stops before its next write."""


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


def _try_flock(fd: int) -> bool | None:
    """Take the exclusive advisory lock of open file `fd` without waiting: True if
    taken, False if another holds it, None if the filesystem has none."""
    if fcntl is None:
        return None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        return False
    except OSError as e:
        if e.errno in (errno.EAGAIN, errno.EACCES):
            return False
        if e.errno in _NO_LOCKS:
            return None
        raise
    return True


def _parse(data: bytes) -> dict[str, Any] | None:
    try:
        info = json.loads(data)
    except ValueError:
        return None
    return info if isinstance(info, dict) else None


def _read(path: Path) -> dict[str, Any] | None:
    try:
        return _parse(path.read_bytes())
    except OSError:
        return None


def _read_fd(fd: int) -> dict[str, Any] | None:
    try:
        return _parse(os.pread(fd, 1 << 16, 0))
    except OSError:
        return None


def _ident(st: os.stat_result) -> tuple[int, int]:
    return st.st_dev, st.st_ino


def _names(path: Path, ident: tuple[int, int]) -> bool:
    """Whether `path` is (still) the file `ident`."""
    try:
        return _ident(os.stat(path)) == ident
    except FileNotFoundError:
        return False


def _server_now(directory: Path, prefix: str) -> float:
    """The file server's clock: the modification time of a probe file written now.

    Compared with a lock file's time, it gives the lock's age on one clock even
    when this host's clock is off the server's (NFS sets the times it stores).
    """
    fd, name = tempfile.mkstemp(prefix=f"{prefix}.clock-", dir=directory)
    try:
        try:
            os.write(fd, b"\n")
        finally:
            os.close(fd)
        return os.stat(name).st_mtime
    finally:
        with contextlib.suppress(OSError):
            os.unlink(name)


def _stale_reason(info: dict[str, Any] | None, age: Callable[[], float],
                  free: bool | None = None) -> str | None:
    """Why a lock is stale, or None when its holder may be alive.

    `age` gives the lock file's age on the file server's clock (asked only when
    needed: it writes a probe file); `free` is True when this driver holds the
    file's advisory lock now (no process keeps it), None without advisory locks.
    """
    if info is None:
        # Written complete in one step (see _create), so an unreadable lock
        # is not ours; give a driver on a filesystem without hard links a
        # moment to finish writing it.
        return "unreadable lock file" if age() > 10 else None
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
        if free and info.get("flock") is True:
            # Its holder kept the advisory lock from the file's first moment and
            # the kernel drops it only when the holder dies: the pid we see is
            # another process (reused at once, or of another PID namespace).
            return f"its advisory lock is free: the driver of pid {pid} is gone"
        return None
    a = age()
    if a > STALE_AFTER_S:
        return f"not refreshed for {a / 60:.0f} minutes"
    return None


def describe(info: dict[str, Any] | None) -> str:
    if not info:
        return "an unknown driver"
    return f"pid {info.get('pid')} on {info.get('host')} since {info.get('since')}"


class StoreLock:
    """The lock of one store, held from `acquire` to `release` (or as a context).

    ``with StoreLock(store, "sweep") as lock:`` refuses with `StoreLocked` (a
    UserError: one line, exit code 2) while another live driver holds it; the
    holder calls ``lock.check()`` before each write, which raises `LockLost`
    once another driver has taken the lock over.
    """

    def __init__(self, store: str | Path, what: str = "sweep") -> None:
        self.path = lock_path(store)
        self.store = Path(store).absolute()
        self.what = what
        self.token = uuid.uuid4().hex
        self.took_over: str | None = None  # the stale holder we replaced, if any
        self.lost: str | None = None  # who took the lock from us, once that happened
        self._fd: int | None = None  # the lock file, open, with its advisory lock
        self._file: tuple[int, int] | None = None  # (device, inode) of our lock file
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def __enter__(self) -> StoreLock:
        self.acquire()
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()

    @property
    def held(self) -> bool:
        return self._file is not None

    def _info(self, flock: bool) -> dict[str, Any]:
        pid = os.getpid()
        return {"host": socket.gethostname(), "pid": pid, "started": _started(pid),
                "token": self.token, "what": self.what, "flock": flock,
                "since": _dt.datetime.now().astimezone().isoformat(timespec="seconds")}

    # ---- taking it ----------------------------------------------------------------

    def acquire(self) -> None:
        if self.held:
            raise RuntimeError(f"{self.path} is held already by this StoreLock")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.lost = None
        deadline = time.monotonic() + WAIT_S
        while True:
            if self._create():
                break
            outcome, info = self._take_over_or_refuse()
            if outcome == "taken":
                break
            if time.monotonic() > deadline:
                if outcome == "busy":  # held, and the holder looks dead: keep refusing
                    raise self._refusal(info)
                raise StoreLocked(f"could not take the lock {self.path} of store "
                                  f"{self.store}; another driver keeps taking it")
            if outcome == "busy":
                time.sleep(0.005 + 0.02 * random.random())
        self._thread = threading.Thread(target=self._refresh, daemon=True,
                                        name=f"tiheap-lock-{self.store.name}")
        self._thread.start()

    def _refusal(self, info: dict[str, Any] | None) -> StoreLocked:
        held = info or {}
        dead_hint = ("" if held.get("host") == socket.gethostname() else
                     ", or delete the lock if that driver is dead")
        return StoreLocked(f"store {self.store} is in use by another tiheap "
                           f"{held.get('what', 'driver')} ({describe(info)}; lock "
                           f"{self.path}); wait for it to finish{dead_hint}")

    def _new_file(self) -> tuple[Path, int | None, tuple[int, int]]:
        """Our lock file, complete, under a unique temporary name beside the lock,
        with its advisory lock taken when the filesystem has them.

        Returns (its path, the open file holding the advisory lock or None, its identity).
        """
        fd, name = tempfile.mkstemp(prefix=f"{self.path.name}.", suffix=".tmp",
                                    dir=self.path.parent)
        tmp = Path(name)
        try:
            locked = _try_flock(fd)
            data = (json.dumps(self._info(flock=locked is True)) + "\n").encode()
            view = memoryview(data)
            while view:
                view = view[os.write(fd, view):]
            os.fchmod(fd, 0o644)  # readable by every driver (mkstemp makes it 0600)
            ident = _ident(os.fstat(fd))
        except BaseException:
            os.close(fd)
            tmp.unlink(missing_ok=True)
            raise
        if locked is not True:
            os.close(fd)
            return tmp, None, ident
        return tmp, fd, ident

    def _create(self) -> bool:
        """Put our lock file in place if there is none; True if we hold the lock now."""
        tmp, fd, ident = self._new_file()
        try:
            os.link(tmp, self.path)  # atomic, fails if the lock exists (also on NFS)
        except FileExistsError:
            _close(fd)
            return False
        except OSError as e:
            _close(fd)
            if e.errno not in _NO_LINKS:
                raise
            return self._create_exclusive()  # no hard links here
        finally:
            tmp.unlink(missing_ok=True)
        self._hold(fd, ident)
        return True

    def _create_exclusive(self) -> bool:
        """Without hard links (some FUSE and SMB mounts): exclusive create, then write.
        A reader may see it empty for a moment: unreadable locks are judged stale
        only after 10 s."""
        try:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_EXCL, 0o644)
        except FileExistsError:
            return False
        locked = _try_flock(fd)
        data = (json.dumps(self._info(flock=locked is True)) + "\n").encode()
        os.write(fd, data)
        ident = _ident(os.fstat(fd))
        if locked is not True:
            os.close(fd)
            fd = None
        self._hold(fd, ident)
        return True

    def _hold(self, fd: int | None, ident: tuple[int, int]) -> None:
        self._fd, self._file = fd, ident
        self._stop.clear()

    def _age(self, mtime: float) -> float:
        """Age of a lock file's time `mtime`, on the file server's clock."""
        return _server_now(self.path.parent, self.path.name) - mtime

    def _take_over_or_refuse(self) -> tuple[str, dict[str, Any] | None]:
        """A lock file exists: take it over if it is stale.

        Returns ("taken", info) when we hold the lock now, ("again", info) when the
        file changed while we looked, ("busy", info) when it looks stale but
        another process keeps its advisory lock (a driver taking it over right
        now); raises StoreLocked when its holder may be alive.
        """
        try:
            fd = os.open(self.path, os.O_RDONLY)
        except FileNotFoundError:
            return "again", None  # released meanwhile
        keep = False
        try:
            free = _try_flock(fd)
            st = os.fstat(fd)
            if not _names(self.path, _ident(st)):
                return "again", None  # replaced or released while we opened it
            info = _read_fd(fd)
            reason = _stale_reason(info, lambda: self._age(st.st_mtime), free)
            if reason is None:
                raise self._refusal(info)
            if free is False:
                return "busy", info
            if free is True:
                # We hold the stale file's advisory lock, and the lock path still
                # names it: nobody else can replace it until we let go.
                keep = self._replace(fd)
                taken = keep
            else:
                taken = self._replace_linked(info, _ident(st))
            if not taken:
                return "again", info
        finally:
            if not keep:
                os.close(fd)
        self.took_over = f"{describe(info)}: {reason}"
        logger.warning("tiheap %s: took over the stale lock of %s (%s)", self.what,
                       describe(info), reason)
        return "taken", info

    def _replace(self, stale_fd: int) -> bool:
        """Rename our locked file over the stale one whose advisory lock we hold."""
        tmp, fd, ident = self._new_file()
        if fd is None:  # the filesystem locked one file and not the next: give up on it
            tmp.unlink(missing_ok=True)
            return False
        try:
            os.rename(tmp, self.path)  # atomic: the path never names nothing
        except BaseException:
            os.close(fd)
            tmp.unlink(missing_ok=True)
            raise
        self._hold(fd, ident)
        os.close(stale_fd)  # the stale file, now nameless: its lock no longer matters
        return True

    def _replace_linked(self, stale: dict[str, Any] | None, stale_file: tuple[int, int]) -> bool:
        """Without advisory locks: under the ``.break`` lock, check that the lock
        path still names the stale file, then rename ours over it."""
        if not self._lock_breaking():
            return False
        try:
            # Under .break a present lock file changes only by our hand.
            if not _names(self.path, stale_file) or _read(self.path) != stale:
                return False
            tmp, fd, ident = self._new_file()
            try:
                os.rename(tmp, self.path)  # atomic: the live lock is never absent
            except BaseException:
                tmp.unlink(missing_ok=True)
                raise
            self._hold(fd, ident)
            return True
        finally:
            self._unlock_breaking()

    # ---- the .break lock (filesystems without advisory locks) -------------------------

    @property
    def _break_path(self) -> Path:
        return self.path.with_name(f"{self.path.name}.break")

    def _lock_breaking(self) -> bool:
        """Take the ``.break`` lock; False if another driver keeps it for `WAIT_S`."""
        mutex = self._break_path
        deadline = time.monotonic() + WAIT_S
        while True:
            tmp, _fd, _ = self._new_file()
            try:
                try:
                    os.link(tmp, mutex)
                    return True
                except FileExistsError:
                    pass
                try:
                    st = os.stat(mutex)
                except FileNotFoundError:
                    continue
                info = _read(mutex)
                here = info is not None and info.get("host") == socket.gethostname()
                gone = here and _stale_reason(info, lambda: 0.0) is not None
                if gone or self._age(st.st_mtime) > BREAK_STALE_S:
                    # A breaker killed within its milliseconds: replace its file.
                    os.rename(tmp, mutex)
                    if (_read(mutex) or {}).get("token") == self.token:
                        return True
            finally:
                tmp.unlink(missing_ok=True)
            if time.monotonic() > deadline:
                return False
            time.sleep(0.002 + 0.01 * random.random())

    def _unlock_breaking(self) -> None:
        mutex = self._break_path
        if (_read(mutex) or {}).get("token") == self.token:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(mutex)

    # ---- holding it -------------------------------------------------------------------

    def _lost_to(self) -> str | None:
        """None while the lock file is ours, else what became of it (one phrase)."""
        if self._file is None:
            return None
        if _names(self.path, self._file):
            if self._fd is not None:
                return None  # our file, kept open: its inode cannot be reused
            info = _read(self.path)
            if info is not None and info.get("token") == self.token:
                return None
        elif not self.path.exists():
            return "deleted (another driver may take it at any moment)"
        return f"taken over by {describe(_read(self.path))}"

    def check(self) -> None:
        """Raise `LockLost` if another driver has taken this lock over.

        The driver calls it before each write to the store: a driver whose lock
        was taken stops there, and the one that took it carries on alone.
        """
        if self.lost is None:
            self.lost = self._lost_to()
        if self.lost is not None:
            raise LockLost(f"tiheap {self.what}: the lock {self.path} of store {self.store} "
                           f"was {self.lost} while this driver ran; stopped before writing "
                           f"again (the other driver carries on; rerun this one once it is "
                           f"done)")

    def _refresh(self) -> None:
        while not self._stop.wait(REFRESH_S):
            lost = self._lost_to()
            if lost is not None:
                self.lost = lost
                logger.warning("tiheap %s: the lock %s was %s while this driver ran; it "
                               "stops before its next write", self.what, self.path, lost)
                return
            with contextlib.suppress(OSError):
                if self._fd is not None and os.utime in os.supports_fd:
                    os.utime(self._fd)  # our file, whatever the path names now
                else:
                    os.utime(self.path)

    def release(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5)
            self._thread = None
        if self._file is None:
            return
        fd, ident = self._fd, self._file
        self._fd = self._file = None
        try:
            if fd is not None:
                # While we hold its advisory lock nobody else replaces our file (a
                # takeover needs that lock; a creator needs the path free).
                if _names(self.path, ident):
                    with contextlib.suppress(FileNotFoundError):
                        os.unlink(self.path)
            elif self._lock_breaking():
                try:
                    info = _read(self.path)
                    if _names(self.path, ident) and info and info.get("token") == self.token:
                        os.unlink(self.path)
                finally:
                    self._unlock_breaking()
            else:
                logger.warning("tiheap %s: could not release the lock %s (its .break lock "
                               "stayed busy); the next driver takes it over", self.what,
                               self.path)
        finally:
            _close(fd)


def _close(fd: int | None) -> None:
    if fd is not None:
        with contextlib.suppress(OSError):
            os.close(fd)
