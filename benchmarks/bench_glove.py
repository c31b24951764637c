"""Glove: sphere/cylinder accuracy per classifier and test set (the source's Tables 2.2 and
2.3), diameter error, and SVM vs KNN prediction time, on the simulated glove data set.

Each seed draws new wearers and grasps; sets are ten times the source's sizes (260, 130 and
320 test grasps). Accuracies are percent: the mean over seeds, and the lowest and highest
seed. Baselines from the same run: the SVM with C and gamma chosen by leave-one-wearer-out
cross-validation (tried, not kept), and the same seeds generated with no grasp-to-grasp
variation (``variation=0``: placement, palm gap and joint scatter off), which shows how much
of the error that variation causes. Then 40 draws of sets of the source's own sizes (26, 13
and 32 test grasps): how often the SVM reaches the source's 100 / 100 / 91 % by the luck of
a small set. Times are measured in this run: the
ratio is what compares across machines.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

SEEDS = (0, 1, 2, 3, 4)
SCALE = 10.0
SETS = ("test1", "test2", "test3")


def _predict_us(model: object, x: np.ndarray, repeats: int = 20) -> float:
    """Mean time to classify one grasp (us), predicting the whole set at once."""
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        model.predict(x)  # type: ignore[attr-defined]
        best = min(best, time.perf_counter() - t0)
    return 1e6 * best / len(x)


def _cv_svm_pct(data: object) -> tuple[list[float], str]:
    """The RBF SVM with C and gamma chosen by leave-one-wearer-out cross-validation on the
    training rows only (percent per test set, and the choice): the tuning tried and not
    kept (docs/glove.md)."""
    from sklearn.model_selection import GridSearchCV, LeaveOneGroupOut
    from sklearn.pipeline import make_pipeline
    from sklearn.preprocessing import StandardScaler
    from sklearn.svm import SVC

    parts = data.split()  # type: ignore[attr-defined]
    train = parts["train"]
    grid = {
        "svc__C": [0.1, 0.3, 1.0, 3.0, 10.0, 30.0, 100.0, 300.0, 1000.0],
        "svc__gamma": ["scale", 0.01, 0.03, 0.1, 0.3, 1.0, 3.0],
    }
    search = GridSearchCV(
        make_pipeline(StandardScaler(), SVC()), grid, cv=LeaveOneGroupOut(), n_jobs=1
    )
    search.fit(train.features(), train.labels(), groups=np.asarray(train.wearer))
    best = search.best_params_
    return [
        float(100.0 * np.mean(search.predict(parts[n].features()) == parts[n].labels()))
        for n in SETS
    ], f"C={best['svc__C']:g} gamma={best['svc__gamma']}"


def _source_sized(seeds: range) -> dict[str, object]:
    """The SVM on sets of the source's own sizes (26, 13, 32 test grasps, 80 training):
    per set, the share of draws at or above the source's figure, and the mean (percent)."""
    from handctl_glove.classify import evaluate
    from handctl_glove.cli import SOURCE_TABLES
    from handctl_glove.data import generate

    source = SOURCE_TABLES["svm"]
    acc = np.array([evaluate(generate(seed), seed=seed)["svm"]["accuracy"] for seed in seeds])
    return {
        "draws": len(seeds),
        "svm_mean_pct": [round(float(v), 1) for v in acc.mean(axis=0)],
        "share_at_or_above_source": [
            round(float(np.mean(acc[:, i] >= source[i] - 1e-9)), 2) for i in range(3)
        ],
        "all_three_at_or_above_source": round(
            float(np.mean((acc >= np.asarray(source) - 1e-9).all(axis=1))), 2
        ),
    }


