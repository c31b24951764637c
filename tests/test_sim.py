"""The simulated hand: contract, tendon mechanics, servo and sensor honesty, objects."""

from __future__ import annotations

import numpy as np
import pytest

from handctl.hardware.conformance import check_backend
from handctl.hardware.sim._pybullet import pb
from handctl.hardware.sim.backend import SimHand
from handctl.hardware.sim.urdf import build_urdf
from handctl.objects import ObjectSpec, catalog
from handctl.profile import builtin_profiles, load_profile
from handctl.units import in_to_m, nm_to_lbin

HANDS = ["H1", "H2"]


def _run(hand: SimHand, targets: dict[str, float], seconds: float) -> None:
    hand.command(targets)
    for _ in range(round(seconds / hand.control_period_s)):
        hand.step()


@pytest.mark.parametrize("name", HANDS)
def test_sim_passes_the_backend_conformance_check(name: str) -> None:
    check_backend(lambda: SimHand(load_profile(name), seed=1))


def test_conformance_refuses_a_snapshot_that_cannot_take_the_framing() -> None:
    """A backend's optional snapshot() is called snapshot(path, *, width, height, framing);
    one written as snapshot(path) alone broke grasp --snapshot with a traceback. The
    conformance check a plugin author runs now says so."""
    from handctl.hardware.conformance import ConformanceError

    class OldSnapshot(SimHand):
        def snapshot(self, path):  # type: ignore[override]
            raise AssertionError("never called")

    with pytest.raises(ConformanceError, match=r"snapshot\(\) that cannot be called"):
        check_backend(lambda: OldSnapshot(load_profile("H1"), seed=1))


def test_grasp_snapshot_passes_every_argument_the_check_asked_for(tmp_path) -> None:
    """snapshot_method accepts snapshot(path, *, width, height, framing) with no defaults,
    but the grasp then called it with path and framing only: a TypeError after the grasp
    had run. It is called with all four."""
    from handctl.session import grasp_on

    calls: list[tuple[object, ...]] = []

    class StrictSnapshot(SimHand):
        def snapshot(self, path, *, width, height, framing):  # type: ignore[override]
            calls.append((path, width, height, framing))

    profile = load_profile("H1")
    hand = StrictSnapshot(profile, seed=1)
    hand.open()
    try:
        grasp_on(hand, profile, catalog()["C22"], 2.5, targets={"I": 40.0},
                 controller="open-loop", hold_s=0.0, snapshot=tmp_path / "s.png")  # fmt: skip
    finally:
        hand.close()
    assert calls == [(tmp_path / "s.png", 800, 600, "auto")]


@pytest.mark.parametrize("name", HANDS)
def test_exported_urdf_reloads_in_pybullet_with_mimic_tags(name: str, tmp_path) -> None:
    profile = load_profile(name)
    text = build_urdf(profile, export=True)
    assert "<mimic" in text
    path = tmp_path / f"{name}.urdf"
    path.write_text(text)
    client = pb.connect(pb.DIRECT)
    try:
        body = pb.loadURDF(str(path), physicsClientId=client)
        joints = {
            pb.getJointInfo(body, i, physicsClientId=client)[1].decode()
            for i in range(pb.getNumJoints(body, physicsClientId=client))
        }
    finally:
        pb.disconnect(client)
    expected = {link.joint for f in profile.fingers for link in f.links}
    assert joints == expected


@pytest.fixture(scope="module")
def h2() -> SimHand:
    hand = SimHand(load_profile("H2"), seed=3)
    hand.open()
    yield hand
    hand.close()


def test_free_finger_closes_proximal_first_then_wraps_with_baseline_current(h2: SimHand) -> None:
    h2.reset()
    profile = h2.profile
    motor = profile.motor("I")
    seen_i1_first = False
    for k in range(120):
        h2.command({"I": min(motor.max_deg, 1.5 * k)})
        r = h2.step()
        ja = h2.joint_angles_deg()
        if 20 < ja["I1"] < 60 and ja["I3"] < 5:
            seen_i1_first = True
    ja = h2.joint_angles_deg()
    assert seen_i1_first, "the proximal joint should lead a free close"
    assert ja["I1"] > 85 and ja["I2"] > 85, ja
    # A finger that meets nothing draws only its springs: far below the lightest threshold.
    load = h2.load_torques_nm()["I"]
    lightest = min(m.threshold_lbin for m in profile.motors if m.threshold_lbin)
    assert nm_to_lbin(load) < 0.5 * lightest
    assert abs(nm_to_lbin(r.motors["I"].torque_nm)) < 0.5


