"""The safety guard: the one place commands are limited, whatever sends them."""

from __future__ import annotations

import math
from collections.abc import Mapping

import pytest

from handctl.control.controllers import Controller
from handctl.control.plan import GraspPlan
from handctl.control.runner import run_grasp
from handctl.errors import CommandError, HandctlError
from handctl.hardware.base import HandReading, MotorReading
from handctl.hardware.safety import SafetyGuard
from handctl.profile import HandProfile, load_profile
from handctl.units import lbin_to_nm
from tests.fakes import FakeHand


@pytest.fixture(scope="module", params=["H1", "H2"])
def profile(request: pytest.FixtureRequest) -> HandProfile:
    return load_profile(request.param)


def reading(
    profile: HandProfile, t: float = 0.0, *, torque_lbin: float = 0.0, current_a: float = 0.7
) -> HandReading:
    """Every motor at rest; the sensed ones report ``torque_lbin`` and ``current_a``."""
    motors = {}
    for m in profile.motors:
        if m.sensor is None:
            motors[m.name] = MotorReading(m.rest_deg)
        else:
            motors[m.name] = MotorReading(m.rest_deg, current_a, lbin_to_nm(torque_lbin))
    return HandReading(t, motors)


def guard(profile: HandProfile) -> SafetyGuard:
    g = SafetyGuard(profile)
    g.reset()
    return g


def test_commands_are_clamped_to_the_motor_limits(profile: HandProfile) -> None:
    g = guard(profile)
    periods = (reading(profile, 0.02 * k) for k in range(10_000))
    for m in profile.motors:
        for _ in range(20):  # enough periods for the step limit to let it get there
            applied = g.filter({m.name: m.max_deg + 500.0}, next(periods))[m.name]
            assert applied <= m.max_deg
        assert g.commands[m.name] == m.max_deg
        for _ in range(20):
            applied = g.filter({m.name: m.min_deg - 500.0}, next(periods))[m.name]
            assert applied >= m.min_deg
        assert g.commands[m.name] == m.min_deg
    assert g.clamped  # every changed command is recorded


def test_the_limits_and_cut_off_cannot_be_changed_once_made(profile: HandProfile) -> None:
    """Code holding a guard (a plugin backend's) could widen a range for every command
    after by writing to it; they are fixed when the guard is made."""
    g = guard(profile)
    with pytest.raises(TypeError):
        g.limits["I"] = (0.0, 500.0)  # type: ignore[index]
    with pytest.raises(AttributeError):
        g.cutoff_nm = float("inf")  # type: ignore[misc]
    periods = (reading(profile, 0.02 * k) for k in range(100))
    for _ in range(20):
        assert g.filter({"I": 500.0}, next(periods))["I"] <= profile.motor("I").max_deg
    assert g.limits["I"] == (profile.motor("I").min_deg, profile.motor("I").max_deg)
    assert g.cutoff_nm == pytest.approx(lbin_to_nm(profile.safety.torque_cutoff_lbin))


def test_a_sensed_motor_without_a_torque_reading_is_not_closed(profile: HandProfile) -> None:
    """With no torque the cut-off cannot act: closing is refused, opening is not, and an
    unsensed motor closes as before."""
    g = guard(profile)
    blind = HandReading(0.0, {m.name: MotorReading(m.rest_deg) for m in profile.motors})
    sensed = next(m for m in profile.motors if m.sensor is not None)
    with pytest.raises(CommandError, match=f"motor {sensed.name} has current sensor"):
        g.filter({sensed.name: sensed.rest_deg + 10.0}, blind)
    assert g.filter({sensed.name: sensed.rest_deg}, blind)[sensed.name] == sensed.rest_deg
    unsensed = [m for m in profile.motors if m.sensor is None]
    for m in unsensed:
        assert g.filter({m.name: m.rest_deg + 3.0}, blind)[m.name] == m.rest_deg + 3.0


