"""Sphere or cylinder, and how big: the source's classifiers and diameter regressor on
scikit-learn.

As the source (its section 2.4 and Tables 2.2, 2.3): a support vector machine (RBF kernel,
scikit-learn's default C and gamma: a linear kernel fits these readings at about 80 %, and C
and gamma chosen by leave-one-wearer-out cross-validation did no better, see docs/glove.md),
k-nearest neighbours by Euclidean distance
(the closest neighbour, and majority votes of 3, 5 and 7), and a neural network classifier;
then, for the class recognised, a network with one sigmoid hidden unit regressing the
diameter (the source's 1 hidden node, 6000 iterations). Every model sees standardised
features (bend fractions of a calibrated glove, or raw volts), so no strip dominates by its
voltage range. Diameters in millimetres; accuracies in percent.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from handctl.errors import HandctlError
from handctl_glove.data import SHAPES, GloveSamples

KNN_VOTES: dict[str, int] = {"closest": 1, "mv3": 3, "mv5": 5, "mv7": 7}


def _pipeline(model: Any) -> Any:
    from sklearn.pipeline import make_pipeline
    from sklearn.preprocessing import StandardScaler

    return make_pipeline(StandardScaler(), model)


def make_classifiers(seed: int = 0) -> dict[str, Any]:
    """Unfitted classifiers by name: svm, knn-closest, knn-mv3/5/7, mlp."""
    from sklearn.neighbors import KNeighborsClassifier
    from sklearn.neural_network import MLPClassifier
    from sklearn.svm import SVC

    out: dict[str, Any] = {"svm": _pipeline(SVC(kernel="rbf", C=1.0, gamma="scale"))}
    for name, k in KNN_VOTES.items():
        out[f"knn-{name}"] = _pipeline(KNeighborsClassifier(n_neighbors=k))
    out["mlp"] = _pipeline(
        MLPClassifier(
            hidden_layer_sizes=(5,),
            activation="logistic",
            solver="lbfgs",
            max_iter=6000,
            random_state=seed,
        )
    )
    return out


def make_regressor(seed: int = 0) -> Any:
    """The source's diameter network: 1 sigmoid hidden unit, 6000 iterations, scaled target."""
    from sklearn.compose import TransformedTargetRegressor
    from sklearn.neural_network import MLPRegressor
    from sklearn.preprocessing import StandardScaler

    net = _pipeline(
        MLPRegressor(
            hidden_layer_sizes=(1,),
            activation="logistic",
            solver="lbfgs",
            max_iter=6000,
            random_state=seed,
        )
    )
    return TransformedTargetRegressor(regressor=net, transformer=StandardScaler())


@dataclass
class Recognition:
    """What the glove says the wearer holds: ``shape``, ``diameter_mm``, and the SVM's
    signed distance from its boundary (``margin``; sign: positive sphere)."""

    shape: str
    diameter_mm: float
    margin: float

    def to_json(self) -> dict[str, Any]:
        return {
            "shape": self.shape,
            "diameter_mm": round(self.diameter_mm, 1),
            "svm_margin": round(self.margin, 3),
        }


