"""``handctl grasp``: one grasp of one object on a hand, with the hold test.

Every input is checked before the simulator starts (hand, backend, controller, object and
sizes, height, angles, output paths), so a bad value costs one line and no simulation.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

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
    check_controller,
    load_hand,
    parse_angles,
    resolve_request,
)
from handctl.cli.output import Output
from handctl.errors import HandctlError

if TYPE_CHECKING:
    from rich.console import Console

    from handctl.control.plan import GraspResult
    from handctl.profile import HandProfile


MAX_HOLD_S = 60.0
"""Longest hold test (s) ``--hold`` takes: as a batch plan's ``hold_s`` (docs/batch.md)."""


def grasp(
    hand: Annotated[
        str | None,
        typer.Option(
            "--hand",
            help="Hand profile: a built-in name (H1, H2) or a .toml path. Default: the "
            "--model's hand if it is built-in, else H2.",
        ),
    ] = None,
    backend: Annotated[
        str, typer.Option(help="Hand backend: sim, or any installed (handctl plugins list).")
    ] = "sim",
    port: PortOpt = None,
    protocol: ProtocolOpt = "firmware",
    baud: BaudOpt = 115200,
    calibration: CalibrationOpt = None,
    pace: PaceOpt = "realtime",
    crc: CrcOpt = False,
    backend_option: BackendOptionOpt = None,
    object_id: ObjectOpt = None,
    shape: ShapeOpt = None,
    diameter: DiameterOpt = None,
    length: LengthOpt = None,
    mesh: MeshOpt = None,
    mass: MassOpt = None,
    friction: FrictionOpt = None,
    height: HeightOpt = DEFAULT_HEIGHT,
    angles: Annotated[
        str | None,
        typer.Option(
            help="Targets as MOTOR=DEGREES pairs, e.g. 'I=40,M=60,T1=120'; unlisted motors "
            "stay open. Default: the simulated operator's taught pattern for this object."
        ),
    ] = None,
    model: Annotated[
        str | None,
        typer.Option(help="Stage-1 targets from a trained grasp network (handctl train --out)."),
    ] = None,
    pattern: Annotated[
        str | None,
        typer.Option(
            help="Stage-1 targets from a taught pattern: 'taught' (the nearest stored grasp, "
            "see --db) or 'operator' (the simulated operator teaches this object now; the "
            "default when no --angles or --model is given)."
        ),
    ] = None,
    db: Annotated[
        str | None, typer.Option("--db", help="Grasp store for --pattern taught.")
    ] = None,
    controller: Annotated[
        str,
        typer.Option(
            help="event (two-stage, torque-stopped), event-mass (event with each threshold "
            "scaled by the object's mass, see --mass) or open-loop."
        ),
    ] = "event",
    seed: SeedOpt = 0,
    hold: Annotated[
        float,
        typer.Option(help="Hold test after release (s), 0..60; 0: none (the grasp is not scored)."),
    ] = 2.0,
    shake: Annotated[
        bool, typer.Option("--shake", help="Also shake: gravity from several directions.")
    ] = False,
    gui: GuiOpt = False,
    json_out: JsonOpt = False,
    snapshot: Annotated[
        str | None, typer.Option(help="Write an offscreen render of the final grasp (.png).")
    ] = None,
    snapshot_framing: Annotated[
        str | None,
        typer.Option(
            "--snapshot-framing",
            help="How --snapshot is framed: auto (zoomed to fit this grasp's hand and "
            "object; the default) or fixed (one camera for the hand, at one scale for every "
            "object, as the batch report's tiles are).",
        ),
    ] = None,
    trace: Annotated[
        str | None,
        typer.Option(help="Write angle and torque against time: .png plot or .csv table."),
    ] = None,
    torque_unit: Annotated[
        str, typer.Option("--torque-unit", help="Torque unit shown: nm (N*m) or lbin (lb-in).")
    ] = "nm",
) -> None:
    """Grasp an object with a hand (the simulated one by default) and run the hold test.

    The object is a catalog id (--object C22), a shape with sizes (--shape cylinder
    --diameter 2.9in --length 4.91in) or an OBJ mesh (--mesh apple.obj). Sizes take in, mm,
    cm or m (bare numbers are inches); --mass takes g or kg (bare numbers are kg).
    """
    from handctl.control.plan import GraspPlan
    from handctl.outfiles import check_output_path
    from handctl.plots import check_trace_path, parse_torque_unit

    out = Output(json_out)
    if hand is None:
        # A model names its hand: an H1 model with the H2 default was refused, though
        # predict takes the model's hand by itself.
        hand = "H2" if model is None else _model_hand(model)
    profile = load_hand(hand)
    backend = check_backend(backend)
    options = backend_options(
        backend,
        seed=seed,
        gui=gui,
        port=port,
        protocol=protocol,
        baud=baud,
        calibration=calibration,
        pace=pace,
        crc=crc,
        settings=backend_option,
    )
    controller = check_controller(controller)
    unit = parse_torque_unit(torque_unit)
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
    chosen = [
        name for name, v in (("--angles", angles), ("--model", model), ("--pattern", pattern)) if v
    ]
    if len(chosen) > 1:
        raise HandctlError(f"give one source of targets, not {' and '.join(chosen)}")
    if pattern is not None:
        # Any case, as hand names, object ids and motors are; the lower-case name from here.
        if pattern.strip().lower() not in ("taught", "operator"):
            raise HandctlError(f"--pattern {pattern!r}: allowed taught or operator")
        pattern = pattern.strip().lower()
    if db is not None and pattern != "taught":
        # Only --pattern taught reads a store: a --db beside another source was ignored.
        used = chosen[0] if chosen else "the default --pattern operator"
        if pattern == "operator":
            used = "--pattern operator"
        raise HandctlError(
            f"--db {db!r} is read only by --pattern taught (the nearest stored grasp); "
            f"{used} does not use a grasp store"
        )
    targets = None
    source = "angles"
    active = None
    if angles is not None:
        targets = parse_angles(angles, profile)
        targets = dict(GraspPlan.from_targets(profile, targets).targets)
    elif model is not None:
        from handctl.learn.predictor import Predictor  # torch, only to read the file

        predictor = Predictor.load(model, profile)
        prediction = predictor.predict(request.spec, request.height_in)
        targets, source, active = dict(prediction.angles), prediction.source, prediction.active
        note = predictor.extrapolation_note(
            prediction, f"{request.spec.id} at {request.height_in:g} in"
        )
        if note is not None:
            out.warn(note)
    elif pattern == "taught":
        from handctl.learn.taught import nearest_taught

        record = nearest_taught(profile, request.spec, request.height_in, db=db)
        targets = dict(GraspPlan.from_targets(profile, record.angles).targets)
        source = f"taught #{record.id} ({record.object_id} at {record.height_in:g} in)"
    if not math.isfinite(hold) or hold < 0:
        raise HandctlError(f"--hold {hold:g} must be a duration of 0 s or more")
    if hold > MAX_HOLD_S:
        # The hold test runs as long as asked while the object stays: --hold 1e6 (or a
        # duration typed in ms) simulated for days without a word.
        raise HandctlError(f"--hold {hold:g} s: allowed 0 to {MAX_HOLD_S:g} s")
    if shake and hold == 0:
        # The shake is part of the hold test: with none, --shake did nothing, without a word.
        raise HandctlError("--shake is part of the hold test; give --hold above 0 s with it")
    snapshot_path = (
        None if snapshot is None else check_output_path(snapshot, (".png",), what="--snapshot")
    )
    from handctl.hardware.sim.snapshot import parse_framing

    # None only is the default: an empty value is a bad one, named as such.
    framing = parse_framing("auto" if snapshot_framing is None else snapshot_framing)
    if snapshot_framing is not None and snapshot is None:
        raise HandctlError(f"--snapshot-framing {snapshot_framing} needs --snapshot FILE.png")
    trace_path = None if trace is None else check_trace_path(trace)
    if (
        snapshot_path is not None
        and trace_path is not None
        and snapshot_path.resolve() == trace_path.resolve()
    ):
        # The trace was written over the snapshot, and both were said to be written.
        raise HandctlError(
            f"--snapshot and --trace name one file {str(snapshot_path)!r}; give each its own"
        )

    spec = request.spec
    if spec.shape == "mesh" and spec.mesh_path is not None and (diameter is None or length is None):
        # A size not given comes from the mesh's bounding box: say what it came to, once
        # every input is good (bad input stays one line).
        from handctl.objects import format_length

        def size(name: str, metres: float, given: str | None) -> str:
            how = "as given" if given is not None else "from its bounding box"
            return f"{name} {format_length(metres, 'mm')} ({format_length(metres)}) {how}"

        out.note(
            f"mesh {spec.mesh_path.name}: {size('D_o', spec.diameter_m, diameter)}, "
            f"{size('L_o', spec.length_m, length)} (OBJ coordinates read as metres)"
        )

    from handctl import session  # imports the simulator: only once the inputs are good

    with out.progress(f"grasping {request.spec.id}") as progress:
        result = session.grasp(
            profile,
            request.spec,
            request.height_in,
            targets=targets,
            controller=controller,
            seed=seed,
            hold_s=hold,
            shake=shake,
            gui=gui,
            snapshot=snapshot_path,
            snapshot_framing=framing,
            friction=request.spec.friction,
            mass_kg=request.spec.mass_kg,
            progress=progress,
            source=source,
            active=active,
            backend=backend,
            backend_options=options,
        )
    if trace_path is not None:
        from handctl.plots import controller_thresholds_nm, write_trace

        # The thresholds this grasp's controller stopped at: event-mass scales them with the
        # mass (as the session gave it), and the profile's lines sat below its X markers.
        mass_kg = profile.scene.mass_kg(request.spec.mass_kg)
        thresholds = controller_thresholds_nm(profile, result.controller, mass_kg)
        write_trace(result, profile, trace_path, torque_unit=unit, thresholds_nm=thresholds)
    out.result(result.to_json(), lambda console: render_result(console, result, profile, unit))
    if trace_path is not None:
        out.note(f"trace written to {trace_path}")
    if snapshot_path is not None and Path(snapshot_path).exists():
        out.note(f"snapshot written to {snapshot_path}")
    if result.error is not None and result.error.startswith("lost the hand"):
        # The result (with its error) is printed above; the lost link is still a failure.
        raise HandctlError(result.error)