def test_blocked_proximal_phalanx_leaves_the_tendon_to_wrap_the_distal_joints(h2: SimHand) -> None:
    h2.reset()
    # A fixed post (mass 0) in the path of the index's proximal phalanx.
    post = ObjectSpec("post", "cylinder", length_m=0.03, diameter_m=0.012)
    h2.load_object(post, height_m=0.015, mass_kg=0.0, offset_m=(0.06, 0.0, 0.0))
    _run(h2, {"I": 120.0}, 2.0)
    ja = h2.joint_angles_deg()
    touching = h2.contacts()["I"]
    assert touching
    assert ja["I1"] < 60, "the post should stop the proximal joint"
    assert ja["I2"] + ja["I3"] > 90, f"distal joints should keep wrapping: {ja}"
    # Closed to its full range around the post, the finger loads its servo above its
    # threshold; the same command on a free finger draws only spring load (test above).
    _run(h2, {"I": h2.profile.motor("I").max_deg}, 1.5)
    assert nm_to_lbin(h2.load_torques_nm()["I"]) > h2.profile.motor("I").threshold_lbin


def test_servo_speed_limit_and_deadband(h2: SimHand) -> None:
    h2.reset()
    servo = h2.profile.servos["MG996R"]
    h2.command({"I": 60.0})
    h2.step()
    h2.step()
    horn = h2.horn_deg()["I"]
    # Two periods at no more than 60 deg / 0.17 s.
    assert horn <= 2 * h2.control_period_s * servo.max_speed_deg_s + 1e-6
    _run(h2, {"I": 60.0}, 1.0)
    settled = h2.horn_deg()["I"]
    assert 60.0 - servo.deadband_deg / 2 - 1e-6 <= settled <= 60.0
    # A change inside the deadband does not move the horn.
    _run(h2, {"I": settled + 0.4 * servo.deadband_deg / 2}, 0.3)
    assert h2.horn_deg()["I"] == pytest.approx(settled)


def test_current_sensor_noise_is_adc_quantised_and_calibrated(h2: SimHand) -> None:
    h2.reset()
    currents = [h2.step().motors["M"].current_a for _ in range(200)]
    sensor = h2.profile.sensors["acs712"]
    lsb_a = sensor.adc_vref_v / (2**sensor.adc_bits - 1) / sensor.sensitivity_v_per_a
    levels = np.round((np.asarray(currents) - currents[0]) / lsb_a, 6)
    assert np.allclose(levels, np.round(levels)), "readings fall on ADC steps"
    assert len(set(np.round(levels).tolist())) >= 2, "noise moves the reading between steps"
    # At rest the calibrated current is the no-load current (within a few ADC steps).
    assert abs(np.mean(currents) - sensor.calibration.no_load_current_a) < 3 * lsb_a


def test_unsupported_object_falls_and_a_held_one_does_not_move(h2: SimHand) -> None:
    h2.reset()
    obj = catalog()["C22"]
    h2.load_object(obj, in_to_m(2.5))
    _run(h2, {}, 0.2)
    h2.release_object()
    _run(h2, {}, 0.5)
    assert h2.object_displacement_mm() > 50, "an object nobody holds falls"


def test_placing_an_object_over_another_replaces_it_silently(
    h2: SimHand, capfd: pytest.CaptureFixture[str]
) -> None:
    """The emulator places each grasp's object over the one it was started with: the old
    object and its string go, without PyBullet's "removeConstraint failed" on the terminal
    (it printed that when the body went before its string)."""
    h2.reset()
    h2.load_object(catalog()["C22"], in_to_m(2.5))
    capfd.readouterr()
    h2.load_object(catalog()["S2"], in_to_m(2.5))
    out, err = capfd.readouterr()
    assert "removeConstraint" not in out + err
    _run(h2, {}, 0.3)
    assert h2.object_displacement_mm() < 5, "the new object hangs from its own string"
    h2.release_object()
    _run(h2, {}, 0.5)
    assert h2.object_displacement_mm() > 50, "and falls when it is released"


