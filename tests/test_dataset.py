"""Teaching a data set in simulation (``generate``) and the ``handctl dataset`` commands."""

from __future__ import annotations

import csv
import json
import random
import subprocess
import sys
from concurrent.futures import Future
from pathlib import Path

import pytest

from handctl.errors import HandctlError
from handctl.learn import dataset
from handctl.learn.records import GraspRecord
from handctl.learn.store import GraspStore
from handctl.objects import catalog
from handctl.profile import load_profile
from handctl.session import TeachResult
from tests.cli import run, start

ROOT = Path(__file__).resolve().parents[1]
SMALL_OBJECTS = """# two objects: one the hand takes, one 4.2 in wide that H2 must refuse
id,shape,length_in,diameter_in,mass_kg
C22,cylinder,4.00,2.13,
WIDE,cylinder,5.0,4.2,0.1
"""


@pytest.fixture(scope="module")
def h2():
    return load_profile("H2")


def _objects_csv(tmp_path: Path, text: str = SMALL_OBJECTS) -> Path:
    path = tmp_path / "objects.csv"
    path.write_text(text)
    return path


# -- generate, with the real simulation ------------------------------------------------------
def test_generate_stores_held_grasps_and_reports_the_rest(tmp_path: Path, h2) -> None:
    from handctl import session

    objects = [*dataset.read_objects_csv(_objects_csv(tmp_path)), catalog()["C9"]]
    heights = [1.0, 2.5]
    seen: list[tuple[int, int]] = []
    with GraspStore(tmp_path / "g.sqlite") as store:
        result = dataset.generate(
            h2,
            objects,
            heights,
            store=store,
            jitter_deg=3.0,
            seed=5,
            workers=2,
            progress=lambda done, total: seen.append((done, total)),
        )
        stored = store.grasps()

    data = result.to_json()
    assert {"count", "skipped", "db", "seconds"} <= set(data)
    assert data["count"] == len(stored) == len(result.ids) and data["db"] == str(store.path)
    assert result.jobs == 6 and seen[-1] == (6, 6)
    assert [s for s, _ in seen] == sorted(s for s, _ in seen)
    # Every object x height is either stored or skipped with a reason, never dropped.
    outcomes = [(r.object_id, r.height_in) for r in stored]
    outcomes += [(s.object, s.height_in) for s in result.skipped]
    assert sorted(outcomes) == sorted((o.id, h) for o in objects for h in heights)
    wide = [s for s in result.skipped if s.object == "WIDE"]
    assert [s.height_in for s in wide] == heights
    assert all(s.reason.startswith("refused: diameter 4.20 in exceeds H2") for s in wide)
    assert all(s.reason in ("did not hold",) for s in result.skipped if s.object != "WIDE")
    by_key = {(r.object_id, r.height_in): r for r in stored}
    assert ("C22", 2.5) in by_key  # the benchmark grasp: this one holds
    c22 = by_key[("C22", 2.5)]
    assert c22.role == "test" and c22.taught_by == "auto" and c22.hand == "H2"
    assert c22.profile_digest == h2.digest and c22.mass_kg == pytest.approx(0.08)
    assert set(c22.angles) == set(h2.motor_names) and c22.note == "jitter 3 deg, seed 5"
    if ("C9", 1.0) in by_key:
        assert by_key[("C9", 1.0)].role == "train"

    # The stored angles are the taught pattern jittered by the documented generator.
    taught = session.auto_teach(h2, catalog()["C22"], 2.5, seed=5)
    assert c22.active == tuple(m for m in h2.motor_names if m in taught.active)
    expected = dataset.jitter_pattern(
        h2, taught.pattern, c22.active, 3.0, dataset.job_rng(5, "H2", "C22", 2.5)
    )
    assert c22.angles == pytest.approx(expected, abs=1e-9)
    assert any(abs(c22.angles[m] - taught.pattern[m]) > 1e-6 for m in c22.active)
    for m in h2.motor_names:
        if m not in c22.active:
            assert c22.angles[m] == taught.pattern[m]


