"""Glove samples as data: the CSV format, per-wearer calibration, and the simulated data set.

One CSV format for everything the glove produces or learns from (``handctl glove record``
writes it, ``generate`` writes it, ``evaluate --data`` and ``grasp --data`` read it)::

    t_s,wearer,pose,shape,diameter_mm,length_mm,object,set,
    v_thumb,v_index,v_middle,v_ring,v_pinky,
    open_thumb,...,open_pinky,closed_thumb,...,closed_pinky

``v_*`` are the strip voltages (V). ``pose`` is ``grasp`` (holding an object), ``open`` or
``closed`` (the calibration poses). ``shape`` (cylinder or sphere) and ``diameter_mm`` label a
grasp; ``set`` says which split a row belongs to (``train``, or any test-set name). The
``open_*``/``closed_*`` columns carry the wearer's calibration (V) at recording time, so a row
can always be turned into bend fractions; they may be left empty, and then the classifiers
work on raw voltages, as the source did. Only the ``v_*`` columns are required.

The simulated data set (see :mod:`handctl_glove.hand_model`) follows the source's three test
sets, changing one thing at a time: **test 1** trained objects, trained wearers, new grasps;
**test 2** trained objects, new wearers; **test 3** objects never trained on (the catalog's
test and unknown objects), trained wearers.
"""

from __future__ import annotations

import codecs
import csv
import io
import json
import math
import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from handctl.errors import HandctlError
from handctl_glove.hand_model import FINGERS, GraspGeometry, Wearer, sample_grasp, sample_pose
from handctl_glove.protocol import MAX_VOLTS

SHAPES: tuple[str, ...] = ("cylinder", "sphere")
"""Class 0 and class 1, as the source numbered them."""
VOLT_COLUMNS = tuple(f"v_{f}" for f in FINGERS)
OPEN_COLUMNS = tuple(f"open_{f}" for f in FINGERS)
CLOSED_COLUMNS = tuple(f"closed_{f}" for f in FINGERS)
LABEL_COLUMNS = ("t_s", "wearer", "pose", "shape", "diameter_mm", "length_mm", "object", "set")
COLUMNS = LABEL_COLUMNS + VOLT_COLUMNS + OPEN_COLUMNS + CLOSED_COLUMNS
POSES = ("grasp", "open", "closed")
MIN_SPAN_V = 0.05
"""Least open-to-closed swing (V) a working strip shows; less means a loose or dead strip."""
CALIBRATION_FORMAT = "handctl-glove-calibration"
MAX_SIZE_MM = 1000.0
"""Largest object diameter or length (mm) a glove CSV may give: far beyond a hand's grasp,
so only a typo or a unit slip (metres, micrometres) is refused."""


def check_span(finger: str, open_v: float, closed_v: float, where: str = "calibration") -> None:
    """Refuse a strip whose open-hand and fist voltages (V) are not numbers in 0..MAX_VOLTS
    or differ by less than :data:`MIN_SPAN_V`. Either may be the higher: a strip wired to
    the other side of its divider reads lower as it bends."""
    if not (math.isfinite(open_v) and math.isfinite(closed_v)):
        raise HandctlError(f"{where}: sensor {finger}: open and closed voltages must be numbers")
    for pose, v in (("open", open_v), ("closed", closed_v)):
        if not 0.0 <= v <= MAX_VOLTS:
            raise HandctlError(
                f"{where}: sensor {finger}: {pose} {v:g} V is outside 0..{MAX_VOLTS:g} V"
            )
    if abs(closed_v - open_v) < MIN_SPAN_V:
        raise HandctlError(
            f"{where}: sensor {finger}: open {open_v:.3f} V and closed {closed_v:.3f} V "
            f"differ by less than {MIN_SPAN_V} V; is the strip connected and over the finger?"
        )


