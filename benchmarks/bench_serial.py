"""Serial control loop over the emulator at 115200 baud: cycle rate against the line's byte
budget, both protocols; delay from a threshold crossing to the stop command on the wire.

The emulator runs as ``handctl emulate`` in its own process (as a user runs it; in-process it
would share this interpreter's lock with the host) on a real pseudo-terminal, and holds each
reply until the request and the reply would have crossed a 115200 baud line (10 bits a
byte), so the rate is bounded the way a real line bounds it. The baseline, computed for the
same frames in the same run, is the byte-budget limit of the lock-step cycle: 11520 bytes/s
over (request + reply bytes).

- rate: cycles/s over 400 cycles with four fingers closing, host pacing off (as fast as the
  line allows), against that limit; also the rate with the in-process emulator and line
  timing off, which is what host and emulator cost by themselves (mostly the physics step);
- stop delay: an event-based H2 grasp of C22 at 2.5 in (its taught pattern) paced in real time
  at 50 Hz over the firmware protocol; for every threshold event, the wall time from the reply
  carrying the crossing reading to the write of the frame that holds that motor's pulse.
"""

from __future__ import annotations

import contextlib
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from handctl import session  # noqa: E402
from handctl.control.controllers import EventBasedController  # noqa: E402
from handctl.control.plan import Event, GraspPlan  # noqa: E402
from handctl.control.runner import run_grasp  # noqa: E402
from handctl.hardware.serial.backend import SerialHand  # noqa: E402
from handctl.hardware.serial.emulator import Emulator  # noqa: E402
from handctl.objects import catalog  # noqa: E402
from handctl.profile import load_profile  # noqa: E402

BAUD = 115200
CYCLES = 400


@contextlib.contextmanager
def _emulate(link: Path, *args: str) -> Iterator[None]:
    """``handctl emulate`` in its own process, until the block ends."""
    cmd = [sys.executable, "-m", "handctl", "emulate", "--link", str(link), "--baud", str(BAUD)]
    proc = subprocess.Popen(
        [*cmd, *args], cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True
    )
    try:
        for _ in range(600):
            if link.is_symlink() or proc.poll() is not None:
                break
            time.sleep(0.05)
        if not link.is_symlink():
            raise RuntimeError(f"handctl emulate did not start: {proc.stderr.read()}")
        yield
    finally:
        proc.terminate()
        proc.wait(timeout=30)


def _rate(profile, protocol: str, folder: Path, line_timing: bool) -> tuple[float, int, int]:
    link = folder / f"hand-{protocol}-{int(line_timing)}"
    emulator = (
        _emulate(link, "--protocol", protocol)
        if line_timing
        else Emulator(profile, link, protocol=protocol, baudrate=BAUD, line_timing=False)
    )
    with (
        emulator,
        SerialHand(profile, str(link), protocol=protocol, baudrate=BAUD, pace=False) as hand,
    ):
        for _ in range(20):
            hand.step()
        t0 = time.perf_counter()
        for k in range(CYCLES):
            angle = 10.0 + 60.0 * (k % 100) / 100
            hand.command({"I": angle, "M": angle, "R": angle, "P": angle})
            hand.step()
        wall = time.perf_counter() - t0
        tx, rx = hand.cycle_bytes()
    return CYCLES / wall, tx, rx


Exchange = tuple[int, float, float, tuple[int, ...]]
"""One logged cycle: (tick, write time s, reply time s, pulses us); the reply is the reading of
that tick (``t_s = tick * period``)."""


def _stop_delays(
    events: Iterable[Event], log: Sequence[Exchange], period: float, names: Sequence[str]
) -> tuple[list[float], list[int]]:
    """For each threshold event, the wall time (s) from the reply that carried the crossing
    reading to the write of the first frame that no longer closes that motor, and how many
    ticks later that frame went out (1: with the next cycle).

    Event times are seconds since the grasp began, which began at tick 0 (the reset's
    reading), so an event at ``t`` was seen in the reply of tick ``round(t / period)``; of
    that tick's exchanges (a suspect sensor is read again) the last gave the reading.
    """
    delays, ticks = [], []
    for e in events:
        if e.kind != "threshold":
            continue
        k = round(e.t / period)
        seen = [n for n, x in enumerate(log) if x[0] == k]
        if not seen:
            continue
        i = seen[-1]
        m = names.index(e.motor)
        for j in range(i + 1, len(log)):
            if log[j][3][m] <= log[j - 1][3][m]:  # the first frame that no longer closes it
                delays.append(log[j][1] - log[i][2])
                ticks.append(log[j][0] - k)
                break
    return delays, ticks


def _stop_delay(profile, folder: Path) -> dict[str, float]:
    obj = catalog()["C22"]
    taught = session.auto_teach(profile, obj, 2.5)
    plan = GraspPlan.from_targets(profile, taught.pattern, source="bench")
    link = folder / "hand-delay"
    with (
        _emulate(link, "--object", obj.id, "--height", "2.5"),
        SerialHand(profile, str(link), baudrate=BAUD, pace=True) as hand,
    ):
        log: list[Exchange] = []
        driver = hand.driver
        assert driver is not None
        exchange = driver.exchange

        def timed(pulses: tuple[int, ...]) -> object:
            # The backend counts the tick up after the exchange: this is the tick whose
            # reading the reply becomes.
            tick, t_write = hand._tick, time.perf_counter()
            sample = exchange(pulses)
            log.append((tick, t_write, time.perf_counter(), tuple(pulses)))
            return sample

        driver.exchange = timed  # type: ignore[method-assign]
        hand.reset()
        log.clear()
        result = run_grasp(
            hand, EventBasedController(profile, plan), plan, object_name="C22", height_in=2.5
        )
    period = hand.control_period_s
    delays, ticks = _stop_delays(result.events, log, period, profile.motor_names)
    return {
        "thresholds_seen": len(delays),
        "stop_delay_mean_ms": round(1000 * statistics.fmean(delays), 2) if delays else None,
        "stop_delay_max_ms": round(1000 * max(delays), 2) if delays else None,
        "stop_delay_max_periods": round(max(delays) / period, 3) if delays else None,
        "stop_delay_max_cycles": max(ticks) if ticks else None,
        "grasp_held": result.success,
    }


def main() -> dict:
    profile = load_profile("H2")
    out: dict = {}
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        for protocol in ("firmware", "maestro"):
            rate, tx, rx = _rate(profile, protocol, folder, line_timing=True)
            bare, _, _ = _rate(profile, protocol, folder, line_timing=False)
            limit = BAUD / 10 / (tx + rx)
            out[f"{protocol}_bytes_per_cycle"] = f"{tx} + {rx}"
            out[f"{protocol}_limit_hz"] = round(limit, 1)
            out[f"{protocol}_rate_hz"] = round(rate, 1)
            out[f"{protocol}_rate_vs_limit"] = round(rate / limit, 3)
            out[f"{protocol}_rate_no_line_hz"] = round(bare, 1)
        out.update(_stop_delay(profile, folder))
    return out


if __name__ == "__main__":
    for key, value in main().items():
        print(f"{key:<32} {value}")
