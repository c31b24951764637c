"""The grasp store: durability under SIGKILL, CSV round trip, refusal of bad files and rows."""

from __future__ import annotations

import csv
import io
import os
import signal
import sqlite3
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import pytest

from handctl.errors import HandctlError
from handctl.learn.records import GraspRecord
from handctl.learn.store import (
    APPLICATION_ID,
    SCHEMA_VERSION,
    GraspStore,
    default_db_path,
    read_csv,
)
from tests.cli import python_at_once, sqlite_write_lock_held
from tests.media import make_read_only

ROOT = Path(__file__).resolve().parents[1]
DIGEST_H2 = "ab" * 32
DIGEST_H1 = "cd" * 32
H2_MOTORS = ("I", "M", "R", "P", "T1", "T2", "T3", "T4")
H1_MOTORS = ("T", "I", "M", "R", "P")


def record(i: int, *, note_kb: int = 0) -> GraspRecord:
    """A made-up grasp that is a function of ``i`` only (the child and the test agree)."""
    h1 = i % 5 == 4
    motors = H1_MOTORS if h1 else H2_MOTORS
    obj = i % 7
    return GraspRecord(
        hand="H1" if h1 else "H2",
        profile_digest=DIGEST_H1 if h1 else DIGEST_H2,
        object_id=f"X{obj}",
        shape="sphere" if obj == 3 else "cylinder",
        length_m=0.0508 if obj == 3 else round(0.05 + 0.011 * obj, 9),
        diameter_m=0.0508 if obj == 3 else round(0.03 + 0.0037 * obj, 9),
        height_in=(1.0, 1.5, 2.5, 3.5)[i % 4],
        angles={m: round(10.0 + 3.7 * k + 0.013 * i, 6) for k, m in enumerate(motors)},
        active=motors[: 2 + i % 3],
        taught_by=("auto", "keyboard", "imported")[i % 3],
        role=("train", "test", "custom")[obj % 3],
        mass_kg=None if obj % 2 else 0.05 + 0.01 * obj,
        torques_nm={
            m: (None if k % 3 == 2 else 0.01 * (k + 1) + 1e-4 * i) for k, m in enumerate(motors)
        },
        note=(f'grasp {i}, "quoted"\nsecond line é' if i % 2 else "") + "x" * (1024 * note_kb),
        backend=("sim", "serial", "")[i // 2 % 3],
        created_at=f"2026-12-14T10:{i // 60 % 60:02d}:{i % 60:02d}+00:00",
    )


# -- durability --------------------------------------------------------------------------------
CHILD = """
import sys
from handctl.learn.store import GraspStore
from tests.test_store import record
with GraspStore(sys.argv[1]) as store:
    i = 0
    while True:
        gid = store.add(record(i, note_kb=16))
        print(gid, i, flush=True)
        i += 1
"""


@pytest.mark.parametrize("kill_after", [3, 250])
def test_sigkill_mid_stream_loses_no_committed_grasp(tmp_path: Path, kill_after: int) -> None:
    db = tmp_path / "grasps.sqlite"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    child = subprocess.Popen(
        [sys.executable, "-c", CHILD, str(db)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
        cwd=ROOT,
    )
    committed: list[tuple[int, int]] = []
    try:
        assert child.stdout is not None
        deadline = time.monotonic() + 120
        while len(committed) < kill_after and time.monotonic() < deadline:
            line = child.stdout.readline()
            if not line:
                break
            gid, i = map(int, line.split())
            committed.append((gid, i))
        # Killed while the child keeps writing: most likely in the middle of a transaction
        # (16 KB notes make each grasp several pages; 250 grasps cross a WAL checkpoint).
        child.send_signal(signal.SIGKILL)
    finally:
        child.wait(timeout=30)
    assert child.returncode == -signal.SIGKILL, child.stderr.read() if child.stderr else ""
    assert len(committed) == kill_after

    conn = sqlite3.connect(db)
    try:
        assert conn.execute("PRAGMA integrity_check").fetchall() == [("ok",)]
    finally:
        conn.close()
    with GraspStore(db) as store:
        assert store.count() >= len(committed)  # the last one may have committed unreported
        for gid, i in committed:
            got = store.get(gid)
            assert replace(got, id=None) == _stored_form(record(i, note_kb=16))


CREATOR = """
import sys, time
from pathlib import Path
from handctl.errors import HandctlError
from handctl.learn.store import GraspStore
from tests.test_store import record
start, folder, me = float(sys.argv[1]), Path(sys.argv[2]), int(sys.argv[3])
for n in range(40):
    at = start + 0.1 * n  # every process opens store n at this moment (time.time(), s)
    time.sleep(max(0.0, at - 0.005 - time.time()))
    while time.time() < at:
        pass
    try:
        with GraspStore(folder / f"{n}.sqlite") as store:
            store.add(record(me))
    except HandctlError as exc:
        print(exc, flush=True)
"""


def test_processes_creating_one_new_store_at_once_all_store_their_grasps(tmp_path: Path) -> None:
    # Three processes open each of 40 new stores at the same moment. Switching a new
    # file to WAL while another process does was "database is locked" at once, not a wait.
    python_at_once(CREATOR, [[str(tmp_path), str(me)] for me in range(3)])
    for n in range(40):
        with GraspStore(tmp_path / f"{n}.sqlite", create=False) as store:
            assert sorted(r.note for r in store.grasps()) == sorted(
                record(me).note for me in range(3)
            )


def test_a_store_on_read_only_media_is_read_and_a_write_is_one_line(
    tmp_path: Path,
    read_only_dir: Path,
) -> None:
    """SQLite opens a store with its -wal and -shm files beside it: on read-only media (or in
    another user's folder) even `dataset list` and `train` failed with 'unable to open
    database file', and a write said the same, naming nothing to do."""
    from tests.cli import run

    with GraspStore(read_only_dir / "grasps.sqlite") as store:
        store.add_many([record(i) for i in range(6)])
    make_read_only(read_only_dir)
    db = str(read_only_dir / "grasps.sqlite")
    export = run("dataset", "export", "--db", db, "--csv", "-", cwd=tmp_path)
    assert export.returncode == 0, export.stderr
    assert len(list(csv.reader(io.StringIO(export.stdout)))) == 1 + 6  # notes hold newlines
    for args in (
        ["dataset", "delete", "--db", db, "--hand", "H2", "--yes"],
        ["dataset", "generate", "--hand", "H2", "--db", str(read_only_dir / "new.sqlite")],
    ):
        r = run(*args, cwd=tmp_path)
        assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr
        assert "cannot be written" in r.stderr and "give a --db" in r.stderr
    assert not (read_only_dir / "new.sqlite").exists()


def test_a_killed_writers_wal_on_read_only_media_is_refused_not_read_short(
    tmp_path: Path,
    read_only_dir: Path,
) -> None:
    """Grasps a process killed outright committed stay in the -wal journal; with no -shm
    index beside it on read-only media they cannot be read there, and reading the file
    alone (immutable) would leave them out without a word."""
    import shutil

    from tests.cli import run

    db = tmp_path / "grasps.sqlite"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    child = subprocess.Popen(
        [sys.executable, "-c", CHILD, str(db)], stdout=subprocess.PIPE, text=True, env=env, cwd=ROOT
    )
    try:
        assert child.stdout is not None
        committed = [child.stdout.readline() for _ in range(3)]
    finally:
        child.send_signal(signal.SIGKILL)
        child.wait(timeout=30)
    assert all(committed) and Path(f"{db}-wal").stat().st_size > 0
    for name in ("grasps.sqlite", "grasps.sqlite-wal"):  # no -shm: as copied, or cleaned up
        shutil.copy(tmp_path / name, read_only_dir / name)
    make_read_only(read_only_dir)
    r = run("dataset", "export", "--db", str(read_only_dir / "grasps.sqlite"), "--csv", "-",
            cwd=tmp_path)  # fmt: skip
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert "has grasps in its WAL journal 'grasps.sqlite-wal'" in r.stderr and "copy" in r.stderr


def test_a_write_lock_held_past_the_wait_is_one_line_saying_what_to_do(tmp_path: Path) -> None:
    db = tmp_path / "grasps.sqlite"
    with GraspStore(db) as store:
        store.add(record(0))
    with sqlite_write_lock_held(db) as holder, GraspStore(db, busy_wait_s=0.5) as store:
        assert store.count() == 1  # reading does not wait for a writer
        with pytest.raises(HandctlError) as err:
            store.add(record(1))
    message = str(err.value)
    # The holder named, in the results file's words (it said only "another process").
    assert "\n" not in message and message.startswith(f"grasp store {db} is busy: ")
    assert f"process {holder.pid} (" in message
    assert "has held its write lock for over 0.5 s" in message
    assert "then run this command again" in message and "database is locked" not in message
    with GraspStore(db) as store:
        assert store.count() == 1  # nothing half-written; the lock is gone with its holder
        store.add(record(1))


def _stored_form(r: GraspRecord) -> GraspRecord:
    """What the store gives back for ``r`` (one torque entry per motor, no id)."""
    return replace(r, torques_nm={m: r.torques_nm.get(m) for m in r.angles}, id=None)


def test_each_add_is_one_committed_transaction(tmp_path: Path) -> None:
    db = tmp_path / "g.sqlite"
    with GraspStore(db) as store:
        gid = store.add(record(0))
        # A second connection sees it at once: nothing is left in an open transaction.
        other = sqlite3.connect(db)
        assert other.execute("SELECT COUNT(*) FROM grasps").fetchone() == (1,)
        assert other.execute("PRAGMA journal_mode").fetchone() == ("wal",)
        other.close()
        assert store.get(gid).object_id == "X0"


def test_add_many_is_all_or_nothing(tmp_path: Path) -> None:
    with GraspStore(tmp_path / "g.sqlite") as store:
        good = [record(i) for i in range(4)]
        bad = replace(record(5), angles={"I": float("nan")})
        with pytest.raises(HandctlError, match=r"grasp 5 .*angle I"):
            store.add_many([*good, bad])
        assert store.count() == 0
        assert store.add_many(good) == [1, 2, 3, 4]


# -- reading, filters, deleting ----------------------------------------------------------------
def test_filters_get_count_and_delete(tmp_path: Path) -> None:
    with GraspStore(tmp_path / "g.sqlite") as store:
        ids = store.add_many([record(i) for i in range(20)])
        assert ids == list(range(1, 21))
        h1 = store.grasps(hand="h1")
        assert {r.hand for r in h1} == {"H1"} and len(h1) == 4
        assert store.count(hand="H2") == 16
        assert store.count(object_id="x3") == len(store.grasps(object_id="X3")) == 3
        assert store.count(role="test") == sum(1 for i in range(20) if i % 7 % 3 == 1)
        assert store.count(digest=DIGEST_H1[:12]) == 4
        with pytest.raises(HandctlError, match="no grasp 99"):
            store.get(99)
        with pytest.raises(HandctlError, match="refusing to delete every grasp"):
            store.delete()
        with pytest.raises(HandctlError, match="refusing to delete every grasp"):
            store.delete([])
        with pytest.raises(HandctlError, match=r"no grasp 98, 99 .* nothing deleted"):
            store.delete([1, 98, 99])
        assert store.count() == 20
        assert store.delete([1, 2]) == 2
        assert store.delete(hand="H1") == 4
        assert store.count() == 14 and store.count(hand="H1") == 0
        # Ids are never reused, so an id printed once always means the same grasp.
        assert store.add(record(0)) == 21


def test_an_object_id_keeps_its_sizes(tmp_path: Path) -> None:
    with GraspStore(tmp_path / "g.sqlite") as store:
        store.add(record(0))
        wider = replace(record(0), diameter_m=0.04)
        assert "already stored" in (
            store.object_conflict(
                "X0", shape="cylinder", length_m=0.05, diameter_m=0.04, mass_kg=0.05, role="train"
            )
            or ""
        )
        with pytest.raises(HandctlError, match=r"object X0 is already stored .*diameter"):
            store.add(wider)
        # Once its grasps are gone, the id is free again.
        assert store.delete(object_id="X0") == 1
        store.add(wider)


def test_default_path_follows_the_data_dir_variables(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    monkeypatch.setenv("HANDCTL_DATA_DIR", str(tmp_path / "a"))
    monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path / "b"))
    assert default_db_path() == tmp_path / "a" / "grasps.sqlite"
    monkeypatch.delenv("HANDCTL_DATA_DIR")
    assert default_db_path() == tmp_path / "b" / "handctl" / "grasps.sqlite"
    monkeypatch.delenv("XDG_DATA_HOME")
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert default_db_path() == tmp_path / "home" / ".local/share/handctl/grasps.sqlite"
    with GraspStore() as store:  # creates the directory
        assert store.path == default_db_path() and store.path.is_file()


# -- CSV ---------------------------------------------------------------------------------------
def test_csv_round_trip_gives_identical_records(tmp_path: Path) -> None:
    src, dst = tmp_path / "a.sqlite", tmp_path / "b.sqlite"
    csv_path = tmp_path / "grasps.csv"
    with GraspStore(src) as store:
        store.add_many([record(i) for i in range(30)])
        store.delete([3, 4])  # ids with gaps: the import numbers afresh
        assert store.export_csv(csv_path) == 28
        original = store.grasps()
    header = csv_path.read_text().splitlines()[0].split(",")
    assert header[:14] == [
        "id", "hand", "profile_digest", "object", "shape", "length_in", "diameter_in",
        "mass_kg", "height_in", "role", "taught_by", "note", "created_at", "backend",
    ]  # fmt: skip
    assert "angle_T1_deg" in header and "torque_T_nm" in header and header[-1] == "active"
    with GraspStore(dst) as store:
        assert store.import_csv(csv_path) == 28
        imported = store.grasps()
    assert [r.id for r in imported] == list(range(1, 29))
    assert [replace(r, id=None) for r in imported] == [replace(r, id=None) for r in original]
    assert {r.backend for r in imported} == {"sim", "serial", ""}


def test_import_reads_a_spreadsheets_semicolons_and_decimal_commas(tmp_path: Path) -> None:
    """A spreadsheet where the decimal mark is a comma saves ';' between columns and '2,5';
    the import refused it as one 'unknown column' holding the whole header."""
    import csv

    from tests.cli import run

    good = _good_csv(tmp_path)
    rows = list(csv.reader(good.open(newline="", encoding="utf-8")))
    numeric = {"length_in", "diameter_in", "mass_kg", "height_in"}
    cols = [i for i, h in enumerate(rows[0]) if h in numeric or h.startswith(("angle_", "torque_"))]
    for sep, name in ((";", "semi.csv"), ("\t", "tab.csv")):
        local = [rows[0]] + [
            [c.replace(".", ",") if i in cols else c for i, c in enumerate(r)] for r in rows[1:]
        ]
        assert any("," in local[2][i] for i in cols)
        with (tmp_path / name).open("w", newline="", encoding="utf-8-sig") as fh:
            csv.writer(fh, delimiter=sep, lineterminator="\r\n").writerows(local)
        proc = run("dataset", "import", "--csv", name, "--db", f"{name}.sqlite", cwd=tmp_path)
        assert proc.returncode == 0, proc.stderr
    with GraspStore(tmp_path / "want.sqlite") as store:
        store.import_csv(good)
        want = store.grasps()
    for name in ("semi.csv", "tab.csv"):
        with GraspStore(tmp_path / f"{name}.sqlite") as store:
            assert store.grasps() == want, name


def test_import_skips_grasps_already_stored_or_repeated(tmp_path: Path) -> None:
    """Importing a file twice, or a file with a row copied, stored those grasps twice, and
    a network then trained on them twice over."""
    import json

    from tests.cli import run

    good = _good_csv(tmp_path)
    lines = good.read_text(encoding="utf-8").splitlines(keepends=True)
    copied = tmp_path / "copied.csv"
    copied.write_text("".join([*lines, lines[1]]), encoding="utf-8")
    db = str(tmp_path / "g.sqlite")
    first = run("dataset", "import", "--csv", str(copied), "--db", db, "--json", cwd=tmp_path)
    assert first.returncode == 0, first.stderr
    assert json.loads(first.stdout)["imported"] == 6
    assert json.loads(first.stdout)["skipped"] == 1 and "skipped 1 row(s)" in first.stderr
    again = run("dataset", "import", "--csv", str(good), "--db", db, "--json", cwd=tmp_path)
    assert again.returncode == 0, again.stderr
    got = json.loads(again.stdout)
    assert (got["imported"], got["skipped"], got["count"]) == (0, 6, 6)
    with GraspStore(Path(db)) as store:
        assert store.count() == 6
        # a grasp that differs in one angle is a grasp of its own
        other = replace(store.get(1), id=None, angles={**store.get(1).angles, "I": 1.5})
        store.add(other)
        assert store.count() == 7


def test_export_filters_and_file_objects(tmp_path: Path) -> None:
    with GraspStore(tmp_path / "g.sqlite") as store:
        store.add_many([record(i) for i in range(10)])
        buf = io.StringIO()
        assert store.export_csv(buf, hand="H1") == 2
        lines = buf.getvalue().splitlines()
        assert "angle_T1_deg" not in lines[0] and "angle_T_deg" in lines[0]
        assert store.export_csv(tmp_path / "none.csv", hand="H9") == 0
        assert (tmp_path / "none.csv").read_text().startswith("id,hand,")
        with pytest.raises(HandctlError, match="does not exist"):
            store.export_csv(tmp_path / "no" / "dir.csv")
    assert sorted(p.name for p in tmp_path.iterdir() if p.suffix == ".csv") == ["none.csv"]


def _good_csv(tmp_path: Path) -> Path:
    path = tmp_path / "good.csv"
    with GraspStore(tmp_path / "src.sqlite") as store:
        store.add_many([record(i) for i in range(6)])
        store.export_csv(path)
    return path


def _edit(path: Path, row: int, column: str, value: str) -> Path:
    import csv

    rows = list(csv.reader(path.open(newline="")))
    rows[row - 1][rows[0].index(column)] = value
    out = path.with_name(f"bad-{column}.csv")
    with out.open("w", newline="") as fh:
        csv.writer(fh, lineterminator="\n").writerows(rows)
    return out


@pytest.mark.parametrize(
    ("row", "column", "value", "message"),
    [
        (3, "angle_I_deg", "abc", r"row 3, column angle_I_deg: 'abc' is not a number"),
        (4, "height_in", "-1", r"row 4, column height_in: '-1' must be positive"),
        (2, "active", "I Q", r"row 2, column active: motor 'Q' has no angle"),
        (5, "profile_digest", "beef", r"row 5, column profile_digest: 'beef' is not a profile"),
        (6, "shape", "cube", r"row 6, column shape: 'cube' is not a shape"),
        (7, "created_at", "yesterday", r"row 7, column created_at: 'yesterday' is not an ISO"),
        (3, "torque_M_nm", "inf", r"row 3, column torque_M_nm: 'inf' is not a finite"),
        (4, "role", "spare", r"row 4, column role: 'spare' is not one of"),
        (7, "hand", "", r"row 7, column hand: is empty"),
        (2, "backend", "my sim", r"row 2, column backend: 'my sim' is not a backend name"),
    ],
)
def test_import_of_a_bad_row_writes_nothing(
    tmp_path: Path, row: int, column: str, value: str, message: str
) -> None:
    bad = _edit(_good_csv(tmp_path), row, column, value)
    with GraspStore(tmp_path / "dst.sqlite") as store:
        store.add(record(0))
        with pytest.raises(HandctlError, match=message) as err:
            store.import_csv(bad)
        assert "\n" not in str(err.value) and str(bad) in str(err.value)
        assert store.count() == 1


def test_import_refuses_objects_that_disagree(tmp_path: Path) -> None:
    good = _good_csv(tmp_path)
    # Row 2 and row 9 (record 7) are both object X0: give row 9 another diameter.
    with GraspStore(tmp_path / "more.sqlite") as store:
        store.add_many([record(i) for i in (0, 7)])
        store.export_csv(tmp_path / "two.csv")
    bad = _edit(tmp_path / "two.csv", 3, "diameter_in", "9")
    with GraspStore(tmp_path / "dst.sqlite") as store:
        with pytest.raises(HandctlError, match=r"row 3: object X0 differs from row 2"):
            store.import_csv(bad)
        assert store.count() == 0
        store.add(replace(record(0), diameter_m=0.07))
        with pytest.raises(HandctlError, match=r"row 2: object X0 is already stored"):
            store.import_csv(good)
        assert store.count() == 1


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("", "is empty"),
        ("hand,profile_digest\n", "missing column 'object'"),
        ("hand,colour\n", "unknown column 'colour'"),
        (
            "hand,profile_digest,object,shape,length_in,diameter_in,height_in,active\n",
            "no angle_<MOTOR>_deg column",
        ),
    ],
)
def test_import_refuses_bad_headers(tmp_path: Path, text: str, message: str) -> None:
    path = tmp_path / "h.csv"
    path.write_text(text)
    with pytest.raises(HandctlError, match=message):
        read_csv(path)