@dataclass
class GloveRecognizer:
    """Trained classifiers and per-shape diameter regressors over glove features."""

    calibrated: bool
    classifiers: dict[str, Any]
    regressors: dict[str, Any]
    trained_on: int = 0
    fit_s: dict[str, float] = field(default_factory=dict)

    @classmethod
    def fit(cls, train: GloveSamples, seed: int = 0) -> GloveRecognizer:
        """Fit every model on the labelled grasp rows of ``train``."""
        rows = train.labelled_grasps()
        counts = {s: rows.shape.count(s) for s in SHAPES}
        if min(counts.values()) < 2:
            raise HandctlError(
                f"training needs labelled grasps of both shapes (at least 2 each); got "
                f"{counts['cylinder']} cylinder and {counts['sphere']} sphere rows"
            )
        if len(rows) < max(KNN_VOTES.values()):
            raise HandctlError(
                f"training needs at least {max(KNN_VOTES.values())} grasps for a 7-vote KNN; "
                f"got {len(rows)}"
            )
        with_cal = int(np.isfinite(rows.open_v).all(axis=1).sum())
        if 0 < with_cal < len(rows):
            # Else one uncalibrated row silently turns every grasp back into raw volts.
            raise HandctlError(
                f"{with_cal} of the {len(rows)} training grasps carry a calibration "
                f"(open_* and closed_* columns) and {len(rows) - with_cal} lack one; record "
                "them all with --calibration, or clear those columns to train on raw volts"
            )
        x, y = rows.features(), rows.labels()
        fit_s: dict[str, float] = {}
        classifiers = make_classifiers(seed)
        for name, model in classifiers.items():
            t0 = time.perf_counter()
            model.fit(x, y)
            fit_s[name] = time.perf_counter() - t0
        regressors = {}
        for k, shape in enumerate(SHAPES):
            sel = (y == k) & np.isfinite(rows.diameter_mm)
            if sel.sum() >= 3:
                regressors[shape] = make_regressor(seed).fit(x[sel], rows.diameter_mm[sel])
        return cls(rows.calibrated, classifiers, regressors, len(rows), fit_s)

    def features(self, samples: GloveSamples) -> np.ndarray:
        if self.calibrated and not samples.calibrated:
            raise HandctlError(
                "the classifiers were trained on calibrated readings; calibrate this glove "
                "first (handctl glove calibrate) and pass --calibration"
            )
        return samples.features(self.calibrated)

    def predict(self, name: str, samples: GloveSamples) -> np.ndarray:
        return self.classifiers[name].predict(self.features(samples))

    def diameters(self, samples: GloveSamples, shapes: np.ndarray) -> np.ndarray:
        """Diameter (mm) per row by the regressor of the shape given for it (0/1)."""
        x = self.features(samples)
        out = np.full(len(samples), np.nan)
        for k, shape in enumerate(SHAPES):
            sel = shapes == k
            if sel.any() and shape in self.regressors:
                out[sel] = self.regressors[shape].predict(x[sel])
        return out

    def recognise(self, features_row: np.ndarray) -> Recognition:
        """Shape (SVM, the source's choice) then diameter for one row of features."""
        x = np.asarray(features_row, dtype=float).reshape(1, -1)
        svm = self.classifiers["svm"]
        k = int(svm.predict(x)[0])
        margin = float(svm.decision_function(x)[0])
        shape = SHAPES[k]
        if shape not in self.regressors:
            raise HandctlError(f"no diameter regressor for {shape}s: the training data lacks sizes")
        diameter = float(self.regressors[shape].predict(x)[0])
        return Recognition(shape, diameter, margin)


MIN_DIAMETERS = 3
"""Different training diameters of a shape its diameter error is reported for."""


def training_diameters(train: GloveSamples) -> dict[str, list[float]]:
    """The different ``diameter_mm`` values (mm, to 0.01 mm, ascending) of the labelled
    grasps of each shape in ``train``: how many sizes a shape's regressor learns from."""
    rows = train.labelled_grasps()
    return {
        shape: sorted(
            {
                round(float(d), 2)
                for d, s in zip(rows.diameter_mm, rows.shape, strict=True)
                if s == shape and np.isfinite(d)
            }
        )
        for shape in SHAPES
    }


def _sized_shapes(
    recognizer: GloveRecognizer, train: GloveSamples, tests: dict[str, GloveSamples]
) -> tuple[list[str], str | None]:
    """The shapes whose diameter error means something (a regressor, learnt from at least
    :data:`MIN_DIAMETERS` different sizes), and a sentence on what the error leaves out."""
    sizes = training_diameters(train)
    sized = [sh for sh in SHAPES if sh in recognizer.regressors and len(sizes[sh]) >= MIN_DIAMETERS]
    parts = []
    unsized = [sh for sh in SHAPES if sh not in sized]
    if unsized:
        given = " and ".join(
            f"{len(sizes[sh])} different diameter_mm values for the training {sh} grasps"
            + (f" ({', '.join(f'{d:g}' for d in sizes[sh])} mm)" if sizes[sh] else "")
            for sh in unsized
        )
        left = (
            "is not computed (null)"
            if not sized
            else f"covers only the grasps recognised as {sized[0]}s"
        )
        parts.append(
            f"the diameter error {left}: there are {given}, and sizing a shape needs at "
            f"least {MIN_DIAMETERS}"
        )
    unlabelled = sum(int((~np.isfinite(t.diameter_mm)).sum()) for t in tests.values())
    if unlabelled:
        parts.append(f"{unlabelled} test grasps have no diameter_mm and are not in it")
    return sized, ("; ".join(parts) or None)


