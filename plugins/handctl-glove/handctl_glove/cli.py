"""``handctl glove ...``: the glove's commands, mounted by handctl from this plugin.

Thin commands over the library (:mod:`handctl_glove.data`, ``classify``, ``sources``,
``emulator``): inputs are checked first and give one-line errors; results print through
handctl's :class:`~handctl.plugin_cli.Output` (rich tables, or ``--json``); files are
written atomically. numpy, scikit-learn and pyserial are imported inside the commands.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer

from handctl.errors import HandctlError
from handctl.plugin_cli import (
    DEFAULT_HEIGHT,
    BackendOptionOpt,
    HandOpt,
    JsonOpt,
    Output,
    PaceOpt,
    ProtocolOpt,
    SeedOpt,
)

if TYPE_CHECKING:
    from collections.abc import Callable

    from rich.console import Console

    from handctl_glove.classify import GloveRecognizer
    from handctl_glove.data import GloveCalibration, GloveSamples
    from handctl_glove.sources import GloveSource

app = typer.Typer(
    help="Flex-sensor data glove: emulate, calibrate, record, evaluate the classifiers, and "
    "grasp by demonstration.",
    no_args_is_help=True,
    add_completion=False,
    rich_markup_mode="markdown",
)

# The source's figures (its Tables 2.2 and 2.3, percent; ANN diameter error about 5 %).
SOURCE_TABLES: dict[str, Any] = {
    "svm": [100.0, 100.0, 91.0],
    "ann": [100.0, 100.0, 91.0],
    "knn": {
        "closest": [100.0, 92.3, 90.6],
        "mv3": [96.2, 92.3, 84.4],
        "mv5": [96.2, 100.0, 87.5],
        "mv7": [96.2, 100.0, 84.4],
    },
    "diameter_error_pct": 5.0,
}

PortOpt = Annotated[
    str | None,
    typer.Option("--port", help="Glove serial port: a device, a pty link, or a pyserial URL."),
]
CsvOpt = Annotated[
    str | None, typer.Option("--csv", help="Read glove readings from a glove CSV instead.")
]
BaudOpt = Annotated[int, typer.Option("--baudrate", help="Serial speed (bit/s).")]
DataOpt = Annotated[
    str | None,
    typer.Option(
        "--data",
        help="Glove CSV to learn from (rows with set=train train; other sets test). "
        "Default: the simulated data set.",
    ),
]
GraspDataOpt = Annotated[
    str | None,
    typer.Option(
        "--data",
        help="Glove CSV to learn from (every labelled grasp, whatever its set: a grasp "
        "tests nothing). Default: the simulated data set.",
    ),
]
WithSimOpt = Annotated[
    bool,
    typer.Option(
        "--with-simulated",
        help="With --data: train on your grasps and the simulated data set together "
        "(equal weight), so a few grasps of your own go a long way.",
    ),
]
CalOpt = Annotated[
    str | None,
    typer.Option("--calibration", help="Glove calibration file (handctl glove calibrate)."),
]


# -- helpers ---------------------------------------------------------------------------------
def _one_source(port: str | None, csv: str | None, simulate: str | None) -> str:
    # An empty value is a source given badly (its reader says so), not one left out: --csv
    # '' was "got none", as if no --csv had been typed.
    sources = (("--port", port), ("--csv", csv), ("--simulate", simulate))
    given = [n for n, v in sources if v is not None]
    if len(given) != 1:
        what = "none" if not given else " and ".join(given)
        raise HandctlError(
            f"give exactly one glove source: --port, --csv or --simulate (got {what})"
        )
    return given[0]


def _open_source(
    port: str | None,
    csv: str | None,
    simulate: str | None,
    *,
    baudrate: int = 115200,
    seed: int = 0,
    pose: str | None = None,
) -> GloveSource:
    kind = _one_source(port, csv, simulate)
    if kind == "--csv":
        from handctl_glove.sources import CsvGloveSource

        return CsvGloveSource(str(csv), pose=pose)
    if kind == "--simulate":
        from handctl_glove.sources import SimulatedGlove

        return SimulatedGlove(str(simulate), seed=seed)
    from handctl_glove.sources import SerialGloveSource

    return SerialGloveSource(str(port), baudrate=baudrate)


def _load_data(
    data: str | None, seed: int, scale: float = 1.0, *, with_simulated: bool = False
) -> GloveSamples:
    """``--data``'s rows (with ``with_simulated``: plus the simulated set of ``seed``, see
    :func:`handctl_glove.data.with_prior`), or the simulated set alone."""
    if with_simulated and data is None:
        raise HandctlError(
            "--with-simulated adds the simulated data set to your recordings; give them with "
            "--data (without --data the simulated set is used alone)"
        )
    if data is not None and scale != 1.0:
        # Ignored without a word, it read as if the figures were of a larger set.
        raise HandctlError(
            f"--scale {scale:g} sizes the simulated data set; with --data (your recordings, "
            "and --with-simulated's set at the source's sizes) it is not used: leave it out"
        )
    if data is not None:
        from handctl_glove.data import GloveSamples, generate, with_prior

        own = GloveSamples.read_csv(data)
        return with_prior(own, generate(seed)) if with_simulated else own
    if not (math.isfinite(scale) and 0.1 <= scale <= 100):
        raise HandctlError(f"--scale {scale:g} must be in 0.1..100")
    from handctl_glove.data import generate

    return generate(seed, scale=scale)


def _check_positive(value: float, what: str, unit: str) -> float:
    if not (math.isfinite(value) and value > 0):
        raise HandctlError(f"{what} {value:g} must be a positive number of {unit}")
    return value


# -- generate and evaluate -------------------------------------------------------------------
@app.command("generate")
def generate_cmd(
    out: Annotated[str, typer.Option("--out", help="Glove CSV to write.")],
    seed: SeedOpt = 0,
    scale: Annotated[
        float, typer.Option(help="Multiply the source's set sizes (26, 13, 32 test grasps).")
    ] = 1.0,
    json_out: JsonOpt = False,
) -> None:
    """Write the **simulated** glove data set (simulated wearers grasping catalog objects)."""
    from handctl.outfiles import check_output_path, write_text_atomic

    path = check_output_path(out, (".csv",), what="--out")
    output = Output(json_out)
    samples = _load_data(None, seed, scale)
    write_text_atomic(path, samples.to_csv())
    sets = {n: len(s) for n, s in samples.split().items()}
    output.result(
        {"out": str(path), "rows": len(samples), "sets": sets, "simulated": True},
        lambda c: c.print(
            f"wrote {len(samples)} simulated glove grasps to {path} ("
            + ", ".join(f"{n}: {k}" for n, k in sets.items())
            + ")"
        ),
    )


@app.command("evaluate")
def evaluate_cmd(
    data: DataOpt = None,
    seed: SeedOpt = 0,
    scale: Annotated[
        float, typer.Option(help="With the simulated set: multiply the source's set sizes.")
    ] = 1.0,
    plot: Annotated[
        str | None, typer.Option(help="Write a PNG of the readings and the scores.")
    ] = None,
    with_simulated: WithSimOpt = False,
    json_out: JsonOpt = False,
) -> None:
    """Train SVM, KNN (closest, majority of 3, 5, 7) and MLP on the training rows; score each
    test set; regress the diameter. Tables in the source's format (its Tables 2.2 and 2.3)."""
    from handctl.outfiles import check_output_path
    from handctl_glove.classify import evaluate

    plot_path = None if plot is None else check_output_path(plot, (".png",), what="--plot")
    output = Output(json_out)
    samples = _load_data(data, seed, scale, with_simulated=with_simulated)
    with output.progress("training and testing glove classifiers") as progress:
        result = evaluate(samples, seed=seed, progress=progress, plot=plot_path)
    result["data"] = str(data) if data else f"simulated (seed {seed}, scale {scale:g})"
    if with_simulated:
        result["data"] += f" + simulated (seed {seed}) in training"
    result["with_simulated"] = with_simulated
    result["source"] = SOURCE_TABLES
    if result["diameter_error_note"]:
        output.warn(result["diameter_error_note"])
    output.result(result, lambda c: render_evaluation(c, result))
    if plot_path is not None:
        output.note(f"plot written to {plot_path}")


