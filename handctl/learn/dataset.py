"""Teaching a data set in simulation: the simulated operator over objects x heights.

:func:`generate` runs :func:`handctl.session.auto_teach` for every object at every height in
worker processes and stores each grasp whose taught pattern held as soon as it finishes, so
an interrupted run keeps what it taught. An object the hand must refuse at a height, or whose
pattern did not hold, is reported in :attr:`GenerateResult.skipped` with the reason, never
silently dropped.

``jitter_deg`` models the source's human operator, who did not stop exactly at the torque
threshold: each active motor's taught angle gets Gaussian noise (standard deviation in servo
degrees), clamped to the motor's limits. The noise of one grasp is drawn from a generator
seeded by (seed, hand, object, height), so it does not depend on the order in which workers
finish or on their number. The hold test judged the taught pattern, not the jittered one.
"""

from __future__ import annotations

import csv
import hashlib
import io
import math
import multiprocessing
import os
import random
import time
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from handctl.errors import HandctlError, ObjectSpecError
from handctl.learn.records import SIM_BACKEND, GraspRecord, Role, role_of
from handctl.objects import (
    MAX_MASS_KG,
    ObjectSpec,
    catalog,
    catalog_object,
    check_graspable,
    parse_height,
)
from handctl.units import in_to_m

if TYPE_CHECKING:
    from handctl.learn.store import GraspStore
    from handctl.profile import HandProfile
    from handctl.session import TeachResult

DEFAULT_HEIGHTS_IN: tuple[float, ...] = (1.0, 1.5, 2.5, 3.5)
"""The heights the source taught every object at (inches below the index metacarpal)."""
DATASET_ROLES = ("train", "test")
TEACH_BACKEND = SIM_BACKEND
"""The backend the data set is taught on (the simulated hand), recorded on every grasp."""

Progress = Callable[[int, int], None]
"""Called with (grasps finished, grasps in all) after each object x height is done."""


@dataclass(frozen=True)
class Skipped:
    """An object x height that gave no stored grasp, and why."""

    object: str
    height_in: float
    reason: str

    def to_json(self) -> dict[str, Any]:
        return {"object": self.object, "height_in": self.height_in, "reason": self.reason}


@dataclass
class GenerateResult:
    """What :func:`generate` stored (row ids) and skipped; ``seconds`` is wall time."""

    hand: str
    db: str
    ids: list[int] = field(default_factory=list)
    skipped: list[Skipped] = field(default_factory=list)
    jobs: int = 0
    workers: int = 1
    seconds: float = 0.0

    @property
    def count(self) -> int:
        return len(self.ids)

    def to_json(self) -> dict[str, Any]:
        return {
            "hand": self.hand,
            "count": self.count,
            "ids": list(self.ids),
            "skipped": [s.to_json() for s in self.skipped],
            "jobs": self.jobs,
            "workers": self.workers,
            "db": self.db,
            "seconds": round(self.seconds, 3),
        }


def dataset_objects() -> list[ObjectSpec]:
    """The source's 28 training and test objects (C22, S1, S6 have role ``test``)."""
    return [o for o in catalog().values() if o.role in DATASET_ROLES]


# -- inputs ------------------------------------------------------------------------------------
def parse_heights(text: str, profile: HandProfile | None = None) -> list[float]:
    """``"1,1.5,2.5,3.5"`` (inches; a token may carry a unit, e.g. ``63.5mm``) as inches.

    Raises HandctlError for an empty list, a token that is not a height, a repeated height,
    or (given a profile) a height outside the hand's 0 < H <= max_height_in.
    """
    tokens = [t.strip() for t in text.split(",")]
    if not any(tokens):
        raise HandctlError(f"--heights {text!r} lists no height; give e.g. 1,1.5,2.5,3.5")
    heights: list[float] = []
    for token in tokens:
        if not token:
            raise HandctlError(f"--heights {text!r} has an empty entry; give e.g. 1,1.5,2.5,3.5")
        try:
            h = parse_height(token)
        except HandctlError:
            raise HandctlError(
                f"--heights entry {token!r} is not a height; give inches (2.5) or a length "
                "with a unit (63.5mm)"
            ) from None
        if not math.isfinite(h) or h <= 0:
            raise HandctlError(f"--heights entry {token!r} must be a positive height")
        if profile is not None and h > profile.dimensions.max_height_in:
            raise HandctlError(
                f"--heights entry {token!r} is beyond {profile.name}'s largest height "
                f"{profile.dimensions.max_height_in:g} in"
            )
        if any(math.isclose(h, seen, abs_tol=1e-9) for seen in heights):
            raise HandctlError(f"--heights lists {token!r} twice")
        heights.append(h)
    return heights