# -- calibration -----------------------------------------------------------------------------
@dataclass(frozen=True)
class GloveCalibration:
    """Per-strip voltage range of one wearer: ``open_v`` flat hand, ``closed_v`` fist (V)."""

    open_v: tuple[float, ...]
    closed_v: tuple[float, ...]
    samples: dict[str, int] = field(default_factory=dict)
    wearer: str = ""

    def __post_init__(self) -> None:
        if len(self.open_v) != len(FINGERS) or len(self.closed_v) != len(FINGERS):
            raise HandctlError(
                f"calibration: open_v and closed_v need {len(FINGERS)} volts each, one per "
                f"strip ({', '.join(FINGERS)}); got {len(self.open_v)} and {len(self.closed_v)}"
            )
        for finger, lo, hi in zip(FINGERS, self.open_v, self.closed_v, strict=True):
            check_span(finger, lo, hi)

    @classmethod
    def from_poses(
        cls, open_rows: np.ndarray, closed_rows: np.ndarray, wearer: str = ""
    ) -> GloveCalibration:
        """Mean voltage per strip of the open-hand and fist samples (rows of 5 volts)."""
        if len(open_rows) == 0 or len(closed_rows) == 0:
            missing = "open" if len(open_rows) == 0 else "closed"
            raise HandctlError(f"calibration needs samples of the {missing} hand; none given")
        return cls(
            tuple(float(v) for v in np.mean(open_rows, axis=0)),
            tuple(float(v) for v in np.mean(closed_rows, axis=0)),
            {"open": len(open_rows), "closed": len(closed_rows)},
            wearer,
        )

    def bend(self, volts: np.ndarray) -> np.ndarray:
        """Bend fraction per strip: 0 open, 1 fist (may stray a little outside 0..1)."""
        lo, hi = np.asarray(self.open_v), np.asarray(self.closed_v)
        return (np.asarray(volts, dtype=float) - lo) / (hi - lo)

    def to_json(self) -> dict[str, Any]:
        return {
            "format": CALIBRATION_FORMAT,
            "version": 1,
            "sensors": list(FINGERS),
            "open_v": [round(v, 4) for v in self.open_v],
            "closed_v": [round(v, 4) for v in self.closed_v],
            "samples": dict(self.samples),
            "wearer": self.wearer,
        }

    @classmethod
    def load(cls, path: str | Path) -> GloveCalibration:
        """Read a calibration file written by ``handctl glove calibrate``."""
        from handctl.outfiles import read_user_text

        label = f"calibration file {str(path)!r}"
        if not str(path).strip():  # Path('') is '.': "is a directory"
            raise HandctlError(f"{label} is empty; give the file `handctl glove calibrate` wrote")
        text = read_user_text(
            Path(path), file_label=label, dir_label=label, expected="a calibration file"
        )
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise HandctlError(f"{label} is not JSON ({exc.msg}, line {exc.lineno})") from None
        if not isinstance(data, dict) or data.get("format") != CALIBRATION_FORMAT:
            raise HandctlError(f"{label} is not a glove calibration (format {CALIBRATION_FORMAT})")
        version = data.get("version", 1)
        if isinstance(version, bool) or version != 1:
            raise HandctlError(
                f"{label} is version {data.get('version')!r}; this handctl reads version 1"
            )
        if data.get("sensors") != list(FINGERS):
            raise HandctlError(f"{label}: sensors must be {', '.join(FINGERS)}")
        volts: dict[str, tuple[float, ...]] = {}
        for key in ("open_v", "closed_v"):
            values = data.get(key)
            # A bool is an int to Python; true as 1 V is a slip, not a voltage. A string is
            # no number either, though float() reads "1.9" (and refused "3,3").
            if not isinstance(values, list) or any(
                isinstance(v, bool) or not isinstance(v, int | float) for v in values
            ):
                raise HandctlError(
                    f"{label}: {key} must be a list of {len(FINGERS)} volts; got "
                    f"{json.dumps(values)[:80]}"
                )
            try:
                volts[key] = tuple(float(v) for v in values)
            except OverflowError:  # an integer of 400 digits is JSON, and no float
                raise HandctlError(
                    f"{label}: {key} must be a list of {len(FINGERS)} volts; got "
                    f"{json.dumps(values)[:80]}"
                ) from None
            if len(values) != len(FINGERS):
                raise HandctlError(
                    f"{label}: {key} has {len(values)} values; it needs {len(FINGERS)}, one "
                    f"per strip ({', '.join(FINGERS)})"
                )
        for finger, lo, hi in zip(FINGERS, volts["open_v"], volts["closed_v"], strict=True):
            check_span(finger, lo, hi, label)
        # samples and wearer only describe the calibration: a hand edit there is not fatal.
        samples = data.get("samples")
        counts = (
            {str(k): v for k, v in samples.items() if isinstance(v, int)}
            if isinstance(samples, dict)
            else {}
        )
        who = data.get("wearer")
        return cls(volts["open_v"], volts["closed_v"], counts, who if isinstance(who, str) else "")


