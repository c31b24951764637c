"""handctl-voice: voice commands for handctl, a modality plugin.

Registered in the ``handctl.modalities`` entry-point group as ``voice`` (see this
distribution's pyproject.toml), exactly as a third-party plugin would be. Commands come as
text (typed or piped, for scripts), WAV files or a microphone; speech is recognised offline
by pocketsphinx against the command grammar, with a rejection path (see
:mod:`handctl_voice.recognizer`). The modality turns understood commands into the host's
actions; the host carries them out through the backend's safety guard.

This module stays light: pocketsphinx, numpy and sounddevice are imported only when audio is
decoded, so ``handctl --help`` does not load them.
"""

from __future__ import annotations

import queue
import threading
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, ClassVar

from handctl.modality import (
    Action,
    GraspRequest,
    Modality,
    ModalityContext,
    MotorCommand,
    OpenHand,
    Quit,
    Say,
    Stop,
)

if TYPE_CHECKING:
    import typer

    from handctl.hardware.base import HandReading
    from handctl_voice.grammar import VoiceCommand

__version__ = "0.1.0"
__all__ = ["Heard", "VoiceCommands"]


@dataclass(frozen=True)
class Heard:
    """One utterance as it arrived: its source label (the text, a file name, "mic #3"),
    the command understood (None: not understood), the recogniser's words and confidence
    (1.0 for typed text), and ``candidate``, the command those words form whatever the
    rejection rules said (what confirmation may put to the speaker; None when they form
    none)."""

    source: str
    command: VoiceCommand | None
    words: str
    confidence: float
    candidate: VoiceCommand | None = None


HeardSource = Callable[[], Iterator[Heard]]

IDLE_WAIT_S = 0.05
"""Longest a scripted session waits for its source in one control period (s, wall time)."""


