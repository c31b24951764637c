"""A synthetic speech corpus of voice commands: espeak-ng voices, mixed with noise by sox.

We have no recordings of people, so the corpus is made the way the source's test was run
(speakers x commands, quiet and with background sound) from espeak-ng's English voices:
several accents, each with voice variants (male/female timbres), each utterance rendered
up to four ways (two speeds, then two pitches) so a failed first try can be repeated as a
person would. Noisy copies add pink, brown or "music" (plucked chords) background from sox
at a chosen signal-to-noise ratio. Out-of-grammar phrases test the rejection path.

Files are generated on demand into a cache folder (never committed); a file's name is a hash
of everything that made it, so a cache is reused across runs and never stale.
"""

from __future__ import annotations

import hashlib
import os
import random
import shutil
import subprocess
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from handctl.errors import HandctlError
from handctl_voice.grammar import MOVE_ANGLES_DEG, VoiceCommand, spoken

SAMPLE_RATE_HZ = 16000


@dataclass(frozen=True)
class Speaker:
    """An espeak-ng voice: ``voice`` (e.g. "en-gb-scotland") plus a variant ("m3", "f2")."""

    voice: str
    variant: str

    @property
    def name(self) -> str:
        return f"{self.voice}+{self.variant}"


@dataclass(frozen=True)
class Rendition:
    """How one attempt is spoken: ``speed`` in words per minute, ``pitch`` 0..99 (espeak)."""

    speed: int
    pitch: int


RENDITIONS = (Rendition(165, 50), Rendition(130, 50), Rendition(150, 35), Rendition(150, 65))
"""Attempt order: first try at a brisk speed, then slower, then lower and higher pitch."""

# Development speakers (threshold and rejection rules were chosen on them) and test speakers
# (the reported figures) share no accent + variant pair.
DEV_SPEAKERS = (
    Speaker("en-us", "klatt"),
    Speaker("en-gb", "klatt2"),
    Speaker("en-gb-scotland", "klatt3"),
    Speaker("en-gb-x-rp", "m3"),
    Speaker("en-029", "klatt4"),
    Speaker("en-us-nyc", "f2"),
    # Six more, with voice variants no test speaker has (a larger set to choose on).
    Speaker("en-us", "f4"),
    Speaker("en-gb", "m7"),
    Speaker("en-gb-scotland", "f4"),
    Speaker("en-gb-x-rp", "m7"),
    Speaker("en-029", "f5"),
    Speaker("en-us-nyc", "m8"),
)
TEST_SPEAKERS = (
    Speaker("en-us", "m1"),
    Speaker("en-us", "klatt5"),
    Speaker("en-gb", "f1"),
    Speaker("en-gb", "klatt6"),
    Speaker("en-gb-scotland", "m2"),
    Speaker("en-gb-scotland", "klatt"),
    Speaker("en-gb-x-rp", "f3"),
    Speaker("en-gb-x-rp", "klatt3"),
    Speaker("en-gb-x-gbclan", "m4"),
    Speaker("en-gb-x-gbcwmd", "klatt2"),
    Speaker("en-029", "m5"),
    Speaker("en-029", "klatt6"),
    Speaker("en-us-nyc", "klatt4"),
    Speaker("en-us-nyc", "m6"),
)
"""Fourteen test speakers, as the source had: no accent + variant pair of the development
set, and two accents (Lancaster, West Midlands) it never heard."""

# Phrases no command should come out of: near misses sharing command words, everyday
# sentences, and single words. Development and test phrases are disjoint.
DEV_OUT_OF_GRAMMAR = (
    "close the door",
    "close the box",
    "open a book",
    "have a good day",
    "thank you very much",
    "open the window",
    "hand me the cup",
    "half past two",
    "grasp the bottle",
    "what time is it",
    "hello there robot",
    "turn on the light",
    "cancel that",
    "move your finger",
    "good morning",
    "shake hands",
)
TEST_OUT_OF_GRAMMAR = (
    "close your eyes",
    "open the fridge",
    "give me a hand",
    "have a nice day",
    "grab the mug",
    "where is the kitchen",
    "thanks a lot",
    "switch off the radio",
    "never mind",
    "point at the screen",
    "nice weather today",
    "lift your arm",
    "stay here",
    "hold on a second",
)