def _pct(value: float | None) -> str:
    """A percentage to one decimal, or "-" where there is none (NaN, or null from JSON)."""
    return "-" if value is None or not math.isfinite(value) else f"{value:.1f}"


def render_evaluation(console: Console, result: dict[str, Any]) -> None:
    """The source's Table 2.2 (KNN) and Table 2.3 (ANN, SVM), with its figures beside ours."""
    from rich.table import Table

    src = result["source"]
    sets = result["sets"]

    def cell(ours: float, theirs: list[float] | None, i: int) -> str:
        ref = f" [dim]({theirs[i]:g})[/]" if theirs is not None and i < len(theirs) else ""
        return f"{ours:.1f}{ref}"

    knn = Table(
        title="K-nearest neighbour: percent accuracy, closest or majority vote (MV) "
        "[dim](source's Table 2.2)[/]",
        title_justify="left",
    )
    for col in ("Test set", "n", "Closest", "MV 3", "MV 5", "MV 7"):
        knn.add_column(col, justify="right")
    for i, s in enumerate(sets):
        knn.add_row(
            s["name"],
            str(s["n"]),
            *(
                cell(result["knn"][k][i], src["knn"][k], i)
                for k in ("closest", "mv3", "mv5", "mv7")
            ),
        )
    console.print(knn)
    other = Table(
        title="ANN (MLP) and SVM: percent accuracy [dim](source's Table 2.3)[/]",
        title_justify="left",
    )
    for col in ("Test set", "n", "ANN", "SVM", "diameter error %"):
        other.add_column(col, justify="right")
    for i, s in enumerate(sets):
        other.add_row(
            s["name"],
            str(s["n"]),
            cell(result["mlp"]["accuracy"][i], src["ann"], i),
            cell(result["svm"]["accuracy"][i], src["svm"], i),
            _pct(result["diameter_error_pct"][i]),
        )
    console.print(other)
    console.print(
        f"data: {result['data']}; features: {result['features']}; trained on "
        f"{result['train']['n']} grasps; (source's figures in brackets; its diameter error "
        f"about {src['diameter_error_pct']:g} %)"
    )


