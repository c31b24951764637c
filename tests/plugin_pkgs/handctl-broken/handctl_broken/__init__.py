"""Entry points broken the ways third-party plugins break (for tests/test_plugins.py)."""

from __future__ import annotations

from collections.abc import Iterable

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
