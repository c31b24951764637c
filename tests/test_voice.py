"""The voice-command plugin: grammar and parser, offline recognition with its rejection path
on a small generated corpus, and the ``handctl voice`` commands as a user runs them.

The corpus is synthesised at test time with espeak-ng and mixed with noise by sox (both
installed by ``make sysdeps``; without them the corpus fixture fails with a one-line reason),
into a temporary cache: nothing generated is committed.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import wave
from pathlib import Path

import numpy as np
import pytest
from handctl_voice import corpus as C
from handctl_voice import evaluate as E
from handctl_voice.grammar import VoiceCommand, jsgf, parse, spoken, typed_object_id
from handctl_voice.recognizer import (
    ADAPTED_CONFIRM_THRESHOLD,
    ADAPTED_THRESHOLD,
    CONFIRM_THRESHOLD,
    DEFAULT_THRESHOLD,
    Recognizer,
    read_wav,
)

from handctl.objects import catalog
from handctl.profile import load_profile
from tests.cli import emulated_serial_hand, run

IDS = list(catalog())


# -- grammar and text ------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("close hand", VoiceCommand("close")),
        ("Half hand.", VoiceCommand("half")),
        ("open hand", VoiceCommand("open")),
        ("stop", VoiceCommand("stop")),
        ("grasp C22 at 2.5", VoiceCommand("grasp", "C22", 2.5)),
        ("grasp c twenty two at two point five inches", VoiceCommand("grasp", "C22", 2.5)),
        ("grasp u c one at one and a half", VoiceCommand("grasp", "UC1", 1.5)),
        ("grasp s one at three inch", VoiceCommand("grasp", "S1", 3.0)),
        # typed with a unit, as handctl's other commands take lengths (not understood once)
        ("grasp c22 at 2.5in", VoiceCommand("grasp", "C22", 2.5)),
        ("grasp C22 at 50.8mm", VoiceCommand("grasp", "C22", pytest.approx(2.0))),
        ("grasp C22 at 6.35 cm", VoiceCommand("grasp", "C22", pytest.approx(2.5))),
        # sentence punctuation, quotes and hyphens between words, as people type them
        ("Close, hand!", VoiceCommand("close")),
        ("grasp C22,at 2.5", VoiceCommand("grasp", "C22", 2.5)),  # no space after a comma
        ("\u201cstop\u201d", VoiceCommand("stop")),
        ("grasp c twenty-two at two point five", VoiceCommand("grasp", "C22", 2.5)),
        ("grasp C22 at .5", VoiceCommand("grasp", "C22", 0.5)),
        # a sign is kept, so that the hand refuses the height (the minus was dropped: 2)
        ("grasp C22 at -2", VoiceCommand("grasp", "C22", -2.0)),
        ("grasp C22 at -50.8mm", VoiceCommand("grasp", "C22", pytest.approx(-2.0))),
        ("grasp C22 at +2", VoiceCommand("grasp", "C22", 2.0)),
    ],
)
def test_parse_understands_commands(text: str, expected: VoiceCommand) -> None:
    assert parse(text, IDS) == expected


@pytest.mark.parametrize(
    "text",
    [
        "",
        "close",
        "close the hand",
        "close hand now",
        "grasp C99 at 2.5",  # not in the catalog
        "grasp c five at 2.5",  # there is no C5
        "grasp C22",
        "grasp C22 at two point",
        "grasp C22 at nan",
        "grasp C22 at 2.5 parsecs",
        "hello",
    ],
)
def test_parse_rejects_everything_else(text: str) -> None:
    assert parse(text, IDS) is None


@pytest.mark.parametrize(
    "text",
    [
        "grasp C22 at 0,5",  # a decimal comma: it was 5 inches
        "grasp C22 at 2,5",  # ... and 25
        "grasp C22 at 2 5",  # two numbers were joined: 25
        "grasp C22 at 2.5 2",  # 2.52
        "grasp C22 at 1/2",  # 12
        "grasp C22 at 2-3",  # 23
        "grasp C22 at 1_0",  # Python's float() takes digit separators: 10
        "grasp C22 at 2\u00bd",  # the fraction sign was dropped: 2
        "grasp C22 at 2 3mm",  # 23 mm
    ],
)
def test_a_typed_height_that_is_not_one_number_is_never_another_height(text: str) -> None:
    """Characters the parser did not know were dropped and what was left was joined, so a
    height typed in a form it does not take became another height the hand could grasp."""
    assert parse(text, IDS) is None


@pytest.mark.parametrize(
    ("text", "typed"),
    [
        ("grasp X99 at 2", "X99"),
        ("Grasp x99 at 2.5in.", "x99"),  # as typed, its case kept
        ("grasp X99. at 2", "X99"),  # a full stop after it, as parse() drops ("X99." was None)
        ("grasp C22 at 2.5", "C22"),  # a catalog id too: the caller checks the catalog
        ("grasp X99 at high", None),  # no height: not a grasp command at all
        ("grasp X99", None),
        ("grasp x ninety nine at two", None),  # words as spoken: the grammar decides
        ("grasp c twenty two at two point five", None),
        ("close hand", None),
    ],
)
def test_typed_object_id_is_the_id_of_a_typed_grasp_only(text: str, typed: str | None) -> None:
    assert typed_object_id(text) == typed


def test_every_catalog_grasp_round_trips_through_its_spoken_form() -> None:
    for oid in IDS:
        for h in (1.0, 1.5, 2.5, 3.5, 4.0):
            cmd = VoiceCommand("grasp", oid, h)
            assert parse(spoken(cmd), IDS) == cmd
    grammar = jsgf(IDS)
    assert "u c (one | two)" in grammar and "c (one | two | three" in grammar


def test_a_catalog_id_the_grammar_cannot_say_is_named_not_dropped(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """An object added to the catalog whose id speech cannot name (a number past 59, no
    number, two ids said alike) was left out of the grammar without a word, and "C05",
    said "c five", was in the grammar but parsed as C5, so never understood."""
    from handctl_voice import cli
    from handctl_voice.grammar import unspeakable_ids

    ids = ["C05", "C60", "MUG", "S7", "s07", "UC1"]
    c05 = VoiceCommand("grasp", "C05", 2.0)
    assert spoken(c05) == "grasp c five at two inches" and parse(spoken(c05), ids) == c05
    assert unspeakable_ids(ids) == ["C60", "MUG", "S7", "s07"]
    assert "s (seven)" not in jsgf(ids) and "c (five)" in jsgf(ids)
    assert unspeakable_ids(IDS) == []  # the shipped catalog: every id can be said
    # voice recognize (and run with --wav or --mic) says which, once, and goes on.
    wav = tmp_path / "quiet.wav"
    _write_wav(wav, np.zeros(8000, dtype=np.int16), 16000)
    monkeypatch.setattr(cli, "_catalog_ids", lambda: ids)
    cli.recognize([wav], threshold=None, mllr=None, denoise=False, json_out=True)
    out, err = capsys.readouterr()
    assert json.loads(out)[0]["command"] is None
    (line,) = err.strip().splitlines()
    assert line.startswith("handctl: warning: catalog objects C60, MUG, S7, s07 cannot be said")


# -- recognition on a generated corpus -------------------------------------------------------
@pytest.fixture(scope="module")
def recognizer() -> Recognizer:
    return Recognizer(IDS)


@pytest.fixture(scope="module")
def synth(tmp_path_factory: pytest.TempPathFactory) -> C.Synthesizer:
    return C.Synthesizer(tmp_path_factory.mktemp("voice-cache"))


# A slice of the benchmark's test set: three test speakers, the fixed commands and three
# grasps, first rendition only, plus out-of-grammar phrases; quiet and noisy.
SPEAKERS = (C.TEST_SPEAKERS[0], C.TEST_SPEAKERS[5], C.TEST_SPEAKERS[10])
OOG = C.TEST_OUT_OF_GRAMMAR[:8]


@pytest.mark.parametrize("noisy", [False, True], ids=["quiet", "noisy"])
def test_small_corpus_has_no_false_command(
    recognizer: Recognizer, synth: C.Synthesizer, noisy: bool
) -> None:
    commands = C.command_set(IDS, [1.0, 1.5, 2.5, 3.5], n_grasps=3, seed=7)
    cond = E.run_condition(
        "noisy" if noisy else "quiet",
        recognizer,
        synth,
        SPEAKERS,
        commands,
        OOG,
        noisy=noisy,
        renditions=1,
    )
    fig = cond.figures(recognizer.threshold)
    assert fig["trials"] == len(SPEAKERS) * len(commands)
    assert fig["out_of_grammar"] == len(SPEAKERS) * len(OOG)
    assert fig["false_commands"] == 0, fig
    assert fig["first_try_rate"] >= MIN_FIRST_TRY[noisy], fig
    assert fig["decode_s_per_audio_s"] < 1.0  # faster than real time


MIN_FIRST_TRY = {False: 0.75, True: 0.3}
"""Floors a little under what this slice gives (0.85 and 0.41 at the shipped threshold)."""


def test_rejects_noise_and_silence(recognizer: Recognizer, synth: C.Synthesizer) -> None:
    rng = np.random.default_rng(3)
    silence = np.zeros(16000, dtype=np.int16)
    hiss = (rng.normal(0, 2000, 16000)).astype(np.int16)
    for audio in (silence, hiss):
        assert recognizer.recognize(audio).command is None


def test_answer_does_not_depend_on_what_was_decoded_before(
    recognizer: Recognizer, synth: C.Synthesizer
) -> None:
    speaker = C.DEV_SPEAKERS[1]
    a = read_wav(synth.speech("half hand", speaker, C.RENDITIONS[0]))
    b = read_wav(synth.speech("grasp the bottle", speaker, C.RENDITIONS[0]))
    first = recognizer.recognize(a)
    recognizer.recognize(b)
    again = recognizer.recognize(a)
    assert (again.command, again.confidence, again.details) == (
        first.command,
        first.confidence,
        first.details,
    )


def test_accent_pronunciations_are_in_the_decoder(recognizer: Recognizer) -> None:
    from handctl_voice.recognizer import PRONUNCIATION_VARIANTS

    d = recognizer.decoder
    for word, prons in PRONUNCIATION_VARIANTS.items():
        found = set()
        n = 1
        while (p := d.lookup_word(word if n == 1 else f"{word}({n})")) is not None:
            found.add(p)
            n += 1
        assert set(prons) <= found, (word, found)


def test_cached_decode_equals_a_fresh_one(
    recognizer: Recognizer, synth: C.Synthesizer, tmp_path: Path
) -> None:
    clean = synth.speech(
        "grasp c twenty two at two point five inches", C.DEV_SPEAKERS[2], C.RENDITIONS[0]
    )
    wav = tmp_path / clean.name
    wav.write_bytes(clean.read_bytes())
    fresh = E.cached_recognition(recognizer, wav, recognizer.fingerprint)  # made and stored
    assert len(list(tmp_path.glob(f"*.{recognizer.fingerprint}.json"))) == 1
    stored = E.cached_recognition(recognizer, wav, recognizer.fingerprint)  # read back
    assert stored == fresh
    assert Recognizer(IDS, threshold=0.1).fingerprint != recognizer.fingerprint


# -- the CLI -----------------------------------------------------------------------------------
def _clamped(angle: float) -> dict[str, float]:
    profile = load_profile("H2")
    return {m.name: min(max(angle, m.min_deg), m.max_deg) for m in profile.motors}


def test_a_typed_grasp_of_an_object_not_in_the_catalog_says_so(tmp_path: Path) -> None:
    """`voice run --text "grasp X99 at 2"` said "not understood; please repeat", which no
    repeating fixes: the object is not in the catalog, and `handctl objects list` has them.
    Text that is not a command stays not understood."""
    texts = ("grasp X99 at 2", "grasp X99 at high")
    args = [a for t in texts for a in ("--text", t)]
    done = run("voice", "run", "--hand", "H2", *args, "--json", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    data = json.loads(done.stdout)
    refused = "object 'X99' is not in the catalog; `handctl objects list` lists its ids"
    assert [e["action"] for e in data["commands"]] == [f"refused: {refused}", "not understood"]
    assert [e["command"] for e in data["commands"]] == [None, None]
    assert data["grasps"] == [] and data["final_angles_deg"] == pytest.approx(
        {m.name: m.rest_deg for m in load_profile("H2").motors}
    )  # nothing moved


def test_a_typed_height_below_the_hand_or_with_a_decimal_comma_moves_nothing(
    tmp_path: Path,
) -> None:
    """`grasp C22 at -2` grasped at 2 inches (the minus was dropped) and `at 0,5` at 5:
    the first is refused by the hand's height check; the second, and any other typed height
    that is no length, is refused naming it and what a height may be (as handctl's other
    commands do), since "not understood; please repeat" would have it typed again."""
    texts = ["grasp C22 at -2", "grasp C22 at 0,5", "grasp X99 at 1/2 in", "grasp C22 at high"]
    args = [a for t in texts for a in ("--text", t)]
    done = run("voice", "run", "--hand", "H2", *args, "--json", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    data = json.loads(done.stdout)
    actions = [e["action"] for e in data["commands"]]
    assert actions[0].startswith("refused: height -2") and "outside H2's range" in actions[0]
    assert actions[1] == (
        "refused: height '0,5' is not a length; use a number with a unit: in, mm, cm, m (a "
        "bare number is inches), e.g. 2.9in or 74mm; write the decimal point as '.' ('0.5')"
    )
    assert actions[2].startswith("refused: height '1/2' is not a length; use a number")
    assert actions[3] == "not understood"  # words, not a number typed wrong
    assert [e["command"] for e in data["commands"]][1:] == [None] * 3
    assert data["grasps"] == [] and data["final_angles_deg"] == pytest.approx(
        {m.name: m.rest_deg for m in load_profile("H2").motors}
    )


def test_voice_run_text_moves_the_simulated_hand(tmp_path: Path) -> None:
    done = run("voice", "run", "--hand", "H2", "--text", "close hand", "--json", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    data = json.loads(done.stdout)
    assert data["commands"][0]["command"] == "close hand"
    assert data["final_angles_deg"] == pytest.approx(_clamped(120.0))
    assert data["threshold"] is None and data["confirm_threshold"] is None  # text: no decode
    # half hand after close hand: every motor back to 60 (clamped to its range)
    done = run(
        "voice", "run", "--text", "close hand", "--text", "half hand", "--json", cwd=tmp_path
    )
    assert json.loads(done.stdout)["final_angles_deg"] == pytest.approx(_clamped(60.0))
    # open hand: every motor to its own open angle; H2's abduction joint T2 opens at 140
    # degrees, which "every motor to 0" clamped to the bottom of its range instead
    done = run(
        "voice", "run", "--text", "close hand", "--text", "open hand", "--json", cwd=tmp_path
    )
    profile = load_profile("H2")
    opened = {m.name: m.rest_deg for m in profile.motors}
    assert opened["T2"] > profile.motor("T2").min_deg
    assert json.loads(done.stdout)["final_angles_deg"] == pytest.approx(opened)


def _voice_run_stdin(tmp_path: Path, lines: str, *args: str) -> subprocess.CompletedProcess:
    """``handctl voice run ARGS --json`` fed ``lines`` on standard input, as a script does."""
    return subprocess.run(
        [*_handctl(), "voice", "run", *args, "--json"],
        input=lines,
        capture_output=True,
        text=True,
        cwd=tmp_path,
        env={**os.environ, "HANDCTL_DATA_DIR": str(tmp_path / "data")},
        timeout=120,
    )


def test_ctrl_c_ends_a_voice_session_with_what_was_done(tmp_path: Path) -> None:
    """Ctrl-C is how a live session ends: the result (--json) still lists what was heard
    and done, exit 0 and no traceback (it ended with exit 130 and no output at all)."""
    import signal
    import time

    proc = subprocess.Popen(
        [*_handctl(), "voice", "run", "--json"],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=tmp_path,
        env={**os.environ, "HANDCTL_DATA_DIR": str(tmp_path / "data")},
    )
    assert proc.stdin is not None
    proc.stdin.write("close hand\n")
    proc.stdin.flush()  # and the session waits for the next line
    time.sleep(12.0)  # long enough to start, hear it and close the hand (paced in real time)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err
    assert "Traceback" not in err
    data = json.loads(out)
    assert data["interrupted"] is True and data["periods"] is None
    assert [c["action"] for c in data["commands"]] == ["close hand"]
    assert data["final_angles_deg"] == pytest.approx(_clamped(120.0))
    done = _voice_run_stdin(tmp_path, "open hand\n")
    assert json.loads(done.stdout)["interrupted"] is False  # a session that ran out


def test_voice_run_at_a_terminal_says_what_it_wants_and_what_it_did(tmp_path: Path) -> None:
    """`handctl voice run` typed at a terminal sat silent, waiting for lines, and a move
    said nothing until the table after Ctrl-D; it now says what to type and how to end, and
    one line per command says what was done with it."""
    import pexpect

    child = pexpect.spawn(
        _handctl()[0], [*_handctl()[1:], "voice", "run", "--hand", "H2"],
        env={**os.environ, "HANDCTL_DATA_DIR": str(tmp_path / "data")},
        cwd=str(tmp_path), encoding="utf-8", dimensions=(30, 120), timeout=60,
    )  # fmt: skip
    try:
        child.expect_exact("Ctrl-D ends the session")
        child.sendline("close hand")
        child.expect(r"close hand\S*: close hand")  # (bold markup between)
        child.sendline("grasp C22 at 9")
        child.expect(r"grasp C22 at 9\S*: refused: height 9\.00 in is outside")
        child.sendline("close the door")
        child.expect(r"close the door\S*: not understood")
        child.sendeof()
        child.expect(pexpect.EOF)
    finally:
        child.close(force=True)
    assert child.exitstatus == 0, child.before
    assert "not understood; please repeat" not in child.before  # one line, not two


def test_voice_run_stdin_confirmation_and_not_understood(tmp_path: Path) -> None:
    lines = "close hand\nno\nhalf hand\nyes\nclose the door\n"
    done = _voice_run_stdin(tmp_path, lines, "--confirm")
    assert done.returncode == 0, done.stderr
    data = json.loads(done.stdout)
    actions = [c["action"] for c in data["commands"]]
    assert actions == [
        "awaiting confirmation",
        "cancelled close hand",
        "awaiting confirmation",
        "half hand",
        "not understood",
    ]
    assert data["final_angles_deg"] == pytest.approx(_clamped(60.0))


def test_voice_run_stdin_from_a_windows_file_logs_the_commands_as_typed(tmp_path: Path) -> None:
    done = _voice_run_stdin(tmp_path, "\ufeffClose hand.\r\n\tstop\r\n")
    assert done.returncode == 0, done.stderr
    rows = json.loads(done.stdout)["commands"]
    logged = [(r["input"], r["command"]) for r in rows]
    assert logged == [("Close hand.", "close hand"), ("stop", "stop")]


def test_voice_run_confirm_refuses_a_grasp_the_hand_cannot_take_before_asking(
    tmp_path: Path,
) -> None:
    """With --confirm a grasp past the hand's height range was put to the speaker ("grasp
    C22 at 99? say yes or no"), only to be refused after the "yes". It is refused at once,
    and, like any other command, drops the one waiting for its answer."""
    lines = "grasp C22 at 99\nyes\nclose hand\ngrasp C22 at 99\nyes\n"
    done = _voice_run_stdin(tmp_path, lines, "--confirm")
    assert done.returncode == 0, done.stderr
    data = json.loads(done.stdout)
    actions = [c["action"] for c in data["commands"]]
    assert actions[0].startswith("refused: height 99.00 in is outside H2's range")
    assert actions[1:] == ["nothing to confirm", "awaiting confirmation", actions[0],
                           "nothing to confirm"]  # fmt: skip
    assert data["grasps"] == []
    assert data["final_angles_deg"] != pytest.approx(_clamped(120.0))  # close hand dropped
    # A doubtful grasp the hand cannot take is not asked about either: not understood.
    from handctl_voice import Heard

    far = VoiceCommand("grasp", "C22", 99.0)
    log, _ = _run_heard([Heard("1.wav", None, "grasp c twenty two at ninety nine", 0.9, far)],
                        confirm=True, confirm_threshold=0.8)  # fmt: skip
    assert [e["action"] for e in log] == ["not understood"]


def _session(items: list, **options):
    """Run the voice modality on the simulated H2 with ``items`` (Heard) as its input, as
    ``voice run`` does (scripted unless ``scripted=False``): (its log, the session report,
    the final motor commands)."""
    from handctl_voice import VoiceCommands

    from handctl.modality import ModalityContext, run_modality
    from handctl.plugins import BackendOptions, open_backend

    profile = load_profile("H2")
    modality = VoiceCommands()
    hand = open_backend("sim", profile, BackendOptions(seed=0))
    try:
        ctx = ModalityContext(
            profile=profile,
            backend=hand,
            emit=lambda kind, data: None,
            options={"source": lambda: iter(items), "scripted": True, **options},
        )
        report = run_modality(modality, ctx, realtime=False)
        final = {n: r.command_deg for n, r in hand.last_reading.motors.items()}
    finally:
        hand.close()
    return modality.log, report, final


def _run_heard(items: list, **options) -> tuple[list[dict], dict[str, float]]:
    """:func:`_session`'s log and final motor commands."""
    log, _, final = _session(items, **options)
    return log, final


