"""Offline speech recognition of voice commands with pocketsphinx, and its rejection path.

Each utterance (resampled to 16 kHz, brought to one level, dithered) is decoded

1. against the command grammar (:func:`handctl_voice.grammar.jsgf`): the best command path;
2. by an unconstrained phone loop (pocketsphinx's ``allphone`` search with its English
   phone bigram): the best any sequence of English phones can do.

A grammar decode always ends on *some* path, so on its own it maps anything (a cough, "close
the door") onto a command. The answer is "not understood" (command None) unless

* the grammar path is a complete command;
* its words cover the speech the phone loop found (at most 50 ms / 5 % left to silence);
* its confidence, exp(10 x min(0, grammar score - phone loop score)) x the share of speech
  covered, reaches the threshold;
* decoding the audio 10 % faster and 10 % slower gives the same command.

The shipped threshold was chosen on a development corpus of synthetic voices that the
benchmark's test voices do not include (see docs/voice.md); ``threshold=`` overrides it.
"""

from __future__ import annotations

import io
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from handctl.errors import HandctlError
from handctl_voice.grammar import VoiceCommand, grammar_words, jsgf, parse

if TYPE_CHECKING:
    from pocketsphinx import Decoder

SAMPLE_RATE_HZ = 16000
"""The rate of pocketsphinx's English acoustic model; other rates are resampled to it."""
PEAK_LEVEL = 0.05
"""Level (fraction of full scale) the loud end of an utterance is scaled to before decoding.

pocketsphinx starts its cepstral mean normalisation from a value that suits the recordings
its model was trained on; a clip several times louder or quieter decodes markedly worse
(on our development voices: 71 % recognised at espeak-ng's own level, 92 % once scaled
down), so every utterance is brought to one level first (a fixed gain per utterance, like a
recording engineer's, not a compressor)."""
GAP_SCALE = 10.0
"""Scale of the score gap in :func:`confidence_of` (a gap of -0.1 gives 0.37)."""
PRONUNCIATION_VARIANTS = {
    "half": ("HH AA F",),
    "grasp": ("G R AA S P",),
    "stop": ("S T AO P",),
    "four": ("F AO",),
    "fourteen": ("F AO T IY N",),
}
"""Pronunciations the US dictionary lacks, for grammar words only: the broad A of southern
British English ("half", "grasp": /hɑːf/, /ɡrɑːsp/), its rounded LOT vowel ("stop": /stɒp/)
and non-rhotic accents' "four(teen)" without R. The acoustic model is American; these are
the nearest of its phones."""
MAX_UNCOVERED_FRAMES = 5
MAX_UNCOVERED_FRACTION = 0.05
"""A command is rejected when more than 5 frames (50 ms) and more than 5 % of the speech the
phone loop found lie outside its words."""
PERTURBATIONS = ((10, 11), (11, 10))
"""Resampling ratios (up, down) of the stability check: 1.1x and 0.9x speed."""
DECODER_OPTIONS: dict[str, Any] = {}
"""Decoder settings beyond pocketsphinx's defaults (see docs/voice.md for those tried)."""
DEFAULT_STABILITY = True
"""Whether the speed-perturbation check (rule 4) runs by default."""
DEFAULT_THRESHOLD = 0.5605
"""Confidence below which a decoded command is rejected: the least-cost threshold on the
12-speaker development corpus (benchmarks/bench_voice.py, run of 2026-12-14: 0.560476)."""
CONFIRM_THRESHOLD = 0.8148
"""With confirmation (``voice run --confirm``), the confidence at which a command that moves
the hand but failed the rejection rules is still put to the speaker ("close hand? say yes or
no"): a wrong one then costs a "no", not a wrong move. Chosen on the development corpus by
the same least-cost rule, a question about an out-of-grammar phrase costing one attempt
(benchmarks/bench_voice.py, evaluate.choose_confirm_threshold; run of 2026-12-15: 0.814795).
Most doubtful commands are confident but unstable or partly uncovered, so it is high."""
ADAPTED_THRESHOLD = 0.8122
"""The rejection threshold of a recogniser with an MLLR transform (``--mllr``) when none is
given: an adapted model scores speech differently, so the unadapted one's threshold does not
carry over. Chosen as docs/voice.md tells a user to adapt: each of the 12 development
speakers fitted a transform on their own reading of every command, then tried new
renditions; least cost over them (benchmarks/bench_voice.py, own_voice; run of 2026-12-15)."""
ADAPTED_CONFIRM_THRESHOLD = 0.6981
""":data:`CONFIRM_THRESHOLD` of an adapted recogniser, chosen in the same run the same way."""
LONG_AUDIO_S = 30.0
"""A WAV longer than this (s) is warned about, not refused: a command takes a few seconds,
and a file is decoded whole, as one utterance (up to four decodes, about 0.3 s per second of
audio here: ten minutes take minutes), so a long one is seldom what was meant."""


