"""Batch plan files: TOML, validated on load, one line naming the key when something is wrong.

A plan says which hand, which objects at which heights, which predictors give the stage-1
targets and which controllers close the hand; optional conditions perturb the trials (object
placed off centre, friction scaled, heavier object, current-sensor zero drift and noise).
Paths inside a plan (model files, grasp stores, meshes, a profile file) are relative to the
plan file, so a plan and its files travel together.

Lengths in plan files follow the CLI: a bare number is inches, a string may carry a unit
(``"74mm"``); masses are kg (``mass_kg``) or a string with a unit (``mass = "120g"``); hold
time is seconds; offsets are millimetres; zero drift is millivolts.
"""

from __future__ import annotations

import hashlib
import json
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import AfterValidator, BaseModel, ConfigDict, Field, ValidationError, field_validator

from handctl.errors import HandctlError, ObjectSpecError
from handctl.learn import MAX_SEED
from handctl.objects import (
    MAX_MASS_KG,  # the heaviest object or condition mass a plan takes, as on the command line
    ObjectSpec,
    catalog_object,
    parse_height,
    resolve_object,
)
from handctl.profile import HandProfile

PLAN_SECTIONS = ("plan", "backend", "predictor", "object", "condition")
SPECIAL_SOURCES = ("taught", "oracle")
"""Predictor sources that are not model files: the nearest stored grasp, and the simulated
operator's own taught pattern for that very object and height."""
KEY_SEPARATOR = "|"
"""Joins the parts of a trial key (:func:`handctl.experiments.trials.trial_key`); refused in
the names that are parts of it, so that no two trials have one key."""


class PlanError(HandctlError):
    """A plan file is missing, malformed or inconsistent (one line naming file and key)."""


class _Strict(BaseModel):
    # strict: TOML values come typed, so no coercion between types. In lax mode a height of
    # `true` was 1 inch, `seed = true` seed 1 and `snapshots = "no"` a boolean; an integer
    # still fills a float (2 for 2.0 in), as TOML writers expect.
    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)


Number = Annotated[float, Field(allow_inf_nan=False)]


def _not_blank(value: str) -> str:
    # A name of spaces passed min_length: the plan "  " wrote batch.sqlite, a predictor " "
    # was a report's column with no heading.
    if not value.strip():
        raise ValueError("must not be blank (spaces only)")
    return value


Name = Annotated[str, Field(min_length=1), AfterValidator(_not_blank)]
"""A name or id a plan gives: at least one character that is not a space."""


class PlanSection(_Strict):
    """The ``[plan]`` table."""

    name: Name
    hand: Name
    backend: str = "sim"
    heights_in: Annotated[list[float | str], Field(min_length=1)]
    controllers: Annotated[list[str], Field(min_length=1)]
    repeats: Annotated[int, Field(ge=1, le=1000)] = 1
    # ge=0: numpy's generators refuse negative seeds, which ended a run in a worker's
    # traceback after the results file was created.
    seed: Annotated[int, Field(ge=0)] = 0
    hold_s: Annotated[Number, Field(gt=0, le=60)] = 2.0
    """Hold test length after the string is released (s)."""
    shake: bool = False
    snapshots: bool = True
    """Render a small PNG of every final grasp (for the report's grid)."""
    jitter_deg: Annotated[Number, Field(ge=0, le=30)] = 0.0
    """Operator jitter of the data set generated to train networks (servo degrees, sd)."""


class PredictorSection(_Strict):
    """One ``[[predictor]]``: a model file, a network to train first, ``taught`` or ``oracle``."""

    name: Name
    model: str | None = None
    kind: str | None = None
    hidden: Annotated[int, Field(ge=1, le=256)] | None = None
    iterations: Annotated[int, Field(ge=1, le=100_000)] | None = None
    optimizer: str | None = None
    # le: torch takes seeds below 2**64 (and the activation head uses seed + 1); a larger one
    # ended a batch in a worker's "Overflow when unpacking long long" once training began.
    seed: Annotated[int, Field(ge=0, le=MAX_SEED)] = 0
    db: str | None = None
    """A grasp store: what ``taught`` searches, or what a network trains on (default: a data
    set generated on the simulated hand)."""
    activation: Literal["head", "margin"] = "head"
    angles: dict[str, Number] | None = None
    """Scripted targets (servo degrees per motor; unlisted motors stay open): the same
    angles for every object and height."""