NOISES = ("pink", "brown", "babble")
BABBLE_SENTENCES = [
    "The weather will stay mild through the weekend with some rain in the north.",
    "Traffic on the main road is slow because of works near the bridge.",
    "Our next guest has written three books about gardening in small spaces.",
    "Prices of fresh fruit went up again this month across the country.",
    "The match ended in a draw after a long and tiring second half.",
]
BABBLE_VOICES = ["en-gb+m2", "en-us+f3", "en-gb-x-rp+f2"]
NOISE_SNR_DB = 10.0
"""Speech-to-noise power ratio of the noisy condition (dB), speech RMS over its own span."""


def default_cache_dir() -> Path:
    """``$HANDCTL_CACHE_DIR/voice-corpus``, else ``$XDG_CACHE_HOME`` or ``~/.cache``."""
    base = os.environ.get("HANDCTL_CACHE_DIR")
    if base:
        return Path(base) / "voice-corpus"
    xdg = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(xdg) / "handctl" / "voice-corpus"


def check_tools() -> None:
    """HandctlError naming the missing program when espeak-ng or sox is not installed."""
    for tool in ("espeak-ng", "sox"):
        if shutil.which(tool) is None:
            raise HandctlError(
                f"{tool} is not installed; the voice corpus needs espeak-ng and sox "
                "(`make sysdeps`)"
            )


def _run(args: Sequence[str], data: bytes | None = None) -> bytes:
    done = subprocess.run(list(args), input=data, capture_output=True, check=False)
    if done.returncode != 0:
        raise HandctlError(
            f"{args[0]} failed ({done.returncode}): {done.stderr.decode(errors='replace')}"
        )
    return done.stdout


def _sox_16k(wav: bytes, out: Path, *effects: str) -> None:
    """Convert a WAV (bytes) to the corpus format (16 kHz mono 16-bit) at ``out``, with sox
    ``effects`` applied after the conversion."""
    _run(
        [
            "sox",
            "-R",  # sox dithers what it resamples: a fixed seed makes each file the same each run
            "-t",
            "wav",
            "-",
            "-r",
            str(SAMPLE_RATE_HZ),
            "-c",
            "1",
            "-b",
            "16",
            str(out),
            *effects,
        ],
        wav,
    )


