"""The user's path: ``handctl emulate`` in one process, ``handctl grasp --backend serial`` in
another, over a real pseudo-terminal; a lost link is one line and exit code 2."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from handctl.hardware.serial.emulator import Emulator, parse_faults
from handctl.learn.records import GraspRecord
from handctl.learn.store import GraspStore
from handctl.objects import catalog
from handctl.profile import load_profile
from tests.cli import run

H2 = load_profile("H2")


def _emulate(tmp_path: Path, *args: str) -> subprocess.Popen[str]:
    env = {k: v for k, v in os.environ.items() if k != "HANDCTL_DEBUG"}
    return subprocess.Popen(
        [sys.executable, "-m", "handctl", "emulate", "--hand", "H2", *args, "--json"],
        cwd=tmp_path,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def _wait_for_link(emu: subprocess.Popen[str], link: Path) -> None:
    """Wait (up to 10 s) until the emulator has made its link; its stderr if it died."""
    for _ in range(200):
        if link.is_symlink():
            return
        time.sleep(0.05)
    assert link.is_symlink(), emu.stderr.read() if emu.poll() is not None and emu.stderr else ""


def test_emulate_in_one_process_grasp_in_another_over_maestro_with_crc(tmp_path: Path) -> None:
    """The taught C22 grasp, as a user would run it on the simulated hand, over the line."""
    from handctl import session

    taught = session.auto_teach(H2, catalog()["C22"], 2.5)
    angles = ",".join(f"{k}={v:.2f}" for k, v in taught.pattern.items())
    link = tmp_path / "hand"
    emu = _emulate(
        tmp_path, "--protocol", "maestro", "--crc", "--link", str(link), "--object", "C22",
        "--height", "2.5", "--duration", "120",
    )  # fmt: skip
    try:
        _wait_for_link(emu, link)
        r = run(
            "grasp", "--backend", "serial", "--protocol", "maestro", "--crc", "--port", str(link),
            "--pace", "free", "--hand", "H2", "--object", "C22", "--height", "2.5",
            "--angles", angles, "--controller", "event", "--json", cwd=tmp_path,
        )  # fmt: skip
        assert r.returncode == 0, r.stderr
        result = json.loads(r.stdout)
        assert result["backend"] == "serial" and result["error"] is None
        assert result["success"] is True  # the hold test ran on the emulator's object
        assert result["undergrasps"] == []
        assert result["motors"]["I"]["stopped_by"] == "torque"
    finally:
        emu.send_signal(signal.SIGINT)
        out, err = emu.communicate(timeout=20)
    assert emu.returncode == 0, err
    summary = json.loads(out)
    assert summary["protocol"] == "maestro" and summary["commands_received"] > 500
    assert not link.exists()  # the emulator took its link away


def test_an_emulator_interrupted_before_its_thread_starts_still_stops_cleanly(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A SIGTERM that came right after the link appeared, before the serving thread had
    started, made stop() join an unstarted thread: RuntimeError, a traceback, exit 1 (seen
    once in CI as the kill test's failure)."""
    import threading

    def interrupted(self: threading.Thread) -> None:
        raise KeyboardInterrupt

    emu = Emulator(H2, tmp_path / "hand")
    with monkeypatch.context() as m:
        m.setattr(threading.Thread, "start", interrupted)
        with pytest.raises(KeyboardInterrupt):
            emu.start()
    assert (tmp_path / "hand").is_symlink()  # the link was made before the interrupt
    emu.stop()
    assert not (tmp_path / "hand").exists() and not (tmp_path / "hand").is_symlink()


def test_emulate_stopped_by_kill_removes_its_link_and_reports(tmp_path: Path) -> None:
    """`kill` (SIGTERM) on a background emulator ends it as Ctrl-C does: exit 0, its
    summary printed, its link gone (it used to die with the link left behind)."""
    link = tmp_path / "hand"
    emu = _emulate(tmp_path, "--link", str(link), "--duration", "120")
    try:
        _wait_for_link(emu, link)
    finally:
        emu.send_signal(signal.SIGTERM)
        out, err = emu.communicate(timeout=20)
    assert emu.returncode == 0, err
    assert "Traceback" not in err
    assert json.loads(out)["link"] == str(link)
    assert not link.exists() and not link.is_symlink()


