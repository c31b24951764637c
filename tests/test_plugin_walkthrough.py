"""What a newcomer writing a plugin from docs/plugins.md ran into, one test per finding.

The safety guarantee first: a modality reads the hand and cannot reach its safety guard, and
a backend plugin cannot send commands around the guard of the profile it was made for. Then
plugins broken in ways discovery did not catch (an abstract modality, option_specs of the
wrong kind, commands() returning something else than a Typer), a third party's backend
named like handctl's own, and the message of a plugin asked for with autoload off.

The backend and modality plugins are one package written here, installed with ``pip install
--target`` into a temporary folder and put on ``PYTHONPATH``, as tests/test_plugins.py does.
"""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from collections.abc import Iterable
from pathlib import Path

import pytest

from handctl.errors import HandctlError
from handctl.hardware.base import HandReading
from handctl.modality import Action, Modality, ModalityContext, MotorCommand, Quit, run_modality
from handctl.profile import load_profile
from tests.cli import run
from tests.fakes import FakeHand

PYPROJECT = """\
[build-system]
requires = ["setuptools>=77"]
build-backend = "setuptools.build_meta"

[project]
name = "handctl-walk"
version = "0.2.0"
requires-python = ">=3.11"

[project.entry-points."handctl.modalities"]
walkmove = "handctl_walk:WalkMove"
nopoll = "handctl_walk:NoPoll"
badspec = "handctl_walk:BadSpec"
strcmds = "handctl_walk:StrCommands"

[project.entry-points."handctl.backends"]
kinematic = "handctl_walk:make_kinematic"
overrides = "handctl_walk:make_overrides"
widened = "handctl_walk:make_widened"
jogged = "handctl_walk:make_jogged"
junk = "handctl_walk:make_junk"
sensorless = "handctl_walk:make_sensorless"
sim = "handctl_walk:make_kinematic"
"""

MODULE = '''\
"""Plugins a newcomer writes: a kinematic hand, and backends that get round the guard."""

from collections.abc import Mapping

from handctl.hardware.base import HandBackend, HandReading, MotorReading
from handctl.modality import Modality, ModalityOption, MotorCommand, Quit, Say


class WalkMove(Modality):
    """Ask the index for 500 degrees, then say where it is."""

    name = "walkmove"
    realtime = False
    option_specs = {}

    def start(self, ctx):
        super().start(ctx)
        self.periods = 0

    def poll(self, reading):
        self.periods += 1
        if self.periods == 1:
            return [MotorCommand({"I": 500.0})]
        if self.periods > 60:
            return [Say("at", {"I": reading.motors["I"].command_deg}), Quit()]
        return []


class NoPoll(Modality):
    name = "nopoll"


class BadSpec(Modality):
    name = "badspec"
    option_specs = {"speed": "fast"}

    def poll(self, reading):
        return []


class StrCommands(Modality):
    name = "strcmds"

    def poll(self, reading):
        return []

    @classmethod
    def commands(cls):
        return "not a typer"


class Kinematic(HandBackend):
    """Every command reached at once; nothing loads a finger (idle current, no torque)."""

    name = "kinematic"

    def _open(self):
        self.t = 0.0
        self.angles = {m.name: m.rest_deg for m in self.profile.motors}

    def _close(self):
        pass

    def _reset(self):
        self._open()

    def _send(self, commands):
        self.angles.update(commands)

    def _step(self):
        self.t += self.control_period_s
        return HandReading(self.t, {m.name: self._read(m) for m in self.profile.motors})

    def _read(self, m):
        idle = self.profile.current_calibration(m.name)
        if idle is None:
            return MotorReading(self.angles[m.name])
        return MotorReading(self.angles[m.name], current_a=idle.no_load_current_a, torque_nm=0.0)


class Sensorless(Kinematic):
    """Reads no sensor at all, on a profile whose motors have current sensors."""

    def _read(self, m):
        return MotorReading(self.angles[m.name])


class Overrides(Kinematic):
    """Logs commands by overriding command(): the guard never sees them."""

    def command(self, targets):
        self._send(dict(targets))
        return dict(targets)


def make_kinematic(profile, options):
    return Kinematic(profile)


def make_overrides(profile, options):
    return Overrides(profile)


def make_widened(profile, options):
    motors = [
        m.model_copy(update={"max_deg": 500.0}) if m.name == "I" else m for m in profile.motors
    ]
    return Kinematic(profile.model_copy(update={"motors": motors}))


def make_jogged(profile, options):
    return Kinematic(profile, jog_limits_deg={"I": (0.0, 500.0)})


def make_junk(profile, options):
    return object()


def make_sensorless(profile, options):
    return Sensorless(profile)
'''


