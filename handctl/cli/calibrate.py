"""``handctl calibrate``: measure one physical hand and store it in calibration/<hand-id>.json.

``check`` looks at a newly wired hand without moving it, ``current`` measures the current
sensors over the serial line, ``thresholds`` summarises the
final torques of taught grasps in a grasp store (the source's Table 5.1), ``servo`` records
each servo's pulse range as typed, ``jog`` finds it by moving the servo (and records it as
``servo`` does). Each writes its own section and keeps the others.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer

from handctl.cli.common import (
    BaudOpt,
    CalibrationOpt,
    HandOpt,
    JsonOpt,
    ProtocolOpt,
    backend_options,
    load_hand,
)
from handctl.cli.output import Output
from handctl.errors import HandctlError

if TYPE_CHECKING:
    from collections.abc import Callable

    from rich.console import Console

    from handctl.calibration.model import Calibration
    from handctl.calibration.procedures import ThresholdSummary
    from handctl.hardware.serial.backend import SerialHand
    from handctl.plugins import BackendOptions
    from handctl.profile import HandProfile


app = typer.Typer(
    help="Calibrate a physical hand: check its wiring, current sensors, torque thresholds, "
    "servo pulse ranges (typed, or found by jogging).",
    no_args_is_help=True,
)

HandIdOpt = Annotated[
    str,
    typer.Option("--hand-id", help="Name of the physical hand (file calibration/HAND-ID.json)."),
]
OutOpt = Annotated[
    str | None,
    typer.Option("--out", help="Calibration file to write (default: calibration/HAND-ID.json)."),
]
# Not common.PortOpt: its help and the backend's message speak of --backend serial, an option
# calibrate does not have (it always talks to the serial hand).
PortOpt = Annotated[
    str | None,
    typer.Option(
        "--port",
        help="Serial port of the hand: a device path (/dev/ttyACM0), the link `handctl "
        "emulate` made, or a URL such as socket://host:port. Required.",
    ),
]
FreshOpt = Annotated[
    bool,
    typer.Option("--fresh", help="Start a new file instead of updating (e.g. a stale one)."),
]


def _open_file(
    profile: HandProfile, hand_id: str, out: str | None, fresh: bool, *, moves: str | None = None
) -> tuple[Calibration, Path]:
    """The calibration to update and where it goes; refuses a stale or foreign one.

    ``moves``: the command, when it drives the servos (``current``, ``jog``): it opens the
    hand through the calibration's servo maps, so ``--fresh`` over a file with mirrored maps
    is refused (see :func:`_refuse_dropping_mirrored`)."""

    from handctl.calibration.model import (
        DIR_ENV,
        Calibration,
        calibration_dir,
        check_hand_id,
        load_calibration,
    )
    from handctl.outfiles import check_output_path

    check_hand_id(hand_id)
    if out is None:
        folder = calibration_dir()
        path = folder / f"{hand_id}.json"
        # The folder is made by _save, once there is a measurement to write: a run that
        # fails (no port, a lost hand, an empty store) leaves no empty calibration/ behind.
        where = f"${DIR_ENV} {str(folder)!r}" if os.environ.get(DIR_ENV) else repr(str(folder))
        if folder.exists() and not folder.is_dir():
            raise HandctlError(f"calibration folder {where} is not a directory")
        if folder.exists():
            check_output_path(path, (".json",), what="calibration file")
    else:
        # The text as typed: Path('') is '.', refused as "--out '.' is a directory".
        path = check_output_path(out, (".json",), what="--out")
    if fresh and moves is not None and path.is_file():
        _refuse_dropping_mirrored(path, hand_id, out, moves)
    if path.exists() and not fresh:
        cal = load_calibration(path, profile)  # stale/foreign -> one line (use --fresh)
        if cal.hand_id != hand_id:
            raise HandctlError(
                f"{path} calibrates hand {cal.hand_id!r}, not {hand_id!r}; give another --out"
            )
    else:
        cal = Calibration.blank(profile, hand_id)
    return cal, path


def _refuse_dropping_mirrored(path: Path, hand_id: str, out: str | None, command: str) -> None:
    """HandctlError if the file ``--fresh`` would start over holds falling (mirrored) servo
    maps: ``calibrate COMMAND`` opens the hand through its calibration's maps, and a blank
    one's standard map drives a mirrored servo closed, past its stop (an unsensed thumb with
    no cut-off to stop it). Read as it is, stale or not (the case --fresh is for)."""
    import json

    try:
        servo = json.loads(path.read_text(encoding="utf-8")).get("servo")
    except (OSError, UnicodeDecodeError, ValueError, AttributeError):
        return  # nothing to read in it: no map is known
    falling = {
        name: (m["us_lo"], m["us_hi"])
        for name, m in (servo.items() if isinstance(servo, dict) else ())
        if isinstance(m, dict)
        and all(isinstance(m.get(k), int | float) for k in ("us_lo", "us_hi"))
        and m["us_hi"] < m["us_lo"]
    }
    if not falling:
        return
    where = "" if out is None else f" --out {out}"
    ranges = " ".join(f"--range {n}={lo:g}:{hi:g}" for n, (lo, hi) in falling.items())
    raise HandctlError(
        f"{path} maps {', '.join(falling)} as mirrored servos (falling pulse ranges), which "
        f"--fresh would drop: calibrate {command} opens the hand through the maps, and the "
        "standard one drives a mirrored servo closed, past its stop; record the ranges "
        f"afresh first (it moves nothing): handctl calibrate servo --hand-id {hand_id}"
        f"{where} --fresh {ranges}, then calibrate {command} without --fresh"
    )


def _serial_options(command: str, port: str | None, protocol: str, baud: int) -> BackendOptions:
    """The serial hand's options for ``calibrate COMMAND``, checked as every other command
    checks them (one line each); --port is required (calibrate always talks to a real hand)."""
    if not port:  # '' too: backend_options would ask for it as --backend serial's
        raise HandctlError(
            f"calibrate {command} needs --port: a device path (/dev/ttyACM0), the link "
            "`handctl emulate` made, or a URL such as socket://host:port"
        )
    return backend_options(
        "serial",
        seed=0,
        gui=False,
        port=port,
        protocol=protocol,
        baud=baud,
        calibration=None,
        pace="realtime",
    )


def _serial_hand(profile: HandProfile, options: BackendOptions, **kw: Any) -> SerialHand:
    """The (unopened) serial hand ``options`` name (from :func:`_serial_options`); ``kw``
    (calibration, jog_motors) as :class:`SerialHand` takes them."""
    from handctl.hardware.serial.backend import SerialHand

    assert options.port is not None
    return SerialHand(
        profile,
        options.port,
        protocol=options.protocol or "firmware",
        baudrate=int(options.baudrate),
        **kw,
    )


def _save(cal: Calibration, path: Path, section: str, values: dict[str, Any]) -> dict[str, Any]:
    """Put ``values`` into the file's ``section`` (the others kept), write it, summarise it."""
    getattr(cal, section).update(values)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)  # the default calibration/ folder
    except OSError as exc:
        raise HandctlError(f"cannot create {str(path.parent)!r}: {exc.strerror}") from None
    cal.save(path)
    data = cal.to_json()
    return {
        "file": str(path),
        "hand_id": cal.hand_id,
        "profile": cal.profile,
        section: data[section],
    }