_OBJECT_COLUMNS = ("id", "shape", "length_in", "diameter_in", "mass_kg", "role")
_OBJECT_SHAPES = ("cylinder", "sphere", "box")


def read_objects_csv(path: str | Path) -> list[ObjectSpec]:
    """Objects from a CSV with columns id, shape, length_in, diameter_in[, mass_kg][, role].

    Lengths in inches, mass in kg (blank: the profile's default), shape cylinder, sphere or
    box (a sphere's length may be blank: it is its diameter); ``#`` lines are comments.
    A catalog id with the catalog's sizes keeps its catalog role; other objects are
    ``custom`` unless a role is given. Raises HandctlError naming the row (header: row 1)
    and the column of the first bad cell.
    """
    from handctl.learn.store import ROLES
    from handctl.outfiles import read_user_text

    path = Path(path)
    text = read_user_text(
        path,
        file_label=f"objects file {path}",
        dir_label=f"objects path {path}",
        expected="a CSV file",
    )
    reader = csv.reader(io.StringIO(text, newline=""))
    numbered: list[tuple[int, list[str]]] = []
    try:
        for cells in reader:
            # Comment lines (as in the shipped catalog) and blank lines are not rows.
            if not any(c.strip() for c in cells) or cells[0].lstrip().startswith("#"):
                continue
            numbered.append((reader.line_num, cells))
    except csv.Error as exc:
        raise HandctlError(f"objects file {path} row {reader.line_num}: not CSV: {exc}") from None
    if not numbered:
        raise HandctlError(f"objects file {path} is empty; it needs a header row")
    head_no, head = numbered[0]
    header = [h.strip().lower() for h in head]
    for name in header:
        if name not in _OBJECT_COLUMNS:
            raise HandctlError(
                f"{path} row {head_no}: unknown column {name!r}; columns: id, shape, length_in, "
                "diameter_in, and optionally mass_kg, role"
            )
    for name in ("id", "shape", "length_in", "diameter_in"):
        if name not in header:
            raise HandctlError(f"{path} row {head_no}: missing column {name!r}")
    if len(set(header)) != len(header):
        raise HandctlError(f"{path} row {head_no}: a column appears twice")
    col = {name: i for i, name in enumerate(header)}
    # By upper case: ids match in any case (docs/data.md, "c22 is C22").
    known = {spec.id.upper(): spec for spec in catalog().values()}
    specs: list[ObjectSpec] = []
    seen: dict[str, int] = {}
    for row_no, cells in numbered[1:]:

        def bad(column: str, message: str, row_no: int = row_no) -> HandctlError:
            return HandctlError(f"{path} row {row_no}, column {column}: {message}")

        if len(cells) != len(header):
            raise HandctlError(
                f"{path} row {row_no}: {len(cells)} cells, the header has {len(header)}"
            )

        def cell(name: str, cells: list[str] = cells) -> str:
            return cells[col[name]].strip() if name in col else ""

        def number(name: str, what: str) -> float:
            text = cell(name)
            try:
                value = float(text)
            except ValueError:
                raise bad(name, f"{text!r} is not a number of {what}") from None
            if not math.isfinite(value) or value <= 0:
                raise bad(name, f"{text!r} must be a positive number of {what}")
            return value

        oid = cell("id")
        if not oid or any(c.isspace() for c in oid):
            raise bad("id", f"{oid!r} must be a name without spaces")
        if oid.upper() in seen:
            raise bad("id", f"object {oid} is listed again (first on row {seen[oid.upper()]})")
        seen[oid.upper()] = row_no
        shape = cell("shape").lower()
        if shape not in _OBJECT_SHAPES:
            raise bad("shape", f"{cell('shape')!r} is not one of {', '.join(_OBJECT_SHAPES)}")
        diameter_in = number("diameter_in", "inches")
        if shape == "sphere" and not cell("length_in"):
            length_in = diameter_in
        else:
            length_in = number("length_in", "inches")
        if shape == "sphere" and not math.isclose(length_in, diameter_in, rel_tol=1e-6):
            raise bad("length_in", f"a sphere's length is its diameter ({diameter_in:g} in)")
        mass_kg = number("mass_kg", "kg") if cell("mass_kg") else None
        if mass_kg is not None and mass_kg > MAX_MASS_KG:
            # The bound --mass and batch plans hold an object to (handctl.objects).
            raise bad(
                "mass_kg",
                f"{cell('mass_kg')!r} is {mass_kg:g} kg; allowed: 0 < kg <= {MAX_MASS_KG:g}",
            )
        role: str = cell("role").lower()
        if role and role not in ROLES:
            raise bad("role", f"{cell('role')!r} is not one of {', '.join(ROLES)}")
        length_m, diameter_m = in_to_m(length_in), in_to_m(diameter_in)
        twin = known.get(oid.upper())
        same = (
            twin is not None
            and twin.shape == shape
            and math.isclose(twin.length_m, length_m, rel_tol=1e-6)
            and math.isclose(twin.diameter_m, diameter_m, rel_tol=1e-6)
        )
        if same and twin is not None:
            # The catalog's object: its spelling, so a store holding it takes this one too
            # (a second spelling of a stored id is refused there).
            oid = twin.id
        if not role:
            role = twin.role if same and twin is not None else "custom"
        role_value: Role = role  # type: ignore[assignment]
        specs.append(
            ObjectSpec(
                id=oid,
                shape=shape,  # type: ignore[arg-type]
                length_m=length_m,
                diameter_m=diameter_m,
                mass_kg=mass_kg,
                role=role_value,
                description=f"from {path.name}",
            )
        )
    if not specs:
        raise HandctlError(f"objects file {path} has a header but no objects")
    return specs


