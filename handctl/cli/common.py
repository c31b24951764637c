"""Options and input parsing shared by the command groups.

Options that need a clear one-line error are taken as strings and parsed here (not by
typer's converters), so a bad value raises :class:`~handctl.errors.HandctlError` naming it.
Library modules are imported inside the functions so that ``handctl --help`` stays light.
"""

from __future__ import annotations

import contextlib
import math
import signal
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Annotated, Any

import typer

from handctl.errors import CommandError, HandctlError

if TYPE_CHECKING:
    from handctl.objects import ObjectSpec
    from handctl.plugins import BackendOptions
    from handctl.profile import HandProfile

HandOpt = Annotated[
    str, typer.Option("--hand", help="Hand profile: a built-in name (H1, H2) or a .toml path.")
]
JsonOpt = Annotated[bool, typer.Option("--json", help="Print the result as JSON on stdout.")]


def check_seed(value: int) -> int:
    """Typer callback for every ``--seed``: numpy's generators take only seeds of 0 or more,
    so a negative one is refused here, before a store or output file is opened, instead of
    ending in a traceback (or a worker's) half-way through the run."""
    if value < 0:
        raise HandctlError(f"--seed {value} must be an integer of 0 or more")
    return value


SeedOpt = Annotated[
    int,
    typer.Option(
        "--seed", help="Random seed (the simulation is deterministic).", callback=check_seed
    ),
]
GuiOpt = Annotated[
    bool, typer.Option("--gui", help="Show the PyBullet window (default: headless).")
]
DEFAULT_HEIGHT = "2.5"
"""Height (in) a command that takes one object assumes when given none: 2.5 in, the taught
height at which the ring finger joins (shared/reference/README.md), so grasp, teach, predict
and the glove's grasp aim at the same place for the same object."""
HeightOpt = Annotated[
    str,
    typer.Option(
        "--height",
        help="Object height H below the index metacarpal: inches, or with a unit (63.5mm).",
    ),
]
ObjectOpt = Annotated[
    str | None, typer.Option("--object", help="Catalog object id (see `handctl objects list`).")
]
ShapeOpt = Annotated[
    str | None, typer.Option("--shape", help="cylinder, sphere or box (with --diameter/--length).")
]
DiameterOpt = Annotated[
    str | None,
    typer.Option("--diameter", help="Horizontal extent D_o: 2.9in, 74mm, 7.4cm (bare: inches)."),
]
LengthOpt = Annotated[
    str | None,
    typer.Option("--length", help="Vertical extent L_o (not for spheres); units as --diameter."),
]
MeshOpt = Annotated[
    str | None,
    typer.Option("--mesh", help="OBJ mesh (metres, z up); sizes default to its bounding box."),
]
MassOpt = Annotated[
    str | None,
    typer.Option("--mass", help="Object mass: 80g or 0.08kg (bare number: kg). Default: profile."),
]
FrictionOpt = Annotated[
    str | None,
    typer.Option("--friction", help="Object friction coefficient (default: the profile's)."),
]

PortOpt = Annotated[
    str | None,
    typer.Option(
        "--port",
        help="Serial hand: a device path (/dev/ttyACM0), the link `handctl emulate` made, or "
        "a URL such as socket://host:port (with --backend serial).",
    ),
]
ProtocolOpt = Annotated[
    str, typer.Option("--protocol", help="Serial protocol: firmware (handctl's) or maestro.")
]
BaudOpt = Annotated[int, typer.Option("--baud", help="Serial bit rate (bit/s).")]
CalibrationOpt = Annotated[
    str | None,
    typer.Option(
        "--calibration",
        help="Calibration of the physical hand: a .json file or a hand id in ./calibration/.",
    ),
]
PaceOpt = Annotated[
    str,
    typer.Option(
        "--pace",
        help="Serial control loop: realtime (one cycle per control period, as a real hand "
        "needs) or free (as fast as the line allows; only for the lock-step emulator).",
    ),
]

CrcOpt = Annotated[
    bool,
    typer.Option("--crc", help="Maestro with 'Enable CRC' set: send a CRC-7 byte per command."),
]


def parse_key_values(items: list[str], flag: str) -> dict[str, Any]:
    """``KEY=VALUE`` strings -> dict; values stay strings (the plugin parses its own)."""
    options: dict[str, Any] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise HandctlError(f"{flag} {item!r} is not KEY=VALUE (e.g. speed=20)")
        options[key.strip()] = value.strip()
    return options