# -- emulator --------------------------------------------------------------------------------
@app.command("emulate")
def emulate_cmd(
    link: Annotated[str, typer.Option("--link", help="Path to link to the emulated port.")],
    simulate: Annotated[
        str,
        typer.Option(
            "--simulate",
            help="Script of poses and grasps: open=1,closed=1,S2=3,sphere/70mm=3 (seconds).",
        ),
    ] = "open=2,closed=2,S2=4,C20=4",
    csv: CsvOpt = None,
    seed: SeedOpt = 0,
    rate: Annotated[float, typer.Option(help="Readings per second.")] = 50.0,
    bad_frames: Annotated[
        float, typer.Option("--bad-frames", help="Fraction of frames corrupted on purpose.")
    ] = 0.0,
    duration: Annotated[
        float | None, typer.Option(help="Stop after this many seconds (default: Ctrl-C).")
    ] = None,
    loop: Annotated[bool, typer.Option("--loop/--once", help="Repeat the script.")] = True,
) -> None:
    """Emulate a glove on a pseudo-terminal: frames at --rate on the port linked at --link."""
    from handctl_glove.emulator import GloveEmulator
    from handctl_glove.sources import CsvGloveSource, SimulatedGlove

    if not link.strip():  # Path('') is '.': "'.' exists and is not a link"
        raise HandctlError(f"--link {link!r} is empty; give a path for the link (/tmp/glove0)")
    if duration is not None:
        _check_positive(duration, "--duration", "seconds")
    # None only means no CSV: --csv '' emulated the simulated wearer instead, without a word.
    source: GloveSource = (
        CsvGloveSource(csv) if csv is not None else SimulatedGlove(simulate, seed=seed, loop=loop)
    )
    emu = GloveEmulator(link, source, rate_hz=rate, bad_fraction=bad_frames, seed=seed)
    out = Output(False)
    from handctl.plugin_cli import terminate_as_interrupt

    # An emulator in the background (`... &`) is stopped with kill: SIGTERM must end it
    # like Ctrl-C, else the process dies with its link left pointing at a pty number the
    # system hands to the next terminal or emulator.
    with terminate_as_interrupt():
        try:
            emu.open()
            out.note(f"glove emulator on {link} ({rate:g} readings/s); Ctrl-C stops")
            emu.run(duration)
        except KeyboardInterrupt:
            pass
        finally:
            emu.close()
    out.note(
        f"sent {emu.sent} frames ({emu.corrupted} corrupted, {emu.dropped} dropped, {emu.cut} "
        "cut short by a reader too slow)"
    )


