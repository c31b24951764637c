"""The full-screen view of a keyboard teach session, drawn with blessed.

:func:`frame` builds the lines as plain text (testable without a terminal); :class:`Screen`
owns the terminal: full screen, keys without Enter (cbreak), hidden cursor, and puts it back
however the session ends.
"""

from __future__ import annotations

import contextlib
import os
import re
import signal
import sys
import termios
import textwrap
import threading
import time
import warnings
from collections.abc import Sequence
from typing import TYPE_CHECKING, TextIO

from handctl.errors import HandctlError
from handctl_keyboard.keys import command_for, describe, help_items

if TYPE_CHECKING:
    from blessed import Terminal
    from blessed.keyboard import Keystroke

    from handctl_keyboard.state import MotorView

BAR_CELLS = 10
"""Width of the torque bar; full at the motor's threshold."""

ASCII_GLYPHS = str.maketrans(
    {"←": "<", "→": ">", "↑": "^", "↓": "v", "█": "#", "·": ".", "●": "*", "○": "o", "»": ">"}
    | {"°": ""}  # it was "?" ("close 1?", "angle?"); none longer, so lines stay in width
)
"""Plain stand-ins for the screen's symbols on a terminal that cannot show them."""


def torque_cell(torque_nm: float | None, threshold_nm: float | None) -> str:
    """``0.123/0.162 ██████····`` (N*m, bar full at the threshold), or ``-`` unsensed."""
    if torque_nm is None:
        return "-"
    if threshold_nm is None:
        return f"{torque_nm:6.3f}"
    filled = round(BAR_CELLS * min(1.0, max(0.0, torque_nm / threshold_nm)))
    return f"{torque_nm:6.3f}/{threshold_nm:.3f} " + "█" * filled + "·" * (BAR_CELLS - filled)


def contact_cell(row: MotorView) -> str:
    """``touch`` when the finger presses (torque at threshold or a pad), pads as ●/○."""
    pads = "".join("●" if p else "○" for p in row.pads)
    word = "RELEASED" if row.released else ("touch" if row.contact else "")
    return " ".join(x for x in (word, pads) if x)


def frame(
    title: str,
    rows: Sequence[MotorView],
    selected: int,
    moving: Sequence[str],
    saved: Sequence[int],
    message: str,
    width: int = 100,
) -> list[str]:
    """The screen's lines, plain text, each cut to ``width`` columns (the whole screen, for
    a terminal tall enough: see :func:`layout`)."""
    return layout(title, rows, selected, moving, saved, message, width=width)[0]


