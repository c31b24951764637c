"""The calibration file: what it holds, how it is read, written and checked.

JSON (the standard library reads and writes it; TOML would need a writer package), one file
per physical hand::

    {"schema": 1, "hand_id": "lab-h2", "profile": "H2", "profile_digest": "<sha256>",
     "created_at": "...", "servo": {"I": {"deg_lo": 0, "us_lo": 500, "deg_hi": 180,
     "us_hi": 2500}, ...}, "current": {"I": {"zero_v": 2.5, "sensitivity_v_per_a": 0.185,
     "no_load_current_a": 0.7, "torque_lbin_per_a": 5.3}, ...},
     "thresholds": {"I": {"mean_lbin": 1.43, "sd_lbin": 0.35, "n": 112}, ...}}

Every section is optional per motor: a motor missing from ``servo`` or ``current`` uses the
default (the profile's sensor calibration; the standard hobby-servo map 0..180 deg =
500..2500 us). Units are in the key names.

A servo mounted mirrored (as InMoov hands mount some) has a ``servo`` map whose pulse falls
as the angle rises (``us_hi < us_lo``): the controllers and the safety layer work in servo
degrees as for any other motor, and only the pulse that goes out is mirrored.
"""

from __future__ import annotations

import json
import math
import os
import re
import time
from dataclasses import asdict, dataclass, field, fields
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from handctl.errors import HandctlError
from handctl.locks import Flock
from handctl.profile import HandProfile

SCHEMA_VERSION = 1
DIR_ENV = "HANDCTL_CALIBRATION_DIR"
HAND_ID = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")

DEFAULT_SERVO_DEG = (0.0, 180.0)
DEFAULT_SERVO_US = (500.0, 2500.0)
"""A standard 180-degree hobby servo (MG996R class): 500 us at 0 deg, 2500 us at 180 deg."""

PULSE_LIMITS_US = DEFAULT_SERVO_US
"""Pulse widths (us) a servo map may send inside a motor's limits: the standard servo's
travel, the firmware's default pulse range and what a Maestro set up for 180 degree servos
takes (it clamps others without a word). Past them a hobby servo pushes on its own stop."""


FILE_KEYS = (
    "schema",
    "hand_id",
    "profile",
    "profile_digest",
    "created_at",
    "servo",
    "current",
    "thresholds",
)
"""The keys a calibration file may have (:meth:`Calibration.to_json` writes them all)."""


MIN_SPAN_US = 20.0
"""Pulses (us) at a motor's two limits closer than this are refused (``calibrate servo
--range``, ``calibrate jog`` marks): a finger's range is hundreds of microseconds, and a map
through two near points would send any angle far off."""


class CalibrationError(HandctlError):
    """A calibration file is missing, malformed, stale or for another hand."""


def _is_number(value: object) -> bool:
    """A finite int or float; JSON's true/false are Python ints, and are not numbers here."""
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)


@dataclass(frozen=True)
class ServoRange:
    """A servo's pulse map: a straight line through (deg_lo, us_lo) and (deg_hi, us_hi).

    The line may fall (``us_hi < us_lo``): a mirrored servo, which a higher angle turns the
    other way. Limits are the profile's, in degrees, so they hold either way.
    """

    deg_lo: float = DEFAULT_SERVO_DEG[0]
    us_lo: float = DEFAULT_SERVO_US[0]
    deg_hi: float = DEFAULT_SERVO_DEG[1]
    us_hi: float = DEFAULT_SERVO_US[1]

    def __post_init__(self) -> None:
        values = (self.deg_lo, self.us_lo, self.deg_hi, self.us_hi)
        if not all(_is_number(v) for v in values):
            raise ValueError(f"servo range values must be finite numbers: {values}")
        if self.deg_hi == self.deg_lo or self.us_hi == self.us_lo:
            raise ValueError(f"servo range needs two distinct points: {values}")

    def angle_to_us(self, deg: float) -> float:
        """Pulse width (us) for servo angle ``deg``."""
        k = (self.us_hi - self.us_lo) / (self.deg_hi - self.deg_lo)
        return self.us_lo + k * (deg - self.deg_lo)

    def us_to_angle(self, us: float) -> float:
        """Servo angle (deg) a pulse width (us) asks for."""
        k = (self.deg_hi - self.deg_lo) / (self.us_hi - self.us_lo)
        return self.deg_lo + k * (us - self.us_lo)


