"""Calibration files (round trip, stale and foreign ones refused) and the three procedures,
the current one measured over the emulated serial line."""

from __future__ import annotations

import json
import re
import statistics
from pathlib import Path

import pytest

from handctl.calibration.model import (
    Calibration,
    CalibrationError,
    CurrentCal,
    ServoRange,
    ThresholdStat,
    load_calibration,
)
from handctl.calibration.procedures import (
    measure_current,
    parse_ranges,
    servo_ranges,
    thresholds_from_store,
)
from handctl.errors import HandctlError
from handctl.hardware.serial.backend import SerialHand
from handctl.hardware.serial.emulator import Emulator
from handctl.learn.records import GraspRecord
from handctl.learn.store import GraspStore
from handctl.objects import catalog
from handctl.profile import builtin_profiles, load_profile
from handctl.units import lbin_to_nm, nm_to_lbin
from tests.cli import run, start

H2 = load_profile("H2")


def _full(profile=H2) -> Calibration:
    cal = Calibration.blank(profile, "lab-h2")
    cal.servo["I"] = ServoRange(0.0, 610.0, 105.0, 1790.0)
    cal.current["M"] = CurrentCal(2.531, 0.181, 0.69, 5.3)
    cal.thresholds["R"] = ThresholdStat(0.97, 0.31, 12)
    return cal


def test_round_trip(tmp_path: Path) -> None:
    cal = _full()
    path = cal.save(tmp_path / "lab-h2.json")
    back = load_calibration(path, H2)
    assert back.to_json() == cal.to_json()
    assert back.servo_range("I").angle_to_us(105.0) == pytest.approx(1790.0)
    assert back.servo_range("M") == ServoRange()  # not measured: the standard map
    assert back.current_cal(H2, "M") == cal.current["M"]
    assert back.current_cal(H2, "I").zero_v == H2.sensors["acs712"].calibration.zero_v
    assert back.current_cal(H2, "T1") is None


def test_stale_foreign_and_damaged_calibrations_are_refused(tmp_path: Path) -> None:
    path = _full().save(tmp_path / "lab-h2.json")
    # The same hand's profile, edited after calibrating: a different digest.
    text = (
        builtin_profiles()["H2"]
        .read_text()
        .replace("threshold_lbin = 1.43", "threshold_lbin = 1.5")
    )
    edited = tmp_path / "H2.toml"
    edited.write_text(text)
    with pytest.raises(CalibrationError, match="stale calibration"):
        load_calibration(path, load_profile(edited))
    with pytest.raises(CalibrationError, match="for profile 'H2', not 'H1'"):
        load_calibration(path, load_profile("H1"))
    data = json.loads(path.read_text())
    for change, match in [
        ({"schema": 2}, "schema 2"),
        ({"servo": {"I": {"deg_lo": 0, "us_lo": 5, "deg_hi": 0, "us_hi": 9}}}, "two distinct"),
        ({"current": {"Q": {**data["current"]["M"]}}}, "unknown motor"),
    ]:
        bad = tmp_path / "bad.json"
        bad.write_text(json.dumps({**data, **change}))
        with pytest.raises(
            CalibrationError if match != "unknown motor" else Exception, match=match
        ):
            load_calibration(bad, H2)
    (tmp_path / "junk.json").write_text("{not json")
    with pytest.raises(CalibrationError, match="bad JSON"):
        load_calibration(tmp_path / "junk.json", H2)


def test_tuning_the_simulator_leaves_a_real_hands_calibration_valid(tmp_path: Path) -> None:
    """Raising the simulator's solver iterations (20 to 100 on 2026-12-15) made every H2
    calibration file stale, though no servo, sensor or threshold changed. Files are tied to
    the hardware digest, which leaves the simulator-only settings out; a file from before,
    holding the full digest, still loads; a threshold change is still stale."""
    path = _full().save(tmp_path / "lab-h2.json")
    text = builtin_profiles()["H2"].read_text()
    assert "solver_iterations = 100" in text and "physics_hz = 250.0" in text
    tuned = tmp_path / "H2.toml"
    tuned.write_text(
        text.replace("solver_iterations = 100", "solver_iterations = 40").replace(
            "physics_hz = 250.0", "physics_hz = 500.0"
        )
    )
    h2, sim_tuned = load_profile("H2"), load_profile(tuned)
    assert sim_tuned.digest != h2.digest and sim_tuned.hardware_digest == h2.hardware_digest
    assert load_calibration(path, sim_tuned).profile_digest == h2.hardware_digest
    old = json.loads(path.read_text())
    old["profile_digest"] = h2.digest  # written before the hardware digest existed
    (tmp_path / "old.json").write_text(json.dumps(old))
    assert load_calibration(tmp_path / "old.json", h2).hand_id == "lab-h2"
    edited = tmp_path / "H2-edited.toml"
    edited.write_text(text.replace("threshold_lbin = 1.43", "threshold_lbin = 1.5"))
    with pytest.raises(CalibrationError, match="stale calibration"):
        load_calibration(path, load_profile(edited))


def test_a_stale_calibration_is_one_line_from_the_cli(tmp_path: Path) -> None:
    path = _full(load_profile("H1")).save(tmp_path / "old.json")
    r = run(
        "grasp", "--backend", "serial", "--port", str(tmp_path / "none"), "--calibration",
        str(path), "--hand", "H2", "--object", "C22", "--angles", "I=40", cwd=tmp_path,
    )  # fmt: skip
    assert r.returncode == 2
    assert r.stderr.count("\n") == 1 and "not 'H2'" in r.stderr
    assert "Traceback" not in r.stderr


def test_current_calibration_over_the_line_removes_a_zero_drift(tmp_path: Path) -> None:
    drift = 0.05  # V: a sensor whose zero sits 50 mV above the datasheet's 2.5 V
    with Emulator(H2, tmp_path / "hand", zero_drift_v=drift, line_timing=False) as emu:
        with SerialHand(H2, str(emu.link), pace=False, reply_timeout_s=0.25) as hand:
            measured = measure_current(hand, samples=20, known_current_a=None)
            raw = [hand.step().motors["I"].torque_nm for _ in range(20)]
        cal = Calibration.blank(H2, "lab-h2")
        cal.current.update(measured)
        with SerialHand(
            H2, str(emu.link), pace=False, calibration=cal, reply_timeout_s=0.25
        ) as hand:
            fixed = [hand.step().motors["I"].torque_nm for _ in range(20)]
    for name, c in measured.items():
        assert c.zero_v == pytest.approx(2.5 + drift, abs=0.01), name
        servo = H2.servos[H2.motor(name).servo]
        assert c.no_load_current_a == pytest.approx(servo.no_load_current_a, abs=0.05)
    # Uncalibrated, the drift reads as a torque near the index's grasp threshold; calibrated,
    # the idle finger reads about nothing.
    assert nm_to_lbin(statistics.fmean(raw)) > 1.0
    assert abs(nm_to_lbin(statistics.fmean(fixed))) < 0.2


def test_thresholds_are_the_mean_and_spread_of_taught_final_torques(tmp_path: Path) -> None:
    db = tmp_path / "grasps.db"
    torques = {"I": [1.2, 1.5, 1.7], "M": [1.0, 1.3, 1.1], "P": [0.5]}  # lb-in
    with GraspStore(db) as store:
        for k in range(3):
            t = {n: lbin_to_nm(v[k]) for n, v in torques.items() if k < len(v)}
            active = list(t)
            angles = {n: 40.0 + k for n in active}
            store.add(GraspRecord.of(H2, catalog()["C22"], 1.0 + k, angles, active, torques_nm=t))
    stats = thresholds_from_store(H2, db)
    assert set(stats) == {"I", "M"}  # one grasp of P is no spread
    for name in ("I", "M"):
        assert stats[name].n == 3
        assert stats[name].mean_lbin == pytest.approx(statistics.fmean(torques[name]), abs=1e-3)
        assert stats[name].sd_lbin == pytest.approx(statistics.stdev(torques[name]), abs=1e-3)
    with pytest.raises(CalibrationError, match="fewer than"):
        thresholds_from_store(load_profile("H1"), db)


