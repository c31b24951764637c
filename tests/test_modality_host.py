"""The modality host loop (handctl.modality.run_modality): every action a plugin can yield is
carried out through the backend's safety guard, on a test double of a hand (pure logic)."""

from __future__ import annotations

from collections.abc import Iterable

import pytest

from handctl.errors import HandctlError
from handctl.hardware.base import HandReading
from handctl.learn.store import GraspStore
from handctl.modality import (
    Action,
    GraspRequest,
    Modality,
    ModalityContext,
    ModalityOption,
    MotorCommand,
    OpenHand,
    Quit,
    SaveGrasp,
    Say,
    Stop,
    UndoSave,
    resolve_options,
    run_modality,
)
from handctl.profile import load_profile
from tests.fakes import FakeHand


class Script(Modality):
    """Yields a fixed list of actions, one batch per control period."""

    name = "script"
    realtime = False

    def __init__(self, batches: list[list[Action]]) -> None:
        super().__init__()
        self.batches = list(batches)
        self.seen: list[HandReading] = []
        self.stopped = False

    def poll(self, reading: HandReading) -> Iterable[Action]:
        self.seen.append(reading)
        return self.batches.pop(0) if self.batches else [Quit()]

    def stop(self) -> None:
        self.stopped = True


def _ctx(tmp_path, profile, hand, events):
    return ModalityContext(
        profile=profile,
        backend=hand,
        emit=lambda kind, data: events.append((kind, dict(data))),
        store_path=None if tmp_path is None else str(tmp_path / "grasps.sqlite"),
    )


def test_commands_are_clamped_by_the_profile_limits():
    profile = load_profile("H1")
    index = profile.motor("I")
    with FakeHand(profile) as hand:
        events: list = []
        mod = Script([[MotorCommand({"I": 500.0})]] + [[]] * 200)
        report = run_modality(mod, _ctx(None, profile, hand, events), max_periods=150)
        assert report.commands == 1
        assert mod.stopped
        # The step ramp spreads the move over periods; it ends at the limit, never past it.
        assert hand.last_reading.motors["I"].command_deg == pytest.approx(index.max_deg)
        assert all(r.motors["I"].command_deg <= index.max_deg for r in mod.seen)


def test_stop_holds_motors_where_they_are_and_open_hand_rests_them():
    profile = load_profile("H1")
    with FakeHand(profile) as hand:
        mod = Script([[MotorCommand({"M": 100.0})], [], [], [Stop()]] + [[]] * 20)
        run_modality(mod, _ctx(None, profile, hand, []), max_periods=24)
        held = hand.last_reading.motors["M"].command_deg
        assert 0.0 < held < 100.0  # stopped part-way through the ramp
        mod = Script([[OpenHand()]] + [[]] * 100)
        run_modality(mod, _ctx(None, profile, hand, []), max_periods=100)
        rest = profile.motor("M").rest_deg
        assert hand.last_reading.motors["M"].command_deg == pytest.approx(rest)


def test_save_and_undo_write_the_grasp_store(tmp_path):
    profile = load_profile("H1")
    with FakeHand(profile, contact_deg={"I": 40.0, "T": 30.0}) as hand:
        events: list = []
        ctx = _ctx(tmp_path, profile, hand, events)
        close = MotorCommand({"T": 60.0, "I": 70.0})
        save = SaveGrasp("C22", 2.5)
        batches = [[close]] + [[]] * 120 + [[save], [save], [UndoSave()], [Say("done")]]
        report = run_modality(Script(batches), ctx)
        ctx.close()
    assert [k for k, _ in events] == ["saved", "saved", "undo", "say"]
    with GraspStore(tmp_path / "grasps.sqlite") as store:
        records = store.grasps()
    assert len(records) == 1 and report.saved == [records[0].id]
    rec = records[0]
    assert rec.object_id == "C22" and rec.height_in == 2.5
    # C22 is one of the source's test objects: a taught grasp of it belongs to the test split
    # (it was stored as 'custom', so `dataset list --role test` and the sweep's split missed it).
    assert rec.role == "test"
    with GraspStore(tmp_path / "grasps.sqlite") as store:
        assert [r.id for r in store.grasps(role="test")] == [rec.id]
    assert rec.angles["I"] == pytest.approx(70.0, abs=0.5)
    assert "I" in rec.active  # pressed past half its threshold


