"""Speaker adaptation: an MLLR transform of the acoustic model from a speaker's recordings.

A person reads the commands a few times; :func:`fit_mllr` fits one global MLLR transform
(a 13 x 13 matrix and a shift per feature stream, applied to every Gaussian mean of
pocketsphinx's en-us model) that makes the model fit that speech better, and writes it as
pocketsphinx's ``-mllr`` file, which :class:`~handctl_voice.recognizer.Recognizer` takes as
``mllr=``. The pipeline is CMU's own (the CMUSphinx tutorial "Adapting the default acoustic
model"), run with the tools of Debian's ``sphinxtrain``, ``sphinxbase-utils`` and
``pocketsphinx`` packages:

1. each WAV is read and brought to the recogniser's level (:func:`recognizer.read_wav`,
   :func:`recognizer.normalise_level`), so the transform is fitted to the audio the decoder
   will see;
2. its transcript is force-aligned by pocketsphinx with the recogniser's dictionary, which
   picks the pronunciation the speaker used ("half" as HH AE F or HH AA F): sphinxtrain's
   ``bw`` takes only the first pronunciation of a word unless the transcript names another;
3. ``sphinx_fe`` computes the features with the model's ``feat.params`` and the decoder's
   dither seed;
4. ``bw`` collects the model's statistics over the aligned speech; the model in
   pocketsphinx's package keeps its mixture weights only as the decoder's 8-bit ``sendump``,
   so they are converted to the ``mixture_weights`` file ``bw`` reads
   (:func:`mixture_weights_from_sendump`), and its binary ``mdef`` to text with
   ``pocketsphinx_mdef_convert``;
5. ``mllr_solve`` solves for the transform, which is then loaded by pocketsphinx once to
   check it before it is written (atomically: no half-written file on any error).
"""

from __future__ import annotations

import contextlib
import math
import os
import re
import shutil
import struct
import subprocess
import tempfile
import wave
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from handctl.errors import HandctlError
from handctl.outfiles import atomic_write, check_output_path, read_user_text
from handctl_voice.recognizer import (
    DITHER_SEED,
    SAMPLE_RATE_HZ,
    Recognizer,
    model_dir,
    normalise_level,
    read_wav,
)

TOOL_DIRS = (
    "/usr/lib/sphinxtrain",  # Debian's sphinxtrain keeps bw and mllr_solve here, off PATH
    "/usr/local/lib/sphinxtrain",
    "/usr/local/libexec/sphinxtrain",
    str(Path.home() / "cmusphinx" / "libexec" / "sphinxtrain"),  # the tutorial's own build
)
TOOLS = {
    "sphinx_fe": "sphinxbase-utils",
    "pocketsphinx_mdef_convert": "pocketsphinx",
    "bw": "sphinxtrain",
    "mllr_solve": "sphinxtrain",
}
"""Program -> the Debian package that has it."""
MIN_SPEECH_S = 5.0
"""Least speech (s, aligned words without silence) a transform is fitted from: one global
transform has 3 x (13 x 13 + 13) = 546 numbers; far less speech than this gives a solve
dominated by a few phones (the tutorial speaks of minutes for dictation)."""
_FILLERS = ("<s>", "</s>", "<sil>", "[NOISE]", "[SPEECH]")


class AdaptError(HandctlError):
    """Adaptation input that cannot be used, or a CMU tool that is missing or failed."""


@dataclass(frozen=True)
class Sample:
    """One recording and what was said in it (words of the dictionary, as spoken)."""

    wav: Path
    text: str


@dataclass(frozen=True)
class Adaptation:
    """What :func:`fit_mllr` wrote and from what.

    ``utterances`` and ``words`` count the recordings used (``unaligned`` ones are left out);
    ``speech_s`` is the aligned speech without silences (s); ``score_*_per_frame`` the mean
    forced-alignment log-likelihood per 10 ms frame of the adaptation speech before and after
    the transform (pocketsphinx's scaled log units: only the difference means anything; it
    is larger after, on the data it was fitted to, or the fit failed).
    """

    path: Path
    utterances: int
    words: int
    speech_s: float
    score_before_per_frame: float
    score_after_per_frame: float
    pronunciations: dict[str, int]
    unaligned: list[str]
    """Recordings left out: pocketsphinx could not align them to their transcripts."""

    def to_json(self) -> dict[str, Any]:
        """The ``voice adapt --json`` record (stable keys)."""
        return {
            "out": str(self.path),
            "utterances": self.utterances,
            "words": self.words,
            "speech_s": round(self.speech_s, 2),
            "score_before_per_frame": round(self.score_before_per_frame, 4),
            "score_after_per_frame": round(self.score_after_per_frame, 4),
            "pronunciations": dict(sorted(self.pronunciations.items())),
            "unaligned": list(self.unaligned),
        }


