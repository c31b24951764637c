"""``handctl profile``: list, show, validate and export hand profiles."""

from __future__ import annotations

import sys
from typing import TYPE_CHECKING, Annotated, Any

import typer
from rich.markup import escape

from handctl.cli.common import JsonOpt, load_hand
from handctl.cli.output import Output

if TYPE_CHECKING:
    from rich.console import Console

    from handctl.profile import HandProfile

app = typer.Typer(help="Hand profiles: list, show, validate, export URDF.", no_args_is_help=True)

NameOrPath = Annotated[str, typer.Argument(help="A built-in profile name (H2) or a .toml path.")]
URDF_SUFFIXES = (".urdf", ".xml")


def _drive(motor: Any) -> dict[str, Any]:
    if motor.tendon is not None:
        return {"kind": "tendon", "joints": list(motor.tendon.joints)}
    return {"kind": "direct", "joints": list(motor.direct.joints), "ratios": motor.direct.ratios}


def profile_summary(profile: HandProfile) -> dict[str, Any]:
    """The ``profile show --json`` document (angles deg, thresholds lb-in and N*m, times s)."""
    motors = []
    for m in profile.motors:
        motors.append(
            {
                "name": m.name,
                "finger": m.finger,
                "servo": m.servo,
                "servos": m.servos,
                "min_deg": m.min_deg,
                "max_deg": m.max_deg,
                "open_deg": m.rest_deg,
                "sensor": m.sensor,
                "threshold_lbin": m.threshold_lbin,
                "threshold_nm": None if m.threshold_nm is None else round(m.threshold_nm, 5),
                "start_s": profile.schedule.start_s[m.name],
                "drive": _drive(m),
            }
        )
    return {
        "name": profile.name,
        "description": profile.description,
        "path": None if profile.source_path is None else str(profile.source_path),
        "digest": profile.digest,
        "hardware_digest": profile.hardware_digest,
        "dimensions": profile.dimensions.model_dump(mode="json"),
        "motors": motors,
        "sensors": {k: v.model_dump(mode="json") for k, v in profile.sensors.items()},
        "servos": {k: v.model_dump(mode="json") for k, v in profile.servos.items()},
        "schedule": {"t_f_s": profile.schedule.t_f_s, "start_s": dict(profile.schedule.start_s)},
        "control": profile.control.model_dump(mode="json"),
        "urdf": None if profile.urdf is None else profile.urdf.model_dump(mode="json"),
    }


@app.command("list")
def list_profiles(json_out: JsonOpt = False) -> None:
    """List the built-in hand profiles."""
    from handctl.profile import builtin_profiles, load_profile_file

    rows: list[dict[str, Any]] = []
    for name, path in builtin_profiles().items():
        p = load_profile_file(path)
        rows.append(
            {
                "name": name,
                "motors": p.motor_names,
                "description": p.description,
                # The file itself, as `profile show` names it (the shipped folder of built-ins
                # may be a link to the repository's profiles/).
                "path": str(p.source_path or path),
            }
        )

    def render(console: Console) -> None:
        from rich.table import Table

        table = Table(title="Built-in hand profiles", title_justify="left")
        table.add_column("name", style="bold")
        table.add_column("motors")
        table.add_column("description")
        for r in rows:
            table.add_row(
                escape(r["name"]), escape(" ".join(r["motors"])), escape(r["description"])
            )
        console.print(table)
        console.print("Show one with `handctl profile show NAME`; any .toml path works too.")

    Output(json_out).result({"profiles": rows}, render)


