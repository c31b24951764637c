"""Opening a port: pyserial's ``serial_for_url``, so a port is a device path or a URL.

``/dev/ttyACM0``, ``COM3``, the link ``handctl emulate`` makes, ``socket://host:port`` (a
device behind a TCP bridge) or ``loop://`` all open the same way. pyserial's exceptions are
``OSError`` subclasses; everything here turns a failure to *open* into one user line, while
a failure during the session stays an :class:`HandLinkError` (also an ``OSError``), which the
grasp runner records in the result instead of crashing.
"""

from __future__ import annotations

import contextlib
import errno
import os
import termios
import time

import serial
from serial.tools import list_ports

from handctl.errors import HandctlError


class HandLinkError(OSError):
    """The link to the hand broke during a session (no reply, port gone, device reset)."""


class Transport:
    """One open serial port: write bytes, read what arrives before a deadline."""

    def __init__(self, port: str, baudrate: int = 115200, *, read_timeout_s: float = 0.02):
        self.port = port
        self.baudrate = baudrate
        self.read_timeout_s = read_timeout_s
        self._ser: serial.SerialBase | None = None
        self.bytes_out = 0
        self.bytes_in = 0

    def open(self) -> None:
        try:
            ser = serial.serial_for_url(
                self.port,
                baudrate=self.baudrate,
                timeout=self.read_timeout_s,
                write_timeout=0.5,
                exclusive=True,
                do_not_open=True,
            )
            ser.open()
        except (serial.SerialException, OSError, ValueError) as exc:
            raise HandctlError(
                f"cannot open port {self.port!r}: {_open_failure(self.port, exc)}"
            ) from None
        self._ser = ser
        ser.reset_input_buffer()

    @property
    def is_open(self) -> bool:
        return self._ser is not None

    def close(self) -> None:
        ser, self._ser = self._ser, None
        if ser is not None:
            # The device may be gone already; closing is all we wanted.
            with contextlib.suppress(serial.SerialException, OSError):
                ser.close()

    def _port(self) -> serial.SerialBase:
        if self._ser is None:
            raise HandLinkError(f"port {self.port} is not open")
        return self._ser

    def write(self, data: bytes) -> None:
        try:
            self._port().write(data)
        except (serial.SerialException, OSError) as exc:
            raise HandLinkError(f"port {self.port}: {_failed('write', exc)}") from None
        self.bytes_out += len(data)

    def read_some(self, deadline: float) -> bytes:
        """Whatever arrives before ``deadline`` (time.monotonic s); b"" once it has passed.

        Returns as soon as at least one byte is there, with everything already waiting.
        """
        ser = self._port()
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            return b""
        try:
            waiting = ser.in_waiting
            if waiting or remaining >= self.read_timeout_s:
                data = ser.read(max(1, waiting))
            else:
                # The port's read timeout would wait past the deadline (each of a cycle's
                # three attempts ran up to 20 ms over): wait only for what is left of it.
                ser.timeout = remaining
                try:
                    data = ser.read(1)
                finally:
                    ser.timeout = self.read_timeout_s
        except (serial.SerialException, OSError) as exc:
            raise HandLinkError(f"port {self.port}: {_failed('read', exc)}") from None
        self.bytes_in += len(data)
        return data

    def discard_input(self) -> None:
        try:
            self._port().reset_input_buffer()
        except (serial.SerialException, OSError) as exc:
            raise HandLinkError(f"port {self.port}: {_reason(exc)}") from None


def _open_failure(port: str, exc: BaseException) -> str:
    """Why ``port`` did not open and what to do, for the errors a user meets; pyserial's own
    text (which repeats the path and the errno) otherwise."""
    code = getattr(exc, "errno", None)
    context = exc.__context__
    if code is None and isinstance(context, termios.error) and context.args:
        code = context.args[0]  # "Could not configure port": termios refused the file
    if code == errno.ENOENT:
        if os.path.islink(port):
            return (
                f"it links to {os.readlink(port)}, which is gone (the emulator or device that "
                "made the link stopped): start it again"
            )
        ports = ", ".join(sorted(p.device for p in list_ports.comports()))
        known = f"serial ports here: {ports}" if ports else "this computer has no serial port"
        return f"no such port; is the board plugged in? ({known})"
    if code in (errno.EISDIR, errno.ENOTTY):
        what = "a directory" if code == errno.EISDIR else "not a terminal device"
        return (
            f"it is not a serial port ({what}): give the board's device, such as "
            "/dev/ttyACM0, the link `handctl emulate` made, or a URL"
        )
    if code in (errno.EAGAIN, errno.EWOULDBLOCK, errno.EBUSY):
        return (
            "another program has it open (a second handctl, the Arduino IDE's serial monitor, "
            "screen, ...): close that first"
        )
    if code == errno.EACCES:
        return (
            "permission denied: add your user to the port's group (ls -l shows it, often "
            "dialout) and log in again"
        )
    return _reason(exc)


def _reason(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return text or type(exc).__name__


def _failed(what: str, exc: BaseException) -> str:
    """ "``what`` failed: reason", once: pyserial's own messages often begin "write failed:"."""
    reason = _reason(exc)
    return reason if reason.lower().startswith(f"{what} failed") else f"{what} failed: {reason}"
