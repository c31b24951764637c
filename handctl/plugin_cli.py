"""What a plugin's own commands use to take the options and print the output handctl's do.

A modality plugin may mount commands of its own (``Modality.commands()``: ``handctl voice
run``, ``handctl glove grasp``). So that a user meets the same flags, defaults, messages
and tables as in ``handctl grasp``, those commands take handctl's command-line pieces from
here, the one public place for them (docs/plugins.md section 6). ``handctl.cli`` itself is
handctl's own and may change; these names stay.

The ``*Opt`` names are typer parameter types (``typing.Annotated``) for a command's
signature, each with handctl's flag, default help text and units:

* ``HandOpt`` (``--hand``, a built-in profile name or a profile file), ``JsonOpt``
  (``--json``), ``SeedOpt`` (``--seed``, the simulation's noise seed);
* ``PortOpt``, ``ProtocolOpt``, ``BaudOpt`` (bit/s), ``CalibrationOpt``, ``PaceOpt`` and
  ``BackendOptionOpt`` (``--backend-option KEY=VALUE``): the hand's backend, as
  :func:`backend_options` turns them into a :class:`~handctl.plugins.BackendOptions`.

``DEFAULT_HEIGHT`` is the grasp height a command takes when none is given ("2.5", inches).
:func:`check_backend` and :func:`check_controller` return the canonical name or raise the
one-line :class:`~handctl.errors.HandctlError`. :class:`Output` prints a command's result
for people (rich) or as JSON (``--json``), notes and warnings on stderr.
:func:`render_result` prints a :class:`~handctl.control.plan.GraspResult` as ``handctl
grasp`` does (torques in ``unit``: "nm" or "lbin"). :func:`terminate_as_interrupt` makes
SIGTERM stop a foreground loop as Ctrl-C does, so a command run in the background cleans up.
"""

from __future__ import annotations

from handctl.cli.common import (
    DEFAULT_HEIGHT,
    BackendOptionOpt,
    BaudOpt,
    CalibrationOpt,
    HandOpt,
    JsonOpt,
    PaceOpt,
    PortOpt,
    ProtocolOpt,
    SeedOpt,
    backend_options,
    check_backend,
    check_controller,
    terminate_as_interrupt,
)
from handctl.cli.grasp import render_result
from handctl.cli.output import Output

__all__ = [
    "DEFAULT_HEIGHT",
    "BackendOptionOpt",
    "BaudOpt",
    "CalibrationOpt",
    "HandOpt",
    "JsonOpt",
    "Output",
    "PaceOpt",
    "PortOpt",
    "ProtocolOpt",
    "SeedOpt",
    "backend_options",
    "check_backend",
    "check_controller",
    "render_result",
    "terminate_as_interrupt",
]