def test_a_live_stop_stops_a_grasp_under_way_and_a_scripted_one_waits() -> None:
    """The host runs a grasp to its end without polling the modality: "stop" said into the
    microphone during one used to wait until the fingers had closed and the hold test had
    run. Live, it now stops the grasp where it is; scripted (text, WAV files), each command
    still waits for the last to be done."""
    from handctl_voice import Heard

    grasp, stop = VoiceCommand("grasp", "C22", 2.5), VoiceCommand("stop")
    items = [Heard("mic #1", grasp, "grasp c twenty two at two point five", 0.9, grasp),
             Heard("mic #2", stop, "stop", 0.95, stop)]  # fmt: skip

    profile = load_profile("H2")
    log, report, _ = _session(items, scripted=False)
    assert [e["action"] for e in log] == ["grasp C22 at 2.5", "stop"]
    (result,) = report.grasps
    assert result.error is not None and result.error.startswith("stopped at")
    assert result.hold is None and not result.success
    assert [e.kind for e in result.events][-1] == "stop"
    step = profile.safety.max_step_deg
    for m in profile.motors:  # stopped within the first periods: no finger has closed
        assert abs(result.motors[m.name].final_deg - m.rest_deg) <= 2 * step, m.name

    log, report, _ = _session(items)
    assert [e["action"] for e in log] == ["grasp C22 at 2.5", "stop"]
    (result,) = report.grasps
    assert result.error is None and result.success  # C22 held; "stop" came after


