"""A working test plugin: the ``probe`` and ``legacy`` modalities and the ``dryrun`` backend.

``probe`` asks one motor for an angle (options ``motor``, ``degrees``, ``periods``, declared
with their types) and, after ``periods`` control periods, says the largest and smallest
command the hand applied, then quits: a test reads that to check the safety guard clamped
the request. ``legacy`` declares no options and says back the ones it was given. ``dryrun``
draws its motors' angles as grey bands for ``grasp --snapshot``.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any, ClassVar

import typer

from handctl.hardware.base import HandBackend, HandReading, MotorReading
from handctl.modality import (
    Action,
    Modality,
    ModalityContext,
    ModalityOption,
    MotorCommand,
    Quit,
    Say,
)


class Probe(Modality):
    name = "probe"
    summary = "Test plugin: ask a motor for an angle, report what was applied."
    realtime = False  # no person in the loop: run as fast as the backend steps
    option_specs: ClassVar[dict[str, ModalityOption]] = {
        "motor": ModalityOption("the motor to ask (default: the hand's first)"),
        "degrees": ModalityOption("the angle asked for, servo degrees", type=float, default=500.0),
        "periods": ModalityOption("control periods to watch", type=int, default=60),
    }

    def start(self, ctx: ModalityContext) -> None:
        super().start(ctx)
        # Parsed by the host from what option_specs declares.
        self.motor = str(ctx.options.get("motor", ctx.profile.motors[0].name))
        self.degrees: float = ctx.options["degrees"]
        self.periods: int = ctx.options["periods"]
        self.seen: list[float] = []

    def poll(self, reading: HandReading) -> Iterable[Action]:
        self.seen.append(reading.motors[self.motor].command_deg)
        if len(self.seen) == 1:
            return [MotorCommand({self.motor: self.degrees})]
        if len(self.seen) > self.periods:
            data = {"motor": self.motor, "asked": self.degrees}
            data |= {"max_deg": max(self.seen), "min_deg": min(self.seen)}
            return [Say("probe done", data), Quit()]
        return []

    @classmethod
    def commands(cls) -> typer.Typer:
        app = typer.Typer(help="Probe plugin commands.", no_args_is_help=True)

        @app.command()
        def hello(name: str = "world") -> None:
            """Say hello (no hand needed)."""
            typer.echo(f"probe says hello to {name}")

        @app.command()
        def version() -> None:
            """Print the plugin's version."""
            typer.echo("0.3.1")

        @app.command()
        def show(file: str) -> None:
            """Print a file; a missing one raises FileNotFoundError (this plugin's own bug)."""
            with open(file) as f:
                typer.echo(f.read())

        return app


class Legacy(Modality):
    """Declares no options (as modalities written before option_specs): it gets them all,
    unchecked, as strings, and says them back."""

    name = "legacy"
    realtime = False

    def poll(self, reading: HandReading) -> Iterable[Action]:
        assert self.ctx is not None
        return [Say("options", {"options": dict(self.ctx.options)}), Quit()]


class DryRunHand(HandBackend):
    """A hand with no hardware: every command is taken as reached, and nothing loads a
    finger, so a sensed motor reads its servos' no-load current and no torque (the guard
    closes no sensed motor whose torque a backend leaves out)."""

    name = "dryrun"

    def _open(self) -> None:
        self._t = 0.0
        self._cmd: dict[str, float] = {}

    def _close(self) -> None:
        pass

    def _reset(self) -> None:
        self._t = 0.0
        self._cmd = {m.name: m.rest_deg for m in self.profile.motors}

    def _send(self, commands: Mapping[str, float]) -> None:
        self._cmd.update(commands)

    def _step(self) -> HandReading:
        self._t += self.control_period_s
        motors = {}
        for m in self.profile.motors:
            idle = self.profile.current_calibration(m.name)
            motors[m.name] = (
                MotorReading(self._cmd[m.name])
                if idle is None
                else MotorReading(
                    self._cmd[m.name], current_a=idle.no_load_current_a, torque_nm=0.0
                )
            )
        return HandReading(self._t, motors)

    def snapshot(
        self, path: Path, *, width: int = 800, height: int = 600, framing: str = "auto"
    ) -> None:
        """A ``width`` x ``height`` px grey PNG, one band per motor as bright as its angle."""
        import matplotlib.image
        import numpy as np

        angles = np.array([self._cmd[m.name] for m in self.profile.motors])
        bands = np.repeat(np.clip(angles / 180.0, 0.0, 1.0), -(-width // len(angles)))[:width]
        matplotlib.image.imsave(path, np.tile(bands, (height, 1)), cmap="gray", vmin=0, vmax=1)


def make_dryrun(profile: Any, options: Any) -> DryRunHand:
    return DryRunHand(profile)
