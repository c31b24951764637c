"""The source's controller scenarios on the simulated hands (its Figures 5.5 to 5.7).

Each scenario starts from the simulated operator's taught pattern for C22 at 2.5 in (the
ground truth, found the way the source's operator found it) and perturbs one sensed finger:

* (a) ideal: the taught pattern itself;
* (b) undergrasp: the index 15 degrees short of its taught angle;
* (c) overgrasp: the index 20 degrees past it.

They check outcomes: the object still in the hand after the hold test, which fingers touch,
where the torque ended up against its threshold.
"""

from __future__ import annotations

import pytest

from handctl import session
from handctl.control.controllers import EventBasedController
from handctl.control.plan import GraspPlan, GraspResult
from handctl.control.runner import run_grasp
from handctl.errors import HandctlError
from handctl.hardware.sim.backend import SimHand
from handctl.objects import ObjectSpec, catalog
from handctl.profile import HandProfile, load_profile

HANDS = ["H1", "H2"]
OBJECT = "C22"
HEIGHT_IN = 2.5
FINGER = "I"


@pytest.fixture(scope="module", params=HANDS)
def taught(request: pytest.FixtureRequest) -> tuple[HandProfile, ObjectSpec, dict[str, float]]:
    profile = load_profile(request.param)
    obj = catalog()[OBJECT]
    result = session.auto_teach(profile, obj, HEIGHT_IN)
    assert result.held, "the taught pattern must hold the object"
    assert FINGER in result.active
    return profile, obj, result.pattern


def _grasp(taught, controller: str, delta_deg: float = 0.0) -> GraspResult:
    profile, obj, pattern = taught
    targets = dict(pattern)
    targets[FINGER] = pattern[FINGER] + delta_deg
    return session.grasp(profile, obj, HEIGHT_IN, targets=targets, controller=controller)


def test_a_ideal_event_based_grasp_holds_with_no_undergrasp(taught) -> None:
    result = _grasp(taught, "event")
    assert result.success, result.hold
    assert result.undergrasps == []
    for name, m in result.motors.items():
        if m.active and m.torque_nm is not None:
            assert m.stopped_by == "torque", name


def test_b_finger_short_open_loop_misses_event_based_closes_to_contact(taught) -> None:
    profile = taught[0]
    open_loop = _grasp(taught, "open-loop", -15.0)
    assert open_loop.motors[FINGER].contact is False
    assert FINGER in open_loop.undergrasps
    event = _grasp(taught, "event", -15.0)
    m = event.motors[FINGER]
    assert m.contact is True
    assert m.stopped_by == "torque"
    assert m.final_deg > m.target_deg, "stage 2 closed it past its (short) target"
    assert m.peak_torque_nm >= profile.motor(FINGER).threshold_nm
    assert event.success
    assert FINGER not in event.undergrasps


def test_c_finger_long_event_based_stops_by_torque_open_loop_presses_harder(taught) -> None:
    threshold = taught[0].motor(FINGER).threshold_nm
    event = _grasp(taught, "event", 20.0)
    m = event.motors[FINGER]
    assert m.stopped_by == "torque"
    assert m.final_deg < m.target_deg - 5.0, "stopped short of the overshooting target"
    assert threshold <= m.peak_torque_nm < 1.6 * threshold
    assert event.success
    open_loop = _grasp(taught, "open-loop", 20.0)
    o = open_loop.motors[FINGER]
    assert o.final_deg == pytest.approx(o.target_deg)
    assert o.peak_torque_nm > 2.0 * m.peak_torque_nm


@pytest.mark.parametrize("hand", HANDS)
def test_faulty_activation_closes_to_the_limit_and_reopens(hand: str) -> None:
    # C4 is 1.88 in long: hung at 3.5 in its top is 1.6 in below the index, out of its reach.
    profile = load_profile(hand)
    obj = catalog()["C4"]
    taught = session.auto_teach(profile, obj, 3.5)
    assert "I" not in taught.active
    targets = dict(taught.pattern)
    targets["I"] = 40.0
    result = session.grasp(profile, obj, 3.5, targets=targets, controller="event")
    m = result.motors["I"]
    assert m.stopped_by == "limit"
    assert m.faulty_activation
    assert m.contact is False
    assert m.final_deg == pytest.approx(profile.motor("I").rest_deg)
    assert any(e.motor == "I" and e.kind == "reopen" for e in result.events)
    assert result.success, "the reopened finger must not cost the grasp"


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_inrush_alone_never_stops_a_free_moving_finger(seed: int) -> None:
    # No object: every torque reading is spring load, sensor noise and each servo's start-up
    # inrush, which must never pass for a threshold crossing.
    profile = load_profile("H2")
    targets = {"I": 60.0, "M": 60.0, "R": 60.0, "P": 60.0}
    plan = GraspPlan.from_targets(profile, targets)
    with SimHand(profile, seed=seed) as hand:
        result = run_grasp(
            hand, EventBasedController(profile, plan), plan, object_name="none", height_in=0.0
        )
    for name in targets:
        m = result.motors[name]
        assert not any(e.motor == name and e.kind == "threshold" for e in result.events), name
        assert m.stopped_by == "limit", f"{name} should close freely to its limit: {m}"


def test_height_outside_the_hand_is_refused_before_simulating() -> None:
    with pytest.raises(HandctlError, match="height"):
        session.grasp(load_profile("H2"), catalog()[OBJECT], 0.0, targets={}, controller="event")


@pytest.mark.parametrize("hand", HANDS)
def test_the_largest_graspable_cylinder_is_about_d_h(hand: str) -> None:
    profile = load_profile(hand)
    d_h = profile.D_h_m
    largest = ObjectSpec("d_h", "cylinder", length_m=0.12, diameter_m=d_h)
    taught = session.auto_teach(profile, largest, HEIGHT_IN)
    assert taught.held
    result = session.grasp(profile, largest, HEIGHT_IN, targets=taught.pattern, controller="event")
    assert result.success
    if hand == "H1":
        # D_h was measured on H1 (shared/reference/objects.csv): 10 % larger no longer fits
        # between its open thumb and palm, whatever the graspability check says. H2's longer,
        # four-joint thumb is not held to H1's number.
        big = ObjectSpec("big", "cylinder", length_m=0.12, diameter_m=1.1 * d_h)
        with SimHand(profile) as sim, pytest.raises(HandctlError, match="inside the open hand"):
            sim.load_object(big, 0.0635)