@pytest.mark.parametrize(
    ("backend_name", "hand_name", "recorded"),
    [
        ("sim", "fake", "sim"),  # the name the host opened it by wins
        ("Serial", "fake", "serial"),  # as handctl.plugins looks it up
        ("", "fake", "fake"),  # not given: the backend class's name
        ("", "abstract", ""),  # the base class's placeholder: unknown
    ],
)
def test_a_save_records_the_backend_it_was_taught_on(tmp_path, backend_name, hand_name, recorded):
    """Grasps did not say which backend taught them, so `calibrate thresholds` took the
    simulated hand's torques for a real hand's."""
    profile = load_profile("H1")
    with FakeHand(profile, contact_deg={"I": 40.0}) as hand:
        hand.name = hand_name
        ctx = _ctx(tmp_path, profile, hand, [])
        ctx.backend_name = backend_name
        run_modality(Script([[MotorCommand({"I": 60.0})], [SaveGrasp("C22", 2.5)]]), ctx)
        ctx.close()
    with GraspStore(tmp_path / "grasps.sqlite") as store:
        assert [r.backend for r in store.grasps()] == [recorded]


def test_a_taught_grasp_goes_into_a_store_that_holds_generated_grasps_of_the_object(tmp_path):
    """`dataset generate` stores C22 with its catalog role (test); a grasp of C22 saved by a
    modality was role custom, so the store refused it as a second, different C22."""
    from handctl.learn.records import GraspRecord
    from handctl.objects import catalog_object

    profile = load_profile("H1")
    with GraspStore(tmp_path / "grasps.sqlite") as store:
        angles = {m.name: m.rest_deg for m in profile.motors}
        c22 = catalog_object("C22")
        mass_kg = profile.scene.mass_kg(c22.mass_kg)  # the mass hung, as dataset generate stores
        store.add(GraspRecord.of(profile, c22, 1.5, angles, ["T", "I"], role="test",
                                 taught_by="auto", mass_kg=mass_kg))  # fmt: skip
    with FakeHand(profile, contact_deg={"I": 40.0}) as hand:
        events: list = []
        ctx = _ctx(tmp_path, profile, hand, events)
        run_modality(Script([[SaveGrasp("C22", 2.5)], [Say("done")]]), ctx)
        ctx.close()
    with GraspStore(tmp_path / "grasps.sqlite") as store:
        assert [(r.height_in, r.role) for r in store.grasps(object_id="C22")] == [
            (1.5, "test"),
            (2.5, "test"),
        ]
        assert store.grasps(object_id="C22")[1].mass_kg == mass_kg


def test_a_save_on_a_hand_holding_no_hung_object_records_no_made_up_mass(tmp_path):
    # A real hand holds what the operator put in it: the scene's default mass (what the
    # simulation would hang) is not that object's, so only the object's own is recorded.
    profile = load_profile("H1")
    with FakeHand(profile, with_object=False) as hand:
        ctx = _ctx(tmp_path, profile, hand, [])
        run_modality(Script([[SaveGrasp("C22", 2.5)]]), ctx)
        ctx.close()
    with GraspStore(tmp_path / "grasps.sqlite") as store:
        (saved,) = store.grasps(object_id="C22")
    assert saved.mass_kg is None


