"""The command line, run as a user runs it (a subprocess of ``python -m handctl``).

Bad input must give exactly one line on stderr naming the bad value, exit code 2, no
traceback, and no output file; ``--help`` and ``profile list`` must stay light.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from handctl.errors import HandctlError
from handctl.profile import load_profile
from tests.cli import run

HEAVY = ("pybullet", "torch", "matplotlib")


def heavy_modules_after(*argv: str) -> list[str]:
    """Which heavy modules a CLI invocation imports (run in a fresh interpreter)."""
    code = (
        "import sys, io, contextlib\n"
        f"sys.argv = ['handctl', *{list(argv)!r}]\n"
        "from handctl.cli.app import main\n"
        "with contextlib.redirect_stdout(io.StringIO()):\n"
        "    try:\n"
        "        main()\n"
        "    except SystemExit:\n"
        "        pass\n"
        f"print(','.join(m for m in {HEAVY!r} if m in sys.modules))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return [m for m in out.stdout.strip().split(",") if m]


# -- light and fast ----------------------------------------------------------------------------
def test_help_lists_the_command_groups() -> None:
    # That it is light (no simulator or torch imported) is checked by module, below: speed
    # itself is for benchmarks, not a wall-clock bound here.
    proc = run("--help")
    assert proc.returncode == 0, proc.stderr
    for word in ("grasp", "teach", "profile", "objects"):
        assert word in proc.stdout


def test_grasp_help_names_every_controller() -> None:
    from handctl.control.controllers import CONTROLLERS

    # the help once offered only event and open-loop, though event-mass was accepted
    proc = run("grasp", "--help", env={"COLUMNS": "200"})
    assert proc.returncode == 0, proc.stderr
    line = next(ln for ln in proc.stdout.splitlines() if "--controller" in ln)
    for name in CONTROLLERS:
        assert name in line, name


@pytest.mark.parametrize("argv", [("--help",), ("profile", "list"), ("grasp", "--help")])
def test_light_commands_do_not_import_the_simulator_or_plotting(argv: tuple[str, ...]) -> None:
    assert heavy_modules_after(*argv) == []


def test_an_input_error_in_grasp_does_not_start_the_simulator() -> None:
    assert heavy_modules_after("grasp", "--object", "C99") == []


def test_version() -> None:
    proc = run("--version")
    assert proc.returncode == 0 and proc.stdout.startswith("handctl ")


# -- profile -----------------------------------------------------------------------------------
def test_profile_list_json() -> None:
    proc = run("profile", "list", "--json")
    assert proc.returncode == 0, proc.stderr
    rows = {r["name"]: r for r in json.loads(proc.stdout)["profiles"]}
    assert {"H1", "H2"} <= set(rows)
    assert rows["H2"]["motors"] == ["I", "M", "R", "P", "T1", "T2", "T3", "T4"]
    assert rows["H1"]["description"] and Path(rows["H1"]["path"]).is_file()
    shown = json.loads(run("profile", "show", "H1", "--json").stdout)
    assert rows["H1"]["path"] == shown["path"]  # one file, named the same way by both


def test_profile_list_human() -> None:
    proc = run("profile", "list")
    assert proc.returncode == 0 and "H2" in proc.stdout and "T1 T2 T3 T4" in proc.stdout


def test_profile_show_json_has_motors_thresholds_and_schedule() -> None:
    proc = run("profile", "show", "H2", "--json")
    assert proc.returncode == 0, proc.stderr
    data = json.loads(proc.stdout)
    assert data["name"] == "H2" and data["digest"] == load_profile("H2").digest
    motors = {m["name"]: m for m in data["motors"]}
    assert motors["I"]["threshold_lbin"] == 1.43
    assert motors["I"]["threshold_nm"] == pytest.approx(0.16157, abs=1e-4)
    assert motors["T1"]["sensor"] is None and motors["T1"]["servos"] == 2
    assert (motors["T2"]["min_deg"], motors["T2"]["max_deg"]) == (120.0, 160.0)
    assert motors["I"]["drive"] == {"kind": "tendon", "joints": ["I1", "I2", "I3"]}
    assert data["schedule"]["start_s"]["P"] == 7.0 and data["schedule"]["t_f_s"] == 5.0
    assert "acs712" in data["sensors"]


def test_profile_show_human_shows_both_torque_units() -> None:
    proc = run("profile", "show", "H1")
    assert proc.returncode == 0, proc.stderr
    assert "lb-in" in proc.stdout and "N*m" in proc.stdout and "1.43" in proc.stdout


def test_profile_validate_json_by_path(tmp_path: Path) -> None:
    path = tmp_path / "mine.toml"
    path.write_text(load_profile("H1").source_path.read_text())
    proc = run("profile", "validate", str(path), "--json")
    assert proc.returncode == 0, proc.stderr
    data = json.loads(proc.stdout)
    assert data["ok"] is True and data["name"] == "H1"
    assert data["digest"] == load_profile("H1").digest and data["path"] == str(path.resolve())


def test_profile_validate_prints_one_line() -> None:
    # the 64-hex digest once wrapped onto a second line past 120 columns
    proc = run("profile", "validate", "H1")
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.count("\n") == 1, proc.stdout
    assert proc.stdout.rstrip().endswith(f"digest {load_profile('H1').digest}")


def test_objects_list_json_normalises_against_the_hand() -> None:
    proc = run("objects", "list", "--hand", "H2", "--json")
    assert proc.returncode == 0, proc.stderr
    data = json.loads(proc.stdout)
    objects = {o["id"]: o for o in data["objects"]}
    assert data["hand"] == "H2" and len(objects) == 33
    assert objects["C22"]["g_r"] == 0.576 and objects["C22"]["l_r"] == 1.067
    assert objects["UO1"]["shape"] == "mesh"


def test_the_docs_list_every_objects_and_profile_json_key() -> None:
    """objects list --json, profile list --json and profile show --json keys were documented
    nowhere; docs/simulation.md's section on them names each (the profile's own tables,
    dimensions to urdf, keep the file's key names and are not listed key by key)."""
    import re

    doc = (Path(__file__).resolve().parents[1] / "docs" / "simulation.md").read_text()
    section = doc.split("## Command output: `objects list` and `profile`", 1)[1]
    documented = set(re.findall(r'"(\w+)"', section.split("\n## ", 1)[0]))
    objects = json.loads(run("objects", "list", "--json").stdout)
    profiles = json.loads(run("profile", "list", "--json").stdout)
    shown = json.loads(run("profile", "show", "H2", "--json").stdout)
    keys = {*objects, *objects["objects"][0], *profiles, *profiles["profiles"][0], *shown}
    keys |= {*shown["motors"][0], *shown["schedule"]}
    for motor in shown["motors"]:  # H2 has both drives: tendon fingers, a direct thumb
        keys |= set(motor["drive"])
    assert {"ratios", "t_f_s"} <= keys
    assert sorted(keys - documented) == []


