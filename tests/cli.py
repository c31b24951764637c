"""Running the handctl command line as a user would, for the CLI tests."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path


def run(
    *args: str, cwd: Path | None = None, env: dict[str, str] | None = None
) -> subprocess.CompletedProcess[str]:
    """``python -m handctl ARGS`` in a fresh interpreter, output captured as text.

    HANDCTL_DEBUG is cleared (errors must be one line), and with a ``cwd`` the default grasp
    store lives under it, never in the user's own data directory.
    """
    full_env = {k: v for k, v in os.environ.items() if k != "HANDCTL_DEBUG"}
    if cwd is not None:
        full_env["HANDCTL_DATA_DIR"] = str(Path(cwd) / "data")
    full_env.update(env or {})
    return subprocess.run(
        [sys.executable, "-m", "handctl", *args],
        capture_output=True,
        text=True,
        cwd=cwd,
        env=full_env,
        timeout=300,
    )