@dataclass(frozen=True)
class CurrentCal:
    """ADC volts to torque: tau = k_tau * ((v - zero_v) / sensitivity - no_load_current_a)."""

    zero_v: float
    sensitivity_v_per_a: float
    no_load_current_a: float
    torque_lbin_per_a: float

    def __post_init__(self) -> None:
        values = asdict(self).values()
        if not all(_is_number(v) for v in values):
            raise ValueError(f"current calibration values must be finite numbers: {self}")
        if self.sensitivity_v_per_a <= 0 or self.torque_lbin_per_a <= 0:
            raise ValueError("sensitivity_v_per_a and torque_lbin_per_a must be positive")


@dataclass(frozen=True)
class ThresholdStat:
    """Final torque of one finger over taught grasps (lb-in): mean, spread, how many."""

    mean_lbin: float
    sd_lbin: float
    n: int

    def __post_init__(self) -> None:
        if not (_is_number(self.mean_lbin) and _is_number(self.sd_lbin)):
            raise ValueError(
                f"mean_lbin and sd_lbin must be finite numbers: {self.mean_lbin!r}, "
                f"{self.sd_lbin!r}"
            )
        if self.sd_lbin < 0:
            raise ValueError(f"sd_lbin {self.sd_lbin!r} must not be negative")
        # A spread needs two grasps (thresholds_from_store's min_grasps).
        if isinstance(self.n, bool) or not isinstance(self.n, int) or self.n < 2:
            raise ValueError(f"n must be a whole number of grasps, at least 2: {self.n!r}")


@dataclass
class Calibration:
    """Everything measured on one physical hand built to one profile."""

    hand_id: str
    profile: str
    profile_digest: str
    servo: dict[str, ServoRange] = field(default_factory=dict)
    current: dict[str, CurrentCal] = field(default_factory=dict)
    thresholds: dict[str, ThresholdStat] = field(default_factory=dict)
    created_at: str = ""
    schema: int = SCHEMA_VERSION
    _base: dict[str, Any] | None = field(default=None, init=False, repr=False, compare=False)
    """The file as it was read (:meth:`to_json` form), None for a blank calibration: what
    :meth:`save` tells this run's changes from another process's by."""
    _started_ns: int = field(default_factory=time.time_ns, init=False, repr=False, compare=False)
    """When this calibration was made (ns since the epoch, as file times)."""
    _read_digest: str | None = field(default=None, init=False, repr=False, compare=False)
    """The ``profile_digest`` the file held when read, where :func:`load_calibration` moved
    it to the hardware digest (a file from before that digest holds the full one)."""

    @classmethod
    def blank(cls, profile: HandProfile, hand_id: str) -> Calibration:
        check_hand_id(hand_id)
        return cls(hand_id=hand_id, profile=profile.name, profile_digest=profile.hardware_digest)

    # -- what the serial backend uses ------------------------------------------------------
    def servo_range(self, motor: str) -> ServoRange:
        return self.servo.get(motor, ServoRange())

    def current_cal(self, profile: HandProfile, motor: str) -> CurrentCal | None:
        """The motor's current calibration: measured, else the profile's; None if unsensed."""
        m = profile.motor(motor)
        if m.sensor is None:
            return None
        if motor in self.current:
            return self.current[motor]
        c = profile.current_calibration(motor)
        assert c is not None  # the motor has a sensor
        return CurrentCal(c.zero_v, c.sensitivity_v_per_a, c.no_load_current_a, c.torque_lbin_per_a)

    # -- file --------------------------------------------------------------------------------
    def to_json(self) -> dict[str, Any]:
        return {
            "schema": self.schema,
            "hand_id": self.hand_id,
            "profile": self.profile,
            "profile_digest": self.profile_digest,
            "created_at": self.created_at,
            "servo": {k: asdict(v) for k, v in self.servo.items()},
            "current": {k: asdict(v) for k, v in self.current.items()},
            "thresholds": {k: asdict(v) for k, v in self.thresholds.items()},
        }

    def save(self, path: str | Path) -> Path:
        """Write atomically (nothing half-written); returns the path."""
        from handctl.outfiles import check_output_path, write_text_atomic

        target = check_output_path(path, (".json",), what="calibration file")
        # The folder's lock, not the file's: the write replaces the file (a lock on the old
        # one would not stop a second writer); it is held for milliseconds.
        with Flock(target.parent):
            self._merge_from(target)
            self.created_at = datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ")
            write_text_atomic(target, json.dumps(self.to_json(), indent=2) + "\n")
        self._base = self.to_json()
        return target

    def _merge_from(self, target: Path) -> None:
        """Take the sections another process wrote to ``target`` since this calibration was
        read, so that two calibrate commands at once (a long ``current`` and a ``servo`` in
        another terminal) keep both measurements: each writes one section, and the file was
        read at the start and written whole at the end. A section both changed is refused
        (CalibrationError, nothing written). Called with the folder locked."""
        base = self._base
        try:
            modified_ns = target.stat().st_mtime_ns
        except FileNotFoundError:
            return
        if base is None:
            if modified_ns <= self._started_ns:
                return  # the file this run starts over (--fresh)
            base = {"servo": {}, "current": {}, "thresholds": {}}  # made meanwhile
        where = str(target)
        try:
            data = json.loads(target.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, json.JSONDecodeError):
            data = None
        again = "nothing written; run this command again (it starts from that file)"
        # The file's digest may still be the full one this calibration read (load_calibration
        # moved it to the hardware digest), or the hardware one another process wrote since.
        digests = {self.profile_digest, self._read_digest}
        if (
            not isinstance(data, dict)
            or any(data.get(k) != getattr(self, k) for k in ("hand_id", "profile"))
            or data.get("profile_digest") not in digests
        ):
            raise CalibrationError(
                f"{where} was replaced by another process while this calibration ran; {again}"
            )
        mine = self.to_json()
        for key, kind in (
            ("servo", ServoRange),
            ("current", CurrentCal),
            ("thresholds", ThresholdStat),
        ):
            theirs = data.get(key, {})
            if theirs == base[key]:
                continue  # not changed by another process
            if mine[key] != base[key]:
                raise CalibrationError(
                    f"{where}: another calibrate wrote its {key} section while this one "
                    f"measured it too; {again}"
                )
            setattr(self, key, _section(data, key, kind, where))

    def check_for(self, profile: HandProfile, where: str) -> None:
        """CalibrationError if this calibration was not made for ``profile`` as it is now."""
        if self.profile != profile.name:
            raise CalibrationError(
                f"{where}: calibration of hand {self.hand_id!r} is for profile "
                f"{self.profile!r}, not {profile.name!r}: give --hand {self.profile}, or "
                "another calibration (calibrate: another --hand-id or --out)"
            )
        # The hardware digest: a change to simulator-only settings leaves a real hand's
        # calibration valid. A file from before it existed holds the full digest.
        if self.profile_digest not in (profile.hardware_digest, profile.digest):
            # Calibrating over a stale file is refused too (it would mix measurements of two
            # profile versions), so the way forward is a new file: say how to make one.
            raise CalibrationError(
                f"{where}: stale calibration: profile {profile.name} changed since it was "
                f"made (digest {self.profile_digest[:12]} vs now "
                f"{profile.hardware_digest[:12]}); "
                f"calibrate again into a new file: handctl calibrate current|thresholds|servo "
                f"--hand-id {self.hand_id} --fresh"
            )


