"""Objects to grasp: the shipped catalog, shapes given by size, OBJ meshes, and the checks
that say whether a hand can take an object at a height.

Sizes are SI inside (metres, kilograms). An object has a vertical extent ``length_m``
(the source's L_o) and a horizontal extent ``diameter_m`` (D_o; a box's width and depth).
Normalised against a hand: G_r = D_o / D_h and L_r = L_o / L_h (the source's ratios).

Object height H is the source's: inches from the index metacarpal, positive downwards.
In the hand frame (see :mod:`handctl.profile`) an object at height H spans
z = -H .. -H + L_o.
"""

from __future__ import annotations

import csv
import math
import re
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal, get_args

from handctl.errors import HandctlError, ObjectSpecError
from handctl.units import INCH_M, decimal_comma_hint, in_to_m, m_to_in, parse_length

if TYPE_CHECKING:
    from handctl.profile import HandProfile

Shape = Literal["cylinder", "sphere", "box", "mesh"]
SHAPES: tuple[str, ...] = get_args(Shape)

DATA_DIR = Path(__file__).resolve().parent / "data"
CATALOG_CSV = DATA_DIR / "objects.csv"
MESH_DIR = DATA_DIR / "meshes"

Vec3 = tuple[float, float, float]

FLAT_RATIO = 1e-6
"""A mesh whose thickness is below this fraction of its largest spread has no volume."""

MAX_MASS_KG = 20.0
"""Heaviest object mass (kg) anything takes: a command's --mass, a plan's ``mass`` or
``mass_kg``. A bare --mass 80 is 80 kg (an 80 g ball typed without its unit), which the hand
simply dropped; a plan refused it while the command line hung it."""

MAX_FRICTION = 5.0
"""Largest friction coefficient anything takes, as a plan's ``friction``: --friction 1e9 (or
80, a percentage) went into the simulation as given."""

MAX_SIZE_M = 1.0
"""Largest object extent (m). The source's longest object is 9.5 in; past a metre a size is a
typo or a unit slip (a bare 120 is 120 in; an OBJ drawn in mm reads 1000 times too large),
and the simulated hand, with no arm or table, "held" a 1000 km pole."""


@dataclass(frozen=True)
class ObjectSpec:
    """One object to grasp. Lengths in metres, mass in kilograms.

    ``length_m`` is the vertical extent L_o, ``diameter_m`` the horizontal extent D_o (a
    box is ``diameter_m`` wide and deep). ``mass_kg``/``friction`` of None leave the choice
    to the backend (the profile's scene defaults). ``mesh_path`` is set for shape "mesh":
    an OBJ in metres, centred on its bounding box, z up, which a backend scales to
    ``diameter_m`` x ``diameter_m`` x ``length_m``.
    """

    id: str
    shape: Shape
    length_m: float
    diameter_m: float
    mass_kg: float | None = None
    friction: float | None = None
    mesh_path: Path | None = None
    role: str = "custom"
    description: str = ""

    def g_r(self, profile: HandProfile) -> float:
        """G_r = D_o / D_h (dimensionless; above 1 the hand cannot close around it)."""
        return self.diameter_m / profile.D_h_m

    def l_r(self, profile: HandProfile) -> float:
        """L_r = L_o / L_h (dimensionless)."""
        return self.length_m / profile.L_h_m

    @property
    def length_in(self) -> float:
        return m_to_in(self.length_m)

    @property
    def diameter_in(self) -> float:
        return m_to_in(self.diameter_m)

    def to_json(self, profile: HandProfile | None = None) -> dict[str, Any]:
        """Stable JSON keys; with a profile, also its G_r and L_r for that hand."""
        out: dict[str, Any] = {
            "id": self.id,
            "shape": self.shape,
            "length_m": round(self.length_m, 6),
            "diameter_m": round(self.diameter_m, 6),
            "length_in": round(self.length_in, 3),
            "diameter_in": round(self.diameter_in, 3),
            "mass_kg": self.mass_kg,
            "friction": self.friction,
            "mesh_path": None if self.mesh_path is None else str(self.mesh_path),
            "role": self.role,
            "description": self.description,
        }
        if profile is not None:
            out["g_r"] = round(self.g_r(profile), 3)
            out["l_r"] = round(self.l_r(profile), 3)
        return out


