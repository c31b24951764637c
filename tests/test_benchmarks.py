"""The arithmetic of the benchmarks (benchmarks/), checked on made-up measurements: the
benchmarks themselves are run by ``make bench``, never by the tests."""

from __future__ import annotations

import itertools
from pathlib import Path
from types import SimpleNamespace

import pytest

from benchmarks import bench_batch, bench_firmware, bench_serial, bench_trial
from benchmarks import run as bench_run
from handctl.control.plan import Event, GraspPlan
from handctl.profile import load_profile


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


def _serial_log(stop_tick: int, motor: int, ticks: int = 10) -> list[bench_serial.Exchange]:
    """Ticks 1..ticks paced at 20 ms, each reply 2 ms + 0.5 ms a tick after its write (so
    no two cycles look alike); ``motor``'s pulse rises by 10 us a tick until ``stop_tick``,
    whose frame and the later ones hold it."""
    log = []
    for tick in range(1, ticks + 1):
        pulses = [1500] * 8
        pulses[motor] = 1000 + 10 * min(tick, stop_tick - 1)
        log.append((tick, 0.020 * tick, 0.020 * tick + 0.002 + 0.0005 * tick, tuple(pulses)))
    return log


def test_serial_stop_delay_runs_from_the_crossing_reply_to_the_next_write() -> None:
    names = ["T1", "T2", "T3", "T4", "I", "M", "R", "P"]
    # Crossing seen in tick 4's reply (t = 4 periods); the stop went out with tick 5.
    log = _serial_log(stop_tick=5, motor=4)
    events = [Event(0.080, "I", "threshold"), Event(0.080, "M", "contact")]
    delays, ticks = bench_serial._stop_delays(events, log, 0.020, names)
    assert ticks == [1]
    assert delays == [pytest.approx(0.100 - 0.084)]


def test_serial_stop_delay_sees_a_stop_one_cycle_late() -> None:
    names = ["T1", "T2", "T3", "T4", "I", "M", "R", "P"]
    log = _serial_log(stop_tick=6, motor=4)
    delays, ticks = bench_serial._stop_delays([Event(0.080, "I", "threshold")], log, 0.020, names)
    assert ticks == [2]
    assert delays == [pytest.approx(0.120 - 0.084)]


def test_serial_stop_delay_takes_the_last_reply_of_a_tick_read_twice() -> None:
    names = ["T1", "T2", "T3", "T4", "I", "M", "R", "P"]
    log = _serial_log(stop_tick=5, motor=4)
    # Tick 4's sensors were read again at once (same pulses): that reply gave the reading.
    again = (4, 0.0845, 0.0885, log[3][3])
    log.insert(4, again)
    delays, ticks = bench_serial._stop_delays([Event(0.080, "I", "threshold")], log, 0.020, names)
    assert ticks == [1]
    assert delays == [pytest.approx(0.100 - 0.0885)]


def test_trial_baseline_times_only_the_steps_the_trial_wall_time_covers(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    # A clock that ticks once a call: each timed stepSimulation then adds exactly 1 s.
    clock = itertools.count()
    monkeypatch.setattr(bench_trial, "time", SimpleNamespace(perf_counter=lambda: next(clock)))
    monkeypatch.setattr(bench_trial, "pb", SimpleNamespace(stepSimulation=lambda **kw: None))
    timer = bench_trial._TimedPyBullet()
    profile = load_profile("H2")

    class Hand:
        def __init__(self) -> None:
            self.profile = profile
            self.physics_steps = 0

        def reset(self) -> None:  # the reset steps the scene too, before the trial begins
            timer.stepSimulation(physicsClientId=0)

        def load_object(self, obj: object, height_m: float) -> None:
            pass

    def grasp(hand: Hand, *args: object, **kwargs: object) -> SimpleNamespace:
        for _ in range(3):
            timer.stepSimulation(physicsClientId=0)
            hand.physics_steps += 1
        return SimpleNamespace(hold=object(), duration_s=0.012)

    monkeypatch.setattr(bench_trial, "run_grasp", grasp)
    plan = GraspPlan.from_targets(profile, bench_trial.PATTERN, source="test")
    assert bench_trial._timed(Hand(), plan, timer) == 3  # type: ignore[arg-type]


def test_runner_refuses_an_unknown_benchmark_name_before_running_any(
    capsys: pytest.CaptureFixture[str],
) -> None:
    # "trial" is real, "trail" is not: nothing may run, and the error names the bad value.
    assert bench_run.main(["trial", "trail"]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    err = captured.err.strip()
    assert len(err.splitlines()) == 1
    assert "'trail'" in err
    assert "batch, dataset, firmware" in err


def test_batch_serial_baseline_is_the_best_of_as_many_runs_as_each_pool(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    plan_path = tmp_path / "bench.toml"
    plan_path.write_text(bench_batch.PLAN)
    ran: list[object] = []
    monkeypatch.setattr(bench_batch, "run_trial", ran.append)
    # Two timed runs of the 8 trials: 10 s then 5 s of wall, 3 s then 2 s of CPU.
    walls, cpus = iter([0.0, 10.0, 20.0, 25.0]), iter([0.0, 3.0, 3.0, 5.0])
    monkeypatch.setattr(
        bench_batch,
        "time",
        SimpleNamespace(perf_counter=lambda: next(walls), process_time=lambda: next(cpus)),
    )
    assert bench_batch._serial(plan_path) == (5.0, 2.0, 8)
    assert len(ran) == 1 + bench_batch.REPEATS * 8  # one warm-up trial, then the runs


def test_runner_names_the_cpu_model_from_cpuinfo(tmp_path: Path) -> None:
    info = tmp_path / "cpuinfo"
    info.write_text(
        "processor\t: 0\nvendor_id\t: GenuineIntel\n"
        "model name\t: Intel(R) Xeon(R) CPU @ 2.20GHz\nprocessor\t: 1\n"
    )
    assert bench_run._cpu_model(info) == "Intel(R) Xeon(R) CPU @ 2.20GHz"
    # No such file (not Linux): still a name, never an exception.
    assert bench_run._cpu_model(tmp_path / "missing")