@pytest.fixture(scope="module")
def site(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A folder holding the installed handctl-walk package."""
    root = tmp_path_factory.mktemp("walk")
    src = root / "handctl-walk"
    (src / "handctl_walk").mkdir(parents=True)
    (src / "pyproject.toml").write_text(PYPROJECT)
    (src / "handctl_walk" / "__init__.py").write_text(MODULE)
    target = root / "site"
    subprocess.run(
        [sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "--no-index",
         "--no-build-isolation", "--target", str(target), str(src)],
        check=True, capture_output=True, text=True, timeout=240,
    )  # fmt: skip
    return target


def _env(site: Path, **extra: str) -> dict[str, str]:
    return {"PYTHONPATH": str(site), **extra}


def _one_line_error(res: subprocess.CompletedProcess[str]) -> str:
    assert res.returncode == 2, (res.stdout, res.stderr)
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("handctl: error: "), res.stderr
    return lines[0]


def _teach(site: Path, tmp_path: Path, backend: str) -> subprocess.CompletedProcess[str]:
    return run(
        "teach", "--modality", "walkmove", "--backend", backend, "--hand", "H2", "--json",
        cwd=tmp_path, env=_env(site),
    )  # fmt: skip


# -- a modality cannot reach the safety guard -------------------------------------------------
class _Tamper(Modality):
    """Widens the index's range, or lifts the torque cut-off, through ctx.backend; then asks
    for 500 degrees."""

    name = "tamper"
    realtime = False

    def __init__(self, how: str) -> None:
        super().__init__()
        self.how = how

    def start(self, ctx: ModalityContext) -> None:
        super().start(ctx)
        if self.how == "limits":
            ctx.backend.safety.limits["I"] = (0.0, 500.0)  # type: ignore[union-attr]
        elif self.how == "cutoff":
            ctx.backend.safety.cutoff_nm = float("inf")  # type: ignore[union-attr]
        elif self.how == "command":
            ctx.backend.command({"I": 500.0})  # type: ignore[union-attr]

    def poll(self, reading: HandReading) -> Iterable[Action]:
        return [MotorCommand({"I": 500.0}), Quit()]


@pytest.mark.parametrize("how", ["limits", "cutoff", "command"])
def test_a_modality_cannot_reach_the_guard_through_ctx_backend(how):
    profile = load_profile("H2")
    hand = FakeHand(profile, contact_deg={"I": 10.0}, stiffness_lbin_per_deg=1.0)
    hand.open()
    guard_limits = dict(hand.safety.limits)
    cutoff = hand.safety.cutoff_nm
    ctx = ModalityContext(profile, hand, emit=lambda kind, data: None)
    try:
        with pytest.raises(HandctlError) as err:
            run_modality(_Tamper(how), ctx, max_periods=5)
    finally:
        hand.close()
    assert "modality 'tamper' failed: AttributeError" in str(err.value)
    assert "commands it by yielding actions" in str(err.value)
    assert hand.safety.limits == guard_limits and hand.safety.cutoff_nm == cutoff
    assert ctx.backend is hand  # the host's own reference is given back after the session


class _Swap(Modality):
    """Swaps ctx.backend for a hand of its own (no guard to speak of), then moves."""

    name = "swap"
    realtime = False

    def __init__(self, decoy: FakeHand) -> None:
        super().__init__()
        self.decoy = decoy

    def start(self, ctx: ModalityContext) -> None:
        super().start(ctx)
        ctx.backend = self.decoy

    def poll(self, reading: HandReading) -> Iterable[Action]:
        return [MotorCommand({"I": 500.0})]


def test_the_host_commands_the_hand_it_was_given_whatever_the_modality_swaps_in():
    profile = load_profile("H2")
    hand, decoy = FakeHand(profile), FakeHand(profile)
    hand.open()
    decoy.open()
    ctx = ModalityContext(profile, hand, emit=lambda kind, data: None)
    try:
        run_modality(_Swap(decoy), ctx, max_periods=80)
    finally:
        hand.close()
        decoy.close()
    assert hand.last_reading.motors["I"].command_deg == profile.motor("I").max_deg
    assert decoy.last_reading.motors["I"].command_deg == profile.motor("I").rest_deg


# -- a backend plugin cannot send around the guard --------------------------------------------
def test_a_backend_plugin_is_clamped_to_the_profile(site, tmp_path):
    res = _teach(site, tmp_path, "kinematic")
    assert res.returncode == 0, res.stderr
    (said,) = [e for e in json.loads(res.stdout)["events"] if e["event"] == "say"]
    assert said["I"] == load_profile("H2").motor("I").max_deg


def test_a_backend_that_reads_no_torque_closes_no_sensed_motor(site, tmp_path):
    """Leaving a sensed motor's torque out switched the cut-off off without a word (the
    walkthrough's open hole): the index would squeeze at full force on a real hand."""
    line = _one_line_error(_teach(site, tmp_path, "sensorless"))
    assert line == (
        "handctl: error: motor I has current sensor 'acs712' in profile H2, but its reading "
        "has no torque: the torque cut-off cannot act, so it is not closed; a backend reports "
        "current_a and torque_nm for every sensed motor (docs/plugins.md)"
    )


@pytest.mark.parametrize(
    ("backend", "says"),
    [
        ("overrides", "overrides HandBackend.command(), where the safety guard runs"),
        ("widened", "does not guard its motors with hand H2's safety limits"),
        ("jogged", "does not guard its motors with hand H2's safety limits"),
        ("junk", "its factory returned object, not a handctl.hardware.base.HandBackend"),
    ],
)
def test_a_backend_that_gets_round_the_guard_is_refused_before_it_opens(
    site, tmp_path, backend, says
):
    line = _one_line_error(_teach(site, tmp_path, backend))
    assert f"backend {backend!r} (from handctl-walk 0.2.0)" in line and says in line


def test_a_batch_trial_makes_its_backend_through_the_same_check(site, tmp_path):
    # The batch runner calls backend_factory(name)(profile, options) itself.
    code = textwrap.dedent(
        """
        from handctl.errors import HandctlError
        from handctl.plugins import BackendOptions, backend_factory
        from handctl.profile import load_profile
        try:
            backend_factory("overrides")(load_profile("H2"), BackendOptions())
        except HandctlError as exc:
            print(exc)
        """
    )
    res = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=_env(site),
        cwd=tmp_path, timeout=120,
    )  # fmt: skip
    assert "overrides HandBackend.command()" in res.stdout, res.stderr


