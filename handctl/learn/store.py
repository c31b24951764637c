"""The store of taught grasps: one SQLite file (stdlib ``sqlite3``, WAL journal).

A grasp that was committed is never lost: each :meth:`GraspStore.add` is one transaction, and
SQLite's WAL journal with ``synchronous=FULL`` makes a commit durable before ``add`` returns,
so a teaching process killed with SIGKILL (or a power cut) mid-write leaves every earlier
grasp intact and the file passing ``PRAGMA integrity_check``.

Schema (version :data:`SCHEMA_VERSION`, kept in the ``meta`` table; the file is also marked
with SQLite's ``application_id`` so a foreign database is told apart from an empty one):

- ``objects``: id, shape, length_m, diameter_m, mass_kg, role (one row per object id; a grasp
  may not store the same id with other sizes, since its old grasps would silently change);
- ``grasps``: id, hand, profile_digest, object_id (foreign key), height_in, angles (JSON,
  servo degrees per motor), active (JSON list of motors), taught_by, torques (JSON, N*m per
  motor, null when unsensed), created_at (ISO 8601 UTC), note, backend (the registered name
  of the backend the grasp was taught on; '' unknown).

Version 1 stores (no ``backend`` column) are migrated in place when opened for writing: one
transaction adds the column (every old grasp gets '', unknown) and sets the version. Opened
with ``create=False`` (the read paths) a version 1 store is read as it is, its grasps with
backend ''; a write through such a store migrates it first.

Lengths are stored in metres rounded to the nanometre, so that the CSV's inches give back
exactly the stored value. The CSV (:meth:`GraspStore.export_csv`, :meth:`GraspStore.import_csv`)
carries units in its column names: ``length_in``, ``angle_I_deg``, ``torque_I_nm``.
"""

from __future__ import annotations

import contextlib
import csv
import json
import math
import os
import re
import sqlite3
import sys
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, replace
from datetime import UTC, datetime
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any, get_args

from handctl.errors import HandctlError
from handctl.learn.records import GraspRecord, Role, TaughtBy
from handctl.units import in_to_m, m_to_in

if TYPE_CHECKING:
    from handctl.profile import HandProfile

SCHEMA_VERSION = 2
"""Version 2 added ``grasps.backend``; version 1 stores are migrated (see above)."""
APPLICATION_ID = 0x48414E44
"""``PRAGMA application_id`` of a handctl grasp store ("HAND" in ASCII)."""
DB_FILENAME = "grasps.sqlite"
BUSY_WAIT_S = 10.0
"""How long a write waits for another process's lock on the store (s). Handctl's own writes
hold it for milliseconds (one grasp, one import), so a longer wait is another program's open
transaction: an sqlite3 shell, a stopped job."""

SHAPES: tuple[str, ...] = ("cylinder", "sphere", "box", "mesh")
ROLES: tuple[str, ...] = get_args(Role)
TAUGHT_BY: tuple[str, ...] = get_args(TaughtBy)
LENGTH_DIGITS = 9
"""Stored lengths are rounded to 1e-9 m: far below any measurement, and it makes the inches
written to a CSV read back as exactly the stored metres."""

_ID_CHUNK = 500
"""Grasp ids per statement when deleting by id (SQLite bounds a statement's parameters)."""
_DIGEST_RE = re.compile(r"^[0-9a-f]{64}$")
_BACKEND_RE = re.compile(r"^[a-z0-9][a-z0-9._+-]{0,63}$")
"""A backend name as stored: an entry-point name as ``handctl.plugins`` looks it up
(stripped, lower case)."""
_ANGLE_RE = re.compile(r"^angle_(.+)_deg$")
_TORQUE_RE = re.compile(r"^torque_(.+)_nm$")

CSV_FIXED = (
    "id",
    "hand",
    "profile_digest",
    "object",
    "shape",
    "length_in",
    "diameter_in",
    "mass_kg",
    "height_in",
    "role",
    "taught_by",
    "note",
    "created_at",
    "backend",
)
"""The CSV's leading columns (``backend`` last: added in schema 2, after the columns older
files have in these places); then ``angle_<MOTOR>_deg`` per motor, ``torque_<MOTOR>_nm`` per
motor, and ``active`` (the active motors, space-separated)."""
CSV_REQUIRED = (
    "hand",
    "profile_digest",
    "object",
    "shape",
    "length_in",
    "diameter_in",
    "height_in",
    "active",
)

_SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (
    key   TEXT PRIMARY KEY,
    value TEXT NOT NULL
);
CREATE TABLE IF NOT EXISTS objects (
    id         TEXT PRIMARY KEY,
    shape      TEXT NOT NULL,
    length_m   REAL NOT NULL,
    diameter_m REAL NOT NULL,
    mass_kg    REAL,
    role       TEXT NOT NULL
);
CREATE TABLE IF NOT EXISTS grasps (
    id             INTEGER PRIMARY KEY AUTOINCREMENT,
    hand           TEXT NOT NULL,
    profile_digest TEXT NOT NULL,
    object_id      TEXT NOT NULL REFERENCES objects(id),
    height_in      REAL NOT NULL,
    angles         TEXT NOT NULL,
    active         TEXT NOT NULL,
    taught_by      TEXT NOT NULL,
    torques        TEXT NOT NULL,
    created_at     TEXT NOT NULL,
    note           TEXT NOT NULL DEFAULT '',
    backend        TEXT NOT NULL DEFAULT ''
);
CREATE INDEX IF NOT EXISTS grasps_hand ON grasps(hand, profile_digest);
CREATE INDEX IF NOT EXISTS grasps_object ON grasps(object_id);
"""


def default_data_dir() -> Path:
    """handctl's data directory: $HANDCTL_DATA_DIR, else $XDG_DATA_HOME/handctl, else
    ~/.local/share/handctl."""
    explicit = os.environ.get("HANDCTL_DATA_DIR")
    if explicit:
        return Path(explicit).expanduser()
    xdg = os.environ.get("XDG_DATA_HOME")
    if xdg:
        return Path(xdg).expanduser() / "handctl"
    return Path.home() / ".local" / "share" / "handctl"


def default_db_path() -> Path:
    """The grasp store used when no ``--db`` is given: ``<data dir>/grasps.sqlite``."""
    return default_data_dir() / DB_FILENAME


class _FieldError(ValueError):
    """A bad value in one field of a record or CSV row (the caller adds where it was)."""

    def __init__(self, field: str, message: str) -> None:
        super().__init__(f"{field}: {message}")
        self.field = field
        self.message = message


@dataclass(frozen=True)
class _ObjectRow:
    id: str
    shape: str
    length_m: float
    diameter_m: float
    mass_kg: float | None
    role: str

    def differs_from(self, other: _ObjectRow) -> str | None:
        """The first field on which two descriptions of one object id disagree, as a phrase."""
        if self.id != other.id:
            # One id in another case is the same object to every lookup (grasps(object_id=),
            # the catalog), so a second spelling is refused, not stored as a second object.
            return f"id spelled {other.id!r} (stored: {self.id!r}; ids match in any case)"
        if self.shape != other.shape:
            return f"shape {other.shape!r} (stored: {self.shape!r})"
        for key in ("length_m", "diameter_m"):
            a, b = getattr(self, key), getattr(other, key)
            if abs(a - b) > 1.5 * 10**-LENGTH_DIGITS:
                name = key.removesuffix("_m")
                return f"{name} {m_to_in(b):.4g} in (stored: {m_to_in(a):.4g} in)"
        a_kg, b_kg = self.mass_kg, other.mass_kg
        if (a_kg is None) != (b_kg is None) or (
            a_kg is not None and b_kg is not None and not math.isclose(a_kg, b_kg, rel_tol=1e-9)
        ):
            return f"mass {_show(b_kg)} kg (stored: {_show(a_kg)} kg)"
        if self.role != other.role:
            return f"role {other.role!r} (stored: {self.role!r})"
        return None


def _show(value: float | None) -> str:
    return "none" if value is None else f"{value:g}"


def _round_length(metres: float) -> float:
    return round(metres, LENGTH_DIGITS)


def _now() -> str:
    return datetime.now(UTC).isoformat(timespec="seconds")


# -- record validation ---------------------------------------------------------------------------
def _finite(value: Any, field: str, what: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise _FieldError(field, f"{value!r} is not a number of {what}")
    if not math.isfinite(value):
        raise _FieldError(field, f"{value!r} is not a finite number of {what}")
    return float(value)


def _normalised(record: GraspRecord) -> GraspRecord:
    """``record`` checked and in stored form (lengths rounded, one torque entry per motor).

    Raises _FieldError naming the first bad field.
    """
    for key in ("hand", "object_id"):
        value = getattr(record, key)
        if not isinstance(value, str) or not value.strip():
            raise _FieldError(key, "must be a non-empty name")
    if not isinstance(record.profile_digest, str) or not _DIGEST_RE.match(record.profile_digest):
        raise _FieldError(
            "profile_digest",
            f"{record.profile_digest!r} is not a profile digest (64 hex digits, as "
            "`handctl profile show --json` prints)",
        )
    if record.shape not in SHAPES:
        raise _FieldError("shape", f"{record.shape!r} is not a shape; shapes: {', '.join(SHAPES)}")
    for key in ("length_m", "diameter_m"):
        if _finite(getattr(record, key), key, "metres") <= 0:
            raise _FieldError(key, f"{getattr(record, key)!r} must be a positive length")
    if record.mass_kg is not None and _finite(record.mass_kg, "mass_kg", "kg") <= 0:
        raise _FieldError("mass_kg", f"{record.mass_kg!r} must be a positive mass")
    if _finite(record.height_in, "height_in", "inches") <= 0:
        raise _FieldError("height_in", f"{record.height_in!r} must be a positive height")
    if not record.angles:
        raise _FieldError("angles", "no motor angle given")
    angles = {}
    for motor, deg in record.angles.items():
        if not isinstance(motor, str) or not motor or " " in motor:
            raise _FieldError("angles", f"motor name {motor!r} must be a word")
        angles[motor] = _finite(deg, f"angle {motor}", "degrees")
    active = tuple(record.active)
    for motor in active:
        if motor not in angles:
            raise _FieldError(
                "active", f"motor {motor!r} has no angle (motors: {', '.join(angles)})"
            )
    if len(set(active)) != len(active):
        raise _FieldError("active", f"names a motor twice: {' '.join(active)}")
    torques: dict[str, float | None] = {}
    for motor, nm in record.torques_nm.items():
        if motor not in angles:
            raise _FieldError(
                "torques_nm", f"motor {motor!r} has no angle (motors: {', '.join(angles)})"
            )
        torques[motor] = None if nm is None else _finite(nm, f"torque {motor}", "N*m")
    if record.taught_by not in TAUGHT_BY:
        raise _FieldError("taught_by", f"{record.taught_by!r} is not one of {', '.join(TAUGHT_BY)}")
    if record.role not in ROLES:
        raise _FieldError("role", f"{record.role!r} is not one of {', '.join(ROLES)}")
    if not isinstance(record.note, str):
        raise _FieldError("note", "must be text")
    backend = _backend_name(record.backend)
    created = record.created_at or _now()
    try:
        datetime.fromisoformat(created)
    except (TypeError, ValueError):
        raise _FieldError(
            "created_at", f"{created!r} is not an ISO 8601 time (e.g. 2026-12-14T10:00:00+00:00)"
        ) from None
    return replace(
        record,
        length_m=_round_length(record.length_m),
        diameter_m=_round_length(record.diameter_m),
        height_in=float(record.height_in),
        angles=angles,
        active=active,
        torques_nm={m: torques.get(m) for m in angles},
        backend=backend,
        created_at=created,
        id=None,
    )


def _backend_name(value: Any) -> str:
    """A record's ``backend`` in stored form (stripped, lower case; '' unknown)."""
    if not isinstance(value, str):
        raise _FieldError("backend", f"{value!r} is not a backend name")
    name = value.strip().lower()
    if name and not _BACKEND_RE.match(name):
        raise _FieldError(
            "backend",
            f"{value!r} is not a backend name (a registered name such as sim or serial: "
            "letters, digits, '.', '_', '+', '-', at most 64; or empty when unknown)",
        )
    return name


def _object_row(record: GraspRecord) -> _ObjectRow:
    return _ObjectRow(
        record.object_id,
        record.shape,
        record.length_m,
        record.diameter_m,
        record.mass_kg,
        record.role,
    )


