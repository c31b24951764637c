"""Keys of the keyboard teach session: one table for the handling and for the help lines.

Every command has an arrow or page key and a plain letter, so the session works the same on
terminals (and tmux panes, serial consoles) that send no arrow or page keys.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Binding:
    """Keys (blessed key names like ``KEY_UP``, or characters) bound to one ``command``."""

    command: str
    keys: tuple[str, ...]
    label: str
    help: str


BINDINGS: tuple[Binding, ...] = (
    Binding("prev", ("KEY_LEFT", "h", "KEY_BTAB"), "←/h", "previous motor"),
    Binding("next", ("KEY_RIGHT", "l", "KEY_TAB", "\t"), "→/l", "next motor"),
    Binding("jog+1", ("KEY_UP", "k"), "↑/k", "close 1°"),
    Binding("jog-1", ("KEY_DOWN", "j"), "↓/j", "open 1°"),
    Binding("jog+5", ("KEY_PGUP", "K"), "PgUp/K", "close 5°"),
    Binding("jog-5", ("KEY_PGDOWN", "J"), "PgDn/J", "open 5°"),
    Binding("close", ("c",), "c", "close finger to contact"),
    Binding("open", ("o",), "o", "open finger"),
    Binding("open-hand", ("O",), "O", "open hand"),
    Binding("stop", (" ",), "space", "stop"),
    Binding("save", ("s",), "s", "save grasp"),
    Binding("undo", ("u",), "u", "undo last save"),
    Binding("quit", ("q", "KEY_ESCAPE"), "q", "quit"),
)

_BY_KEY = {key: b.command for b in BINDINGS for key in b.keys}


def command_for(name: str | None, char: str) -> str | None:
    """The command for one keystroke: its blessed key ``name`` (None for a plain character)
    and its text ``char``; digits 1-9 give ``select:N`` (motor N, counted from 1)."""
    if name and name in _BY_KEY:
        return _BY_KEY[name]
    if char in _BY_KEY:
        return _BY_KEY[char]
    if len(char) == 1 and char in "123456789":
        return f"select:{char}"
    return None


def help_items() -> list[str]:
    """``label text`` for each binding, in table order, with motor selection by number."""
    items = [f"{b.label} {b.help}" for b in BINDINGS]
    items.insert(2, "1-9 motor by number")
    return items
