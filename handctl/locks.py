"""Locks between handctl processes: the one ``flock`` helper, who holds a lock, and the one
line for a lock held too long.

:class:`Flock` is the one way handctl takes an OS lock of its own (the batch cache's
data set, a results file's run, a calibration folder's read-merge-write). It is ``flock(2)``
and not the ``filelock`` package: two of the three lock an existing file or folder in place
(a results database, a calibration directory), which ``filelock`` would open for writing and
truncate, or cannot open at all. ``flock`` is per open file description, so a second
:class:`Flock` on one path waits for the first even in the same process (another thread), and
it does not touch SQLite's own POSIX record locks on the same file. The kernel drops it when
the process ends however it ends (kill -9 too): no stale lock is ever left to clear.

:func:`lock_holder` names the process holding a lock (Linux's ``/proc/locks``), so every
message about a held lock says "PROCESS has held ..." where it can be known, and
:func:`busy_message` is that message for an SQLite write lock held past the wait
(:func:`busy_wait_s`; ``HANDCTL_BUSY_WAIT_S`` shortens it, for tests).
"""

from __future__ import annotations

import contextlib
import fcntl
import os
from collections.abc import Callable
from pathlib import Path
from types import TracebackType

from handctl.errors import HandctlError

BUSY_WAIT_ENV = "HANDCTL_BUSY_WAIT_S"
"""Overrides how long a write waits for another process's SQLite lock on a results file or a
grasp store (s), for tests of a lock held past the wait; unset, each keeps its default."""


class Flock:
    """An exclusive ``flock(2)`` on ``path``, held from :meth:`acquire` to :meth:`release`.

    ``path`` may be a file or a directory; with ``create`` a missing file is made (empty,
    and best left in place afterwards: a lock file removed while another process waits on it
    lets a third lock a new one). ``with Flock(path):`` waits for the lock; a lock held past
    one block (a run's, released after its database is closed) uses the two methods.
    """

    def __init__(self, path: str | Path, *, create: bool = False) -> None:
        self.path = Path(path)
        self._create = create
        self._fd: int | None = None

    @property
    def held(self) -> bool:
        """Whether this object holds the lock now."""
        return self._fd is not None

    def acquire(self, *, wait: bool = True, on_wait: Callable[[], None] | None = None) -> bool:
        """Take the lock: True once held. Another holder: with ``wait``, ``on_wait()`` is called
        once (to say so) and the call blocks until it is released; without, False at once.

        Raises OSError where ``path`` cannot be opened (missing, not allowed).
        """
        if self._fd is not None:
            return True
        # Read-only: the lock needs no write access, and a database locked in place must not
        # be opened in a mode that could change it.
        flags = os.O_RDONLY | (os.O_CREAT if self._create else 0)
        fd = os.open(self.path, flags, 0o666)
        try:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                if not wait:
                    os.close(fd)
                    return False
                if on_wait is not None:
                    on_wait()
                fcntl.flock(fd, fcntl.LOCK_EX)
        except BaseException:
            with contextlib.suppress(OSError):  # never leak the descriptor of a lock not taken
                os.close(fd)
            raise
        self._fd = fd
        return True

    def release(self) -> None:
        """Release the lock (idempotent): closing the descriptor drops it."""
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None

    def __enter__(self) -> Flock:
        self.acquire()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.release()


def lock_holder(files: dict[str, str | None], *, kind: str = "POSIX") -> str | None:
    """'process PID (COMMAND)' holding a write lock of ``kind`` ("POSIX" or "FLOCK") on one of
    ``files`` (path -> the locked start byte that tells, None for any), as Linux's
    ``/proc/locks`` lists it; None where that cannot be told (another OS, another PID
    namespace, no holder). This process's own locks are not reported.
    """
    targets: dict[str, str | None] = {}  # file id "maj:min:inode" -> start byte (None: any)
    for name, byte in files.items():
        try:
            st = os.stat(name)
        except OSError:
            continue
        targets[f"{os.major(st.st_dev):02x}:{os.minor(st.st_dev):02x}:{st.st_ino}"] = byte
    try:
        lines = Path("/proc/locks").read_text().splitlines()
    except OSError:
        return None
    for line in lines:
        fields = line.split()
        # "1: POSIX  ADVISORY  WRITE 4504 fe:00:2181490 120 120"; a process waiting for a
        # lock is listed too, as "1: -> FLOCK ...": skipped by the field checks.
        if len(fields) < 8 or fields[1] != kind or fields[3] != "WRITE":
            continue
        if fields[5] not in targets or targets[fields[5]] not in (None, fields[6]):
            continue
        if not fields[4].isdigit() or int(fields[4]) == os.getpid():
            continue
        pid = fields[4]
        try:
            raw = Path(f"/proc/{pid}/cmdline").read_bytes()
        except OSError:
            return f"process {pid}"
        # Whitespace collapsed: an argument may hold newlines (python -c SCRIPT), and the
        # message it goes in is one line.
        command = " ".join(raw.decode(errors="replace").replace("\0", " ").split())
        return f"process {pid} ({command[:60]})" if command else f"process {pid}"
    return None


def sqlite_write_lock_holder(path: str | Path) -> str | None:
    """:func:`lock_holder` of SQLite's write lock on the database ``path``. In WAL mode the
    write lock is a POSIX lock on byte 120 of the ``-shm`` index (SQLite's WAL_WRITE_LOCK);
    in rollback mode, one on the database file itself."""
    return lock_holder({f"{path}-shm": "120", str(path): None})


def busy_wait_s(default: float) -> float:
    """How long a write waits for another process's SQLite lock (s): ``$HANDCTL_BUSY_WAIT_S``
    if set, else ``default``. A bad value is one line naming it."""
    raw = os.environ.get(BUSY_WAIT_ENV, "").strip()
    if not raw:
        return default
    try:
        value = float(raw)
    except ValueError:
        value = -1.0
    if not 0 < value < float("inf"):
        raise HandctlError(
            f"{BUSY_WAIT_ENV}={raw!r}: allowed a number of seconds above 0 (unset: the default)"
        )
    return value


def busy_message(what: str, path: str | Path, wait_s: float) -> str:
    """The one line for a write that waited ``wait_s`` (s) for another process's SQLite write
    lock on ``path``, ``what`` naming the file ("results file 'r.sqlite'"). Handctl's own
    writes hold the lock for milliseconds, so this is another program's open transaction."""
    holder = sqlite_write_lock_holder(path) or "another process"
    return (
        f"{what} is busy: {holder} has held its write lock for over {wait_s:g} s (an open "
        "sqlite3 shell, a stopped job?); finish or close it, then run this command again"
    )