def _num(value: float | None, fmt: str = ".3f") -> str:
    return "-" if value is None else format(value, fmt)


def render_result(console: Console, result: GraspResult, profile: HandProfile, unit: str) -> None:
    """The per-motor table and the verdict line (torques in ``unit``, angles in degrees)."""
    from rich.table import Table

    from handctl.plots import TORQUE_UNITS

    label, factor = TORQUE_UNITS[unit]

    def tq(x: float | None) -> str:
        return _num(None if x is None else x * factor)

    table = Table(
        title=(
            f"{result.hand} {result.controller} grasp of {result.object} at H = "
            f"{result.height_in:g} in (targets: {result.plan.source})"
        ),
        title_justify="left",
    )
    table.add_column("motor", style="bold")
    table.add_column("target°", justify="right")
    table.add_column("final°", justify="right")
    table.add_column(f"torque / thr {label}", justify="right")
    table.add_column("peak", justify="right")
    table.add_column("contact")
    table.add_column("under")
    table.add_column("stopped by")
    motors = profile.motor_map
    for name, m in result.motors.items():
        threshold = motors[name].threshold_nm if name in motors else None
        torque = tq(m.torque_nm) if threshold is None else f"{tq(m.torque_nm)} / {tq(threshold)}"
        contact = {True: "yes", False: "no", None: "-"}[m.contact]
        stopped: str = m.stopped_by or "-"
        if m.faulty_activation:
            stopped = f"[magenta]{stopped} (faulty, reopened)[/]"
        table.add_row(
            name,
            f"{m.target_deg:.1f}",
            f"{m.final_deg:.1f}",
            torque,
            tq(m.peak_torque_nm),
            contact,
            "[red]YES[/]" if m.undergrasp else "" if m.active else "inactive",
            stopped,
        )
    console.print(table)
    hold = result.hold
    if result.error:
        console.print(f"[bold red]FAILED[/]: {result.error}")
    elif hold is None:
        console.print("[yellow]NOT TESTED[/]: no hold test was run")
    else:
        if not hold.held:
            word = "[bold red]DROPPED[/]"
        elif hold.firm:
            word = "[bold green]HELD[/] firmly"
        else:
            word = "[bold green]HELD[/], shifted before it came to rest"
        extra = f", shake test {len(hold.shake)} directions" if hold.shake else ""
        console.print(
            f"{word}: moved up to {hold.displacement_mm:.1f} mm (firm within "
            f"{hold.tolerance_mm:g} mm) over a {hold.hold_s:g} s hold{extra}"
        )
    if result.undergrasps:
        console.print(f"undergrasp (active, no contact): {', '.join(result.undergrasps)}")
    if result.faulty_activations:
        console.print(
            f"faulty activation (closed to its limit, touched nothing): "
            f"{', '.join(result.faulty_activations)}"
        )


def _model_hand(model_path: str) -> str:
    """The built-in hand a model file was trained for (reads the file: imports torch)."""
    from handctl.learn.network import load_model
    from handctl.profile import builtin_profiles

    model = load_model(model_path)
    builtins = builtin_profiles()
    if model.hand not in builtins:
        raise HandctlError(
            f"model {model.name} ({model_path!r}) was trained for hand {model.hand}, which is "
            f"not a built-in profile ({', '.join(builtins)}): give its profile file with --hand"
        )
    return model.hand