# -- the catalog ----------------------------------------------------------------------------
# The CSV says "irregular" for the source's apple and orange; we grasp them as meshes.
_CSV_SHAPES = {"cylinder": "cylinder", "sphere": "sphere", "box": "box", "irregular": "mesh"}


@lru_cache(maxsize=1)
def _load_catalog() -> tuple[ObjectSpec, ...]:
    rows = (line for line in CATALOG_CSV.read_text().splitlines() if not line.startswith("#"))
    specs = []
    for row in csv.DictReader(rows):
        shape = _CSV_SHAPES[row["shape"]]
        mesh = MESH_DIR / f"{row['id']}.obj" if shape == "mesh" else None
        specs.append(
            ObjectSpec(
                id=row["id"],
                shape=shape,  # type: ignore[arg-type]
                length_m=in_to_m(float(row["length_in"])),
                diameter_m=in_to_m(float(row["diameter_in"])),
                mesh_path=mesh,
                role=row["role"],
                description=row["description"],
            )
        )
    return tuple(specs)


def catalog() -> dict[str, ObjectSpec]:
    """The source work's objects shipped with handctl, by id, in catalog order."""
    return {spec.id: spec for spec in _load_catalog()}


CUSTOM_HINT = "give --shape/--mesh with sizes"
"""How a command line names an object not in the catalog (grasp, teach)."""


def catalog_object(object_id: str, *, custom_hint: str = CUSTOM_HINT) -> ObjectSpec:
    """Look up a catalog id, case-insensitively; unknown ids raise ObjectSpecError.

    ``custom_hint`` ends the message: how the caller's input gives an object of its own
    (a command without --mesh, a CSV, a plan), so the message names nothing it lacks.
    """
    objects = catalog()
    by_upper = {k.upper(): v for k, v in objects.items()}
    spec = by_upper.get(object_id.strip().upper())
    if spec is None:
        ids = list(objects)
        sample = f"{', '.join(ids[:3])}, ..., {', '.join(ids[-3:])}"
        raise ObjectSpecError(
            f"unknown object {object_id!r}; catalog ids include {sample} "
            f"(see `handctl objects list`), or {custom_hint}"
        )
    return spec


# -- OBJ meshes -----------------------------------------------------------------------------
@dataclass(frozen=True)
class ObjMesh:
    """Vertices (as written in the file) and faces (0-based vertex indices) of an OBJ."""

    vertices: list[Vec3]
    faces: list[tuple[int, ...]] = field(default_factory=list)

    @property
    def used_vertices(self) -> list[Vec3]:
        """The vertices that faces use (all of them for a file without faces)."""
        used = sorted({i for f in self.faces for i in f}) or range(len(self.vertices))
        return [self.vertices[i] for i in used]

    @property
    def bounds(self) -> tuple[Vec3, Vec3]:
        """(min, max) corner of the axis-aligned bounding box of the used vertices."""
        pts = self.used_vertices
        lo = (min(p[0] for p in pts), min(p[1] for p in pts), min(p[2] for p in pts))
        hi = (max(p[0] for p in pts), max(p[1] for p in pts), max(p[2] for p in pts))
        return lo, hi

    @property
    def extents(self) -> Vec3:
        lo, hi = self.bounds
        return (hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2])

    @property
    def is_flat(self) -> bool:
        """True when the used vertices lie in one plane (or on a line): no volume.

        Bullet collides a moving mesh by its convex hull, and a flat hull is a sheet that no
        scaling thickens (a zero extent stays zero). Judged by the smallest singular value
        of the centred vertices against the largest, so a tilted sheet counts as flat too.
        """
        import numpy as np

        pts = np.asarray(self.used_vertices, dtype=float)
        spread = np.linalg.svd(pts - pts.mean(axis=0), compute_uv=False)
        return bool(spread.size < 3 or spread[2] <= FLAT_RATIO * spread[0])


