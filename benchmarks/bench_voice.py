"""Voice commands: first-try rate, mean attempts and false commands, quiet and noisy; decode time.

Measured like the source (14 speakers x 42 commands, quiet and with background music; mean
attempts 1.241 quiet, 1.439 noisy; 1 false command in 588), on a synthetic corpus (see
docs/voice.md): espeak-ng voices, each saying the six fixed commands and eight grasp commands,
up to four renditions per command (a repeat uses the next one), plus out-of-grammar phrases,
quiet and mixed by sox with pink, brown or babble noise at 10 dB SNR.

The rejection threshold is chosen on the 12 development speakers and phrases (least cost:
extra attempts plus 10 per false command, evaluate.choose_threshold), then the figures are
taken on the 14 test speakers and the test phrases, which the choice never saw. Baseline in
the same run: a plain grammar decode of the same audio (no rejection). Decode time per
second of audio covers everything the recogniser does per utterance (grammar decode, phone
loop, two speed-perturbed re-decodes).

Every decode is kept beside its corpus file under the recogniser's fingerprint (corpus and
decodes in ``$HANDCTL_CACHE_DIR/voice-corpus``, else ``~/.cache/handctl/voice-corpus``): a
second run with an unchanged recogniser takes seconds and gives the same figures, its decode
times being those measured when each decode was made. A changed recogniser decodes anew.

Speaker adaptation (MLLR, ``handctl voice adapt``), measured in the same run: one transform
is fitted on the first six development speakers (every command, all four renditions, quiet;
what a person reading the commands three or four times gives; a second one on the same and
their noisy development copies: a person recording where the hand is), the threshold of the adapted
recogniser is chosen on the other six development speakers (quiet and noisy), which the
transform never heard, and the test set is decoded once with it. This adapts the model to
espeak-ng's voices as a population (to synthetic speech), not to one test speaker; the
unadapted figures of the same run are its baseline, and the unadapted recogniser with its
threshold chosen on the same six held-out speakers is the like-for-like one.

With confirmation (``voice run --confirm``, evaluate.Condition.confirm_figures), measured on
the same decodes: each speaker answers "yes" or "no" with their own recording of the word.

Own-voice adaptation, also in the same run: every speaker fits a transform on their own
reading of every command (renditions 2 and 3, quiet) and then tries with renditions 0 and 1
(at most two attempts), thresholds chosen on the development speakers doing the same. The
baseline is the unadapted recogniser on the same two renditions. Then the same again with
each transform fitted on those readings quiet and noisy (``own_voice_room_*``: recorded
where the hand is used, background included), and on one reading only (rendition 2, about
20 s of speech), as a full transform and as ``--bias-only`` shifts
(``own_voice_one_reading_*``).

The speech-enhancement front end (``--denoise``: DeepFilterNet3 before decoding), also in
the same run: its rejection and confirm thresholds chosen on the development set by the same
least-cost rule, the test set decoded once with it (the quiet and noisy conditions in two
processes). ``python benchmarks/bench_voice.py --only denoise`` runs just that part and its
unadapted baseline (the baseline's decodes come from the cache).

Own voice in the room through the enhancement, also in the same run: the ``own_voice_room_*``
protocol with ``voice adapt --denoise`` transforms and ``--denoise --mllr`` decodes
(``--only own-denoise`` runs just that part and the unadapted baseline).

Aim: 0 false commands with at least 90 % first-try recognition.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from handctl_voice import corpus as C
from handctl_voice import evaluate as E
from handctl_voice.recognizer import (
    CONFIRM_THRESHOLD,
    DEFAULT_STABILITY,
    DEFAULT_THRESHOLD,
    Recognizer,
    default_thresholds,
)

from handctl.objects import catalog

HEIGHTS_IN = (1.0, 1.5, 2.5, 3.5)
N_GRASPS = 8
ADAPT_SPEAKERS = C.DEV_SPEAKERS[:6]
"""Development speakers the transform is fitted on (one voice of each development accent)."""
HELD_OUT_SPEAKERS = C.DEV_SPEAKERS[6:]
"""Development speakers the adapted threshold is chosen on (the other voice of each)."""


def _conditions(
    rec: Recognizer,
    synth: C.Synthesizer,
    speakers: Sequence[C.Speaker],
    commands: Sequence[Any],
    out_of_grammar: Sequence[str],
    only: Sequence[C.Speaker] | None = None,
) -> list[E.Condition]:
    """Quiet and noisy conditions of ``speakers``; with ``only``, just those speakers' audio
    is decoded (the same files, noise included, as in the whole condition)."""
    keep = None if only is None else (lambda u: u.speaker in set(only))
    return [
        E.run_condition(
            n,
            rec,
            synth,
            speakers,
            commands,
            out_of_grammar,
            noisy=n == "noisy",
            cache=True,
            only=keep,
        )
        for n in ("quiet", "noisy")
    ]


def _figures(prefix: str, tests: Sequence[E.Condition], threshold: float) -> dict[str, Any]:
    figures: dict[str, Any] = {}
    for test in tests:
        name = f"{prefix}{test.name}"
        ours = test.figures(threshold)
        plain = test.figures(0.0, plain=True)
        figures[f"{name}_first_try"] = round(ours["first_try_rate"], 3)
        figures[f"{name}_mean_attempts"] = round(ours["mean_attempts"], 3)
        figures[f"{name}_never_understood"] = ours["never_understood"]
        figures[f"{name}_false_commands"] = ours["false_commands"]
        figures[f"{name}_utterances"] = len(test.attempts)
        figures[f"{name}_plain_grammar_first_try"] = round(plain["first_try_rate"], 3)
        figures[f"{name}_plain_grammar_false_commands"] = plain["false_commands"]
        figures[f"{name}_decode_s_per_audio_s"] = round(ours["decode_s_per_audio_s"], 3)
        figures[f"{name}_trials_and_oog"] = f"{ours['trials']} + {ours['out_of_grammar']}"
    return figures


def _confirm(
    prefix: str, tests: Sequence[E.Condition], threshold: float, confirm_threshold: float
) -> dict[str, Any]:
    """The figures of ``voice run --confirm`` (evaluate.Condition.confirm_figures)."""
    figures: dict[str, Any] = {}
    for test in tests:
        name = f"{prefix}{test.name}"
        ours = test.confirm_figures(threshold, confirm_threshold)
        figures[f"{name}_first_try"] = round(ours["first_try_rate"], 3)
        figures[f"{name}_mean_attempts"] = round(ours["mean_attempts"], 3)
        figures[f"{name}_never_understood"] = ours["never_understood"]
        figures[f"{name}_false_commands"] = ours["false_commands"]
        figures[f"{name}_prompts"] = ours["prompts"]
        figures[f"{name}_out_of_grammar_prompts"] = ours["out_of_grammar_prompts"]
        figures[f"{name}_answers_missed"] = ours["answers_missed"]
        figures[f"{name}_trials_and_oog"] = f"{ours['trials']} + {ours['out_of_grammar']}"
    return figures


def _by_kind(prefix: str, tests: Sequence[E.Condition], threshold: float) -> dict[str, Any]:
    """The same figures for the source's own commands (close, half, open hand; and stop)
    apart from "grasp <id> at <height>", which the source did not have, and the
    out-of-grammar phrases' false commands alone."""
    parts: dict[str, Callable[[C.Utterance], bool]] = {
        "source_commands": lambda u: u.command is not None and u.command.kind != "grasp",
        "grasp_commands": lambda u: u.command is not None and u.command.kind == "grasp",
        "out_of_grammar": lambda u: u.command is None,
    }
    figures: dict[str, Any] = {}
    for test in tests:
        for part, keep in parts.items():
            ours = test.subset(keep).figures(threshold)
            name = f"{prefix}{test.name}_{part}"
            if part != "out_of_grammar":
                figures[f"{name}_first_try"] = round(ours["first_try_rate"], 3)
                figures[f"{name}_mean_attempts"] = round(ours["mean_attempts"], 3)
                figures[f"{name}_never_understood"] = ours["never_understood"]
            figures[f"{name}_false_commands"] = ours["false_commands"]
    return figures