# -- bad input: one line, exit 2, no traceback, nothing written ----------------------------------
BAD_PROFILE = "bogus = 1\n" + load_profile("H2").source_path.read_text()  # one unknown key
OUTPUTS = ("--trace", "out.png", "--snapshot", "snap.png")


@pytest.fixture
def workdir(tmp_path: Path) -> Path:
    (tmp_path / "bad.toml").write_text(BAD_PROFILE)
    (tmp_path / "noface.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\n")
    (tmp_path / "badindex.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 9\n")
    return tmp_path


BAD_INPUTS = [
    # (argv, text the message must contain)
    (["grasp", "--hand", "H9", "--object", "C22"], "'H9'"),
    (["grasp", "--hand", "bad.toml", "--object", "C22"], "bogus"),
    (["grasp", "--object", "C99"], "'C99'"),
    (["grasp", "--shape", "cylinder", "--diameter", "-2in", "--length", "3in"], "'-2in'"),
    (["grasp", "--shape", "cylinder", "--diameter", "2ft", "--length", "3in"], "'ft'"),
    (["grasp", "--shape", "cone", "--diameter", "2in"], "'cone'"),
    (["grasp", "--shape", "cylinder", "--diameter", "4.2in", "--length", "4in"],
     "diameter 4.20 in exceeds H2's largest graspable 3.70 in"),
    (["grasp", "--shape", "sphere", "--diameter", "20mm"], "20.0 mm"),
    (["grasp", "--object", "C22", "--height", "7"], "height 7.00 in"),
    (["grasp", "--object", "C22", "--height", "0"], "height 0.00 in"),
    (["grasp", "--object", "C22", "--height", "-1"], "height -1.00 in"),
    (["grasp", "--object", "C4", "--height", "5.5"], "below H2's fingers"),
    (["grasp", "--object", "C22", "--angles", "I=200"], "angle 200 deg for motor I"),
    (["grasp", "--object", "C22", "--angles", "I=40,X7=10"], "'X7'"),
    (["grasp", "--object", "C22", "--angles", "I40"], "'I40'"),
    (["grasp", "--object", "C22", "--angles", "I=forty"], "'forty'"),
    (["grasp", "--object", "C22", "--controller", "pid"], "'pid'"),
    (["grasp", "--object", "C22", "--backend", "serial"], "'serial'"),
    (["grasp", "--object", "C22", "--torque-unit", "kgcm"], "'kgcm'"),
    (["grasp", "--object", "C22", "--mass", "3lb"], "'3lb'"),
    (["grasp", "--object", "C22", "--friction", "-0.5"], "'-0.5'"),
    (["grasp", "--object", "C22", "--hold", "-1"], "--hold -1"),
    # no upper bound: a held object's hold test ran for as long as asked (a million seconds)
    (["grasp", "--object", "C22", "--hold", "1e6"], "--hold 1e+06 s: allowed 0 to 60 s"),
    (["grasp", "--object", "C22", "--hold", "0", "--shake"],
     "--shake is part of the hold test; give --hold above 0 s with it"),
    # numpy refuses negative seeds: refused up front, before a store or file is opened
    (["grasp", "--object", "C22", "--seed", "-1"], "--seed -1 must be an integer of 0 or more"),
    (["teach", "--auto", "--object", "C22", "--seed", "-1"], "--seed -1"),
    (["dataset", "generate", "--objects", "C22", "--heights", "2.5", "--seed", "-2"], "--seed -2"),
    (["train", "--hand", "H2", "--kind", "CySp", "--out", "m.pt", "--seed", "-1"], "--seed -1"),
    (["grasp", "--mesh", "missing.obj"], "'missing.obj'"),
    (["grasp", "--mesh", "noface.obj"], "has no faces"),
    (["grasp", "--mesh", "badindex.obj"], "face index '9'"),
    (["grasp", "--mesh", "bad.toml"], "not an .obj"),
    (["teach", "--auto", "--object", "C99"], "'C99'"),
    (["teach", "--object", "C22"], "--auto"),
    (["profile", "show", "H9"], "'H9'"),
    # Path("") is ".": an empty hand was "cannot read: Is a directory"
    (["profile", "show", ""], "hand '' is empty; built-in profiles: H1, H2"),
    (["grasp", "--hand", "", "--object", "C22"], "hand '' is empty"),
    (["grasp", "--mesh", ""], "mesh '' is empty; give a Wavefront .obj"),
    (["grasp", "--model", "", "--object", "C22"], "model file '' is empty; give a .pt file"),
    (["dataset", "list", "--db", ""], "grasp store '' is empty; give a .sqlite file (--db)"),
    (["grasp", "--pattern", "taught", "--db", "", "--object", "C22"], "grasp store '' is empty"),
    # --auto stores nothing: a --db (or another session option) was silently ignored
    (["teach", "--auto", "--object", "C22", "--db", "t.sqlite"],
     "--db: only for --modality sessions; --auto prints the pattern and stores nothing"),
    (["teach", "--auto", "--object", "C22", "--periods", "5", "--option", "a=b"],
     "--option, --periods: only for --modality sessions"),
    # the session's store was made before its --model was read: a bad model left it behind
    (["teach", "--modality", "keyboard", "--object", "C22", "--db", "t.sqlite", "--model",
      "missing.pt"], "model file 'missing.pt' does not exist"),
    # ... and before the hand was opened: a hand that would not open left it behind too
    (["teach", "--modality", "keyboard", "--object", "C22", "--db", "t.sqlite", "--backend",
      "serial", "--port", "/nonexistent/tty"], "cannot open port '/nonexistent/tty'"),
    (["teach", "--modality", "keyboard", "--object", "C22", "--db", "nodir/t.sqlite"],
     "directory 'nodir' does not exist"),
    # only --pattern taught reads a store: a --db beside another source was ignored
    (["grasp", "--object", "C22", "--db", "g.sqlite"],
     "--db 'g.sqlite' is read only by --pattern taught (the nearest stored grasp); the default "
     "--pattern operator does not use a grasp store"),
    (["grasp", "--object", "C22", "--angles", "I=40", "--db", "g.sqlite"],
     "--angles does not use a grasp store"),
    (["profile", "validate", "bad.toml"], "bad.toml: bogus: unknown key"),
    (["profile", "validate", "absent.toml"], "absent.toml does not exist"),
    # serial line settings given to the simulated hand were silently ignored
    (["grasp", "--object", "C22", "--protocol", "maestro", "--pace", "free"],
     "--protocol maestro, --pace free: serial line settings, for a real hand (--backend "
     "serial); the simulated hand has no serial line"),
    (["grasp", "--object", "C22", "--baud", "9600"], "--baud 9600: serial line settings"),
    (["teach", "--auto", "--object", "C22", "--pace", "free"], "--pace free: serial line"),
]  # fmt: skip


