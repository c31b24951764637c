"""``handctl teach``: record a secure-grip pattern for an object at a height.

``--auto`` runs the simulated operator (the source's teaching procedure: close the fingers in
the schedule's order, each until its torque threshold). ``--modality NAME`` runs an input
modality plugin (``handctl.modalities`` entry points: keyboard, voice, glove, or a third
party's) on any backend, through :func:`handctl.modality.run_modality`.
"""

from __future__ import annotations

import contextlib
import json
import os
import sys
from collections.abc import Callable
from typing import TYPE_CHECKING, Annotated, Any

import typer

from handctl.cli.common import (
    DEFAULT_HEIGHT,
    BackendOptionOpt,
    BaudOpt,
    CalibrationOpt,
    CrcOpt,
    DiameterOpt,
    FrictionOpt,
    GuiOpt,
    HandOpt,
    HeightOpt,
    JsonOpt,
    LengthOpt,
    MassOpt,
    MeshOpt,
    ObjectOpt,
    PaceOpt,
    PortOpt,
    ProtocolOpt,
    SeedOpt,
    ShapeOpt,
    backend_options,
    check_backend,
    load_hand,
    optional_request,
    parse_key_values,
    resolve_request,
)
from handctl.cli.output import Output
from handctl.errors import HandctlError

if TYPE_CHECKING:
    from rich.console import Console

    from handctl.cli.common import ObjectRequest
    from handctl.modality import SessionReport
    from handctl.profile import HandProfile


