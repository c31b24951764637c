"""``handctl voice ...``: recognise WAV files, and run voice commands on a hand.

Mounted by handctl's CLI from this plugin's :meth:`VoiceCommands.commands`. Commands stay
thin: they check their inputs, then call the recogniser or :func:`handctl.modality.run_modality`.
"""

from __future__ import annotations

import contextlib
import sys
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer
from rich.markup import escape

from handctl.errors import HandctlError
from handctl.plugin_cli import (
    BaudOpt,
    CalibrationOpt,
    HandOpt,
    JsonOpt,
    Output,
    PaceOpt,
    PortOpt,
    ProtocolOpt,
    SeedOpt,
    backend_options,
    check_backend,
)

if TYPE_CHECKING:
    from rich.console import Console

    from handctl_voice import Heard

app = typer.Typer(
    name="voice",
    help=(
        "Voice commands: recognise WAV files offline, drive a hand by voice or text, "
        "adapt the recogniser to a speaker."
    ),
    no_args_is_help=True,
    add_completion=False,
)

ThresholdOpt = Annotated[
    float | None,
    typer.Option(
        "--threshold",
        help="Rejection threshold 0..1 (default: the one chosen on the development corpus, "
        "another with --mllr).",
    ),
]


MllrOpt = Annotated[
    str | None,
    typer.Option(
        "--mllr",
        help="MLLR transform made by `handctl voice adapt` (default: the unadapted model).",
    ),
]


DenoiseOpt = Annotated[
    bool,
    typer.Option(
        "--denoise",
        help="Enhance speech with DeepFilterNet3 before decoding: for loud background noise "
        "(measured better in 10 dB noise, worse in quiet; docs/voice.md).",
    ),
]


WAV_GIVE = "a sound file to recognise"
"""What an empty WAV file name is refused for wanting."""


def _given(text: str | Path, what: str, allowed: str) -> Path:
    """``text`` as a path, refusing an empty one: Path("") is the working directory, so
    ``voice recognize ''`` (an unset shell variable) said "WAV file '.' is a directory", a
    value the user never typed. A Path (a caller in Python) is taken as it is."""
    if isinstance(text, Path):
        return text
    if not text.strip():
        raise HandctlError(f"{what} {text!r} is empty; give {allowed}")
    return Path(text)


def _mllr_path(text: str | None) -> Path | None:
    """The --mllr file named, refused in one line when empty (None: not given)."""
    if text is None:
        return None
    return _given(text, "--mllr", "the transform file `handctl voice adapt` wrote")


def _check_threshold(value: float | None) -> float | None:
    if value is not None and not 0.0 <= value <= 1.0:
        raise HandctlError(f"--threshold {value!r} is outside 0..1")
    return value


def _confirm_threshold(value: float | None, adapted: bool, denoised: bool) -> float | None:
    """``--confirm-threshold`` as the modality takes it (default: the one chosen for an
    ``adapted`` recogniser, a ``denoised`` one or a plain one); 1 means never (None)."""
    if value is None:
        from handctl_voice.recognizer import default_thresholds

        value = default_thresholds(adapted, denoised)[1]
    return None if value >= 1.0 else value


def _catalog_ids() -> list[str]:
    from handctl.objects import catalog

    return list(catalog())


def _warn_unspeakable(out: Output, ids: list[str]) -> None:
    """Warn (one line) about catalog objects speech cannot name: the grammar leaves them out
    (an object added to the catalog as "C60" or "MUG" was dropped without a word)."""
    from handctl_voice.grammar import MAX_SPOKEN_NUMBER, unspeakable_ids

    left_out = unspeakable_ids(ids)
    if left_out:
        out.warn(
            f"catalog objects {escape(', '.join(left_out))} cannot be said, so speech never "
            f"names them: an id is said as its letters then a number 0..{MAX_SPOKEN_NUMBER}, "
            "unlike any other id's; type them (voice run --text or standard input)"
        )