DENOISE_THRESHOLD = 0.9583
"""The rejection threshold with ``denoise`` (``--denoise``) and no MLLR transform when none
is given: the enhanced audio scores differently (its wrong commands fit as well as free
phones more often), so it has its own, chosen by the same least-cost rule on the
development corpus decoded through the denoiser, quiet and noisy (benchmarks/bench_voice.py,
denoised; run of 2026-12-15: 0.958334)."""
DENOISE_CONFIRM_THRESHOLD = 0.5824
""":data:`CONFIRM_THRESHOLD` with ``denoise``, chosen in the same run the same way
(0.582361)."""


ADAPTED_DENOISE_THRESHOLD = 0.9204
"""The rejection threshold with both ``--mllr`` and ``--denoise`` when none is given, chosen
as docs/voice.md tells a user in a loud room to adapt: each of the 12 development speakers
fitted a transform (``voice adapt --denoise``) on their own reading of every command, quiet
and with the room's noise, then tried new renditions through the denoiser; least cost over
them (benchmarks/bench_voice.py, ``--only own-denoise``; run of 2026-12-15)."""
ADAPTED_DENOISE_CONFIRM_THRESHOLD = 0.6374
""":data:`CONFIRM_THRESHOLD` with ``--mllr`` and ``--denoise``, chosen in the same run."""


def default_thresholds(adapted: bool, denoised: bool = False) -> tuple[float, float]:
    """(rejection threshold, confirm threshold) a recogniser uses when none is given:
    ``adapted`` when it decodes with an MLLR transform, ``denoised`` with ``--denoise``."""
    if adapted and denoised:
        return ADAPTED_DENOISE_THRESHOLD, ADAPTED_DENOISE_CONFIRM_THRESHOLD
    if adapted:
        return ADAPTED_THRESHOLD, ADAPTED_CONFIRM_THRESHOLD
    if denoised:
        return DENOISE_THRESHOLD, DENOISE_CONFIRM_THRESHOLD
    return DEFAULT_THRESHOLD, CONFIRM_THRESHOLD


DITHER_SEED = 1
"""Seed of the front end's dither (the same for every decode, and for ``voice adapt``'s
features), so the same file always gives the same answer."""


def model_dir() -> Path:
    """The folder of the US English acoustic model pocketsphinx's package ships."""
    from pocketsphinx import get_model_path

    return Path(get_model_path("en-us/en-us"))


def dictionary_path() -> Path:
    """pocketsphinx's US English pronunciation dictionary."""
    from pocketsphinx import get_model_path

    return Path(get_model_path("en-us/cmudict-en-us.dict"))


class MllrError(HandctlError):
    """An MLLR transform file that is missing or that pocketsphinx cannot load."""


def read_mllr(path: str | Path) -> bytes:
    """The bytes of an MLLR transform file (MllrError, one line, when it cannot be read or
    does not even look like one: pocketsphinx's own check comes when the decoder loads it)."""
    p = Path(path)
    if not p.exists():
        raise MllrError(
            f"MLLR file {str(p)!r} does not exist (make one with `handctl voice adapt`)"
        )
    if p.is_dir():
        inside = p / "mllr_matrix"
        if inside.is_file():  # what `voice adapt --out FOLDER/` writes
            raise MllrError(
                f"MLLR file {str(p)!r} is a directory; give the transform in it, {str(inside)!r}"
            )
        raise MllrError(f"MLLR file {str(p)!r} is a directory, not a file")
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise MllrError(f"MLLR file {str(p)!r} cannot be read: {exc.strerror}") from None
    head = data[:64].split()
    if len(head) < 3 or not all(t.isdigit() for t in head[:3]):
        raise MllrError(
            f"MLLR file {str(p)!r} is not an MLLR transform (it starts with the number of "
            "classes, streams and the stream sizes; make one with `handctl voice adapt`)"
        )
    return data