USAGE_ERRORS = [
    # (argv, the whole line): the parser's own errors were a boxed block of five lines
    (["grasp", "--bogus"],
     "handctl: error: No such option: --bogus (Possible options: --baud, --gui) (see "
     "'handctl grasp --help')"),
    (["grasp", "--seed", "abc"],
     "handctl: error: Invalid value 'abc' for '--seed': Input should be a valid integer, "
     "unable to parse string as an integer (see 'handctl grasp --help')"),
    (["dataset", "show", "x1"],
     "handctl: error: Invalid value 'x1' for 'grasp_id': Input should be a valid integer, "
     "unable to parse string as an integer (see 'handctl dataset show --help')"),
    (["nosuch"], "handctl: error: No such command 'nosuch'. (see 'handctl --help')"),
    (["profile", "show"],
     "handctl: error: Missing argument 'name_or_path'. (see 'handctl profile show --help')"),
]  # fmt: skip


@pytest.mark.parametrize(("argv", "line"), USAGE_ERRORS, ids=[" ".join(a) for a, _ in USAGE_ERRORS])
def test_a_usage_error_is_one_line_and_exit_2(workdir: Path, argv: list[str], line: str) -> None:
    proc = run(*argv, cwd=workdir)
    assert (proc.returncode, proc.stderr, proc.stdout) == (2, line + "\n", "")


