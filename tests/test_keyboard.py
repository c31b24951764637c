"""The keyboard teach session (plugins/handctl-keyboard).

The main test is a person at a terminal: ``handctl teach --modality keyboard`` runs in a real
pseudo-terminal (pexpect) with C22 hanging at 2.5 in, on the simulated hand and on a serial
hand (``handctl emulate`` on another pseudo-terminal); keystrokes aim the thumb, close the
four fingers to contact, save, save again and undo, try to jog past a limit and quit; then
the SQLite grasp store must hold the one grasp with sensible angles.

The state machine behind the keys is also tested on its own, on the test double of a hand
(tests/fakes.py: pure logic, no physics), for what the screen cannot show quickly.
"""

from __future__ import annotations

import contextlib
import os
import re
import signal
import subprocess
import sys
import termios
import time
from collections.abc import Iterable, Iterator, Mapping
from importlib.metadata import version
from pathlib import Path
from typing import Any

import pexpect
import pytest
from handctl_keyboard.keys import BINDINGS, command_for, describe, help_items
from handctl_keyboard.screen import frame, layout, torque_cell
from handctl_keyboard.state import TeachState

from handctl.hardware.base import HandReading
from handctl.learn.store import GraspStore
from handctl.modality import (
    Action,
    Modality,
    ModalityContext,
    MotorCommand,
    Quit,
    SaveGrasp,
    run_modality,
)
from handctl.profile import load_profile
from tests.cli import emulated_serial_hand
from tests.fakes import FakeHand


def _spawn(tmp_path: Path, *args: str, rows: int = 30, cols: int = 130) -> pexpect.spawn:
    env = {k: v for k, v in os.environ.items() if k != "HANDCTL_DEBUG"}
    env.update(TERM="xterm-256color", HANDCTL_DATA_DIR=str(tmp_path / "data"))
    return pexpect.spawn(
        sys.executable,
        ["-m", "handctl", "teach", "--modality", "keyboard", *args],
        env=env,
        cwd=str(tmp_path),
        encoding="utf-8",
        dimensions=(rows, cols),
        timeout=30,
    )


@contextlib.contextmanager
def _hand(backend: str, tmp_path: Path) -> Iterator[list[str]]:
    """The backend options of a session: the simulated hand, or a serial hand served by
    ``handctl emulate`` on a pseudo-terminal with C22 hanging at 2.5 in."""
    if backend == "sim":
        yield ["--backend", "sim"]
        return
    with emulated_serial_hand(tmp_path, "--object", "C22", "--height", "2.5") as options:
        yield options


@pytest.mark.parametrize("backend", ["sim", "serial"])
def test_a_person_teaches_c22_by_keystrokes_and_the_store_holds_the_grasp(tmp_path, backend):
    db = tmp_path / "taught.sqlite"
    args = ("--hand", "H2", "--object", "C22", "--height", "2.5", "--db", str(db))
    with _hand(backend, tmp_path) as hand_args:
        _teach_by_keys(_spawn(tmp_path, *hand_args, *args))

    with GraspStore(db) as store:
        records = store.grasps()
    assert len(records) == 1  # saved, undone, saved again (the press between stored nothing)
    rec = records[0]
    assert (rec.hand, rec.object_id, rec.height_in, rec.taught_by) == ("H2", "C22", 2.5, "keyboard")
    # The simulated hand's torques are told from a real one's; handctl emulate behind the
    # serial backend is a simulation too, and says so.
    assert rec.backend == {"sim": "sim", "serial": "serial-emulated"}[backend]
    assert rec.role == "test"  # C22's role in the source's split, as a generated grasp has
    assert rec.angles["T1"] == pytest.approx(138.0)
    profile = load_profile("H2")
    for finger in ("I", "M", "R", "P"):
        # Stopped at contact: well closed, short of the limit (a finger that met nothing
        # would close to 105).
        assert 40.0 < rec.angles[finger] < profile.motor(finger).max_deg - 5, rec.angles
        assert rec.torques_nm[finger] is not None
    # Every finger "c" stopped on the cylinder is active, however its torque reading has
    # settled since (saved a second or so later, the serial hand's index read 0.06 of a
    # 0.16 N*m threshold and was left out).
    assert {"I", "M", "R", "P", "T1"} <= set(rec.active)
    assert "T2" not in rec.active  # aimed, never closed


def _teach_by_keys(child: pexpect.spawn) -> None:
    """The keystrokes of a person teaching C22, checking the screen as they go."""
    try:
        child.expect("q quit")  # the first screen: table, status, then the key help
        text = child.before + child.after
        for label in ("T1", "T4", "moving: -", "↑/k close 1°", "c close finger", "u undo"):
            assert label in text
        # Aim the thumb: select T1 (motor 5), 9 x 5 degrees and 3 x 1 degree closed, 90 -> 138.
        child.send("5" + "K" * 9 + "kkk")
        child.expect(r"T1\s+T\s+138\.0")
        # Close index, middle, ring and little finger until each touches the cylinder.
        child.send("1c2c3c4c")
        child.expect(r"moving: [IMRP]")
        child.expect("moving: -", timeout=40)
        child.send("s")
        child.expect(r"saved grasp #1 \(C22 at 2\.5 in\)")
        child.send("s")  # nothing moved: not stored twice
        child.expect(r"already saved \(no change since grasp #1\)")
        child.send("u")
        child.expect(r"deleted grasp #1")
        child.send("s")  # after an undo the same pose is stored again
        child.expect(r"saved grasp #2")
        # Past the limit: the guard holds the middle finger at 105 and the screen says so.
        child.send("2" + "K" * 12)
        child.expect(r"M: asked \d+\.\d°, held at 105\.0° \(limit 0\.\.105°\)")
        child.send("q")
        child.expect(pexpect.EOF)
    finally:
        child.close(force=True)
    assert child.exitstatus == 0, child.before