def layout(
    title: str,
    rows: Sequence[MotorView],
    selected: int,
    moving: Sequence[str],
    saved: Sequence[int],
    message: str,
    width: int = 100,
    height: int | None = None,
) -> tuple[list[str], int]:
    """The lines for a terminal of ``width`` x ``height`` characters (None: any height), and
    the index of the selected motor's line in them.

    A terminal too short or narrow for the whole screen still shows what teaching needs:
    the message line, the selected motor's row and a short key list, then as many motor
    rows around the selected one as fit; the columns shrink to motor, angle, torque, contact.
    """
    width = max(1, width)
    # Columns as wide as the longest name: a hand's motors and fingers may be called
    # anything ('middle', 'thumb_rot'), and a fixed width ran a long name into the next
    # column ('middlemiddle').
    name_w = max([NAME_WIDTH, *(len(r.name) + 1 for r in rows)])
    finger_w = max([FINGER_WIDTH, *(len(r.finger) + 1 for r in rows)])
    narrow = width < FULL_WIDTH + (name_w - NAME_WIDTH) + (finger_w - FINGER_WIDTH)
    table = [_header(narrow, name_w, finger_w)] + [
        _row(i, r, i == selected, narrow, name_w, finger_w) for i, r in enumerate(rows)
    ]
    # Wrapped, not cut at the width: a store's refusal names its file and the process
    # holding it, and the screen lost why a save failed and the "s to try again" after it.
    said = _wrap_message(message, width)
    status = [
        f"moving: {', '.join(moving) if moving else '-'}",
        f"saved this session: {', '.join(f'#{g}' for g in saved) if saved else '-'}",
        *said,
    ]
    keys = _wrap("keys:", help_items(), width)
    lines = [title, "", *table, "", *status, "", *keys]
    if height is None or len(lines) <= height:
        return [ln[:width] for ln in lines], 3 + selected
    # Too short: drop the blank lines and the moving/saved lines, shorten the key help,
    # then show a window of motor rows that holds the selected one.
    keys = _wrap("keys:", SHORT_HELP, width) if len(keys) > 1 else keys
    # The message keeps room for the title, the header and the selected motor's row.
    said = said[: max(1, height - len(keys) - 3)]
    fixed = [*said, *keys]
    room = height - len(fixed) - 2  # title and header
    if room < 1:
        # Not even one motor row with a title: the selected row and the message first.
        lines = [table[1 + selected], *fixed][: max(1, height)]
        return [ln[:width] for ln in lines], 0
    first = min(max(0, selected - room // 2), max(0, len(rows) - room))
    shown = table[1 + first : 1 + first + room]
    lines = [title, table[0], *shown, *fixed]
    return [ln[:width] for ln in lines], 2 + selected - first


FULL_WIDTH = 78
"""Columns the full table needs (with a contact cell) when motor and finger names fit
:data:`NAME_WIDTH` and :data:`FINGER_WIDTH`; narrower, it drops finger and range."""

NAME_WIDTH = 6
"""Least width of the motor column (characters), name and the space after it."""

FINGER_WIDTH = 7
"""Least width of the finger column (characters), name and the space after it."""

SHORT_HELP = ("←→ motor", "↑↓ jog", "c close", "o open", "s save", "u undo", "q quit")
"""The key help of a terminal too short for all of it."""


def _header(narrow: bool, name_w: int = NAME_WIDTH, finger_w: int = FINGER_WIDTH) -> str:
    if narrow:
        return f"   {'#':>2} {'motor':<{name_w}}{'angle°':>7}  {'torque/thr N*m':<12} contact"
    return (
        f"   {'#':>2} {'motor':<{name_w}}{'finger':<{finger_w}}{'angle°':>8}  {'range°':<10} "
        f"{'torque/threshold N*m':<27} contact"
    )


def _row(
    i: int,
    r: MotorView,
    selected: bool,
    narrow: bool,
    name_w: int = NAME_WIDTH,
    finger_w: int = FINGER_WIDTH,
) -> str:
    mark = ">" if selected else " "
    moving_mark = "»" if r.closing else " "
    if narrow:
        torque = (
            "-"
            if r.torque_nm is None
            else f"{r.torque_nm:.3f}" + ("" if r.threshold_nm is None else f"/{r.threshold_nm:.3f}")
        )
        return (
            f" {mark} {i + 1:>2} {r.name:<{name_w}}{r.angle_deg:>6.1f}{moving_mark}  "
            f"{torque:<12} {contact_cell(r)}"
        )
    return (
        f" {mark} {i + 1:>2} {r.name:<{name_w}}{r.finger:<{finger_w}}{r.angle_deg:>7.1f}"
        f"{moving_mark}  "
        f"{f'{r.min_deg:g}..{r.max_deg:g}':<10} "
        f"{torque_cell(r.torque_nm, r.threshold_nm):<27} {contact_cell(r)}"
    )


def _wrap_message(message: str, width: int) -> list[str]:
    """The message line ``> message``, wrapped at spaces to ``width`` columns (the lines
    after the first indented two)."""
    if not message:
        return ["> "]
    return textwrap.wrap(
        message,
        width=max(3, width),
        initial_indent="> ",
        subsequent_indent="  ",
        break_on_hyphens=False,  # a path stays whole where it fits
    )


def _wrap(lead: str, items: Sequence[str], width: int) -> list[str]:
    """``lead`` then the items two spaces apart, wrapped to ``width`` columns."""
    lines = []
    line = lead
    for item in items:
        if line.strip() and len(line) + 3 + len(item) > width:
            lines.append(line)
            line = " " * len(lead)
        line += ("  " if line.strip() else " ") + item
    lines.append(line)
    return lines


class Screen:
    """The terminal the session draws on and reads keys from (stdin).

    Draws on stderr when it is a terminal (stdout stays free for ``--json``), else on stdout.
    """

    def __init__(self) -> None:
        stream = _tty_stream()
        # Only once a session starts: plugin discovery stays light.
        from blessed import Terminal
        from blessed.keyboard import get_keyboard_codes, get_keyboard_sequences

        with warnings.catch_warnings():
            # An unknown TERM is a warning of several lines from curses; the check below
            # says it in one.
            warnings.simplefilter("ignore")
            self.term: Terminal = Terminal(stream=stream)
        if not self.term.move_xy(0, 1):
            # TERM=dumb, unset or unknown: no cursor addressing, so every redraw was appended
            # to the last, one endless line of frames.
            raise HandctlError(
                f"the keyboard session needs a terminal that can move the cursor: TERM="
                f"{os.environ.get('TERM', '')!r} cannot; allowed: a terminal type with cursor "
                "addressing, e.g. TERM=xterm-256color, screen or vt100"
            )
        self._stream = stream
        self._encoding = stream.encoding or "ascii"
        self._unicode = "utf" in self._encoding.lower()
        self._stack = contextlib.ExitStack()
        """Signal handlers to put back when the session ends."""
        self._modes: contextlib.ExitStack | None = None
        """The terminal's session modes (full screen, cbreak, hidden cursor) while taken."""
        self._keymap = get_keyboard_sequences(self.term)
        self._keycodes = get_keyboard_codes()
        """blessed's key sequences and names, to name a sequence that came in parts."""
        self._partial: str | None = None
        """An escape sequence begun and not yet whole (ESC, then what came of the rest)."""
        self._partial_since = 0.0
        """When ``_partial`` began (s, time.monotonic)."""
        self._held: Keystroke | None = None
        """A key read while completing ``_partial`` that was not part of it: read next."""

    def __enter__(self) -> Screen:
        self._take_terminal()
        if threading.current_thread() is threading.main_thread():
            # Killed (SIGTERM) while full screen, the process died with the terminal left
            # in the alternate screen, in cbreak mode and with no cursor. Ending by
            # SystemExit instead unwinds the session: the screen is put back and the hand
            # closed, and the exit status is still a killed process's (128 + 15).
            # Closing the terminal window (SIGHUP) is the same: a terminal still there (kill
            # -HUP, a terminal multiplexer) gets its modes back, and the hand is closed.
            for signum in EXIT_SIGNALS:
                previous = signal.signal(signum, _exit_on_signal)
                self._stack.callback(signal.signal, signum, previous)
            # Ctrl-Z stopped the session with the shell left in the alternate screen and no
            # cursor, and after `fg` keys needed Enter (the shell had put line mode back).
            if hasattr(signal, "SIGTSTP"):
                previous = signal.signal(signal.SIGTSTP, self._suspend)
                self._stack.callback(signal.signal, signal.SIGTSTP, previous)
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self._stack.close()  # the signal handlers first: no suspend while restoring
        self._give_terminal_back()

    def _take_terminal(self) -> None:
        modes = contextlib.ExitStack()
        modes.enter_context(self.term.fullscreen())
        modes.enter_context(self.term.cbreak())
        modes.enter_context(self.term.hidden_cursor())
        self._modes = modes

    def _give_terminal_back(self) -> None:
        modes, self._modes = self._modes, None
        # A terminal that was closed (hung up) fails every write and mode change with EIO:
        # there is nothing left to restore, and the session must still end cleanly.
        with contextlib.suppress(OSError, termios.error):
            if modes is not None:
                modes.close()
            self._stream.flush()

    def _suspend(self, signum: int, frame: object) -> None:
        """Ctrl-Z (SIGTSTP): give the shell its terminal back, stop, and on ``fg`` (SIGCONT)
        take it again; the next redraw (within ``REDRAW_S``, 0.1 s) paints the whole screen."""
        self._give_terminal_back()
        previous = signal.signal(signal.SIGTSTP, signal.SIG_DFL)
        try:
            os.kill(os.getpid(), signal.SIGTSTP)  # stops here until continued
        finally:
            signal.signal(signal.SIGTSTP, previous)
        self._take_terminal()

    def commands(self) -> list[str]:
        """Key commands typed since the last call (never waits: at most ``ESC_DELAY_S`` for
        an ESC's next byte); a key bound to nothing gives ``unbound:NAME``, so the screen
        can say so.

        An escape sequence whose first characters came without the rest (a slow link, ssh
        over a busy network) is kept across calls until its final character, for at most
        ``SEQUENCE_WAIT_S``: it was read as Esc [ (a key doing nothing) and then its letters
        as keys of their own. An ESC with nothing behind it is kept the same way, for at most
        ``ESC_WAIT_S``, and only then is it Esc (quit): a sequence split right after its ESC
        quit the session. Nothing waits for either: the control loop goes on meanwhile."""
        out: list[str] = []
        while True:
            if self._partial is not None:
                waited = time.monotonic() - self._partial_since
                limit = ESC_WAIT_S if len(self._partial) == 1 else SEQUENCE_WAIT_S
                if not self._read_tail() and waited < limit:
                    return out  # the rest of it, and the keys after it, at the next call
                out.append(self._sequence_command(self._partial))
                self._partial = None
                continue
            key = self._held or self.term.inkey(timeout=0, esc_delay=ESC_DELAY_S)
            self._held = None
            if not key:
                return out
            text = str(key)
            if key.code == self.term.KEY_ESCAPE:
                # Esc alone quits, but an ESC is also the start of a sequence blessed does not
                # know (Ctrl/Shift+arrow, Alt+letter), or of one whose rest has not arrived
                # yet (curses and prompt_toolkit wait for it the same way). Read as Esc, it
                # ended the session, and its digits selected motors: it is read whole, as one
                # key, or as Esc once nothing came behind it for ESC_WAIT_S.
                self._partial = text
                self._partial_since = time.monotonic()
                continue
            name = key.name if key.is_sequence else None
            cmd = command_for(name, text)
            out.append(cmd if cmd is not None else f"unbound:{describe(name, text)}")

    def _read_tail(self) -> bool:
        """Read what has arrived of the escape sequence begun in ``_partial`` (ESC and the
        character after it); True once it is whole: ECMA-48's CSI ``[`` parameters and
        intermediates up to a final byte @ to ~, SS3 ``O`` and one character, else the one
        character Alt sent with ESC. A key that cannot be part of it ends it and is kept
        (``_held``) to be read next, as itself."""
        assert self._partial is not None
        if len(self._partial) == 1:  # ESC alone so far: what comes next tells
            key = self.term.inkey(timeout=0, esc_delay=ESC_DELAY_S)
            if not key:
                return False
            ch = str(key)
            if key.is_sequence or len(ch) != 1 or not " " <= ch <= "~":
                self._held = key  # Esc, then a key of its own (another Esc, Enter)
                return True
            self._partial += ch
        lead = self._partial[1]
        if lead not in "[O" or len(self._partial) > 2 + CSI_MAX_CHARS:
            return True
        if lead == "O" and len(self._partial) > 2:
            return True
        if lead == "[" and len(self._partial) > 2 and "@" <= self._partial[-1] <= "~":
            return True
        while True:
            key = self.term.inkey(timeout=0, esc_delay=ESC_DELAY_S)
            if not key:
                return False
            ch = str(key)
            if key.is_sequence or len(ch) != 1 or not " " <= ch <= "~":
                self._held = key  # an Esc, a control character or a key of its own
                return True
            self._partial += ch
            if lead == "O" or "@" <= ch <= "~" or len(self._partial) > 2 + CSI_MAX_CHARS:
                return True

    def _sequence_command(self, text: str) -> str:
        """The command of a whole escape sequence read in parts (``KEY_UP`` for ESC [ A, as
        blessed names it when it comes in one piece), else ``unbound:NAME``."""
        from blessed.keyboard import resolve_sequence

        key = resolve_sequence(text, self._keymap, self._keycodes)
        name = key.name if key.is_sequence and len(str(key)) == len(text) else None
        cmd = command_for(name, text) if name is not None else None
        return cmd if cmd is not None else f"unbound:{describe(name, text)}"

    def draw(self, lines: Sequence[str], selected_row: int) -> None:
        """Redraw in place (no clear, so no flicker); the selected motor's row in reverse."""
        t = self.term
        parts: list[str] = [str(t.home)]
        for y, text in enumerate(lines[: max(1, t.height - 1)]):  # no scroll on the last row
            if not self._unicode:  # e.g. a latin-1 or C locale: never fail on a symbol
                text = text.translate(ASCII_GLYPHS)
                text = text.encode(self._encoding, "replace").decode(self._encoding)
            styled = t.reverse(text) if y == selected_row else text
            parts.append(t.move_xy(0, y) + styled + t.clear_eol)
        parts.append(t.clear_eos)
        # terminfo delays ("$<5>" in vt100's) are for tputs to turn into padding; blessed
        # passes them on, and the terminal showed them as text on every line.
        self._stream.write(TERMINFO_DELAY.sub("", "".join(parts)))
        self._stream.flush()


TERMINFO_DELAY = re.compile(r"\$<[0-9.]+[*/]{0,2}>")
"""A terminfo padding delay (``$<5>``, ``$<3*/>``) in a capability string."""

ESC_DELAY_S = 0.05
"""How long a read blocks for the rest of an escape sequence after an ESC (s, blessed's
esc_delay); a longer gap is waited for without blocking (``ESC_WAIT_S``). Terminals (and
tmux, ssh) send a key's whole sequence in one write, so its bytes come together; blessed's
default, 0.35 s, stalled the control loop that long on every lone Esc. 50 ms is the
ESCDELAY full-screen programs commonly set for curses."""

CSI_MAX_CHARS = 32
"""At most this many characters are read as one unknown control sequence's tail."""

SEQUENCE_WAIT_S = 0.5
"""How long an escape sequence begun (ESC and ``[`` or ``O`` came) waits for the rest of it
(s), as tmux's escape-time does. Only Alt+[ and Alt+O, which are such a beginning and no
more, wait it out."""

ESC_WAIT_S = 0.25
"""How long an ESC with nothing behind it waits for the rest of a sequence (s) before it is
Esc (quit), without holding up the control loop: curses' ESCDELAY and prompt_toolkit's
ttimeoutlen do the same. A sequence split right after its ESC (a slow link) came more than
``ESC_DELAY_S`` behind it and quit the session; a quarter of a second is a delay on Esc a
person does not mind (q quits at once) and room for such a gap."""

EXIT_SIGNALS = tuple(
    s
    for s in (
        getattr(signal, "SIGTERM", None),
        getattr(signal, "SIGHUP", None),
        # Ctrl-\ (cbreak mode still sends it): its default killed the process in full
        # screen, cbreak and with no cursor, without the summary of what was saved.
        getattr(signal, "SIGQUIT", None),
    )
    if s
)
"""Signals that end a session by unwinding it (kill, the terminal closed, Ctrl-\\)."""


def _exit_on_signal(signum: int, frame: object) -> None:
    """Leave by SystemExit(128 + signum), the status of a process the signal killed."""
    raise SystemExit(128 + signum)


def _tty_stream() -> TextIO:
    stdin = sys.__stdin__
    if stdin is None or not stdin.isatty():
        raise HandctlError(
            "the keyboard session needs an interactive terminal: standard input is not one"
        )
    for stream in (sys.__stderr__, sys.__stdout__):
        if stream is not None and stream.isatty():
            return stream
    raise HandctlError(
        "the keyboard session needs an interactive terminal: neither stdout nor stderr is one"
    )
