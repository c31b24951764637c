"""Grasp controllers and the runner, against the FakeHand test double (H1 and H2 profiles)."""

from __future__ import annotations

import dataclasses
import json
import math

import pytest

from handctl.control.controllers import (
    REGRIP_LIMIT,
    AutoTeachController,
    Controller,
    EventBasedController,
    MassAwareController,
    OpenLoopController,
    TorqueDetector,
    make_controller,
)
from handctl.control.plan import GraspPlan, GraspResult
from handctl.control.runner import SHAKE_DIRECTIONS, run_grasp
from handctl.errors import CommandError
from handctl.hardware.base import HandReading, MotorReading
from handctl.profile import HandProfile, load_profile
from handctl.units import lbin_to_nm, nm_to_lbin
from tests.fakes import FakeHand

HANDS = ["H1", "H2"]
STIFFNESS = 0.15  # lb-in per servo degree past contact (the FakeHand default)
THUMB = {"H1": {"T": 50.0}, "H2": {"T1": 130.0}}
"""A thumb target per hand, so plans look like grasps (thumb first, as the schedule says)."""


@pytest.fixture(scope="module", params=HANDS)
def profile(request: pytest.FixtureRequest) -> HandProfile:
    return load_profile(request.param)


def grasp(
    profile: HandProfile,
    kind: str,
    targets: dict[str, float],
    *,
    contacts: dict[str, float | None],
    **fake: object,
) -> tuple[GraspResult, FakeHand]:
    plan = GraspPlan.from_targets(profile, {**THUMB[profile.name], **targets})
    hand = FakeHand(profile, contact_deg=contacts, **fake)  # type: ignore[arg-type]
    hand.open()
    result = run_grasp(
        hand, make_controller(kind, profile, plan), plan, object_name="test", height_in=2.5
    )
    assert result.error is None
    return result, hand


def events(result: GraspResult, kind: str, motor: str | None = None) -> list[float]:
    return [e.t for e in result.events if e.kind == kind and (motor is None or e.motor == motor)]


def grip_angle(profile: HandProfile, motor: str, contact: float) -> float:
    """Where the FakeHand's finger reaches the motor's threshold (deg)."""
    threshold = profile.motor(motor).threshold_nm
    assert threshold is not None
    return contact + nm_to_lbin(threshold) / STIFFNESS


# -- open loop --------------------------------------------------------------------------
def test_open_loop_follows_the_staggered_schedule(profile: HandProfile) -> None:
    targets = {"I": 45.0, "M": 70.0, "R": 40.0, "P": 30.0}
    result, _ = grasp(profile, "open-loop", targets, contacts={"I": 40.0, "M": 60.0})
    period = 1.0 / profile.control.rate_hz
    plan = result.plan
    moving = [n for n in profile.motor_names if plan.targets[n] != profile.motor(n).rest_deg]
    for name in moving:
        (start,) = events(result, "start", name)
        (end,) = events(result, "target", name)
        assert start == pytest.approx(profile.schedule.start_s[name], abs=period)
        assert end == pytest.approx(start + profile.schedule.t_f_s, abs=period)
    # The thumb moves first: it is the fixed opposing base the fingers close against.
    starts = [e.motor for e in result.events if e.kind == "start"]
    assert starts[0] == next(iter(THUMB[profile.name]))
    # Motors whose target is their open angle do not "start".
    assert set(starts) == set(moving)
    for name, outcome in result.motors.items():
        assert outcome.final_deg == pytest.approx(plan.targets[name])
        assert outcome.stopped_by == "target"
        assert not outcome.faulty_activation
    # Open loop ignores torque: the middle finger is driven 10 deg into the object.
    assert nm_to_lbin(result.motors["M"].load_torque_nm or 0.0) == pytest.approx(10 * STIFFNESS)
    (done,) = events(result, "done")
    assert done == pytest.approx(plan.stage1_end_s + profile.control.settle_s, abs=period)
    assert not events(result, "stage")


def test_open_loop_controller_is_pure(profile: HandProfile) -> None:
    """Driven by hand-made readings: no backend, no sleeps; time comes from the readings."""
    plan = GraspPlan.from_targets(profile, {"M": 60.0})
    ctl = OpenLoopController(profile, plan)
    rest = {m.name: MotorReading(m.rest_deg, 0.7, 0.0) for m in profile.motors}
    ctl.reset(HandReading(100.0, rest))
    start = profile.schedule.start_s["M"]
    assert ctl.update(HandReading(100.0 + start + 2.5, rest))["M"] == pytest.approx(30.0)
    assert ctl.update(HandReading(100.0 + start + 9.0, rest))["M"] == pytest.approx(60.0)
    assert not ctl.done


