"""The data-glove plugin (plugins/handctl-glove): the simulated wearer's geometry, the
classifiers on held-out simulated sets, the serial frame parser on bad input, the emulator
over a real pseudo-terminal, and the ``handctl glove`` commands run as a user runs them."""

from __future__ import annotations

import contextlib
import json
import os
import select
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from handctl_glove.classify import evaluate
from handctl_glove.data import GloveCalibration, GloveSamples, generate
from handctl_glove.emulator import GloveEmulator, corrupt
from handctl_glove.hand_model import GraspGeometry, Wearer, grasp_joints, sample_grasp
from handctl_glove.protocol import FrameParser, encode_frame
from handctl_glove.sources import SerialGloveSource, SimulatedGlove
from hypothesis import given, settings
from hypothesis import strategies as st

from handctl.errors import HandctlError
from tests.cli import run


def one_line_error(proc: subprocess.CompletedProcess[str], *words: str) -> None:
    assert proc.returncode == 2, (proc.stdout, proc.stderr)
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith("handctl: error: ")
    for word in words:
        assert word in lines[0], lines[0]


# -- the simulated wearer --------------------------------------------------------------------
def test_fingers_bend_less_round_bigger_objects_and_spheres_bend_the_outer_fingers_more():
    wearer = Wearer.random(np.random.default_rng(5), "w")
    prev = None
    for d in (35.0, 50.0, 65.0, 80.0):
        joints = grasp_joints(wearer, GraspGeometry("cylinder", d, 200.0), None)
        total = sum(float(j.sum()) for j in joints.values())
        if prev is not None:
            assert total < prev  # a wider cylinder wraps less
        prev = total
        # A long cylinder across the palm: every finger meets the same circle at its knuckle.
        mcps = [joints[f][0] for f in ("index", "middle", "ring", "pinky")]
        assert max(mcps) - min(mcps) < 1.0
    sphere = grasp_joints(wearer, GraspGeometry("sphere", 65.0, 65.0), None)
    # The index and little finger reach past the sphere's smaller slices at their offsets.
    assert sphere["index"][0] > sphere["middle"][0] + 5.0
    assert sphere["pinky"][0] > sphere["ring"][0] + 5.0
    # Human DIP follows PIP (2/3, then the squeeze on both): never a bent tip on a straight
    # middle joint.
    for j in list(sphere.values())[1:]:
        assert j[2] <= (j[1] - wearer.squeeze_deg) * 2 / 3 + wearer.squeeze_deg + 1e-9


def _bone_axis_points(segments: tuple[float, ...], joints: np.ndarray) -> np.ndarray:
    """Points (x, z) along a digit's bone axis, knuckle at the origin, flexing toward +z."""
    pts, x, z, heading = [], 0.0, 0.0, 0.0
    for seg, angle in zip(segments, joints, strict=True):
        heading += np.radians(angle)
        for t in np.linspace(0.0, seg, 60):
            pts.append((x + t * np.cos(heading), z + t * np.sin(heading)))
        x, z = x + seg * np.cos(heading), z + seg * np.sin(heading)
    return np.array(pts)


@pytest.mark.parametrize("diameter", [51.0, 65.0, 86.0])
def test_every_finger_meets_a_sphere_with_its_side_and_none_passes_into_it(diameter: float):
    """A finger is a tube round its bone axis: each of the four fingers ends up touching
    the ball (axis at ball radius plus tube radius from its centre, in 3-D), even the outer
    ones whose centre line passes beside a small ball, and none goes into it."""
    import dataclasses

    base = Wearer.random(np.random.default_rng(3), "w")
    wearer = dataclasses.replace(base, squeeze_deg=0.0, gap_mm=0.0)  # contact, no press
    r, t = diameter / 2.0, wearer.thickness_mm
    joints = grasp_joints(wearer, GraspGeometry("sphere", diameter, diameter), None)
    centre = np.array([-wearer.placement * r, r + t])  # where grasp_joints puts the ball
    for finger in ("index", "middle", "ring", "pinky"):
        y = wearer.lateral_mm(finger)
        pts = _bone_axis_points(wearer.segments_mm(finger), joints[finger])
        gap = float(np.min(np.sqrt(np.sum((pts - centre) ** 2, axis=1) + y * y))) - (r + t)
        assert -1.5 <= gap <= 1.5, (finger, diameter, gap, joints[finger])


def test_strip_voltage_rises_with_bend_and_calibration_maps_open_to_0_and_fist_to_1():
    wearer = Wearer.random(np.random.default_rng(1), "w")
    rng = np.random.default_rng(2)
    from handctl_glove.data import calibrate_wearer

    cal = calibrate_wearer(wearer, rng, samples=30)
    small = sample_grasp(wearer, GraspGeometry("cylinder", 35.0, 150.0), rng)
    big = sample_grasp(wearer, GraspGeometry("cylinder", 85.0, 150.0), rng)
    assert np.all(np.asarray(cal.closed_v) > np.asarray(cal.open_v))
    bs, bb = cal.bend(small), cal.bend(big)
    assert np.all(bs[1:] > bb[1:])  # a small object closes the fingers further
    assert np.all((bb > 0.0) & (bs < 1.05))


# -- classifiers -----------------------------------------------------------------------------
@pytest.mark.parametrize("seed", [0, 1])
def test_classifiers_on_held_out_simulated_sets(seed: int):
    """Three held-out sets as the source's (new grasps, new wearers, unknown objects), ten
    times its sizes so one grasp is not 4 % of a set, on two seeds (new wearers and grasps).

    The issue asks for the source's SVM figures (100 / 100 / 91 %); the simulated wearers do
    not reach them (about 94 / 94 / 91 % over five seeds, docs/glove.md says why), so this
    asserts what is met on every seed measured, and the next test pins where the rest of
    the error comes from.
    """
    result = evaluate(generate(seed=seed, scale=10), seed=seed)
    assert [s["name"] for s in result["sets"]] == ["test1", "test2", "test3"]
    assert [s["n"] for s in result["sets"]] == [260, 130, 320]
    svm = result["svm"]["accuracy"]
    assert svm[0] >= 90.0 and svm[1] >= 90.0, svm
    assert svm[2] >= 88.0, svm
    for k in ("closest", "mv3", "mv5", "mv7"):
        assert all(a >= 83.0 for a in result["knn"][k]), (k, result["knn"][k])
    assert all(a >= 85.0 for a in result["mlp"]["accuracy"]), result["mlp"]
    # Source: about 5 % error with its one-hidden-node network.
    assert all(e <= 12.0 for e in result["diameter_error_pct"]), result["diameter_error_pct"]


def test_the_sources_svm_results_are_likely_at_the_simulated_accuracy():
    """The source's SVM scored 26 of 26, 13 of 13 and 29 of 32 (91 %) on its three test sets.
    At the accuracy our SVM has on each simulated held-out set (ten times the source's size),
    a classifier tested on the source's few grasps scores that well or better with a
    probability of at least 5 % (one-sided exact binomial): the source's table and ours can
    not be told apart at its sample sizes. It is not the issue's bar (our SVM at or above
    100 / 100 / 91 %), which the simulated wearers do not meet; it fails as soon as our
    accuracy drops below about 89 % on set 1."""
    from scipy.stats import binom

    source = [(26, 26), (13, 13), (29, 32)]  # (right, grasps): its footnote 18, Table 2.3
    for seed in (0, 1):
        svm = evaluate(generate(seed=seed, scale=10), seed=seed)["svm"]["accuracy"]
        for (right, n), ours_pct in zip(source, svm, strict=True):
            p = float(binom.sf(right - 1, n, ours_pct / 100.0))
            assert p >= 0.05, (seed, right, n, ours_pct, p)


def test_without_grasp_to_grasp_variation_the_svm_is_near_perfect():
    """The same wearers and objects with placement, palm gap and joint scatter turned off:
    only sensor noise and wearer differences remain, and the SVM separates the shapes. So
    the misses above are grasps whose readings overlap the other shape's, not a classifier
    that cannot fit the data."""
    varied = evaluate(generate(seed=0, scale=10), seed=0)["svm"]["accuracy"]
    still = evaluate(generate(seed=0, scale=10, variation=0.0), seed=0)["svm"]["accuracy"]
    assert all(a >= 98.0 for a in still), still
    assert np.mean(still) > np.mean(varied) + 2.0, (still, varied)


def test_a_shuffled_label_data_set_is_not_learnt():
    """The accuracy comes from the readings: with labels shuffled it falls to chance."""
    data = generate(seed=1, scale=4)
    rng = np.random.default_rng(0)
    order = rng.permutation(len(data))
    data.shape = [data.shape[i] for i in order]
    result = evaluate(data)
    assert np.mean(result["svm"]["accuracy"]) < 70.0


# -- the wire protocol -----------------------------------------------------------------------
def test_frames_round_trip_and_each_kind_of_bad_frame_is_counted():
    parser = FrameParser()
    good = [encode_frame(i, [1.0 + i / 100, 2.0, 2.5, 3.0, 4.999]) for i in range(5)]
    bad = [
        good[0].replace(b"2.000", b"2.001"),  # checksum no longer matches
        b"$G,9,1.0,2.0*00\r\n",  # too few fields (checksum right below)
        b"$G,7,1.0,2.0,3.0,4.0,5.0\r\n",  # no checksum
        b"$G,3,1.000,2.000,3.000,4.000,5.000,6.000*" + b"%02X\r\n",
        b"$G," + b"9" * 200 + b"\n",  # far too long
        b"$G,1,1.000,2.000,3.000,4.000,nan*" + b"00\n",
        b"$G,1,1.0\xff,2.000,3.000,4.000,5.000*00\n",  # not ASCII
    ]
    from handctl_glove.protocol import checksum

    body = b"G,9,1.0,2.0"
    bad[1] = b"$" + body + b"*" + f"{checksum(body):02X}".encode() + b"\n"
    stream = b"noise\n" + good[0] + bad[0] + good[1] + b"".join(bad[1:]) + good[2][:10]
    stream += good[3] + good[4]  # the cut-off frame is ended by the next '$'
    frames = parser.feed(stream)
    assert [f.seq for f in frames] == [0, 1, 3, 4]
    assert frames[0].volts == (1.0, 2.0, 2.5, 3.0, 4.999)
    stats = parser.stats
    assert stats.frames == 4
    assert stats.bad_frames == len(bad) + 1  # and the truncated one
    assert {"checksum", "fields", "no checksum", "too long", "not ascii", "truncated"} <= set(
        stats.bad
    )
    assert stats.lost == 1  # seq 2 never arrived whole
    assert stats.junk_bytes >= 5  # 'noise', and the rest of the over-long line