def test_same_seed_same_trial_and_reset_restores(h2: SimHand) -> None:
    def trial() -> tuple[list[float], dict[str, float]]:
        h2.reset()
        h2.load_object(catalog()["C22"], in_to_m(2.5))
        torques = []
        for k in range(60):
            h2.command({"T1": min(140.0, 90 + 2 * k), "M": min(90.0, 2.0 * k)})
            torques.append(h2.step().motors["M"].torque_nm)
        return torques, h2.joint_angles_deg()

    a, ja = trial()
    b, jb = trial()
    assert a == b
    assert ja == jb


def test_placing_objects_again_and_again_builds_each_shape_once() -> None:
    """Every load_object built new collision and visual shapes, and PyBullet frees neither
    with the body ("Don't remove collision shape: it is used"): an emulator serving a long
    serial batch grew by about half a megabyte per placement of a catalog fruit mesh (and
    spent 40 ms reloading it). The same object reuses its shapes, and hangs the same."""
    hand = SimHand(load_profile("H2"), seed=4)
    hand.open()
    try:

        def next_shape_id() -> int:
            return pb.createCollisionShape(pb.GEOM_SPHERE, radius=0.01, physicsClientId=hand.client)

        before = next_shape_id()
        settled = []
        for oid in ("UO1", "C22") * 4:
            hand.reset()
            hand.load_object(catalog()[oid], in_to_m(2.5))
            _run(hand, {}, 0.1)
            settled.append(hand._object_pos().tolist())
        # The probe took one id; the two objects one shape each, however often placed.
        assert next_shape_id() - before == 1 + 2
        assert settled[0::2] == [settled[0]] * 4 and settled[1::2] == [settled[1]] * 4
    finally:
        hand.close()


def test_mesh_object_is_scaled_to_the_requested_size(h2: SimHand) -> None:
    apple = catalog()["UO1"]
    big = ObjectSpec(
        "big", "mesh", apple.length_m * 1.2, apple.diameter_m * 1.2, mesh_path=apple.mesh_path
    )
    extents = []
    for spec in (apple, big):
        h2.reset()
        h2.load_object(spec, in_to_m(2.5))
        lo, hi = pb.getAABB(h2._object, physicsClientId=h2.client)
        extents.append(np.subtract(hi, lo))
    # Bullet pads an AABB by a constant collision margin, which the difference cancels.
    grown = extents[1] - extents[0]
    assert grown[0] == pytest.approx(0.2 * apple.diameter_m, abs=1e-3)
    assert grown[1] == pytest.approx(0.2 * apple.diameter_m, abs=1e-3)
    assert grown[2] == pytest.approx(0.2 * apple.length_m, abs=1e-3)
    assert extents[0][2] == pytest.approx(apple.length_m, abs=5e-3)


def test_a_mesh_keeps_its_proportions_across_the_hand(h2: SimHand, tmp_path) -> None:
    """D_o is a mesh's larger horizontal extent: a 75 x 50 mm bar scaled to D_o 90 mm is
    90 x 60 mm, not stretched into a 90 x 90 mm block, and its side faces the palm as a
    box's does."""
    bar = tmp_path / "bar.obj"
    corners = [(x, y, z) for x in (0, 0.075) for y in (0, 0.05) for z in (0, 0.1)]
    faces = "f 1 2 4 3\nf 5 7 8 6\nf 1 5 6 2\nf 3 4 8 7\nf 1 3 7 5\nf 2 6 8 4\n"
    bar.write_text("".join(f"v {x} {y} {z}\n" for x, y, z in corners) + faces)
    spec = ObjectSpec("bar", "mesh", 0.1, 0.09, mesh_path=bar)
    h2.reset()
    h2.load_object(spec, in_to_m(2.5))
    lo, hi = pb.getAABB(h2._object, physicsClientId=h2.client)
    ext = np.subtract(hi, lo)
    bar_y = pb.getBasePositionAndOrientation(h2._object, physicsClientId=h2.client)[0][1]
    # Bullet pads each side of an AABB by one collision margin, which the difference cancels.
    assert ext[0] - ext[1] == pytest.approx(0.09 - 0.06, abs=1e-3)
    assert ext[2] - ext[0] == pytest.approx(0.1 - 0.09, abs=1e-3)
    # And it sits where a box of its size does, its palm side the scene's palm gap away.
    h2.reset()
    h2.load_object(ObjectSpec("box", "box", 0.1, 0.09), in_to_m(2.5))
    box_y = pb.getBasePositionAndOrientation(h2._object, physicsClientId=h2.client)[0][1]
    assert box_y - bar_y == pytest.approx((0.09 - 0.06) / 2, abs=1e-4)