# -- event based ------------------------------------------------------------------------
@pytest.mark.parametrize("deadband", [0.0, 4.0])
def test_event_closes_a_short_finger_in_stage_two(profile: HandProfile, deadband: float) -> None:
    """(a) Target 15 deg short of contact: stage 2 closes it to contact and stops by torque."""
    result, _ = grasp(
        profile, "event", {"I": 45.0}, contacts={"I": 60.0}, noise_lbin=0.1, deadband_deg=deadband
    )
    index = result.motors["I"]
    assert index.stopped_by == "torque"
    assert index.contact is True
    assert not index.faulty_activation
    expected = grip_angle(profile, "I", 60.0)
    # Some degrees of overshoot are the detector's latency (filter + confirmation ticks) at
    # 0.5 deg/tick plus the servo's 4 deg deadband; the source's own resolution is 4 deg.
    assert expected - 1.0 <= index.final_deg <= expected + 7.0
    threshold = profile.motor("I").threshold_nm
    assert threshold is not None
    assert index.torque_nm is not None
    assert threshold <= index.torque_nm <= threshold + lbin_to_nm(1.2)
    (stage,) = events(result, "stage")
    (stop,) = events(result, "threshold", "I")
    assert stop > stage


@pytest.mark.parametrize("deadband", [0.0, 4.0])
def test_event_stops_an_overreaching_finger_by_torque(
    profile: HandProfile, deadband: float
) -> None:
    """(b) Target 20 deg past contact: stopped short of it near the threshold, where open
    loop on the same hand drives it to the target with a clearly higher torque."""
    kwargs = {"contacts": {"I": 60.0}, "noise_lbin": 0.1, "deadband_deg": deadband}
    event, _ = grasp(profile, "event", {"I": 80.0}, **kwargs)  # type: ignore[arg-type]
    open_loop, _ = grasp(profile, "open-loop", {"I": 80.0}, **kwargs)  # type: ignore[arg-type]
    threshold = profile.motor("I").threshold_nm
    assert threshold is not None
    ev, ol = event.motors["I"], open_loop.motors["I"]
    assert ev.stopped_by == "torque"
    assert ev.final_deg < 80.0 - 5.0
    (stop,) = events(event, "threshold", "I")
    assert stop < event.plan.stage1_end_s  # in stage 1, before its cubic ended
    assert ev.peak_torque_nm is not None
    assert threshold <= ev.peak_torque_nm <= threshold + lbin_to_nm(0.8)
    assert ol.final_deg == pytest.approx(80.0)
    assert ol.stopped_by == "target"
    assert ol.load_torque_nm is not None and ev.load_torque_nm is not None
    assert nm_to_lbin(ol.load_torque_nm) == pytest.approx(20 * STIFFNESS, rel=0.05)
    assert ol.load_torque_nm > 1.4 * ev.load_torque_nm


def test_event_regrips_at_most_its_limit_when_the_object_keeps_sliding_away(
    profile: HandProfile,
) -> None:
    """Each time the index grips, the object slides 6 degrees further away (a sphere rolling
    off): the finger follows it REGRIP_LIMIT times, then stays, and the grasp still ends."""
    plan = GraspPlan.from_targets(profile, {**THUMB[profile.name], "I": 50.0})
    # Stiff enough that the grip is 2-3 degrees deep: a 6-degree slide leaves it empty.
    hand = FakeHand(profile, contact_deg={"I": 60.0}, noise_lbin=0.1, stiffness_lbin_per_deg=0.8)
    hand.open()
    ctl = EventBasedController(profile, plan)
    slid: list[float] = []

    def slide(_: float) -> None:
        stops = [e for e in ctl.events if e.kind == "threshold" and e.motor == "I"]
        if len(stops) > len(slid) and len(slid) <= REGRIP_LIMIT:
            slid.append(hand.t)
            hand.contact_deg["I"] = 60.0 + 6.0 * len(slid)

    result = run_grasp(hand, ctl, plan, object_name="x", height_in=2.5, on_tick=slide)
    assert result.error is None
    assert len(events(result, "regrip", "I")) == REGRIP_LIMIT
    assert len(events(result, "threshold", "I")) == REGRIP_LIMIT + 1
    # The last slide is not followed: the index stayed where it had last gripped.
    assert result.motors["I"].final_deg < 60.0 + 6.0 * len(slid)