def _table_render(
    title: str,
    columns: tuple[str, ...],
    rows: Sequence[tuple[str, ...]],
    path: Path,
    *,
    numeric: bool,
    notes: Sequence[str] = (),
) -> Callable[[Console], None]:
    """The human rendering of a section: its table, ``notes`` (a line each), then where it
    was written.

    ``numeric`` left-aligns the title and right-aligns every column but the first (motor).
    """

    def render(console: Console) -> None:
        from rich.table import Table

        table = Table(title=title, title_justify="left") if numeric else Table(title=title)
        for i, col in enumerate(columns):
            if numeric:
                table.add_column(col, justify="left" if i == 0 else "right")
            else:
                table.add_column(col)
        for row in rows:
            table.add_row(*row)
        console.print(table)
        for note in notes:
            console.print(note)
        console.print(f"written to {path}")

    return render


@app.command("check")
def check(
    port: PortOpt = None,
    hand: HandOpt = "H2",
    protocol: ProtocolOpt = "firmware",
    baud: BaudOpt = 115200,
    samples: Annotated[
        int, typer.Option(help="Readings taken, 5..5000 (as fast as the line answers).")
    ] = 25,
    calibration: CalibrationOpt = None,
    json_out: JsonOpt = False,
) -> None:
    """Before calibrating: what answers on the port, and whether every current sensor and
    fingertip pad reads as a live, idle one. Every servo stays unpowered; nothing is written.
    Exit code 1 when a problem is found. With --calibration, currents are read through its
    measured zeros and gains (after `calibrate current`), else through the profile's."""
    from handctl.calibration.model import load_calibration
    from handctl.calibration.procedures import check_hand

    output = Output(json_out)
    _check_samples(samples)
    options = _serial_options("check", port, protocol, baud)
    profile = load_hand(hand)
    cal = None if calibration is None else load_calibration(calibration, profile)
    backend = _serial_hand(profile, options, calibration=cal)
    try:
        with backend.unpowered():
            device = backend.device()
            sensors, pads = check_hand(backend, samples=samples)
    except OSError as exc:
        raise HandctlError(f"lost the hand on {options.port} during the check: {exc}") from None
    problems = [c.problem for c in sensors if c.problem] + pads
    data = {
        "port": options.port,
        "protocol": backend.protocol,
        "hand": profile.name,
        "device": device,
        "samples": samples,
        "sensors": {c.motor: c.to_json() for c in sensors},
        "problems": problems,
        "ok": not problems,
    }

    def render(console: Console) -> None:
        from rich.table import Table

        what = device["kind"]
        if device["firmware"] is not None:
            what = f"{what} {device['firmware']} (protocol {device['protocol']})"
        console.print(f"{options.port}: {what} answers, configured for hand {profile.name}")
        table = Table(title=f"sensors at rest ({samples} readings)")
        for col in ("motor", "volts", "sd V", "amps", "status"):
            table.add_column(col, justify="left" if col in ("motor", "status") else "right")
        for c in sensors:
            table.add_row(c.motor, f"{c.volts:.3f}", f"{c.sd_v:.4f}", f"{c.amps:+.2f}", c.status)
        console.print(table)
        for line in problems:
            console.print(f"[yellow]problem:[/] {line}")
        console.print(
            "ok: every sensor and pad reads as a live, idle one" if not problems else
            f"{len(problems)} problem(s): fix the wiring before `calibrate current`"
        )  # fmt: skip

    output.result(data, render)
    if problems:
        raise typer.Exit(1)  # as a check: a script stops here (bad input stays exit 2)