def adapted(
    ids: Sequence[str],
    synth: C.Synthesizer,
    commands: Sequence[Any],
    workdir: Path,
    *,
    with_noisy: bool = False,
) -> tuple[dict[str, Any], list[E.Condition], list[E.Condition]]:
    """Fit the transform on :data:`ADAPT_SPEAKERS` (quiet; ``with_noisy``: and their noisy
    development files), choose the adapted threshold on :data:`HELD_OUT_SPEAKERS`, decode
    the test set: (figures, held-out, test conditions)."""
    from handctl_voice.adapt import fit_mllr

    prefix = "adapted_qn_" if with_noisy else "adapted_"
    noisy_from = (C.DEV_SPEAKERS, C.DEV_OUT_OF_GRAMMAR) if with_noisy else None
    samples = E.adaptation_samples(synth, ADAPT_SPEAKERS, commands, noisy_from=noisy_from)
    fit = fit_mllr(samples, workdir / f"{prefix}mllr_matrix", object_ids=ids)
    rec = Recognizer(ids, mllr=fit.path)
    held = _conditions(
        rec, synth, C.DEV_SPEAKERS, commands, C.DEV_OUT_OF_GRAMMAR, only=HELD_OUT_SPEAKERS
    )
    threshold = E.choose_threshold(held)
    confirm_threshold = E.choose_confirm_threshold(held, threshold)
    tests = _conditions(rec, synth, C.TEST_SPEAKERS, commands, C.TEST_OUT_OF_GRAMMAR)
    figures: dict[str, Any] = {
        f"{prefix}on": f"{len(ADAPT_SPEAKERS)} dev speakers, {fit.utterances} utterances, "
        f"{fit.speech_s:.0f} s of speech",
        f"{prefix}score_per_frame_before_after": f"{fit.score_before_per_frame:.4f} -> "
        f"{fit.score_after_per_frame:.4f}",
        f"{prefix}threshold_chosen_on_held_out_dev": round(threshold, 4),
        # What the held-out development speakers say of this recogniser (the only fair way
        # to prefer one transform to another): threshold_cost at its own threshold.
        f"{prefix}held_out_dev_cost": round(E.threshold_cost(held, threshold), 4),
        **_figures(prefix, tests, threshold),
        **_by_kind(prefix, tests, threshold),
        f"{prefix}confirm_threshold_chosen_on_held_out_dev": round(confirm_threshold, 4),
        **_confirm(f"{prefix}confirm_", tests, threshold, confirm_threshold),
    }
    return figures, held, tests


