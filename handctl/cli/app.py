"""The ``handctl`` command line: the typer app and its entry point.

Commands are thin: they parse and check their inputs, call one library function and print
through :class:`~handctl.cli.output.Output`. A :class:`~handctl.errors.HandctlError` becomes
one line ``handctl: error: <message>`` on stderr and exit code 2 (a traceback only with
``HANDCTL_DEBUG=1``), and so does a usage error (an unknown option, a value of the wrong
type), with the command's ``--help`` named. Heavy modules
(pybullet, matplotlib, torch) are imported inside the commands that need them.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Callable, Sequence
from typing import Annotated, Any

import typer

from handctl import __version__
from handctl.cli import batch as batch_cmd
from handctl.cli import calibrate as calibrate_cmd
from handctl.cli import dataset as dataset_cmd
from handctl.cli import emulate as emulate_cmd
from handctl.cli import grasp as grasp_cmd
from handctl.cli import learn as learn_cmd
from handctl.cli import objects as objects_cmd
from handctl.cli import plugins as plugins_cmd
from handctl.cli import profile as profile_cmd
from handctl.cli import teach as teach_cmd
from handctl.errors import HandctlError

app = typer.Typer(
    name="handctl",
    help="Teach, predict and grasp with tendon-driven robotic hands (two-stage event-based "
    "controller; simulated hand built in).",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    # markdown: docstring paragraphs reflow to the terminal instead of keeping source breaks
    rich_markup_mode="markdown",
)
app.add_typer(profile_cmd.app, name="profile")
app.add_typer(objects_cmd.app, name="objects")
app.add_typer(dataset_cmd.app, name="dataset")
app.add_typer(plugins_cmd.app, name="plugins")
app.add_typer(calibrate_cmd.app, name="calibrate")
app.add_typer(batch_cmd.app, name="batch")
app.command("grasp")(grasp_cmd.grasp)
app.command("teach")(teach_cmd.teach)
app.command("train")(learn_cmd.train)
app.command("sweep")(learn_cmd.sweep)
app.command("predict")(learn_cmd.predict)
app.command("emulate")(emulate_cmd.emulate)


def _mount_modalities() -> None:
    """Mount each modality plugin's own commands as ``handctl <name> ...``.

    Discovery imports only the plugins' entry modules (they keep heavy imports lazy); a
    broken plugin is skipped here and shown by ``handctl plugins list``.
    """
    from handctl.plugins import describe, discover, mark_broken

    taken = {c.name for c in app.registered_commands} | {g.name for g in app.registered_groups}
    for info in discover("modality"):
        if info.status != "ok":
            continue
        name, cls = info.name, info.obj
        try:
            sub = cls.commands()
            if sub is not None and not isinstance(sub, typer.Typer):
                # Mounted, it was an AttributeError traceback from every handctl command.
                raise TypeError(f"returned {type(sub).__name__}, not a typer.Typer or None")
        except Exception as exc:  # a plugin's bug must not stop the CLI; plugins list shows it
            mark_broken("modality", name, exc, "commands()")
            continue
        if sub is not None and name not in taken:
            # Named as every message about a plugin names it, with the command that failed.
            _guard_commands(sub, f"{describe('modality', cls)} failed in `handctl {name}`")
            app.add_typer(sub, name=name, help=cls.summary or None)


# What a command may raise on purpose: handctl's one-line error, typer's exits and usage errors.
_PASSED_THROUGH = (HandctlError, typer.Exit, typer.Abort, typer.TyperException)


def _guard_commands(sub: typer.Typer, label: str) -> None:
    """Make an exception a plugin's command raises (a FileNotFoundError, a KeyError) one
    HandctlError naming the plugin and the error, as ``teach --modality`` does for its
    ``start``/``poll``: the user sees which package to blame, not a traceback through handctl
    (``HANDCTL_DEBUG=1`` shows it, chained). Nested groups are guarded too."""
    import functools

    def guarded(callback: Callable[..., Any]) -> Callable[..., Any]:
        @functools.wraps(callback)  # typer reads the parameters through __wrapped__
        def run(*args: Any, **kwargs: Any) -> Any:
            try:
                return callback(*args, **kwargs)
            except _PASSED_THROUGH:
                raise
            except Exception as exc:
                from handctl.plugins import one_line

                raise HandctlError(f"{label}: {one_line(exc)}") from exc

        return run

    for command in sub.registered_commands:
        if command.callback is not None:
            command.callback = guarded(command.callback)
    if sub.registered_callback is not None and sub.registered_callback.callback is not None:
        sub.registered_callback.callback = guarded(sub.registered_callback.callback)
    for group in sub.registered_groups:
        if group.callback is not None:
            group.callback = guarded(group.callback)
        if group.typer_instance is not None:
            _guard_commands(group.typer_instance, label)


_mount_modalities()


def _version(value: bool) -> None:
    if value:
        typer.echo(f"handctl {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: Annotated[
        bool,
        typer.Option("--version", callback=_version, is_eager=True, help="Show the version."),
    ] = False,
) -> None:
    """Teach, predict and grasp with tendon-driven robotic hands."""


def main(argv: Sequence[str] | None = None) -> None:
    """Console entry point: run the app, mapping HandctlError and the parser's usage errors
    (an unknown option, ``--seed abc``, a missing argument) to one line and exit 2."""
    debug = os.environ.get("HANDCTL_DEBUG") == "1"
    try:
        # Not standalone: typer would print a usage error as a boxed block of five lines;
        # here it is one line like every other bad input. typer.Exit comes back as a code.
        status = app(
            args=None if argv is None else list(argv), prog_name="handctl", standalone_mode=False
        )
    except HandctlError as exc:
        if debug:
            raise
        sys.stderr.write(f"handctl: error: {_one_line(str(exc))}\n")
        sys.exit(exc.exit_code)
    except typer.Abort:
        sys.stderr.write("Aborted!\n")  # a prompt ended by Ctrl-C or Ctrl-D, as typer says
        sys.exit(1)
    except _USAGE_ERRORS as exc:
        if debug:
            raise
        ctx = getattr(exc, "ctx", None)
        if type(exc).__name__ != "NoArgsIsHelpError":  # that one has printed the help
            message = _one_line(getattr(exc, "format_message", exc.__str__)())
            given = _bad_value(exc)
            if given is not None:  # name the bad value, as every other bad input's line does
                named = message.replace("Invalid value for ", f"Invalid value {given!r} for ", 1)
                message = named if named != message else f"{message} (given {given!r})"
            if ctx is not None:  # a usage error: where to read what is allowed
                message += f" (see '{ctx.command_path} --help')"
            sys.stderr.write(f"handctl: error: {message}\n")
        sys.exit(getattr(exc, "exit_code", 2))
    sys.exit(status if isinstance(status, int) else 0)


def _one_line(text: str) -> str:
    """``text`` on one line, whatever it held."""
    return " ".join(text.split())


def _bad_value(exc: BaseException) -> object | None:
    """The value a parameter refused, when the parser kept it: typer converts through
    pydantic, whose ValidationError (the refusal's cause) records each input."""
    errors = getattr(exc.__cause__, "errors", None)
    if not callable(errors):
        return None
    try:
        found = errors()
    except Exception:  # another cause with an errors attribute: no value to name
        return None
    if isinstance(found, list) and found and isinstance(found[0], dict):
        return found[0].get("input")
    return None


def _usage_errors() -> tuple[type[Exception], ...]:
    """The parser's error classes: typer's own (it carries a copy of click since 0.24,
    under its public TyperException) and click's, for a typer that uses click itself."""
    import click

    found: tuple[type[Exception], ...] = (click.ClickException,)
    if isinstance(getattr(typer, "TyperException", None), type):
        found += (typer.TyperException,)
    return found


_USAGE_ERRORS = _usage_errors()


if __name__ == "__main__":
    main()
