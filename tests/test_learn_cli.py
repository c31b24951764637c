"""``handctl train | sweep | predict`` run as a user runs them (subprocesses).

Bad input gives one line on stderr, exit code 2 and no output file; torch stays out of
``--help`` and of the commands that do not predict.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from handctl.errors import HandctlError
from handctl.learn.records import GraspRecord
from handctl.learn.store import GraspStore
from handctl.objects import catalog_object
from handctl.profile import builtin_profiles, load_profile
from tests.cli import run
from tests.learn_data import h2_source_store


def one_line_error(proc: subprocess.CompletedProcess[str], *words: str) -> None:
    assert proc.returncode == 2, (proc.stdout, proc.stderr)
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith("handctl: error: ")
    for word in words:
        assert word in lines[0], lines[0]


@pytest.fixture(scope="module")
def db(tmp_path_factory: pytest.TempPathFactory) -> str:
    return str(h2_source_store(tmp_path_factory))


@pytest.fixture(scope="module")
def model(tmp_path_factory: pytest.TempPathFactory, db: str) -> Path:
    out = tmp_path_factory.mktemp("model") / "h2.pt"
    proc = run(
        "train", "--hand", "H2", "--kind", "CySp", "--hidden", "13", "--iterations", "5000",
        "--db", db, "--out", str(out), "--json", cwd=out.parent,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    result = json.loads(proc.stdout)
    assert result["model"] == "H2-CySp-13-5000"
    assert result["optimizer"] == "adam" and result["n_train"] > 0 and result["n_test"] > 0
    assert len(result["training_sha256"]) == 64
    test = result["metrics"]["test"]
    assert {"mse", "apd", "rpd", "ad_deg", "activation_head", "activation_margin"} <= set(test)
    return out


def test_train_then_predict_round_trip(tmp_path: Path, model: Path) -> None:
    proc = run("predict", "--model", str(model), "--object", "C22", "--height", "2.5", "--json",
               cwd=tmp_path)  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    got = json.loads(proc.stdout)
    h2 = load_profile("H2")
    assert list(got["motors"]) == h2.motor_names
    assert got["model"] == "H2-CySp-13-5000" and got["height_in"] == 2.5
    assert set(got["active"]) <= set(h2.motor_names) and "T1" in got["active"]
    for m in h2.motors:
        assert m.min_deg <= got["motors"][m.name] <= m.max_deg

    # the same object given by its sizes predicts the same angles
    c22 = catalog_object("C22")
    proc = run("predict", "--model", str(model), "--shape", "cylinder", "--diameter",
               f"{c22.diameter_in}in", "--length", f"{c22.length_in}", "--height", "63.5mm",
               "--json", cwd=tmp_path)  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    by_size = json.loads(proc.stdout)
    assert by_size["motors"] == pytest.approx(got["motors"], abs=0.01)

    rows = tmp_path / "rows.csv"
    rows.write_text("object,shape,diameter,length,height\nC22,,,,2.5\n,sphere,2.25in,,1.5\n")
    proc = run("predict", "--model", str(model), "--csv", str(rows), "--json", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    many = json.loads(proc.stdout)["predictions"]
    assert len(many) == 2 and many[0]["motors"] == got["motors"]
    proc = run("predict", "--model", str(model), "--object", "C22", "--height", "2.5",
               cwd=tmp_path)  # fmt: skip
    assert proc.returncode == 0 and "H2-CySp-13-5000" in proc.stdout

    # Without --height, predict aims where grasp does for the same object (2.5 in).
    proc = run("predict", "--model", str(model), "--object", "C22", "--json", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    default = json.loads(proc.stdout)
    assert default["height_in"] == 2.5 and default["motors"] == got["motors"]
    proc = run("predict", "--model", str(model), "--csv", str(rows), "--height", "2.5",
               cwd=tmp_path)  # fmt: skip
    assert proc.returncode == 2 and "not both" in proc.stderr


def test_sweep_json_cv_and_plots(tmp_path: Path, db: str) -> None:
    plots = tmp_path / "plots"
    proc = run("sweep", "--hand", "H2", "--kind", "CySp", "--hidden", "1-4",
               "--iterations", "100-400:100", "--db", db, "--cv", "--plots", str(plots),
               "--json", cwd=tmp_path)  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    got = json.loads(proc.stdout)
    archs = got["architectures"]
    assert len(archs) == 16
    for key in ("kind", "hidden", "iterations", "test_mse", "test_apd", "test_ad_deg",
                "cv_ad_deg"):  # fmt: skip
        assert key in archs[0]
    assert got["ranked_by"] == "cv_ad_deg"
    assert [a["cv_ad_deg"] for a in archs] == sorted(a["cv_ad_deg"] for a in archs)
    assert got["cv_folds"] == len(set(r.object_id for r in GraspStore(db).grasps(hand="H2")))
    assert sorted(p.name for p in plots.iterdir()) == sorted(
        ["H2-CySp-sweep.png", f"{got['best']['name']}-motor-errors.png"]
    )
    for p in plots.iterdir():
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # Without --cv: ranked on the source's test split, table for people.
    proc = run("sweep", "--hand", "H2", "--hidden", "2-3", "--iterations", "200",
               "--db", db, "--top", "1", cwd=tmp_path)  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert "H2-CySp-" in proc.stdout and "cv" not in proc.stdout.lower().split("sweep")[0]


def test_a_sweep_too_large_for_memory_is_one_line(tmp_path: Path, db: str) -> None:
    """--iterations 1-1000000:1 is allowed by the parser, and ended in numpy's traceback
    'Unable to allocate 93.0 GiB' (a smaller one in the kernel's OOM kill)."""
    proc = run("sweep", "--hand", "H2", "--db", db, "--hidden", "1-15", "--iterations",
               "1-1000000:1", "--plots", str(tmp_path / "p"), cwd=tmp_path)  # fmt: skip
    one_line_error(proc, "1000000 iteration checkpoint(s)", "GiB", "larger STEP")
    assert not (tmp_path / "p").exists()
    proc = run("sweep", "--hand", "H2", "--db", db, "--hidden", "1-256", "--iterations",
               "200-5000:200", "--cv", cwd=tmp_path)  # fmt: skip
    one_line_error(proc, "x 29 fold(s)", "leave out --cv")


def test_a_refused_sweep_makes_no_plots_directory(tmp_path: Path, db: str) -> None:
    """--plots made its directory before the store was read: a sweep refused for its data
    (here: no grasps of H1) left an empty directory behind."""
    plots = tmp_path / "figures"
    proc = run("sweep", "--hand", "H1", "--db", db, "--hidden", "2", "--iterations", "100",
               "--plots", str(plots), cwd=tmp_path)  # fmt: skip
    one_line_error(proc, "holds no grasps of hand H1")
    assert not plots.exists()
    proc = run("sweep", "--hand", "H2", "--db", db, "--hidden", "2", "--iterations", "100",
               "--plots", str(tmp_path / "no" / "such"), cwd=tmp_path)  # fmt: skip
    one_line_error(proc, "does not exist")


def test_a_plots_directory_under_a_file_says_it_is_a_file(tmp_path: Path, db: str) -> None:
    """--plots m.pt/figures, m.pt a file: it said "directory 'm.pt' does not exist", though it
    does, as a file (as outfiles.check_output_path says for a file's output)."""
    (tmp_path / "m.pt").write_bytes(b"")
    plots = str(tmp_path / "m.pt" / "figures")
    proc = run("sweep", "--hand", "H2", "--db", db, "--hidden", "2", "--iterations", "100",
               "--plots", plots, cwd=tmp_path)  # fmt: skip
    one_line_error(proc, f"--plots {plots!r}: {str(tmp_path / 'm.pt')!r} is a file, not a dir")


@pytest.mark.parametrize("blank", ["", " "])
def test_a_blank_plots_directory_is_refused(tmp_path: Path, db: str, blank: str) -> None:
    """--plots '' (an unset shell variable) is Path('.'): the figures were written into the
    working directory without a word (and --plots ' ' made a directory named ' ')."""
    proc = run("sweep", "--hand", "H2", "--db", db, "--hidden", "2", "--iterations", "100",
               "--plots", blank, cwd=tmp_path)  # fmt: skip
    one_line_error(proc, f"--plots {blank!r} is empty", "give a directory")
    assert not list(tmp_path.glob("*.png"))
    assert not (tmp_path / " ").exists()


@pytest.mark.parametrize(
    "option, value, words",
    [
        ("--hidden", "15-1", ["--hidden '15-1'", "backwards"]),
        ("--hidden", "0-5", ["--hidden '0-5'", "within 1..256"]),
        ("--hidden", "a-b", ["--hidden 'a-b'", "START-STOP"]),
        ("--iterations", "200-5000:0", ["step must be 1 or more"]),
        ("--iterations", "300-5000:200", ["multiples of STEP 200"]),
        ("--hidden", "1-15:4", ["STOP - START is not a multiple of STEP 4"]),
        ("--iterations", "200-5000", ["needs a step"]),
        ("--by", "speed", ["--by 'speed'"]),
    ],
)
def test_sweep_ranges_that_make_no_sense(tmp_path: Path, db: str, option, value, words) -> None:
    proc = run("sweep", "--hand", "H2", "--db", db, option, value, cwd=tmp_path)
    one_line_error(proc, *words)


def _small_store(path: Path, n: int, *, role: str = "train", hand: str | Path = "H2") -> str:
    h2 = load_profile(hand)
    with GraspStore(path) as store:
        for i in range(n):
            obj = catalog_object(["C1", "C2", "C3", "C4", "C6", "C7", "C8"][i % 7])
            store.add(
                GraspRecord(
                    hand=h2.name,
                    profile_digest=h2.digest,
                    object_id=obj.id,
                    shape=obj.shape,
                    length_m=obj.length_m,
                    diameter_m=obj.diameter_m,
                    height_in=(1.0, 1.5, 2.5, 3.5)[i % 4],
                    angles={m.name: m.rest_deg + 5.0 for m in h2.motors},
                    active=tuple(h2.motor_names),
                    role=role,  # type: ignore[arg-type]
                )
            )
    return str(path)


def test_grasps_imported_again_with_the_hand_in_another_case_are_not_trained_on_twice(
    tmp_path: Path,
) -> None:
    """The store lists and trains on a hand's grasps whatever the case of its name, but an
    import compared the name exactly: an export edited to hand 'h2' imported every grasp a
    second time, and train counted each twice (12 grasps trained as 24)."""
    import dataclasses

    db = _small_store(tmp_path / "s.sqlite", 12)
    exported = tmp_path / "grasps.csv"
    with GraspStore(Path(db)) as store:
        store.export_csv(exported)
    text = exported.read_text().replace(",H2,", ",h2,")
    assert text.count(",h2,") == 12
    (tmp_path / "lower.csv").write_text(text)
    with GraspStore(Path(db)) as store:
        assert store.import_csv(tmp_path / "lower.csv") == 0
        first = store.grasps()[0]
        assert store.same_grasp(dataclasses.replace(first, hand="h2", id=None)) == first.id
    out = tmp_path / "m.pt"
    proc = run("train", "--hand", "H2", "--db", db, "--iterations", "50", "--out", str(out),
               "--json", cwd=tmp_path)  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["n_train"] == 12


def test_a_test_object_under_another_case_of_its_id_cannot_join_the_training_set(
    tmp_path: Path,
) -> None:
    """Object ids match in any case everywhere but the store's objects table: C22's grasps
    imported as 'c22' with role train were a new object, so the held-out C22 was trained on
    (and a leave-one-object-out fold left it in)."""
    import dataclasses

    db = _small_store(tmp_path / "s.sqlite", 12)
    h2 = load_profile("H2")
    c22 = GraspRecord.of(h2, catalog_object("C22"), 2.5, {m.name: m.rest_deg for m in h2.motors},
                         [], role="test")  # fmt: skip
    with GraspStore(Path(db)) as store:
        store.add(c22)
        exported = tmp_path / "c22.csv"
        store.export_csv(exported, object_id="C22")
    text = exported.read_text().replace(",C22,", ",c22,").replace(",test,", ",train,")
    (tmp_path / "renamed.csv").write_text(text)
    proc = run("dataset", "import", "--db", db, "--csv", str(tmp_path / "renamed.csv"),
               cwd=tmp_path)  # fmt: skip
    one_line_error(proc, "object c22", "id spelled 'c22' (stored: 'C22'")
    with GraspStore(Path(db)) as store:
        assert len(store.grasps()) == 13
        with pytest.raises(HandctlError, match="id spelled 'c22'"):
            store.add(dataclasses.replace(c22, object_id="c22", height_in=1.5))
        # two spellings in one file are refused as well, before anything is written
        both = exported.read_text().splitlines()
        rows = [both[0], both[1].replace("C22", "U9"), both[1].replace("C22", "u9")]
        (tmp_path / "both.csv").write_text("\n".join(rows) + "\n")
        with pytest.raises(HandctlError, match="row 3: object u9 differs from row 2"):
            store.import_csv(tmp_path / "both.csv")
        assert len(store.grasps()) == 13


def test_a_model_of_a_real_hands_grasps_survives_tuning_the_simulator(tmp_path: Path) -> None:
    """A model records the profile digest it was trained for; tuning the simulator
    (solver_iterations) refused every model, though one learnt from a physical hand's
    grasps alone does not depend on it. Such a model records the hardware digest, as those
    grasps do; a model with any simulated grasp keeps the full digest and is refused."""
    import dataclasses

    from handctl.learn.network import load_model

    h2 = load_profile("H2")
    text = builtin_profiles()["H2"].read_text()
    tuned = tmp_path / "H2.toml"
    tuned.write_text(text.replace("solver_iterations = 100", "solver_iterations = 40"))
    sim_tuned = load_profile(tuned)
    for backend, kept in (("serial", True), ("sim", False)):
        src = _small_store(tmp_path / f"src-{backend}.sqlite", 8)
        db = tmp_path / f"{backend}.sqlite"
        with GraspStore(src, create=False) as store, GraspStore(db) as out:
            for r in store.grasps():
                # As the serial backend stores a grasp it taught (GraspRecord.of).
                again = GraspRecord.of(h2, catalog_object(r.object_id), r.height_in, r.angles,
                                  r.active, backend=backend)  # fmt: skip
                out.add(dataclasses.replace(again, role=r.role))
            # A simulated sphere's grasp is no cylinder network's data: it must not tie
            # the Cy model to the simulator (it did, counted among the hand's grasps).
            sphere = next(iter(store.grasps()))
            out.add(GraspRecord.of(h2, catalog_object("S2"), 2.5, sphere.angles,
                                   sphere.active, backend="sim"))  # fmt: skip
        path = tmp_path / f"{backend}.pt"
        proc = run("train", "--hand", "H2", "--kind", "Cy", "--hidden", "3", "--iterations",
                   "200", "--db", str(db), "--out", str(path), cwd=tmp_path)  # fmt: skip
        assert proc.returncode == 0, proc.stderr
        digest = h2.hardware_digest if kept else h2.digest
        assert load_model(path, h2).profile_digest == digest
        if kept:
            assert load_model(path, sim_tuned).hand == "H2"
        else:
            with pytest.raises(HandctlError, match="another version of profile H2"):
                load_model(path, sim_tuned)


def test_train_says_which_grasps_no_split_uses(tmp_path: Path) -> None:
    """Grasps of a user's own object (role custom) are in neither the training nor the test
    split; train said nothing about them, so a user's taught grasps vanished silently."""
    import dataclasses

    db = _small_store(tmp_path / "mixed.sqlite", 12)
    with GraspStore(Path(db)) as store:
        base = store.grasps()[0]
        for h in (1.0, 2.0, 3.0):
            store.add(dataclasses.replace(base, id=None, object_id="MUG1", height_in=h,
                                          role="custom", created_at=""))  # fmt: skip
    out = tmp_path / "m.pt"
    proc = run("train", "--hand", "H2", "--db", db, "--iterations", "50", "--out", str(out),
               "--json", cwd=tmp_path)  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["n_train"] == 12
    note = " ".join(proc.stderr.split())
    assert "3 CySp grasp(s)" in note and "have role custom and are not used" in note, note


def test_train_json_keeps_its_test_metrics_key_without_test_grasps(tmp_path: Path) -> None:
    """docs/network.md gives train --json's metrics as {"train", "test"}; a store without
    test grasps left "test" out, so a script reading it failed with a KeyError."""
    db = _small_store(tmp_path / "s.sqlite", 12)
    proc = run("train", "--hand", "H2", "--db", db, "--iterations", "20", "--out",
               str(tmp_path / "m.pt"), "--json", cwd=tmp_path)  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    got = json.loads(proc.stdout)
    assert got["n_test"] == 0 and got["metrics"]["test"] is None
    assert got["metrics"]["train"]["n"] == 12


def test_empty_small_or_untested_data_sets_are_one_line(tmp_path: Path) -> None:
    out = tmp_path / "m.pt"
    proc = run("train", "--hand", "H2", "--db", str(tmp_path / "none.sqlite"), "--out", str(out),
               cwd=tmp_path)  # fmt: skip
    one_line_error(proc, "no grasp store")
    small = _small_store(tmp_path / "small.sqlite", 4)
    proc = run("train", "--hand", "H2", "--db", small, "--out", str(out), cwd=tmp_path)
    one_line_error(proc, "has 4 grasp(s); at least 6")
    proc = run("train", "--hand", "H1", "--db", small, "--out", str(out), cwd=tmp_path)
    one_line_error(proc, "holds no grasps of hand H1, only of H2 (4)")
    only_train = _small_store(tmp_path / "train.sqlite", 12)
    proc = run("sweep", "--hand", "H2", "--db", only_train, "--hidden", "2", "--iterations",
               "100", cwd=tmp_path)  # fmt: skip
    one_line_error(proc, "needs test grasps", f"none are in {only_train} ")
    # The sweep's too-small training set names the store, as train's does.
    proc = run("sweep", "--hand", "H2", "--db", small, "--hidden", "2", "--iterations", "100",
               cwd=tmp_path)  # fmt: skip
    one_line_error(proc, f"{small}: the training set (role train)", "has 4 grasp(s); at least 6")
    proc = run("train", "--hand", "H2", "--db", only_train, "--out", str(tmp_path / "m.txt"),
               cwd=tmp_path)  # fmt: skip
    one_line_error(proc, "--out", ".pt")
    for bad in (("--hidden", "0"), ("--iterations", "-5"), ("--kind", "Cyl"),
                ("--optimizer", "sgd")):  # fmt: skip
        proc = run("train", "--hand", "H2", "--db", only_train, "--out", str(out), *bad,
                   cwd=tmp_path)  # fmt: skip
        one_line_error(proc, bad[1])
    assert not out.exists()


@pytest.mark.parametrize("command", ["train", "sweep"])
def test_a_blank_optimizer_is_refused_not_the_default(
    tmp_path: Path, db: str, command: str
) -> None:
    """--optimizer '' was taken as no --optimizer: the kind's default trained, without a word."""
    out = tmp_path / "m.pt"
    extra = ["--out", str(out)] if command == "train" else []
    proc = run(command, "--hand", "H2", "--db", db, "--hidden", "2", "--iterations", "100",
               "--optimizer", "", *extra, cwd=tmp_path)  # fmt: skip
    one_line_error(proc, "unknown optimizer ''", "gd, adam")
    assert not out.exists()


@pytest.mark.parametrize(
    ("content", "reason"),
    [
        # a text file read as a legacy pickle said "(174812789)", an empty one "(EOFError)"
        (b"junk\n", "(not a torch file)"),
        (b"", "(an empty file)"),
    ],
)
def test_predict_says_why_a_text_or_empty_model_file_is_unreadable(
    tmp_path: Path, content: bytes, reason: str
) -> None:
    bad = tmp_path / "bad.pt"
    bad.write_bytes(content)
    proc = run("predict", "--model", str(bad), "--object", "C22", "--height", "2.5",
               cwd=tmp_path)  # fmt: skip
    one_line_error(proc, f"model file '{bad}' is not a readable handctl model {reason}")


def test_predict_refuses_bad_models_and_objects(tmp_path: Path, model: Path) -> None:
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"\x00garbage")
    proc = run("predict", "--model", str(bad), "--object", "C22", "--height", "2.5",
               cwd=tmp_path)  # fmt: skip
    one_line_error(proc, "not a readable handctl model")
    proc = run("predict", "--model", str(model), "--hand", "H1", "--object", "C22",
               "--height", "2.5", cwd=tmp_path)  # fmt: skip
    one_line_error(proc, "trained for hand H2, not H1")
    proc = run("predict", "--model", str(model), "--shape", "cylinder", "--diameter", "4.2in",
               "--length", "5in", "--height", "2.5", cwd=tmp_path)  # fmt: skip
    one_line_error(proc, "exceeds H2's largest graspable")
    proc = run("predict", "--model", str(model), "--object", "C22", "--height", "9",
               cwd=tmp_path)  # fmt: skip
    one_line_error(proc, "height 9.00 in")
    rows = tmp_path / "rows.csv"
    rows.write_text("object,height\nC22,2.5\nNOPE,2.5\n")
    proc = run("predict", "--model", str(model), "--csv", str(rows), cwd=tmp_path)
    one_line_error(proc, "row 3", "unknown object 'NOPE'", "or give shape, diameter and length")
    proc = run("predict", "--model", str(model), "--object", "NOPE", "--height", "2.5",
               cwd=tmp_path)  # fmt: skip
    one_line_error(proc, "unknown object 'NOPE'", "or give --shape/--mesh with sizes")
    # predict had no --mesh, though grasp --model takes one (and the message above named it)
    cube = tmp_path / "cube.obj"
    corners = [(x, y, z) for x in (-0.03, 0.03) for y in (-0.03, 0.03) for z in (-0.03, 0.03)]
    faces = [(1, 3, 4, 2), (5, 6, 8, 7), (1, 2, 6, 5), (3, 7, 8, 4), (1, 5, 7, 3), (2, 4, 8, 6)]
    cube.write_text("".join(f"v {x} {y} {z}\n" for x, y, z in corners)
                    + "".join("f " + " ".join(map(str, f)) + "\n" for f in faces))  # fmt: skip
    proc = run("predict", "--model", str(model), "--mesh", str(cube), "--height", "2.5",
               "--json", cwd=tmp_path)  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    got = json.loads(proc.stdout)
    assert got["object"] == "cube" and got["shape"] == "mesh"
    assert got["inputs"]["G_r"] == pytest.approx(0.06 / 0.0254 / 3.7, abs=1e-3)  # 60 mm / D_h


