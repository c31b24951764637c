"""Every fault the emulator injects, seen from the serial backend: what the host notices,
how fast, and that it recovers when it should."""

from __future__ import annotations

import time
from pathlib import Path

import pytest

from handctl.control.controllers import OpenLoopController
from handctl.control.plan import GraspPlan
from handctl.control.runner import run_grasp
from handctl.errors import HandctlError
from handctl.hardware.serial.backend import SerialHand
from handctl.hardware.serial.emulator import Emulator, parse_faults
from handctl.hardware.serial.maestro import MaestroError
from handctl.hardware.serial.protocol import FaultCode, Flag
from handctl.hardware.serial.transport import HandLinkError
from handctl.profile import load_profile

H2 = load_profile("H2")


def _emu(tmp_path: Path, protocol: str = "firmware", *faults: str) -> Emulator:
    return Emulator(
        H2,
        tmp_path / "hand",
        protocol=protocol,
        faults=parse_faults(list(faults), H2),
        line_timing=False,
    )


def _hand(emu: Emulator, reply_timeout_s: float | None = 0.25) -> SerialHand:
    """``None``: a real board's reply deadline (what the host gives a device that is not the
    emulator; against the emulator it would allow 0.25 s); else a generous one for tests
    that are not about timing (a loaded machine may starve the emulator for a while)."""
    hand = SerialHand(
        H2, str(emu.link), protocol=emu.protocol, pace=False, reply_timeout_s=reply_timeout_s
    )
    if reply_timeout_s is None:
        hand = SerialHand(
            H2, str(emu.link), protocol=emu.protocol, pace=False,
            reply_timeout_s=hand.default_reply_timeout_s(),
        )  # fmt: skip
    return hand


def _close(hand: SerialHand, motors: dict[str, float], steps: int) -> None:
    for _ in range(steps):
        hand.command(motors)
        hand.step()


def test_fault_specs_are_checked_in_one_line() -> None:
    f = parse_faults(["disconnect-after=2s", "delay=20ms", "drop=0.01", "stall=i"], H2)
    assert f.disconnect_after_s == 2.0 and f.delay_s == pytest.approx(0.02)
    assert f.drop == 0.01 and f.stall == {"I"}
    for bad, match in [
        (["explode=1"], "allowed: disconnect-after"),
        (["drop=2"], "probability"),
        (["delay=soon"], "duration"),
        (["stall=Q"], "unknown motor"),
        (["stuck-sensor=T1"], "no current sensor"),
        (["drop"], "NAME=VALUE"),
    ]:
        with pytest.raises(HandctlError, match=match):
            parse_faults(bad, H2)


@pytest.mark.parametrize("protocol", ["firmware", "maestro"])
def test_lost_connection_mid_grasp_is_found_within_100_ms_and_the_next_reset_reconnects(
    tmp_path: Path, protocol: str
) -> None:
    plan = GraspPlan.from_targets(H2, {"I": 60.0, "M": 60.0})
    with _emu(tmp_path, protocol, "disconnect-after=1s") as emu, _hand(emu, None) as hand:
        result = run_grasp(hand, OpenLoopController(H2, plan), plan, object_name="x", height_in=2.5)
        found = time.monotonic()
        assert result.error is not None and result.error.startswith("lost the hand")
        assert emu.disconnected_at is not None, result.error
        assert found - emu.disconnected_at < 0.100, found - emu.disconnected_at
        assert 0.9 < result.duration_s < 1.2  # it ended at the disconnect, not later
        with pytest.raises(OSError):
            hand.step()  # still gone: nothing pretends otherwise
        time.sleep(emu.faults.reconnect_after_s + 0.2)  # the board is plugged back in
        again = hand.reset()
        assert again.t_s == 0.0
        _close(hand, {"I": 30.0}, 5)
        assert hand.last_reading.motors["I"].command_deg == 30.0


@pytest.mark.parametrize("after", ["1s", "6s"])  # while aiming the thumb; while closing
def test_teaching_over_a_link_that_is_lost_fails_in_one_line_not_with_a_pattern(
    tmp_path: Path, after: str
) -> None:
    """teach --auto over a link lost mid-run printed a pattern of whatever the fingers had
    reached (all 0) with exit 0, which a grasp without --angles would go on to use."""
    from handctl import session
    from handctl.objects import catalog
    from handctl.plugins import BackendOptions

    with _emu(tmp_path, "firmware", f"disconnect-after={after}") as emu:
        options = BackendOptions(port=str(emu.link), extra={"pace": False})
        with pytest.raises(HandctlError, match=r"teaching C22 at 2\.5 in failed: lost the hand"):
            session.auto_teach(H2, catalog()["C22"], 2.5, backend="serial", backend_options=options)


