"""What a person would rather look at than a table: the glove readings and the scores.

``handctl glove evaluate --plot F.png`` draws two panels (matplotlib, Agg):

* left, every grasp as a point: the outer fingers' bend (index and little) minus the inner
  fingers' (middle and ring) against the mean bend of the four fingers, cylinders and
  spheres in two colours, training grasps faint, the test grasps the SVM got wrong ringed.
  A sphere bends its outer fingers differently from a cylinder of the same size: that is the
  glove's whole signal.
* right, percent accuracy per classifier and test set, the source's SVM figures as marks.

Units: bend fraction (0 flat hand, 1 fist) for a calibrated glove, volts otherwise.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np


def _axes(features: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(mean of the four fingers, outer minus inner) per row; columns thumb..pinky."""
    fingers = features[:, 1:5]
    outer = (features[:, 1] + features[:, 4]) / 2.0
    inner = (features[:, 2] + features[:, 3]) / 2.0
    return fingers.mean(axis=1), outer - inner


def write_evaluation_plot(
    path: Path,
    recognizer: Any,
    train: Any,
    tests: dict[str, Any],
    result: dict[str, Any],
) -> None:
    """Write the two-panel PNG (see the module text) atomically to ``path``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from handctl.outfiles import atomic_write
    from handctl_glove.data import SHAPES

    unit = "bend fraction" if recognizer.calibrated else "V"
    fig, (left, right) = plt.subplots(1, 2, figsize=(12, 5.6), dpi=110, layout="constrained")
    colours = {"cylinder": "tab:blue", "sphere": "tab:orange"}
    # The rows the classifiers trained on (pose grasp): an open or closed row that carries
    # a shape is not one, and without a calibration its bend could not be drawn.
    rows = train.labelled_grasps()
    x, y = _axes(recognizer.features(rows))
    for shape in SHAPES:
        m = np.array([s == shape for s in rows.shape])
        left.scatter(x[m], y[m], s=10, alpha=0.25, color=colours[shape], label=f"{shape} (train)")
    for part in tests.values():
        feats = recognizer.features(part)
        tx, ty = _axes(feats)
        truth = part.labels()
        wrong = recognizer.predict("svm", part) != truth
        for k, shape in enumerate(SHAPES):
            m = truth == k
            left.scatter(tx[m], ty[m], s=14, color=colours[shape], marker="^", alpha=0.8)
        left.scatter(
            tx[wrong], ty[wrong], s=60, facecolors="none", edgecolors="black", linewidths=1.0
        )
    left.scatter([], [], s=14, color="grey", marker="^", label="test grasps")
    left.scatter([], [], s=60, facecolors="none", edgecolors="black", label="SVM wrong")
    left.set_xlabel(f"mean of index, middle, ring, little ({unit})")
    left.set_ylabel(f"outer (index, little) minus inner (middle, ring) ({unit})")
    left.set_title("glove readings by shape")
    # Under the panel: "best" still put it on the cloud's edge points.
    left.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.13), ncols=4)
    left.grid(alpha=0.3)

    names = [s["name"] for s in result["sets"]]
    series = {
        "SVM": result["svm"]["accuracy"],
        "KNN closest": result["knn"]["closest"],
        "KNN MV 3": result["knn"]["mv3"],
        "KNN MV 5": result["knn"]["mv5"],
        "KNN MV 7": result["knn"]["mv7"],
        "MLP": result["mlp"]["accuracy"],
    }
    width = 0.8 / len(series)
    pos = np.arange(len(names))
    offsets = [(i - (len(series) - 1) / 2) * width for i in range(len(series))]
    # Not the left panel's blue and orange (there they are the shapes): SVM and MLP in
    # colours of their own, the four KNN variants in shades of one green.
    greens = plt.get_cmap("Greens")
    bar_colours = ["tab:red", *(greens(v) for v in (0.4, 0.55, 0.7, 0.85)), "tab:purple"]
    for off, colour, (label, acc) in zip(offsets, bar_colours, series.items(), strict=True):
        right.bar(pos + off, acc, width, label=label, color=colour)
    source = [100.0, 100.0, 91.0][: len(names)]
    # Over the SVM bar it compares with (it stood at the group's middle, over the KNN bars).
    svm_x = pos[: len(source)] + offsets[0]
    right.hlines(source, svm_x - width / 2, svm_x + width / 2, color="black", lw=2.5,
                 zorder=3, label="source's SVM")  # fmt: skip
    right.set_xticks(pos, [f"{s['name']}\n(n = {s['n']})" for s in result["sets"]])
    right.set_xlabel("test set (grasps)")
    # 5 points under 50 % (or the lowest score): a score at the axis's floor, such as chance
    # (50 %), had a bar of no height, which read as a score missing.
    right.set_ylim(min(50.0, *(min(a) for a in series.values())) - 5.0, 101)
    right.set_ylabel("accuracy (%)")
    right.set_title("sphere vs cylinder, per test set")
    # Beside the panel: in it, it covered the third test set's bars.
    right.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    right.grid(axis="y", alpha=0.3)
    right.set_axisbelow(True)
    fig.suptitle(
        f"Glove: sphere or cylinder from the {result['features']} readings, "
        f"trained on {result['train']['n']} grasps"
    )
    with atomic_write(path) as tmp:
        fig.savefig(tmp, format="png")
    plt.close(fig)