@app.command("recognize")
def recognize(
    files: Annotated[list[str], typer.Argument(help="WAV files (PCM; any rate, mono or not).")],
    threshold: ThresholdOpt = None,
    mllr: MllrOpt = None,
    denoise: DenoiseOpt = False,
    json_out: JsonOpt = False,
) -> None:
    """Recognise the command in each WAV file (null: not understood)."""
    from handctl_voice.recognizer import Recognizer, read_mllr, read_wav

    out = Output(json_out)
    threshold = _check_threshold(threshold)
    mllr_path = _mllr_path(mllr)
    if mllr_path is not None:
        read_mllr(mllr_path)
    paths = [_given(f, "WAV file", WAV_GIVE) for f in files]
    audio = [read_wav(f) for f in paths]  # every file checked before the model loads
    for f, samples in zip(paths, audio, strict=True):
        _warn_if_long(out, f, samples)
    ids = _catalog_ids()
    _warn_unspeakable(out, ids)
    rec = Recognizer(ids, threshold=threshold, mllr=mllr_path, denoise=denoise)
    results: list[dict[str, Any]] = []
    # The bar moves with the audio decoded, not the files: one long file is most of the work.
    total = float(sum(len(a) for a in audio))
    with out.progress("recognising") as progress:
        done = 0
        for f, samples in zip(paths, audio, strict=True):
            r = rec.recognize(samples, _share(progress, done / total, len(samples) / total))
            done += len(samples)
            results.append(
                {
                    "file": str(f),
                    "command": r.command.text if r.command is not None else None,
                    "confidence": round(r.confidence, 4),
                }
            )

    def render(console: Console) -> None:
        from rich.table import Table

        table = Table(title="voice commands", title_justify="left")
        table.add_column("file")
        table.add_column("command")
        table.add_column("confidence", justify="right")
        for row in results:
            # File names and what was typed are shown as they are, never read as rich's
            # markup ("[bold]b.wav" was listed as "b.wav"; "x[/y].wav" raised MarkupError).
            table.add_row(
                escape(row["file"]),
                escape(row["command"]) if row["command"] else "[dim]not understood[/]",
                f"{row['confidence']:.3f}",
            )
        console.print(table)

    out.result(results, render)