# -- the store -----------------------------------------------------------------------------------
class GraspStore:
    """Taught grasps in one SQLite file. Use as a context manager, or call :meth:`close`.

    ``path`` defaults to :func:`default_db_path` (its directory is created). With
    ``create=False`` a missing file is an error instead of a new, empty store. Every problem
    with the file (missing, not SQLite, corrupt, foreign, newer schema, locked) raises
    :class:`~handctl.errors.HandctlError` with one line naming the file.
    """

    def __init__(
        self,
        path: str | Path | None = None,
        *,
        create: bool = True,
        busy_wait_s: float | None = None,
    ) -> None:
        from handctl.locks import busy_wait_s as env_busy_wait_s

        # busy_wait_s: how long a write waits for another process's lock (s); None:
        # $HANDCTL_BUSY_WAIT_S, else BUSY_WAIT_S.
        busy_wait_s = env_busy_wait_s(BUSY_WAIT_S) if busy_wait_s is None else busy_wait_s
        if isinstance(path, str) and not path.strip():
            # Path("") is ".": --db '' said "grasp store . is a directory, not a file"
            raise HandctlError(f"grasp store {path!r} is empty; give a .sqlite file (--db)")
        if path is None:
            path = default_db_path()
            if create:
                with contextlib.suppress(OSError):  # an unwritable dir is reported by connect
                    path.parent.mkdir(parents=True, exist_ok=True)
        self.path = Path(path)
        self._conn: sqlite3.Connection | None = None
        self._busy_wait_s = busy_wait_s
        self._version = SCHEMA_VERSION
        """The schema version of the open file (1 until a read-only open's store is migrated)."""
        if self.path.is_dir():
            raise HandctlError(f"grasp store {self.path} is a directory, not a file")
        if not self.path.exists():
            if not create:
                raise HandctlError(
                    f"no grasp store at {self.path}; `handctl dataset generate` or "
                    "`handctl dataset import` creates one"
                )
            from handctl.outfiles import check_parent_dir

            check_parent_dir(self.path, what="cannot create grasp store")
        self._read_only = False
        """Opened read-only, where SQLite cannot write (read-only media, another user's
        folder): the read commands work, a write is one line."""
        try:
            # isolation_level=None: transactions are explicit (BEGIN IMMEDIATE ... COMMIT), so
            # each grasp is exactly one transaction and nothing commits behind our back.
            self._conn = sqlite3.connect(self.path, timeout=busy_wait_s, isolation_level=None)
            self._open(writing=create)
        except sqlite3.DatabaseError as exc:
            self.close()
            if exc.sqlite_errorname != "SQLITE_CANTOPEN":
                raise HandctlError(self._failure(exc)) from None
            # SQLite opens a store for writing with its -wal and -shm files beside it; where
            # they cannot be made it says only 'unable to open database file'.
            if create or not self.path.is_file():
                raise HandctlError(self._unwritable()) from None
            self._open_read_only(busy_wait_s)
        except HandctlError:
            self.close()
            raise

    def _unwritable(self) -> str:
        return (
            f"grasp store {self.path} cannot be written: SQLite writes it with its -wal and "
            f"-shm journal files beside it, and directory {self.path.parent} is read-only "
            "here; give a --db in a directory you can write"
        )

    def _open_read_only(self, busy_wait_s: float) -> None:
        """Open the store for reading only (see ``_read_only``)."""
        uri = self.path.resolve().as_uri()
        try:
            self._conn = sqlite3.connect(
                f"{uri}?mode=ro", uri=True, timeout=busy_wait_s, isolation_level=None
            )
            try:
                self._open(writing=False, read_only=True)
            except sqlite3.OperationalError:
                # A WAL store whose -shm index cannot be made here: nobody can be writing it,
                # so it can be read as immutable, unless grasps a killed process committed
                # are in a -wal journal beside it, which immutable reads would leave out.
                self.close()
                from handctl.outfiles import refuse_pending_wal

                refuse_pending_wal(
                    self.path, f"grasp store {self.path}", "grasps", "give that --db"
                )
                self._conn = sqlite3.connect(
                    f"{uri}?mode=ro&immutable=1", uri=True, isolation_level=None
                )
                self._open(writing=False, read_only=True)
        except sqlite3.DatabaseError as exc:
            self.close()
            raise HandctlError(self._failure(exc)) from None
        self._read_only = True

    # -- opening ---------------------------------------------------------------------------
    def _open(self, *, writing: bool, read_only: bool = False) -> None:
        conn = self._db
        # Look before writing anything: a foreign database must not be switched to WAL.
        app_id = conn.execute("PRAGMA application_id").fetchone()[0]
        tables = {r[0] for r in conn.execute("SELECT name FROM sqlite_master WHERE type='table'")}
        tables.discard("sqlite_sequence")
        if app_id not in (0, APPLICATION_ID) or (tables and "meta" not in tables):
            shown = ", ".join(sorted(tables)[:5]) or "none"
            raise HandctlError(
                f"{self.path} is an SQLite database but not a handctl grasp store "
                f"(application id {app_id:#x}, tables: {shown}); give another --db"
            )
        if tables:
            self._version = self._check_version()
        # WAL with synchronous=FULL: each COMMIT appends the transaction's frames to the WAL
        # and fsyncs it before returning. An application crash (SIGKILL) cannot lose a commit
        # even with NORMAL (the frames are already in the OS), but NORMAL may lose the last
        # commits on power loss; FULL costs one fsync per grasp (milliseconds against about a
        # second of simulation per grasp), so a committed grasp survives both.
        from handctl.outfiles import sqlite_wal

        mode = "wal" if read_only else sqlite_wal(conn, self._busy_wait_s)  # ro: no writes
        if mode != "wal":
            raise HandctlError(
                f"grasp store {self.path}: the file system does not support SQLite's WAL "
                f"journal (got {mode!r}); put the store on a local disk"
            )
        if not read_only:
            conn.execute("PRAGMA synchronous=FULL")
        conn.execute("PRAGMA foreign_keys=ON")
        if not tables:
            with self._write():
                for statement in _SCHEMA.split(";"):
                    if statement.strip():
                        conn.execute(statement)
                conn.execute(
                    "INSERT OR IGNORE INTO meta(key, value) VALUES ('schema_version', ?), "
                    "('application', 'handctl')",
                    (str(SCHEMA_VERSION),),
                )
                conn.execute(f"PRAGMA application_id={APPLICATION_ID}")
            self._version = self._check_version()
        if writing:
            self._migrate()

    def _migrate(self) -> None:
        """Bring an older store to :data:`SCHEMA_VERSION` in place, in one transaction (all or
        nothing). The version is read again under the write lock: another process may have
        migrated the file since it was opened here."""
        if self._version >= SCHEMA_VERSION:
            return
        with self._write() as conn:
            version = self._check_version()
            if version < 2:
                columns = {row[1] for row in conn.execute("PRAGMA table_info(grasps)")}
                if "backend" not in columns:
                    # Every grasp stored so far was taught on an unknown backend: ''.
                    conn.execute("ALTER TABLE grasps ADD COLUMN backend TEXT NOT NULL DEFAULT ''")
            conn.execute(
                "UPDATE meta SET value = ? WHERE key = 'schema_version'", (str(SCHEMA_VERSION),)
            )
        self._version = SCHEMA_VERSION

    def _check_version(self) -> int:
        """The file's schema version; HandctlError unless this handctl reads it."""
        try:
            meta = dict(self._db.execute("SELECT key, value FROM meta").fetchall())
        except sqlite3.OperationalError:
            meta = {}
        if meta.get("application") != "handctl" or "schema_version" not in meta:
            raise HandctlError(
                f"{self.path} is not a handctl grasp store (its meta table does not "
                "say handctl and a schema version); give another --db"
            )
        try:
            version = int(meta["schema_version"])
        except (TypeError, ValueError):
            version = -1
        if version > SCHEMA_VERSION:
            raise HandctlError(
                f"grasp store {self.path} has schema version {version}, newer than this "
                f"handctl reads ({SCHEMA_VERSION}); upgrade handctl"
            )
        if version < 1:
            raise HandctlError(
                f"grasp store {self.path} has an unknown schema version "
                f"{meta['schema_version']!r}; "
                "give another --db"
            )
        return version

    @property
    def _db(self) -> sqlite3.Connection:
        if self._conn is None:
            raise HandctlError(f"grasp store {self.path} is closed")
        return self._conn

    @contextlib.contextmanager
    def _write(self) -> Iterator[sqlite3.Connection]:
        """One write transaction; IMMEDIATE takes the write lock first, so the checks made
        inside it still hold when it commits. Rolled back on any error."""
        conn = self._db
        if self._read_only:
            raise HandctlError(self._unwritable())
        try:
            conn.execute("BEGIN IMMEDIATE")
        except sqlite3.OperationalError as exc:
            raise HandctlError(self._failure(exc)) from None
        try:
            yield conn
        except BaseException:
            conn.execute("ROLLBACK")
            raise
        try:
            conn.execute("COMMIT")
        except sqlite3.DatabaseError as exc:
            with contextlib.suppress(sqlite3.Error):
                conn.execute("ROLLBACK")
            raise HandctlError(self._failure(exc)) from None

    def _failure(self, exc: sqlite3.Error) -> str:
        """The one line for an SQLite error on the store; a lock held past the wait names its
        holder in the results file's words (:func:`handctl.locks.busy_message`)."""
        if getattr(exc, "sqlite_errorname", "") == "SQLITE_BUSY":
            from handctl.locks import busy_message

            return busy_message(f"grasp store {self.path}", self.path, self._busy_wait_s)
        return f"grasp store {self.path}: {_reason(exc)}"

    def close(self) -> None:
        """Close the file (idempotent)."""
        if self._conn is not None:
            self._conn.close()
            self._conn = None

    def __enter__(self) -> GraspStore:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"GraspStore({str(self.path)!r})"

    # -- objects ---------------------------------------------------------------------------
    def _stored_object(self, object_id: str) -> _ObjectRow | None:
        row = self._db.execute(
            "SELECT id, shape, length_m, diameter_m, mass_kg, role FROM objects "
            "WHERE id = ? COLLATE NOCASE",
            (object_id,),
        ).fetchone()
        return None if row is None else _ObjectRow(*row)

    def object_conflict(
        self,
        object_id: str,
        *,
        shape: str,
        length_m: float,
        diameter_m: float,
        mass_kg: float | None,
        role: str,
    ) -> str | None:
        """Why an object could not be stored under ``object_id`` (None if it can).

        An id keeps its shape, sizes (m), mass (kg) and role once a grasp of it is stored:
        a grasp refers to its object by id, so changing the object would change old grasps.
        """
        new = _ObjectRow(
            object_id, shape, _round_length(length_m), _round_length(diameter_m), mass_kg, role
        )
        stored = self._stored_object(object_id)
        if stored is None:
            return None
        differs = stored.differs_from(new)
        if differs is None:
            return None
        return (
            f"object {object_id} is already stored with other data: {differs}; give the object "
            "another id, or delete its grasps first"
        )

    def _put_object(self, conn: sqlite3.Connection, obj: _ObjectRow) -> None:
        stored = self._stored_object(obj.id)
        if stored is None:
            conn.execute(
                "INSERT INTO objects(id, shape, length_m, diameter_m, mass_kg, role) "
                "VALUES (?, ?, ?, ?, ?, ?)",
                (obj.id, obj.shape, obj.length_m, obj.diameter_m, obj.mass_kg, obj.role),
            )
            return
        differs = stored.differs_from(obj)
        if differs is not None:
            raise HandctlError(
                f"object {obj.id} is already stored in {self.path} with other data: {differs}; "
                "give the object another id, or delete its grasps first"
            )

    # -- writing ---------------------------------------------------------------------------
    def add(self, record: GraspRecord) -> int:
        """Store one grasp in its own transaction (durable when this returns); its row id.

        ``created_at`` defaults to now (UTC); ``id`` is ignored. A bad field, or an object id
        stored earlier with other sizes, raises HandctlError and stores nothing.
        """
        return self.add_many([record])[0]

    def add_many(self, records: Iterable[GraspRecord]) -> list[int]:
        """Store several grasps in one transaction: all of them, or (on any error) none."""
        checked = []
        for index, record in enumerate(records):
            try:
                checked.append(_normalised(record))
            except _FieldError as exc:
                where = f"grasp {index + 1} ({getattr(record, 'object_id', '?')})"
                raise HandctlError(f"{where}: {exc}") from None
        ids = []
        self._migrate()  # a store opened with create=False is written to as well
        with self._write() as conn:
            for record in checked:
                self._put_object(conn, _object_row(record))
                ids.append(self._insert(conn, record))
        return ids

    def same_grasp(self, record: GraspRecord) -> int | None:
        """The id of a stored grasp equal to ``record`` in every field but ``id``,
        ``created_at`` and ``backend`` (as :meth:`import_csv` compares), or None.

        A bad field raises HandctlError, as :meth:`add` would.
        """
        return self._stored_same(self._checked(record))

    def add_new(self, record: GraspRecord) -> tuple[int, bool]:
        """Store ``record`` unless a grasp equal to it (as :meth:`same_grasp` compares) is
        stored: ``(its new id, True)``, or ``(the stored grasp's id, False)``.

        The look and the write are one transaction, so two processes storing one grasp at
        once (two ``dataset generate`` runs on one store) store it once. A bad field raises
        HandctlError, as :meth:`add` would.
        """
        checked = self._checked(record)
        self._migrate()  # a store opened with create=False is written to as well
        with self._write() as conn:
            same = self._stored_same(checked)
            if same is not None:
                return same, False
            self._put_object(conn, _object_row(checked))
            return self._insert(conn, checked), True

    @staticmethod
    def _checked(record: GraspRecord) -> GraspRecord:
        try:
            return _normalised(record)
        except _FieldError as exc:
            raise HandctlError(f"grasp ({record.object_id}): {exc}") from None

    def _stored_same(self, checked: GraspRecord) -> int | None:
        """The id of a stored grasp equal to the normalised ``checked``, or None."""
        key = _grasp_key(checked)
        for stored in self.grasps(hand=checked.hand, object_id=checked.object_id):
            if _grasp_key(stored) == key:
                return stored.id
        return None

    @staticmethod
    def _insert(conn: sqlite3.Connection, r: GraspRecord) -> int:
        cur = conn.execute(
            "INSERT INTO grasps(hand, profile_digest, object_id, height_in, angles, active, "
            "taught_by, torques, created_at, note, backend) "
            "VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
            (
                r.hand,
                r.profile_digest,
                r.object_id,
                r.height_in,
                json.dumps(r.angles),
                json.dumps(list(r.active)),
                r.taught_by,
                json.dumps(r.torques_nm),
                r.created_at,
                r.note,
                r.backend,
            ),
        )
        assert cur.lastrowid is not None
        return int(cur.lastrowid)

    def delete(
        self,
        ids: Iterable[int] | None = None,
        *,
        hand: str | None = None,
        digest: str | None = None,
        object_id: str | None = None,
        role: str | None = None,
    ) -> int:
        """Delete grasps by id, or by filters (not both); the number deleted.

        Refuses (HandctlError) to delete with neither ids nor a filter, with an empty filter,
        and, given ids, to delete any of them unless all exist. Objects left without grasps
        are removed too.
        """
        id_list = None if ids is None else [int(i) for i in ids]
        if not id_list:
            id_list = None
        filters = {"hand": hand, "digest": digest, "object_id": object_id, "role": role}
        for name, value in filters.items():
            # An empty digest is a prefix of every digest: delete(digest='') deleted all.
            if value is not None and not value.strip():
                raise HandctlError(
                    f"delete filter {name} {value!r} is empty; give a value, or leave it out"
                )
        has_filter = any(v is not None for v in filters.values())
        if id_list is not None and has_filter:
            raise HandctlError("delete grasps by id or by filters (hand, object), not both")
        if id_list is None and not has_filter:
            raise HandctlError(
                "refusing to delete every grasp: give grasp ids, or a filter such as a hand "
                "or an object"
            )
        with self._write() as conn:
            if id_list is not None:
                # In chunks: SQLite takes a bounded number of parameters in one statement
                # (32766; 999 before 3.32), and dataset delete --hand passes every grasp
                # of a hand it asked about.
                unique = sorted(set(id_list))
                chunks = [unique[i : i + _ID_CHUNK] for i in range(0, len(unique), _ID_CHUNK)]
                found: set[int] = set()
                for chunk in chunks:
                    marks = ",".join("?" * len(chunk))
                    rows = conn.execute(f"SELECT id FROM grasps WHERE id IN ({marks})", chunk)
                    found.update(r[0] for r in rows)
                missing = list(dict.fromkeys(i for i in id_list if i not in found))
                if missing:
                    raise HandctlError(
                        f"no grasp {', '.join(map(str, missing))} in {self.path}; nothing deleted"
                    )
                deleted = 0
                for chunk in chunks:
                    marks = ",".join("?" * len(chunk))
                    sql = f"DELETE FROM grasps WHERE id IN ({marks})"
                    deleted += conn.execute(sql, chunk).rowcount
            else:
                where, params = _where(**filters)
                deleted = conn.execute(
                    f"DELETE FROM grasps WHERE id IN (SELECT g.id FROM grasps g "
                    f"JOIN objects o ON o.id = g.object_id {where})",
                    params,
                ).rowcount
            conn.execute("DELETE FROM objects WHERE id NOT IN (SELECT object_id FROM grasps)")
            return deleted

    # -- reading ---------------------------------------------------------------------------
    def grasps(
        self,
        *,
        hand: str | None = None,
        digest: str | None = None,
        object_id: str | None = None,
        role: str | None = None,
    ) -> list[GraspRecord]:
        """Stored grasps matching every filter given, by id. Hand and object match
        case-insensitively; ``digest`` is a profile digest (or a prefix of one)."""
        where, params = _where(hand=hand, digest=digest, object_id=object_id, role=role)
        return [_record(row) for row in self._select(where, params)]

    def grasps_of(self, profile: HandProfile) -> list[GraspRecord]:
        """The grasps taught with this version of ``profile``, by id: its full digest, or
        for a physical hand's grasp its hardware digest (:func:`records.of_this_profile`)."""
        from handctl.learn.records import of_this_profile

        return [r for r in self.grasps(hand=profile.name) if of_this_profile(profile, r)]

    def get(self, grasp_id: int) -> GraspRecord:
        """The grasp with row id ``grasp_id``; HandctlError if there is none."""
        if not -(2**63) <= int(grasp_id) < 2**63:
            # Past SQLite's 64-bit row ids: sqlite3's OverflowError was a traceback.
            raise HandctlError(f"no grasp {grasp_id} in {self.path}")
        rows = self._select("WHERE g.id = ?", [int(grasp_id)])
        if not rows:
            raise HandctlError(f"no grasp {grasp_id} in {self.path}")
        return _record(rows[0])

    def count(
        self,
        *,
        hand: str | None = None,
        digest: str | None = None,
        object_id: str | None = None,
        role: str | None = None,
    ) -> int:
        """How many stored grasps match every filter given."""
        where, params = _where(hand=hand, digest=digest, object_id=object_id, role=role)
        return int(
            self._query(
                f"SELECT COUNT(*) FROM grasps g JOIN objects o ON o.id = g.object_id {where}",
                params,
            )[0][0]
        )

    def _select(self, where: str, params: Sequence[Any]) -> list[tuple]:
        # A version 1 store opened read-only has no backend column: its grasps' is unknown.
        backend = "g.backend" if self._version >= 2 else "''"
        return self._query(
            "SELECT g.id, g.hand, g.profile_digest, g.object_id, o.shape, o.length_m, "
            "o.diameter_m, o.mass_kg, o.role, g.height_in, g.angles, g.active, g.taught_by, "
            f"g.torques, g.created_at, g.note, {backend} FROM grasps g "
            f"JOIN objects o ON o.id = g.object_id {where} ORDER BY g.id",
            params,
        )

    def _query(self, sql: str, params: Sequence[Any]) -> list[tuple]:
        try:
            return self._db.execute(sql, params).fetchall()
        except sqlite3.DatabaseError as exc:
            raise HandctlError(self._failure(exc)) from None

    # -- CSV -------------------------------------------------------------------------------
    def export_csv(
        self,
        path_or_file: str | Path | IO[str],
        *,
        hand: str | None = None,
        digest: str | None = None,
        object_id: str | None = None,
        role: str | None = None,
    ) -> int:
        """Write the matching grasps as CSV (columns: :data:`CSV_FIXED`, then
        ``angle_<M>_deg``, ``torque_<M>_nm`` per motor, then ``active``); the row count.

        A path is written atomically (a temporary file renamed into place), so a failed
        export leaves no half-written file; ``"-"`` writes to stdout.
        """
        records = self.grasps(hand=hand, digest=digest, object_id=object_id, role=role)
        if isinstance(path_or_file, str | Path) and str(path_or_file) == "-":
            _write_csv(sys.stdout, records)
            return len(records)
        if not isinstance(path_or_file, str | Path):
            _write_csv(path_or_file, records)
            return len(records)
        target = Path(path_or_file)
        if target.is_dir():
            raise HandctlError(f"CSV path {target} is a directory; give a file name")
        from handctl.outfiles import atomic_write, check_parent_dir

        check_parent_dir(target, what="cannot write")

        # atomic_write, not a bare mkstemp: that left the CSV 0600 (unreadable to anyone
        # else), and a full disk was a traceback instead of one line naming the file.
        with atomic_write(target) as tmp, tmp.open("w", newline="", encoding="utf-8") as fh:
            _write_csv(fh, records)
        return len(records)

    def import_csv(self, path: str | Path) -> int:
        """Add every row of a CSV written by :meth:`export_csv` (or by hand); the count.

        Every row is checked first, including its object against the store and the other
        rows; one bad row raises HandctlError naming the file, the row (the header is row 1)
        and the column, and nothing is written. Otherwise all rows go in one transaction.
        The ``id`` column is ignored (rows get new ids); blank ``taught_by`` is
        ``imported``, blank ``created_at`` is now, blank or missing ``backend`` is unknown
        (''). A row equal to a stored grasp or to an earlier row in every field but ``id``
        and ``created_at`` is skipped (not counted); a backend unknown on either side is
        taken as equal.
        """
        path = Path(path)
        records = read_csv(path)
        objects: dict[str, tuple[int, _ObjectRow]] = {}
        for row_no, record in records:
            obj = _object_row(record)
            seen = objects.get(obj.id.lower())
            if seen is not None:
                differs = seen[1].differs_from(obj)
                if differs is not None:
                    raise HandctlError(
                        f"{path} row {row_no}: object {obj.id} differs from row {seen[0]}: "
                        f"{differs.replace('stored', f'row {seen[0]}')}; nothing imported"
                    )
                continue
            objects[obj.id.lower()] = (row_no, obj)
        self._migrate()  # a store opened with create=False is written to as well
        with self._write() as conn:
            for row_no, obj in objects.values():
                stored = self._stored_object(obj.id)
                differs = None if stored is None else stored.differs_from(obj)
                if differs is not None:
                    raise HandctlError(
                        f"{path} row {row_no}: object {obj.id} is already stored with other "
                        f"data: {differs}; nothing imported"
                    )
            # A grasp already stored, or repeated in the file, is skipped: importing a file
            # twice (or a spreadsheet's copied row) would count that grasp twice in training.
            # An unknown backend ('') matches any: a file exported before backends were
            # recorded holds the same grasps as the store they came from.
            known: dict[str, set[str]] = {}
            for hand in sorted({r.hand for _, r in records}):
                for r in self.grasps(hand=hand):
                    known.setdefault(_grasp_key(r), set()).add(r.backend)
            added = 0
            for _, record in records:
                key = _grasp_key(record)
                backends = known.setdefault(key, set())
                if backends and ("" in backends or record.backend in ("", *backends)):
                    continue
                backends.add(record.backend)
                self._put_object(conn, _object_row(record))
                self._insert(conn, record)
                added += 1
        return added