class ObjectSection(_Strict):
    """One ``[[object]]``: a catalog id, or a shape with sizes (or a mesh)."""

    id: Name
    shape: str | None = None
    mesh: str | None = None
    diameter: float | str | None = None
    length: float | str | None = None
    mass_kg: Annotated[Number, Field(gt=0, le=MAX_MASS_KG)] | None = None
    mass: str | None = None
    friction: Annotated[Number, Field(gt=0, le=5)] | None = None


class ConditionSection(_Strict):
    """One ``[[condition]]``: a perturbation applied to every trial (robustness plans)."""

    name: Name
    offset_mm: Number | Annotated[list[Number], Field(min_length=3, max_length=3)] = 0.0
    """Object placement offset (mm): a number shifts it along the palm's x axis (across the
    fingers), a list is (x, y, z) in the hand frame."""
    friction_scale: Annotated[Number, Field(gt=0, le=10)] = 1.0
    mass_kg: Annotated[Number, Field(gt=0, le=MAX_MASS_KG)] | None = None
    zero_drift_mv: Annotated[Number, Field(ge=-2500, le=2500)] = 0.0
    """ACS712 zero offset (mV) on every current sensor: an uncalibrated drift."""
    noise_scale: Annotated[Number, Field(ge=0, le=100)] = 1.0
    """Current-sensor noise as a multiple of the profile's datasheet noise."""

    @field_validator("offset_mm")
    @classmethod
    def _offset(cls, value: Any) -> Any:
        if isinstance(value, list) and not all(math.isfinite(v) for v in value):
            raise ValueError("offsets must be finite millimetres")
        return value

    @property
    def offset_m(self) -> tuple[float, float, float]:
        if isinstance(self.offset_mm, list):
            x, y, z = self.offset_mm
            return (x / 1e3, y / 1e3, z / 1e3)
        return (float(self.offset_mm) / 1e3, 0.0, 0.0)


class BackendSection(_Strict):
    """The ``[backend]`` table: how trials reach a hand other than the simulated one.

    For ``backend = "serial"``: either ``port`` (a device path, the link ``handctl emulate``
    made, or a pyserial URL; one port serves one trial at a time, so the batch runs with one
    worker), or ``emulate = true`` (every trial starts its own emulator on its own
    pseudo-terminal, in its worker: the whole serial stack, in parallel)."""

    port: Annotated[str, Field(min_length=1)] | None = None
    emulate: bool = False
    protocol: Literal["firmware", "maestro"] = "firmware"
    baud: Annotated[int, Field(gt=0, le=4_000_000)] = 115200
    pace: Literal["realtime", "free"] | None = None
    """Host pacing (default: realtime on a port, as a real hand needs; free with emulate)."""
    calibration: Annotated[str, Field(min_length=1)] | None = None
    line_timing: bool = False
    """emulate: hold replies for the line's byte time at ``baud`` (default off: a batch is
    about outcomes, and the lock-step emulator gives the same ones either way)."""

    def options(self) -> dict[str, Any]:
        """The picklable settings a worker opens its backend with."""
        return self.model_dump()


class PlanFile(_Strict):
    plan: PlanSection
    backend: BackendSection | None = None
    predictor: Annotated[list[PredictorSection], Field(min_length=1)]
    object: Annotated[list[ObjectSection], Field(min_length=1)]
    condition: list[ConditionSection] = Field(default_factory=list)


NOMINAL = ConditionSection(name="nominal")