def test_device_reset_mid_session_is_reported_not_ignored(tmp_path: Path) -> None:
    with _emu(tmp_path, "firmware", "reset-after=0.5s") as emu, _hand(emu) as hand:
        with pytest.raises(HandLinkError, match=r"reset|lost its configuration"):
            _close(hand, {"I": 40.0}, 100)
        assert emu.reset_at is not None
        hand.reset()  # reconnects and configures the board again
        _close(hand, {"I": 20.0}, 3)


def test_a_reset_whose_fault_2_was_lost_is_told_by_the_configured_flag(tmp_path: Path) -> None:
    """A board that reset unseen (its FAULT 2 garbled on the line) answers with its defaults:
    8 analog inputs and no *configured* flag. The reply's count of inputs was checked first,
    and H2's 4 sensors never match the default 8, so the cycle was retried as garbled and the
    grasp ended with "no reply ... within 77 ms", not with the reset it was."""
    with _emu(tmp_path, "firmware") as emu, _hand(emu) as hand:
        _close(hand, {"I": 40.0}, 3)
        emu.device.power_on()  # a reset between cycles, its FAULT 2 never reaching the host
        with pytest.raises(HandLinkError, match="lost its configuration"):
            hand.step()
        assert hand.driver.lost_cycles == 0  # not taken for a line fault
    # H1's 5 servos: the reset board (8 by default) refuses 5 pulses as a bad length
    h1 = load_profile("H1")
    with (
        Emulator(h1, tmp_path / "h1", line_timing=False) as emu,
        SerialHand(h1, str(emu.link), pace=False, reply_timeout_s=0.25) as hand,
    ):
        _close(hand, {"I": 40.0}, 3)
        emu.device.power_on()
        with pytest.raises(HandLinkError, match="lost its configuration"):
            hand.step()


# Maestro replies carry no CRC, so a corrupted reply byte cannot be told from a reading: only
# dropped bytes (a short reply) are detectable there; the firmware's CRC catches both.
@pytest.mark.parametrize(
    ("protocol", "faults"),
    [("firmware", ("drop=0.0005", "corrupt=0.0005")), ("maestro", ("drop=0.0008",))],
)
def test_dropped_and_corrupted_bytes_are_retried_and_counted(
    tmp_path: Path, protocol: str, faults: tuple[str, ...]
) -> None:
    with _emu(tmp_path, protocol, *faults) as emu, _hand(emu, None) as hand:
        _close(hand, {"I": 50.0, "M": 50.0}, 400)
        driver = hand.driver
        assert driver is not None
        assert driver.lost_cycles + driver.rejected > 0, "no fault reached the host"
        assert hand.last_reading.motors["I"].command_deg == 50.0
        if protocol == "firmware":
            assert emu.device.rx_errors > 0  # the device counted what the host garbled


def test_small_delays_pass_a_delay_past_the_deadline_is_a_lost_link(tmp_path: Path) -> None:
    with _emu(tmp_path, "firmware", "delay=5ms") as emu, _hand(emu, None) as hand:
        _close(hand, {"I": 20.0}, 20)  # 5 ms is inside the deadline: the link holds
        assert hand.last_reading.motors["I"].command_deg == 20.0
    with _emu(tmp_path, "firmware", "delay=150ms") as emu:
        hand = _hand(emu, None)
        with pytest.raises(HandctlError, match=r"cannot talk|no reply"):
            hand.open()  # the configure handshake allows 300 ms, a cycle does not
            _close(hand, {"I": 20.0}, 5)
        hand.close()


def test_a_stalled_servo_is_released_by_the_host_safety_guard(tmp_path: Path) -> None:
    stall = H2.safety.stall_release_s
    with _emu(tmp_path, "firmware", "stall=I") as emu, _hand(emu) as hand:
        released_at = None
        for _ in range(100):
            hand.command({"I": 80.0})
            reading = hand.step()
            if "I" in reading.released:
                released_at = reading.t_s
                break
        assert released_at is not None, "a stalled servo must be released"
        assert stall <= released_at <= stall + 0.2
        hand.step()
        # The release went out on the wire: the I pulse is back at its open angle.
        rest_us = round(hand.calibration.servo_range("I").angle_to_us(H2.motor("I").rest_deg))
        assert emu.received[-1][H2.motor_names.index("I")] == rest_us
        hand.command({"I": 80.0})
        assert hand.step().motors["I"].command_deg == H2.motor("I").rest_deg


def test_a_stuck_sensor_reads_the_same_counts_while_the_others_move(tmp_path: Path) -> None:
    with _emu(tmp_path, "firmware", "stuck-sensor=M") as emu, _hand(emu) as hand:
        seen: dict[str, set[float]] = {"I": set(), "M": set()}
        for _ in range(60):
            hand.command({"I": 90.0, "M": 90.0})
            r = hand.step()
            for name in seen:
                seen[name].add(r.motors[name].current_a)
        assert len(seen["M"]) == 1
        assert len(seen["I"]) > 5


