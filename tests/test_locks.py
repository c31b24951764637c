"""handctl.locks.Flock: the one flock helper the batch cache, results files and calibration
folders share (there were three copies, each a little different)."""

from __future__ import annotations

import sqlite3
import subprocess
import sys
import threading
from pathlib import Path

from handctl.locks import Flock

_HOLDER = """
import fcntl, os, sys, time
fd = os.open(sys.argv[1], os.O_RDONLY)
fcntl.flock(fd, fcntl.LOCK_EX)
print("holding", flush=True)
sys.stdin.readline()  # until the test says to let go
"""


def _hold(path: Path) -> subprocess.Popen[str]:
    holder = subprocess.Popen(
        [sys.executable, "-c", _HOLDER, str(path)],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )
    assert holder.stdout is not None and holder.stdout.readline().strip() == "holding"
    return holder


def test_a_lock_another_process_holds_is_refused_at_once_or_waited_for(tmp_path: Path) -> None:
    db = tmp_path / "r.sqlite"
    conn = sqlite3.connect(db)
    conn.execute("CREATE TABLE t (x)")
    conn.commit()
    before = db.read_bytes()
    holder = _hold(db)
    try:
        assert Flock(db).acquire(wait=False) is False  # refused, not waited for
        lock = Flock(db)
        said: list[str] = []
        got = threading.Event()

        def take() -> None:
            lock.acquire(on_wait=lambda: said.append("waiting"))
            got.set()

        taker = threading.Thread(target=take)
        taker.start()
        assert not got.wait(timeout=0.5)  # still held by the other process
        assert holder.stdin is not None
        holder.stdin.write("\n")
        holder.stdin.flush()
        holder.wait(timeout=30)
        taker.join(timeout=30)
        assert got.is_set() and lock.held and said == ["waiting"]  # said once
        # SQLite's own locks on the file are not the flock's: it writes while we hold it.
        conn.execute("INSERT INTO t VALUES (1)")
        conn.commit()
        lock.release()
        lock.release()  # idempotent
        assert not lock.held
    finally:
        if holder.poll() is None:
            holder.kill()
        conn.close()
    assert db.read_bytes() != before  # written by SQLite, not truncated by the lock
    assert sqlite3.connect(db).execute("SELECT x FROM t").fetchall() == [(1,)]


def test_two_locks_in_one_process_exclude_each_other_and_a_folder_can_be_locked(
    tmp_path: Path,
) -> None:
    """The batch cache's test runs its two 'runs' as threads of one process: the second
    lock must still wait for the first."""
    with Flock(tmp_path):  # a calibration folder, locked in place
        assert Flock(tmp_path).acquire(wait=False) is False
    second = Flock(tmp_path)
    assert second.acquire(wait=False) is True
    second.release()
    made = tmp_path / ".x.lock"
    with Flock(made, create=True) as lock:  # the batch cache's lock file, made if missing
        assert lock.held and made.is_file() and made.stat().st_size == 0
    assert made.is_file()  # left in place: removing it would let two runs both teach