def test_a_checksum_that_is_not_two_hex_digits_is_a_checksum_fault():
    """'*' with no digits after it, or with characters that are not hex, was counted "not
    ascii", which sends a user after the baud rate instead of the sketch's checksum."""
    from handctl_glove.protocol import checksum

    body = b"G,1,1.000,2.000,3.000,4.000,4.000"
    for text in (b"", b"ZZ", b"5", b"5G", b"123"):
        parser = FrameParser()
        assert parser.feed(b"$" + body + b"*" + text + b"\r\n") == [], text
        assert parser.stats.bad == {"checksum": 1}, text
    parser = FrameParser()  # lower-case hex is hex
    assert len(parser.feed(b"$" + body + b"*" + f"{checksum(body):02x}".encode() + b"\r\n")) == 1
    parser.feed(b"$" + body + b"*\xe9\xe9\r\n")
    assert parser.stats.bad == {"not ascii": 1}


@pytest.mark.parametrize("end", [b"\r\n", b"\n", b"\r", b"\n\r"], ids=["crlf", "lf", "cr", "lfcr"])
def test_every_line_end_a_board_may_send_ends_a_frame(end: bytes):
    """A board ending its lines with '\\r' alone had every frame run on into the next '$':
    all of them "truncated", none read."""
    frames = [encode_frame(i, [1.0, 2.0, 2.5, 3.0, 4.0 + i / 100]) for i in range(6)]
    stream = b"".join(f.replace(b"\r\n", end) for f in frames)
    parser = FrameParser()
    got = []
    for i in range(0, len(stream), 7):  # line ends split across chunks too
        got.extend(parser.feed(stream[i : i + 7]))
    assert [f.seq for f in got] == list(range(6))
    assert got[5].volts == (1.0, 2.0, 2.5, 3.0, 4.05)
    assert parser.stats.bad_frames == 0 and parser.stats.junk_bytes == 0


def test_reading_times_follow_the_glove_count_through_gaps_wraps_and_restarts():
    from handctl_glove.sources import seq_index, stream_times

    # a gap of one lost frame, the wrap, a repeat and a restart each count as shown
    index = seq_index([65533, 65535, 0, 1, 1, 2, 0])
    assert list(index) == [0, 2, 3, 4, 5, 6, 7]
    # the first three readings came in one read at 1.03 s, three more at 1.06 s, the last
    # at 1.07 s: a period of 10 ms fits; one time per read stamped each three alike
    times = stream_times(index, [(2, 1.03), (5, 1.06), (6, 1.07)])
    assert np.allclose(times, [0.0, 0.02, 0.03, 0.04, 0.05, 0.06, 0.07])
    # one read only: nothing to measure the pace by, so the nominal 50 Hz
    assert np.allclose(stream_times(seq_index([7, 8, 9]), [(2, 0.5)]), [0.0, 0.02, 0.04])


@settings(max_examples=150, deadline=None)
@given(
    junk=st.lists(st.binary(max_size=60), min_size=6, max_size=6),
    cut=st.integers(min_value=1, max_value=17),
)
def test_parser_survives_any_junk_between_frames_and_any_chunking(junk, cut):
    frames = [encode_frame(i, [0.5 * k + i / 10 for k in range(5)]) for i in range(5)]
    stream = b"".join(j + f for j, f in zip(junk, [*frames, b""], strict=False))
    parser = FrameParser()
    got = []
    for i in range(0, len(stream), cut):
        got.extend(parser.feed(stream[i : i + cut]))  # never raises
    # Junk can only cost frames, never invent one, and junk with no '$' costs none.
    assert [f.seq for f in got] == sorted({f.seq for f in got})
    assert all(0 <= f.seq < 5 for f in got)
    if not any(b"$" in j for j in junk):
        assert [f.seq for f in got] == list(range(5))


def test_corrupted_frames_never_parse_as_good_ones():
    rng = np.random.default_rng(3)
    parser = FrameParser()
    n_good = 0
    for i in range(400):
        frame = encode_frame(i, [1.0, 2.0, 3.0, 4.0, 4.5])
        bad = corrupt(frame, rng)
        got = parser.feed(bad + b"\n")
        # Line noise in front leaves the frame itself intact: that one may parse.
        n_good += len(got)
        assert all(f.volts == (1.0, 2.0, 3.0, 4.0, 4.5) for f in got)
    assert parser.stats.bad_frames > 200
    assert n_good < 200


# -- the emulator over a real pty ------------------------------------------------------------
def test_emulator_on_a_pty_is_read_by_the_serial_reader(tmp_path: Path):
    link = tmp_path / "glove0"
    source = SimulatedGlove("open=0.5,closed=0.5", seed=4, loop=True)
    with GloveEmulator(link, source, rate_hz=200.0, bad_fraction=0.2, seed=1) as emu:
        assert link.is_symlink()
        with SerialGloveSource(str(link)) as reader:
            rows = reader.read_for(1.5)
            stats = reader.parser.stats
    assert not link.exists()  # the emulator removes its link
    assert len(rows) > 100
    volts = np.array(rows)
    assert volts.shape[1] == 5 and np.all((volts > 0.5) & (volts < 5.0))
    # Both poses came through: the fist reads higher on every strip.
    assert np.all(volts.max(axis=0) - volts.min(axis=0) > 0.2)
    # (line noise holding a '$' may cut one more frame short: a little slack; a reader slow
    # on a loaded machine lets the pty fill, and the frame it took in part is bad too)
    assert stats.bad_frames > 5 and stats.bad_frames <= emu.corrupted + emu.cut + 2
    assert stats.frames <= emu.sent and stats.lost >= stats.bad_frames - 3


def test_a_frame_the_full_pty_took_in_part_is_counted(tmp_path: Path):
    """A reader slower than the glove lets the pty fill; the last frame before it is full
    goes in only in part (os.write returns fewer bytes), and the emulator counted it as sent
    whole, so a reader's bad frame had no cause in the emulator's counts (a flaky bound in
    the test above, on a loaded machine)."""
    source = SimulatedGlove("open=1", seed=0, loop=True)
    with GloveEmulator(tmp_path / "glove0", source, rate_hz=1000.0, seed=0) as emu:
        deadline = time.monotonic() + 20.0
        while emu.dropped == 0 and time.monotonic() < deadline:
            time.sleep(0.01)  # nobody reads: the pty fills
        assert emu.dropped > 0
        whole = emu.sent - 1  # the frames in the full pty before the one it took in part
        parser = FrameParser()
        good: list = []
        # Read the full pty, then on until frames written after it have come: the frame
        # cut short is only seen as bad once the next one's '$' follows it.
        while len(good) < whole + 5 and time.monotonic() < deadline:
            if select.select([emu._slave], [], [], 0.5)[0]:
                good += parser.feed(os.read(emu._slave, 65536))
    cut, sent = emu.cut, emu.sent  # its thread has stopped: final counts
    assert cut == 1 and emu.corrupted == 0
    # Every frame the pty took whole is good, the one it took in part is not.
    assert whole + 5 <= len(good) and len(good) + parser.stats.bad_frames <= sent
    assert parser.stats.bad == {"truncated": 1}, parser.stats


def test_a_port_that_does_not_exist_is_one_line(tmp_path: Path):
    proc = run(
        "glove", "record", "--port", str(tmp_path / "nope"), "--out", str(tmp_path / "r.csv"),
        cwd=tmp_path,
    )  # fmt: skip
    one_line_error(proc, "cannot open glove port", "nope")
    assert not (tmp_path / "r.csv").exists()


# -- files a person brings ---------------------------------------------------------------------
def _small_set() -> GloveSamples:
    """A few grasps of each split, calibrated (what generate writes), for file tests."""
    return generate(seed=4, scale=0.2)


def _as_spreadsheet(text: str) -> str:
    """``text`` (a glove CSV) as a spreadsheet in a decimal-comma locale saves it: byte-order
    mark, CRLF, ';' between quoted fields, decimal commas, header in capitals with spaces,
    columns reversed, a column of notes, labels capitalised, a blank line and a row of
    empty cells."""
    import csv
    import io

    rows = list(csv.reader(io.StringIO(text)))
    header = [*[f" {h.upper()} " for h in rows[0]][::-1], "Notes"]
    body = []
    for r in rows[1:]:
        r = [v.replace(".", ",") for v in r]
        r[2], r[3], r[7] = r[2].upper(), r[3].capitalize(), r[7].capitalize()
        body.append([*r[::-1], "held it firmly"])
    out = io.StringIO()
    writer = csv.writer(out, delimiter=";", quoting=csv.QUOTE_ALL, lineterminator="\r\n")
    writer.writerow(header)
    writer.writerows(body[:3])
    out.write("\r\n" + ";" * len(header) + "\r\n")
    writer.writerows(body[3:])
    return "\ufeff" + out.getvalue()