class VoiceCommands(Modality):
    """Voice commands: "close hand", "half hand", "open hand", "grasp <object> at <height>",
    "stop"; with confirmation on, a command that moves the hand waits for "yes" ("no"
    drops it).

    Options (``ctx.options``): ``source`` a callable returning an iterator of :class:`Heard`
    (run in a thread so a microphone never blocks the control loop); ``confirm`` bool;
    ``confirm_threshold`` (with ``confirm``): the confidence at which a command that moves
    the hand, turned down by the rejection rules, is still put to the speaker (None, the
    default: never; "stop", "yes" and "no" always need the rules);
    ``settle_s`` how long the hand may keep moving after the last command before the session
    ends (s of backend time, default 3).
    """

    name: ClassVar[str] = "voice"
    summary: ClassVar[str] = (
        "Voice commands (close/half/open hand, grasp OBJECT at HEIGHT, stop): text, WAV "
        "files or a microphone, recognised offline by pocketsphinx."
    )
    realtime: ClassVar[bool] = False

    def __init__(self) -> None:
        super().__init__()
        self._queue: queue.Queue[Heard | BaseException | None] = queue.Queue()
        # What a live session heard during a grasp, other than "stop": handled after it.
        self._backlog: deque[Heard | BaseException | None] = deque()
        self._thread: threading.Thread | None = None
        self._pending: VoiceCommand | None = None
        self._source_done = False
        self._moving = False
        self._last_t: float = 0.0
        self._last_cmds: dict[str, float] = {}
        self._still_since: float | None = None
        self.log: list[dict[str, Any]] = []
        """Every utterance and what was done with it (the ``voice run --json`` record)."""

    @classmethod
    def commands(cls) -> typer.Typer:
        from handctl_voice.cli import app

        return app

    def start(self, ctx: ModalityContext) -> None:
        super().start(ctx)
        source: HeardSource | None = ctx.options.get("source")
        if source is None:
            # `handctl teach --modality voice` gives no source: it ended at once with exit 0,
            # as if the commands had been run. Say where the commands come from instead.
            from handctl.errors import HandctlError

            raise HandctlError(
                "the voice modality takes its commands from `handctl voice run` (--text, "
                "--wav, --mic or lines on standard input), not from `teach --modality`"
            )

        def feed() -> None:
            try:
                for heard in source():
                    self._queue.put(heard)
            except BaseException as exc:  # handed to poll, which re-raises in the host
                self._queue.put(exc)
            self._queue.put(None)

        self._thread = threading.Thread(target=feed, name="voice-source", daemon=True)
        self._thread.start()

    def poll(self, reading: HandReading) -> Iterable[Action]:
        assert self.ctx is not None
        # A scripted session (text, WAV files) says its next command once the hand has done
        # the last one, as a person would; a live microphone is never held back ("stop" must
        # reach a moving hand).
        scripted = bool(self.ctx.options.get("scripted", True))
        if self._moving and not self._settled(reading):
            if scripted:
                return []
        else:
            self._moving = False
        if not self._source_done:
            try:
                # A scripted session waiting for its next command gives the source thread
                # the processor: polled without a pause, the control loop kept the GIL so
                # busy that decoding a WAV file crawled (minutes for one "yes"). It still
                # polls the hand every IDLE_WAIT_S, so the backend's guard keeps running.
                item = (
                    self._backlog.popleft()
                    if self._backlog
                    else self._queue.get(timeout=IDLE_WAIT_S)
                    if scripted
                    else self._queue.get_nowait()
                )
            except queue.Empty:
                return []
            if isinstance(item, BaseException):
                raise item
            if item is None:
                self._source_done = True
            else:
                actions = self._handle(item)
                # What was done with it, as it happens: a person typing commands at a
                # terminal saw nothing after a move until the session's table at its end.
                self.ctx.emit("heard", dict(self.log[-1]))
                if any(isinstance(a, MotorCommand | OpenHand) for a in actions):
                    self._moving = True
                    self._last_t = reading.t_s
                    self._still_since = None
                return actions
        if not self._moving:
            return [Quit()]
        return []

    def interrupt(self, reading: HandReading) -> bool:
        """A live session's "stop" (the rules' own, not a doubtful one) stops a grasp under
        way; what else is heard meanwhile waits for the grasp's end, in order. A scripted
        session (text, WAV files) never interrupts: its next command waits for the hand to
        have done the last, grasps included, as :meth:`poll` holds it back."""
        assert self.ctx is not None
        if bool(self.ctx.options.get("scripted", True)):
            return False
        while True:
            try:
                item = self._queue.get_nowait()
            except queue.Empty:
                return False
            if isinstance(item, Heard) and item.command is not None and item.command.kind == "stop":
                self._handle(item)  # logged as heard, drops a command awaiting its "yes"
                self.ctx.emit("heard", dict(self.log[-1]))
                return True
            self._backlog.append(item)

    def _settled(self, reading: HandReading) -> bool:
        """True once the motors' commands have not changed for 0.3 s (the guard's ramp is
        done), or ``settle_s`` of backend time passed since the last motor command."""
        assert self.ctx is not None
        settle_s = float(self.ctx.options.get("settle_s", 3.0))
        now = {n: round(r.command_deg, 3) for n, r in reading.motors.items()}
        if now != self._last_cmds or self._still_since is None:
            self._last_cmds = now
            self._still_since = reading.t_s
        still = reading.t_s - self._still_since >= 0.3 and reading.t_s - self._last_t >= 0.1
        return still or reading.t_s - self._last_t >= settle_s

    def _handle(self, heard: Heard) -> list[Action]:
        assert self.ctx is not None
        confirm = bool(self.ctx.options.get("confirm", False))
        cmd = heard.command
        loose = self.ctx.options.get("confirm_threshold") if confirm else None
        if (
            cmd is None
            and loose is not None
            and heard.candidate is not None
            and heard.candidate.moves_hand
            and heard.confidence >= float(loose)
            and self._refusal(heard.candidate) is None  # no question about a grasp never done
        ):
            # The speaker checks it before anything moves, so a doubtful command is asked
            # about rather than thrown away: a wrong one costs a "no", not a wrong move.
            # "stop", "yes" and "no" act without a check, so they never come this way.
            cmd = heard.candidate
        entry: dict[str, Any] = {
            "input": heard.source,
            "heard": heard.words,
            "command": cmd.text if cmd is not None else None,
            "confidence": round(heard.confidence, 4),  # as `voice recognize` gives it
            # True when the rules turned the words down and only confirmation let them be
            # asked about: what a reader of the log needs to tell the two paths apart.
            "doubtful": cmd is not None and heard.command is None,
        }
        self.log.append(entry)
        if cmd is None:
            missing = _missing_object(heard.words)
            if missing is not None:
                # A typed grasp of an id the catalog lacks was "not understood; please
                # repeat", which repeating cannot fix: say what is wrong, and where the ids are.
                self._pending = None  # another command drops the one waiting, as ever
                entry["action"] = f"refused: {missing}"
                return [Say(f"cannot grasp: {missing}")]
            entry["action"] = "not understood"
            return [Say("not understood; please repeat", {"input": heard.source})]
        if cmd.kind in ("yes", "no"):
            pending, self._pending = self._pending, None
            if pending is None:
                entry["action"] = "nothing to confirm"
                return [Say(f"{cmd.kind!r} heard, but nothing waits for confirmation")]
            if cmd.kind == "no":
                entry["action"] = f"cancelled {pending.text}"
                return [Say(f"cancelled: {pending.text}")]
            entry["action"] = pending.text
            return self._actions(pending)
        if cmd.kind == "stop":
            self._pending = None  # "stop" also drops a command waiting for its "yes"
            entry["action"] = "stop"
            return [Stop(), Say("stopped")]
        refusal = self._refusal(cmd)
        if refusal is not None:
            # Said at once, not after a "yes": asking to confirm a grasp the hand cannot
            # take only to refuse it then costs the speaker an answer for nothing.
            self._pending = None  # another command drops the one waiting, as ever
            entry["action"] = f"refused: {refusal}"
            return [Say(f"cannot grasp: {refusal}")]
        if confirm and cmd.moves_hand:
            self._pending = cmd
            entry["action"] = "awaiting confirmation"
            return [Say(f"{cmd.text}? say yes or no")]
        entry["action"] = cmd.text
        return self._actions(cmd)

    def _actions(self, cmd: VoiceCommand) -> list[Action]:
        from handctl_voice.grammar import MOVE_ANGLES_DEG

        assert self.ctx is not None
        if cmd.kind == "open":
            # Every motor to its own open angle: 0 for a finger as in the source, but an
            # abduction joint or a thumb rotator opens where its profile says (H2's T2 at
            # 140), not at the bottom of its range.
            return [OpenHand()]
        if cmd.kind in MOVE_ANGLES_DEG:
            angle = MOVE_ANGLES_DEG[cmd.kind]
            # Every motor gets the source's angle; the backend's safety guard clamps each to
            # its own profile range (a thumb rotator limited to 80..180 goes to 80).
            return [MotorCommand({m.name: angle for m in self.ctx.profile.motors})]
        assert cmd.object_id is not None and cmd.height_in is not None
        return [GraspRequest(cmd.object_id, cmd.height_in, source="voice")]

    def _refusal(self, cmd: VoiceCommand) -> str | None:
        """Why the hand cannot do a grasp command (its object or height), or None: said
        instead of ending the session."""
        if cmd.object_id is None or cmd.height_in is None:
            return None
        from handctl.errors import HandctlError
        from handctl.objects import check_graspable, resolve_object

        assert self.ctx is not None
        try:
            check_graspable(self.ctx.profile, resolve_object(cmd.object_id), cmd.height_in)
        except HandctlError as exc:
            return str(exc)
        return None

    def stop(self) -> None:
        self._source_done = True


def _missing_object(words: str) -> str | None:
    """Why typed ``words`` name no grasp when they type a height that is no length ("grasp
    C22 at 2,5") or an object id the catalog lacks ("grasp X99 at 2"), or None (not such a
    command; spoken words never are one, see :func:`handctl_voice.grammar.typed_object_id`)."""
    from handctl.objects import catalog
    from handctl_voice.grammar import typed_height_problem, typed_object_id

    bad_height = typed_height_problem(words)
    if bad_height is not None:
        return bad_height
    typed = typed_object_id(words)
    if typed is None or typed.upper() in {i.upper() for i in catalog()}:
        return None
    return f"object {typed!r} is not in the catalog; `handctl objects list` lists its ids"