class AudioError(HandctlError):
    """A sound file that cannot be used: missing, not a PCM WAV, empty."""


@dataclass(frozen=True)
class Recognition:
    """What one utterance was recognised as.

    ``command`` None means not understood; ``text`` is the grammar path's words (what a
    grammar-only recogniser would have answered) and ``candidate`` the command they form, if
    any, whatever the rejection rules said (what ``--confirm`` may ask the speaker about);
    ``confidence`` 0..1 (see module doc); ``audio_s`` the utterance length and ``decode_s``
    the time the decodes (and the denoiser, when on) took (s).
    """

    command: VoiceCommand | None
    text: str
    confidence: float
    audio_s: float
    decode_s: float
    reason: str = ""
    details: dict[str, Any] = field(default_factory=dict)
    candidate: VoiceCommand | None = None


MIN_RATE_HZ = 1000
MAX_RATE_HZ = 768000
"""Sample rates (Hz) :func:`read_wav` takes: any audio rate; outside, the header is corrupt."""
WAV_ALLOWED = (
    "allowed: a sound file libsndfile reads (WAV of integer, float, A-law or mu-law samples, "
    f"FLAC, Ogg, MP3, AIFF, ...), {MIN_RATE_HZ}-{MAX_RATE_HZ} Hz, any channel count"
)
"""What :func:`read_wav` takes, as its error messages say it."""


def read_wav(path: str | Path) -> np.ndarray:
    """Mono int16 samples at 16 kHz from a sound file: a WAV file of any sample format
    (8/16/24/32-bit integer, 32/64-bit float, A-law, mu-law; plain or
    WAVE_FORMAT_EXTENSIBLE), or any other container libsndfile reads (FLAC, Ogg, MP3, ...),
    at 1-768 kHz, channels averaged. AudioError (one line) for a missing or unusable file.

    Read by soundfile (libsndfile), not by Python's ``wave`` module, which refuses the
    extensible header sox and editors write for 24-bit or multichannel audio, and float WAVs.
    """
    import soundfile as sf

    p = Path(path)
    if not p.exists():
        raise AudioError(f"WAV file {str(p)!r} does not exist")
    if p.is_dir():
        raise AudioError(f"WAV file {str(p)!r} is a directory, not a file")
    try:
        # Read once, then parsed from memory: a pipe (`<(sox ...)`, a FIFO) can be read only
        # once, and opening the file again for libsndfile found it empty ("not a sound
        # file"). Opened by Python, a name in another encoding than UTF-8 ("caf\xe9.wav" in
        # Latin-1) is read too, which soundfile, encoding a name as strict UTF-8, refused.
        raw = p.read_bytes()
    except OSError as exc:
        raise AudioError(f"WAV file {str(p)!r} cannot be read: {exc.strerror}") from None

    def unusable(why: str) -> AudioError:
        return AudioError(f"WAV file {str(p)!r} is not a sound file ({why}); {WAV_ALLOWED}")

    if not raw:
        raise unusable("it is empty")
    try:
        info = sf.info(io.BytesIO(raw))
        # A corrupt rate would be resampled as given: 3 Hz makes 100 kB of audio gigabytes.
        if not MIN_RATE_HZ <= info.samplerate <= MAX_RATE_HZ:
            raise unusable(f"its header says {info.samplerate} Hz")
        data, rate_hz = sf.read(io.BytesIO(raw), dtype="float64", always_2d=True)
    except sf.LibsndfileError as exc:
        raise unusable(" ".join(str(exc.error_string).split()).rstrip(".")) from None
    except (RuntimeError, ValueError) as exc:  # soundfile's own checks of odd headers
        raise unusable(" ".join(str(exc).split()).rstrip(".")) from None
    samples = data.mean(axis=1)
    if samples.size == 0:
        raise AudioError(f"WAV file {str(p)!r} holds no audio")
    if not np.all(np.isfinite(samples)):
        raise unusable("its float samples include NaN or infinity")
    return to_16k_int16(samples, int(rate_hz))