def accuracy_pct(predicted: np.ndarray, truth: np.ndarray) -> float:
    return float(100.0 * np.mean(predicted == truth)) if len(truth) else float("nan")


def evaluate(
    samples: GloveSamples,
    *,
    seed: int = 0,
    progress: Callable[[float], None] | None = None,
    plot: Path | None = None,
) -> dict[str, Any]:
    """Train on the ``train`` rows, score every other set: the ``evaluate --json`` document.

    Accuracies are percent per test set in set order; ``diameter_error_pct`` is the mean
    absolute diameter error relative to the true diameter, per test set, with the shape the
    SVM recognised (as the system runs), over the grasps recognised as a shape whose
    training grasps give at least :data:`MIN_DIAMETERS` different diameters and that carry
    a ``diameter_mm`` (NaN for a set with none); ``diameter_error_note`` says what was left
    out and why (None when nothing was). ``plot`` writes a PNG of the readings and scores
    (see :func:`handctl_glove.plots.write_evaluation_plot`).
    """
    sets = samples.split()
    if "train" not in sets:
        raise HandctlError(
            f"the data has no rows with set 'train' (sets: {', '.join(sets)}); mark the "
            "training rows set=train"
        )
    tests = {n: s for n, s in sets.items() if n != "train"}
    tests = {n: s.labelled_grasps() for n, s in tests.items()}
    tests = {n: s for n, s in tests.items() if len(s)}
    if not tests:
        raise HandctlError(
            "the data has no labelled test rows: give rows a set other than 'train' "
            "(e.g. test1) with shape and diameter_mm"
        )
    recognizer = GloveRecognizer.fit(sets["train"], seed=seed)
    for name, part in tests.items():
        if recognizer.calibrated and not part.calibrated:
            lacking = int((~np.isfinite(part.open_v).all(axis=1)).sum())
            raise HandctlError(
                f"test set {name!r}: {lacking} of its {len(part)} grasps lack the calibration "
                "(open_* and closed_* columns) the training grasps have; their bend cannot "
                "be computed"
            )
    if progress:
        progress(0.5)
    sized, note = _sized_shapes(recognizer, sets["train"], tests)
    names = list(tests)
    acc: dict[str, list[float]] = {name: [] for name in recognizer.classifiers}
    diam_err: list[float] = []
    predict_s: dict[str, float] = dict.fromkeys(recognizer.classifiers, 0.0)
    for i, name in enumerate(names):
        part = tests[name]
        y = part.labels()
        for cname in recognizer.classifiers:
            t0 = time.perf_counter()
            pred = recognizer.predict(cname, part)
            predict_s[cname] += time.perf_counter() - t0
            acc[cname].append(round(accuracy_pct(pred, y), 1))
        by_svm = recognizer.predict("svm", part)
        # Only shapes sized from enough training diameters: one or two sizes teach the
        # regressor a constant or a line, whose "error" says nothing of the glove.
        by_svm_sized = np.where(np.isin(by_svm, [SHAPES.index(sh) for sh in sized]), by_svm, -1)
        d = recognizer.diameters(part, by_svm_sized)
        ok = np.isfinite(d) & np.isfinite(part.diameter_mm)
        err = np.abs(d[ok] - part.diameter_mm[ok]) / part.diameter_mm[ok]
        diam_err.append(round(float(100.0 * err.mean()), 1) if ok.any() else float("nan"))
        if progress:
            progress(0.5 + 0.5 * (i + 1) / len(names))
    result = {
        "features": "bend" if recognizer.calibrated else "volts",
        "accuracy_unit": "percent",
        "train": {"n": recognizer.trained_on},
        "sets": [
            {
                "name": n,
                "n": len(tests[n]),
                "spheres": tests[n].shape.count("sphere"),
                "cylinders": tests[n].shape.count("cylinder"),
            }
            for n in names
        ],
        "svm": {"accuracy": acc["svm"]},
        "knn": {name: acc[f"knn-{name}"] for name in KNN_VOTES},
        "mlp": {"accuracy": acc["mlp"]},
        "diameter_error_pct": diam_err,
        "diameter_error_note": note,
    }
    if plot is not None:
        from handctl_glove.plots import write_evaluation_plot

        write_evaluation_plot(plot, recognizer, sets["train"], tests, result)
    return result