def read_obj(path: str | Path) -> ObjMesh:
    """Read the geometry of a Wavefront OBJ: ``v`` and ``f`` lines (other lines ignored).

    Face entries may be ``i``, ``i/t``, ``i//n`` or ``i/t/n``, and negative (relative)
    indices are resolved. Raises ObjectSpecError for a missing, unreadable or malformed
    file, or one without any face.
    """
    if not str(path).strip():  # Path("") is ".": said "mesh '.' is not an .obj file"
        raise ObjectSpecError(f"mesh {str(path)!r} is empty; give a Wavefront .obj file")
    path = Path(path)
    if path.suffix.lower() != ".obj":
        raise ObjectSpecError(f"mesh {str(path)!r} is not an .obj file; give a Wavefront .obj")
    from handctl.outfiles import read_user_text

    text = read_user_text(
        path,
        file_label=f"mesh file {str(path)!r}",
        dir_label=f"mesh {str(path)!r}",
        expected="an .obj file",
        error=ObjectSpecError,
        encoding=None,  # the locale's, as any text editor that wrote it
        undecodable="not text",
    )
    # A byte-order mark (Windows editors write one) is U+FEFF in a UTF-8 locale and "ï»¿" in
    # a Latin-1 one. Glued to line 1 it hid that line's "v" here, and PyBullet's OBJ loader,
    # which reads the file itself, still loses that line: harmless for a comment, not data.
    unmarked = text.removeprefix("\ufeff").removeprefix("\xef\xbb\xbf")
    first = unmarked.split("\n", 1)[0].split("#", 1)[0].split()
    if unmarked != text and first[:1] in (["v"], ["f"]):
        raise ObjectSpecError(
            f"mesh file {str(path)!r} starts with a byte-order mark before its first "
            f"{'vertex' if first[0] == 'v' else 'face'}, which PyBullet's OBJ loader drops "
            "with that line; save it as UTF-8 without BOM (or begin it with a # comment)"
        )
    text = unmarked
    vertices: list[Vec3] = []
    faces: list[tuple[int, ...]] = []
    for lineno, raw in enumerate(text.splitlines(), start=1):
        parts = raw.split("#", 1)[0].split()
        if not parts:
            continue
        where = f"mesh file {str(path)!r} line {lineno}"
        if parts[0] == "v":
            try:
                xyz = tuple(float(p) for p in parts[1:4])
            except ValueError:
                xyz = ()
            if len(xyz) != 3 or not all(math.isfinite(c) for c in xyz):
                raise ObjectSpecError(f"{where}: vertex {raw.strip()!r} needs 3 finite numbers")
            vertices.append(xyz)  # type: ignore[arg-type]
        elif parts[0] == "f":
            if len(parts) < 4:
                raise ObjectSpecError(f"{where}: face {raw.strip()!r} needs at least 3 vertices")
            face = []
            for token in parts[1:]:
                try:
                    index = int(token.split("/", 1)[0])
                except ValueError:
                    raise ObjectSpecError(
                        f"{where}: face index {token!r} is not an integer"
                    ) from None
                resolved = index - 1 if index > 0 else len(vertices) + index
                if index == 0 or not 0 <= resolved < len(vertices):
                    raise ObjectSpecError(
                        f"{where}: face index {token!r} names no vertex "
                        f"(1..{len(vertices)} defined so far)"
                    )
                face.append(resolved)
            faces.append(tuple(face))
    if not faces:
        raise ObjectSpecError(f"mesh file {str(path)!r} has no faces; it needs a closed surface")
    return ObjMesh(vertices, faces)


# -- user input ------------------------------------------------------------------------------
_UNIT_RE = re.compile(r"[a-zA-Z\"]+\s*$")
_DISPLAY_UNITS = {"in": "in", '"': "in", "mm": "mm", "cm": "cm", "m": "m"}


def typed_unit(text: str | float | None) -> str:
    """The length unit a person typed ("2.9in" -> "in", "74mm" -> "mm"); bare -> "in"."""
    if text is None or not isinstance(text, str):
        return "in"
    match = _UNIT_RE.search(text.strip())
    return _DISPLAY_UNITS.get(match.group(0).strip().lower(), "in") if match else "in"


def format_length(metres: float, unit: str = "in", extra_digits: int = 0) -> str:
    """A length for messages, in ``unit`` (in, mm, cm or m), e.g. "4.20 in", "94.0 mm";
    ``extra_digits`` more decimals than usual."""
    if unit == "mm":
        return f"{metres * 1e3:.{1 + extra_digits}f} mm"
    if unit == "cm":
        return f"{metres * 1e2:.{2 + extra_digits}f} cm"
    if unit == "m":
        return f"{metres:.{4 + extra_digits}f} m"
    return f"{metres / INCH_M:.{2 + extra_digits}f} in"


def distinct_lengths(a_m: float, b_m: float, unit: str = "in") -> tuple[str, str]:
    """``a_m`` and ``b_m`` (m) as :func:`format_length` shows them, with up to 3 more
    decimals until they differ, so a refusal never reads "94.0 mm exceeds ... 94.0 mm"."""
    for extra in range(4):
        a, b = format_length(a_m, unit, extra), format_length(b_m, unit, extra)
        if a != b:
            break
    return a, b


