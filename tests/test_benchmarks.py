"""The arithmetic of the benchmarks (benchmarks/), checked on made-up measurements: the
benchmarks themselves are run by ``make bench``, never by the tests."""

from __future__ import annotations

import pytest

from benchmarks import bench_firmware


def test_firmware_sustained_rate_of_evenly_spaced_replies_is_their_rate() -> None:
    # 200 replies, one every 3200 us, each 28 byte times long (first to last byte): a
    # firmware that keeps up reads exactly the offered rate, not the rate less one reply.
    period_us, length_us = 3200, 28 * 94
    replies = [
        (k & 0xFF, 50_000 + k * period_us, 50_000 + k * period_us + length_us) for k in range(200)
    ]
    assert bench_firmware._sustained_hz(replies) == pytest.approx(1e6 / period_us)


def test_firmware_sustained_rate_needs_two_replies() -> None:
    assert bench_firmware._sustained_hz([]) == 0.0
    assert bench_firmware._sustained_hz([(0, 100, 2700)]) == 0.0
