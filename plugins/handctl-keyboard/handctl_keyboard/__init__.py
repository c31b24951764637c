"""handctl-keyboard: teach grasps from the keyboard in a full-screen terminal session.

``handctl teach --modality keyboard --hand H2 --backend sim --object C22 --height 2.5``
shows each motor's angle, torque against its threshold and contact, live; keys select a
motor, jog it 1 or 5 degrees, close a finger until it touches, open a finger or the hand,
save the pose as a taught grasp of the object at the height, undo the last save, quit.

It is an ordinary ``handctl.modalities`` plugin: it only reads the hand and yields actions, so
every move passes the profile's safety guard, on the simulated hand and on a serial one alike.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from typing import TYPE_CHECKING, Any, ClassVar

from handctl.modality import Action, Modality, ModalityContext, ModalityOption

if TYPE_CHECKING:
    from handctl.hardware.base import HandReading
    from handctl_keyboard.screen import Screen
    from handctl_keyboard.state import TeachState

__version__ = "0.1.0"

REDRAW_S = 0.1
"""Redraw at least this often (s) while nothing is typed, so readings stay live."""


def positive_number(text: str) -> float:
    """``close_deg_per_s`` as typed: a positive, finite number of servo deg/s (the name is
    the type ``handctl plugins show keyboard`` lists)."""
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value > 0):
        raise ValueError("allowed a positive number of deg/s")
    return value


class KeyboardTeach(Modality):
    """The keyboard teach session (options: ``close_deg_per_s``, default 25)."""

    name: ClassVar[str] = "keyboard"
    summary: ClassVar[str] = "Teach grasps from the keyboard: jog motors, close to contact, save."
    realtime: ClassVar[bool] = True
    owns_terminal: ClassVar[bool] = True
    option_specs: ClassVar[Mapping[str, ModalityOption] | None] = {
        "close_deg_per_s": ModalityOption(
            "servo degrees per second the c key closes a finger at",
            type=positive_number,
            default=25.0,
        ),
    }

    def __init__(self) -> None:
        super().__init__()
        self.state: TeachState | None = None
        self._screen: Screen | None = None
        self._title = ""
        self._since_draw = 0
        self._redraw_every = 1

    def start(self, ctx: ModalityContext) -> None:
        from handctl_keyboard.screen import Screen
        from handctl_keyboard.state import TeachState

        super().start(ctx)
        # The host has checked the options against option_specs before the hand opened
        # (an unknown key, a speed that is not a positive number): no second check here.
        self.state = TeachState(
            ctx.profile, ctx.object, ctx.height_in, close_deg_per_s=ctx.options["close_deg_per_s"]
        )
        what = (
            f"object {ctx.object.id} at {ctx.height_in:g} in"
            if ctx.object is not None and ctx.height_in is not None
            else "no object (saving needs --object)"
        )
        self._title = (
            f"handctl teach · keyboard · {ctx.profile.name} on {ctx.backend.name} · {what}"
        )
        self._redraw_every = max(1, round(REDRAW_S / ctx.backend.control_period_s))
        self._screen = Screen().__enter__()
        try:
            self._draw(ctx.backend.last_reading)
        except BaseException:
            self.stop()  # the host calls stop() only once start() has returned
            raise

    def poll(self, reading: HandReading) -> Iterable[Action]:
        assert self.state is not None and self._screen is not None, "start() not called"
        actions: list[Action] = []
        typed = self._screen.commands()
        for command in typed:
            actions.extend(self.state.handle(command, reading))
        actions.extend(self.state.tick(reading))
        self._since_draw += 1
        if typed or self._since_draw >= self._redraw_every:
            self._draw(reading)
        return actions

    def notify(self, kind: str, data: Mapping[str, Any]) -> None:
        if self.state is not None:
            self.state.notify(kind, data)
            if self._screen is not None and self.ctx is not None:
                self._draw(self.ctx.backend.last_reading)

    def stop(self) -> None:
        if self._screen is not None:
            self._screen.close()
            self._screen = None

    def _draw(self, reading: HandReading) -> None:
        from handctl_keyboard.screen import layout

        assert self.state is not None and self._screen is not None
        self._since_draw = 0
        st = self.state
        title = f"{self._title} · t = {reading.t_s:6.1f} s"
        term = self._screen.term
        # Fitted to the terminal as it is now, so a resize shows at the next redraw; the last
        # row stays free (writing it could scroll the screen).
        lines, selected_row = layout(
            title,
            st.view(reading),
            st.selected,
            st.moving,
            st.saved,
            st.message,
            width=term.width or 100,
            height=max(1, (term.height or 30) - 1),
        )
        self._screen.draw(lines, selected_row=selected_row)