BackendOptionOpt = Annotated[
    list[str] | None,
    typer.Option(
        "--backend-option",
        help="KEY=VALUE setting for the backend (repeatable; see the backend's docs).",
    ),
]


SERIAL_DEFAULTS: dict[str, Any] = {"protocol": "firmware", "baud": 115200, "pace": "realtime"}
"""The serial line options' defaults (--protocol, --baud, --pace), the same in every command."""


def backend_options(
    backend: str,
    *,
    seed: int,
    gui: bool,
    port: str | None,
    protocol: str,
    baud: int,
    calibration: str | None,
    pace: str,
    crc: bool = False,
    settings: list[str] | None = None,
    names: Mapping[str, str] | None = None,
) -> BackendOptions:
    """The :class:`~handctl.plugins.BackendOptions` for the hand options a user gave, with
    the ``--backend-option`` KEY=VALUEs (``settings``) on top in ``extra``. ``names`` gives
    a command's own option name for ``baud`` (glove grasp: ``--hand-baud``), for messages."""
    from handctl.plugins import BackendOptions

    # Parsed first, so a malformed --backend-option is the error a user sees.
    extra = parse_key_values(settings or [], "--backend-option")
    if backend in ("sim", "serial"):
        # handctl's own backends say which keys they take; a plugin's (which may hand its
        # options on to the simulated hand, as the guide's recorder does) checks its own.
        from handctl.hardware import serial, sim
        from handctl.plugins import refuse_unknown_options

        takes = sim.OPTION_KEYS if backend == "sim" else serial.OPTION_KEYS
        refuse_unknown_options(backend, extra, takes)
    key = pace.strip().lower()
    if key not in ("realtime", "free"):
        raise HandctlError(f"--pace {pace!r}: allowed realtime or free")
    proto = protocol.strip().lower()
    if proto not in ("firmware", "maestro"):
        raise HandctlError(f"--protocol {protocol!r}: allowed firmware or maestro")
    baud_name = (names or {}).get("baud", "--baud")
    if baud <= 0:
        raise HandctlError(f"{baud_name} {baud}: must be a positive bit rate, e.g. 115200")
    if crc and proto != "maestro":
        # Silently ignored, a user would think the line checked with CRC-7 as they asked.
        raise HandctlError(
            "--crc is a Maestro setting (--protocol maestro); the firmware protocol always "
            "has its CRC-16"
        )
    if backend == "serial" and not port:
        raise HandctlError(
            f"--backend {backend!r} needs --port: a device path (/dev/ttyACM0), the link "
            "`handctl emulate` made, or a URL such as socket://host:port"
        )
    if backend == "sim" and (port is not None or calibration is not None):
        raise HandctlError("--port and --calibration are for a real hand (--backend serial)")
    if backend == "sim":
        # The simulated hand has no serial line: a user who asked for the Maestro protocol
        # or another bit rate there would believe the grasp had tried them.
        given = [
            f"{name} {value}"
            for name, value, default in (
                ("--protocol", proto, SERIAL_DEFAULTS["protocol"]),
                (baud_name, baud, SERIAL_DEFAULTS["baud"]),
                ("--pace", key, SERIAL_DEFAULTS["pace"]),
            )
            if value != default
        ]
        if given:
            raise HandctlError(
                f"{', '.join(given)}: serial line settings, for a real hand (--backend "
                "serial); the simulated hand has no serial line"
            )
    return BackendOptions(
        seed=seed,
        gui=gui,
        port=port,
        protocol=proto,
        baudrate=baud,
        calibration=calibration,
        extra={"pace": key == "realtime", "crc": crc, **extra},
    )


def load_hand(name_or_path: str) -> HandProfile:
    """A profile by built-in name or path; ProfileError (one line) if it cannot be loaded."""
    from handctl.profile import load_profile

    return load_profile(name_or_path)


def check_backend(name: str) -> str:
    """The backend name, or HandctlError naming the installed ones (``handctl.backends``)."""
    from handctl.plugins import backend_factory

    key = name.strip().lower()
    backend_factory(key)
    return key


def check_controller(name: str) -> str:
    """Canonical controller name ("event" or "open-loop"); open_loop/openloop accepted."""
    from handctl.control.controllers import CONTROLLERS

    key = name.strip().lower().replace("_", "-")
    key = {"openloop": "open-loop", "two-stage": "event"}.get(key, key)
    if key not in CONTROLLERS:
        raise HandctlError(f"unknown controller {name!r}; allowed: {', '.join(CONTROLLERS)}")
    return key


@dataclass(frozen=True)
class ObjectRequest:
    """An object and height a command was asked for, already checked against the hand."""

    spec: ObjectSpec
    height_in: float


