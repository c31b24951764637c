"""A trained grasp network as data: weights, scaling and what it was trained on.

:class:`GraspModel` is torch-free (numpy weights): the predictor runs it with numpy, and
:mod:`handctl.learn.network` writes and reads it as a ``torch.save`` file whose content is
only plain tensors, dicts, lists, strings and numbers (loadable with
``torch.load(..., weights_only=True)``). Models are named as in the source work:
``H2-CySp-13-5000`` (hand, kind, hidden nodes, iterations).

Two networks live in one model, both three-layer perceptrons with a tanh hidden layer and
scaled inputs: the *regression* (linear outputs: one angle per motor, the source's
network) and the *activation head* (logistic outputs: whether each closing motor's finger
touches the object). See docs/network.md.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from handctl.errors import HandctlError

if TYPE_CHECKING:
    from handctl.profile import HandProfile

FORMAT = "handctl-grasp-network"
FORMAT_VERSION = 1

REGRESSION_KEYS = ("W1", "b1", "W2", "b2")
ACTIVATION_KEYS = ("aW1", "ab1", "aW2", "ab2")


class ModelError(HandctlError):
    """A model file is unreadable, not a handctl model, or does not fit the hand."""


@dataclass(frozen=True)
class Scaling:
    """Min-max scaling of inputs and outputs to [-1, 1], fitted on the training set.

    ``x_min``/``x_max`` per input (the kind's units), ``y_min``/``y_max`` per motor (deg).
    A column that does not vary in the training set gets a unit span, so it scales to a
    constant instead of dividing by zero.
    """

    x_min: tuple[float, ...]
    x_max: tuple[float, ...]
    y_min: tuple[float, ...]
    y_max: tuple[float, ...]

    @classmethod
    def fit(cls, x: np.ndarray, y: np.ndarray) -> Scaling:
        return cls(
            tuple(float(v) for v in x.min(axis=0)),
            tuple(float(v) for v in x.max(axis=0)),
            tuple(float(v) for v in y.min(axis=0)),
            tuple(float(v) for v in y.max(axis=0)),
        )

    @staticmethod
    def _half_span(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        half = (hi - lo) / 2.0
        return np.where(half > 1e-12, half, 1.0)

    def x_affine(self) -> tuple[np.ndarray, np.ndarray]:
        """(scale, offset) with scaled = x * scale + offset."""
        lo, hi = np.asarray(self.x_min), np.asarray(self.x_max)
        half = self._half_span(lo, hi)
        return 1.0 / half, -(lo + hi) / 2.0 / half

    def y_affine(self) -> tuple[np.ndarray, np.ndarray]:
        """(scale, offset) with degrees = scaled * scale + offset."""
        lo, hi = np.asarray(self.y_min), np.asarray(self.y_max)
        return self._half_span(lo, hi), (lo + hi) / 2.0

    def scale_x(self, x: np.ndarray) -> np.ndarray:
        s, o = self.x_affine()
        return np.asarray(x, np.float64) * s + o

    def scale_y(self, y: np.ndarray) -> np.ndarray:
        s, o = self.y_affine()
        return (np.asarray(y, np.float64) - o) / s

    def unscale_y(self, y_scaled: np.ndarray) -> np.ndarray:
        s, o = self.y_affine()
        return np.asarray(y_scaled, np.float64) * s + o

    def to_json(self) -> dict[str, list[float]]:
        return {
            "x_min": list(self.x_min),
            "x_max": list(self.x_max),
            "y_min": list(self.y_min),
            "y_max": list(self.y_max),
        }

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> Scaling:
        return cls(
            tuple(float(v) for v in data["x_min"]),
            tuple(float(v) for v in data["x_max"]),
            tuple(float(v) for v in data["y_min"]),
            tuple(float(v) for v in data["y_max"]),
        )


def model_name(hand: str, kind: str, hidden: int, iterations: int) -> str:
    """The source's naming: ``H2-CySp-13-5000``."""
    return f"{hand}-{kind}-{hidden}-{iterations}"


def mlp_forward(weights: dict[str, np.ndarray], x_scaled: np.ndarray, prefix: str = "") -> Any:
    """tanh(x W1 + b1) W2 + b2 for ``x_scaled`` [n, in] (numpy, float64)."""
    h = np.tanh(x_scaled @ weights[prefix + "W1"] + weights[prefix + "b1"])
    return h @ weights[prefix + "W2"] + weights[prefix + "b2"]


@dataclass(frozen=True)
class GraspModel:
    """One trained grasp network with its metadata (see the module docstring).

    Weights: ``W1`` [3, hidden], ``b1`` [hidden], ``W2`` [hidden, n_motors], ``b2``
    [n_motors] map scaled inputs to scaled angles; ``aW1`` [3, activation_hidden], ``ab1``,
    ``aW2`` [activation_hidden, n_closing], ``ab2`` map scaled inputs to the activation
    logits of ``activation_motors`` (a motor is active when its logit is above 0).
    """

    hand: str
    profile_digest: str
    kind: str
    hidden: int
    iterations: int
    optimizer: str
    learning_rate: float
    seed: int
    inputs: tuple[str, ...]
    motors: tuple[str, ...]
    scaling: Scaling
    weights: dict[str, np.ndarray]
    activation_motors: tuple[str, ...]
    activation_hidden: int
    activation_iterations: int
    activation_optimizer: str
    training_sha256: str
    n_train: int
    train_objects: tuple[str, ...]
    metrics: dict[str, Any] = field(default_factory=dict)
    handctl_version: str = ""
    created_at: str = ""
    format_version: int = FORMAT_VERSION

    @property
    def name(self) -> str:
        return model_name(self.hand, self.kind, self.hidden, self.iterations)

    # -- inference (numpy; the predictor has a faster single-row path) --------------------
    def predict_angles(self, x: np.ndarray) -> np.ndarray:
        """Raw regression angles (deg, [n, n_motors]) for unscaled inputs ``x`` [n, 3]."""
        xs = self.scaling.scale_x(np.atleast_2d(x))
        return self.scaling.unscale_y(mlp_forward(self.weights, xs))

    def activation_logits(self, x: np.ndarray) -> np.ndarray:
        """Activation logits ([n, n_closing]) for unscaled inputs ``x`` [n, 3]."""
        xs = self.scaling.scale_x(np.atleast_2d(x))
        return mlp_forward(self.weights, xs, prefix="a")

    # -- checks ------------------------------------------------------------------------
    def check_profile(
        self, profile: HandProfile, *, source: str | None = None, hand_key: str | None = None
    ) -> None:
        """Refuse a hand this model was not trained for (name, digest or motors differ).

        ``source`` is how the message names the model (callers add its file); by default
        ``model <name>``. It is the whole label: the name is not added again after it.
        ``hand_key`` names where the hand was chosen when it was not the ``--hand`` option
        (a batch plan's key ``plan.hand``), so the message points at what to change.
        """
        label = source or f"model {self.name}"
        if profile.name != self.hand:
            from handctl.profile import builtin_profiles

            # A hand from a profile file is given by its path; only built-ins go by name.
            builtin = self.hand in builtin_profiles()
            if hand_key is not None:
                # A plan file chose the hand: a batch run has no --hand (it said "use
                # --hand H1"), the key is what to change.
                theirs = f'"{self.hand}"' if builtin else f"the path of hand {self.hand}'s file"
                raise ModelError(
                    f"{label} was trained for hand {self.hand}, but {hand_key} is "
                    f"{profile.name}; allowed: a model trained for {profile.name} (handctl "
                    f"train --hand {profile.name}), or {hand_key} = {theirs}"
                )
            theirs = self.hand if builtin else f"with the profile file of hand {self.hand!r}"
            raise ModelError(
                f"{label} was trained for hand {self.hand}, not {profile.name}; "
                f"use --hand {theirs} or train a model for {profile.name}"
            )
        if list(self.motors) != profile.motor_names:
            raise ModelError(
                f"{label} drives motors {', '.join(self.motors)}, but profile "
                f"{profile.name} has {', '.join(profile.motor_names)}; retrain for this profile"
            )
        # A model of a physical hand's grasps holds the hardware digest (simulator-only
        # settings left out); any other the full one.
        if self.profile_digest not in (profile.digest, profile.hardware_digest):
            raise ModelError(
                f"{label} was trained for another version of profile "
                f"{profile.name} (digest {self.profile_digest[:12]}, this profile "
                f"{profile.digest[:12]}); retrain it with `handctl train --hand {profile.name}`"
            )

    # -- serialisation (plain data; network.py turns arrays into tensors) -----------------
    def to_state(self) -> dict[str, Any]:
        """The model as plain data: ``meta`` (JSON-like) and ``weights`` (numpy arrays)."""
        meta = {
            "name": self.name,
            "hand": self.hand,
            "profile_digest": self.profile_digest,
            "kind": self.kind,
            "hidden": self.hidden,
            "iterations": self.iterations,
            "optimizer": self.optimizer,
            "learning_rate": self.learning_rate,
            "seed": self.seed,
            "inputs": list(self.inputs),
            "motors": list(self.motors),
            "scaling": self.scaling.to_json(),
            "activation_motors": list(self.activation_motors),
            "activation_hidden": self.activation_hidden,
            "activation_iterations": self.activation_iterations,
            "activation_optimizer": self.activation_optimizer,
            "training_sha256": self.training_sha256,
            "n_train": self.n_train,
            "train_objects": list(self.train_objects),
            "metrics": self.metrics,
            "handctl_version": self.handctl_version,
            "created_at": self.created_at,
        }
        return {
            "format": FORMAT,
            "format_version": self.format_version,
            "meta": meta,
            "weights": dict(self.weights),
        }

    @classmethod
    def from_state(cls, state: Any, *, source: str) -> GraspModel:
        """Rebuild a model from :meth:`to_state` data (weights as numpy arrays), checking
        every field; anything missing or malformed raises ModelError naming ``source``."""
        if not isinstance(state, dict) or state.get("format") != FORMAT:
            raise ModelError(f"{source} is not a handctl grasp network file")
        version = state.get("format_version")
        if version != FORMAT_VERSION:
            raise ModelError(
                f"{source} has model format version {version!r}; this handctl reads version "
                f"{FORMAT_VERSION} (retrain the model)"
            )
        damaged = f"{source} is a damaged handctl model"
        meta, weights = state.get("meta"), state.get("weights")
        for name, table in (("meta", meta), ("weights", weights)):
            if not isinstance(table, dict):
                got = "no field" if table is None else "not a table: field"
                raise ModelError(f"{damaged} ({got} {name!r})")
        assert isinstance(meta, dict) and isinstance(weights, dict)  # for mypy

        def read(name: str, convert: Callable[[Any], Any], table: dict[str, Any] = meta) -> Any:
            """``table[name]`` converted; a missing or malformed one is named in the error
            (it said 'bad field invalid literal for int()', naming no field)."""
            where = name if table is meta else f"weights.{name}"
            if name not in table:
                raise ModelError(f"{damaged} (no field {where!r})")
            try:
                return convert(table[name])
            except KeyError as exc:  # inside the field: scaling without x_min
                raise ModelError(f"{damaged} (field {where!r} has no {exc})") from None
            except (TypeError, ValueError, AttributeError) as exc:
                raise ModelError(f"{damaged} (field {where!r}: {exc})") from None

        def names(value: Any) -> tuple[str, ...]:
            if not isinstance(value, list | tuple):
                raise TypeError(f"{type(value).__name__}, not a list of names")
            return tuple(str(v) for v in value)

        def optional(name: str, convert: Callable[[Any], Any], default: Any) -> Any:
            return read(name, convert) if name in meta else default

        model = cls(
            hand=read("hand", str),
            profile_digest=read("profile_digest", str),
            kind=read("kind", str),
            hidden=read("hidden", int),
            iterations=read("iterations", int),
            optimizer=read("optimizer", str),
            learning_rate=read("learning_rate", float),
            seed=read("seed", int),
            inputs=read("inputs", names),
            motors=read("motors", names),
            scaling=read("scaling", Scaling.from_json),
            weights={k: read(k, _real_array, weights) for k in _ALL_KEYS},
            activation_motors=read("activation_motors", names),
            activation_hidden=read("activation_hidden", int),
            activation_iterations=read("activation_iterations", int),
            activation_optimizer=read("activation_optimizer", str),
            training_sha256=read("training_sha256", str),
            n_train=read("n_train", int),
            train_objects=read("train_objects", names),
            metrics=optional("metrics", lambda v: dict(v or {}), {}),
            handctl_version=optional("handctl_version", str, ""),
            created_at=optional("created_at", str, ""),
        )
        model._check_shapes(source)
        return model

    def _check_shapes(self, source: str) -> None:
        from handctl.learn.features import INPUT_NAMES, KINDS, N_INPUTS

        n_in, h, m = N_INPUTS, self.hidden, len(self.motors)
        ha, ma = self.activation_hidden, len(self.activation_motors)
        want = {
            "W1": (n_in, h),
            "b1": (h,),
            "W2": (h, m),
            "b2": (m,),
            "aW1": (n_in, ha),
            "ab1": (ha,),
            "aW2": (ha, ma),
            "ab2": (ma,),
        }
        problems = [
            f"{k} is {self.weights[k].shape}, expected {shape}"
            for k, shape in want.items()
            if self.weights[k].shape != shape
        ]
        if self.kind not in KINDS:
            problems.append(f"kind {self.kind!r}")
        elif self.inputs != INPUT_NAMES[self.kind]:
            # The predictor builds the kind's inputs; names that differ mean the weights were
            # fitted to other inputs (and, of another count, broke the report afterwards).
            problems.append(
                f"inputs {', '.join(self.inputs)}, but a {self.kind} network takes "
                f"{', '.join(INPUT_NAMES[self.kind])}"
            )
        if not set(self.activation_motors) <= set(self.motors):
            problems.append("activation motors outside the motors")
        scaled = (self.scaling.x_min, self.scaling.x_max, self.scaling.y_min, self.scaling.y_max)
        if [len(v) for v in scaled] != [n_in, n_in, m, m]:
            problems.append("scaling does not match inputs and motors")
        elif any(
            lo > hi
            for los, his in ((scaled[0], scaled[1]), (scaled[2], scaled[3]))
            for lo, hi in zip(los, his, strict=True)
        ):
            # Scaling.fit gives min <= max; the other way round, a negative span was taken
            # as a constant column's unit span (angles off by the whole scale) and every
            # object warned as outside training ('L_r 2.17 not in 99..0.501').
            problems.append("scaling minima above maxima")
        bad_values = [k for k, w in self.weights.items() if not np.isfinite(w).all()]
        if not all(math.isfinite(v) for part in scaled for v in part):
            bad_values.append("scaling")
        if bad_values:
            problems.append(f"non-finite values in {', '.join(bad_values)}")
        if problems:
            raise ModelError(f"{source} is a damaged handctl model: {'; '.join(problems)}")


_ALL_KEYS = REGRESSION_KEYS + ACTIVATION_KEYS


def _real_array(value: Any) -> np.ndarray:
    """``value`` as a float64 array; complex numbers are refused (numpy's cast dropped the
    imaginary part with only a warning, and the model loaded)."""
    arr = np.asarray(value)
    if np.iscomplexobj(arr):
        raise TypeError("complex numbers, not real ones")
    return np.asarray(arr, np.float64)