def test_confirm_asks_about_a_doubtful_move_but_never_acts_on_a_doubtful_answer() -> None:
    from handctl_voice import Heard

    close, half, stop, yes = (VoiceCommand(k) for k in ("close", "half", "stop", "yes"))
    items = [
        Heard("1.wav", None, "close hand", 0.9, close),  # turned down by the rules
        Heard("2.wav", None, "yes", 0.99, yes),  # a doubtful "yes" confirms nothing
        Heard("3.wav", None, "stop", 0.99, stop),  # nor does a doubtful "stop" act
        Heard("4.wav", yes, "yes", 1.0, yes),
        Heard("5.wav", None, "half hand", 0.5, half),  # below the confirm threshold
    ]
    log, final = _run_heard(items, confirm=True, confirm_threshold=0.8)
    assert [e["action"] for e in log] == [
        "awaiting confirmation",
        "not understood",
        "not understood",
        "close hand",
        "not understood",
    ]
    assert [e["doubtful"] for e in log] == [True, False, False, False, False]
    assert final == pytest.approx(_clamped(120.0))
    # Without --confirm, or with it but no confirm threshold, the rules alone decide.
    for options in ({"confirm": False, "confirm_threshold": 0.8}, {"confirm": True}):
        log, final = _run_heard(items[:1], **options)
        assert [e["action"] for e in log] == ["not understood"]
        assert final != pytest.approx(_clamped(120.0))