def test_import_accepts_a_minimal_hand_written_csv(tmp_path: Path) -> None:
    path = tmp_path / "mine.csv"
    path.write_text(
        "hand,profile_digest,object,shape,length_in,diameter_in,height_in,angle_I_deg,"
        f"angle_M_deg,active\nH2,{DIGEST_H2},MUG,cylinder,4,3,2.5,40,55.5,I M\n\n"
    )
    with GraspStore(tmp_path / "g.sqlite") as store:
        assert store.import_csv(path) == 1
        r = store.get(1)
    assert r.taught_by == "imported" and r.role == "custom" and r.created_at
    assert r.angles == {"I": 40.0, "M": 55.5} and r.torques_nm == {"I": None, "M": None}
    assert r.length_m == pytest.approx(0.1016)


def test_import_without_a_backend_column_is_unknown_and_matches_any_stored(tmp_path: Path) -> None:
    """A CSV written before grasps recorded their backend has no backend column: its rows
    import as unknown (''), and re-importing it over the store it came from (which now says
    sim or serial) stores nothing twice."""
    import csv

    good = _good_csv(tmp_path)
    rows = list(csv.reader(good.open(newline="", encoding="utf-8")))
    at = rows[0].index("backend")
    old = tmp_path / "old.csv"
    with old.open("w", newline="", encoding="utf-8") as fh:
        csv.writer(fh, lineterminator="\n").writerows([r[:at] + r[at + 1 :] for r in rows])
    with GraspStore(tmp_path / "fresh.sqlite") as store:
        assert store.import_csv(old) == 6
        assert {r.backend for r in store.grasps()} == {""}
    with GraspStore(tmp_path / "src.sqlite") as store:
        assert {r.backend for r in store.grasps()} == {"sim", "serial", ""}
        assert store.import_csv(old) == 0  # the same six grasps
        # the same grasp said to be taught on another backend is another grasp
        edited = _edit(good, 2, "backend", "serial")
        assert rows[1][at] == "sim"
        assert store.import_csv(edited) == 1
        assert store.count() == 7


