"""Objects: the catalog, sizes with units, the graspability checks and the shipped meshes."""

from __future__ import annotations

import csv
import importlib.util
import math
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from handctl.errors import HandctlError, ObjectSpecError
from handctl.objects import (
    MESH_DIR,
    ObjectSpec,
    catalog,
    check_graspable,
    lowest_finger_z_m,
    parse_friction,
    parse_height,
    parse_mass,
    read_obj,
    resolve_object,
    typed_unit,
)
from handctl.profile import load_profile
from handctl.units import INCH_M, in_to_m, parse_length

H2 = load_profile("H2")
H1 = load_profile("H1")


def refusal(profile, obj: ObjectSpec, height_in: float, **kw) -> str:
    with pytest.raises(ObjectSpecError) as info:
        check_graspable(profile, obj, height_in, **kw)
    assert "\n" not in str(info.value)
    return str(info.value)


def cylinder(diameter: str, length: str = "4in") -> ObjectSpec:
    return resolve_object(shape="cylinder", diameter=diameter, length=length)


# -- catalog ---------------------------------------------------------------------------------
def test_catalog_has_the_33_objects_of_the_source() -> None:
    objects = catalog()
    assert len(objects) == 33
    roles = Counter(o.role for o in objects.values())
    assert roles == {"train": 25, "test": 3, "unknown": 3, "irregular": 2}
    assert Counter(o.shape for o in objects.values()) == {"cylinder": 23, "sphere": 8, "mesh": 2}


def test_c22_dimensions() -> None:
    c22 = catalog()["C22"]
    assert c22.shape == "cylinder" and c22.role == "test"
    assert c22.length_m == pytest.approx(4.00 * INCH_M)
    assert c22.diameter_m == pytest.approx(2.13 * INCH_M)
    assert c22.g_r(H2) == pytest.approx(2.13 / 3.70)
    assert c22.l_r(H2) == pytest.approx(4.00 / 3.75)
    assert c22.to_json(H2)["g_r"] == 0.576


def test_catalog_ratios_match_the_published_ones() -> None:
    text = (Path(__file__).parents[1] / "handctl" / "data" / "objects.csv").read_text()
    rows = csv.DictReader(line for line in text.splitlines() if not line.startswith("#"))
    for row in rows:
        spec = catalog()[row["id"]]
        assert spec.g_r(H1) == pytest.approx(float(row["norm_diameter"]), abs=0.006), row["id"]
        assert spec.l_r(H1) == pytest.approx(float(row["norm_length"]), abs=0.006), row["id"]


def test_irregular_objects_are_meshes_that_ship_with_the_package() -> None:
    for oid in ("UO1", "UO2"):
        spec = catalog()[oid]
        assert spec.shape == "mesh"
        assert spec.mesh_path is not None and spec.mesh_path.is_file()
        assert spec.mesh_path.parent == MESH_DIR


def test_catalog_lookup_is_case_insensitive_and_unknown_ids_say_where_to_look() -> None:
    assert resolve_object("c22") == catalog()["C22"]
    with pytest.raises(ObjectSpecError) as info:
        resolve_object("C99")
    assert "'C99'" in str(info.value) and "handctl objects list" in str(info.value)
    assert str(info.value).endswith("or give --shape/--mesh with sizes")  # grasp's, teach's
    # a caller without those options names its own way to a custom object
    with pytest.raises(ObjectSpecError, match=r"or give shape columns$"):
        resolve_object("C99", custom_hint="give shape columns")


def test_catalog_object_takes_mass_and_friction() -> None:
    spec = resolve_object("S1", mass="120g", friction="0.6")
    assert spec.mass_kg == pytest.approx(0.12) and spec.friction == 0.6
    assert spec.diameter_m == catalog()["S1"].diameter_m


# -- units -----------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("text", "metres"),
    [("2.9in", 2.9 * INCH_M), ('2.9"', 2.9 * INCH_M), ("74mm", 0.074), ("7.4cm", 0.074),
     ("0.074m", 0.074), ("2", 2 * INCH_M), (" 74 MM ", 0.074), (".5in", 0.5 * INCH_M)],
)  # fmt: skip
def test_lengths_with_units(text: str, metres: float) -> None:
    assert parse_length(text) == pytest.approx(metres)