def calibrate_wearer(
    wearer: Wearer, rng: np.random.Generator, samples: int = 20
) -> GloveCalibration:
    """What ``handctl glove calibrate`` measures on a simulated wearer."""
    open_rows = np.array([sample_pose(wearer, "open", rng) for _ in range(samples)])
    closed_rows = np.array([sample_pose(wearer, "closed", rng) for _ in range(samples)])
    return GloveCalibration.from_poses(open_rows, closed_rows, wearer.id)


# -- samples ---------------------------------------------------------------------------------
@dataclass
class GloveSamples:
    """Rows of glove readings with their labels, as arrays (one row per reading).

    ``volts`` (n, 5) V; ``open_v``/``closed_v`` (n, 5) V or NaN where unknown; ``shape`` and
    ``pose``, ``object``, ``wearer``, ``set`` strings; ``diameter_mm``/``length_mm`` NaN
    where unknown; ``t_s`` each reading's time (s) from the first of its recording, at the
    glove's pace (see ``handctl glove record``; NaN for generated rows).
    """

    volts: np.ndarray
    open_v: np.ndarray
    closed_v: np.ndarray
    shape: list[str]
    diameter_mm: np.ndarray
    length_mm: np.ndarray
    pose: list[str]
    object: list[str]
    wearer: list[str]
    set: list[str]
    t_s: np.ndarray

    def __len__(self) -> int:
        return len(self.volts)

    @property
    def calibrated(self) -> bool:
        """Every row carries its wearer's calibration."""
        return bool(len(self)) and bool(
            np.isfinite(self.open_v).all() and np.isfinite(self.closed_v).all()
        )

    def features(self, calibrated: bool | None = None) -> np.ndarray:
        """What the classifiers see: bend fractions when calibrated, else raw volts."""
        use = self.calibrated if calibrated is None else calibrated
        if not use:
            return self.volts.copy()
        return (self.volts - self.open_v) / (self.closed_v - self.open_v)

    def labels(self) -> np.ndarray:
        """Class per row: 0 cylinder, 1 sphere."""
        return np.array([SHAPES.index(s) for s in self.shape])

    def labelled_grasps(self) -> GloveSamples:
        """The rows that hold an object of a known class (pose grasp, shape cylinder or
        sphere): what the classifiers train and test on."""
        return self.select(
            [p == "grasp" and s in SHAPES for p, s in zip(self.pose, self.shape, strict=True)]
        )

    def select(self, mask: np.ndarray | Sequence[bool]) -> GloveSamples:
        m = np.asarray(mask, dtype=bool)
        idx = np.nonzero(m)[0]
        pick = lambda xs: [xs[i] for i in idx]  # noqa: E731
        return GloveSamples(
            self.volts[m],
            self.open_v[m],
            self.closed_v[m],
            pick(self.shape),
            self.diameter_mm[m],
            self.length_mm[m],
            pick(self.pose),
            pick(self.object),
            pick(self.wearer),
            pick(self.set),
            self.t_s[m],
        )

    def split(self) -> dict[str, GloveSamples]:
        """Rows by their ``set`` column, in order of first appearance."""
        names = list(dict.fromkeys(self.set))
        return {n: self.select([s == n for s in self.set]) for n in names}

    @classmethod
    def concat(cls, parts: Iterable[GloveSamples]) -> GloveSamples:
        parts = list(parts)
        return cls(
            np.concatenate([p.volts for p in parts]),
            np.concatenate([p.open_v for p in parts]),
            np.concatenate([p.closed_v for p in parts]),
            [s for p in parts for s in p.shape],
            np.concatenate([p.diameter_mm for p in parts]),
            np.concatenate([p.length_mm for p in parts]),
            [s for p in parts for s in p.pose],
            [s for p in parts for s in p.object],
            [s for p in parts for s in p.wearer],
            [s for p in parts for s in p.set],
            np.concatenate([p.t_s for p in parts]),
        )

    # -- CSV -----------------------------------------------------------------------------
    def to_csv(self) -> str:
        buf = io.StringIO()
        writer = csv.writer(buf, lineterminator="\n")
        writer.writerow(COLUMNS)
        for i in range(len(self)):
            writer.writerow(
                [
                    # To the microsecond: a glove at 1 kHz steps 1 ms per reading.
                    _fmt(self.t_s[i], 6),
                    self.wearer[i],
                    self.pose[i],
                    self.shape[i],
                    _fmt(self.diameter_mm[i], 2),
                    _fmt(self.length_mm[i], 2),
                    self.object[i],
                    self.set[i],
                    # Volts to the microvolt: a reading near the SVM's boundary must read
                    # back as the same class (ADC steps are about 5 mV, so 4 decimals were
                    # not exact and flipped borderline grasps).
                    *(_fmt(v, 6) for v in self.volts[i]),
                    *(_fmt(v, 6) for v in self.open_v[i]),
                    *(_fmt(v, 6) for v in self.closed_v[i]),
                ]
            )
        return buf.getvalue()

    @classmethod
    def read_csv(cls, path: str | Path) -> GloveSamples:
        """Read a glove CSV; one-line HandctlError naming the file, line and column.

        What a spreadsheet writes is read as it is: UTF-8 with or without a byte-order
        mark, UTF-16 or UTF-32 with one (see :func:`read_csv_text`), CRLF line ends,
        ``;`` or tab as the delimiter (told by which one splits the header into the
        ``v_*`` columns), with it a decimal comma (``2,18``), quoted numbers, header names
        in any case or with spaces round them, columns in any order, extra columns, blank
        lines and rows of empty cells. Labels (``pose``, ``shape``, ``set``) are read in any case.
        Refused, naming the line: a row with more fields than the header (a decimal comma
        in a comma-separated file splits a value in two), a voltage outside 0..10 V, a
        size that is not a positive length (mm), a row whose calibration columns are only
        partly filled, or whose open and closed voltages of a strip differ by less than
        :data:`MIN_SPAN_V` (its bend fractions would divide by about zero).
        """
        label = f"glove CSV {str(path)!r}"
        text = read_csv_text(path)
        delimiter = _delimiter(text)
        reader = csv.reader(io.StringIO(text), delimiter=delimiter)
        dc = delimiter != ","  # decimal commas go with ';' or tabs between columns
        try:
            header = [h.strip().lower() for h in next(reader, [])]
        except csv.Error as exc:
            raise HandctlError(f"{label} line 1 is not CSV: {exc}") from None
        missing = [c for c in VOLT_COLUMNS if c not in header]
        if missing:
            raise HandctlError(
                f"{label} lacks column(s) {', '.join(missing)}; a glove CSV needs "
                f"{', '.join(VOLT_COLUMNS)} in its first line, separated by commas, "
                "semicolons or tabs (see handctl glove record)"
            )
        dups = sorted({h for h in header if h and header.count(h) > 1})
        if dups:
            raise HandctlError(
                f"{label}: column(s) {', '.join(dups)} appear more than once in the header; "
                "each column may be given once"
            )
        col = {h: k for k, h in enumerate(header)}
        rows: list[tuple[int, list[str]]] = []
        while True:
            line = reader.line_num + 1  # where the row starts (a quoted field may span lines)
            try:
                fields = next(reader, None)
            except csv.Error as exc:  # a field past csv's size limit, a stray quote
                raise HandctlError(f"{label} line {line} is not CSV: {exc}") from None
            if fields is None:
                break
            if not any(f.strip() for f in fields):
                continue  # a blank line, or a spreadsheet's row of empty cells
            where = f"{label} line {line}"
            if len(fields) < len(header) and any("\n" in f for f in fields):
                raise HandctlError(
                    f'{where}: a quote (") opened there is not closed before line '
                    f"{reader.line_num}; the rows between were read as one value"
                )
            if len(fields) > len(header):
                raise HandctlError(
                    f"{where} has {len(fields)} fields but the header {len(header)}: a value "
                    f"holding {delimiter!r}? (decimal commas need ';' or tabs between "
                    "columns; other text with commas must be quoted)"
                )
            rows.append((line, fields))
        if rows:
            _check_last_row_quotes(text, delimiter, *rows[-1], where=f"{label} line {rows[-1][0]}")
        if not rows:
            raise HandctlError(f"{label} has no rows")
        n = len(rows)
        volts = np.empty((n, 5))
        open_v = np.full((n, 5), np.nan)
        closed_v = np.full((n, 5), np.nan)
        diam = np.full(n, np.nan)
        length = np.full(n, np.nan)
        t_s = np.full(n, np.nan)
        shape, pose, obj, wearer, sets = [], [], [], [], []
        for i, (line, fields) in enumerate(rows):
            where = f"{label} line {line}"
            if len(fields) < len(header):
                where += f" ({len(fields)} of the header's {len(header)} fields: cut off?)"

            def get(name: str, fields: list[str] = fields) -> str:
                k = col.get(name)
                return fields[k].strip() if k is not None and k < len(fields) else ""

            volts[i] = [_volts(get(c), where, c, dc, required=True) for c in VOLT_COLUMNS]
            open_v[i] = [_volts(get(c), where, c, dc) for c in OPEN_COLUMNS]
            closed_v[i] = [_volts(get(c), where, c, dc) for c in CLOSED_COLUMNS]
            _check_row_calibration(open_v[i], closed_v[i], where)
            diam[i] = _size(get("diameter_mm"), where, "diameter_mm", dc)
            length[i] = _size(get("length_mm"), where, "length_mm", dc)
            t_s[i] = _num(get("t_s"), where, "t_s", dc)
            s = get("shape").lower()
            if s and s not in SHAPES:
                raise HandctlError(f"{where}: shape {s!r}; allowed: {', '.join(SHAPES)}")
            p = get("pose").lower() or "grasp"
            if p not in POSES:
                raise HandctlError(f"{where}: pose {p!r}; allowed: {', '.join(POSES)}")
            shape.append(s)
            pose.append(p)
            obj.append(get("object"))
            wearer.append(get("wearer"))
            # Set names are labels like shape and pose: "Train" is the training set.
            sets.append(get("set").lower() or "train")
        return cls(volts, open_v, closed_v, shape, diam, length, pose, obj, wearer, sets, t_s)