def test_a_pattern_that_did_not_hold_is_reported_not_stored(tmp_path: Path, h2) -> None:
    future: Future[TeachResult] = Future()
    future.set_result(TeachResult("H2", "C9", 1.0, dict.fromkeys(h2.motor_names, 0.0), [], {}))
    with GraspStore(tmp_path / "g.sqlite") as store:
        got = dataset._store_one(future, h2, catalog()["C9"], 1.0, store, 0.0, 0)
        assert got == "did not hold" and store.count() == 0
        future = Future()
        future.set_exception(HandctlError("the sim refused"))
        got = dataset._store_one(future, h2, catalog()["C9"], 1.0, store, 0.0, 0)
        assert got == "failed: the sim refused"


def test_a_grasp_already_stored_is_not_stored_twice(tmp_path: Path, h2) -> None:
    # generate run again (after an interruption) taught the same grasps and stored every one
    # a second time: each counted twice in training and in the test scores.
    pattern = dict.fromkeys(h2.motor_names, 10.0)
    torques = dict.fromkeys(h2.motor_names, 0.1)

    def held(angle_i: float) -> Future[TeachResult]:
        future: Future[TeachResult] = Future()
        pattern_i = {**pattern, "I": angle_i}
        future.set_result(TeachResult("H2", "C22", 2.5, pattern_i, ["I"], torques, held=True))
        return future

    with GraspStore(tmp_path / "g.sqlite") as store:
        first = dataset._store_one(held(40.0), h2, catalog()["C22"], 2.5, store, 0.0, 0)
        assert isinstance(first, int)
        again = dataset._store_one(held(40.0), h2, catalog()["C22"], 2.5, store, 0.0, 0)
        assert again == f"already stored as #{first}" and store.count() == 1
        # another pattern of the same object and height is another grasp
        other = dataset._store_one(held(41.0), h2, catalog()["C22"], 2.5, store, 0.0, 0)
        assert isinstance(other, int) and other != first and store.count() == 2


def test_two_runs_storing_one_grasp_at_once_store_it_once(tmp_path: Path, h2) -> None:
    # Two generate runs on one store looked for an equal grasp and then stored theirs in two
    # transactions: both could look before either stored, and the grasp was stored twice.
    import threading

    pattern = {**dict.fromkeys(h2.motor_names, 10.0), "I": 40.0}
    torques = dict.fromkeys(h2.motor_names, 0.1)

    def held() -> Future[TeachResult]:
        future: Future[TeachResult] = Future()
        future.set_result(TeachResult("H2", "C22", 2.5, pattern, ["I"], torques, held=True))
        return future

    db = tmp_path / "g.sqlite"
    outcomes: dict[str, int | str] = {}

    def other_run() -> None:
        with GraspStore(db, busy_wait_s=30) as other:
            outcomes["other"] = dataset._store_one(held(), h2, catalog()["C22"], 2.5, other, 0.0, 0)

    with GraspStore(db) as store:
        look = store.grasps
        thread = threading.Thread(target=other_run)

        def look_then_let_the_other_run_store(**filters: object) -> list[GraspRecord]:
            found = look(**filters)  # type: ignore[arg-type]
            if thread.ident is None:  # not started yet: only the first look
                thread.start()  # the other run stores the same grasp right after this look
                thread.join(timeout=1.0)
            return found

        store.grasps = look_then_let_the_other_run_store  # type: ignore[method-assign]
        outcomes["this"] = dataset._store_one(held(), h2, catalog()["C22"], 2.5, store, 0.0, 0)
    thread.join(timeout=60)
    with GraspStore(db, create=False) as store:
        assert store.count() == 1
        (stored,) = store.grasps()
    assert sorted(map(str, outcomes.values())) == [
        str(stored.id),
        f"already stored as #{stored.id}",
    ]