@pytest.mark.parametrize(
    ("text", "needle"),
    [("2ft", "unknown unit 'ft'"), ("-2in", "must be a positive length"),
     ("0", "must be a positive length"), ("abc", "is not a length"), ("2 in 3", "is not a length")],
)  # fmt: skip
def test_bad_lengths_name_the_value(text: str, needle: str) -> None:
    with pytest.raises(HandctlError) as info:
        parse_length(text, what="diameter")
    assert needle in str(info.value) and repr(text) in str(info.value)


@pytest.mark.parametrize(
    ("parse", "text"),
    [(parse_length, "2,9in"), (parse_height, "2,5"), (parse_mass, "80,5g"),
     (parse_friction, "0,8")],
)  # fmt: skip
def test_a_decimal_comma_is_refused_saying_to_write_a_point(parse, text: str) -> None:
    # "2,9in" read "is not a length"; "0,8" read "must be a positive coefficient"
    with pytest.raises(HandctlError) as info:
        parse(text)
    assert repr(text) in str(info.value) and "decimal point" in str(info.value)


def test_a_mass_heavier_than_a_plan_takes_is_refused_on_the_command_line_too() -> None:
    """A bare --mass 80 is 80 kg: a plan refuses anything over 20 kg, but grasp, teach and
    emulate hung an 80 kg object (or a 100 t one) in the hand, which then simply fell."""
    from tests.cli import run

    for text in ("80", "20001g", 1e5):
        with pytest.raises(ObjectSpecError) as info:
            parse_mass(text)
        assert str(info.value).startswith(f"mass {text!r} is ")
        assert "allowed: 0 < kg <= 20" in str(info.value)
    assert parse_mass("20kg") == 20.0
    assert parse_mass("20000g") == pytest.approx(20.0)
    r = run("grasp", "--hand", "H2", "--object", "C22", "--height", "2.5", "--mass", "80")
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    assert [ln for ln in r.stderr.splitlines() if ln.strip()] == [
        "handctl: error: mass '80' is 80 kg; allowed: 0 < kg <= 20 (a bare number is kg; e.g. 80g)"
    ]


def test_a_friction_above_what_a_plan_takes_is_refused_on_the_command_line_too() -> None:
    """A plan refuses a friction coefficient over 5; --friction 1e9 (or 80, a percentage)
    was taken by grasp, teach and emulate."""
    for text in ("1e9", "80", 5.01):
        with pytest.raises(ObjectSpecError) as info:
            parse_friction(text)
        assert str(info.value) == (
            f"friction {text!r} must be a positive coefficient up to 5, typically 0.3 to 1.5"
        )
    assert parse_friction("5") == 5.0 and parse_friction(0.6) == 0.6


def test_masses_heights_and_typed_units() -> None:
    assert parse_mass("80g") == pytest.approx(0.08)
    assert parse_mass("0.08kg") == pytest.approx(0.08)
    assert parse_mass("0.08") == pytest.approx(0.08)
    for bad in ("3lb", "-1g", "heavy", "0"):
        with pytest.raises(ObjectSpecError, match="mass"):
            parse_mass(bad)
    assert parse_height("2.5") == 2.5
    assert parse_height("63.5mm") == pytest.approx(2.5)
    assert parse_height("-1") == -1.0  # range is check_graspable's job, with its message
    assert [typed_unit(t) for t in ("2.9in", "74mm", "7cm", "2", None, '3"')] == [
        "in", "mm", "cm", "in", "in", "in",
    ]  # fmt: skip


# -- shapes ----------------------------------------------------------------------------------
def test_shapes_from_sizes() -> None:
    c = cylinder("2.9in", "4.91in")
    assert (c.shape, c.diameter_m, c.length_m) == ("cylinder", 2.9 * INCH_M, 4.91 * INCH_M)
    s = resolve_object(shape="sphere", diameter="74mm")
    assert s.length_m == s.diameter_m == pytest.approx(0.074)
    b = resolve_object(shape="BOX", diameter="50mm", length="10cm")
    assert b.shape == "box" and b.length_m == pytest.approx(0.1)