def to_16k_int16(samples: np.ndarray, rate_hz: int) -> np.ndarray:
    """Float samples (-1..1) at ``rate_hz`` -> int16 at 16 kHz (polyphase resampling)."""
    if rate_hz != SAMPLE_RATE_HZ:
        from scipy.signal import resample_poly

        g = math.gcd(int(rate_hz), SAMPLE_RATE_HZ)
        samples = resample_poly(samples, SAMPLE_RATE_HZ // g, int(rate_hz) // g)
    return (np.clip(samples, -1.0, 1.0) * 32767.0).astype(np.int16)


def normalise_level(samples: np.ndarray) -> np.ndarray:
    """``samples`` (int16 scale) scaled so their 99.9th percentile magnitude is PEAK_LEVEL."""
    x = np.asarray(samples, dtype=np.float64)
    level = float(np.percentile(np.abs(x), 99.9)) if x.size else 0.0
    if level <= 0:
        return np.ascontiguousarray(x, dtype=np.int16)
    y = x * (PEAK_LEVEL * 32767.0 / level)
    return np.ascontiguousarray(np.clip(y, -32768, 32767), dtype=np.int16)


def _is_word(word: str) -> bool:
    return not (word.startswith(("<", "[", "+")) or word in ("SIL", "(NULL)"))


def confidence_of(score_gap: float, uncovered_fraction: float) -> float:
    """0..1 from the grammar path's score minus the phone loop's (0 or more: the command
    explains the audio as well as free phones do) and the share of speech it leaves out."""
    if not math.isfinite(score_gap):
        return 0.0
    fit = math.exp(GAP_SCALE * min(score_gap, 0.0))
    return fit * max(0.0, 1.0 - uncovered_fraction)


class Recognizer:
    """pocketsphinx decoder holding the command grammar and the phone loop.

    ``object_ids`` are the catalog ids the grammar spells out; ``threshold`` the confidence
    below which a command is rejected; ``stability`` whether the speed-perturbation check
    runs; ``mllr`` an MLLR transform of the acoustic model's means (``handctl voice adapt``
    makes one from a speaker's recordings); None, the default, is the unadapted model.
    ``denoise`` puts every utterance through DeepFilterNet3 (:mod:`handctl_voice.denoise`)
    before everything else: better in loud noise, a little worse in quiet (docs/voice.md).
    Building one takes about a second (model loading); reuse it.
    """

    def __init__(
        self,
        object_ids: Sequence[str],
        threshold: float | None = None,
        *,
        stability: bool | None = None,
        mllr: str | Path | None = None,
        denoise: bool = False,
    ) -> None:
        from pocketsphinx import Decoder, get_model_path

        self.object_ids = list(object_ids)
        self.mllr = Path(mllr) if mllr is not None else None
        self.threshold = (
            default_thresholds(self.mllr is not None, bool(denoise))[0]
            if threshold is None
            else float(threshold)
        )
        self.stability = DEFAULT_STABILITY if stability is None else bool(stability)
        self.denoise = bool(denoise)
        if self.denoise:
            from handctl_voice.denoise import check

            check()  # a missing runtime fails now, in one line, not at the first utterance
        # The transform's content (not its name) goes into the fingerprint: a decode cache
        # must never hand out an unadapted answer for an adapted recogniser, or one made
        # with another transform saved under the same name.
        self._mllr_digest = ""
        extra: dict[str, Any] = {}
        copy: Path | None = None
        if self.mllr is not None:
            import hashlib

            data = read_mllr(self.mllr)
            self._mllr_digest = hashlib.sha1(data).hexdigest()
            extra["mllr"] = str(self.mllr)
            try:
                str(self.mllr).encode()
            except UnicodeEncodeError:
                # pocketsphinx takes file names as UTF-8 and raised on a name in another
                # encoding (Latin-1 "m\xe9.mllr"): it loads the same bytes from a copy.
                import tempfile

                fd, name = tempfile.mkstemp(prefix="handctl-mllr-")
                with open(fd, "wb") as f:
                    f.write(data)
                copy = Path(name)
                extra["mllr"] = name
        try:
            self.decoder: Decoder = Decoder(
                hmm=str(model_dir()),
                dict=str(dictionary_path()),
                lm=None,
                loglevel="FATAL",
                # Full-precision acoustic scoring: every frame, 16 Gaussians, no HMM cap.
                # Costs about twice the time of the defaults and was worth several points of
                # accuracy on synthetic voices; still far faster than real time.
                ds=1,
                # Synthetic and edited clips hold runs of exact zeros, whose log energy
                # wrecks the features; dithering adds the least-significant-bit noise any
                # microphone has. Seeded: the same file always gives the same answer.
                dither=True,
                seed=DITHER_SEED,
                topn=16,
                maxhmmpf=-1,
                **DECODER_OPTIONS,
                **extra,
            )
        except RuntimeError:
            if self.mllr is None:
                raise
            # pocketsphinx says only that it failed; the model loads without the transform,
            # so the transform is what it could not use.
            raise MllrError(
                f"MLLR file {str(self.mllr)!r} cannot be used with pocketsphinx's en-us "
                "model (not a transform of its features; make one with `handctl voice adapt`)"
            ) from None
        finally:
            if copy is not None:
                copy.unlink(missing_ok=True)  # read by the decoder as it loaded
        missing = [
            w for w in sorted(grammar_words(self.object_ids)) if self.decoder.lookup_word(w) is None
        ]
        if missing:
            raise HandctlError(
                f"the pronunciation dictionary lacks {', '.join(missing)}; object ids must "
                "be letters and a number"
            )
        words = grammar_words(self.object_ids)
        for word, prons in PRONUNCIATION_VARIANTS.items():
            if word not in words:
                continue
            n = 2
            while self.decoder.lookup_word(f"{word}({n})") is not None:
                n += 1
            for k, phones in enumerate(prons):
                self.decoder.add_word(f"{word}({n + k})", phones, update=False)
        self.decoder.add_jsgf_string("commands", jsgf(self.object_ids))
        self.decoder.add_allphone_file("phones", get_model_path("en-us/en-us-phone.lm.bin"))

    def _decode(self, audio: bytes, search: str) -> tuple[str, float, set[int]]:
        """(words, path score, the frames its words (not silence or noise) cover)."""
        d = self.decoder
        d.activate_search(search)
        # Reseed the dither: every decode of the same audio sees the same noise, so an
        # answer does not depend on what was decoded before.
        d.reinit_feat()
        d.start_utt()
        d.process_raw(audio, full_utt=True)
        d.end_utt()
        hyp = d.hyp()
        if hyp is None:
            return "", -math.inf, set()
        # The binding hands the path score out of the log domain as a double; its ln is the
        # score in nats (scaled by pocketsphinx's fixed-point shift, the same for every
        # search over the same frames, so differences compare).
        score = math.log(hyp.score) if hyp.score > 0 else -math.inf
        frames: set[int] = set()
        for seg in d.seg() or ():
            if _is_word(seg.word):
                frames.update(range(seg.start_frame, seg.end_frame + 1))
        return hyp.hypstr, score, frames

    def recognize(
        self, samples: np.ndarray, progress: Callable[[float], None] | None = None
    ) -> Recognition:
        """Recognise one utterance: int16 mono samples at 16 kHz. ``progress``, if given,
        is told the fraction 0..1 of the decodes done after each (for long files)."""
        import time

        steps = 2 + (len(PERTURBATIONS) if self.stability else 0)

        def step(done: int) -> None:
            if progress is not None:
                progress(done / steps)

        t0 = time.perf_counter()  # the denoiser's time counts as decoding time
        if self.denoise:
            from handctl_voice.denoise import denoise

            # After resampling to 16 kHz (read_wav) and before the level normalisation, so
            # the level is set on the speech that is left; the stability re-decodes
            # perturb the enhanced audio.
            samples = denoise(samples)
        audio = normalise_level(samples).tobytes()
        audio_s = len(samples) / SAMPLE_RATE_HZ
        text, ln_g, words = self._decode(audio, "commands")
        step(1)
        _, ln_p, speech = self._decode(audio, "phones")
        step(2)
        command = candidate = parse(text, self.object_ids) if text else None
        decode_s = time.perf_counter() - t0
        # Speech the phone loop found that the command's words do not cover: a command that
        # explains only part of what was said ("open" + silence for "open a book") is not it.
        uncovered = len(speech - words)
        uncovered_frac = uncovered / len(speech) if speech else 1.0
        gap = ln_g - ln_p if math.isfinite(ln_g) and math.isfinite(ln_p) else -math.inf
        confidence = confidence_of(gap, uncovered_frac)
        details: dict[str, Any] = {
            "score_gap": gap,
            "uncovered_frames": uncovered,
            "speech_frames": len(speech),
        }

        def result(command: VoiceCommand | None, reason: str) -> Recognition:
            step(steps)
            return Recognition(
                command, text, confidence, audio_s, decode_s, reason, details, candidate
            )

        if command is None:
            return result(None, "no complete command" if text else "no speech")
        if uncovered > MAX_UNCOVERED_FRAMES and uncovered_frac > MAX_UNCOVERED_FRACTION:
            return result(None, f"{uncovered} frames of speech are not part of the command")
        if confidence < self.threshold:
            return result(None, f"confidence {confidence:.3f} below {self.threshold:.3f}")
        if self.stability:
            t1 = time.perf_counter()
            unstable = self._unstable(samples, command, lambda k: step(2 + k))
            decode_s += time.perf_counter() - t1
            details["unstable"] = unstable
            if unstable:
                return result(None, f"unstable: {unstable}")
        return result(command, "")

    def _unstable(
        self, samples: np.ndarray, command: VoiceCommand, done: Callable[[int], None]
    ) -> str:
        """Decode the utterance again played 10 % faster and 10 % slower (speed
        perturbation); '' when both give ``command``, else what they gave.

        A confident substitution ("half hand" heard as "close hand") fits the grammar as
        well as the right words would, so no score can flag it; but it is usually a near
        tie that a small change of tempo tips the other way, while a clear command survives.
        """
        from scipy.signal import resample_poly

        x = np.asarray(samples, dtype=np.float64)
        for k, (up, down) in enumerate(PERTURBATIONS, start=1):
            y = resample_poly(x, up, down)
            text, _, _ = self._decode(normalise_level(y).tobytes(), "commands")
            done(k)
            other = parse(text, self.object_ids) if text else None
            if other != command:
                return f"at {down / up:.1f}x speed it was {other.text if other else 'nothing'}"
        return ""

    @property
    def fingerprint(self) -> str:
        """A digest of everything that decides what :meth:`recognize` answers (grammar,
        pronunciations, decoder settings, rule constants, threshold, pocketsphinx version,
        the MLLR transform's content, the denoiser):
        equal fingerprints give equal answers on the same audio (the dither is seeded)."""
        import hashlib

        import pocketsphinx

        key: tuple[Any, ...] = (
            jsgf(self.object_ids),
            sorted(PRONUNCIATION_VARIANTS.items()),
            sorted(DECODER_OPTIONS.items()),
            GAP_SCALE,
            MAX_UNCOVERED_FRAMES,
            MAX_UNCOVERED_FRACTION,
            PERTURBATIONS,
            PEAK_LEVEL,
            self.stability,
            self.threshold,
            getattr(pocketsphinx, "__version__", ""),
        )
        if self._mllr_digest:
            # Appended only when there is one, so the unadapted recogniser's fingerprint
            # (and every decode cached under it) is what it was before adaptation existed.
            key = (*key, ("mllr", self._mllr_digest))
        if self.denoise:
            from handctl_voice.denoise import DENOISER

            key = (*key, ("denoise", DENOISER))  # likewise only when on
        return hashlib.sha1(repr(key).encode()).hexdigest()[:12]

    def recognize_file(self, path: str | Path) -> Recognition:
        """Recognise the utterance in a WAV file (see :func:`read_wav`)."""
        return self.recognize(read_wav(path))