OWN_VOICE_RENDITIONS = (2, 3)
"""Renditions each speaker records to adapt the recogniser to their own voice (the two
pitches); the first two renditions (the two speeds), never adapted on, are then the tries."""


def _own_voice_run(
    test: bool,
    workdir: Path,
    prefix: str,
    *,
    in_the_room: bool,
    readings: Sequence[int],
    bias_only: bool,
    denoise: bool,
) -> list[E.Condition]:
    """Every speaker of the development (``test`` False) or test set fits a transform on
    their own ``readings`` and decodes their tries with it (see :func:`own_voice`); module
    level so that :func:`own_voice` can run the two sets in two processes."""
    from handctl_voice.adapt import Sample, fit_mllr

    ids = list(catalog())
    synth = C.Synthesizer()
    commands = C.command_set(ids, HEIGHTS_IN, N_GRASPS, seed=1)
    speakers, oog = (
        (C.TEST_SPEAKERS, C.TEST_OUT_OF_GRAMMAR) if test else (C.DEV_SPEAKERS, C.DEV_OUT_OF_GRAMMAR)
    )

    def recorded(sp: C.Speaker) -> list[Any]:
        samples = [
            Sample(synth.speech(u.text, sp, C.RENDITIONS[r]), u.text)
            for u in C.utterances([sp], commands, ())
            for r in readings
        ]
        if in_the_room:
            samples += [
                Sample(path, u.text)
                for _, _, u, r, path in E.condition_files(
                    synth,
                    speakers,
                    commands,
                    oog,
                    noisy=True,
                    only=lambda u: u.speaker == sp and u.command is not None,
                )
                if r in readings
            ]
        return samples

    merged = [E.Condition("quiet"), E.Condition("noisy")]
    for sp in speakers:
        fit = fit_mllr(
            recorded(sp),
            workdir / f"{prefix}{sp.name}.mllr",
            object_ids=ids,
            mult=not bias_only,
            denoise=denoise,
        )
        rec = Recognizer(ids, mllr=fit.path, denoise=denoise)
        for cond in merged:
            part = E.run_condition(
                cond.name,
                rec,
                synth,
                speakers,
                commands,
                oog,
                noisy=cond.name == "noisy",
                cache=True,
                only=lambda u, sp=sp: u.speaker == sp,
                first_renditions=min(OWN_VOICE_RENDITIONS),
            )
            cond.attempts += part.attempts
    return merged