def test_a_save_the_store_refuses_is_reported_and_the_session_goes_on(tmp_path):
    """Another process holding the store's write lock stalled the control loop for SQLite's
    10 s, then ended the whole session (and a person's taught pose with it)."""
    import sqlite3
    import time

    from handctl.modality import SAVE_WAIT_S

    profile = load_profile("H1")
    path = tmp_path / "grasps.sqlite"
    GraspStore(path).close()
    other = sqlite3.connect(path, isolation_level=None)
    other.execute("BEGIN IMMEDIATE")  # another process writing, and holding the lock

    class Saver(Script):
        def poll(self, reading):
            if len(self.seen) == 1:
                other.execute("COMMIT")  # the other writer is done: saving again works
            return super().poll(reading)

    try:
        with FakeHand(profile) as hand:
            events: list = []
            ctx = _ctx(tmp_path, profile, hand, events)
            save = SaveGrasp("C22", 2.5)
            t0 = time.monotonic()
            report = run_modality(Saver([[save], [save]]), ctx)
            waited_s = time.monotonic() - t0
            ctx.close()
    finally:
        other.close()
    kinds = [k for k, _ in events]
    assert kinds == ["save-failed", "saved"], events
    failed = events[0][1]
    assert failed["object"] == "C22" and "held its write lock" in failed["reason"]
    with GraspStore(path) as store:
        assert [r.id for r in store.grasps()] == report.saved and len(report.saved) == 1
    # The loop waited SAVE_WAIT_S for the lock, not SQLite's usual 10 s (a bound, with room
    # for a loaded machine; the whole session is a few periods).
    assert SAVE_WAIT_S <= waited_s < 5.0


def test_unknown_motor_is_one_line_error():
    profile = load_profile("H1")
    with FakeHand(profile) as hand:
        mod = Script([[MotorCommand({"wrist": 10.0})]])
        with pytest.raises(HandctlError, match="unknown motor 'wrist'"):
            run_modality(mod, _ctx(None, profile, hand, []))
        assert mod.stopped  # stop() runs however the session ends


@pytest.mark.parametrize(
    ("yielded", "message"),
    [
        (MotorCommand, r"modality 'script' failed: TypeError: poll yielded <class .*MotorCommand"),
        ({"I": 40.0}, r"modality 'script' failed: TypeError: poll yielded \{'I': 40.0\}, which"),
        (MotorCommand({"I": float("nan")}), r"modality 'script' failed: ValueError: .* motor I"),
    ],
)
def test_what_is_not_an_action_ends_the_session_naming_the_modality(yielded, message):
    """A yielded class or dict was skipped without a word (the author could not tell why
    nothing moved); a NaN target compares false with every limit."""
    profile = load_profile("H1")
    with FakeHand(profile) as hand:
        mod = Script([[yielded]])
        with pytest.raises(HandctlError, match=message):
            run_modality(mod, _ctx(None, profile, hand, []))
        assert mod.stopped


def test_a_generator_poll_and_a_poll_returning_none_are_run() -> None:
    profile = load_profile("H1")

    class Generator(Modality):
        name = "gen"
        realtime = False
        after_quit = False

        def poll(self, reading: HandReading) -> Iterable[Action]:
            if reading.t_s > 0.1:  # None in the first periods: nothing to do
                yield MotorCommand({"I": 30.0})
                yield Quit()
                self.after_quit = True  # never reached: the host stops at Quit

    class Nones(Script):
        def poll(self, reading: HandReading) -> Iterable[Action]:
            # Falls off the end (None) until its last period: a common slip, taken as nothing.
            if len(self.seen) == 3:
                return [Quit()]
            self.seen.append(reading)
            return None  # type: ignore[return-value]

    with FakeHand(profile) as hand:
        mod = Generator()
        report = run_modality(mod, _ctx(None, profile, hand, []), max_periods=50)
        assert report.commands == 1 and report.periods < 50 and not mod.after_quit
        report = run_modality(Nones([]), _ctx(None, profile, hand, []), max_periods=50)
        assert report.periods == 3 and report.commands == 0