def test_help_version_and_a_bare_command_keep_their_exit_codes(workdir: Path) -> None:
    assert run("--version", cwd=workdir).returncode == 0
    helped = run("grasp", "--help", cwd=workdir)
    assert helped.returncode == 0 and "--object" in helped.stdout
    bare = run(cwd=workdir)  # no command: the help, and exit 2 as typer gives it
    assert bare.returncode == 2 and "grasp" in bare.stdout + bare.stderr


@pytest.mark.parametrize(("argv", "needle"), BAD_INPUTS, ids=[" ".join(a) for a, _ in BAD_INPUTS])
def test_bad_input_gives_one_line_and_exit_2(workdir: Path, argv: list[str], needle: str) -> None:
    before = sorted(p.name for p in workdir.iterdir())
    extra = list(OUTPUTS) if argv[0] == "grasp" else []
    proc = run(*argv, *extra, cwd=workdir)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith("handctl: error: ")
    assert needle in lines[0]
    assert "Traceback" not in proc.stderr
    assert proc.stdout == ""
    assert sorted(p.name for p in workdir.iterdir()) == before, "an output file was created"


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["grasp", "--object", "C22", "--trace", "out.svg"], "'.svg'; allowed: .png, .csv"),
        (["grasp", "--object", "C22", "--trace", "nodir/out.png"], "'nodir' does not exist"),
        (["grasp", "--object", "C22", "--snapshot", "snap.jpg"], "allowed: .png"),
        # a folder where a file is wanted: said so, not "has suffix '(none)'"
        (["grasp", "--object", "C22", "--snapshot", "snaps/"], "'snaps/' is a directory"),
        # Path('') is '.': an empty output was "'' is a directory"
        (["grasp", "--object", "C22", "--snapshot", ""], "--snapshot '' is empty; give a .png"),
        (["grasp", "--object", "C22", "--trace", ""], "--trace '' is empty; give a .png or .csv"),
        (["profile", "urdf", "H2", "-o", ""], "'' is empty; give a .urdf or .xml file name"),
        (
            ["grasp", "--object", "C22", "--snapshot", "snap.png", "--snapshot-framing", "zoom"],
            "--snapshot-framing 'zoom' is not a framing; allowed: auto, fixed",
        ),
        (["grasp", "--object", "C22", "--snapshot-framing", "fixed"], "needs --snapshot"),
        # the trace was written over the snapshot, and both were said to be written
        (
            ["grasp", "--object", "C22", "--snapshot", "out.png", "--trace", "./out.png"],
            "--snapshot and --trace name one file 'out.png'; give each its own",
        ),
        # an empty value is not taken as the default
        (
            ["grasp", "--object", "C22", "--snapshot", "snap.png", "--snapshot-framing", ""],
            "--snapshot-framing '' is not a framing; allowed: auto, fixed",
        ),
        (["profile", "urdf", "H2", "-o", "nodir/h2.urdf"], "'nodir' does not exist"),
        (["profile", "urdf", "H2", "-o", "h2.png"], "allowed: .urdf, .xml"),
    ],
)
def test_bad_output_paths_fail_before_any_work(
    tmp_path: Path, argv: list[str], needle: str
) -> None:
    proc = run(*argv, cwd=tmp_path)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1 and needle in proc.stderr
    assert list(tmp_path.iterdir()) == []


