"""The voice command language: what can be said, as a JSGF grammar and as a text parser.

Commands (the source's three plus handctl's own):

* ``close hand`` / ``half hand``: every motor to 120 / 60 servo degrees (the safety guard
  clamps each motor to its profile range, so a thumb motor whose range is 80..180 degrees
  goes to 80 on "half hand"); ``open hand``: every motor to its open angle (the source's 0
  for a finger; an abduction joint to where its profile opens it);
* ``grasp <object> at <height> [inches]``: a whole grasp of a catalog object, the id spelled
  as a person reads it ("c twenty two", "u c one", "s one"), the height in words ("two point
  five", "one and a half");
* ``stop``; and ``yes`` / ``no`` to confirm a command that moves the hand.

The grammar is built from the object catalog in use, so another catalog gets its own ids.
Everything here is pure text processing (no audio); :mod:`handctl_voice.recognizer` decodes
speech against :func:`jsgf`.
"""

from __future__ import annotations

import re
from collections import Counter
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from functools import lru_cache

MOVE_ANGLES_DEG = {"close": 120.0, "half": 60.0, "open": 0.0}
"""Servo degrees of "<word> hand" (the source's values); "open hand" sends each motor to its
own open angle instead, which is 0 for the source's fingers."""

_UNITS = [
    "zero",
    "one",
    "two",
    "three",
    "four",
    "five",
    "six",
    "seven",
    "eight",
    "nine",
    "ten",
    "eleven",
    "twelve",
    "thirteen",
    "fourteen",
    "fifteen",
    "sixteen",
    "seventeen",
    "eighteen",
    "nineteen",
]
_TENS = {"twenty": 20, "thirty": 30, "forty": 40, "fifty": 50}
# Spoken ids stop at 59: enough for any catalog numbering we know of, and every extra word
# in the grammar is one more thing a noise burst can be mistaken for.
MAX_SPOKEN_NUMBER = 59
MAX_HEIGHT_WHOLE = 9


def number_words(n: int) -> str:
    """``22`` -> ``"twenty two"`` for 0 <= n <= 59 (the spoken form the grammar uses)."""
    if not 0 <= n <= MAX_SPOKEN_NUMBER:
        raise ValueError(f"{n} is outside the spoken range 0..{MAX_SPOKEN_NUMBER}")
    if n < 20:
        return _UNITS[n]
    tens = next(w for w, v in _TENS.items() if v == n - n % 10)
    return tens if n % 10 == 0 else f"{tens} {_UNITS[n % 10]}"


_WORD_NUMBERS = {number_words(n): n for n in range(MAX_SPOKEN_NUMBER + 1)}


@dataclass(frozen=True)
class VoiceCommand:
    """One understood command. ``kind`` is close, half, open, grasp, stop, yes or no."""

    kind: str
    object_id: str | None = None
    height_in: float | None = None

    @property
    def moves_hand(self) -> bool:
        """Commands that move the hand (the ones ``--confirm`` asks about)."""
        return self.kind in ("close", "half", "open", "grasp")

    @property
    def text(self) -> str:
        """Canonical text: ``"close hand"``, ``"grasp C22 at 2.5"``, ``"stop"``."""
        if self.kind in MOVE_ANGLES_DEG:
            return f"{self.kind} hand"
        if self.kind == "grasp":
            return f"grasp {self.object_id} at {self.height_in:g}"
        return self.kind


_ID = re.compile(r"^([A-Za-z]+)(\d+)$")


def spoken_id(object_id: str) -> str:
    """``"UC1"`` -> ``"u c one"``: letters one by one, then the number in words."""
    m = _ID.match(object_id)
    if m is None or int(m.group(2)) > MAX_SPOKEN_NUMBER:
        raise ValueError(f"object id {object_id!r} is not letters + a number up to 59")
    return " ".join([*m.group(1).lower(), number_words(int(m.group(2)))])


def spoken_height(height_in: float) -> str:
    """``2.5`` -> ``"two point five"`` (one decimal, as heights are given)."""
    tenths = round(height_in * 10)
    whole, frac = divmod(tenths, 10)
    if not 0 <= whole <= MAX_HEIGHT_WHOLE:
        raise ValueError(f"height {height_in} is outside 0..{MAX_HEIGHT_WHOLE}.9 inches")
    words = _UNITS[whole]
    return words if frac == 0 else f"{words} point {_UNITS[frac]}"


def spoken(command: VoiceCommand) -> str:
    """What a person says for ``command`` (the inverse of :func:`parse`)."""
    if command.kind == "grasp":
        assert command.object_id is not None and command.height_in is not None
        return f"grasp {spoken_id(command.object_id)} at {spoken_height(command.height_in)} inches"
    return command.text


def _said_as(object_id: str) -> tuple[str, int] | None:
    """What speech names ``object_id`` by: its letters (upper case) and its number ("C05"
    and "C5" are both "c five"); None when it cannot be said (not letters + 0..59)."""
    m = _ID.match(object_id)
    if m is None or not m.group(2).isascii() or int(m.group(2)) > MAX_SPOKEN_NUMBER:
        return None
    return m.group(1).upper(), int(m.group(2))