class BrokenHand(FakeHand):
    """A hand whose reading raises after a few periods, as a device library does."""

    name = "broken"

    def _step(self) -> HandReading:
        if getattr(self, "steps", 0) >= 3:
            raise RuntimeError("encoder read timed out")
        self.steps = getattr(self, "steps", 0) + 1
        return super()._step()


def test_a_backend_failure_names_the_backend_and_a_modality_failure_the_modality():
    profile = load_profile("H1")
    with BrokenHand(profile) as hand:
        hand.steps = 0
        ctx = _ctx(None, profile, hand, [])
        ctx.backend_name = "broken"
        with pytest.raises(HandctlError) as err:
            run_modality(Script([[]] * 10), ctx)
    assert str(err.value) == "backend 'broken' failed during the session: RuntimeError: " \
        "encoder read timed out"  # fmt: skip
    assert isinstance(err.value.__cause__, RuntimeError)  # HANDCTL_DEBUG=1 shows it

    class Raises(Script):
        def poll(self, reading: HandReading) -> Iterable[Action]:
            raise KeyError("x")

    with FakeHand(profile) as hand, pytest.raises(HandctlError) as err:
        run_modality(Raises([]), _ctx(None, profile, hand, []))
    assert str(err.value) == "modality 'script' failed: KeyError: 'x'"


class Typed(Script):
    name = "typed"
    option_specs = {  # noqa: RUF012  # read-only class data
        "speed": ModalityOption("deg/s", type=float, default=25.0),
        "loud": ModalityOption("say more", type=bool),
        "file": ModalityOption("a script", required=True),
    }


TYPED = "modality 'typed'"
"""How the option errors name Typed: run directly, not found through an entry point."""


@pytest.mark.parametrize(
    ("given", "expected"),
    [
        ({"file": "a.txt"}, {"file": "a.txt", "speed": 25.0}),
        ({"file": "a", "speed": "3.5", "loud": "No"}, {"file": "a", "speed": 3.5, "loud": False}),
        ({"file": "a", "loud": "on"}, {"file": "a", "speed": 25.0, "loud": True}),
        ({"file": "a", "speed": 7}, {"file": "a", "speed": 7}),  # a program's value, kept
    ],
)
def test_declared_options_are_parsed_and_defaulted(given, expected):
    assert resolve_options(Typed, given) == expected
    assert resolve_options(Typed, resolve_options(Typed, given)) == expected  # twice: same


@pytest.mark.parametrize(
    ("given", "message"),
    [
        ({"file": "a", "sped": "3"}, f"{TYPED}: unknown option 'sped'; allowed: speed, loud, file"),
        ({"file": "a", "speed": "fast"}, f"{TYPED}: option speed='fast': allowed a number (deg/s)"),
        ({"file": "a", "speed": "inf"}, f"{TYPED}: option speed='inf': allowed a number (deg/s)"),
        ({"file": "a", "loud": "maybe"}, f"{TYPED}: option loud='maybe': allowed true or false"),
        ({}, f"{TYPED} needs --option file=VALUE: a script"),
    ],
)
def test_declared_options_refuse_what_they_do_not_take(given, message):
    profile = load_profile("H1")
    with FakeHand(profile) as hand:
        ctx = _ctx(None, profile, hand, [])
        ctx.options = dict(given)
        mod = Typed([])
        with pytest.raises(HandctlError) as err:
            run_modality(mod, ctx)
    assert str(err.value).startswith(message), err.value
    assert mod.seen == []  # refused before the modality started


def test_a_modality_declaring_nothing_gets_its_options_unchecked():
    assert resolve_options(Script, {"anything": "1", "source": print}) == {
        "anything": "1",
        "source": print,
    }