def test_a_long_note_stays_one_line_when_stderr_is_captured(tmp_path: Path) -> None:
    # rich once wrapped stderr at 80 columns: one note became two lines in a log
    db = "a-grasp-store-with-a-rather-long-name-" * 3 + ".sqlite"
    proc = run("dataset", "list", "--db", db, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr == f"no grasp store at {db} yet\n"


@pytest.mark.parametrize(
    "argv",
    [
        ["objects", "list", "--json"],
        ["objects", "list"],
        ["profile", "list"],  # a small result: it failed only when Python flushed at exit
        ["profile", "urdf", "H2"],
        ["dataset", "export", "--csv", "-", "--db", "g.sqlite"],
    ],
)
def test_a_result_standard_output_cannot_take_is_one_line(tmp_path: Path, argv: list[str]) -> None:
    """`handctl objects list > result.json` on a full disk (here /dev/full) ended in an
    OSError traceback from the write, or with a small result "Exception ignored" and exit
    status 120 when Python flushed standard output at exit."""
    from handctl.learn.store import GraspStore

    GraspStore(tmp_path / "g.sqlite").close()
    with open("/dev/full", "w") as full:  # Linux's device whose every write is ENOSPC
        proc = subprocess.run(
            [sys.executable, "-m", "handctl", *argv],
            stdout=full,
            stderr=subprocess.PIPE,
            text=True,
            cwd=tmp_path,
            env={k: v for k, v in os.environ.items() if k != "HANDCTL_DEBUG"},
            timeout=120,
        )
    assert (proc.returncode, proc.stderr) == (
        2,
        "handctl: error: cannot write the result to standard output: No space left on device\n",
    ), proc.stderr


def test_json_mode_errors_keep_stdout_empty(tmp_path: Path) -> None:
    proc = run("grasp", "--object", "C99", "--json", cwd=tmp_path)
    assert proc.returncode == 2 and proc.stdout == ""


def test_debug_env_shows_the_traceback(tmp_path: Path) -> None:
    proc = run("grasp", "--object", "C99", cwd=tmp_path, env={"HANDCTL_DEBUG": "1"})
    assert proc.returncode != 0
    assert "Traceback" in proc.stderr and "ObjectSpecError" in proc.stderr


def test_usage_errors_exit_2() -> None:
    proc = run("grasp", "--no-such-option")
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    proc = run("grasp", "--seed", "abc")
    assert proc.returncode == 2 and "Traceback" not in proc.stderr


def test_entry_point_module_is_runnable() -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "handctl.cli.app", "--version"], capture_output=True, text=True
    )
    assert proc.returncode == 0 and "handctl" in proc.stdout