# -- older stores -------------------------------------------------------------------------------
SCHEMA_V1 = """
CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE objects (
    id TEXT PRIMARY KEY, shape TEXT NOT NULL, length_m REAL NOT NULL,
    diameter_m REAL NOT NULL, mass_kg REAL, role TEXT NOT NULL
);
CREATE TABLE grasps (
    id INTEGER PRIMARY KEY AUTOINCREMENT, hand TEXT NOT NULL, profile_digest TEXT NOT NULL,
    object_id TEXT NOT NULL REFERENCES objects(id), height_in REAL NOT NULL,
    angles TEXT NOT NULL, active TEXT NOT NULL, taught_by TEXT NOT NULL, torques TEXT NOT NULL,
    created_at TEXT NOT NULL, note TEXT NOT NULL DEFAULT ''
);
CREATE INDEX grasps_hand ON grasps(hand, profile_digest);
CREATE INDEX grasps_object ON grasps(object_id);
INSERT INTO meta VALUES ('schema_version', '1'), ('application', 'handctl');
INSERT INTO objects VALUES ('C22', 'cylinder', 0.1778, 0.0635, NULL, 'test');
INSERT INTO grasps(hand, profile_digest, object_id, height_in, angles, active, taught_by,
                   torques, created_at, note)
VALUES ('H2', '{digest}', 'C22', 2.5, '{{"I": 60.0, "M": 62.5}}', '["I", "M"]', 'keyboard',
        '{{"I": 0.15, "M": null}}', '2026-12-01T09:00:00+00:00', 'before backends');
PRAGMA application_id = {app_id};
"""
"""A store as handctl wrote it at schema version 1 (no ``grasps.backend``), one grasp in it."""


