"""The one output object every command prints through.

A command builds its result as a plain dict (the ``--json`` contract) and a function that
renders it for people with rich. :class:`Output` prints one or the other on stdout; every
message meant for a person (notes, warnings, progress) goes to stderr, so stdout in
``--json`` mode is exactly one JSON document.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import sys
from collections.abc import Callable, Iterator
from typing import Any

from rich.console import Console

from handctl.errors import HandctlError

Render = Callable[[Console], None]
ProgressCallback = Callable[[float], None]


def _clean(value: Any) -> Any:
    """JSON-safe copy: NaN and infinities become null (strict JSON has no such numbers)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {str(k): _clean(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_clean(v) for v in value]
    return value


def dumps(data: Any) -> str:
    """The JSON text handctl prints: keys in the order the result defines, indent 2."""
    return json.dumps(_clean(data), indent=2, ensure_ascii=False, allow_nan=False)


@contextlib.contextmanager
def writing_stdout() -> Iterator[None]:
    """Within: what is written to standard output, flushed at the end. A standard output
    that refuses it (``> result.json`` on a full disk) is one HandctlError instead of an
    OSError traceback; a small result left in the buffer failed only at exit, as "Exception
    ignored" and exit status 120. A reader that went away (``| head``) is left to Python."""
    try:
        yield
        sys.stdout.flush()
    except BrokenPipeError:
        raise
    except OSError as exc:
        _drop_stdout()
        raise HandctlError(
            f"cannot write the result to standard output: {exc.strerror or exc}"
        ) from exc


def _drop_stdout() -> None:
    """Point standard output at the null device, so that what is still buffered for the
    output that failed does not fail again (and print a second report) when Python flushes
    it at exit."""
    with contextlib.suppress(OSError, ValueError):
        null = os.open(os.devnull, os.O_WRONLY)
        os.dup2(null, sys.stdout.fileno())
        os.close(null)


class Output:
    """Human (rich) or machine (``--json``) output for one command invocation."""

    def __init__(self, json_mode: bool = False) -> None:
        self.json_mode = json_mode
        self.console = Console(highlight=False)
        if not self.console.is_terminal and "COLUMNS" not in os.environ:
            # Piped or captured: rich would assume 80 columns and squash the tables.
            self.console.width = 120
        self.err = Console(stderr=True, highlight=False)
        if not self.err.is_terminal:
            # Captured or logged: rich would break a message at 80 columns, so a note or a
            # warning (one line each) would reach a log or a test as two.
            self.err.soft_wrap = True

    def result(self, data: dict[str, Any] | list[Any], render: Render) -> None:
        """Print the command's result: ``data`` as JSON, or ``render(console)`` for people.

        A standard output that refuses it (``> result.json`` on a full disk) is one
        HandctlError; a reader that went away (``| head``) is left to Python's own handling.
        """
        with writing_stdout():
            if self.json_mode:
                sys.stdout.write(dumps(data) + "\n")
            else:
                render(self.console)

    def note(self, message: str) -> None:
        """A message for the person at the terminal (stderr; markup allowed)."""
        self.err.print(message)

    def warn(self, message: str) -> None:
        """A warning (stderr), one line."""
        self.err.print(f"[yellow]handctl: warning:[/] {message}")

    @contextlib.contextmanager
    def progress(self, description: str) -> Iterator[ProgressCallback | None]:
        """A transient progress bar on stderr, fed with fractions 0..1 through the yielded
        callback. In ``--json`` mode, or when stderr is not a terminal, yields None."""
        if self.json_mode or not self.err.is_terminal:
            yield None
            return
        from rich.progress import BarColumn, Progress, TaskProgressColumn, TimeElapsedColumn

        with Progress(
            f"[bold]{description}",
            BarColumn(),
            TaskProgressColumn(),
            TimeElapsedColumn(),
            console=self.err,
            transient=True,
        ) as bar:
            task = bar.add_task(description, total=1.0)

            def update(fraction: float) -> None:
                bar.update(task, completed=min(1.0, max(0.0, float(fraction))))

            yield update
