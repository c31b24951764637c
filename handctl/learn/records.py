"""One taught grasp as data: what the store keeps and what the network learns from."""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Literal, get_args

if TYPE_CHECKING:
    from handctl.objects import ObjectSpec
    from handctl.profile import HandProfile

# Who taught a grasp: the simulated operator (auto), a first-party modality, any other modality
# plugin (operator), or a CSV import.
TaughtBy = Literal["auto", "keyboard", "voice", "glove", "operator", "imported"]
Role = Literal["train", "test", "unknown", "irregular", "custom"]

SIM_BACKEND = "sim"
"""The simulated hand's registered backend name (``handctl.backends``): grasps taught on it
hold simulated torques, not measurements of a physical hand."""

EMULATED_SUFFIX = "-emulated"
"""Appended to the backend name of a grasp taught through an emulator (``serial-emulated``:
``handctl emulate`` answered the serial backend): simulated torques on a real wire."""


def is_simulated(backend: str) -> bool:
    """Whether a grasp's ``backend`` is a simulation (the simulated hand, or any backend
    talking to an emulator), so its torques measure no physical hand."""
    return backend == SIM_BACKEND or backend.endswith(EMULATED_SUFFIX)


def recorded_digest(profile: HandProfile, backend: str) -> str:
    """The profile digest a grasp taught on ``backend`` is stored with.

    A physical hand's grasp (any backend that is not a simulation) records the profile's
    hardware digest, which leaves the simulator-only settings out: a change to how the
    simulator steps does not change what the servos and sensors of a real hand measured,
    so it must not orphan a lab's taught grasps (as it orphaned none of its calibration
    files). A simulated grasp, or one whose backend is unknown, records the full digest:
    its angles and torques came from that simulator.
    """
    return profile.hardware_digest if backend and not is_simulated(backend) else profile.digest


def of_this_profile(profile: HandProfile, record: GraspRecord) -> bool:
    """Whether ``record`` was taught with this version of ``profile`` (its hand and digest):
    the full digest, or for a physical hand's grasp the hardware digest
    (:func:`recorded_digest`)."""
    if record.hand.lower() != profile.name.lower():
        return False
    if record.profile_digest == profile.digest:
        return True
    return not is_simulated(record.backend) and record.profile_digest == profile.hardware_digest


def role_of(obj: ObjectSpec) -> Role:
    """The object's role in the data set; anything not in the source's split is custom."""
    return obj.role if obj.role in get_args(Role) else "custom"  # type: ignore[return-value]


@dataclass(frozen=True)
class GraspRecord:
    """A grasp pattern that held an object: inputs (object, height) and outputs (angles).

    Lengths in metres, height in inches below the index metacarpal (as the source measures
    it), angles in servo degrees per motor of ``hand``, torques in N*m (None for an unsensed
    motor). ``role`` is the object's role in the source's split (C22, S1, S6 are ``test``).
    ``backend`` is the registered name of the backend the grasp was taught on (``sim``,
    ``serial``, a plugin's), so simulated torques are told apart from a real hand's; ``""``
    when unknown (grasps stored before it was recorded, a CSV row without it).
    """

    hand: str
    profile_digest: str
    object_id: str
    shape: str
    length_m: float
    diameter_m: float
    height_in: float
    angles: dict[str, float]
    active: tuple[str, ...]
    taught_by: TaughtBy = "auto"
    role: Role = "custom"
    mass_kg: float | None = None
    torques_nm: dict[str, float | None] = field(default_factory=dict)
    note: str = ""
    backend: str = ""
    created_at: str = ""
    """ISO 8601 UTC time the grasp was stored (set by the store)."""
    id: int | None = None
    """Row id in the store (None until stored)."""

    @classmethod
    def of(
        cls,
        profile: HandProfile,
        obj: ObjectSpec,
        height_in: float,
        angles: Mapping[str, float],
        active: Iterable[str],
        **fields: Any,
    ) -> GraspRecord:
        """A record of ``obj`` held by ``profile``'s hand at ``height_in`` with ``angles``;
        ``active`` in the profile's motor order; other fields (role, note, ...) by name.
        ``role`` defaults to the object's (:func:`role_of`), so a grasp of a catalog test
        object taught by any modality is in the test split like a generated one."""
        chosen = set(active)
        fields.setdefault("role", role_of(obj))
        return cls(
            hand=profile.name,
            profile_digest=recorded_digest(profile, str(fields.get("backend", ""))),
            object_id=obj.id,
            shape=obj.shape,
            length_m=obj.length_m,
            diameter_m=obj.diameter_m,
            height_in=height_in,
            angles=dict(angles),
            active=tuple(m for m in profile.motor_names if m in chosen),
            **fields,
        )

    def to_json(self) -> dict[str, Any]:
        return {
            "id": self.id,
            "hand": self.hand,
            "profile_digest": self.profile_digest,
            "object": self.object_id,
            "shape": self.shape,
            "length_m": self.length_m,
            "diameter_m": self.diameter_m,
            "mass_kg": self.mass_kg,
            "height_in": self.height_in,
            "angles": dict(self.angles),
            "active": list(self.active),
            "taught_by": self.taught_by,
            "backend": self.backend,
            "role": self.role,
            "torques_nm": dict(self.torques_nm),
            "note": self.note,
            "created_at": self.created_at,
        }