@dataclass(frozen=True)
class PredictorSpec:
    """A predictor as the runner needs it: ``source`` is model, train, taught or oracle."""

    name: str
    source: Literal["model", "train", "taught", "oracle", "angles"]
    model_path: Path | None = None
    kind: str | None = None
    hidden: int | None = None
    iterations: int | None = None
    optimizer: str | None = None
    seed: int = 0
    db: Path | None = None
    activation: str = "head"
    angles: dict[str, float] | None = None


@dataclass(frozen=True)
class BatchPlan:
    """A validated plan: resolved profile, objects, predictors, controllers and conditions."""

    path: Path
    name: str
    profile: HandProfile
    backend: str
    heights_in: tuple[float, ...]
    controllers: tuple[str, ...]
    repeats: int
    seed: int
    hold_s: float
    shake: bool
    snapshots: bool
    jitter_deg: float
    predictors: tuple[PredictorSpec, ...]
    objects: tuple[ObjectSpec, ...]
    conditions: tuple[ConditionSection, ...]
    backend_options: dict[str, Any] = field(default_factory=dict)
    """The ``[backend]`` table's settings (empty for the simulated hand)."""
    digest: str = field(default="")
    """SHA-256 of the plan's content (what a results file was made from)."""


def _loc(loc: tuple[Any, ...]) -> str:
    """('predictor', 1, 'hidden') -> 'predictor[2].hidden' (tables counted from 1)."""
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part + 1}]"
        else:
            out += ("." if out else "") + str(part)
    return out or "(top level)"


def _allowed_keys(loc: tuple[Any, ...]) -> list[str]:
    """The keys the table at ``loc`` (the unknown key's location, the key last) takes."""
    sections: dict[str, type[BaseModel]] = {
        "plan": PlanSection,
        "backend": BackendSection,
        "predictor": PredictorSection,
        "object": ObjectSection,
        "condition": ConditionSection,
    }
    model = sections.get(str(loc[0])) if len(loc) > 1 else PlanFile
    return [] if model is None else list(model.model_fields)


def _validation_line(path: Path, err: ValidationError) -> str:
    errors = err.errors()
    # A misspelt key is both unknown and, when required, missing under its right name:
    # name the misspelling (what is in the file), not the key the user meant.
    first = next((e for e in errors if e["type"] == "extra_forbidden"), errors[0])
    loc = tuple(p for p in first["loc"] if not (isinstance(p, str) and p.startswith("function")))
    # pydantic names union branches (int, str, ...) in the location; they are not keys.
    loc = tuple(p for p in loc if p not in ("float", "str", "int", "list[float]"))
    msg = first["msg"].removeprefix("Value error, ")  # a validator's own words, as profiles'
    if first["type"] == "extra_forbidden":
        import difflib

        allowed = _allowed_keys(loc)
        close = difflib.get_close_matches(str(loc[-1]), allowed, n=1)
        msg = "unknown key" + (f" (did you mean {close[0]!r}?)" if close else "")
        if allowed:
            msg += f"; allowed: {', '.join(allowed)}"
    elif first["type"] == "missing":
        msg = "missing (required)"
    value = first.get("input")
    shown = (
        ""
        if first["type"] in ("missing", "extra_forbidden") or isinstance(value, dict)
        else (f" (got {value!r})")
    )
    return f"plan {path}: key {_loc(loc)}: {msg}{shown}"