def test_voice_run_confirm_asks_about_a_wav_command_the_rules_turned_down(
    tmp_path: Path, synth: C.Synthesizer
) -> None:
    """A real clip: en-029+m5's "grasp s five at one inches" decodes right, confidently
    (0.99), but 1.1x faster it is S3, so the stability rule turns it down. With --confirm it
    is asked about and a "yes" (the same voice) does it; without, it is not understood."""
    sp = C.TEST_SPEAKERS[10]
    grasp = synth.speech("grasp s five at one inches", sp, C.RENDITIONS[0])
    yes = synth.speech("yes", sp, C.RENDITIONS[0])
    rec = Recognizer(IDS)
    said = rec.recognize_file(grasp)
    assert said.command is None and said.reason.startswith("unstable")
    assert said.candidate == VoiceCommand("grasp", "S5", 1.0) and said.confidence > 0.8148

    def voice_run(*extra: str) -> dict:
        done = run(
            "voice", "run", "--wav", str(grasp), "--wav", str(yes), *extra, "--json", cwd=tmp_path
        )
        assert done.returncode == 0, done.stderr
        return json.loads(done.stdout)

    data = voice_run("--confirm")
    assert [c["command"] for c in data["commands"]] == ["grasp S5 at 1", "yes"]
    assert [c["action"] for c in data["commands"]] == ["awaiting confirmation", "grasp S5 at 1"]
    assert [c["doubtful"] for c in data["commands"]] == [True, False]
    assert len(data["grasps"]) == 1
    assert (data["threshold"], data["confirm_threshold"]) == (DEFAULT_THRESHOLD, 0.8148)
    for extra in ((), ("--confirm", "--confirm-threshold", "1")):
        data = voice_run(*extra)
        assert data["commands"][0]["action"] == "not understood", extra
        assert data["grasps"] == []
        assert data["confirm_threshold"] is None


def test_voice_run_of_wav_files_drives_a_serial_hand_without_losing_it(
    tmp_path: Path, synth: C.Synthesizer
) -> None:
    """Decoding holds the GIL for most of a second per command; decoded in the session's
    own process it starved the serial link (no reply within the 77 ms deadline: "lost
    the hand") and the firmware's watchdog relaxed the servos. Each command is done."""
    sp = C.TEST_SPEAKERS[0]
    clips = [synth.speech(t, sp, C.RENDITIONS[0]) for t in ("close hand", "open hand", "half hand")]
    with emulated_serial_hand(tmp_path) as hand:
        args = [a for clip in clips for a in ("--wav", str(clip))]
        done = run("voice", "run", "--hand", "H2", *hand, *args, "--json", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    data = json.loads(done.stdout)
    assert [c["action"] for c in data["commands"]] == ["close hand", "open hand", "half hand"]
    assert data["backend"] == "serial" and not data["interrupted"]
    # confidences as `voice recognize` gives them (4 places)
    assert all(c["confidence"] == round(c["confidence"], 4) for c in data["commands"])
    # half hand (60 degrees) is where the hand was left, within the guard's limits
    assert data["final_angles_deg"] == pytest.approx(_clamped(60.0))


def test_voice_run_of_wav_files_shows_a_progress_bar_on_a_terminal_but_not_with_json(
    tmp_path: Path, synth: C.Synthesizer
) -> None:
    """Each WAV is decoded for a second or so as the session reaches it, and a long list ran
    with nothing on screen until the table; a bar on stderr (as `voice recognize` and the
    other long commands have) moves with the audio decoded. --json shows none."""
    import pexpect

    sp = C.TEST_SPEAKERS[0]
    clips = [synth.speech(t, sp, C.RENDITIONS[0]) for t in ("close hand", "open hand")]
    args = [a for clip in clips for a in ("--wav", str(clip))]
    shown = {}
    for mode in ((), ("--json",)):
        child = pexpect.spawn(
            _handctl()[0], [*_handctl()[1:], "voice", "run", "--hand", "H2", *args, *mode],
            env={**os.environ, "HANDCTL_DATA_DIR": str(tmp_path / "data")},
            cwd=str(tmp_path), encoding="utf-8", dimensions=(30, 120), timeout=120,
        )  # fmt: skip
        try:
            child.expect(pexpect.EOF)
        finally:
            child.close(force=True)
        assert child.exitstatus == 0, child.before
        shown[mode] = child.before
    assert "decoding 2 WAV files" in shown[()] and "100%" in shown[()], shown[()][-500:]
    assert "open hand" in shown[()].split("100%")[-1]  # the table after the bar
    assert "decoding" not in shown[("--json",)] and "%" not in shown[("--json",)]
    assert json.loads(shown[("--json",)])["commands"][1]["action"] == "open hand"


def _attempt(
    speaker: C.Speaker,
    said: VoiceCommand | None,
    text: str,
    rendition: int,
    parsed: VoiceCommand | None,
    plain: VoiceCommand | None,
    confidence: float,
):
    return E.Attempt(
        C.Utterance(text, said, speaker), rendition, parsed, plain, confidence, 1.0, 0.1
    )


def test_confirm_figures_follow_the_dialogue() -> None:
    a, b = C.Speaker("en-us", "m1"), C.Speaker("en-gb", "f1")
    close, half, yes, no = (VoiceCommand(k) for k in ("close", "half", "yes", "no"))
    grasp = VoiceCommand("grasp", "C18", 2.5)
    wrong = VoiceCommand("grasp", "C19", 2.5)
    attempts = [
        # a: "close hand" turned down by the rules (0.9), asked about, "yes": first try.
        _attempt(a, close, "close hand", 0, None, close, 0.9),
        # a: the grasp heard as C19 with full confidence; "no"; then right on the repeat.
        _attempt(a, grasp, "grasp ...", 0, wrong, wrong, 1.0),
        _attempt(a, grasp, "grasp ...", 1, grasp, grasp, 1.0),
        # a: an out-of-grammar phrase taken for "half hand": asked about, "no".
        _attempt(a, None, "half past two", 0, half, half, 1.0),
        # b: the grasp heard as C19, and b's "no" heard as "yes": a false command.
        _attempt(b, grasp, "grasp ...", 0, wrong, wrong, 1.0),
        _attempt(b, grasp, "grasp ...", 1, None, None, 0.0),
    ]
    for sp, no_heard_as in ((a, no), (b, yes)):
        for r in (0, 1):
            attempts.append(_attempt(sp, yes, "yes", r, yes, yes, 1.0))
            attempts.append(_attempt(sp, no, "no", r, no_heard_as, no_heard_as, 1.0))
    # c: "close hand" heard as "half hand"; c's "no" heard as "close hand", which replaces
    # the waiting command and is asked about in turn; c's "yes" then does it: a first try.
    c = C.Speaker("en-029", "m5")
    attempts += [
        _attempt(c, close, "close hand", 0, half, half, 1.0),
        _attempt(c, yes, "yes", 0, yes, yes, 1.0),
        _attempt(c, no, "no", 0, close, close, 1.0),
    ]
    cond = E.Condition("quiet", attempts)
    fig = cond.confirm_figures(0.5, 0.8)
    assert fig["trials"] == 4 and fig["out_of_grammar"] == 1
    assert fig["first_try_rate"] == pytest.approx(2 / 4)
    assert fig["mean_attempts"] == pytest.approx(4 / 3)  # 1, 2 and 1 attempts
    assert fig["never_understood"] == 1 and fig["false_commands"] == 1
    assert fig["prompts"] == 7 and fig["out_of_grammar_prompts"] == 1
    # Asking about nothing the rules turned down: a's "close hand" is lost, the rest is the same.
    strict = cond.confirm_figures(0.5, 1.01)
    assert strict["first_try_rate"] == pytest.approx(1 / 4) and strict["never_understood"] == 2
    assert strict["false_commands"] == 1 and strict["prompts"] == 6
    # Without confirmation the same decodes do wrong things 7 times: C19 for a and for b,
    # "half hand" for the phrase and for c, b's "no" (said as a command) heard as "yes"
    # twice and c's as "close hand".
    assert cond.figures(0.5)["false_commands"] == 7


def test_voice_run_grasp_command_runs_a_grasp(tmp_path: Path) -> None:
    done = run(
        "voice", "run", "--text", "grasp c twenty two at two point five", "--json", cwd=tmp_path
    )
    assert done.returncode == 0, done.stderr
    data = json.loads(done.stdout)
    assert data["commands"][0]["command"] == "grasp C22 at 2.5"
    (grasp,) = data["grasps"]
    assert grasp["success"] is True


def _handctl() -> list[str]:
    import sys

    return [sys.executable, "-m", "handctl"]


def _write_wav(path: Path, samples: np.ndarray, rate: int, channels: int = 1) -> None:
    with wave.open(str(path), "wb") as w:
        w.setnchannels(channels)
        w.setsampwidth(2)
        w.setframerate(rate)
        w.writeframes(np.ascontiguousarray(samples, dtype="<i2").tobytes())


def test_file_names_and_typed_text_with_brackets_are_shown_as_they_are(tmp_path: Path) -> None:
    """Square brackets are rich's markup: a WAV named "[bold]b.wav" was listed as "b.wav",
    and a closing tag ("x[/y].wav", a line "close hand [/b]") ended the command with a
    MarkupError after the session had run, its table never shown."""
    (tmp_path / "x[").mkdir()
    for name in ("[bold]b.wav", "x[/y].wav"):
        _write_wav(tmp_path / name, np.zeros(8000, dtype=np.int16), 16000)
    done = run("voice", "recognize", "[bold]b.wav", "x[/y].wav", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert "[bold]b.wav" in done.stdout and "x[/y].wav" in done.stdout
    done = run("voice", "run", "--text", "close hand [/b]", "--text", "[red]stop", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert "close hand [/b]" in done.stdout and "[red]stop" in done.stdout
    assert "close hand [/b]: not understood" in done.stderr  # the line said as it happens


def test_voice_recognize_json_and_resampling(tmp_path: Path, synth: C.Synthesizer) -> None:
    speaker = C.DEV_SPEAKERS[0]
    clean = synth.speech("close hand", speaker, C.RENDITIONS[0])
    at_8k = tmp_path / "close-8k.wav"
    subprocess.run(["sox", str(clean), "-r", "8000", "-c", "2", str(at_8k)], check=True)
    assert read_wav(at_8k).size == pytest.approx(read_wav(clean).size, rel=0.01)
    oog = synth.speech("turn on the light", speaker, C.RENDITIONS[0])
    done = run("voice", "recognize", str(clean), str(at_8k), str(oog), "--json", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    rows = json.loads(done.stdout)
    assert [set(r) for r in rows] == [{"file", "command", "confidence"}] * 3
    assert [r["file"] for r in rows] == [str(clean), str(at_8k), str(oog)]
    assert rows[0]["command"] == "close hand"
    assert rows[1]["command"] in ("close hand", None)  # never another command
    assert rows[2]["command"] is None
    assert all(0.0 <= r["confidence"] <= 1.0 for r in rows)


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["voice", "recognize", "missing.wav"], "'missing.wav' does not exist"),
        (["voice", "recognize", "notes.wav"], "is not a sound file (Format not recognised)"),
        (["voice", "recognize", "empty.wav"], "holds no audio"),
        (["voice", "recognize", "--threshold", "2", "empty.wav"], "--threshold 2.0"),
        (["voice", "run", "--wav", "missing.wav"], "'missing.wav' does not exist"),
        (["voice", "run", "--text", "stop", "--wav", "x.wav"], "give one input"),
        (["voice", "run", "--text", "stop", "--hand", "H9"], "H9"),
        (["voice", "run", "--text", "stop", "--confirm-threshold", "0.5"], "with --confirm"),
        (["voice", "run", "--confirm", "--confirm-threshold", "-1"], "-1.0 is outside 0..1"),
    ],
)
def test_bad_input_is_one_line(tmp_path: Path, args: list[str], needle: str) -> None:
    (tmp_path / "notes.wav").write_text("not audio\n")
    _write_wav(tmp_path / "empty.wav", np.zeros(0, dtype=np.int16), 16000)
    done = run(*args, cwd=tmp_path)
    assert done.returncode == 2, done.stdout + done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("handctl: error: "), done.stderr
    assert needle in lines[0]
    assert done.stdout == ""


@pytest.mark.parametrize(
    ("args", "message"),
    [
        # Path('') is '.': each was "WAV file '.' is a directory, not a file" (or "list
        # file", "MLLR file"), a value the user never typed (an unset shell variable).
        (["recognize", ""], "WAV file '' is empty; give a sound file to recognise"),
        (["recognize", "--mllr", "", "x.wav"], "--mllr '' is empty; give the transform"),
        (["run", "--wav", ""], "--wav '' is empty; give a sound file to recognise"),
        (["adapt", "--out", "a.mat", "--list", ""], "--list '' is empty; give a file of"),
        (["adapt", "--out", "a.mat", "--wav", "", "--text", "stop"], "--wav '' is empty"),
        # --text '' ran a session and said ": not understood", exit 0
        (["run", "--text", ""], "--text '' is empty; give a command"),
        (["run", "--text", "stop", "--text", " "], "--text ' ' is empty; give a command"),
    ],
)
def test_an_empty_value_is_refused_as_given(tmp_path: Path, args: list[str], message: str) -> None:
    done = run("voice", *args, cwd=tmp_path)
    assert done.returncode == 2, done.stdout + done.stderr
    assert done.stdout == ""
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"handctl: error: {message}"), done.stderr
    assert list(tmp_path.iterdir()) == []