def _check_samples(samples: int) -> None:
    """``--samples`` within MIN_SAMPLES..MAX_SAMPLES, checked before the port opens."""
    if not MIN_SAMPLES <= samples <= MAX_SAMPLES:
        raise HandctlError(
            f"--samples {samples} must be within {MIN_SAMPLES}..{MAX_SAMPLES} (readings)"
        )


MIN_SAMPLES = 5
"""Readings per state ``calibrate current`` needs at least (its mean and spread)."""
MAX_SAMPLES = 5000
"""And at most: 100 s per state at 50 Hz (100 000 000 was days of holding the hand)."""


@app.command("current")
def current(
    hand_id: HandIdOpt,
    port: PortOpt = None,
    hand: HandOpt = "H2",
    protocol: ProtocolOpt = "firmware",
    baud: BaudOpt = 115200,
    samples: Annotated[
        int, typer.Option(help="Readings averaged per state, 5..5000 (one per control cycle).")
    ] = 50,
    known_current: Annotated[
        list[str] | None,
        typer.Option(
            "--known-current",
            metavar="A|MOTOR=A",
            help="Fit the sensor gains from a current measured with a meter: A is what one "
            "idle powered servo draws (a motor of N ganged servos, servos = N in the "
            "profile, takes N x A: its sensor carries their sum); MOTOR=A is the current "
            "through that motor's sensor (a gang's total), for a motor that differs "
            "(repeatable). A bare number is amperes; 0.7A and 700mA are taken too. "
            "Default: the datasheet gain (the profile's sensor model).",
        ),
    ] = None,
    out: OutOpt = None,
    fresh: FreshOpt = False,
    json_out: JsonOpt = False,
) -> None:
    """Zero offset (servos unpowered) and no-load current (servos idle) of every sensor."""
    from handctl.calibration.procedures import measure_current, parse_known_currents

    output = Output(json_out)
    _check_samples(samples)
    options = _serial_options("current", port, protocol, baud)
    profile = load_hand(hand)
    every_a, motor_a = parse_known_currents(known_current or [], profile)
    cal, path = _open_file(profile, hand_id, out, fresh, moves="current")
    from handctl.calibration.model import Calibration

    # The hand is held open at the pulses the file's servo maps give (a mirrored servo's
    # open is its long pulse): the standard map drove a mirrored thumb servo, unsensed and so
    # with no cut-off, to its closed side and against its stop. The sensors are read raw,
    # so the backend takes the profile's current model, not an earlier (maybe wrong) one.
    servo_only = Calibration.blank(profile, hand_id)
    servo_only.servo.update(cal.servo)
    backend = _serial_hand(profile, options, calibration=servo_only)
    backend.open()
    try:
        measured = measure_current(
            backend,
            samples=samples,
            known_current_a=every_a,
            known_motor_a=motor_a,
            warn=output.warn,
        )
    except OSError as exc:
        raise HandctlError(f"lost the hand during calibration: {exc}; nothing written") from None
    finally:
        backend.close()
    data = _save(cal, path, "current", measured)
    rows = [
        (
            name,
            f"{c.zero_v:.4f}",
            f"{c.sensitivity_v_per_a:.4f}",
            f"{c.no_load_current_a:.3f}",
            f"{c.torque_lbin_per_a:g}",
        )
        for name, c in measured.items()
    ]
    output.result(
        data,
        _table_render(
            f"current sensors of {hand_id} ({profile.name})",
            ("motor", "zero V", "V/A", "no-load A", "lb-in/A"),
            rows,
            path,
            numeric=True,
        ),
    )


