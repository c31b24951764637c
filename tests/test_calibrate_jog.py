"""``handctl calibrate jog``: a servo's pulse range found by jogging it over the emulated
serial line, with the torque cut-off still stopping a finger that presses on its stop."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

from handctl.calibration.jog import parse_step
from handctl.calibration.model import Calibration, CalibrationError, ServoRange, load_calibration
from handctl.hardware.safety import SafetyGuard
from handctl.hardware.serial.backend import SerialHand
from handctl.hardware.serial.emulator import Emulator
from handctl.profile import load_profile
from tests.cli import _env, run

H2 = load_profile("H2")
INDEX_STOP_US = ServoRange().angle_to_us(H2.motor("I").max_deg)
"""Where the emulated index finger meets its closed stop (us): its servo is a standard one
(500 us at 0 deg, 2500 at 180) and the finger's joints end at the profile's 105 deg."""


def _start(tmp_path: Path, link: Path, *args: str) -> subprocess.Popen[str]:
    """``calibrate jog`` on the hand at ``link`` (``args``: --motor and the rest), its stdin,
    stdout and stderr piped, for lines typed as a session goes."""
    return subprocess.Popen(
        [sys.executable, "-m", "handctl", "calibrate", "jog", "--hand-id", "lab-h2",
         "--port", str(link), *args],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        cwd=tmp_path, env=_env(tmp_path, None),
    )  # fmt: skip


def _jog(tmp_path: Path, link: Path, lines: list[str], *extra: str) -> tuple[int, str, str]:
    """``calibrate jog`` on the index, ``lines`` typed (piped) on its stdin."""
    proc = _start(tmp_path, link, "--motor", "i", *extra)
    out, err = proc.communicate("".join(f"{line}\n" for line in lines), timeout=240)
    return proc.returncode, out, err


def test_jogging_finds_the_index_stop_and_the_cut_off_holds_it_there(tmp_path: Path) -> None:
    """Closing in 100 us jogs past where the finger stops, the torque rises (the servo
    pushes the finger's joints into their stops through the tendon) until the cut-off holds
    the servo; the pulse marked there and at the open end are what the file gets."""
    script = [f"{us}" for us in range(700, 2500, 100)] + ["closed", "500", "open", "write"]
    with Emulator(H2, tmp_path / "hand") as emu:
        rc, out, err = _jog(tmp_path, emu.link, script, "--json")
        assert emu.hand is not None
        wire = list(emu.hand.received)
    assert rc == 0, err
    held = [line for line in err.splitlines() if "reached the cut-off" in line]
    assert held, err
    # The cut-off is given with its unit, as the torque is ("(cut-off 6)" had none).
    assert f"(cut-off {H2.safety.torque_cutoff_lbin:g} lb-in)" in held[0], held[0]
    first = re.match(r"I: (\d+) us, torque ([\d.]+) lb-in", held[0])
    last = re.match(r"I: (\d+) us, torque ([\d.]+) lb-in", held[-1])
    assert first and last, held
    # Past the finger's stop (it presses there), well short of the 2400 us asked for; each
    # later jog closes on a little once the held torque has fallen back under the cut-off.
    assert INDEX_STOP_US + 50 < float(first.group(1)) <= float(last.group(1)) < 2300
    held_us, torque = float(last.group(1)), float(last.group(2))
    # Pressing on its stop (the held servo's reading, read once it settled, is noisy and
    # may be back under the cut-off that stopped it).
    assert torque > 2.0
    # Before the stop nothing pushed back.
    free = [line for line in err.splitlines() if line.startswith("I: 1000 us")]
    torque_free = re.search(r"torque (-?[\d.]+)", free[0]) if free else None
    assert torque_free and float(torque_free.group(1)) < 1.0, free
    data = json.loads(out)
    assert data["written"] is True
    assert data["marked"] == {"I": {"closed": held_us, "open": 500.0}}
    cal = load_calibration(tmp_path / "calibration" / "lab-h2.json", H2)
    assert (cal.servo["I"].us_lo, cal.servo["I"].us_hi) == (500.0, held_us)
    assert cal.servo["M"] == ServoRange(0.0, 500.0, 105.0, 1666.67)  # standard, not jogged
    # The other servos were held at their open pulse the whole time: only I was jogged.
    index = list(H2.motor_names).index("I")
    others = {tuple(p[:index] + p[index + 1 :]) for p in wire[5:]}
    assert len(others) == 1
    assert max(p[index] for p in wire) <= held_us + 1


def test_nothing_is_written_on_quit_or_end_of_input(tmp_path: Path) -> None:
    path = tmp_path / "calibration" / "lab-h2.json"
    path.parent.mkdir()
    before = Calibration.blank(H2, "lab-h2")
    before.save(path)
    text = path.read_text()
    with Emulator(H2, tmp_path / "hand") as emu:
        rc, _, err = _jog(tmp_path, emu.link, ["+50", "closed", "500", "open", "quit"])
        assert rc == 0 and "nothing written" in err, err
        rc, _, err = _jog(tmp_path, emu.link, ["+50", "closed", "500", "open"])
        assert rc == 0 and "end of input" in err and "nothing written" in err, err
        # Mistyped lines are answered and the session goes on.
        rc, _, err = _jog(tmp_path, emu.link, ["+1x", "wobble", "write", "quit"])
        assert rc == 0, err
        assert "'+1x' is not a pulse width" in err and "unknown jog command 'wobble'" in err
        assert "nothing to write" in err
    assert path.read_text() == text


def test_a_motor_without_a_current_sensor_is_said_to_have_no_cut_off(tmp_path: Path) -> None:
    with Emulator(H2, tmp_path / "hand") as emu:
        proc = _start(tmp_path, emu.link, "--motor", "T3,I")
        _, err = proc.communicate("quit\n", timeout=120)
    assert proc.returncode == 0, err
    blind = [line for line in err.splitlines() if "no current sensor" in line]
    assert len(blind) == 1 and blind[0].startswith("T3: "), err  # I has one


def test_ctrl_c_ends_a_jog_writing_nothing_with_the_interrupt_status(tmp_path: Path) -> None:
    import signal

    with Emulator(H2, tmp_path / "hand") as emu:
        proc = _start(tmp_path, emu.link, "--motor", "I")
        assert proc.stdin is not None and proc.stderr is not None
        proc.stdin.write("600\nclosed\n500\nopen\n")  # marked, not written
        proc.stdin.flush()
        seen = ""
        while "I done" not in seen:
            line = proc.stderr.readline()
            assert line, seen
            seen += line
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, seen + err
    assert "interrupted: nothing written" in err and "Traceback" not in err
    assert not (tmp_path / "calibration").exists()


def test_stop_typed_during_a_move_holds_the_servo_where_it_got_to(tmp_path: Path) -> None:
    """Lines typed during a move wait for it (so a mark marks where the servo came to rest),
    all but `stop`: a move asked too far (six seconds to 2400 us) is stopped part-way."""
    import time

    with Emulator(H2, tmp_path / "hand") as emu:
        proc = _start(tmp_path, emu.link, "--motor", "I")
        assert proc.stdin is not None and proc.stderr is not None
        while not proc.stderr.readline().startswith("now I:"):
            pass
        proc.stdin.write("2400\n")
        proc.stdin.flush()
        time.sleep(1.0)
        proc.stdin.write("stop\nquit\n")
        proc.stdin.flush()
        _, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err
    m = re.search(r"^stopped at (\d+) us$", err, re.M)
    assert m, err
    assert 600 < float(m.group(1)) < 2200
    assert "I: 2400 us" not in err
    # Its status after says where it is, not that the cut-off held it short of 2400 us:
    # the operator stopped it, on a free finger (said as the cut-off, it looks like a stop).
    after = err[m.end() :].lstrip().splitlines()[0]
    assert after.startswith(f"I: {m.group(1)} us, torque "), err
    assert "cut-off while it moved" not in after and "held at" not in after, after


def test_bad_options_are_one_line() -> None:
    for args, says in (
        (["--port", "/nonexistent", "--motor", "Z"], "--motor 'Z': hand H2 has motors I, M"),
        # empty is refused, not read as "every motor" (whose limits a jog widens)
        (["--port", "/nonexistent", "--motor", ""], "--motor '': hand H2 has motors I, M"),
        (["--port", "/nonexistent", "--step-us", "0"], "--step-us 0: allowed 1..200 us"),
        ([], "calibrate jog needs --port"),
    ):
        r = run("calibrate", "jog", "--hand-id", "lab-h2", *args)
        assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
        assert r.stderr.startswith("handctl: error: ") and says in r.stderr, r.stderr


def test_a_jog_guard_widens_only_the_jogged_motors_and_no_command_widens_it() -> None:
    guard = SafetyGuard(H2, {"I": (0.0, 180.0)})
    assert guard.limits["I"] == (0.0, 180.0)
    assert guard.limits["M"] == (H2.motor("M").min_deg, H2.motor("M").max_deg)
    # A serial hand made without jog motors keeps the profile's range, pulses included.
    plain = SerialHand(H2, "/nonexistent")
    jog = SerialHand(H2, "/nonexistent", jog_motors=["I"])
    assert plain.safety.limits["I"] == (0.0, H2.motor("I").max_deg)
    assert jog.safety.limits["I"] == pytest.approx((0.0, 180.0))
    assert plain.pulse_range_us() == (500, 2500)  # T1's 180 deg already reaches 2500 us
    one = load_profile("H1")
    assert SerialHand(one, "/nonexistent").pulse_range_us()[1] < 2500
    assert SerialHand(one, "/nonexistent", jog_motors=["I"]).pulse_range_us() == (500, 2500)


def test_jog_lines_parse_as_steps_or_gotos() -> None:
    assert parse_step("+", 10) == ("by", 10)
    assert parse_step(" - ", 10) == ("by", -10)
    assert parse_step("+25", 10) == ("by", 25)
    assert parse_step("-3.5", 10) == ("by", -3.5)
    assert parse_step("1500", 10) == ("to", 1500)
    assert parse_step("1500us", 10) == ("to", 1500)
    assert parse_step("open", 10) is None
    for bad in ("+1x", "15o0", "+inf", "nan"):
        if bad == "nan":
            assert parse_step(bad, 10) is None  # a word, answered as an unknown command
            continue
        with pytest.raises(CalibrationError):
            parse_step(bad, 10)


def test_a_closed_stdin_is_one_line_before_the_port_opens(tmp_path: Path) -> None:
    """With stdin closed (``<&-``, a service) Python has no sys.stdin: the reader thread's
    AttributeError was a traceback, then "session ended (end of input)", exit 0."""
    import os

    proc = subprocess.run(
        [sys.executable, "-m", "handctl", "calibrate", "jog", "--hand-id", "lab-h2",
         "--port", "/nonexistent", "--motor", "I"],
        capture_output=True, text=True, cwd=tmp_path, env=_env(tmp_path, None), timeout=120,
        preexec_fn=lambda: os.close(0),
    )  # fmt: skip
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1, proc.stderr
    assert "stdin is closed" in proc.stderr and "Traceback" not in proc.stderr, proc.stderr


def test_input_that_fails_mid_session_ends_it_saying_why(tmp_path: Path) -> None:
    """A terminal that hangs up mid-session (EIO on read) killed the reader thread in a
    traceback; the session now ends as at the end of input, with the reason, nothing kept."""
    from handctl.calibration.jog import JogSession

    def lines():
        yield "+10\n"
        yield "closed\n"
        raise OSError(5, "Input/output error")

    said: list[str] = []
    with Emulator(H2, tmp_path / "hand") as emu:
        hand = SerialHand(H2, str(emu.link), pace=False, jog_motors=["I"])
        hand.open()
        try:
            result = JogSession(hand, ["I"], step_us=10.0, say=said.append).run(lines())
        finally:
            hand.close()
    assert result.reason == "cannot read the input: [Errno 5] Input/output error", said
    assert not result.write and result.marks == {"I": {"closed": 510.0}}
