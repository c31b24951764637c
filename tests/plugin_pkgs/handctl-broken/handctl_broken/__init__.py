"""Entry points broken the ways third-party plugins break (for tests/test_plugins.py)."""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any

from handctl.hardware.base import HandBackend, HandReading, MotorReading
from handctl.modality import Action, Modality, Quit

NOT_A_MODALITY = "a string where a Modality subclass belongs"
NUMBER = 42  # a backend entry point must be a factory (callable)


class BadCommands(Modality):
    """Loads fine, but its commands() raises: the CLI must still start."""

    name = "badcmds"

    @classmethod
    def commands(cls):  # type: ignore[override]
        raise RuntimeError("commands() is broken")

    def poll(self, reading: object) -> Iterable[Action]:
        return [Quit()]


class CannotOpen(HandBackend):
    """Loads and is made fine, but its open() raises what a device library raises."""

    name = "badopen"

    def _open(self) -> None:
        raise FileNotFoundError(2, "No such file or directory", "/dev/no-such-hand")

    def _close(self) -> None:
        pass

    def _reset(self) -> None:
        pass

    def _send(self, commands: Mapping[str, float]) -> None:
        pass

    def _step(self) -> HandReading:
        raise AssertionError("never opened")


def make_cannot_open(profile: Any, options: Any) -> CannotOpen:
    return CannotOpen(profile)


class FailsInSession(HandBackend):
    """Opens fine, then fails the way a device library does mid-session: ``_step`` (or
    ``_send``, with ``--backend-option fail_in=send``) raises after ``after`` periods."""

    name = "badstep"

    def __init__(self, profile: Any, options: Any) -> None:
        super().__init__(profile)
        self.fail_in = options.extra.get("fail_in", "step")
        self.after = int(options.extra.get("after", 3))

    def _open(self) -> None:
        self._t = 0.0
        self._steps = 0
        self._sends = 0

    def _close(self) -> None:
        pass

    def _reset(self) -> None:
        self._cmd = {m.name: m.rest_deg for m in self.profile.motors}

    def _send(self, commands: Mapping[str, float]) -> None:
        self._sends += 1
        if self.fail_in == "send" and self._sends > 1:  # the first is open()'s reset to rest
            raise RuntimeError("servo bus write timed out")
        self._cmd.update(commands)

    def _step(self) -> HandReading:
        self._steps += 1
        if self.fail_in == "step" and self._steps > self.after:
            raise RuntimeError("encoder read timed out")
        self._t += self.control_period_s
        return HandReading(self._t, {n: MotorReading(v) for n, v in self._cmd.items()})


def make_fails_in_session(profile: Any, options: Any) -> FailsInSession:
    return FailsInSession(profile, options)


class BadPoll(Modality):
    """Its poll raises (a KeyError, as a plugin's own bug would)."""

    name = "badpoll"
    realtime = False

    def poll(self, reading: object) -> Iterable[Action]:
        missing: dict[str, Action] = {}
        return [missing["no-such-key"]]


class OldSnapshot(FailsInSession):
    """Works (it never fails), but its snapshot() predates the framing keyword:
    ``snapshot(path)`` alone."""

    name = "oldsnap"

    def __init__(self, profile: Any, options: Any) -> None:
        super().__init__(profile, options)
        self.fail_in = "never"

    def snapshot(self, path: Any) -> None:
        raise AssertionError("never called: refused before the grasp")


def make_old_snapshot(profile: Any, options: Any) -> OldSnapshot:
    return OldSnapshot(profile, options)