@app.command("thresholds")
def thresholds(
    hand_id: HandIdOpt,
    hand: HandOpt = "H2",
    db: Annotated[str | None, typer.Option("--db", help="Grasp store (default: yours).")] = None,
    out: OutOpt = None,
    fresh: FreshOpt = False,
    include_simulated: Annotated[
        bool,
        typer.Option(
            "--include-simulated",
            help="Take grasps the simulated hand or `handctl emulate` taught (backends sim, "
            "serial-emulated) too; by default they are left out, their torques being the "
            "model's, not this hand's.",
        ),
    ] = False,
    json_out: JsonOpt = False,
) -> None:
    """Per finger: mean and spread of the final torque over taught grasps (Table 5.1).

    Grasps taught on the simulated hand or an emulator are left out unless
    --include-simulated; grasps that do not say which backend taught them (stored by an older
    handctl) are taken, and counted.
    """
    from handctl.calibration.procedures import threshold_summary

    output = Output(json_out)
    profile = load_hand(hand)
    cal, path = _open_file(profile, hand_id, out, fresh)
    summary = threshold_summary(profile, db, include_simulated=include_simulated)
    stats = summary.stats
    # The section is this run's statistics over the store, whole: a motor an earlier run
    # had statistics for, and that too few grasps now take (grasps deleted, simulated ones
    # left out this time), was kept with its old numbers as if measured now.
    dropped = {name: st for name, st in cal.thresholds.items() if name not in stats}
    cal.thresholds.clear()
    data = _save(cal, path, "thresholds", stats)
    data["grasps"] = summary.to_json()
    data["dropped"] = sorted(dropped)
    for name, st in dropped.items():
        output.warn(
            f"motor {name}: fewer than {summary.min_grasps} grasps in the store now take it "
            "(grasps deleted, or simulated ones left out), so its earlier thresholds (mean "
            f"{st.mean_lbin:g} lb-in over {st.n} grasps) were dropped from {path}"
        )
    rows = [
        (
            name,
            f"{st.mean_lbin:.2f}",
            f"{st.sd_lbin:.2f}",
            str(st.n),
            f"{profile.motor(name).threshold_lbin:g}",
        )
        for name, st in stats.items()
    ]
    output.result(
        data,
        _table_render(
            f"torque for a secure grasp, {hand_id} ({profile.name}), lb-in",
            ("motor", "mean", "spread (sd)", "grasps", "profile threshold"),
            rows,
            path,
            numeric=True,
            notes=_threshold_sources(summary),
        ),
    )


