"""Stage-1 targets from a trained grasp network: the predictor the grasp command calls.

:meth:`Predictor.load` reads a model file (this imports torch once, to read it) and checks it
belongs to the hand's profile; :meth:`Predictor.predict` then runs in numpy only, with the
input and output scaling folded into the weights and the regression and the activation head
evaluated as one pair of matrix products, so one prediction costs microseconds (the source
needed about 3 s).

A prediction is an angle per motor (servo degrees, clamped to the motor's limits) and the
motors expected to touch the object. With the default ``activation="head"``, a closing motor
whose activation logit is not positive is set to its open angle (``rest_deg``), so stage 2 of
the event-based controller never closes a finger the network does not expect to touch.
``activation="margin"`` gives plain regression instead: every angle as predicted, a closing
motor active when its angle is ``ACTIVE_MARGIN_DEG`` past its open angle (the comparison in
docs/network.md).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from handctl.control.plan import ACTIVE_MARGIN_DEG
from handctl.errors import HandctlError
from handctl.learn.features import KIND_SHAPES, accepts, input_row
from handctl.objects import check_graspable

if TYPE_CHECKING:
    from handctl.learn.model import GraspModel
    from handctl.objects import ObjectSpec
    from handctl.profile import HandProfile

Activation = Literal["head", "margin"]
ACTIVATIONS: tuple[str, ...] = ("head", "margin")


@dataclass(frozen=True)
class Prediction:
    """Targets for one grasp: ``angles`` in servo degrees for every motor of the hand, in
    profile order; ``active`` the motors expected to touch the object (profile order);
    ``source`` the model name (e.g. ``H2-CySp-13-5000``)."""

    angles: dict[str, float]
    active: list[str]
    source: str
    inputs: tuple[float, ...] = field(default=(), compare=False)
    """The network inputs used (the kind's units), for reports."""

    def to_json(self) -> dict[str, Any]:
        return {
            "motors": {k: round(v, 2) for k, v in self.angles.items()},
            "active": list(self.active),
            "source": self.source,
        }


class Predictor:
    """A loaded grasp network bound to one hand profile (see the module docstring)."""

    def __init__(
        self, model: GraspModel, profile: HandProfile, *, activation: Activation = "head"
    ) -> None:
        if activation not in ACTIVATIONS:
            raise HandctlError(
                f"unknown activation {activation!r}; allowed: {', '.join(ACTIVATIONS)}"
            )
        model.check_profile(profile)
        self.model = model
        self.profile = profile
        self.activation = activation
        self.name = model.name
        self.kind = model.kind
        self._motors = list(model.motors)
        motors = [profile.motor(m) for m in self._motors]
        self._lo = np.array([m.min_deg for m in motors])
        self._hi = np.array([m.max_deg for m in motors])
        self._rest = np.array([m.rest_deg for m in motors])
        self._rest_list = self._rest.tolist()
        self._closing = np.array([m in model.activation_motors for m in self._motors])
        self._closing_idx = [self._motors.index(m) for m in model.activation_motors]
        self._fold(model)

    def _fold(self, model: GraspModel) -> None:
        """Fold the scalings into one hidden layer and one block-diagonal output layer."""
        w = model.weights
        xs, xo = model.scaling.x_affine()
        ys, yo = model.scaling.y_affine()
        # x_scaled = x * xs + xo, so x_scaled @ W1 + b1 = x @ (xs[:, None] W1) + (xo @ W1 + b1)
        w1 = np.concatenate([w["W1"], w["aW1"]], axis=1)
        b1 = np.concatenate([w["b1"], w["ab1"]])
        self._w1 = np.ascontiguousarray(xs[:, None] * w1)
        self._b1 = xo @ w1 + b1
        h, ha = w["W1"].shape[1], w["aW1"].shape[1]
        m, ma = w["W2"].shape[1], w["aW2"].shape[1]
        w2 = np.zeros((h + ha, m + ma))
        w2[:h, :m] = w["W2"] * ys  # degrees = y_scaled * ys + yo
        w2[h:, m:] = w["aW2"]
        self._w2 = w2
        self._b2 = np.concatenate([w["b2"] * ys + yo, w["ab2"]])
        self._m = m

    @classmethod
    def load(
        cls, path: str | Path, profile: HandProfile, *, activation: Activation = "head"
    ) -> Predictor:
        """Read a model file for ``profile``: a missing, corrupt or foreign file, or a model
        of another hand or profile version, raises HandctlError (one line)."""
        from handctl.learn.network import load_model  # torch: only to read the file

        return cls(load_model(path, profile), profile, activation=activation)

    # -- inputs --------------------------------------------------------------------------
    def inputs(self, obj: ObjectSpec, height_in: float) -> tuple[float, float, float]:
        """The network inputs for ``obj`` at ``height_in`` (inches), after refusing an object
        the hand cannot take or the network's kind is not for."""
        if not accepts(self.kind, obj.shape):
            shapes = " or ".join(KIND_SHAPES[self.kind] or ())
            raise HandctlError(
                f"model {self.name} is a {self.kind} network for {shapes}s; object {obj.id} "
                f"is a {obj.shape} (use a CySp model for any shape)"
            )
        check_graspable(self.profile, obj, height_in)
        return input_row(self.kind, obj.length_m, obj.diameter_m, height_in, self.profile)

    def outside_training(self, x: Sequence[float]) -> dict[str, tuple[float, float]]:
        """The inputs of row ``x`` outside the range the model was trained on, each with that
        range (the kind's units): there the network extrapolates, and its tanh units
        saturate, so the angles are a guess however confident they look. Empty inside."""
        sc = self.model.scaling
        out = {}
        for name, v, lo, hi in zip(self.model.inputs, x, sc.x_min, sc.x_max, strict=True):
            # The inputs of a training object itself: the store rounds lengths to 1e-9 m
            # (store.LENGTH_DIGITS), so an object given at its own sizes differs from its
            # training rows by up to 5e-9 of L_r or G_r (a 1e-9 slack called the thinnest
            # training object 'D_o_in 0.988 not in 0.988..3.5'). 1e-6 is still a fraction
            # of a micrometre.
            slack = 1e-6 * max(1.0, abs(lo), abs(hi))
            if v < lo - slack or v > hi + slack:
                out[name] = (lo, hi)
        return out

    def extrapolation_note(self, prediction: Prediction, what: str) -> str | None:
        """One line when ``prediction``'s inputs lie outside the training range (``what``
        names the grasp: ``C22 at 2.5 in``), else None: what every command warns with."""
        outside = self.outside_training(prediction.inputs)
        if not outside:
            return None
        return (
            f"{what} lies outside the inputs {prediction.source} was trained on, where it "
            "extrapolates: " + describe_outside(prediction.inputs, outside, self.model.inputs)
        )

    def for_modality(
        self, warn: Callable[[str], None] | None = None
    ) -> Callable[[ObjectSpec, float], tuple[dict[str, float], list[str] | None]]:
        """A :class:`~handctl.modality.ModalityContext` ``predict`` function (the angles and
        active motors for an object at a height, inches), calling ``warn`` with
        :meth:`extrapolation_note`'s line when the object lies outside the training range,
        as ``handctl grasp --model`` warns (a session's grasps were not warned of)."""

        def predict(obj: ObjectSpec, height_in: float) -> tuple[dict[str, float], list[str] | None]:
            p = self.predict(obj, height_in)
            note = self.extrapolation_note(p, f"{obj.id} at {height_in:g} in")
            if note is not None and warn is not None:
                warn(note)
            return dict(p.angles), list(p.active) if p.active is not None else None

        return predict

    # -- prediction ----------------------------------------------------------------------
    def predict(self, obj: ObjectSpec, height_in: float) -> Prediction:
        """Targets for ``obj`` at ``height_in`` (inches below the index metacarpal)."""
        x = self.inputs(obj, height_in)
        return self.predict_inputs(x)

    def predict_inputs(self, x: Sequence[float]) -> Prediction:
        """Targets for one row of network inputs (no graspability check)."""
        out = np.tanh(np.asarray(x, dtype=np.float64) @ self._w1 + self._b1) @ self._w2
        out += self._b2
        m = self._m
        angles = np.minimum(np.maximum(out[:m], self._lo), self._hi).tolist()
        names = self._motors
        if self.activation == "head":
            logits = out[m:].tolist()
            active = []
            rest = self._rest_list
            for j, i in enumerate(self._closing_idx):
                if logits[j] > 0.0:
                    active.append(i)
                else:
                    angles[i] = rest[i]
            active.sort()
            active_names = [names[i] for i in active]
        else:
            rest = self._rest_list
            active_names = [
                names[i] for i in self._closing_idx if angles[i] - rest[i] >= ACTIVE_MARGIN_DEG
            ]
            active_names.sort(key=names.index)
        return Prediction(dict(zip(names, angles, strict=True)), active_names, self.name, tuple(x))

    def predict_many(self, rows: Iterable[tuple[ObjectSpec, float]]) -> list[Prediction]:
        """:meth:`predict` for many (object, height_in) rows, as one batched evaluation.
        Every row is checked before any is predicted."""
        xs = [self.inputs(obj, h) for obj, h in rows]
        if not xs:
            return []
        arr = np.asarray(xs, dtype=np.float64)
        out = np.tanh(arr @ self._w1 + self._b1) @ self._w2 + self._b2
        m = self._m
        angles = np.clip(out[:, :m], self._lo, self._hi)
        if self.activation == "head":
            active = np.zeros(angles.shape, bool)
            active[:, self._closing_idx] = out[:, m:] > 0.0
            angles = np.where(self._closing & ~active, self._rest, angles)
        else:
            active = (angles - self._rest >= ACTIVE_MARGIN_DEG) & self._closing
        names = self._motors
        return [
            Prediction(
                dict(zip(names, row.tolist(), strict=True)),
                [n for n, a in zip(names, act, strict=True) if a],
                self.name,
                tuple(x),
            )
            for row, act, x in zip(angles, active, xs, strict=True)
        ]

    def __repr__(self) -> str:
        return f"Predictor({self.name}, activation={self.activation!r})"


def describe_outside(
    x: tuple[float, ...], outside: dict[str, tuple[float, float]], names: tuple[str, ...]
) -> str:
    """``L_r 3.73 not in 0.501..2.53, H_in 5.9 not in 1..3.5`` (the training ranges)."""
    value = dict(zip(names, x, strict=True))
    return ", ".join(
        f"{n} {value[n]:.3g} not in {lo:.3g}..{hi:.3g}" for n, (lo, hi) in outside.items()
    )


def check_activation(name: str) -> Activation:
    """``head`` or ``margin`` (case-insensitive), or HandctlError."""
    key = name.strip().lower()
    if key not in ACTIVATIONS:
        raise HandctlError(f"unknown activation {name!r}; allowed: {', '.join(ACTIVATIONS)}")
    return key  # type: ignore[return-value]


__all__ = ["ACTIVATIONS", "Prediction", "Predictor", "check_activation", "describe_outside"]