KEY_DIGITS = 12
"""Significant digits to which :func:`_grasp_key` compares numbers (angles, torques, height,
mass, sizes). A spreadsheet keeps 15 (0.09863491690389115 N*m is saved as 0.0986349169038912),
so an export opened and saved in one is still the same grasps; 12 digits is a billionth of a
degree on any servo angle, far below anything taught."""


def _key_number(value: Any) -> Any:
    """A number as :func:`_grasp_key` compares it: to :data:`KEY_DIGITS` significant digits,
    -0.0 as 0.0 (a spreadsheet saves both as 0); None (an unsensed torque, no mass) as is."""
    if value is None:
        return None
    return float(f"{float(value):.{KEY_DIGITS}g}") + 0.0


def _grasp_key(record: GraspRecord) -> str:
    """What makes two grasps the same grasp: every field but the id, the time stored and the
    backend (compared by :meth:`GraspStore.import_csv`, where an unknown one matches any),
    the hand's name in any case, numbers to :data:`KEY_DIGITS` significant digits."""
    data = record.to_json()
    data.pop("id", None)
    data.pop("created_at", None)
    data.pop("backend", None)
    # The store selects a hand case-insensitively and a network learns from it so: the same
    # grasps imported again with hand 'h2' were stored a second time and trained on twice.
    data["hand"] = str(data["hand"]).lower()
    # An export saved by a spreadsheet (15 significant digits) and imported back over its
    # store was stored a second time: exact floats told its grasps apart from their own.
    for name in ("length_m", "diameter_m", "mass_kg", "height_in"):
        data[name] = _key_number(data[name])
    for name in ("angles", "torques_nm"):
        data[name] = {m: _key_number(v) for m, v in data[name].items()}
    return json.dumps(data, sort_keys=True)