class Synthesizer:
    """Makes corpus WAV files (16 kHz mono 16-bit) in ``cache_dir``, reusing ones made."""

    def __init__(self, cache_dir: str | Path | None = None) -> None:
        check_tools()
        self.cache_dir = Path(cache_dir) if cache_dir is not None else default_cache_dir()
        self.cache_dir.mkdir(parents=True, exist_ok=True)

    def _path(self, *key: object) -> Path:
        digest = hashlib.sha1(repr(key).encode()).hexdigest()[:16]
        return self.cache_dir / f"{digest}.wav"

    def speech(self, text: str, speaker: Speaker, rendition: Rendition) -> Path:
        """``text`` spoken by ``speaker``, with 0.3 s of silence either side."""
        path = self._path("speech", text, speaker, rendition)
        if not path.exists():
            wav = _run(
                [
                    "espeak-ng",
                    "-v",
                    speaker.name,
                    "-s",
                    str(rendition.speed),
                    "-p",
                    str(rendition.pitch),
                    "--stdout",
                    text,
                ]
            )
            tmp = path.with_suffix(f".{os.getpid()}.part.wav")
            _sox_16k(wav, tmp, "pad", "0.3", "0.3")
            tmp.replace(path)  # whole files only: a killed run leaves no half-made entry
        return path

    def _noise(self, noise: str, duration: float, seed: int) -> np.ndarray:
        """A noise clip of ``duration`` s (cached): sox's pink or brown noise, or babble: an
        espeak-ng voice reading unrelated sentences (a radio or a room of talk behind the
        speaker, the hardest background for a recogniser of speech)."""
        path = self._path("noise", noise, round(duration, 3), seed)
        if not path.exists():
            tmp = path.with_suffix(f".{os.getpid()}.part.wav")
            if noise == "babble":
                rng = random.Random(seed)
                text = " ".join(rng.sample(BABBLE_SENTENCES, len(BABBLE_SENTENCES)))
                voice = rng.choice(BABBLE_VOICES)
                wav = _run(["espeak-ng", "-v", voice, "-s", "175", "--stdout", text])
                start, length = f"{rng.uniform(0, 3):.2f}", f"{duration:.3f}"
                # trim a stretch, pad it in case the reading was short, cut to length
                _sox_16k(wav, tmp, "trim", start, length, "pad", "0", length, "trim", "0", length)
            else:
                _run(
                    [
                        "sox",
                        "-R",
                        "-n",
                        "-r",
                        str(SAMPLE_RATE_HZ),
                        "-c",
                        "1",
                        "-b",
                        "16",
                        str(tmp),
                        *_noise_effects(noise, duration),
                    ]
                )
            tmp.replace(path)
        return _samples(path)

    def noisy(self, clean: Path, noise: str, snr_db: float, seed: int) -> Path:
        """``clean`` mixed with ``noise`` (pink, brown or music) at ``snr_db`` dB."""
        if noise not in NOISES:
            raise HandctlError(f"unknown noise {noise!r}; allowed: {', '.join(NOISES)}")
        path = self._path("noisy", clean.name, noise, snr_db, seed)
        if path.exists():
            return path
        speech = _samples(clean)
        duration = len(speech) / SAMPLE_RATE_HZ
        noise_s = self._noise(noise, duration, seed)
        # Speech power over its voiced span (the padding is silence), noise over all of it.
        voiced = speech[np.abs(speech) > 0.02 * np.abs(speech).max()] if speech.any() else speech
        p_speech = float(np.mean(voiced**2)) if voiced.size else 0.0
        p_noise = float(np.mean(noise_s**2)) or 1e-12
        gain = np.sqrt(p_speech / (p_noise * 10 ** (snr_db / 10)))
        tmp = path.with_suffix(f".{os.getpid()}.part.wav")
        noise_path = self._path("noise", noise, round(duration, 3), seed)
        _run(
            [
                "sox",
                "-R",
                "-m",
                "-v",
                "1",
                str(clean),
                "-v",
                f"{gain:.6f}",
                str(noise_path),
                "-b",
                "16",
                str(tmp),
                "trim",
                "0",
                f"{duration:.4f}",
            ]
        )
        tmp.replace(path)
        return path


def _noise_effects(noise: str, duration: float) -> list[str]:
    return ["synth", f"{duration:.3f}", f"{noise}noise"]


def _samples(path: Path) -> np.ndarray:
    from handctl_voice.recognizer import read_wav

    return read_wav(path).astype(np.float64) / 32768.0


@dataclass(frozen=True)
class Utterance:
    """One corpus entry: what was said (None for out-of-grammar), by whom, how."""

    text: str
    command: VoiceCommand | None
    speaker: Speaker


def command_set(
    object_ids: Sequence[str], heights_in: Sequence[float], n_grasps: int, seed: int
) -> list[VoiceCommand]:
    """The commands each speaker says: the source's three and stop, yes, no, plus
    ``n_grasps`` grasp commands of objects and heights drawn with ``seed``."""
    rng = random.Random(seed)
    fixed = [VoiceCommand(k) for k in MOVE_ANGLES_DEG] + [
        VoiceCommand("stop"),
        VoiceCommand("yes"),
        VoiceCommand("no"),
    ]
    grasps = [
        VoiceCommand("grasp", rng.choice(list(object_ids)), rng.choice(list(heights_in)))
        for _ in range(n_grasps)
    ]
    return fixed + grasps


def utterances(
    speakers: Sequence[Speaker],
    commands: Sequence[VoiceCommand],
    out_of_grammar: Sequence[str],
) -> list[Utterance]:
    """Every speaker saying every command and every out-of-grammar phrase."""
    items = []
    for sp in speakers:
        items += [Utterance(spoken(c), c, sp) for c in commands]
        items += [Utterance(t, None, sp) for t in out_of_grammar]
    return items
