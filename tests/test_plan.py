"""What a grasp reports: GraspPlan and GraspResult against the FakeHand test double."""

from __future__ import annotations

import pytest

from handctl.control.controllers import EventBasedController
from handctl.control.plan import GraspPlan, MotorOutcome
from handctl.control.runner import run_grasp
from handctl.profile import HandProfile, load_profile
from tests.fakes import FakeHand


@pytest.fixture(scope="module", params=["H1", "H2"])
def profile(request: pytest.FixtureRequest) -> HandProfile:
    return load_profile(request.param)


def outcome(*, active: bool, contact: bool | None, faulty: bool) -> MotorOutcome:
    return MotorOutcome(
        target_deg=45.0,
        final_deg=0.0,
        torque_nm=0.0,
        peak_torque_nm=0.0,
        contact=contact,
        active=active,
        stopped_by="limit" if faulty else "target",
        faulty_activation=faulty,
    )


@pytest.mark.parametrize(
    ("active", "contact", "faulty", "undergrasp"),
    [
        (True, False, False, True),  # active, touching nothing: the source's undergrasp
        (True, True, False, False),
        (False, False, False, False),  # inactive: not expected to touch
        (True, None, False, False),  # the backend cannot tell contact
        pytest.param(
            True, False, True, False, id="faulty-activation"
        ),  # closed to its limit on nothing: a faulty activation
    ],
)
def test_undergrasp_is_an_active_finger_without_contact_but_not_a_faulty_activation(
    active: bool, contact: bool | None, faulty: bool, undergrasp: bool
) -> None:
    motor = outcome(active=active, contact=contact, faulty=faulty)
    assert motor.undergrasp is undergrasp
    assert motor.to_json()["undergrasp"] is undergrasp


def test_a_reopened_faulty_finger_is_reported_once(profile: HandProfile) -> None:
    """docs/RESULTS.md: a finger closed to its limit on nothing and opened again is a faulty
    activation, "counted as that and not also as an undergrasp", in ``--json`` too."""
    plan = GraspPlan.from_targets(profile, {"I": 45.0, "M": 50.0})
    hand = FakeHand(profile, contact_deg={"M": 55.0})
    hand.open()
    result = run_grasp(
        hand, EventBasedController(profile, plan), plan, object_name="x", height_in=2.5
    )
    index = result.motors["I"]
    assert index.faulty_activation and index.active and index.contact is False
    assert result.faulty_activations == ["I"]
    assert "I" not in result.undergrasps
    payload = result.to_json()
    assert "I" not in payload["undergrasps"] and payload["faulty_activations"] == ["I"]
    assert payload["motors"]["I"]["undergrasp"] is False