def test_cli_generate_run_again_stores_nothing_twice(tmp_path: Path) -> None:
    argv = ["dataset", "generate", "--hand", "H2", "--objects", "C22", "--heights", "2.5"]
    argv += ["--workers", "1", "--db", "g.sqlite", "--json"]
    first = run(*argv, cwd=tmp_path)
    assert first.returncode == 0, first.stderr
    (stored,) = json.loads(first.stdout)["ids"]
    again = run(*argv, cwd=tmp_path)
    assert again.returncode == 0, again.stderr
    data = json.loads(again.stdout)
    assert data["count"] == 0 and data["ids"] == []
    assert data["skipped"] == [
        {"object": "C22", "height_in": 2.5, "reason": f"already stored as #{stored}"}
    ]
    with GraspStore(tmp_path / "g.sqlite", create=False) as store:
        assert store.count() == 1


@pytest.mark.parametrize("signame", ["SIGINT", "SIGTERM"])
def test_cli_generate_stopped_says_what_it_kept_and_how_to_go_on(
    tmp_path: Path, signame: str
) -> None:
    # Ctrl-C exited 130 with nothing on stderr; kill (SIGTERM) died on the spot
    import signal
    import time

    db = tmp_path / "g.sqlite"
    argv = ["dataset", "generate", "--hand", "H2", "--objects", "C1,C2,C3,C4"]
    proc = start(*argv, "--heights", "2.5,1.5", "--workers", "1", "--db", str(db), cwd=tmp_path)
    try:
        deadline = time.monotonic() + 120
        while proc.poll() is None and time.monotonic() < deadline:
            if db.exists():
                with GraspStore(db, create=False) as store:
                    if store.count() >= 1:
                        break
            time.sleep(0.2)
        assert proc.poll() is None, "the run finished before it could be stopped"
        proc.send_signal(getattr(signal, signame))
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 128 + getattr(signal, signame)
    said = {"SIGINT": "interrupted;", "SIGTERM": "terminated (SIGTERM);"}[signame]
    assert err.count("\n") == 1 and "Traceback" not in err, err
    assert said in err and f"the grasps stored so far are in {db}" in err
    assert "run the same command again to teach the rest" in err
    with GraspStore(db, create=False) as store:
        assert 1 <= store.count() < 8


def test_generate_checks_everything_before_it_simulates(tmp_path: Path, h2) -> None:
    c22 = catalog()["C22"]
    with GraspStore(tmp_path / "g.sqlite") as store:
        with pytest.raises(HandctlError, match="jitter"):
            dataset.generate(h2, [c22], [2.5], store=store, jitter_deg=-1)
        with pytest.raises(HandctlError, match="workers"):
            dataset.generate(h2, [c22], [2.5], store=store, workers=0)
        with pytest.raises(HandctlError, match="height 9 in is outside"):
            dataset.generate(h2, [c22], [9.0], store=store)
        with pytest.raises(HandctlError, match="given twice"):
            dataset.generate(h2, [c22, c22], [2.5], store=store)
        # An id already stored with other sizes would change its old grasps: refused first.
        store.add(
            GraspRecord(
                hand="H2",
                profile_digest=h2.digest,
                object_id="C22",
                shape="cylinder",
                length_m=0.2,
                diameter_m=0.05,
                height_in=2.5,
                angles={"I": 10.0},
                active=("I",),
            )
        )
        with pytest.raises(HandctlError, match="object C22 is already stored"):
            dataset.generate(h2, [c22], [2.5], store=store)
        assert store.count() == 1


def test_only_refused_objects_need_no_simulation(tmp_path: Path, h2) -> None:
    wide = dataset.read_objects_csv(_objects_csv(tmp_path))[1]
    with GraspStore(tmp_path / "g.sqlite") as store:
        result = dataset.generate(h2, [wide], [1.0, 1.5], store=store)
    assert result.count == 0 and len(result.skipped) == 2 and result.seconds < 5


