"""Measuring recognition like the source: speakers x commands, attempts until understood.

A *trial* is one speaker saying one command. Its first attempt uses the first rendition
(:data:`~handctl_voice.corpus.RENDITIONS`); when not understood the speaker "repeats" with the
next rendition, up to all of them. A *false command* is any attempt that yields a command
other than the one said (for an out-of-grammar phrase: any command at all): the hand would
have done the wrong thing. Figures: first-try rate, mean attempts over the trials that were
eventually understood, trials never understood, false commands.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from handctl_voice.corpus import (
    NOISE_SNR_DB,
    NOISES,
    RENDITIONS,
    Speaker,
    Synthesizer,
    Utterance,
    utterances,
)
from handctl_voice.grammar import VoiceCommand, parse
from handctl_voice.recognizer import Recognition, Recognizer, read_wav


@dataclass
class Attempt:
    """One decode: what was said, what came out, and its confidence before thresholding."""

    utterance: Utterance
    rendition: int
    parsed: VoiceCommand | None
    """The command the rejection rules let through, before the confidence threshold."""
    plain: VoiceCommand | None
    """What a plain grammar decode answers (its path's words, when they form a command)."""
    confidence: float
    audio_s: float
    decode_s: float


@dataclass
class Condition:
    """Every attempt of one condition (quiet, or noisy), decoded with threshold 0."""

    name: str
    attempts: list[Attempt] = field(default_factory=list)

    def subset(self, keep: Callable[[Utterance], bool]) -> Condition:
        """The same condition with only the attempts whose utterance ``keep`` accepts (a
        speaker's, a kind of command's), to score a part of it without decoding again."""
        return Condition(self.name, [a for a in self.attempts if keep(a.utterance)])

    def _score(
        self,
        done: Callable[[Attempt, VoiceCommand | None], VoiceCommand | None],
        keep: Callable[[Attempt], bool] | None = None,
    ) -> dict[str, Any]:
        """First-try rate, mean attempts, never understood and false commands of the trials
        (a speaker saying a command; ``keep`` picks the attempts that count) when ``done(a,
        truth)`` is the command attempt ``a`` makes the hand do (None: nothing)."""
        by_trial: dict[tuple[Any, ...], list[Attempt]] = {}
        for a in self.attempts:
            if keep is None or keep(a):
                by_trial.setdefault((a.utterance.speaker, a.utterance.text), []).append(a)
        first = understood = never = false = trials = oog = attempts_total = 0
        for tries in by_trial.values():
            tries.sort(key=lambda a: a.rendition)
            truth = tries[0].utterance.command
            if truth is None:
                oog += 1
                tries = tries[:1]  # an out-of-grammar phrase is said once
            else:
                trials += 1
            for k, a in enumerate(tries, start=1):
                got = done(a, truth)
                if got is None:
                    continue
                if got == truth:
                    understood += 1
                    attempts_total += k
                    first += k == 1
                    break
                false += 1  # the wrong action happened; the person repeats
            else:
                never += truth is not None
        return {
            "trials": trials,
            "out_of_grammar": oog,
            "first_try_rate": first / trials if trials else None,
            "mean_attempts": attempts_total / understood if understood else None,
            "never_understood": never,
            "false_commands": false,
        }

    def figures(self, threshold: float, *, plain: bool = False) -> dict[str, Any]:
        """First-try rate, mean attempts, never understood, false commands at ``threshold``
        (``plain``: of the plain grammar decode, no rejection at all)."""

        def out(a: Attempt, truth: VoiceCommand | None) -> VoiceCommand | None:
            if plain:
                return a.plain
            return a.parsed if a.confidence >= threshold else None

        scores = self._score(out)
        audio = sum(a.audio_s for a in self.attempts)
        decode = sum(a.decode_s for a in self.attempts)
        return {**scores, "decode_s_per_audio_s": decode / audio if audio else None}

    def confirm_figures(self, threshold: float, confirm_threshold: float) -> dict[str, Any]:
        """The figures of :meth:`figures` for ``voice run --confirm``: the same decodes put
        through the confirmation dialogue (the :class:`handctl_voice.VoiceCommands` rules).

        A command that moves the hand is asked about when the rejection rules pass it at
        ``threshold``, or when they turned it down but its confidence reaches
        ``confirm_threshold``; the speaker answers "yes" when it is what they said and "no"
        otherwise (an out-of-grammar phrase: "no"), with their own recording of that word in
        the same rendition as the command, held to the full rules. A "yes" heard does the
        command (the wrong one: a false command); anything else drops it and the speaker
        says the command again (an answer heard as another command that moves the hand
        replaces the waiting one and is asked about in turn, once). "stop" acts at once, as
        without confirmation. Trials are the commands other than "yes" and "no", which serve
        as the answers. Extra keys:
        ``prompts`` (confirmations asked), ``out_of_grammar_prompts`` (of them, about an
        out-of-grammar phrase: a "no" the speaker has to say about nothing they asked for),
        ``answers_missed`` (answers not understood).
        """
        answers: dict[tuple[Any, str, int], Attempt] = {}
        for a in self.attempts:
            c = a.utterance.command
            if c is not None and c.kind in ("yes", "no"):
                answers[(a.utterance.speaker, c.kind, a.rendition)] = a

        def strict(a: Attempt | None) -> VoiceCommand | None:
            return a.parsed if a is not None and a.confidence >= threshold else None

        def heard(a: Attempt) -> VoiceCommand | None:
            got = strict(a)
            if got is None and a.plain is not None and a.plain.moves_hand:
                got = a.plain if a.confidence >= confirm_threshold else None
            return got

        prompts = missed = oog_prompts = 0

        def confirmed(
            a: Attempt, asked: VoiceCommand, truth: VoiceCommand | None
        ) -> VoiceCommand | None:
            """The command done after the speaker answers "``asked``?" (None: none)."""
            nonlocal prompts, missed, oog_prompts
            for _ in range(2):  # the answer, and one more if it was heard as a command
                prompts += 1
                oog_prompts += truth is None
                want = "yes" if asked == truth else "no"
                reply = strict(answers.get((a.utterance.speaker, want, a.rendition)))
                if reply is None:
                    missed += 1
                    return None
                if reply.kind == "yes":
                    return asked
                if not reply.moves_hand:
                    return None  # "no"; or "stop", which drops it and holds a still hand
                asked = reply  # it replaces the waiting command and is asked about
            return None

        def done(a: Attempt, truth: VoiceCommand | None) -> VoiceCommand | None:
            got = heard(a)
            if got is None or got.kind in ("yes", "no"):
                return None  # not understood, or nothing waits for an answer
            return confirmed(a, got, truth) if got.moves_hand else got

        def not_an_answer(a: Attempt) -> bool:
            c = a.utterance.command
            return c is None or c.kind not in ("yes", "no")

        return {
            **self._score(done, keep=not_an_answer),
            "prompts": prompts,
            "out_of_grammar_prompts": oog_prompts,
            "answers_missed": missed,
        }


def condition_files(
    synth: Synthesizer,
    speakers: Sequence[Speaker],
    commands: Sequence[VoiceCommand],
    out_of_grammar: Sequence[str],
    *,
    noisy: bool = False,
    snr_db: float = NOISE_SNR_DB,
    renditions: int = len(RENDITIONS),
    only: Callable[[Utterance], bool] | None = None,
    first_renditions: int | None = None,
) -> Iterator[tuple[int, int, Utterance, int, Path]]:
    """(job index, job count, utterance, rendition, WAV) of every utterance of a condition
    (see :func:`run_condition`), the noise kind and seed of each fixed by its place in the
    whole condition; with ``only``, just the utterances it accepts, and with
    ``first_renditions``, just their first renditions (made on demand)."""
    items = utterances(speakers, commands, out_of_grammar)
    jobs = [(u, r) for u in items for r in range(renditions if u.command is not None else 1)]
    for i, (u, r) in enumerate(jobs):
        if only is not None and not only(u):
            continue
        if first_renditions is not None and r >= first_renditions:
            continue
        path = synth.speech(u.text, u.speaker, RENDITIONS[r])
        if noisy:
            path = synth.noisy(path, NOISES[i % len(NOISES)], snr_db, seed=i)
        yield i, len(jobs), u, r, path


def run_condition(
    name: str,
    recognizer: Recognizer,
    synth: Synthesizer,
    speakers: Sequence[Speaker],
    commands: Sequence[VoiceCommand],
    out_of_grammar: Sequence[str],
    *,
    noisy: bool = False,
    snr_db: float = NOISE_SNR_DB,
    renditions: int = len(RENDITIONS),
    progress: Callable[[float], None] | None = None,
    cache: bool = False,
    only: Callable[[Utterance], bool] | None = None,
    first_renditions: int | None = None,
) -> Condition:
    """Decode every utterance of ``speakers`` x ``commands`` in ``renditions`` renditions
    (out-of-grammar phrases in the first only), quiet or mixed with noise (kinds in turn).

    With ``cache``, each decode is kept beside its WAV file under the recogniser's
    fingerprint and reused by a later run with the same recogniser (its ``decode_s`` is the
    time the decode took when it was made). With ``only``, just the utterances it accepts are
    decoded, and with ``first_renditions`` just their first renditions, each with the same
    audio (noise kind and seed) as in the whole condition."""
    saved = recognizer.threshold
    recognizer.threshold = 0.0  # keep every confidence; figures() applies the threshold
    fingerprint = recognizer.fingerprint if cache else ""
    cond = Condition(name)
    files = condition_files(
        synth,
        speakers,
        commands,
        out_of_grammar,
        noisy=noisy,
        snr_db=snr_db,
        renditions=renditions,
        only=only,
        first_renditions=first_renditions,
    )
    try:
        for i, n_jobs, u, r, path in files:
            rec = (
                cached_recognition(recognizer, path, fingerprint)
                if cache
                else recognizer.recognize(read_wav(path))
            )
            parsed = rec.command
            plain = parse(rec.text, recognizer.object_ids) if rec.text else None
            cond.attempts.append(
                Attempt(u, r, parsed, plain, rec.confidence, rec.audio_s, rec.decode_s)
            )
            if progress:
                progress((i + 1) / n_jobs)
    finally:
        recognizer.threshold = saved
    return cond


def cached_recognition(recognizer: Recognizer, path: Path, fingerprint: str) -> Recognition:
    """``recognizer.recognize`` of the WAV at ``path``, kept in ``<path>.<fingerprint>.json``
    (written whole or not at all) and read back when it is there."""
    store = path.with_name(f"{path.stem}.{fingerprint}.json")
    if store.exists():
        data = json.loads(store.read_text())
        command = parse(data["command"], recognizer.object_ids) if data["command"] else None
        return Recognition(
            command,
            data["text"],
            data["confidence"],
            data["audio_s"],
            data["decode_s"],
            data["reason"],
            data["details"],
            parse(data["text"], recognizer.object_ids) if data["text"] else None,
        )
    rec = recognizer.recognize(read_wav(path))
    data = {
        "command": rec.command.text if rec.command else None,
        "text": rec.text,
        "confidence": rec.confidence,
        "audio_s": rec.audio_s,
        "decode_s": rec.decode_s,
        "reason": rec.reason,
        "details": rec.details,  # json writes infinite scores as Infinity and reads them back
    }
    tmp = store.with_suffix(f".{os.getpid()}.part")  # runs sharing a cache never collide
    tmp.write_text(json.dumps(data))
    tmp.replace(store)
    return rec


def adaptation_samples(
    synth: Synthesizer,
    speakers: Sequence[Speaker],
    commands: Sequence[VoiceCommand],
    *,
    renditions: int = len(RENDITIONS),
    noisy_from: tuple[Sequence[Speaker], Sequence[str]] | None = None,
) -> list[Any]:
    """:class:`handctl_voice.adapt.Sample` s of ``speakers`` reading every command in
    ``renditions`` renditions, quiet: what a person does to adapt the recogniser to them.

    ``noisy_from`` (the speakers and out-of-grammar phrases of a noisy condition that
    includes ``speakers``) adds the noisy copies of the same commands, the very files of that
    condition (a person recording where they will use the hand, with its background)."""
    from handctl_voice.adapt import Sample

    items = utterances(speakers, commands, ())
    samples = [
        Sample(synth.speech(u.text, u.speaker, RENDITIONS[r]), u.text)
        for u in items
        for r in range(renditions)
    ]
    if noisy_from is not None:
        wanted = set(speakers)
        all_speakers, oog = noisy_from
        samples += [
            Sample(path, u.text)
            for _, _, u, r, path in condition_files(
                synth,
                all_speakers,
                commands,
                oog,
                noisy=True,
                renditions=renditions,
                only=lambda u: u.speaker in wanted and u.command is not None,
            )
        ]
    return samples


FALSE_COST = 10.0
"""How many repeats one false command is worth when choosing a threshold (the source: a
false command is worse than a repeat; the hand does the wrong thing)."""


def threshold_cost(
    conditions: Sequence[Condition],
    threshold: float,
    *,
    confirm_threshold: float | None = None,
) -> float:
    """Extra attempts per trial (a trial never understood counts all its renditions and one
    more) plus :data:`FALSE_COST` per false command, per trial, over ``conditions``; with
    ``confirm_threshold``, of the confirmation dialogue (:meth:`Condition.confirm_figures`),
    where a confirmation asked about an out-of-grammar phrase costs one attempt too (the
    "no" it takes)."""
    cost = 0.0
    trials = 0
    for cond in conditions:
        fig = (
            cond.figures(threshold)
            if confirm_threshold is None
            else cond.confirm_figures(threshold, confirm_threshold)
        )
        trials += fig["trials"]
        understood = fig["trials"] - fig["never_understood"]
        extra = (fig["mean_attempts"] - 1.0) * understood if understood else 0.0
        cost += (
            extra
            + fig["never_understood"] * len(RENDITIONS)
            + FALSE_COST * fig["false_commands"]
            + fig.get("out_of_grammar_prompts", 0)
        )
    return cost / trials if trials else 0.0


def choose_threshold(conditions: Sequence[Condition]) -> float:
    """The confidence threshold of least :func:`threshold_cost` on ``conditions``
    (development data only); the lowest such threshold when several tie.

    Candidates are 0 and just above each confidence a wrong command had: only there does
    the number of false commands change.
    """
    return _least_cost(
        conditions,
        lambda a: a.parsed is not None and a.parsed != a.utterance.command,
        lambda t: threshold_cost(conditions, t),
    )


def choose_confirm_threshold(conditions: Sequence[Condition], threshold: float) -> float:
    """The ``confirm_threshold`` of least :func:`threshold_cost` of the confirmation dialogue
    on ``conditions`` (development data only) with the rules' ``threshold``; the lowest such
    one when several tie. Candidates are 0 and just above each confidence a wrong command
    that moves the hand had."""
    return _least_cost(
        conditions,
        lambda a: a.plain is not None and a.plain.moves_hand and a.plain != a.utterance.command,
        lambda t: threshold_cost(conditions, threshold, confirm_threshold=t),
    )


def _least_cost(
    conditions: Sequence[Condition],
    wrong: Callable[[Attempt], bool],
    cost: Callable[[float], float],
) -> float:
    """The threshold of least ``cost`` among 0 and just above the confidence of each attempt
    ``wrong`` picks (only there can the false commands change); the lowest on a tie."""
    confidences = sorted({a.confidence for c in conditions for a in c.attempts if wrong(a)})
    candidates = [0.0, *[min(1.0, c + 1e-6) for c in confidences]]
    return min(candidates, key=lambda t: (cost(t), t))