_MASS_RE = re.compile(r"^\s*([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)\s*([a-zA-Z]*)\s*$")
_MASS_UNITS_KG = {"": 1.0, "kg": 1.0, "g": 1e-3}


def parse_mass(text: str | float | int) -> float:
    """Parse a mass such as ``"80g"``, ``"0.08kg"`` or ``0.08`` and return kilograms.

    A bare number is kilograms (SI, as inside handctl). Raises ObjectSpecError naming the
    value unless it is a positive finite mass in g or kg, at most :data:`MAX_MASS_KG`.
    """
    if isinstance(text, int | float):
        value, unit = float(text), ""
    else:
        match = _MASS_RE.match(text)
        if not match:
            raise ObjectSpecError(
                f"mass {text!r} is not a mass; use a number with g or kg "
                f"(a bare number is kg), e.g. 80g or 0.08kg{decimal_comma_hint(text)}"
            )
        value, unit = float(match.group(1)), match.group(2).lower()
        if unit not in _MASS_UNITS_KG:
            raise ObjectSpecError(
                f"mass {text!r} has unknown unit {match.group(2)!r}; allowed units: g, kg"
            )
    if not math.isfinite(value) or value <= 0:
        raise ObjectSpecError(f"mass {text!r} must be a positive mass (g or kg)")
    kg = value * _MASS_UNITS_KG[unit]
    if kg > MAX_MASS_KG:
        raise ObjectSpecError(
            f"mass {text!r} is {kg:g} kg; allowed: 0 < kg <= {MAX_MASS_KG:g} (a bare number "
            "is kg; e.g. 80g)"
        )
    return kg


def parse_friction(value: float | str) -> float:
    """A Coulomb friction coefficient: 0 < mu <= MAX_FRICTION (typically 0.3 to 1.5)."""
    try:
        mu = float(value)
    except (TypeError, ValueError):
        mu = math.nan
    if not math.isfinite(mu) or mu <= 0:
        hint = decimal_comma_hint(value) if isinstance(value, str) else ""
        raise ObjectSpecError(
            f"friction {value!r} must be a positive coefficient, typically 0.3 to 1.5{hint}"
        )
    if mu > MAX_FRICTION:
        raise ObjectSpecError(
            f"friction {value!r} must be a positive coefficient up to {MAX_FRICTION:g}, "
            "typically 0.3 to 1.5"
        )
    return mu


def parse_height(text: str | float | int) -> float:
    """Object height H in inches from ``2.5``, ``"2.5"``, ``"2.5in"`` or ``"63.5mm"``.

    A bare number is inches and is returned as given (zero or negative included), so that
    :func:`check_graspable` can say which range is allowed.
    """
    if isinstance(text, int | float):
        return float(text)
    try:
        return float(text)
    except ValueError:
        pass
    try:
        return m_to_in(parse_length(text, what="height"))
    except HandctlError as exc:
        raise ObjectSpecError(str(exc)) from None


def _length(text: str | float | None, what: str) -> float | None:
    if text is None:
        return None
    try:
        return parse_length(text, what=what)
    except ObjectSpecError:
        raise
    except HandctlError as exc:
        raise ObjectSpecError(str(exc)) from None


