"""A :class:`~handctl_voice.recognizer.Recognizer` in a child process, for sessions that
drive a hand while they listen (``handctl voice run``).

pocketsphinx decodes holding Python's GIL: one command takes 0.2-1 s of decodes (grammar,
phone loop, the two speed-perturbed checks) during which no other thread of the process
runs. In-process, the control loop then misses its periods for that long; on a serial hand
that is worse than late, since the reply deadlines (tens of ms) pass while the main thread
waits for the GIL, so the link counts as lost, and the firmware's 500 ms watchdog relaxes
the servos. A child process decodes on its own interpreter, and the thread that waits for
its answer waits without the GIL.
"""

from __future__ import annotations

import multiprocessing
import signal
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

from handctl.errors import HandctlError

if TYPE_CHECKING:
    from collections.abc import Callable, Sequence

    import numpy as np

    from handctl_voice.recognizer import Recognition, Recognizer

T = TypeVar("T")

_REC: Recognizer | None = None
"""The child process's recogniser (built by its first task, so that a bad transform's
error reaches the parent as itself rather than as a broken pool)."""


def _ignore_sigint() -> None:
    # Ctrl-C reaches the whole process group; the parent ends the session and stops this
    # process, which would otherwise die printing a KeyboardInterrupt traceback of its own.
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _recognizer(
    ids: list[str], threshold: float | None, mllr: str | None, denoise: bool
) -> Recognizer:
    global _REC
    if _REC is None:
        from handctl_voice.recognizer import Recognizer

        _REC = Recognizer(ids, threshold=threshold, mllr=mllr, denoise=denoise)
    return _REC


def _start(ids: list[str], threshold: float | None, mllr: str | None, denoise: bool) -> bool:
    _recognizer(ids, threshold, mllr, denoise)
    return True


def _recognize(
    ids: list[str], threshold: float | None, mllr: str | None, denoise: bool, samples: np.ndarray
) -> Recognition:
    return _recognizer(ids, threshold, mllr, denoise).recognize(samples)


class RecognizerProcess:
    """The recogniser of ``Recognizer(object_ids, threshold, mllr=mllr, denoise=denoise)``,
    decoding in a child process. Building it starts the process and loads the model (about
    a second); use it as a context manager or :meth:`close` it."""

    def __init__(
        self,
        object_ids: Sequence[str],
        threshold: float | None = None,
        *,
        mllr: str | Path | None = None,
        denoise: bool = False,
    ) -> None:
        self._args = (
            list(object_ids),
            threshold,
            None if mllr is None else str(mllr),
            bool(denoise),
        )
        # spawn, not fork: the parent may hold threads (the voice source, PyBullet's) whose
        # locks a forked child would inherit taken.
        self._pool = ProcessPoolExecutor(
            max_workers=1,
            mp_context=multiprocessing.get_context("spawn"),
            initializer=_ignore_sigint,
        )
        try:
            self._call(_start)  # model load errors (a bad --mllr) surface here, as themselves
        except BaseException:
            self.close()
            raise

    def _call(self, fn: Callable[..., T], *args: Any) -> T:
        try:
            return self._pool.submit(fn, *self._args, *args).result()
        except BrokenProcessPool:
            raise HandctlError(
                "the speech recogniser's process died (out of memory, or killed)"
            ) from None

    def recognize(self, samples: np.ndarray) -> Recognition:
        """Recognise one utterance: int16 mono samples at 16 kHz (see
        :meth:`Recognizer.recognize`)."""
        return self._call(_recognize, samples)

    def recognize_file(self, path: str | Path) -> Recognition:
        """Recognise the utterance in a sound file (read here, decoded in the child)."""
        from handctl_voice.recognizer import read_wav

        return self.recognize(read_wav(path))

    def close(self) -> None:
        """Stop the child process; safe to call twice."""
        self._pool.shutdown(wait=True, cancel_futures=True)

    def __enter__(self) -> RecognizerProcess:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