def find_tools() -> dict[str, Path]:
    """Where each CMU program is (PATH, then sphinxtrain's folders); AdaptError naming the
    missing ones and the packages to install."""
    found: dict[str, Path] = {}
    missing: list[str] = []
    for tool in TOOLS:
        where = shutil.which(tool) or next(
            (str(Path(d) / tool) for d in TOOL_DIRS if os.access(Path(d) / tool, os.X_OK)), None
        )
        if where is None:
            missing.append(tool)
        else:
            found[tool] = Path(where)
    if missing:
        packages = sorted({TOOLS[t] for t in missing})
        raise AdaptError(
            f"{', '.join(missing)} not found (needed by voice adapt); install Debian's "
            f"{' '.join(packages)} (make sysdeps does)"
        )
    return found


def read_list(path: Path) -> list[Sample]:
    """Samples from a list file: one ``WAV<TAB>transcript`` per line; blank lines and lines
    starting with ``#`` are skipped; a relative WAV path is relative to the list's folder."""
    text = read_user_text(
        path,
        file_label=f"list file {str(path)!r}",
        dir_label=f"list file {str(path)!r}",
        expected="a file",
        error=AdaptError,
    )
    samples = []
    for n, line in enumerate(text.splitlines(), start=1):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        # Trailing tabs and spaces are dropped first: a spreadsheet saved as TSV ends a row
        # with a tab per empty column, and the message would show the line without them.
        parts = line.rstrip().split("\t")
        if len(parts) != 2:
            raise AdaptError(
                f"list file {str(path)!r} line {n}: {line.strip()!r} is not "
                "WAV<TAB>transcript (one tab, two fields)"
            )
        wav = Path(parts[0].strip())
        samples.append(Sample(wav if wav.is_absolute() else path.parent / wav, parts[1]))
    if not samples:
        raise AdaptError(f"list file {str(path)!r} names no recordings")
    return samples


SENTENCE_PUNCTUATION = '.,;:!?"'
"""Stripped from either end of a transcript word ("Close hand." is "close hand"), as typed
commands allow; not apostrophes, which dictionary words have ("don't"). Parentheses go too,
except around a pronunciation's number ("half(2)")."""


def _words(sample: Sample) -> list[str]:
    words = []
    for w in sample.text.lower().split():
        w = w.strip(SENTENCE_PUNCTUATION)
        if not re.fullmatch(r"[^()]+\(\d+\)", w):
            w = w.strip("()")
        if w:
            words.append(w)
    if not words:
        raise AdaptError(f"the transcript of {str(sample.wav)!r} is empty; give what was said")
    return words


def _spelled_example(samples: Sequence[Sample], texts: Sequence[list[str]], rec: Any) -> str:
    """The first transcript with an unknown word, spelled out as spoken when it is a
    command typed with digits ("grasp C22 at 2.5" -> "grasp c twenty two at two point
    five"); a generic example otherwise."""
    from handctl_voice.grammar import parse, spoken

    for sample, words in zip(samples, texts, strict=True):
        if all(rec.decoder.lookup_word(w) is not None for w in words):
            continue
        command = parse(sample.text, rec.object_ids)
        height = command.height_in if command is not None else None
        # Only a grasp the grammar can say as typed: a height past 9.9 in, below 0 or finer
        # than a tenth has no spoken form (it raised ValueError here, or was rounded).
        if (
            command is not None
            and command.kind == "grasp"
            and height is not None
            and 0 <= height < 10
            and math.isclose(height * 10, round(height * 10), abs_tol=1e-9)
        ):
            try:
                said = spoken(command)
            except ValueError:  # an object id the grammar cannot say (C60, MUG)
                break
            # "inches" only if it was typed: the transcript must be what was said.
            if "inch" not in sample.text.lower():
                said = said.removesuffix(" inches")
            return f"{sample.text.strip()} -> {said}"
        break
    return "grasp c twenty two at two point five"


def resolve_output(out: str | Path) -> Path:
    """The transform file ``--out`` names: the path itself, or ``mllr_matrix`` inside it when
    it is a folder or is written as one (a trailing slash); HandctlError when it cannot be
    written."""
    # Path() drops a trailing slash, so "adapt/" would otherwise become a file named adapt.
    folder = str(out).endswith(("/", os.sep))
    out = Path(out)
    target = out / "mllr_matrix" if folder or out.is_dir() else out
    return check_output_path(target, None, what="--out")