def test_a_glove_csv_saved_by_a_spreadsheet_reads_as_written(tmp_path: Path):
    """Semicolons, decimal commas, header case and spaces, 'Sphere' and 'Train' were
    refused (or, for 'Train', left the data with no training set); they read the same."""
    samples = _small_set()
    path = tmp_path / "sheet.csv"
    path.write_bytes(_as_spreadsheet(samples.to_csv()).encode("utf-8"))
    back = GloveSamples.read_csv(path)
    assert len(back) == len(samples)
    assert np.allclose(back.volts, samples.volts, atol=1e-6)
    assert np.allclose(back.closed_v, samples.closed_v, atol=1e-6)
    assert back.shape == samples.shape and back.pose == samples.pose
    assert back.set == samples.set and back.object == samples.object
    assert np.allclose(back.diameter_mm, samples.diameter_mm, atol=0.01)
    # a tab-separated file is read too
    tabbed = tmp_path / "tabs.csv"
    tabbed.write_text(samples.to_csv().replace(",", "\t"))
    assert np.allclose(GloveSamples.read_csv(tabbed).volts, samples.volts, atol=1e-6)


def test_a_glove_csv_saved_as_unicode_text_reads_and_bad_bytes_name_their_line(tmp_path: Path):
    """A spreadsheet's "Unicode text" (UTF-16 LE with a byte-order mark, tabs, CRLF) was
    refused as "not UTF-8 text"; it reads as written, and so does UTF-32. Bytes that do not
    decode are one line naming the file, the line and the byte."""
    import codecs

    samples = _small_set()
    text = samples.to_csv().replace(",", "\t").replace("\n", "\r\n")
    path = tmp_path / "unicode.csv"
    path.write_bytes(codecs.BOM_UTF16_LE + text.encode("utf-16-le"))
    proc = run("glove", "evaluate", "--data", str(path), "--json", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["train"]["n"] == samples.set.count("train")
    for encoded in (
        codecs.BOM_UTF16_LE + text.encode("utf-16-le"),
        codecs.BOM_UTF16_BE + text.encode("utf-16-be"),
        codecs.BOM_UTF32_LE + text.encode("utf-32-le"),
        codecs.BOM_UTF32_BE + text.encode("utf-32-be"),
    ):
        path.write_bytes(encoded)
        back = GloveSamples.read_csv(path)
        assert np.allclose(back.volts, samples.volts, atol=1e-6)
        assert back.shape == samples.shape and back.set == samples.set
    # A lone surrogate on line 3 of the UTF-16 file; a byte that is not UTF-8 on line 4.
    lines = text.split("\r\n")
    at = len(codecs.BOM_UTF16_LE) + 2 * len("\r\n".join(lines[:2])) + 2 * 2 + 6
    data = bytearray(codecs.BOM_UTF16_LE + text.encode("utf-16-le"))
    data[at : at + 2] = b"\x00\xdc"
    path.write_bytes(bytes(data))
    one_line_error(
        run("glove", "evaluate", "--data", str(path), cwd=tmp_path),
        "unicode.csv' line 3",
        f"byte {at}",
        "not UTF-16",
    )
    utf8 = bytearray(samples.to_csv().encode())
    at = utf8.index(b"\n", utf8.index(b"\n", utf8.index(b"\n") + 1) + 1) + 5
    utf8[at] = 0xFF
    path.write_bytes(bytes(utf8))
    with pytest.raises(HandctlError, match=rf"unicode.csv' line 4 \(byte {at}\) is not UTF-8"):
        GloveSamples.read_csv(path)
    # UTF-16 without its byte-order mark decodes as UTF-8 full of NULs: said so.
    path.write_bytes(text.encode("utf-16-le"))
    with pytest.raises(HandctlError, match="line 1 holds a NUL character: UTF-16 without"):
        GloveSamples.read_csv(path)


@pytest.mark.parametrize(
    ("edit", "words"),
    [
        # open == closed divided by zero: inf bends, then a scikit-learn traceback
        (lambda r: r.update(closed_thumb=r["open_thumb"]), ["line 2", "thumb", "0.05 V"]),
        # 1e300 V overflowed the scaler: a traceback; 99999 V (ADC counts?) was taken
        (lambda r: r.update(v_index="1e300"), ["line 2", "v_index", "'1e300'", "0..10 V"]),
        (lambda r: r.update(v_ring="812"), ["line 2", "v_ring", "'812'", "0..10 V"]),
        (lambda r: r.update(v_pinky="-0.5"), ["line 2", "v_pinky", "0..10 V"]),
        # a zero or negative diameter trained the regressor and divided the error by it
        (lambda r: r.update(diameter_mm="0"), ["line 2", "diameter_mm", "'0'", "above 0"]),
        (lambda r: r.update(length_mm="-40"), ["line 2", "length_mm", "above 0"]),
        # half a calibration left the whole file on raw volts, silently
        (lambda r: r.update(closed_ring=""), ["line 2", "partly empty", "closed_ring"]),
    ],
    ids=["open=closed", "1e300V", "counts", "negative", "diameter0", "length<0", "halfcal"],
)
def test_a_bad_value_in_a_glove_csv_names_its_line_and_what_is_allowed(tmp_path: Path, edit, words):
    import csv
    import io

    rows = list(csv.DictReader(io.StringIO(_small_set().to_csv())))
    edit(rows[0])
    out = io.StringIO()
    writer = csv.DictWriter(out, fieldnames=list(rows[0]), lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    path = tmp_path / "bad.csv"
    path.write_text(out.getvalue())
    with pytest.raises(HandctlError) as err:
        GloveSamples.read_csv(path)
    for word in words:
        assert word in str(err.value), str(err.value)


def test_rows_that_do_not_fit_the_header_are_refused_by_line(tmp_path: Path):
    text = _small_set().to_csv()
    lines = text.splitlines()
    path = tmp_path / "x.csv"
    # A decimal comma in a comma-separated file splits each value in two: the row has more
    # fields than the header, and was read shifted (object names as volts, or worse).
    path.write_text("\n".join([lines[0], lines[1].replace(".", ","), *lines[2:]]) + "\n")
    with pytest.raises(HandctlError, match=r"line 2 has \d+ fields but the header 23"):
        GloveSamples.read_csv(path)
    # Quoted, it is refused too: with commas between columns, 1,234 may mean 1234.
    quoted = lines[1].split(",")
    quoted[8] = '"' + quoted[8].replace(".", ",") + '"'
    path.write_text("\n".join([lines[0], ",".join(quoted), *lines[2:]]) + "\n")
    with pytest.raises(HandctlError, match=r"v_thumb value '\d+,\d+' .*needs ';' or tabs"):
        GloveSamples.read_csv(path)
    # A row cut off (the recording stopped mid-line) says so.
    path.write_text(text + lines[1][:40])
    with pytest.raises(HandctlError, match=r"fields: cut off\?\): column v_\w+ is empty"):
        GloveSamples.read_csv(path)
    # A column twice: which one is meant cannot be told.
    path.write_text("\n".join(f"{ln},{ln.split(',')[8]}" for ln in lines) + "\n")
    with pytest.raises(HandctlError, match="v_thumb appear more than once"):
        GloveSamples.read_csv(path)


def test_errors_name_the_line_in_the_file_and_csv_errors_are_one_line(tmp_path: Path):
    """Line numbers counted data rows (blank lines and multi-line quoted notes made them
    wrong); a field past csv's size limit raised csv.Error (a traceback); an unclosed
    quote swallowed the rest of the file and blamed its last line."""
    lines = _small_set().to_csv().splitlines()
    path = tmp_path / "x.csv"
    bad = lines[3].replace(",train,", ",train,x", 1)
    path.write_text("\n".join([lines[0], lines[1], "", "", lines[2], bad, *lines[4:]]) + "\n")
    with pytest.raises(HandctlError, match=r"line 6: column v_thumb value 'x"):
        GloveSamples.read_csv(path)
    path.write_text("\n".join([*lines, ',"' + "x" * 200_000 + '"']) + "\n")
    with pytest.raises(HandctlError, match=rf"line {len(lines) + 1} is not CSV: field larger"):
        GloveSamples.read_csv(path)
    path.write_text("\n".join([lines[0], lines[1], lines[2].replace(",w", ',"w', 1), *lines[3:]]))
    with pytest.raises(HandctlError, match=r"line 3: a quote \(\"\) opened there is not closed"):
        GloveSamples.read_csv(path)


def test_an_unclosed_quote_in_the_last_column_is_refused_not_read_as_one_row(tmp_path: Path):
    """A quote opened in a row's last column swallowed every row after it into that value:
    the row still had as many fields as the header, so three rows read as one, silently
    (or, in a v_* column, as a "not a finite number" about decimal commas). A multi-line
    value whose quote is closed is still read."""
    head = "v_thumb,v_index,v_middle,v_ring,v_pinky,object"
    path = tmp_path / "q.csv"
    path.write_text(f'{head}\n1,1,1,1,1,C20\n1,1,1,1,1,"C21\n1,1,1,1,1,C22\n1,1,1,1,1,C1\n')
    with pytest.raises(HandctlError, match=r"line 3: a quote \(\"\) opened there is never closed"):
        GloveSamples.read_csv(path)
    path.write_text(f'{head[:-7]}\n1,1,1,1,"1\n1,1,1,1,1\n')
    with pytest.raises(HandctlError, match=r"line 2: a quote \(\"\) opened there is never closed"):
        GloveSamples.read_csv(path)
    path.write_text(f'{head}\n1,1,1,1,1,"C2\n1"\n1,1,1,1,1,C22\n')
    assert GloveSamples.read_csv(path).object == ["C2\n1", "C22"]
    path.write_text(f'{head}\n1,1,1,1,1,C20\n1,1,1,1,1,"C2\n1"')  # no final line end
    assert GloveSamples.read_csv(path).object == ["C20", "C2\n1"]
    out = tmp_path / "out.csv"
    path.write_text(f'{head}\n1,1,1,1,1,C20\n1,1,1,1,1,"C21\n1,1,1,1,1,C22\n')
    proc = run("glove", "record", "--csv", str(path), "--pose", "open", "--out", str(out))
    one_line_error(proc, "line 3", "never closed")
    assert not out.exists()


@pytest.mark.parametrize(
    "argv",
    [
        ("glove", "evaluate", "--data", ""),
        ("glove", "record", "--csv", "", "--pose", "open", "--out", "out.csv"),
        ("glove", "grasp", "--csv", ""),
    ],
)
def test_an_empty_glove_csv_name_is_said_to_be_empty(tmp_path: Path, argv: tuple[str, ...]):
    """--data '' (an unset shell variable) read Path(''), the working directory: "glove CSV ''
    is a directory, not a CSV"; and --csv '' was "give exactly one glove source (got none)"."""
    one_line_error(run(*argv, cwd=tmp_path), "glove CSV '' is empty; give a glove .csv file")
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(
    ("args", "message"),
    [
        # Path('') is '.': "--link '.' exists and is not a link; choose a new path"
        (("emulate", "--link", ""), "--link '' is empty; give a path for the link"),
        (("emulate", "--link", "/dev/null/gl"), "'/dev/null' is a file, not a directory"),
        # --csv '' emulated the simulated wearer instead, without a word
        (("emulate", "--link", "gl", "--csv", ""), "glove CSV '' is empty"),
        # --calibration '' recorded uncalibrated readings, without a word
        (
            ("record", "--simulate", "S2", "--object", "S2", "--calibration", "", "--out", "r.csv"),
            "calibration file '' is empty",
        ),
    ],
)
def test_glove_emulate_and_record_refuse_an_empty_value(tmp_path: Path, args, message: str):
    extra = ("--duration", "0.1") if args[0] == "emulate" else ()
    one_line_error(run("glove", *args, *extra, cwd=tmp_path), message)
    assert list(tmp_path.iterdir()) == []


def test_glove_grasp_simulate_empty_is_named_not_taken_as_no_source(tmp_path: Path):
    one_line_error(run("glove", "grasp", "--simulate", "", cwd=tmp_path), "--simulate '' is empty")


def test_training_grasps_with_and_without_calibration_are_refused_not_mixed(tmp_path: Path):
    """One uncalibrated grasp among calibrated ones silently turned every grasp into raw
    volts (accuracy about 80 % instead of 93 %); now it is one line."""
    samples = _small_set()
    samples.open_v[0] = samples.closed_v[0] = np.nan
    with pytest.raises(HandctlError, match=r"\d+ of the \d+ training grasps carry a calibration"):
        evaluate(samples)
    path = tmp_path / "mixed.csv"
    path.write_text(samples.to_csv())
    one_line_error(run("glove", "evaluate", "--data", str(path), cwd=tmp_path), "lack one")


def test_a_hand_edited_calibration_file_is_refused_in_one_line_or_read(tmp_path: Path):
    cal = GloveCalibration((1.9, 1.8, 1.6, 1.5, 1.5), (3.0, 3.3, 3.0, 2.8, 2.9))
    path = tmp_path / "me.json"

    def load(**edit: object) -> GloveCalibration:
        data = {**cal.to_json(), **edit}
        path.write_text(json.dumps(data))
        return GloveCalibration.load(path)

    refused: list[tuple[dict[str, object], list[str]]] = [
        ({"open_v": [1.9, 1.8, 1.6, 1.5]}, ["me.json", "open_v has 4 values", "needs 5"]),
        ({"closed_v": [3.0, "3,3", 3.0, 2.8, 2.9]}, ["me.json", "closed_v", "5 volts"]),
        ({"open_v": [True, 1.8, 1.6, 1.5, 1.5]}, ["me.json", "open_v", "true"]),
        ({"closed_v": [99999, 3.3, 3.0, 2.8, 2.9]}, ["me.json", "thumb", "0..10 V"]),
        ({"closed_v": list(cal.open_v)}, ["me.json", "thumb", "less than 0.05 V"]),
        ({"version": 2}, ["me.json", "version 2", "version 1"]),
        # A string is not a number, though float() reads "1.9"; true is not version 1.
        ({"open_v": ["1.9", 1.8, 1.6, 1.5, 1.5]}, ["me.json", "open_v", "5 volts", '"1.9"']),
        ({"closed_v": [10**400, 3.3, 3.0, 2.8, 2.9]}, ["me.json", "closed_v", "5 volts"]),
        ({"version": True}, ["me.json", "version True", "version 1"]),
    ]
    for edit, words in refused:
        with pytest.raises(HandctlError) as err:
            load(**edit)
        for word in words:
            assert word in str(err.value), (edit, str(err.value))
    # What only describes the calibration may be edited freely: a "samples" that was not a
    # mapping raised a TypeError or ValueError (a traceback), a null wearer read as "None".
    got = load(samples="lots", wearer=None)
    assert got.samples == {} and got.wearer == "" and got.open_v == cal.open_v
    # a strip wired to the other side of its divider reads lower as it bends: that works
    reversed_cal = load(open_v=list(cal.closed_v), closed_v=list(cal.open_v))
    assert np.allclose(reversed_cal.bend(np.array(cal.closed_v)), 0.0)
    assert np.allclose(reversed_cal.bend(np.array(cal.open_v)), 1.0)
    path.write_text(json.dumps({**cal.to_json(), "samples": [1, 2]}))
    proc = run(
        "glove", "record", "--simulate", "S2", "--object", "S2", "--samples", "5",
        "--calibration", str(path), "--out", str(tmp_path / "r.csv"), cwd=tmp_path,
    )  # fmt: skip
    assert proc.returncode == 0 and "Traceback" not in proc.stderr, proc.stderr


# -- the commands ----------------------------------------------------------------------------
def test_evaluate_json_has_the_stable_keys(tmp_path: Path):
    proc = run("glove", "evaluate", "--json", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    got = json.loads(proc.stdout)
    assert set(got["svm"]) == {"accuracy"} and len(got["svm"]["accuracy"]) == 3
    assert set(got["knn"]) == {"closest", "mv3", "mv5", "mv7"}
    assert all(len(v) == 3 for v in got["knn"].values())
    assert len(got["mlp"]["accuracy"]) == 3 and len(got["diameter_error_pct"]) == 3
    assert got["diameter_error_note"] is None and "warning" not in proc.stderr
    assert [s["n"] for s in got["sets"]] == [26, 13, 32]  # the source's set sizes
    assert got["features"] == "bend" and got["source"]["svm"] == [100.0, 100.0, 91.0]
    png = tmp_path / "glove.png"
    table = run("glove", "evaluate", "--plot", str(png), cwd=tmp_path)
    assert "Table 2.2" in table.stdout and "MV 7" in table.stdout and "SVM" in table.stdout
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 20_000
    one_line_error(
        run("glove", "evaluate", "--plot", str(tmp_path / "glove.jpg"), cwd=tmp_path),
        "--plot",
        ".png",
    )


def test_the_plot_draws_the_grasps_trained_on_not_pose_rows_with_a_shape(tmp_path: Path):
    """The plot took every training row with a shape as a training grasp, so an open-hand
    row labelled sphere (hand-edited) without a calibration, which training skips, made
    `evaluate --plot` fail after the evaluation ("calibrate this glove first")."""
    samples = _small_set()
    pose = samples.select([i == 0 for i in range(len(samples))])
    pose.pose[0] = "open"
    pose.open_v[:] = pose.closed_v[:] = np.nan
    png = tmp_path / "g.png"
    evaluate(GloveSamples.concat([samples, pose]), plot=png)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_a_score_at_chance_is_drawn_as_a_bar_not_left_out(tmp_path: Path, monkeypatch):
    """The accuracy axis began at 50 % (or the lowest score): a classifier at chance (50 %,
    one of two grasps right) had a bar of no height there, which read as a score missing."""
    import copy

    import matplotlib.pyplot as plt
    from handctl_glove import plots

    drawn: dict[str, Any] = {}
    real = plots.write_evaluation_plot

    def at_chance(path, recognizer, train, tests, result):  # type: ignore[no-untyped-def]
        result = copy.deepcopy(result)
        result["svm"]["accuracy"][0] = 50.0
        real(path, recognizer, train, tests, result)

    monkeypatch.setattr(plots, "write_evaluation_plot", at_chance)
    monkeypatch.setattr(plt, "close", lambda fig: drawn.setdefault("fig", fig))
    evaluate(_small_set(), plot=tmp_path / "g.png")
    scores = drawn["fig"].axes[1]
    lowest = min(bar.get_height() for bar in scores.patches)
    assert lowest == 50.0
    assert scores.get_ylim()[0] <= lowest - 5  # the bar stands 5 points or more above the axis


def test_evaluate_says_why_a_diameter_error_is_partial_or_missing(tmp_path: Path):
    """Training spheres all of one diameter taught the regressor a constant, and its error
    went into diameter_error_pct unremarked; no diameters at all gave NaN (a table of
    "nan") with no word why."""
    samples = _small_set()
    train_spheres = np.array(
        [s == "train" and sh == "sphere" for s, sh in zip(samples.set, samples.shape, strict=True)]
    )
    one_size = tmp_path / "one.csv"
    samples.diameter_mm[train_spheres] = 65.0
    one_size.write_text(samples.to_csv())
    samples.diameter_mm[:] = np.nan
    none = tmp_path / "none.csv"
    none.write_text(samples.to_csv())
    partial = run("glove", "evaluate", "--data", str(one_size), "--json", cwd=tmp_path)
    missing = run("glove", "evaluate", "--data", str(none), cwd=tmp_path)
    missing_json = run("glove", "evaluate", "--data", str(none), "--json", cwd=tmp_path)
    assert partial.returncode == 0 and missing.returncode == 0, (partial.stderr, missing.stderr)
    got = json.loads(partial.stdout)
    note = got["diameter_error_note"]
    assert "covers only the grasps recognised as cylinders" in note
    assert "1 different diameter_mm values for the training sphere grasps (65 mm)" in note
    assert all(np.isfinite(e) for e in got["diameter_error_pct"])  # the cylinders'
    assert partial.stderr.strip().splitlines() == [f"handctl: warning: {note}"]
    got = json.loads(missing_json.stdout)
    assert got["diameter_error_pct"] == [None, None, None]
    assert got["diameter_error_note"].startswith("the diameter error is not computed (null)")
    assert missing.stderr.strip().splitlines() == [
        f"handctl: warning: {got['diameter_error_note']}"
    ]
    assert "nan" not in missing.stdout


def test_generate_then_evaluate_from_the_csv_gives_the_same_figures(tmp_path: Path):
    out = tmp_path / "glove.csv"
    assert run("glove", "generate", "--out", str(out), "--seed", "2", cwd=tmp_path).returncode == 0
    from_file = json.loads(
        run("glove", "evaluate", "--data", str(out), "--json", cwd=tmp_path).stdout
    )
    direct = evaluate(generate(seed=2))
    for key in ("svm", "knn", "mlp"):
        assert from_file[key] == direct[key]


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_glove_emulate_stopped_by_kill_or_ctrl_c_removes_its_link(tmp_path: Path, sig: int):
    """`glove emulate --link L &` is stopped with kill (SIGTERM) or Ctrl-C: either way it
    ends at once, says what it sent and removes L (a link left behind points at a pty
    number the system gives the next terminal or emulator)."""
    link = tmp_path / "glove0"
    env = {k: v for k, v in os.environ.items() if k != "HANDCTL_DEBUG"}
    emu = subprocess.Popen(
        [sys.executable, "-m", "handctl", "glove", "emulate", "--link", str(link)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
        cwd=tmp_path,
    )
    try:
        deadline = time.monotonic() + 60
        while not link.is_symlink():
            assert emu.poll() is None, emu.communicate()[1]
            assert time.monotonic() < deadline, "the emulator made no link"
            time.sleep(0.05)
        time.sleep(0.3)
        emu.send_signal(sig)
        _, err = emu.communicate(timeout=30)
    finally:
        if emu.poll() is None:
            emu.kill()
            emu.wait()
    assert emu.returncode == 0, err
    assert "Traceback" not in err and "sent " in err
    assert not link.is_symlink() and not link.exists()


def test_record_says_when_the_source_ran_out_before_the_samples_asked_for(tmp_path: Path):
    """A simulated wearer's script (3 s, 150 readings) ends before --samples 1000: the rows
    it gave are written, with a warning; it ended silently with exit 0, as if all were."""
    out = tmp_path / "s2.csv"
    proc = run("glove", "record", "--simulate", "S2=3", "--object", "S2", "--samples", "1000",
               "--out", str(out), "--json", cwd=tmp_path)  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["recorded"] == 150
    assert proc.stderr.strip().splitlines() == [
        "handctl: warning: the glove source ended after 150 of the 1000 readings asked for"
    ]
    assert len(GloveSamples.read_csv(out)) == 150


def test_record_refuses_a_shape_that_contradicts_the_object(tmp_path: Path):
    """--object S2 --shape cylinder wrote S2, a sphere, as a cylinder with S2's sizes:
    training data labelled against itself, silently. The same shape is fine."""
    out = tmp_path / "r.csv"
    args = ("glove", "record", "--simulate", "S2", "--object", "S2", "--samples", "3")
    one_line_error(
        run(*args, "--shape", "cylinder", "--out", str(out), cwd=tmp_path),
        "--shape 'cylinder'",
        "S2 is a sphere",
    )
    assert not out.exists()
    proc = run(*args, "--shape", "Sphere", "--out", str(out), cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert GloveSamples.read_csv(out).shape == ["sphere"] * 3


def test_calibrate_and_record_round_trip_over_the_emulated_port(tmp_path: Path):
    rec = tmp_path / "poses.csv"
    # The open and closed hand recorded as rows, then calibrated from that file...
    for pose in ("open", "closed"):
        proc = run(
            "glove", "record", "--simulate", f"{pose}=2", "--pose", pose, "--samples", "60",
            "--seed", "3", "--out", str(rec), "--append", "--json", cwd=tmp_path,
        )  # fmt: skip
        assert proc.returncode == 0, proc.stderr
    cal_path = tmp_path / "cal.json"
    proc = run("glove", "calibrate", "--csv", str(rec), "--out", str(cal_path), "--json",
               cwd=tmp_path)  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    cal = GloveCalibration.load(cal_path)
    assert cal.samples == {"open": 60, "closed": 60}
    # ...agrees with calibrating the same simulated wearer directly.
    direct = tmp_path / "direct.json"
    proc = run("glove", "calibrate", "--simulate", "--seed", "3", "--out", str(direct),
               cwd=tmp_path)  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    other = GloveCalibration.load(direct)
    assert np.allclose(cal.open_v, other.open_v, atol=0.03)
    assert np.allclose(cal.closed_v, other.closed_v, atol=0.03)
    # Labelled grasps recorded from a glove on a pty, with that calibration.
    link = tmp_path / "glove0"
    grasps = tmp_path / "grasps.csv"
    with GloveEmulator(link, SimulatedGlove("C20=60", seed=3), rate_hz=100.0, bad_fraction=0.1):
        proc = run(
            "glove", "record", "--port", str(link), "--object", "C20", "--samples", "40",
            "--calibration", str(cal_path), "--set", "test1", "--wearer", "me",
            "--out", str(grasps), "--json", cwd=tmp_path,
        )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout)
    assert summary["recorded"] == 40 and summary["glove"]["frames"] >= 40
    back = GloveSamples.read_csv(grasps)
    assert len(back) == 40 and back.calibrated
    assert set(back.shape) == {"cylinder"} and set(back.object) == {"C20"}
    assert back.diameter_mm[0] == pytest.approx(66.04, abs=0.01)
    assert np.allclose(back.open_v[0], cal.open_v, atol=1e-4)
    bends = back.features()
    assert np.all((bends > 0.2) & (bends < 1.0))  # holding a can: part-way to a fist
    # Each reading its own time: every reading of one read was stamped with that read's
    # time. From the first reading, in whole steps of the glove's period by its seq (a
    # corrupted frame, lost, leaves a gap of two periods).
    t = back.t_s
    assert t[0] == 0.0 and np.all(np.diff(t) > 0), t
    steps = np.diff(t) / np.diff(t).min()
    assert np.allclose(steps, steps.round(), atol=0.01), steps
    assert (steps.round() - 1).sum() <= summary["glove"]["lost_frames"]


class _Pty:
    """A pseudo-terminal linked at ``link`` on which a thread writes ``line`` every 10 ms
    (or nothing, for ``None``; a function is called for each line): a board that sends
    what the glove protocol does not, or not at once."""

    def __init__(self, link: Path, line: bytes | Callable[[], bytes] | None) -> None:
        import threading
        import tty

        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)
        os.set_blocking(self.master, False)
        os.symlink(os.ttyname(self.slave), link)
        self.link, self.line = link, line
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        while not self.stop.wait(0.01):
            line = self.line() if callable(self.line) else self.line
            if line is not None:
                with contextlib.suppress(BlockingIOError):  # full: nobody reading
                    os.write(self.master, line)

    def __enter__(self) -> _Pty:
        self.thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop.set()
        self.thread.join()
        self.link.unlink()
        os.close(self.master)
        os.close(self.slave)


def test_a_board_sending_frames_without_checksums_is_named_not_called_silent(tmp_path: Path):
    """A sketch that leaves out the checksum (or a wrong --baudrate) sends plenty: record
    said "is the glove sending?", calibrate "needs samples of the open hand; none given" and
    grasp "0 glove readings" with no word of the bad frames counted."""
    cal = tmp_path / "me.json"
    assert run("glove", "calibrate", "--simulate", "--out", str(cal), cwd=tmp_path).returncode == 0
    link = tmp_path / "glove0"
    with _Pty(link, b"$G,1,1.500,1.600,1.700,1.800,1.900\r\n"):
        rec = run(
            "glove", "record", "--port", str(link), "--object", "S2", "--timeout", "1",
            "--out", str(tmp_path / "r.csv"), cwd=tmp_path,
        )  # fmt: skip
        calib = run(
            "glove", "calibrate", "--port", str(link), "--yes", "--seconds", "0.5",
            "--timeout", "1", "--out", str(tmp_path / "c.json"), cwd=tmp_path,
        )  # fmt: skip
        grasp = run(
            "glove", "grasp", "--port", str(link), "--calibration", str(cal), "--timeout", "1",
            cwd=tmp_path,
        )  # fmt: skip
    one_line_error(rec, "only 0 of 50 glove readings", "bad (no checksum", "--baudrate")
    assert calib.returncode == 2 and "Traceback" not in calib.stderr
    assert calib.stderr.strip().splitlines()[-1].startswith("handctl: error: no glove readings")
    assert "the open hand" in calib.stderr and "bad (no checksum" in calib.stderr
    one_line_error(grasp, "no glove readings in 1 s", "bad (no checksum")
    assert not (tmp_path / "r.csv").exists() and not (tmp_path / "c.json").exists()


def test_record_reads_a_board_that_ends_its_lines_with_cr_alone(tmp_path: Path):
    link = tmp_path / "glove0"
    with _Pty(link, encode_frame(1, [1.5, 1.6, 1.7, 1.8, 1.9]).replace(b"\r\n", b"\r")):
        proc = run(
            "glove", "record", "--port", str(link), "--shape", "sphere", "--samples", "5",
            "--timeout", "10", "--out", str(tmp_path / "r.csv"), "--json", cwd=tmp_path,
        )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    got = json.loads(proc.stdout)
    assert got["recorded"] == 5 and "truncated" not in got["glove"]["bad_by_reason"]
    assert np.allclose(
        GloveSamples.read_csv(tmp_path / "r.csv").volts[0], [1.5, 1.6, 1.7, 1.8, 1.9]
    )


def test_record_times_out_on_a_silent_glove_not_on_a_long_recording(tmp_path: Path):
    """--timeout ran from the start of the recording: 120 readings at 50 Hz (2.4 s) with
    --timeout 1 failed, wrote nothing, and said "nothing arrived on the port" after 50
    good frames. Now it is the longest silence; a glove that stops says it did."""
    link = tmp_path / "glove0"
    out = tmp_path / "r.csv"
    args = ("glove", "record", "--port", str(link), "--object", "C20", "--timeout", "1")
    with GloveEmulator(link, SimulatedGlove("C20=4", seed=0), rate_hz=50.0):
        proc = run(*args, "--samples", "120", "--out", str(out), "--json", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["recorded"] == 120 and len(GloveSamples.read_csv(out)) == 120
    out.unlink()
    with GloveEmulator(link, SimulatedGlove("C20=1", seed=0), rate_hz=50.0):
        proc = run(*args, "--samples", "500", "--out", str(out), cwd=tmp_path)
    one_line_error(proc, "of 500 glove readings, then none for 1 s", "good frames arrived, then")
    assert not out.exists()


def test_calibrate_on_a_port_measures_each_pose_after_its_prompt_not_before(tmp_path: Path):
    """While a prompt waits for Enter the port buffers every frame (a pty tens of seconds
    of them); calibrate dropped one read's 4 KB and averaged the rest, the pose before,
    into this one. Here the wearer makes a fist, opens the hand, then makes a fist again;
    Enter is pressed in the middle of each prompted pose."""
    link = tmp_path / "glove0"
    glove = SimulatedGlove("closed=3,open=2,closed=60", seed=0, rate_hz=200.0)
    truth = glove.calibration()
    with GloveEmulator(link, glove, rate_hz=200.0):
        t0 = time.monotonic()
        proc = subprocess.Popen(
            [sys.executable, "-m", "handctl", "glove", "calibrate", "--port", str(link),
             "--seconds", "0.4", "--out", str(tmp_path / "c.json"), "--json"],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
            cwd=tmp_path,
        )  # fmt: skip
        assert proc.stdin is not None
        for at in (4.2, 6.0):  # open hand 3.4..5 s, fist from 5.4 s
            time.sleep(max(0.0, at - (time.monotonic() - t0)))
            proc.stdin.write("\n")
            proc.stdin.flush()
        out, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err
    got = json.loads(out)
    assert np.allclose(got["open_v"], truth.open_v, atol=0.05), (got["open_v"], truth.open_v)
    assert np.allclose(got["closed_v"], truth.closed_v, atol=0.05)


def test_calibrate_waits_for_a_board_that_is_silent_after_the_port_opens(tmp_path: Path):
    """An Arduino Uno resets when its port is opened and sends nothing for a second or two:
    with --yes the open hand's window passed in that silence ("no glove readings in the
    0.5 s of the open hand"). The window now starts at the first reading; here the board
    starts a second after calibrate announced the pose, and reads rise 1 V/s, so the fist,
    measured later, reads higher."""
    link = tmp_path / "glove0"
    pty = _Pty(link, None)
    with pty:
        proc = subprocess.Popen(
            [sys.executable, "-m", "handctl", "glove", "calibrate", "--port", str(link), "--yes",
             "--seconds", "0.5", "--out", str(tmp_path / "c.json"), "--json"],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, stdin=subprocess.DEVNULL, text=True,
            cwd=tmp_path,
        )  # fmt: skip
        assert proc.stderr is not None
        first = proc.stderr.readline()
        assert "open your hand flat" in first, first
        time.sleep(1.0)  # the board resetting
        start = time.monotonic()
        pty.line = lambda: encode_frame(0, [min(9.0, 1.0 + time.monotonic() - start)] * 5)
        out, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, first + err
    got = json.loads(out)
    assert got["samples"]["open"] > 10 and got["samples"]["closed"] > 10
    assert all(c - o > 0.3 for o, c in zip(got["open_v"], got["closed_v"], strict=True))


def test_calibrate_with_stdin_closed_says_to_give_yes(tmp_path: Path):
    """A prompt at the end of stdin (a script, a pipe) printed "Aborted." and exited 1."""
    link = tmp_path / "glove0"
    with _Pty(link, encode_frame(0, [1.5, 1.6, 1.7, 1.8, 1.9])):
        proc = subprocess.run(
            [sys.executable, "-m", "handctl", "glove", "calibrate", "--port", str(link),
             "--out", str(tmp_path / "c.json")],
            capture_output=True, stdin=subprocess.DEVNULL, text=True, cwd=tmp_path, timeout=60,
        )  # fmt: skip
    assert proc.returncode == 2, proc.stderr
    last = proc.stderr.strip().splitlines()[-1]
    assert last.startswith("handctl: error: stdin ended at the prompt for the open hand")
    assert "--yes" in last and "Traceback" not in proc.stderr
    assert not (tmp_path / "c.json").exists()


def test_glove_grasp_without_the_calibration_it_needs_says_so_before_waiting(tmp_path: Path):
    """Trained on calibrated readings, with no --calibration: the glove was watched first,
    so a glove that was not yet sending gave "no steady grasp" after the whole timeout."""
    link = tmp_path / "glove0"
    with _Pty(link, None):
        t0 = time.monotonic()
        proc = run("glove", "grasp", "--port", str(link), "--timeout", "30", cwd=tmp_path)
    assert time.monotonic() - t0 < 25
    one_line_error(proc, "trained on calibrated readings", "--calibration")


def test_record_append_keeps_what_it_cannot_rewrite(tmp_path: Path):
    """--append rewrites the file: a column of the user's own vanished silently, and grasps
    with and without a calibration were mixed into one file nothing could train on."""
    cal = tmp_path / "me.json"
    assert run("glove", "calibrate", "--simulate", "--out", str(cal), cwd=tmp_path).returncode == 0
    path = tmp_path / "mine.csv"
    text = _small_set().to_csv()
    path.write_text("\n".join(f"{ln},{'notes' if i == 0 else 'ok'}"
                              for i, ln in enumerate(text.splitlines())) + "\n")  # fmt: skip
    before = path.read_bytes()
    rec = ("glove", "record", "--simulate", "S2", "--object", "S2", "--samples", "5",
           "--out", str(path), "--append")  # fmt: skip
    one_line_error(run(*rec, "--calibration", str(cal), cwd=tmp_path), "'notes'", "new file")
    path.write_text(text)
    before = path.read_bytes()
    one_line_error(run(*rec, cwd=tmp_path), "carry a calibration", "--calibration")
    assert path.read_bytes() == before
    proc = run(*rec, "--calibration", str(cal), "--json", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert len(GloveSamples.read_csv(path)) == len(_small_set()) + 5


def test_pose_rows_kept_with_the_grasps_are_not_what_calibrate_or_with_simulated_need(
    tmp_path: Path,
):
    """The open and closed rows a user records to calibrate from (``calibrate --csv``) carry
    no calibration; kept in the file of calibrated grasps, they made --with-simulated refuse
    it ("needs calibrated recordings"). And calibrating from a CSV with no open rows said
    "needs samples of the open hand; none given" without naming the file or the pose."""
    from handctl_glove.data import with_prior

    own = _small_set()
    own.pose[:2] = ["open", "closed"]
    own.open_v[:2] = own.closed_v[:2] = np.nan
    mixed = with_prior(own, generate(seed=1, scale=0.2))
    assert mixed.calibrated and len(mixed) > len(own)  # the pose rows are not trained on
    path = tmp_path / "grasps.csv"
    path.write_text(_small_set().to_csv())
    one_line_error(
        run("glove", "calibrate", "--csv", str(path), "--out", str(tmp_path / "c.json"),
            cwd=tmp_path),
        "grasps.csv", "no rows of pose open", "--pose open",
    )  # fmt: skip
    assert not (tmp_path / "c.json").exists()


def test_a_glove_csv_replayed_with_uncalibrated_pose_rows_still_gives_its_calibration(
    tmp_path: Path,
):
    """``grasp --csv`` took the file's calibration only when every row had one, so open
    rows recorded after the grasps made it ask for --calibration."""
    from handctl_glove.sources import CsvGloveSource

    samples = _small_set()
    samples.pose[-1] = "open"
    samples.open_v[-1] = samples.closed_v[-1] = np.nan
    path = tmp_path / "replay.csv"
    path.write_text(samples.to_csv())
    cal = CsvGloveSource(path).calibration()
    assert cal is not None and np.allclose(cal.open_v, samples.open_v[-2])


def test_glove_grasp_with_training_data_without_sizes_says_so_before_the_session(
    tmp_path: Path,
):
    """Training rows without diameter_mm were found only once the glove recognised a
    shape, after the hand was opened, as "no diameter regressor for spheres"."""
    samples = _small_set()
    samples.diameter_mm[[s == "sphere" for s in samples.shape]] = np.nan
    path = tmp_path / "unsized.csv"
    path.write_text(samples.to_csv())
    proc = run("glove", "grasp", "--data", str(path), "--simulate", "S4", cwd=tmp_path)
    one_line_error(proc, "no diameter_mm for its sphere grasps", "at least 3")


def test_glove_grasp_sizes_a_shape_trained_on_two_diameters_by_its_closest_grasp(
    tmp_path: Path,
):
    """Training spheres of two sizes (55 and 75 mm) gave the diameter regressor a line
    through two points, and glove grasp sized every sphere on it (diameters no grasp was
    trained on, or past both) without a word, where evaluate warned. Fewer than 3 sizes of a
    shape are not regressed: the closest training grasp's diameter is used, and said."""
    samples = _small_set()
    spheres = np.array([s == "sphere" for s in samples.shape])
    samples.diameter_mm[spheres] = np.where(samples.diameter_mm[spheres] < 70, 55.0, 75.0)
    path = tmp_path / "two-sizes.csv"
    path.write_text(samples.to_csv())
    proc = run("glove", "grasp", "--data", str(path), "--simulate", "S4", "--json", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    got = json.loads(proc.stdout)
    assert got["sizing"] == {"cylinder": "regressed", "sphere": "nearest training grasp"}
    assert got["recognised"]["shape"] == "sphere"
    assert got["recognised"]["diameter_mm"] in (55.0, 75.0)
    warned = [ln for ln in proc.stderr.splitlines() if "warning" in ln]
    assert warned == [
        "handctl: warning: the training sphere grasps give 2 different diameter_mm values "
        "(55, 75 mm), too few to regress a diameter from (at least 3): a recognised sphere "
        "is given the diameter of the training sphere grasp closest to its reading"
    ]


def test_a_simulated_object_that_is_no_catalog_id_names_the_forms_allowed(tmp_path: Path):
    """--simulate sphere (no size) or a mistyped id ended "or give --shape/--mesh with
    sizes", flags no glove command has; it names the forms --simulate takes."""
    for name in ("sphere", "X1"):
        proc = run("glove", "grasp", "--simulate", name, cwd=tmp_path)
        one_line_error(proc, f"simulated object {name!r} is not a catalog id", "sphere/70mm")
        assert "--shape" not in proc.stderr


def test_grasp_help_names_every_controller():
    from handctl.control.controllers import CONTROLLERS

    # the help once offered event and open-loop only, though event-mass was accepted
    proc = run("glove", "grasp", "--help", env={"COLUMNS": "200"})
    assert proc.returncode == 0, proc.stderr
    line = next(ln for ln in proc.stdout.splitlines() if "--controller" in ln)
    for name in CONTROLLERS:
        assert name in line, name


def test_glove_grasp_says_when_a_finite_glove_ran_out_without_a_grasp(tmp_path: Path):
    """A simulated wearer round a 300 mm ball hardly bends (mean bend under 0.25), so no
    grasp is seen; its five seconds of readings end at once, and the error said "within
    20 s", which was not true. It says the readings ended, and what a grasp needs."""
    proc = run("glove", "grasp", "--simulate", "sphere/300mm", "--json", cwd=tmp_path)
    one_line_error(proc, "the glove readings ended after 250", "mean bend at least 0.25")
    assert "within 20 s" not in proc.stderr and proc.stdout == ""


def test_bad_input_is_one_line_and_writes_nothing(tmp_path: Path):
    out = tmp_path / "x.csv"
    one_line_error(
        run("glove", "record", "--simulate", "S2", "--pose", "sideways", "--out", str(out),
            cwd=tmp_path),
        "--pose", "sideways", "grasp",
    )  # fmt: skip
    one_line_error(
        run("glove", "record", "--simulate", "S2", "--csv", "a.csv", "--out", str(out),
            cwd=tmp_path),
        "exactly one glove source",
    )  # fmt: skip
    one_line_error(run("glove", "evaluate", "--data", "missing.csv", cwd=tmp_path), "missing.csv")
    bad = tmp_path / "bad.csv"
    bad.write_text("v_thumb,v_index,v_middle,v_ring,v_pinky\n1,2,3,4,five\n")
    one_line_error(run("glove", "evaluate", "--data", str(bad), cwd=tmp_path), "line 2", "v_pinky")
    cal = tmp_path / "cal.json"
    cal.write_text("{not json")
    one_line_error(
        run("glove", "grasp", "--simulate", "S2", "--calibration", str(cal), cwd=tmp_path),
        "cal.json",
        "not JSON",
    )
    one_line_error(
        run("glove", "grasp", "--simulate", "UO1", cwd=tmp_path), "UO1", "cylinders and spheres"
    )
    # a bad --height was once found only after the glove's object was recognised
    for height in ("-1", "nan", "9in"):
        one_line_error(
            run("glove", "grasp", "--simulate", "S2", "--height", height, cwd=tmp_path),
            "height",
            "outside H2's range 0 < H <= 6",
        )
    one_line_error(
        run("glove", "calibrate", "--simulate", "--out", str(tmp_path / "c.txt"), cwd=tmp_path),
        "--out",
        ".json",
    )
    assert not out.exists() and not (tmp_path / "c.txt").exists()


def test_glove_grasp_by_demonstration_on_the_simulated_hand(tmp_path: Path):
    """A simulated wearer holds the can C20; the glove recognises a cylinder of about its
    size, and the simulated H2 grasps that object and holds it."""
    proc = run("glove", "grasp", "--hand", "H2", "--backend", "sim", "--simulate", "C20",
               "--height", "2.5", "--json", cwd=tmp_path)  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    got = json.loads(proc.stdout)
    assert got["recognised"]["shape"] == "cylinder"
    assert got["recognised"]["diameter_mm"] == pytest.approx(66.04, rel=0.15)
    assert got["object"]["shape"] == "cylinder"
    assert got["targets"].startswith("simulated operator")
    grasp = got["grasp"]
    assert got["success"] is True and grasp["success"] is True
    assert grasp["object"] == got["object"]["id"]
    assert grasp["undergrasps"] == []
    assert [e["event"] for e in got["events"]][:2] == ["recognised", "say"]
    assert got["glove"]["readings"] >= 50 + 25  # a second open, then a steady window


def test_glove_grasp_drives_a_serial_hand_on_its_own_port(tmp_path: Path):
    """Grasp by demonstration on a hand over the serial line, the source's tele-manipulation:
    `glove grasp --backend serial` could not be given the hand's port (--port is the
    glove's), and the error said to give --port. The hand's options are --hand-port,
    --hand-calibration, --protocol, --hand-baud, --pace; here the emulated H2 holds the
    object the simulated wearer showed, and every frame it moved by came over the line."""
    from handctl.hardware.serial.emulator import Emulator
    from handctl.profile import load_profile

    base = ("glove", "grasp", "--hand", "H2", "--simulate", "C20", "--height", "2.5")
    one_line_error(
        run(*base, "--backend", "serial", cwd=tmp_path),
        "--backend serial needs --hand-port",
        "--port is the glove's",
    )
    one_line_error(
        run(*base, "--hand-port", "x", cwd=tmp_path),
        "--hand-port and --hand-calibration are for a real hand",
    )
    one_line_error(
        run(*base, "--backend", "serial", "--hand-port", "x", "--hand-baud", "0", cwd=tmp_path),
        "--hand-baud 0: must be a positive bit rate",
    )
    one_line_error(
        run(*base, "--hand-baud", "9600", cwd=tmp_path),
        "--hand-baud 9600: serial line settings, for a real hand (--backend serial)",
    )
    with Emulator(load_profile("H2"), tmp_path / "hand", line_timing=False) as emu:
        proc = run(*base, "--backend", "serial", "--hand-port", str(emu.link),
                   "--pace", "free", "--json", cwd=tmp_path)  # fmt: skip
        received = len(emu.received)
    assert proc.returncode == 0, proc.stderr
    got = json.loads(proc.stdout)
    assert got["recognised"]["shape"] == "cylinder"
    assert got["grasp"]["backend"] == "serial" and got["success"] is True
    assert received > 100  # the grasp's frames went over the line


def test_glove_grasp_takes_the_nearest_taught_grasp_when_the_store_has_one(tmp_path: Path):
    from handctl.learn.records import GraspRecord
    from handctl.learn.store import GraspStore
    from handctl.objects import catalog_object
    from handctl.profile import load_profile

    profile = load_profile("H2")
    pattern = {m.name: m.rest_deg for m in profile.motors}
    closing = [m for m in profile.motors if m.max_deg > m.rest_deg + 30][:3]
    for m in closing:
        pattern[m.name] = m.rest_deg + 0.5 * (m.max_deg - m.rest_deg)
    db = tmp_path / "taught.sqlite"
    with GraspStore(db) as store:
        gid = store.add(
            GraspRecord.of(profile, catalog_object("C20"), 2.5, pattern, [m.name for m in closing])
        )
    proc = run("glove", "grasp", "--hand", "H2", "--simulate", "C20", "--db", str(db),
               "--controller", "open-loop", "--json", cwd=tmp_path)  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    got = json.loads(proc.stdout)
    assert got["targets"] == f"taught #{gid} (C20 at 2.5 in)"
    motors = got["grasp"]["motors"]
    for m in closing:  # stage 1 aimed at the taught angles
        assert motors[m.name]["target_deg"] == pytest.approx(pattern[m.name], abs=0.01)


def test_glove_grasp_from_a_glove_on_a_serial_port(tmp_path: Path):
    """The whole user path over a real pty: a calibrated (emulated) glove streams frames,
    some corrupted; the session waits in wall time for a steady hold, then grasps."""
    cal = tmp_path / "cal.json"
    assert run("glove", "calibrate", "--simulate", "--seed", "6", "--out", str(cal),
               cwd=tmp_path).returncode == 0  # fmt: skip
    link = tmp_path / "glove0"
    source = SimulatedGlove("open=1.5,S7=30", seed=6)  # the same simulated wearer
    with GloveEmulator(link, source, rate_hz=50.0, bad_fraction=0.05, seed=2):
        proc = run("glove", "grasp", "--hand", "H2", "--port", str(link), "--calibration",
                   str(cal), "--timeout", "15", "--json", cwd=tmp_path)  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    got = json.loads(proc.stdout)
    # At least the half second (at 50 Hz) a steady hold needs; how many of the open phase
    # come before it depends on how long the command takes to start and open the port
    # (pyserial flushes what came before), which made a bound of 75 fail on a slow start.
    assert got["glove"]["source"] == "port" and got["glove"]["frames"] >= 25
    assert got["glove"]["bad_frames"] >= 0 and "lost_frames" in got["glove"]
    assert got["recognised"]["shape"] == "sphere"
    assert got["recognised"]["diameter_mm"] == pytest.approx(82.55, rel=0.15)
    assert got["grasp"]["object"].startswith("glove-sphere-")


def test_glove_grasp_with_a_grasp_network_aims_at_its_prediction(tmp_path: Path):
    """--model: the recognised object goes to the network, whose angles are stage 1's
    targets. The network learns smooth made-up patterns here (what it predicts is another
    test's business; that the glove's object reaches it is this one's)."""
    from handctl.learn.dataset import DEFAULT_HEIGHTS_IN, dataset_objects
    from handctl.learn.predictor import Predictor
    from handctl.learn.records import GraspRecord
    from handctl.learn.store import GraspStore
    from handctl.objects import ObjectSpec
    from handctl.profile import load_profile

    profile = load_profile("H2")
    db = tmp_path / "grasps.sqlite"
    with GraspStore(db) as store:
        for obj in dataset_objects():
            for h in DEFAULT_HEIGHTS_IN:
                g = obj.g_r(profile)
                angles = {
                    m.name: m.rest_deg + (m.max_deg - m.rest_deg) * (0.85 - 0.5 * g + 0.02 * h)
                    for m in profile.motors
                }
                store.add(
                    GraspRecord.of(profile, obj, h, angles, profile.motor_names, role=obj.role)
                )
    model = tmp_path / "net.pt"
    proc = run("train", "--hand", "H2", "--kind", "CySp", "--hidden", "4", "--iterations",
               "400", "--db", str(db), "--out", str(model), cwd=tmp_path)  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    proc = run("glove", "grasp", "--hand", "H2", "--simulate", "C20", "--model", str(model),
               "--controller", "open-loop", "--json", cwd=tmp_path)  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    got = json.loads(proc.stdout)
    assert got["targets"] == "model net.pt"
    o = got["object"]
    spec = ObjectSpec(o["id"], o["shape"], o["length_m"], o["diameter_m"])
    predicted = Predictor.load(model, profile).predict(spec, got["height_in"])
    for name, m in got["grasp"]["motors"].items():
        assert m["target_deg"] == pytest.approx(predicted.angles[name], abs=0.05), name


# -- your grasps with the simulated population -----------------------------------------------
def _own_recordings(seed: int) -> tuple[GloveSamples, GloveSamples]:
    """A wearer in no data set: 10 grasps of their own to train on (each trained sphere
    once, as many cylinders across the sizes), and 5 of every catalog sphere and cylinder to
    test on, all with one calibration."""
    from handctl_glove.data import grasp_objects, short_recording_objects, wearer_grasps

    glove = SimulatedGlove("open=1", seed=seed)
    cal = glove.calibration()
    objs = grasp_objects()
    rng = np.random.default_rng([seed, 13])
    train = wearer_grasps(glove.wearer, short_recording_objects(), rng, calibration=cal)
    every = objs["trained"] + objs["unknown"]
    test = wearer_grasps(glove.wearer, every, rng, per_object=5, set_name="mine", calibration=cal)
    return train, test


def test_ten_own_grasps_with_the_simulated_set_recognise_a_new_wearer_better():
    """The wearers the simulated set fits worst (seeds 0, 2, 5: 65-78 % of their spheres)
    gain from ten grasps of their own added to it, more than from either part alone."""
    from handctl_glove.classify import GloveRecognizer
    from handctl_glove.data import with_prior

    gains = []
    for seed in (0, 2, 5):
        train, test = _own_recordings(seed)
        prior = generate(seed)
        y = test.labels()
        sim_only = GloveRecognizer.fit(prior.select([s != "" for s in prior.shape]), seed=seed)
        both = GloveRecognizer.fit(with_prior(train, prior).split()["train"], seed=seed)
        alone = GloveRecognizer.fit(train, seed=seed)
        acc = {
            name: float(np.mean(rec.predict("svm", test) == y))
            for name, rec in (("sim", sim_only), ("both", both), ("own", alone))
        }
        assert acc["both"] > acc["sim"] + 0.01, (seed, acc)  # measured +3.9 to +7.1 points
        assert acc["both"] > acc["own"], (seed, acc)
        assert acc["both"] >= 0.9, (seed, acc)
        gains.append(acc["both"] - acc["sim"])
    assert np.mean(gains) >= 0.03, gains  # measured 0.052


def test_with_prior_weights_the_own_rows_and_keeps_their_test_sets():
    from handctl_glove.data import with_prior

    train, test = _own_recordings(1)
    prior = generate(1)
    merged = with_prior(GloveSamples.concat([train, test]), prior)
    sets = merged.split()
    n_prior = sum(1 for s in prior.shape if s)
    repeat = round(n_prior / len(train))
    assert len(sets["train"]) == n_prior + repeat * len(train)
    assert sets["train"].wearer.count(train.wearer[0]) == repeat * len(train)
    assert len(sets["mine"]) == len(test)  # still a test set, never trained on


def test_evaluate_and_grasp_with_simulated_from_a_csv(tmp_path: Path):
    train, test = _own_recordings(0)
    mine = tmp_path / "mine.csv"
    mine.write_text(GloveSamples.concat([train, test]).to_csv())
    alone = json.loads(run("glove", "evaluate", "--data", str(mine), "--json", cwd=tmp_path).stdout)
    proc = run("glove", "evaluate", "--data", str(mine), "--with-simulated", "--json", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    both = json.loads(proc.stdout)
    assert both["with_simulated"] is True and alone["with_simulated"] is False
    assert [s["name"] for s in both["sets"]] == ["mine"]
    assert both["train"]["n"] > 10 * alone["train"]["n"]
    assert both["svm"]["accuracy"][0] > alone["svm"]["accuracy"][0]
    grasp = run(
        "glove", "grasp", "--simulate", "S2", "--data", str(mine), "--with-simulated", "--json",
        cwd=tmp_path,
    )  # fmt: skip
    assert grasp.returncode == 0, grasp.stderr
    assert json.loads(grasp.stdout)["recognised"]["shape"] in ("sphere", "cylinder")
    one_line_error(run("glove", "evaluate", "--with-simulated", cwd=tmp_path), "--data")
    # --scale sizes the simulated set only: with --data it was ignored without a word.
    for extra in ((), ("--with-simulated",)):
        one_line_error(
            run("glove", "evaluate", "--data", str(mine), "--scale", "4", *extra, cwd=tmp_path),
            "--scale 4",
            "not used",
        )
    volts_only = tmp_path / "volts.csv"
    volts_only.write_text(
        "shape,diameter_mm,set,v_thumb,v_index,v_middle,v_ring,v_pinky\n"
        "sphere,65,train,1.1,1.2,1.3,1.4,1.5\ncylinder,40,train,1.5,1.4,1.3,1.2,1.1\n"
    )
    one_line_error(
        run("glove", "evaluate", "--data", str(volts_only), "--with-simulated", cwd=tmp_path),
        "calibrated",
    )
    # Only calibration poses, no grasp: what is missing is grasps, not a calibration.
    poses = tmp_path / "poses.csv"
    poses.write_text("pose,v_thumb,v_index,v_middle,v_ring,v_pinky\nopen,1.1,1.2,1.3,1.4,1.5\n")
    one_line_error(
        run("glove", "evaluate", "--data", str(poses), "--with-simulated", cwd=tmp_path),
        "no labelled training grasps",
    )


def test_teach_with_the_glove_modality_names_it_as_every_plugin_message_does(tmp_path):
    """`teach --modality glove` said "the glove modality needs ...", not the
    "modality 'glove' (from handctl-glove V)" every other plugin message uses."""
    from importlib.metadata import version

    db = tmp_path / "g.sqlite"
    proc = run("teach", "--modality", "glove", "--hand", "H2", "--object", "C22",
               "--height", "2.5", "--db", str(db), cwd=tmp_path)  # fmt: skip
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1, proc.stderr
    named = f"modality 'glove' (from handctl-glove {version('handctl-glove')})"
    assert proc.stderr.startswith(f"handctl: error: {named} needs a glove source"), proc.stderr
    assert "handctl glove grasp" in proc.stderr


def test_glove_grasp_finds_a_physical_hands_taught_grasps(tmp_path: Path):
    """A grasp taught on a physical hand holds the profile's hardware digest (records.
    recorded_digest); the glove looked for taught grasps by the full digest, found none, and
    fell back to the simulated operator although nearest_taught would have used them."""
    from handctl_glove.cli import _targets_source

    from handctl.learn.records import GraspRecord
    from handctl.learn.store import GraspStore
    from handctl.objects import catalog_object
    from handctl.profile import load_profile

    profile = load_profile("H2")
    pattern = {m.name: m.rest_deg for m in profile.motors}
    db = tmp_path / "taught.sqlite"
    with GraspStore(db) as store:
        store.add(
            GraspRecord.of(profile, catalog_object("C20"), 2.5, pattern, [], backend="serial")
        )
    predict, name = _targets_source(None, None, str(db), profile)
    assert name == "nearest taught grasp" and predict is not None
    assert predict(catalog_object("C20"), 2.5)[0] == pytest.approx(pattern)
