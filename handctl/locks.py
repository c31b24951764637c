"""Locks between handctl processes: the one ``flock`` helper.

:class:`Flock` is the one way handctl takes an OS lock of its own (the batch cache's
data set, a results file's run, a calibration folder's read-merge-write). It is ``flock(2)``
and not the ``filelock`` package: two of the three lock an existing file or folder in place
(a results database, a calibration directory), which ``filelock`` would open for writing and
truncate, or cannot open at all. ``flock`` is per open file description, so a second
:class:`Flock` on one path waits for the first even in the same process (another thread), and
it does not touch SQLite's own POSIX record locks on the same file. The kernel drops it when
the process ends however it ends (kill -9 too): no stale lock is ever left to clear.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
from collections.abc import Callable
from pathlib import Path
from types import TracebackType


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