# -- jitter ------------------------------------------------------------------------------------
def test_jitter_is_reproducible_and_within_the_motor_limits(h2) -> None:
    pattern = {m.name: (m.min_deg + m.max_deg) / 2 for m in h2.motors}
    active = ["I", "M", "T1", "T4"]
    a = dataset.jitter_pattern(h2, pattern, active, 2.0, dataset.job_rng(1, "H2", "C22", 2.5))
    b = dataset.jitter_pattern(h2, pattern, active, 2.0, dataset.job_rng(1, "H2", "C22", 2.5))
    c = dataset.jitter_pattern(h2, pattern, active, 2.0, dataset.job_rng(2, "H2", "C22", 2.5))
    d = dataset.jitter_pattern(h2, pattern, active, 2.0, dataset.job_rng(1, "H2", "C22", 1.5))
    assert a == b and a != c and a != d
    assert all(a[m] == pattern[m] for m in pattern if m not in active)
    assert all(a[m] != pattern[m] for m in active)
    assert dataset.jitter_pattern(h2, pattern, active, 0.0, random.Random(0)) == pattern
    # Huge jitter: clamped to each motor's limits, and some values land on them.
    wild = [
        dataset.jitter_pattern(h2, pattern, h2.motor_names, 500.0, random.Random(k))
        for k in range(20)
    ]
    for out in wild:
        for m in h2.motors:
            assert m.min_deg <= out[m.name] <= m.max_deg
    assert any(out["T2"] in (120.0, 160.0) for out in wild)
    # The spread is about the requested standard deviation.
    draws = [
        dataset.jitter_pattern(h2, pattern, ["I"], 2.0, random.Random(k))["I"] - pattern["I"]
        for k in range(2000)
    ]
    sd = (sum(x * x for x in draws) / len(draws)) ** 0.5
    assert 1.85 < sd < 2.15


# -- inputs ------------------------------------------------------------------------------------
def test_default_objects_are_the_sources_28(h2) -> None:
    objects = dataset.dataset_objects()
    assert len(objects) == 28
    assert {o.id for o in objects if o.role == "test"} == {"C22", "S1", "S6"}
    assert not {"UC1", "UC2", "US1", "UO1", "UO2"} & {o.id for o in objects}
    assert dataset.resolve_objects("catalog") == objects
    assert [o.id for o in dataset.resolve_objects("c22, S1")] == ["C22", "S1"]


def test_heights_parse_and_refuse(h2) -> None:
    assert dataset.parse_heights("1,1.5,2.5,3.5", h2) == [1.0, 1.5, 2.5, 3.5]
    assert dataset.parse_heights("63.5mm", h2) == [pytest.approx(2.5)]
    for text, message in [
        ("", "lists no height"),
        ("1,,2", "empty entry"),
        ("1,two", "'two' is not a height"),
        ("0", "must be a positive"),
        ("-1", "must be a positive"),
        ("1,1.0", "twice"),
        ("99", "beyond H2's largest height"),
    ]:
        with pytest.raises(HandctlError, match=message):
            dataset.parse_heights(text, h2)


def test_objects_csv_reads_sizes_roles_and_masses(tmp_path: Path) -> None:
    path = _objects_csv(
        tmp_path,
        "id,shape,length_in,diameter_in,mass_kg,role\n"
        "C22,cylinder,4.00,2.13,,\n"
        "C22B,cylinder,4.00,2.13,0.2,test\n"
        "BALL,sphere,,2.5,,\n"
        "BOX,box,3,2,,\n",
    )
    c22, c22b, ball, box = dataset.read_objects_csv(path)
    assert c22.role == "test" and c22.mass_kg is None  # the catalog's C22, sizes and all
    assert c22b.role == "test" and c22b.mass_kg == 0.2
    assert ball.shape == "sphere" and ball.length_m == ball.diameter_m == pytest.approx(0.0635)
    assert box.role == "custom" and box.length_m == pytest.approx(0.0762)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("id,shape,length_in\n", r"row 1: missing column 'diameter_in'"),
        ("id,shape,length_in,diameter_in,colour\n", r"row 1: unknown column 'colour'"),
        ("id,shape,length_in,diameter_in\nA,cone,1,1\n", r"row 2, column shape: 'cone'"),
        ("id,shape,length_in,diameter_in\nA,cylinder,x,1\n", r"row 2, column length_in: 'x'"),
        (
            "# comment\nid,shape,length_in,diameter_in\nA,cylinder,1,1\nB,cylinder,2,-1\n",
            r"row 4, column diameter_in: '-1' must be a positive",
        ),
        ("id,shape,length_in,diameter_in\nA,sphere,3,2\n", r"row 2, column length_in: a sphere"),
        (
            "id,shape,length_in,diameter_in,mass_kg\nA,cylinder,3,2,heavy\n",
            r"row 2, column mass_kg: 'heavy'",
        ),
        (
            # --mass and batch plans refuse over MAX_MASS_KG; the CSV took any mass.
            "id,shape,length_in,diameter_in,mass_kg\nA,cylinder,3,2,80\n",
            r"row 2, column mass_kg: '80' is 80 kg; allowed: 0 < kg <= 20$",
        ),
        ("id,shape,length_in,diameter_in\nA,box,1,1\na,box,1,1\n", r"row 3, column id: .*again"),
        ("id,shape,length_in,diameter_in\nA,box,1\n", r"row 2: 3 cells, the header has 4"),
        ("id,shape,length_in,diameter_in\n", "no objects"),
    ],
)
def test_objects_csv_bad_rows_are_one_line(tmp_path: Path, text: str, message: str) -> None:
    with pytest.raises(HandctlError, match=message) as err:
        dataset.read_objects_csv(_objects_csv(tmp_path, text))
    assert "\n" not in str(err.value)


