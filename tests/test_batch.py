"""Batch plans and runs: validation, resume, the two controllers from stored results, report.

One small plan runs once per module (C22 at 2.5 in; scripted targets that leave the index and
middle short of the object, and the simulated operator's pattern; open-loop and event-based;
half-second hold), first cut short after two trials, then resumed; the other tests read its
results file.
"""

from __future__ import annotations

import json
import sqlite3
import subprocess
import time
from pathlib import Path

import pytest

from handctl.errors import HandctlError
from handctl.experiments.plan import PlanError, load_plan
from handctl.experiments.results import ResultStore
from handctl.experiments.runner import run_batch
from handctl.profile import load_profile
from tests.cli import python_at_once, sqlite_write_lock_held, start
from tests.cli import run as cli
from tests.media import make_read_only

SMALL_PLAN = """
[plan]
name = "small"
hand = "H2"
heights_in = [2.5]
controllers = ["open-loop", "event"]
hold_s = 0.5
seed = 3

[[predictor]]
name = "short"
# The thumb closes as taught; I and M stop well before the can (a short prediction, the
# source's undergrasp: index predictions under about 37 degrees never touched).
angles = { T1 = 138, T3 = 8, T4 = 40, I = 20, M = 25 }

[[predictor]]
name = "oracle"
model = "oracle"

[[object]]
id = "C22"
"""


def _write(tmp: Path, text: str, name: str = "plan.toml") -> Path:
    path = tmp / name
    path.write_text(text)
    return path


# -- plan validation -------------------------------------------------------------------------
BAD_PLANS = [
    ('[plan]\nname = "x"\n', "key plan.hand: missing"),
    (SMALL_PLAN.replace("seed = 3", "seed = 3\nspeed = 2"), "key plan.speed: unknown key"),
    (SMALL_PLAN.replace("[2.5]", "[2.5, 9.0]"), "key plan.heights_in[2]"),
    (SMALL_PLAN.replace("[2.5]", "[2.5, 2.5]"), "listed twice"),
    # one trial key for both: the second was never stored, and no resume ever completed
    (SMALL_PLAN.replace("[2.5]", "[2.5, 2.5000001]"), "key plan.heights_in[2]: height 2.5000001"),
    (SMALL_PLAN.replace('"event"]', '"fuzzy"]'), "key plan.controllers[2]: unknown controller"),
    (SMALL_PLAN.replace('id = "C22"', 'id = "C999"'), "key object[1].id: unknown object"),
    # the way to a custom object is the plan's, not a command line's --shape/--mesh
    (SMALL_PLAN.replace('id = "C22"', 'id = "C999"'), "or add shape = ... (or mesh = ...)"),
    (SMALL_PLAN.replace('hand = "H2"', 'hand = "H7"'), "key plan.hand: unknown hand"),
    (SMALL_PLAN.replace("I = 20", "Q = 20"), "key predictor[1].angles.Q: unknown motor"),
    (SMALL_PLAN.replace("I = 20", "I = 400"), "key predictor[1].angles: angle 400"),
    # TOML keys are case-sensitive, motor names not: the last of the two was kept silently.
    (
        SMALL_PLAN.replace("I = 20", "I = 20, i = 30"),
        "key predictor[1].angles.i: motor I is given twice (as 'I' and 'i'); give it once",
    ),
    # mass_kg = 50 was refused, mass = "50kg" taken.
    (
        SMALL_PLAN.replace('id = "C22"', 'id = "C22"\nmass = "50kg"'),
        "key object[1].mass: mass '50kg' is 50 kg; allowed: 0 < kg <= 20",
    ),
    (SMALL_PLAN.replace('model = "oracle"', 'model = "nets/missing.pt"'), "predictor[2].model"),
    (
        SMALL_PLAN.replace('model = "oracle"', 'kind = "CySp"\nhidden = 5'),
        "key predictor[2].iterations: missing",
    ),
    (SMALL_PLAN.replace('model = "oracle"', 'kind = "Cz"\nhidden = 5\niterations = 9'), "kind"),
    (SMALL_PLAN.replace("hold_s = 0.5", "hold_s = -1"), "key plan.hold_s"),
    # a negative seed once ended the run in a worker's traceback, results file created
    (SMALL_PLAN.replace("seed = 3", "seed = -1"), "key plan.seed: Input should be greater"),
    (
        SMALL_PLAN.replace(
            'model = "oracle"', 'kind = "CySp"\nhidden = 5\niterations = 9\nseed = -2'
        ),
        "key predictor[2].seed",
    ),
    # torch takes seeds below 2**64: a larger one ended the run in a worker's traceback
    (
        SMALL_PLAN.replace(
            'model = "oracle"', f'kind = "CySp"\nhidden = 5\niterations = 9\nseed = {2**64}'
        ),
        "key predictor[2].seed: Input should be less than or equal to 18446744073709551614",
    ),
    (SMALL_PLAN.replace('name = "oracle"', 'name = "short"'), "predictor[2].name"),
    # Names of spaces passed min_length (the plan "  " wrote batch.sqlite).
    (SMALL_PLAN.replace('name = "small"', 'name = "   "'), "key plan.name: must not be blank"),
    (SMALL_PLAN.replace('name = "oracle"', 'name = " "'), "key predictor[2].name: must not be"),
    (SMALL_PLAN.replace('id = "C22"', 'id = "  "'), "key object[1].id: must not be blank"),
    (
        SMALL_PLAN + '\n[[object]]\nid = "cup"\nshape = "mesh"\nmesh = "meshes/none.obj"\n',
        "key object[2].mesh",
    ),
    # Keys a predictor's source does not read were silently ignored.
    (
        SMALL_PLAN.replace('model = "oracle"', 'model = "oracle"\nseed = 4'),
        "key predictor[2].seed: model = 'oracle' does not use 'seed'; it takes: name, model",
    ),
    (
        SMALL_PLAN.replace("M = 25 }", 'M = 25 }\nactivation = "margin"'),
        "key predictor[1].activation: scripted angles does not use 'activation'",
    ),
    ("[plan\n", "not valid TOML"),
    # A misspelt required key was reported as the right key missing, naming neither the
    # misspelling nor what the table takes.
    (
        SMALL_PLAN.replace("controllers =", "controlers ="),
        "key plan.controlers: unknown key (did you mean 'controllers'?); allowed: name, hand,",
    ),
    # Lax coercion read a height of `true` as 1 inch, `seed = true` as 1, "yes" as true.
    (SMALL_PLAN.replace("[2.5]", "[true]"), "key plan.heights_in[1]: Input should be a valid"),
    (SMALL_PLAN.replace("seed = 3", "seed = true"), "key plan.seed: Input should be a valid"),
    (
        SMALL_PLAN.replace("seed = 3", 'seed = 3\nsnapshots = "yes"'),
        "key plan.snapshots: Input should be a valid boolean (got 'yes')",
    ),
    (
        SMALL_PLAN.replace("[[object]]", "[[objects]]"),
        "key objects: unknown key (did you mean 'object'?); allowed: plan, backend,",
    ),
    # '|' joins a trial key's parts: names holding it could give two trials one key.
    (
        SMALL_PLAN.replace('name = "short"', 'name = "short|event|x"'),
        "key predictor[1].name: predictor name 'short|event|x' holds '|', which separates",
    ),
    (
        SMALL_PLAN.replace(
            'id = "C22"', 'id = "can|2"\nshape = "cylinder"\ndiameter = 2\nlength = 4'
        ),
        "key object[1].id: object id 'can|2' holds '|'",
    ),
    (
        SMALL_PLAN + '\n[[condition]]\nname = "a|b"\n',
        "key condition[1].name: condition name 'a|b' holds '|'",
    ),
]


def test_names_holding_the_key_separator_could_have_collided() -> None:
    """Why such names are refused: these two trials of one plan had one key, so the second
    was never run and the first was reported for both."""
    from handctl.experiments.trials import trial_key

    first = trial_key("C22", 2.5, "p|event|c", "event", "d", 0)
    second = trial_key("C22", 2.5, "p", "event", "c|event|d", 0)
    assert first == second
    # Names without it keep the keys results files already store (they resume as before).
    assert (
        trial_key("C22", 2.5, "oracle", "event", "nominal", 0) == "C22|2.5|oracle|event|nominal|0"
    )


@pytest.mark.parametrize(("text", "expected"), BAD_PLANS)
def test_bad_plans_name_the_key(tmp_path: Path, text: str, expected: str) -> None:
    with pytest.raises(PlanError) as err:
        load_plan(_write(tmp_path, text))
    message = str(err.value)
    assert expected in message
    assert "\n" not in message