def test_event_never_regrips_a_finger_the_safety_layer_released(profile: HandProfile) -> None:
    """The index stops on the object at its threshold; then the object is pushed into it
    until the servo stalls and the safety layer releases it open. Its torque has fallen,
    but it cannot close: it is stopped by the stall, with no regrip."""
    # The middle finger, still closing in stage 2 long after, keeps the grasp going.
    plan = GraspPlan.from_targets(profile, {**THUMB[profile.name], "I": 50.0, "M": 50.0})
    contact = {"I": 60.0, "M": 95.0}
    hand = FakeHand(profile, contact_deg=contact, noise_lbin=0.1, stiffness_lbin_per_deg=0.8)
    hand.open()
    ctl = EventBasedController(profile, plan)

    def push(_: float) -> None:
        if any(e.kind == "threshold" and e.motor == "I" for e in ctl.events):
            hand.contact_deg["I"] = 20.0  # far inside the finger: stall torque

    result = run_grasp(hand, ctl, plan, object_name="x", height_in=2.5, on_tick=push)
    assert [e.motor for e in result.events if e.kind == "stall"] == ["I"]
    assert not events(result, "regrip", "I")
    assert result.motors["I"].stopped_by == "stall"
    (stall,) = events(result, "stall", "I")
    assert events(result, "threshold", "M")[-1] > stall + 0.5  # it watched long enough
    assert result.error is None


@pytest.mark.parametrize("regrip", [True, False])
def test_event_regrips_a_finger_whose_object_moved_away(profile: HandProfile, regrip: bool) -> None:
    """Stopped by torque in stage 1, then the object shifts (as later fingers close on it)
    and the finger's torque falls away: it closes again in stage 2, unless told not to."""
    plan = GraspPlan.from_targets(profile, {**THUMB[profile.name], "I": 80.0})
    hand = FakeHand(profile, contact_deg={"I": 60.0}, noise_lbin=0.1)
    hand.open()
    moved_at = plan.stage1_end_s - 0.5  # after the index stopped, before stage 2

    def shift(_: float) -> None:
        if hand.t >= moved_at:
            hand.contact_deg["I"] = 78.0

    ctl = EventBasedController(profile, plan, regrip=regrip)
    result = run_grasp(hand, ctl, plan, object_name="x", height_in=2.5, on_tick=shift)
    first, *more = events(result, "threshold", "I")
    assert first < moved_at
    index = result.motors["I"]
    if regrip:
        (again,) = events(result, "regrip", "I")
        assert again >= plan.stage1_end_s - 0.05
        assert len(more) == 1 and more[0] > again
        assert index.stopped_by == "torque"
        assert index.final_deg >= grip_angle(profile, "I", 78.0) - 1.0
        assert index.torque_nm is not None
        assert index.torque_nm >= (profile.motor("I").threshold_nm or 0.0)
    else:
        assert not events(result, "regrip") and not more
        assert index.final_deg < 78.0  # stopped on the old contact: no longer gripping
        assert nm_to_lbin(index.load_torque_nm or 0.0) == 0.0


def test_event_flags_and_reopens_a_finger_that_touches_nothing(profile: HandProfile) -> None:
    """(c) Faulty activation: an active finger finds nothing, closes to its limit, reopens."""
    result, hand = grasp(profile, "event", {"I": 45.0, "M": 50.0}, contacts={"M": 55.0})
    index = result.motors["I"]
    assert index.stopped_by == "limit"
    assert index.faulty_activation
    assert index.final_deg == profile.motor("I").rest_deg
    assert result.faulty_activations == ["I"]
    (limit,) = events(result, "limit", "I")
    (reopen,) = events(result, "reopen", "I")
    assert reopen >= limit
    assert max(result.trace.command_deg["I"]) == profile.motor("I").max_deg
    assert hand.position["I"] == pytest.approx(profile.motor("I").rest_deg)
    assert result.motors["M"].stopped_by == "torque"


