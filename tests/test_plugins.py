"""The plugin API as a plugin author meets it: packages installed with pip, then the CLI.

The two packages in tests/plugin_pkgs/ are copied to a temporary folder, built and installed
with ``pip install --target`` (never into the virtualenv) and put on ``PYTHONPATH`` of the
``handctl`` processes the tests run, exactly as a user's installed plugin would be found:
through its distribution's entry points.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from handctl.profile import load_profile
from tests.cli import run

PKGS = Path(__file__).parent / "plugin_pkgs"
GUIDE = Path(__file__).parent.parent / "docs" / "plugins.md"
KEYS = ["name", "kind", "distribution", "version", "status"]


def guide_files() -> dict[str, str]:
    """The files of the example package in docs/plugins.md: a line naming the file in
    backquotes and a colon, then its fenced block."""
    pattern = re.compile(r"^`(handctl-poses/[^`]+)`:\n\n```\w*\n(.*?)^```", re.M | re.S)
    files = dict(pattern.findall(GUIDE.read_text()))
    assert set(files) == {
        "handctl-poses/pyproject.toml",
        "handctl-poses/handctl_poses/__init__.py",
        "handctl-poses/handctl_poses/recorder.py",
    }
    return files


def guide_block(marker: str, lang: str = "python") -> str:
    """The guide's fenced ``lang`` block that contains ``marker``."""
    blocks = re.findall(rf"^```{lang}\n(.*?)^```", GUIDE.read_text(), re.M | re.S)
    (block,) = [b for b in blocks if marker in b]
    return block