@pytest.mark.parametrize(
    ("kwargs", "needle"),
    [
        ({}, "no object given"),
        ({"shape": "cone", "diameter": "2"}, "unknown shape 'cone'; shapes: cylinder, sphere, box"),
        ({"shape": "cylinder", "diameter": "2in"}, "needs --length"),
        ({"shape": "box", "length": "2in"}, "needs --diameter"),
        ({"shape": "sphere", "diameter": "2in", "length": "3in"}, "a sphere's length"),
        ({"shape": "cylinder", "diameter": "-2in", "length": "3"}, "'-2in' must be a positive"),
        ({"shape": "cylinder", "diameter": "2furlong", "length": "3"}, "unknown unit 'furlong'"),
        ({"object_id": "C22", "shape": "sphere"}, "not both"),
        ({"shape": "mesh"}, "needs --mesh"),
        ({"shape": "sphere", "mesh": "x.obj"}, "drop --shape"),
        ({"mesh": "absent.obj"}, "'absent.obj' does not exist"),
        ({"mesh": "apple.stl"}, "not an .obj file"),
    ],
)
def test_bad_object_specs_give_one_line(kwargs: dict, needle: str) -> None:
    with pytest.raises(ObjectSpecError) as info:
        resolve_object(**kwargs)
    assert needle in str(info.value) and "\n" not in str(info.value)


def test_mesh_sizes_default_to_its_bounding_box_and_can_be_given(tmp_path: Path) -> None:
    path = tmp_path / "wedge.obj"
    path.write_text(
        "v 0 0 0\nv 0.05 0 0\nv 0 0.04 0\nv 0 0 0.08\nf 1 3 2\nf 1 2 4\nf 1 4 3\nf 2 3 4\n"
    )
    spec = resolve_object(mesh=path)
    assert spec.shape == "mesh" and spec.id == "wedge" and spec.mesh_path == path.resolve()
    assert spec.diameter_m == pytest.approx(0.05) and spec.length_m == pytest.approx(0.08)
    sized = resolve_object(mesh=str(path), diameter="2in", length="3in")
    assert sized.diameter_m == pytest.approx(2 * INCH_M)