def test_a_command_moves_at_most_one_step_per_period(profile: HandProfile) -> None:
    g = guard(profile)
    step = profile.safety.max_step_deg
    name = "M"
    rest = profile.motor(name).rest_deg
    assert g.filter({name: rest + 3 * step}, reading(profile))[name] == rest + step
    # The backend ramps once per period; in the period it was commanded the motor has had
    # its step. The rest of the jump follows one step per period, without being asked again.
    assert g.ramp(reading(profile)) == {}
    assert g.ramp(reading(profile, 0.02)) == {name: rest + 2 * step}
    assert g.ramp(reading(profile, 0.04)) == {name: rest + 3 * step}
    assert g.ramp(reading(profile, 0.06)) == {}
    assert not g.clamped  # within the limits: nothing was refused


def test_many_commands_in_one_period_add_up_to_one_step(profile: HandProfile) -> None:
    g = guard(profile)
    step = profile.safety.max_step_deg
    rest = profile.motor("M").rest_deg
    r = reading(profile)
    for k in range(1, 31):  # a plugin (or a bug) asking 30 times in one period
        applied = g.filter({"M": rest + k * step}, r)["M"]
        assert applied <= rest + step
    assert g.commands["M"] == rest + step
    # The next period starts from there: one more step.
    assert g.filter({"M": rest + 30 * step}, reading(profile, 0.02))["M"] == rest + 2 * step


def test_a_far_command_moves_one_step_per_period_through_the_backend(
    profile: HandProfile,
) -> None:
    hand = FakeHand(profile, with_object=False)
    hand.open()
    step = profile.safety.max_step_deg
    sent: list[float] = []
    hand.command({"M": profile.motor("M").max_deg})
    for _ in range(6):
        hand.step()
        sent.append(hand.command_deg["M"])
    rest = profile.motor("M").rest_deg
    moves = [b - a for a, b in zip([rest, *sent[:-1]], sent, strict=True)]
    assert max(moves) <= step + 1e-9, moves


def test_torque_cutoff_prevents_closing_but_not_opening(profile: HandProfile) -> None:
    g = guard(profile)
    g.filter({"I": 20.0}, reading(profile))
    hot = reading(profile, torque_lbin=profile.safety.torque_cutoff_lbin + 0.1)
    assert g.filter({"I": 25.0}, hot)["I"] == 20.0  # no further closing
    assert g.filter({"I": 10.0}, hot)["I"] == 10.0  # opening is always allowed
    cool = reading(profile, torque_lbin=profile.safety.torque_cutoff_lbin - 0.5)
    assert g.filter({"I": 15.0}, cool)["I"] == 15.0


def test_stall_release_after_the_stall_time(profile: HandProfile) -> None:
    g = guard(profile)
    g.filter({"I": 40.0}, reading(profile))
    stall_a = profile.servos["MG996R"].stall_current_a
    wait = profile.safety.stall_release_s
    period = 1.0 / profile.control.rate_hz
    t = 0.0
    # A stall that lets go before the stall time is forgiven: the timer restarts.
    while t < wait - 2 * period:
        assert g.observe(reading(profile, t, current_a=stall_a)) == set()
        t += period
    assert g.observe(reading(profile, t, current_a=0.8)) == set()
    start = t = t + period
    released: set[str] = set()
    while not released:
        released = g.observe(reading(profile, t, current_a=stall_a))
        if not released:
            t += period
    assert t - start == pytest.approx(wait, abs=period)
    assert {"I", "M", "R", "P"} <= released  # every sensed motor was stalling
    assert g.commands["I"] == profile.motor("I").rest_deg
    # Held open until reset, whatever is asked.
    assert g.filter({"I": 60.0}, reading(profile, t))["I"] == profile.motor("I").rest_deg
    g.reset()
    assert g.filter({"I": 20.0}, reading(profile))["I"] == 20.0


def test_bad_commands_are_refused(profile: HandProfile) -> None:
    g = guard(profile)
    with pytest.raises(CommandError, match="unknown motor"):
        g.filter({"X9": 10.0}, reading(profile))
    with pytest.raises(CommandError, match="NaN"):
        g.filter({"I": float("nan")}, reading(profile))