@app.command("run")
def run(
    hand: HandOpt = "H2",
    backend: Annotated[
        str, typer.Option("--backend", help="Hand backend (see `handctl plugins list`).")
    ] = "sim",
    port: PortOpt = None,
    protocol: ProtocolOpt = "firmware",
    baud: BaudOpt = 115200,
    calibration: CalibrationOpt = None,
    pace: PaceOpt = "realtime",
    text: Annotated[
        list[str] | None,
        typer.Option("--text", help="A command as text (repeatable), e.g. 'close hand'."),
    ] = None,
    wav: Annotated[
        list[str] | None, typer.Option("--wav", help="A WAV file to recognise (repeatable).")
    ] = None,
    mic: Annotated[
        bool, typer.Option("--mic", help="Listen to the default microphone (extra 'mic').")
    ] = False,
    confirm: Annotated[
        bool, typer.Option("--confirm", help="Commands that move the hand wait for 'yes'.")
    ] = False,
    threshold: ThresholdOpt = None,
    confirm_threshold: Annotated[
        float | None,
        typer.Option(
            "--confirm-threshold",
            help="With --confirm: confidence 0..1 at which a doubtful command that moves the "
            "hand is still asked about (default: chosen on the development corpus, another "
            "with --mllr; 1: never).",
        ),
    ] = None,
    mllr: MllrOpt = None,
    denoise: DenoiseOpt = False,
    seed: SeedOpt = 0,
    json_out: JsonOpt = False,
) -> None:
    """Execute voice commands on a hand as they come.

    Without --text, --wav or --mic, commands are read as text lines from standard input.
    """
    from handctl.modality import ModalityContext, run_modality
    from handctl.plugins import open_backend
    from handctl_voice import VoiceCommands

    out = Output(json_out)
    threshold = _check_threshold(threshold)
    if confirm_threshold is not None:
        if not confirm:
            raise HandctlError("--confirm-threshold applies with --confirm; give both")
        if not 0.0 <= confirm_threshold <= 1.0:
            raise HandctlError(f"--confirm-threshold {confirm_threshold!r} is outside 0..1")
    chosen = [n for n, v in (("--text", text), ("--wav", wav), ("--mic", mic)) if v]
    if len(chosen) > 1:
        raise HandctlError(f"give one input, not {' and '.join(chosen)}")
    for t in text or []:
        if not t.strip():
            # It ran a session that said ": not understood", exit 0. A blank line on standard
            # input is still skipped: there it is a gap between commands, not a command.
            raise HandctlError(f"--text {t!r} is empty; give a command, e.g. 'close hand'")
    wav_paths = [_given(f, "--wav", WAV_GIVE) for f in wav or []]
    mllr_path = _mllr_path(mllr)
    if mllr_path is not None:
        from handctl_voice.recognizer import MllrError, read_mllr

        if not (wav or mic):
            raise MllrError("--mllr adapts speech recognition; give it with --wav or --mic")
        read_mllr(mllr_path)  # a bad file fails in one line before the hand is opened
    if denoise:
        if not (wav or mic):
            raise HandctlError("--denoise cleans up speech; give it with --wav or --mic")
        from handctl_voice.denoise import check

        check()  # a missing runtime fails in one line before the hand is opened
    if mic:
        from handctl_voice.mic import check_microphone

        check_microphone()  # likewise no sounddevice, or no input device
    from handctl.profile import load_profile  # the plugin API (docs/plugins.md §6)

    profile = load_profile(hand)
    backend_name = check_backend(backend)
    options = backend_options(
        backend_name,
        seed=seed,
        gui=False,
        port=port,
        protocol=protocol,
        baud=baud,
        calibration=calibration,
        pace=pace,
    )
    ids = _catalog_ids()
    if wav or mic:
        _warn_unspeakable(out, ids)
    audio: list[Any] = []
    if wav:
        from handctl_voice.recognizer import read_wav

        for f in wav_paths:
            # A bad file fails in one line before the hand is opened. What is read is what is
            # decoded: read again at its turn, a file from a pipe (`<(sox ...)`) was gone.
            samples = read_wav(f)
            _warn_if_long(out, f, samples)
            audio.append(samples)
        source = None  # made with the progress bar it moves, below
    elif mic:
        source = _mic_source(ids, threshold, mllr_path, denoise)
    elif text:
        lines = list(text)
        source = _text_source(lambda: iter(lines), ids)
    else:
        source = _text_source(lambda: (ln for ln in sys.stdin if ln.strip()), ids)
        if sys.stdin.isatty():
            # At a terminal it sat silent, waiting for lines no one knew it wanted.
            out.note(
                "type a command a line (close hand, half hand, open hand, stop, grasp C22 at "
                "2.5); Ctrl-D ends the session"
            )

    from handctl_voice.recognizer import default_thresholds

    # What the session applies, for its record: typed text is not recognised (no threshold).
    applied = {
        "threshold": None
        if not (wav or mic)
        else (
            default_thresholds(mllr_path is not None, denoise)[0]
            if threshold is None
            else threshold
        ),
        "confirm_threshold": _confirm_threshold(confirm_threshold, mllr_path is not None, denoise)
        if confirm
        else None,
    }
    modality = VoiceCommands()
    hand_io = open_backend(backend_name, profile, options)
    # WAV files are decoded (a second or so each) as the session reaches them: a bar on
    # stderr shows how far it is (none with --json, for typed lines or a microphone).
    bar = out.progress(f"decoding {len(audio)} WAV files") if wav else contextlib.nullcontext(None)
    try:
        with bar as progress:
            if wav:
                source = _wav_source(wav_paths, audio, ids, threshold, mllr_path, denoise, progress)
            events: list[dict[str, Any]] = []

            def emit(kind: str, data: Any) -> None:
                events.append({"event": kind, **dict(data)})
                if json_out:
                    return
                if kind == "heard":
                    # One line per command, what was done with it; the modality's own
                    # answers ("say") only repeated it.
                    action = data["action"]
                    if action == "awaiting confirmation":
                        action += ": yes or no?"
                    out.note(f"[bold]{escape(data['input'])}[/]: {escape(action)}")
                elif kind != "say":
                    said = data.get("text", "") or dict(data)
                    out.note(f"[bold]{kind}[/]: {escape(str(said))}")

            ctx = ModalityContext(
                profile=profile,
                backend=hand_io,
                emit=emit,
                backend_name=backend_name,  # a saved grasp records the backend it was taught on
                options={
                    "source": source,
                    "confirm": confirm,
                    "confirm_threshold": applied["confirm_threshold"],
                    "scripted": not mic,
                },
            )
            try:
                report = run_modality(modality, ctx, realtime=mic)
            except KeyboardInterrupt:
                # Ctrl-C is how a live (--mic) session ends, and may end a scripted one: what
                # was heard and done so far is still the result (a grasp cut short is not).
                report = None
            final = {n: round(r.command_deg, 2) for n, r in hand_io.last_reading.motors.items()}
    finally:
        hand_io.close()
    data = {
        "hand": profile.name,
        "backend": backend_name,
        "commands": modality.log,
        "final_angles_deg": final,
        "grasps": [g.to_json() for g in report.grasps] if report is not None else [],
        "periods": report.periods if report is not None else None,
        "interrupted": report is None,
        **applied,
    }

    def render(console: Console) -> None:
        from rich.table import Table

        table = Table(title=f"{profile.name}: voice commands", title_justify="left")
        for col in ("input", "command", "confidence", "action"):
            table.add_column(col)
        for row in modality.log:
            table.add_row(
                escape(row["input"]),  # as typed or named, never markup ("close hand [/b]")
                escape(row["command"] or "-"),
                f"{row['confidence']:.3f}",
                escape(row["action"]),
            )
        console.print(table)
        console.print("final angles: " + ", ".join(f"{n}={v:g}" for n, v in final.items()))

    out.result(data, render)