@pytest.mark.parametrize(
    ("text", "needle"),
    [("v 0 0 0\nv 1 0 0\n", "has no faces"),
     ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 7\n", "face index '7' names no vertex"),
     ("v 0 0 zero\n", "needs 3 finite numbers"),
     ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2\n", "needs at least 3 vertices"),
     ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 a 3\n", "is not an integer")],
)  # fmt: skip
def test_bad_mesh_files(tmp_path: Path, text: str, needle: str) -> None:
    path = tmp_path / "bad.obj"
    path.write_text(text)
    with pytest.raises(ObjectSpecError) as info:
        resolve_object(mesh=path)
    assert needle in str(info.value) and str(path) in str(info.value)


def test_obj_reader_resolves_slashes_and_negative_indices(tmp_path: Path) -> None:
    path = tmp_path / "tri.obj"
    path.write_text("# c\nv 0 0 0\nv 1 0 0\nv 0 1 0\nvn 0 0 1\nf 1/1/1 2//1 -1\n")
    assert read_obj(path).faces == [(0, 1, 2)]


# -- graspability ----------------------------------------------------------------------------
def test_g_r_above_one_is_refused_with_the_exact_message() -> None:
    assert refusal(H2, cylinder("4.2in"), 2.5) == (
        "diameter 4.20 in exceeds H2's largest graspable 3.70 in"
    )
    assert refusal(H2, cylinder("106.68mm"), 2.5, unit="mm") == (
        "diameter 106.7 mm exceeds H2's largest graspable 94.0 mm"
    )


def test_the_largest_graspable_diameter_itself_is_accepted_in_any_unit() -> None:
    for d in ("3.70in", "93.98mm", "9.398cm"):
        check_graspable(H2, cylinder(d), 2.5)


def test_diameter_below_the_smallest_graspable_is_refused() -> None:
    smallest = H2.dimensions.min_diameter_mm
    assert refusal(H2, cylinder("0.8in"), 2.5) == (
        f"diameter 0.80 in (20.3 mm) is smaller than H2's smallest graspable {smallest:.1f} mm"
    )
    assert refusal(H2, cylinder("20mm"), 2.5, unit="mm").endswith(
        f"smaller than H2's smallest graspable {smallest:.1f} mm"
    )
    check_graspable(H2, cylinder(f"{smallest}mm"), 2.5)
    # The source grasped C10 (1.10 in = 27.9 mm), just under its "about 28.5 mm".
    check_graspable(H2, catalog()["C10"], 2.5)


@pytest.mark.parametrize("height", [0.0, -1.0, 6.01, math.nan, math.inf])
def test_height_outside_the_hand_is_refused(height: float) -> None:
    message = refusal(H2, catalog()["C22"], height)
    assert "outside H2's range 0 < H <= 6.00 in" in message


def test_height_limits_and_their_unit() -> None:
    check_graspable(H2, catalog()["C22"], H2.dimensions.max_height_in)
    check_graspable(H2, catalog()["C22"], 0.01)
    message = refusal(H2, catalog()["C22"], 8.0, height_unit="mm")
    assert message.startswith("height 203.2 mm is outside") and "152.4 mm" in message


def test_object_entirely_below_the_fingers_is_refused() -> None:
    z_low = lowest_finger_z_m(H2)
    assert z_low == pytest.approx(-(68.0 + 16.0 / 2) / 1e3)  # little finger base, half width
    c4 = catalog()["C4"]  # 1.88 in tall
    message = refusal(H2, c4, 5.0)
    assert "object C4" in message and "lies entirely below H2's fingers" in message
    # just reaching the lowest finger is enough
    reach_in = (c4.length_m - z_low) / INCH_M
    check_graspable(H2, c4, reach_in - 1e-6)
    refusal(H2, c4, reach_in + 1e-3)


def test_catalog_objects_are_graspable_at_the_taught_heights() -> None:
    # The source grasped C10 (1.10 in = 27.9 mm) in training although it calls 28.5 mm the
    # smallest graspable cylinder ("about"); whether C10 passes is the profile's call
    # (dimensions.min_diameter_mm), so only objects above that minimum are asserted here.
    d_min = H2.dimensions.min_diameter_mm / 1e3
    for spec in catalog().values():
        for h in (1.0, 1.5, 2.5, 3.5):
            if spec.diameter_m >= d_min:
                check_graspable(H2, spec, h)
            else:
                assert "smallest graspable" in refusal(H2, spec, h)


# -- the shipped meshes --------------------------------------------------------------------------
def _mesh(oid: str) -> tuple[np.ndarray, np.ndarray]:
    mesh = read_obj(MESH_DIR / f"{oid}.obj")
    return np.array(mesh.vertices), np.array(mesh.faces)


@pytest.mark.parametrize("oid", ["UO1", "UO2"])
def test_meshes_are_closed_watertight_and_outward(oid: str) -> None:
    v, f = _mesh(oid)
    assert f.shape[1] == 3 and 500 <= len(f) <= 5000
    directed = Counter(
        (int(a), int(b)) for tri in f for a, b in zip(tri, np.roll(tri, -1), strict=True)
    )
    assert max(directed.values()) == 1, "an edge is used twice in the same direction"
    assert all((b, a) in directed for a, b in directed), "an edge has only one face"
    edges = {tuple(sorted(e)) for e in directed}
    assert len(v) - len(edges) + len(f) == 2, "a closed surface of genus 0"
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    cross = np.cross(b - a, c - a)
    assert (np.linalg.norm(cross, axis=1) > 1e-12).all(), "degenerate triangle"
    volume = np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0
    assert volume > 0, "normals point inwards"
    # outward: far from the poles' dimples every face looks away from the centre
    centroids = (a + b + c) / 3
    equator = np.abs(centroids[:, 2]) < 0.02
    assert (np.einsum("ij,ij->i", cross[equator], centroids[equator]) > 0).all()


@pytest.mark.parametrize("oid", ["UO1", "UO2"])
def test_mesh_bounding_box_is_the_catalog_size_centred_at_the_origin(oid: str) -> None:
    v, _ = _mesh(oid)
    spec = catalog()[oid]
    lo, hi = v.min(axis=0), v.max(axis=0)
    np.testing.assert_allclose(
        hi - lo, [spec.diameter_m, spec.diameter_m, spec.length_m], atol=1e-6
    )
    np.testing.assert_allclose((hi + lo) / 2, [0, 0, 0], atol=1e-6)
    assert resolve_object(mesh=spec.mesh_path).diameter_m == pytest.approx(
        spec.diameter_m, abs=1e-6
    )


def test_meshes_are_not_round() -> None:
    for oid in ("UO1", "UO2"):
        v, _ = _mesh(oid)
        spec = catalog()[oid]
        scaled = v / np.array([spec.diameter_m, spec.diameter_m, spec.length_m]) * 2
        r = np.linalg.norm(scaled, axis=1)
        assert r.std() > 0.01, f"{oid} is a plain ellipsoid"
    # the apple has a stem dimple: its top pole is well below its highest point
    v, _ = _mesh("UO1")
    on_axis = v[np.hypot(v[:, 0], v[:, 1]) < 2e-3]
    assert on_axis[:, 2].max() < v[:, 2].max() - 3e-3


def test_meshes_are_what_the_generator_makes() -> None:
    script = MESH_DIR / "make_meshes.py"
    spec = importlib.util.spec_from_file_location("make_meshes", script)
    assert spec is not None and spec.loader is not None
    gen = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(gen)
    for oid, radius in (("UO1", gen.apple_radius), ("UO2", gen.orange_radius)):
        obj = catalog()[oid]
        v, f = gen.build(radius, obj.diameter_m, obj.length_m)
        v_file, f_file = _mesh(oid)
        np.testing.assert_array_equal(f, f_file)
        np.testing.assert_allclose(v, v_file, atol=1e-7)


def test_in_to_m_round_trip_for_catalog_sizes() -> None:
    assert catalog()["UC1"].diameter_in == pytest.approx(2.90)
    assert in_to_m(2.90) == pytest.approx(catalog()["UC1"].diameter_m)


@pytest.mark.parametrize(
    ("text", "sizes"),
    [("v 0 0 0\nv 0.05 0 0\nv 0 0.05 0.05\nf 1 2 3\n", {}),  # one tilted triangle
     ("v 0 0 0\nv 0.05 0 0\nv 0 0.05 0\nv 0.05 0.05 0\nf 1 2 3\nf 2 4 3\n",
      {"diameter": "50mm", "length": "50mm"})],  # flat in z: sizes cannot give it volume
)  # fmt: skip
def test_a_mesh_with_no_volume_is_refused_whatever_its_sizes(
    tmp_path: Path, text: str, sizes: dict[str, str]
) -> None:
    # Bullet collides a moving mesh by its convex hull: a flat one is a sheet that falls
    # through the fingers, which the grasp reported as a drop
    path = tmp_path / "sheet.obj"
    path.write_text(text)
    with pytest.raises(ObjectSpecError) as info:
        resolve_object(mesh=path, **sizes)
    message = str(info.value)
    assert str(path) in message and "one plane" in message and "\n" not in message
    assert "--diameter" not in message  # giving sizes does not help a flat mesh


CUBE_74 = "".join(f"v {x} {y} {z}\n" for x in (-37, 37) for y in (-37, 37) for z in (-37, 37))
CUBE_74 += "f 1 2 4 3\nf 5 7 8 6\nf 1 5 6 2\nf 3 4 8 7\nf 1 3 7 5\nf 2 6 8 4\n"


@pytest.mark.parametrize("sizes", [{}, {"diameter": "74mm"}, {"length": "74mm"}])
def test_a_mesh_drawn_in_mm_is_refused_saying_obj_is_read_in_metres(
    tmp_path: Path, sizes: dict[str, str]
) -> None:
    # A 74 mm cube exported in mm reads as 74 m; with --diameter alone its length stayed 74 m,
    # and the grasp of a 74 m pole "held"
    path = tmp_path / "cube_mm.obj"
    path.write_text(CUBE_74)
    with pytest.raises(ObjectSpecError) as info:
        resolve_object(mesh=path, **sizes)
    message = str(info.value)
    assert str(path) in message and "74 x 74 x 74" in message and "metres" in message
    assert "--diameter" in message and "--length" in message and "\n" not in message
    sized = resolve_object(mesh=path, diameter="74mm", length="74mm")
    assert sized.diameter_m == pytest.approx(0.074) and sized.length_m == pytest.approx(0.074)


@pytest.mark.parametrize("length", ["1e9mm", "120", "1.5m"])
def test_a_length_over_a_metre_is_refused(length: str) -> None:
    # "120" is 120 in (3 m): refused, where a 3 m or 1000 km pole was grasped and "held"
    with pytest.raises(ObjectSpecError) as info:
        resolve_object(shape="cylinder", diameter="74mm", length=length)
    message = str(info.value)
    assert f"length {length!r}" in message and "1 m" in message and "\n" not in message
    assert resolve_object(shape="box", diameter="2in", length="1m").length_m == 1.0


def test_a_refusal_never_shows_the_value_equal_to_its_limit() -> None:
    # 94 mm is 0.02 mm over H1's D_h (93.98 mm): it read "94.0 mm exceeds ... 94.0 mm"
    assert refusal(H1, cylinder("94mm"), 2.5, unit="mm") == (
        "diameter 94.00 mm exceeds H1's largest graspable 93.98 mm"
    )
    smallest = H1.dimensions.min_diameter_mm  # 27.5 mm
    assert refusal(H1, cylinder("27.46mm"), 2.5, unit="mm") == (
        f"diameter 27.46 mm is smaller than H1's smallest graspable {smallest:.2f} mm"
    )
    assert refusal(H1, catalog()["C22"], 6.004).startswith(
        "height 6.004 in is outside H1's range 0 < H <= 6.000 in"
    )


def test_an_obj_with_a_byte_order_mark_before_data_is_refused(tmp_path: Path) -> None:
    # A Windows editor's BOM glued to "v" on line 1 made that vertex an unknown line, so it
    # was dropped and every face index after it named the wrong vertex (or none); PyBullet's
    # own OBJ loader drops that line too, so the file is refused, not silently repaired
    cube = CUBE_74.replace("37", "0.03").encode().replace(b"\n", b"\r\n")
    path = tmp_path / "cube.obj"
    path.write_bytes(b"\xef\xbb\xbf" + cube)
    with pytest.raises(ObjectSpecError) as info:
        resolve_object(mesh=path)
    assert "byte-order mark before its first vertex" in str(info.value)
    assert str(path) in str(info.value)
    path.write_bytes(b"\xef\xbb\xbf# exported\r\n" + cube)  # a BOM on a comment is harmless
    mesh = read_obj(path)
    assert len(mesh.vertices) == 8 and len(mesh.faces) == 6
    assert mesh.extents == pytest.approx((0.06, 0.06, 0.06))


def test_an_objects_csv_naming_a_catalog_object_in_another_case_is_that_object(
    tmp_path: Path,
) -> None:
    # docs/data.md: ids match in any case, "c22 is C22", and a catalog id with the catalog's
    # sizes keeps its role. 'c22' with C22's sizes was a custom object named 'c22', which
    # a grasp store holding C22 then refused ("id spelled 'c22'").
    from handctl.learn.dataset import read_objects_csv

    path = tmp_path / "objects.csv"
    path.write_text("id,shape,length_in,diameter_in\nc22,cylinder,4.00,2.13\ns1,sphere,,3.0\n")
    c22, s1 = read_objects_csv(path)
    assert (c22.id, c22.role) == ("C22", "test")
    assert (s1.id, s1.role) == ("s1", "custom")  # other sizes: another object