class _Jog(Controller):
    """Asks for fixed angles every tick for ``duration_s`` (a careless operator)."""

    name = "jog"

    def __init__(self, targets: Mapping[str, float], duration_s: float) -> None:
        super().__init__()
        self.targets = dict(targets)
        self.duration_s = duration_s
        self._t0 = 0.0
        self._t = 0.0

    def reset(self, reading: HandReading) -> None:
        self._t0 = self._t = reading.t_s

    def update(
        self, reading: HandReading, truth: Mapping[str, float] | None = None
    ) -> dict[str, float]:
        self._t = reading.t_s
        return dict(self.targets)

    @property
    def done(self) -> bool:
        return self._t - self._t0 >= self.duration_s

    def outcomes(self) -> dict[str, dict[str, object]]:
        return {}


def test_the_backend_never_sees_a_command_outside_the_limits(profile: HandProfile) -> None:
    hand = FakeHand(profile, with_object=False)
    hand.open()
    asks = {m.name: m.max_deg + 100.0 for m in profile.motors}
    result = run_grasp(hand, _Jog(asks, 1.0), GraspPlan.from_targets(profile, {}),
                       object_name="x", height_in=1.0)  # fmt: skip
    for m in profile.motors:
        assert max(result.trace.command_deg[m.name]) == m.max_deg
        assert hand.command_deg[m.name] == m.max_deg


def test_a_stalled_finger_is_released_during_a_grasp(profile: HandProfile) -> None:
    # A stiff object at 40 deg and a command far past it: the servo stalls against it.
    hand = FakeHand(profile, contact_deg={"I": 40.0}, stiffness_lbin_per_deg=2.0)
    hand.open()
    result = run_grasp(hand, _Jog({"I": 90.0}, 1.5), GraspPlan.from_targets(profile, {}),
                       object_name="x", height_in=1.0)  # fmt: skip
    (stall,) = [e for e in result.events if e.kind == "stall"]
    assert stall.motor == "I"
    # Stalled from the moment the finger pressed the object at stall torque.
    currents = result.trace.torque_nm["I"]
    first_hot = next(i for i, x in enumerate(currents) if x is not None and x > lbin_to_nm(8.5))
    wait = profile.safety.stall_release_s
    assert stall.t - result.trace.t[first_hot] == pytest.approx(wait, abs=0.05)
    assert result.motors["I"].final_deg == profile.motor("I").rest_deg
    assert hand.position["I"] < 40.0  # back off the object


def test_a_single_inrush_spike_does_not_trip_the_torque_cutoff(profile: HandProfile) -> None:
    g = guard(profile)
    calm = reading(profile, torque_lbin=0.5)
    g.observe(calm)
    g.observe(calm)
    spike = reading(profile, torque_lbin=profile.safety.torque_cutoff_lbin + 2.0)
    g.observe(spike)
    # Median of (0.5, 0.5, spike) is calm: closing is still allowed.
    assert g.filter({"I": 10.0}, spike)["I"] == 10.0
    g.observe(spike)
    # Two hot readings out of three: the torque is real, closing stops.
    assert g.filter({"I": 15.0}, spike)["I"] == 10.0


def test_a_command_the_torque_cutoff_holds_is_refused_not_ramped_toward_later(
    profile: HandProfile,
) -> None:
    """A one-off command (a jog, "close hand") that meets the cut-off for longer than an
    inrush stays where the cut-off held it when the noisy torque dips: it used to stay
    pending and lurch on by up to a step limit at the first dip, into the object."""
    g = guard(profile)
    g.filter({"I": 20.0}, reading(profile))
    cutoff = profile.safety.torque_cutoff_lbin
    t = 0.02
    period = 1.0 / profile.control.rate_hz
    assert g.filter({"I": 60.0}, reading(profile, t))["I"] == 20.0 + profile.safety.max_step_deg
    held_at = g.commands["I"]
    while t < 0.02 + g.inrush_s + 2 * period:  # pressing on the object, past an inrush
        t += period
        hot = reading(profile, t, torque_lbin=cutoff + 0.1)
        g.observe(hot)
        g.ramp(hot)
    assert g.commands["I"] == held_at
    for _ in range(5):  # the torque dips below the cut-off: nothing is pending to go on with
        t += period
        dip = reading(profile, t, torque_lbin=cutoff - 0.5)
        g.observe(dip)
        assert g.ramp(dip) == {}
    assert g.commands["I"] == held_at
    # Asked again, with the torque down, it may close.
    assert g.filter({"I": held_at + 5.0}, dip)["I"] == held_at + 5.0


