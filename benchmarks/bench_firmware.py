"""Firmware turnaround and sustained cycle rate, the built image in simavr at 115200 baud.

The firmware (firmware/, ATmega328P at 16 MHz) runs in simavr through firmware/host/fw_simavr;
all times are simulated, so the figures are the firmware's, not this machine's. The baseline
is the line itself, measured in the same run: the byte time of the firmware's own replies.

- turnaround: from the last byte of a SET_TARGETS (8 servos) to the first byte of its SENSORS
  reply (8 analog inputs), in byte times;
- lock-step: one write, then one read (the serial backend's cycle): the rate the firmware
  allows against the line's limit, 1 / (23 + 29 byte times);
- pipelined: requests sent back to back, one every 29 byte times plus 5 %, on the full-duplex
  line: the rate the firmware sustains, every request answered, against 1 / (29 byte times).
"""

from __future__ import annotations

import itertools
import statistics
import struct
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from handctl.hardware.serial.protocol import (  # noqa: E402
    FrameDecoder,
    MsgType,
    encode_frame,
    encode_set_targets,
)

FIRMWARE = ROOT / "firmware"
ELF = FIRMWARE / "build" / "uno" / "firmware.elf"
HARNESS = FIRMWARE / "build" / "host" / "fw_simavr"
NOMINAL_BYTE_US = 10 / 115200 * 1e6  # 8N1
REQUEST = 5 + 16 + 2
REPLY = 5 + 4 + 1 + 16 + 1 + 2


def _run(script: list[tuple[float, bytes]], end_us: float) -> tuple[list[tuple[int, int]], float]:
    lines = [f"{round(t)} send {data.hex()}" for t, data in script] + [f"{round(end_us)} end"]
    t0 = time.perf_counter()
    out = subprocess.run(
        [str(HARNESS), str(ELF)],
        input="\n".join(lines) + "\n",
        capture_output=True,
        text=True,
        check=True,
        timeout=600,
    ).stdout
    wall = time.perf_counter() - t0
    rx = [
        (int(p[1]), int(p[2], 16)) for p in (ln.split() for ln in out.splitlines()) if p[0] == "rx"
    ]
    return rx, wall


def _replies(rx: list[tuple[int, int]], after_us: float) -> list[tuple[int, int, int]]:
    """(seq, first byte us, last byte us) of each SENSORS reply after ``after_us``."""
    decoder, out, start = FrameDecoder(), [], None
    for t, b in rx:
        if t < after_us:
            continue
        if start is None:
            start = t
        for f in decoder.feed(bytes([b])):
            if f.type == MsgType.SENSORS:
                out.append((f.seq, start, t))
            start = None
    return out


def _sustained_hz(replies: list[tuple[int, int, int]]) -> float:
    """Replies per second (Hz) over ``replies`` as :func:`_replies` gives them (times in us).

    Measured from the first byte of the first reply to the first byte of the last, so the
    span holds exactly ``len(replies) - 1`` reply periods; to the last one's last byte it
    would also hold one reply's own length, and a firmware that kept up with every request
    would read as about 0.5 % slower than offered over 200 requests.
    """
    if len(replies) < 2:
        return 0.0
    return (len(replies) - 1) * 1e6 / (replies[-1][1] - replies[0][1])


def main() -> dict:
    subprocess.run(
        ["make", "-s", "-C", str(FIRMWARE), "firmware", "simavr"], check=True, capture_output=True
    )
    pulses = [1000 + 100 * i for i in range(8)]
    t_start = 50_000.0

    # Lock-step at 50 Hz: each request on its own, so the turnaround is the firmware's alone.
    n = 50
    period = 20_000.0
    script = [
        (t_start + k * period, encode_frame(MsgType.SET_TARGETS, k, encode_set_targets(pulses)))
        for k in range(n)
    ]
    rx, wall = _run(script, t_start + n * period)
    replies = _replies(rx, t_start)
    assert [r[0] for r in replies] == list(range(n)), "a lock-step request went unanswered"
    # the line as the firmware drives it: spacing of reply bytes (UBRR rounding included)
    gaps = [b - a for (a, _), (b, _) in itertools.pairwise(rx) if 0 < b - a < 200]
    byte_us = statistics.median(gaps)
    # simavr delivers the request at the same byte rate: its last byte is REQUEST byte times in
    turnaround = [first - (t_start + seq * period + REQUEST * byte_us) for seq, first, _ in replies]
    line_lockstep_hz = 1e6 / ((REQUEST + REPLY) * byte_us)
    fw_lockstep_hz = 1e6 / ((REQUEST + REPLY) * byte_us + statistics.median(turnaround))

    # Pipelined: a request every 29 byte times + 5 %, for 200 cycles.
    n_pipe = 200
    gap_us = REPLY * byte_us * 1.05
    script = [
        (
            t_start + k * gap_us,
            encode_frame(MsgType.SET_TARGETS, k & 0xFF, encode_set_targets(pulses)),
        )
        for k in range(n_pipe)
    ]
    end = t_start + n_pipe * gap_us + 20_000
    rx_p, wall_p = _run(script, end)
    got = _replies(rx_p, t_start)
    answered = len(got)
    sustained_hz = _sustained_hz(got)
    status = encode_frame(MsgType.GET_STATUS, 1)
    rx_s, _ = _run([*script, (end, status)], end + 20_000)
    status_frames = [
        f
        for f in FrameDecoder().feed(bytes(b for t, b in rx_s if t >= end))
        if f.type == MsgType.STATUS
    ]
    rx_errors = struct.unpack_from("<H", status_frames[0].payload, 2)[0] if status_frames else -1

    return {
        "byte_time_us (measured, nominal 86.8)": round(byte_us, 1),
        "turnaround_median_us": round(statistics.median(turnaround), 1),
        "turnaround_max_us": round(max(turnaround), 1),
        "turnaround / byte time (median)": round(statistics.median(turnaround) / byte_us, 2),
        "lock-step line limit Hz": round(line_lockstep_hz, 1),
        "lock-step with firmware Hz": round(fw_lockstep_hz, 1),
        "lock-step firmware / line limit": round(fw_lockstep_hz / line_lockstep_hz, 3),
        "pipelined requests answered": f"{answered} of {n_pipe}",
        "pipelined rx_errors": rx_errors,
        "pipelined sustained Hz": round(sustained_hz, 1),
        "pipelined / offered (1 / gap)": round(sustained_hz * gap_us / 1e6, 3),
        "pipelined / line limit 1/(29 B)": round(sustained_hz / (1e6 / (REPLY * byte_us)), 3),
        "simavr simulated s per wall s": round((t_start + n * period) / 1e6 / wall, 2),
        "simavr wall s (pipelined run)": round(wall_p, 2),
    }


if __name__ == "__main__":
    for key, value in main().items():
        print(f"{key:<40} {value}")
