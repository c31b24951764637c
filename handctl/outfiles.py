"""Files people hand to handctl or get from it: read with one-line errors, written atomically.

A command that will write a file checks the path first (:func:`check_output_path`), so a
bad path fails in one line before a long simulation, and writes through
:func:`atomic_write`, so an error half-way leaves no half-written file behind. A file a user
names as input (a CSV, a mesh) is read through :func:`read_user_text`, so every reader says
what is wrong with it the same way.
"""

from __future__ import annotations

import contextlib
import os
import sqlite3
import stat
import tempfile
import time
from collections.abc import Iterable, Iterator
from pathlib import Path

from handctl.errors import HandctlError


def read_user_text(
    path: Path,
    *,
    file_label: str,
    dir_label: str,
    expected: str,
    error: type[HandctlError] = HandctlError,
    encoding: str | None = "utf-8-sig",
    undecodable: str = "not UTF-8 text",
    newline: str | None = None,
) -> str:
    """The text of a file the user named, or one line saying why it cannot be read.

    ``file_label`` and ``dir_label`` start the messages (``"CSV file x.csv"``), ``expected``
    ends the directory one (``"a file"``); ``error`` is the HandctlError subclass raised.
    ``newline`` is :func:`open`'s (``""``: line endings kept as written, as the csv module
    wants them, so a line break inside a quoted cell is read back as it was).
    """
    try:
        with path.open(encoding=encoding, newline=newline) as fh:
            return fh.read()
    except FileNotFoundError:
        raise error(f"{file_label} does not exist") from None
    except IsADirectoryError:
        raise error(f"{dir_label} is a directory, not {expected}") from None
    except (OSError, UnicodeDecodeError) as exc:
        reason = exc.strerror if isinstance(exc, OSError) and exc.strerror else undecodable
        raise error(f"{file_label} cannot be read: {reason}") from None


def check_output_path(path: str | Path, suffixes: Iterable[str] | None, *, what: str) -> Path:
    """Return ``path`` if a file with an allowed suffix can be created there.

    ``suffixes`` are lower-case with the dot (``".png"``), or None for any name; ``what``
    names the option in messages (``"--trace"``). Raises HandctlError for a wrong suffix, a
    missing or unwritable parent directory or a path that is a directory.
    """
    allowed = None if suffixes is None else tuple(suffixes)
    if not str(path).strip():
        # Path('') is '.', the working directory: say what was given, not "'' is a directory".
        kind = "a file name" if allowed is None else f"a {' or '.join(allowed)} file name"
        raise HandctlError(f"{what} {str(path)!r} is empty; give {kind}")
    # A directory first: 'snaps/' is a folder given where a file is wanted, whatever its
    # (missing) suffix says.
    if Path(path).is_dir() or str(path).endswith(os.sep):
        raise HandctlError(f"{what} {str(path)!r} is a directory; give a file name")
    path = Path(path)
    if allowed is not None and path.suffix.lower() not in allowed:
        raise HandctlError(
            f"{what} {str(path)!r} has suffix {path.suffix or '(none)'!r}; allowed: "
            f"{', '.join(allowed)}"
        )
    parent = check_parent_dir(path, what=what)
    if not os.access(parent, os.W_OK):
        raise HandctlError(f"{what} {str(path)!r}: directory {str(parent)!r} is not writable")
    return path


def check_parent_dir(path: str | Path, *, what: str) -> Path:
    """The directory ``path`` (a file or a folder to be made) would go in; HandctlError
    naming ``path`` as given when that directory does not exist or is a file. ``what``
    names the option in messages (``"--out"``). Writability is the caller's to check."""
    shown = str(path)
    parent = Path(path).parent
    if parent.exists() and not parent.is_dir():
        # "does not exist" was wrong: it does, as a file (a store, a model) named as a folder.
        raise HandctlError(f"{what} {shown!r}: {str(parent)!r} is a file, not a directory")
    if not parent.is_dir():
        raise HandctlError(f"{what} {shown!r}: directory {str(parent)!r} does not exist")
    return parent