def test_a_blank_line_on_standard_input_is_still_skipped(tmp_path: Path) -> None:
    """Unlike an empty --text, a blank line typed or piped between commands is no command."""
    done = _voice_run_stdin(tmp_path, "\nstop\n  \n")
    assert done.returncode == 0, done.stderr
    assert [c["input"] for c in json.loads(done.stdout)["commands"]] == ["stop"]


@pytest.mark.parametrize(
    "sox_args",
    [
        ["-b", "24"],
        ["-b", "32", "-e", "signed-integer"],
        ["-b", "32", "-e", "floating-point"],
        ["-b", "64", "-e", "floating-point"],
        ["-c", "3"],
        ["-b", "8", "-e", "unsigned-integer", "-r", "48000", "-c", "2"],
        ["-e", "a-law"],
        ["-e", "mu-law"],
        ["-t", "flac"],
    ],
    ids=["s24", "s32", "f32", "f64", "3ch", "u8-48k-stereo", "alaw", "ulaw", "flac"],
)
def test_read_wav_takes_what_sox_and_editors_write(
    tmp_path: Path, synth: C.Synthesizer, sox_args: list[str]
) -> None:
    """24/32-bit and multichannel files come as WAVE_FORMAT_EXTENSIBLE (Python's wave
    module refused them all), float WAV is what audio editors export by default; A-law,
    mu-law (telephony) and FLAC are read too (libsndfile)."""
    clean = synth.speech("close hand", C.DEV_SPEAKERS[0], C.RENDITIONS[0])
    other = tmp_path / "other.wav"
    subprocess.run(["sox", str(clean), *sox_args, str(other)], check=True)
    a, b = read_wav(clean).astype(np.float64), read_wav(other).astype(np.float64)
    assert b.size == pytest.approx(a.size, abs=2)
    n = min(a.size, b.size)
    # the same audio within 8-bit (or A-law) quantisation, and resampling to 48 kHz and back
    assert np.abs(a[:n] - b[:n]).max() < 0.02 * 32768


def _chunk(cid: bytes, body: bytes) -> bytes:
    import struct

    return cid + struct.pack("<I", len(body)) + body + b"\0" * (len(body) & 1)