def test_the_firmware_watchdog_relaxes_the_servos_when_the_host_goes_quiet(
    tmp_path: Path,
) -> None:
    with _emu(tmp_path, "firmware") as emu, _hand(emu) as hand:
        _close(hand, {"I": 30.0}, 5)
        time.sleep(0.7)  # past the default 500 ms watchdog
        # The servos went limp mid-session: the step says so rather than read on as if
        # the hand still did what it was told.
        with pytest.raises(HandLinkError, match="tripped its 500 ms watchdog"):
            hand.step()
        assert hand.last_sample is not None and hand.last_sample.flags & Flag.WATCHDOG
        assert (FaultCode.WATCHDOG, 1) in hand.driver.faults
        assert emu.device.watchdog_trips == 1
        # The link itself is fine: a reset powers the hand again and it goes on.
        time.sleep(0.7)  # idle before a reset is harmless
        assert hand.reset().motors["I"].command_deg == H2.motor("I").rest_deg
        _close(hand, {"I": 30.0}, 5)
        assert hand.last_reading.motors["I"].command_deg == 30.0
        assert emu.device.watchdog_trips == 2


def test_a_watchdog_trip_is_seen_when_the_reply_that_flagged_it_was_lost(
    tmp_path: Path,
) -> None:
    """The trip's flag rides on one SENSORS reply only (it reads "since the last SENSORS").
    When that reply was garbled on the line, the resent cycle's reply came without it and
    the grasp went on as if the servos had never gone limp; the FAULT 1 the firmware sent
    when it tripped had been read and recorded, and nothing looked at it."""
    with _emu(tmp_path, "firmware") as emu, _hand(emu) as hand:
        _close(hand, {"I": 30.0}, 5)
        device = emu.device
        handle = device.handle
        lost: list[bytes] = []

        def lose_the_first_reply_after_a_trip(data: bytes, now: float) -> list[bytes]:
            replies = handle(data, now)
            if device.watchdog_trips and not lost and replies:
                lost.extend(replies)  # garbled on the way: the host never gets it
                return []
            return replies

        device.handle = lose_the_first_reply_after_a_trip  # type: ignore[method-assign]
        time.sleep(0.7)  # past the default 500 ms watchdog
        with pytest.raises(HandLinkError, match="tripped its 500 ms watchdog"):
            hand.step()
        assert lost and hand.driver.lost_cycles == 1  # the flagged reply never came
        assert not hand.last_sample.flags & Flag.WATCHDOG  # the one that came has no flag
        assert (FaultCode.WATCHDOG, 1) in hand.driver.faults


def test_a_host_stall_mid_grasp_ends_the_grasp_as_an_error_not_a_verdict(
    tmp_path: Path,
) -> None:
    plan = GraspPlan.from_targets(H2, {"I": 60.0, "M": 60.0})
    stalled: list[float] = []

    def stall_once(fraction: float) -> None:
        if not stalled and fraction > 0.2:
            stalled.append(fraction)
            time.sleep(0.7)  # the host is busy past the firmware's 500 ms watchdog

    with _emu(tmp_path, "firmware") as emu, _hand(emu) as hand:
        result = run_grasp(
            hand,
            OpenLoopController(H2, plan),
            plan,
            object_name="x",
            height_in=2.5,
            on_tick=stall_once,
        )
        assert stalled
        assert result.error is not None and "watchdog" in result.error, result.error
        assert not result.success
        assert emu.device.watchdog_trips == 1


def test_maestro_crc_catches_corrupted_commands_and_a_crc_mismatch_is_one_line(
    tmp_path: Path,
) -> None:
    faults = parse_faults(["corrupt=0.002"], H2)
    with Emulator(
        H2, tmp_path / "hand", protocol="maestro", crc=True, faults=faults, line_timing=False
    ) as emu:
        with SerialHand(H2, str(emu.link), protocol="maestro", pace=False, maestro_crc=True) as h:
            _close(h, {"I": 40.0}, 300)
            assert h.last_reading.motors["I"].command_deg == 40.0
        assert emu.device.decoder.crc_errors > 0  # the Maestro dropped what was garbled
        # A host that sends no CRC to a Maestro expecting one gets no answer: one line.
        with pytest.raises(HandctlError, match="no Pololu Maestro answers"):
            SerialHand(H2, str(emu.link), protocol="maestro", pace=False).open()