def check_not_an_input(target: Path, out: str | Path, inputs: Sequence[tuple[str, Path]]) -> None:
    """AdaptError unless the transform file ``target`` (what ``--out`` ``out`` names) is none
    of ``inputs`` (what each is, its path): written there, it would replace a recording or
    the list file with the transform."""
    if not target.exists():
        return
    for what, path in inputs:
        with contextlib.suppress(OSError):
            if os.path.samefile(target, path):
                raise AdaptError(
                    f"--out {str(out)!r} is the {what} {str(path)!r}; the transform would "
                    "replace it: give another file (e.g. me.mllr)"
                )


def mixture_weights_from_sendump(sendump: Path, out: Path) -> tuple[int, int, int]:
    """Write sphinxtrain's ``mixture_weights`` (float32, senones x streams x densities) from
    pocketsphinx's 8-bit ``sendump``; returns the three sizes.

    Python 3 rendering of sphinxtrain's python/cmusphinx/sendump.py and s3file.py (Python 2
    only, so they cannot be run here): a header of length-prefixed strings ended by an empty
    one; unless it clusters, the numbers of densities and senones; then per stream and
    density one byte per senone, the weight being 1.0001 ** -(byte << mixw_shift). Each
    senone's weights are renormalised (the 8-bit quantisation leaves their sums near 1).
    """
    data = sendump.read_bytes()
    pos = 0
    fmt = "<I"

    def word() -> int:
        nonlocal pos, fmt
        (n,) = struct.unpack_from(fmt, data, pos)
        if n > 65536:  # a length this large is the other byte order (as sendump.py decides)
            fmt = ">I"
            (n,) = struct.unpack_from(fmt, data, pos)
        pos += 4
        return int(n)

    def string() -> str | None:
        nonlocal pos
        n = word()
        if n == 0:
            return None
        s = data[pos : pos + n - 1].decode("latin-1")
        pos += n
        return s

    header: dict[str, int] = {}
    string()  # title
    while (line := string()) is not None:
        key, _, value = line.partition(" ")
        if value.strip().lstrip("-").isdigit():
            header[key] = int(value)
    if header.get("cluster_count", 0) != 0:
        raise AdaptError(f"{sendump}: clustered sendump files are not supported")
    shift = header.get("mixw_shift", 10)
    n_feat = header.get("feature_count", 1)
    n_density = word()
    n_senone = word()
    need = n_feat * n_density * n_senone
    if len(data) - pos != need:
        raise AdaptError(f"{sendump}: {len(data) - pos} bytes of weights, expected {need}")
    raw = np.frombuffer(data, np.uint8, count=need, offset=pos).reshape(n_feat, n_density, -1)
    mixw = np.power(1.0001, -(raw.astype(np.float64) * float(1 << shift))).transpose(2, 0, 1)
    mixw /= mixw.sum(axis=2, keepdims=True)
    head = b"s3\nversion 1.0\n"
    pad = (len(head) + len(b"endhdr\n")) % 4  # the data starts on a 4-byte boundary
    with out.open("wb") as f:
        f.write(head + b" " * ((4 - pad) % 4) + b"endhdr\n")
        f.write(struct.pack("=i", 0x11223344))  # byte-order mark
        f.write(struct.pack("=IIII", n_senone, n_feat, n_density, need))
        f.write(mixw.astype("=f4").tobytes())
    return n_senone, n_feat, n_density


def _feat_params(model: Path) -> dict[str, str]:
    """``-name value`` pairs of the model's feat.params."""
    params = {}
    for line in (model / "feat.params").read_text().splitlines():
        parts = line.split()
        if len(parts) == 2 and parts[0].startswith("-"):
            params[parts[0]] = parts[1]
    return params


def _run(args: Sequence[str | Path], log: Path, what: str) -> str:
    proc = subprocess.run(
        [str(a) for a in args], capture_output=True, text=True, errors="replace", check=False
    )
    text = proc.stdout + proc.stderr
    log.write_text(text)
    if proc.returncode != 0:
        errors = [ln for ln in text.splitlines() if ln.startswith(("ERROR", "FATAL"))]
        last = errors[-1] if errors else (text.strip().splitlines() or ["no output"])[-1]
        raise AdaptError(f"{what} failed (exit {proc.returncode}): {last.strip()[:200]}")
    return text


