"""Where glove readings come from: a serial port, a CSV file, or a simulated wearer.

Every source has one non-blocking call, :meth:`GloveSource.read`, returning the readings
that arrived since the last call (each five voltages, V), so a modality can poll it once per
control period. A serial port is opened with pyserial's ``serial_for_url``: a device path
(``/dev/ttyACM0``, an emulator's pty link) or any pyserial URL (``socket://host:port``,
``loop://``).
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Self

import numpy as np

from handctl.errors import HandctlError
from handctl_glove.hand_model import (
    FINGERS,
    GraspGeometry,
    Wearer,
    grasp_joints,
    pose_joints,
)
from handctl_glove.protocol import SEQ_MOD, FrameParser, GloveFrame, ParserStats

RATE_HZ = 50.0
"""Readings per second of the simulated glove, the emulator and CSV replay."""


class GloveSource(ABC):
    """A stream of glove readings (rows of 5 volts, thumb to pinky)."""

    realtime: bool = False
    """Readings arrive in wall-clock time (a port): the session must keep pace."""

    @abstractmethod
    def read(self) -> list[tuple[float, ...]]:
        """The readings that arrived since the last call (maybe none); never blocks long."""

    @property
    def finished(self) -> bool:
        """No reading will ever come again (a file or script that has ended)."""
        return False

    def stats(self) -> dict[str, Any]:
        return {}

    def close(self) -> None:  # noqa: B027  # most sources hold nothing
        """Release the port or file."""

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class SerialGloveSource(GloveSource):
    """Frames of :mod:`handctl_glove.protocol` from a serial port; bad frames are counted."""

    realtime = True

    def __init__(self, port: str, baudrate: int = 115200) -> None:
        import serial

        try:
            self._ser = serial.serial_for_url(port, baudrate=baudrate, timeout=0)
        except (serial.SerialException, OSError, ValueError) as exc:
            reason = " ".join(str(exc).split()) or type(exc).__name__
            raise HandctlError(f"cannot open glove port {port!r}: {reason}") from None
        self.port = port
        self.parser = FrameParser()
        # What a port buffered before we opened it is old news (an earlier pose).
        self._ser.reset_input_buffer()

    def read(self) -> list[tuple[float, ...]]:
        return [f.volts for f in self.read_frames()]

    def read_frames(self) -> list[GloveFrame]:
        """As :meth:`read`, with each reading's ``seq`` (for its time in the stream)."""
        import serial

        try:
            data = self._ser.read(4096)
        except (serial.SerialException, OSError) as exc:
            raise HandctlError(f"glove port {self.port!r} failed: {exc}") from None
        return self.parser.feed(data) if data else []

    def drain(self) -> None:
        """Drop every reading the port holds (all of them, not one read's 4 KB: a pty or a
        USB serial port buffers tens of seconds of frames while the wearer reads a prompt),
        so what is read next is what the glove sends from now on."""
        import time

        import serial

        try:
            self._ser.reset_input_buffer()
            # A URL transport may not flush: read what is waiting until nothing is (bounded,
            # for a glove sending faster than this empties it). Only what is waiting: a
            # blocking read() would also swallow up to 0.5 s of the glove's fresh readings,
            # the very pose the caller wants next.
            end = time.monotonic() + 0.5
            while (waiting := self._ser.in_waiting) and time.monotonic() < end:
                self._ser.read(waiting)
        except (serial.SerialException, OSError) as exc:
            raise HandctlError(f"glove port {self.port!r} failed: {exc}") from None
        self.parser.resync()

    def read_for(self, seconds: float, wait_s: float = 0.0) -> list[tuple[float, ...]]:
        """Every reading that arrives in ``seconds`` (s) of wall time from the first one,
        which is waited for up to ``wait_s`` (s; at least ``seconds``): a board that
        resets when its port is opened (an Arduino Uno or Nano does) is silent for a second
        or two, which took the start of the window, or all of it. [] if none arrives."""
        import time

        deadline = time.monotonic() + max(seconds, wait_s)  # for the first reading
        rows: list[tuple[float, ...]] = []
        while time.monotonic() < deadline:
            got = self.read()
            if got and not rows:
                deadline = time.monotonic() + seconds  # the window starts at the first
            rows.extend(got)
            if not got:
                time.sleep(0.005)
        return rows

    def what_arrived(self) -> str:
        """What came over the port, for an error when no good reading did: nothing, or how
        many bad frames (by reason) and junk bytes, which point at the baud rate or the
        board's frame format rather than at the glove being silent."""
        st = self.parser.stats
        if not (st.bad_frames or st.junk_bytes):
            if st.frames:
                # Good frames came, then stopped: "nothing arrived" was not true.
                return (
                    f"{st.frames} good frames arrived, then nothing more; did the glove stop "
                    "sending, or its cable come loose?"
                )
            return "nothing arrived on the port; is the glove sending? (check --port, --baudrate)"
        reasons = ", ".join(f"{k} {v}" for k, v in sorted(st.bad.items()))
        return (
            f"{st.frames} good frames, {st.bad_frames} bad ({reasons or 'none'}) and "
            f"{st.junk_bytes} junk bytes arrived: check --baudrate and that the board sends "
            "$G,<seq>,<5 volts>*<checksum> lines (docs/glove.md)"
        )

    @property
    def parser_stats(self) -> ParserStats:
        return self.parser.stats

    def stats(self) -> dict[str, Any]:
        return self.parser.stats.to_json()

    def close(self) -> None:
        self._ser.close()