# -- calibrate and record --------------------------------------------------------------------
@app.command("calibrate")
def calibrate_cmd(
    out: Annotated[str, typer.Option("--out", help="Calibration file to write (.json).")],
    port: PortOpt = None,
    csv: Annotated[
        str | None,
        typer.Option("--csv", help="Glove CSV with rows of pose open and pose closed."),
    ] = None,
    simulate: Annotated[
        bool, typer.Option("--simulate", help="Calibrate a simulated wearer (see --seed).")
    ] = False,
    seconds: Annotated[float, typer.Option(help="Seconds of readings per pose (port).")] = 2.0,
    yes: Annotated[
        bool, typer.Option("--yes", help="Do not wait for Enter before each pose (port).")
    ] = False,
    timeout: Annotated[
        float, typer.Option(help="Wait this long for the glove's first reading of a pose (s).")
    ] = 10.0,
    baudrate: BaudOpt = 115200,
    seed: SeedOpt = 0,
    json_out: JsonOpt = False,
) -> None:
    """Measure each strip's voltage with the hand open and flat, then as a fist."""
    import numpy as np

    from handctl.outfiles import check_output_path, write_text_atomic
    from handctl_glove.data import GloveCalibration

    path = check_output_path(out, (".json",), what="--out")
    _check_positive(seconds, "--seconds", "seconds")
    _check_positive(timeout, "--timeout", "seconds")
    output = Output(json_out)
    kind = _one_source(port, csv, "sim" if simulate else None)
    poses: dict[str, np.ndarray] = {}
    wearer = ""
    if kind == "--csv":
        from handctl_glove.data import GloveSamples

        samples = GloveSamples.read_csv(str(csv))
        for pose in ("open", "closed"):
            poses[pose] = samples.volts[[p == pose for p in samples.pose]]
            if not len(poses[pose]):
                raise HandctlError(
                    f"glove CSV {str(csv)!r} has no rows of pose {pose}; calibrating from a "
                    f"CSV needs rows of pose open and pose closed (record --pose {pose})"
                )
        wearer = next((w for w in samples.wearer if w), "")
    elif kind == "--simulate":
        from handctl_glove.sources import SimulatedGlove

        for pose in ("open", "closed"):
            sim = SimulatedGlove(f"{pose}={seconds}", seed=seed)
            rows = []
            while not sim.finished:
                rows.extend(sim.read())
            poses[pose] = np.array(rows)
            wearer = sim.wearer.id
    else:
        from handctl_glove.sources import SerialGloveSource

        with SerialGloveSource(str(port), baudrate=baudrate) as src:
            for pose, ask in (("open", "open your hand flat"), ("closed", "make a fist")):
                if yes:
                    output.note(f"{ask} and hold it ({seconds:g} s)")
                else:
                    _wait_for_enter(f"{ask} and hold it, then press Enter: ", pose)
                # Drop what came before the pose: all of it. One read() took 4 KB (about
                # 2 s of frames) of the many seconds buffered while the prompt waited, so
                # the rest, the previous pose, was averaged into this one.
                src.drain()
                poses[pose] = np.array(src.read_for(seconds, wait_s=timeout))
                if not len(poses[pose]):
                    raise HandctlError(
                        f"no glove readings in {max(seconds, timeout):g} s of waiting for the "
                        f"{pose} hand; " + src.what_arrived()
                    )
            stats = src.stats()
            if stats.get("bad_frames"):
                output.warn(f"{stats['bad_frames']} bad frames skipped")
    cal = GloveCalibration.from_poses(poses["open"], poses["closed"], wearer)
    write_text_atomic(path, json.dumps(cal.to_json(), indent=2) + "\n")
    data = {"out": str(path), **cal.to_json()}

    def render(c: Console) -> None:
        from rich.table import Table

        t = Table(title=f"glove calibration written to {path}", title_justify="left")
        for col in ("sensor", "open V", "closed V", "span V"):
            t.add_column(col, justify="right")
        for f, lo, hi in zip(data["sensors"], data["open_v"], data["closed_v"], strict=True):
            t.add_row(f, f"{lo:.3f}", f"{hi:.3f}", f"{hi - lo:+.3f}")
        c.print(t)

    output.result(data, render)


def _wait_for_enter(prompt: str, pose: str) -> None:
    """Show ``prompt`` on stderr and wait for a line on stdin. Its end (stdin closed or not
    a terminal, as in a script) is one line pointing at ``--yes``: typer's prompt printed
    "Aborted." and exited 1, with nothing said of why."""
    import sys

    sys.stderr.write(prompt)
    sys.stderr.flush()
    if not sys.stdin.readline():
        sys.stderr.write("\n")
        raise HandctlError(
            f"stdin ended at the prompt for the {pose} hand (no Enter to read); give --yes to "
            "measure each pose without waiting for Enter"
        )