def _v1_store(path: Path) -> Path:
    conn = sqlite3.connect(path)
    conn.executescript(SCHEMA_V1.format(digest=DIGEST_H2, app_id=APPLICATION_ID))
    conn.close()
    return path


def _version_and_columns(path: Path) -> tuple[str, list[str]]:
    conn = sqlite3.connect(path)
    try:
        version = conn.execute("SELECT value FROM meta WHERE key = 'schema_version'").fetchone()
        columns = [r[1] for r in conn.execute("PRAGMA table_info(grasps)")]
    finally:
        conn.close()
    return version[0], columns


def test_a_version_1_store_is_read_as_it_is_and_migrated_when_opened_for_writing(
    tmp_path: Path,
) -> None:
    db = _v1_store(tmp_path / "old.sqlite")
    assert SCHEMA_VERSION == 2
    with GraspStore(db, create=False) as store:  # the read paths: list, train, calibrate
        (old,) = store.grasps()
        assert store.count(hand="H2") == 1
    assert (old.note, old.backend) == ("before backends", "")
    assert old.torques_nm == {"I": 0.15, "M": None}
    version, columns = _version_and_columns(db)
    assert version == "1" and "backend" not in columns  # reading changed nothing
    with GraspStore(db) as store:  # opened for writing: migrated in place
        assert store.grasps() == [old]
        new = store.add(replace(record(1), backend="serial"))
        assert store.get(new).backend == "serial"
    version, columns = _version_and_columns(db)
    assert version == str(SCHEMA_VERSION) and columns[-1] == "backend"
    with GraspStore(db, create=False) as store:
        assert [r.backend for r in store.grasps()] == ["", "serial"]
    conn = sqlite3.connect(db)
    assert conn.execute("PRAGMA integrity_check").fetchall() == [("ok",)]
    conn.close()