def check_hand_id(hand_id: str) -> str:
    """``hand_id`` if it names a file in :func:`calibration_dir` that the id finds again."""
    if not HAND_ID.match(hand_id):
        raise CalibrationError(
            f"hand id {hand_id!r}: allowed 1-64 letters, digits, '.', '_' or '-' "
            "(starting with a letter or digit)"
        )
    # resolve_calibration reads a name ending in .json as a path, so such an id's file
    # (x.json.json) could never be found by the id.
    if hand_id.lower().endswith(".json"):
        raise CalibrationError(
            f"hand id {hand_id!r}: an id does not end in .json (the file is ID.json); "
            f"give {hand_id[:-5]!r}, or --out FILE.json"
        )
    return hand_id


def calibration_dir() -> Path:
    """Where calibrations named by hand id live: $HANDCTL_CALIBRATION_DIR or ./calibration."""
    return Path(os.environ.get(DIR_ENV) or "calibration")


def resolve_calibration(name_or_path: str) -> Path:
    """A calibration file from a path, or a hand id looked up in :func:`calibration_dir`."""
    path = Path(name_or_path)
    if path.suffix == ".json" or "/" in name_or_path:
        return path
    return calibration_dir() / f"{check_hand_id(name_or_path)}.json"


def _section(data: dict[str, Any], key: str, kind: type, where: str) -> dict[str, Any]:
    raw = data.get(key, {})
    if not isinstance(raw, dict):
        raise CalibrationError(f"{where}: '{key}' must be a table of motors")
    out = {}
    # Every key, none missing: a hand-edited servo map that lost a point took the standard
    # map's silently (ServoRange has defaults), and a misspelt key would be no better.
    keys = [f.name for f in fields(kind)]
    for motor, values in raw.items():
        if not isinstance(values, dict):
            raise CalibrationError(f"{where}: {key}.{motor} must be a table")
        if missing := [k for k in keys if k not in values]:
            raise CalibrationError(f"{where}: {key}.{motor}: missing {', '.join(missing)}")
        if unknown := [k for k in values if k not in keys]:
            raise CalibrationError(
                f"{where}: {key}.{motor}: unknown key {unknown[0]!r} (keys: {', '.join(keys)})"
            )
        try:
            out[motor] = kind(**values)
        except (TypeError, ValueError) as exc:
            raise CalibrationError(f"{where}: {key}.{motor}: {exc}") from None
    return out