def _share(
    progress: Callable[[float], None] | None, start: float, size: float
) -> Callable[[float], None] | None:
    """A progress callback for one part of the work: its fractions 0..1 map to ``start``
    .. ``start + size`` of ``progress``."""
    import time

    if progress is None:
        return None
    bar = progress
    last = time.monotonic()

    def update(fraction: float) -> None:
        nonlocal last
        bar(start + fraction * size)
        # pocketsphinx decodes holding the GIL, so the bar (and its clock) cannot be redrawn
        # during one: after a long decode, wait one refresh (rich's 0.1 s) so the new value
        # shows before the next decode freezes the screen again. Short ones need no wait.
        now = time.monotonic()
        if now - last > 1.0:
            time.sleep(0.15)
        last = time.monotonic()

    return update


def _warn_if_long(out: Output, path: Path, samples: Any) -> None:
    """Warn (one line) about a WAV far longer than a command (``samples`` at 16 kHz)."""
    from handctl_voice.recognizer import LONG_AUDIO_S, SAMPLE_RATE_HZ

    seconds = len(samples) / SAMPLE_RATE_HZ
    if seconds > LONG_AUDIO_S:
        out.warn(
            f"WAV file {escape(repr(str(path)))} is {seconds:.0f} s long, decoded whole as one "
            "command (slow); give one command per file"
        )


def _text_source(lines: Any, ids: list[str]) -> Any:
    from handctl_voice import Heard
    from handctl_voice.grammar import parse

    def gen() -> Iterator[Heard]:
        for line in lines():
            # A file made on Windows starts with a BOM, which str.strip() keeps.
            t = line.strip().lstrip("\ufeff").strip()
            cmd = parse(t, ids)
            yield Heard(t, cmd, t, 1.0, cmd)

    return gen