def _reason(exc: sqlite3.Error) -> str:
    text = str(exc)
    if "not a database" in text or "malformed" in text:
        return f"not a readable SQLite database ({text})"
    return text


def _where(
    *,
    hand: str | None,
    digest: str | None,
    object_id: str | None,
    role: str | None,
) -> tuple[str, list[Any]]:
    clauses: list[str] = []
    params: list[Any] = []
    if hand is not None:
        clauses.append("g.hand = ? COLLATE NOCASE")
        params.append(hand)
    if digest is not None:
        clauses.append("substr(g.profile_digest, 1, ?) = ?")
        params.extend([len(digest), digest.lower()])
    if object_id is not None:
        clauses.append("g.object_id = ? COLLATE NOCASE")
        params.append(object_id)
    if role is not None:
        clauses.append("o.role = ?")
        params.append(role)
    return ("WHERE " + " AND ".join(clauses)) if clauses else "", params


def _record(row: tuple) -> GraspRecord:
    (
        gid,
        hand,
        digest,
        object_id,
        shape,
        length_m,
        diameter_m,
        mass_kg,
        role,
        height_in,
        angles,
        active,
        taught_by,
        torques,
        created_at,
        note,
        backend,
    ) = row
    return GraspRecord(
        hand=hand,
        profile_digest=digest,
        object_id=object_id,
        shape=shape,
        length_m=length_m,
        diameter_m=diameter_m,
        height_in=height_in,
        angles=json.loads(angles),
        active=tuple(json.loads(active)),
        taught_by=taught_by,
        role=role,
        mass_kg=mass_kg,
        torques_nm=json.loads(torques),
        note=note,
        backend=backend,
        created_at=created_at,
        id=gid,
    )