# -- end to end on the simulated hand ---------------------------------------------------------
MOTOR_KEYS = {"target_deg", "final_deg", "torque_nm", "peak_torque_nm", "contact", "undergrasp",
              "stopped_by"}  # fmt: skip


def test_grasp_json_and_csv_trace(tmp_path: Path) -> None:
    proc = run(
        "grasp", "--hand", "H2", "--object", "c22", "--height", "2.5", "--json",
        "--trace", "trace.csv", cwd=tmp_path,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    data = json.loads(proc.stdout)
    assert {"success", "controller", "hand", "object", "height_in", "motors", "events"} <= set(data)
    assert (data["controller"], data["hand"], data["object"], data["height_in"]) == (
        "event", "H2", "C22", 2.5,
    )  # fmt: skip
    assert set(data["motors"]) == {"I", "M", "R", "P", "T1", "T2", "T3", "T4"}
    for outcome in data["motors"].values():
        assert set(outcome) >= MOTOR_KEYS
        assert outcome["stopped_by"] in ("target", "torque", "limit", None)
    assert all({"t", "motor", "kind"} <= set(e) for e in data["events"])
    header, *rows = (tmp_path / "trace.csv").read_text().splitlines()
    columns = header.split(",")
    assert columns[:4] == ["t_s", "I_cmd_deg", "I_torque_nm", "I_load_nm"]
    assert "T4_cmd_deg" in columns and len(rows) > 100
    assert all(len(r.split(",")) == len(columns) for r in rows)


def test_grasp_human_table_with_png_trace(tmp_path: Path) -> None:
    proc = run(
        "grasp", "--object", "S1", "--height", "1.5", "--controller", "open-loop",
        "--angles", "I=100,M=100,T1=135,T3=10,T4=45", "--trace", "trace.png",
        "--torque-unit", "lbin", cwd=tmp_path,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert "lb-in" in proc.stdout and ("HELD" in proc.stdout or "DROPPED" in proc.stdout)
    png = (tmp_path / "trace.png").read_bytes()
    assert png.startswith(b"\x89PNG") and len(png) > 10_000
    assert [p.name for p in tmp_path.iterdir()] == ["trace.png"], "no temp files left"


def test_teach_auto_says_whether_the_pattern_held(tmp_path: Path) -> None:
    # Only --json said "held": false; the table and its --angles line looked the same for a
    # pattern the object fell out of. C22 at 2.5 in holds, C4 (1.88 in tall) at 3.5 does not.
    said = {}
    for where in (("--object", "C22", "--height", "2.5"), ("--object", "C4", "--height", "3.5")):
        data = json.loads(run("teach", "--auto", *where, "--json", cwd=tmp_path).stdout)
        proc = run("teach", "--auto", *where, cwd=tmp_path)
        assert proc.returncode == 0, proc.stderr
        text = " ".join(proc.stdout.split())  # rich wraps long lines
        if data["held"]:
            assert "HELD firmly in the hold test: a secure-grip pattern" in text
        else:
            assert "DID NOT HOLD firmly: the object fell or shifted in the hold test" in text
            assert "HELD firmly in" not in text
        said[where[1]] = data["held"]
    assert said == {"C22": True, "C4": False}, "both outcomes are shown"


def test_teach_auto_json(tmp_path: Path) -> None:
    proc = run("teach", "--auto", "--hand", "H2", "--object", "C22", "--height", "2.5", "--json")
    assert proc.returncode == 0, proc.stderr
    data = json.loads(proc.stdout)
    assert {"hand", "object", "height_in", "pattern", "active"} <= set(data)
    assert data["hand"] == "H2" and data["object"] == "C22" and data["height_in"] == 2.5
    assert set(data["pattern"]) == {"I", "M", "R", "P", "T1", "T2", "T3", "T4"}
    assert set(data["active"]) <= set(data["pattern"])


def test_teach_and_dataset_generate_say_which_motors_the_operator_leaves_open(
    tmp_path: Path,
) -> None:
    """A motor with no current sensor, no teach_torque_lbin and no teach_aim was left open
    in every taught pattern without a word, so nothing trained on them ever used it."""
    (tmp_path / "wrist.toml").write_text(
        'extends = "H1"\nname = "wrist"\n[schedule]\nstart_s = { W = 0.0 }\n'
        '[[finger]]\nname = "W"\nbase_mm = [-95.0, 0.0, 30.0]\n'
        'links = [{ joint = "W1", lower_deg = -30.0, upper_deg = 30.0, length_mm = 10.0 }]\n'
        '[[motor]]\nname = "W"\nfinger = "W"\nmin_deg = 60.0\nmax_deg = 120.0\n'
        'open_deg = 90.0\ndirect = { joints = ["W1"], ratios = [1.0], zero_deg = 90.0 }\n'
    )
    where = ("--hand", "wrist.toml", "--object", "C22", "--height", "2.5", "--json")
    teach = run("teach", "--auto", *where, cwd=tmp_path)
    assert teach.returncode == 0, teach.stderr
    assert json.loads(teach.stdout)["pattern"]["W"] == 90.0
    generate = run("dataset", "generate", "--hand", "wrist.toml", "--objects", "C22",
                   "--heights", "2.5", "--workers", "1", "--db", "d.sqlite",
                   cwd=tmp_path)  # fmt: skip
    assert generate.returncode == 0, generate.stderr
    for proc in (teach, generate):
        warning = " ".join(proc.stderr.split())
        assert "warning: hand wrist: motor W has no current sensor" in warning, warning
        assert "teach_torque_lbin" in warning
    h1 = run("teach", "--auto", *where[:1], "H1", *where[2:], cwd=tmp_path)
    assert h1.returncode == 0 and "warning" not in h1.stderr, h1.stderr


def test_profile_urdf_to_stdout_and_file(tmp_path: Path) -> None:
    import xml.etree.ElementTree as ET

    proc = run("profile", "urdf", "H2")
    assert proc.returncode == 0, proc.stderr
    assert ET.fromstring(proc.stdout).get("name") == "H2"
    proc = run("profile", "urdf", "H1", "-o", "h1.urdf", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    root = ET.parse(tmp_path / "h1.urdf").getroot()
    assert root.tag == "robot" and root.get("name") == "H1"
    assert root.find("joint/mimic") is not None
    assert [p.name for p in tmp_path.iterdir()] == ["h1.urdf"]
    proc = run("profile", "urdf", "H2", "-o", "h2.urdf", "--json", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    data = json.loads(proc.stdout)
    root = ET.parse(tmp_path / "h2.urdf").getroot()
    assert data["hand"] == "H2" and data["output"] == "h2.urdf" and "urdf" not in data
    assert data["joints"] == len(root.findall("joint")) and data["mimic_joints"] >= 1
    data = json.loads(run("profile", "urdf", "H1", "--json").stdout)
    assert data["output"] is None and ET.fromstring(data["urdf"]).get("name") == "H1"


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="DISPLAY is an X11/Wayland notion")
def test_gui_without_a_display_is_one_line_not_a_process_exit(tmp_path: Path) -> None:
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    proc = subprocess.run(
        [sys.executable, "-m", "handctl", "grasp", "--object", "C22", "--angles", "I=60", "--gui"],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        env=env,
        timeout=120,
    )
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [
        "handctl: error: --gui needs a display, and DISPLAY is not set; run without --gui "
        "(the simulator runs offscreen) or under xvfb-run"
    ]


def test_grasp_of_a_mesh_says_the_size_it_took_from_the_bounding_box(tmp_path: Path) -> None:
    # a mesh's sizes default to its bounding box, read as metres; nothing said what they were
    cube = "".join(f"v {x} {y} {z}\n" for x in (-0.03, 0.03) for y in (-0.03, 0.03)
                   for z in (-0.04, 0.04))  # fmt: skip
    cube += "f 1 2 4 3\nf 5 7 8 6\nf 1 5 6 2\nf 3 4 8 7\nf 1 3 7 5\nf 2 6 8 4\n"
    (tmp_path / "block.obj").write_text(cube)
    proc = run(
        "grasp", "--hand", "H1", "--mesh", "block.obj", "--length", "3in", "--height", "1.5",
        "--angles", "T=40,I=60", "--controller", "open-loop", "--hold", "0", "--json",
        cwd=tmp_path,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    result = json.loads(proc.stdout)
    assert result["object"] == "block"
    # --hold 0 runs no hold test: nothing is scored (one step of hold scored any grasp held)
    assert result["hold"] is None and result["success"] is False
    assert "mesh block.obj: D_o 60.0 mm (2.36 in) from its bounding box" in proc.stderr
    assert "L_o 76.2 mm (3.00 in) as given" in proc.stderr
    bad = run("grasp", "--hand", "H1", "--mesh", "block.obj", "--angles", "X=1", cwd=tmp_path)
    assert bad.returncode == 2 and len(bad.stderr.strip().splitlines()) == 1, bad.stderr


def test_objects_list_graspable_agrees_with_what_grasp_accepts(tmp_path: Path) -> None:
    # C4 is 1.40 in = 35.56 mm; a hand whose smallest diameter is that took it at grasp time
    # (with check_graspable's slack) while objects list marked it not graspable
    from handctl.objects import catalog, check_graspable

    path = tmp_path / "h1x.toml"
    path.write_text('extends = "H1"\nname = "H1x"\n[dimensions]\nmin_diameter_mm = 35.56\n')
    proc = run("objects", "list", "--hand", str(path), "--json")
    assert proc.returncode == 0, proc.stderr
    graspable = {o["id"]: o["graspable"] for o in json.loads(proc.stdout)["objects"]}
    profile = load_profile(path)
    for oid in ("C4", "C10", "C22"):
        try:
            check_graspable(profile, catalog()[oid], 2.5)
            accepted = True
        except HandctlError:
            accepted = False
        assert graspable[oid] == accepted, oid
    assert graspable["C4"] and not graspable["C10"]


def test_grasp_snapshot_is_zoomed_to_the_grasp_unless_fixed_framing_is_asked_for(
    tmp_path: Path,
) -> None:
    """A single snapshot is framed on its own by default; --snapshot-framing fixed takes it
    with the hand's one camera (the batch report's tiles), and the PNG says which."""
    from handctl.hardware.sim.snapshot import read_scale

    scales = {}
    for framing in (None, "fixed"):
        name = f"{framing or 'default'}.png"
        extra = [] if framing is None else ["--snapshot-framing", framing]
        proc = run("grasp", "--object", "S3", "--height", "1.0", "--hold", "0",
                   "--snapshot", name, *extra, cwd=tmp_path)  # fmt: skip
        assert proc.returncode == 0, proc.stderr
        assert f"snapshot written to {name}" in proc.stderr
        scales[framing] = read_scale((tmp_path / name).read_bytes())
    auto, fixed = scales[None], scales["fixed"]
    assert auto is not None and auto.framing == "auto"
    assert fixed is not None and fixed.framing == "fixed"
    # zoomed in on a small sphere: fewer millimetres per pixel than the hand's one camera
    assert auto.mm_per_px < 0.8 * fixed.mm_per_px
