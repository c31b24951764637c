"""A glove on a pseudo-terminal: the frames a real glove's board would send, for tests and
demos (``handctl glove emulate --link PATH``).

The emulator opens a pty pair (``os.openpty``), puts it in raw mode (no echo, no line
editing: bytes pass as sent), and links ``PATH`` to the slave device, so a reader opens
``PATH`` exactly as it would open ``/dev/ttyACM0``. It writes one frame per reading at the
glove's rate. The master side is non-blocking: when nobody reads and the pty's buffer is
full, frames are dropped (the ``seq`` gap shows the reader what was lost), as a real serial
link drops what it cannot deliver. ``bad_fraction`` corrupts some frames on purpose (a bad
checksum, a cut-off line, line noise) to exercise a reader's error path.
"""

from __future__ import annotations

import contextlib
import os
import threading
import time
import tty
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from handctl.errors import HandctlError
from handctl_glove.protocol import encode_frame
from handctl_glove.sources import RATE_HZ, GloveSource


def corrupt(frame: bytes, rng: np.random.Generator) -> bytes:
    """One of the ways a frame goes wrong on a wire: a flipped byte, a cut, noise."""
    kind = int(rng.integers(4))
    if kind == 0:  # a flipped bit inside the frame: the checksum no longer matches
        i = int(rng.integers(1, len(frame) - 5))
        return frame[:i] + bytes([frame[i] ^ 0x04]) + frame[i + 1 :]
    if kind == 1:  # cut off mid-line (the next '$' starts over)
        return frame[: int(rng.integers(2, len(frame) - 3))]
    if kind == 2:  # line noise between frames
        return bytes(rng.integers(0, 256, int(rng.integers(1, 40)), dtype=np.uint8)) + frame
    return frame.replace(b",", b",,", 1)  # a field too many


class GloveEmulator:
    """Stream a glove source's readings as frames on a pty linked at ``link``.

    Use as a context manager (the writer runs in a thread) or call :meth:`run` to stream in
    the foreground. ``link`` must not exist, or be a symlink (an earlier emulator's), which
    is replaced.
    """

    def __init__(
        self,
        link: str | Path,
        source: GloveSource,
        *,
        rate_hz: float = RATE_HZ,
        bad_fraction: float = 0.0,
        seed: int = 0,
    ) -> None:
        if not 0.0 <= bad_fraction <= 1.0:
            raise HandctlError(f"--bad-frames {bad_fraction:g} must be a fraction in 0..1")
        if not 0.0 < rate_hz <= 1000.0:
            raise HandctlError(f"--rate {rate_hz:g} must be in (0, 1000] readings per second")
        self.link = Path(link)
        if self.link.exists() and not self.link.is_symlink():
            raise HandctlError(
                f"--link {str(self.link)!r} exists and is not a link; choose a new path"
            )
        from handctl.outfiles import check_parent_dir

        check_parent_dir(self.link, what="--link")
        self.source = source
        self.rate_hz = rate_hz
        self.bad_fraction = bad_fraction
        self._rng = np.random.default_rng(seed)
        self.sent = 0
        self.corrupted = 0
        self.dropped = 0
        self.cut = 0
        """Frames of which the full pty took only the start (sent, and bad at the reader)."""
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._master = self._slave = -1

    def open(self) -> None:
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)
        os.set_blocking(self._master, False)
        if self.link.is_symlink():
            self.link.unlink()
        os.symlink(os.ttyname(self._slave), self.link)

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        with contextlib.suppress(FileNotFoundError):
            if self.link.is_symlink():
                self.link.unlink()
        for fd in (self._master, self._slave):
            if fd >= 0:
                with contextlib.suppress(OSError):
                    os.close(fd)
        self._master = self._slave = -1

    def __enter__(self) -> GloveEmulator:
        self.open()
        self._thread = threading.Thread(target=self.run, name="glove-emulator", daemon=True)
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def frames(self) -> Iterator[bytes]:
        """The bytes to send, one frame per reading, some corrupted."""
        seq = 0
        while not self.source.finished:
            for volts in self.source.read():
                frame = encode_frame(seq, volts)
                seq += 1
                if self.bad_fraction and self._rng.random() < self.bad_fraction:
                    frame = corrupt(frame, self._rng)
                    self.corrupted += 1
                yield frame

    def run(self, duration_s: float | None = None) -> None:
        """Write frames at ``rate_hz`` until the source ends, ``duration_s`` passes, or
        :meth:`close` is called."""
        if self._master < 0:
            self.open()
        period = 1.0 / self.rate_hz
        start = next_t = time.monotonic()
        for frame in self.frames():
            if self._stop.is_set() or (
                duration_s is not None and time.monotonic() - start >= duration_s
            ):
                return
            try:
                written = os.write(self._master, frame)
                self.sent += 1
                if written < len(frame):
                    # The pty took only the start of the frame before it filled (a slow
                    # reader): the reader sees a frame cut short, as bytes overrun on a wire.
                    self.cut += 1
            except BlockingIOError:
                self.dropped += 1  # nobody is reading and the pty is full
            except OSError:
                return  # closed under us
            next_t += period
            delay = next_t - time.monotonic()
            if delay > 0:
                self._stop.wait(delay)
            else:
                next_t = time.monotonic()