# -- CSV text ------------------------------------------------------------------------------------
def _num(value: float | None) -> str:
    return "" if value is None else repr(float(value))


def _write_csv(fh: IO[str], records: Sequence[GraspRecord]) -> None:
    motors: list[str] = []
    for r in records:
        motors.extend(m for m in r.angles if m not in motors)
    writer = csv.writer(fh, lineterminator="\n")
    # The csv module quotes a cell holding a character of the line terminator, so a note's
    # lone '\r' went out unquoted and was read back as a line end (the row cut in two); a
    # row with one is written with every cell quoted.
    quoted = csv.writer(fh, lineterminator="\n", quoting=csv.QUOTE_ALL)
    angle_cols = [f"angle_{m}_deg" for m in motors]
    torque_cols = [f"torque_{m}_nm" for m in motors]
    writer.writerow([*CSV_FIXED, *angle_cols, *torque_cols, "active"])
    for r in records:
        (quoted if "\r" in r.note else writer).writerow(
            [
                r.id,
                r.hand,
                r.profile_digest,
                r.object_id,
                r.shape,
                # inches to 1e-9 in: reads back as exactly the stored (rounded) metres
                repr(round(m_to_in(r.length_m), 9)),
                repr(round(m_to_in(r.diameter_m), 9)),
                _num(r.mass_kg),
                _num(r.height_in),
                r.role,
                r.taught_by,
                r.note,
                r.created_at,
                r.backend,
                *(_num(r.angles.get(m)) for m in motors),
                *(_num(r.torques_nm.get(m)) for m in motors),
                " ".join(r.active),
            ]
        )