def test_lost_link_mid_grasp_is_one_line_exit_2_and_the_store_is_intact(tmp_path: Path) -> None:
    db = tmp_path / "grasps.db"
    angles = {"T1": 130.0, "T2": 140.0, "T3": 30.0, "T4": 20.0, "I": 60.0, "M": 60.0}
    with GraspStore(db) as store:
        store.add(GraspRecord.of(H2, catalog()["C22"], 2.5, angles, list(angles)))
        before = [r.to_json() for r in store.grasps()]
    faults = parse_faults(["disconnect-after=1s"], H2)
    link = tmp_path / "hand"
    with Emulator(H2, link, obj=catalog()["C22"], height_in=2.5, faults=faults):
        r = run(
            "grasp", "--backend", "serial", "--port", str(link), "--pace", "free",
            "--hand", "H2", "--object", "C22", "--height", "2.5", "--pattern", "taught",
            "--db", str(db), "--json", cwd=tmp_path,
        )  # fmt: skip
    assert r.returncode == 2
    assert r.stderr.startswith("handctl: error: lost the hand during the grasp")
    assert r.stderr.count("\n") == 1 and "Traceback" not in r.stderr
    result = json.loads(r.stdout)  # the result is still printed, with its error
    assert result["error"].startswith("lost the hand") and result["success"] is False
    with GraspStore(db) as store:
        assert [x.to_json() for x in store.grasps()] == before


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["grasp", "--backend", "serial", "--object", "C22", "--angles", "I=40"], "needs --port"),
        (["grasp", "--backend", "serial", "--port", "x", "--protocol", "can"], "--protocol"),
        (["grasp", "--port", "/dev/ttyACM0", "--angles", "I=40"], "--backend serial"),
        (["grasp", "--backend", "serial", "--port", "/nonexistent/tty", "--object", "C22",
          "--angles", "I=40"],
         "cannot open port '/nonexistent/tty'"),
        (["grasp", "--backend", "serial", "--port", "x", "--crc", "--object", "C22",
          "--angles", "I=40"],
         "--crc is a Maestro setting (--protocol maestro)"),
        # teach takes --crc too (a Maestro with CRC on could not be taught on)
        (["teach", "--auto", "--backend", "serial", "--port", "x", "--crc", "--object", "C22"],
         "--crc is a Maestro setting (--protocol maestro)"),
        (["emulate", "--link", "/nonexistent/dir/hand"],
         "directory '/nonexistent/dir' does not exist"),
        # a file named as the link's folder was said not to exist
        (["emulate", "--link", "/dev/null/hand"], "'/dev/null' is a file, not a directory"),
        (["emulate", "--link", "hand", "--fault", "boom=1"], "unknown --fault 'boom'"),
        (["emulate", "--link", "hand", "--mirrored", "t3,X9"], "--mirrored 'X9': no such motor"),
        (["emulate", "--link", "hand", "--protocol", "can"], "unknown protocol 'can'"),
        # Path('') is '.': "--link '.' exists and is not a link; remove it"
        (["emulate", "--link", ""], "--link '' is empty; give a path for the link"),
        # an empty --height hung the object at the default 2.5 in, an empty --mirrored
        # mirrored nothing: both as if not given
        (["emulate", "--link", "hand", "--object", "C22", "--height", "", "--duration", "0"],
         "height '' is not a length"),
        (["emulate", "--link", "hand", "--mirrored", " ", "--duration", "0"],
         "--mirrored ' ' names no motor"),
        # NaN was a ValueError traceback from the ADC model; 100 V made every sensor rail
        (["emulate", "--link", "hand", "--zero-drift", "nan", "--duration", "0"],
         "--zero-drift nan: allowed -2.5..2.5 V"),
        (["emulate", "--link", "hand", "--zero-drift", "100", "--duration", "0"],
         "--zero-drift 100: allowed -2.5..2.5 V"),
    ],
)  # fmt: skip
def test_bad_serial_input_is_one_line(tmp_path: Path, args: list[str], message: str) -> None:
    r = run(*args, cwd=tmp_path)
    assert r.returncode == 2, r.stderr
    assert r.stderr.startswith("handctl: error: ") and message in r.stderr
    assert r.stderr.count("\n") == 1


@pytest.mark.parametrize(
    ("emulated", "given", "command"),
    [
        ("H2", "H1", ["grasp", "--object", "C22", "--height", "2.5", "--angles", "I=40"]),
        ("H1", "H2", ["grasp", "--object", "C22", "--height", "2.5", "--angles", "I=40"]),
        ("H2", "H1", ["teach", "--auto", "--object", "C22", "--height", "2.5"]),
    ],
)
def test_a_host_with_another_hand_than_the_emulators_is_one_line(
    tmp_path: Path, emulated: str, given: str, command: list[str]
) -> None:
    """The firmware takes any hand's CONFIGURE: H1's profile drove an emulated H2 and printed
    a dropped grasp (exit 0), and teach --auto ended in a traceback (its load query)."""
    link = tmp_path / "hand"
    with Emulator(load_profile(emulated), link, obj=catalog()["C22"], height_in=2.5):
        r = run(
            *command, "--backend", "serial", "--port", str(link), "--pace", "free",
            "--hand", given, "--json", cwd=tmp_path,
        )  # fmt: skip
    assert r.returncode == 2, r.stdout + r.stderr
    assert r.stderr == (
        f"handctl: error: the emulator on {link} emulates hand {emulated}, not {given}: "
        f"give --hand {emulated}, or start the emulator with --hand {given}\n"
    )
    assert r.stdout == ""  # no result for a grasp that never ran


