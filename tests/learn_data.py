"""The simulated H2 data set the network tests learn from, taught once per test session.

The source's 28 training and test objects at its four heights, taught by the simulated
operator through ``handctl.learn.dataset.generate`` into a grasp store (two worker
processes, about 1 to 2 minutes). The store lands in pytest's session base directory, so
every test module that asks for it reuses the first one's file; under pytest-xdist in the
directory all workers of the run share, behind a file lock, so it is taught once per run and
not once per worker (pytest-xdist's documented recipe for a session fixture).
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

STORE_NAME = "h2-source-grasps.sqlite"


def h2_source_store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Path of a grasp store holding the source's data set taught on simulated H2."""
    from filelock import FileLock

    from handctl.learn import dataset
    from handctl.learn.store import GraspStore
    from handctl.profile import load_profile

    root = tmp_path_factory.getbasetemp()
    if os.environ.get("PYTEST_XDIST_WORKER"):
        root = root.parent  # each worker's base is a folder of the run's shared one
    path = root / STORE_NAME
    done = path.with_suffix(".done")
    with FileLock(str(path.with_suffix(".lock"))):  # the other workers wait for the first
        if done.exists():
            return path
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
        done.touch()
    return path