def test_event_without_reopen_leaves_the_faulty_finger_closed(profile: HandProfile) -> None:
    control = profile.control.model_copy(update={"reopen_faulty": False})
    keep = profile.model_copy(update={"control": control})
    result, _ = grasp(keep, "event", {"I": 45.0}, contacts={})
    assert result.motors["I"].stopped_by == "limit"
    assert result.motors["I"].final_deg == profile.motor("I").max_deg
    assert not events(result, "reopen")


@pytest.mark.parametrize("hand", HANDS)
@pytest.mark.parametrize("deadband", [0.0, 4.0])
def test_noise_and_inrush_never_stop_a_free_finger(hand: str, deadband: float) -> None:
    """(d) Fingers that touch nothing, under 0.1 lb-in noise, ADC quantisation and an inrush
    spike at every start from rest (with a deadband: every few ticks), all close to their
    limits: no sample, spike or start-up ever passes for a threshold."""
    profile = load_profile(hand)
    targets = {"I": 40.0, "M": 60.0, "R": 40.0, "P": 50.0}
    for seed in range(12):
        result, _ = grasp(
            profile, "event", targets, contacts={}, noise_lbin=0.1, deadband_deg=deadband, seed=seed
        )
        assert not events(result, "threshold"), (seed, result.events)
        for name in targets:
            assert result.motors[name].stopped_by == "limit", (seed, name)


def test_the_thumb_follows_stage_one_only(profile: HandProfile) -> None:
    """(e) Unsensed motors: to their target whatever they meet, no torque stage."""
    thumb = next(iter(THUMB[profile.name]))
    target = THUMB[profile.name][thumb]
    for contact in (target - 20.0, target + 20.0, None):
        result, _ = grasp(profile, "event", {"I": 45.0}, contacts={thumb: contact, "I": 50.0})
        outcome = result.motors[thumb]
        assert outcome.final_deg == pytest.approx(target)
        assert outcome.stopped_by == "target"
        assert outcome.torque_nm is None and outcome.peak_torque_nm is None
        assert not events(result, "threshold", thumb)
        (stage,) = [e for e in result.events if e.kind == "stage"]
        assert thumb not in stage.detail


def test_inactive_fingers_stay_at_their_target(profile: HandProfile) -> None:
    result, _ = grasp(profile, "event", {"I": 45.0}, contacts={"I": 50.0})
    for name in ("M", "R", "P"):
        assert not result.motors[name].active
        assert result.motors[name].final_deg == profile.motor(name).rest_deg
        assert result.motors[name].stopped_by == "target"
    assert "torque stage: I" in next(e.detail for e in result.events if e.kind == "stage")


def test_event_thresholds_can_be_overridden(profile: HandProfile) -> None:
    plan = GraspPlan.from_targets(profile, {"I": 45.0})
    hand = FakeHand(profile, contact_deg={"I": 50.0})
    hand.open()
    ctl = EventBasedController(profile, plan, thresholds_nm={"I": lbin_to_nm(3.0)})
    result = run_grasp(hand, ctl, plan, object_name="test", height_in=1.0)
    assert nm_to_lbin(result.motors["I"].torque_nm or 0.0) >= 3.0
    assert 69.0 <= result.motors["I"].final_deg <= 70.0 + 7.0
    with pytest.raises(CommandError, match="unknown motor"):
        EventBasedController(profile, plan, thresholds_nm={"X": 1.0})


@pytest.mark.parametrize("bad", [0.0, -0.1, math.nan, math.inf])
def test_a_threshold_override_that_is_no_torque_is_refused(
    profile: HandProfile, bad: float
) -> None:
    """An override of 0 or below confirmed on idle noise, a NaN one never (every active
    finger closed to its limit and was called faulty); the profile refuses both, the
    overrides were taken as given. Unknown motors were dropped without a word by the
    mass-aware controller and the simulated operator."""
    plan = GraspPlan.from_targets(profile, {"I": 45.0})
    for make in (
        lambda th: EventBasedController(profile, plan, thresholds_nm=th),
        lambda th: MassAwareController(profile, plan, thresholds_nm=th, mass_kg=0.2),
        lambda th: AutoTeachController(profile, thresholds_nm=th),
    ):
        with pytest.raises(CommandError, match=r"threshold .* for motor I: allowed a positive"):
            make({"I": bad})
        with pytest.raises(CommandError, match="unknown motor"):
            make({"X": 0.1})


