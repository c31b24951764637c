"""The serial backend over the emulator on a real pseudo-terminal: the backend contract, the
wire conversions, and the source's undergrasp scenario over the serial line."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

from handctl import session
from handctl.calibration.model import Calibration, ServoRange
from handctl.errors import HandctlError
from handctl.hardware.conformance import check_backend
from handctl.hardware.serial.backend import SerialHand
from handctl.hardware.serial.emulator import Emulator
from handctl.objects import catalog
from handctl.plugins import BackendOptions, backend_factory
from handctl.profile import load_profile
from handctl.units import lbin_to_nm

H2 = load_profile("H2")
C22 = catalog()["C22"]


@pytest.fixture(params=["firmware", "maestro"])
def emulator(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[Emulator]:
    with Emulator(
        H2, tmp_path / "hand", protocol=request.param, obj=C22, height_in=2.5, line_timing=False
    ) as emu:
        yield emu


# A generous reply deadline: these tests are about what goes over the line, not about how
# fast a loaded test machine schedules the emulator's thread (tests/test_serial_faults.py
# checks the production deadline).
SLACK = {"reply_timeout_s": 0.25}
SLACK_MS = {"pace": False, "reply_timeout_ms": 250}


def _hand(emu: Emulator, **kw) -> SerialHand:
    return SerialHand(H2, str(emu.link), protocol=emu.protocol, pace=False, **SLACK, **kw)


def test_conformance_over_the_emulator(emulator: Emulator) -> None:
    check_backend(lambda: _hand(emulator))


def test_the_entry_point_builds_an_unopened_serial_hand(emulator: Emulator) -> None:
    factory = backend_factory("serial")
    options = BackendOptions(port=str(emulator.link), protocol=emulator.protocol)
    hand = factory(H2, options)
    assert isinstance(hand, SerialHand) and hand.transport.is_open is False
    with pytest.raises(HandctlError, match="--port"):
        factory(H2, BackendOptions())
    with pytest.raises(HandctlError, match="allowed: firmware, maestro"):
        factory(H2, BackendOptions(port="loop://", protocol="dynamixel"))


def test_pulses_on_the_wire_follow_the_calibration(emulator: Emulator) -> None:
    cal = Calibration.blank(H2, "test")
    cal.servo["I"] = ServoRange(0.0, 600.0, 180.0, 2400.0)
    with _hand(emulator, calibration=cal) as hand:
        for _ in range(10):  # let the start-up inrush pass (the guard's torque cut-off)
            hand.step()
        hand.command({"I": 30.0, "M": 30.0})
        hand.step()
    last = emulator.received[-1]
    names = H2.motor_names
    assert last[names.index("I")] == round(600 + 30 * 1800 / 180)
    assert last[names.index("M")] == round(500 + 30 * 2000 / 180)  # the default servo map
    # T1 rests at 90 deg: 1500 us on a standard servo.
    assert last[names.index("T1")] == 1500


def test_readings_come_from_counts_through_the_current_model(emulator: Emulator) -> None:
    with _hand(emulator) as hand:
        assert hand.emulated and hand.has_object
        for _ in range(5):
            reading = hand.step()
        sample = hand.last_sample
        assert sample is not None
        model = H2.sensors["acs712"]
        cal = model.calibration
        for name, counts in zip(hand.layout.sensors, sample.counts, strict=True):
            mr = reading.motors[name]
            volts = counts * model.adc_vref_v / 1023
            amps = (volts - cal.zero_v) / cal.sensitivity_v_per_a
            assert mr.current_a == pytest.approx(amps)
            torque = lbin_to_nm((amps - cal.no_load_current_a) * cal.torque_lbin_per_a)
            assert mr.torque_nm == pytest.approx(torque)
            # An idle powered servo draws about its no-load current (0.7 A).
            assert 0.5 < mr.current_a < 0.9
        assert reading.motors["T1"].current_a is None
        assert len(reading.motors["I"].pads) == 2 and reading.motors["P"].pads == ()


def test_a_port_nobody_answers_is_one_line(tmp_path: Path) -> None:
    with pytest.raises(HandctlError, match="cannot open port"):
        SerialHand(H2, str(tmp_path / "nothing-here")).open()
    # loop:// echoes our own frames back: not a device that answers PING with PONG.
    with pytest.raises(HandctlError, match="no handctl firmware answers"):
        SerialHand(H2, "loop://", connect_timeout_s=0.6).open()


# ---------------------------------------------------------------- the source's scenario
@pytest.fixture(scope="module")
def taught() -> dict[str, float]:
    result = session.auto_teach(H2, C22, 2.5)
    assert result.held and "I" in result.active
    return result.pattern


def test_undergrasp_scenario_over_the_serial_line(taught, tmp_path: Path) -> None:
    """The index 15 degrees short: open loop leaves it touching nothing (an undergrasp);
    the two-stage controller closes it on to the object, over the firmware protocol."""
    targets = dict(taught)
    targets["I"] = taught["I"] - 15.0
    with Emulator(H2, tmp_path / "hand", obj=C22, height_in=2.5, line_timing=False) as emu:
        options = BackendOptions(port=str(emu.link), protocol="firmware", extra=SLACK_MS)

        def run(controller: str):
            return session.grasp(
                H2,
                C22,
                2.5,
                targets=targets,
                controller=controller,
                backend="serial",
                backend_options=options,
            )

        open_loop = run("open-loop")
        event = run("event")
    assert open_loop.backend == "serial" and open_loop.error is None
    assert open_loop.motors["I"].contact is False
    assert "I" in open_loop.undergrasps
    m = event.motors["I"]
    assert m.contact is True and m.stopped_by == "torque"
    assert m.final_deg > m.target_deg
    assert m.peak_torque_nm >= H2.motor("I").threshold_nm
    assert event.undergrasps == []
    assert event.hold is not None and event.success


def test_a_stuck_current_sensor_reads_as_no_load_and_the_finger_closes_to_its_limit(
    taught, tmp_path: Path
) -> None:
    """Nothing on the line can tell a stuck sensor from a steady reading: the two-stage
    controller sees the index never reach its threshold and closes it to its limit (a
    faulty activation, reopened), while the other fingers still stop by torque."""
    from handctl.hardware.serial.emulator import parse_faults

    faults = parse_faults(["stuck-sensor=I"], H2)
    with Emulator(
        H2, tmp_path / "hand", obj=C22, height_in=2.5, faults=faults, line_timing=False
    ) as emu:
        options = BackendOptions(port=str(emu.link), extra=SLACK_MS)
        result = session.grasp(
            H2, C22, 2.5, targets=taught, controller="event", backend="serial",
            backend_options=options,
        )  # fmt: skip
    m = result.motors["I"]
    assert m.stopped_by == "limit" and m.faulty_activation
    assert result.motors["M"].stopped_by == "torque"


def test_free_pacing_is_refused_on_a_device_that_is_not_the_emulator(tmp_path: Path) -> None:
    """A real device refuses the emulator extension; driven unpaced, its servos would move in
    real time under a controller whose clock ran several times faster."""
    # No extensions: the emulator NAKs them as an unknown type, as the firmware does.
    with Emulator(H2, tmp_path / "hand", line_timing=False, extensions=False) as emu:
        with pytest.raises(HandctlError, match="only for the lock-step emulator"):
            SerialHand(H2, str(emu.link), pace=False).open()
        with SerialHand(H2, str(emu.link), pace=True) as hand:
            assert not hand.emulated and not hand.has_object and hand.contacts() is None


def test_a_mirrored_servo_closes_only_with_a_calibration_that_says_so(tmp_path: Path) -> None:
    """A hand built with I's servo mirrored (emulate --mirrored I): the standard map drives
    the finger the wrong way, its mirrored calibration drives it where it was told."""
    mirrored = Calibration.blank(H2, "mirrored-i")
    mirrored.servo["I"] = ServoRange(0.0, 2500.0, 180.0, 500.0)

    def index_angle(cal: Calibration | None) -> float:
        with (
            Emulator(H2, tmp_path / "hand", line_timing=False, mirrored={"I"}) as emu,
            SerialHand(H2, str(emu.link), calibration=cal, pace=False) as hand,
        ):
            for _ in range(30):
                hand.command({"I": 60.0})
                hand.step()
            assert emu.hand is not None
            return float(emu.hand.sim.servos.horn[H2.motor_names.index("I")])

    assert index_angle(mirrored) == pytest.approx(60.0, abs=2.0)
    # The standard map asks the mirrored servo for 120 degrees: the finger closes on, to
    # its stop (about 105), far past where it was told.
    assert index_angle(None) > 100.0


def test_an_unknown_mirrored_motor_is_one_line(tmp_path: Path) -> None:
    with pytest.raises(HandctlError, match="--mirrored 'Q': no such motor; allowed: I, M"):
        Emulator(H2, tmp_path / "hand", mirrored={"Q"})
    assert not (tmp_path / "hand").exists()


def test_an_unpowered_current_sensor_stops_the_grasp_before_a_finger_moves(
    tmp_path: Path,
) -> None:
    """An ACS712 with no supply reads about 0 V: -13 A, which no servo draws. Taken as a
    reading, its motor's torque stays far below the cut-off and its current below stall, so
    the event controller closed every finger to its limit against the cylinder at full
    servo force, and the grasp ended with exit code 0. It is refused in one line instead."""
    from tests.cli import emulated_serial_hand, run

    angles = "I=73.8,M=78.5,R=78.0,P=59.2,T1=138,T2=122,T3=8.2,T4=40"
    with emulated_serial_hand(
        tmp_path, "--object", "C22", "--height", "2.5", "--zero-drift", "-2.5"
    ) as hand_args:
        r = run(
            "grasp", "--hand", "H2", "--object", "C22", "--height", "2.5", *hand_args,
            "--pace", "free", "--angles", angles, "--controller", "event", "--json",
            cwd=tmp_path,
        )  # fmt: skip
    assert r.returncode == 2, r.stdout + r.stderr
    assert r.stdout == ""  # no grasp was run, so no result
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("handctl: error: "), r.stderr
    assert "sensor of motor I" in lines[0] and "+-5 A" in lines[0]
    assert "torque cut-off" in lines[0]


def test_a_sensor_unplugged_mid_session_ends_it_as_a_lost_link(tmp_path: Path) -> None:
    """A sensor whose supply comes loose while the hand runs: the next cycle is an OSError
    naming the motor (a grasp records it as its error), not a reading the guard trusts."""
    with Emulator(H2, tmp_path / "hand", line_timing=False) as emu, _hand(emu) as hand:
        for _ in range(10):
            hand.step()
        assert emu.hand is not None
        # The index's ACS712 loses its 5 V: its output falls to about 0 V.
        emu.hand.sim.sensors.zero_v[0] = 0.0
        with pytest.raises(OSError, match=r"sensor of motor I .*reads 0\.\d\d V"):
            for _ in range(5):
                hand.step()


def test_one_garbled_sensor_reading_is_read_again_not_taken_for_a_dead_sensor(
    tmp_path: Path,
) -> None:
    """A Maestro's replies carry no CRC, so one corrupted byte can make one reading absurd:
    the cycle reads again, and the session goes on with the good reading."""
    from dataclasses import replace

    with (
        Emulator(H2, tmp_path / "hand", protocol="maestro", line_timing=False) as emu,
        _hand(emu) as hand,
    ):
        hand.step()
        assert hand.driver is not None
        real = hand.driver.exchange
        calls: list[int] = []

        def garble_once(pulses):  # the first reply of the cycle says 0 V on the index
            sample = real(pulses)
            calls.append(1)
            if len(calls) == 1:
                return replace(sample, counts=(0, *sample.counts[1:]))
            return sample

        hand.driver.exchange = garble_once  # type: ignore[method-assign]
        reading = hand.step()
        assert len(calls) == 2  # read again once
        current = reading.motors["I"].current_a
        assert current is not None and 0.3 < current < 1.2  # the good reading


def test_the_firmwares_pulse_range_is_not_widened_by_rounding_noise() -> None:
    """int(1929.9999...) is 1929: a map whose end pulses carry floating-point noise gave
    the firmware a range a microsecond wider at each end than any pulse the host sends."""

    class Noisy:
        def __init__(self, lo_us: float, hi_us: float) -> None:
            self.lo_us, self.hi_us = lo_us, hi_us

        def angle_to_us(self, deg: float) -> float:
            return self.lo_us if deg <= 0 else self.hi_us

    hand = SerialHand(H2, "loop://")  # not opened: only the range is computed
    hand._servo = [Noisy(1930 - 1e-9, 2100 + 1e-9) for _ in hand.layout.servos]
    assert hand.pulse_range_us() == (1930, 2100)
    hand._servo = [Noisy(1930.4, 2099.6) for _ in hand.layout.servos]
    assert hand.pulse_range_us() == (1930, 2100)  # still outward for a real fraction


@pytest.mark.parametrize("bad", ["abc", "-5", "0", "nan", "inf", "1e9", True])
def test_a_reply_timeout_that_is_no_deadline_is_one_line(bad: object) -> None:
    """`--backend-option reply_timeout_ms=abc` was a ValueError traceback; 0 and -5 a lost
    link at the first cycle ("no reply ... within -15 ms"); nan, inf and 1e9 were taken, so
    a hand that stopped answering was never found lost (inf: never)."""
    options = BackendOptions(port="/nonexistent", extra={"reply_timeout_ms": bad})
    with pytest.raises(HandctlError, match=r"reply_timeout_ms .*: allowed .*ms"):
        SerialHand.from_options(H2, options)
    for good in ("30", 250, 2.5, "10000"):
        ok = SerialHand.from_options(
            H2, BackendOptions(port="/x", extra={"reply_timeout_ms": good})
        )
        assert ok.reply_timeout_s == pytest.approx(float(good) / 1000)


def test_a_link_lost_in_an_emulator_request_is_reconnected_at_the_next_reset(
    tmp_path: Path,
) -> None:
    """A link lost outside the control cycle (the hold test asking where the object is) was
    not marked lost: the next reset wrote to the dead port and failed once, "cannot talk to
    the hand", before the one after reconnected."""
    link = tmp_path / "hand"
    with Emulator(H2, link) as emu:
        hand = SerialHand(H2, str(emu.link), pace=False, **SLACK)
        hand.open()
        hand.load_object(catalog()["C22"], 0.0635)
        hand.reset()
    try:
        with pytest.raises(OSError):
            hand.object_displacement_mm()  # the emulator (the board) is gone
        with Emulator(H2, link):  # plugged in again
            assert hand.reset().t_s == pytest.approx(0.0, abs=0.05)  # at the first reset
    finally:
        hand.close()
