"""The Ray executor runs the same trials as the process pool and stores the same results."""

from __future__ import annotations

from pathlib import Path

import pytest

from handctl.experiments.plan import load_plan
from handctl.experiments.results import ResultStore
from handctl.experiments.runner import run_batch

ray = pytest.importorskip("ray", reason="ray is in the dev extra (pip install -e '.[dev]')")

PLAN = """
[plan]
name = "ray-vs-pool"
hand = "H2"
heights_in = [2.5]
controllers = ["open-loop", "event"]
hold_s = 0.5
seed = 11

[[predictor]]
name = "short"
angles = { T1 = 138, T3 = 8, T4 = 40, I = 30, M = 35, R = 30 }

[[object]]
id = "S1"
"""

# Wall and CPU time and the time a row was written differ from run to run; nothing else may.
VOLATILE = ("wall_s", "cpu_s", "created_at")


def _rows(path: Path) -> dict[str, dict]:
    with ResultStore(path, create=False) as store:
        rows = store.rows(with_blobs=True)
        taught = store.taught()
    out = {}
    for r in rows:
        for k in VOLATILE:
            r.pop(k)
        out[r["key"]] = r
    return {"rows": out, "taught": taught}


def test_ray_and_process_pool_agree(tmp_path: Path) -> None:
    plan_path = tmp_path / "plan.toml"
    plan_path.write_text(PLAN)
    plan = load_plan(plan_path)
    pool = run_batch(plan, tmp_path / "pool.sqlite", workers=2, executor="process")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        on_ray = run_batch(plan, tmp_path / "ray.sqlite", workers=2, executor="ray")
    finally:
        ray.shutdown()
    assert pool.new_trials == on_ray.new_trials == 2
    assert on_ray.executor == "ray" and on_ray.workers == 2
    a, b = _rows(tmp_path / "pool.sqlite"), _rows(tmp_path / "ray.sqlite")
    assert a["taught"] == b["taught"] and len(a["taught"]) == 1
    assert set(a["rows"]) == set(b["rows"])
    for key, row in a["rows"].items():
        other = b["rows"][key]
        # Same seed, same trial: the same grasp to the last stored digit, trace included.
        assert row["result"] == other["result"], key
        assert row["trace"] == other["trace"], key
        assert row == other, key
    # And the trials really ran: open-loop left the short index where it was sent; the
    # event-based torque stage moved it on (to the sphere, or to its limit and open again).
    ol = a["rows"]["S1|2.5|short|open-loop|nominal|0"]["result"]["motors"]["I"]
    ev = a["rows"]["S1|2.5|short|event|nominal|0"]["result"]["motors"]["I"]
    assert ol["stopped_by"] == "target" and ol["final_deg"] == 30.0
    assert ev["stopped_by"] in ("torque", "limit")
