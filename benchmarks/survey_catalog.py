"""Survey: how well the simulated hand grasps the whole catalog (not a timing benchmark).

For every catalog object at the source's four heights: the simulated operator teaches the
pattern (``teach --auto``), then the taught pattern is grasped open-loop and event-based, each
with the hold test. Prints one row per grasp and a summary per height and per hand, which
docs/simulation.md quotes. About 4 minutes per hand on two cores.

    python benchmarks/survey_catalog.py H2 [--workers 2]
"""

from __future__ import annotations

import argparse
from concurrent.futures import ProcessPoolExecutor

from handctl import session
from handctl.errors import HandctlError
from handctl.objects import catalog, check_graspable
from handctl.profile import load_profile

HEIGHTS_IN = (1.0, 1.5, 2.5, 3.5)


def one(job: tuple[str, str, float]) -> dict:
    hand, oid, height = job
    profile = load_profile(hand)
    obj = catalog()[oid]
    try:
        check_graspable(profile, obj, height)
    except HandctlError as exc:
        return {"object": oid, "height_in": height, "refused": str(exc)}
    taught = session.auto_teach(profile, obj, height)
    row: dict = {"object": oid, "height_in": height, "taught_held": taught.held}
    for controller in ("open-loop", "event"):
        result = session.grasp(profile, obj, height, targets=taught.pattern, controller=controller)
        row[controller] = {
            "held": result.success,
            "firm": result.firm,
            "slip_mm": None if result.hold is None else round(result.hold.displacement_mm, 1),
            "undergrasps": result.undergrasps,
        }
    return row


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("hand")
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()
    jobs = [(args.hand, oid, h) for oid in catalog() for h in HEIGHTS_IN]
    with ProcessPoolExecutor(args.workers) as pool:
        rows = list(pool.map(one, jobs))
    for row in rows:
        print(row)
    graspable = [r for r in rows if "refused" not in r]
    for h in HEIGHTS_IN:
        rs = [r for r in graspable if r["height_in"] == h]
        print(
            f"H = {h} in: taught held {sum(r['taught_held'] for r in rs)}/{len(rs)}, "
            f"open-loop {sum(r['open-loop']['held'] for r in rs)} "
            f"({sum(r['open-loop']['firm'] for r in rs)} firm), "
            f"event {sum(r['event']['held'] for r in rs)} "
            f"({sum(r['event']['firm'] for r in rs)} firm)"
        )


if __name__ == "__main__":
    main()