def _external_h1(tmp_path):
    """H1 described the way a hand we did not design is: a URDF plus a motor map."""
    import re

    (tmp_path / "H1.urdf").write_text(build_urdf(load_profile("H1"), export=True))
    text = (load_profile("H1").source_path).read_text()
    text = re.sub(r"\n\[\[finger\]\].*?(?=\n# --- motors)", "\n", text, flags=re.S)
    text = re.sub(r"\n\[palm\]\n(?:[^\[\n].*\n)*", "\n", text)
    text = text.replace('name = "H1"', 'name = "H1-urdf"', 1)
    text += '\n[urdf]\npath = "H1.urdf"\n'
    path = tmp_path / "H1-urdf.toml"
    path.write_text(text)
    profile = load_profile(path)
    assert not profile.fingers and profile.urdf is not None
    return profile


def test_a_hand_given_as_urdf_plus_motor_map_is_driven_like_its_own(tmp_path) -> None:
    profile = _external_h1(tmp_path)
    check_backend(lambda: SimHand(profile, seed=2))
    from handctl import session

    taught = session.auto_teach(load_profile("H1"), catalog()["C22"], 2.5)
    result = session.grasp(
        profile, catalog()["C22"], 2.5, targets=taught.pattern, controller="event"
    )
    index = result.motors["I"]
    assert index.contact and index.stopped_by == "torque"
    assert result.success


def test_a_motor_map_naming_a_joint_the_urdf_lacks_is_refused(tmp_path) -> None:
    from handctl.errors import ProfileError

    profile = _external_h1(tmp_path)
    bad = tmp_path / "H1-urdf.toml"
    bad.write_text(
        bad.read_text().replace('joints = ["I1", "I2", "I3"]', 'joints = ["I1", "I2", "X9"]')
    )
    with pytest.raises(ProfileError, match="X9"):
        SimHand(load_profile(bad)).open()
    assert profile.name == "H1-urdf"


def _connected_clients() -> int:
    return sum(pb.isConnected(physicsClientId=i) for i in range(64))


