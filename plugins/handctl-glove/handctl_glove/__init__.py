"""handctl-glove: the flex-sensor data glove as a handctl modality plugin.

Grasp by demonstration: a person wearing a glove with five flex strips holds an object; the
glove's readings say whether it is a sphere or a cylinder and how big (scikit-learn SVM and
a diameter regressor trained on glove data), and the robotic hand grasps that object with
targets from the grasp network, the nearest taught pattern or the simulated operator.

This module stays light (it is imported by every ``handctl`` start to mount the commands);
numpy, scikit-learn and pyserial are imported when a command or session needs them.
See docs/glove.md.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterable
from typing import TYPE_CHECKING, Any, ClassVar

from handctl.modality import Action, GraspRequest, Modality, ModalityContext, Quit, Say

if TYPE_CHECKING:
    import typer

    from handctl.hardware.base import HandReading
    from handctl_glove.classify import GloveRecognizer, Recognition
    from handctl_glove.data import GloveCalibration
    from handctl_glove.sources import GloveSource

__version__ = "0.1.0"
__all__ = ["GloveModality"]


class GloveModality(Modality):
    """Watch the glove until the wearer holds something steadily, recognise it, grasp it.

    Each control period it drains the glove source; once the last ``window`` readings are
    steady (every strip's standard deviation below ``steady_tol`` in bend fraction, or
    ``steady_tol_v`` volts uncalibrated) and the hand is closed on something
    (mean bend above ``min_bend``, or for an uncalibrated glove, readings moved at least
    ``min_move_v`` from the first window), it averages the window, recognises shape and
    diameter, and yields a :class:`~handctl.modality.Say` with what it saw and a
    :class:`~handctl.modality.GraspRequest` of that object at ``height_in``; then it quits.
    A source that ends first leaves the session with nothing recognised.
    """

    name: ClassVar[str] = "glove"
    summary: ClassVar[str] = (
        "Flex-sensor data glove: record, calibrate, emulate, recognise sphere/cylinder "
        "(SVM, KNN, MLP) and grasp by demonstration."
    )
    realtime: ClassVar[bool] = False

    def __init__(
        self,
        source: GloveSource | None = None,
        recognizer: GloveRecognizer | None = None,
        calibration: GloveCalibration | None = None,
        *,
        height_in: float = 2.5,
        cylinder_length_m: float | None = None,
        controller: str = "event",
        window: int = 25,
        steady_tol: float = 0.015,
        steady_tol_v: float = 0.02,
        min_bend: float = 0.25,
        min_move_v: float = 0.1,
    ) -> None:
        super().__init__()
        self.source = source
        self.recognizer = recognizer
        self.calibration = calibration
        self.height_in = height_in
        self.cylinder_length_m = cylinder_length_m
        self.controller = controller
        self.window = window
        self.steady_tol = steady_tol
        self.steady_tol_v = steady_tol_v
        self.min_bend = min_bend
        self.min_move_v = min_move_v
        self.recognition: Recognition | None = None
        self.object: Any = None
        self.readings = 0
        self._recent: deque[tuple[float, ...]] = deque(maxlen=window)
        self._first: Any = None
        self._requested = False
        if source is not None:
            self.realtime = source.realtime  # type: ignore[misc]  # a port keeps wall time

    @classmethod
    def commands(cls) -> typer.Typer:
        from handctl_glove.cli import app

        return app

    def start(self, ctx: ModalityContext) -> None:
        super().start(ctx)
        if self.source is None or self.recognizer is None:
            # What `handctl teach --modality glove` makes (no glove, nothing trained): a
            # one-line pointer to the command that sets both up, not a plugin failure.
            from handctl.errors import HandctlError
            from handctl.plugins import describe

            raise HandctlError(
                f"{describe('modality', type(self))} needs a glove source and a trained "
                "recognizer: run it with `handctl glove grasp` (--port, --csv or --simulate), "
                "not `teach --modality`"
            )

    def _features(self, rows: Any) -> Any:
        import numpy as np

        volts = np.asarray(rows, dtype=float)
        if self.recognizer is not None and self.recognizer.calibrated:
            if self.calibration is None:
                from handctl.errors import HandctlError

                raise HandctlError(
                    "the classifiers were trained on calibrated readings; give the glove's "
                    "calibration (handctl glove calibrate, then --calibration FILE)"
                )
            return self.calibration.bend(volts)
        return volts

    def steady_hold(self) -> Any:
        """The window's mean features when the wearer is holding still on something."""
        import numpy as np

        if len(self._recent) < self.window:
            return None
        feats = self._features(list(self._recent))
        if self._first is None:
            self._first = feats.mean(axis=0)
            return None
        calibrated = self.recognizer is not None and self.recognizer.calibrated
        tol = self.steady_tol if calibrated else self.steady_tol_v
        if float(np.max(feats.std(axis=0))) > tol:
            return None
        mean = feats.mean(axis=0)
        if calibrated:
            closed_on_something = float(mean.mean()) >= self.min_bend
        else:
            closed_on_something = float(np.max(np.abs(mean - self._first))) >= self.min_move_v
        return mean if closed_on_something else None

    def poll(self, reading: HandReading) -> Iterable[Action]:
        assert self.source is not None and self.recognizer is not None and self.ctx is not None
        if self._requested:
            return [Quit()]
        rows = self.source.read()
        self.readings += len(rows)
        self._recent.extend(rows)
        hold = self.steady_hold() if rows else None
        if hold is None:
            return [Quit()] if self.source.finished else []
        return self._grasp(hold)

    def _grasp(self, features: Any) -> list[Action]:
        from handctl.errors import HandctlError
        from handctl.objects import ObjectSpec, check_graspable

        assert self.recognizer is not None and self.ctx is not None
        rec = self.recognizer.recognise(features)
        self.recognition = rec
        profile = self.ctx.profile
        d_m = rec.diameter_mm / 1e3
        length = d_m if rec.shape == "sphere" else (self.cylinder_length_m or profile.L_h_m)
        obj = ObjectSpec(
            id=f"glove-{rec.shape}-{rec.diameter_mm:.0f}mm",
            shape=rec.shape,  # type: ignore[arg-type]
            length_m=length,
            diameter_m=d_m,
            role="custom",
            description=f"recognised by the glove ({rec.shape}, {rec.diameter_mm:.1f} mm)",
        )
        self.object = obj
        self._requested = True
        try:
            check_graspable(profile, obj, self.height_in)
        except HandctlError as exc:
            return [Say(f"recognised a {rec.shape} of {rec.diameter_mm:.0f} mm: {exc}"), Quit()]
        self.ctx.emit("recognised", rec.to_json())
        return [
            Say(
                f"recognised a {rec.shape} of {rec.diameter_mm:.0f} mm diameter",
                rec.to_json(),
            ),
            GraspRequest(obj, self.height_in, controller=self.controller, source="glove"),
        ]