def csv_layout(path: str | Path) -> tuple[str, list[str]]:
    """The delimiter and the (stripped, lower-case) column names of a glove CSV's header,
    for ``record --append``, which rewrites the file in the glove CSV's own layout."""
    text = read_csv_text(path)
    delimiter = _delimiter(text)
    header = next(csv.reader(io.StringIO(text), delimiter=delimiter), [])
    return delimiter, [h.strip().lower() for h in header]


# Byte-order marks and the codec that reads past each; UTF-32 LE's starts with UTF-16 LE's,
# so it is tried first.
_BOMS: tuple[tuple[bytes, str, str], ...] = (
    (codecs.BOM_UTF32_LE, "utf-32", "UTF-32"),
    (codecs.BOM_UTF32_BE, "utf-32", "UTF-32"),
    (codecs.BOM_UTF8, "utf-8-sig", "UTF-8"),
    (codecs.BOM_UTF16_LE, "utf-16", "UTF-16"),
    (codecs.BOM_UTF16_BE, "utf-16", "UTF-16"),
)


def read_csv_text(path: str | Path) -> str:
    """The text of a glove CSV, as a spreadsheet may have saved it: UTF-8 (with or without
    a byte-order mark), or UTF-16 or UTF-32 with one (a spreadsheet's "Unicode text"). Line
    ends come back as ``\\n`` (as :meth:`Path.read_text` gives them). A file that cannot be
    read, or holds bytes its encoding cannot decode, is one line naming the file and where.

    Not :func:`handctl.outfiles.read_user_text`: that reads UTF-8 only (a UTF-16 file is
    "not UTF-8 text"), and says neither the line of a bad byte nor that NULs mean UTF-16
    without its mark; the glove CSV tests hold this reader to all three.
    """
    label = f"glove CSV {str(path)!r}"
    if not str(path).strip():  # Path('') is '.': it said "is a directory, not a CSV"
        raise HandctlError(f"{label} is empty; give a glove .csv file")
    try:
        data = Path(path).read_bytes()
    except FileNotFoundError:
        raise HandctlError(f"{label} does not exist") from None
    except IsADirectoryError:
        raise HandctlError(f"{label} is a directory, not a CSV") from None
    except OSError as exc:
        raise HandctlError(f"{label} cannot be read: {exc.strerror or exc}") from None
    codec, name = next(((c, n) for bom, c, n in _BOMS if data.startswith(bom)), ("utf-8", "UTF-8"))
    try:
        text = data.decode(codec)
    except UnicodeDecodeError as exc:
        # Where: the line is counted in what decoded before the bad bytes.
        before = data[: exc.start].decode(codec, errors="replace")
        line = _universal_newlines(before).count("\n") + 1
        bad = data[exc.start : min(exc.end, exc.start + 4)].hex(" ")
        raise HandctlError(
            f"{label} line {line} (byte {exc.start}) is not {name} text (bytes {bad}): save it "
            'as "CSV UTF-8" or "Unicode text" (UTF-16)'
        ) from None
    if "\x00" in text:
        line = _universal_newlines(text[: text.index("\x00")]).count("\n") + 1
        raise HandctlError(
            f"{label} line {line} holds a NUL character: UTF-16 without a byte-order mark? "
            'Save it as "CSV UTF-8" or "Unicode text" (UTF-16, which has one)'
        )
    return _universal_newlines(text)