@app.command("show")
def show(name_or_path: NameOrPath, json_out: JsonOpt = False) -> None:
    """Show a profile: motors and limits, sensors, thresholds, schedule."""
    profile = load_hand(name_or_path)
    data = profile_summary(profile)

    def render(console: Console) -> None:
        from rich.table import Table

        d = profile.dimensions
        console.print(f"[bold]{escape(profile.name)}[/]: {escape(profile.description)}")
        console.print(
            f"file {escape(str(data['path']))}  digest {profile.digest[:12]}  "
            f"hardware digest {profile.hardware_digest[:12]} (calibration files)"
        )
        console.print(
            f"D_h {d.D_h_in:g} in, L_h {d.L_h_in:g} in, smallest diameter "
            f"{d.min_diameter_mm:g} mm, heights 0 < H <= {d.max_height_in:g} in"
        )
        table = Table(title="Motors", title_justify="left")
        for col in ("motor", "finger", "drive", "servo", "limits deg", "open", "sensor"):
            table.add_column(col)
        table.add_column("threshold lb-in", justify="right")
        table.add_column("N*m", justify="right")
        table.add_column("start s", justify="right")
        for m in data["motors"]:
            thr = m["threshold_lbin"]
            table.add_row(
                escape(m["name"]),
                escape(m["finger"]),
                escape(f"{m['drive']['kind']} {','.join(m['drive']['joints'])}"),
                escape(m["servo"] + (f" x{m['servos']}" if m["servos"] > 1 else "")),
                f"{m['min_deg']:g}..{m['max_deg']:g}",
                f"{m['open_deg']:g}",
                escape(m["sensor"] or "-"),
                "-" if thr is None else f"{thr:.2f}",
                "-" if thr is None else f"{m['threshold_nm']:.4f}",
                f"{m['start_s']:g}",
            )
        console.print(table)
        if profile.sensors:
            sensors = Table(title="Current sensors", title_justify="left")
            for col in ("name", "model", "V/A", "zero V", "noise Vpp", "ADC bits"):
                sensors.add_column(col)
            for name, s in profile.sensors.items():
                sensors.add_row(
                    escape(name),
                    escape(s.model),
                    f"{s.sensitivity_v_per_a:g}",
                    f"{s.zero_v:g}",
                    f"{s.noise_vpp_v:g}",
                    str(s.adc_bits),
                )
            console.print(sensors)
        c = profile.control
        console.print(
            f"Schedule: cubic t_f = {profile.schedule.t_f_s:g} s; control {c.rate_hz:g} Hz, "
            f"physics {c.physics_hz:g} Hz, stage-2 step {c.stage2_step_deg:g} deg"
        )

    Output(json_out).result(data, render)


@app.command("validate")
def validate(
    path: Annotated[str, typer.Argument(help="Profile .toml to check (or a built-in name).")],
    json_out: JsonOpt = False,
) -> None:
    """Check a profile file; prints its digest, or one line naming the bad key (exit 2)."""
    profile = load_hand(path)
    out = Output(json_out)
    warnings = profile.warnings()
    data = {
        "ok": True,
        "name": profile.name,
        "path": None if profile.source_path is None else str(profile.source_path),
        "motors": profile.motor_names,
        "digest": profile.digest,
        "hardware_digest": profile.hardware_digest,
        "warnings": warnings,
    }
    for line in warnings:
        out.warn(line)

    def render(console: Console) -> None:
        console.print(
            f"[green]ok[/] {escape(str(data['path']))}: hand {escape(profile.name)}, "
            f"{len(profile.motors)} motors, digest {profile.digest}",
            soft_wrap=True,  # one line whatever the path's length: scripts read the digest
        )

    out.result(data, render)


@app.command("urdf")
def urdf(
    name_or_path: NameOrPath,
    output: Annotated[
        str | None,
        typer.Option("--output", "-o", help="Write to this .urdf file (default: stdout)."),
    ] = None,
    json_out: JsonOpt = False,
) -> None:
    """Export the hand as standard URDF (coupled joints as mimic tags).

    With --json: {"hand", "output" (the file, or null), "links", "joints", "mimic_joints",
    "urdf" (the document, when no --output is given)}."""
    import xml.etree.ElementTree as ET

    from handctl.outfiles import check_output_path, write_text_atomic

    profile = load_hand(name_or_path)
    if output is not None:
        check_output_path(output, URDF_SUFFIXES, what="--output")
    from handctl.hardware.sim.urdf import build_urdf

    text = build_urdf(profile, export=True)
    text = text if text.endswith("\n") else text + "\n"
    if output is None and not json_out:
        from handctl.cli.output import writing_stdout

        with writing_stdout():
            sys.stdout.write(text)
        return
    root = None
    if json_out:
        # Read before --output is written: the file was written, then refused as no XML.
        try:
            root = ET.fromstring(text)
        except ET.ParseError as exc:
            # Only a profile's own [urdf] file can be malformed: handctl writes well-formed XML.
            from handctl.errors import ProfileError
            from handctl.hardware.sim.urdf import urdf_path

            where = urdf_path(profile) if profile.urdf is not None else f"URDF of {profile.name}"
            raise ProfileError(f"{where}: not well-formed XML: {exc}") from None
    if output is not None:
        write_text_atomic(output, text)
    if root is None:
        Output(False).note(escape(f"wrote {output} (URDF of {profile.name})"))
        return
    data = {
        "hand": profile.name,
        "output": output,
        "links": len(root.findall("link")),
        "joints": len(root.findall("joint")),
        "mimic_joints": len(root.findall("joint/mimic")),
    }
    if output is None:
        data["urdf"] = text
    Output(True).result(data, lambda console: None)