def load_plan(path: str | Path) -> BatchPlan:
    """Read and check a plan file; any problem raises :class:`PlanError` naming the key.

    Everything is resolved here, before any simulation: the hand profile, catalog ids and
    custom objects (meshes read), heights against the hand, controller and backend names,
    predictor sources and the files they name.
    """
    from handctl.outfiles import read_user_text
    from handctl.plugins import backend_factory

    path = Path(path)
    text = read_user_text(
        path,
        file_label=f"plan file {path}",
        dir_label=f"plan {path}",
        expected="a .toml plan file",
        error=PlanError,
    )
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise PlanError(f"plan {path}: not valid TOML: {exc}") from None
    try:
        raw = PlanFile.model_validate(data)
    except ValidationError as exc:
        raise PlanError(_validation_line(path, exc)) from None
    base = path.resolve().parent

    def bad(key: str, message: str) -> PlanError:
        return PlanError(f"plan {path}: key {key}: {message}")

    def rel(p: str) -> Path:
        q = Path(p).expanduser()
        return q if q.is_absolute() else base / q

    p = raw.plan
    from handctl.profile import builtin_profiles, load_profile

    looks_like_file = p.hand.endswith(".toml") or "/" in p.hand
    hand_ref: str | Path = (
        rel(p.hand) if looks_like_file and p.hand not in builtin_profiles() else p.hand
    )
    try:
        profile = load_profile(hand_ref)
    except HandctlError as exc:
        raise bad("plan.hand", str(exc)) from None
    backend_name = p.backend.strip().lower()
    try:
        backend_factory(backend_name)
    except HandctlError as exc:
        raise bad("plan.backend", str(exc)) from None
    backend_options = _backend_options(backend_name, raw, bad, rel, profile)

    heights: list[float] = []
    for i, h in enumerate(p.heights_in):
        key = f"plan.heights_in[{i + 1}]"
        try:
            value = parse_height(h)
        except HandctlError:
            raise bad(key, f"{h!r} is not a height; give inches (2.5) or e.g. '63.5mm'") from None
        if not (math.isfinite(value) and 0 < value <= profile.dimensions.max_height_in):
            raise bad(
                key,
                f"{h!r} is outside {profile.name}'s range 0 < H <= "
                f"{profile.dimensions.max_height_in:g} in",
            )
        if any(math.isclose(value, s, abs_tol=1e-9) for s in heights):
            raise bad(key, f"height {h!r} is listed twice")
        # Trial keys carry heights to 6 significant digits (`:g`): two heights that differ
        # only further out made one key, so the second trial was never stored and every
        # resume reported the run incomplete.
        same = next((s for s in heights if f"{s:g}" == f"{value:g}"), None)
        if same is not None:
            raise bad(
                key,
                f"height {h!r} is {same:g} in to 6 significant digits, as trials are named; "
                "heights must differ within them",
            )
        heights.append(value)

    controllers: list[str] = []
    for i, c in enumerate(p.controllers):
        try:
            name = _controller(c)
        except HandctlError as exc:
            raise bad(f"plan.controllers[{i + 1}]", str(exc)) from None
        if name in controllers:
            raise bad(f"plan.controllers[{i + 1}]", f"controller {c!r} is listed twice")
        controllers.append(name)

    def no_separator(key: str, what: str, name: str) -> None:
        # '|' joins a trial key's parts: predictor 'p|event|c' with condition 'd' and
        # predictor 'p' with condition 'c|event|d' made one key, so the second trial was
        # never run (its key was stored) and was reported as the first.
        if KEY_SEPARATOR in name:
            raise bad(
                key,
                f"{what} {name!r} holds {KEY_SEPARATOR!r}, which separates the parts of a "
                "trial key; use another character",
            )

    for i, s in enumerate(raw.predictor):
        no_separator(f"predictor[{i + 1}].name", "predictor name", s.name)
    for i, o in enumerate(raw.object):
        no_separator(f"object[{i + 1}].id", "object id", o.id)
    for i, section in enumerate(raw.condition):
        no_separator(f"condition[{i + 1}].name", "condition name", section.name)

    predictors = tuple(_predictor(i, s, rel, bad, profile) for i, s in enumerate(raw.predictor))
    names = [s.name for s in predictors]
    for i, n in enumerate(names):
        if n in names[:i]:
            raise bad(f"predictor[{i + 1}].name", f"predictor name {n!r} is used twice")

    objects: list[ObjectSpec] = []
    for i, o in enumerate(raw.object):
        spec = _object(i, o, rel, bad)
        if spec.id.upper() in {s.id.upper() for s in objects}:
            raise bad(f"object[{i + 1}].id", f"object {spec.id!r} is listed twice")
        objects.append(spec)

    conditions = tuple(raw.condition) or (NOMINAL,)
    if backend_options.get("port"):
        for i, cond in enumerate(conditions):
            # The emulator (or hand) behind a port has its own sensors: a plan cannot reach them.
            for key, default in (("zero_drift_mv", 0.0), ("noise_scale", 1.0)):
                if getattr(cond, key) != default:
                    raise bad(
                        f"condition[{i + 1}].{key}",
                        "sensor drift and noise cannot be set through a port (start the "
                        "emulator with --zero-drift, or use [backend] emulate = true)",
                    )
    cnames = [c.name for c in conditions]
    for i, n in enumerate(cnames):
        if n in cnames[:i]:
            raise bad(f"condition[{i + 1}].name", f"condition name {n!r} is used twice")

    digest = hashlib.sha256(
        json.dumps({"plan": data, "profile": profile.digest}, sort_keys=True, default=str).encode()
    ).hexdigest()
    return BatchPlan(
        path=path,
        name=p.name,
        profile=profile,
        backend=p.backend.strip().lower(),
        heights_in=tuple(heights),
        controllers=tuple(controllers),
        repeats=p.repeats,
        seed=p.seed,
        hold_s=p.hold_s,
        shake=p.shake,
        snapshots=p.snapshots,
        jitter_deg=p.jitter_deg,
        predictors=predictors,
        objects=tuple(objects),
        conditions=conditions,
        backend_options=backend_options,
        digest=digest,
    )


