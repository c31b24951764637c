"""Trials: one grasp each, object x height x predictor x controller x condition x repeat.

A trial's ``key`` names it within its plan and is what the results store uses to resume:
a trial whose key is stored is not run again. Its ``seed`` (the simulator's noise) is a
function of the plan's seed and the key only, so results do not depend on which worker ran
which trial, in which order, or on which executor.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from typing import Any

from handctl.errors import HandctlError
from handctl.experiments.plan import KEY_SEPARATOR, BatchPlan, ConditionSection, PredictorSpec
from handctl.learn.features import accepts
from handctl.objects import ObjectSpec, check_graspable

OBJECT_CLASSES = {
    "train": "training",
    "test": "test",
    "unknown": "unknown",
    "irregular": "irregular",
}
"""Report classes by catalog role (the source's tables group objects this way)."""


def object_class(obj: ObjectSpec) -> str:
    return OBJECT_CLASSES.get(obj.role, "custom")


def trial_key(
    obj: str, height_in: float, predictor: str, controller: str, condition: str, repeat: int
) -> str:
    """``OBJECT|HEIGHT|PREDICTOR|CONTROLLER|CONDITION|REPEAT`` (height in inches, 6 significant
    digits). Unambiguous because a plan refuses names holding the separator; the format is
    what results files store, so files from every earlier run still resume."""
    parts = (obj, f"{height_in:g}", predictor, controller, condition, str(repeat))
    return KEY_SEPARATOR.join(parts)


def trial_seed(plan_seed: int, key: str) -> int:
    """A 31-bit seed from the plan's seed and the trial key (order-independent)."""
    digest = hashlib.sha256(f"{plan_seed}|{key}".encode()).digest()
    return int.from_bytes(digest[:4], "big") & 0x7FFFFFFF


@dataclass(frozen=True)
class Trial:
    """One grasp to run. Heights in inches, offsets in metres, drift in volts."""

    key: str
    object: ObjectSpec
    height_in: float
    predictor: str
    controller: str
    condition: ConditionSection
    repeat: int
    seed: int
    targets: dict[str, float] | None = None
    """Stage-1 targets (servo degrees); None until the predictor has given them."""
    active: tuple[str, ...] | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def mass_kg(self) -> float | None:
        return self.condition.mass_kg if self.condition.mass_kg is not None else self.object.mass_kg


@dataclass(frozen=True)
class Skip:
    """A combination the plan names that is not a trial, and why."""

    object: str
    height_in: float
    predictor: str
    reason: str

    def to_json(self) -> dict[str, Any]:
        return {
            "object": self.object,
            "height_in": self.height_in,
            "predictor": self.predictor,
            "reason": self.reason,
        }


def applies(spec: PredictorSpec, kind: str | None, obj: ObjectSpec) -> bool:
    """Whether a predictor is used on ``obj``: a shape-specific network (Cy, Sp) only on its
    shape, except that irregular meshes go to every network by their bounding sizes, as the
    source typed the apple's and orange's sizes into each of its networks."""
    if kind is None or obj.shape == "mesh":
        return True
    return accepts(kind, obj.shape)


def expand(plan: BatchPlan, kinds: dict[str, str | None]) -> tuple[list[Trial], list[Skip]]:
    """Every trial of ``plan`` in plan order, and the combinations left out with reasons.

    ``kinds`` maps predictor name to its network kind (None for taught/oracle).
    """
    trials: list[Trial] = []
    skips: list[Skip] = []
    for obj in plan.objects:
        for h in plan.heights_in:
            try:
                check_graspable(plan.profile, obj, h)
            except HandctlError as exc:
                skips.append(Skip(obj.id, h, "*", f"refused: {exc}"))
                continue
            for pred in plan.predictors:
                kind = kinds.get(pred.name)
                if not applies(pred, kind, obj):
                    skips.append(
                        Skip(obj.id, h, pred.name, f"a {kind} network is not for {obj.shape}s")
                    )
                    continue
                for ctrl in plan.controllers:
                    for cond in plan.conditions:
                        for rep in range(plan.repeats):
                            key = trial_key(obj.id, h, pred.name, ctrl, cond.name, rep)
                            trials.append(
                                Trial(
                                    key=key,
                                    object=obj,
                                    height_in=h,
                                    predictor=pred.name,
                                    controller=ctrl,
                                    condition=cond,
                                    repeat=rep,
                                    seed=trial_seed(plan.seed, key),
                                )
                            )
    return trials, skips