def _cell_number(text: str, column: str, what: str, *, positive: bool = False) -> float:
    try:
        value = float(text)
    except ValueError:
        raise _FieldError(column, f"{text!r} is not a number of {what}") from None
    if not math.isfinite(value):
        raise _FieldError(column, f"{text!r} is not a finite number of {what}")
    if positive and value <= 0:
        raise _FieldError(column, f"{text!r} must be positive")
    return value


_NUMERIC = ("length_in", "diameter_in", "mass_kg", "height_in")
"""Columns (besides angles and torques) whose decimal comma is read with ';' or tabs."""


def _grasp_header(names: list[str]) -> bool:
    """A header split into more than one column of a grasp CSV (see :func:`read_csv`)."""
    known = [n for n in names if n in CSV_FIXED or n == "active" or _ANGLE_RE.match(n)]
    return len(known) > 1


def _column_name(raw: str) -> str:
    """A header cell as :func:`read_csv` matches it: spaces around it dropped, the fixed names
    and the ``angle_``/``_deg`` and ``torque_``/``_nm`` around a motor in any case (as
    spreadsheets capitalise them: ``Height_In``, `` Angle_I_Deg``); the motor name is kept as
    written, since profiles tell motors apart by case."""
    name = raw.strip()
    lower = name.lower()
    if lower in CSV_FIXED or lower == "active":
        return lower
    for pattern, template in ((_ANGLE_RE, "angle_{}_deg"), (_TORQUE_RE, "torque_{}_nm")):
        if (m := re.match(pattern.pattern, name, re.IGNORECASE)) is not None:
            # The motor as written: 'ANGLE_T1_DEG' is motor T1; only the affixes' case goes.
            return template.format(m.group(1))
    return name