def test_servo_ranges_and_their_one_line_errors() -> None:
    ranges = servo_ranges(H2, parse_ranges(["i=600:1800"], H2))
    assert ranges["I"].angle_to_us(H2.motor("I").max_deg) == pytest.approx(1800)
    # the standard map, its pulses at the limits rounded to 0.01 us (1666.67 at 105 deg)
    assert ranges["M"].angle_to_us(90.0) == pytest.approx(1500, abs=0.005)
    for bad in ["I=600", "I=a:b", "I=700:700", "Z=600:1800"]:
        with pytest.raises(HandctlError, match=r"--range|unknown motor"):
            parse_ranges([bad], H2)


def test_calibrate_servo_cli_writes_the_file_and_keeps_other_sections(tmp_path: Path) -> None:
    path = _full().save(tmp_path / "calibration.json")
    r = run(
        "calibrate", "servo", "--hand-id", "lab-h2", "--range", "M=550:1700",
        "--out", str(path), "--json", cwd=tmp_path,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    data = json.loads(r.stdout)
    assert data["servo"]["M"] == {"deg_lo": 0.0, "us_lo": 550.0, "deg_hi": 105.0, "us_hi": 1700.0}
    back = load_calibration(path, H2)
    assert back.thresholds == _full().thresholds  # other sections kept
    r = run("calibrate", "servo", "--hand-id", "x y", cwd=tmp_path)
    assert r.returncode == 2 and r.stderr.startswith("handctl: error: hand id")


def test_calibrate_out_empty_is_named_as_given(tmp_path: Path) -> None:
    """--out '' was read as Path('') and refused as "--out '.' is a directory", a value the
    user never typed (an unset shell variable)."""
    r = run("calibrate", "servo", "--hand-id", "lab-h2", "--range", "M=550:1700", "--out", "",
            cwd=tmp_path)  # fmt: skip
    assert r.returncode == 2 and r.stdout == "", r.stdout
    assert r.stderr == "handctl: error: --out '' is empty; give a .json file name\n"
    assert list(tmp_path.iterdir()) == []


def test_calibrate_current_cli_over_the_emulator_and_grasp_uses_the_file(tmp_path: Path) -> None:
    with Emulator(H2, tmp_path / "hand", zero_drift_v=0.04) as emu:
        r = run(
            "calibrate", "current", "--hand-id", "lab-h2", "--port", str(emu.link),
            "--samples", "10", "--known-current", "0.7", "--json", cwd=tmp_path,
        )  # fmt: skip
    assert r.returncode == 0, r.stderr
    data = json.loads(r.stdout)
    assert data["file"] == "calibration/lab-h2.json"
    cal = load_calibration(tmp_path / data["file"], H2)
    for name in ("I", "M", "R", "P"):
        assert cal.current[name].zero_v == pytest.approx(2.54, abs=0.01)
        # Fitted from the idle servos' known 0.7 A: near the datasheet's 185 mV/A.
        assert cal.current[name].sensitivity_v_per_a == pytest.approx(0.185, rel=0.1)
    r = run("calibrate", "current", "--hand-id", "lab-h2", "--port", str(tmp_path / "gone"),
            cwd=tmp_path)  # fmt: skip
    assert r.returncode == 2 and "cannot open port" in r.stderr
    assert load_calibration(tmp_path / data["file"], H2).to_json() == cal.to_json()  # untouched


def test_calibrate_check_reads_a_wired_hand_without_moving_it(tmp_path: Path) -> None:
    """`calibrate check`: what answers, and each sensor at rest, with every servo unpowered
    (the emulator received only zero pulses); a dead sensor (0 V: an unpowered ACS712) and
    one far off its zero are named, exit 1; nothing is written."""
    with Emulator(H2, tmp_path / "hand", line_timing=False) as emu:
        r = run("calibrate", "check", "--port", str(emu.link), "--json", cwd=tmp_path)
        sent = set(emu.received)
    assert r.returncode == 0, r.stderr
    data = json.loads(r.stdout)
    assert data["device"]["kind"] == "emulator" and data["device"]["protocol"] == 1
    assert data["ok"] is True and data["problems"] == []
    assert list(data["sensors"]) == ["I", "M", "R", "P"]  # H2's sensed motors, wire order
    for s in data["sensors"].values():
        assert s["status"] == "ok" and s["volts"] == pytest.approx(2.5, abs=0.02)
    assert sent == {(0,) * len(H2.motors)}  # not a single pulse: nothing moved
    with Emulator(H2, tmp_path / "hand", zero_drift_v=-2.5) as emu:
        r = run("calibrate", "check", "--port", str(emu.link), "--json", cwd=tmp_path)
    assert r.returncode == 1, r.stderr
    data = json.loads(r.stdout)
    assert data["ok"] is False
    assert data["sensors"]["I"]["status"] == "dead"
    assert "unpowered, unplugged or shorted" in data["sensors"]["I"]["problem"]
    assert {s["status"] for s in data["sensors"].values()} == {"dead"}
    assert len(data["problems"]) == 4
    # 0.2 V off its zero is about 1.1 A with nothing drawing current.
    with Emulator(H2, tmp_path / "hand", zero_drift_v=0.2) as emu:
        r = run("calibrate", "check", "--port", str(emu.link), "--json", cwd=tmp_path)
    assert r.returncode == 1
    data = json.loads(r.stdout)
    statuses = {m: s["status"] for m, s in data["sensors"].items()}
    assert statuses == {"I": "offset", "M": "offset", "R": "offset", "P": "offset"}
    assert data["sensors"]["I"]["amps"] == pytest.approx(0.2 / 0.185, rel=0.1)
    assert not (tmp_path / "calibration").exists()
    # Once `calibrate current` measured that zero, --calibration reads through it: ok.
    with Emulator(H2, tmp_path / "hand", zero_drift_v=0.2, line_timing=False) as emu:
        link = str(emu.link)
        r = run("calibrate", "current", "--hand-id", "drift", "--port", link, "--samples", "10",
                cwd=tmp_path)  # fmt: skip
        assert r.returncode == 0, r.stderr
        r = run("calibrate", "check", "--port", link, "--calibration", "drift", "--json",
                cwd=tmp_path)  # fmt: skip
    assert r.returncode == 0, r.stderr
    data = json.loads(r.stdout)
    assert data["ok"] is True and abs(data["sensors"]["I"]["amps"]) < 0.1


def test_check_hand_names_a_pad_pressed_at_rest() -> None:
    """A pad that reads pressed with nothing in the hand (a short) is named by motor and
    number; one pressed in a minority of readings is not (a bump)."""
    import itertools

    from handctl.calibration.procedures import check_hand
    from handctl.hardware.serial.drivers import DeviceSample

    hand = SerialHand(H2, "loop://")  # never opened: its readings are given below
    # Live sensors at their 2.5 V zero (512 counts, noise of a count); I's first pad is
    # shorted (bit 0 in every reading), M's first pad (bit 2) bumped in 3 readings of 10.
    noise = itertools.cycle([(511, 512, 513, 512), (512, 513, 512, 511)])
    bits = itertools.cycle([0b101, 0b101, 0b101] + [0b001] * 7)
    hand.relaxed_sample = lambda: DeviceSample(next(noise), next(bits))  # type: ignore[method-assign]
    sensors, pads = check_hand(hand, samples=10)
    assert [c.status for c in sensors] == ["ok"] * 4
    assert pads == [
        "motor I's pad 1 reads pressed with nothing in the hand (10 of 10 readings): a "
        "short, or something touching it"
    ]


def test_calibrate_current_holds_a_mirrored_servo_open_at_its_calibrated_pulse(
    tmp_path: Path,
) -> None:
    """`calibrate current` held the hand "open" through the standard servo map whatever the
    file said, so a mirrored thumb servo (T3: 2500 us open, 1722 us closed) was sent 500 us:
    its closed side, past its stop, on a motor with no current sensor and so no cut-off."""
    r = run("calibrate", "servo", "--hand-id", "mir", "--range", "T3=2500:1722", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    with Emulator(H2, tmp_path / "hand", mirrored=["T3"], line_timing=False) as emu:
        r = run(
            "calibrate", "current", "--hand-id", "mir", "--port", str(emu.link),
            "--samples", "10", cwd=tmp_path,
        )  # fmt: skip
        assert r.returncode == 0, r.stderr
        t3 = H2.motor_names.index("T3")
        sent = {pulses[t3] for pulses in emu.received}
    assert sent == {0, 2500}  # off while the zeros are read, then open at its open pulse
    cal = load_calibration(tmp_path / "calibration" / "mir.json", H2)
    assert cal.servo["T3"].us_lo == 2500.0 and set(cal.current) == {"I", "M", "R", "P"}


@pytest.mark.parametrize("samples", ["4", "5001", "100000000"])
def test_calibrate_current_samples_out_of_range_is_one_line_before_the_port(
    tmp_path: Path, samples: str
) -> None:
    """--samples 100000000 was taken (days of readings); 4 was refused only once the port
    was open. Both are one line naming the allowed range, before any port is touched."""
    r = run("calibrate", "current", "--hand-id", "lab-h2", "--port", str(tmp_path / "gone"),
            "--samples", samples, cwd=tmp_path)  # fmt: skip
    assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
    assert f"--samples {samples} must be within 5..5000" in r.stderr, r.stderr
    assert "cannot open port" not in r.stderr and not (tmp_path / "calibration").exists()


def test_a_failed_calibration_leaves_no_empty_calibration_folder(tmp_path: Path) -> None:
    # the default calibration/ folder was once made before the port was even opened
    r = run("calibrate", "current", "--hand-id", "lab-h2", "--port", str(tmp_path / "gone"),
            cwd=tmp_path)  # fmt: skip
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "cannot open port" in r.stderr
    r = run("calibrate", "thresholds", "--hand-id", "lab-h2", "--db", "none.sqlite", cwd=tmp_path)
    assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
    assert not (tmp_path / "calibration").exists()
    r = run("calibrate", "servo", "--hand-id", "lab-h2", "--range", "M=550:1700", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "calibration" / "lab-h2.json").is_file()


def test_thresholds_without_a_store_say_to_teach_the_hand_not_to_generate_one(
    tmp_path: Path,
) -> None:
    """The grasp store's own line said `handctl dataset generate` creates one: simulated
    grasps, which calibrate thresholds then leaves out. A physical hand's come from
    teaching it over the serial line."""
    r = run("calibrate", "thresholds", "--hand-id", "lab-h2", "--db", "none.sqlite", cwd=tmp_path)
    assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
    assert "no grasp store at none.sqlite" in r.stderr
    assert "dataset generate" not in r.stderr
    assert "handctl teach --modality keyboard --hand H2 --backend serial" in r.stderr
    assert "--db none.sqlite" in r.stderr


def test_calibrate_help_and_a_missing_port() -> None:
    # markdown help ate "<hand-id>" ("file calibration/.json"); --port spoke of --backend
    r = run("calibrate", "current", "--help", env={"COLUMNS": "200"})
    assert r.returncode == 0, r.stderr
    assert "calibration/HAND-ID.json" in r.stdout and "calibration/.json" not in r.stdout
    assert "--backend" not in r.stdout
    r = run("calibrate", "current", "--hand-id", "lab-h2")
    assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
    assert r.stderr.startswith("handctl: error: calibrate current needs --port")
    # An empty --port spoke of a --backend these commands do not have.
    for command in (("check",), ("current", "--hand-id", "lab-h2")):
        r = run("calibrate", *command, "--port", "")
        assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
        assert r.stderr.startswith(f"handctl: error: calibrate {command[0]} needs --port")
        assert "--backend" not in r.stderr


def test_a_mirrored_servo_is_a_range_whose_pulse_falls_and_safety_stays_in_degrees(
    tmp_path: Path,
) -> None:
    # InMoov hands mount some servos mirrored: closing (a higher angle) must go out as a
    # shorter pulse. The calibration says so by its pulse at max_deg being below the one at
    # min_deg; the profile's limits and step limit still hold in servo degrees.
    t3 = H2.motor("T3")  # 0..70 deg, opens at 0, no current sensor (no torque cut-off)
    cal = Calibration.blank(H2, "lab-h2")
    cal.servo.update(servo_ranges(H2, parse_ranges(["T3=2300:1600"], H2)))
    servo = load_calibration(cal.save(tmp_path / "lab-h2.json"), H2).servo_range("T3")
    assert servo.angle_to_us(t3.min_deg) == pytest.approx(2300)
    assert servo.angle_to_us(t3.max_deg) == pytest.approx(1600)
    assert servo.angle_to_us(35.0) == pytest.approx(1950)  # mirrored about the middle
    assert servo.us_to_angle(servo.angle_to_us(12.5)) == pytest.approx(12.5)
    step = H2.safety.max_step_deg
    us_per_deg = 700 / 70
    with Emulator(H2, tmp_path / "hand", line_timing=False) as emu:
        hand = SerialHand(H2, str(emu.link), calibration=cal, pace=False, reply_timeout_s=0.25)
        with hand:
            assert hand.pulse_range_us()[0] <= 1600 and hand.pulse_range_us()[1] >= 2300
            hand.reset()
            start = len(emu.received)
            hand.command({"T3": 500.0})  # far past max_deg
            for _ in range(4):
                hand.step()
            hand.command({"T3": -90.0})  # far past min_deg
            for _ in range(4):
                hand.step()
        i = H2.motor_names.index("T3")
        sent = [pulses[i] for pulses in list(emu.received)[start:]]
    # Closing: the pulse falls by at most one step limit per period, and stops at max_deg's.
    # (70 deg at 30 deg per period: 30, 60, then the limit)
    assert sent[:4] == [round(2300 - us_per_deg * step * k) for k in (1, 2)] + [1600, 1600]
    # Opening: it rises the same way back to min_deg's, never past it.
    assert sent[4:8] == [round(1600 + us_per_deg * step * k) for k in (1, 2)] + [2300, 2300]
    assert min(sent) == 1600 and max(sent) == 2300


def test_calibrate_servo_one_motor_at_a_time_keeps_the_ones_measured_before(
    tmp_path: Path,
) -> None:
    # A builder jogs one servo, records it, then the next: the second run reset the first
    # motor's measured range to the standard map.
    for spec in ("I=600:1800", "M=550:1700"):
        r = run("calibrate", "servo", "--hand-id", "lab-h2", "--range", spec, cwd=tmp_path)
        assert r.returncode == 0, r.stderr
    assert "kept" in r.stdout  # the table says I's range is the earlier one
    back = load_calibration(tmp_path / "calibration" / "lab-h2.json", H2)
    assert (back.servo["I"].us_lo, back.servo["I"].us_hi) == (600.0, 1800.0)
    assert (back.servo["M"].us_lo, back.servo["M"].us_hi) == (550.0, 1700.0)
    assert back.servo["R"] == servo_ranges(H2, {})["R"]  # never measured: the standard map
    r = run("calibrate", "servo", "--hand-id", "lab-h2", "--fresh", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    back = load_calibration(tmp_path / "calibration" / "lab-h2.json", H2)
    assert back.servo["I"] == servo_ranges(H2, {})["I"]  # --fresh starts over


def test_servo_pulses_outside_the_servo_range_are_refused_at_range_and_at_load(
    tmp_path: Path,
) -> None:
    # I=100:3000 was written, and the hand then refused its CONFIGURE at grasp time (NAK
    # 0403); a Maestro set for 180 degree servos clamps such pulses without a word.
    for bad in ("I=100:1800", "I=600:3000", "I=4999:1", "T3=2501:1600"):
        r = run("calibrate", "servo", "--hand-id", "lab-h2", "--range", bad, cwd=tmp_path)
        assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
        assert f"--range {bad!r}" in r.stderr and "500..2500" in r.stderr
    assert not (tmp_path / "calibration").exists()
    for good in ("I=500:2500", "T3=2500:500"):
        assert parse_ranges([good], H2)
    path = _full().save(tmp_path / "lab-h2.json")
    data = json.loads(path.read_text())
    data["servo"]["I"]["us_hi"] = 9000.0
    path.write_text(json.dumps(data))
    with pytest.raises(CalibrationError, match=r"servo\.I: .*9000.*500\.\.2500"):
        load_calibration(path, H2)


def test_a_motor_given_twice_to_range_is_one_line_naming_both() -> None:
    # the second silently won, so a typo in the motor name of one jogged servo lost it
    for specs in (["I=600:1800", "I=700:1900"], ["I=600:1800", "i=700:1900"]):
        with pytest.raises(CalibrationError, match=r"motor I given twice.*'I=600:1800'"):
            parse_ranges(specs, H2)
    assert parse_ranges(["I=600:1800", "M=700:1900"], H2) == {
        "I": (600.0, 1800.0),
        "M": (700.0, 1900.0),
    }


def test_calibrate_current_refuses_a_stuck_sensor_and_writes_nothing(tmp_path: Path) -> None:
    # A stuck ADC channel read one value unpowered and powered alike; its zero and a no-load
    # current of 0 A were written as a measurement, and every torque it gave after was 0.
    from tests.cli import emulated_serial_hand

    with emulated_serial_hand(tmp_path, "--fault", "stuck-sensor=M") as options:
        port = options[options.index("--port") + 1]
        r = run("calibrate", "current", "--hand-id", "lab-h2", "--port", port,
                "--samples", "10", cwd=tmp_path)  # fmt: skip
    assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
    assert r.stderr.startswith("handctl: error: motor M: its current sensor read")
    assert "stuck" in r.stderr and "nothing written" in r.stderr
    assert not (tmp_path / "calibration").exists()


def test_a_stale_calibration_says_the_way_forward_and_following_it_works(tmp_path: Path) -> None:
    # The message said "calibrate again (handctl calibrate ...)", and calibrating again gave
    # the same message: only --fresh writes over a stale file.
    text = builtin_profiles()["H2"].read_text()
    edited = tmp_path / "H2.toml"
    edited.write_text(text.replace("threshold_lbin = 1.43", "threshold_lbin = 1.5"))
    path = _full().save(tmp_path / "lab-h2.json")
    argv = ["calibrate", "servo", "--hand-id", "lab-h2", "--hand", str(edited), "--out", str(path)]
    r = run(*argv, cwd=tmp_path)
    assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
    assert "stale calibration" in r.stderr and "--hand-id lab-h2 --fresh" in r.stderr
    r = run(*argv, "--fresh", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    now = load_profile(edited)
    assert load_calibration(path, now).profile_digest == now.hardware_digest
    argv_h1 = ["calibrate", "servo", "--hand-id", "lab-h2", "--hand", "H1", "--out", str(path)]
    r = run(*argv_h1, cwd=tmp_path)
    assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
    assert "for profile 'H2', not 'H1'" in r.stderr and "--hand" in r.stderr


@pytest.mark.parametrize(
    ("edit", "match"),
    [
        (lambda d: d["thresholds"]["R"].update(mean_lbin=float("nan")), r"thresholds\.R: .*finite"),
        (lambda d: d["thresholds"]["R"].update(sd_lbin=-0.1), r"thresholds\.R: .*sd_lbin"),
        (lambda d: d["thresholds"]["R"].update(n="12"), r"thresholds\.R: .*n must be"),
        (lambda d: d["servo"]["I"].update(us_lo=True), r"servo\.I: .*finite"),
        (lambda d: d["servo"]["I"].pop("us_lo"), r"servo\.I: missing us_lo"),
        (lambda d: d["current"]["M"].update(offset=1), r"current\.M: unknown key 'offset'"),
        (lambda d: d["servo"].update(i=d["servo"].pop("I")), r"lab-h2\.json: servo\.i: unknown"),
        (lambda d: d.update(schema=True), r"schema True"),
        # A misspelt section was read as empty: its servo maps the standard map's (a
        # mirrored servo turned the wrong way), its gains the profile's, without a word.
        (lambda d: d.update(servos=d.pop("servo")), r"lab-h2\.json: unknown key 'servos'"),
        (lambda d: d.update(Current=d.pop("current")), r"unknown key 'Current' \(keys: schema"),
    ],
)
def test_a_hand_edited_calibration_is_refused_in_one_line_naming_the_file_and_key(
    tmp_path: Path, edit, match: str
) -> None:
    # A NaN threshold, a true for a number, a missing servo point (it took the standard
    # map's) loaded as if measured; an unknown motor's message named no file.
    path = _full().save(tmp_path / "lab-h2.json")
    data = json.loads(path.read_text())
    edit(data)
    path.write_text(json.dumps(data))
    with pytest.raises(CalibrationError, match=match):
        load_calibration(path, H2)


def test_a_truncated_calibration_says_where_the_json_ends(tmp_path: Path) -> None:
    path = _full().save(tmp_path / "lab-h2.json")
    path.write_text(path.read_text()[:150])
    r = run("calibrate", "servo", "--hand-id", "lab-h2", "--out", str(path), cwd=tmp_path)
    assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
    assert "bad JSON" in r.stderr and "at line" in r.stderr and "column" in r.stderr


def test_a_known_current_that_cannot_be_the_idle_servos_is_refused(tmp_path: Path) -> None:
    # --known-current 50 wrote a gain of 2.6 mV/A and 1e-9 one of 1.3e8 V/A, exit 0; inf said
    # the idle servo read "not above its zero" when it was 130 mV above it.
    with (
        Emulator(H2, tmp_path / "hand", line_timing=False) as emu,
        SerialHand(H2, str(emu.link), pace=False, reply_timeout_s=0.25) as hand,
    ):
        for bad in (float("inf"), float("nan"), 0.0):
            with pytest.raises(CalibrationError, match=r"--known-current \S+: must be a fin"):
                measure_current(hand, samples=5, known_current_a=bad)
        for bad in (50.0, 1e-9):
            with pytest.raises(CalibrationError, match=r"motor I: --known-current .* V/A"):
                measure_current(hand, samples=5, known_current_a=bad)
        fitted = measure_current(hand, samples=5, known_current_a=0.7)
    assert fitted["I"].sensitivity_v_per_a == pytest.approx(0.185, rel=0.1)


def test_thresholds_from_a_store_of_another_hand_say_what_it_holds(tmp_path: Path) -> None:
    # "fewer than 2 taught grasps ... of hand H2" said nothing of the 3 grasps of H1 there,
    # or of H2 grasps taught before the profile changed
    db = tmp_path / "grasps.db"
    h1 = load_profile("H1")
    with GraspStore(db) as store:
        for k in range(3):
            t = {"I": lbin_to_nm(1.0 + 0.1 * k)}
            store.add(
                GraspRecord.of(h1, catalog()["C22"], 1.0 + k, {"I": 40.0}, ["I"], torques_nm=t)
            )
    r = run("calibrate", "thresholds", "--hand-id", "lab-h2", "--db", str(db), cwd=tmp_path)
    assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
    assert "the store holds 3 grasps: H1 3" in r.stderr and "--hand" in r.stderr
    edited = tmp_path / "H1.toml"
    text = builtin_profiles()["H1"].read_text()
    edited.write_text(text.replace("threshold_lbin = 1.43", "threshold_lbin = 1.5", 1))
    with pytest.raises(CalibrationError, match="3 of hand H1 taught on an earlier version"):
        thresholds_from_store(load_profile(edited), db)


def _taught(db: Path, backends_and_torques: list[tuple[str, float]]) -> None:
    """Grasps of C22 on H2 with the index active, one per (backend, index torque in lb-in)."""
    with GraspStore(db) as store:
        for k, (backend, lbin) in enumerate(backends_and_torques):
            store.add(
                GraspRecord.of(H2, catalog()["C22"], 1.0 + 0.5 * k, {"I": 40.0 + k}, ["I"],
                               torques_nm={"I": lbin_to_nm(lbin)}, backend=backend)
            )  # fmt: skip


def test_thresholds_leave_simulated_grasps_out_unless_asked(tmp_path: Path) -> None:
    """A real hand's thresholds (`calibrate thresholds --hand-id lab-h2`) took every grasp of
    the profile, the simulated hand's too, as measurements of that hand."""
    db = tmp_path / "grasps.db"
    real = [("serial", 1.2), ("serial", 1.6), ("", 1.4)]  # "": stored before backends were kept
    # handctl emulate behind the serial backend is a simulation too
    simulated = [("sim", 3.0), ("sim", 3.1), ("serial-emulated", 2.9)]
    _taught(db, real + simulated)
    args = ("calibrate", "thresholds", "--hand-id", "lab-h2", "--db", str(db), "--json")
    r = run(*args, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    data = json.loads(r.stdout)
    index = data["thresholds"]["I"]
    assert index["n"] == 3
    assert index["mean_lbin"] == pytest.approx(statistics.fmean(t for _, t in real), abs=1e-3)
    assert data["grasps"] == {
        "used": 3, "unknown_backend": 1, "simulated": 3, "include_simulated": False
    }  # fmt: skip
    r = run(*args, "--include-simulated", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    data = json.loads(r.stdout)
    assert data["thresholds"]["I"]["n"] == 6
    everything = [t for _, t in real + simulated]
    assert data["thresholds"]["I"]["mean_lbin"] == pytest.approx(
        statistics.fmean(everything), abs=1e-3
    )
    assert data["grasps"] == {
        "used": 6, "unknown_backend": 1, "simulated": 3, "include_simulated": True
    }  # fmt: skip
    text = run(*args[:-1], "--fresh", cwd=tmp_path)
    assert text.returncode == 0, text.stderr
    shown = " ".join(text.stdout.split())  # as the terminal's width wrapped it
    assert "from 3 grasp(s), 1 of them on an unknown backend" in shown
    assert "3 simulated grasp(s) left out (--include-simulated takes them)" in shown


def test_tuning_the_simulator_keeps_a_real_hands_taught_grasps(tmp_path: Path) -> None:
    """Every grasp carried the full profile digest, so a change to the simulator's settings
    alone (solver iterations) orphaned a lab's taught grasps: `calibrate thresholds` and
    `grasp --pattern taught` saw none, as calibration files had been orphaned before. A
    physical hand's grasp records the hardware digest and is kept; a simulated one records
    the full digest and is left behind, since its torques came from the old simulator."""
    from handctl.learn.taught import nearest_taught

    db = tmp_path / "grasps.db"
    _taught(db, [("serial", 1.2), ("serial", 1.6), ("sim", 3.0), ("sim", 3.1)])
    text = builtin_profiles()["H2"].read_text()
    tuned = tmp_path / "H2.toml"
    tuned.write_text(text.replace("solver_iterations = 100", "solver_iterations = 40"))
    h2, sim_tuned = load_profile("H2"), load_profile(tuned)
    with GraspStore(db, create=False) as store:
        digests = {r.backend: r.profile_digest for r in store.grasps()}
    assert digests == {"serial": h2.hardware_digest, "sim": h2.digest}
    r = run("calibrate", "thresholds", "--hand", str(tuned), "--hand-id", "lab-h2",
            "--db", str(db), "--include-simulated", "--json", cwd=tmp_path)  # fmt: skip
    assert r.returncode == 0, r.stderr
    index = json.loads(r.stdout)["thresholds"]["I"]
    assert index["n"] == 2 and index["mean_lbin"] == pytest.approx(1.4, abs=1e-3)
    # The nearest taught grasp of C22 at 2.0 in is the sim one there (k=2), now stale: the
    # serial one at 1.5 in is taken instead.
    assert nearest_taught(h2, catalog()["C22"], 2.0, db=db).backend == "sim"
    record = nearest_taught(sim_tuned, catalog()["C22"], 2.0, db=db)
    assert (record.backend, record.height_in) == ("serial", 1.5)
    # Editing what the hand is (a threshold) still leaves every grasp behind.
    edited = tmp_path / "H2-edited.toml"
    edited.write_text(text.replace("threshold_lbin = 1.43", "threshold_lbin = 1.5", 1))
    with pytest.raises(CalibrationError, match="4 of hand H2 taught on an earlier version"):
        thresholds_from_store(load_profile(edited), db, include_simulated=True)


def test_thresholds_from_only_simulated_grasps_say_so_and_name_the_option(tmp_path: Path) -> None:
    db = tmp_path / "grasps.db"
    _taught(db, [("sim", 1.2), ("sim", 1.5), ("sim", 1.3), ("serial", 1.4)])
    r = run("calibrate", "thresholds", "--hand-id", "lab-h2", "--db", str(db), cwd=tmp_path)
    assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
    assert "fewer than 2 taught grasps" in r.stderr and "not simulated" in r.stderr
    assert "3 of this profile version taught on the simulated hand or an emulator" in r.stderr
    assert "--include-simulated takes them" in r.stderr
    assert not (tmp_path / "calibration").exists()  # nothing written
    stats = thresholds_from_store(H2, db, include_simulated=True)
    assert stats["I"].n == 4


def test_a_hand_id_ending_in_json_is_refused(tmp_path: Path) -> None:
    # --hand-id x.json wrote calibration/x.json.json, which --calibration x.json (read as a
    # path) could not find
    r = run("calibrate", "servo", "--hand-id", "lab.json", cwd=tmp_path)
    assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
    assert "'lab.json'" in r.stderr and "give 'lab'" in r.stderr
    assert not (tmp_path / "calibration").exists()


def test_a_calibration_folder_that_is_a_file_is_named_as_the_folder(tmp_path: Path) -> None:
    # said "--out '.../lab-h2.json': directory ... does not exist": no --out was given
    (tmp_path / "cal").write_text("not a folder")
    r = run("calibrate", "servo", "--hand-id", "lab-h2", cwd=tmp_path,
            env={"HANDCTL_CALIBRATION_DIR": str(tmp_path / "cal")})  # fmt: skip
    assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
    assert "--out" not in r.stderr
    assert "$HANDCTL_CALIBRATION_DIR" in r.stderr and "is not a directory" in r.stderr


def test_calibrate_json_keys_are_the_documented_ones(tmp_path: Path) -> None:
    readme = (Path(__file__).parents[1] / "calibration" / "README.md").read_text()
    r = run("calibrate", "servo", "--hand-id", "lab-h2", "--range", "I=600:1800", "--json",
            cwd=tmp_path)  # fmt: skip
    assert r.returncode == 0, r.stderr
    data = json.loads(r.stdout)
    assert set(data) == {"file", "hand_id", "profile", "servo"}
    for key in data:
        assert f"`{key}`" in readme.split("## `--json` output")[1].split("## ")[0], key
    assert set(data["servo"]["I"]) == {"deg_lo", "us_lo", "deg_hi", "us_hi"}
    db = tmp_path / "grasps.db"
    _taught(db, [("serial", 1.2), ("serial", 1.5)])
    r = run("calibrate", "thresholds", "--hand-id", "lab-h2", "--db", str(db), "--json",
            cwd=tmp_path)  # fmt: skip
    assert r.returncode == 0, r.stderr
    data = json.loads(r.stdout)
    assert set(data) == {"file", "hand_id", "profile", "thresholds", "grasps", "dropped"}
    section = readme.split("## `--json` output")[1].split("## ")[0]
    for key in [*data, *data["grasps"]]:
        assert f"`{key}`" in section, key


def test_a_servo_calibrated_while_current_is_measured_is_kept(tmp_path: Path) -> None:
    """Each command read the file when it started and wrote it whole when done: a servo
    range recorded in another terminal while `calibrate current` measured was lost without a
    word. Both sections are kept now; a section two runs both wrote is refused in one line."""
    import time

    cal_file = tmp_path / "lab-h2.json"
    common = ["--hand-id", "lab-h2", "--out", str(cal_file)]
    r = run("calibrate", "servo", *common, "--range", "M=550:1700", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    with Emulator(H2, tmp_path / "hand") as emu:
        args = ["calibrate", "current", *common, "--port", str(emu.link), "--samples", "400"]
        current = start(*args, cwd=tmp_path)
        try:
            deadline = time.monotonic() + 60
            # Talking to the hand: it has read the file, and measures for many seconds more.
            while emu.device is None or emu.device.rx_frames == 0:
                assert current.poll() is None and time.monotonic() < deadline, current.stderr
                time.sleep(0.05)
            servo = run("calibrate", "servo", *common, "--range", "I=600:1800", cwd=tmp_path)
            assert current.poll() is None, "current finished before servo: nothing was tested"
            _, err = current.communicate(timeout=300)
        finally:
            if current.poll() is None:
                current.kill()
    assert servo.returncode == 0, servo.stderr
    assert current.returncode == 0, err
    back = load_calibration(cal_file, H2)
    assert (back.servo["I"].us_lo, back.servo["I"].us_hi) == (600.0, 1800.0)
    assert (back.servo["M"].us_lo, back.servo["M"].us_hi) == (550.0, 1700.0)
    assert set(back.current) == {"I", "M", "R", "P"}

    # Two runs that both wrote the servo section: the later one is refused, nothing written.
    first = load_calibration(cal_file, H2)
    second = load_calibration(cal_file, H2)
    first.servo["R"] = ServoRange(0.0, 650.0, 105.0, 1750.0)
    first.save(cal_file)
    second.servo["P"] = ServoRange(0.0, 640.0, 105.0, 1740.0)
    with pytest.raises(CalibrationError, match="another calibrate wrote its servo section"):
        second.save(cal_file)
    assert load_calibration(cal_file, H2).servo == first.servo


def test_servo_map_pulses_are_written_rounded_to_a_hundredth_of_a_microsecond(
    tmp_path: Path,
) -> None:
    # The standard map at H2's 105 deg limits was written as 1666.6666666666667 us into a
    # file people edit by hand; a pulse typed with many decimals was kept with all of them.
    r = run("calibrate", "servo", "--hand-id", "lab-h2", "--range", "M=550.123456:1700",
            cwd=tmp_path)  # fmt: skip
    assert r.returncode == 0, r.stderr
    text = (tmp_path / "calibration" / "lab-h2.json").read_text()
    data = json.loads(text)
    assert data["servo"]["I"]["us_hi"] == 1666.67  # 500 + 2000 * 105 / 180
    assert data["servo"]["M"]["us_lo"] == 550.12
    pulses = [v[k] for v in data["servo"].values() for k in ("us_lo", "us_hi")]
    assert all(round(p, 2) == p for p in pulses), pulses
    assert "1666.6666" not in text
    # the rounded file loads, and sends the same whole-microsecond pulses as before
    back = load_calibration(tmp_path / "calibration" / "lab-h2.json", H2)
    i = H2.motor("I")
    for deg in (i.min_deg, 52.5, i.max_deg):
        assert round(back.servo_range("I").angle_to_us(deg)) == round(ServoRange().angle_to_us(deg))


def test_thresholds_again_drop_a_motor_too_few_grasps_now_take_and_say_so(
    tmp_path: Path,
) -> None:
    # A second run from a store where the pinky no longer had two grasps kept its statistics
    # from the first run without a word, as if measured now.
    first, second = tmp_path / "first.db", tmp_path / "second.db"
    for db, motors in ((first, ("I", "P")), (second, ("I",))):
        with GraspStore(db) as store:
            for k in range(3):
                t = {n: lbin_to_nm(1.0 + 0.2 * k) for n in motors}
                store.add(
                    GraspRecord.of(H2, catalog()["C22"], 1.0 + k, {n: 40.0 for n in motors},
                                   list(motors), torques_nm=t, backend="serial")
                )  # fmt: skip
    args = ("calibrate", "thresholds", "--hand-id", "lab-h2", "--json")
    r = run(*args, "--db", str(first), cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert set(json.loads(r.stdout)["thresholds"]) == {"I", "P"}
    r = run(*args, "--db", str(second), cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    data = json.loads(r.stdout)
    assert set(data["thresholds"]) == {"I"} and data["dropped"] == ["P"]
    assert r.stderr.count("\n") == 1, r.stderr
    warning = " ".join(r.stderr.split())
    assert warning.startswith("handctl: warning: motor P: fewer than 2 grasps")
    assert "mean 1.2 lb-in over 3 grasps" in warning and "dropped" in warning
    back = load_calibration(tmp_path / "calibration" / "lab-h2.json", H2)
    assert set(back.thresholds) == {"I"}
    r = run(*args, "--db", str(second), cwd=tmp_path)  # nothing more to drop: no warning
    assert r.returncode == 0 and r.stderr == "" and json.loads(r.stdout)["dropped"] == []


def test_a_current_entry_for_a_motor_without_a_sensor_is_refused_in_one_line(
    tmp_path: Path,
) -> None:
    # current.T1 (H2's thumb has no sensor) loaded and was never used, without a word: the
    # builder believed the thumb's torque was calibrated.
    path = _full().save(tmp_path / "lab-h2.json")
    data = json.loads(path.read_text())
    data["current"]["T1"] = dict(data["current"]["M"])
    path.write_text(json.dumps(data))
    r = run(
        "grasp", "--backend", "serial", "--port", str(tmp_path / "none"), "--calibration",
        str(path), "--hand", "H2", "--object", "C22", "--angles", "I=40", cwd=tmp_path,
    )  # fmt: skip
    assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
    assert "current.T1: motor T1 has no current sensor" in r.stderr
    assert "sensed motors: I, M, R, P" in r.stderr and "Traceback" not in r.stderr
    r = run("calibrate", "servo", "--hand-id", "lab-h2", "--out", str(path), cwd=tmp_path)
    assert r.returncode == 2 and "current.T1" in r.stderr
    assert json.loads(path.read_text()) == data  # nothing written


def _sensed_gang(tmp_path: Path) -> Path:
    """H2 with its index on two ganged servos (one sensor reads both): a builder's hand."""
    text = builtin_profiles()["H2"].read_text()
    gang = tmp_path / "H2-gang.toml"
    gang.write_text(text.replace('[[motor]]\nname = "I"\n', '[[motor]]\nname = "I"\nservos = 2\n'))
    assert load_profile(gang).motor("I").servos == 2
    return gang


def test_known_current_is_one_servos_and_a_gang_takes_its_total(tmp_path: Path) -> None:
    # --known-current asked for "one idle servo" and fitted every sensor with it: the sensor
    # of a ganged pair carries twice that, so its gain was fitted at twice the datasheet's
    # (inside the 0.5..2 times then allowed) and the pair's torque read half.
    gang = _sensed_gang(tmp_path)
    profile = load_profile(gang)
    one = profile.servos["MG996R"].no_load_current_a  # what the emulated servos idle at
    common = ["calibrate", "current", "--hand", str(gang), "--samples", "10", "--json"]
    with Emulator(profile, tmp_path / "hand") as emu:
        for known in ([f"{one:g}"], [f"{one:g}", "--known-current", f"I={2 * one:g}"]):
            r = run(*common, "--hand-id", "lab", "--port", str(emu.link), "--fresh",
                    "--known-current", *known, cwd=tmp_path)  # fmt: skip
            assert r.returncode == 0, r.stderr
            current = json.loads(r.stdout)["current"]
            for name in ("I", "M", "R", "P"):
                assert current[name]["sensitivity_v_per_a"] == pytest.approx(0.185, rel=0.1)
            assert current["I"]["no_load_current_a"] == pytest.approx(2 * one, abs=0.1)
        before = (tmp_path / "calibration" / "lab.json").read_text()
        # the pair's total given as one servo's: I would take twice it, a gain of half
        r = run(*common, "--hand-id", "lab", "--port", str(emu.link),
                "--known-current", f"{2 * one:g}", cwd=tmp_path)  # fmt: skip
    assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
    message = " ".join(r.stderr.split())
    assert message.startswith(f"handctl: error: motor I: --known-current {2 * one:g} A per servo")
    assert "2 ganged servos" in message and "MOTOR=A" in message and "nothing written" in message
    assert (tmp_path / "calibration" / "lab.json").read_text() == before
    for bad, says in (
        ("T1=1.4", "motor T1 has no current sensor"),
        ("I=0", "give a current above 0 A"),
        ("I=x", "give a current above 0 A"),
    ):
        r = run(*common, "--hand-id", "lab", "--port", "none", "--known-current", bad,
                cwd=tmp_path)  # fmt: skip
        assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
        assert f"--known-current {bad!r}" in r.stderr and says in r.stderr
    r = run(*common, "--hand-id", "lab", "--port", "none", "--known-current", "0.7",
            "--known-current", "0.8", cwd=tmp_path)  # fmt: skip
    assert r.returncode == 2 and "given twice" in r.stderr


def _pushing(emu: Emulator, extra_a: dict[str, float], monkeypatch: pytest.MonkeyPatch) -> None:
    """The emulated servos draw ``extra_a`` more (A) per motor while powered: what a finger
    held open against something (or an idle current unlike the profile's) draws."""
    assert emu.hand is not None
    servos = emu.hand.sim.servos
    plain = servos.current_a
    names = list(emu.profile.motor_names)

    def current_a(load_nm):  # type: ignore[no-untyped-def]
        out = plain(load_nm).copy()
        for name, extra in extra_a.items():
            out[names.index(name)] += extra
        return out

    monkeypatch.setattr(servos, "current_a", current_a)


def test_calibrate_current_refuses_a_finger_pushing_on_something_while_open(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # The middle finger, held open against the bench, drew 0.25 A more (about 1.3 lb-in):
    # that was written as its no-load current, so every grasp after took 1.3 lb-in off its
    # torque and closed it that much harder than its 1.23 lb-in threshold.
    args = ["calibrate", "current", "--hand-id", "lab-h2", "--samples", "10", "--json"]
    with Emulator(H2, tmp_path / "hand") as emu:
        _pushing(emu, {"M": 0.25}, monkeypatch)
        r = run(*args, "--port", str(emu.link), cwd=tmp_path)
    assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
    message = " ".join(r.stderr.split())
    assert message.startswith("handctl: error: motor M: draws 0.9")
    assert "more than its MG996R idle at (0.7 A" in message and "pushing on something" in message
    assert "nothing written" in message
    assert not (tmp_path / "calibration").exists()


def test_calibrate_current_warns_of_a_finger_far_above_its_fellows(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # Servos idling at 0.3 A (below the profile's 0.7) and one finger pushing on something at
    # 0.55 A: below what the profile expects, but 0.25 A above the others.
    args = ["calibrate", "current", "--hand-id", "lab-h2", "--samples", "10", "--json"]
    with Emulator(H2, tmp_path / "hand") as emu:
        _pushing(emu, {"I": -0.4, "M": -0.15, "R": -0.4, "P": -0.4}, monkeypatch)
        r = run(*args, "--port", str(emu.link), cwd=tmp_path)
        assert r.returncode == 0, r.stderr
        assert r.stderr.count("\n") == 1, r.stderr
        warning = " ".join(r.stderr.split())
        assert warning.startswith("handctl: warning: motor M: idles at 0.5")
        assert re.search(r"0\.2[3-7]\d A above the other MG996R motors' 0\.(2[89]|3[01])", warning)
        assert "recorded as measured" in warning
        assert json.loads(r.stdout)["current"]["M"]["no_load_current_a"] == pytest.approx(
            0.55, abs=0.05
        )

    # A gain fitted from one known current gives every motor that no-load current, and put
    # a finger's load (0.15 A here, inside the gain check) in its gain, where it read every
    # current of M 18 % low (cut-off and stall release late): seen, and refused.
    def files() -> dict[Path, bytes]:
        return {p: p.read_bytes() for p in tmp_path.rglob("*.json")}

    before = files()
    assert before  # the first run's file
    with Emulator(H2, tmp_path / "hand") as emu:
        _pushing(emu, {"M": 0.15}, monkeypatch)
        r = run(*args, "--port", str(emu.link), "--known-current", "0.7", cwd=tmp_path)
        assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
        refusal = " ".join(r.stderr.split())
        assert refusal.startswith("handctl: error: motor M: idles at 0.8"), refusal
        assert "would go into its gain" in refusal and "nothing written" in refusal
        assert files() == before
    # Servos idling at 0.55 A and M at 0.7: with the one known current refused; with M's own
    # measured current (M=A), the user's word for M is taken.
    with Emulator(H2, tmp_path / "hand") as emu:
        _pushing(emu, {"I": -0.15, "R": -0.15, "P": -0.15}, monkeypatch)
        known = [*args, "--port", str(emu.link), "--known-current", "0.55"]
        r = run(*known, cwd=tmp_path)
        assert r.returncode == 2 and "would go into its gain" in r.stderr, r.stderr
        r = run(*known, "--known-current", "M=0.7", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["current"]["M"]["no_load_current_a"] == 0.7


def test_calibrate_current_waits_for_the_slowest_servo_to_open_before_reading(
    tmp_path: Path,
) -> None:
    # It read the no-load currents 0.5 s after powering the hand whatever its servos: one
    # that takes 1 s per 60 deg, left anywhere in its 105 deg by the unpowered readings, was
    # still moving (drawing more than idle) when they were taken.
    text = builtin_profiles()["H2"].read_text()
    slow = tmp_path / "H2-slow.toml"
    slow.write_text(text.replace("speed_s_per_60deg = 0.17", "speed_s_per_60deg = 1.0"))
    profile = load_profile(slow)
    travel_s = 105.0 / 60.0  # the fingers' 0..105 deg at 1 s per 60 deg
    samples = 5
    with (
        Emulator(profile, tmp_path / "hand", line_timing=False) as emu,
        SerialHand(profile, str(emu.link), pace=False, reply_timeout_s=0.25) as hand,
    ):
        start_cycles = hand.cycles
        measure_current(hand, samples=samples)
        powered = hand.cycles - start_cycles - samples  # the reset and the settling cycles
    assert powered * hand.control_period_s >= travel_s


def test_known_current_takes_what_a_meter_shows_in_a_or_ma(tmp_path: Path) -> None:
    # A meter on a servo's supply shows 700 mA: '--known-current 700mA' was refused
    args = ["calibrate", "current", "--hand-id", "lab-h2", "--samples", "10", "--json"]
    with Emulator(H2, tmp_path / "hand") as emu:
        r = run(*args, "--port", str(emu.link), "--known-current", "700mA", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    for c in json.loads(r.stdout)["current"].values():
        assert c["sensitivity_v_per_a"] == pytest.approx(0.185, rel=0.1)
        assert c["no_load_current_a"] == 0.7  # the fit puts the meter's reading there
    r = run(*args, "--port", "none", "--known-current", "0,7", cwd=tmp_path)
    assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
    assert "--known-current '0,7'" in r.stderr and "write the decimal point as '.'" in r.stderr
    r = run(*args, "--port", "none", "--known-current", "0.7V", cwd=tmp_path)
    assert r.returncode == 2 and "0.7A or 700mA" in r.stderr


def test_an_unknown_motor_in_an_option_names_the_option() -> None:
    """`--known-current Z=1` (and `--range Z=600:1800`) said "unknown motor 'Z' for hand
    H2" without the option; the line names the option and the value as typed."""
    from handctl.calibration.procedures import parse_known_currents

    with pytest.raises(CalibrationError) as err:
        parse_known_currents(["Z=1"], H2)
    assert str(err.value).startswith("--known-current 'Z=1': unknown motor 'Z' for hand H2")
    with pytest.raises(CalibrationError) as err:
        parse_ranges(["Z=600:1800"], H2)
    assert str(err.value).startswith("--range 'Z=600:1800': unknown motor 'Z'")


def test_an_empty_calibration_name_is_refused_not_read_as_none() -> None:
    """``--calibration ""`` (an unset shell variable, say) drove the serial hand on the
    profile's defaults without a word: the standard servo map sends a mirrored servo the
    wrong way. It is refused in one line, as any other name that finds no file."""
    from handctl.plugins import BackendOptions

    options = BackendOptions(port="/nonexistent", protocol="firmware", calibration="")
    with pytest.raises(CalibrationError, match=r"hand id ''"):
        SerialHand.from_options(H2, options)
    # No calibration at all is still the profile's defaults.
    assert SerialHand.from_options(H2, BackendOptions(port="/nonexistent")).calibration.servo == {}


def test_a_range_whose_pulses_are_almost_one_is_one_line_not_a_traceback(tmp_path: Path) -> None:
    """``--range I=600:600.001`` passed as two pulses and rounded to one (600.0 twice) in the
    map, a ValueError traceback; ``I=600:601`` wrote a map whose every degree is 0.01 us.
    A range is at least as wide as two jog marks may be (20 us), as `calibrate jog` takes."""
    for spec in ("I=600:600.001", "I=600:601", "T3=2500:2490.5"):
        r = run("calibrate", "servo", "--hand-id", "lab-h2", "--range", spec, cwd=tmp_path)
        assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
        assert f"--range {spec!r}" in r.stderr and "at least 20 us apart" in r.stderr, r.stderr
    assert not (tmp_path / "calibration").exists()
    assert parse_ranges(["I=600:620", "T3=2500:2480"], H2) == {
        "I": (600.0, 620.0),
        "T3": (2500.0, 2480.0),
    }


def test_fresh_does_not_drop_the_mirrored_maps_that_hold_the_hand_open(tmp_path: Path) -> None:
    """`calibrate current --fresh` (what a stale file's message says to run) started from a
    blank calibration and held the hand "open" through the standard map: a mirrored index
    was driven to its closed stop and stalled there (2.5 A, written up as a blind spot), a
    mirrored thumb, unsensed, pushed on its stop unseen; `jog --fresh` opened the hand the
    same way. Both are refused, before the port opens, while the file holds falling maps:
    the servo ranges come first (`calibrate servo --fresh`, which moves nothing)."""
    r = run("calibrate", "servo", "--hand-id", "mir", "--range", "T3=2500:1722",
            "--range", "I=2450:1300", cwd=tmp_path)  # fmt: skip
    assert r.returncode == 0, r.stderr
    path = tmp_path / "calibration" / "mir.json"
    before = path.read_text()
    for command in ("current", "jog"):
        r = run("calibrate", command, "--hand-id", "mir", "--port", str(tmp_path / "gone"),
                "--fresh", cwd=tmp_path)  # fmt: skip
        assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
        assert "mirrored" in r.stderr and "I, T3" in r.stderr, r.stderr
        assert "calibrate servo --hand-id mir --fresh" in r.stderr, r.stderr
        assert "cannot open port" not in r.stderr
    # A stale file too (the case --fresh is for): its maps are read as they are.
    data = json.loads(before)
    data["profile_digest"] = "0" * 64
    path.write_text(json.dumps(data))
    r = run("calibrate", "current", "--hand-id", "mir", "--port", str(tmp_path / "gone"),
            "--fresh", cwd=tmp_path)  # fmt: skip
    assert r.returncode == 2 and "mirrored" in r.stderr, r.stderr
    # Recording the ranges afresh (nothing moves) is the way on; then --fresh is not needed.
    r = run("calibrate", "servo", "--hand-id", "mir", "--fresh", "--range", "T3=2500:1722",
            cwd=tmp_path)  # fmt: skip
    assert r.returncode == 0, r.stderr
    r = run("calibrate", "current", "--hand-id", "mir", "--port", str(tmp_path / "gone"),
            cwd=tmp_path)  # fmt: skip
    assert r.returncode == 2 and "cannot open port" in r.stderr, r.stderr


def test_a_finger_stalled_while_open_is_said_to_push_not_to_be_a_blind_spot(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A finger held hard against something (or a servo driven to its stop) drew near its
    stall current while "open": that was refused as a calibration whose cut-off "could never
    act" (its no-load current that high), not as the finger pushing on something, which it is."""
    args = ["calibrate", "current", "--hand-id", "lab-h2", "--samples", "10"]
    with Emulator(H2, tmp_path / "hand") as emu:
        _pushing(emu, {"M": 1.75}, monkeypatch)
        r = run(*args, "--port", str(emu.link), cwd=tmp_path)
    assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
    message = " ".join(r.stderr.split())
    assert message.startswith("handctl: error: motor M: draws 2.4"), message
    assert "pushing on something" in message and "nothing written" in message
    assert not (tmp_path / "calibration").exists()


def test_calibrating_over_a_file_with_the_full_digest_ties_it_to_the_hardware_one(
    tmp_path: Path,
) -> None:
    """A file from before the hardware digest holds the full one, and kept it when calibrated
    over, so tuning the simulator later made it stale after all. Written again, it holds the
    hardware digest; a second process that read it before then still merges with it."""
    text = builtin_profiles()["H2"].read_text()
    tuned = tmp_path / "H2.toml"
    tuned.write_text(text.replace("solver_iterations = 100", "solver_iterations = 40"))
    path = _full().save(tmp_path / "lab-h2.json")
    old = json.loads(path.read_text())
    old["profile_digest"] = H2.digest
    path.write_text(json.dumps(old))
    first, second = load_calibration(path, H2), load_calibration(path, H2)
    r = run("calibrate", "servo", "--hand-id", "lab-h2", "--out", str(path),
            "--range", "M=550:1700", cwd=tmp_path)  # fmt: skip
    assert r.returncode == 0, r.stderr
    assert json.loads(path.read_text())["profile_digest"] == H2.hardware_digest
    assert load_calibration(path, load_profile(tuned)).servo["M"].us_lo == 550.0
    # Processes that read the file with its full digest: their sections are merged, not
    # refused as a file "replaced by another process".
    first.thresholds["R"] = ThresholdStat(1.0, 0.2, 5)
    first.save(path)
    second.current["I"] = CurrentCal(2.5, 0.185, 0.7, 5.3)
    second.save(path)
    cal = load_calibration(path, load_profile(tuned))
    assert cal.servo["M"].us_lo == 550.0 and cal.thresholds["R"].n == 5 and "I" in cal.current