def test_plan_for_another_hand_is_refused() -> None:
    h1, h2 = load_profile("H1"), load_profile("H2")
    with pytest.raises(CommandError, match="H1"):
        EventBasedController(h2, GraspPlan.from_targets(h1, {"I": 30.0}))
    with pytest.raises(CommandError, match="allowed"):
        make_controller("fuzzy", h1, GraspPlan.from_targets(h1, {}))


# -- the torque detector ----------------------------------------------------------------
def detector() -> TorqueDetector:
    return TorqueDetector(lbin_to_nm(1.0), filter_samples=3, confirm_samples=3, max_spike_samples=2)


def feed(det: TorqueDetector, lbin: list[float]) -> list[bool]:
    return [det.push(lbin_to_nm(x)) for x in lbin]


def test_detector_rejects_single_samples_and_short_spikes() -> None:
    base = [0.1] * 6
    for spike in ([8.0], [8.0, 8.0], [1.2], [1.5, 0.1, 1.5], [3.0, 0.1, 3.0, 0.1]):
        det = detector()
        assert not any(feed(det, [*base, *spike, *base])), spike
    # A spike that lands on a finger already at 0.9 lb-in does not tip it over either.
    det = detector()
    assert not any(feed(det, [0.9] * 6 + [9.0, 9.0] + [0.9] * 6))


def test_detector_confirms_a_sustained_rise_and_keeps_the_peak() -> None:
    det = detector()
    ramp = [0.1 * i for i in range(20)]  # 0 .. 1.9 lb-in
    hits = feed(det, ramp)
    first = hits.index(True)
    # Threshold 1.0 first met at sample 10; the average of three lags one sample, then three
    # confirming samples.
    assert 12 <= first <= 14
    assert det.peak_nm == pytest.approx(lbin_to_nm(1.8))
    # A genuine step is only delayed by the spike gate, never hidden.
    det = detector()
    hits = feed(det, [0.0] * 5 + [4.0] * 8)
    assert hits.index(True) <= 5 + 2 + 3 + 2


@pytest.mark.parametrize("bad", [math.nan, math.inf])
def test_detector_skips_a_sample_that_is_not_a_number(bad: float) -> None:
    """A non-finite sample (a plugin backend's sensor read divided by zero) is no torque:
    NaN in the window made the filtered torque NaN, and the peak NaN for the rest of the
    grasp when it came in the first window (NaN never compares greater); three infinite
    ones confirmed the threshold."""
    det = detector()
    assert not any(feed(det, [0.1, bad, 0.1, 0.2, 0.1, 0.1]))
    assert det.peak_nm == pytest.approx(lbin_to_nm(4 / 30))
    assert det.filtered_nm == pytest.approx(lbin_to_nm(0.4 / 3))
    assert not any(feed(det, [bad] * 8))
    # Skipped, not counted either way: a confirmation goes on across it.
    det = detector()
    assert feed(det, [0.1] * 3 + [2.0, 2.0, 2.0, 2.0, bad, 2.0, 2.0])[-1]


# -- auto teach -------------------------------------------------------------------------
def teach(
    profile: HandProfile, contacts: dict[str, float | None], **fake: object
) -> tuple[AutoTeachController, GraspResult]:
    hand = FakeHand(profile, contact_deg=contacts, **fake)  # type: ignore[arg-type]
    hand.open()
    ctl = AutoTeachController(profile)
    result = run_grasp(
        hand,
        ctl,
        GraspPlan.from_targets(profile, {}, source="teach"),
        object_name="t",
        height_in=2.5,
    )
    assert result.error is None and ctl.done
    return ctl, result


TEACH_CONTACTS = {
    "H1": {"T": 50.0, "I": 60.0, "M": 55.0, "R": 40.0},
    "H2": {"T1": 120.0, "T3": 20.0, "T4": 10.0, "I": 60.0, "M": 55.0, "R": 40.0},
}