def test_read_wav_skips_extra_chunks_and_reads_a_file_cut_short(tmp_path: Path) -> None:
    import struct

    rng = np.random.default_rng(0)
    x = (rng.standard_normal(1600) * 3000).astype("<i2")
    plain = tmp_path / "plain.wav"
    _write_wav(plain, x, 16000)
    fmt = struct.pack("<HHIIHH", 1, 1, 16000, 32000, 2, 16)
    body = (
        b"WAVE"
        + _chunk(b"fmt ", fmt)
        + _chunk(b"LIST", b"INFOINAM\x05\0\0\0test\0")
        + _chunk(b"fact", struct.pack("<I", x.size))
        + _chunk(b"data", x.tobytes())
    )
    extra = tmp_path / "extra.wav"
    extra.write_bytes(b"RIFF" + struct.pack("<I", len(body)) + body)
    assert np.array_equal(read_wav(extra), read_wav(plain))
    cut = tmp_path / "cut.wav"  # an interrupted recording, cut inside a sample
    cut.write_bytes(plain.read_bytes()[:1001])
    assert np.array_equal(read_wav(cut), read_wav(plain)[: (1001 - 44) // 2])


def _feed_fifo(path: Path, data: bytes, times: int = 1) -> None:
    """Make ``path`` a named pipe and write ``data`` into it ``times`` times, one reader
    each, from a thread (as ``<(sox ...)`` or ``arecord`` would feed it)."""
    import threading

    os.mkfifo(path)

    def feed() -> None:
        for _ in range(times):
            with path.open("wb") as f:
                f.write(data)

    threading.Thread(target=feed, daemon=True).start()


def test_a_wav_from_a_pipe_is_read_once(tmp_path: Path) -> None:
    """`voice recognize <(sox ...)` said a valid WAV was "not a sound file (Format not
    recognised)": read_wav took its first byte to see whether it was empty, then libsndfile
    opened the pipe again; and `voice run --wav` read every file twice (checked, then
    decoded), so from a pipe the second read waited for ever."""
    x = (np.sin(np.arange(4000) / 5.0) * 3000).astype(np.int16)
    plain = tmp_path / "plain.wav"
    _write_wav(plain, x, 16000)
    _feed_fifo(tmp_path / "pipe.wav", plain.read_bytes())
    import threading

    got: list[np.ndarray] = []  # a reader that opens the pipe twice waits for ever: a thread
    reader = threading.Thread(target=lambda: got.append(read_wav(tmp_path / "pipe.wav")))
    reader.daemon = True
    reader.start()
    reader.join(timeout=30)
    assert got and np.array_equal(got[0], read_wav(plain))
    _feed_fifo(tmp_path / "run.wav", plain.read_bytes())
    done = subprocess.run(
        [*_handctl(), "voice", "run", "--wav", "run.wav", "--json"],
        capture_output=True, text=True, cwd=tmp_path, timeout=120,
        env={**os.environ, "HANDCTL_DATA_DIR": str(tmp_path / "data")},
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert [c["input"] for c in json.loads(done.stdout)["commands"]] == ["run.wav"]


def test_read_wav_takes_a_file_whose_name_is_not_utf8(tmp_path: Path) -> None:
    """A name in another encoding (Latin-1 "\xe9", from an old archive or a Windows share)
    was refused as "not a sound file ('utf-8' codec can't encode character ...)"."""
    x = (np.sin(np.arange(4000) / 5.0) * 3000).astype(np.int16)
    plain = tmp_path / "plain.wav"
    _write_wav(plain, x, 16000)
    latin1 = tmp_path / os.fsdecode(b"caf\xe9.wav")
    latin1.write_bytes(plain.read_bytes())
    assert np.array_equal(read_wav(latin1), read_wav(plain))


@pytest.mark.parametrize(
    ("make", "needle"),
    [
        ("header", "No 'data' chunk marker"),
        ("mp3", "Format not recognised"),
        ("nodata", "No 'data' chunk marker"),
        ("rate", "its header says 3 Hz); allowed: a sound file libsndfile reads"),
        ("zero", "holds no audio"),
    ],
)
def test_unusable_wav_is_one_line_naming_the_file_and_what_is_allowed(
    tmp_path: Path, make: str, needle: str
) -> None:
    ok = tmp_path / "ok.wav"
    _write_wav(ok, (np.sin(np.arange(8000) / 5.0) * 3000).astype(np.int16), 16000)
    bad = tmp_path / "bad file é.wav"
    if make == "header":
        bad.write_bytes(ok.read_bytes()[:30])
    elif make == "mp3":
        bad.write_bytes(b"ID3\x03\0\0\0\0\0\x0a" + bytes(100))
    elif make == "nodata":
        bad.write_bytes(ok.read_bytes()[:36])
    elif make == "rate":  # a corrupt rate: resampled as given, it took gigabytes
        head = bytearray(ok.read_bytes())
        head[24:32] = np.array([3, 6], "<u4").tobytes()
        bad.write_bytes(bytes(head))
    else:
        _write_wav(bad, np.zeros(0, dtype=np.int16), 16000)
    for args in (["recognize", str(ok), bad.name], ["run", "--wav", bad.name]):
        done = run("voice", *args, cwd=tmp_path)
        assert done.returncode == 2, done.stdout + done.stderr
        lines = done.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("handctl: error: "), done.stderr
        assert f"'{bad.name}'" in lines[0] and needle in lines[0]
        if make != "zero":
            assert "allowed: a sound file libsndfile reads" in lines[0]
        assert done.stdout == ""


def test_recognize_reports_progress_within_a_file(
    recognizer: Recognizer, synth: C.Synthesizer
) -> None:
    """A long file is one utterance; the bar moves with its decodes, not only at its end."""
    samples = read_wav(synth.speech("close hand", C.DEV_SPEAKERS[0], C.RENDITIONS[0]))
    seen: list[float] = []
    with_bar = recognizer.recognize(samples, seen.append)
    assert with_bar.command == recognizer.recognize(samples).command == VoiceCommand("close")
    assert seen == sorted(seen) and seen[-1] == 1.0 and len(seen) >= 3 and seen[0] < 1.0
    seen.clear()
    recognizer.recognize(np.zeros(8000, dtype=np.int16), seen.append)  # rejected early
    assert seen[-1] == 1.0


def test_a_wav_far_longer_than_a_command_is_warned_about(
    capsys: pytest.CaptureFixture[str],
) -> None:
    from handctl_voice.cli import _warn_if_long

    from handctl.cli.output import Output

    _warn_if_long(Output(True), Path("long.wav"), np.zeros(16000 * 29, dtype=np.int16))
    assert capsys.readouterr().err == ""
    _warn_if_long(Output(True), Path("long.wav"), np.zeros(16000 * 600, dtype=np.int16))
    err = capsys.readouterr().err
    assert "warning: WAV file 'long.wav' is 600 s long" in err


# -- speaker adaptation (MLLR) ---------------------------------------------------------------
# Adaptation data: two development speakers (never test speakers) reading the fixed commands
# twice; the adapted recogniser is then tried on two other development speakers.
ADAPT_SPEAKERS = (C.DEV_SPEAKERS[1], C.DEV_SPEAKERS[7])
CHECK_SPEAKERS = (C.DEV_SPEAKERS[3], C.DEV_SPEAKERS[6])
FIXED = [VoiceCommand(k) for k in ("close", "half", "open", "stop", "yes", "no")]


@pytest.fixture(scope="module")
def adapted(
    synth: C.Synthesizer, tmp_path_factory: pytest.TempPathFactory
) -> tuple[Path, dict[str, object]]:
    """``handctl voice adapt --list`` on 24 generated recordings: (transform, --json)."""
    work = tmp_path_factory.mktemp("adapt")
    samples = E.adaptation_samples(synth, ADAPT_SPEAKERS, FIXED, renditions=2)
    listing = work / "list.tsv"
    listing.write_text("# wav\ttranscript\n" + "".join(f"{s.wav}\t{s.text}\n" for s in samples))
    done = run("voice", "adapt", "--list", str(listing), "--out", str(work), "--json", cwd=work)
    assert done.returncode == 0, done.stderr
    return work / "mllr_matrix", json.loads(done.stdout)


def test_voice_adapt_writes_a_transform_that_fits_its_data_better(
    adapted: tuple[Path, dict[str, object]],
) -> None:
    path, data = adapted
    assert set(data) == {
        "out",
        "utterances",
        "words",
        "speech_s",
        "score_before_per_frame",
        "score_after_per_frame",
        "pronunciations",
        "unaligned",
    }
    assert data["out"] == str(path) and data["utterances"] == 24 and data["unaligned"] == []
    assert data["words"] == 2 * 2 * sum(len(spoken(c).split()) for c in FIXED)
    # One class, three streams of 13 (the en-us model's 1s_c_d_dd features).
    assert path.read_text().split()[:3] == ["1", "3", "13"]
    # Fitted to this speech, the model explains it better than before.
    assert data["score_after_per_frame"] > data["score_before_per_frame"]


def test_adapted_recognizer_changes_scores_and_keeps_commands(
    adapted: tuple[Path, dict[str, object]], recognizer: Recognizer, synth: C.Synthesizer
) -> None:
    path, _ = adapted
    rec = Recognizer(IDS, mllr=path)
    assert rec.fingerprint != recognizer.fingerprint
    right = wrong = 0
    gaps = []
    for sp in CHECK_SPEAKERS:
        for cmd in FIXED:
            audio = read_wav(synth.speech(spoken(cmd), sp, C.RENDITIONS[0]))
            a, u = rec.recognize(audio), recognizer.recognize(audio)
            gaps.append((a.details["score_gap"], u.details["score_gap"]))
            right += a.command == cmd
            wrong += a.command is not None and a.command != cmd
    assert all(g_a != g_u for g_a, g_u in gaps)  # the transform reached the acoustic scores
    assert wrong == 0
    assert right >= MIN_ADAPTED_RIGHT, right


MIN_ADAPTED_RIGHT = 10
"""Of the 12 check utterances: a little under what this slice gives (12, unadapted 10)."""


def test_fingerprint_follows_the_transform_content(
    adapted: tuple[Path, dict[str, object]], tmp_path: Path
) -> None:
    path, _ = adapted
    copy = tmp_path / "copy_of_mllr"
    copy.write_bytes(path.read_bytes())
    other = tmp_path / "other_mllr"
    # The same transform with a shifted bias: another transform, another fingerprint.
    lines = path.read_text().splitlines()
    lines[3 + 13] = " ".join(f"{float(v) + 0.5:.6f}" for v in lines[3 + 13].split())
    other.write_text("\n".join(lines) + "\n")
    a, b, c = (Recognizer(IDS, mllr=p).fingerprint for p in (path, copy, other))
    assert a == b and a != c


def test_voice_recognize_with_mllr(
    adapted: tuple[Path, dict[str, object]], synth: C.Synthesizer, tmp_path: Path
) -> None:
    path, _ = adapted
    clean = synth.speech("open hand", CHECK_SPEAKERS[0], C.RENDITIONS[0])
    done = run("voice", "recognize", str(clean), "--mllr", str(path), "--json", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout)[0]["command"] == "open hand"


def test_each_front_end_has_the_thresholds_chosen_for_it() -> None:
    """--mllr with --denoise took the adapted thresholds (the pair was unmeasured); each of
    the four recognisers now has its own pair, chosen on the development speakers."""
    from handctl_voice.recognizer import default_thresholds

    pairs = {(a, d): default_thresholds(a, d) for a in (False, True) for d in (False, True)}
    assert len(set(pairs.values())) == 4
    assert pairs[False, False] == (DEFAULT_THRESHOLD, CONFIRM_THRESHOLD)
    assert pairs[True, False] == (ADAPTED_THRESHOLD, ADAPTED_CONFIRM_THRESHOLD)
    for rule, confirm in pairs.values():
        assert 0.0 < rule < 1.0 and 0.0 < confirm < 1.0


def test_an_adapted_recognizer_takes_the_adapted_thresholds_unless_given_one(
    adapted: tuple[Path, dict[str, object]], synth: C.Synthesizer, tmp_path: Path
) -> None:
    """The unadapted model's thresholds do not carry over to a transform: without
    --threshold / --confirm-threshold, --mllr brings the ones chosen for adapted models."""
    path, _ = adapted
    assert Recognizer(IDS, mllr=path).threshold == ADAPTED_THRESHOLD != DEFAULT_THRESHOLD
    assert Recognizer(IDS, 0.3, mllr=path).threshold == 0.3
    assert Recognizer(IDS).threshold == DEFAULT_THRESHOLD
    clip = synth.speech("open hand", CHECK_SPEAKERS[0], C.RENDITIONS[0])

    def thresholds(*extra: str) -> tuple[float | None, float | None]:
        done = run("voice", "run", "--wav", str(clip), *extra, "--json", cwd=tmp_path)
        assert done.returncode == 0, done.stderr
        data = json.loads(done.stdout)
        return data["threshold"], data["confirm_threshold"]

    assert thresholds("--mllr", str(path), "--confirm") == (
        ADAPTED_THRESHOLD,
        ADAPTED_CONFIRM_THRESHOLD,
    )
    given = ("--threshold", "0.7", "--confirm", "--confirm-threshold", "0.9")
    assert thresholds("--mllr", str(path), *given) == (0.7, 0.9)


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--wav", "missing.wav", "--text", "close hand"], "'missing.wav' does not exist"),
        (["--wav", "ok.wav", "--text", "  "], "transcript of 'ok.wav' is empty"),
        (["--wav", "ok.wav", "--text", "close hnad"], "'hnad' are not in the pronunciation"),
        (["--wav", "ok.wav"], "1 --wav but 0 --text"),
        (["--list", "bad.tsv"], "line 1: 'ok.wav close hand' is not WAV<TAB>transcript"),
        (["--list", "nolist.tsv"], "list file 'nolist.tsv' does not exist"),
        (["--wav", "ok.wav", "--text", "close hand"], "too little to adapt to"),
        # Sentence punctuation and case are not words: this one gets as far as the speech.
        (["--wav", "ok.wav", "--text", '"Close hand."'], "too little to adapt to"),
        (["--wav", "ok.wav", "--text", "grasp C22 at 2.5"], "'2.5', 'c22' are not in the"),
        # ... and the message spells the command out as it would have been said.
        (
            ["--wav", "ok.wav", "--text", "grasp C22 at 2.5"],
            "grasp C22 at 2.5 -> grasp c twenty two at two point five')",
        ),
        (["--wav", "ok.wav", "--text", "grasp C22 at 2.5 inches"], "two point five inches')"),
        # ... unless the grammar cannot say it: the generic example (it was a ValueError)
        (["--wav", "ok.wav", "--text", "grasp C22 at 12"], "out: 'grasp c twenty two at two point"),
        (["--wav", "ok.wav", "--text", "grasp C22 at -2"], "'-2', 'c22' are not in the"),
        # (2.55 is not said "two point six")
        (["--wav", "ok.wav", "--text", "grasp C22 at 2.55"], "out: 'grasp c twenty two at two"),
        # A spreadsheet's TSV (trailing tab per empty column), CRLF and a BOM are read.
        (["--list", "sheet.tsv"], "too little to adapt to"),
        (["--list", "tabs.tsv"], "line 2: 'ok.wav\\tclose\\thand' is not WAV<TAB>transcript"),
        ([], "no recordings given"),
    ],
)
def test_voice_adapt_bad_input_is_one_line_and_writes_nothing(
    tmp_path: Path, synth: C.Synthesizer, args: list[str], needle: str
) -> None:
    wav = synth.speech("close hand", C.DEV_SPEAKERS[0], C.RENDITIONS[0])
    (tmp_path / "ok.wav").write_bytes(wav.read_bytes())
    (tmp_path / "bad.tsv").write_text("ok.wav close hand\n")
    (tmp_path / "sheet.tsv").write_bytes(b"\xef\xbb\xbfok.wav\tClose hand.\t\t\r\n")
    (tmp_path / "tabs.tsv").write_text("ok.wav\tclose hand\nok.wav\tclose\thand\n")
    done = run("voice", "adapt", *args, "--out", "out.mllr", cwd=tmp_path)
    assert done.returncode == 2, done.stdout + done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("handctl: error: "), done.stderr
    assert needle in lines[0]
    assert not (tmp_path / "out.mllr").exists()
    assert [p.name for p in tmp_path.iterdir() if "mllr" in p.name] == []


@pytest.mark.parametrize(
    ("out", "needle"),
    [
        ("ok.wav", "--out 'ok.wav' is the recording 'ok.wav'"),
        ("./me.tsv", "--out './me.tsv' is the list file 'me.tsv'"),
    ],
)
def test_voice_adapt_never_writes_its_transform_over_one_of_its_inputs(
    tmp_path: Path, out: str, needle: str
) -> None:
    """`--out` naming a recording or the list file would have replaced it with the
    transform (the user's recording lost); refused first, in one line, both left as they
    were."""
    noise = np.random.default_rng(0).normal(0, 2000, 16000).astype(np.int16)
    _write_wav(tmp_path / "ok.wav", noise, 16000)
    (tmp_path / "me.tsv").write_text("ok.wav\tclose hand\n")
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    done = run("voice", "adapt", "--list", "me.tsv", "--out", out, cwd=tmp_path)
    assert done.returncode == 2, done.stdout + done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("handctl: error: "), done.stderr
    assert needle in lines[0]
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir()} == before