def test_plan_paths_are_relative_to_the_plan_file(tmp_path: Path) -> None:
    from handctl.objects import MESH_DIR

    (tmp_path / "meshes").mkdir()
    (tmp_path / "meshes" / "fruit.obj").write_text((MESH_DIR / "UO1.obj").read_text())
    text = SMALL_PLAN + (
        '\n[[object]]\nid = "fruit"\nshape = "mesh"\nmesh = "meshes/fruit.obj"\n'
        'diameter = "3.1in"\nlength = "76mm"\nmass_kg = 0.12\n'
    )
    plan = load_plan(_write(tmp_path / "meshes", text, "../plan.toml"))
    fruit = plan.objects[1]
    assert fruit.mesh_path == (tmp_path / "meshes" / "fruit.obj").resolve()
    assert fruit.diameter_in == pytest.approx(3.1)
    assert fruit.length_m == pytest.approx(0.076)
    assert fruit.mass_kg == 0.12


def test_network_settings_beside_a_model_file_are_refused(tmp_path: Path) -> None:
    """optimizer (or seed, db) beside model = FILE trains nothing; it was silently ignored."""
    (tmp_path / "net.pt").write_bytes(b"")
    for extra in ('optimizer = "adam"', "seed = 7", 'db = "net.pt"'):
        text = SMALL_PLAN.replace('model = "oracle"', f'model = "net.pt"\n{extra}')
        with pytest.raises(PlanError) as err:
            load_plan(_write(tmp_path, text))
        name = extra.split()[0]
        assert str(err.value).endswith(
            f"key predictor[2].{name}: model = FILE does not use {name!r}; it takes: name, "
            "model, activation"
        )
    text = SMALL_PLAN.replace('model = "oracle"', 'model = "net.pt"\nactivation = "margin"')
    assert load_plan(_write(tmp_path, text)).predictors[1].activation == "margin"


def test_cli_negative_plan_seed_is_one_line_and_writes_nothing(tmp_path: Path) -> None:
    plan = _write(tmp_path, SMALL_PLAN.replace("seed = 3", "seed = -1"))
    proc = cli("batch", "run", str(plan), "--out", str(tmp_path / "r.sqlite"), cwd=tmp_path)
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1, proc.stderr
    assert "key plan.seed" in proc.stderr and not (tmp_path / "r.sqlite").exists()


def test_cli_bad_plan_is_one_line_and_exit_2(tmp_path: Path) -> None:
    plan = _write(tmp_path, SMALL_PLAN.replace("[2.5]", "[0]"))
    proc = cli("batch", "run", str(plan), "--out", str(tmp_path / "r.sqlite"), cwd=tmp_path)
    assert proc.returncode == 2
    assert proc.stderr.startswith("handctl: error: plan ")
    assert "plan.heights_in[1]" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "r.sqlite").exists()


def test_results_of_another_plan_are_refused(tmp_path: Path) -> None:
    with ResultStore(tmp_path / "r.sqlite") as store:
        store.claim("other", "H2", "0" * 64)
    plan = load_plan(_write(tmp_path, SMALL_PLAN))
    with pytest.raises(HandctlError, match="holds trials of plan 'other'"):
        run_batch(plan, tmp_path / "r.sqlite", workers=1)


def _h1_model(path: Path) -> Path:
    """A model file for hand H1 (a tiny network on made-up grasps: only its hand matters)."""
    import numpy as np

    from handctl.learn import network
    from handctl.learn.features import GraspArrays

    h1 = load_profile("H1")
    n, motors = 6, tuple(h1.motor_names)
    rng = np.random.default_rng(0)
    grasps = GraspArrays(
        kind="CySp", motors=motors, x=rng.uniform(0.2, 1.0, (n, 3)),
        y=rng.uniform(10, 80, (n, len(motors))), active=np.ones((n, len(motors)), bool),
        objects=tuple(f"o{i}" for i in range(n)), roles=("train",) * n, heights_in=(1.5,) * n,
    )  # fmt: skip
    return network.save_model(network.train_model(grasps, h1, hidden=2, iterations=5), path)


def test_a_hand_mismatch_names_the_plan_key_the_hand_comes_from_not_hand(tmp_path: Path) -> None:
    """A batch run takes no --hand, yet an H1 model in an H2 plan said "use --hand H1", and
    an H1 results file "holds hand 'H1', not 'H2'", neither naming the plan's [plan] hand."""
    _h1_model(tmp_path / "h1.pt")
    plan = _write(tmp_path, SMALL_PLAN.replace('model = "oracle"', 'model = "h1.pt"'))
    proc = cli("batch", "run", str(plan), "--out", str(tmp_path / "r.sqlite"), cwd=tmp_path)
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1, proc.stderr
    line = proc.stderr.strip()
    assert "key predictor[2].model: model H1-CySp-2-5 (" in line
    assert (
        "was trained for hand H1, but [plan] hand is H2; allowed: a model trained for H2 " in line
    )
    assert line.endswith('or [plan] hand = "H1"') and "--hand H1" not in line

    out = tmp_path / "h1.sqlite"
    with ResultStore(out) as store:
        store.claim("small", "H1", load_profile("H1").digest)
    plan = _write(tmp_path, SMALL_PLAN)
    proc = cli("batch", "run", str(plan), "--out", str(out), cwd=tmp_path)
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1, proc.stderr
    assert proc.stderr.strip() == (
        f"handctl: error: results file {str(out)!r} holds trials of hand 'H1', but the plan's "
        "[plan] hand is 'H2'; allowed: another --out for a new run, or a plan of that hand to "
        "resume this file"
    )


# -- one small run, cut short and resumed ----------------------------------------------------
@pytest.fixture(scope="module")
def small_run(tmp_path_factory: pytest.TempPathFactory) -> dict:
    tmp = tmp_path_factory.mktemp("batch")
    plan_path = _write(tmp, SMALL_PLAN)
    out = tmp / "small.sqlite"
    # --limit 0 prepares only: the object is taught into the file, no trial runs.
    prepared = cli(
        "batch", "run", str(plan_path), "--out", str(out), "--limit", "0", "--json", cwd=tmp
    )
    assert prepared.returncode == 0, prepared.stderr
    with ResultStore(out, create=False) as store:
        taught_after_prepare = set(store.taught())
        assert store.done_keys() == set()
    first = cli(
        "batch", "run", str(plan_path), "--out", str(out), "--limit", "2", "--json", cwd=tmp
    )
    assert first.returncode == 0, first.stderr
    with ResultStore(out, create=False) as store:
        keys_after_first = store.done_keys()
    second = cli("batch", "run", str(plan_path), "--out", str(out), "--json", cwd=tmp)
    assert second.returncode == 0, second.stderr
    return {
        "tmp": tmp,
        "plan": plan_path,
        "out": out,
        "first": json.loads(first.stdout),
        "second": json.loads(second.stdout),
        "keys_after_first": keys_after_first,
        "prepared": json.loads(prepared.stdout),
        "taught_after_prepare": taught_after_prepare,
    }


def test_interrupted_run_resumes_without_duplicates_or_losses(small_run: dict) -> None:
    first, second = small_run["first"], small_run["second"]
    prepared = small_run["prepared"]["run"]
    assert prepared["new_trials"] == 0 and not prepared["complete"]
    assert small_run["taught_after_prepare"] == {("C22", 2.5)}
    assert first["run"]["trials"] == 4
    assert first["run"]["new_trials"] == 2 and not first["run"]["complete"]
    assert len(small_run["keys_after_first"]) == 2
    assert second["run"]["resumed"] == 2 and second["run"]["new_trials"] == 2
    assert second["run"]["complete"]
    conn = sqlite3.connect(small_run["out"])
    keys = [k for (k,) in conn.execute("SELECT key FROM trials")]
    conn.close()
    assert len(keys) == len(set(keys)) == 4
    assert small_run["keys_after_first"] <= set(keys)
    expected = {
        f"C22|2.5|{p}|{c}|nominal|0" for p in ("short", "oracle") for c in ("open-loop", "event")
    }
    assert set(keys) == expected


def test_json_has_the_stable_keys(small_run: dict) -> None:
    data = small_run["second"]
    assert set(data) >= {"summary", "breakdown", "results"}
    for ctrl in ("open-loop", "event"):
        assert set(data["summary"][ctrl]) >= {
            "trials",
            "success_rate",
            "undergrasps",
            "faulty_activations",
        }
        assert data["summary"][ctrl]["trials"] == 2
    row = data["breakdown"][0]
    assert set(row) >= {"controller", "predictor", "height_in", "object", "success", "undergrasps"}
    # The trial's key and simulator seed, to rerun it alone with `handctl grasp --seed`.
    with ResultStore(small_run["out"], create=False) as store:
        seeds = {r["key"]: r["seed"] for r in store.rows()}
    assert {r["key"]: r["seed"] for r in data["breakdown"]} == seeds
    assert Path(data["results"]) == small_run["out"]