def seq_index(seqs: Sequence[int]) -> np.ndarray:
    """Each reading's place in the glove's count, from 0 at the first: ``seq`` unwrapped
    (65535 is followed by 0), so a frame lost on the way leaves a gap. A ``seq`` repeated, or
    one far behind (a board restarting its count), is taken as the next reading."""
    index = np.zeros(len(seqs), dtype=np.int64)
    for i in range(1, len(seqs)):
        step = (seqs[i] - seqs[i - 1]) % SEQ_MOD
        index[i] = index[i - 1] + (step if 0 < step < SEQ_MOD // 2 else 1)
    return index


def stream_times(
    index: Sequence[int] | np.ndarray,
    arrivals: Sequence[tuple[int, float]],
    rate_hz: float = RATE_HZ,
) -> np.ndarray:
    """Time (s) of each reading from the first, at the glove's own pace: ``index`` (see
    :func:`seq_index`) times the glove's period.

    The period is measured: the arrival time (s, any clock) of the last reading of each
    read, given as ``(position in index, time)``, fitted by least squares against its
    index. Readings that came in one read share an arrival time, so arrival times alone
    stamp them alike; the sequence keeps them apart and in step. With fewer than two reads
    to fit (or a fit that is not a positive period) the period is ``1 / rate_hz``.
    """
    idx = np.asarray(index, dtype=float)
    if not len(idx):
        return idx
    period = 1.0 / rate_hz
    x = np.array([idx[pos] for pos, _ in arrivals], dtype=float)
    t = np.array([when for _, when in arrivals], dtype=float)
    if len(np.unique(x)) >= 2:
        slope = float(np.polyfit(x, t, 1)[0])
        if math.isfinite(slope) and slope > 0:
            period = slope
    return (idx - idx[0]) * period


class CsvGloveSource(GloveSource):
    """Rows of a glove CSV (``v_*`` columns), one per :meth:`read` call, in file order."""

    def __init__(self, path: str | Path, *, pose: str | None = None) -> None:
        from handctl_glove.data import GloveSamples

        samples = GloveSamples.read_csv(path)
        if pose is not None:
            samples = samples.select([p == pose for p in samples.pose])
        self.samples = samples
        self._i = 0

    def read(self) -> list[tuple[float, ...]]:
        if self._i >= len(self.samples):
            return []
        row = tuple(float(v) for v in self.samples.volts[self._i])
        self._i += 1
        return [row]

    @property
    def finished(self) -> bool:
        return self._i >= len(self.samples)

    def calibration(self) -> Any:
        """The calibration the file's rows carry (the last such row's), or None.

        Not only when every row has one: open and closed rows recorded to calibrate from
        carry none, and kept in the file they hid the grasps' calibration."""
        from handctl_glove.data import GloveCalibration

        s = self.samples
        have = np.nonzero(np.isfinite(s.open_v).all(axis=1))[0]
        if not len(have):
            return None
        last = int(have[-1])
        return GloveCalibration(tuple(s.open_v[last]), tuple(s.closed_v[last]))


@dataclass(frozen=True)
class Segment:
    """One stretch of a simulated session: a pose ("open"/"closed") or an object held, for
    ``seconds`` (s)."""

    what: str
    seconds: float
    geometry: GraspGeometry | None = None


def parse_script(text: str) -> list[Segment]:
    """``open=1,closed=1,S2=3,sphere/70mm=2,cylinder/66mm/120mm=2`` -> segments.

    A name is ``open``, ``closed``, a catalog cylinder or sphere id, or ``SHAPE/DIAMETER``
    (``/LENGTH`` for a cylinder; sizes with units, bare inches); ``=SECONDS`` defaults to 3 s.
    """
    segments = []
    for token in (t.strip() for t in text.split(",")):
        if not token:
            continue
        name, sep, secs = token.partition("=")
        try:
            seconds = float(secs) if sep else 3.0
        except ValueError:
            seconds = float("nan")
        if not (seconds > 0 and seconds < 3600):
            raise HandctlError(
                f"simulated glove segment {token!r}: duration {secs!r} must be seconds in (0, 3600)"
            )
        segments.append(Segment(name.strip().lower(), seconds, _geometry(name.strip())))
    if not segments:
        raise HandctlError(f"simulated glove script {text!r} names nothing to do")
    return segments


def _geometry(name: str) -> GraspGeometry | None:
    from handctl.objects import catalog_object
    from handctl.units import parse_length

    if name.lower() in ("open", "closed"):
        return None
    if "/" in name:
        parts = name.split("/")
        shape = parts[0].strip().lower()
        if shape not in ("cylinder", "sphere") or len(parts) not in (2, 3):
            raise HandctlError(
                f"simulated object {name!r}: use sphere/DIAMETER or cylinder/DIAMETER[/LENGTH], "
                "e.g. sphere/70mm"
            )
        d = parse_length(parts[1], what="diameter")
        length = parse_length(parts[2], what="length") if len(parts) == 3 else 4 * d
        return GraspGeometry(shape, d * 1e3, (d if shape == "sphere" else length) * 1e3)
    try:
        spec = catalog_object(name)
    except HandctlError:
        # The catalog's own message ends "or give --shape/--mesh with sizes", flags no glove
        # command has: name the form --simulate takes instead.
        raise HandctlError(
            f"simulated object {name!r} is not a catalog id; allowed: a catalog cylinder or "
            "sphere (S2, C20; see `handctl objects list`), or sphere/DIAMETER or "
            "cylinder/DIAMETER[/LENGTH], e.g. sphere/70mm"
        ) from None
    if spec.shape not in ("cylinder", "sphere"):
        raise HandctlError(
            f"simulated object {spec.id} is a {spec.shape}; the glove model grasps cylinders "
            "and spheres"
        )
    return GraspGeometry(spec.shape, spec.diameter_m * 1e3, spec.length_m * 1e3)


class SimulatedGlove(GloveSource):
    """A simulated wearer going through a script of poses and grasps at :data:`RATE_HZ`.

    Between segments the joints move to the new posture over ``transition_s``; while a
    posture is held, the joints tremble (0.5 deg) and the strips have their noise. Each
    :meth:`read` returns one reading (the source is driven by its caller's clock), or, with
    ``loop``, starts the script again at its end.
    """

    def __init__(
        self,
        script: list[Segment] | str,
        *,
        wearer: Wearer | None = None,
        seed: int = 0,
        rate_hz: float = RATE_HZ,
        transition_s: float = 0.4,
        loop: bool = False,
    ) -> None:
        self.segments = parse_script(script) if isinstance(script, str) else list(script)
        self._rng = np.random.default_rng(seed)
        # Its own stream of wearers: never one of a generated data set's (seeded by seed alone).
        self.wearer = wearer or Wearer.random(np.random.default_rng([seed, 97]), f"sim{seed}")
        self.rate_hz = rate_hz
        self.transition_s = transition_s
        self.loop = loop
        self._frames = self._generate()
        self._done = False

    def _posture(self, seg: Segment) -> dict[str, np.ndarray]:
        if seg.geometry is None:
            return pose_joints(self.wearer, seg.what, self._rng)
        return grasp_joints(self.wearer, seg.geometry, self._rng)

    def _generate(self) -> Iterator[tuple[float, ...]]:
        while True:
            previous: dict[str, np.ndarray] | None = None
            for seg in self.segments:
                target = self._posture(seg)
                n = max(1, round(seg.seconds * self.rate_hz))
                ramp = max(1, round(self.transition_s * self.rate_hz))
                for k in range(n):
                    a = 1.0 if previous is None else min(1.0, (k + 1) / ramp)
                    joints = {
                        f: (
                            target[f]
                            if previous is None
                            else previous[f] + a * (target[f] - previous[f])
                        )
                        + self._rng.normal(0.0, 0.5, target[f].shape)
                        for f in FINGERS
                    }
                    bends = np.array([self.wearer.sensed_bend_deg(f, joints[f]) for f in FINGERS])
                    yield tuple(float(v) for v in self.wearer.volts(bends, self._rng))
                previous = target
            if not self.loop:
                return

    def read(self) -> list[tuple[float, ...]]:
        if self._done:
            return []
        try:
            return [next(self._frames)]
        except StopIteration:
            self._done = True
            return []

    @property
    def finished(self) -> bool:
        return self._done

    def calibration(self) -> Any:
        """This wearer's calibration, measured as ``handctl glove calibrate`` would."""
        from handctl_glove.data import calibrate_wearer

        return calibrate_wearer(self.wearer, np.random.default_rng(self._rng.integers(2**32)))
