"""What the grasp network sees: its inputs per network kind, and taught grasps as arrays.

Network kinds follow the source work (its chapters 3 and 4):

- ``Cy``: cylinders only; inputs (L_o, D_o, H) in inches.
- ``Sp``: spheres only; inputs (L_o, D_o, H) in inches (for a sphere L_o = D_o).
- ``CySp``: any object ("non-discriminatory"); inputs (L_r, G_r, H): the object's length and
  diameter normalised by the hand's L_h and D_h, and H in inches.

H is the object height in inches below the index metacarpal, as everywhere in handctl.
Outputs are one angle per motor of the hand profile, in servo degrees, in profile order.

numpy only: the predictor and the CLI's input checks use this without importing torch.
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from handctl.errors import HandctlError
from handctl.units import m_to_in

if TYPE_CHECKING:
    from handctl.learn.records import GraspRecord
    from handctl.objects import ObjectSpec
    from handctl.profile import HandProfile

KINDS: tuple[str, ...] = ("Cy", "Sp", "CySp")

KIND_SHAPES: dict[str, tuple[str, ...] | None] = {
    "Cy": ("cylinder",),
    "Sp": ("sphere",),
    "CySp": None,  # any shape: the network is told sizes, not what the object is
}

INPUT_NAMES: dict[str, tuple[str, str, str]] = {
    "Cy": ("L_o_in", "D_o_in", "H_in"),
    "Sp": ("L_o_in", "D_o_in", "H_in"),
    "CySp": ("L_r", "G_r", "H_in"),
}

N_INPUTS = 3


def check_kind(kind: str) -> str:
    """The canonical kind name for ``kind`` (case-insensitive), or HandctlError."""
    by_lower = {k.lower(): k for k in KINDS}
    canonical = by_lower.get(kind.strip().lower())
    if canonical is None:
        raise HandctlError(f"unknown network kind {kind!r}; kinds: {', '.join(KINDS)}")
    return canonical


def accepts(kind: str, shape: str) -> bool:
    """Whether a network of ``kind`` is meant for objects of ``shape``."""
    shapes = KIND_SHAPES[kind]
    return shapes is None or shape in shapes


def input_row(
    kind: str, length_m: float, diameter_m: float, height_in: float, profile: HandProfile
) -> tuple[float, float, float]:
    """The network inputs for one object at one height (see the module docstring)."""
    if kind == "CySp":
        return (length_m / profile.L_h_m, diameter_m / profile.D_h_m, float(height_in))
    return (m_to_in(length_m), m_to_in(diameter_m), float(height_in))


def object_inputs(
    kind: str, obj: ObjectSpec, height_in: float, profile: HandProfile
) -> tuple[float, float, float]:
    """:func:`input_row` for an :class:`~handctl.objects.ObjectSpec`."""
    return input_row(kind, obj.length_m, obj.diameter_m, height_in, profile)


def closing_motors(profile: HandProfile) -> list[str]:
    """Motors that close onto the object (and so can be active or not), in profile order.

    An aimed motor (``teach_aim``, H2's T2 abduction) is positioned, never closed: its
    angle comes from the regression alone and it is never counted as active.
    """
    return [m.name for m in profile.motors if not m.teach_aim]


@dataclass(frozen=True)
class GraspArrays:
    """Taught grasps of one kind as arrays, rows in the order given.

    ``x``: [n, 3] network inputs; ``y``: [n, n_motors] taught angles (servo degrees, profile
    motor order); ``active``: [n, n_motors] whether each motor touched the object.
    """

    kind: str
    motors: tuple[str, ...]
    x: np.ndarray
    y: np.ndarray
    active: np.ndarray
    objects: tuple[str, ...]
    roles: tuple[str, ...]
    heights_in: tuple[float, ...]

    def __len__(self) -> int:
        return int(self.x.shape[0])

    def subset(self, rows: Sequence[int] | np.ndarray) -> GraspArrays:
        """The rows ``rows`` (indices or a boolean mask), as a new GraspArrays."""
        idx = np.flatnonzero(rows) if np.asarray(rows).dtype == bool else np.asarray(rows, int)
        return GraspArrays(
            kind=self.kind,
            motors=self.motors,
            x=self.x[idx],
            y=self.y[idx],
            active=self.active[idx],
            objects=tuple(self.objects[i] for i in idx),
            roles=tuple(self.roles[i] for i in idx),
            heights_in=tuple(self.heights_in[i] for i in idx),
        )

    def with_role(self, *roles: str) -> GraspArrays:
        """The rows whose object role is one of ``roles``."""
        return self.subset(np.array([r in roles for r in self.roles], dtype=bool))


def _canonical_key(rec: GraspRecord, motors: Sequence[str]) -> tuple[Any, ...]:
    """Sort key of a record by content alone (never its row id or time of storing)."""
    return (
        rec.object_id,
        float(rec.height_in),
        rec.shape,
        float(rec.length_m),
        float(rec.diameter_m),
        tuple(float(rec.angles.get(m, math.nan)) for m in motors),
        tuple(m in rec.active for m in motors),
    )


def grasp_arrays(kind: str, records: Sequence[GraspRecord], profile: HandProfile) -> GraspArrays:
    """The records a network of ``kind`` learns from, as arrays.

    Records of another hand (names compared case-insensitively), or of a shape the kind
    does not take, are left out. A record that lacks an angle for one of the profile's
    motors raises HandctlError naming it.

    Rows come in a canonical order (object, height, angles), not the store's: the store
    keeps grasps in the order parallel teaching finished them, and floating-point sums over
    rows in another order train a network that differs in its last bits, which a grasp in
    simulation can turn into a different outcome. Same data, same model, on every machine.
    """
    kind = check_kind(kind)
    motors = tuple(profile.motor_names)
    records = sorted(records, key=lambda r: _canonical_key(r, motors))
    xs: list[tuple[float, float, float]] = []
    ys: list[list[float]] = []
    acts: list[list[bool]] = []
    objects: list[str] = []
    roles: list[str] = []
    heights: list[float] = []
    for rec in records:
        # Hand names match case-insensitively, as the store selects them and
        # records.of_this_profile compares them: a CSV imported with hand 'h2' is H2's, and
        # was dropped here without a word after the store had handed it over.
        if rec.hand.lower() != profile.name.lower() or not accepts(kind, rec.shape):
            continue
        missing = [m for m in motors if m not in rec.angles]
        if missing:
            raise HandctlError(
                f"grasp {rec.id if rec.id is not None else rec.object_id} of {rec.object_id} "
                f"has no angle for motor(s) {', '.join(missing)} of hand {profile.name}"
            )
        xs.append(input_row(kind, rec.length_m, rec.diameter_m, rec.height_in, profile))
        ys.append([float(rec.angles[m]) for m in motors])
        acts.append([m in rec.active for m in motors])
        objects.append(rec.object_id)
        roles.append(rec.role)
        heights.append(float(rec.height_in))
    n_motors = len(motors)
    return GraspArrays(
        kind=kind,
        motors=motors,
        x=np.asarray(xs, dtype=np.float64).reshape(-1, N_INPUTS),
        y=np.asarray(ys, dtype=np.float64).reshape(-1, n_motors),
        active=np.asarray(acts, dtype=bool).reshape(-1, n_motors),
        objects=tuple(objects),
        roles=tuple(roles),
        heights_in=tuple(heights),
    )


def dataset_sha256(data: GraspArrays) -> str:
    """SHA-256 of a training set's content (inputs, angles, activity, objects), row-order
    independent, so a model names exactly the data it was fitted to."""
    rows = sorted(
        json.dumps(
            [
                obj,
                [round(float(v), 9) for v in x],
                [round(float(v), 6) for v in y],
                [bool(a) for a in act],
            ]
        )
        for obj, x, y, act in zip(data.objects, data.x, data.y, data.active, strict=True)
    )
    blob = json.dumps({"kind": data.kind, "motors": list(data.motors), "rows": rows})
    return hashlib.sha256(blob.encode()).hexdigest()