def _backend_options(
    name: str, raw: PlanFile, bad: Any, rel: Any, profile: HandProfile
) -> dict[str, Any]:
    """The checked ``[backend]`` settings for backend ``name``.

    A ``calibration`` given as a path is relative to the plan file, as its other paths are,
    and is read here: it was opened by each trial's worker relative to the working directory,
    so a plan run from elsewhere, or one naming a missing or foreign file, stopped only once
    the objects were taught. The file read goes in as ``calibration_path``; ``calibration``
    stays as written (what a trial's stored settings compare)."""
    section = raw.backend
    if name != "serial":
        if section is not None:
            raise bad("backend", f"the [backend] table is for backend = 'serial', not {name!r}")
        return {}
    if section is None or (section.port is None) == (not section.emulate):
        raise bad(
            "backend.port",
            "backend = 'serial' needs a [backend] table with either port = PATH (one hand, "
            "one worker) or emulate = true (an emulator per trial), not both",
        )
    if section.emulate and section.protocol == "maestro":
        raise bad(
            "backend.protocol",
            "emulate = true places each trial's object through the firmware protocol's "
            "extension; the Maestro's carries no placement: use protocol = 'firmware'",
        )
    if section.emulate and section.calibration is not None:
        raise bad("backend.calibration", "an emulated hand is calibrated by construction")
    if section.port is not None and section.line_timing:
        raise bad("backend.line_timing", "line_timing is for emulate = true")
    options = section.options()
    if section.calibration is not None:
        from handctl.calibration.model import load_calibration, resolve_calibration

        given = section.calibration
        try:
            # A hand id ('lab-h2') is looked up in the calibration directory; a path is a file.
            looks_like_file = given.endswith(".json") or "/" in given
            path = rel(given) if looks_like_file else resolve_calibration(given)
            load_calibration(path, profile)
        except HandctlError as exc:
            raise bad("backend.calibration", str(exc)) from None
        options["calibration_path"] = str(path)
    return options