def test_save_twice_stores_once_and_a_move_typed_with_the_save_is_in_it(tmp_path):
    """Saving again with nothing moved says so and stores nothing (it stored the same grasp
    twice); a save typed together with a jog ("KKs") stores the jogged pose (it stored the
    pose from before the jog, which the screen no longer showed)."""
    db = tmp_path / "taught.sqlite"
    child = _session_after_one_save(tmp_path, db)
    try:
        child.send("s")
        child.expect(r"already saved \(no change since grasp #1\)")
        child.send("KKs")  # index 10 degrees closed, and save, in one write
        child.expect(r"saved grasp #2")
        child.send("s")
        child.expect(r"already saved \(no change since grasp #2\)")
        child.send("u")
        child.expect(r"deleted grasp #2")
        child.send("s")  # undone, the same pose is stored again
        child.expect(r"saved grasp #3")
        child.send("jsq")  # a move, a save and quit in one write: saved, then quit
        child.expect(pexpect.EOF)
    finally:
        child.close(force=True)
    assert child.exitstatus == 0, child.before
    assert "saved 3 grasp(s): #1, #3, #4" in child.before, child.before
    with GraspStore(db) as store:
        index = [rec.angles["I"] for rec in sorted(store.grasps(), key=lambda r: r.id)]
    assert index == [pytest.approx(0.0), pytest.approx(10.0), pytest.approx(9.0)]


def _session_after_one_save(tmp_path, db):
    """A pty session teaching C22 on simulated H2 into ``db``, once its first save is shown."""
    child = _spawn(tmp_path, "--hand", "H2", "--backend", "sim", "--object", "C22",
                   "--height", "2.5", "--db", str(db))  # fmt: skip
    try:
        child.expect("q quit")
        child.send("s")
        child.expect(r"saved grasp #1")
    except BaseException:
        child.close(force=True)
        raise
    return child


@pytest.mark.parametrize(("signum", "status"), [(signal.SIGTERM, 143), (signal.SIGHUP, 129)])
def test_killed_with_sigterm_the_session_gives_the_terminal_back(tmp_path, signum, status):
    """`kill` (SIGTERM) or `kill -HUP` during a session: it ends at once with a killed
    process's status (143, 129), no traceback, the alternate screen left, the cursor shown
    and line mode back (it used to die in full screen, cbreak, cursor hidden: SIGHUP did
    until it was handled as SIGTERM is), and what was saved stays."""
    db = tmp_path / "taught.sqlite"
    child = _session_after_one_save(tmp_path, db)
    try:
        child.kill(signum)
        child.expect(pexpect.EOF, timeout=30)
        lflag = termios.tcgetattr(child.child_fd)[3]
    finally:
        child.close(force=True)
    assert child.exitstatus == status, (child.exitstatus, child.signalstatus)
    after_kill = child.before  # the output since "saved grasp #1"
    assert "Traceback" not in after_kill
    assert "\x1b[?1049l" in after_kill and "\x1b[?25h" in after_kill  # screen, cursor back
    # After the screen is put back: what a quit prints, the held events and the summary.
    shown = re.sub(r"\x1b\[[0-9;?]*[A-Za-z]", "", after_kill.split("\x1b[?1049l")[-1])
    assert "H2 keyboard session on sim: interrupted, saved 1 grasp(s): #1" in shown, shown
    assert lflag & termios.ICANON and lflag & termios.ECHO  # cbreak undone
    with GraspStore(db) as store:
        assert store.count() == 1


def test_ctrl_backslash_ends_the_session_through_its_clean_up(tmp_path):
    """Ctrl-\\ (SIGQUIT, which cbreak mode still sends) killed the process outright: the
    shell was left in the alternate screen, in cbreak mode with no cursor, and the summary of
    what was saved was never shown. It ends as SIGTERM does, with a killed status (131)."""
    db = tmp_path / "taught.sqlite"
    child = _session_after_one_save(tmp_path, db)
    try:
        child.send("\x1c")  # Ctrl-\\
        child.expect(pexpect.EOF, timeout=30)
        lflag = termios.tcgetattr(child.child_fd)[3]
    finally:
        child.close(force=True)
    assert child.exitstatus == 128 + signal.SIGQUIT, (child.exitstatus, child.signalstatus)
    assert "\x1b[?1049l" in child.before and "\x1b[?25h" in child.before
    shown = re.sub(r"\x1b\[[0-9;?]*[A-Za-z]", "", child.before.split("\x1b[?1049l")[-1])
    assert "H2 keyboard session on sim: interrupted, saved 1 grasp(s): #1" in shown, shown
    assert lflag & termios.ICANON and lflag & termios.ECHO
    with GraspStore(db) as store:
        assert store.count() == 1


def test_closing_the_terminal_ends_the_session_through_its_clean_up(tmp_path):
    """The terminal window closed (the pty's master side gone, so SIGHUP and every write
    failing): the session unwinds (the hand is closed) and exits 129, not killed by the
    signal mid-loop, and the grasp saved before it stays."""
    db = tmp_path / "taught.sqlite"
    child = _session_after_one_save(tmp_path, db)
    os.close(child.child_fd)  # what a terminal emulator does when its window closes
    child.closed = True  # pexpect must not touch the fd again
    deadline = time.monotonic() + 30
    pid, wait_status = 0, 0
    while pid == 0 and time.monotonic() < deadline:
        pid, wait_status = os.waitpid(child.pid, os.WNOHANG)
        time.sleep(0.05)
    if pid == 0:
        os.kill(child.pid, signal.SIGKILL)
        os.waitpid(child.pid, 0)
        pytest.fail("the session kept running with its terminal gone")
    assert os.WIFEXITED(wait_status), f"killed by signal {os.WTERMSIG(wait_status)}"
    assert os.WEXITSTATUS(wait_status) == 129
    with GraspStore(db) as store:
        assert store.count() == 1