def test_predict_refuses_a_blank_height_or_csv(tmp_path: Path) -> None:
    """--height '' predicted at the default 2.5 in (grasp refuses it), and --csv '' said
    "--csv '' is a directory": Path('') is the working directory. Both are checked before
    the model is read, so no model is needed here."""
    model = str(tmp_path / "none.pt")
    proc = run("predict", "--model", model, "--object", "C22", "--height", "", cwd=tmp_path)
    one_line_error(proc, "height '' is not a length")
    proc = run("predict", "--model", model, "--csv", "", cwd=tmp_path)
    one_line_error(proc, "--csv '' is empty", "CSV file")


def test_torch_stays_out_of_help_and_light_commands(tmp_path: Path) -> None:
    code = (
        "import sys, io, contextlib\n"
        "from handctl.cli.app import main\n"
        "for argv in (['--help'], ['train', '--help'], ['sweep', '--help'],"
        " ['predict', '--help'], ['objects', 'list']):\n"
        "    sys.argv = ['handctl', *argv]\n"
        "    with contextlib.redirect_stdout(io.StringIO()):\n"
        "        try:\n"
        "            main()\n"
        "        except SystemExit:\n"
        "            pass\n"
        "print('torch' in sys.modules)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_a_seed_torch_cannot_take_is_one_line(tmp_path: Path) -> None:
    """torch's generators take seeds below 2**64 and the activation head uses seed + 1: a
    larger --seed ended in 'Overflow when unpacking long long', a traceback after training."""
    db = _small_store(tmp_path / "s.sqlite", 12)
    out = tmp_path / "m.pt"
    for seed in (str(2**64 - 1), str(10**20)):
        proc = run("train", "--hand", "H2", "--db", db, "--iterations", "20", "--seed", seed,
                   "--out", str(out), cwd=tmp_path)  # fmt: skip
        one_line_error(proc, f"--seed {seed}", "0..")
        proc = run("sweep", "--hand", "H2", "--db", db, "--hidden", "2", "--iterations", "20",
                   "--seed", seed, cwd=tmp_path)  # fmt: skip
        one_line_error(proc, f"--seed {seed}", "0..")
    assert not out.exists()
    proc = run("train", "--hand", "H2", "--db", db, "--iterations", "20", "--seed",
               str(2**64 - 2), "--out", str(out), "--json", cwd=tmp_path)  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["seed"] == 2**64 - 2 and out.exists()


def test_predict_refuses_a_model_whose_inputs_are_not_its_kinds(tmp_path: Path) -> None:
    """A model file whose meta names other inputs than its kind takes was loaded, and predict
    then ended in a traceback ('zip() argument 2 is longer than argument 1') or, with three
    other names, predicted from inputs the weights were not fitted to."""
    import torch

    db = _small_store(tmp_path / "s.sqlite", 12)
    good = tmp_path / "good.pt"
    proc = run("train", "--hand", "H2", "--db", db, "--iterations", "20", "--out", str(good),
               cwd=tmp_path)  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    for inputs in (["L_r"], ["L_in", "D_in", "H_in"]):
        state = torch.load(good, weights_only=True)
        state["meta"]["inputs"] = inputs
        bad = tmp_path / "bad.pt"
        torch.save(state, bad)
        proc = run("predict", "--model", str(bad), "--object", "C22", "--height", "2.5",
                   "--json", cwd=tmp_path)  # fmt: skip
        one_line_error(proc, "damaged handctl model", f"inputs {', '.join(inputs)}", "L_r")
        assert proc.stdout == ""


def test_predict_without_hand_names_hand_when_the_models_hand_is_a_profile_file(
    tmp_path: Path,
) -> None:
    """predict --model of a hand given as a profile file, without --hand, said "unknown
    hand 'lab-h1'" though the command named no hand; it now says to give the file."""
    profile = tmp_path / "lab.toml"
    profile.write_text('extends = "H1"\nname = "lab-h1"\n')
    db = _small_store(tmp_path / "s.sqlite", 12, hand=profile)
    model = tmp_path / "m.pt"
    proc = run("train", "--hand", str(profile), "--db", db, "--iterations", "20",
               "--out", str(model), cwd=tmp_path)  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    args = ("predict", "--model", str(model), "--object", "C1", "--height", "2.5", "--json")
    proc = run(*args, cwd=tmp_path)
    one_line_error(proc, "hand lab-h1", "not a built-in profile", "--hand")
    assert proc.stdout == ""
    proc = run(*args, "--hand", str(profile), cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    got = json.loads(proc.stdout)
    assert got["hand"] == "lab-h1" and list(got["motors"]) == ["T", "I", "M", "R", "P"]


def test_the_docs_list_every_train_and_sweep_json_key(tmp_path: Path, db: str) -> None:
    """docs/network.md listed 10 of sweep --json's 17 keys and none of train --json's."""
    import re

    doc = (Path(__file__).resolve().parents[1] / "docs" / "network.md").read_text()
    documented = set(re.findall(r'"(\w+)"', doc))
    proc = run("train", "--hand", "H2", "--db", db, "--iterations", "10", "--out", "m.pt",
               "--json", cwd=tmp_path)  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    trained = json.loads(proc.stdout)
    keys = {*trained, *trained["metrics"], *trained["metrics"]["test"]}
    proc = run("sweep", "--hand", "H2", "--db", db, "--hidden", "2", "--iterations", "10",
               "--json", cwd=tmp_path)  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    swept = json.loads(proc.stdout)
    keys |= {*swept, *swept["architectures"][0]}
    assert sorted(keys - documented) == []


def test_train_on_a_store_of_another_hand_names_the_hands_it_holds(tmp_path: Path) -> None:
    """It said "0 grasp(s); at least 6 are needed ... generate more", as if the store were
    empty, when it held 12 grasps of a lab's own hand."""
    profile = tmp_path / "lab.toml"
    profile.write_text('extends = "H1"\nname = "lab-h1"\n')
    db = _small_store(tmp_path / "s.sqlite", 12, hand=profile)
    for command in ("train", "sweep"):
        argv = [command, "--hand", "H1", "--db", db, "--iterations", "20"]
        proc = run(*argv, *(["--out", "m.pt"] if command == "train" else []), cwd=tmp_path)
        one_line_error(proc, f"{db} holds no grasps of hand H1, only of lab-h1 (12); give --hand")
    assert not (tmp_path / "m.pt").exists()


def test_grasp_model_takes_the_models_hand_as_predict_does(tmp_path: Path) -> None:
    """grasp --model of an H1 model without --hand was refused as 'trained for hand H1,
    not H2' (the default hand), though predict takes the model's hand by itself."""
    db = _small_store(tmp_path / "s.sqlite", 12, hand="H1")
    model = tmp_path / "m.pt"
    proc = run("train", "--hand", "H1", "--db", db, "--iterations", "20", "--out", str(model),
               cwd=tmp_path)  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    args = ("grasp", "--model", str(model), "--object", "C22", "--height", "2.5")
    proc = run(*args, "--hold", "0", "--json", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    got = json.loads(proc.stdout)
    assert got["hand"] == "H1" and list(got["motors"]) == ["T", "I", "M", "R", "P"]
    proc = run(*args, "--hand", "H2", cwd=tmp_path)  # a --hand given is still checked
    one_line_error(proc, "trained for hand H1, not H2")


def test_predict_csv_row_without_its_height_is_one_line(tmp_path: Path, model: Path) -> None:
    """A row shorter than the header (no height cell) was a KeyError traceback."""
    for name, text in (("short", "object,height\nC22\n"), ("blank", "object,height\nC22,\n")):
        rows = tmp_path / f"{name}.csv"
        rows.write_text(text)
        proc = run("predict", "--model", str(model), "--csv", str(rows), cwd=tmp_path)
        one_line_error(proc, f"{name}.csv row 2: no height")


def test_predict_csv_as_a_spreadsheet_saves_it(tmp_path: Path) -> None:
    """A spreadsheet's CSV (a byte-order mark, ';' between columns and decimal commas, or
    tabs) was refused as having no height column, and a row with a cell more than its
    header ended in a traceback."""
    db = _small_store(tmp_path / "s.sqlite", 12)
    model = tmp_path / "m.pt"
    proc = run("train", "--hand", "H2", "--db", db, "--iterations", "50", "--out", str(model),
               cwd=tmp_path)  # fmt: skip
    assert proc.returncode == 0, proc.stderr

    def predict(name: str, data: bytes) -> subprocess.CompletedProcess[str]:
        (tmp_path / name).write_bytes(data)
        return run("predict", "--model", str(model), "--csv", name, "--json", cwd=tmp_path)

    plain = predict("plain.csv", b"shape,diameter,length,height\ncylinder,2.03,7.76,1.5\n"
                    b"sphere,74.5mm,,2.5\n")  # fmt: skip
    assert plain.returncode == 0, plain.stderr
    want = json.loads(plain.stdout)["predictions"]
    assert [p["height_in"] for p in want] == [1.5, 2.5]
    for name, data in (
        ("bom.csv", b"\xef\xbb\xbfshape,diameter,length,height\r\ncylinder,2.03,7.76,1.5\r\n"
                    b"sphere,74.5mm,,2.5\r\n"),
        ("semi.csv", b"\xef\xbb\xbfShape;Diameter;Length;Height\r\ncylinder;2,03;7,76;1,5\r\n"
                     b"\r\nsphere;74,5mm;;2,5\r\n"),
        ("tab.csv", b"shape\tdiameter\tlength\theight\ncylinder\t2,03\t7,76\t1,5\n"
                    b"sphere\t74,5mm\t\t2,5\n"),
    ):  # fmt: skip
        proc = predict(name, data)
        assert proc.returncode == 0, (name, proc.stderr)
        assert json.loads(proc.stdout)["predictions"] == want, name
    proc = predict("extra.csv", b"object,height\nC22,2.5\nC22,2,5\n")
    one_line_error(proc, "row 3", "3 cells, the header has 2", "decimal comma")
    assert proc.stdout == ""


def test_predict_and_grasp_say_when_the_model_extrapolates(tmp_path: Path) -> None:
    """An object or height outside what the model was trained on was predicted as
    confidently as a training object, with no word that the network extrapolates there."""
    db = _small_store(tmp_path / "s.sqlite", 12)  # C1..C8 at 1 to 3.5 in
    model = tmp_path / "m.pt"
    proc = run("train", "--hand", "H2", "--db", db, "--iterations", "50", "--out", str(model),
               cwd=tmp_path)  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    inside = run("predict", "--model", str(model), "--object", "C1", "--height", "2.5",
                 "--json", cwd=tmp_path)  # fmt: skip
    assert inside.returncode == 0, inside.stderr
    assert json.loads(inside.stdout)["outside_training"] == [] and inside.stderr == ""
    out = run("predict", "--model", str(model), "--object", "C1", "--height", "5",
              "--json", cwd=tmp_path)  # fmt: skip
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout)["outside_training"] == ["H_in"]
    warning = " ".join(out.stderr.split())
    assert "extrapolates" in warning and "H_in 5 not in 1..3.5" in warning, warning
    rows = tmp_path / "rows.csv"
    rows.write_text("object,height\nC1,2.5\nC2,0.5\n")
    many = run("predict", "--model", str(model), "--csv", str(rows), "--json", cwd=tmp_path)
    assert many.returncode == 0, many.stderr
    got = json.loads(many.stdout)["predictions"]
    assert [p["outside_training"] for p in got] == [[], ["H_in"]]
    assert "1 of 2 prediction(s)" in " ".join(many.stderr.split())
    grasp = run("grasp", "--model", str(model), "--object", "C1", "--height", "5", "--hold",
                "0", "--json", cwd=tmp_path)  # fmt: skip
    assert grasp.returncode == 0, grasp.stderr
    assert "H_in 5 not in 1..3.5" in " ".join(grasp.stderr.split())
    # A modality session's grasps (teach --model, glove grasp --model) were not warned of.
    from handctl.learn.predictor import Predictor
    from handctl.objects import resolve_object

    warned: list[str] = []
    predict = Predictor.load(model, load_profile("H2")).for_modality(warned.append)
    angles, _ = predict(resolve_object("C1"), 2.5)
    assert warned == [] and set(angles) == set(load_profile("H2").motor_names)
    predict(resolve_object("C1"), 5.0)
    assert len(warned) == 1 and "C1 at 5 in lies outside" in warned[0], warned
    assert "H_in 5 not in 1..3.5" in warned[0]


def test_train_shows_progress_and_ctrl_c_keeps_the_old_model(tmp_path: Path) -> None:
    """train showed nothing at all until it ended, however many iterations it was given;
    Ctrl-C half-way must leave the model file it would have replaced as it was."""
    import os

    import pexpect

    db = _small_store(tmp_path / "s.sqlite", 12)
    out = tmp_path / "m.pt"
    out.write_bytes(b"the old model")
    env = {k: v for k, v in os.environ.items() if k != "HANDCTL_DEBUG"}
    env.update(TERM="xterm-256color", HANDCTL_DATA_DIR=str(tmp_path / "data"))
    child = pexpect.spawn(
        sys.executable,
        ["-m", "handctl", "train", "--hand", "H2", "--db", db, "--iterations", "1000000",
         "--out", str(out)],
        env=env, cwd=str(tmp_path), encoding="utf-8", dimensions=(30, 130), timeout=120,
    )  # fmt: skip
    child.expect(r"training H2-CySp-13-1000000")
    child.expect(r"\b([1-9]|[1-4][0-9])%")  # the bar moves, long before the end
    child.sendintr()
    child.expect(pexpect.EOF)
    child.close()
    assert child.exitstatus == 130 or child.signalstatus is not None, child.before
    assert out.read_bytes() == b"the old model"
    assert not [p.name for p in tmp_path.iterdir() if p.name.startswith(".m.pt")]  # no temp
