"""``handctl emulate``: a serial hand on a pseudo-terminal, with the simulated hand as physics.

Run it in one terminal, then point any serial command at its link in another::

    handctl emulate --hand H2 --protocol firmware --link /tmp/hand --object C22 --height 2.5
    handctl grasp --backend serial --port /tmp/hand --hand H2 --object C22 --height 2.5 ...
"""

from __future__ import annotations

import math
import time
from typing import TYPE_CHECKING, Annotated, Any

import typer

from handctl.cli.common import (
    DEFAULT_HEIGHT,
    BaudOpt,
    DiameterOpt,
    FrictionOpt,
    HandOpt,
    JsonOpt,
    LengthOpt,
    MassOpt,
    MeshOpt,
    ObjectOpt,
    ProtocolOpt,
    SeedOpt,
    ShapeOpt,
    load_hand,
    optional_request,
)
from handctl.cli.output import Output
from handctl.errors import HandctlError
from handctl.hardware.sim import MAX_ZERO_DRIFT_V

if TYPE_CHECKING:
    from rich.console import Console

    from handctl.hardware.serial.emulator import Emulator
    from handctl.objects import ObjectSpec
    from handctl.profile import HandProfile


def _motor_list(text: str | None, profile: HandProfile) -> list[str]:
    """``T3,t4`` -> the profile's names (any case, as --fault takes them); an unknown name
    stays as typed, for the emulator's one-line refusal."""
    names = {n.upper(): n for n in profile.motor_names}
    given = [m.strip() for m in (text or "").split(",") if m.strip()]
    if text is not None and not given:
        # An unset shell variable (--mirrored "$MIRRORED") mirrored nothing, without a word.
        raise HandctlError(
            f"--mirrored {text!r} names no motor; give motors such as T3,T4, or leave it out"
        )
    return [names.get(m.upper(), m) for m in given]


