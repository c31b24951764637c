"""Running the handctl command line as a user would, for the CLI tests."""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

from tests.forkrun import run_handctl


def _env(cwd: Path | None, env: dict[str, str] | None) -> dict[str, str]:
    full_env = {k: v for k, v in os.environ.items() if k != "HANDCTL_DEBUG"}
    if cwd is not None:
        full_env["HANDCTL_DATA_DIR"] = str(Path(cwd) / "data")
    full_env.update(env or {})
    return full_env


def run(
    *args: str, cwd: Path | None = None, env: dict[str, str] | None = None
) -> subprocess.CompletedProcess[str]:
    """``python -m handctl ARGS`` in a process of its own, output captured as text (a fork
    of a warm interpreter, see :mod:`tests.forkrun`).

    HANDCTL_DEBUG is cleared (errors must be one line), and with a ``cwd`` the default grasp
    store lives under it, never in the user's own data directory.
    """
    return run_handctl(list(args), cwd=cwd, env=_env(cwd, env), timeout=300)


def start(
    *args: str, cwd: Path | None = None, env: dict[str, str] | None = None
) -> subprocess.Popen[str]:
    """``python -m handctl ARGS`` started in the background as :func:`run` runs it (output
    piped as text), for tests of two processes at once or of a signal mid-run."""
    return subprocess.Popen(
        [sys.executable, "-m", "handctl", *args],
        cwd=cwd,
        env=_env(cwd, env),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


@contextlib.contextmanager
def emulated_serial_hand(
    tmp_path: Path, *emulate_args: str, hand: str = "H2"
) -> Iterator[list[str]]:
    """A serial hand served by ``handctl emulate`` on a pseudo-terminal in its own process,
    as a user runs it; yields the backend options that reach it (``--backend serial
    --port LINK``). ``emulate_args`` go to ``emulate`` (an object, its height, faults)."""
    link = tmp_path / "hand-tty"
    serve = ["emulate", "--hand", hand, "--link", str(link), *emulate_args]
    emulator = subprocess.Popen(
        [sys.executable, "-m", "handctl", *serve, "--duration", "120s"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        deadline = time.monotonic() + 60
        while not link.exists():
            if emulator.poll() is not None:
                raise AssertionError(emulator.stderr.read() if emulator.stderr else "")
            if time.monotonic() > deadline:
                raise AssertionError("the emulator made no link")
            time.sleep(0.1)
        yield ["--backend", "serial", "--port", str(link), "--protocol", "firmware"]
    finally:
        emulator.terminate()
        emulator.wait(timeout=30)


def python_at_once(script: str, args: list[list[str]], start_in_s: float = 3.0) -> None:
    """Run ``python -c script START ARGS`` once per entry of ``args``, all at once, from the
    repository root; START is a ``time.time()`` a few seconds ahead (after every child has
    imported handctl), for the children to act on together. Each must exit 0 and print
    nothing (a child prints what went wrong)."""
    root = Path(__file__).resolve().parents[1]
    env = {**os.environ, "PYTHONPATH": str(root)}
    start = repr(time.time() + start_in_s)
    children = [
        subprocess.Popen(
            [sys.executable, "-c", script, start, *child_args],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=env,
            cwd=root,
        )
        for child_args in args
    ]
    outs = [child.communicate(timeout=120) for child in children]
    assert [c.returncode for c in children] == [0] * len(children), outs
    assert [out for out, _ in outs] == [""] * len(children)


_LOCK_HOLDER = """
import sqlite3, sys, time
conn = sqlite3.connect(sys.argv[1], isolation_level=None)
conn.execute("BEGIN IMMEDIATE")  # an sqlite3 shell left in a transaction, a stopped job
print("holding", flush=True)
time.sleep(120)
"""


@contextlib.contextmanager
def sqlite_write_lock_held(path: Path) -> Iterator[subprocess.Popen[str]]:
    """Another process holding ``path``'s SQLite write lock (an open transaction) for the
    duration of the block; it is killed at the end."""
    holder = subprocess.Popen(
        [sys.executable, "-c", _LOCK_HOLDER, str(path)], stdout=subprocess.PIPE, text=True
    )
    try:
        assert holder.stdout is not None and holder.stdout.readline().strip() == "holding"
        yield holder
    finally:
        holder.kill()
        holder.wait(timeout=30)