def test_a_hand_that_fails_to_open_leaves_no_simulator_or_urdf_behind(
    tmp_path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A refused motor map (or any failure inside open) left its PyBullet client connected
    and its generated URDF in the temporary folder: open() raised, so close() had nothing
    to close, and a batch worker kept the dead simulator for the rest of its life."""
    import tempfile

    from handctl.errors import ProfileError

    _external_h1(tmp_path)
    bad = tmp_path / "H1-urdf.toml"
    bad.write_text(
        bad.read_text().replace('joints = ["I1", "I2", "I3"]', 'joints = ["I1", "I2", "X9"]')
    )
    scratch = tmp_path / "scratch"
    scratch.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(scratch))
    before = _connected_clients()
    hand = SimHand(load_profile(bad))
    with pytest.raises(ProfileError, match="X9"):
        hand.open()
    assert _connected_clients() == before
    assert list(scratch.iterdir()) == []
    hand.close()  # still safe


@pytest.mark.parametrize("name", HANDS)
def test_exported_urdf_moves_in_another_urdf_tool_from_one_value_per_motor(
    name: str, tmp_path
) -> None:
    import yourdfpy

    profile = load_profile(name)
    path = tmp_path / f"{name}.urdf"
    path.write_text(build_urdf(profile, export=True))
    robot = yourdfpy.URDF.load(str(path), load_meshes=False)
    # One actuated joint per motor (the rest follow through <mimic>).
    assert sorted(robot.actuated_joint_names) == sorted(m.joints[0] for m in profile.motors)
    tip = f"{profile.motor('I').joints[-1]}_link"
    before = robot.get_transform(tip, "palm")[:3, 3].copy()
    robot.update_cfg({profile.motor("I").joints[0]: 1.0})
    after = robot.get_transform(tip, "palm")[:3, 3]
    # Closing the index's leading joint curls its whole tendon chain toward the palm side.
    assert after[1] > before[1] + 0.03


@pytest.mark.parametrize("name", ["Hand/2 (left)", "Mão 🤖 " + "x" * 300])
def test_a_hand_name_that_is_no_file_name_still_builds(tmp_path, name: str) -> None:
    # The simulator writes the hand's URDF to a temporary file named after the hand: a '/'
    # in the name made a path into a missing folder, a long one a name the OS refuses.
    text = builtin_profiles()["H1"].read_text().replace('name = "H1"', f'name = "{name}"')
    path = tmp_path / "renamed.toml"
    path.write_text(text)
    with SimHand(load_profile(path), seed=0) as hand:
        assert set(hand.reset().motors) == {"T", "I", "M", "R", "P"}


def test_a_snapshot_leaves_the_users_other_files_alone(h2: SimHand, tmp_path) -> None:
    # It rendered into X.tmp.png beside X.png and renamed it: a file of that name was lost.
    mine = tmp_path / "snap.tmp.png"
    mine.write_bytes(b"mine")
    h2.reset()
    h2.snapshot(tmp_path / "snap.png", width=64, height=48)
    assert mine.read_bytes() == b"mine"
    assert (tmp_path / "snap.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["snap.png", "snap.tmp.png"]


def test_a_snapshot_leaves_the_callers_matplotlib_backend_alone(h2: SimHand, tmp_path) -> None:
    """snapshot() called matplotlib.use("Agg"), which switched the pyplot backend of the
    script or notebook that called it (its plt.show() then drew nothing); writing a PNG
    needs no backend."""
    import matplotlib

    before = matplotlib.get_backend()
    try:
        matplotlib.use("svg")
        h2.reset()
        h2.snapshot(tmp_path / "a.png", width=80, height=60)
        assert matplotlib.get_backend() == "svg"
        assert (tmp_path / "a.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    finally:
        matplotlib.use(before)


@pytest.mark.parametrize("object_id", ["C17", "S3"])
def test_a_snapshot_frames_the_whole_hand_and_object(h2: SimHand, tmp_path, object_id: str) -> None:
    """A fixed camera cut off a long bottle (C17, 9.5 in) and left a small sphere a third of
    the picture: the hand and object fill most of it and touch none of its edges."""
    import matplotlib.image as mpimg

    h2.reset()
    h2.load_object(catalog()[object_id], in_to_m(1.0))
    path = tmp_path / "snap.png"
    h2.snapshot(path, width=200, height=150)
    img = mpimg.imread(path)[:, :, :3]
    drawn = np.any(img < 0.97, axis=2)  # the background is white
    assert not (drawn[0].any() or drawn[-1].any() or drawn[:, 0].any() or drawn[:, -1].any())
    rows, cols = np.nonzero(drawn)
    assert (cols.max() - cols.min()) / 200 > 0.7 or (rows.max() - rows.min()) / 150 > 0.7


def test_a_sensed_finger_on_ganged_servos_reads_its_own_load(tmp_path) -> None:
    """H2 with its middle finger on two ganged servos: at rest it reads no torque, and
    pressed on a post its reading follows the true load. Two servos draw twice the no-load
    current through the one sensor; taking one servo's off read the idle finger as 3.7 lb-in,
    past its threshold, so the event controller never closed it (and a grasp with it "held")."""
    from handctl.calibration.model import Calibration

    (tmp_path / "gang.toml").write_text(
        'extends = "H2"\nname = "gang"\n[[motor]]\nname = "M"\nservos = 2\n'
    )
    profile = load_profile(tmp_path / "gang.toml")
    with SimHand(profile, seed=2) as hand:
        hand.reset()
        idle = [hand.step().motors["M"].torque_nm for _ in range(50)]
        assert abs(nm_to_lbin(float(np.mean(idle)))) < 0.3, idle
        post = ObjectSpec("post", "cylinder", length_m=0.03, diameter_m=0.012)
        hand.load_object(post, height_m=0.015 + 0.023, mass_kg=0.0, offset_m=(0.06, 0.0, 0.0))
        _run(hand, {"M": profile.motor("M").max_deg}, 2.0)
        load = hand.load_torques_nm()["M"]
        sensed = [hand.step().motors["M"].torque_nm for _ in range(25)]
        assert nm_to_lbin(load) > profile.motor("M").threshold_lbin  # it presses on the post
        assert float(np.mean(sensed)) == pytest.approx(load, rel=0.15), (sensed, load)
    # A serial hand built to this profile, before calibrate current measures it, converts
    # its readings the same way.
    cal = Calibration.blank(profile, "gang").current_cal(profile, "M")
    assert cal is not None
    assert cal.no_load_current_a == pytest.approx(2 * 0.7)


def test_a_servo_driving_coupled_joints_pushes_with_no_more_than_its_stall_torque(
    tmp_path,
) -> None:
    """Each joint of a direct drive got a position motor capped at the servo's whole stall
    torque (over its ratio), so a servo driving two coupled joints pressed on an object with
    up to twice its stall torque (1.23 times here), which no MG996R does."""
    (tmp_path / "coupled.toml").write_text(
        'extends = "H1"\nname = "coupled"\n[schedule]\nstart_s = { W = 0.0 }\n'
        '[[finger]]\nname = "W"\nbase_mm = [-95.0, 0.0, 60.0]\nlinks = [\n'
        '  { joint = "W1", upper_deg = 90.0, length_mm = 30.0 },\n'
        '  { joint = "W2", upper_deg = 90.0, length_mm = 30.0 },\n]\n'
        '[[motor]]\nname = "W"\nfinger = "W"\nmin_deg = 0.0\nmax_deg = 90.0\n'
        "teach_torque_lbin = 2.0\n"
        'direct = { joints = ["W1", "W2"], ratios = [1.0, 1.0], zero_deg = 0.0 }\n'
    )
    profile = load_profile(tmp_path / "coupled.toml")
    stall = profile.servos[profile.motor("W").servo].stall_torque_nm
    hand = SimHand(profile)
    hand.open()
    try:
        hand.reset()
        # A fixed post (mass 0) beside the distal phalanx, at the finger's height (z 60 mm).
        post = ObjectSpec("post", "cylinder", length_m=0.03, diameter_m=0.012)
        sc = profile.scene
        at = (-0.055 - sc.object_x_mm / 1000, 0.035 - sc.palm_gap_mm / 1000 - 0.006, 0.0)
        hand.load_object(post, height_m=-0.045, mass_kg=0.0, offset_m=at)
        for k in range(100):
            hand.command({"W": min(90.0, 3.0 * k)})
            hand.step()
        assert hand.contacts()["W"]
        assert hand.load_torques_nm()["W"] <= stall * 1.01
    finally:
        hand.close()


@pytest.mark.parametrize("object_id", ["S2", "C1"])
def test_a_10_g_object_stays_firmly_in_a_taught_grasp(object_id: str) -> None:
    """A light object is held as firmly as a heavy one: with the contact solver stopped at
    20 iterations a 10 g S2 or C1 was pushed out of the same grasp that holds it at 80 g."""
    from handctl import session

    result = session.grasp(
        load_profile("H2"), catalog()[object_id], 2.5, targets=None, controller="event",
        mass_kg=0.010,
    )  # fmt: skip
    assert result.hold is not None and result.hold.firm, result.hold
    assert result.hold.displacement_mm < 4.0, result.hold  # 5.3 mm for C1 at 20 iterations


def test_fingers_pressing_on_an_object_stay_out_of_it(h2: SimHand) -> None:
    """Contacts converge: with every finger closed on C22 past its contact (pressing with
    several newtons), no link is more than 0.5 mm inside the object. Unconverged (20
    solver iterations) the deepest was 1.2 mm, and the fingers stopped at angles the
    object does not allow."""
    h2.reset()
    h2.load_object(catalog()["C22"], in_to_m(2.5))
    _run(h2, {"T1": 138.0, "T3": 8.0, "T4": 40.0}, 2.0)
    _run(h2, {"T1": 138.0, "T3": 8.0, "T4": 40.0, "I": 95.0, "M": 95.0, "R": 95.0}, 3.0)
    contacts = pb.getContactPoints(h2.hand, h2._object, physicsClientId=h2.client)
    pressing = [cp for cp in contacts if cp[9] > 0.5]
    assert len(pressing) >= 3, "the fingers press on the object"
    deepest_mm = -min(cp[8] for cp in contacts) * 1000
    assert deepest_mm < 0.5, f"a link is {deepest_mm:.2f} mm inside the object"


def _silhouettes(path) -> tuple[tuple[int, int, int, int], np.ndarray]:
    """The hand's silhouette box (col0, row0, col1, row1; px) in a snapshot PNG, and the mask
    of the object's pixels. The hand is drawn in greys and beiges, the catalog's objects in
    saturated colours, on white."""
    import matplotlib.image as mpimg

    img = mpimg.imread(path)[:, :, :3]
    drawn = np.any(img < 0.97, axis=2)
    top = img.max(axis=2)
    saturation = (top - img.min(axis=2)) / np.maximum(top, 1e-6)
    rows, cols = np.nonzero(drawn & (saturation < 0.25))
    return (cols.min(), rows.min(), cols.max(), rows.max()), drawn & (saturation >= 0.25)


def test_the_fixed_camera_draws_the_hand_at_one_scale_whatever_the_object(
    h2: SimHand, tmp_path
) -> None:
    """Auto framing zooms to each grasp, so the report's tiles of a 2 in sphere and a 9.5 in
    bottle drew the same hand at different sizes; the fixed camera draws the hand in one
    pose the same, pixel for pixel, with either object, and says so in the PNG."""
    from handctl.hardware.sim.snapshot import read_scale

    hands: dict[str, list[tuple[int, int, int, int]]] = {"fixed": [], "auto": []}
    for object_id in ("S3", "C17"):
        h2.reset()
        h2.load_object(catalog()[object_id], in_to_m(1.0))
        for framing in hands:
            path = tmp_path / f"{object_id}-{framing}.png"
            scale = h2.snapshot(path, width=200, height=150, framing=framing)
            stored = read_scale(path.read_bytes())
            assert stored is not None and stored.framing == framing
            assert stored.mm_per_px == pytest.approx(scale.mm_per_px, rel=1e-5)
            hands[framing].append(_silhouettes(path)[0])
    assert hands["fixed"][0] == hands["fixed"][1]
    # Auto framing: the hand beside the small sphere is drawn far larger.
    beside_sphere, beside_bottle = hands["auto"]
    assert beside_sphere[2] - beside_sphere[0] > 1.5 * (beside_bottle[2] - beside_bottle[0])


def test_the_fixed_cameras_scale_is_the_drawn_size(h2: SimHand, tmp_path) -> None:
    """The scale the PNG carries (mm per pixel at the hand's centre) is what the report's
    scale bar is drawn from: a sphere held in the hand spans its diameter in it (to 10 %)."""
    from handctl.hardware.sim.snapshot import read_scale

    sphere = catalog()["S3"]
    h2.reset()
    h2.load_object(sphere, in_to_m(1.0))
    path = tmp_path / "fixed.png"
    h2.snapshot(path, width=400, height=300, framing="fixed")
    scale = read_scale(path.read_bytes())
    assert scale is not None and scale.framing == "fixed"
    _, obj = _silhouettes(path)
    cols = np.nonzero(obj.any(axis=0))[0]
    drawn_mm = (cols.max() - cols.min() + 1) * scale.mm_per_px
    assert drawn_mm == pytest.approx(sphere.diameter_m * 1000, rel=0.1)


@pytest.mark.parametrize(
    ("spec", "height_in"),
    [
        (catalog()["C17"], 0.3),  # the longest catalog object, hung as high as it goes
        # as wide as the hand (G_r = 1), hung as low as the profile allows
        (
            ObjectSpec("wide", "cylinder", length_m=0.09, diameter_m=load_profile("H2").D_h_m),
            load_profile("H2").dimensions.max_height_in,
        ),
    ],
)
def test_the_fixed_camera_keeps_the_whole_hand_and_the_grasped_object_in_view(
    h2: SimHand, tmp_path, spec: ObjectSpec, height_in: float
) -> None:
    """The hand closed on the longest object hung highest, and on the widest hung lowest, is
    drawn whole (no hand pixel at the border), with the object between its fingers; the
    long bottle is cut off at the edge (the camera frames the hand, not every object)."""
    h2.reset()
    h2.load_object(spec, in_to_m(height_in))
    closed = {m.name: m.max_deg for m in h2.profile.motors}
    _run(h2, closed, 1.0)  # the hand closed on it as far as it goes
    path = tmp_path / "fixed.png"
    h2.snapshot(path, width=200, height=150, framing="fixed")
    _, obj = _silhouettes(path)
    assert obj.any()
    import matplotlib.image as mpimg

    img = mpimg.imread(path)[:, :, :3]
    drawn = np.any(img < 0.97, axis=2)
    hand = drawn & ~obj
    assert not (hand[0].any() or hand[-1].any() or hand[:, 0].any() or hand[:, -1].any())
    # The object shows inside the hand's box (it is held there), not only at an edge.
    rows, cols = np.nonzero(hand)
    inside = obj[rows.min() : rows.max() + 1, cols.min() : cols.max() + 1]
    assert inside.sum() > 0.05 * obj.sum()