# -- the command line --------------------------------------------------------------------------


def test_cli_generate_list_show_export_import_delete(tmp_path: Path, h2) -> None:
    objects = _objects_csv(tmp_path)
    db = str(tmp_path / "g.sqlite")
    proc = run(
        "dataset", "generate", "--hand", "H2", "--objects", str(objects), "--heights", "2.5",
        "--jitter-deg", "1", "--workers", "1", "--db", db, "--json", cwd=tmp_path,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    gen = json.loads(proc.stdout)
    assert gen["count"] == 1 and gen["db"] == db and gen["seconds"] > 0
    assert gen["skipped"] == [
        {
            "object": "WIDE",
            "height_in": 2.5,
            "reason": "refused: diameter 4.20 in exceeds H2's largest graspable 3.70 in",
        }
    ]
    assert "\x1b" not in proc.stderr  # no progress bar in --json mode

    proc = run("dataset", "list", "--db", db, "--json", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    listed = json.loads(proc.stdout)
    assert listed["count"] == 1
    (grasp,) = listed["grasps"]
    assert grasp["id"] == gen["ids"][0] and grasp["object"] == "C22" and grasp["role"] == "test"
    assert grasp["profile_digest"] == h2.digest and set(grasp["angles"]) == set(h2.motor_names)
    assert grasp["backend"] == "sim"  # taught in simulation: not a measurement of a real hand

    proc = run("dataset", "show", str(grasp["id"]), "--db", db, "--json", cwd=tmp_path)
    assert proc.returncode == 0 and json.loads(proc.stdout) == grasp
    proc = run("dataset", "show", str(grasp["id"]), "--db", db, cwd=tmp_path)
    assert proc.returncode == 0 and "C22" in proc.stdout and "T1" in proc.stdout
    # The text output names the backend too (it was only in --json).
    assert "taught auto on backend sim at " in " ".join(proc.stdout.split())  # lines wrap
    proc = run("dataset", "list", "--db", db, cwd=tmp_path, env={"COLUMNS": "200"})
    assert proc.returncode == 0, proc.stderr
    header, row = (line for line in proc.stdout.splitlines() if "hand" in line or "C22" in line)
    assert header.split("┃")[-2].strip() == "backend" and row.split("│")[-2].strip() == "sim"

    out_csv = tmp_path / "out.csv"
    proc = run("dataset", "export", "--csv", str(out_csv), "--db", db, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    rows = list(csv.DictReader(out_csv.open()))
    assert len(rows) == 1 and rows[0]["object"] == "C22" and rows[0]["length_in"] == "4.0"
    assert rows[0]["backend"] == "sim"
    assert float(rows[0]["angle_I_deg"]) == pytest.approx(grasp["angles"]["I"])
    proc = run("dataset", "export", "--csv", "-", "--hand", "H2", "--db", db, cwd=tmp_path)
    assert proc.returncode == 0 and proc.stdout == out_csv.read_text()

    db2 = str(tmp_path / "copy.sqlite")
    proc = run("dataset", "import", "--csv", str(out_csv), "--db", db2, "--json", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout) == {"imported": 1, "skipped": 0, "count": 1, "db": db2}
    with GraspStore(Path(db2), create=False) as store:
        assert [r.backend for r in store.grasps()] == ["sim"]

    proc = run("dataset", "delete", "--db", db2, cwd=tmp_path)
    assert proc.returncode == 2 and "refusing to delete every grasp" in proc.stderr
    # A blank filter (an unset shell variable) said "deleted 0 grasps" as if done.
    proc = run("dataset", "delete", "--hand", " ", "--db", db2, "--yes", cwd=tmp_path)
    assert proc.returncode == 2 and "--hand ' ': give a hand name" in proc.stderr, proc.stderr
    proc = run("dataset", "delete", "--hand", "H2", "--db", db2, cwd=tmp_path)
    assert proc.returncode == 2 and "--yes" in proc.stderr  # stdin is not a terminal
    proc = run("dataset", "delete", "--hand", "H2", "--db", db2, "--yes", "--json", cwd=tmp_path)
    assert proc.returncode == 0 and json.loads(proc.stdout)["deleted"] == 1


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (("--heights", "1,x"), "--heights entry 'x' is not a height"),
        (("--jitter-deg", "-0.5"), "--jitter-deg -0.5 must be"),
        # past a batch plan's 30: every active motor thrown to a random limit, stored as taught
        (
            ("--jitter-deg", "1000"),
            "--jitter-deg 1000.0 must be a standard deviation in degrees, 0 to 30",
        ),
        (("--workers", "0"), "--workers 0 must be 1 or more"),
        (("--hand", "H7"), "unknown hand 'H7'"),
        (("--objects", "missing.csv"), "objects file missing.csv does not exist"),
        (("--objects", ""), "--objects '' is empty; give catalog, FILE.csv or ids like C22,S1"),
        # dataset generate has no --shape/--mesh to give a custom object with
        (("--objects", "C99"), "or give a CSV of objects with their sizes"),
    ],
)
def test_cli_generate_bad_input_is_one_line_and_writes_nothing(
    tmp_path: Path, args: tuple[str, ...], message: str
) -> None:
    argv = ["dataset", "generate", "--hand", "H2", "--db", "g.sqlite", *args]
    proc = run(*argv, cwd=tmp_path)
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and message in proc.stderr, proc.stderr
    assert not (tmp_path / "g.sqlite").exists() and not (tmp_path / "data").exists()


def test_cli_refuses_an_unreadable_store(tmp_path: Path) -> None:
    (tmp_path / "junk.sqlite").write_bytes(b"not sqlite\n" * 100)
    for argv in (
        ("dataset", "list", "--db", "junk.sqlite"),
        ("dataset", "generate", "--hand", "H2", "--objects", "C22", "--db", "junk.sqlite"),
    ):
        proc = run(*argv, cwd=tmp_path)
        assert proc.returncode == 2 and proc.stderr.count("\n") == 1
        assert "junk.sqlite: not a readable SQLite database" in proc.stderr


def test_cli_import_of_a_bad_csv_names_row_and_column(tmp_path: Path) -> None:
    path = tmp_path / "bad.csv"
    path.write_text(
        "hand,profile_digest,object,shape,length_in,diameter_in,height_in,angle_I_deg,active\n"
        f"H2,{'a' * 64},MUG,cylinder,4,3,2.5,40,I\n"
        f"H2,{'a' * 64},MUG,cylinder,4,3,1.5,forty,I\n"
    )
    proc = run("dataset", "import", "--csv", "bad.csv", "--db", "g.sqlite", cwd=tmp_path)
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1
    assert "row 3, column angle_I_deg: 'forty'" in proc.stderr
    assert not (tmp_path / "g.sqlite").exists()


def test_cli_list_refuses_an_unknown_role(tmp_path: Path) -> None:
    # a misspelt role once listed nothing, exit 0, as if no grasp had it
    proc = run("dataset", "list", "--role", "tset", cwd=tmp_path)
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1, proc.stderr
    assert "unknown --role 'tset'; allowed: train, test, unknown, irregular, custom" in proc.stderr
    assert proc.stdout == "" and not (tmp_path / "data").exists()


def test_cli_list_takes_a_role_in_any_case(tmp_path: Path) -> None:
    # --role Train was refused ('unknown --role'), while hands, object ids and motors are
    # taken in any case.
    from dataclasses import replace

    db = tmp_path / "g.sqlite"
    base = GraspRecord(
        hand="H2", profile_digest="ab" * 32, object_id="C9", shape="cylinder", length_m=0.1,
        diameter_m=0.05, height_in=2.5, angles={"I": 10.0}, active=("I",), role="train",
    )  # fmt: skip
    with GraspStore(db) as store:
        store.add_many([base, replace(base, object_id="S1", role="test")])
    proc = run("dataset", "list", "--role", "Train", "--db", str(db), "--json", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    listed = json.loads(proc.stdout)["grasps"]
    assert [(g["object"], g["role"]) for g in listed] == [("C9", "train")]


def test_cli_list_without_a_store_is_empty_and_creates_nothing(tmp_path: Path) -> None:
    proc = run("dataset", "list", "--json", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["count"] == 0
    assert not (tmp_path / "data").exists()


@pytest.mark.parametrize(
    ("csv", "needle"),
    [
        ("grasps.txt", "has suffix '.txt'; allowed: .csv"),
        ("nodir/grasps.csv", "directory 'nodir' does not exist"),
    ],
)
def test_cli_export_to_a_bad_path_is_one_line_and_writes_nothing(
    tmp_path: Path, csv: str, needle: str
) -> None:
    proc = run("dataset", "export", "--csv", csv, cwd=tmp_path)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("handctl: error: --csv "), proc.stderr
    assert needle in lines[0]
    assert list(tmp_path.iterdir()) == []  # no store made, no CSV


BLANK_OR_HUGE = [
    # A blank filter (an unset shell variable) listed or exported nothing, exit 0, as if
    # the store held no such grasp; delete refused it already (3ed61a8).
    (("list", "--hand", ""), "--hand '': give a hand name, or leave --hand out"),
    (("list", "--object", " "), "--object ' ': give an id, or leave --object out"),
    (("export", "--csv", "-", "--hand", ""), "--hand '': give a hand name"),
    # Path('') is '.': "CSV path . is a directory, not a file"
    (("import", "--csv", ""), "--csv '' is empty; give a CSV file"),
    # Past SQLite's 64-bit integers: an OverflowError traceback
    (("show", "99999999999999999999"), "no grasp 99999999999999999999 in "),
    (("delete", "99999999999999999999", "--yes"), "no grasp 99999999999999999999 in "),
]


@pytest.mark.parametrize(
    ("argv", "message"), BLANK_OR_HUGE, ids=[" ".join(a) for a, _ in BLANK_OR_HUGE]
)
def test_cli_store_commands_refuse_blank_filters_and_ids_past_sqlite(
    tmp_path: Path, argv: tuple[str, ...], message: str
) -> None:
    db = tmp_path / "g.sqlite"
    with GraspStore(db) as store:
        store.add(
            GraspRecord(
                hand="H2", profile_digest="a" * 64, object_id="MUG", shape="cylinder",
                length_m=0.1, diameter_m=0.07, height_in=2.5, angles={"I": 40.0}, active=("I",),
            )
        )  # fmt: skip
    before = db.read_bytes()
    proc = run("dataset", *argv, "--db", str(db), cwd=tmp_path)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("handctl: error: "), proc.stderr
    assert message in lines[0]
    assert proc.stdout == "" and db.read_bytes() == before


HEAVY = ("pybullet", "torch", "matplotlib")


@pytest.mark.parametrize(
    "argv",
    [
        ("dataset", "list"),
        ("dataset", "show", "1"),
        ("dataset", "export", "--csv", "-"),
        ("dataset", "import", "--csv", "x.csv"),
        ("dataset", "delete", "1", "--yes"),
        ("dataset", "generate", "--hand", "H2", "--heights", "bad"),
    ],
)
def test_store_commands_stay_light(tmp_path: Path, argv: tuple[str, ...]) -> None:
    with GraspStore(tmp_path / "g.sqlite") as store:
        store.add(
            GraspRecord(
                hand="H2",
                profile_digest="a" * 64,
                object_id="MUG",
                shape="cylinder",
                length_m=0.1,
                diameter_m=0.07,
                height_in=2.5,
                angles={"I": 40.0},
                active=("I",),
            )
        )
        store.export_csv(tmp_path / "x.csv")
    code = (
        "import sys, io, contextlib\n"
        f"sys.argv = ['handctl', *{[*argv, '--db', 'g.sqlite']!r}]\n"
        "from handctl.cli.app import main\n"
        "with contextlib.redirect_stdout(io.StringIO()):\n"
        "    try:\n"
        "        main()\n"
        "    except SystemExit:\n"
        "        pass\n"
        f"print(','.join(m for m in {HEAVY!r} if m in sys.modules))\n"
    )
    proc = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, cwd=tmp_path, check=True
    )
    assert proc.stdout.strip() == "", proc.stdout


def test_cli_import_reads_column_names_in_any_case_and_with_spaces(tmp_path: Path, h2) -> None:
    """`dataset import` refused 'Hand' or ' height_in' ('unknown column'), as spreadsheets
    write headers, though the glove and predict CSV readers take them."""
    path = tmp_path / "mine.csv"
    path.write_text(
        "Hand, Profile_Digest ,OBJECT,Shape,Length_In,Diameter_In,Height_In,Angle_I_Deg,"
        f"ANGLE_M_DEG ,Torque_I_Nm,Active\nH2,{h2.digest},MUG,cylinder,4,3,2.5,40,55.5,0.1,I M\n"
    )
    db = str(tmp_path / "g.sqlite")
    proc = run("dataset", "import", "--csv", str(path), "--db", db, "--json", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["imported"] == 1
    with GraspStore(Path(db), create=False) as store:
        (r,) = store.grasps()
    # The motors keep their case (profiles tell them apart by it); only the affixes' goes.
    assert r.angles == {"I": 40.0, "M": 55.5} and r.torques_nm == {"I": 0.1, "M": None}
    assert r.hand == "H2" and r.object_id == "MUG" and r.height_in == 2.5


def test_cli_delete_by_filter_deletes_the_grasps_it_asked_about(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    # delete --hand counted the grasps, asked, then deleted by the filter again: a grasp
    # another process (a generate run) stored while the question waited was deleted unasked.
    from dataclasses import replace

    import typer

    from handctl.cli import dataset as cli

    db = tmp_path / "g.sqlite"
    base = GraspRecord(
        hand="H2", profile_digest="ab" * 32, object_id="C9", shape="cylinder", length_m=0.1,
        diameter_m=0.05, height_in=2.5, angles={"I": 10.0, "M": 20.0}, active=("I",),
    )  # fmt: skip
    with GraspStore(db) as store:
        store.add_many([base, replace(base, height_in=1.5)])
    asked: list[str] = []

    def confirm(text: str, **_: object) -> bool:
        asked.append(text)
        with GraspStore(db) as other:  # stored while the question waits
            other.add(replace(base, height_in=3.5))
        return True

    monkeypatch.setattr(typer, "confirm", confirm)
    monkeypatch.setattr(sys.stdin, "isatty", lambda: True)
    cli.delete(grasp_ids=None, hand="H2", object_id=None, db=str(db), yes=False, json_out=True)
    assert asked and asked[0].startswith("delete 2 grasps of H2")
    assert json.loads(capsys.readouterr().out)["deleted"] == 2
    with GraspStore(db, create=False) as store:
        assert [r.height_in for r in store.grasps()] == [3.5]
