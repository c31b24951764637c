"""Hand profiles: the built-ins load, and every way a profile file can be wrong is reported
in one line naming the file and the key."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from handctl.errors import ProfileError
from handctl.profile import builtin_profiles, load_profile, load_profile_file
from handctl.units import lbin_to_nm

H2_TEXT = builtin_profiles()["H2"].read_text()

# Motor I's table in H2.toml, as written there; edits below start from it.
MOTOR_I = 'name = "I"\nfinger = "I"\nmax_deg = 105.0\nsensor = "acs712"\nthreshold_lbin = 1.43\n'


def write_variant(tmp_path: Path, old: str, new: str) -> Path:
    """H2.toml with one edit (``old`` must occur exactly once), written to a temp file."""
    assert H2_TEXT.count(old) == 1, f"fixture text not unique in H2.toml: {old!r}"
    path = tmp_path / "variant.toml"
    path.write_text(H2_TEXT.replace(old, new))
    return path


def load_error(path: Path) -> str:
    with pytest.raises(ProfileError) as info:
        load_profile(path)
    message = str(info.value)
    assert "\n" not in message, "errors are one line"
    assert str(path) in message, "errors name the file"
    return message


def test_both_builtin_profiles_load_with_the_source_motors() -> None:
    assert set(builtin_profiles()) >= {"H1", "H2"}
    h1, h2 = load_profile("H1"), load_profile("H2")
    assert h1.motor_names == ["T", "I", "M", "R", "P"]
    assert h2.motor_names == ["I", "M", "R", "P", "T1", "T2", "T3", "T4"]
    assert h2.motor("T1").servos == 2
    for p in (h1, h2):
        assert p.dimensions.D_h_in == 3.70 and p.dimensions.L_h_in == 3.75
        thresholds = {m.name: m.threshold_lbin for m in p.motors if m.sensor}
        assert thresholds == {"I": 1.43, "M": 1.23, "R": 0.98, "P": 0.54}
    assert h2.schedule.start_s == {
        "T1": 0.0, "T2": 2.0, "T3": 2.0, "T4": 2.0, "M": 5.0, "I": 6.0, "R": 6.0, "P": 7.0,
    }  # fmt: skip
    assert h2.motor("I").threshold_nm == pytest.approx(lbin_to_nm(1.43))


def test_a_profile_loads_by_path_as_well_as_by_name(tmp_path: Path) -> None:
    path = tmp_path / "copy.toml"
    path.write_text(H2_TEXT)
    assert load_profile(str(path)).digest == load_profile("H2").digest
    assert load_profile(path).source_path == path.resolve()


def test_digest_is_stable_and_changes_with_content(tmp_path: Path) -> None:
    a, b = load_profile("H2"), load_profile("H2")
    assert a.digest == b.digest and len(a.digest) == 64
    copy = tmp_path / "moved" / "H2.toml"
    copy.parent.mkdir()
    copy.write_text(H2_TEXT + "\n# a comment changes nothing\n")
    assert load_profile(copy).digest == a.digest, "digest is of the content, not path/comments"
    changed = write_variant(tmp_path, "threshold_lbin = 1.43", "threshold_lbin = 1.50")
    assert load_profile(changed).digest != a.digest


def test_unknown_key_names_file_and_key(tmp_path: Path) -> None:
    path = write_variant(tmp_path, "[control]\n", "[control]\nbogus_rate = 1\n")
    message = load_error(path)
    assert "control.bogus_rate" in message and "unknown key" in message


def test_unknown_key_in_a_motor_names_the_motor_entry(tmp_path: Path) -> None:
    path = write_variant(tmp_path, MOTOR_I, MOTOR_I + "colour = 'red'\n")
    message = load_error(path)
    assert "motor.0.colour" in message and "unknown key" in message


def test_missing_schedule_entry(tmp_path: Path) -> None:
    path = write_variant(tmp_path, ", P = 7.0 }", " }")
    message = load_error(path)
    assert "schedule.start_s misses motors" in message and "'P'" in message


def test_unknown_motor_in_schedule(tmp_path: Path) -> None:
    path = write_variant(tmp_path, "P = 7.0 }", "P = 7.0, X9 = 1.0 }")
    message = load_error(path)
    assert "schedule.start_s names unknown motors ['X9']; motors: I, M, R, P, T1" in message


def test_bad_motor_limits(tmp_path: Path) -> None:
    path = write_variant(tmp_path, MOTOR_I, MOTOR_I.replace("max_deg = 105.0", "max_deg = -5.0"))
    message = load_error(path)
    assert "motor.0" in message and "max_deg -5.0 must exceed min_deg 0.0" in message


def test_open_angle_outside_limits(tmp_path: Path) -> None:
    path = write_variant(tmp_path, "open_deg = 90.0", "open_deg = 200.0")
    assert "open_deg 200.0 outside" in load_error(path)


def test_bad_link_limits(tmp_path: Path) -> None:
    old = '{ joint = "I1", upper_deg = 90.0,'
    path = write_variant(tmp_path, old, old.replace("90.0", "-10.0"))
    message = load_error(path)
    assert "finger.0.links.0" in message and "upper_deg -10.0 must exceed lower_deg" in message


def test_negative_size_is_rejected(tmp_path: Path) -> None:
    path = write_variant(tmp_path, "D_h_in = 3.70", "D_h_in = -3.70")
    message = load_error(path)
    assert "dimensions.D_h_in" in message and "greater than 0" in message


def test_sensed_motor_without_threshold(tmp_path: Path) -> None:
    path = write_variant(tmp_path, MOTOR_I, MOTOR_I.replace("threshold_lbin = 1.43\n", ""))
    message = load_error(path)
    assert "motor.0" in message and "a sensed motor needs threshold_lbin" in message


def test_motor_both_tendon_and_direct(tmp_path: Path) -> None:
    both = MOTOR_I + 'direct = { joints = ["I1"], ratios = [1.0] }\n'
    message = load_error(write_variant(tmp_path, MOTOR_I, both))
    assert "motor.0" in message and "exactly one of [motor.tendon] or [motor.direct]" in message


def test_motor_with_neither_tendon_nor_direct(tmp_path: Path) -> None:
    old = 'direct = { joints = ["T4"], ratios = [1.0], zero_deg = 0.0, kp = 0.6 }\n'
    message = load_error(write_variant(tmp_path, old, ""))
    assert "motor.7" in message and "exactly one of" in message


def test_unknown_servo(tmp_path: Path) -> None:
    new = MOTOR_I.replace('finger = "I"\n', 'finger = "I"\nservo = "SG90"\n')
    message = load_error(write_variant(tmp_path, MOTOR_I, new))
    assert "motor I: servo 'SG90' not in [servos]; allowed: MG996R" in message


def test_unknown_sensor(tmp_path: Path) -> None:
    new = MOTOR_I.replace('sensor = "acs712"', 'sensor = "hall9"')
    message = load_error(write_variant(tmp_path, MOTOR_I, new))
    assert "motor I: sensor 'hall9' not in [sensors]; allowed: acs712" in message


def test_unknown_joint_and_joint_driven_twice(tmp_path: Path) -> None:
    index, middle = 'joints = ["I1", "I2", "I3"]', 'joints = ["M1", "M2", "M3"]'
    message = load_error(write_variant(tmp_path, index, index.replace("I3", "I9")))
    assert "motor I: joints ['I9'] not in the fingers; finger I has I1, I2, I3" in message
    message = load_error(write_variant(tmp_path, middle, middle.replace("M1", "I1")))
    assert "motor M: joints ['I1'] driven twice" in message


def test_bad_toml(tmp_path: Path) -> None:
    path = tmp_path / "broken.toml"
    path.write_text('name = "X"\n[schedule\n')
    message = load_error(path)
    assert "not valid TOML" in message


def test_missing_file(tmp_path: Path) -> None:
    path = tmp_path / "absent.toml"
    message = load_error(path)
    assert "does not exist" in message


def test_unknown_name_lists_the_builtins() -> None:
    with pytest.raises(ProfileError) as info:
        load_profile("H9")
    assert "unknown hand 'H9'" in str(info.value) and "H1, H2" in str(info.value)


def test_a_built_in_name_is_taken_in_any_case(tmp_path: Path, monkeypatch) -> None:
    """--hand h2 was "unknown hand 'h2'", though object ids, motors, controllers and plugin
    names are taken in any case, and stores and networks match hand names in any case. A
    file of that name in the working directory is still read as the file."""
    assert load_profile("h2") == load_profile("H2") and load_profile("h1").name == "H1"
    monkeypatch.chdir(tmp_path)
    (tmp_path / "h2").write_text('extends = "H2"\nname = "lab-h2"\n')
    assert load_profile("h2").name == "lab-h2"


def test_load_profile_file_reports_unreadable_content(tmp_path: Path) -> None:
    path = tmp_path / "binary.toml"
    path.write_bytes(b"\xff\xfe\x00name")
    with pytest.raises(ProfileError) as info:
        load_profile_file(path)
    assert str(path) in str(info.value)


def test_a_typo_key_is_named_before_the_missing_one_with_a_suggestion(tmp_path: Path) -> None:
    # "[shedule]" also leaves schedule missing; the typo is what the user must see.
    message = load_error(write_variant(tmp_path, "[schedule]\n", "[shedule]\n"))
    assert message.split(": ", 1)[1].startswith("shedule: unknown key")
    assert "(did you mean 'schedule'?); allowed: name, description," in message
    motor = load_error(write_variant(tmp_path, "threshold_lbin = 1.43", "treshold_lbin = 1.43"))
    assert "motor.0.treshold_lbin (motor I): unknown key (did you mean 'threshold_lbin'?)" in motor
    assert "allowed: name, finger, servo" in motor


def test_a_bad_value_is_quoted_in_the_message(tmp_path: Path) -> None:
    message = load_error(write_variant(tmp_path, "threshold_lbin = 1.43", "threshold_lbin = -1.0"))
    assert "motor.0.threshold_lbin (motor I): Input should be greater than 0, got -1.0" in message


@pytest.mark.parametrize(
    ("old", "new", "message"),
    [
        # each loaded, as 1.43, True and (1.0, -8.0, 0.0): pydantic's lax mode converted them
        ("threshold_lbin = 1.43", 'threshold_lbin = "1.43"',
         "motor.0.threshold_lbin (motor I): Input should be a valid number, got '1.43'"),
        ("reopen_faulty = true", 'reopen_faulty = "yes"',
         "control.reopen_faulty: Input should be a valid boolean, got 'yes'"),
        ("base_mm = [0.0, -8.0, 0.0]", 'base_mm = ["0", -8.0, 0.0]',
         "finger.0.base_mm.0 (finger I): Input should be a valid number, got '0'"),
    ],
)  # fmt: skip
def test_values_are_not_converted_between_types(
    tmp_path: Path, old: str, new: str, message: str
) -> None:
    assert message in load_error(write_variant(tmp_path, old, new))


def test_an_integer_fills_a_number_key(tmp_path: Path) -> None:
    path = write_variant(tmp_path, "threshold_lbin = 1.43", "threshold_lbin = 2")
    assert load_profile(path).motor("I").threshold_lbin == 2.0


@pytest.mark.parametrize("value", ["inf", "nan", "-inf"])
def test_infinite_or_nan_numbers_are_refused(tmp_path: Path, value: str) -> None:
    new = MOTOR_I.replace("max_deg = 105.0", f"max_deg = {value}")
    message = load_error(write_variant(tmp_path, MOTOR_I, new))
    assert "motor.0.max_deg (motor I): Input should be a finite number" in message


@pytest.mark.parametrize("physics_hz", ["260.0", "20.0"])
def test_physics_rate_must_be_a_whole_multiple_of_the_control_rate(
    tmp_path: Path, physics_hz: str
) -> None:
    path = write_variant(tmp_path, "physics_hz = 250.0", f"physics_hz = {physics_hz}")
    message = load_error(path)
    assert "control: physics_hz" in message and "whole multiple of rate_hz 50" in message


def test_a_threshold_at_or_above_the_torque_cutoff_is_refused(tmp_path: Path) -> None:
    # The safety layer stops the motor at the cut-off, so it could never reach its threshold.
    message = load_error(write_variant(tmp_path, "threshold_lbin = 1.43", "threshold_lbin = 6.0"))
    assert "motor I: threshold_lbin 6 must be below safety.torque_cutoff_lbin 6" in message


def test_a_threshold_above_the_servo_stall_torque_is_refused(tmp_path: Path) -> None:
    weak = "[servos.SG90]\nstall_torque_lbin = 1.2\n\n[servos.MG996R]"
    path = write_variant(tmp_path, "[servos.MG996R]", weak)
    path.write_text(
        path.read_text().replace(
            MOTOR_I, MOTOR_I.replace('finger = "I"\n', 'finger = "I"\nservo = "SG90"\n')
        )
    )
    message = load_error(path)
    assert "motor I: threshold_lbin 1.43 must be below the stall torque" in message
    assert "SG90 stall_torque_lbin = 1.2" in message


@pytest.mark.parametrize("name", ["", "index finger", "I=1", "I,J", "[/I]"])
def test_motor_names_must_be_one_word_usable_in_angles(tmp_path: Path, name: str) -> None:
    path = write_variant(tmp_path, MOTOR_I, MOTOR_I.replace('name = "I"', f'name = "{name}"'))
    path.write_text(path.read_text().replace("I = 6.0,", f'"{name}" = 6.0,'))
    message = load_error(path)
    assert "motor.0: motor name" in message and "must be one word" in message


def test_motor_names_differing_only_in_case_are_refused(tmp_path: Path) -> None:
    path = write_variant(tmp_path, MOTOR_I, MOTOR_I.replace('name = "I"', 'name = "m"'))
    path.write_text(path.read_text().replace("I = 6.0,", "m = 6.0,"))
    assert "motor names repeat (ignoring case)" in load_error(path)


@pytest.mark.parametrize("name", ["", "Hand [/] v2", "two\\nlines"])
def test_hand_names_must_be_printable_without_markup(tmp_path: Path, name: str) -> None:
    message = load_error(write_variant(tmp_path, 'name = "H2"', f'name = "{name}"'))
    assert "must be non-empty printable text without '[' or ']'" in message


def test_unicode_names_load(tmp_path: Path) -> None:
    path = write_variant(tmp_path, 'name = "H2"', 'name = "Mão 🤖 hand/2"')
    path.write_text(
        path.read_text()
        .replace(MOTOR_I, MOTOR_I.replace('"I"\nfinger', '"índice"\nfinger'))
        .replace("I = 6.0,", '"índice" = 6.0,')
    )
    profile = load_profile(path)
    assert profile.name == "Mão 🤖 hand/2" and profile.motor_names[0] == "índice"


def test_profile_show_prints_markup_like_text_as_written(tmp_path: Path) -> None:
    from tests.cli import run

    old = 'description = "InMoov-style hand'
    path = write_variant(tmp_path, old, 'description = "v2 [/] [bold]prototype')
    for args in (("show", str(path)), ("validate", str(path)), ("urdf", str(path), "--json")):
        out = run("profile", *args)
        assert out.returncode == 0 and "Traceback" not in out.stderr, out.stderr
    shown = run("profile", "show", str(path)).stdout
    assert "v2 [/] [bold]prototype" in shown


def test_a_joint_name_used_by_two_fingers_is_refused(tmp_path: Path) -> None:
    # The URDF would name two joints R1 (PyBullet refused it with a traceback); reported
    # before anything about the motors that drive them.
    path = write_variant(tmp_path, 'joint = "P1"', 'joint = "R1"')
    assert "joint names ['R1'] appear more than once in [[finger]] links" in load_error(path)


def test_two_fingers_with_one_name_are_refused(tmp_path: Path) -> None:
    path = write_variant(tmp_path, 'name = "M"\nbase_mm', 'name = "I"\nbase_mm')
    path.write_text(
        path.read_text().replace('name = "M"\nfinger = "M"', 'name = "M"\nfinger = "I"')
    )
    assert "finger names repeat" in load_error(path)


def test_a_schedule_longer_than_the_grasp_runner_allows_is_refused_at_load(
    tmp_path: Path,
) -> None:
    # Every grasp runs for the last start + t_f_s + settle_s; over the runner's 60 s each one
    # ended in "did not finish within 60 s" after a minute of work.
    import inspect

    from handctl.control.runner import run_grasp
    from tests.cli import run

    limit = inspect.signature(run_grasp).parameters["max_time_s"].default
    assert limit == 60.0
    path = write_variant(tmp_path, "P = 7.0 }", "P = 55.0 }")
    message = load_error(path)
    assert "schedule: every grasp takes 60.3 s (the last motor starts at 55 s" in message
    assert "more than the grasp runner's limit of 60 s" in message
    r = run("profile", "validate", str(path))
    assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
    assert r.stderr.startswith("handctl: error: ") and "every grasp takes 60.3 s" in r.stderr
    # A schedule that leaves too little time for stage 2 says so.
    message = load_error(write_variant(tmp_path, "P = 7.0 }", "P = 54.0 }"))
    assert "an event-based grasp takes up to 63.8 s: 59.3 s of schedule and settling" in message
    # Inside the limit, stage 2 included, still loads.
    assert load_profile(write_variant(tmp_path, "P = 7.0 }", "P = 50.0 }")).name == "H2"


def test_a_stage2_step_too_small_to_finish_in_time_is_refused(tmp_path: Path) -> None:
    # A finger that meets nothing closes stage2_step_deg per period to max_deg: at 0.02 deg
    # that is 105 / 0.02 periods of 20 ms after the 12.3 s schedule.
    path = write_variant(tmp_path, "stage2_step_deg = 0.5", "stage2_step_deg = 0.02")
    message = load_error(path)
    assert "an event-based grasp takes up to 117.6 s: 12.3 s of schedule" in message
    assert "(control.stage2_step_deg 0.02 deg per period at rate_hz 50)" in message
    assert "the grasp runner's limit is 60 s" in message


def test_a_control_rate_too_slow_to_teach_in_time_is_refused(tmp_path: Path) -> None:
    # Teaching jogs each motor 1 deg per period in turn: 643 deg of travel at 10 Hz.
    path = write_variant(tmp_path, "rate_hz = 50.0", "rate_hz = 10.0")
    message = load_error(path)
    assert "control.rate_hz 10: teaching takes up to 64.3 s" in message


@pytest.mark.parametrize(
    ("old", "new", "expected"),
    [
        ("max_deg = 105.0", "max_deg = 200.0", "motor I: max_deg 200 is outside"),
        ('finger = "I"\n', 'finger = "I"\nmin_deg = -10.0\n', "motor I: min_deg -10 is outside"),
    ],
)
def test_motor_limits_outside_a_hobby_servos_travel_are_refused(
    tmp_path: Path, old: str, new: str, expected: str
) -> None:
    message = load_error(write_variant(tmp_path, MOTOR_I, MOTOR_I.replace(old, new)))
    assert "motor.0: " + expected in message
    assert "allowed 0..180 servo degrees" in message


def test_a_profile_can_extend_another_and_change_a_few_values(tmp_path: Path) -> None:
    from tests.cli import run

    h2 = load_profile("H2")
    path = tmp_path / "mine.toml"
    path.write_text(
        'extends = "H2"\nname = "lab-h2"\n\n[schedule]\nstart_s = { P = 6.5 }\n\n'
        '[[motor]]\nname = "I"\nthreshold_lbin = 1.6\n'
    )
    mine = load_profile(path)
    assert mine.name == "lab-h2" and mine.description == h2.description
    assert mine.motor_names == h2.motor_names
    assert mine.motor("I").threshold_lbin == 1.6
    assert mine.motor("I").tendon == h2.motor("I").tendon  # the rest of motor I is H2's
    assert mine.motor("M") == h2.motor("M")
    assert mine.schedule.start_s == {**h2.schedule.start_s, "P": 6.5}
    assert mine.fingers == h2.fingers and mine.source_path == path.resolve()
    assert mine.digest != h2.digest
    # A chain: a file extending this one by its path, relative to the file.
    (tmp_path / "sub").mkdir()
    child = tmp_path / "sub" / "child.toml"
    child.write_text('extends = "../mine.toml"\nname = "lab-h2-b"\n[safety]\nmax_step_deg = 20.0\n')
    grandchild = load_profile(child)
    assert grandchild.motor("I").threshold_lbin == 1.6 and grandchild.safety.max_step_deg == 20
    assert grandchild.safety.torque_cutoff_lbin == h2.safety.torque_cutoff_lbin
    r = run("profile", "show", str(child), "--json")
    assert r.returncode == 0, r.stderr
    assert "lab-h2-b" in r.stdout
    # The description is inherited too; validate says so, and not once one is given.
    r = run("profile", "validate", str(path), "--json")
    assert r.returncode == 0, r.stderr
    assert [w for w in json.loads(r.stdout)["warnings"] if "description" in w] == [
        f"description {h2.description!r} is the one of extends 'H2'; give this hand its own "
        '(description = "...")'
    ]
    path.write_text('description = "H2 with a stiffer index"\n' + path.read_text())
    r = run("profile", "validate", str(path), "--json")
    assert r.returncode == 0, r.stderr
    assert not [w for w in json.loads(r.stdout)["warnings"] if "description" in w]
    assert load_profile(path).description == "H2 with a stiffer index"


def test_extends_errors_are_one_line(tmp_path: Path) -> None:
    a, b = tmp_path / "a.toml", tmp_path / "b.toml"
    a.write_text('extends = "b.toml"\nname = "A"\n')
    b.write_text('extends = "a.toml"\nname = "B"\n')
    message = load_error(a)
    assert "extends makes a cycle" in message and message.count("a.toml") == 3
    a.write_text('extends = "a.toml"\nname = "A"\n')
    assert "extends makes a cycle" in load_error(a)
    a.write_text('extends = "H9"\nname = "A"\n')
    assert "extends 'H9': unknown hand; built-in profiles: H1, H2" in load_error(a)
    a.write_text('extends = "H2"\n')
    assert "extends 'H2' needs a name of its own" in load_error(a)
    a.write_text('extends = "H2"\nname = "H2"\n')  # would pass for the built-in H2
    assert "name 'H2' is its base's (extends 'H2')" in load_error(a)
    a.write_text('extends = "H2"\nname = "A"\n[[motor]]\nname = "I"\nmax_deg = 200.0\n')
    assert "motor.0: motor I: max_deg 200 is outside" in load_error(a)
    # Entries are counted in the merged profile, not the file: the name says which one.
    a.write_text('extends = "H2"\nname = "A"\n[[motor]]\nname = "R"\nthreshold_lbin = -1\n')
    assert "a.toml: motor.2.threshold_lbin (motor R): Input should be greater than 0" in load_error(
        a
    )
    a.write_text(
        'extends = "H2"\nname = "A"\n[[motor]]\nname = "R"\nmin_deg = 90.0\nmax_deg = 80.0\n'
    )
    assert "motor.2 (motor R): max_deg 80.0 must exceed min_deg 90.0" in load_error(a)
    # a motor name the base lacks (a typo) is a new motor, which has no finger
    a.write_text('extends = "H2"\nname = "A"\n[[motor]]\nname = "Z"\nmax_deg = 100.0\n')
    assert "motor.8.finger (motor Z): Field required" in load_error(a)
    from tests.cli import run

    r = run("profile", "validate", str(a))
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "Traceback" not in r.stderr


def test_an_extended_base_keeps_its_urdf_path_relative_to_its_own_file(tmp_path: Path) -> None:
    from handctl.hardware.sim.urdf import urdf_path
    from tests.test_sim import _external_h1

    (tmp_path / "base").mkdir()
    base = _external_h1(tmp_path / "base")  # base/H1-urdf.toml with path = "H1.urdf"
    mine = tmp_path / "mine.toml"
    mine.write_text('extends = "base/H1-urdf.toml"\nname = "H1-urdf-mine"\n')
    profile = load_profile(mine)
    assert profile.urdf is not None and profile.urdf.path == "base/H1.urdf"
    assert urdf_path(profile) == urdf_path(base) and urdf_path(profile).is_file()


def test_a_profile_saved_with_a_byte_order_mark_loads(tmp_path: Path) -> None:
    # Windows editors start UTF-8 files with a BOM; it was "not valid TOML" at line 1.
    path = tmp_path / "bom.toml"
    path.write_bytes(b"\xef\xbb\xbf" + H2_TEXT.replace('"H2"', '"Mão"', 1).encode("utf-8"))
    profile = load_profile(path)
    assert profile.name == "Mão" and profile.motor_names == load_profile("H2").motor_names


def test_a_smallest_diameter_above_the_largest_is_refused(tmp_path: Path) -> None:
    # Every object was refused at grasp time: below min_diameter_mm, or above D_h.
    path = write_variant(tmp_path, "min_diameter_mm = 27.5", "min_diameter_mm = 100.0")
    message = load_error(path)
    assert "dimensions: min_diameter_mm 100 must be below D_h_in 3.7 (94.0 mm)" in message


def test_profile_validate_warns_of_what_loads_but_is_likely_a_mistake(tmp_path: Path) -> None:
    """A builder who puts another servo on a sensed motor keeps the sensor's MG996R
    calibration, and its torque reads wrong with no word; a threshold on an unsensed motor
    does nothing on the simulated or serial hand."""
    from tests.cli import run

    path = tmp_path / "lab.toml"
    path.write_text(
        'extends = "H2"\nname = "lab"\ndescription = "H2 with a DS3218 on the ring"\n'
        # Its stall current on its own torque line (0.9 + 20 / 7.1 A): else the servo's
        # numbers disagree, a warning of their own (the test below).
        "[servos.DS3218]\nstall_torque_lbin = 20.0\nstall_current_a = 3.7\n"
        "no_load_current_a = 0.9\ntorque_lbin_per_a = 7.1\n"
        '[[motor]]\nname = "R"\nservo = "DS3218"\n'
        '[[motor]]\nname = "T1"\nthreshold_lbin = 1.0\n'
    )
    r = run("profile", "validate", str(path), "--json")
    assert r.returncode == 0, r.stderr
    warnings = json.loads(r.stdout)["warnings"]
    assert len(warnings) == 2, warnings
    assert (
        "motor R: sensor acs712's calibration assumes 0.7 A no-load and 5.3 lb-in/A"
        in (warnings[0])
    )
    assert "its torque reads 75% of the load" in warnings[0]
    assert warnings[1].startswith("motor T1: threshold_lbin 1 with no sensor")
    assert [ln for ln in r.stderr.splitlines() if ln.strip()] != []  # said on the terminal too
    built_in = run("profile", "validate", "H2", "--json")
    assert json.loads(built_in.stdout)["warnings"] == []


def test_an_extending_file_listing_one_motor_twice_is_refused(tmp_path: Path) -> None:
    # Both entries merged onto H2's motor I, the second over the first's: the file loaded
    # with threshold 2.0 and no word of the 1.0 above it (a file of its own is refused).
    a = tmp_path / "a.toml"
    a.write_text(
        'extends = "H2"\nname = "A"\n[[motor]]\nname = "I"\nthreshold_lbin = 1.0\n'
        '[[motor]]\nname = "I"\nthreshold_lbin = 2.0\n'
    )
    message = load_error(a)
    assert "[[motor]] name 'I' is listed twice" in message
    a.write_text(
        'extends = "H2"\nname = "A"\n[[finger]]\nname = "P"\nbase_mm = [0.0, 0.0, -60.0]\n'
        '[[finger]]\nname = "P"\nbase_mm = [0.0, 0.0, -70.0]\n'
    )
    assert "[[finger]] name 'P' is listed twice" in load_error(a)


def test_an_extending_file_named_as_its_base_in_another_case_is_refused(tmp_path: Path) -> None:
    # Grasp stores and networks match hand names in any case: 'h2' would pass for H2.
    a = tmp_path / "a.toml"
    a.write_text('extends = "H2"\nname = "h2"\n')
    assert "name 'h2' is its base's (extends 'H2')" in load_error(a)


def test_a_joint_axis_of_zero_length_is_refused(tmp_path: Path) -> None:
    path = write_variant(
        tmp_path,
        '{ joint = "T2", axis = [0.0, 1.0, 0.0],',
        '{ joint = "T2", axis = [0.0, 0.0, 0.0],',
    )
    message = load_error(path)
    assert "finger.4.links.1 (finger T): joint T2: axis (0, 0, 0) has no direction" in message


def test_a_direct_drive_ratio_of_zero_is_refused(tmp_path: Path) -> None:
    # joint = ratio * (servo - zero_deg): a zero ratio never moves the joint, and the
    # simulator held it with stall torque / ratio (a million N*m).
    path = write_variant(
        tmp_path,
        'direct = { joints = ["T3"], ratios = [1.0]',
        'direct = { joints = ["T3"], ratios = [0.0]',
    )
    message = load_error(path)
    assert "motor.6.direct (motor T3): ratios [0.0]: a ratio must not be 0" in message


def test_a_motor_whose_joints_are_on_another_finger_is_refused(tmp_path: Path) -> None:
    # Contacts are shared among a finger's motors and the operator aims a motor's finger:
    # motor I named finger M, so M's contacts counted as I's.
    path = write_variant(tmp_path, MOTOR_I, MOTOR_I.replace('finger = "I"', 'finger = "M"'))
    message = load_error(path)
    assert "motor I: none of its joints ['I1', 'I2', 'I3'] is on its finger 'M'" in message


@pytest.mark.parametrize("zero_v", ["-2.0", "5.0", "12.0"])
def test_a_current_sensor_resting_outside_its_adc_range_is_refused(
    tmp_path: Path, zero_v: str
) -> None:
    # The part's output at 0 A (what the simulated hand produces): below 0 V every reading
    # clipped to 0 counts, so the simulated cut-off never acted; above vref every reading
    # was a stall.
    text = H2_TEXT.replace(
        "sensitivity_v_per_a = 0.185\nzero_v = 2.5",
        f"sensitivity_v_per_a = 0.185\nzero_v = {zero_v}",
    )
    assert text != H2_TEXT
    path = tmp_path / "variant.toml"
    path.write_text(text)
    message = load_error(path)
    assert f"sensors.acs712: zero_v {float(zero_v):g} V is outside the ADC's range" in message


def test_urdf_of_a_hand_named_with_a_double_hyphen_is_well_formed(tmp_path: Path) -> None:
    # The name went into an XML comment as written, and '--' may not appear in one: the
    # export was not XML (profile urdf --json ended in a ParseError traceback).
    import xml.etree.ElementTree as ET

    from handctl.hardware.sim.urdf import build_urdf
    from tests.cli import run

    path = tmp_path / "mine.toml"
    path.write_text('extends = "H2"\nname = "H2--stiff-"\ndescription = "d"\n')
    root = ET.fromstring(build_urdf(load_profile(path)))
    assert root.get("name") == "H2--stiff-" and len(root.findall("joint")) == 16
    r = run("profile", "urdf", str(path), "--json")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["joints"] == 16


def test_profile_urdf_json_of_an_external_urdf_that_is_not_xml_is_one_line(
    tmp_path: Path,
) -> None:
    from tests.cli import run

    (tmp_path / "hand.urdf").write_text("<robot name='x'><link name='palm'></robot>\n")
    path = tmp_path / "ext.toml"
    path.write_text(
        'name = "ext"\n[schedule]\nstart_s = { A = 0.0 }\n[urdf]\npath = "hand.urdf"\n'
        '[[motor]]\nname = "A"\nfinger = "A"\ndirect = { joints = ["A1"], ratios = [1.0] }\n'
    )
    r = run("profile", "urdf", str(path), "--json")
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    assert r.stderr.count("\n") == 1 and "hand.urdf" in r.stderr and "not well-formed" in r.stderr
    # With --output too: the file was written, then the error said the URDF was no XML.
    out = tmp_path / "out.urdf"
    r = run("profile", "urdf", str(path), "--json", "--output", str(out))
    assert r.returncode == 2 and "not well-formed" in r.stderr, r.stderr
    assert not out.exists()


def test_a_direct_drive_whose_servo_range_passes_its_joint_limits_is_refused(
    tmp_path: Path,
) -> None:
    # joint = ratio * (servo - zero_deg): H2's T3 servo 0..70 turns its joint 0..70, inside
    # the link's 0..70. Servo 0..120 drove the joint 50 degrees into its stop, where an
    # unsensed thumb servo stalls at full current with nothing to release it.
    path = write_variant(
        tmp_path,
        'name = "T3"\nfinger = "T"\nmin_deg = 0.0\nmax_deg = 70.0',
        'name = "T3"\nfinger = "T"\nmin_deg = 0.0\nmax_deg = 120.0',
    )
    message = load_error(path)
    assert (
        "motor T3: servo 0..120 deg turns joint T3 over 0..120 deg (ratio 1, zero_deg 0), "
        "past its limits 0..70 deg" in message
    )
    # A reversed ratio maps the range the other way round.
    path = write_variant(
        tmp_path,
        'direct = { joints = ["T4"], ratios = [1.0], zero_deg = 0.0, kp = 0.6 }',
        'direct = { joints = ["T4"], ratios = [-1.0], zero_deg = 60.0, kp = 0.6 }',
    )
    assert load_profile(path).motor("T4").direct.ratios == [-1.0]  # type: ignore[union-attr]


def test_profile_validate_warns_of_a_step_limit_below_what_the_schedule_asks(
    tmp_path: Path,
) -> None:
    # H2's cubic closes a finger's 105-degree range in 5 s, 0.63 deg per 20 ms period at
    # its fastest: a 0.1-degree step limit made every close trail its schedule unsaid.
    path = tmp_path / "gentle.toml"
    path.write_text(
        'extends = "H2"\nname = "gentle"\ndescription = "d"\n[safety]\nmax_step_deg = 0.1\n'
    )
    assert load_profile(path).warnings() == [
        "safety: max_step_deg 0.1 is below the 0.63 deg per period the controllers ask (the "
        "cubic over 105 deg in t_f_s 5 at rate_hz 50: 0.63; control.stage2_step_deg 0.5): "
        "every close trails its schedule (H1 and H2 use 30)"
    ]
    path.write_text(
        'extends = "H2"\nname = "gentle"\ndescription = "d"\n[safety]\nmax_step_deg = 0.7\n'
    )
    assert load_profile(path).warnings() == []


def test_profile_validate_warns_of_a_stall_current_its_servos_torque_line_never_draws(
    tmp_path: Path,
) -> None:
    """The simulated servo draws no_load + load / torque_lbin_per_a, capped at its stall
    torque, and never reads stall_current_a; the safety layer marks a stall at 90 % of
    stall_current_a. A servo given 3 A (its torque line tops out at 2.49 A) was never released
    in simulation, and one given 2 A was released at 61 % of its stall torque, unsaid."""
    from handctl.hardware.sim.servo import ServoBank

    path = tmp_path / "servo.toml"
    path.write_text(
        'extends = "H2"\nname = "servo"\ndescription = "d"\n'
        "[servos.MG996R]\nstall_current_a = 3.0\n"
    )
    profile = load_profile(path)
    # What the simulated servo draws at and above its stall torque: below the stall mark.
    bank = ServoBank(profile)
    index = profile.motor_names.index("I")
    top_a = bank.current_a(bank.stall_nm * 2)[index]
    assert top_a < 0.9 * 3.0
    assert profile.warnings() == [
        "servo MG996R: stall_current_a 3 A, but its torque line draws 2.49 A at its stall "
        "torque (no_load_current_a 0.7 + stall_torque_lbin 9.5 / torque_lbin_per_a 5.3), as "
        "the simulated hand does: the stall release, at 90% of stall_current_a (2.7 A), "
        "never acts there; make the three agree"
    ]
    path.write_text(
        'extends = "H2"\nname = "servo"\ndescription = "d"\n'
        "[servos.MG996R]\nstall_current_a = 2.0\n"
    )
    assert load_profile(path).warnings() == [
        "servo MG996R: stall_current_a 2 A, but its torque line draws 2.49 A at its stall "
        "torque (no_load_current_a 0.7 + stall_torque_lbin 9.5 / torque_lbin_per_a 5.3), as "
        "the simulated hand does: the stall release, at 90% of stall_current_a (1.8 A), "
        "acts at 5.83 lb-in, 61% of the stall torque; make the three agree"
    ]
    for name in ("H1", "H2"):
        assert load_profile(name).warnings() == []


def test_teach_aim_on_a_motor_the_operator_cannot_aim_is_refused(tmp_path: Path) -> None:
    # The simulated operator aims a directly driven joint on the profile's own finger
    # geometry: H1's tendon thumb with teach_aim loaded, and every teach --auto then
    # failed with "only a directly driven joint can be aimed".
    path = tmp_path / "aim.toml"
    path.write_text('extends = "H1"\nname = "aim"\n[[motor]]\nname = "T"\nteach_aim = true\n')
    message = load_error(path)
    assert "motor.0: motor T: teach_aim needs a direct drive" in message
    # A [urdf] hand has no [[finger]] links to aim on ("its finger has no geometry to aim").
    path.write_text(
        'name = "ext"\n[schedule]\nstart_s = { A = 0.0 }\n[urdf]\npath = "hand.urdf"\n'
        '[[motor]]\nname = "A"\nfinger = "A"\nteach_aim = true\n'
        'direct = { joints = ["A1"], ratios = [1.0] }\n'
    )
    assert "motors ['A']: teach_aim needs the profile's [[finger]] geometry" in load_error(path)


def test_a_palm_whose_palmar_face_is_not_at_y_zero_is_refused(tmp_path: Path) -> None:
    # Objects are hung palm_gap_mm out from y = 0, the palmar face: a palm centred at
    # y = 0 (its face 10 mm out) loaded, and every object was then "too large for this
    # hand to be placed in it".
    path = write_variant(
        tmp_path, "center_mm = [-47.5, -10.0, -38.0]", "center_mm = [-47.5, 0.0, -38.0]"
    )
    message = load_error(path)
    assert (
        "palm: its palmar face is at y = 10 mm (center_mm y 0 + half of size_mm y 20); "
        "allowed: y = 0, the hand frame's palm plane (center_mm y = -10)" in message
    )
