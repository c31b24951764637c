"""Listening to a microphone: sounddevice capture, pocketsphinx's endpointer, the recogniser.

Needs the optional extra ``mic`` (``pip install 'handctl-voice[mic]'``: sounddevice and the
PortAudio library). Each stretch of speech the endpointer (voice activity detection over a
0.3 s window) finds is recognised as one utterance. Untested on this project's machines,
which have no audio input: the recogniser it feeds is the one the tests and benchmark use.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from handctl.errors import HandctlError
from handctl_voice import Heard
from handctl_voice.recognizer import SAMPLE_RATE_HZ
from handctl_voice.worker import RecognizerProcess


def _sounddevice() -> Any:
    try:
        import sounddevice as sd
    except ImportError as exc:
        raise HandctlError(
            f"--mic needs sounddevice ({exc}); install it with: pip install 'handctl-voice[mic]'"
        ) from None
    except OSError as exc:  # sounddevice is there, the system's PortAudio library is not
        raise HandctlError(
            f"--mic needs the PortAudio library (sounddevice: {exc}); install it with the "
            "system's packages, e.g. apt-get install libportaudio2"
        ) from None
    return sd


def check_microphone() -> None:
    """Raise a one-line HandctlError unless sounddevice loads and there is a default input
    device. Called before the hand is opened: a session that cannot listen must not first
    open (and on a serial hand, reset) the hand, only to fail from the listening thread."""
    sd = _sounddevice()
    try:
        sd.query_devices(kind="input")
    except Exception as exc:  # PortAudioError, ValueError: no input device
        raise HandctlError(f"cannot open the microphone: {exc}") from None


def listen(
    object_ids: Sequence[str],
    threshold: float | None = None,
    *,
    mllr: Path | None = None,
    denoise: bool = False,
) -> Iterator[Heard]:
    """Utterances from the default input device, recognised (with the MLLR transform
    ``mllr`` if given, through the denoiser with ``denoise``), until the stream ends."""
    sd = _sounddevice()
    from pocketsphinx import Endpointer

    # Decoded in a child process, so that a decode never stalls the control loop
    # (handctl_voice.worker).
    rec = RecognizerProcess(object_ids, threshold=threshold, mllr=mllr, denoise=denoise)
    ep = Endpointer(window=0.3, ratio=0.9, sample_rate=SAMPLE_RATE_HZ)
    n = ep.frame_bytes // 2
    speech: list[bytes] = []
    count = 0
    try:
        stream = sd.RawInputStream(
            samplerate=SAMPLE_RATE_HZ, channels=1, dtype="int16", blocksize=n
        )
    except Exception as exc:  # PortAudioError and friends: no device, busy device
        rec.close()
        raise HandctlError(f"cannot open the microphone: {exc}") from None
    with rec, stream:
        while True:
            data, _overflow = stream.read(n)
            was_in = ep.in_speech
            out = ep.process(bytes(data))
            if out is not None:
                speech.append(out)
            if was_in and not ep.in_speech and speech:
                count += 1
                r = rec.recognize(np.frombuffer(b"".join(speech), dtype=np.int16))
                speech.clear()
                yield Heard(f"mic #{count}", r.command, r.text, r.confidence, r.candidate)