def test_a_version_1_store_opened_read_only_and_written_to_is_migrated_first(
    tmp_path: Path,
) -> None:
    db = _v1_store(tmp_path / "old.sqlite")
    with GraspStore(db, create=False) as store:
        assert store.grasps()[0].backend == ""
        store.add(replace(record(2), backend="sim"))  # not refused for lack of the column
        assert [r.backend for r in store.grasps()] == ["", "sim"]
    assert _version_and_columns(db)[0] == str(SCHEMA_VERSION)
    with GraspStore(db, create=False) as store:
        assert store.delete(hand="H2") == 2  # deleting needs no migration either way


def test_a_record_names_its_backend_or_none(tmp_path: Path) -> None:
    with GraspStore(tmp_path / "g.sqlite") as store:
        gid = store.add(replace(record(0), backend=" Serial "))
        assert store.get(gid).backend == "serial"  # as handctl.plugins looks names up
        with pytest.raises(HandctlError, match=r"backend: 'a b' is not a backend name"):
            store.add(replace(record(0), backend="a b"))
        assert store.count() == 1


# -- files that are not ours -------------------------------------------------------------------
def test_a_newer_schema_is_refused(tmp_path: Path) -> None:
    db = tmp_path / "g.sqlite"
    with GraspStore(db) as store:
        store.add(record(0))
    conn = sqlite3.connect(db)
    conn.execute("UPDATE meta SET value = ? WHERE key = 'schema_version'", (SCHEMA_VERSION + 1,))
    conn.commit()
    conn.close()
    with pytest.raises(HandctlError, match=rf"schema version {SCHEMA_VERSION + 1}, newer") as err:
        GraspStore(db)
    assert "\n" not in str(err.value)