def test_a_command_held_only_through_an_inrush_goes_on_afterwards(profile: HandProfile) -> None:
    """Two hot readings of a start-up inrush move the median past the cut-off; the command
    it held then goes on, as if the spike had not been."""
    g = guard(profile)
    cutoff = profile.safety.torque_cutoff_lbin
    period = 1.0 / profile.control.rate_hz
    g.observe(reading(profile, 0.0))
    for k in (1, 2):
        g.observe(reading(profile, k * period, torque_lbin=cutoff + 2.0))
    spike = reading(profile, 2 * period, torque_lbin=cutoff + 2.0)
    assert g.filter({"I": 10.0}, spike)["I"] == 0.0  # held by the spike
    t = 2 * period
    for _ in range(3):
        t += period
        calm = reading(profile, t, torque_lbin=0.5)
        g.observe(calm)
        g.ramp(calm)
    assert g.commands["I"] == 10.0


def test_a_sensed_gang_of_two_servos_is_released_at_its_own_stall_current(
    tmp_path, profile: HandProfile
) -> None:
    """A sensor on two ganged servos reads their summed current; compared with one servo's
    stall current, the pair was released at about half its real stall."""
    gang = tmp_path / "gang.toml"
    gang.write_text(
        f'extends = "{profile.name}"\nname = "{profile.name}-gang"\n'
        '[[motor]]\nname = "I"\nservos = 2\n'
    )
    ganged = load_profile(gang)
    g = guard(ganged)
    g.filter({"I": 40.0}, reading(ganged))
    one_stall_a = ganged.servos[ganged.motor("I").servo].stall_current_a
    period = 1.0 / ganged.control.rate_hz
    t = 0.0
    while t < ganged.safety.stall_release_s + 3 * period:  # one servo's stall: half load
        assert "I" not in g.observe(reading(ganged, t, current_a=one_stall_a))
        t += period
    released: set[str] = set()
    while t < 2 * ganged.safety.stall_release_s + 6 * period:
        released |= g.observe(reading(ganged, t, current_a=2 * one_stall_a))
        t += period
    assert "I" in released


class _Dropping(FakeHand):
    """A backend whose readings leave out ``drop`` (or add ``extra``) from ``after`` on."""

    def __init__(
        self, profile: HandProfile, drop: str | None, extra: str | None, after: int
    ) -> None:
        super().__init__(profile, contact_deg={"I": 40.0})
        self.drop, self.extra, self.after = drop, extra, after
        self.steps = self.incomplete = 0

    def _step(self) -> HandReading:
        r = super()._step()
        self.steps += 1
        if self.steps <= self.after:
            return r
        self.incomplete += 1
        motors = {k: v for k, v in r.motors.items() if k != self.drop}
        if self.extra is not None:
            motors[self.extra] = MotorReading(0.0)
        return HandReading(r.t_s, motors, r.released)


@pytest.mark.parametrize("after", [0, 5])
def test_a_reading_without_every_motor_is_one_error_naming_it(
    profile: HandProfile, after: int
) -> None:
    """A backend leaving a motor out used to hold stage 1 until the 60 s limit ("controller
    did not finish"); now the reading it gives, at open or mid-grasp, is refused at once."""
    drop = profile.motor_names[-1]
    hand = _Dropping(profile, drop, None, after)
    with pytest.raises(HandctlError, match=rf"no reading of motor\(s\) {drop} \(profile"):
        hand.open()
        run_grasp(hand, _Jog({"I": 30.0}, 1.0), GraspPlan.from_targets(profile, {}),
                  object_name="x", height_in=1.0)  # fmt: skip
    assert hand.incomplete == 1  # refused on the first incomplete reading


def test_a_reading_of_a_motor_the_profile_lacks_is_refused(profile: HandProfile) -> None:
    hand = _Dropping(profile, None, "X9", 0)
    with pytest.raises(HandctlError, match=r"readings of motor\(s\) X9 not in the profile"):
        hand.open()


