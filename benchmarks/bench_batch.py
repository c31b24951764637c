"""Batch grasps: trials per second per core, scaling from 1 to 2 workers, pool overhead.

``run_batch`` on H2 over a fixed plan of 8 trials (C22, S1, UC1, US1 at 2.5 in; scripted
targets; open-loop and event-based; the source's 2 s hold), into a fresh results file each
time, with one worker process and with two. Only the trial phase is timed (the run also
teaches each object once for the report's reference; that is the data-set benchmark's
business). Each trial opens a fresh simulated hand, grasps, hold-tests, renders a 320x240
snapshot and is committed. Best of two runs each. The baseline is the same 8 trials run one
after another in this process by :func:`run_trial` with no pool and no store, also best of
two (until 2026-12-15 one run, against the pools' best of two): ``pool / serial`` is what
the pool, the pickling and the per-trial commit cost. Each trial's own CPU time
(``process_time`` in the worker, stored with the trial) does not depend on what else runs
on the shared machine; wall times and the scaling do, so the load average at the start is
reported with them.

Aim: scaling 1 -> 2 workers >= 1.8 (trials are independent).
"""

from __future__ import annotations

import os
import tempfile
import time
from dataclasses import replace
from pathlib import Path

from handctl.experiments.plan import load_plan
from handctl.experiments.predictors import Prepared, targets_for
from handctl.experiments.results import ResultStore
from handctl.experiments.runner import TrialJob, run_batch, run_trial
from handctl.experiments.trials import expand

PLAN = """
[plan]
name = "bench"
hand = "H2"
heights_in = [2.5]
controllers = ["open-loop", "event"]
hold_s = 2.0

[[predictor]]
name = "scripted"
angles = { T1 = 138, T3 = 8, T4 = 40, I = 45, M = 50, R = 45, P = 40 }

[[object]]
id = "C22"

[[object]]
id = "S1"

[[object]]
id = "UC1"

[[object]]
id = "US1"
"""
REPEATS = 2
"""Runs of each: the serial baseline and each pool size (best of these)."""


def _pooled(plan_path: Path, tmp: Path, workers: int) -> tuple[float, int, float]:
    """Trial-phase wall time, trials, and the workers' own CPU seconds for those trials."""
    plan = load_plan(plan_path)
    out = tmp / f"bench-{workers}-{time.perf_counter_ns()}.sqlite"
    run = run_batch(plan, out, workers=workers)
    with ResultStore(out, create=False) as store:
        cpu = sum(r["cpu_s"] for r in store.rows())
    return run.phases["trials_s"], run.new_trials, cpu


def _serial(plan_path: Path) -> tuple[float, float, int]:
    plan = load_plan(plan_path)
    trials, _ = expand(plan, {"scripted": None})
    spec = plan.predictors[0]
    jobs = []
    for tr in trials:
        angles, active = targets_for(Prepared(), plan, spec, tr.object, tr.height_in, {})
        tr = replace(tr, targets=angles, active=active)
        jobs.append(TrialJob(plan.profile, "sim", tr, plan.hold_s, False, True))
    run_trial(jobs[0])  # imports and the renderer's first frame, as a warm worker has them
    runs = []
    for _ in range(REPEATS):  # best of as many runs as each pool gets, so the ratio is fair
        t0, cpu0 = time.perf_counter(), time.process_time()
        for job in jobs:
            run_trial(job)
        runs.append((time.perf_counter() - t0, time.process_time() - cpu0))
    wall, cpu = min(runs)
    return wall, cpu, len(jobs)


def main() -> dict:
    load = os.getloadavg()[0]
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        plan_path = tmp / "bench.toml"
        plan_path.write_text(PLAN)
        serial_s, serial_cpu, n = _serial(plan_path)
        one = min(_pooled(plan_path, tmp, 1) for _ in range(REPEATS))
        two = min(_pooled(plan_path, tmp, 2) for _ in range(REPEATS))
    wall_1, trials, cpu_1 = one
    wall_2, _, cpu_2 = two
    return {
        "load_average_at_start": round(load, 2),
        "trials": trials,
        "serial_in_process_s": round(serial_s, 2),
        "serial_cpu_s_per_trial": round(serial_cpu / n, 3),
        "trial_phase_1_worker_s": round(wall_1, 2),
        "trial_phase_2_workers_s": round(wall_2, 2),
        "trials_per_s_per_core_1_worker": round(trials / wall_1, 3),
        "trials_per_s_per_core_2_workers": round(trials / wall_2 / 2, 3),
        "scaling_1_to_2": round(wall_1 / wall_2, 2),
        "pool_1_worker_over_serial_wall": round(wall_1 / serial_s * n / trials, 2),
        "worker_cpu_s_per_trial_1_worker": round(cpu_1 / trials, 3),
        "worker_cpu_s_per_trial_2_workers": round(cpu_2 / trials, 3),
        "trials_per_cpu_s": round(trials / cpu_1, 3),
    }


if __name__ == "__main__":
    print(main())