def own_voice(
    workdir: Path,
    *,
    in_the_room: bool = False,
    readings: Sequence[int] = OWN_VOICE_RENDITIONS,
    bias_only: bool = False,
    denoise: bool = False,
    prefix: str | None = None,
) -> tuple[dict[str, Any], list[E.Condition]]:
    """Every speaker adapts the recogniser to their own voice, as docs/voice.md tells a user
    to: a transform fitted on their own reading of every command (renditions 2 and 3,
    quiet), then their tries are renditions 0 and 1 (at most two attempts), quiet and noisy.
    ``in_the_room``: the transform is fitted on the same readings quiet and with the noisy
    condition's background as well (recorded where the hand is used, in quiet and in noise;
    the noise of a reading is not that of any try, see evaluate.condition_files).
    ``readings`` (a subset of the two) adapts on less speech; ``bias_only`` fits shifts only
    (``voice adapt --bias-only``); ``denoise`` fits the transform to the enhanced readings
    (``voice adapt --denoise``) and decodes with ``--denoise --mllr``, the development and
    test sets side by side in two processes (DeepFilterNet takes longer than the decodes).
    The threshold and confirm threshold are chosen on the development speakers doing the
    same, then the test speakers are decoded once: (figures, test conditions)."""
    if prefix is None:
        prefix = "own_voice_room_" if in_the_room else "own_voice_"
    if not set(readings) <= set(OWN_VOICE_RENDITIONS):
        raise ValueError(f"readings {readings} must be among {OWN_VOICE_RENDITIONS}")
    options: dict[str, Any] = dict(
        in_the_room=in_the_room, readings=tuple(readings), bias_only=bias_only, denoise=denoise
    )
    if denoise:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(2, mp_context=multiprocessing.get_context("spawn")) as pool:
            jobs = [
                pool.submit(_own_voice_run, test, workdir, prefix, **options)
                for test in (False, True)
            ]
            dev, tests = (j.result() for j in jobs)
    else:
        dev = _own_voice_run(False, workdir, prefix, **options)
        tests = _own_voice_run(True, workdir, prefix, **options)
    threshold = E.choose_threshold(dev)
    confirm_threshold = E.choose_confirm_threshold(dev, threshold)
    figures: dict[str, Any] = {
        f"{prefix}threshold_chosen_on_dev": round(threshold, 4),
        f"{prefix}confirm_threshold_chosen_on_dev": round(confirm_threshold, 4),
        **_figures(prefix, tests, threshold),
        **_by_kind(prefix, tests, threshold),
        **_confirm(f"{prefix}confirm_", tests, threshold, confirm_threshold),
    }
    # What a user who adapts gets without --threshold: the shipped adapted thresholds.
    shipped = default_thresholds(adapted=True, denoised=denoise)
    figures[f"{prefix}thresholds_shipped"] = shipped
    if (round(threshold, 4), round(confirm_threshold, 4)) != shipped:
        figures.update(_figures(f"{prefix}shipped_", tests, shipped[0]))
        figures.update(_confirm(f"{prefix}shipped_confirm_", tests, *shipped))
    return figures, tests


def _denoised_condition(name: str, test: bool) -> E.Condition:
    """One condition of the development (``test`` False) or test set decoded with
    ``Recognizer(denoise=True)`` (in a worker process: see :func:`denoised`)."""
    ids = list(catalog())
    commands = C.command_set(ids, HEIGHTS_IN, N_GRASPS, seed=1)
    speakers, oog = (
        (C.TEST_SPEAKERS, C.TEST_OUT_OF_GRAMMAR) if test else (C.DEV_SPEAKERS, C.DEV_OUT_OF_GRAMMAR)
    )
    return E.run_condition(
        name,
        Recognizer(ids, denoise=True),
        C.Synthesizer(),
        speakers,
        commands,
        oog,
        noisy=name == "noisy",
        cache=True,
    )