def test_a_foreign_sqlite_file_is_refused_and_left_alone(tmp_path: Path) -> None:
    db = tmp_path / "other.sqlite"
    conn = sqlite3.connect(db)
    conn.execute("CREATE TABLE customers (name TEXT)")
    conn.commit()
    conn.close()
    before = db.read_bytes()
    with pytest.raises(HandctlError, match=r"not a handctl grasp store .*customers"):
        GraspStore(db)
    assert db.read_bytes() == before  # not even switched to WAL


def test_a_foreign_meta_table_is_refused(tmp_path: Path) -> None:
    db = tmp_path / "other.sqlite"
    conn = sqlite3.connect(db)
    conn.execute("CREATE TABLE meta (key TEXT, value TEXT)")
    conn.execute("INSERT INTO meta VALUES ('schema_version', '1')")
    conn.commit()
    conn.close()
    with pytest.raises(HandctlError, match="not a handctl grasp store"):
        GraspStore(db)


@pytest.mark.parametrize(
    "content",
    [b"this is not a database at all\n" * 40, b"SQLite format 3\x00" + b"\xff" * 4000],
)
def test_a_corrupt_file_is_one_line(tmp_path: Path, content: bytes) -> None:
    db = tmp_path / "broken.sqlite"
    db.write_bytes(content)
    with pytest.raises(HandctlError, match=r"broken\.sqlite") as err:
        GraspStore(db)
    assert "\n" not in str(err.value)
    assert db.read_bytes() == content