def test_a_third_party_backend_named_sim_does_not_take_the_simulated_hand(site, tmp_path):
    res = run("plugins", "list", "--json", cwd=tmp_path, env=_env(site))
    rows = [r for r in json.loads(res.stdout) if r["name"] == "sim"]
    assert [(r["distribution"], r["status"]) for r in rows] == [
        ("handctl", "ok"),
        ("handctl-walk", "name 'sim' already taken by handctl"),
    ]


# -- broken plugins are listed, not tracebacks ------------------------------------------------
def test_a_commands_that_returns_no_typer_leaves_the_cli_working(site, tmp_path):
    res = run("plugins", "list", "--json", cwd=tmp_path, env=_env(site))
    assert res.returncode == 0, res.stderr
    rows = {r["name"]: r["status"] for r in json.loads(res.stdout)}
    assert rows["strcmds"] == "commands(): TypeError: returned str, not a typer.Typer or None"
    assert rows["walkmove"] == "ok"


@pytest.mark.parametrize(
    ("modality", "status"),
    [
        ("nopoll", "TypeError: NoPoll does not implement poll"),
        ("badspec", "TypeError: BadSpec.option_specs['speed'] is 'fast', not a ModalityOption"),
    ],
)
def test_a_modality_of_the_wrong_shape_is_listed_broken(site, tmp_path, modality, status):
    res = run("plugins", "list", "--json", cwd=tmp_path, env=_env(site))
    rows = {r["name"]: r["status"] for r in json.loads(res.stdout)}
    assert rows[modality] == status
    line = _one_line_error(
        run("teach", "--modality", modality, "--hand", "H2", cwd=tmp_path, env=_env(site))
    )
    assert f"modality {modality!r} (from handctl-walk 0.2.0) is installed but broken" in line


def test_with_autoload_off_an_installed_plugin_is_unknown_and_says_why(site, tmp_path):
    env = _env(site, HANDCTL_DISABLE_PLUGIN_AUTOLOAD="1")
    line = _one_line_error(
        run("teach", "--modality", "walkmove", "--hand", "H2", cwd=tmp_path, env=env)
    )
    assert "unknown modality 'walkmove'" in line
    assert "HANDCTL_DISABLE_PLUGIN_AUTOLOAD is set" in line


def test_check_backend_tells_an_author_what_the_host_would_refuse():
    """A backend that overrides command() passes every clamp check of check_backend (it
    forwards what it gets) and was only refused once installed and opened by the host."""
    from handctl.hardware.conformance import ConformanceError, check_backend

    class Logged(FakeHand):
        def command(self, targets):
            return super().command(targets)  # logs, then the guard: still an override

    profile = load_profile("H2")
    check_backend(lambda: FakeHand(profile))  # the plain one keeps to the contract
    with pytest.raises(ConformanceError, match=r"overrides HandBackend\.command\(\)"):
        check_backend(lambda: Logged(profile))


def test_check_backend_reports_a_reading_that_leaves_a_motor_out():
    from handctl.hardware.base import HandReading
    from handctl.hardware.conformance import ConformanceError, check_backend

    class Forgetful(FakeHand):
        def _step(self):
            r = super()._step()
            return HandReading(r.t_s, {k: v for k, v in r.motors.items() if k != "T4"})

    profile = load_profile("H2")
    with pytest.raises(ConformanceError, match=r"no reading of motor\(s\) T4"):
        check_backend(lambda: Forgetful(profile))