def _new_wearers(seeds: range, grasps_per_object: int = 5) -> dict[str, object]:
    """What ``handctl glove grasp --simulate OBJ --seed S`` meets: its recogniser (trained on
    the default simulated data set of seed S) against that seed's simulated wearer, who is
    in no data set, holding every catalog sphere and cylinder ``grasps_per_object`` times.
    Per wearer, the share (percent) of spheres and of cylinders recognised as such; then the
    same wearers' accuracy (percent, both shapes) when the recogniser is trained on the
    simulated set plus 10 of the wearer's own grasps (``--data mine.csv --with-simulated``),
    and on those 10 alone (``--data mine.csv``)."""
    from handctl_glove.classify import GloveRecognizer
    from handctl_glove.data import (
        generate,
        grasp_objects,
        short_recording_objects,
        wearer_grasps,
        with_prior,
    )
    from handctl_glove.hand_model import GraspGeometry, sample_grasp
    from handctl_glove.sources import SimulatedGlove

    pool = [o for objs in grasp_objects().values() for o in objs]
    own_objects = short_recording_objects()
    spheres, cylinders, prior_only, combined, own_only = [], [], [], [], []
    for seed in seeds:
        data = generate(seed)
        rec = GloveRecognizer.fit(data.select([s != "" for s in data.shape]), seed=seed)
        glove = SimulatedGlove("open=1", seed=seed)
        cal = glove.calibration()
        rng = np.random.default_rng([seed, 11])
        # Their own recordings draw from a stream of their own, so the test grasps are the
        # same with or without them.
        own_rng = np.random.default_rng([seed, 13])
        own = wearer_grasps(glove.wearer, own_objects, own_rng, calibration=cal)
        both = GloveRecognizer.fit(with_prior(own, data), seed=seed)
        alone = GloveRecognizer.fit(own, seed=seed)
        hits: dict[str, list[bool]] = {"sphere": [], "cylinder": []}
        hits_both: list[bool] = []
        hits_alone: list[bool] = []
        for o in pool:
            geom = GraspGeometry(o.shape, o.diameter_m * 1e3, o.length_m * 1e3)
            for _ in range(grasps_per_object):
                bend = cal.bend(sample_grasp(glove.wearer, geom, rng))
                hits[o.shape].append(rec.recognise(bend).shape == o.shape)
                hits_both.append(both.recognise(bend).shape == o.shape)
                hits_alone.append(alone.recognise(bend).shape == o.shape)
        spheres.append(100.0 * float(np.mean(hits["sphere"])))
        cylinders.append(100.0 * float(np.mean(hits["cylinder"])))
        prior_only.append(100.0 * float(np.mean(hits["sphere"] + hits["cylinder"])))
        combined.append(100.0 * float(np.mean(hits_both)))
        own_only.append(100.0 * float(np.mean(hits_alone)))
    return {
        "wearers": len(seeds),
        "spheres_pct": [round(v, 1) for v in spheres],
        "cylinders_pct": [round(v, 1) for v in cylinders],
        "spheres_median_pct": round(float(np.median(spheres)), 1),
        "cylinders_median_pct": round(float(np.median(cylinders)), 1),
        "own_grasps": len(own_objects),
        "simulated_only_per_wearer_pct": [round(v, 1) for v in prior_only],
        "simulated_plus_own_per_wearer_pct": [round(v, 1) for v in combined],
        "simulated_only_pct": _stats([[v] for v in prior_only]),
        "simulated_plus_own_pct": _stats([[v] for v in combined]),
        "own_only_pct": _stats([[v] for v in own_only]),
    }


def _stats(rows: list[list[float]]) -> dict[str, list[float]]:
    arr = np.array(rows, dtype=float)
    return {
        "mean": [round(float(v), 1) for v in arr.mean(axis=0)],
        "min": [round(float(v), 1) for v in arr.min(axis=0)],
        "max": [round(float(v), 1) for v in arr.max(axis=0)],
    }


def main() -> dict:
    from handctl_glove.classify import GloveRecognizer, evaluate
    from handctl_glove.data import generate

    figures: dict[str, object] = {}
    runs, cv_svm, cv_params, still_svm = [], [], [], []
    svm_us, knn_us = [], []
    for seed in SEEDS:
        data = generate(seed, scale=SCALE)
        runs.append(evaluate(data, seed=seed))
        pct, params = _cv_svm_pct(data)
        cv_svm.append(pct)
        cv_params.append(params)
        still = evaluate(generate(seed, scale=SCALE, variation=0.0), seed=seed)
        still_svm.append(still["svm"]["accuracy"])
        parts = data.split()
        rec = GloveRecognizer.fit(parts["train"], seed=seed)
        x = np.concatenate([rec.features(p) for n, p in parts.items() if n != "train"])
        svm_us.append(_predict_us(rec.classifiers["svm"], x))
        knn_us.append(_predict_us(rec.classifiers["knn-mv7"], x))

    def pick(*path: str) -> list[list[float]]:
        out = []
        for r in runs:
            v = r
            for key in path:
                v = v[key]
            out.append(v)
        return out

    figures["test_set_sizes"] = [s["n"] for s in runs[0]["sets"]]
    figures["seeds"] = len(SEEDS)
    for key in ("closest", "mv3", "mv5", "mv7"):
        figures[f"knn_{key}_pct"] = _stats(pick("knn", key))
    figures["mlp_pct"] = _stats(pick("mlp", "accuracy"))
    figures["svm_pct"] = _stats(pick("svm", "accuracy"))
    figures["svm_cv_tuned_pct"] = _stats(cv_svm)
    figures["svm_cv_tuned_params"] = cv_params
    figures["svm_no_grasp_variation_pct"] = _stats(still_svm)
    figures["source_sized_sets"] = _source_sized(range(100, 140))
    figures["glove_grasp_new_wearers"] = _new_wearers(range(12))
    figures["diameter_error_pct"] = _stats(pick("diameter_error_pct"))["mean"]
    figures["svm_predict_us_per_grasp"] = round(float(np.median(svm_us)), 2)
    figures["knn7_predict_us_per_grasp"] = round(float(np.median(knn_us)), 2)
    figures["svm_vs_knn7_predict_time"] = round(float(np.median(svm_us) / np.median(knn_us)), 2)
    return figures


if __name__ == "__main__":
    for k, v in main().items():
        print(f"{k:<32} {v}")