def _threshold_sources(summary: ThresholdSummary) -> list[str]:
    """How many grasps the thresholds came from, and which were left out: a line each."""
    used = f"from {summary.grasps} grasp(s)"
    if summary.unknown_backend:
        used += f", {summary.unknown_backend} of them on an unknown backend (stored or imported"
        used += " without one)"
    lines = [used]
    if summary.simulated:
        lines.append(
            f"{summary.simulated} simulated grasp(s) included"
            if summary.include_simulated
            else f"{summary.simulated} simulated grasp(s) left out (--include-simulated takes them)"
        )
    return lines


@app.command("servo")
def servo(
    hand_id: HandIdOpt,
    hand: HandOpt = "H2",
    pulse_range: Annotated[
        list[str] | None,
        typer.Option(
            "--range",
            help="MOTOR=US_AT_MIN:US_AT_MAX: the pulse widths (us, 500..2500, 20 or more apart) "
            "that put the "
            "motor at its profile min and max angles, found by jogging it (repeatable); the "
            "larger first for a servo mounted mirrored. Others: the "
            "range an earlier run recorded, or the standard 180 degree map.",
        ),
    ] = None,
    out: OutOpt = None,
    fresh: FreshOpt = False,
    json_out: JsonOpt = False,
) -> None:
    """Record each servo's pulse range (pulse width at its open and closed limits)."""
    from handctl.calibration.procedures import parse_ranges

    output = Output(json_out)
    profile = load_hand(hand)
    measured = parse_ranges(pulse_range or [], profile)
    cal, path = _open_file(profile, hand_id, out, fresh)
    output.result(*_write_servo(profile, hand_id, cal, path, measured))


def _write_servo(
    profile: HandProfile,
    hand_id: str,
    cal: Calibration,
    path: Path,
    measured: dict[str, tuple[float, float]],
) -> tuple[dict[str, Any], Callable[[Console], None]]:
    """Write the ``servo`` section with the ``measured`` ranges ((us at min_deg, us at
    max_deg) per motor); its JSON and its table."""
    from handctl.calibration.procedures import servo_ranges

    standard = servo_ranges(profile, {})
    # Servos are jogged one at a time: a range an earlier run recorded is kept (--fresh
    # starts over), and the table says which ranges are whose.
    ranges = servo_ranges(profile, measured, kept=cal.servo)
    source = {
        name: "measured"
        if name in measured
        else ("kept" if ranges[name] != standard[name] else "standard map")
        for name in ranges
    }
    data = _save(cal, path, "servo", ranges)
    rows = [
        (
            name,
            f"{r.deg_lo:g}",
            f"{r.us_lo:g}",
            f"{r.deg_hi:g}",
            f"{r.us_hi:g}",
            source[name],
        )
        for name, r in ranges.items()
    ]
    return data, _table_render(
        f"servo pulse ranges of {hand_id} ({profile.name})",
        ("motor", "min°", "us", "max°", "us", "source"),
        rows,
        path,
        numeric=False,
    )