def test_missing_store_is_an_error_only_when_asked(tmp_path: Path) -> None:
    with pytest.raises(HandctlError, match="no grasp store at"):
        GraspStore(tmp_path / "nope.sqlite", create=False)
    assert not (tmp_path / "nope.sqlite").exists()
    with pytest.raises(HandctlError, match="is a directory"):
        GraspStore(tmp_path)
    with pytest.raises(HandctlError, match="does not exist"):
        GraspStore(tmp_path / "no" / "g.sqlite")


def test_reimporting_a_spreadsheet_saved_export_stores_nothing_twice(tmp_path: Path) -> None:
    """A spreadsheet keeps 15 significant digits (0.09863491690389115 is saved as
    0.0986349169038912, -0.0 as 0): an export opened, edited and saved there, imported back
    over its own store, stored every grasp a second time, so training counted each twice."""
    db = tmp_path / "g.sqlite"
    with GraspStore(db) as store:
        store.add_many(
            [
                replace(
                    record(i),
                    torques_nm={m: 0.09863491690389115 / (k + 3) for k, m in enumerate(H2_MOTORS)},
                    angles={m: 78.25 + k / 7 for k, m in enumerate(H2_MOTORS)},
                    hand="H2",
                    profile_digest=DIGEST_H2,
                    active=H2_MOTORS[:2],
                )
                for i in range(4)
            ]
        )
        first = store.get(1)
        store.add(replace(first, id=None, height_in=3.0, angles={**first.angles, "I": -0.0}))
        store.export_csv(tmp_path / "out.csv")
    rows = list(csv.reader((tmp_path / "out.csv").open(newline="", encoding="utf-8")))

    def as_saved(cell: str) -> str:
        try:
            return f"{float(cell):.15G}"
        except ValueError:
            return cell

    saved = [rows[0]] + [
        [c if rows[0][i] in ("id", "profile_digest") else as_saved(c) for i, c in enumerate(r)]
        for r in rows[1:]
    ]
    assert saved[1] != rows[1]  # the spreadsheet did change digits
    saved[2][rows[0].index("angle_I_deg")] = "90.5"  # an edited angle is a grasp of its own
    with (tmp_path / "saved.csv").open("w", newline="", encoding="utf-8") as fh:
        csv.writer(fh, lineterminator="\r\n").writerows(saved)
    with GraspStore(db) as store:
        assert store.import_csv(tmp_path / "saved.csv") == 1
        assert store.count() == 6