def test_adapt_spells_out_a_typed_transcript_only_when_the_grammar_can_say_it() -> None:
    """The hint for a transcript typed with digits spelled its command out; an object the
    grammar cannot name (a catalog's C60) raised ValueError from it instead."""
    from types import SimpleNamespace

    from handctl_voice.adapt import Sample, _spelled_example

    rec = SimpleNamespace(
        object_ids=["C22", "C60"],
        decoder=SimpleNamespace(lookup_word=lambda w: None if any(c.isdigit() for c in w) else w),
    )

    def hint(text: str) -> str:
        return _spelled_example([Sample(Path("a.wav"), text)], [text.lower().split()], rec)

    assert hint("grasp C22 at 2") == "grasp C22 at 2 -> grasp c twenty two at two"
    assert hint("grasp C60 at 2") == "grasp c twenty two at two point five"


FAKE_SOUNDDEVICE = {
    "no sounddevice": "raise ModuleNotFoundError(\"No module named 'sounddevice'\")\n",
    "no PortAudio": 'raise OSError("PortAudio library not found")\n',
    "no input device": (
        "class PortAudioError(Exception):\n    pass\n\n\n"
        "def query_devices(kind=None):\n"
        '    raise PortAudioError("Error querying device -1")\n\n\n'
        "def RawInputStream(**kw):\n"
        '    raise PortAudioError("Error querying device -1")\n'
    ),
}


