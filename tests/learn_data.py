"""The simulated H2 data set the network tests learn from, taught once per test session.

The source's 28 training and test objects at its four heights, taught by the simulated
operator through ``handctl.learn.dataset.generate`` into a grasp store (two worker
processes, about 2 to 3 minutes of CPU). The store lands in pytest's session base directory,
so every test module that asks for it reuses the first one's file; under pytest-xdist in the
directory all workers of the run share, behind a file lock, so it is made once per run and
not once per worker (pytest-xdist's documented recipe for a session fixture).

Teaching it is the largest single cost of the test suite, so a copy of its output is kept
in ``tests/data/h2-source-grasps.sqlite`` and used while it was taught under the H2 profile
as it is now (every grasp's profile digest matches). The network tests test learning, not
the simulator, and the copy is exactly what ``generate`` stored. After a change to the
profile it is stale and the store is taught again (a note says so); after a change to the
simulator that leaves the profile alone, refresh it by hand:

    python -m tests.learn_data
"""

from __future__ import annotations

import os
import shutil
import sqlite3
import sys
from pathlib import Path

import pytest

STORE_NAME = "h2-source-grasps.sqlite"
FIXTURE = Path(__file__).resolve().parent / "data" / STORE_NAME


def _teach(path: Path) -> None:
    """Teach the data set into a new store at ``path``."""
    from handctl.learn import dataset
    from handctl.learn.store import GraspStore
    from handctl.profile import load_profile

    profile = load_profile("H2")
    path.unlink(missing_ok=True)  # a run interrupted half-way starts again
    with GraspStore(path) as store:
        dataset.generate(
            profile,
            dataset.dataset_objects(),
            dataset.DEFAULT_HEIGHTS_IN,
            store=store,
            workers=min(2, os.cpu_count() or 1),
        )


def _fixture_is_current() -> bool:
    """Whether the kept copy holds grasps taught under the H2 profile as it is now."""
    from handctl.profile import load_profile

    if not FIXTURE.is_file():
        return False
    with sqlite3.connect(f"file:{FIXTURE}?mode=ro", uri=True) as conn:
        digests = {row[0] for row in conn.execute("SELECT DISTINCT profile_digest FROM grasps")}
    return digests == {load_profile("H2").digest}


def h2_source_store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Path of a grasp store holding the source's data set taught on simulated H2."""
    from filelock import FileLock

    root = tmp_path_factory.getbasetemp()
    if os.environ.get("PYTEST_XDIST_WORKER"):
        root = root.parent  # each worker's base is a folder of the run's shared one
    path = root / STORE_NAME
    done = path.with_suffix(".done")
    with FileLock(str(path.with_suffix(".lock"))):  # the other workers wait for the first
        if done.exists():
            return path
        if _fixture_is_current():
            shutil.copyfile(FIXTURE, path)
        else:
            print(
                f"\n{FIXTURE.name} was taught under another H2 profile: teaching the data set "
                "again (refresh the copy: python -m tests.learn_data)",
                file=sys.stderr,
            )
            _teach(path)
        done.touch()
    return path


if __name__ == "__main__":
    FIXTURE.parent.mkdir(exist_ok=True)
    tmp = FIXTURE.with_suffix(".tmp")
    _teach(tmp)
    with sqlite3.connect(tmp) as conn:
        conn.execute("PRAGMA wal_checkpoint(TRUNCATE)")
        conn.execute("PRAGMA journal_mode=DELETE")  # one self-contained file to keep
    os.replace(tmp, FIXTURE)
    print(f"wrote {FIXTURE}")