def test_a_refused_command_changes_nothing(profile: HandProfile) -> None:
    """A command refused part way (its second motor unknown, or not closable) applied
    nothing: the guard used to keep the first motor's new angle as applied although the
    backend was never sent it, so the step limit and the cut-off then judged the next
    command from an angle the motor was not at (one closing at the cut-off passed as an
    opening)."""
    g = guard(profile)
    rest = profile.motor("I").rest_deg
    with pytest.raises(CommandError, match="unknown motor"):
        g.filter({"I": rest + 25.0, "X9": 1.0}, reading(profile))
    assert g.commands["I"] == rest
    blind = next(m for m in profile.motors if m.sensor is not None and m.name != "I")
    no_torque = reading(profile, 0.02)
    motors = dict(no_torque.motors)
    motors[blind.name] = MotorReading(blind.rest_deg)
    with pytest.raises(CommandError, match=f"motor {blind.name} has current sensor"):
        g.filter({"I": rest + 25.0, blind.name: blind.rest_deg + 5.0},
                 HandReading(0.02, motors))  # fmt: skip
    assert g.commands["I"] == rest
    assert not g.clamped
    # At the cut-off, I closes no further from where it really is.
    hot = reading(profile, 0.04, torque_lbin=profile.safety.torque_cutoff_lbin + 1.0)
    assert g.filter({"I": rest + 20.0}, hot)["I"] == rest


def test_a_hold_at_the_cut_off_ends_when_the_motor_is_commanded_open(
    profile: HandProfile,
) -> None:
    """A motor the cut-off held (and then refused) and that was commanded open again starts
    afresh: a later close held only through a start's inrush goes on afterwards. The time
    the first hold began was kept, so the later close was refused at once, as if it had
    been pressing all along."""
    g = guard(profile)
    cutoff = profile.safety.torque_cutoff_lbin
    period = 1.0 / profile.control.rate_hz
    g.filter({"I": 20.0}, reading(profile))
    t = 0.0
    while t < g.inrush_s + 3 * period:  # pressing on something past an inrush: refused
        t += period
        hot = reading(profile, t, torque_lbin=cutoff + 1.0)
        g.observe(hot)
        g.filter({"I": 25.0}, hot)
        g.ramp(hot)
    assert g.commands["I"] == 20.0
    t += period
    assert g.filter({"I": 10.0}, reading(profile, t, torque_lbin=cutoff + 1.0))["I"] == 10.0
    for _ in range(3):  # it lets go
        t += period
        g.observe(reading(profile, t))
    for _ in range(2):  # a start's inrush: two hot readings move the median
        t += period
        spike = reading(profile, t, torque_lbin=cutoff + 2.0)
        g.observe(spike)
    assert g.filter({"I": 15.0}, spike)["I"] == 10.0  # held by the spike...
    for _ in range(3):
        t += period
        calm = reading(profile, t, torque_lbin=0.5)
        g.observe(calm)
        g.ramp(calm)
    assert g.commands["I"] == 15.0  # ...and let on after it


class _BadClock(FakeHand):
    """A backend whose clock, from its second step, stands still, runs back or is NaN."""

    def __init__(self, profile: HandProfile, mode: str) -> None:
        super().__init__(profile, with_object=False)
        self.mode = mode
        self.calls = 0

    def _step(self) -> HandReading:
        r = super()._step()
        self.calls += 1
        if self.calls <= 2:  # the reset's reading, then one good step
            self.good_t = r.t_s
            return r
        t = {"still": self.good_t, "back": self.good_t - 0.01, "nan": math.nan}[self.mode]
        return HandReading(t, r.motors, r.released)


@pytest.mark.parametrize("mode", ["still", "back", "nan"])
def test_a_backend_clock_that_does_not_advance_is_one_error(
    profile: HandProfile, mode: str
) -> None:
    """The stall release, the cut-off's inrush allowance and the step limit's periods all
    run on the reading's clock: a plugin backend whose _step left it standing (or NaN)
    never released a stalled motor, and run_grasp looped for ever (its 60 s limit is on
    that clock too)."""
    hand = _BadClock(profile, mode)
    hand.open()
    good = hand.step()
    with pytest.raises(HandctlError, match=r"backend 'fake' gave a reading at .* s after one"):
        hand.step()
    # A reset restarts the clock: its first reading may be earlier than the last.
    hand.calls = 0
    assert hand.reset().t_s < good.t_s
