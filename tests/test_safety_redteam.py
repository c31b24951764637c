"""What a user can write that switches the safety layer off without a word, and is refused.

The guard (``handctl/hardware/safety.py``) sees a sensed motor only through its current
calibration: volts to amps for the stall release, amps to torque for the cut-off. A profile
or calibration file whose gains make a stalled finger read as idle loaded, and the finger
then closed to its limit at full servo force on the simulated and the serial hand alike.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from handctl.calibration.model import Calibration, CurrentCal, load_calibration
from handctl.errors import CommandError
from handctl.hardware.base import HandReading, MotorReading
from handctl.hardware.safety import SafetyGuard
from handctl.profile import load_profile
from handctl.units import lbin_to_nm
from tests.cli import run

H2 = load_profile("H2")

BLIND_PROFILES = {
    # A sensitivity typed x100: every current reads a hundredth, a stall reads 0.02 A.
    "sensitivity": (
        "[sensors.acs712.calibration]\nsensitivity_v_per_a = 18.5\n",
        "sensitivity_v_per_a 18.5 is 100 times the ACS712ELCTR-05B's 0.185 V/A; "
        "allowed 0.7 to 1.4 times",
    ),
    # A torque constant typed /100: a stalled servo reads 0.1 lb-in, never the cut-off.
    "torque constant": (
        "[sensors.acs712.calibration]\ntorque_lbin_per_a = 0.053\n",
        "read its servo at stall (2.5 A) as 0.0954 lb-in, below safety.torque_cutoff_lbin 6",
    ),
    # A zero near the supply: the ADC tops out at 0.54 A, below a stall's 2.25 A.
    "zero": (
        "[sensors.acs712.calibration]\nzero_v = 4.9\n",
        "zero_v 4.9 reads at most 0.54 A at the ADC's 5 V, below the 2.25 A",
    ),
    # A cut-off above what an MG996R can exert (9.5 lb-in): a limit that never limits.
    "cut-off": (
        "[safety]\ntorque_cutoff_lbin = 50.0\n",
        "as 9.54 lb-in, below safety.torque_cutoff_lbin 50, so the cut-off could never act",
    ),
}


@pytest.mark.parametrize("case", sorted(BLIND_PROFILES))
def test_a_profile_whose_sensing_cannot_see_a_stall_is_refused(tmp_path: Path, case: str) -> None:
    table, expected = BLIND_PROFILES[case]
    path = tmp_path / "blind.toml"
    path.write_text(f'extends = "H2"\nname = "blind"\ndescription = "{case}"\n{table}')
    r = run("profile", "validate", str(path))
    assert r.returncode == 2, r.stdout
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, r.stderr
    assert lines[0].startswith("handctl: error: "), lines[0]
    assert "motor I: sensor acs712's calibration: " in lines[0], lines[0]
    assert expected in lines[0], lines[0]


def test_a_cut_off_the_servos_can_reach_is_the_profiles_own_choice(tmp_path: Path) -> None:
    # 9 lb-in is high (H2's is 6), but a stalled MG996R reads 9.54: the cut-off still acts.
    path = tmp_path / "firm.toml"
    path.write_text(
        'extends = "H2"\nname = "firm"\ndescription = "a firm H2"\n'
        "[safety]\ntorque_cutoff_lbin = 9.0\n"
    )
    r = run("profile", "validate", str(path))
    assert r.returncode == 0, r.stderr
    assert load_profile(path).safety.torque_cutoff_lbin == 9.0


def _calibration_file(tmp_path: Path, motor: str, cal: CurrentCal) -> Path:
    c = Calibration.blank(H2, "blind")
    c.current[motor] = cal
    return c.save(tmp_path / "blind.json")


BLIND_CALIBRATIONS = {
    "sensitivity": (CurrentCal(2.5, 18.5, 0.7, 5.3), "sensitivity_v_per_a 18.5 is 100 times"),
    "torque constant": (CurrentCal(2.5, 0.185, 0.7, 0.053), "as 0.0954 lb-in, below"),
    "no-load": (CurrentCal(2.5, 0.185, 2.4, 5.3), "no_load_current_a 2.4 and"),
    "zero": (CurrentCal(4.9, 0.185, 0.7, 5.3), "zero_v 4.9 reads at most 0.54 A"),
}


@pytest.mark.parametrize("case", sorted(BLIND_CALIBRATIONS))
def test_a_calibration_file_that_blinds_the_guard_is_refused_at_load(
    tmp_path: Path, case: str
) -> None:
    cal, expected = BLIND_CALIBRATIONS[case]
    path = _calibration_file(tmp_path, "M", cal)
    # Refused before the port is opened: the grasp never starts on a hand it cannot protect.
    r = run(
        "grasp", "--hand", "H2", "--object", "C22", "--height", "2.5",
        "--backend", "serial", "--port", str(tmp_path / "no-such-port"),
        "--calibration", str(path), "--angles", "M=105", "--controller", "open-loop",
    )  # fmt: skip
    assert r.returncode == 2, r.stdout
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, r.stderr
    assert lines[0].startswith(f"handctl: error: {path}: current.M: "), lines[0]
    assert expected in lines[0], lines[0]
    assert "no-such-port" not in lines[0]


def test_a_measured_calibration_off_the_datasheet_still_loads(tmp_path: Path) -> None:
    # What calibrate current writes for a real part: its gain a few percent off, zero drifted.
    path = _calibration_file(tmp_path, "I", CurrentCal(2.46, 0.2, 0.74, 5.3))
    assert load_calibration(path, H2).current["I"].sensitivity_v_per_a == 0.2
    data = json.loads(path.read_text())
    assert data["current"]["I"]["zero_v"] == 2.46


@pytest.mark.parametrize("bad", [math.nan, math.inf])
def test_a_reading_with_a_non_finite_torque_is_not_closed(bad: float) -> None:
    # NaN compares false with the cut-off and the stall current: a backend that reported it
    # (a sensor read divided by zero) let a sensed finger close as if unloaded.
    g = SafetyGuard(H2)
    g.reset()
    motors = {
        m.name: MotorReading(m.rest_deg, bad, bad) if m.sensor else MotorReading(m.rest_deg)
        for m in H2.motors
    }
    with pytest.raises(CommandError, match=r"motor I: its reading has no finite torque"):
        g.filter({"I": 20.0}, HandReading(0.0, motors))
    assert g.commands["I"] == H2.motor("I").rest_deg
    # An unsensed motor closes as before.
    t1 = H2.motor("T1").rest_deg + 10.0
    assert g.filter({"T1": t1}, HandReading(0.02, motors)) == {"T1": t1}
    assert g.cutoff_nm == pytest.approx(lbin_to_nm(6.0))


@pytest.mark.parametrize("value", ["nan", "abc", "-3"])
def test_a_sim_zero_drift_that_is_not_a_drift_is_one_line(value: str) -> None:
    # nan went into every torque reading (the cut-off compares false with it), abc was a
    # ValueError traceback, and -3 V put every sensor below the ADC's 0 V.
    r = run(
        "grasp", "--hand", "H2", "--object", "C22", "--height", "2.5",
        "--angles", "I=105", "--backend-option", f"zero_drift_v={value}",
    )  # fmt: skip
    assert r.returncode == 2, r.stdout
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert lines == [
        f"handctl: error: backend option zero_drift_v={value}: allowed a number of volts, "
        "-2.5..2.5 (the offset of every current sensor's zero)"
    ], r.stderr


@pytest.mark.parametrize(
    ("backend", "option", "allowed"),
    [
        (("--backend", "sim"), "zero_drift=0.05", "zero_drift_v"),
        (("--backend", "serial", "--port", "loop://"), "reply_timout_ms=80",
         "pace, crc, reply_timeout_ms"),
    ],
)  # fmt: skip
def test_a_misspelt_backend_option_is_refused_not_ignored(
    backend: tuple[str, ...], option: str, allowed: str
) -> None:
    # zero_drift=0.05 ran the robustness case undrifted, reply_timout_ms the default
    # deadline, both without a word: a user believed the grasp had the setting.
    r = run("grasp", "--hand", "H2", "--object", "C22", "--angles", "I=40", *backend,
            "--backend-option", option)  # fmt: skip
    assert r.returncode == 2, r.stdout
    key = option.split("=")[0]
    assert [ln for ln in r.stderr.splitlines() if ln.strip()] == [
        f"handctl: error: backend option {key!r}: backend {backend[1]!r} does not take it; "
        f"allowed: {allowed}"
    ], r.stderr


def test_a_safety_table_whose_stall_release_and_step_limit_never_act_is_warned_of(
    tmp_path: Path,
) -> None:
    # The user's own choice (loads, runs), but a slip of 25 for 0.25 s would leave a
    # stalled servo powered for the whole grasp: profile validate says so.
    path = tmp_path / "lax.toml"
    path.write_text(
        'extends = "H2"\nname = "lax"\ndescription = "lax safety"\n'
        "[safety]\nstall_release_s = 60.0\nmax_step_deg = 180.0\n"
    )
    r = run("profile", "validate", str(path), "--json")
    assert r.returncode == 0, r.stderr
    warnings = json.loads(r.stdout)["warnings"]
    assert warnings == [
        "safety: stall_release_s 60 is at least the 60 s a grasp may last: a stalled servo "
        "would stay powered for the whole grasp (H1 and H2 use 0.25 s)",
        "safety: max_step_deg 180 is at least the widest motor range (105 deg): one command "
        "can swing any motor end to end (H1 and H2 use 30)",
    ], warnings


def test_grasp_on_refuses_a_hand_guarded_by_another_profile() -> None:
    """A script's grasp_on(hand, profile, ...) took any open hand: one made from a copy of
    the profile with a wider index range grasped under that guard, not the profile's."""
    from handctl.errors import HandctlError
    from handctl.objects import resolve_object
    from handctl.session import grasp_on
    from tests.fakes import FakeHand

    h2 = load_profile("H2")
    motors = [m.model_copy(update={"max_deg": 170.0}) if m.name == "I" else m for m in h2.motors]
    hand = FakeHand(h2.model_copy(update={"motors": motors}))
    hand.open()
    try:
        with pytest.raises(HandctlError, match="does not guard its motors with hand H2's"):
            grasp_on(hand, h2, resolve_object("C22"), 2.5, targets={"I": 60.0}, controller="event")
    finally:
        hand.close()


@pytest.mark.parametrize("current", [None, math.nan, math.inf])
def test_a_reading_with_torque_but_no_finite_current_is_not_closed(
    current: float | None,
) -> None:
    """The stall release reads the current: a sensed motor reported with a torque but no
    current (None, or NaN, which compares false with the stall current) was closed as
    usual, and its stall was never seen however long it pressed."""
    g = SafetyGuard(H2)
    g.reset()
    motors = {
        m.name: MotorReading(m.rest_deg, current, 0.0) if m.sensor else MotorReading(m.rest_deg)
        for m in H2.motors
    }
    with pytest.raises(CommandError, match=r"motor I: its reading has no finite current"):
        g.filter({"I": 20.0}, HandReading(0.0, motors))
    assert g.commands["I"] == H2.motor("I").rest_deg
    # Opening it, and closing an unsensed motor, go on as before.
    assert g.filter({"I": H2.motor("I").rest_deg}, HandReading(0.02, motors))
    t1 = H2.motor("T1").rest_deg + 10.0
    assert g.filter({"T1": t1}, HandReading(0.04, motors)) == {"T1": t1}
