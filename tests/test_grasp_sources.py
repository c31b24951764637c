"""Where a grasp's stage-1 targets come from: --angles, --pattern taught|operator, --model."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from handctl import session
from handctl.learn.records import GraspRecord
from handctl.learn.store import GraspStore
from handctl.learn.taught import nearest_taught
from handctl.objects import catalog
from handctl.profile import load_profile
from tests.cli import run as _cli


@pytest.fixture(scope="module")
def store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A store with two real taught grasps of H2: C22 at 2.5 in and S4 at 1.0 in."""
    path = tmp_path_factory.mktemp("store") / "grasps.sqlite"
    profile = load_profile("H2")
    with GraspStore(path) as db:
        for oid, height in (("C22", 2.5), ("S4", 1.0)):
            obj = catalog()[oid]
            taught = session.auto_teach(profile, obj, height)
            db.add(
                GraspRecord.of(
                    profile,
                    obj,
                    height,
                    taught.pattern,
                    taught.active,
                    role=obj.role,  # type: ignore[arg-type]
                )
            )
    return path


def test_nearest_taught_grasp_is_chosen_by_size_shape_and_height(store: Path) -> None:
    profile = load_profile("H2")
    uc1 = catalog()["UC1"]  # an unknown cylinder, 2.90 in x 4.91 in
    assert nearest_taught(profile, uc1, 2.5, db=store).object_id == "C22"
    us1 = catalog()["US1"]  # an unknown sphere
    assert nearest_taught(profile, us1, 1.0, db=store).object_id == "S4"


def test_grasp_pattern_taught_uses_the_nearest_stored_pattern(store: Path, tmp_path: Path) -> None:
    proc = _cli(
        "grasp",
        "--object",
        "UC1",
        "--height",
        "2.5",
        "--pattern",
        "taught",
        "--db",
        str(store),
        "--json",
        cwd=tmp_path,
    )
    assert proc.returncode == 0, proc.stderr
    result = json.loads(proc.stdout)
    assert result["source"].startswith("taught #") and "C22 at 2.5 in" in result["source"]
    with GraspStore(store) as db:
        c22 = db.grasps(object_id="C22")[0]
    assert {m: v["target_deg"] for m, v in result["motors"].items()} == pytest.approx(
        c22.angles, abs=0.01
    )


def test_one_source_of_targets_only_and_known_patterns(tmp_path: Path) -> None:
    both = _cli("grasp", "--object", "C22", "--angles", "I=40", "--pattern", "taught", cwd=tmp_path)
    assert both.returncode == 2
    assert (
        both.stderr.strip()
        == "handctl: error: give one source of targets, not --angles and --pattern"
    )
    bad = _cli("grasp", "--object", "C22", "--pattern", "guess", cwd=tmp_path)
    assert bad.returncode == 2 and "allowed taught or operator" in bad.stderr


def test_pattern_taught_with_an_empty_store_says_how_to_fill_it(tmp_path: Path) -> None:
    empty = tmp_path / "empty.sqlite"
    GraspStore(empty).close()
    proc = _cli("grasp", "--object", "C22", "--pattern", "taught", "--db", str(empty), cwd=tmp_path)
    assert proc.returncode == 2
    assert "handctl dataset generate --hand H2" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1


def test_pattern_is_taken_in_any_case(tmp_path: Path) -> None:
    """--pattern Taught was refused ('allowed taught or operator'), while hands, objects
    and motors are taken in any case; the canonical name is the one reported."""
    empty = tmp_path / "empty.sqlite"
    GraspStore(empty).close()
    taught = _cli(
        "grasp", "--object", "C22", "--pattern", "Taught", "--db", str(empty), cwd=tmp_path
    )
    assert taught.returncode == 2
    assert "handctl dataset generate --hand H2" in taught.stderr  # it read the store
    operator = _cli(
        "grasp", "--object", "C22", "--pattern", "OPERATOR", "--db", "g.sqlite", cwd=tmp_path
    )
    assert operator.returncode == 2
    assert "; --pattern operator does not use a grasp store" in operator.stderr


def test_grasp_model_drives_stage_1_from_the_network(
    tmp_path_factory: pytest.TempPathFactory, tmp_path: Path
) -> None:
    from tests.learn_data import h2_source_store

    db = h2_source_store(tmp_path_factory)
    model = tmp_path / "H2-CySp-13-5000.pt"
    trained = _cli(
        "train",
        "--hand",
        "H2",
        "--kind",
        "CySp",
        "--hidden",
        "13",
        "--iterations",
        "5000",
        "--db",
        str(db),
        "--out",
        str(model),
        cwd=tmp_path,
    )
    assert trained.returncode == 0, trained.stderr
    proc = _cli(
        "grasp",
        "--model",
        str(model),
        "--object",
        "UC1",
        "--height",
        "2.5",
        "--controller",
        "event",
        "--json",
        cwd=tmp_path,
    )
    assert proc.returncode == 0, proc.stderr
    result = json.loads(proc.stdout)
    assert result["source"] == "H2-CySp-13-5000"
    predicted = _cli(
        "predict",
        "--model",
        str(model),
        "--object",
        "UC1",
        "--height",
        "2.5",
        "--json",
        cwd=tmp_path,
    )
    angles = json.loads(predicted.stdout)["motors"]
    assert {m: v["target_deg"] for m, v in result["motors"].items()} == pytest.approx(
        angles, abs=0.01
    )
    # The two-stage controller leaves no sensed finger it moved without contact.
    sensed = {m.name for m in load_profile("H2").motors if m.sensor}
    assert not sensed & set(result["undergrasps"]) - set(result["faulty_activations"])
    assert result["success"]
