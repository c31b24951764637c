"""Safety over the serial line: whatever a caller asks, no pulse outside the profile's limits
ever goes on the wire (decoded by the emulated device from the bytes the backend wrote)."""

from __future__ import annotations

import math
from collections.abc import Iterator
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from handctl.errors import CommandError
from handctl.hardware.serial.backend import SerialHand
from handctl.hardware.serial.emulator import Emulator
from handctl.profile import load_profile

H2 = load_profile("H2")
NAMES = H2.motor_names


@pytest.fixture(scope="module", params=["firmware", "maestro"])
def wired(
    request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[tuple[Emulator, SerialHand]]:
    link = Path(tmp_path_factory.mktemp("serial")) / "hand"
    with Emulator(H2, link, protocol=request.param, line_timing=False) as emu:
        # A generous reply deadline: this is about what goes on the wire, not timing.
        hand = SerialHand(H2, str(link), protocol=request.param, pace=False, reply_timeout_s=0.25)
        with hand:
            yield emu, hand


angles = st.floats(min_value=-1e4, max_value=1e4) | st.sampled_from([math.inf, -math.inf])
command = st.dictionaries(st.sampled_from(NAMES), angles, min_size=1, max_size=4)
streams = st.lists(st.tuples(command, st.integers(1, 3)), min_size=1, max_size=10)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(stream=streams)
def test_no_pulse_outside_the_profile_limits_reaches_the_wire(wired, stream) -> None:
    emu, hand = wired
    hand.reset()
    start = len(emu.received)
    servo = [hand.calibration.servo_range(n) for n in NAMES]
    lo = [round(s.angle_to_us(H2.motor(n).min_deg)) for s, n in zip(servo, NAMES, strict=True)]
    hi = [round(s.angle_to_us(H2.motor(n).max_deg)) for s, n in zip(servo, NAMES, strict=True)]
    rest = [round(s.angle_to_us(H2.motor(n).rest_deg)) for s, n in zip(servo, NAMES, strict=True)]
    step_us = [abs(s.us_hi - s.us_lo) / abs(s.deg_hi - s.deg_lo) for s in servo]
    for targets, periods in stream:
        hand.command(targets)
        for _ in range(periods):
            hand.step()
    sent = list(emu.received)[start:]
    assert len(sent) >= sum(p for _, p in stream)
    previous = rest
    for pulses in sent:
        for i, p in enumerate(pulses):
            assert lo[i] <= p <= hi[i], f"{NAMES[i]}: {p} us outside {lo[i]}..{hi[i]}"
            jump = abs(p - previous[i])
            # The step limit holds on the wire too (a stall release may jump to open).
            assert p == rest[i] or jump <= H2.safety.max_step_deg * step_us[i] + 1, (
                f"{NAMES[i]}: {previous[i]} -> {p} us in one period"
            )
        previous = pulses


def test_nan_and_unknown_motors_are_refused_before_the_wire(wired) -> None:
    emu, hand = wired
    hand.reset()
    before = len(emu.received)
    with pytest.raises(CommandError, match="NaN"):
        hand.command({"I": math.nan})
    with pytest.raises(CommandError, match="unknown motor"):
        hand.command({"X9": 10.0})
    assert len(emu.received) == before


def test_the_firmware_refuses_pulses_outside_its_configured_range(tmp_path: Path) -> None:
    """The second line of defence: the device was configured with the profile's pulse range
    and refuses anything outside it (FAULT 3), keeping the last pulse. (A Maestro clamps to
    its channel range instead, which the user sets in its Control Center.)"""
    with (
        Emulator(H2, tmp_path / "hand", line_timing=False) as emu,
        SerialHand(H2, str(emu.link), pace=False) as hand,
    ):
        lo, hi = hand.pulse_range_us()
        assert (emu.device.config.pulse_min_us, emu.device.config.pulse_max_us) == (lo, hi)
        driver = hand.driver
        assert driver is not None
        pulses = list(hand.pulses_us())
        pulses[0] = hi + 300  # what no guard would send: straight to the driver
        driver.exchange(pulses)
        assert (3, 0) in driver.faults
        assert emu.device.pulses[0] == hand.pulses_us()[0]