@app.command("record")
def record_cmd(
    out: Annotated[str, typer.Option("--out", help="Glove CSV to write (or --append to).")],
    port: PortOpt = None,
    csv: CsvOpt = None,
    simulate: Annotated[
        str | None,
        typer.Option("--simulate", help="A simulated wearer: open, closed, or an object (S2)."),
    ] = None,
    pose: Annotated[str, typer.Option(help="grasp (holding an object), open or closed.")] = "grasp",
    shape: Annotated[
        str | None, typer.Option(help="Label: cylinder or sphere (for pose grasp).")
    ] = None,
    diameter: Annotated[
        str | None, typer.Option(help="Label: the object's diameter (2.6in, 66mm).")
    ] = None,
    length: Annotated[str | None, typer.Option(help="Label: a cylinder's length.")] = None,
    object_id: Annotated[
        str | None, typer.Option("--object", help="Label: a catalog id (sets shape and sizes).")
    ] = None,
    set_name: Annotated[str, typer.Option("--set", help="Split: train, test1, ...")] = "train",
    wearer: Annotated[str, typer.Option(help="Who wears the glove (a name or id).")] = "",
    samples: Annotated[int, typer.Option(help="Readings to record.")] = 50,
    timeout: Annotated[
        float, typer.Option(help="Give up on a port after this long without a reading (s).")
    ] = 30.0,
    calibration: CalOpt = None,
    append: Annotated[
        bool, typer.Option("--append", help="Add to --out instead of replacing.")
    ] = False,
    baudrate: BaudOpt = 115200,
    seed: SeedOpt = 0,
    json_out: JsonOpt = False,
) -> None:
    """Record labelled glove readings to a CSV, to calibrate from or to train and test on."""
    import time

    import numpy as np

    from handctl.outfiles import check_output_path, write_text_atomic
    from handctl_glove.data import POSES, SHAPES, GloveCalibration, GloveSamples

    path = check_output_path(out, (".csv",), what="--out")
    output = Output(json_out)
    _one_source(port, csv, simulate)
    if pose not in POSES:
        raise HandctlError(f"--pose {pose!r}; allowed: {', '.join(POSES)}")
    if samples < 1 or samples > 100_000:
        raise HandctlError(f"--samples {samples} must be 1..100000")
    _check_positive(timeout, "--timeout", "seconds")
    d_mm = l_mm = math.nan
    label_shape, label_obj = "", ""
    if object_id is not None:
        from handctl.objects import catalog_object

        spec = catalog_object(object_id)
        if spec.shape not in SHAPES:
            raise HandctlError(
                f"--object {spec.id} is a {spec.shape}; the glove tells {' and '.join(SHAPES)}s"
            )
        label_shape, label_obj = spec.shape, spec.id
        d_mm, l_mm = spec.diameter_m * 1e3, spec.length_m * 1e3
    if shape is not None:
        if shape.lower() not in SHAPES:
            raise HandctlError(f"--shape {shape!r}; allowed: {', '.join(SHAPES)}")
        if label_shape and shape.lower() != label_shape:
            # Else the object's id and sizes were written under the other class's label.
            raise HandctlError(
                f"--shape {shape!r} contradicts --object: {label_obj} is a {label_shape}; "
                "give one of them"
            )
        label_shape = shape.lower()
    if diameter is not None:
        from handctl.units import parse_length

        d_mm = parse_length(diameter, what="--diameter") * 1e3
    if length is not None:
        from handctl.units import parse_length

        l_mm = parse_length(length, what="--length") * 1e3
    # None only means no calibration: --calibration '' recorded uncalibrated, without a word.
    cal = GloveCalibration.load(calibration) if calibration is not None else None
    existing = None
    if append and path.exists():
        from handctl_glove.data import COLUMNS, csv_layout

        existing = GloveSamples.read_csv(path)
        # The file is rewritten in the glove CSV's layout: a column of the user's own
        # (notes added in a spreadsheet) would silently vanish, so it is refused instead.
        delimiter, header = csv_layout(path)
        foreign = [h for h in header if h not in COLUMNS]
        if foreign:
            raise HandctlError(
                f"--append: {str(path)!r} has column(s) {', '.join(repr(h) for h in foreign)} "
                "that a glove CSV does not (appending rewrites the file and would drop them); "
                "record to a new file, or remove those columns"
            )
        grasps = existing.select([p == "grasp" for p in existing.pose])
        if pose == "grasp" and len(grasps):
            # One file of calibrated and uncalibrated grasps cannot be trained on (their
            # features differ): refused now, not at evaluate.
            calibrated = bool(np.isfinite(grasps.open_v).all(axis=1).any())
            if calibrated and cal is None:
                raise HandctlError(
                    f"--append: the grasps in {str(path)!r} carry a calibration; give "
                    "--calibration too, or record to a new file"
                )
            if not calibrated and cal is not None:
                raise HandctlError(
                    f"--append: the grasps in {str(path)!r} carry no calibration; record "
                    "without --calibration, or to a new file"
                )
        if delimiter != ",":
            output.warn(f"{path} used {delimiter!r} between columns; it is rewritten with ','")
    source = _open_source(port, csv, simulate, baudrate=baudrate, seed=seed)
    if pose == "grasp" and not label_shape:
        output.warn("grasps recorded without --shape/--object cannot train a classifier")
    from handctl_glove.sources import RATE_HZ, SerialGloveSource, seq_index, stream_times

    rows: list[tuple[float, ...]] = []
    seqs: list[int] = []
    # (row of the last reading of a read, when that read returned (s)): the glove's pace.
    arrivals: list[tuple[int, float]] = []
    t0 = time.monotonic()
    last = 0.0  # when a reading last arrived (s from t0)
    try:
        with output.progress(f"recording {samples} glove readings") as progress:
            while len(rows) < samples:
                if isinstance(source, SerialGloveSource):
                    frames = source.read_frames()[: samples - len(rows)]
                    got = [f.volts for f in frames]
                    seqs.extend(f.seq for f in frames)
                else:
                    got = source.read()[: samples - len(rows)]
                now = time.monotonic() - t0
                rows.extend(got)
                if got:
                    arrivals.append((len(rows) - 1, now))
                    last = now
                if progress:
                    progress(len(rows) / samples)
                if not got:
                    if source.finished:
                        break
                    # Silence, not the whole recording: timed from the start, any recording
                    # longer than --timeout (1500 readings at 50 Hz, 30 s) failed, and
                    # wrote nothing.
                    if now - last > timeout:
                        raise HandctlError(
                            f"only {len(rows)} of {samples} glove readings, then none for "
                            f"{timeout:g} s; " + _what_arrived(source)
                        )
                    time.sleep(0.005)
        stats = source.stats()
    finally:
        source.close()
    if not rows:
        raise HandctlError("the glove source gave no readings")
    n = len(rows)
    if n < samples:  # a CSV or a simulated wearer's script ran out: say so, never silently
        output.warn(f"the glove source ended after {n} of the {samples} readings asked for")
    # Each reading its own time (one read returns many readings, which an arrival time
    # alone stamped alike): a port's by its seq at the glove's measured pace, a file's or a
    # simulated wearer's at the rate they are replayed at.
    times = stream_times(seq_index(seqs), arrivals) if seqs else np.arange(n, dtype=float) / RATE_HZ
    nan5 = np.full((n, 5), np.nan)
    new = GloveSamples(
        np.array(rows),
        np.tile(cal.open_v, (n, 1)) if cal else nan5,
        np.tile(cal.closed_v, (n, 1)) if cal else nan5.copy(),
        [label_shape if pose == "grasp" else ""] * n,
        np.full(n, d_mm if pose == "grasp" else math.nan),
        np.full(n, l_mm if pose == "grasp" else math.nan),
        [pose] * n,
        [label_obj] * n,
        [wearer] * n,
        [set_name] * n,
        times,
    )
    table = GloveSamples.concat([existing, new]) if existing is not None else new
    write_text_atomic(path, table.to_csv())
    data = {"out": str(path), "recorded": n, "rows": len(table), "pose": pose, "glove": stats}
    output.result(
        data, lambda c: c.print(f"recorded {n} readings ({pose}) to {path}; {len(table)} rows")
    )


