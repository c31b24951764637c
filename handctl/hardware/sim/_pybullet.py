"""Import PyBullet without its start-up banner on stdout.

PyBullet's C extension prints "pybullet build time: ..." on stderr when it loads, which would
sit above every command's one-line error or progress bar. The import runs with file
descriptor 2 pointed at /dev/null, and C's stdio buffers flushed before it is restored.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import sys


def _quiet_import():
    if "pybullet" in sys.modules:
        return sys.modules["pybullet"]
    sys.stderr.flush()
    saved = os.dup(2)
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 2)
        import pybullet

        with contextlib.suppress(OSError, AttributeError):  # non-glibc platforms
            ctypes.CDLL(None).fflush(None)
    finally:
        os.dup2(saved, 2)
        os.close(saved)
        os.close(devnull)
    return pybullet


pb = _quiet_import()

__all__ = ["pb"]