def test_maestro_serial_timeout_turns_the_servos_off_and_the_host_says_so(
    tmp_path: Path,
) -> None:
    with (
        Emulator(
            H2, tmp_path / "hand", protocol="maestro", serial_timeout_s=0.3, line_timing=False
        ) as emu,
        _hand(emu) as hand,
    ):
        _close(hand, {"I": 30.0}, 5)
        time.sleep(0.5)
        with pytest.raises(HandLinkError, match="timed out on serial input"):
            hand.step()
        assert hand.driver.error_bits_seen & MaestroError.SERIAL_TIMEOUT


def test_a_maestro_left_idle_past_its_serial_timeout_before_a_reset_goes_on(
    tmp_path: Path,
) -> None:
    """As the firmware's watchdog: a timeout that covers only the idle time before a reset
    (between grasps, say) harms nothing, since the reset powers the hand again. The Maestro
    keeps the timeout bit until Get Errors, so the reset's first cycle read it and the
    next command failed with "cannot talk to the hand ... timed out on serial input"."""
    with (
        Emulator(
            H2, tmp_path / "hand", protocol="maestro", serial_timeout_s=0.3, line_timing=False
        ) as emu,
        _hand(emu) as hand,
    ):
        _close(hand, {"I": 30.0}, 5)
        time.sleep(0.5)  # past the 0.3 s serial timeout: the Maestro turned the servos off
        assert hand.reset().motors["I"].command_deg == H2.motor("I").rest_deg
        assert hand.driver.error_bits_seen & MaestroError.SERIAL_TIMEOUT
        _close(hand, {"I": 30.0}, 5)
        assert hand.last_reading.motors["I"].command_deg == 30.0
        assert emu.received[-1] == hand.pulses_us()  # the servos are driven again
        assert not emu.hand.relaxed & {"I"}


def test_a_silent_line_is_given_up_at_the_deadline_not_a_port_timeout_later() -> None:
    """A read waited for the port's own read timeout (20 ms) even when the reply deadline was
    nearer, so each of a cycle's three attempts ran up to 20 ms over: a silent board was found
    after 122 ms at 115200 baud, while the message said "within 77 ms" and serial.md promises
    a lost link within 100 ms."""
    import os
    import tty

    from handctl.hardware.serial.transport import Transport

    master, slave = os.openpty()
    tty.setraw(slave)
    t = Transport(os.ttyname(slave), read_timeout_s=0.5)  # a port timeout far past the deadline
    t.open()
    try:
        start = time.monotonic()
        deadline = start + 0.01
        while time.monotonic() < deadline:
            assert t.read_some(deadline) == b""
        assert time.monotonic() - start < 0.25
        os.write(master, b"\x01\x02")  # bytes already there are still read at once
        assert t.read_some(time.monotonic() + 0.001) in (b"\x01", b"\x01\x02")
    finally:
        t.close()
        os.close(master)
        os.close(slave)


def test_a_link_error_says_what_failed_once() -> None:
    """A hand unplugged mid-session: the pty's other end closed. pyserial's own message
    reads "write failed: [Errno 5] ..."; ours said "write failed: write failed: ..."."""
    import os

    from handctl.hardware.serial.transport import HandLinkError, Transport

    master, slave = os.openpty()
    t = Transport(os.ttyname(slave))
    t.open()
    try:
        os.close(master)
        with pytest.raises(HandLinkError) as got:
            t.write(b"x" * 10)
        assert str(got.value) == f"port {t.port}: write failed: [Errno 5] Input/output error"
        with pytest.raises(HandLinkError) as got:
            t.read_some(float("inf"))
        assert str(got.value) == f"port {t.port}: read failed: [Errno 5] Input/output error"
    finally:
        t.close()
        os.close(slave)


def test_the_emulator_gets_a_longer_reply_deadline_than_a_board(tmp_path: Path) -> None:
    """The emulator steps its physics before it answers; on a busy machine a grasp over it
    lost the link on the board's 27 ms deadline ("no reply ... within 77 ms"). A device that
    answers the emulator extension gets 0.25 s per attempt unless a deadline was given; a
    50 ms delay then passes, where the board's deadline calls it a lost link."""
    from handctl.hardware.serial.backend import EMULATOR_REPLY_TIMEOUT_S

    with _emu(tmp_path, "firmware", "delay=50ms") as emu:
        hand = SerialHand(H2, str(emu.link), protocol=emu.protocol, pace=False)
        board = hand.reply_timeout_s
        with hand:
            assert hand.emulated and hand.reply_timeout_s == EMULATOR_REPLY_TIMEOUT_S > board
            _close(hand, {"I": 20.0}, 5)
            assert hand.last_reading.motors["I"].command_deg == 20.0
    with _emu(tmp_path, "firmware", "delay=50ms") as emu:
        hand = _hand(emu, None)  # the board's deadline, given
        with pytest.raises(HandctlError, match=r"cannot talk|no reply"):
            hand.open()
            _close(hand, {"I": 20.0}, 5)
        hand.close()