def denoised(dev_plain: Sequence[E.Condition]) -> dict[str, Any]:
    """``--denoise``: thresholds chosen on the development set, then the test set decoded
    once; DeepFilterNet takes longer than the decodes, so quiet and noisy run side by side."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    from handctl_voice.recognizer import default_thresholds as shipped_thresholds

    def both(test: bool) -> list[E.Condition]:
        with ProcessPoolExecutor(2, mp_context=multiprocessing.get_context("spawn")) as pool:
            jobs = [pool.submit(_denoised_condition, n, test) for n in ("quiet", "noisy")]
            return [j.result() for j in jobs]

    dev = both(test=False)
    threshold = E.choose_threshold(dev)
    confirm_threshold = E.choose_confirm_threshold(dev, threshold)
    plain_threshold = E.choose_threshold(dev_plain)
    figures: dict[str, Any] = {
        "denoise_threshold_chosen_on_dev": round(threshold, 4),
        "denoise_confirm_threshold_chosen_on_dev": round(confirm_threshold, 4),
        "denoise_thresholds_shipped": shipped_thresholds(False, denoised=True),
        # The development cost of each front end at its own threshold, by condition.
        **{f"denoise_dev_cost_{c.name}": round(E.threshold_cost([c], threshold), 4) for c in dev},
        **{
            f"unadapted_dev_cost_{c.name}": round(E.threshold_cost([c], plain_threshold), 4)
            for c in dev_plain
        },
    }
    tests = both(test=True)
    figures.update(_figures("denoise_", tests, threshold))
    figures.update(_confirm("denoise_confirm_", tests, threshold, confirm_threshold))
    return figures


def main(only: str | None = None) -> dict[str, Any]:
    """Every figure of this benchmark; ``only="denoise"``: just the unadapted baseline and
    the ``--denoise`` front end; ``only="own-denoise"``: just the unadapted baseline and own
    voice in the room through the enhancement (``--only`` on the command line)."""
    ids = list(catalog())
    # The corpus and every decode are kept in the user's cache (corpus.default_cache_dir), so
    # a second run with the same recogniser reuses them (see evaluate.cached_recognition).
    synth = C.Synthesizer()
    rec = Recognizer(ids)
    commands = C.command_set(ids, HEIGHTS_IN, N_GRASPS, seed=1)
    dev = _conditions(rec, synth, C.DEV_SPEAKERS, commands, C.DEV_OUT_OF_GRAMMAR)
    threshold = E.choose_threshold(dev)
    figures: dict[str, Any] = {
        "threshold_chosen_on_dev": round(threshold, 3),
        "threshold_shipped": DEFAULT_THRESHOLD,
        "stability_check": DEFAULT_STABILITY,
        "dev_speakers": len(C.DEV_SPEAKERS),
    }
    tests = _conditions(rec, synth, C.TEST_SPEAKERS, commands, C.TEST_OUT_OF_GRAMMAR)
    figures.update(_figures("", tests, threshold))
    # What a user gets: the same decodes at the shipped threshold (chosen on an earlier corpus).
    for test in tests:
        ours = test.figures(DEFAULT_THRESHOLD)
        for key in ("first_try_rate", "mean_attempts", "false_commands"):
            figures[f"shipped_threshold_{test.name}_{key}"] = round(ours[key], 3)
    if only == "denoise":
        figures.update(_confirm("confirm_", tests, DEFAULT_THRESHOLD, CONFIRM_THRESHOLD))
        figures.update(denoised(dev))
        return figures
    if only == "own-denoise":
        with tempfile.TemporaryDirectory(prefix="handctl-bench-own-") as tmp:
            figures.update(
                own_voice(
                    Path(tmp), in_the_room=True, denoise=True, prefix="own_voice_room_denoise_"
                )[0]
            )
        return figures
    figures.update(_by_kind("shipped_threshold_", tests, DEFAULT_THRESHOLD))
    # With --confirm (what a user who confirms gets): the rules at the shipped threshold, and
    # doubtful moving commands asked about from a confidence chosen on the development set.
    confirm_threshold = E.choose_confirm_threshold(dev, DEFAULT_THRESHOLD)
    figures["confirm_threshold_chosen_on_dev"] = round(confirm_threshold, 4)
    figures["confirm_threshold_shipped"] = CONFIRM_THRESHOLD
    figures.update(_confirm("confirm_", tests, DEFAULT_THRESHOLD, confirm_threshold))
    if round(confirm_threshold, 4) != CONFIRM_THRESHOLD:
        figures.update(_confirm("confirm_shipped_", tests, DEFAULT_THRESHOLD, CONFIRM_THRESHOLD))
    # The like-for-like baseline of adaptation: the unadapted recogniser with its threshold
    # chosen on the same six held-out development speakers (decodes from the cache above).
    held_names = {sp.name for sp in HELD_OUT_SPEAKERS}
    held_plain = [c.subset(lambda u: u.speaker.name in held_names) for c in dev]
    threshold_held = E.choose_threshold(held_plain)
    figures["unadapted_threshold_chosen_on_held_out_dev"] = round(threshold_held, 4)
    figures["unadapted_held_out_dev_cost"] = round(E.threshold_cost(held_plain, threshold_held), 4)
    for test in tests:
        ours = test.figures(threshold_held)
        figures[f"unadapted_held_out_threshold_{test.name}_first_try"] = round(
            ours["first_try_rate"], 3
        )
        figures[f"unadapted_held_out_threshold_{test.name}_false_commands"] = ours["false_commands"]
    runs: dict[Any, tuple[list[E.Condition], list[E.Condition]]] = {}
    with tempfile.TemporaryDirectory(prefix="handctl-bench-mllr-") as tmp:
        for with_noisy in (False, True):
            adapted_figures, held, adapted_tests = adapted(
                ids, synth, commands, Path(tmp), with_noisy=with_noisy
            )
            figures.update(adapted_figures)
            runs[with_noisy] = (held, adapted_tests)
    # Own-voice adaptation; its baseline: the unadapted decodes of the same two renditions.
    first_two = [
        E.Condition(t.name, [a for a in t.attempts if a.rendition < min(OWN_VOICE_RENDITIONS)])
        for t in tests
    ]
    figures.update(_figures("own_voice_baseline_", first_two, DEFAULT_THRESHOLD))
    figures.update(
        _confirm("own_voice_baseline_confirm_", first_two, DEFAULT_THRESHOLD, CONFIRM_THRESHOLD)
    )
    with tempfile.TemporaryDirectory(prefix="handctl-bench-own-") as tmp:
        own_figures, own_tests = own_voice(Path(tmp))
        figures.update(own_figures)
        runs["own"] = ([], own_tests)
        room_figures, room_tests = own_voice(Path(tmp), in_the_room=True)
        figures.update(room_figures)
        runs["own_room"] = ([], room_tests)
        # Less speech: one reading of every command (about 20 s), a full transform and the
        # shift-only one `voice adapt --bias-only` fits for little speech.
        for bias_only in (False, True):
            name = "own_voice_one_reading_" + ("bias_" if bias_only else "")
            part, part_tests = own_voice(Path(tmp), readings=(2,), bias_only=bias_only, prefix=name)
            figures.update(part)
            runs[name] = ([], part_tests)
    figures.update(denoised(dev))
    # Own voice in the room through the enhancement: `voice adapt --denoise` on the readings
    # quiet and noisy, then `--denoise --mllr` (the next thing docs/voice.md names for noise).
    with tempfile.TemporaryDirectory(prefix="handctl-bench-own-") as tmp:
        room_denoise, room_denoise_tests = own_voice(
            Path(tmp), in_the_room=True, denoise=True, prefix="own_voice_room_denoise_"
        )
        figures.update(room_denoise)
        runs["own_room_denoise"] = ([], room_denoise_tests)
    dump = os.environ.get("HANDCTL_VOICE_BENCH_DUMP")
    if dump:  # every attempt, for looking into the figures (not needed for them)
        import pickle

        Path(dump).write_bytes(pickle.dumps((dev, tests, runs)))
    return figures


if __name__ == "__main__":
    import argparse

    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument(
        "--only",
        choices=["denoise", "own-denoise"],
        help="run only this part (and the unadapted baseline it is compared with)",
    )
    for key, value in main(parser.parse_args().only).items():
        print(f"{key:<40} {value}")