@pytest.mark.parametrize("deadband", [0.0, 4.0])
def test_teach_finds_each_grip_and_marks_empty_fingers_inactive(
    profile: HandProfile, deadband: float
) -> None:
    contacts = TEACH_CONTACTS[profile.name]
    ctl, result = teach(profile, contacts, noise_lbin=0.1, deadband_deg=deadband)
    pattern = ctl.pattern()
    hand = FakeHand(profile)
    for name, contact in contacts.items():
        grip = hand.grip_nm(name)
        assert grip is not None
        expected = contact + nm_to_lbin(grip) / STIFFNESS
        assert expected - 0.5 <= pattern[name] <= expected + 4.0, name
    assert "P" not in ctl.active()  # the pinky touches nothing: inactive, back open
    assert pattern["P"] == profile.motor("P").rest_deg
    assert result.motors["P"].stopped_by == "limit"
    assert set(ctl.active()) == set(contacts)
    if profile.name == "H2":  # abduction has no torque to close to: left alone
        assert pattern["T2"] == profile.motor("T2").rest_deg
        assert "T2" not in [e.motor for e in result.events if e.kind == "start"]
    starts = [e.motor for e in result.events if e.kind == "start"]
    assert starts == [n for n in ctl.order if n in starts]
    assert ctl.order[0] == next(iter(THUMB[profile.name]))
    plan = ctl.plan()
    assert plan.active == frozenset(ctl.active())
    assert plan.source == "taught"
    assert result.success


def test_teach_falls_back_to_the_sensed_torque(profile: HandProfile) -> None:
    """Without ground truth, sensed motors teach from the current sensor (less precisely:
    the detector's latency); unsensed motors have nothing to go by and stay open."""
    contacts = {"I": 60.0, "M": 55.0}
    ctl, _ = teach(profile, contacts, noise_lbin=0.1, report_truth=False)
    for name, contact in contacts.items():
        expected = grip_angle(profile, name, contact)
        assert expected - 0.5 <= ctl.pattern()[name] <= expected + 12.0
    assert set(ctl.active()) == {"I", "M"}


# -- runner -------------------------------------------------------------------------------
def test_runner_hold_and_shake(profile: HandProfile) -> None:
    plan = GraspPlan.from_targets(profile, {**THUMB[profile.name], "I": 45.0, "M": 60.0})
    ticks: list[float] = []
    hand = FakeHand(profile, contact_deg={"I": 50.0, "M": 50.0})
    hand.open()
    result = run_grasp(
        hand, EventBasedController(profile, plan), plan, object_name="C22", height_in=2.5,
        shake=True, on_tick=ticks.append,
    )  # fmt: skip
    assert result.success
    assert result.hold is not None and result.hold.held
    assert [s["gravity"] for s in result.hold.shake] == [list(d) for d in SHAKE_DIRECTIONS]
    assert hand.gravity == (0.0, 0.0, -1.0)  # restored
    assert len(ticks) == len(result.trace.t) + 1 == len(result.trace.command_deg["I"]) + 1
    # Progress for a bar: fractions, never going back, ending at exactly 1.
    assert ticks == sorted(ticks) and ticks[0] >= 0.0 and ticks[-1] == 1.0
    assert max(ticks[:-1]) < 1.0
    assert result.duration_s == pytest.approx(result.trace.t[-1])
    (release,) = events(result, "release")
    assert release == pytest.approx(events(result, "done")[0], abs=0.05)
    assert result.duration_s == pytest.approx(release + 2.0 + 5 * 0.5, abs=0.05)
    payload = json.loads(json.dumps(result.to_json()))
    assert payload["success"] is True and payload["controller"] == "event"
    assert set(payload["motors"]) == set(profile.motor_names)


def test_runner_reports_a_drop_and_a_failed_shake(profile: HandProfile) -> None:
    # One finger only: the object is not held once the string is cut.
    result, _ = grasp(profile, "open-loop", {"I": 55.0}, contacts={"I": 50.0})
    assert not result.success and result.hold is not None and not result.hold.held
    assert events(result, "drop")
    assert result.hold.displacement_mm > result.hold.tolerance_mm
    # Held, but it slips out with gravity along -x.
    plan = GraspPlan.from_targets(profile, {"I": 45.0, "M": 60.0})
    hand = FakeHand(profile, contact_deg={"I": 50.0, "M": 50.0}, drop_when_gravity=[(-1, 0, 0)])
    hand.open()
    result = run_grasp(
        hand, EventBasedController(profile, plan), plan, object_name="x", height_in=1.0, shake=True
    )
    assert result.hold is not None and not result.hold.held
    assert [s["held"] for s in result.hold.shake] == [True, False]
    assert hand.gravity == (0.0, 0.0, -1.0)