def test_a_stop_that_fails_after_a_failed_start_does_not_hide_the_start_failure():
    """stop() runs however the session ends; one written for a session that started (it
    closes what start() would have opened) raised AttributeError over start()'s own error,
    and the line named the wrong failure."""
    profile = load_profile("H1")

    class HalfStarted(Script):
        def start(self, ctx: ModalityContext) -> None:
            super().start(ctx)
            raise HandctlError("no glove on /dev/ttyUSB0")

        def stop(self) -> None:
            self.port.close()  # type: ignore[attr-defined]  # never opened

    with FakeHand(profile) as hand, pytest.raises(HandctlError) as err:
        run_modality(HalfStarted([]), _ctx(None, profile, hand, []))
    assert str(err.value) == "no glove on /dev/ttyUSB0"

    class BadStop(Script):
        def stop(self) -> None:
            raise AttributeError("'BadStop' object has no attribute 'port'")

    # After a session that went well, a failing stop() is reported, naming the modality.
    with FakeHand(profile) as hand, pytest.raises(HandctlError) as err:
        run_modality(BadStop([]), _ctx(None, profile, hand, []))
    assert str(err.value).startswith("modality 'script' failed: AttributeError: ")


class Interrupting(Script):
    """Asks for one grasp, then says "stop" ``after`` control ticks into it (or raises)."""

    def __init__(self, after: int, angles: dict[str, float], fail: bool = False) -> None:
        super().__init__([[GraspRequest("C22", 2.5, angles=angles)]])
        self.after, self.fail, self.ticks = after, fail, 0

    def interrupt(self, reading: HandReading) -> bool:
        self.ticks += 1
        if self.fail:
            raise RuntimeError("microphone unplugged")
        return self.ticks >= self.after


def test_interrupt_stops_a_grasp_the_modality_asked_for_where_it_is():
    profile = load_profile("H1")
    angles = {m.name: m.max_deg for m in profile.motors}
    with FakeHand(profile, contact_deg={"I": 60.0}) as hand:
        mod = Interrupting(10, angles)
        report = run_modality(mod, _ctx(None, profile, hand, []), max_periods=50)
        (result,) = report.grasps
        assert mod.ticks == 10  # asked once per tick until it said stop
        assert result.error is not None and result.error.startswith("stopped at")
        assert result.hold is None and not result.success
        held = {n: r.command_deg for n, r in hand.last_reading.motors.items()}
        # Part-way: the thumb began to close, the rest of the way was not carried out.
        assert any(held[m.name] > m.rest_deg for m in profile.motors)
        assert all(held[m.name] < m.max_deg for m in profile.motors)
        for _ in range(20):  # and it stays there: nothing left ramping
            hand.step()
        assert {n: r.command_deg for n, r in hand.last_reading.motors.items()} == held

        # The default interrupt() never stops one: the same grasp runs to its end.
        report = run_modality(
            Script([[GraspRequest("C22", 2.5, angles=angles)]]),
            _ctx(None, profile, hand, []),
            max_periods=50,
        )
        assert report.grasps[0].error is None


def test_an_interrupt_that_raises_ends_the_session_naming_the_modality():
    profile = load_profile("H1")
    failed = r"modality 'script'.* failed: .*microphone unplugged"
    with FakeHand(profile) as hand, pytest.raises(HandctlError, match=failed):
        run_modality(Interrupting(1, {"I": 40.0}, fail=True), _ctx(None, profile, hand, []))


def test_a_grasp_request_naming_no_active_finger_is_not_given_the_default_ones():
    """``active=()`` (the plugin expects no finger to touch) was taken as None, the default
    chosen by each target's margin past open, so the torque stage closed those fingers."""
    profile = load_profile("H1")
    angles = {m.name: m.rest_deg + 40.0 for m in profile.motors}
    results = {}
    for active in (None, (), ("I",)):
        with FakeHand(profile) as hand:
            report = run_modality(
                Script([[GraspRequest("C22", 2.5, angles=angles, active=active)]]),
                _ctx(None, profile, hand, []),
                max_periods=50,
            )
        results[active] = sorted(report.grasps[0].plan.active)
    assert results[None] == sorted(profile.motor_names)  # every target is past the margin
    assert results[()] == []
    assert results[("I",)] == ["I"]