def resolve_object(
    object_id: str | None = None,
    *,
    shape: str | None = None,
    diameter: str | float | None = None,
    length: str | float | None = None,
    mesh: str | Path | None = None,
    mass: str | float | None = None,
    friction: float | str | None = None,
    custom_hint: str = CUSTOM_HINT,
) -> ObjectSpec:
    """Build the object a command asks for.

    Either a catalog id (case-insensitive), or a shape with sizes: ``cylinder`` and ``box``
    need ``diameter`` and ``length``; ``sphere`` only ``diameter``; ``mesh`` (implied by
    ``mesh=``) needs an .obj path, and its sizes default to the mesh's bounding box (D_o the
    larger horizontal extent). Sizes are lengths with units (``"2.9in"``, ``"74mm"``; bare
    numbers are inches); ``mass`` is g or kg (bare number kg). Every bad input raises
    ObjectSpecError with one line naming the value and what is allowed; an unknown id's
    ends with ``custom_hint`` (see :func:`catalog_object`).
    """
    mass_kg = None if mass is None else parse_mass(mass)
    mu = None if friction is None else parse_friction(friction)
    if object_id is not None:
        if shape is not None or mesh is not None or diameter is not None or length is not None:
            raise ObjectSpecError(
                f"object {object_id!r} comes from the catalog with its own sizes; give either "
                "--object ID or --shape/--mesh with --diameter/--length, not both"
            )
        spec = catalog_object(object_id, custom_hint=custom_hint)
        return _with(spec, mass_kg, mu)

    if shape is not None:
        shape = shape.strip().lower()
        if shape not in SHAPES:
            raise ObjectSpecError(f"unknown shape {shape!r}; shapes: {', '.join(SHAPES)}")
    if mesh is not None:
        if shape not in (None, "mesh"):
            raise ObjectSpecError(
                f"--mesh gives a mesh object, but --shape is {shape!r}; drop --shape or use "
                "--shape mesh"
            )
        shape = "mesh"
    if shape is None:
        raise ObjectSpecError(
            "no object given; use --object ID (see `handctl objects list`), or --shape "
            f"{'|'.join(s for s in SHAPES if s != 'mesh')} with sizes, or --mesh FILE.obj"
        )

    d_m = _length(diameter, "diameter")
    l_m = _length(length, "length")
    if l_m is not None and l_m > MAX_SIZE_M:
        # D_o has the hand's G_r <= 1 check; L_o had no bound at all.
        raise ObjectSpecError(
            f"length {length!r} is {format_length(l_m, 'm')}, over the {MAX_SIZE_M:g} m limit "
            "of an object to grasp (a bare number is inches)"
        )
    if shape == "mesh":
        if mesh is None:
            raise ObjectSpecError("shape 'mesh' needs --mesh FILE.obj")
        obj = read_obj(mesh)  # before Path(): an empty --mesh '' would read as "."
        mesh_path = Path(mesh)
        ext = obj.extents
        if obj.is_flat:
            # Sizes cannot help: scaling keeps a zero thickness zero.
            raise ObjectSpecError(
                f"mesh file {str(mesh_path)!r} is flat: its vertices lie in one plane "
                f"(bounding box {ext[0]:g} x {ext[1]:g} x {ext[2]:g}), so it has no volume to "
                "grasp; give a closed surface"
            )
        from_mesh = (d_m is None and max(ext[0], ext[1]) > MAX_SIZE_M) or (
            l_m is None and ext[2] > MAX_SIZE_M
        )
        if from_mesh:
            raise ObjectSpecError(
                f"mesh file {str(mesh_path)!r} measures {ext[0]:g} x {ext[1]:g} x {ext[2]:g} m "
                f"(OBJ coordinates are read as metres), over the {MAX_SIZE_M:g} m limit; if it "
                "was drawn in mm or inches, give both --diameter and --length (e.g. 74mm)"
            )
        if d_m is None:
            d_m = max(ext[0], ext[1])
        if l_m is None:
            l_m = ext[2]
        return ObjectSpec(
            id=mesh_path.stem,
            shape="mesh",
            length_m=l_m,
            diameter_m=d_m,
            mass_kg=mass_kg,
            friction=mu,
            mesh_path=mesh_path.resolve(),
            description=f"mesh {mesh_path.name}",
        )

    if d_m is None:
        raise ObjectSpecError(f"shape {shape!r} needs --diameter (e.g. 2.9in or 74mm)")
    if shape == "sphere":
        if l_m is not None and not math.isclose(l_m, d_m, rel_tol=1e-6):
            raise ObjectSpecError(
                f"a sphere's length is its diameter; length {length!r} differs from diameter "
                f"{diameter!r} (give only --diameter)"
            )
        l_m = d_m
        object_id = f"sphere-{m_to_in(d_m):.2f}in"
    else:
        if l_m is None:
            raise ObjectSpecError(f"shape {shape!r} needs --length (e.g. 4.91in or 125mm)")
        object_id = f"{shape}-{m_to_in(d_m):.2f}x{m_to_in(l_m):.2f}in"
    return ObjectSpec(
        id=object_id,
        shape=shape,  # type: ignore[arg-type]
        length_m=l_m,
        diameter_m=d_m,
        mass_kg=mass_kg,
        friction=mu,
        description=f"custom {shape}",
    )


