"""The results of a batch run: SQLite, one row per trial, committed as each trial finishes.

A trial is stored in its own transaction (WAL journal, ``synchronous=FULL``), so Ctrl-C, a
killed worker or a crash loses no finished trial; its key is the primary key, so a resumed
run skips it and nothing is stored twice. The simulated operator's taught patterns (the
``oracle`` predictor's targets and the reference of the report's error bars) are kept in
the same file.
"""

from __future__ import annotations

import csv
import io
import json
import os
import sqlite3
import time
import zlib
from collections.abc import Iterable, Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from handctl.errors import HandctlError
from handctl.locks import Flock, busy_message, busy_wait_s, lock_holder

SCHEMA_VERSION = 2
"""2: a trial's ``firm`` (held within the hold's tolerance); ``success`` is the source's
test, the object still in the hand at rest."""

_SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS trials (
    key TEXT PRIMARY KEY,
    object TEXT NOT NULL,
    object_class TEXT NOT NULL,
    shape TEXT NOT NULL,
    height_in REAL NOT NULL,
    predictor TEXT NOT NULL,
    controller TEXT NOT NULL,
    condition TEXT NOT NULL,
    repeat INTEGER NOT NULL,
    seed INTEGER NOT NULL,
    mass_kg REAL,
    success INTEGER NOT NULL,
    firm INTEGER NOT NULL,
    dropped INTEGER NOT NULL,
    undergrasps INTEGER NOT NULL,
    undergrasp_motors TEXT NOT NULL,
    undergrasps_sensed INTEGER NOT NULL,
    faulty_activations INTEGER NOT NULL,
    faulty_motors TEXT NOT NULL,
    displacement_mm REAL,
    error TEXT,
    targets TEXT NOT NULL,
    final TEXT NOT NULL,
    active TEXT NOT NULL,
    result TEXT NOT NULL,
    trace BLOB,
    snapshot BLOB,
    sim_s REAL NOT NULL,
    wall_s REAL NOT NULL,
    cpu_s REAL,
    created_at TEXT NOT NULL,
    settings TEXT
);
CREATE TABLE IF NOT EXISTS taught (
    object TEXT NOT NULL,
    height_in REAL NOT NULL,
    pattern TEXT NOT NULL,
    active TEXT NOT NULL,
    held INTEGER NOT NULL,
    settings TEXT,
    PRIMARY KEY (object, height_in)
);
"""

BUSY_WAIT_S = 30.0
"""How long a write waits for another process's lock on the file (s). A batch run's own
writes hold it for milliseconds (one trial), so a longer wait is another program's open
transaction: an sqlite3 shell, a stopped job."""

RESULT_TABLES = ("meta", "trials", "taught")
"""The tables of a results file (:data:`_SCHEMA`): a file with any other is not one."""

CSV_COLUMNS = (
    "key",
    "object",
    "object_class",
    "shape",
    "height_in",
    "predictor",
    "controller",
    "condition",
    "repeat",
    "seed",
    "mass_kg",
    "success",
    "firm",
    "dropped",
    "undergrasps",
    "undergrasp_motors",
    "undergrasps_sensed",
    "faulty_activations",
    "faulty_motors",
    "displacement_mm",
    "error",
    "targets",
    "final",
    "active",
    "sim_s",
    "wall_s",
    "cpu_s",
    "created_at",
)
"""Columns of ``batch export --csv``; motor lists are ``;``-separated, angle maps JSON."""


def _busy_wait(given: float | None) -> float:
    return busy_wait_s(BUSY_WAIT_S) if given is None else given


class ResultStore:
    """A results file. ``create=False`` refuses a path that is not an existing results file."""

    def __init__(
        self,
        path: str | Path,
        *,
        create: bool = True,
        readonly: bool = False,
        busy_wait_s: float | None = None,
    ) -> None:
        """``readonly`` (for reports and exports) opens an existing file without writing to
        it, so results on read-only media or in another user's directory can be read (where
        the file is writable, closing it still folds its WAL journal back, as any last
        connection does, so no -wal or -shm file is left beside it). ``busy_wait_s``: how
        long a write waits for another process's lock (s); None: ``$HANDCTL_BUSY_WAIT_S``,
        else :data:`BUSY_WAIT_S`."""
        self.path = Path(path)
        self._busy_wait_s = _busy_wait(busy_wait_s)
        self._run_lock: Flock | None = None
        """The descriptor holding :meth:`hold_for_run`'s lock (None: not held)."""
        if (readonly or not create) and not self.path.is_file():
            raise HandctlError(f"results file {str(self.path)!r} does not exist")
        if self.path.is_dir():
            raise HandctlError(f"results path {str(self.path)!r} is a directory; give a file")
        if not readonly:
            self._check_writable()
        try:
            self._conn = self._connect(readonly)
            if (readonly or not create) and "trials" not in self._tables():
                raise HandctlError(f"{str(self.path)!r} is not a handctl results file")
            if not readonly and not set(RESULT_TABLES) <= self._tables():
                # One transaction: a process opening the same new file at the same moment
                # sees no table or all of them, never a meta table alone (a foreign file).
                with self._tx() as conn:
                    for statement in _SCHEMA.split(";"):
                        if statement.strip():
                            conn.execute(statement)
            columns = self._trial_columns()
            taught_columns = self._columns_of("taught")
            # Files from before trials kept their CPU time, then their settings, and before
            # taught patterns kept what they were taught with. Added under the write lock,
            # the columns read again there: two processes opening one old file at once both
            # added them, and the second failed ('duplicate column name').
            added = {"cpu_s": "REAL", "settings": "TEXT"}
            if not readonly and (not set(added) <= columns or "settings" not in taught_columns):
                with self._tx() as conn:
                    columns = self._trial_columns()
                    for name, sql_type in added.items():
                        if name not in columns:
                            conn.execute(f"ALTER TABLE trials ADD COLUMN {name} {sql_type}")
                    if "settings" not in self._columns_of("taught"):
                        conn.execute("ALTER TABLE taught ADD COLUMN settings TEXT")
                columns = self._trial_columns()
                taught_columns = self._columns_of("taught")
            self._columns = columns
            self._taught_columns = taught_columns
            version = self.meta().get("schema_version")
        except sqlite3.DatabaseError as exc:
            self._close_failed_open()
            if exc.sqlite_errorname == "SQLITE_BUSY":
                raise HandctlError(self._busy()) from None
            raise HandctlError(f"results file {str(self.path)!r} cannot be used: {exc}") from None
        except HandctlError:
            self._close_failed_open()  # else its -wal and -shm stay beside a foreign file
            raise
        if version is None and not readonly:
            self.set_meta({"schema_version": str(SCHEMA_VERSION)})
        elif version is not None and version != str(SCHEMA_VERSION):
            self._close_failed_open()
            raise HandctlError(
                f"results file {str(self.path)!r} has schema version {version}; this handctl "
                f"reads version {SCHEMA_VERSION}"
            )

    def _check_writable(self) -> None:
        """One line naming the file or directory that cannot be written (SQLite says only
        'unable to open database file'). A run writes the file, its WAL journal and the
        journal's index beside it, so the directory must be writable too."""
        import os

        parent = self.path.resolve().parent
        if self.path.exists() and not os.access(self.path, os.W_OK):
            raise HandctlError(
                f"results file {str(self.path)!r} is read-only; give another --out (batch "
                "report and export read it where it is)"
            )
        if parent.is_dir() and not os.access(parent, os.W_OK | os.X_OK):
            raise HandctlError(
                f"results file {str(self.path)!r}: directory {str(parent)!r} is not writable; "
                "give an --out in a directory you can write"
            )

    def _connect(self, readonly: bool) -> sqlite3.Connection:
        if not readonly:
            from handctl.outfiles import sqlite_wal

            conn = sqlite3.connect(self.path, timeout=self._busy_wait_s, isolation_level=None)
            try:
                self._refuse_foreign(conn)  # before the switch to WAL: that writes the file
            except BaseException:
                conn.close()
                raise
            sqlite_wal(
                conn, self._busy_wait_s
            )  # a new file another process switches too: wait for it
            conn.execute("PRAGMA synchronous=FULL")
            return conn
        parent = self.path.resolve().parent
        if os.access(self.path, os.W_OK) and os.access(parent, os.W_OK | os.X_OK):
            # Where the file could be written, read it through a read-write connection that
            # is told to write nothing: a read-only one makes the -wal and -shm files beside
            # it and, read-only, cannot remove them when it closes (a finished `batch run`
            # or an export left two empty files beside the results file). The last
            # connection to close folds the journal back and removes both.
            conn = sqlite3.connect(self.path, timeout=self._busy_wait_s, isolation_level=None)
            conn.execute("PRAGMA query_only=ON")
            return conn
        uri = self.path.resolve().as_uri()
        conn = sqlite3.connect(
            f"{uri}?mode=ro", uri=True, timeout=self._busy_wait_s, isolation_level=None
        )
        try:
            conn.execute("SELECT COUNT(*) FROM sqlite_master").fetchone()
        except sqlite3.OperationalError:
            # A WAL file read where its -shm index cannot be made (read-only media, another
            # user's directory): nobody can be writing it there, so read it as immutable.
            conn.close()
            # Immutable reads the file alone: trials a killed run committed to a -wal journal
            # left beside it would be left out of the report without a word.
            from handctl.outfiles import refuse_pending_wal

            refuse_pending_wal(
                self.path, f"results file {str(self.path)!r}", "trials", "read them there"
            )
            conn = sqlite3.connect(
                f"{uri}?mode=ro&immutable=1", uri=True, timeout=30.0, isolation_level=None
            )
        return conn

    def _trial_columns(self) -> set[str]:
        return self._columns_of("trials")

    def _columns_of(self, table: str) -> set[str]:
        return {r[1] for r in self._conn.execute(f"PRAGMA table_info({table})")}

    def _tables(self) -> set[str]:
        return {
            r[0] for r in self._conn.execute("SELECT name FROM sqlite_master WHERE type='table'")
        }

    def _close_failed_open(self) -> None:
        conn = getattr(self, "_conn", None)
        if conn is not None:
            conn.close()

    def _refuse_foreign(self, conn: sqlite3.Connection) -> None:
        """HandctlError for an SQLite file with a table a results file does not have
        (:data:`RESULT_TABLES`): a grasp store or another program's database given as
        ``--out`` got the results tables and the run's meta keys written into it (and was
        switched to WAL), and its owner's next read of it found a file it had not made."""
        # SQLite's own tables are left out: ANALYZE (an sqlite3 shell's, a tool's) adds
        # sqlite_stat1 to a results file, which was then refused as another program's.
        tables = sorted(
            name
            for (name,) in conn.execute("SELECT name FROM sqlite_master WHERE type='table'")
            if not name.startswith("sqlite_")
        )
        if set(tables) <= set(RESULT_TABLES):
            return  # a new (or empty) file, or a results file
        app_id = conn.execute("PRAGMA application_id").fetchone()[0]
        from handctl.learn.store import APPLICATION_ID

        what = "a handctl grasp store" if app_id == APPLICATION_ID else "an SQLite database"
        shown = ", ".join(tables)[:80]
        raise HandctlError(
            f"results file {str(self.path)!r} is {what} (tables: {shown}), not a results "
            "file; give another --out (a new file is made for the run)"
        )

    def hold_for_run(self) -> None:
        """Make this process the file's only ``batch run`` until :meth:`close`, or refuse.

        Two runs of one plan on one file would each run every missing trial (the second's
        rows then ignored as already stored: twice the work for nothing). SQLite has no lock
        a process keeps across its commits that leaves readers free (``batch report`` reads a
        running file), so the run takes the OS's: a :class:`~handctl.locks.Flock` on the
        database file, which SQLite's own (POSIX record) locks do not see. The kernel drops
        it when the process ends however it ends (kill -9 too), so no stale lock is ever
        left to clear. It is
        released in :meth:`close` only after the connection is closed: closing another
        descriptor of the file would drop that connection's POSIX locks.
        """
        lock = Flock(self.path)
        if not lock.acquire(wait=False):
            holder = lock_holder({str(self.path): None}, kind="FLOCK")
            by = f"another batch run, {holder}," if holder else "another batch run"
            raise HandctlError(
                f"results file {str(self.path)!r} is being written by {by} that "
                "is still going; wait for it to finish (run this command again then: it "
                "resumes), or give another --out"
            )
        self._run_lock = lock

    def discard(self) -> None:
        """Close the file and delete it with its WAL journal and index. A lock taken by
        :meth:`hold_for_run` is released only once they are gone: a run that starts meanwhile
        then waits for no file this one is deleting, and loses no trial to the deletion."""
        self._conn.close()
        for leftover in (self.path, Path(f"{self.path}-wal"), Path(f"{self.path}-shm")):
            leftover.unlink(missing_ok=True)
        self.close()

    def close(self) -> None:
        """Close the file (idempotent); releases :meth:`hold_for_run`'s lock."""
        self._conn.close()
        if self._run_lock is not None:
            self._run_lock.release()  # hold_for_run's lock, only after the connection
            self._run_lock = None

    def __enter__(self) -> ResultStore:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _busy(self) -> str:
        """The one line for a write that waited its busy wait for the file's lock."""
        what = f"results file {str(self.path)!r}"
        return f"{busy_message(what, self.path, self._busy_wait_s)} (stored trials are kept)"

    @contextmanager
    def _tx(self) -> Iterator[sqlite3.Connection]:
        conn = self._conn
        try:
            conn.execute("BEGIN IMMEDIATE")
        except sqlite3.OperationalError as exc:
            if exc.sqlite_errorname == "SQLITE_BUSY":
                raise HandctlError(self._busy()) from None
            raise
        try:
            yield conn
        except BaseException:
            conn.execute("ROLLBACK")
            raise
        try:
            conn.execute("COMMIT")
        except sqlite3.OperationalError as exc:
            if conn.in_transaction:
                conn.execute("ROLLBACK")
            if exc.sqlite_errorname == "SQLITE_BUSY":
                raise HandctlError(self._busy()) from None
            raise

    # -- meta ------------------------------------------------------------------------------
    def meta(self) -> dict[str, str]:
        return dict(self._conn.execute("SELECT key, value FROM meta").fetchall())

    def set_meta(self, values: Mapping[str, str]) -> None:
        with self._tx() as conn:
            conn.executemany(
                "INSERT OR REPLACE INTO meta (key, value) VALUES (?, ?)", list(values.items())
            )

    def claim(self, plan_name: str, hand: str, profile_digest: str) -> None:
        """Mark the file as results of this plan and hand, or refuse one made by another."""
        meta = self.meta()
        wanted = {"plan": plan_name, "hand": hand, "profile_digest": profile_digest}
        # Where each value comes from: the plan file, not an option of the command.
        given_by = {
            "plan": "the plan's [plan] name",
            "hand": "the plan's [plan] hand",
            "profile_digest": f"the digest of the plan's hand {hand}'s profile",
        }
        if "plan" in meta:
            for k, v in wanted.items():
                if meta.get(k) != v:
                    theirs = "profile version" if k == "profile_digest" else k
                    raise HandctlError(
                        f"results file {str(self.path)!r} holds trials of {k} "
                        f"{meta.get(k)!r}, but {given_by[k]} is {v!r}; allowed: another --out "
                        f"for a new run, or a plan of that {theirs} to resume this file"
                    )
            return
        self.set_meta(wanted)

    # -- trials ----------------------------------------------------------------------------
    def done_keys(self) -> set[str]:
        return {r[0] for r in self._conn.execute("SELECT key FROM trials")}

    def add(self, row: Mapping[str, Any]) -> bool:
        """Store one trial (the dict :func:`handctl.experiments.runner.run_trial` returns);
        False if its key was already stored (nothing is stored twice)."""
        # Every CSV column plus the stored-only ones; the INSERT names columns, so order is free.
        cols = [*CSV_COLUMNS, "result", "trace", "snapshot", "settings"]
        values = dict(row)
        settings = values.get("settings")
        values["settings"] = None if settings is None else json.dumps(settings, sort_keys=True)
        for name in ("undergrasp_motors", "faulty_motors", "active"):
            values[name] = ";".join(values[name])
        for name in ("targets", "final", "result"):
            values[name] = json.dumps(values[name], sort_keys=True)
        trace = values.get("trace")
        values["trace"] = None if trace is None else zlib.compress(json.dumps(trace).encode(), 6)
        values["success"] = int(bool(values["success"]))
        values["firm"] = int(bool(values["firm"]))
        values["dropped"] = int(bool(values["dropped"]))
        values["created_at"] = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
        with self._tx() as conn:
            cur = conn.execute(
                f"INSERT OR IGNORE INTO trials ({', '.join(cols)}) "
                f"VALUES ({', '.join('?' for _ in cols)})",
                [values.get(c) for c in cols],
            )
            return cur.rowcount == 1

    def rows(self, *, with_blobs: bool = False) -> list[dict[str, Any]]:
        """Every stored trial as a dict, in key order; lists and maps decoded."""
        cols = [c for c in CSV_COLUMNS] + ["result"] + (["trace", "snapshot"] if with_blobs else [])
        # A file opened read-only may predate a column (cpu_s): read it as NULL.
        picked = [c if c in self._columns else f"NULL AS {c}" for c in cols]
        cur = self._conn.execute(f"SELECT {', '.join(picked)} FROM trials ORDER BY rowid")
        out = []
        for raw in cur.fetchall():
            row = dict(zip(cols, raw, strict=True))
            for name in ("undergrasp_motors", "faulty_motors", "active"):
                row[name] = [m for m in row[name].split(";") if m]
            for name in ("targets", "final", "result"):
                row[name] = json.loads(row[name])
            row["success"] = bool(row["success"])
            row["firm"] = bool(row["firm"])
            row["dropped"] = bool(row["dropped"])
            if with_blobs and row["trace"] is not None:
                row["trace"] = json.loads(zlib.decompress(row["trace"]))
            out.append(row)
        return out

    def settings(self) -> dict[str, dict[str, Any] | None]:
        """Per stored trial key, the settings it ran with (what
        :func:`handctl.experiments.runner.trial_settings` gave); None for trials stored before
        results files kept them, and for every trial of a file from before the column existed
        (opened read-only, as ``batch report`` does, it is not added: read it as NULL, as
        :meth:`rows` reads such columns)."""
        column = "settings" if "settings" in self._columns else "NULL AS settings"
        return {
            key: None if raw is None else json.loads(raw)
            for key, raw in self._conn.execute(f"SELECT key, {column} FROM trials")
        }

    def count(self) -> int:
        return int(self._conn.execute("SELECT COUNT(*) FROM trials").fetchone()[0])

    # -- taught patterns -------------------------------------------------------------------
    def taught(self) -> dict[tuple[str, float], dict[str, Any]]:
        out = {}
        for obj, h, pattern, active, held in self._conn.execute(
            "SELECT object, height_in, pattern, active, held FROM taught"
        ):
            out[(obj, float(h))] = {
                "pattern": json.loads(pattern),
                "active": [m for m in active.split(";") if m],
                "held": bool(held),
            }
        return out

    def taught_settings(self) -> dict[tuple[str, float], dict[str, Any] | None]:
        """Per stored (object id, height in inches), what its pattern was taught with (what
        :func:`handctl.experiments.runner.teach_settings` gave); None for patterns stored
        before results files kept it (a file opened read-only is not migrated: NULL)."""
        column = "settings" if "settings" in self._taught_columns else "NULL AS settings"
        return {
            (obj, float(h)): None if raw is None else json.loads(raw)
            for obj, h, raw in self._conn.execute(f"SELECT object, height_in, {column} FROM taught")
        }

    def add_taught(
        self,
        obj: str,
        height_in: float,
        pattern: Mapping[str, float],
        active: Iterable[str],
        held: bool,
        settings: Mapping[str, Any] | None = None,
    ) -> None:
        """Store the simulated operator's pattern for ``obj`` at ``height_in`` (inches),
        with ``settings``, what it was taught with (compared when a run resumes)."""
        shown = None if settings is None else json.dumps(dict(settings), sort_keys=True)
        with self._tx() as conn:
            conn.execute(
                "INSERT OR IGNORE INTO taught (object, height_in, pattern, active, held, "
                "settings) VALUES (?, ?, ?, ?, ?, ?)",
                (
                    obj,
                    float(height_in),
                    json.dumps(dict(pattern)),
                    ";".join(active),
                    int(held),
                    shown,
                ),
            )

    # -- export ----------------------------------------------------------------------------
    def export_csv(self) -> str:
        buf = io.StringIO()
        writer = csv.writer(buf, lineterminator="\n")
        writer.writerow(CSV_COLUMNS)
        for row in self.rows():
            cells = []
            for c in CSV_COLUMNS:
                v = row[c]
                if isinstance(v, list):
                    v = ";".join(v)
                elif isinstance(v, dict):
                    v = json.dumps(v, sort_keys=True)
                elif isinstance(v, bool):
                    v = int(v)
                elif v is None:
                    v = ""
                cells.append(v)
            writer.writerow(cells)
        return buf.getvalue()
