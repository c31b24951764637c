"""Data set generation: simulated teaches per second per core, and scaling from 1 to 2 workers.

``dataset.generate`` on H2 over 6 catalog objects x 2 heights (12 simulated teaches, each with
its 2 s hold test), into a fresh store, once with one worker process and once with two. The
wall time includes starting the spawned workers (each imports handctl and PyBullet) and
committing every held grasp, as a user of ``handctl dataset generate`` sees it. Best of two
runs per worker count. Per core = teaches per second / workers. The machine is shared, so the
CPU time the workers used (``getrusage`` of the reaped children) is reported too: teaches per
CPU second does not depend on what else runs, the wall-clock figures do.

Aim: scaling 1 -> 2 workers >= 1.8 (teaches are independent; only the store is shared).
"""

from __future__ import annotations

import resource
import tempfile
import time
from pathlib import Path

from handctl.learn.dataset import generate
from handctl.learn.store import GraspStore
from handctl.objects import catalog
from handctl.profile import load_profile

OBJECTS = ("C4", "C12", "C20", "C22", "S2", "S3")
HEIGHTS_IN = (2.5, 3.5)
REPEATS = 2


def _children_cpu_s() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def _run(workers: int, tmp: Path) -> tuple[float, int, int, float]:
    profile = load_profile("H2")
    objects = [catalog()[oid] for oid in OBJECTS]
    db = tmp / f"bench-{workers}-{time.perf_counter_ns()}.sqlite"
    with GraspStore(db) as store:
        cpu0, t0 = _children_cpu_s(), time.perf_counter()
        result = generate(profile, objects, HEIGHTS_IN, store=store, workers=workers)
        wall = time.perf_counter() - t0
        cpu = _children_cpu_s() - cpu0  # the pool has joined its workers by now
    simulated = result.jobs - sum(s.reason.startswith("refused") for s in result.skipped)
    return wall, simulated, result.count, cpu


def main() -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        one = min(_run(1, Path(tmp)) for _ in range(REPEATS))
        two = min(_run(2, Path(tmp)) for _ in range(REPEATS))
    wall_1, teaches, stored, cpu_1 = one
    wall_2, cpu_2 = two[0], two[3]
    return {
        "teaches": teaches,
        "grasps_stored": stored,
        "wall_1_worker_s": round(wall_1, 2),
        "wall_2_workers_s": round(wall_2, 2),
        "teaches_per_s_per_core_1_worker": round(teaches / wall_1, 2),
        "teaches_per_s_per_core_2_workers": round(teaches / wall_2 / 2, 2),
        "scaling_1_to_2_workers": round(wall_1 / wall_2, 2),
        "worker_cpu_s_per_teach_1_worker": round(cpu_1 / teaches, 3),
        "worker_cpu_s_per_teach_2_workers": round(cpu_2 / teaches, 3),
        "teaches_per_worker_cpu_s": round(2 * teaches / (cpu_1 + cpu_2), 2),
    }


if __name__ == "__main__":
    print(main())