class _Shifting(FakeHand):
    """A FakeHand whose released object moves ``rate`` mm/s until it has moved ``stop_mm``
    (then rests), or for ever with ``stop_mm=None``."""

    def __init__(self, profile: HandProfile, rate: float, stop_mm: float | None) -> None:
        super().__init__(profile, contact_deg={"I": 50.0, "M": 50.0})
        self.rate, self.stop_mm, self.released_t = rate, stop_mm, None

    def release_object(self) -> None:
        super().release_object()
        self.released_t = self.t

    def object_displacement_mm(self) -> float:
        if self.released_t is None:
            return 0.0
        moved = self.rate * (self.t - self.released_t)
        return moved if self.stop_mm is None else min(moved, self.stop_mm)


@pytest.mark.parametrize(
    ("rate", "stop_mm", "held", "firm"),
    [
        (40.0, 25.0, True, False),  # shifted 25 mm in the hand, then came to rest: held
        (40.0, 6.0, True, True),  # settled within the tolerance: held firmly
        (8.0, None, False, False),  # still sliding out at the end of the hold: a slow drop
        (3.0, None, True, True),  # creeping, but inside the tolerance for the whole hold
        (400.0, None, False, False),  # falls: left the hand, the hold stops there
    ],
)
def test_held_is_the_sources_no_drop_test_and_firm_the_tolerance(
    profile: HandProfile, rate: float, stop_mm: float | None, held: bool, firm: bool
) -> None:
    plan = GraspPlan.from_targets(profile, {"I": 60.0, "M": 60.0})
    hand = _Shifting(profile, rate, stop_mm)
    hand.open()
    result = run_grasp(
        hand, OpenLoopController(profile, plan), plan, object_name="x", height_in=2.5
    )
    hold = result.hold
    assert hold is not None
    assert (hold.held, hold.firm, result.success, result.firm) == (held, firm, held, firm)
    assert bool(events(result, "drop")) is not held
    if rate == 400.0:  # stopped once the object was a hand's width away, not after 2 s
        assert events(result, "drop")[0] < events(result, "release")[0] + 0.5
    payload = result.to_json()
    assert payload["firm"] is firm and payload["hold"]["firm"] is firm


def test_runner_snapshots_contacts_before_release_and_handles_no_object(
    profile: HandProfile,
) -> None:
    result, _ = grasp(profile, "event", {"I": 45.0}, contacts={"I": 50.0}, with_object=False)
    assert result.hold is None and not result.success
    assert result.motors["I"].contact is True
    assert result.motors["M"].contact is False
    assert not result.motors["I"].undergrasp


def test_runner_gives_up_on_a_controller_that_never_finishes(profile: HandProfile) -> None:
    class Forever(Controller):
        name = "forever"

        def reset(self, reading: HandReading) -> None:
            pass

        def update(self, reading: HandReading, truth: object = None) -> dict[str, float]:
            return {}

        @property
        def done(self) -> bool:
            return False

        def outcomes(self) -> dict[str, dict[str, object]]:
            return {}

    hand = FakeHand(profile)
    hand.open()
    plan = GraspPlan.from_targets(profile, {})
    result = run_grasp(hand, Forever(), plan, object_name="x", height_in=1.0, max_time_s=1.0)
    assert result.error is not None and "1 s" in result.error
    assert result.hold is None and not result.success
    assert result.duration_s == pytest.approx(1.0, abs=0.03)
    # The runner's own filter stands in for outcomes the controller did not report.
    assert all(result.motors[n].stopped_by is None for n in profile.motor_names)
    assert result.motors["I"].torque_nm is not None


def test_result_is_plain_data(profile: HandProfile) -> None:
    result, _ = grasp(profile, "event", {"I": 45.0}, contacts={"I": 50.0})
    assert dataclasses.asdict(result.motors["I"])["stopped_by"] == "torque"
    times = [e.t for e in result.events]
    assert times == sorted(times)


# -- review: event logic edge cases -------------------------------------------------------
def _pure_run(
    profile: HandProfile,
    controller: Controller,
    start: dict[str, float],
    load_lbin: dict[str, tuple[float, float]],
    *,
    seconds: float = 30.0,
) -> list[dict[str, float]]:
    """Drive ``controller`` with hand-made readings, no backend: each motor's command is what
    the controller last sent (from ``start``, deg); a sensed motor's torque is
    ``stiffness * (command - contact)`` lb-in past its ``load_lbin[name] = (contact_deg,
    stiffness)``, else 0. Returns the commands after every tick."""
    cmd = {m.name: start.get(m.name, m.rest_deg) for m in profile.motors}

    def reading(t: float) -> HandReading:
        motors: dict[str, MotorReading] = {}
        for m in profile.motors:
            c = cmd[m.name]
            if m.sensor is None:
                motors[m.name] = MotorReading(c)
                continue
            contact, stiffness = load_lbin.get(m.name, (math.inf, 0.0))
            torque = lbin_to_nm(stiffness * max(0.0, c - contact))
            motors[m.name] = MotorReading(c, 0.7, torque)
        return HandReading(t, motors)

    period = 1.0 / profile.control.rate_hz
    controller.reset(reading(0.0))
    history = []
    for k in range(1, round(seconds / period)):
        cmd.update(controller.update(reading(k * period)))
        history.append(dict(cmd))
        if controller.done:
            break
    return history