def test_an_exported_csv_has_the_permissions_a_plain_write_gives(tmp_path: Path) -> None:
    # The export went through mkstemp, so the CSV was 0600: a colleague (or the lab's shared
    # folder) could not read it, unlike every other file handctl writes.
    umask = os.umask(0o022)
    try:
        with GraspStore(tmp_path / "g.sqlite") as store:
            store.add(record(0))
            store.export_csv(tmp_path / "out.csv")
    finally:
        os.umask(umask)
    assert (tmp_path / "out.csv").stat().st_mode & 0o777 == 0o644
    assert [p.name for p in tmp_path.iterdir() if "out.csv" in p.name] == ["out.csv"]


@pytest.mark.parametrize("empty", [{"digest": ""}, {"hand": " "}, {"object_id": ""}])
def test_delete_refuses_an_empty_filter(tmp_path: Path, empty: dict[str, str]) -> None:
    # delete(digest='') matched every digest (its first 0 characters) and deleted every
    # grasp, past the refusal of a delete without a filter.
    with GraspStore(tmp_path / "g.sqlite") as store:
        store.add_many([record(i) for i in range(5)])
        (name,) = empty
        with pytest.raises(HandctlError, match=rf"delete filter {name} .* is empty"):
            store.delete(**empty)  # type: ignore[arg-type]
        assert store.count() == 5


def test_a_notes_line_breaks_survive_the_csv_round_trip(tmp_path: Path) -> None:
    # The CSV was read with newlines translated, so a note's '\r\n' (typed on Windows, or a
    # plugin's transcript) came back as '\n': not the grasp exported, and imported again over
    # its own store it was stored a second time.
    notes = ["line 1\r\nline 2", "old mac\rline", "unix\nline"]
    with GraspStore(tmp_path / "g.sqlite") as store:
        store.add_many([replace(record(i), note=n) for i, n in enumerate(notes)])
        store.export_csv(tmp_path / "out.csv")
        assert store.import_csv(tmp_path / "out.csv") == 0
    with GraspStore(tmp_path / "copy.sqlite") as copy:
        copy.import_csv(tmp_path / "out.csv")
        assert [r.note for r in copy.grasps()] == notes


def test_delete_by_ids_takes_more_ids_than_sqlite_takes_parameters(tmp_path: Path) -> None:
    # dataset delete --hand deletes the ids it asked about, every grasp of a hand: one
    # statement with more ids than SQLite's parameter limit failed with a traceback.
    with GraspStore(tmp_path / "g.sqlite") as store:
        ids = store.add_many([replace(record(0), height_in=1 + i / 1000) for i in range(1300)])
        assert store._conn is not None
        store._conn.setlimit(sqlite3.SQLITE_LIMIT_VARIABLE_NUMBER, 999)  # as before 3.32
        with pytest.raises(HandctlError, match=r"no grasp 9999 in .*; nothing deleted"):
            store.delete([*ids, 9999])
        assert store.count() == 1300
        assert store.delete(ids) == 1300 and store.count() == 0


def test_a_store_or_export_under_a_file_says_it_is_a_file(tmp_path: Path) -> None:
    """A store or CSV path whose folder is a file (a store named as a folder) was said to be
    in a directory that "does not exist", though it does, as a file."""
    taken = tmp_path / "grasps.sqlite"
    taken.write_text("")
    with pytest.raises(HandctlError, match=r"grasps.sqlite' is a file, not a directory"):
        GraspStore(taken / "new.sqlite")
    with GraspStore(tmp_path / "s.sqlite") as store:
        store.add(record(0))
        with pytest.raises(HandctlError, match=r"grasps.sqlite' is a file, not a directory"):
            store.export_csv(taken / "out.csv")
        with pytest.raises(HandctlError, match=r"directory '.*no' does not exist"):
            store.export_csv(tmp_path / "no" / "out.csv")