def speakable_ids(object_ids: Iterable[str]) -> list[str]:
    """The ids a grammar can cover, in the order given: letters + a number up to 59, said
    unlike any other id (of "S7" and "S07", both "s seven", neither)."""
    return list(_speakable(tuple(object_ids)))


@lru_cache(maxsize=8)
def _speakable(ids: tuple[str, ...]) -> tuple[str, ...]:
    # Cached: every spoken grasp parsed looks its id up among these (the benchmark parses
    # tens of thousands of decodes against the same catalog).
    said = Counter(_said_as(i) for i in ids)
    return tuple(i for i in ids if (k := _said_as(i)) is not None and said[k] == 1)


def unspeakable_ids(object_ids: Iterable[str]) -> list[str]:
    """The ids of ``object_ids`` the grammar leaves out (see :func:`speakable_ids`): speech
    cannot name them, typed text still can."""
    ids = list(object_ids)
    speakable = set(speakable_ids(ids))
    return [i for i in ids if i not in speakable]


def jsgf(object_ids: Sequence[str]) -> str:
    """The JSGF grammar of every command, with ``object_ids`` spelled out.

    Ids are grouped by their letters so the grammar stays a small graph ("c" then any of
    C's numbers) rather than one branch per object.
    """
    by_prefix: dict[str, list[int]] = {}
    for oid in speakable_ids(object_ids):
        said = _said_as(oid)
        assert said is not None
        by_prefix.setdefault(said[0].lower(), []).append(said[1])
    objects = " | ".join(
        f"{' '.join(prefix)} ({' | '.join(number_words(n) for n in sorted(set(nums)))})"
        for prefix, nums in sorted(by_prefix.items())
    )
    digits = " | ".join(_UNITS[:10])
    rules = [
        "#JSGF V1.0;",
        "grammar handctl;",
        "public <command> = <move> hand | stop | yes | no | grasp <object> at <height> "
        "[inch | inches];",
        "<move> = close | half | open;",
        f"<object> = {objects or 'nothing'};",
        "<height> = <digit> [point <digit> | and a half];",
        f"<digit> = {digits};",
    ]
    return "\n".join(rules) + "\n"


def grammar_words(object_ids: Sequence[str]) -> set[str]:
    """Every word :func:`jsgf` can produce (each must be in the pronunciation dictionary)."""
    text = jsgf(object_ids).split("\n", 2)[2]
    return {w for w in re.findall(r"[a-z]+", text.replace("<", " <")) if w} - {
        "command",
        "move",
        "object",
        "height",
        "digit",
        "public",
        "nothing",
    }


def parse(text: str, object_ids: Iterable[str]) -> VoiceCommand | None:
    """The command ``text`` says, or None when it is not exactly one command.

    Takes the recogniser's words ("grasp c twenty two at two point five inches") and what a
    script types ("grasp C22 at 2.5", "Close hand."). Object ids must be in ``object_ids``
    (case-insensitive); anything else, extra words included, is not understood.
    """
    object_ids = list(object_ids)
    ids = {i.upper(): i for i in object_ids}
    words = _words(text)
    if not words:
        return None
    if len(words) == 2 and words[1] == "hand" and words[0] in MOVE_ANGLES_DEG:
        return VoiceCommand(words[0])
    if len(words) == 1 and words[0] in ("stop", "yes", "no"):
        return VoiceCommand(words[0])
    grasp = _grasp_parts(words)
    if grasp is None:
        return None
    oid = _parse_id(grasp[0], ids, object_ids)
    if oid is None:
        return None
    return VoiceCommand("grasp", oid, grasp[1])


def typed_object_id(text: str) -> str | None:
    """The object id typed in a grasp command, catalog id or not ("grasp X99 at 2" ->
    "X99", as typed); None unless ``text`` is ``grasp <id> at <height>`` with the id typed
    as one word of letters then digits and a height that parses.

    For a typed command whose object is not in the catalog, to say so instead of "not
    understood". Speech stays bound to the grammar: the recogniser only ever returns the
    grammar's words, which spell numbers out and never hold a digit, so its words never
    give an id here.
    """
    tokens = _tokens(text)
    grasp = _grasp_parts([t.lower() for t in tokens])
    if grasp is None or len(grasp[0]) != 1:
        return None
    typed = tokens[1]  # the id as typed, its case kept
    return typed if re.fullmatch(r"[A-Za-z]+[0-9]+", typed) else None