# -- grasp by demonstration ------------------------------------------------------------------
@app.command("grasp")
def grasp_cmd(
    hand: HandOpt = "H2",
    backend: Annotated[str, typer.Option(help="Hand backend: sim, or any installed.")] = "sim",
    port: PortOpt = None,
    csv: CsvOpt = None,
    simulate: Annotated[
        str | None,
        typer.Option(
            "--simulate",
            help="A simulated wearer holds this object: a catalog id (S2) or sphere/70mm.",
        ),
    ] = None,
    data: GraspDataOpt = None,
    with_simulated: WithSimOpt = False,
    calibration: CalOpt = None,
    model: Annotated[
        str | None, typer.Option(help="Grasp network for the targets (handctl train --out).")
    ] = None,
    db: Annotated[str | None, typer.Option("--db", help="Grasp store for taught patterns.")] = None,
    height: Annotated[
        str, typer.Option(help="Object height below the index knuckle.")
    ] = DEFAULT_HEIGHT,
    length: Annotated[
        str | None, typer.Option(help="A recognised cylinder's length (default: the palm span).")
    ] = None,
    controller: Annotated[
        str,
        typer.Option(
            help="event (two-stage), event-mass (event at the profile's default mass: a "
            "glove cannot weigh the object) or open-loop."
        ),
    ] = "event",
    timeout: Annotated[float, typer.Option(help="Wait this long for a steady grasp (s).")] = 20.0,
    baudrate: BaudOpt = 115200,
    hand_port: Annotated[
        str | None,
        typer.Option(
            "--hand-port",
            help="The hand's serial port, with --backend serial (a device, the link "
            "`handctl emulate` made, or a URL); --port is the glove's.",
        ),
    ] = None,
    hand_calibration: Annotated[
        str | None,
        typer.Option(
            "--hand-calibration",
            help="Calibration of the physical hand (handctl calibrate): a .json file or a "
            "hand id in ./calibration/; --calibration is the glove's.",
        ),
    ] = None,
    protocol: ProtocolOpt = "firmware",
    hand_baud: Annotated[
        int, typer.Option("--hand-baud", help="The hand's serial bit rate (bit/s).")
    ] = 115200,
    pace: PaceOpt = "realtime",
    backend_option: BackendOptionOpt = None,
    seed: SeedOpt = 0,
    json_out: JsonOpt = False,
) -> None:
    """Grasp by demonstration: hold an object with the glove; the hand grasps what it saw.

    The glove's steady reading is classified (SVM) and sized (diameter network); the object
    goes to the grasp network (--model), else the nearest taught grasp in the store, else
    the simulated operator, and the hand grasps it with the two-stage controller.
    """
    from handctl.objects import check_height, parse_height
    from handctl.plugin_cli import backend_options, check_backend, check_controller
    from handctl.profile import load_profile
    from handctl.units import parse_length

    output = Output(json_out)
    profile = load_profile(hand)
    backend = check_backend(backend)
    # The glove has --port and --calibration of its own, so the hand's are --hand-port and
    # --hand-calibration: named here, as backend_options would name the hand commands' own.
    if backend == "serial" and not hand_port:
        raise HandctlError(
            "--backend serial needs --hand-port: the hand's device path (/dev/ttyACM0), the "
            "link `handctl emulate` made, or a URL (--port is the glove's)"
        )
    if backend == "sim" and (hand_port is not None or hand_calibration is not None):
        raise HandctlError(
            "--hand-port and --hand-calibration are for a real hand (--backend serial)"
        )
    hand_options = backend_options(
        backend,
        seed=seed,
        gui=False,
        port=hand_port,
        protocol=protocol,
        baud=hand_baud,
        calibration=hand_calibration,
        pace=pace,
        settings=backend_option,
        names={"baud": "--hand-baud"},  # --baud is no option of this command
    )
    controller = check_controller(controller)
    height_in = parse_height(height)
    # Checked now, not when the object is recognised: else the session starts and ends in
    # a failed grasp (three lines) instead of one line before anything runs.
    check_height(profile, height_in)
    length_m = parse_length(length, what="--length") if length is not None else None
    _check_positive(timeout, "--timeout", "seconds")
    kind = _one_source(port, csv, simulate)
    if simulate is not None and not simulate.strip():
        raise HandctlError(
            f"--simulate {simulate!r} is empty; give a catalog id (S2) or a shape with its "
            "diameter (sphere/70mm)"
        )
    predictor = None
    if model is not None:
        from handctl.learn.predictor import Predictor

        predictor = Predictor.load(model, profile)

    from handctl_glove import GloveModality
    from handctl_glove.classify import GloveRecognizer

    cal_file = None
    if calibration is not None:
        from handctl_glove.data import GloveCalibration

        cal_file = GloveCalibration.load(calibration)
    training = _load_data(data, seed, with_simulated=with_simulated)
    script = f"open=1,{simulate}=4" if simulate else None
    source = _open_source(port, csv, script, baudrate=baudrate, seed=seed)
    try:
        recognizer = GloveRecognizer.fit(
            training.select([s != "" for s in training.shape]), seed=seed
        )
        sizing = _size_few_diameters_by_nearest(recognizer, training, output)
        cal = cal_file or _calibration(source)
        if recognizer.calibrated and cal is None:
            # Said now, before the hand is opened (a serial hand is reset by that): it was
            # found at the glove's first half second of readings, so a glove not sending
            # yet ended the whole --timeout later as "no steady grasp".
            raise HandctlError(
                "the classifiers were trained on calibrated readings; give the glove's "
                "calibration (handctl glove calibrate, then --calibration FILE)"
            )
        mod = GloveModality(
            source,
            recognizer,
            cal,
            height_in=height_in,
            cylinder_length_m=length_m,
            controller=controller,
        )
        result, grasp = _run_session(
            mod, profile, backend, hand_options, predictor, model, db, timeout, output
        )
    finally:
        source.close()
    result["sizing"] = sizing
    result["glove"] = {"readings": mod.readings, "source": kind.lstrip("-"), **source.stats()}
    output.result(result, lambda c: _render_grasp(c, result, grasp, profile))