def resolve_objects(text: str) -> list[ObjectSpec]:
    """``catalog`` (the source's 28 objects), a CSV file, or comma-separated catalog ids."""
    key = text.strip()
    if not key:
        # Path("") is the working directory: '' was "objects path . is a directory".
        raise HandctlError(
            f"--objects {text!r} is empty; give catalog, FILE.csv or ids like C22,S1"
        )
    if key.lower() == "catalog":
        return dataset_objects()
    path = Path(key)
    if key.lower().endswith(".csv") or path.exists():
        return read_objects_csv(path)
    ids = [t.strip() for t in key.split(",")]
    if not all(ids):
        raise HandctlError(
            f"--objects {text!r} has an empty entry; give catalog, FILE.csv or ids like C22,S1"
        )
    specs = []
    for oid in ids:
        try:
            specs.append(catalog_object(oid, custom_hint="give a CSV of objects with their sizes"))
        except ObjectSpecError as exc:
            raise HandctlError(f"--objects: {exc}") from None
    if len({s.id for s in specs}) != len(specs):
        raise HandctlError(f"--objects {text!r} names an object twice")
    return specs


MAX_JITTER_DEG = 30.0
"""Largest operator jitter (servo degrees, sd), as a batch plan's ``jitter_deg``: beyond it
every jittered motor lands at one of its limits, no operator's variation."""


def check_jitter(jitter_deg: float) -> float:
    """The operator jitter (servo degrees, standard deviation): 0..MAX_JITTER_DEG."""
    value = float(jitter_deg)
    if not math.isfinite(value) or not 0 <= value <= MAX_JITTER_DEG:
        raise HandctlError(
            f"--jitter-deg {jitter_deg!r} must be a standard deviation in degrees, 0 to "
            f"{MAX_JITTER_DEG:g}"
        )
    return value