def typed_height_problem(text: str) -> str | None:
    """Why the height of a typed ``grasp <id> at <height>`` is no height, as handctl's
    other commands say it of a length ("height '2,5' is not a length; ...; write the
    decimal point as '.'"), or None: not such a command, or its height parses.

    Only a height typed as a number (starting with a digit, a sign or a point) is judged,
    so that speech, which spells numbers out, and words ("at high") stay "not understood".
    """
    words = _words(text)
    if not words or words[0] != "grasp" or "at" not in words:
        return None
    rest = words[words.index("at") + 1 :]
    if rest and rest[-1] in ("inch", "inches", "in"):
        rest = rest[:-1]
    if not rest or not re.match(r"[-+.\d]", rest[0]) or _parse_height(rest) is not None:
        return None
    from handctl.errors import HandctlError
    from handctl.units import parse_length

    try:
        parse_length(" ".join(rest), what="height")
    except HandctlError as exc:
        return str(exc)
    return None


_LEADING = "\"'([{<\u201c\u2018\u00ab"
"""Stripped from the start of a typed word: quotes and brackets. Not a sign or a point,
which are part of a number ("-2", ".5")."""
_TRAILING = "\"'.,;:!?)]}>\u201d\u2019\u00bb"
"""Stripped from the end of a typed word: sentence punctuation, quotes and brackets (an
inch mark, 2.5\", goes too: a bare number is inches)."""
_JOINED = re.compile(r"(?<=[^\W\d_])-(?=[^\W\d_])|(?<!\d),|,(?!\d)")
"""A hyphen between two letters ("twenty-two") or a comma not between two digits
("close,hand", "C22,at"), which separate words; otherwise they are part of what was typed
("2,5" is not 25, "-2" not 2)."""


def _tokens(text: str) -> list[str]:
    """``text`` as typed words, their case kept: split at white space, hyphens and commas
    between letters, punctuation stripped from either end of each.

    Nothing inside a word is dropped: "0,5", "1/2" or "2-3" stay one word, which then is no
    number, rather than becoming "05", "12", "23" (the height the hand was sent).
    """
    words = []
    for raw in text.split():
        for part in _JOINED.split(raw):
            word = part.lstrip(_LEADING).rstrip(_TRAILING)
            if word:
                words.append(word)
    return words


def _words(text: str) -> list[str]:
    """``text`` as lower-case words (see :func:`_tokens`)."""
    return [t.lower() for t in _tokens(text)]


def _grasp_parts(words: list[str]) -> tuple[list[str], float] | None:
    """The id words and the height (inches) of ``grasp <id words> at <height> [inches]``;
    None when ``words`` are not that, or the height does not parse."""
    if not words or words[0] != "grasp" or "at" not in words:
        return None
    at = words.index("at")
    rest = words[at + 1 :]
    if rest and rest[-1] in ("inch", "inches", "in"):
        rest = rest[:-1]
    height = _parse_height(rest)
    if height is None:
        return None
    return words[1:at], height


def _parse_id(words: list[str], ids: dict[str, str], object_ids: list[str]) -> str | None:
    """The catalog id ``words`` name: typed as one word ("C22", looked up in ``ids``, upper
    case -> id), or spoken ("c twenty two", the id said so among ``object_ids``)."""
    if len(words) == 1:  # typed: "C22"
        return ids.get(words[0].upper())
    letters = []
    i = 0
    while i < len(words) and len(words[i]) == 1 and words[i].isalpha():
        letters.append(words[i])
        i += 1
    number = _WORD_NUMBERS.get(" ".join(words[i:]))
    if not letters or number is None:
        return None
    # By what each id is said, not by rebuilding an id: "c five" is C05 in a catalog that
    # numbers so (it was looked up as C5, not there, so never understood).
    said = ("".join(letters).upper(), number)
    return next((i for i in speakable_ids(object_ids) if _said_as(i) == said), None)


_NUMBER = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?"
_TYPED_HEIGHT = re.compile(rf"({_NUMBER})([a-z]*)")
"""A typed height: one number (its sign kept), then a unit or nothing."""


def _parse_height(words: list[str]) -> float | None:
    typed = (
        _TYPED_HEIGHT.fullmatch(words[0])
        if len(words) == 1
        else _TYPED_HEIGHT.fullmatch("".join(words))
        if len(words) == 2 and re.fullmatch(_NUMBER, words[0]) and words[1].isalpha()
        else None
    )
    if typed is not None:
        # Typed: "2.5", or with a unit as every other handctl command takes a length ("2.5in",
        # "64mm", "6.4 cm"; a bare number is inches). Speech never gives digits. The sign and
        # a zero are kept so that the hand's height check refuses them ("-2" was read as 2).
        from handctl.errors import HandctlError
        from handctl.units import m_to_in, parse_length

        number, unit = typed.groups()
        try:
            per_unit_in = m_to_in(parse_length(f"1{unit}", what="height"))
        except HandctlError:  # an unknown unit
            return None
        return float(number) * per_unit_in
    if not words or words[0] not in _UNITS[:10]:
        return None
    whole = float(_UNITS.index(words[0]))
    tail = words[1:]
    if not tail:
        return whole
    if tail == ["and", "a", "half"]:
        return whole + 0.5
    if len(tail) == 2 and tail[0] == "point" and tail[1] in _UNITS[:10]:
        return whole + _UNITS.index(tail[1]) / 10
    return None