@pytest.mark.parametrize(
    ("case", "needle"),
    [
        ("no sounddevice", "--mic needs sounddevice (No module named 'sounddevice'); install"),
        ("no PortAudio", "--mic needs the PortAudio library (sounddevice: PortAudio library"),
        ("no input device", "cannot open the microphone: Error querying device -1"),
    ],
)
def test_voice_run_mic_without_a_microphone_fails_in_one_line_before_the_hand_opens(
    tmp_path: Path, case: str, needle: str
) -> None:
    """No sounddevice (or PortAudio), or no input device: one line, before the hand is
    opened (it was opened, and a serial hand reset, before the listening thread failed).
    A stand-in sounddevice module on PYTHONPATH plays each machine; the serial port does
    not exist, so a hand opened first would fail on it instead."""
    fake = tmp_path / "fake"
    fake.mkdir()
    (fake / "sounddevice.py").write_text(FAKE_SOUNDDEVICE[case])
    done = run("voice", "run", "--mic", "--backend", "serial", "--port", str(tmp_path / "nohand"),
               cwd=tmp_path, env={"PYTHONPATH": str(fake)})  # fmt: skip
    assert done.returncode == 2, done.stdout + done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"handctl: error: {needle}"), done.stderr


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["voice", "recognize", "ok.wav", "--mllr", "nope"], "MLLR file 'nope' does not exist"),
        (["voice", "recognize", "ok.wav", "--mllr", "ok.wav"], "is not an MLLR transform"),
        (["voice", "recognize", "ok.wav", "--mllr", "wrong"], "cannot be used with"),
        (["voice", "run", "--text", "stop", "--mllr", "wrong"], "give it with --wav or --mic"),
        (["voice", "run", "--wav", "ok.wav", "--mllr", "nope"], "'nope' does not exist"),
    ],
)
def test_bad_mllr_is_one_line(
    tmp_path: Path, synth: C.Synthesizer, args: list[str], needle: str
) -> None:
    wav = synth.speech("close hand", C.DEV_SPEAKERS[0], C.RENDITIONS[0])
    (tmp_path / "ok.wav").write_bytes(wav.read_bytes())
    (tmp_path / "wrong").write_text("1\n3\n13\n1 2 3\n")  # looks like one, is cut short
    done = run(*args, cwd=tmp_path)
    assert done.returncode == 2, done.stdout + done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("handctl: error: "), done.stderr
    assert needle in lines[0]


def test_mllr_given_as_the_folder_adapt_wrote_into_names_the_file_in_it(tmp_path: Path) -> None:
    """`voice adapt --out adapt/` writes adapt/mllr_matrix (docs/voice.md); `--mllr adapt/`
    said only that it is a directory."""
    from handctl_voice.recognizer import MllrError, read_mllr

    (tmp_path / "adapt").mkdir()
    with pytest.raises(MllrError, match=r"is a directory, not a file$"):
        read_mllr(tmp_path / "adapt")
    (tmp_path / "adapt" / "mllr_matrix").write_text("1\n3\n13\n")
    inside = repr(str(tmp_path / "adapt" / "mllr_matrix"))
    with pytest.raises(
        MllrError, match=re.escape(f"is a directory; give the transform in it, {inside}")
    ):
        read_mllr(tmp_path / "adapt")


def test_mllr_file_whose_name_is_not_utf8_is_read(tmp_path: Path) -> None:
    """pocketsphinx takes the transform's name as UTF-8: a Latin-1 name ended `voice
    recognize --mllr` with "UnicodeEncodeError". Its content is what is judged now (this one
    is cut short, so it cannot be used: one line)."""
    from handctl_voice.recognizer import MllrError

    bad = tmp_path / os.fsdecode(b"m\xe9.mllr")
    bad.write_text("1\n3\n13\n1 2 3\n")
    with pytest.raises(MllrError, match="cannot be used with pocketsphinx's en-us model"):
        Recognizer(IDS, mllr=bad)


def test_missing_cmu_tools_are_named(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    from handctl_voice import adapt as A

    monkeypatch.setattr(A, "TOOL_DIRS", ())
    monkeypatch.setenv("PATH", str(tmp_path))
    with pytest.raises(A.AdaptError, match=r"bw, mllr_solve not found .*sphinxtrain"):
        A.find_tools()


def test_mixture_weights_from_sendump_are_the_decoder_weights(tmp_path: Path) -> None:
    from handctl_voice.adapt import mixture_weights_from_sendump
    from handctl_voice.recognizer import model_dir

    out = tmp_path / "mixture_weights"
    n_sen, n_feat, n_den = mixture_weights_from_sendump(model_dir() / "sendump", out)
    raw = out.read_bytes()
    start = raw.index(b"endhdr\n") + len(b"endhdr\n")
    assert start % 4 == 0 and int.from_bytes(raw[start : start + 4], "little") == 0x11223344
    dims = np.frombuffer(raw, "<u4", count=4, offset=start + 4)
    assert list(dims) == [n_sen, n_feat, n_den, n_sen * n_feat * n_den]
    w = np.frombuffer(raw, "<f4", offset=start + 20).reshape(n_sen, n_feat, n_den)
    # en-us: 5126 senones, 3 streams, 128 densities; every senone's weights a distribution.
    assert (n_sen, n_feat, n_den) == (5126, 3, 128)
    assert np.allclose(w.sum(axis=2), 1.0, atol=1e-5) and (w > 0).all()


def test_voice_adapt_leaves_out_a_recording_that_does_not_fit(
    synth: C.Synthesizer, tmp_path: Path
) -> None:
    samples = E.adaptation_samples(synth, ADAPT_SPEAKERS[:1], FIXED, renditions=2)
    hiss = tmp_path / "hiss.wav"
    _write_wav(hiss, np.random.default_rng(0).normal(0, 2000, 16000).astype(np.int16), 16000)
    args = [a for s in samples for a in ("--wav", str(s.wav), "--text", s.text)]
    out = tmp_path / "me.mllr"
    done = run(
        "voice", "adapt", *args, "--wav", str(hiss), "--text", "grasp c one at two inches",
        "--out", str(out), "--json", cwd=tmp_path,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    data = json.loads(done.stdout)
    assert data["unaligned"] == [str(hiss)] and data["utterances"] == len(samples)
    said = done.stderr.replace("\n", "")  # rich may fold a long path at the terminal width
    assert "left out" in said and str(hiss) in said
    assert Recognizer(IDS, mllr=out).fingerprint != Recognizer(IDS).fingerprint


def test_adapt_out_written_as_a_folder_is_one_even_before_it_exists(tmp_path) -> None:
    from handctl_voice.adapt import resolve_output

    from handctl.errors import HandctlError

    assert resolve_output(tmp_path) == tmp_path / "mllr_matrix"
    assert resolve_output(tmp_path / "me.mllr") == tmp_path / "me.mllr"
    # "adapt/" names a folder: never a file called adapt beside it.
    with pytest.raises(HandctlError, match="does not exist"):
        resolve_output(f"{tmp_path / 'adapt'}/")
    (tmp_path / "adapt").mkdir()
    assert resolve_output(f"{tmp_path / 'adapt'}/") == tmp_path / "adapt" / "mllr_matrix"