def emulate(
    link: Annotated[
        str, typer.Option("--link", help="Path to make a link to the pseudo-terminal (the port).")
    ],
    hand: HandOpt = "H2",
    protocol: ProtocolOpt = "firmware",
    object_id: ObjectOpt = None,
    shape: ShapeOpt = None,
    diameter: DiameterOpt = None,
    length: LengthOpt = None,
    mesh: MeshOpt = None,
    mass: MassOpt = None,
    friction: FrictionOpt = None,
    height: Annotated[
        str | None,
        typer.Option("--height", help="Height of the hung object (inches, or with a unit)."),
    ] = None,
    fault: Annotated[
        list[str] | None,
        typer.Option(
            "--fault",
            help="Inject a fault (repeatable): disconnect-after=2s, reset-after=3s, drop=0.01, "
            "corrupt=0.01, delay=20ms, stall=MOTOR, stuck-sensor=MOTOR.",
        ),
    ] = None,
    baud: BaudOpt = 115200,
    crc: Annotated[
        bool, typer.Option("--crc", help="Maestro: expect a CRC-7 byte after every command.")
    ] = False,
    serial_timeout: Annotated[
        str,
        typer.Option("--serial-timeout", help="Maestro: its serial timeout setting (0 = off)."),
    ] = "0",
    zero_drift: Annotated[
        float,
        typer.Option("--zero-drift", help="Offset of every current sensor's zero (V), -2.5..2.5."),
    ] = 0.0,
    duration: Annotated[
        str | None, typer.Option("--duration", help="Stop after this long (default: Ctrl-C).")
    ] = None,
    extensions: Annotated[
        bool,
        typer.Option(
            "--extensions/--no-extensions",
            help="Answer the emulator's extension requests (hold test, placing objects); "
            "--no-extensions refuses them as a real device does.",
        ),
    ] = True,
    mirrored: Annotated[
        str | None,
        typer.Option(
            "--mirrored",
            help="Motors whose servos are mounted mirrored, e.g. T3,T4 (a longer pulse opens "
            "them); drive them with a calibration whose --range falls.",
        ),
    ] = None,
    seed: SeedOpt = 0,
    json_out: JsonOpt = False,
) -> None:
    """Emulate a serial hand (handctl firmware or a Pololu Maestro) on a pseudo-terminal.

    Servo pulses from the host move the simulated hand; its currents go back as ADC counts.
    The physics advances one control period per command frame (lock-step), so the host may
    pace itself in real time or run free. An object given with --object/--shape/--mesh and
    --height hangs in the hand, and is hung again whenever the host resets the hand.
    """
    from handctl.hardware.serial.emulator import Emulator, parse_duration, parse_faults

    out = Output(json_out)
    if not link.strip():  # Path('') is '.': it said "'.' exists and is not a link; remove it"
        raise HandctlError(f"--link {link!r} is empty; give a path for the link (/tmp/hand)")
    profile = load_hand(hand)
    proto = protocol.strip().lower()
    faults = parse_faults(fault or [], profile)
    stop_after = None if duration is None else parse_duration(duration, "--duration")
    timeout_s = parse_duration(serial_timeout, "--serial-timeout")
    if baud <= 0:
        raise HandctlError(f"--baud {baud}: must be a positive bit rate, e.g. 115200")
    # NaN went into the ADC model and out as a traceback; the bound is a batch plan's
    # zero_drift_mv, half a 5 V ADC's span (the sensors read 0 V or 5 V beyond it).
    if not (math.isfinite(zero_drift) and abs(zero_drift) <= MAX_ZERO_DRIFT_V):
        raise HandctlError(
            f"--zero-drift {zero_drift:g}: allowed -{MAX_ZERO_DRIFT_V:g}..{MAX_ZERO_DRIFT_V:g} "
            "V (the offset of every current sensor's zero)"
        )
    if proto == "firmware" and (crc or timeout_s):
        raise HandctlError(
            "--crc and --serial-timeout are Maestro settings (--protocol maestro); the "
            "firmware protocol always has its CRC-16 and its watchdog"
        )
    request = optional_request(
        profile,
        object_id=object_id,
        shape=shape,
        diameter=diameter,
        length=length,
        mesh=mesh,
        mass=mass,
        friction=friction,
        height=DEFAULT_HEIGHT if height is None else height,  # '' is a bad height
    )
    spec = height_in = None
    if request is not None:
        spec, height_in = request.spec, request.height_in
    elif height is not None:
        raise HandctlError("--height places an object: give --object, --shape or --mesh too")

    emu = Emulator(
        profile,
        link,
        protocol=proto,
        obj=spec,
        height_in=height_in,
        faults=faults,
        seed=seed,
        baudrate=baud,
        crc=crc,
        serial_timeout_s=timeout_s,
        zero_drift_v=zero_drift,
        extensions=extensions,
        mirrored=_motor_list(mirrored, profile),
    )
    from handctl.cli.common import terminate_as_interrupt

    # Run in the background (`... &`) it is stopped with kill: SIGTERM ends it as Ctrl-C
    # does, so it removes its link and prints its summary rather than dying with the link
    # left pointing at a pty number the system hands to the next terminal. Handled from
    # before the link exists: a kill just after it appeared died with it left behind.
    what = "no object" if spec is None else f"{spec.id} at H = {height_in:g} in"
    misclocked_told = False
    t0 = time.monotonic()
    with terminate_as_interrupt():
        try:
            emu.start()
            t0 = time.monotonic()
            out.note(
                f"emulating {profile.name} ({proto}) on {link} ({what}); "
                + ("; ".join(faults.describe()) + "; " if faults.describe() else "")
                + ("" if extensions else "no emulator extensions (as a real device); ")
                + ("Ctrl-C to stop" if stop_after is None else f"stopping after {stop_after:g} s")
            )
            while stop_after is None or time.monotonic() - t0 < stop_after:
                if emu.error is not None:
                    break
                if emu.host_baud is not None and not misclocked_told:
                    # Said here, once: the host only hears that nothing answers.
                    misclocked_told = True
                    out.note(
                        f"the host talks at {emu.host_baud} baud and this device at {baud}: "
                        f"its bytes are garbage here (give the host --baud {baud})"
                    )
                time.sleep(0.05)
        except KeyboardInterrupt:
            pass
        finally:
            error = emu.error
            stats = _stats(emu, profile.name, proto, spec, height_in, faults.describe(), t0)
            emu.stop()
    if error is not None:
        raise error
    out.result(stats, lambda console: _render(console, stats))


def _stats(
    emu: Emulator,
    hand: str,
    proto: str,
    spec: ObjectSpec | None,
    height_in: float | None,
    faults: list[str],
    t0: float,
) -> dict[str, Any]:
    received = len(emu.hand.received) if emu.hand is not None else 0
    return {
        "hand": hand,
        "protocol": proto,
        "link": str(emu.link),
        "object": None if spec is None else spec.id,
        "height_in": height_in,
        "faults": faults,
        "wall_s": round(time.monotonic() - t0, 3),
        "device_s": None if emu.hand is None else round(emu.hand.device_s, 3),
        "commands_received": received,
        "bytes_in": emu.bytes_in,
        "bytes_out": emu.bytes_out,
    }


def _render(console: Console, stats: dict[str, Any]) -> None:
    console.print(
        f"emulator stopped: {stats['commands_received']} target frames in "
        f"{stats['device_s']} s of device time, {stats['bytes_in']} bytes in, "
        f"{stats['bytes_out']} bytes out"
    )