def test_a_plan_edited_under_its_name_is_refused_not_resumed(
    small_run: dict, tmp_path: Path
) -> None:
    """Trials stored under a plan's name once resumed whatever the plan had become: other
    angles, hold or seed, and the old verdicts were reported as the new plan's."""
    import shutil

    out = tmp_path / "small.sqlite"
    shutil.copy(small_run["out"], out)
    edits = [
        ("I = 20", "I = 30", "targets.I 20.0 -> 30.0"),
        ("hold_s = 0.5", "hold_s = 1.0", "hold_s 0.5 -> 1.0"),
        ("seed = 3", "seed = 4", "seed "),
    ]
    for old, new, expected in edits:
        plan = _write(tmp_path, SMALL_PLAN.replace(old, new))
        proc = cli("batch", "run", str(plan), "--out", str(out), cwd=tmp_path)
        assert proc.returncode == 2, proc.stderr
        assert proc.stderr.startswith("handctl: error: results file ")
        assert "run with other settings (" + expected in proc.stderr
        assert len(proc.stderr.strip().splitlines()) == 1
    with ResultStore(out, create=False) as store:
        assert store.count() == 4  # nothing added, nothing lost
    # The unchanged plan still resumes into the same file.
    same = cli("batch", "run", str(small_run["plan"]), "--out", str(out), "--json", cwd=tmp_path)
    assert same.returncode == 0, same.stderr
    assert json.loads(same.stdout)["run"]["resumed"] == 4


CAN = '\n[[object]]\nid = "can"\nshape = "cylinder"\ndiameter = "50mm"\nlength = "120mm"\n'


def test_a_pattern_taught_for_an_edited_object_is_refused_not_used(tmp_path: Path) -> None:
    """The oracle's targets come from the pattern taught into the results file for each
    object x height; an object edited under its id (here 50 mm -> 80 mm) whose trials were
    not stored yet ran on the pattern taught for the old one, without a word."""
    out = tmp_path / "small.sqlite"
    plan = _write(tmp_path, SMALL_PLAN + CAN)
    first = cli("batch", "run", str(plan), "--out", str(out), "--limit", "0", cwd=tmp_path)
    assert first.returncode == 0, first.stderr
    with ResultStore(out, create=False) as store:
        before = store.taught()
    assert set(before) == {("C22", 2.5), ("can", 2.5)}
    edited = _write(tmp_path, SMALL_PLAN + CAN.replace("50mm", "80mm"), "edited.toml")
    proc = cli("batch", "run", str(edited), "--out", str(out), "--limit", "0", cwd=tmp_path)
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.strip() == (
        f"handctl: error: results file {str(out)!r} holds the pattern taught for can at 2.5 "
        "in with other settings (object.diameter_m 0.05 -> 0.08): the plan changed since; "
        "give another --out for the changed plan"
    )
    with ResultStore(out, create=False) as store:
        assert store.taught() == before and store.count() == 0
    # The plan as it was still resumes into the file.
    same = cli("batch", "run", str(plan), "--out", str(out), "--limit", "0", cwd=tmp_path)
    assert same.returncode == 0, same.stderr


def test_an_edited_plan_is_refused_before_its_new_objects_are_taught_into_the_file(
    small_run: dict, tmp_path: Path
) -> None:
    """A plan edited under its name (another hold) with an object added taught that object
    into the results file, then was refused for the stored trials: written, and refused."""
    import shutil

    out = tmp_path / "small.sqlite"
    shutil.copy(small_run["out"], out)
    plan = _write(tmp_path, SMALL_PLAN.replace("hold_s = 0.5", "hold_s = 1.0") + CAN)
    proc = cli("batch", "run", str(plan), "--out", str(out), cwd=tmp_path)
    assert proc.returncode == 2, proc.stderr
    assert "run with other settings (hold_s 0.5 -> 1.0)" in proc.stderr
    with ResultStore(out, create=False) as store:
        assert set(store.taught()) == {("C22", 2.5)}
        assert store.count() == 4


def test_trials_a_plan_no_longer_has_are_counted_and_warned_of(
    small_run: dict, tmp_path: Path
) -> None:
    """A plan edited under its name to leave a predictor out resumed without a word; its
    summary left the old trials out while `batch report` kept reporting them."""
    import shutil

    out = tmp_path / "small.sqlite"
    shutil.copy(small_run["out"], out)
    start = SMALL_PLAN.index("[[predictor]]")
    end = SMALL_PLAN.index("[[predictor]]", start + 1)
    plan = _write(tmp_path, SMALL_PLAN[:start] + SMALL_PLAN[end:])
    proc = cli("batch", "run", str(plan), "--out", str(out), "--json", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    run = json.loads(proc.stdout)["run"]
    assert run["not_in_plan"] == 2 and run["resumed"] == 2 and run["new_trials"] == 0
    assert (
        f"handctl: warning: 2 trial(s) stored in {out} are not in the plan now (e.g. "
        "'C22|2.5|short|event|nominal|0'): this summary leaves them out, batch report and "
        "export include them; give another --out for an edited plan"
    ) in " ".join(proc.stderr.split())
    with ResultStore(out, create=False) as store:
        assert store.count() == 4  # kept
    assert small_run["second"]["run"]["not_in_plan"] == 0


def _wait_for_a_stored_trial(proc: subprocess.Popen[str], out: Path) -> None:
    """Wait (up to 120 s) until the ``batch run`` in ``proc`` has stored a trial in ``out``,
    or has ended; read-only, so the run's own writes are not disturbed."""
    deadline = time.monotonic() + 120
    stored = 0
    while stored < 1 and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.2)
        if out.exists():
            conn = sqlite3.connect(f"{out.as_uri()}?mode=ro", uri=True, timeout=5)
            try:
                stored = conn.execute("SELECT COUNT(*) FROM trials").fetchone()[0]
            except sqlite3.OperationalError:
                stored = 0
            conn.close()


def test_results_on_read_only_media_are_reported_and_exported(
    small_run: dict, read_only_dir: Path, tmp_path: Path
) -> None:
    """report and export opened the results file for writing (WAL, schema): a results file
    on read-only media or in another user's directory failed with 'unable to open database
    file'; a report or run into such a directory ended in a traceback or that same line."""
    import shutil

    shutil.copy(small_run["out"], read_only_dir / "small.sqlite")
    make_read_only(read_only_dir)
    results = read_only_dir / "small.sqlite"
    export = cli("batch", "export", str(results), "--csv", cwd=tmp_path)
    assert export.returncode == 0, export.stderr
    assert len(export.stdout.strip().splitlines()) == 1 + 4
    report = cli("batch", "report", str(results), "--out", str(tmp_path / "rep"), cwd=tmp_path)
    assert report.returncode == 0, report.stderr
    assert (tmp_path / "rep" / "report.md").is_file()

    into_ro = cli(
        "batch", "report", str(results), "--out", str(read_only_dir / "rep"), cwd=tmp_path
    )
    assert into_ro.returncode == 2 and "Traceback" not in into_ro.stderr
    assert "is not writable" in into_ro.stderr and len(into_ro.stderr.strip().splitlines()) == 1
    new = cli(
        "batch",
        "run",
        str(small_run["plan"]),
        "--out",
        str(read_only_dir / "new.sqlite"),
        cwd=tmp_path,
    )
    assert new.returncode == 2 and "is not writable" in new.stderr, new.stderr
    assert len(new.stderr.strip().splitlines()) == 1
    old = cli("batch", "run", str(small_run["plan"]), "--out", str(results), cwd=tmp_path)
    assert old.returncode == 2 and "is read-only" in old.stderr, old.stderr