@pytest.fixture(scope="module")
def site(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A folder holding the installed test plugins (handctl-probe, handctl-broken)."""
    root = tmp_path_factory.mktemp("plugins")
    src = root / "src"
    # Build from a copy: setuptools leaves build/ and egg-info/ next to the sources.
    shutil.copytree(PKGS, src, ignore=shutil.ignore_patterns("*.egg-info", "build"))
    for rel, text in guide_files().items():  # the authoring guide's example package
        (src / rel).parent.mkdir(parents=True, exist_ok=True)
        (src / rel).write_text(text)
    target = root / "site"
    subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "install",
            "--quiet",
            "--no-deps",
            "--no-index",
            "--no-build-isolation",
            "--target",
            str(target),
            str(src / "handctl-probe"),
            str(src / "handctl-broken"),
            str(src / "handctl-poses"),
        ],
        check=True,
        capture_output=True,
        text=True,
        timeout=240,
    )
    assert (target / "handctl_probe-0.3.1.dist-info" / "entry_points.txt").is_file()
    return target


PROBE = "modality 'probe' (from handctl-probe 0.3.1)"
POSES = "modality 'poses' (from handctl-poses 0.1.0)"


def _env(site: Path, **extra: str) -> dict[str, str]:
    return {"PYTHONPATH": str(site), **extra}


def _listed(site: Path, tmp_path: Path, **extra: str) -> dict[tuple[str, str], dict[str, Any]]:
    res = run("plugins", "list", "--json", cwd=tmp_path, env=_env(site, **extra))
    assert res.returncode == 0, res.stderr
    rows = json.loads(res.stdout)
    assert all(list(r) == KEYS for r in rows)  # stable keys, in this order
    return {(r["kind"], r["name"]): r for r in rows}


def _one_line_error(res: subprocess.CompletedProcess[str]) -> str:
    assert res.returncode == 2, (res.stdout, res.stderr)
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("handctl: error: "), res.stderr
    assert "Traceback" not in res.stderr
    return lines[0]


def test_installed_plugins_are_listed_with_distribution_and_version(site, tmp_path):
    rows = _listed(site, tmp_path)
    assert rows["modality", "probe"] == {
        "name": "probe",
        "kind": "modality",
        "distribution": "handctl-probe",
        "version": "0.3.1",
        "status": "ok",
    }
    assert rows["backend", "dryrun"]["distribution"] == "handctl-probe"
    assert rows["backend", "dryrun"]["status"] == "ok"
    # handctl's own backend is found the same way, from handctl's own entry points.
    assert rows["backend", "sim"]["distribution"] == "handctl"
    assert rows["backend", "sim"]["status"] == "ok"
    # The first-party keyboard plugin is a separate distribution, like any third party's.
    assert rows["modality", "keyboard"]["distribution"] == "handctl-keyboard"


def test_broken_plugins_are_listed_with_their_error_and_skipped(site, tmp_path):
    rows = _listed(site, tmp_path)
    crashy = rows["modality", "crashy"]["status"]
    assert crashy.startswith("ModuleNotFoundError") and "handctl_no_such_dependency" in crashy
    assert "not a handctl.modality.Modality subclass" in rows["modality", "notamodality"]["status"]
    assert "not callable" in rows["backend", "badbackend"]["status"]
    assert rows["modality", "badcmds"]["status"].startswith("commands(): RuntimeError")
    assert rows["modality", "exits"]["status"] == "SystemExit: 3"
    assert all(rows[k]["distribution"] == "handctl-broken" for k in rows if "bad" in k[1])

    # The CLI still works around them, and the working plugin's commands are mounted.
    res = run("objects", "list", "--json", cwd=tmp_path, env=_env(site))
    assert res.returncode == 0 and json.loads(res.stdout)
    hello = run("probe", "hello", "--name", "Ada", cwd=tmp_path, env=_env(site))
    assert hello.returncode == 0, hello.stderr
    assert hello.stdout.strip() == "probe says hello to Ada"

    # Asking for a broken one is a one-line error naming the problem and what works.
    line = _one_line_error(
        run("teach", "--modality", "crashy", "--hand", "H1", cwd=tmp_path, env=_env(site))
    )
    assert line.startswith(  # named as every plugin message names it (it said "modality 'x'")
        "handctl: error: modality 'crashy' (from handctl-broken 0.0.1) is installed but broken"
    )
    assert "ModuleNotFoundError" in line and "probe" in line
    line = _one_line_error(
        run("teach", "--modality", "probe", "--backend", "badbackend", cwd=tmp_path, env=_env(site))
    )
    assert "backend 'badbackend'" in line and "sim" in line
    assert run("badcmds", "--help", cwd=tmp_path, env=_env(site)).returncode == 2  # not mounted


def test_a_plugin_backend_that_fails_to_open_is_one_line_naming_it(site, tmp_path):
    """A plugin backend's open() raising FileNotFoundError (a device, a record file) was a
    traceback through handctl's own frames; it is one line naming the backend and its
    distribution, with the plugin's error, and nothing is written."""
    # teach, and grasp likewise (it opened the backend without open_backend)
    for command in (["teach", "--modality", "probe"], ["grasp", "--object", "C22"]):
        proc = run(
            *command, "--hand", "H2", "--backend", "badopen", "--json",
            cwd=tmp_path, env=_env(site),
        )  # fmt: skip
        line = _one_line_error(proc)
        assert "backend 'badopen' (from handctl-broken 0.0.1) failed to open" in line, line
        assert "FileNotFoundError" in line and "/dev/no-such-hand" in line, line
        assert proc.stdout == ""
        assert not (tmp_path / "data").exists()


def test_a_plugin_command_that_raises_is_one_line_naming_the_plugin(site, tmp_path):
    """`handctl probe show missing.txt` raised FileNotFoundError out of the plugin's own
    command: a traceback through handctl. It is one line naming the command's plugin and
    distribution with the error; HANDCTL_DEBUG=1 still shows the plugin's traceback."""
    (tmp_path / "there.txt").write_text("hello from a file\n")
    shown = run("probe", "show", "there.txt", cwd=tmp_path, env=_env(site))
    assert shown.returncode == 0 and shown.stdout.strip() == "hello from a file", shown.stderr
    line = _one_line_error(run("probe", "show", "missing.txt", cwd=tmp_path, env=_env(site)))
    assert line.startswith(
        "handctl: error: modality 'probe' (from handctl-probe 0.3.1) failed in `handctl probe`: "
    )
    assert "FileNotFoundError" in line and "missing.txt" in line, line
    debug = run("probe", "show", "missing.txt", cwd=tmp_path, env=_env(site, HANDCTL_DEBUG="1"))
    assert "Traceback" in debug.stderr and "in show" in debug.stderr, debug.stderr


@pytest.mark.parametrize(("fail_in", "error"), [
    ("step", "RuntimeError: encoder read timed out"),
    ("send", "RuntimeError: servo bus write timed out"),
])  # fmt: skip
def test_a_plugin_backend_failing_mid_session_is_one_line_naming_the_backend(
    site, tmp_path, fail_in, error
):
    """A plugin backend whose _step (or _send) raised mid-session was reported as "modality
    'probe' failed: RuntimeError", blaming the modality; the line names the backend and its
    distribution, and HANDCTL_DEBUG=1 shows the backend's own frame."""
    args = ("teach", "--modality", "probe", "--hand", "H1", "--backend", "badstep",
            "--backend-option", f"fail_in={fail_in}", "--json")  # fmt: skip
    proc = run(*args, cwd=tmp_path, env=_env(site))
    line = _one_line_error(proc)
    assert line == (
        "handctl: error: backend 'badstep' (from handctl-broken 0.0.1) failed during the "
        f"session: {error}"
    ), line
    assert "probe" not in line and proc.stdout == ""
    debug = run(*args, cwd=tmp_path, env=_env(site, HANDCTL_DEBUG="1"))
    assert debug.returncode != 0 and f"in _{fail_in}" in debug.stderr, debug.stderr


def test_a_plugin_backend_failing_mid_grasp_is_one_line_naming_the_backend(site, tmp_path):
    """`handctl grasp --backend badstep` printed the plugin's RuntimeError as a traceback;
    it is one line naming the backend and its distribution, and nothing is written."""
    proc = run("grasp", "--hand", "H1", "--object", "C22", "--height", "2.5",
               "--backend", "badstep", "--angles", "I=40", "--hold", "0",
               "--trace", "t.png", cwd=tmp_path, env=_env(site))  # fmt: skip
    line = _one_line_error(proc)
    assert line == (
        "handctl: error: backend 'badstep' (from handctl-broken 0.0.1) failed during the "
        "grasp: RuntimeError: encoder read timed out"
    ), line
    assert not (tmp_path / "t.png").exists()


def test_grasp_snapshot_is_served_by_any_backend_with_a_snapshot_method(site, tmp_path):
    """`grasp --snapshot` was refused for every backend but sim, though a plugin backend's
    snapshot(path, *, width, height, framing) is documented as serving it: dryrun draws one
    band per motor, and the index band shows the angle the grasp commanded."""
    import matplotlib.image

    proc = run("grasp", "--hand", "H1", "--object", "C22", "--height", "2.5",
               "--backend", "dryrun", "--angles", "I=90", "--hold", "0",
               "--controller", "open-loop",  # the event one reopens a finger touching nothing
               "--snapshot", "s.png", cwd=tmp_path, env=_env(site))  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    image = matplotlib.image.imread(tmp_path / "s.png")
    assert image.shape[:2] == (600, 800)  # the documented default size, px
    motors = [m.name for m in load_profile("H1").motors]
    band = 800 // len(motors) + 1
    index = motors.index("I")
    grey = float(image[300, index * band + band // 2, 0])
    assert grey == pytest.approx(90 / 180, abs=0.02)  # I reached its 90 degrees
    assert float(image[300, motors.index("T") * band + band // 2, 0]) < 0.1  # the thumb stayed


@pytest.mark.parametrize(
    ("backend", "options", "says"),
    [
        ("oldsnap", (), "has a snapshot() that cannot be called as snapshot(path, *, width, "
         "height, framing)"),
        ("recorder", ("--backend-option", "record=c.csv"), "cannot take snapshots"),
    ],
)  # fmt: skip
def test_grasp_snapshot_on_a_backend_that_cannot_is_one_line_before_it_opens(
    site, tmp_path, backend, options, says
):
    """A snapshot(path) of the wrong shape gave a TypeError traceback after the grasp had
    run; it, and a backend with no snapshot at all, are one line naming the backend before
    it opens: no grasp, no trace, not even the recorder's command file."""
    proc = run("grasp", "--hand", "H1", "--object", "C22", "--height", "2.5",
               "--backend", backend, *options, "--angles", "I=40", "--hold", "0",
               "--trace", "t.png", "--snapshot", "s.png", cwd=tmp_path, env=_env(site))  # fmt: skip
    line = _one_line_error(proc)
    assert line.startswith(f"handctl: error: backend '{backend}' (from handctl-"), line
    assert says in line, line
    assert sorted(p.name for p in tmp_path.iterdir()) == []


def test_a_modality_failing_mid_session_is_one_line_naming_the_modality(site, tmp_path):
    """The other way round: the modality's poll raising on a plugin backend names the
    modality, not the backend."""
    proc = run("teach", "--modality", "badpoll", "--hand", "H1", "--backend", "dryrun",
               cwd=tmp_path, env=_env(site))  # fmt: skip
    line = _one_line_error(proc)
    assert line == (
        "handctl: error: modality 'badpoll' (from handctl-broken 0.0.1) failed: "
        "KeyError: 'no-such-key'"
    ), line


def test_what_a_plugin_backend_cannot_do_names_it_as_its_failures_do(site, tmp_path):
    """'backend dryrun cannot teach by itself': named neither as its failures nor as its
    options are ('backend 'x' (from DIST VERSION)')."""
    proc = run("teach", "--auto", "--hand", "H1", "--backend", "dryrun", "--object", "C22",
               "--height", "1.5", cwd=tmp_path, env=_env(site))  # fmt: skip
    line = _one_line_error(proc)
    assert line.startswith(
        "handctl: error: backend 'dryrun' (from handctl-probe 0.3.1) cannot teach by itself"
    ), line


def test_declared_options_are_checked_and_parsed_undeclared_pass_unchecked(site, tmp_path):
    """A modality's option_specs: an unknown key or a value its type refuses is one line
    naming it (and the allowed keys) before the hand opens; one that declares nothing gets
    every option as typed."""
    env = _env(site)
    for option, expected in (
        # Named as every message about a plugin names it (these said "probe option").
        ("degree=5", f"{PROBE}: unknown option 'degree'; allowed: motor, degrees, periods"),
        ("periods=ten", f"{PROBE}: option periods='ten': allowed a whole number (control"),
        ("degrees=nan", f"{PROBE}: option degrees='nan': allowed a number (the angle asked"),
    ):
        proc = run("teach", "--modality", "probe", "--backend", "badopen", "--option", option,
                   cwd=tmp_path, env=env)  # fmt: skip
        # badopen would fail to open: the option is refused before the hand is touched
        assert _one_line_error(proc).startswith(f"handctl: error: {expected}"), proc.stderr
    # Parsed: "1e1" periods is not a whole number; "7" is, and the probe watches 7 periods.
    data, said = _probe(site, tmp_path, "--backend", "dryrun", "--option", "periods=7",
                        "--option", "degrees=1e1")  # fmt: skip
    assert data["periods"] == 7 and said["asked"] == 10.0

    # What a user reads to find the keys: declared, undeclared, and no such plugin.
    shown = run("plugins", "show", "probe", "--json", cwd=tmp_path, env=env)
    assert shown.returncode == 0, shown.stderr
    (probe,) = json.loads(shown.stdout)
    assert probe["distribution"] == "handctl-probe" and probe["status"] == "ok"
    assert [(o["key"], o["type"], o["default"]) for o in probe["options"]] == [
        ("motor", "str", None), ("degrees", "float", 500.0), ("periods", "int", 60),
    ]  # fmt: skip
    shown = run("plugins", "show", "legacy", "--json", cwd=tmp_path, env=env)
    assert json.loads(shown.stdout)[0]["options"] is None
    line = _one_line_error(run("plugins", "show", "prob", cwd=tmp_path, env=env))
    assert (
        line.startswith("handctl: error: no plugin named 'prob'; installed: ") and "probe" in line
    )

    res = run("teach", "--modality", "legacy", "--backend", "dryrun", "--option", "anything=1",
              "--option", "taught_by=me", "--json", cwd=tmp_path, env=env)  # fmt: skip
    assert res.returncode == 0, res.stderr
    (said,) = [e for e in json.loads(res.stdout)["events"] if e["event"] == "say"]
    assert said["options"] == {"anything": "1", "taught_by": "me"}


def test_autoload_off_hides_third_party_plugins_but_keeps_handctls_own(site, tmp_path):
    rows = _listed(site, tmp_path, HANDCTL_DISABLE_PLUGIN_AUTOLOAD="1")
    assert {r["distribution"] for r in rows.values()} == {"handctl"}
    assert ("backend", "sim") in rows and ("modality", "probe") not in rows
    line = _one_line_error(
        run(
            "teach",
            "--modality",
            "probe",
            cwd=tmp_path,
            env=_env(site, HANDCTL_DISABLE_PLUGIN_AUTOLOAD="1"),
        )
    )
    assert "unknown modality 'probe'" in line
    off = run("probe", "hello", cwd=tmp_path, env=_env(site, HANDCTL_DISABLE_PLUGIN_AUTOLOAD="1"))
    assert off.returncode == 2  # its commands are not mounted either
    # "0" and empty mean on, as for pytest's switch.
    assert ("modality", "probe") in _listed(site, tmp_path, HANDCTL_DISABLE_PLUGIN_AUTOLOAD="0")


def _probe(site: Path, tmp_path: Path, *args: str) -> tuple[dict[str, Any], dict[str, Any]]:
    res = run("teach", "--modality", "probe", *args, "--json", cwd=tmp_path, env=_env(site))
    assert res.returncode == 0, res.stderr
    data = json.loads(res.stdout)
    said = [e for e in data["events"] if e["event"] == "say" and e["text"] == "probe done"]
    assert len(said) == 1
    return data, said[0]


def test_a_plugin_asking_500_degrees_gets_the_profile_limit_on_the_simulated_hand(site, tmp_path):
    data, said = _probe(
        site,
        tmp_path,
        *("--hand", "H2", "--backend", "sim", "--object", "C22", "--height", "2.5"),
        *("--option", "motor=P", "--option", "degrees=500", "--option", "periods=40"),
    )
    assert data["modality"] == "probe" and data["backend"] == "sim" and data["object"] == "C22"
    assert data["commands"] == 1 and data["periods"] == 40
    # H2's little finger closes to 105 degrees at most: the guard clamped 500 to that, and
    # the step limit (30 deg/period) took four periods to get there.
    assert said["asked"] == 500.0
    assert said["max_deg"] == pytest.approx(105.0)


def test_a_plugin_backend_runs_a_plugin_modality_through_the_same_guard(site, tmp_path):
    # The dry-run backend (from the plugin package): H2's thumb flexion T1 rests at 90 and
    # may not open past 80 degrees; asked for -500 it stops there.
    thumb = load_profile("H2").motor("T1")
    assert thumb.min_deg < thumb.rest_deg
    data, said = _probe(
        site,
        tmp_path,
        *("--hand", "H2", "--backend", "dryrun"),
        *("--option", "motor=T1", "--option", "degrees=-500", "--option", "periods=10"),
    )
    assert data["backend"] == "dryrun" and data["object"] is None
    assert said["min_deg"] == pytest.approx(thumb.min_deg)
    assert said["max_deg"] == pytest.approx(thumb.rest_deg)


def test_teach_needs_a_known_modality_and_good_options(site, tmp_path):
    line = _one_line_error(run("teach", "--modality", "nosuch", cwd=tmp_path, env=_env(site)))
    assert "unknown modality 'nosuch'" in line and "keyboard" in line and "probe" in line
    line = _one_line_error(run("teach", cwd=tmp_path, env=_env(site)))
    assert "--auto" in line and "--modality" in line and "probe" in line
    line = _one_line_error(
        run("teach", "--auto", "--modality", "probe", cwd=tmp_path, env=_env(site))
    )
    assert "not both" in line
    line = _one_line_error(
        run("teach", "--modality", "probe", "--option", "oops", cwd=tmp_path, env=_env(site))
    )
    assert "'oops'" in line and "KEY=VALUE" in line


def test_the_authoring_guides_example_installs_lists_and_runs(site, tmp_path):
    env = _env(site)
    rows = _listed(site, tmp_path)
    assert rows["modality", "poses"]["distribution"] == "handctl-poses"
    assert rows["modality", "poses"]["status"] == "ok"
    assert rows["backend", "recorder"]["status"] == "ok"

    script = tmp_path / "poses.txt"
    script.write_text("# two poses\nI=60,M=60\nI=500,M=90,R=80\n")
    check = run("poses", "check", str(script), "--hand", "H2", cwd=tmp_path, env=env)
    assert check.returncode == 0, check.stderr
    assert "2 poses for H2" in check.stdout

    args = ("--option", f"file={script}", "--option", "hold_s=0.3", "--json")
    res = run(
        "teach", "--modality", "poses", *args, "--hand", "H2", "--object", "C22",
        cwd=tmp_path, env=env,
    )  # fmt: skip
    assert res.returncode == 0, res.stderr
    data = json.loads(res.stdout)
    (done,) = [e for e in data["events"] if e["event"] == "say"]
    assert done["poses"] == 2 and done["angles"]["I"] == 105.0  # 500 asked, limit applied
    assert done["angles"]["R"] == 80.0

    record = tmp_path / "cmds.csv"
    res = run(
        "teach", "--modality", "poses", *args, "--hand", "H1", "--backend", "recorder",
        "--backend-option", f"record={record}", cwd=tmp_path, env=env,
    )  # fmt: skip
    assert res.returncode == 0, res.stderr
    rows_csv = record.read_text().splitlines()
    assert rows_csv[0] == "t_s,motor,deg"
    assert max(float(r.split(",")[2]) for r in rows_csv[1:] if ",I," in r) == 105.0

    bad = tmp_path / "bad.txt"
    bad.write_text("I=60\nwrist=10\n")
    line = _one_line_error(
        run("teach", "--modality", "poses", "--option", f"file={bad}", cwd=tmp_path, env=env)
    )
    assert "line 2: unknown motor 'wrist'" in line
    # The example refuses what a user mistypes, as the guide tells authors to: one line each.
    # The example declares its options (option_specs): the host refuses what a user
    # mistypes, in the words the guide prints, before the hand opens.
    for option, expected in (
        ("hold_s=abc", f"{POSES}: option hold_s='abc': allowed a positive number of seconds"),
        ("hold_s=nan", f"{POSES}: option hold_s='nan': allowed a positive number of seconds"),
        ("hold=0.5", f"{POSES}: unknown option 'hold'; allowed: file, hold_s"),
    ):
        res = run("teach", "--modality", "poses", "--option", f"file={script}",
                  "--option", option, cwd=tmp_path, env=env)  # fmt: skip
        assert _one_line_error(res) == f"handctl: error: {expected}"
    line = _one_line_error(run("teach", "--modality", "poses", cwd=tmp_path, env=env))
    assert line.startswith(f"handctl: error: {POSES} needs --option file=VALUE: the pose script")
    line = _one_line_error(run("poses", "check", "missing.txt", cwd=tmp_path, env=env))
    assert line == "handctl: error: pose script 'missing.txt' not found"
    res = run(
        "teach", "--modality", "poses", "--option", f"file={script}", "--backend", "recorder",
        "--backend-option", "record=no/such/dir/c.csv", cwd=tmp_path, env=env,
    )  # fmt: skip
    line = _one_line_error(res)
    assert "record=no/such/dir/c.csv: cannot write it" in line, line
    # grasp takes --backend-option as teach does (it had none: the recorder wrote
    # commands.csv wherever it ran)
    record = tmp_path / "grasp.csv"
    res = run(
        "grasp", "--hand", "H1", "--backend", "recorder", "--backend-option", f"record={record}",
        "--object", "C22", "--height", "2.5", "--angles", "I=40", "--controller", "open-loop",
        "--json", cwd=tmp_path, env=env,
    )  # fmt: skip
    assert res.returncode == 0, res.stderr
    assert record.read_text().splitlines()[0] == "t_s,motor,deg"
    assert not (tmp_path / "commands.csv").exists()

    # The guide's conformance check and its example test, run as written.
    conform = subprocess.run(
        [sys.executable, "-c", guide_block("check_backend(")],
        capture_output=True, text=True, env={**os.environ, "PYTHONPATH": str(site)},
        cwd=tmp_path, timeout=120,  # the recorder writes commands.csv where it runs
    )  # fmt: skip
    assert conform.returncode == 0, conform.stderr
    test_file = tmp_path / "test_guide_example.py"
    test_file.write_text(guide_block("def test_poses"))
    pytest_run = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", str(test_file)],
        capture_output=True, text=True, cwd=tmp_path,
        env={**os.environ, "PYTHONPATH": str(site)}, timeout=120,
    )  # fmt: skip
    assert pytest_run.returncode == 0, pytest_run.stdout + pytest_run.stderr
    assert "1 passed" in pytest_run.stdout


def test_the_authoring_guides_commands_run_as_printed(site, tmp_path):
    """The guide's "Install, list, run" commands, run by a shell as printed (but for the pip
    line: the fixture installed the package), each must work and do what the guide says."""
    script = "\n".join(
        line for line in guide_block("handctl plugins list", "sh").splitlines()
        if not line.startswith("pip ")
    )  # fmt: skip
    proc = subprocess.run(
        ["bash", "-euc", f'handctl() {{ "$HANDCTL_PY" -m handctl "$@"; }}\n{script}'],
        capture_output=True, text=True, cwd=tmp_path, timeout=300,
        env={**os.environ, "HANDCTL_PY": sys.executable, "PYTHONPATH": str(site),
             "HANDCTL_DATA_DIR": str(tmp_path / "data")},
    )  # fmt: skip
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert re.search(r"poses\s.*modality\s.*handctl-poses\s.*ok", proc.stdout)
    assert re.search(r"recorder\s.*backend\s.*handctl-poses\s.*ok", proc.stdout)
    assert "poses.txt: 2 poses for H2" in proc.stdout
    assert re.search(r"file\s.*Path\s.*required\s.*the pose script", proc.stdout)
    assert re.search(r"hold_s\s.*seconds\s.*1\.0\s.*seconds each pose is held", proc.stdout)
    results = [json.loads(m) for m in re.findall(r"^\{\n.*?^\}$", proc.stdout, re.M | re.S)]
    assert [(r["backend"], r["object"]) for r in results] == [("sim", "C22"), ("recorder", None)]
    for r in results:
        (done,) = [e for e in r["events"] if e["event"] == "say"]
        assert done["poses"] == 2 and done["angles"]["R"] == 80.0
    recorded = (tmp_path / "commands.csv").read_text().splitlines()
    assert recorded[0] == "t_s,motor,deg"
    assert max(float(r.split(",")[2]) for r in recorded[1:] if ",I," in r) == 90.0


@pytest.mark.parametrize(
    ("modality", "command"),
    [("voice", "`handctl voice run`"), ("glove", "`handctl glove grasp`")],
)
def test_teach_with_a_first_party_modality_that_needs_its_own_command_says_so(
    tmp_path, modality, command
):
    """`plugins list` shows voice and glove as modalities, so a user tries `teach
    --modality voice`: it ended at once with exit 0 as if commands had run, and glove with
    "modality 'glove' failed: ValueError". Both are one line naming their own command, and
    nothing is written (no grasp store)."""
    proc = run("teach", "--modality", modality, "--hand", "H2", "--backend", "sim", "--json",
               cwd=tmp_path)  # fmt: skip
    line = _one_line_error(proc)
    assert command in line and "failed" not in line, line
    assert proc.stdout == ""
    assert not (tmp_path / "data").exists()