def _size_few_diameters_by_nearest(
    recognizer: GloveRecognizer, training: GloveSamples, output: Output
) -> dict[str, str]:
    """How ``glove grasp`` sizes each shape it may recognise, per shape: ``regressed`` (the
    source's network, learnt from at least ``MIN_DIAMETERS`` different training diameters),
    else ``nearest training grasp`` (the diameter of the labelled training grasp of that
    shape whose features are closest, standardised: always one of the sizes trained on),
    with a warning; HandctlError for a shape with no diameter_mm at all."""
    import numpy as np
    from sklearn.neighbors import KNeighborsRegressor
    from sklearn.pipeline import make_pipeline
    from sklearn.preprocessing import StandardScaler

    from handctl_glove.classify import MIN_DIAMETERS, training_diameters
    from handctl_glove.data import SHAPES

    sizes = training_diameters(training)
    unsized = [shape for shape in SHAPES if not sizes[shape]]
    if unsized:
        # Found only when the glove recognised that shape, after the hand was opened.
        raise HandctlError(
            f"the training data gives no diameter_mm for its {' and '.join(unsized)} "
            "grasps: glove grasp sizes the object it recognises (regressed from at least "
            f"{MIN_DIAMETERS} different diameters of a shape, else the closest training "
            "grasp's diameter)"
        )
    rows = training.labelled_grasps()
    x = rows.features()
    sizing: dict[str, str] = {}
    for shape in SHAPES:
        if len(sizes[shape]) >= MIN_DIAMETERS:
            sizing[shape] = "regressed"
            continue
        # One or two sizes teach the regressor a constant or a line through two points,
        # which gives diameters no grasp was trained on (below the smaller, past the
        # larger): the hand then closes on an object that is not there.
        sel = np.array([s == shape for s in rows.shape]) & np.isfinite(rows.diameter_mm)
        nearest = make_pipeline(StandardScaler(), KNeighborsRegressor(n_neighbors=1))
        recognizer.regressors[shape] = nearest.fit(x[sel], rows.diameter_mm[sel])
        sizing[shape] = "nearest training grasp"
        n = len(sizes[shape])
        output.warn(
            f"the training {shape} grasps give {n} different diameter_mm value"
            f"{'s' if n != 1 else ''} ({', '.join(f'{d:g}' for d in sizes[shape])} mm), too "
            f"few to regress a diameter from (at least {MIN_DIAMETERS}): a recognised {shape} "
            f"is given the diameter of the training {shape} grasp closest to its reading"
        )
    return sizing


def _what_arrived(source: GloveSource) -> str:
    """Why a source gave no readings: a port says what came over it instead."""
    from handctl_glove.sources import SerialGloveSource

    if isinstance(source, SerialGloveSource):
        return source.what_arrived()
    return "is the glove sending? (check --port and --baudrate)"


