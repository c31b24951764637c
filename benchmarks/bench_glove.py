"""Glove: sphere/cylinder accuracy per classifier and test set (the source's Tables 2.2 and
2.3), diameter error, and SVM vs KNN prediction time, on the simulated glove data set.

Each seed draws new wearers and grasps; sets are ten times the source's sizes (260, 130 and
320 test grasps). Accuracies are the mean over seeds, percent. Times are measured in this
run: the ratio is what compares across machines.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

SEEDS = (0, 1, 2)
SCALE = 10.0


def _predict_us(model: object, x: np.ndarray, repeats: int = 20) -> float:
    """Mean time to classify one grasp (us), predicting the whole set at once."""
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        model.predict(x)  # type: ignore[attr-defined]
        best = min(best, time.perf_counter() - t0)
    return 1e6 * best / len(x)


def main() -> dict:
    from handctl_glove.classify import GloveRecognizer, evaluate
    from handctl_glove.data import generate

    figures: dict[str, object] = {}
    runs = []
    svm_us, knn_us = [], []
    for seed in SEEDS:
        data = generate(seed, scale=SCALE)
        runs.append(evaluate(data, seed=seed))
        parts = data.split()
        rec = GloveRecognizer.fit(parts["train"], seed=seed)
        x = np.concatenate([rec.features(p) for n, p in parts.items() if n != "train"])
        svm_us.append(_predict_us(rec.classifiers["svm"], x))
        knn_us.append(_predict_us(rec.classifiers["knn-mv7"], x))

    def mean(path: list[str]) -> list[float]:
        arr = []
        for r in runs:
            v = r
            for key in path:
                v = v[key]
            arr.append(v)
        return [round(float(a), 1) for a in np.mean(np.array(arr, dtype=float), axis=0)]

    figures["test_set_sizes"] = [s["n"] for s in runs[0]["sets"]]
    figures["seeds"] = len(SEEDS)
    for key in ("closest", "mv3", "mv5", "mv7"):
        figures[f"knn_{key}_pct"] = mean(["knn", key])
    figures["mlp_pct"] = mean(["mlp", "accuracy"])
    figures["svm_pct"] = mean(["svm", "accuracy"])
    figures["svm_pct_min_over_seeds"] = [
        min(r["svm"]["accuracy"][i] for r in runs) for i in range(3)
    ]
    figures["diameter_error_pct"] = mean(["diameter_error_pct"])
    figures["svm_predict_us_per_grasp"] = round(float(np.median(svm_us)), 2)
    figures["knn7_predict_us_per_grasp"] = round(float(np.median(knn_us)), 2)
    figures["svm_vs_knn7_predict_time"] = round(float(np.median(svm_us) / np.median(knn_us)), 2)
    return figures


if __name__ == "__main__":
    for k, v in main().items():
        print(f"{k:<32} {v}")