@app.command("jog")
def jog(
    hand_id: HandIdOpt,
    port: PortOpt = None,
    hand: HandOpt = "H2",
    motor: Annotated[
        str | None,
        typer.Option(
            "--motor",
            help="Motors to jog, in order, e.g. I,M (any case). Default: every motor.",
        ),
    ] = None,
    step_us: Annotated[
        float, typer.Option("--step-us", help="Pulse step of a bare + or - (us), 1..200.")
    ] = 10.0,
    protocol: ProtocolOpt = "firmware",
    baud: BaudOpt = 115200,
    out: OutOpt = None,
    fresh: FreshOpt = False,
    json_out: JsonOpt = False,
) -> None:
    """Find each servo's pulse widths at its open and closed limits by jogging it, and record
    them (as `calibrate servo --range` does).

    One typed line per step (a script may pipe them): `+`/`-` move one --step-us, `+N`/`-N`
    N us, `N` goes to N us; `open` / `closed` mark the pulse the finger is at as its open
    (min angle) or closed (max angle) limit; `next`, `reset`, `write` (save and end), `quit`
    (end, write nothing; Ctrl-C too, exit status 130).
    The motors jogged may go past the profile's range, as far as 500..2500 us; the torque
    cut-off and stall release stay on. Nothing is written before `write`.
    """
    import sys

    from handctl.calibration.jog import JogSession, stdin_lines

    output = Output(json_out)
    options = _serial_options("jog", port, protocol, baud)
    if not (1.0 <= step_us <= 200.0):
        raise HandctlError(f"--step-us {step_us:g}: allowed 1..200 us")
    profile = load_hand(hand)
    by_upper = {n.upper(): n for n in profile.motor_names}
    motors: list[str] = []
    # Only an absent --motor means every motor: an empty one is a bad value, not a wider jog.
    for given in (",".join(profile.motor_names) if motor is None else motor).split(","):
        name = by_upper.get(given.strip().upper())
        if name is None:
            raise HandctlError(
                f"--motor {given.strip()!r}: hand {profile.name} has motors "
                f"{', '.join(profile.motor_names)}"
            )
        if name not in motors:
            motors.append(name)
    if sys.stdin is None:
        # Closed (`<&-`, a service): the session's reader thread died on it in a traceback
        # and the session ended as if the script had, after the hand was opened.
        raise HandctlError(
            "calibrate jog reads its lines from stdin, and stdin is closed: run it at a "
            "terminal, or pipe the lines to it"
        )
    cal, path = _open_file(profile, hand_id, out, fresh, moves="jog")
    backend = _serial_hand(profile, options, calibration=cal, jog_motors=motors)

    def say(message: str) -> None:
        output.err.print(message, markup=False)

    backend.open()
    try:
        session = JogSession(backend, motors, step_us=step_us, say=say)
        result = session.run(stdin_lines(sys.stdin))
    except OSError as exc:
        raise HandctlError(f"lost the hand while jogging: {exc}; nothing written") from None
    finally:
        backend.close()
    marked = {name: dict(sorted(m.items())) for name, m in result.marks.items()}
    if result.reason == "interrupted":
        # An abort, as Ctrl-C is elsewhere in handctl: the shell's status for SIGINT.
        say(f"interrupted: nothing written to {path}")
        raise typer.Exit(130)
    if not result.write:
        say(f"session ended ({result.reason}): nothing written to {path}")
        output.result(
            {"file": str(path), "hand_id": hand_id, "written": False, "marked": marked},
            lambda console: None,
        )
        return
    data, render = _write_servo(profile, hand_id, cal, path, result.complete())
    data.update(written=True, marked=marked)
    output.result(data, render)