def test_a_serial_hand_unplugged_mid_session_is_one_line_naming_the_link_and_the_saves(tmp_path):
    """The emulator (the hand) gone after a save: one line saying the link failed and which
    grasps were saved (it said "modality 'keyboard' failed: HandLinkError", blaming the
    plugin, and the held 'saved' event was never shown), exit 2, the terminal back."""
    db = tmp_path / "taught.sqlite"
    link = tmp_path / "hand-tty"
    emulator = subprocess.Popen(
        [sys.executable, "-m", "handctl", "emulate", "--hand", "H2", "--link", str(link),
         "--duration", "120s"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    try:
        deadline = time.monotonic() + 60
        while not link.exists():
            assert emulator.poll() is None and time.monotonic() < deadline, "no emulator link"
            time.sleep(0.1)
        child = _spawn(tmp_path, "--hand", "H2", "--backend", "serial", "--port", str(link),
                       "--object", "C22", "--db", str(db))  # fmt: skip
        try:
            child.expect("q quit")
            child.send("s")
            child.expect(r"saved grasp #1")
            emulator.terminate()  # the hand unplugged
            child.expect(pexpect.EOF, timeout=30)
            lflag = termios.tcgetattr(child.child_fd)[3]
        finally:
            child.close(force=True)
    finally:
        emulator.terminate()
        emulator.wait(timeout=30)
    assert child.exitstatus == 2
    last = child.before.split("\x1b[?1049l")[-1]  # after the screen was put back
    text = re.sub(r"\x1b\[[0-9;?]*[A-Za-z]", "", last)  # the screen's last sequences
    (line,) = [ln for ln in text.splitlines() if ln.strip()]
    assert line.startswith("handctl: error: lost the hand during the session: port "), line
    assert line.endswith("(saved before it: #1)") and "modality" not in line, line
    assert lflag & termios.ICANON and lflag & termios.ECHO
    with GraspStore(db) as store:
        assert store.count() == 1


def test_ctrl_z_gives_the_shell_its_terminal_and_fg_takes_it_back(tmp_path):
    """Ctrl-Z in a shell with job control: the session leaves the alternate screen, shows
    the cursor and puts line mode back before it stops (the shell was left in the alternate
    screen with no cursor), and after `fg` keys act at once again (they needed Enter: the
    shell had put line mode back)."""
    env = {k: v for k, v in os.environ.items() if k != "HANDCTL_DEBUG"}
    env.update(TERM="xterm-256color", HANDCTL_DATA_DIR=str(tmp_path / "data"), PS1="shell$ ")
    shell = pexpect.spawn(
        "bash", ["--norc", "--noprofile", "-i"], env=env, cwd=str(tmp_path),
        encoding="utf-8", dimensions=(30, 130), timeout=30,
    )  # fmt: skip
    try:
        shell.expect_exact("shell$ ")
        shell.sendline(f"{sys.executable} -m handctl teach --modality keyboard --hand H2")
        shell.expect("q quit")
        shell.send("\x1a")  # Ctrl-Z
        shell.expect("Stopped")
        stopped = shell.before  # what the session wrote as it stopped
        shell.expect_exact("shell$ ")
        shell.sendline("fg")
        shell.expect("q quit")  # painted again
        time.sleep(0.5)
        assert not termios.tcgetattr(shell.child_fd)[3] & termios.ICANON  # cbreak again
        shell.send("9")  # no Enter
        shell.expect("no motor 9: this hand has 8")
        shell.send("q")
        shell.expect("H2 keyboard session on sim: \\d+ periods")
        shell.expect_exact("shell$ ")
        shell.sendline("exit")
        shell.expect(pexpect.EOF)
    finally:
        shell.close(force=True)
    # The screen was left (alternate screen off, cursor shown) before the shell's prompt.
    assert "\x1b[?1049l" in stopped and "\x1b[?25h" in stopped, stopped


def test_ctrl_c_ends_the_session_and_its_summary_says_interrupted(tmp_path):
    """Ctrl-C in a session: the summary says it was interrupted and what was saved (it said
    "None periods, None commands": an interrupted session has no report)."""
    db = tmp_path / "taught.sqlite"
    child = _session_after_one_save(tmp_path, db)
    try:
        child.send("\x03")
        child.expect(pexpect.EOF, timeout=30)
    finally:
        child.close(force=True)
    after = child.before
    assert "Traceback" not in after and "None" not in after, after
    assert "H2 keyboard session on sim: interrupted, saved 1 grasp(s): #1" in after, after
    with GraspStore(db) as store:
        assert store.count() == 1


def test_keys_the_session_does_not_know_do_nothing_and_esc_alone_quits(tmp_path):
    """Ctrl+Up, Shift+Right, Alt+x, F5 and plain unbound keys do nothing but say so, naming
    the key (they said nothing): a sequence blessed does not know came as Esc (quit) and
    then its characters (its digits selecting motors), so Ctrl+Up ended the session. Arrow
    keys still work with the shorter Esc wait, and Esc on its own still quits."""
    child = _spawn(tmp_path, "--hand", "H2", "--object", "C22")
    try:
        child.expect("q quit")
        for keys, name in [
            ("\x1b[1;5A", "Ctrl+Up"),
            ("\x1b[1;2C", "Shift+Right"),
            ("\x1bx", "Alt+x"),
            ("\x1b[15~", "F5"),
            ("\x01", "Ctrl+A"),
            ("z", "'z'"),
            ("0", "'0'"),
        ]:
            child.send(keys)
            child.expect_exact(f"> key {name} does nothing here: see the key list below")
        child.send("zZ0!")
        child.send("k")  # still motor 1 (I) selected: no digit of a sequence chose another
        child.expect(r">  1 I\s+I\s+1\.0 ")
        child.send("\x1b[A")  # Up, as xterm sends it in normal and in application mode
        child.expect(r">  1 I\s+I\s+2\.0 ")
        child.send("\x1bOA")
        child.expect(r">  1 I\s+I\s+3\.0 ")
        child.send("\x1b[C")  # Right: the next motor
        child.expect(r">  2 M\s+M\s+0\.0 ")
        child.send("9")
        child.expect("no motor 9: this hand has 8")
        child.send("\x1b")
        child.expect(pexpect.EOF)
    finally:
        child.close(force=True)
    assert child.exitstatus == 0
    assert "H2 keyboard session on sim:" in child.before and "Traceback" not in child.before


def test_an_arrow_key_whose_sequence_comes_in_parts_is_still_one_key(tmp_path):
    """A slow link delivers Up's ESC [ and its A in two reads, further apart than the 50 ms
    a lone Esc waits: it was read as "key Alt+[ does nothing" and then 'A' as a key of its
    own, and Ctrl+Up's 1;5A as keys too (its 1 and 5 selected motors). The parts are put
    together; Esc alone still quits."""
    child = _spawn(tmp_path, "--hand", "H2", "--object", "C22")
    try:
        child.expect("q quit")
        for first, rest, expect in [
            ("\x1b[", "A", r">  1 I\s+I\s+1\.0 "),  # Up
            ("\x1bO", "A", r">  1 I\s+I\s+2\.0 "),  # Up in application mode
            ("\x1b[1;", "5A", r"> key Ctrl\+Up does nothing here"),
            ("\x1b[", "C", r">  2 M\s+M\s+0\.0 "),  # Right: the next motor
        ]:
            child.send(first)
            time.sleep(0.2)  # the rest arrives 200 ms later
            child.send(rest)
            child.expect(expect)
        child.send("k")  # still motor 2: no digit of Ctrl+Up's selected one
        child.expect(r">  2 M\s+M\s+1\.0 ")
        child.send("\x1b[")  # Alt+[ is such a beginning and no more: named once it waited
        child.expect_exact("> key Alt+[ does nothing here")
        child.send("\x1b")
        child.expect(pexpect.EOF)
    finally:
        child.close(force=True)
    assert child.exitstatus == 0
    assert "'A' does nothing" not in child.before


def test_an_arrow_key_split_right_after_its_esc_is_one_key_and_esc_alone_still_quits(tmp_path):
    """A slow link delivering Up's ESC in one read and its [ A in the next, more than the
    50 ms a read waits behind an ESC, quit the session (the ESC read as Esc). The ESC now
    waits, without holding up the session, for the rest (as curses' ESCDELAY does); only
    then is it Esc."""
    child = _spawn(tmp_path, "--hand", "H2", "--object", "C22")
    try:
        child.expect("q quit")
        for rest, expect in [
            ("[A", r">  1 I\s+I\s+1\.0 "),  # Up
            ("OA", r">  1 I\s+I\s+2\.0 "),  # Up in application mode
            ("[1;5A", r"> key Ctrl\+Up does nothing here"),
            ("[C", r">  2 M\s+M\s+0\.0 "),  # Right: the next motor
        ]:
            child.send("\x1b")
            time.sleep(0.1)  # the rest arrives 100 ms later: twice the 50 ms a read waits
            child.send(rest)
            child.expect(expect)
        child.send("k")  # still motor 2 and the session going: no ESC was read as Esc
        child.expect(r">  2 M\s+M\s+1\.0 ")
        child.send("\x1b")  # Esc alone, nothing behind it: quits
        child.expect(pexpect.EOF)
    finally:
        child.close(force=True)
    assert child.exitstatus == 0
    assert "H2 keyboard session on sim:" in child.before and "Traceback" not in child.before


def test_a_40x10_terminal_shows_keys_message_and_selected_motor_and_resizing_redraws(tmp_path):
    """A small terminal (40 x 10) still shows the message line, a key list with quit and the
    selected motor's row (the key help, the messages and motors 7-8 of H2 were cut off the
    bottom); made larger mid-session, the full screen comes back."""
    child = _spawn(tmp_path, "--hand", "H2", "--object", "C22", rows=10, cols=40)
    try:
        child.expect("q quit")
        child.send("9")
        child.expect("no motor 9: this hand has 8")
        child.send("8")
        child.expect(r">  8 T4\s+0\.0")
        child.setwinsize(30, 130)
        child.expect("previous motor")  # the whole key help again
        child.expect("saved this session: -")
        child.send("q")
        child.expect(pexpect.EOF)
    finally:
        child.close(force=True)
    assert child.exitstatus == 0


@pytest.mark.parametrize(("width", "height"), [(40, 9), (30, 6), (60, 12), (20, 3), (130, 29)])
def test_the_layout_fits_any_terminal_and_keeps_what_teaching_needs(width, height):
    profile = load_profile("H2")
    with FakeHand(profile) as hand:
        state = TeachState(profile)
        state.tick(hand.last_reading)
        rows = state.view(hand.last_reading)
    for selected in range(len(rows)):
        lines, at = layout("title", rows, selected, [], [3], "hello", width=width, height=height)
        assert len(lines) <= height and all(len(line) <= width for line in lines), lines
        assert lines[at].startswith(f" > {selected + 1:>2} {rows[selected].name} ")
        assert "> hello" in lines
        if height >= 6:  # room for the title, one motor row, the message and the keys
            assert any("q quit" in line for line in lines), lines
    full, at = layout("title", rows, 2, [], [], "hi", width=130, height=None)
    assert full == frame("title", rows, 2, [], [], "hi", width=130) and at == 5


@pytest.mark.parametrize("term", ["dumb", "no-such-terminal"])
def test_a_terminal_that_cannot_move_the_cursor_is_a_one_line_error(tmp_path, term):
    """TERM=dumb (an editor's shell buffer) or one with no terminfo entry: the session ran
    and appended every redraw to the last, an endless line; it is refused in one line
    naming TERM (no curses warning either), and nothing is saved."""
    db = tmp_path / "none.sqlite"
    env = {k: v for k, v in os.environ.items() if k != "HANDCTL_DEBUG"}
    env.update(TERM=term, HANDCTL_DATA_DIR=str(tmp_path / "data"))
    child = pexpect.spawn(
        sys.executable,
        ["-m", "handctl", "teach", "--modality", "keyboard", "--object", "C22", "--db", str(db)],
        env=env, cwd=str(tmp_path), encoding="utf-8", dimensions=(30, 130), timeout=60,
    )  # fmt: skip
    try:
        child.expect(pexpect.EOF)
    finally:
        child.close(force=True)
    assert child.exitstatus == 2, child.before
    assert child.before.strip().splitlines() == [
        "handctl: error: the keyboard session needs a terminal that can move the cursor: "
        f"TERM='{term}' cannot; allowed: a terminal type with cursor addressing, e.g. "
        "TERM=xterm-256color, screen or vt100"
    ]
    with GraspStore(db) as store:
        assert store.count() == 0


def test_on_a_vt100_the_screen_has_no_terminfo_delays_in_it(tmp_path):
    """TERM=vt100 (serial consoles, old clients): its terminfo asks for delays after some
    sequences ($<5>), which curses turns into padding; they reached the terminal as text,
    "$<3>" and "$<5>" on every line."""
    env = {k: v for k, v in os.environ.items() if k != "HANDCTL_DEBUG"}
    env.update(TERM="vt100", HANDCTL_DATA_DIR=str(tmp_path / "data"))
    child = pexpect.spawn(
        sys.executable, ["-m", "handctl", "teach", "--modality", "keyboard", "--hand", "H1"],
        env=env, cwd=str(tmp_path), encoding="utf-8", dimensions=(30, 130), timeout=30,
    )  # fmt: skip
    try:
        child.expect("q quit")
        child.send("2k")
        child.expect(r">  2 I\s+I\s+1\.0 ")
        screen = child.before
        child.send("q")
        child.expect(pexpect.EOF)
    finally:
        child.close(force=True)
    assert child.exitstatus == 0
    assert "\x1b[2;1H" in screen  # it does move the cursor
    assert "$<" not in screen + child.before, screen[:300]


def test_in_the_c_locale_without_utf8_the_screen_is_plain_ascii_with_no_question_marks(
    tmp_path,
):
    """LC_ALL=C with Python's UTF-8 coercion off (the terminal is ASCII): every symbol has
    a plain stand-in; the degree sign had none and came out as "?" ("close 1?")."""
    env = {k: v for k, v in os.environ.items() if k not in ("HANDCTL_DEBUG", "LANG")}
    env.update(LC_ALL="C", PYTHONUTF8="0", PYTHONCOERCECLOCALE="0", TERM="xterm-256color")
    child = pexpect.spawn(
        sys.executable, ["-m", "handctl", "teach", "--modality", "keyboard", "--hand", "H1"],
        env=env, cwd=str(tmp_path), dimensions=(30, 130), timeout=30,
    )  # fmt: skip
    try:
        child.expect(b"q quit")
        child.send("2" + "K" * 30)  # past the limit: a message with angles in it
        child.expect(rb"I: asked \d+\.\d")
        child.expect(b"q quit")
        child.send("q")
        child.expect(pexpect.EOF)
        screen = child.before
    finally:
        child.close(force=True)
    assert child.exitstatus == 0
    assert all(b < 128 for b in screen)
    assert b"?" not in screen.replace(b"\x1b[?", b""), screen[-400:]  # but escape sequences
    assert b"close 1 " in screen and b"</h previous motor" in screen


def _teach_without_a_terminal(tmp_path: Path, *args: str) -> list[str]:
    """``teach --modality keyboard ARGS`` with standard input not a terminal: its stderr
    lines, after checking it exits 2."""
    env = {k: v for k, v in os.environ.items() if k != "HANDCTL_DEBUG"}
    res = subprocess.run(
        [sys.executable, "-m", "handctl", "teach", "--modality", "keyboard", *args],
        stdin=subprocess.DEVNULL,
        capture_output=True,
        text=True,
        env=env,
        cwd=tmp_path,
        timeout=120,
    )
    assert res.returncode == 2
    return res.stderr.strip().splitlines()


def test_without_a_terminal_it_is_a_one_line_error_and_nothing_is_saved(tmp_path):
    db = tmp_path / "none.sqlite"
    lines = _teach_without_a_terminal(tmp_path, "--hand", "H1", "--object", "C22", "--db", str(db))
    assert lines == [
        "handctl: error: the keyboard session needs an interactive terminal: standard input "
        "is not one"
    ]
    with GraspStore(db) as store:
        assert store.count() == 0


KEYBOARD = f"modality 'keyboard' (from handctl-keyboard {version('handctl-keyboard')})"


def test_an_unknown_option_is_a_one_line_error_naming_it_and_nothing_is_saved(tmp_path):
    """--option close_deg_per_sec=10 (a typo) was ignored without a word and the session ran
    at the default speed; now it is refused, naming the option and the one allowed (it is
    checked before the terminal is, so no terminal is needed to see it)."""
    db = tmp_path / "none.sqlite"
    args = ("--hand", "H1", "--object", "C22", "--db", str(db))
    lines = _teach_without_a_terminal(tmp_path, *args, "--option", "close_deg_per_sec=10")
    assert lines == [  # the plugin named as every plugin message names it
        f"handctl: error: {KEYBOARD}: unknown option 'close_deg_per_sec'; allowed: close_deg_per_s"
    ]
    with GraspStore(db) as store:
        assert store.count() == 0


@pytest.mark.parametrize("value", ["-1", "0", "fast", "inf"])
def test_a_bad_close_speed_is_refused_as_typed_before_the_hand_opens(tmp_path, value):
    """close_deg_per_s=-1 was refused by the session itself once the hand was open (a serial
    hand reset for nothing; here the missing port was the error instead), and named the
    value as the float it became ('-1.0'); it is refused with the other options, as typed."""
    db = tmp_path / "none.sqlite"
    args = ("--hand", "H1", "--object", "C22", "--db", str(db))
    no_port = ("--backend", "serial", "--port", str(tmp_path / "no-such-port"))
    lines = _teach_without_a_terminal(
        tmp_path, *args, *no_port, "--option", f"close_deg_per_s={value}"
    )
    assert lines == [
        f"handctl: error: {KEYBOARD}: option close_deg_per_s='{value}': allowed a positive "
        "number of deg/s"
    ]
    assert not db.exists()


@pytest.mark.parametrize(
    ("args", "named"),
    [(("--height", "99"), "--height '99'"), (("--diameter", "50mm"), "--diameter '50mm'")],
)
def test_a_height_or_size_with_no_object_is_refused_before_the_hand_opens(tmp_path, args, named):
    """--height 99 (out of range too) with no --object was ignored: the session ran with
    nothing to save against. Now one line names the flag and what to give with it."""
    (line,) = _teach_without_a_terminal(
        tmp_path, "--hand", "H2", "--db", str(tmp_path / "g.sqlite"), *args
    )
    assert line.startswith(f"handctl: error: {named} names no object: give --object ID"), line
    assert not (tmp_path / "g.sqlite").exists()


# -- the state machine on the test double ----------------------------------------------------
class Keys(Modality):
    """Feeds key commands to a TeachState, one list per control period, then quits."""

    name = "keys"
    realtime = False

    def __init__(self, script: Mapping[int, list[str]], quit_after: int) -> None:
        super().__init__()
        self.script, self.quit_after = script, quit_after
        self.state: TeachState | None = None
        self.period = 0

    def start(self, ctx: ModalityContext) -> None:
        super().start(ctx)
        self.state = TeachState(ctx.profile, ctx.object, ctx.height_in)

    def poll(self, reading: HandReading) -> Iterable[Action]:
        assert self.state is not None
        if self.period >= self.quit_after:
            return [Quit()]
        actions: list[Action] = []
        for command in self.script.get(self.period, []):
            actions.extend(self.state.handle(command, reading))
        actions.extend(self.state.tick(reading))
        self.period += 1
        return actions

    def notify(self, kind: str, data: Mapping[str, Any]) -> None:
        assert self.state is not None
        self.state.notify(kind, data)


def _session(hand: FakeHand, script: Mapping[int, list[str]], periods: int, **ctx: Any) -> Keys:
    keys = Keys(script, periods)
    context = ModalityContext(profile=hand.profile, backend=hand, emit=lambda k, d: None, **ctx)
    run_modality(keys, context)
    context.close()
    return keys


def test_keys_in_one_period_add_up_and_the_guard_limit_is_reported():
    profile = load_profile("H1")  # motors T, I, M, R, P; I closes to 105
    with FakeHand(profile) as hand:
        keys = _session(hand, {0: ["select:2"] + ["jog+5"] * 4 + ["jog+1"]}, 5)
        assert hand.last_reading.motors["I"].command_deg == pytest.approx(21.0)
        keys = _session(hand, {0: ["select:2"] + ["jog+5"] * 30}, 10)
        assert hand.last_reading.motors["I"].command_deg == pytest.approx(105.0)
        assert keys.state is not None
        # 30 x 5 degrees asked at once from 21: the guard clamps the goal to the limit and
        # ramps there. The screen said "held at 51.0°", the first step's angle, and the
        # finger went on to 105 under it.
        step = profile.safety.max_step_deg
        assert 21.0 + step < 105.0  # the first period does not reach the limit
        assert keys.state.message == (
            f"I: asked 171.0°, going to 105.0° (limit 0..105°, step limit {step:g}°/period)"
        )
        # Asked past the limit from within one step of it: held at the limit at once.
        keys = _session(hand, {0: ["select:2", "jog-1"], 2: ["jog+5"] * 2}, 5)
        assert keys.state is not None
        assert keys.state.message == "I: asked 114.0°, held at 105.0° (limit 0..105°)"


def test_close_stops_each_finger_at_contact_or_at_its_limit():
    profile = load_profile("H1")
    # The index meets the object at 50 degrees; the middle finger meets nothing.
    with FakeHand(profile, contact_deg={"I": 50.0}, deadband_deg=4.0) as hand:
        keys = _session(hand, {0: ["select:2", "close", "select:3", "close"]}, 400)
        reading = hand.last_reading
        assert keys.state is not None and keys.state.moving == []
        index = reading.motors["I"].command_deg
        assert 50.0 <= index < 65.0  # stopped by its confirmed torque, not run to 105
        assert reading.motors["M"].command_deg == pytest.approx(105.0)
        assert keys.state.message.startswith("M: limit reached")


def test_save_needs_an_object_and_saves_the_pose_with_active_motors(tmp_path):
    profile = load_profile("H1")
    with FakeHand(profile, contact_deg={"I": 40.0, "T": 30.0}) as hand:
        keys = _session(hand, {0: ["save"]}, 3)
        assert keys.state is not None and "--object" in keys.state.message
        state = TeachState(profile)
        assert state.handle("save", hand.last_reading) == []

        db = tmp_path / "g.sqlite"
        script = {0: ["select:1", "jog+5", "jog+5", "select:2", "close"], 300: ["save"]}
        keys = _session(hand, script, 305, store_path=str(db), object=_c22(), height_in=1.5)
    assert keys.state is not None and keys.state.saved == [1]
    with GraspStore(db) as store:
        (rec,) = store.grasps()
    assert rec.height_in == 1.5 and rec.taught_by == "keyboard"
    assert rec.angles["T"] == pytest.approx(10.0)  # unsensed: jogged, closed past rest
    assert set(rec.active) == {"T", "I"}


def _c22() -> Any:
    from handctl.objects import resolve_object

    return resolve_object("C22")


def test_an_unbound_key_is_named_as_a_person_would_name_it():
    assert describe(None, "z") == "'z'" and describe(None, "\x01") == "Ctrl+A"
    assert describe(None, "\x1b[1;5A") == "Ctrl+Up" and describe(None, "\x1bx") == "Alt+x"
    assert describe("KEY_F5", "\x1b[15~") == "F5" and describe("KEY_SRIGHT", "") == "Shift+Right"
    assert describe(None, "\x1b[3;5~") == "Esc [3;5~"  # no common name: its characters
    assert describe(None, "\x7f") == "\\x7f"  # never a raw control character on screen
    state = TeachState(load_profile("H1"))
    with FakeHand(load_profile("H1")) as hand:
        assert state.handle("unbound:F5", hand.last_reading) == []
    assert state.message == "key F5 does nothing here: see the key list below"


def test_every_key_maps_to_its_command_and_is_listed_on_screen():
    for binding in BINDINGS:
        for key in binding.keys:
            name = key if key.startswith("KEY_") else None
            char = "" if name else key
            assert command_for(name, char) == binding.command
    assert command_for(None, "7") == "select:7"
    assert command_for(None, "z") is None and command_for(None, "0") is None
    shown = " ".join(help_items())
    assert all(b.label in shown and b.help in shown for b in BINDINGS)


def test_the_screen_shows_every_motor_torque_against_threshold_and_wraps_help():
    profile = load_profile("H2")
    with FakeHand(profile, contact_deg={"I": 10.0}) as hand:
        hand.command({"I": 40.0})
        for _ in range(40):
            hand.step()
        state = TeachState(profile)
        for _ in range(3):
            state.tick(hand.last_reading)
        rows = state.view(hand.last_reading)
    lines = frame("title", rows, 0, [], [], "hello", width=80)
    assert all(len(line) <= 80 for line in lines)
    assert [r.name for r in rows] == profile.motor_names
    table = "\n".join(lines)
    for name in profile.motor_names:
        assert re.search(rf"\b{name}\b", table)
    assert rows[0].contact and "touch" in lines[3]  # pressed past its threshold
    assert torque_cell(0.2, 0.1).endswith("█" * 10)
    assert torque_cell(0.05, 0.1).endswith("█" * 5 + "·" * 5)
    assert torque_cell(None, None) == "-"
    assert any(line.startswith("keys:") for line in lines)


def test_long_motor_and_finger_names_keep_their_own_columns(tmp_path):
    """A hand whose names are words ('thumb_rot', 'rotator'): every column of every row
    starts where its header does (a fixed six-character motor column ran 'thumb_rot' into
    its finger, and 'middle' into 'middle')."""
    (tmp_path / "rot.toml").write_text(
        'extends = "H1"\nname = "rot"\n[schedule]\nstart_s = { thumb_rot = 0.0 }\n'
        '[[finger]]\nname = "rotator"\nbase_mm = [-95.0, 0.0, 10.0]\n'
        'links = [{ joint = "rot1", lower_deg = -30.0, upper_deg = 30.0, length_mm = 10.0 }]\n'
        '[[motor]]\nname = "thumb_rot"\nfinger = "rotator"\nmin_deg = 60.0\n'
        "max_deg = 120.0\nopen_deg = 90.0\n"
        'direct = { joints = ["rot1"], ratios = [1.0], zero_deg = 90.0 }\n'
    )
    profile = load_profile(tmp_path / "rot.toml")
    with FakeHand(profile) as hand:
        state = TeachState(profile)
        state.tick(hand.last_reading)
        rows = state.view(hand.last_reading)
    for width in (130, 50):  # the full table, and the narrow one without the finger column
        lines = frame("title", rows, 0, [], [], "hello", width=width)
        header = lines[2]
        for i, row in enumerate(rows):
            line = lines[3 + i]
            assert line[header.index("motor") :].startswith(row.name + " "), line
            # The angle ends under 'angle', the column under '°' marks a closing motor.
            degree = header.index("angle°") + len("angle")
            assert line[:degree].endswith(f" {row.angle_deg:.1f}"), (header, line)
            if width == 130:
                assert line[header.index("finger") :].startswith(row.finger + " "), line
                assert line[header.index("range°") :].startswith(
                    f"{row.min_deg:g}..{row.max_deg:g}"
                ), (header, line)


def test_a_jog_is_a_motor_command_for_the_selected_motor_only():
    profile = load_profile("H2")
    with FakeHand(profile) as hand:
        state = TeachState(profile)
        state.handle("select:5", hand.last_reading)
        (action,) = state.handle("jog-5", hand.last_reading)
        assert isinstance(action, MotorCommand)
        assert dict(action.targets) == {"T1": pytest.approx(profile.motor("T1").rest_deg - 5)}
        assert not isinstance(action, SaveGrasp)
        with pytest.raises(ValueError, match="close speed"):
            TeachState(profile, close_deg_per_s=0.0)


def test_a_message_is_cleared_by_the_next_key_that_does_something() -> None:
    """An error ("no motor 9", an unbound key) stayed on the message line under the jogs
    and selections after it, as if they had failed too; the next valid key clears it, and
    one with a message of its own replaces it."""
    profile = load_profile("H1")
    with FakeHand(profile) as hand:
        reading = hand.last_reading
        state = TeachState(profile)
        for command in ("jog+1", "next", "select:2", "stop"):
            state.handle("select:9", reading)
            assert state.message == "no motor 9: this hand has 5"
            state.handle(command, reading)
            assert state.message == ("stopped" if command == "stop" else ""), command
        state.handle("unbound:F5", reading)
        state.handle("prev", reading)
        assert state.message == ""


def test_on_screen_a_valid_key_after_an_error_leaves_the_message_line_empty(tmp_path):
    child = _spawn(tmp_path, "--hand", "H2", "--object", "C22")
    try:
        child.expect("q quit")
        child.send("9")
        child.expect_exact("> no motor 9: this hand has 8")
        child.send("k")
        child.expect(r">  1 I\s+I\s+1\.0 ")
        # The frame's message line: "> " and clear-to-end-of-line, nothing between.
        child.expect_exact("> \x1b[K")
        child.send("q")
        child.expect(pexpect.EOF)
    finally:
        child.close(force=True)
    assert child.exitstatus == 0


def test_a_failed_save_is_on_screen() -> None:
    """The host reports a save the store refused (``save-failed``) and the session goes on;
    the screen says so, or the person would think the grasp was kept."""
    state = TeachState(load_profile("H2"))
    state.notify("save-failed", {"object": "C22", "height_in": 2.5, "reason": "database is locked"})
    assert state.message == "not saved: database is locked; s to try again"
    assert state.saved == []


def test_a_finger_close_stopped_on_the_object_stays_active_as_its_torque_settles():
    """A finger "c" stopped at contact and left there is saved as active, even once its
    torque reading has settled below half its threshold (a serial hand's index did within a
    second of stopping, and a save then left it out of the grasp); moved off, it is not."""
    profile = load_profile("H1")
    with FakeHand(profile, contact_deg={"I": 40.0}, deadband_deg=4.0) as hand:
        state = TeachState(profile)
        reading = hand.last_reading
        state.handle("select:2", reading)
        state.handle("close", reading)
        for _ in range(400):
            for action in state.tick(reading):
                assert isinstance(action, MotorCommand)
                hand.command(action.targets)
            reading = hand.step()
        assert state.moving == [] and "contact" in state.message
        stopped = reading.motors["I"].command_deg
        hand.contact_deg["I"] = stopped - 0.5  # the finger settles: the load all but goes
        for _ in range(50):
            state.tick(reading)
            reading = hand.step()
        threshold = profile.motor("I").threshold_nm
        assert threshold is not None and state.view(reading)[1].torque_nm < 0.5 * threshold
        assert "I" in state.active(reading)
        (jog,) = state.handle("jog-5", reading)
        assert isinstance(jog, MotorCommand)
        hand.command(jog.targets)
        hand.contact_deg["I"] = None
        for _ in range(50):
            state.tick(reading)
            reading = hand.step()
        assert "I" not in state.active(reading)


def test_a_save_the_store_refused_is_tried_again_on_the_same_pose() -> None:
    """Only a stored save makes the next press on the same pose "already saved": after a
    save-failed, the same pose is asked to be saved again."""
    profile = load_profile("H1")
    with FakeHand(profile) as hand:
        state = TeachState(profile, _c22(), 2.5)
        state.tick(hand.last_reading)
        (first,) = state.handle("save", hand.last_reading)
        state.notify("save-failed", {"reason": "database is locked"})
        (again,) = state.handle("save", hand.last_reading)
        assert isinstance(first, SaveGrasp) and isinstance(again, SaveGrasp)
        assert again.angles == first.angles
        state.notify("saved", {"id": 7, "object": "C22", "height_in": 2.5})
        assert state.handle("save", hand.last_reading) == []
        assert state.message == "already saved (no change since grasp #7)"


def test_undo_with_the_store_locked_by_another_process_says_so_and_the_session_goes_on(
    tmp_path,
):
    """An undo the store refuses (another process holding its write lock past the 0.25 s a
    save waits) ended the whole session with an error, and the grasp it had not deleted was
    dropped from the session's saves; now the screen says so, u tries again, and only the
    undo that deleted it takes it off the list."""
    import sqlite3

    db = tmp_path / "taught.sqlite"
    child = _session_after_one_save(tmp_path, db)
    try:
        locker = sqlite3.connect(db, isolation_level=None)
        locker.execute("BEGIN EXCLUSIVE")
        try:
            child.send("u")
            child.expect(r"not undone: grasp store")
            child.expect(r"is busy")  # wrapped onto the lines below when the path is long
            child.expect(r"u to try again")
        finally:
            locker.execute("ROLLBACK")
            locker.close()
        child.send("u")
        child.expect(r"deleted grasp #1")
        child.send("q")
        child.expect(pexpect.EOF)
    finally:
        child.close(force=True)
    assert child.exitstatus == 0, child.before
    assert "saved 0 grasp(s)" in child.before, child.before
    with GraspStore(db) as store:
        assert store.grasps() == []


def test_a_message_longer_than_the_terminal_is_wrapped_not_cut() -> None:
    """A store's refusal names the file and the process holding it: cut at the terminal's
    width, the screen lost why the save failed and the "s to try again" after it."""
    profile = load_profile("H2")
    with FakeHand(profile) as hand:
        state = TeachState(profile)
        state.tick(hand.last_reading)
        rows = state.view(hand.last_reading)
    reason = (
        "grasp store /a/rather/long/path/to/the/lab/taught-grasps.sqlite is busy: process "
        "4242 (sqlite3 taught-grasps.sqlite) has held its write lock for over 0.25 s"
    )
    message = f"not saved: {reason}; s to try again"
    for width, height in ((80, None), (80, 12), (60, 14)):
        lines, at = layout("t", rows, 1, [], [], message, width=width, height=height)
        assert all(len(line) <= width for line in lines), lines
        assert height is None or len(lines) <= height, lines
        assert lines[at].startswith(" >  2 M ")
        text = " ".join(line.strip() for line in lines)
        assert "is busy" in text and text.count("s to try again") == 1, lines
        assert any("q quit" in line for line in lines), lines


def test_a_taught_grasp_saves_into_a_store_of_generated_grasps_of_that_object(tmp_path):
    """``dataset generate`` stores C22 with the mass the simulation hung (the scene's
    default); a taught save recorded no mass, so every save of C22 into such a store was
    refused ("already stored with other data: mass none kg"), and a store taught first
    refused generated grasps the same way. It records the mass the session hangs."""
    from handctl.learn.dataset import _mass_kg
    from handctl.learn.records import GraspRecord

    profile = load_profile("H1")
    obj = _c22()
    db = tmp_path / "g.sqlite"
    with GraspStore(db) as store:
        rest = {m.name: m.rest_deg for m in profile.motors}
        generated = GraspRecord.of(
            profile, obj, 2.5, rest, (), taught_by="auto", mass_kg=_mass_kg(profile, obj)
        )
        store.add(generated)
    with FakeHand(profile) as hand:
        script = {0: ["select:2", "jog+5"], 5: ["save"]}
        keys = _session(hand, script, 10, store_path=str(db), object=obj, height_in=2.5)
    assert keys.state is not None and keys.state.saved == [2], keys.state.message
    with GraspStore(db) as store:
        taught = store.get(2)
    assert taught.mass_kg == pytest.approx(profile.scene.mass_kg(obj.mass_kg))