def resolve_request(
    profile: HandProfile,
    *,
    object_id: str | None,
    shape: str | None,
    diameter: str | None,
    length: str | None,
    mesh: str | None,
    mass: str | None,
    friction: str | None,
    height: str,
) -> ObjectRequest:
    """Build the object and check the hand can take it at ``height`` (all before any sim)."""
    from handctl.objects import check_graspable, parse_height, resolve_object, typed_unit

    spec = resolve_object(
        object_id,
        shape=shape,
        diameter=diameter,
        length=length,
        mesh=mesh,
        mass=mass,
        friction=friction,
    )
    height_in = parse_height(height)
    check_graspable(
        profile,
        spec,
        height_in,
        unit=typed_unit(diameter if diameter is not None else length),
        height_unit=typed_unit(height),
    )
    return ObjectRequest(spec, height_in)


def optional_request(
    profile: HandProfile,
    *,
    object_id: str | None,
    shape: str | None,
    diameter: str | None,
    length: str | None,
    mesh: str | None,
    mass: str | None,
    friction: str | None,
    height: str,
) -> ObjectRequest | None:
    """:func:`resolve_request` for a command whose object is optional: None when neither
    --object, --shape nor --mesh names one (an empty value names one, and is refused)."""
    if object_id is None and shape is None and mesh is None:
        return None
    return resolve_request(
        profile,
        object_id=object_id,
        shape=shape,
        diameter=diameter,
        length=length,
        mesh=mesh,
        mass=mass,
        friction=friction,
        height=height,
    )


def parse_angles(text: str, profile: HandProfile) -> dict[str, float]:
    """Parse ``'I=40,M=60,T1=120'`` into servo degrees per motor.

    Motor names match the profile case-insensitively. A malformed token, a repeated motor or
    a non-number raises CommandError naming the token; unknown motors and angles outside the
    limits are reported by :meth:`GraspPlan.from_targets`, which the caller runs next.
    """
    by_lower = {name.lower(): name for name in profile.motor_names}
    targets: dict[str, float] = {}
    tokens = [t.strip() for t in text.split(",")]
    if not any(tokens):
        raise CommandError(
            f"--angles {text!r} names no motor; use MOTOR=DEGREES pairs, e.g. I=40,M=60"
        )
    for token in tokens:
        if not token:
            continue
        name, sep, value = token.partition("=")
        name, value = name.strip(), value.strip()
        if not sep or not name or not value:
            raise CommandError(
                f"--angles token {token!r} is not MOTOR=DEGREES (e.g. I=40); "
                f"motors: {', '.join(profile.motor_names)}"
            )
        try:
            degrees = float(value)
        except ValueError:
            degrees = math.nan
        if not math.isfinite(degrees):
            raise CommandError(f"--angles token {token!r}: {value!r} is not a number of degrees")
        motor = by_lower.get(name.lower(), name)
        if motor in targets:
            raise CommandError(f"--angles names motor {motor} twice ({token!r})")
        targets[motor] = degrees
    return targets


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised where Ctrl-C's KeyboardInterrupt would be (see
    :func:`terminate_as_interrupt`): the same clean-up runs, and a command that exits with
    the shell's status for a death by signal can tell the two apart (:func:`signal_status`)."""


def stopped_how(exc: KeyboardInterrupt) -> str:
    """How a long run was stopped, for the line saying what was kept: ``terminated
    (SIGTERM)`` (:class:`Terminated`) or ``interrupted`` (Ctrl-C)."""
    return "terminated (SIGTERM)" if isinstance(exc, Terminated) else "interrupted"


def signal_status(exc: KeyboardInterrupt) -> int:
    """The shell's exit status for a death by signal N, 128 + N: 143 for SIGTERM
    (:class:`Terminated`), 130 for Ctrl-C (SIGINT); so a job runner or a script that checks
    the status can tell "killed" from "interrupted at the terminal"."""
    return 128 + (signal.SIGTERM if isinstance(exc, Terminated) else signal.SIGINT)


@contextlib.contextmanager
def terminate_as_interrupt() -> Iterator[None]:
    """Within: SIGTERM (``kill``) stops the foreground loop as Ctrl-C does, raising
    :class:`Terminated` (a KeyboardInterrupt), so a process run in the background
    (``handctl emulate ... &``) ends through its own clean-up (its pty link removed) instead
    of dying with it left behind."""

    def interrupt(signum: int, frame: object) -> None:
        raise Terminated

    previous = signal.signal(signal.SIGTERM, interrupt)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)