def _check_last_row_quotes(
    text: str, delimiter: str, line: int, fields: list[str], *, where: str
) -> None:
    """Refuse a quote opened in the file's last row (from ``line``, 1-based) that is never
    closed. csv's lenient reader returns everything from that quote to the end of the file
    as one value: opened in the row's last column, the row keeps the header's field count,
    so every row after it vanished into that value without a word. Only a row spanning
    lines can hide others; its text is read again strictly, which fails at the end of the
    data exactly when the quote is still open there."""
    if not any("\n" in f for f in fields):
        return
    tail = "\n".join(text.split("\n")[line - 1 :])
    try:
        for _ in csv.reader(io.StringIO(tail), delimiter=delimiter, strict=True):
            pass
    except csv.Error as exc:
        if "end of data" not in str(exc):
            return  # strictness about something else ('"1"2'): read leniently, as before
        lines = _universal_newlines(text).rstrip("\n").count("\n") + 1
        raise HandctlError(
            f'{where}: a quote (") opened there is never closed; the rest of the file '
            f"(to line {lines}) was read as one value"
        ) from None


def _universal_newlines(text: str) -> str:
    return text.replace("\r\n", "\n").replace("\r", "\n")


def _delimiter(text: str) -> str:
    """The delimiter that splits the first line into the ``v_*`` columns (``,`` ``;`` or
    tab); ``,`` when none does (the caller then says which columns are missing)."""
    from handctl.learn.csvtext import has_columns, header_delimiter

    return header_delimiter(text, has_columns(VOLT_COLUMNS))