# -- jitter ------------------------------------------------------------------------------------
def job_rng(seed: int, hand: str, object_id: str, height_in: float) -> random.Random:
    """The generator for one grasp's jitter: a function of its key only (reproducible)."""
    key = f"{seed}|{hand}|{object_id}|{height_in!r}".encode()
    return random.Random(int.from_bytes(hashlib.sha256(key).digest()[:8], "big"))


def jitter_pattern(
    profile: HandProfile,
    pattern: Mapping[str, float],
    active: Sequence[str],
    jitter_deg: float,
    rng: random.Random,
) -> dict[str, float]:
    """``pattern`` with Gaussian noise (sd ``jitter_deg``, servo degrees) on each active
    motor, clamped to that motor's [min_deg, max_deg]; inactive motors are left as taught."""
    out = dict(pattern)
    if jitter_deg <= 0:
        return out
    for name in profile.motor_names:  # a fixed order, so the draws do not depend on dicts
        if name in active and name in out:
            motor = profile.motor(name)
            value = out[name] + rng.gauss(0.0, jitter_deg)
            out[name] = min(motor.max_deg, max(motor.min_deg, value))
    return out


# -- the run ------------------------------------------------------------------------------------
def _teach_job(profile: HandProfile, obj: ObjectSpec, height_in: float, seed: int) -> TeachResult:
    """One object x height in a worker process (imports the simulator there)."""
    from handctl import session

    return session.auto_teach(
        profile,
        obj,
        height_in,
        seed=seed,
        mass_kg=obj.mass_kg,
        friction=obj.friction,
        backend=TEACH_BACKEND,
    )


def _record(
    profile: HandProfile,
    obj: ObjectSpec,
    height_in: float,
    taught: TeachResult,
    *,
    jitter_deg: float,
    seed: int,
) -> GraspRecord:
    active = tuple(m for m in profile.motor_names if m in taught.active)
    angles = jitter_pattern(
        profile, taught.pattern, active, jitter_deg, job_rng(seed, profile.name, obj.id, height_in)
    )
    note = f"jitter {jitter_deg:g} deg, seed {seed}" if jitter_deg > 0 else ""
    return GraspRecord.of(
        profile,
        obj,
        height_in,
        angles,
        active,
        taught_by="auto",  # role: the object's, GraspRecord.of's default
        backend=TEACH_BACKEND,  # _teach_job's: simulated torques, not a real hand's
        mass_kg=_mass_kg(profile, obj),
        torques_nm=dict(taught.torques_nm),
        note=note,
    )


def _mass_kg(profile: HandProfile, obj: ObjectSpec) -> float:
    """The mass the simulation hung: the object's, else the profile's scene default."""
    return profile.scene.mass_kg(obj.mass_kg)