def _controller(name: str) -> str:
    """The canonical controller name (``open_loop``, ``openloop`` accepted as on the CLI)."""
    from handctl.control.controllers import CONTROLLERS

    key = name.strip().lower().replace("_", "-")
    key = {"openloop": "open-loop", "two-stage": "event"}.get(key, key)
    if key not in CONTROLLERS:
        raise HandctlError(f"unknown controller {name!r}; allowed: {', '.join(CONTROLLERS)}")
    return key


PREDICTOR_KEYS: dict[str, tuple[str, ...]] = {
    "angles": ("name", "angles"),
    "taught": ("name", "model", "db"),
    "oracle": ("name", "model"),
    "model": ("name", "model", "activation"),
    "train": ("name", "kind", "hidden", "iterations", "optimizer", "seed", "db", "activation"),
}
"""The ``[[predictor]]`` keys each source reads (its ``source``: scripted angles, the nearest
taught grasp, the oracle, a model file, a network to train)."""

_SOURCE_LABELS = {
    "angles": "scripted angles",
    "taught": "model = 'taught'",
    "oracle": "model = 'oracle'",
    "model": "model = FILE",
    "train": "a network to train",
}


def _check_unused(key: str, s: PredictorSection, source: str, bad: Any) -> None:
    """Refuse a key this predictor's source does not read: it was silently ignored, so e.g.
    ``optimizer`` or ``seed`` beside ``model = FILE`` looked like it changed something."""
    order = list(PredictorSection.model_fields)
    unused = sorted(s.model_fields_set - set(PREDICTOR_KEYS[source]), key=order.index)
    if unused:
        raise bad(
            f"{key}.{unused[0]}",
            f"{_SOURCE_LABELS[source]} does not use {unused[0]!r}; it takes: "
            f"{', '.join(PREDICTOR_KEYS[source])}",
        )


def _predictor(
    i: int, s: PredictorSection, rel: Any, bad: Any, profile: HandProfile
) -> PredictorSpec:
    key = f"predictor[{i + 1}]"
    network_keys = [k for k in ("kind", "hidden", "iterations") if getattr(s, k) is not None]
    if s.angles is not None:
        others = [k for k in ("model", "db", *network_keys) if getattr(s, k) is not None]
        if others:
            raise bad(f"{key}.{others[0]}", "scripted angles take no model, store or network")
        from handctl.control.plan import GraspPlan

        angles = {}
        for name, value in s.angles.items():
            motor = {m.lower(): m for m in profile.motor_names}.get(name.lower())
            if motor is None:
                raise bad(
                    f"{key}.angles.{name}",
                    f"unknown motor; {profile.name} has {', '.join(profile.motor_names)}",
                )
            if motor in angles:
                # TOML keys are case-sensitive, motor names are not: `I = 20, i = 30` kept
                # the last one given and dropped the other without a word.
                first = next(n for n in s.angles if n.lower() == name.lower())
                raise bad(
                    f"{key}.angles.{name}",
                    f"motor {motor} is given twice (as {first!r} and {name!r}); give it once",
                )
            angles[motor] = float(value)
        try:
            GraspPlan.from_targets(profile, angles)
        except HandctlError as exc:
            raise bad(f"{key}.angles", str(exc)) from None
        _check_unused(key, s, "angles", bad)
        return PredictorSpec(s.name, "angles", angles=angles)
    if s.model is not None and s.model.strip().lower() in SPECIAL_SOURCES:
        source = s.model.strip().lower()
        extra = [*network_keys, *(["optimizer"] if s.optimizer else [])]
        if extra:
            raise bad(f"{key}.{extra[0]}", f"model = {source!r} takes no network settings")
        if source == "oracle" and s.db is not None:
            raise bad(f"{key}.db", "the oracle teaches on the simulated hand; it reads no store")
        db = rel(s.db) if s.db is not None else None
        if db is not None and not db.is_file():
            raise bad(f"{key}.db", f"grasp store {str(db)!r} does not exist")
        _check_unused(key, s, source, bad)
        return PredictorSpec(s.name, source, db=db)  # type: ignore[arg-type]
    if s.model is not None:
        if network_keys:
            raise bad(
                f"{key}.{network_keys[0]}",
                "give either model = FILE or kind/hidden/iterations to train, not both",
            )
        model = rel(s.model)
        if not model.is_file():
            raise bad(f"{key}.model", f"model file {str(model)!r} does not exist")
        _check_unused(key, s, "model", bad)
        return PredictorSpec(s.name, "model", model_path=model, activation=s.activation)
    if len(network_keys) != 3:
        missing = [k for k in ("kind", "hidden", "iterations") if getattr(s, k) is None]
        raise bad(
            f"{key}.{missing[0]}",
            "missing; a predictor needs model = FILE, model = 'taught' or 'oracle', or "
            "kind, hidden and iterations to train a network",
        )
    from handctl.learn.features import check_kind

    try:
        kind = check_kind(s.kind or "")
    except HandctlError as exc:
        raise bad(f"{key}.kind", str(exc)) from None
    if s.optimizer is not None:
        from handctl.learn.network import check_optimizer  # torch: only when asked

        try:
            check_optimizer(s.optimizer)
        except HandctlError as exc:
            raise bad(f"{key}.optimizer", str(exc)) from None
    db = rel(s.db) if s.db is not None else None
    if db is not None and not db.is_file():
        raise bad(f"{key}.db", f"grasp store {str(db)!r} does not exist")
    return PredictorSpec(
        s.name,
        "train",
        kind=kind,
        hidden=s.hidden,
        iterations=s.iterations,
        optimizer=s.optimizer,
        seed=s.seed,
        db=db,
        activation=s.activation,
    )