def _fmt(value: float, digits: int) -> str:
    return "" if not math.isfinite(float(value)) else f"{float(value):.{digits}f}"


_DECIMAL_COMMA = re.compile(r"[+-]?\d*,\d+(?:[eE][+-]?\d+)?")


def _num(
    text: str | None,
    where: str,
    column: str,
    decimal_comma: bool = False,
    *,
    required: bool = False,
) -> float:
    """A number; with ``decimal_comma`` (a file separated by ';' or tabs, as a spreadsheet
    in a decimal-comma locale writes it) ``2,18`` is 2.18. In a comma-separated file a
    comma in a number is refused: there ``1,234`` may be a thousands separator."""
    text = (text or "").strip()
    if not text:
        if required:
            raise HandctlError(f"{where}: column {column} is empty; it needs volts")
        return math.nan
    comma = decimal_comma and _DECIMAL_COMMA.fullmatch(text)
    try:
        value = float(text.replace(",", ".") if comma else text)
    except ValueError:
        value = math.nan
    if not math.isfinite(value):
        hint = "; a decimal comma needs ';' or tabs between columns" if "," in text else ""
        raise HandctlError(f"{where}: column {column} value {text!r} is not a finite number{hint}")
    return value


def _volts(
    text: str, where: str, column: str, decimal_comma: bool, *, required: bool = False
) -> float:
    """A voltage column (V): a number in 0..MAX_VOLTS, what the glove's board can read."""
    value = _num(text, where, column, decimal_comma, required=required)
    if math.isfinite(value) and not 0.0 <= value <= MAX_VOLTS:
        raise HandctlError(
            f"{where}: column {column} value {text!r} is outside 0..{MAX_VOLTS:g} V "
            "(a strip voltage, not ADC counts)"
        )
    return value


