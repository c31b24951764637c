"""The nearest taught grasp: stage-1 targets without a network (``grasp --pattern taught``).

A taught pattern fits the object it was taught on; for another object the nearest one by size
and height is the simplest data-driven guess, and the baseline a network has to beat.
"""

from __future__ import annotations

import math
from pathlib import Path

from handctl.errors import HandctlError
from handctl.learn.records import GraspRecord
from handctl.objects import ObjectSpec
from handctl.profile import HandProfile
from handctl.units import m_to_in


def distance(profile: HandProfile, record: GraspRecord, obj: ObjectSpec, height_in: float) -> float:
    """How unlike two grasp situations are: normalised length, diameter and height, with a
    shape mismatch counted as a whole palm span (a sphere is not a short cylinder)."""
    dl = (record.length_m - obj.length_m) / profile.L_h_m
    dd = (record.diameter_m - obj.diameter_m) / profile.D_h_m
    dh = (record.height_in - height_in) / m_to_in(profile.L_h_m)
    shape = 0.0 if record.shape == obj.shape else 1.0
    return math.sqrt(dl * dl + dd * dd + dh * dh) + shape


def nearest_taught(
    profile: HandProfile, obj: ObjectSpec, height_in: float, *, db: str | Path | None = None
) -> GraspRecord:
    """The stored grasp of this hand (this profile version, as
    :func:`~handctl.learn.records.of_this_profile` tells) nearest ``obj`` at ``height_in``."""
    from handctl.learn.store import GraspStore

    with GraspStore(db, create=False) as store:
        records = store.grasps_of(profile)
        where = store.path
    if not records:
        raise HandctlError(
            f"no taught grasps of hand {profile.name} (this profile version) in {where}; "
            f"teach some first: handctl dataset generate --hand {profile.name}"
        )
    return min(records, key=lambda r: (distance(profile, r, obj, height_in), r.id or 0))