def test_event_opens_a_loaded_finger_its_plan_opens(profile: HandProfile) -> None:
    """The overgrasp stop is for a finger closing into its object. A finger the grasp starts
    with pressed on something (closed at 80 deg, 3 lb-in past contact at 60) and planned to
    open to 40 deg must open: it was stopped by torque at 80 on the tick its cubic began."""
    plan = GraspPlan.from_targets(profile, {"I": 40.0})
    ctl = EventBasedController(profile, plan)
    history = _pure_run(profile, ctl, {"I": 80.0}, {"I": (60.0, 0.15)})
    start = profile.schedule.start_s["I"]
    period = 1.0 / profile.control.rate_hz
    # Stage 1 follows the opening cubic down to its target...
    at_end = history[round((start + profile.schedule.t_f_s) / period)]
    assert at_end["I"] == pytest.approx(40.0)
    kinds = [e.kind for e in ctl.events if e.motor == "I"]
    assert kinds[:2] == ["start", "target"]
    # ...then stage 2 closes it onto the object again, stopping at its threshold.
    assert ctl.outcomes()["I"]["stopped_by"] == "torque"
    assert 60.0 < history[-1]["I"] < 80.0


def test_a_finger_that_lost_its_object_is_not_a_faulty_activation(profile: HandProfile) -> None:
    """The index grips the object in stage 1 (torque past its threshold), then the object
    leaves it; its regrip finds nothing and closes to the limit. It was rightly active: an
    undergrasp at the end, not the network activating a finger that meets nothing."""
    plan = GraspPlan.from_targets(profile, {**THUMB[profile.name], "I": 80.0})
    hand = FakeHand(profile, contact_deg={"I": 60.0}, noise_lbin=0.1)
    hand.open()

    def remove(_: float) -> None:
        if hand.t >= plan.stage1_end_s - 0.5:
            hand.contact_deg["I"] = None

    ctl = EventBasedController(profile, plan)
    result = run_grasp(hand, ctl, plan, object_name="x", height_in=2.5, on_tick=remove)
    threshold = profile.motor("I").threshold_nm
    assert threshold is not None
    index = result.motors["I"]
    assert events(result, "threshold", "I") and events(result, "regrip", "I")
    assert (index.peak_torque_nm or 0.0) >= threshold  # it did grip
    assert not index.faulty_activation
    assert result.faulty_activations == []
    assert index.undergrasp and "I" in result.undergrasps  # active, touching nothing


def test_event_mass_grips_a_heavy_object_on_a_drifted_sensor() -> None:
    """+50 mV ACS712 zero drift (1.43 lb-in of apparent torque) and a 0.9 kg object: each
    finger presses the object at the safety layer's 6 lb-in cut-off, so it grips; it must be
    stopped there, not reopened as if it had met nothing."""
    profile = load_profile("H2")
    sensor = profile.sensors["acs712"]
    drifted = {**profile.sensors, "acs712": sensor.model_copy(update={"zero_v": 2.55})}
    hand_profile = profile.model_copy(update={"sensors": drifted})
    plan = GraspPlan.from_targets(hand_profile, {"T1": 130.0, "I": 50.0, "M": 50.0})
    hand = FakeHand(hand_profile, contact_deg={"I": 60.0, "M": 60.0}, noise_lbin=0.05)
    hand.open()
    ctl = make_controller("event-mass", hand_profile, plan, mass_kg=0.9)
    result = run_grasp(hand, ctl, plan, object_name="x", height_in=2.5)
    assert result.error is None
    for name in ("I", "M"):
        assert not result.motors[name].faulty_activation, name
        assert result.motors[name].final_deg > 60.0, name  # still on the object
    assert result.success