def _size(text: str, where: str, column: str, decimal_comma: bool) -> float:
    """An object size column (mm): empty, or positive and at most :data:`MAX_SIZE_MM`."""
    value = _num(text, where, column, decimal_comma)
    if math.isfinite(value) and not 0.0 < value <= MAX_SIZE_MM:
        raise HandctlError(
            f"{where}: column {column} value {text!r} must be a size in millimetres, "
            f"above 0 and at most {MAX_SIZE_MM:g}"
        )
    return value


def _check_row_calibration(open_v: np.ndarray, closed_v: np.ndarray, where: str) -> None:
    """A row carries all ten calibration values or none, and each strip's open and closed
    voltages are :data:`MIN_SPAN_V` apart (else its bend fraction divides by about 0)."""
    given = np.isfinite(np.concatenate([open_v, closed_v]))
    if given.all():
        for finger, lo, hi in zip(FINGERS, open_v, closed_v, strict=True):
            check_span(finger, float(lo), float(hi), where)
    elif given.any():
        empty = [c for c, g in zip(OPEN_COLUMNS + CLOSED_COLUMNS, given, strict=True) if not g]
        raise HandctlError(
            f"{where}: calibration columns are partly empty ({', '.join(empty)}); give all "
            "ten open_* and closed_* values, or none"
        )


def empty_samples() -> GloveSamples:
    z = np.empty((0, 5))
    return GloveSamples(z, z, z, [], np.empty(0), np.empty(0), [], [], [], [], np.empty(0))


# -- the simulated data set ------------------------------------------------------------------
@dataclass(frozen=True)
class SetPlan:
    """How many grasps of each class a split holds, and whose and of which objects."""

    name: str
    spheres: int
    cylinders: int
    wearers: str  # "trained" or "new"
    objects: str  # "trained" or "unknown"


# The source's test-set sizes (its footnote 18); the training set is balanced.
SOURCE_PLAN: tuple[SetPlan, ...] = (
    SetPlan("train", 40, 40, "trained", "trained"),
    SetPlan("test1", 14, 12, "trained", "trained"),
    SetPlan("test2", 7, 6, "new", "trained"),
    SetPlan("test3", 17, 15, "trained", "unknown"),
)


def grasp_objects() -> dict[str, list[Any]]:
    """The catalog's cylinders and spheres: ``trained`` (role train) and ``unknown`` (its
    held-out test objects and unknown objects). Irregular objects are neither class."""
    from handctl.objects import catalog

    out: dict[str, list[Any]] = {"trained": [], "unknown": []}
    for spec in catalog().values():
        if spec.shape not in SHAPES:
            continue
        out["trained" if spec.role == "train" else "unknown"].append(spec)
    return out


def generate(
    seed: int = 0,
    *,
    plan: Sequence[SetPlan] = SOURCE_PLAN,
    scale: float = 1.0,
    trained_wearers: int = 3,
    new_wearers: int = 3,
    objects: dict[str, list[Any]] | None = None,
    variation: float = 1.0,
) -> GloveSamples:
    """The simulated glove data set: every split of ``plan`` (sizes times ``scale``).

    Wearers are drawn from ``seed``; each is calibrated as a user would be (20 open-hand and
    20 fist samples). Objects of a class are taken in turn, so every object is grasped about
    equally often. ``objects`` maps "trained"/"unknown" to ObjectSpec lists (default: the
    catalog's, see :func:`grasp_objects`). ``variation`` scales the grasp-to-grasp
    variation (:func:`handctl_glove.hand_model.grasp_joints`; 1 is the model's, 0 a
    diagnostic with none).
    """
    rng = np.random.default_rng(seed)
    pools = objects or grasp_objects()
    people = {
        "trained": [Wearer.random(rng, f"w{i + 1}") for i in range(trained_wearers)],
        "new": [Wearer.random(rng, f"n{i + 1}") for i in range(new_wearers)],
    }
    calibrations = {w.id: calibrate_wearer(w, rng) for ws in people.values() for w in ws}
    parts = []
    for split in plan:
        wearers = people[split.wearers]
        rows: list[tuple[Wearer, Any]] = []
        for shape, count in (("sphere", split.spheres), ("cylinder", split.cylinders)):
            pool = [o for o in pools[split.objects] if o.shape == shape]
            if not pool:
                raise HandctlError(f"no {split.objects} {shape}s to grasp for set {split.name}")
            n = max(1, round(count * scale)) if count else 0
            start = int(rng.integers(len(pool)))
            for k in range(n):
                rows.append((wearers[k % len(wearers)], pool[(start + k) % len(pool)]))
        parts.append(_grasp_rows(rows, split.name, calibrations, rng, variation))
    return GloveSamples.concat(parts)