def load_calibration(name_or_path: str | Path, profile: HandProfile) -> Calibration:
    """Read a calibration and check it belongs to ``profile``; one-line errors otherwise."""
    from handctl.outfiles import read_user_text

    path = resolve_calibration(str(name_or_path))
    where = str(path)
    text = read_user_text(
        path,
        file_label=f"calibration file {where}",
        dir_label=f"calibration file {where}",
        expected="a calibration .json file",
        error=CalibrationError,
    )
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise CalibrationError(
            f"{where}: not a calibration file (bad JSON: {exc.msg} at line {exc.lineno}, "
            f"column {exc.colno})"
        ) from None
    if not isinstance(data, dict) or "schema" not in data:
        raise CalibrationError(f"{where}: not a calibration file (no 'schema' key)")
    if type(data["schema"]) is not int or data["schema"] != SCHEMA_VERSION:
        raise CalibrationError(
            f"{where}: calibration schema {data['schema']!r}; this handctl reads schema "
            f"{SCHEMA_VERSION}"
        )
    # A misspelt section ("servos") was read as an empty one: every servo on the standard
    # map (a mirrored servo turned the wrong way) and every sensor on the profile's gains.
    if unknown := [k for k in data if k not in FILE_KEYS]:
        raise CalibrationError(
            f"{where}: unknown key {unknown[0]!r} (keys: {', '.join(FILE_KEYS)})"
        )
    for key in ("hand_id", "profile", "profile_digest"):
        if not isinstance(data.get(key), str):
            raise CalibrationError(f"{where}: '{key}' missing or not a string")
    cal = Calibration(
        hand_id=data["hand_id"],
        profile=data["profile"],
        profile_digest=data["profile_digest"],
        servo=_section(data, "servo", ServoRange, where),
        current=_section(data, "current", CurrentCal, where),
        thresholds=_section(data, "thresholds", ThresholdStat, where),
        created_at=str(data.get("created_at", "")),
    )
    cal.check_for(profile, where)
    if cal.profile_digest != profile.hardware_digest:
        # The full digest of a file from before the hardware digest existed (check_for took
        # it): written again, the file holds the hardware one, or it stayed tied to the
        # simulator's settings for good and tuning them made it stale after all.
        cal._read_digest = cal.profile_digest
        cal.profile_digest = profile.hardware_digest
    for key in ("servo", "current", "thresholds"):
        for motor in getattr(cal, key):
            if motor not in profile.motor_names:
                raise CalibrationError(
                    f"{where}: {key}.{motor}: unknown motor for hand {profile.name}; motors: "
                    f"{', '.join(profile.motor_names)}"
                )
    sensed = [m.name for m in profile.motors if m.sensor is not None]
    for motor in cal.current:
        # Only a sensed motor's reading is turned into torque: an entry for another (a hand
        # edit, or a sensor thought to be wired) was read and never used, without a word.
        if motor not in sensed:
            raise CalibrationError(
                f"{where}: current.{motor}: motor {motor} has no current sensor in profile "
                f"{profile.name}, so this would never be used; sensed motors: "
                f"{', '.join(sensed) or 'none'} (remove the entry, or give the motor a "
                "sensor in the profile and calibrate again with --fresh)"
            )
    for motor, gains in cal.current.items():
        # The safety layer sees the motor only through this calibration: a hand-edited gain
        # or zero (18.5 for 0.185 V/A) read a stalled finger as idle, and neither the torque
        # cut-off nor the stall release ever acted on it.
        blind = profile.sensing_blind_spot(motor, gains)
        if blind is not None:
            raise CalibrationError(f"{where}: current.{motor}: {blind}")
    for motor, servo in cal.servo.items():
        m = profile.motor(motor)
        for deg in (m.min_deg, m.max_deg):
            pulse = servo.angle_to_us(deg)
            if not in_pulse_limits(pulse):
                raise CalibrationError(
                    f"{where}: servo.{motor}: pulse {pulse:g} us at {deg:g} deg is outside "
                    f"{PULSE_LIMITS_US[0]:g}..{PULSE_LIMITS_US[1]:g} us"
                )
    cal._base = cal.to_json()
    return cal


def in_pulse_limits(pulse_us: float) -> bool:
    """Whether a pulse width (us) is inside :data:`PULSE_LIMITS_US` (to a nanosecond, so a
    map through the ends themselves passes whatever its float rounding)."""
    return PULSE_LIMITS_US[0] - 1e-3 <= pulse_us <= PULSE_LIMITS_US[1] + 1e-3
