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

Aim: 0 false commands with at least 90 % first-try recognition.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from handctl_voice import corpus as C
from handctl_voice import evaluate as E
from handctl_voice.recognizer import DEFAULT_STABILITY, DEFAULT_THRESHOLD, Recognizer

from handctl.objects import catalog

HEIGHTS_IN = (1.0, 1.5, 2.5, 3.5)
N_GRASPS = 8


def main() -> dict[str, Any]:
    ids = list(catalog())
    # The corpus and every decode are kept in the user's cache (corpus.default_cache_dir), so
    # a second run with the same recogniser reuses them (see evaluate.cached_recognition).
    synth = C.Synthesizer()
    rec = Recognizer(ids)
    commands = C.command_set(ids, HEIGHTS_IN, N_GRASPS, seed=1)
    dev = [
        E.run_condition(
            n,
            rec,
            synth,
            C.DEV_SPEAKERS,
            commands,
            C.DEV_OUT_OF_GRAMMAR,
            noisy=n == "noisy",
            cache=True,
        )
        for n in ("quiet", "noisy")
    ]
    threshold = E.choose_threshold(dev)
    figures: dict[str, Any] = {
        "threshold_chosen_on_dev": round(threshold, 3),
        "threshold_shipped": DEFAULT_THRESHOLD,
        "stability_check": DEFAULT_STABILITY,
        "dev_speakers": len(C.DEV_SPEAKERS),
    }
    tests = []
    for name in ("quiet", "noisy"):
        test = E.run_condition(
            name,
            rec,
            synth,
            C.TEST_SPEAKERS,
            commands,
            C.TEST_OUT_OF_GRAMMAR,
            noisy=name == "noisy",
            cache=True,
        )
        tests.append(test)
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
    dump = os.environ.get("HANDCTL_VOICE_BENCH_DUMP")
    if dump:  # every attempt, for looking into the figures (not needed for them)
        import pickle

        Path(dump).write_bytes(pickle.dumps((dev, tests)))
    return figures


if __name__ == "__main__":
    for key, value in main().items():
        print(f"{key:<40} {value}")