def _align(rec: Recognizer, audio: bytes, text: str) -> tuple[list[str], int, float]:
    """Force-align ``text`` to ``audio``: (the words with the pronunciation each was said
    with, e.g. "half(2)"; frames of speech; path score per frame, scaled log)."""
    d = rec.decoder
    d.set_align_text(text)
    d.reinit_feat()  # the dither reseeded, as for every recogniser decode
    d.start_utt()
    d.process_raw(audio, full_utt=True)
    d.end_utt()
    hyp = d.hyp()
    if hyp is None or hyp.score <= 0:
        return [], 0, -math.inf
    words: list[str] = []
    speech = 0
    for seg in d.seg() or ():
        if seg.word in _FILLERS or seg.word.startswith(("[", "+", "<")):
            continue
        words.append(seg.word)
        speech += seg.end_frame - seg.start_frame + 1
    return words, speech, math.log(hyp.score) / max(1, d.n_frames())


def fit_mllr(
    samples: Sequence[Sample],
    out: str | Path,
    *,
    object_ids: Sequence[str] = (),
    mult: bool = True,
    denoise: bool = False,
    progress: Callable[[float], None] | None = None,
) -> Adaptation:
    """Fit an MLLR transform to ``samples`` and write it to ``out`` (a file, or a folder to
    hold ``mllr_matrix``). ``mult`` False fits only the shift (bias) of each stream, for
    very little speech. ``object_ids`` only add their grammar words' accent pronunciations
    to the dictionary (a transcript may use any dictionary word). ``denoise`` fits it to the
    audio as ``Recognizer(denoise=True)`` hears it (each WAV through DeepFilterNet3 before
    the level), for a transform used with ``--denoise``.

    Everything is checked before any tool runs (WAVs, transcripts, words, tools, ``out``);
    any failure is one AdaptError line and leaves ``out`` untouched.
    """
    if not samples:
        raise AdaptError("no recordings given; give --wav with --text, or --list")
    target = resolve_output(out)
    check_not_an_input(target, out, [("recording", s.wav) for s in samples])
    texts = [_words(s) for s in samples]
    audio = [read_wav(s.wav) for s in samples]  # AudioError, one line
    if denoise:
        from handctl_voice.denoise import check
        from handctl_voice.denoise import denoise as enhance

        check()
        audio = [enhance(a) for a in audio]
    audio = [normalise_level(a) for a in audio]
    tools = find_tools()
    model = model_dir()
    rec = Recognizer(list(object_ids) or _catalog_ids(), stability=False)
    unknown = sorted({w for ws in texts for w in ws if rec.decoder.lookup_word(w) is None})
    if unknown:
        raise AdaptError(
            f"transcript word(s) {', '.join(repr(w) for w in unknown)} are not in the "
            "pronunciation dictionary; allowed: words as spoken (spell ids and numbers out: "
            f"{_spelled_example(samples, texts, rec)!r})"
        )

    def tick(done: float) -> None:
        if progress:
            progress(min(1.0, done))

    with tempfile.TemporaryDirectory(prefix="handctl-adapt-") as tmp_name:
        tmp = Path(tmp_name)
        # 1-2: level-normalised audio, force-aligned for the pronunciation used.
        lines_ctl, lines_lsn = [], []
        used: dict[str, int] = {}
        speech_frames = 0
        before: list[tuple[float, int]] = []
        unaligned: list[str] = []
        kept: list[int] = []
        for i, (sample, words, x) in enumerate(zip(samples, texts, audio, strict=True)):
            aligned, speech, score = _align(rec, x.tobytes(), " ".join(words))
            if not aligned:
                # As bw itself does with an utterance it cannot align: left out, and said so
                # (a wrong file or transcript, or speech buried in noise).
                unaligned.append(str(sample.wav))
                tick(0.4 * (i + 1) / len(samples))
                continue
            for w in aligned:
                used[w] = used.get(w, 0) + 1
            speech_frames += speech
            before.append((score, len(x)))
            kept.append(i)
            name = f"u{i:05d}"
            with wave.open(str(tmp / f"{name}.wav"), "wb") as wf:
                wf.setnchannels(1)
                wf.setsampwidth(2)
                wf.setframerate(SAMPLE_RATE_HZ)
                wf.writeframes(x.tobytes())
            lines_ctl.append(name)
            lines_lsn.append(f"<s> {' '.join(aligned)} </s> ({name})")
            tick(0.4 * (i + 1) / len(samples))
        speech_s = speech_frames / 100.0
        if not kept:
            raise AdaptError(
                f"no recording fits its transcript (first: {unaligned[0]!r}); are the "
                "transcripts what was said, in the order of the files?"
            )
        if speech_s < MIN_SPEECH_S:
            raise AdaptError(
                f"{speech_s:.1f} s of speech is too little to adapt to; give at least "
                f"{MIN_SPEECH_S:g} s (read every command three times: docs/voice.md)"
            )
        (tmp / "adapt.fileids").write_text("\n".join(lines_ctl) + "\n")
        (tmp / "adapt.transcription").write_text("\n".join(lines_lsn) + "\n")
        # The dictionary bw reads: every pronunciation the alignment used, by its own name.
        entries = []
        for w in sorted(used):
            phones = rec.decoder.lookup_word(w)
            entries.append(f"{w} {phones}")
        (tmp / "adapt.dict").write_text("\n".join(entries) + "\n")
        # 3: features, as the decoder makes them (feat.params; the decoder's dither seed).
        _run(
            [
                tools["sphinx_fe"],
                "-argfile", model / "feat.params",
                "-samprate", str(SAMPLE_RATE_HZ),
                "-c", tmp / "adapt.fileids",
                "-di", tmp, "-do", tmp, "-ei", "wav", "-eo", "mfc", "-mswav", "yes",
                "-dither", "yes", "-seed", str(DITHER_SEED),
            ],
            tmp / "sphinx_fe.log",
            "sphinx_fe (features)",
        )  # fmt: skip
        tick(0.5)
        # 4: the model in the forms bw reads, then its statistics.
        _run(
            [tools["pocketsphinx_mdef_convert"], "-text", model / "mdef", tmp / "mdef.txt"],
            tmp / "mdef.log",
            "pocketsphinx_mdef_convert",
        )
        mixw = model / "mixture_weights"
        if not mixw.exists():
            mixw = tmp / "mixture_weights"
            mixture_weights_from_sendump(model / "sendump", mixw)
        fp = _feat_params(model)
        kind = fp.get("-model", "ptm")
        ts2cb = {"ptm": ".ptm.", "semi": ".semi."}.get(kind, ".cont.")
        accum = tmp / "accum"
        accum.mkdir()
        bw_args: list[str | Path] = [
            tools["bw"],
            "-hmmdir", model,
            "-moddeffn", tmp / "mdef.txt",
            "-mixwfn", mixw,
            "-ts2cbfn", ts2cb,
            "-dictfn", tmp / "adapt.dict",
            "-fdictfn", model / "noisedict",
            "-ctlfn", tmp / "adapt.fileids",
            "-lsnfn", tmp / "adapt.transcription",
            "-cepdir", tmp,
            "-accumdir", accum,
        ]  # fmt: skip
        for opt in ("-feat", "-svspec", "-cmn", "-agc", "-varnorm", "-lda", "-ldadim"):
            if opt in fp:
                bw_args += [opt, fp[opt]]
        _run(bw_args, tmp / "bw.log", "bw (statistics)")
        if not (accum / "gauden_counts").exists():
            raise AdaptError("bw (statistics) wrote no counts; no utterance could be aligned")
        tick(0.7)
        # 5: the transform, checked by loading it, then written whole.
        mllr = tmp / "mllr_matrix"
        _run(
            [
                tools["mllr_solve"],
                "-meanfn", model / "means",
                "-varfn", model / "variances",
                "-outmllrfn", mllr,
                "-accumdir", accum,
                "-mllrmult", "yes" if mult else "no",
            ],
            tmp / "mllr_solve.log",
            "mllr_solve",
        )  # fmt: skip
        values = [float(v) for v in mllr.read_text().split()]
        if not values or not all(math.isfinite(v) for v in values):
            raise AdaptError(
                "mllr_solve gave a transform with non-finite numbers (too little speech?)"
            )
        adapted = Recognizer(rec.object_ids, stability=False, mllr=mllr)
        after = [_align(adapted, audio[i].tobytes(), " ".join(texts[i]))[2] for i in kept]
        tick(0.95)
        with atomic_write(target) as part:
            shutil.copyfile(mllr, part)
    tick(1.0)
    weights = [n for _, n in before]
    return Adaptation(
        path=target,
        utterances=len(kept),
        words=sum(len(texts[i]) for i in kept),
        speech_s=speech_s,
        score_before_per_frame=float(np.average([s for s, _ in before], weights=weights)),
        score_after_per_frame=float(np.average(after, weights=weights)),
        pronunciations={w: n for w, n in used.items() if re.search(r"\(\d+\)$", w)},
        unaligned=unaligned,
    )


def _catalog_ids() -> list[str]:
    from handctl.objects import catalog

    return list(catalog())