def read_csv(path: str | Path) -> list[tuple[int, GraspRecord]]:
    """Parse and check a grasp CSV; ``(row number, record)`` per data row (header: row 1).

    Raises HandctlError naming the file, row and column of the first bad cell.
    """
    from handctl.outfiles import read_user_text

    path = Path(path)
    text = read_user_text(
        path,
        file_label=f"CSV file {path}",
        dir_label=f"CSV path {path}",
        expected="a file",
        newline="",  # a note's '\r\n' or '\r' inside quotes is the note's, not a line end
    )
    from handctl.learn import csvtext

    # A spreadsheet saves ';' or tabs between columns where the decimal mark is a comma: the
    # delimiter is the one that splits the header into more than one column this file takes.
    delimiter = csvtext.header_delimiter(text, _grasp_header)
    reader = iter(csvtext.reader(text, delimiter))
    try:
        header = next(reader)
    except StopIteration:
        raise HandctlError(f"CSV file {path} is empty; it needs a header row") from None
    except csv.Error as exc:
        raise HandctlError(f"{path} row 1: not CSV: {exc}") from None
    header = [_column_name(h) for h in header]
    angle_cols: dict[int, str] = {}
    torque_cols: dict[int, str] = {}
    for i, name in enumerate(header):
        if (m := _ANGLE_RE.match(name)) is not None:
            angle_cols[i] = m.group(1)
        elif (m := _TORQUE_RE.match(name)) is not None:
            torque_cols[i] = m.group(1)
        elif name not in CSV_FIXED and name != "active":
            raise HandctlError(
                f"{path} row 1: unknown column {name!r}; columns: {', '.join(CSV_FIXED)}, "
                "angle_<MOTOR>_deg, torque_<MOTOR>_nm, active"
            )
    repeated = sorted({h for h in header if header.count(h) > 1})
    if repeated:
        raise HandctlError(f"{path} row 1: column {repeated[0]!r} appears twice")
    missing = [c for c in CSV_REQUIRED if c not in header]
    if missing:
        raise HandctlError(f"{path} row 1: missing column {missing[0]!r}")
    if not angle_cols:
        raise HandctlError(f"{path} row 1: no angle_<MOTOR>_deg column")
    orphan = sorted(set(torque_cols.values()) - set(angle_cols.values()))
    if orphan:
        raise HandctlError(f"{path} row 1: column torque_{orphan[0]}_nm has no angle column")
    col = {name: i for i, name in enumerate(header)}
    out: list[tuple[int, GraspRecord]] = []
    row_no = 1
    try:
        for cells in reader:
            row_no += 1
            if not any(c.strip() for c in cells):
                continue  # a blank line, as editors leave at the end
            if len(cells) != len(header):
                hint = csvtext.extra_cells_hint(delimiter) if len(cells) > len(header) else ""
                raise HandctlError(
                    f"{path} row {row_no}: {len(cells)} cells, the header has {len(header)}" + hint
                )
            numbers = [
                csvtext.number_text(c, delimiter) if name in _NUMERIC or i in angle_cols
                or i in torque_cols else c
                for i, (name, c) in enumerate(zip(header, cells, strict=True))
            ]  # fmt: skip
            try:
                out.append((row_no, _row_record(numbers, col, angle_cols, torque_cols)))
            except _FieldError as exc:
                raise HandctlError(
                    f"{path} row {row_no}, column {exc.field}: {exc.message}; nothing imported"
                ) from None
    except csv.Error as exc:
        raise HandctlError(f"{path} row {row_no}: not CSV: {exc}") from None
    if not out:
        raise HandctlError(f"CSV file {path} has a header but no grasp rows")
    return out


def _row_record(
    cells: list[str],
    col: dict[str, int],
    angle_cols: dict[int, str],
    torque_cols: dict[int, str],
) -> GraspRecord:
    def cell(name: str) -> str:
        i = col.get(name)
        return "" if i is None else cells[i].strip()

    for name in ("hand", "profile_digest", "object", "shape"):
        if not cell(name):
            raise _FieldError(name, "is empty")
    angles: dict[str, float] = {}
    for i, motor in angle_cols.items():
        if cells[i].strip():
            angles[motor] = _cell_number(cells[i].strip(), f"angle_{motor}_deg", "degrees")
    if not angles:
        raise _FieldError("angle_<MOTOR>_deg", "no motor angle in this row")
    torques: dict[str, float | None] = dict.fromkeys(angles)
    for i, motor in torque_cols.items():
        text = cells[i].strip()
        if not text:
            continue
        if motor not in angles:
            raise _FieldError(f"torque_{motor}_nm", f"motor {motor} has a torque but no angle")
        torques[motor] = _cell_number(text, f"torque_{motor}_nm", "N*m")
    active = tuple(cell("active").split())
    for motor in active:
        if motor not in angles:
            raise _FieldError(
                "active", f"motor {motor!r} has no angle in this row (motors: {', '.join(angles)})"
            )
    mass = cell("mass_kg")
    record = GraspRecord(
        hand=cell("hand"),
        profile_digest=cell("profile_digest").lower(),
        object_id=cell("object"),
        shape=cell("shape").lower(),
        length_m=in_to_m(_cell_number(cell("length_in"), "length_in", "inches", positive=True)),
        diameter_m=in_to_m(
            _cell_number(cell("diameter_in"), "diameter_in", "inches", positive=True)
        ),
        height_in=_cell_number(cell("height_in"), "height_in", "inches", positive=True),
        angles=angles,
        active=active,
        taught_by=cell("taught_by") or "imported",  # type: ignore[arg-type]
        role=cell("role") or "custom",  # type: ignore[arg-type]
        mass_kg=None if not mass else _cell_number(mass, "mass_kg", "kg", positive=True),
        torques_nm=torques,
        note=cells[col["note"]] if "note" in col else "",
        backend=cell("backend"),  # optional: files written before it was recorded lack it
        created_at=cell("created_at"),
    )
    try:
        return _normalised(record)
    except _FieldError as exc:
        column = {
            "object_id": "object",
            "length_m": "length_in",
            "diameter_m": "diameter_in",
            "torques_nm": "torque",
        }.get(exc.field, exc.field)
        raise _FieldError(column, exc.message) from None