def _wav_source(
    files: list[Path],
    audio: list[Any],
    ids: list[str],
    threshold: float | None,
    mllr: Path | None,
    denoise: bool,
    progress: Callable[[float], None] | None = None,
) -> Any:
    """The session's source of what was heard in ``files`` (``audio``: their samples as
    :func:`~handctl_voice.recognizer.read_wav` gives them), moving ``progress`` (0..1) by
    the audio decoded, as ``voice recognize``."""
    from handctl_voice import Heard
    from handctl_voice.worker import RecognizerProcess

    total = float(sum(len(a) for a in audio)) or 1.0

    def gen() -> Iterator[Heard]:
        # Decoded in a child process: in this one, each decode would hold the GIL long
        # enough to stall the control loop (handctl_voice.worker).
        with RecognizerProcess(ids, threshold=threshold, mllr=mllr, denoise=denoise) as rec:
            done = 0
            for f, samples in zip(files, audio, strict=True):
                r = rec.recognize(samples)
                done += len(samples)
                if progress is not None:
                    progress(done / total)
                yield Heard(str(f), r.command, r.text, r.confidence, r.candidate)

    return gen


def _mic_source(ids: list[str], threshold: float | None, mllr: Path | None, denoise: bool) -> Any:
    from handctl_voice.mic import listen

    return lambda: listen(ids, threshold, mllr=mllr, denoise=denoise)


@app.command("adapt")
def adapt(
    out: Annotated[
        str,
        typer.Option(
            "--out", help="Transform file to write, or a folder (adapt/) to write mllr_matrix into."
        ),
    ],
    wav: Annotated[
        list[str] | None,
        typer.Option("--wav", help="A recording (repeatable; each with its --text, in order)."),
    ] = None,
    text: Annotated[
        list[str] | None,
        typer.Option("--text", help="What was said in the --wav of the same place, as spoken."),
    ] = None,
    list_file: Annotated[
        str | None,
        typer.Option(
            "--list", help="A file of lines: WAV file, a tab, transcript (relative paths: to it)."
        ),
    ] = None,
    bias_only: Annotated[
        bool,
        typer.Option(
            "--bias-only",
            help="Fit only a shift of the means (measured worse than a full transform even on "
            "20 s of speech; docs/voice.md).",
        ),
    ] = False,
    denoise: Annotated[
        bool,
        typer.Option(
            "--denoise",
            help="Fit the transform to the recordings as --denoise hears them (DeepFilterNet3 "
            "first), for a transform used with --denoise.",
        ),
    ] = False,
    json_out: JsonOpt = False,
) -> None:
    """Adapt the acoustic model to a speaker: fit an MLLR transform from their recordings.

    Read every command three times (docs/voice.md); then give the transform to `voice
    recognize --mllr` or `voice run --mllr`. Needs CMU's tools (make sysdeps).
    """
    from handctl_voice.adapt import (
        AdaptError,
        Sample,
        check_not_an_input,
        fit_mllr,
        read_list,
        resolve_output,
    )

    output = Output(json_out)
    wavs, texts = list(wav or []), list(text or [])
    if len(wavs) != len(texts):
        raise AdaptError(
            f"{len(wavs)} --wav but {len(texts)} --text; give each recording its transcript"
        )
    samples = [
        Sample(_given(w, "--wav", "a recording"), t) for w, t in zip(wavs, texts, strict=True)
    ]
    if list_file is not None:
        list_path = _given(list_file, "--list", "a file of WAV<TAB>transcript lines")
        check_not_an_input(resolve_output(out), out, [("list file", list_path)])
        samples += read_list(list_path)
    if not samples:
        raise AdaptError("no recordings given; give --wav with --text, or --list")
    with output.progress("adapting") as progress:
        result = fit_mllr(
            samples,
            out,
            object_ids=_catalog_ids(),
            mult=not bias_only,
            denoise=denoise,
            progress=progress,
        )
    data = result.to_json()
    for f in result.unaligned:
        output.warn(f"left out {escape(f)}: it does not fit its transcript (wrong file or text?)")

    def render(console: Console) -> None:
        console.print(
            f"wrote {escape(data['out'])}: MLLR transform from {data['utterances']} recordings "
            f"({data['speech_s']:g} s of speech); alignment score per frame "
            f"{data['score_before_per_frame']:g} -> {data['score_after_per_frame']:g}"
        )

    output.result(data, render)