@contextlib.contextmanager
def atomic_write(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success it replaces ``path`` in one step.

    On any error the temporary file is removed and ``path`` is left as it was. A write the
    system refuses (disk full, the folder made read-only meanwhile) is one HandctlError
    naming the file: it is the machine, not the hand or a bug.

    A file that is replaced keeps its permission bits (a user's 0600 file stays private); a
    new one gets those a plain open() gives under the umask. The new content is fsynced
    before the rename and the folder after it, so a power cut leaves the old file or the
    new one under ``path``, never an empty one.
    """
    path = Path(path)
    try:
        fd, tmp_name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    except OSError as exc:
        raise HandctlError(f"cannot write {str(path)!r}: {exc.strerror or exc}") from exc
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        yield tmp
        os.chmod(tmp, _mode_for(path))
        # Without this the rename can reach the disk before the data does (ext4, xfs).
        # Opened by name: the caller may have written through a file object of its own.
        fd = os.open(tmp, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
        os.replace(tmp, path)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise HandctlError(f"cannot write {str(path)!r}: {exc.strerror or exc}") from exc
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    _fsync_dir(path.parent)


def _mode_for(path: Path) -> int:
    """Permission bits for the file that will replace ``path``: the existing file's, or, for
    a new file, what a plain open() gives (mkstemp's own 0600 would hide it from others)."""
    try:
        return stat.S_IMODE(os.stat(path).st_mode)
    except FileNotFoundError:
        umask = os.umask(0)
        os.umask(umask)
        return 0o666 & ~umask


def _fsync_dir(folder: Path) -> None:
    """Make a rename in ``folder`` durable, where the system lets a directory be fsynced.

    Best effort: some systems and file systems refuse to open or fsync a directory, and the
    file is already in place by then, so a refusal is no reason to fail the write.
    """
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def write_text_atomic(path: str | Path, text: str) -> None:
    """Write ``text`` to ``path`` atomically (see :func:`atomic_write`)."""
    with atomic_write(path) as tmp:
        tmp.write_text(text)


def sqlite_wal(conn: sqlite3.Connection, wait_s: float) -> str:
    """Switch ``conn``'s database to SQLite's WAL journal; the journal mode it then has.

    Two processes creating one file at once both switch it, and SQLite answers the one that
    loses "database is locked" at once instead of calling its busy handler (a journal-mode
    change upgrades a read lock, and waiting there could deadlock). The switch is retried
    for up to ``wait_s`` seconds, as long as a write waits for a lock; a file already in WAL
    mode answers at once.
    """
    deadline = time.monotonic() + wait_s
    while True:
        try:
            return str(conn.execute("PRAGMA journal_mode=WAL").fetchone()[0]).lower()
        except sqlite3.OperationalError as exc:
            if exc.sqlite_errorname != "SQLITE_BUSY" or time.monotonic() >= deadline:
                raise
            time.sleep(0.01)  # the other process's switch takes a few milliseconds


def refuse_pending_wal(path: Path, what: str, rows: str, advice: str) -> None:
    """Before reading the SQLite file ``path`` as immutable (read-only media, where its
    ``-shm`` index cannot be made): HandctlError if a ``-wal`` journal beside it holds
    commits, which an immutable read would leave out without a word. ``what`` names the
    file ("results file 'x.sqlite'"), ``rows`` what the journal holds ("trials"),
    ``advice`` the end of the message (what to do once both files are copied)."""
    wal = Path(f"{path}-wal")
    if wal.is_file() and wal.stat().st_size > 0:
        raise HandctlError(
            f"{what} has {rows} in its WAL journal {wal.name!r} (left by a process that was "
            f"stopped) that cannot be read where they are, read-only: copy {path.name!r} and "
            f"{wal.name!r} to a directory you can write and {advice}"
        )