def test_results_with_a_killed_runs_wal_on_read_only_media_are_refused_not_read_short(
    small_run: dict, read_only_dir: Path, tmp_path: Path
) -> None:
    """A run killed outright leaves its last commits in the -wal journal; on read-only media
    without the -shm index the file was read as immutable, which reads the file alone: the
    journal's trials were left out of the export without a word."""
    import os
    import shutil
    import signal
    import subprocess
    import sys

    shutil.copy(small_run["out"], tmp_path / "killed.sqlite")
    child = subprocess.Popen(
        [sys.executable, "-c", KILLED_WRITER, str(tmp_path / "killed.sqlite")],
        cwd=Path(__file__).resolve().parents[1],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert child.stdout is not None and child.stdout.readline().strip() == "stored"
    finally:
        os.kill(child.pid, signal.SIGKILL)
        child.wait(timeout=30)
    assert (tmp_path / "killed.sqlite-wal").stat().st_size > 0
    for name in ("killed.sqlite", "killed.sqlite-wal"):  # no -shm: as copied, or cleaned up
        shutil.copy(tmp_path / name, read_only_dir / name)
    make_read_only(read_only_dir)
    export = cli("batch", "export", str(read_only_dir / "killed.sqlite"), "--csv", cwd=tmp_path)
    assert export.returncode == 2, export.stdout
    assert "has trials in its WAL journal 'killed.sqlite-wal'" in export.stderr
    assert "copy" in export.stderr and len(export.stderr.strip().splitlines()) == 1
    shutil.copy(read_only_dir / "killed.sqlite", tmp_path / "copy.sqlite")
    shutil.copy(read_only_dir / "killed.sqlite-wal", tmp_path / "copy.sqlite-wal")
    copied = cli("batch", "export", str(tmp_path / "copy.sqlite"), "--csv", cwd=tmp_path)
    assert copied.returncode == 0, copied.stderr
    assert len(copied.stdout.strip().splitlines()) == 1 + 5  # the 4 trials and the late one


KILLED_WRITER = """
import sys, time
from handctl.experiments.results import ResultStore
store = ResultStore(sys.argv[1])
row = store.rows()[0]
store.add({**row, "key": row["key"] + "|late"})
print("stored", flush=True)
time.sleep(120)  # killed here, the connection open: no checkpoint folds the journal in
"""


def test_open_loop_undergrasps_and_event_based_does_not(small_run: dict) -> None:
    with ResultStore(small_run["out"], create=False) as store:
        rows = {(r["predictor"], r["controller"]): r for r in store.rows()}
    ol, ev = rows[("short", "open-loop")], rows[("short", "event")]
    # Open-loop stops I and M where the targets are, short of the can: active, touching nothing.
    assert {"I", "M"} <= set(ol["undergrasp_motors"])
    assert ol["undergrasps_sensed"] >= 2
    # The torque stage closes every active sensed finger until it presses the can.
    assert ev["undergrasps_sensed"] == 0
    assert ev["result"]["motors"]["I"]["stopped_by"] == "torque"
    assert ev["final"]["I"] > ol["final"]["I"] + 10
    assert ev["success"]


def test_export_csv(small_run: dict) -> None:
    proc = cli("batch", "export", str(small_run["out"]), "--csv", cwd=small_run["tmp"])
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.strip().splitlines()
    assert lines[0].startswith("key,object,object_class")
    assert len(lines) == 5
    bad = cli("batch", "export", str(small_run["tmp"] / "none.sqlite"), "--csv")
    assert bad.returncode == 2 and "does not exist" in bad.stderr


def test_empty_paths_are_refused_not_taken_as_the_working_directory(
    small_run: dict, tmp_path: Path
) -> None:
    # Path("") is ".": `batch report R --out ''` wrote report.md and its PNGs into the cwd
    results = str(small_run["out"])
    for argv, expected in [
        (["report", results, "--out", ""], "--out '' is empty; give a directory for report.md"),
        (["report", "", "--out", "r"], "RESULTS '' is empty; give a results .sqlite file"),
        (["export", results, "--csv", "--out", ""], "--out '' is empty; give a .csv file"),
        (["run", ""], "PLAN '' is empty; give a plan .toml file"),
    ]:
        proc = cli("batch", *argv, cwd=tmp_path)
        assert proc.returncode == 2, proc.stderr
        assert proc.stderr.count("\n") == 1 and expected in proc.stderr, proc.stderr
        assert list(tmp_path.iterdir()) == [], "nothing is written"


def test_report_builds_its_pngs(small_run: dict) -> None:
    from handctl.experiments.report import build_report

    out_dir = small_run["tmp"] / "report"
    written = build_report(small_run["out"], out_dir)
    names = {Path(f).name for f in written["figures"]}
    assert {"success.png", "angle_errors.png", "trace_1.png", "snapshots.png"} <= names
    for f in written["figures"]:
        assert Path(f).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert Path(f).stat().st_size > 5000
    text = (out_dir / "report.md").read_text()
    assert "Per controller and predictor" in text
    assert "| open-loop | short |" in text
    # The short targets miss the taught pattern below it: undergrasp error for I.
    assert written["angle_errors"]["short"]["I"]["under_mean_deg"] > 30


def test_a_report_says_how_many_trials_ended_in_an_error_and_why(
    small_run: dict, tmp_path: Path
) -> None:
    """Errored trials count as not held; the report said nothing of them, so a results file
    whose trials could not run read as grasps that all failed."""
    import shutil

    from handctl.experiments.report import build_report

    out = tmp_path / "small.sqlite"
    shutil.copy(small_run["out"], out)
    conn = sqlite3.connect(out)
    conn.execute(
        "UPDATE trials SET success = 0, firm = 0, error = 'the port did not answer' "
        "WHERE controller = 'event'"
    )
    conn.commit()
    conn.close()
    written = build_report(out, tmp_path / "rep")
    text = (tmp_path / "rep" / "report.md").read_text()
    assert "2 of 4 trials ended in an error (the `error` column of" in text
    assert "- 2 x the port did not answer\n" in text
    assert written["summary"]["event"]["errors"] == 2
    # A file without errors says nothing of them.
    build_report(small_run["out"], tmp_path / "clean")
    assert "ended in an error" not in (tmp_path / "clean" / "report.md").read_text()


def test_the_report_leaves_out_the_oracle_whatever_the_plan_names_it(tmp_path: Path) -> None:
    """The report left the predictor *named* "oracle" out of its angle errors: an oracle
    named otherwise was a predictor that never erred (a panel of zeros, its row of 0.0), and
    a predictor named "oracle" that was not one had its errors dropped."""
    text = (
        SMALL_PLAN.replace('["open-loop", "event"]', '["open-loop"]')
        .replace('name = "oracle"', 'name = "operator"')
        .replace('name = "short"', 'name = "oracle"')
        .replace("seed = 3", "seed = 3\nsnapshots = false")
    )
    plan = _write(tmp_path, text)
    out = tmp_path / "r.sqlite"
    proc = cli("batch", "run", str(plan), "--out", str(out), cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    report = cli("batch", "report", str(out), "--out", str(tmp_path / "rep"), "--json")
    assert report.returncode == 0, report.stderr
    errors = json.loads(report.stdout)["angle_errors"]
    # "oracle" here is the short scripted angles, well under the taught index angle.
    assert set(errors) == {"oracle"} and errors["oracle"]["I"]["under_mean_deg"] > 30


def test_batch_snapshots_are_taken_with_the_fixed_camera_and_reported_at_one_scale(
    small_run: dict,
) -> None:
    """The report's tiles were zoomed to each grasp ("not to one scale"); every trial's
    snapshot is now taken with the hand's one camera, so the report states one scale."""
    from handctl.experiments.report import build_report
    from handctl.hardware.sim.snapshot import read_scale

    with ResultStore(small_run["out"], create=False) as store:
        scales = [read_scale(r["snapshot"]) for r in store.rows(with_blobs=True)]
    assert scales and all(s is not None and s.framing == "fixed" for s in scales)
    assert len({s.mm_per_px for s in scales if s is not None}) == 1
    out_dir = small_run["tmp"] / "report-scale"
    build_report(small_run["out"], out_dir)
    text = (out_dir / "report.md").read_text()
    assert scales[0] is not None
    assert f"one scale: {scales[0].mm_per_px:.2f} mm per pixel" in text
    assert "not at one" not in text


def test_mass_aware_thresholds_scale_with_the_load_and_stay_below_the_cutoff() -> None:
    from handctl.control.controllers import (
        MASS_THRESHOLD_CAP,
        EventBasedController,
        MassAwareController,
        make_controller,
    )
    from handctl.control.plan import GraspPlan
    from handctl.profile import load_profile
    from handctl.units import lbin_to_nm

    profile = load_profile("H2")
    plan = GraspPlan.from_targets(profile, {"I": 40.0})
    sensed = {m.name: m.threshold_nm for m in profile.motors if m.threshold_nm is not None}
    cap = MASS_THRESHOLD_CAP * lbin_to_nm(profile.safety.torque_cutoff_lbin)
    light = make_controller("event-mass", profile, plan, mass_kg=0.05)
    default = make_controller("event-mass", profile, plan)
    for ctrl in (light, default):
        assert isinstance(ctrl, MassAwareController)
        assert ctrl.thresholds_nm == sensed  # never below the source's thresholds
    double = MassAwareController(profile, plan, mass_kg=2 * profile.scene.default_mass_g / 1e3)
    for name, base in sensed.items():
        assert double.thresholds_nm[name] == pytest.approx(min(2 * base, cap))
    heavy = MassAwareController(profile, plan, mass_kg=5.0)
    assert all(v == pytest.approx(max(sensed[n], cap)) for n, v in heavy.thresholds_nm.items())
    # The other controllers take the mass and ignore it.
    plain = make_controller("event", profile, plan, mass_kg=5.0)
    assert type(plain) is EventBasedController and plain.thresholds_nm == {}


@pytest.mark.parametrize(
    ("args", "expected"),
    [
        (["--workers", "0"], "--workers 0"),
        (["--executor", "dask"], "unknown executor 'dask'"),
        (["--address", "10.0.0.1:6379"], "--address is for --executor ray"),
        (["--limit", "-1"], "--limit -1"),
        (["--out", ""], "--out '' is empty; give a results .sqlite file"),
    ],
)
def test_cli_bad_run_options_are_one_line(tmp_path: Path, args: list[str], expected: str) -> None:
    plan = _write(tmp_path, SMALL_PLAN)
    out = tmp_path / "r.sqlite"
    proc = cli("batch", "run", str(plan), "--out", str(out), *args, cwd=tmp_path)
    assert proc.returncode == 2
    assert expected in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
    assert not out.exists()


def test_an_output_under_a_file_says_it_is_a_file(small_run: dict, tmp_path: Path) -> None:
    """batch run --out x.toml/r.sqlite (and batch report --out x.toml/rep), the parent a
    file: it said "directory 'x.toml' does not exist", though it does, as a file."""
    plan = _write(tmp_path, SMALL_PLAN)
    for argv in (
        ["run", str(plan), "--out", str(plan / "r.sqlite")],
        ["report", str(small_run["out"]), "--out", str(plan / "rep")],
    ):
        proc = cli("batch", *argv, cwd=tmp_path)
        assert proc.returncode == 2, proc.stderr
        assert proc.stderr == (
            f"handctl: error: --out {argv[-1]!r}: {str(plan)!r} is a file, not a directory\n"
        )
        assert sorted(p.name for p in tmp_path.iterdir()) == ["plan.toml"]


@pytest.mark.parametrize("signame", ["SIGINT", "SIGTERM"])
def test_ctrl_c_keeps_finished_trials_and_the_next_run_resumes(
    tmp_path: Path, signame: str
) -> None:
    """Ctrl-C, and kill (SIGTERM: a job runner's stop), which once killed the run mid
    progress bar: no resume line, and the terminal's cursor left hidden. Each exits as the
    shell reports a death by that signal, 128 + N (SIGTERM once exited 130, as Ctrl-C)."""
    import signal

    plan = _write(
        tmp_path,
        SMALL_PLAN.replace('model = "oracle"', "angles = { T1 = 120 }").replace(
            "[2.5]", "[2.5, 3.5]"
        ),
    )
    out = tmp_path / "r.sqlite"
    proc = start("batch", "run", str(plan), "--out", str(out), "--workers", "1", cwd=tmp_path)
    try:
        _wait_for_a_stored_trial(proc, out)
        assert proc.poll() is None, "the run finished before it could be interrupted"
        proc.send_signal(getattr(signal, signame))
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 128 + getattr(signal, signame)
    said = {"SIGINT": "interrupted;", "SIGTERM": "terminated (SIGTERM);"}[signame]
    assert said in err and "run the same command to resume" in err and "Traceback" not in err
    with ResultStore(out, create=False) as store:
        kept = store.done_keys()
    assert 1 <= len(kept) < 8
    again = cli("batch", "run", str(plan), "--out", str(out), "--json", cwd=tmp_path)
    assert again.returncode == 0, again.stderr
    data = json.loads(again.stdout)
    assert data["run"]["resumed"] == len(kept) and data["run"]["complete"]
    conn = sqlite3.connect(out)
    keys = [k for (k,) in conn.execute("SELECT key FROM trials")]
    conn.close()
    assert len(keys) == len(set(keys)) == 8 and kept <= set(keys)


def test_a_second_run_on_a_file_a_run_is_writing_is_refused_and_reports_read_it(
    tmp_path: Path,
) -> None:
    """Two runs of one plan on one results file each ran every missing trial (the loser's
    rows then dropped as already stored): the second is refused in one line while the first
    runs, and the file can be reported and exported meanwhile."""

    plan = _write(tmp_path, SMALL_PLAN.replace("[2.5]", "[2.5, 3.5]"))
    out = tmp_path / "r.sqlite"
    args = ["batch", "run", str(plan), "--out", str(out), "--workers", "1", "--json"]
    first = start(*args, cwd=tmp_path)
    try:
        _wait_for_a_stored_trial(first, out)
        assert first.poll() is None, "the first run finished before the second started"
        second = cli("batch", "run", str(plan), "--out", str(out), cwd=tmp_path)
        exported = cli("batch", "export", str(out), "--csv", cwd=tmp_path)
        stdout, stderr = first.communicate(timeout=300)
    finally:
        if first.poll() is None:
            first.kill()
    assert second.returncode == 2, second.stderr
    assert second.stderr.count("\n") == 1 and "Traceback" not in second.stderr
    # The holder named as a held SQLite lock's is (it said only "another batch run").
    assert f"is being written by another batch run, process {first.pid} (" in second.stderr
    assert "give another --out" in second.stderr
    assert exported.returncode == 0, exported.stderr
    assert exported.stdout.startswith("key,") and len(exported.stdout.splitlines()) >= 2
    assert first.returncode == 0, stderr
    data = json.loads(stdout)
    assert data["run"]["new_trials"] == 8 and data["run"]["complete"]


OPENER = """
import sys, time
from pathlib import Path
from handctl.errors import HandctlError
from handctl.experiments.results import ResultStore
start, folder = float(sys.argv[1]), Path(sys.argv[2])
for n in range(40):
    at = start + 0.1 * n  # every process opens file n at this moment (time.time(), s)
    time.sleep(max(0.0, at - 0.005 - time.time()))
    while time.time() < at:
        pass
    try:
        ResultStore(folder / f"{n}.sqlite").close()
    except HandctlError as exc:
        print(exc, flush=True)
"""


def test_processes_opening_one_new_results_file_at_once_all_open_it(tmp_path: Path) -> None:
    """Switching a new file to WAL while another process did was 'database is locked' at
    once (SQLite calls no busy handler there), not a wait."""
    python_at_once(OPENER, [[str(tmp_path)]] * 3)
    for n in range(40):
        conn = sqlite3.connect(tmp_path / f"{n}.sqlite")
        assert conn.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
        conn.close()


def test_snapshot_titles_name_the_condition_and_repeat() -> None:
    """Two trials of one object, height and predictor under two conditions had one title."""
    from handctl.experiments.report import snapshot_title

    row = {
        "controller": "event",
        "object": "C22",
        "height_in": 2.5,
        "predictor": "oracle",
        "condition": "nominal",
        "repeat": 0,
        "success": True,
    }
    assert snapshot_title(row) == "event: C22 2.5 in, oracle (held)"
    shifted = snapshot_title({**row, "condition": "offset 5 mm", "repeat": 1, "success": False})
    assert shifted == "event: C22 2.5 in, oracle, offset 5 mm, repeat 2 (dropped)"


def test_a_model_file_that_will_not_load_names_the_key_and_writes_nothing(
    tmp_path: Path,
) -> None:
    """A plan's model that was not a model (or was for another hand) stopped the run in the
    model's own words, without the plan's key, and left a results file with no trial."""
    (tmp_path / "net.pt").write_text("not a model\n")
    plan = _write(tmp_path, SMALL_PLAN.replace('model = "oracle"', 'model = "net.pt"'))
    out = tmp_path / "r.sqlite"
    proc = cli("batch", "run", str(plan), "--out", str(out), cwd=tmp_path)
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.startswith("handctl: error: plan ")
    assert "key predictor[2].model: model file " in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1 and "Traceback" not in proc.stderr
    assert not any(tmp_path.glob("r.sqlite*")), list(tmp_path.iterdir())


def test_a_plan_with_no_trial_to_run_is_one_line_and_writes_nothing(tmp_path: Path) -> None:
    """Every combination refused (a ball too big for the hand) once ran '0 of 0 trials',
    exit 0, and left an empty results file."""
    text = SMALL_PLAN.replace('id = "C22"', 'id = "ball"\nshape = "sphere"\ndiameter = "300mm"')
    plan = _write(tmp_path, text)
    out = tmp_path / "r.sqlite"
    proc = cli("batch", "run", str(plan), "--out", str(out), cwd=tmp_path)
    assert proc.returncode == 2, proc.stderr
    assert "has no trial to run: all 1 combination(s) are left out, e.g. ball at 2.5 in" in (
        proc.stderr
    )
    assert len(proc.stderr.strip().splitlines()) == 1
    assert not any(tmp_path.glob("r.sqlite*"))


ONE_TRIAL_PLAN = SMALL_PLAN.replace('["open-loop", "event"]', '["open-loop"]').replace(
    '[[predictor]]\nname = "oracle"\nmodel = "oracle"\n', ""
)


def test_a_plan_name_with_a_slash_gives_a_results_file_in_the_cwd(tmp_path: Path) -> None:
    """Without --out a plan named 'runs/a b' wrote to runs/a b.sqlite: an error about an
    --out never given ('directory runs does not exist'), or a file in another folder."""
    plan = _write(tmp_path, ONE_TRIAL_PLAN.replace('name = "small"', 'name = "runs/a b"'))
    proc = cli("batch", "run", str(plan), "--json", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    data = json.loads(proc.stdout)
    assert data["results"] == "runs_a_b.sqlite" and data["plan"] == "runs/a b"
    assert (tmp_path / "runs_a_b.sqlite").is_file() and not (tmp_path / "runs").exists()
    assert "results file runs_a_b.sqlite (the plan's name 'runs/a b' made a file name)" in (
        proc.stderr
    )
    with ResultStore(tmp_path / "runs_a_b.sqlite", readonly=True) as store:
        assert store.count() == 1 and store.meta()["plan"] == "runs/a b"


def test_an_out_with_another_suffix_names_every_suffix_a_results_file_takes(
    tmp_path: Path,
) -> None:
    """--out r.txt was refused as 'a results file ends in .sqlite (or .db)', which left out
    .sqlite3, a suffix run_batch takes (docs/batch.md lists all three)."""
    plan = _write(tmp_path, ONE_TRIAL_PLAN)
    proc = cli("batch", "run", str(plan), "--out", "r.txt", cwd=tmp_path)
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [
        "handctl: error: --out 'r.txt': a results file ends in .sqlite, .sqlite3 or .db"
    ]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["plan.toml"]


def test_more_workers_than_trials_start_only_as_many_as_the_trials(tmp_path: Path) -> None:
    """--workers 6 on a one-trial plan started six worker processes (or asked Ray for six
    CPUs) for one trial."""
    plan = _write(tmp_path, ONE_TRIAL_PLAN)
    out = tmp_path / "r.sqlite"
    proc = cli(
        "batch", "run", str(plan), "--out", str(out), "--workers", "6", "--json", cwd=tmp_path
    )
    assert proc.returncode == 0, proc.stderr
    run = json.loads(proc.stdout)["run"]
    assert run["trials"] == 1 and run["workers"] == 1
    assert run["notes"] == ["1 worker(s), not 6: the run has 1 trial(s) to run"]
    assert proc.stderr.count("1 worker(s), not 6") == 1


def test_one_trial_is_counted_as_one_trial_not_trials(tmp_path: Path) -> None:
    """The run's summary and the report said "1 of 1 trials stored", "1 trials from" and
    "1 of 1 trials ended in an error"."""
    plan = _write(tmp_path, ONE_TRIAL_PLAN)
    out = tmp_path / "r.sqlite"
    proc = cli("batch", "run", str(plan), "--out", str(out), "--workers", "1", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    said = " ".join(proc.stdout.split())  # the summary wraps where a long path falls
    assert "1 of 1 trial stored (1 new, 0 resumed) in " in said
    assert "1 process worker ->" in said
    conn = sqlite3.connect(out)
    conn.execute("UPDATE trials SET success = 0, firm = 0, error = 'the port did not answer'")
    conn.commit()
    conn.close()
    proc = cli("batch", "report", str(out), "--out", "rep", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    text = (tmp_path / "rep" / "report.md").read_text()
    assert "\n1 trial from `r.sqlite`." in text
    assert "1 of 1 trial ended in an error (the `error` column of" in text
    assert "1 of 1 trials" not in text and "1 trials" not in proc.stdout
    figures = len(list((tmp_path / "rep").glob("*.png")))
    assert f" with {figures} figure{'' if figures == 1 else 's'}\n" in proc.stdout


# -- docs/batch.md lists every key -----------------------------------------------------------
BATCH_DOC = Path(__file__).resolve().parent.parent / "docs" / "batch.md"


def _doc_section(heading: str) -> str:
    """The text of docs/batch.md under ``heading`` (a whole heading line), to the next one."""
    text = BATCH_DOC.read_text()
    lines = text.splitlines()
    start = lines.index(heading) + 1
    end = next((i for i in range(start, len(lines)) if lines[i].startswith("#")), len(lines))
    return "\n".join(lines[start:end])


def test_the_docs_list_every_plan_key_under_its_table() -> None:
    """Every key the plan parser accepts has a row in its table's section of docs/batch.md
    (read from the pydantic models, so a key added to the parser fails this until documented)."""
    from handctl.experiments import plan as p

    sections = {
        "### `[plan]`": p.PlanSection,
        "### `[backend]`": p.BackendSection,
        "### `[[predictor]]`": p.PredictorSection,
        "### `[[object]]`": p.ObjectSection,
        "### `[[condition]]`": p.ConditionSection,
    }
    for heading, model in sections.items():
        body = _doc_section(heading)
        missing = [k for k in model.model_fields if f"| `{k}` |" not in body]
        assert not missing, f"docs/batch.md {heading} lacks rows for {missing}"
    top = _doc_section("## Plan file keys")
    assert all(f"`{k}`" in top for k in p.PlanFile.model_fields)
    # The keys each predictor source takes (its row of the sources table: `key` or
    # `key = "value"`, comma-separated) are the ones the parser lets it have.
    import re

    rows = [ln for ln in _doc_section("### `[[predictor]]`").splitlines() if "`name`, " in ln]
    documented = {frozenset(re.findall(r"`(\w+)(?: = [^`]*)?`", row.split("|")[2])) for row in rows}
    assert documented == {frozenset(keys) for keys in p.PREDICTOR_KEYS.values()}


def test_the_docs_list_every_output_key(small_run: dict) -> None:
    from handctl.experiments.results import CSV_COLUMNS

    export = _doc_section("## `batch export --csv`")
    assert not [c for c in CSV_COLUMNS if f"| `{c}` |" not in export]
    run_doc = _doc_section("## `batch run --json`")
    data = small_run["second"]
    keys = {*data, *data["run"], *data["run"]["phases"], *data["breakdown"][0]}
    keys |= {k for s in data["summary"].values() for k in s}
    keys |= {k for s in data["skipped"] for k in s}
    assert not sorted(k for k in keys if f"`{k}`" not in run_doc)
    report = json.loads(
        cli(
            "batch",
            "report",
            str(small_run["out"]),
            "--out",
            str(small_run["tmp"] / "doc-report"),
            "--json",
        ).stdout
    )
    # the same trials summed the same way as batch run's summary (it lacked firm_rate, errors)
    assert report["summary"] == data["summary"]
    report_doc = _doc_section("## `batch report --json`")
    keys = {*report, *(k for s in report["summary"].values() for k in s)}
    keys |= {k for per in report["angle_errors"].values() for m in per.values() for k in m}
    assert not sorted(k for k in keys if f"`{k}`" not in report_doc)


def test_a_finished_run_and_an_export_leave_only_the_results_file(tmp_path: Path) -> None:
    """A finished `batch run` left empty -wal and -shm files beside its results file (the
    summary was read through a read-only connection, which cannot remove them); so did
    every `batch export` and `batch report`."""
    plan = _write(tmp_path, ONE_TRIAL_PLAN.replace("seed = 3", "seed = 3\nsnapshots = false"))
    out = tmp_path / "r.sqlite"
    proc = cli("batch", "run", str(plan), "--out", str(out), cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["plan.toml", "r.sqlite"]
    exported = cli("batch", "export", str(out), "--csv", cwd=tmp_path)
    assert exported.returncode == 0, exported.stderr
    assert len(exported.stdout.splitlines()) == 2  # the header and the one trial
    assert sorted(p.name for p in tmp_path.iterdir()) == ["plan.toml", "r.sqlite"]


def test_a_results_file_locked_by_another_process_is_one_line_naming_it(tmp_path: Path) -> None:
    """A foreign process holding the results file's write lock past the wait (30 s; 1 s
    here through HANDCTL_BUSY_WAIT_S, which took the test 30 s) ended `batch run` in a
    traceback ('database is locked')."""
    out = tmp_path / "r.sqlite"
    ResultStore(out).close()  # a results file, not yet claimed by a plan
    plan = _write(tmp_path, ONE_TRIAL_PLAN)
    wait = {"HANDCTL_BUSY_WAIT_S": "1"}
    with sqlite_write_lock_held(out) as holder:
        proc = cli("batch", "run", str(plan), "--out", str(out), cwd=tmp_path, env=wait)
    assert proc.returncode == 2, proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1 and "Traceback" not in proc.stderr
    assert proc.stderr.startswith(f"handctl: error: results file {str(out)!r} is busy: ")
    assert f"process {holder.pid} (" in proc.stderr  # what holds it
    assert "has held its write lock for over 1 s" in proc.stderr  # the wait it was given
    assert "finish or close it, then run this command again" in proc.stderr
    with ResultStore(out, create=False) as store:
        assert store.count() == 0 and "plan" not in store.meta()  # nothing written half-way
    bad_wait = {"HANDCTL_BUSY_WAIT_S": "0"}
    bad = cli("batch", "export", str(out), "--csv", cwd=tmp_path, env=bad_wait)
    assert bad.returncode == 2 and bad.stderr.count("\n") == 1, bad.stderr
    assert "HANDCTL_BUSY_WAIT_S='0': allowed a number of seconds above 0" in bad.stderr


def test_two_runs_sharing_a_cache_teach_its_data_set_once_and_never_swap_it(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Two plans sharing .handctl-cache/ each taught the data set and each moved theirs to
    the cache's name, the second over the first while the first had it open (its -wal and
    -shm then beside a file they were not for). Now the second waits for the first and
    reads what it made."""
    import threading

    from handctl.experiments import predictors
    from handctl.learn import dataset

    plan = load_plan(_write(tmp_path, SMALL_PLAN))
    cache = tmp_path / "cache"
    calls: list[str] = []
    second_taught = threading.Event()
    got: dict[str, Path] = {}

    def second_run() -> None:
        got["second"] = predictors.ensure_dataset(plan, cache, 1, None)

    other = threading.Thread(target=second_run)

    def fake_generate(*args: object, **kwargs: object) -> None:
        calls.append(threading.current_thread().name)
        if len(calls) == 1:
            other.start()  # the other plan's run starts while this one teaches
            second_taught.wait(timeout=2.0)  # a second teacher shows up here at once
        else:
            second_taught.set()

    monkeypatch.setattr(dataset, "generate", fake_generate)
    first = predictors.ensure_dataset(plan, cache, 1, None)
    other.join(timeout=30)
    assert len(calls) == 1, calls  # taught once
    assert got["second"] == first and first.is_file()
    inode = first.stat().st_ino
    predictors.ensure_dataset(plan, cache, 1, None)  # cached: nothing taught, nothing swapped
    assert len(calls) == 1 and first.stat().st_ino == inode
    assert not [p.name for p in cache.iterdir() if p.name.endswith((".tmp", "-wal", "-shm"))]


def test_a_run_waiting_for_the_data_set_names_the_run_that_teaches_it(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The wait for another run's data set has no time limit (its lock goes when that run
    ends, however it ends), so it must say whom it waits for: it said only "another run"."""
    import subprocess
    import sys
    import threading

    from handctl.experiments import predictors
    from handctl.learn import dataset

    plan = load_plan(_write(tmp_path, SMALL_PLAN))
    cache = tmp_path / "cache"
    cache.mkdir()
    lock = cache / f".{predictors.dataset_cache(plan, cache).name}.lock"
    holder = subprocess.Popen(
        [sys.executable, "-c", "import fcntl, sys, time; f = open(sys.argv[1], 'w'); "
         "fcntl.flock(f, fcntl.LOCK_EX); print('held', flush=True); time.sleep(60)", str(lock)],
        stdout=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        assert holder.stdout is not None and holder.stdout.readline().strip() == "held"
        said: list[str] = []
        monkeypatch.setattr(dataset, "generate", lambda *a, **k: None)
        waiter = threading.Thread(
            target=predictors.ensure_dataset,
            args=(plan, cache, 1, lambda what, done, total: said.append(what)),
        )
        waiter.start()
        waiter.join(timeout=1.0)
        assert waiter.is_alive()  # still waiting while the other process holds the lock
    finally:
        holder.kill()
        holder.wait()
    waiter.join(timeout=30)
    assert not waiter.is_alive()
    assert said and said[0].startswith(f"waiting for process {holder.pid} (")
    assert said[0].endswith("which is teaching the data set"), said


def test_a_grasp_store_or_foreign_database_given_as_results_is_refused_untouched(
    tmp_path: Path,
) -> None:
    """`batch run --out grasps.sqlite` (the grasp store, not a results file) wrote the
    results tables and the plan's meta keys into the store; another program's database was
    also switched to WAL."""
    from handctl.learn.store import GraspStore

    GraspStore(tmp_path / "grasps.sqlite").close()
    conn = sqlite3.connect(tmp_path / "other.db")
    conn.execute("CREATE TABLE readings (t REAL, v REAL)")
    conn.commit()
    conn.close()
    plan = _write(tmp_path, ONE_TRIAL_PLAN)
    for name, what in (("grasps.sqlite", "a handctl grasp store"), ("other.db", "an SQLite")):
        before = (tmp_path / name).read_bytes()
        proc = cli("batch", "run", str(plan), "--out", str(tmp_path / name), cwd=tmp_path)
        assert proc.returncode == 2, proc.stderr
        assert len(proc.stderr.strip().splitlines()) == 1 and "Traceback" not in proc.stderr
        assert f"results file {str(tmp_path / name)!r} is {what}" in proc.stderr
        assert "not a results file; give another --out" in proc.stderr
        assert (tmp_path / name).read_bytes() == before  # not a byte written
    assert sorted(p.name for p in tmp_path.iterdir()) == ["grasps.sqlite", "other.db", "plan.toml"]


def test_a_results_file_someone_ran_analyze_on_is_still_a_results_file(tmp_path: Path) -> None:
    """ANALYZE (from an sqlite3 shell, say) adds SQLite's own sqlite_stat1 table: the check
    for foreign databases took it for another program's table and refused the file, listing
    only the results tables as what it held."""
    out = tmp_path / "r.sqlite"
    ResultStore(out).close()
    conn = sqlite3.connect(out)
    conn.execute("ANALYZE")
    conn.commit()
    assert "sqlite_stat1" in {r[0] for r in conn.execute("SELECT name FROM sqlite_master")}
    conn.close()
    with ResultStore(out) as store:  # as `batch run --out r.sqlite` opens it to resume
        assert store.count() == 0


def test_a_cache_directory_that_cannot_be_made_is_one_line_and_writes_nothing(
    tmp_path: Path,
) -> None:
    """A file named .handctl-cache beside the results file (or one not writable) ended a run
    that teaches the data set in a FileExistsError traceback, and left its results file."""
    start = ONE_TRIAL_PLAN.index("[[predictor]]")
    end = ONE_TRIAL_PLAN.index("[[object]]")
    # The nearest taught grasp of the data set the run teaches into the cache first.
    taught = '[[predictor]]\nname = "taught"\nmodel = "taught"\n\n'
    plan = _write(tmp_path, ONE_TRIAL_PLAN[:start] + taught + ONE_TRIAL_PLAN[end:])
    (tmp_path / ".handctl-cache").write_text("")
    out = tmp_path / "r.sqlite"
    proc = cli("batch", "run", str(plan), "--out", str(out), cwd=tmp_path)
    assert proc.returncode == 2, proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1 and "Traceback" not in proc.stderr
    cache = str(tmp_path / ".handctl-cache")
    assert f"cache directory {cache!r} cannot be used: it is a file, not a directory" in (
        proc.stderr
    )
    assert sorted(p.name for p in tmp_path.iterdir()) == [".handctl-cache", "plan.toml"]


OLD_FILE_OPENER = OPENER.replace("for n in range(40):", "for n in range(20):")


def _old_results_file(path: Path) -> sqlite3.Connection:
    """A results file as handctl wrote it before trials kept their CPU time and settings
    (the ``cpu_s`` and ``settings`` columns) and taught patterns theirs; the open
    connection, to add rows with."""
    from handctl.experiments import results

    old_schema = (
        results._SCHEMA.replace("    cpu_s REAL,\n", "")
        .replace(
            "    created_at TEXT NOT NULL,\n    settings TEXT\n", "    created_at TEXT NOT NULL\n"
        )
        .replace("    settings TEXT,\n    PRIMARY KEY", "    PRIMARY KEY")
    )
    assert "cpu_s" not in old_schema and "settings" not in old_schema
    conn = sqlite3.connect(path)
    conn.executescript(old_schema)
    conn.execute("INSERT INTO meta VALUES ('schema_version', ?)", (str(results.SCHEMA_VERSION),))
    conn.commit()
    return conn


def test_processes_opening_one_old_results_file_at_once_all_migrate_it(tmp_path: Path) -> None:
    """A results file from before trials kept their CPU time and settings gets both columns
    when a run opens it; two processes opening it at once both added them, and one failed
    ('duplicate column name: cpu_s')."""
    for n in range(20):
        _old_results_file(tmp_path / f"{n}.sqlite").close()
    python_at_once(OLD_FILE_OPENER, [[str(tmp_path)]] * 3)
    for n in range(20):
        conn = sqlite3.connect(tmp_path / f"{n}.sqlite")
        columns = {r[1] for r in conn.execute("PRAGMA table_info(trials)")}
        taught_columns = {r[1] for r in conn.execute("PRAGMA table_info(taught)")}
        conn.close()
        assert {"cpu_s", "settings"} <= columns and "settings" in taught_columns


def test_a_report_of_a_results_file_from_before_trials_kept_settings(tmp_path: Path) -> None:
    """`batch report` opens the file read-only, so the settings column an old file lacks is
    not added; reading the snapshots' object sizes from it ended in a traceback ('no such
    column: settings'). Its trials are reported, their sizes "not stored"."""
    out = tmp_path / "old.sqlite"
    conn = _old_results_file(out)
    conn.execute("INSERT INTO meta VALUES ('hand', 'H2')")
    conn.execute(
        "INSERT INTO trials (key, object, object_class, shape, height_in, predictor, "
        "controller, condition, repeat, seed, success, firm, dropped, undergrasps, "
        "undergrasp_motors, undergrasps_sensed, faulty_activations, faulty_motors, targets, "
        "final, active, result, sim_s, wall_s, created_at) VALUES ('C22|2.5|oracle|event|"
        "nominal|0', 'C22', 'Cy', 'cylinder', 2.5, 'oracle', 'event', 'nominal', 0, 1, 1, 1, "
        "0, 0, '', 0, 0, '', '{\"I\": 40.0}', '{\"I\": 41.0}', 'I', '{}', 5.0, 6.0, "
        "'2026-01-01T00:00:00Z')"
    )
    conn.execute("INSERT INTO taught VALUES ('C22', 2.5, '{\"I\": 40.0}', 'I', 1)")
    conn.commit()
    conn.close()
    proc = cli("batch", "report", str(out), "--out", str(tmp_path / "rep"), cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert "Traceback" not in proc.stderr
    assert "oracle" in (tmp_path / "rep" / "report.md").read_text()
    with ResultStore(out, readonly=True) as store:
        assert store.settings() == {"C22|2.5|oracle|event|nominal|0": None}
        assert store.taught_settings() == {("C22", 2.5): None}


def test_a_trained_predictors_cache_follows_the_stores_test_grasps(
    tmp_path: Path, tmp_path_factory: pytest.TempPathFactory
) -> None:
    """A network a plan trains is cached by its training grasps; the file keeps the test AD
    it was scored with, so a store whose test grasps changed reported the old one."""
    import shutil

    from handctl.experiments.predictors import prepare
    from handctl.learn.store import GraspStore
    from tests.learn_data import h2_source_store

    db = tmp_path / "grasps.sqlite"
    shutil.copyfile(h2_source_store(tmp_path_factory), db)  # a copy: it is changed below
    plan_text = SMALL_PLAN.replace(
        'model = "oracle"', f'kind = "CySp"\nhidden = 4\niterations = 30\ndb = "{db}"'
    )
    plan = load_plan(_write(tmp_path, plan_text))
    first = prepare(plan, tmp_path / "cache", workers=1).info["oracle"]
    again = prepare(plan, tmp_path / "cache", workers=1).info["oracle"]
    assert (first["cached"], again["cached"]) == (False, True)
    assert again["test_ad_deg"] == first["test_ad_deg"]
    with GraspStore(db) as store:
        assert store.delete(object_id="S6", role="test") > 0  # a test object, not trained on
    changed = prepare(plan, tmp_path / "cache", workers=1).info["oracle"]
    assert not changed["cached"] and changed["n_train"] == first["n_train"]
    assert changed["test_ad_deg"] != pytest.approx(first["test_ad_deg"])


def test_angle_errors_count_an_object_stored_only_under_a_later_condition() -> None:
    """The targets do not depend on the condition, but only rows of the first stored row's
    condition were counted: in a partial run, an object x height stored only under another
    condition was left out of the errors."""
    from handctl.experiments.report import angle_errors

    def row(obj: str, cond: str, target: float) -> dict:
        return {"predictor": "net", "object": obj, "height_in": 2.5, "condition": cond,
                "targets": {"I": target}}  # fmt: skip

    taught = {(o, 2.5): {"pattern": {"I": 50.0}} for o in ("C22", "S1")}
    rows = [row("C22", "nominal", 60.0), row("S1", "heavy", 40.0), row("C22", "heavy", 60.0)]
    errors = angle_errors(rows, taught, ["I"])["net"]["I"]
    assert errors["n"] == 2  # C22 once, S1 from its only (later-condition) row
    assert errors["over_mean_deg"] == pytest.approx(5.0)
    assert errors["under_mean_deg"] == pytest.approx(5.0)


def _report_row(controller: str, **extra: object) -> dict:
    """A stored trial as ``ResultStore.rows`` gives it, with what the report's tables and
    pairs read."""
    row: dict = {"object": "C22", "object_class": "test", "height_in": 2.5, "predictor": "net",
                 "controller": controller, "condition": "nominal", "repeat": 0, "success": True,
                 "firm": True, "dropped": False, "undergrasps": 0, "undergrasps_sensed": 0,
                 "faulty_activations": 0, "error": None, "targets": {"I": 50.0}}  # fmt: skip
    row.update(extra)
    row["key"] = "|".join(str(row[k]) for k in ("object", "height_in", "predictor", "controller"))
    return row


def test_report_pairs_open_loop_with_event_whichever_finished_first() -> None:
    """With event and event-mass in one plan, the traces' event-based side was whichever of
    the two a worker stored first: two runs of one plan drew different trials."""
    from handctl.experiments.report import _pairs

    first = [_report_row("open-loop"), _report_row("event-mass"), _report_row("event")]
    later = [first[0], first[2], first[1]]
    for rows in (first, later):
        ((ol, ev),) = _pairs(rows)
        assert (ol["controller"], ev["controller"]) == ("open-loop", "event")


def test_report_angle_errors_and_tables_do_not_follow_the_storing_order() -> None:
    """angle_errors (batch report --json) listed predictors in the order their first trials
    were stored (the workers' finishing order), and the tables sorted heights as text, so
    12.5 in came before 2.5 in."""
    from handctl.experiments.report import _group, _table, angle_errors

    taught = {("C22", 2.5): {"pattern": {"I": 40.0}}}
    rows = [_report_row("event", predictor=p) for p in ("zeta", "alpha", "mid")]
    assert list(angle_errors(rows, taught, ["I"])) == ["alpha", "mid", "zeta"]
    table = _table("t", _group([_report_row("event", height_in=h) for h in (12.5, 2.5)],
                               "height_in"), ["height (in)"])  # fmt: skip
    cells = [line.split(" | ")[0] for line in table.splitlines() if line.startswith("| ")]
    assert cells[2:] == ["| 2.5", "| 12.5"]  # after the head and its rule


def test_report_error_reasons_tied_in_count_are_listed_by_name() -> None:
    """report.md's error reasons: ties in count came in stored order, which two runs of
    one plan need not share."""
    from handctl.experiments.report import _error_reasons

    rows = [_report_row("event", error=e) for e in ("b  lost", "a lost", "c lost", "c lost")]
    assert _error_reasons(rows) == [("c lost", 2), ("a lost", 1), ("b lost", 1)]


def test_a_snapshot_of_a_trial_that_ended_in_an_error_is_not_titled_dropped() -> None:
    """A grasp that ended in an error (the hand lost in the hold, a safety stop) still has
    its snapshot, so it can be in the grid: its tile said "dropped", its trace "failed"."""
    from handctl.experiments.report import snapshot_title

    row = _report_row("event", success=False, error="lost the hand during the hold test: x")
    assert snapshot_title(row).endswith("(error)")