def _with(spec: ObjectSpec, mass_kg: float | None, friction: float | None) -> ObjectSpec:
    from dataclasses import replace

    changes: dict[str, Any] = {}
    if mass_kg is not None:
        changes["mass_kg"] = mass_kg
    if friction is not None:
        changes["friction"] = friction
    return replace(spec, **changes) if changes else spec


# -- can this hand take it? --------------------------------------------------------------------
G_R_TOLERANCE = 1e-9
"""Slack on G_r <= 1 so that D_h itself, typed in any unit, is accepted."""


def diameter_too_large(profile: HandProfile, diameter_m: float) -> bool:
    """D_o (m) above the hand's D_h, i.e. G_r > 1 (with :data:`G_R_TOLERANCE` slack)."""
    return diameter_m / profile.D_h_m > 1.0 + G_R_TOLERANCE


def diameter_too_small(profile: HandProfile, diameter_m: float) -> bool:
    """D_o (m) below the profile's ``min_diameter_mm`` (with :data:`G_R_TOLERANCE` slack)."""
    return diameter_m < profile.dimensions.min_diameter_mm / 1e3 * (1.0 - G_R_TOLERANCE)


def lowest_finger_z_m(profile: HandProfile) -> float | None:
    """z (m, hand frame) of the lowest edge of any finger base; None without finger geometry.

    The base of each finger's first link, less half that link's width: below this nothing
    of the hand can reach an object.
    """
    if not profile.fingers:
        return None
    return min((f.base_mm[2] - f.links[0].width_mm / 2.0) / 1e3 for f in profile.fingers)


def check_height(profile: HandProfile, height_in: float, *, height_unit: str = "in") -> None:
    """Refuse a height ``height_in`` (inches, downwards) outside 0 < H <= the profile's
    ``dimensions.max_height_in``, whatever the object; the message shows ``height_unit``.

    Apart from :func:`check_graspable` so that a command that learns its object late (the
    glove's grasp by demonstration) can refuse a bad --height before it starts.
    """
    h_max = profile.dimensions.max_height_in
    if not (math.isfinite(height_in) and 0.0 < height_in <= h_max):
        limit = format_length(in_to_m(h_max), height_unit)
        if math.isfinite(height_in):
            shown, limit = distinct_lengths(in_to_m(height_in), in_to_m(h_max), height_unit)
        else:
            shown = f"{height_in}"
        raise ObjectSpecError(
            f"height {shown} is outside {profile.name}'s range 0 < H <= {limit} (measured down "
            "from the index metacarpal)"
        )


def check_graspable(
    profile: HandProfile,
    obj: ObjectSpec,
    height_in: float,
    *,
    unit: str = "in",
    height_unit: str = "in",
) -> None:
    """Refuse an object the hand cannot take at height ``height_in`` (inches, downwards).

    Raises ObjectSpecError when G_r > 1, when D_o is below the profile's smallest graspable
    diameter, when H is outside 0 < H <= ``dimensions.max_height_in``, or when the whole
    object (z from -H to -H + L_o) lies below the lowest finger base. Sizes in messages are
    in ``unit``, heights in ``height_unit`` (what the person typed; inches by default).
    """
    hand = profile.name
    d = obj.diameter_m
    if diameter_too_large(profile, d):
        shown, limit = distinct_lengths(d, profile.D_h_m, unit)
        raise ObjectSpecError(f"diameter {shown} exceeds {hand}'s largest graspable {limit}")
    if diameter_too_small(profile, d):
        d_min = profile.dimensions.min_diameter_mm
        in_mm, limit = format_length(d, "mm"), f"{d_min:g} mm"
        if in_mm == limit:
            in_mm, limit = distinct_lengths(d, d_min / 1e3, "mm")
        shown = in_mm if unit == "mm" else f"{format_length(d, unit)} ({in_mm})"
        raise ObjectSpecError(
            f"diameter {shown} is smaller than {hand}'s smallest graspable {limit}"
        )
    check_height(profile, height_in, height_unit=height_unit)
    z_low = lowest_finger_z_m(profile)
    top = -in_to_m(height_in) + obj.length_m
    if z_low is not None and top < z_low:
        raise ObjectSpecError(
            f"object {obj.id} (length {format_length(obj.length_m, unit)}) at height "
            f"{format_length(in_to_m(height_in), height_unit)} lies entirely below {hand}'s "
            f"fingers: its top is {format_length(-top, height_unit)} below the index "
            f"metacarpal, lower than the lowest finger base at {format_length(-z_low, height_unit)}"
        )