def _grasp_rows(
    rows: list[tuple[Wearer, Any]],
    set_name: str,
    calibrations: dict[str, GloveCalibration],
    rng: np.random.Generator,
    variation: float = 1.0,
) -> GloveSamples:
    n = len(rows)
    volts = np.empty((n, 5))
    open_v = np.empty((n, 5))
    closed_v = np.empty((n, 5))
    for i, (wearer, spec) in enumerate(rows):
        geom = GraspGeometry(spec.shape, spec.diameter_m * 1e3, spec.length_m * 1e3)
        volts[i] = sample_grasp(wearer, geom, rng, variation)
        cal = calibrations[wearer.id]
        open_v[i], closed_v[i] = cal.open_v, cal.closed_v
    return GloveSamples(
        volts,
        open_v,
        closed_v,
        [s.shape for _, s in rows],
        np.array([s.diameter_m * 1e3 for _, s in rows]),
        np.array([s.length_m * 1e3 for _, s in rows]),
        ["grasp"] * n,
        [s.id for _, s in rows],
        [w.id for w, _ in rows],
        [set_name] * n,
        np.full(n, np.nan),
    )


# -- your grasps on top of the simulated population -------------------------------------------
def with_prior(own: GloveSamples, prior: GloveSamples) -> GloveSamples:
    """``own`` recordings with the labelled grasps of ``prior`` (the simulated data set)
    added to their training rows, the two given equal total weight.

    A few grasps of one's own teach the classifiers how this wearer holds things; the
    simulated population fills in the objects and variation they do not cover. Each own
    training row is repeated round(prior / own) times so that a handful of them is not lost
    among the prior's (repeating a row is weighting it, for the SVM exactly). ``own``'s
    other sets stay as they are, so they still test. Both must be calibrated, since the
    prior is in bend fractions.
    """
    # First: a file with no labelled grasps at all (only open and closed rows) was told
    # it lacked a calibration, since an empty selection is not "calibrated".
    mine = own.select([s == "train" for s in own.set]).labelled_grasps()
    if not len(mine):
        raise HandctlError(
            "the recordings have no labelled training grasps (set=train, with shape) to add "
            "the simulated set to"
        )
    # Only the grasps need a calibration: open and closed rows kept in the same file (to
    # calibrate from with `calibrate --csv`) carry none, and are not trained on.
    if not own.labelled_grasps().calibrated:
        raise HandctlError(
            "adding the simulated set needs calibrated recordings (every grasp row with "
            "open_* and closed_* columns: record with --calibration)"
        )
    base = prior.labelled_grasps()
    repeat = max(1, round(len(base) / len(mine)))
    parts = [replace(base, set=["train"] * len(base))]
    parts += [mine] * repeat
    parts.append(own.select([s != "train" for s in own.set]))
    return GloveSamples.concat(parts)


def short_recording_objects() -> list[Any]:
    """A short set a user might record for :func:`with_prior`: each of the catalog's
    trained spheres once and as many trained cylinders, spread over their diameters (10
    grasps, about a minute of recording)."""
    trained = grasp_objects()["trained"]
    spheres = [o for o in trained if o.shape == "sphere"]
    cylinders = sorted((o for o in trained if o.shape == "cylinder"), key=lambda o: o.diameter_m)
    picks = np.linspace(0, len(cylinders) - 1, len(spheres)).round().astype(int)
    return spheres + [cylinders[i] for i in picks]


def wearer_grasps(
    wearer: Wearer,
    objects: Sequence[Any],
    rng: np.random.Generator,
    *,
    per_object: int = 1,
    set_name: str = "train",
    calibration: GloveCalibration | None = None,
) -> GloveSamples:
    """``wearer`` holding each of ``objects`` ``per_object`` times, with ``calibration`` (by
    default one :func:`calibrate_wearer` measures): what a user records with ``glove
    record``."""
    calibrations = {wearer.id: calibration or calibrate_wearer(wearer, rng)}
    rows = [(wearer, o) for o in objects for _ in range(per_object)]
    return _grasp_rows(rows, set_name, calibrations, rng)
