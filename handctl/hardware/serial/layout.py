"""Where each motor, current sensor and pad sits on the wire, derived from the profile.

Both ends (the backend and the emulator) take the layout from the same function, so a hand
wired in profile order needs no configuration:

* servo ``i`` is the profile's motor ``i``;
* analog input ``j`` is the ``j``-th motor that has a current sensor (ACS712 ``j``);
* pad bit ``k`` counts pads motor by motor, each motor's pads in its finger's link order.

On a Maestro the servos take channels ``0..n-1``, the sensors the next channels and the pads
the ones after them (see :func:`maestro_channels`).
"""

from __future__ import annotations

from dataclasses import dataclass

from handctl.errors import HandctlError
from handctl.hardware.serial.protocol import MAX_ANALOG, MAX_SERVOS
from handctl.profile import HandProfile

MAESTRO_ANALOG_CHANNELS = 12
"""Mini Maestro channels 0..11 read analog voltages; 12..23 read digital levels."""
MAESTRO_CHANNELS = 24


@dataclass(frozen=True)
class WireLayout:
    servos: tuple[str, ...]
    sensors: tuple[str, ...]
    """Motor of each analog input, in input order."""
    pads: tuple[tuple[str, int], ...]
    """(motor, number of pads) in bit order."""

    @property
    def n_pads(self) -> int:
        return sum(n for _, n in self.pads)


def wire_layout(profile: HandProfile) -> WireLayout:
    """The layout of ``profile``'s hand; HandctlError if it needs more than the wire carries."""
    joints_pads = {lk.joint: lk.pads for f in profile.fingers for lk in f.links}
    pads = tuple(
        (m.name, n)
        for m in profile.motors
        if (n := sum(joints_pads.get(j, 0) for j in m.joints)) > 0
    )
    layout = WireLayout(
        servos=tuple(profile.motor_names),
        sensors=tuple(m.name for m in profile.motors if m.sensor is not None),
        pads=pads,
    )
    if len(layout.servos) > MAX_SERVOS or len(layout.sensors) > MAX_ANALOG or layout.n_pads > 8:
        raise HandctlError(
            f"hand {profile.name}: {len(layout.servos)} servos, {len(layout.sensors)} current "
            f"sensors and {layout.n_pads} pads; a serial hand carries at most {MAX_SERVOS}, "
            f"{MAX_ANALOG} and 8"
        )
    return layout


def pads_from_bits(layout: WireLayout, bits: int) -> dict[str, tuple[bool, ...]]:
    out: dict[str, tuple[bool, ...]] = {}
    k = 0
    for motor, n in layout.pads:
        out[motor] = tuple(bool(bits >> (k + i) & 1) for i in range(n))
        k += n
    return out


def bits_from_pads(layout: WireLayout, pads: dict[str, tuple[bool, ...]]) -> int:
    bits, k = 0, 0
    for motor, n in layout.pads:
        flags = pads.get(motor, ())
        for i in range(n):
            if i < len(flags) and flags[i]:
                bits |= 1 << (k + i)
        k += n
    return bits


def maestro_channels(layout: WireLayout) -> tuple[list[int], list[int]]:
    """(sensor channels, pad channels) on a Mini Maestro 24; sensors must be analog."""
    first = len(layout.servos)
    sensors = list(range(first, first + len(layout.sensors)))
    start = first + len(layout.sensors)
    pads = list(range(start, start + layout.n_pads))
    if sensors and sensors[-1] >= MAESTRO_ANALOG_CHANNELS:
        raise HandctlError(
            f"a Maestro reads analog inputs on channels 0..{MAESTRO_ANALOG_CHANNELS - 1}; "
            f"{len(layout.servos)} servos and {len(layout.sensors)} sensors need up to "
            f"channel {sensors[-1]}"
        )
    if pads and pads[-1] >= MAESTRO_CHANNELS:
        raise HandctlError(f"the hand needs {pads[-1] + 1} Maestro channels; at most 24")
    return sensors, pads
