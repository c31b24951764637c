"""A real hand on a serial port: handctl's own firmware or a Pololu Maestro.

Layers, each with one job (after DynamixelSDK's transport / packet / group split):
``protocol`` and ``maestro`` are pure bytes in and out; ``transport`` opens a port with
pyserial's ``serial_for_url`` (a device path or a URL such as ``socket://`` or ``loop://``);
``drivers`` speak one protocol's control cycle; ``backend`` is the
:class:`~handctl.hardware.base.HandBackend`; ``emulator`` answers on a pseudo-terminal
exactly as the device would, with the simulated hand as its physics.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from handctl.hardware.serial.backend import SerialHand
    from handctl.plugins import BackendOptions
    from handctl.profile import HandProfile


OPTION_KEYS = ("pace", "crc", "reply_timeout_ms")
"""What ``--backend-option`` (``BackendOptions.extra``) may set on a serial hand: ``pace``
(true: one cycle per control period of wall time), ``crc`` (the Maestro's CRC-7) and
``reply_timeout_ms`` (how long a reply may take, ms)."""


def make_backend(profile: HandProfile, options: BackendOptions) -> SerialHand:
    """The ``serial`` entry point of ``handctl.backends``: an unopened serial hand.

    ``options.port`` (required), ``options.protocol`` (``firmware``, the default, or
    ``maestro``), ``options.baudrate`` and ``options.calibration`` (a calibration file or
    hand id) are read here; see :class:`~handctl.hardware.serial.backend.SerialHand` for
    ``options.extra``.
    """
    from handctl.hardware.serial.backend import SerialHand

    return SerialHand.from_options(profile, options)
