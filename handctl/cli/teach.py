"""``handctl teach``: record a secure-grip pattern for an object at a height.

``--auto`` runs the simulated operator (the source's teaching procedure: close the fingers in
the schedule's order, each until its torque threshold). Interactive modalities (keyboard,
glove, voice) come as plugins.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Annotated

import typer

from handctl.cli.common import (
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
    SeedOpt,
    ShapeOpt,
    load_hand,
    resolve_request,
)
from handctl.cli.output import Output
from handctl.errors import HandctlError

if TYPE_CHECKING:
    from rich.console import Console


def teach(
    auto: Annotated[
        bool, typer.Option("--auto", help="Let the simulated operator find the pattern.")
    ] = False,
    hand: HandOpt = "H2",
    object_id: ObjectOpt = None,
    shape: ShapeOpt = None,
    diameter: DiameterOpt = None,
    length: LengthOpt = None,
    mesh: MeshOpt = None,
    mass: MassOpt = None,
    friction: FrictionOpt = None,
    height: HeightOpt = "2.5",
    seed: SeedOpt = 0,
    gui: GuiOpt = False,
    json_out: JsonOpt = False,
) -> None:
    """Find the secure-grip pattern (motor angles) for an object at a height."""
    if not auto:
        raise HandctlError(
            "interactive teaching (keyboard, glove, voice) comes as modality plugins in a later "
            "release; use --auto for the simulated operator"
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

    from handctl import session  # imports the simulator: only once the inputs are good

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

    out.result(data, render)