def test_crc_on_the_host_against_a_maestro_without_crc_is_one_line(tmp_path: Path) -> None:
    """A Maestro with 'Enable CRC' off takes each CRC byte of ours for a stray data byte (a
    protocol error) and runs the commands unchecked: the grasp ran and exited 0 without a word,
    though the user asked for CRC-checked commands."""
    link = tmp_path / "hand"
    with Emulator(H2, link, protocol="maestro", crc=False):
        r = run(
            "grasp", "--backend", "serial", "--protocol", "maestro", "--crc", "--port",
            str(link), "--pace", "free", "--hand", "H2", "--object", "C22", "--height", "2.5",
            "--angles", "I=40", "--json", cwd=tmp_path,
        )  # fmt: skip
    assert r.returncode == 2, r.stdout + r.stderr
    assert r.stderr.startswith(f"handctl: error: the Maestro on {link} ")
    assert "'Enable CRC' is off" in r.stderr and "without --crc" in r.stderr
    assert r.stderr.count("\n") == 1 and r.stdout == ""


def test_a_host_at_another_baud_rate_than_the_emulated_device_gets_no_answer(
    tmp_path: Path,
) -> None:
    """A real board at 115200 baud reads a 9600 baud host's bytes as garbage; the emulator
    answered at any rate (a pty carries the rate but moves bytes regardless), so a wrong
    --baud passed the rehearsal and failed on the real hand."""
    link = tmp_path / "hand"
    with Emulator(H2, link, baudrate=115200) as emu:
        r = run(
            "grasp", "--backend", "serial", "--port", str(link), "--baud", "9600",
            "--pace", "free", "--hand", "H2", "--object", "C22", "--height", "2.5",
            "--angles", "I=40", cwd=tmp_path,
        )  # fmt: skip
        assert emu.misclocked_bytes > 0
    assert r.returncode == 2, r.stdout + r.stderr
    assert r.stderr == (
        f"handctl: error: no handctl firmware answers on {link} (check the port, --baud 9600, "
        "and that the board runs firmware/; a Pololu Maestro needs --protocol maestro)\n"
    )


@pytest.mark.parametrize(
    ("make", "message"),
    [
        ("missing", "no such port; is the board plugged in? ("),
        ("dangling", "it links to {target}, which is gone (the emulator or device that made"),
        ("directory", "it is not a serial port (a directory): give the board's device"),
        ("file", "it is not a serial port (not a terminal device): give the board's device"),
        ("held", "another program has it open (a second handctl, the Arduino IDE's serial"),
    ],
)
def test_a_port_that_will_not_open_says_why_and_what_to_do(
    tmp_path: Path, make: str, message: str
) -> None:
    """pyserial's text named the errno twice and no remedy ('[Errno 11] Could not exclusively
    lock port ...'), said 'No such file' for a link that ls shows, and 'Inappropriate ioctl'
    for a file that is not a tty."""
    import serial

    port = tmp_path / "port"
    target = tmp_path / "gone"
    held = None
    if make == "dangling":
        port.symlink_to(target)
    elif make == "directory":
        port.mkdir()
    elif make == "file":
        port.write_text("")
    elif make == "held":
        master, slave = os.openpty()
        port.symlink_to(os.ttyname(slave))
        held = serial.Serial(str(port), exclusive=True)  # another program holds it
    try:
        r = run(
            "grasp", "--backend", "serial", "--port", str(port), "--hand", "H2",
            "--object", "C22", "--height", "2.5", "--angles", "I=40", cwd=tmp_path,
        )  # fmt: skip
    finally:
        if held is not None:
            held.close()
            os.close(master)
            os.close(slave)
    assert r.returncode == 2
    expected = f"handctl: error: cannot open port '{port}': " + message.format(target=target)
    assert r.stderr.startswith(expected), r.stderr
    assert r.stderr.count("\n") == 1 and r.stdout == ""


def test_a_second_emulator_on_a_live_link_is_refused_and_a_stop_removes_only_its_own_link(
    tmp_path: Path,
) -> None:
    """A second ``emulate --link L`` took L over from a running one without a word (the
    host then talked to the second hand), and the first, once stopped, removed the second's
    link. A link left by a killed emulator (its pty gone) is still replaced."""
    link = tmp_path / "hand"
    with Emulator(H2, link):
        first = os.readlink(link)
        r = run("emulate", "--hand", "H1", "--link", str(link), "--duration", "1", cwd=tmp_path)
        assert r.returncode == 2, r.stdout + r.stderr
        assert r.stderr == (
            f"handctl: error: --link '{link}' already leads to {first}, which is open "
            "(another emulator serving it?): stop that one, pick another --link, or remove "
            "the link if nothing serves it\n"
        )
        assert os.readlink(link) == first  # still the running emulator's
        link.unlink()
        link.symlink_to(tmp_path / "someone-elses")  # replaced behind the emulator's back
    assert os.readlink(link) == str(tmp_path / "someone-elses")  # not the emulator's to remove
    with Emulator(H2, link):  # over a dangling link: the killed emulator's leftover
        assert os.readlink(link).startswith("/dev/pts/")
    assert not link.is_symlink()