def _calibration(source: GloveSource) -> GloveCalibration | None:
    """The calibration a source carries (a simulated wearer's, a CSV's columns), or None."""
    own = getattr(source, "calibration", None)
    return own() if own is not None else None


def _targets_source(
    predictor: Any,
    model: str | None,
    db: str | None,
    profile: Any,
    *,
    warn: Callable[[str], None] | None = None,
) -> tuple[Any, str]:
    """The ModalityContext.predict function and its name: network, taught, or operator.
    ``warn`` gets the network's line for an object outside its training range."""
    if predictor is not None:
        return predictor.for_modality(warn), f"model {Path(str(model)).name}"
    from handctl.learn.store import GraspStore

    try:
        with GraspStore(db, create=False) as store:
            # As nearest_taught picks them: a physical hand's grasps hold the hardware digest.
            have = bool(store.grasps_of(profile))
    except HandctlError:
        have = False
    if not have:
        return None, "simulated operator (no --model, no taught grasps of this hand)"
    from handctl.learn.taught import nearest_taught

    chosen: dict[str, str] = {}

    def by_taught(obj: Any, height_in: float) -> tuple[dict[str, float], list[str] | None]:
        rec = nearest_taught(profile, obj, height_in, db=db)
        chosen["record"] = f"taught #{rec.id} ({rec.object_id} at {rec.height_in:g} in)"
        return dict(rec.angles), list(rec.active)

    by_taught.chosen = chosen  # type: ignore[attr-defined]
    return by_taught, "nearest taught grasp"


def _run_session(
    mod: Any,
    profile: Any,
    backend: str,
    hand_options: Any,
    predictor: Any,
    model: str | None,
    db: str | None,
    timeout: float,
    output: Output,
) -> tuple[dict[str, Any], Any]:
    """Run the glove modality on backend ``backend`` opened with ``hand_options`` (a
    :class:`~handctl.plugins.BackendOptions`): (the --json result, the GraspResult)."""
    from handctl.modality import ModalityContext, run_modality
    from handctl.plugins import open_backend

    predict, targets = _targets_source(predictor, model, db, profile, warn=output.warn)
    events: list[dict[str, Any]] = []

    def emit(kind: str, data: Any) -> None:
        events.append({"event": kind, **dict(data)})
        if kind == "say":
            output.note(f"glove: {data.get('text', '')}")

    hand = open_backend(backend, profile, hand_options)
    try:
        ctx = ModalityContext(
            profile,
            hand,
            emit,
            store_path=db,
            options={"taught_by": "glove"},
            predict=predict,
            backend_name=backend,  # a saved grasp records the backend it was taught on
        )
        periods = max(1, round(timeout / hand.control_period_s))
        report = run_modality(mod, ctx, max_periods=periods)
        ctx.close()
    finally:
        hand.close()
    if mod.recognition is None:
        if mod.readings == 0 and mod.source is not None and not mod.source.finished:
            # Nothing good from a port: say what did come (bad frames point at the baud
            # rate or the board's frame format), not how to hold the object.
            raise HandctlError(f"no glove readings in {timeout:g} s: {_what_arrived(mod.source)}")
        # A CSV or a simulated wearer runs out long before the timeout (a few seconds of
        # readings, read at once): saying "within 20 s" of it was not true.
        when = (
            f"the glove readings ended after {mod.readings}"
            if mod.source is not None and mod.source.finished
            else f"{mod.readings} glove readings in {timeout:g} s"
        )
        closed = (
            f"mean bend at least {mod.min_bend:g}"
            if mod.recognizer is not None and mod.recognizer.calibrated
            else f"some strip {mod.min_move_v:g} V from the open hand"
        )
        raise HandctlError(
            f"no steady grasp: {when}, and none held still for half a second closed on "
            f"an object ({closed}): hold the object still, fingers round it"
        )
    if not report.grasps:
        said = "; ".join(report.said) or "nothing graspable"
        raise HandctlError(f"the hand did not grasp: {said}")
    if predict is not None and getattr(predict, "chosen", None):
        targets = predict.chosen["record"]
    grasp = report.grasps[-1]
    return {
        "recognised": mod.recognition.to_json(),
        "object": mod.object.to_json(profile),
        "height_in": mod.height_in,
        "targets": targets,
        "success": grasp.success,
        "grasp": grasp.to_json(),
        "events": events,
    }, grasp


def _render_grasp(c: Console, result: dict[str, Any], grasp: Any, profile: Any) -> None:
    from handctl.plugin_cli import render_result

    rec = result["recognised"]
    sized = result["sizing"].get(rec["shape"], "regressed")
    c.print(
        f"glove: [bold]{rec['shape']}[/], diameter {rec['diameter_mm']:.1f} mm "
        + ("" if sized == "regressed" else f"(from the {sized}) ")
        + f"(SVM margin {rec['svm_margin']:+.2f}; {result['glove']['readings']} readings); "
        f"targets from {result['targets']}"
    )
    render_result(c, grasp, profile, "nm")