def _object(i: int, o: ObjectSection, rel: Any, bad: Any) -> ObjectSpec:
    from dataclasses import replace

    key = f"object[{i + 1}]"
    if o.mass is not None and o.mass_kg is not None:
        raise bad(f"{key}.mass", "give mass or mass_kg, not both")
    custom = o.shape is not None or o.mesh is not None
    try:
        if not custom:
            if o.diameter is not None or o.length is not None:
                raise bad(
                    f"{key}.diameter" if o.diameter is not None else f"{key}.length",
                    "a catalog object has its own sizes; add shape = ... for a custom object",
                )
            spec = catalog_object(
                o.id, custom_hint="add shape = ... (or mesh = ...) with its sizes"
            )
            spec = replace(spec, mass_kg=o.mass_kg, friction=o.friction)
            if o.mass is not None:
                spec = resolve_object(spec.id, mass=o.mass, friction=o.friction)
        else:
            spec = resolve_object(
                shape=o.shape,
                diameter=o.diameter,
                length=o.length,
                mesh=None if o.mesh is None else rel(o.mesh),
                mass=o.mass if o.mass is not None else o.mass_kg,
                friction=o.friction,
            )
            spec = replace(spec, id=o.id)
        if o.mass is not None and spec.mass_kg is not None and spec.mass_kg > MAX_MASS_KG:
            # mass_kg = 50 was refused, mass = "50kg" taken.
            raise bad(
                f"{key}.mass",
                f"mass {o.mass!r} is {spec.mass_kg:g} kg; allowed: 0 < kg <= {MAX_MASS_KG:g}",
            )
    except PlanError:
        raise
    except ObjectSpecError as exc:
        text = str(exc)
        field_name = "id"
        if text.startswith(("mass", "friction")):
            field_name = text.split()[0]
        elif custom:
            for prefix, name in (
                ("mesh", "mesh"),
                ("unknown shape", "shape"),
                ("shape", "shape"),
                ("no object", "shape"),
                ("diameter", "diameter"),
                ("length", "length"),
                ("a sphere", "length"),
            ):
                if text.startswith(prefix):
                    field_name = name
                    break
        raise bad(f"{key}.{field_name}", text) from None
    return spec


__all__ = ["NOMINAL", "BatchPlan", "ConditionSection", "PlanError", "PredictorSpec", "load_plan"]