def generate(
    profile: HandProfile,
    objects: Sequence[ObjectSpec],
    heights_in: Sequence[float],
    *,
    store: GraspStore,
    jitter_deg: float = 0.0,
    seed: int = 0,
    workers: int | None = None,
    progress: Progress | None = None,
) -> GenerateResult:
    """Teach every object at every height on the simulated ``profile`` and store the grasps.

    Heights in inches below the index metacarpal; ``jitter_deg`` in servo degrees (standard
    deviation); ``workers`` processes (default ``os.cpu_count()``, never more than there are
    grasps to teach). Each grasp is stored in its own transaction as it finishes; only grasps
    whose taught pattern held are stored. Every input, and every object against the store, is
    checked before the first simulation, so a bad one raises HandctlError with nothing
    written.
    """
    t0 = time.perf_counter()
    jitter_deg = check_jitter(jitter_deg)
    if workers is None:
        workers = os.cpu_count() or 1
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise HandctlError(f"--workers {workers!r} must be a whole number of processes, 1 or more")
    if not objects:
        raise HandctlError("no objects to teach")
    heights = [float(h) for h in heights_in]
    if not heights:
        raise HandctlError("no heights to teach at")
    for h in heights:
        if not math.isfinite(h) or not 0 < h <= profile.dimensions.max_height_in:
            raise HandctlError(
                f"height {h:g} in is outside {profile.name}'s range 0 < H <= "
                f"{profile.dimensions.max_height_in:g} in"
            )
    ids = [o.id for o in objects]
    if len({i.upper() for i in ids}) != len(ids):
        raise HandctlError("an object id is given twice")
    for obj in objects:
        conflict = store.object_conflict(
            obj.id,
            shape=obj.shape,
            length_m=obj.length_m,
            diameter_m=obj.diameter_m,
            mass_kg=_mass_kg(profile, obj),
            role=role_of(obj),
        )
        if conflict is not None:
            raise HandctlError(f"{store.path}: {conflict}")

    result = GenerateResult(hand=profile.name, db=str(store.path), workers=workers)
    jobs: list[tuple[ObjectSpec, float]] = []
    refused: dict[tuple[str, float], str] = {}
    for obj in objects:
        for h in heights:
            try:
                check_graspable(profile, obj, h)
            except HandctlError as exc:
                refused[(obj.id, h)] = f"refused: {exc}"
                continue
            jobs.append((obj, h))
    total = len(objects) * len(heights)
    result.jobs = total
    outcome: dict[tuple[str, float], str | int] = dict(refused)
    done = len(refused)
    if progress is not None:
        progress(done, total)

    if jobs:
        result.workers = workers = min(workers, len(jobs))
        # spawn, not fork: the parent holds an SQLite connection and (under the CLI) a rich
        # refresh thread, neither of which may be carried into a forked child.
        ctx = multiprocessing.get_context("spawn")
        queue = iter(jobs)
        with ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
            # At most one job in flight per worker: an interrupted run (Ctrl-C) then stops
            # after the grasps already running, instead of after the executor's queue.
            pending: dict[Future[TeachResult], tuple[ObjectSpec, float]] = {}

            def submit_next() -> None:
                job = next(queue, None)
                if job is not None:
                    pending[pool.submit(_teach_job, profile, job[0], job[1], seed)] = job

            for _ in range(workers):
                submit_next()
            try:
                while pending:
                    finished, _ = wait(pending, return_when=FIRST_COMPLETED)
                    for future in finished:
                        obj, h = pending.pop(future)
                        submit_next()
                        outcome[(obj.id, h)] = _store_one(
                            future, profile, obj, h, store, jitter_deg, seed
                        )
                        done += 1
                        if progress is not None:
                            progress(done, total)
            except BaseException:
                # Keep what was stored; do not wait for grasps nobody will see.
                pool.shutdown(wait=False, cancel_futures=True)
                raise

    # Report in the order asked for (objects x heights), whatever order workers finished in.
    for obj in objects:
        for h in heights:
            got = outcome[(obj.id, h)]
            if isinstance(got, int):
                result.ids.append(got)
            else:
                result.skipped.append(Skipped(obj.id, h, got))
    result.seconds = time.perf_counter() - t0
    return result


def _store_one(
    future: Future[TeachResult],
    profile: HandProfile,
    obj: ObjectSpec,
    height_in: float,
    store: GraspStore,
    jitter_deg: float,
    seed: int,
) -> int | str:
    """The stored grasp's id, or the reason it was not stored."""
    try:
        taught = future.result()
    except HandctlError as exc:
        return f"failed: {exc}"
    if not taught.held:
        return "did not hold"
    record = _record(profile, obj, height_in, taught, jitter_deg=jitter_deg, seed=seed)
    # The same command run again (after an interruption, say), or run twice at once on one
    # store, teaches the same grasps: stored twice, they would count twice in training and
    # in the test scores. add_new looks and stores in one transaction, so that two runs
    # finishing one grasp together cannot both look before either stores.
    gid, stored = store.add_new(record)
    return gid if stored else f"already stored as #{gid}"