def teach(
    cli: typer.Context,
    auto: Annotated[
        bool, typer.Option("--auto", help="Let the simulated operator find the pattern.")
    ] = False,
    modality: Annotated[
        str | None,
        typer.Option(
            "--modality",
            help="Teach interactively with an input-modality plugin: keyboard, voice, glove, "
            "or any installed (handctl plugins list).",
        ),
    ] = None,
    hand: HandOpt = "H2",
    backend: Annotated[
        str,
        typer.Option(
            help="Hand backend: sim, or any installed (plugins list); --auto needs one that "
            "places the object itself (sim, or serial with the emulator behind it)."
        ),
    ] = "sim",
    port: PortOpt = None,
    protocol: ProtocolOpt = "firmware",
    baud: BaudOpt = 115200,
    calibration: CalibrationOpt = None,
    pace: PaceOpt = "realtime",
    crc: CrcOpt = False,
    db: Annotated[
        str | None,
        typer.Option(
            "--db", help="Grasp store the --modality session saves to (default: the user's)."
        ),
    ] = None,
    model: Annotated[
        str | None,
        typer.Option(help="Grasp network (handctl train --out) for the modality's grasp requests."),
    ] = None,
    option: Annotated[
        list[str] | None,
        typer.Option(
            "--option",
            help="KEY=VALUE setting for the modality (repeatable; `handctl plugins show NAME` "
            "lists the keys it takes).",
        ),
    ] = None,
    backend_option: BackendOptionOpt = None,
    periods: Annotated[
        int | None,
        typer.Option(help="End the --modality session after this many control periods."),
    ] = None,
    object_id: ObjectOpt = None,
    shape: ShapeOpt = None,
    diameter: DiameterOpt = None,
    length: LengthOpt = None,
    mesh: MeshOpt = None,
    mass: MassOpt = None,
    friction: FrictionOpt = None,
    height: HeightOpt = DEFAULT_HEIGHT,
    seed: SeedOpt = 0,
    gui: GuiOpt = False,
    json_out: JsonOpt = False,
) -> None:
    """Find the secure-grip pattern (motor angles) for an object at a height.

    --auto: the simulated operator closes each finger until its torque threshold.
    --modality NAME: a person teaches through an input-modality plugin (e.g. keyboard), on
    the simulated hand or a real one (--backend serial --port ...); grasps saved go to --db.
    """
    if auto and modality is not None:
        raise HandctlError("give --auto or --modality, not both")
    if modality is not None:
        _teach_with_modality(
            modality,
            cli=cli,
            hand=hand,
            backend=backend,
            port=port,
            protocol=protocol,
            baud=baud,
            calibration=calibration,
            pace=pace,
            crc=crc,
            db=db,
            model=model,
            options=option or [],
            backend_settings=backend_option or [],
            periods=periods,
            object_args={
                "object_id": object_id,
                "shape": shape,
                "diameter": diameter,
                "length": length,
                "mesh": mesh,
                "mass": mass,
                "friction": friction,
            },
            height=height,
            seed=seed,
            gui=gui,
            json_out=json_out,
        )
        return
    if not auto:
        from handctl.plugins import available

        names = ", ".join(sorted(available("modality"))) or "none installed"
        raise HandctlError(
            f"choose --auto (the simulated operator) or --modality NAME (installed: {names})"
        )
    # These options belong to a --modality session; --auto stores nothing and uses no model,
    # so taking them would let `teach --auto --db lab.sqlite` look as if it saved the grasp.
    session_only = [
        flag
        for flag, given in (
            ("--db", db is not None),
            ("--model", model is not None),
            ("--option", bool(option)),
            ("--periods", periods is not None),
        )
        if given
    ]
    if session_only:
        raise HandctlError(
            f"{', '.join(session_only)}: only for --modality sessions; --auto prints the "
            "pattern and stores nothing (to store taught grasps: handctl dataset generate "
            "--hand HAND --objects ID --heights H --db FILE)"
        )
    out = Output(json_out)
    profile = load_hand(hand)
    request = resolve_request(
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

    backend = check_backend(backend)
    # Checked whatever the backend (serial settings given to the simulated hand are refused),
    # but only a user who names another hand leaves the default path (the simulated hand).
    checked = backend_options(
        backend,
        settings=backend_option,
        seed=seed,
        gui=gui,
        port=port,
        protocol=protocol,
        baud=baud,
        calibration=calibration,
        pace=pace,
        crc=crc,
    )
    hand_options = (
        checked if backend != "sim" or port is not None or calibration is not None else None
    )

    from handctl import session  # imports the simulator: only once the inputs are good

    # A motor the operator has no torque for was left open without a word: every taught
    # pattern (and a network trained on them) then never used it.
    untaught = profile.untaught_warning()
    if untaught is not None:
        out.warn(untaught)
    with out.progress(f"teaching {request.spec.id}") as progress:
        taught = session.auto_teach(
            profile,
            request.spec,
            request.height_in,
            seed=seed,
            gui=gui,
            mass_kg=request.spec.mass_kg,
            friction=request.spec.friction,
            progress=progress,
            backend=backend,
            backend_options=hand_options,
        )
    data = taught.to_json()

    def render(console: Console) -> None:
        from rich.table import Table

        table = Table(
            title=f"{profile.name}: taught pattern for {request.spec.id} at H = "
            f"{request.height_in:g} in",
            title_justify="left",
        )
        table.add_column("motor", style="bold")
        table.add_column("angle°", justify="right")
        table.add_column("active")
        table.add_column("torque N*m", justify="right")
        for name, deg in taught.pattern.items():
            torque = taught.torques_nm.get(name)
            table.add_row(
                name,
                f"{deg:.1f}",
                "yes" if name in taught.active else "",
                "-" if torque is None else f"{torque:.3f}",
            )
        console.print(table)
        pairs = ",".join(f"{k}={v:.1f}" for k, v in taught.pattern.items())
        console.print(f"as --angles: '{pairs}'")
        # Only --json said whether the pattern held: a pattern the object fell out of (or
        # shifted in) looked as taught as any other, ready to copy into --angles.
        if taught.held:
            console.print("HELD firmly in the hold test: a secure-grip pattern")
        elif taught.held is False:
            console.print(
                "DID NOT HOLD firmly: the object fell or shifted in the hold test, so this is "
                "not a secure-grip pattern (dataset generate does not store it)"
            )

    out.result(data, render)


def _teach_with_modality(
    name: str,
    *,
    cli: typer.Context,
    hand: str,
    backend: str,
    port: str | None,
    protocol: str,
    baud: int,
    calibration: str | None,
    pace: str,
    crc: bool,
    db: str | None,
    model: str | None,
    options: list[str],
    backend_settings: list[str],
    periods: int | None,
    object_args: dict[str, str | None],
    height: str,
    seed: int,
    gui: bool,
    json_out: bool,
) -> None:
    """Run modality plugin ``name`` on an open backend until it quits (or ``periods``)."""
    from handctl.modality import ModalityContext, resolve_options, run_modality
    from handctl.plugins import modality_class, open_backend

    out = Output(json_out)
    profile = load_hand(hand)
    cls = modality_class(name)
    backend = check_backend(backend)
    # Checked against what the modality declares before the hand opens (run_modality checks
    # again; by then the values are parsed).
    settings = resolve_options(cls, parse_key_values(options, "--option"))
    if periods is not None and periods < 1:
        raise HandctlError(f"--periods {periods}: allowed a whole number of at least 1")
    hand_options = backend_options(
        backend,
        settings=backend_settings,
        seed=seed,
        gui=gui,
        port=port,
        protocol=protocol,
        baud=baud,
        calibration=calibration,
        pace=pace,
        crc=crc,
    )
    request = optional_request(profile, **object_args, height=height)
    if request is None:
        _refuse_sizes_without_object(cli)

    events: list[dict[str, Any]] = []
    held = cls.owns_terminal  # a full-screen modality: print its events after the session

    def emit(kind: str, data: Any) -> None:
        event = {"event": kind, **dict(data)}
        events.append(event)
        if not held:
            _print_event(out, event)

    predict = (
        _predictor(model, profile, lambda text: emit("warning", {"message": text}))
        if model is not None
        else None
    )
    # After the model is read: a bad --model left a new, empty store behind.
    if db is not None:
        _check_store(db)

    hand_backend = open_backend(backend, profile, hand_options)
    ctx = ModalityContext(
        profile=profile,
        backend=hand_backend,
        emit=emit,
        store_path=db,
        object=request.spec if request else None,
        height_in=request.height_in if request else None,
        options=settings,
        predict=predict,
        backend_name=backend,  # saved grasps record it: simulated torques are told apart
    )
    killed: SystemExit | None = None
    try:
        _place_object(hand_backend, request)
        report = run_modality(cls(), ctx, max_periods=periods)
    except KeyboardInterrupt:
        report = None  # Ctrl-C ends the session; what it saved is saved
    except SystemExit as exc:
        # SIGTERM, SIGHUP or SIGQUIT (Ctrl-\ typed): a full-screen modality leaves by
        # SystemExit(128 + signal) once the terminal is put back; the summary of what it
        # saved is still printed, then the killed process's status.
        report, killed = None, exc
    except HandctlError as exc:
        if not _saved_ids(events):
            raise
        raise _ended(exc, str(exc), events) from exc
    except OSError as exc:
        # Placing the object on a hand whose link broke (the emulator gone): not the
        # modality's fault. run_modality names the culprit of what fails in the session (the
        # modality, a plugin backend, or the link to the hand); anything else reaching here
        # is handctl's own bug and keeps its traceback.
        raise _ended(exc, f"lost the hand during the session: {exc}", events) from exc
    finally:
        ctx.close()
        hand_backend.close()
    data = _session_json(profile, name, backend, request, report, events)

    def render(console: Console) -> None:
        saved = data["saved"]
        # An interrupted session has no report (periods and commands are null in --json).
        ran = (
            f"{data['periods']} periods, {data['commands']} commands"
            if data["periods"] is not None
            else "interrupted"
        )
        failed = [e["reason"] for e in data["events"] if e["event"] == "save-failed"]
        console.print(
            f"{profile.name} {name} session on {backend}: {ran}, saved {len(saved)} grasp(s)"
            + (f": {', '.join(f'#{g}' for g in saved)}" if saved else "")
            + (f"; {len(failed)} save(s) failed, the last: {failed[-1]}" if failed else "")
        )

    def show() -> None:
        if held:
            for event in events:
                _print_event(out, event)
        out.result(data, render)

    if killed is None:
        show()
        return
    try:
        show()
        sys.stdout.flush()
        sys.stderr.flush()
    except OSError:
        # The terminal is gone (its window closed, SIGHUP): nothing can be shown. Both
        # streams go to /dev/null so flushing at exit cannot fail again (exit status 120).
        with contextlib.suppress(OSError):
            null = os.open(os.devnull, os.O_WRONLY)
            os.dup2(null, sys.stdout.fileno())
            os.dup2(null, sys.stderr.fileno())
    raise killed


def _refuse_sizes_without_object(cli: typer.Context) -> None:
    """A --height (or size) typed with no object to go with it was ignored, and the session
    ran with nothing to save against; refuse it before the hand opens."""
    for name in ("height", "diameter", "length", "mass", "friction"):
        source = cli.get_parameter_source(name)
        if source is not None and source.name == "COMMANDLINE":
            raise HandctlError(
                f"--{name} {cli.params[name]!r} names no object: give --object ID, or --shape "
                "or --mesh with its sizes (grasps are saved as that object at --height)"
            )


def _ended(exc: Exception, message: str, events: list[dict[str, Any]]) -> HandctlError:
    """The one-line error of a session that failed, with the grasps it had saved: a full-screen
    session holds its events until it ends, so they were never shown."""
    saved = _saved_ids(events)
    if saved:
        message += f" (saved before it: {', '.join(f'#{g}' for g in saved)})"
    error = HandctlError(message)
    error.exit_code = getattr(exc, "exit_code", HandctlError.exit_code)
    return error


def _place_object(hand_backend: Any, request: ObjectRequest | None) -> None:
    """Hang the object at its height in a hand that can place one (the simulated hand), so
    the person grasps something real; on hardware the person has placed it."""
    if request is None:
        return
    from handctl.session import places_objects

    # A serial hand has load_object, but only the emulator behind it can place anything.
    if places_objects(hand_backend):
        from handctl.units import in_to_m

        hand_backend.load_object(
            request.spec,
            in_to_m(request.height_in),
            mass_kg=request.spec.mass_kg,
            friction=request.spec.friction,
        )


def _predictor(model: str, profile: HandProfile, warn: Callable[[str], None]) -> Any:
    from handctl.learn.predictor import Predictor  # torch, only when a model is given

    return Predictor.load(model, profile).for_modality(warn)


def _check_store(db: str) -> None:
    """Check --db before the hand opens (opening a serial hand resets it): an existing store
    is opened, so a file that is no store fails now; a new one is not made here but where the
    session saves its first grasp, so a session that never starts (the hand would not open)
    leaves no empty store behind, only its directory is checked."""
    from pathlib import Path

    from handctl.learn.store import GraspStore
    from handctl.outfiles import check_output_path

    if not db.strip() or Path(db).exists():
        GraspStore(db).close()  # '' and a folder or non-store are refused in its words
    else:
        check_output_path(db, None, what="--db")


def _print_event(out: Output, event: dict[str, Any]) -> None:
    """One line per event on stderr: JSON with ``--json`` (stdout keeps the one result)."""
    if out.json_mode:
        sys.stderr.write(json.dumps(event, default=str) + "\n")
    else:
        detail = ", ".join(f"{k}={v}" for k, v in event.items() if k != "event")
        out.note(f"[bold]{event['event']}[/] {detail}")


def _session_json(
    profile: HandProfile,
    name: str,
    backend: str,
    request: ObjectRequest | None,
    report: SessionReport | None,
    events: list[dict[str, Any]],
) -> dict[str, Any]:
    body = (
        report.to_json()
        if report is not None
        else {
            "periods": None,
            "commands": None,
            "saved": _saved_ids(events),
            "grasps": [],
        }
    )
    return {
        "hand": profile.name,
        "modality": name,
        "backend": backend,
        "object": request.spec.id if request else None,
        "height_in": request.height_in if request else None,
        "interrupted": report is None,
        **body,
        "events": events,
    }


def _saved_ids(events: list[dict[str, Any]]) -> list[int]:
    """Grasps saved and not undone, from the events (an interrupted session has no report)."""
    saved: list[int] = []
    for e in events:
        if e["event"] == "saved":
            saved.append(e["id"])
        elif e["event"] == "undo" and e.get("deleted") in saved:
            saved.remove(e["deleted"])
    return saved
