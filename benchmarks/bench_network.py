"""Grasp network: the batched 375-architecture sweep against training one by one, and one
prediction against scikit-learn's ``MLPRegressor.predict``.

Data: the source's 28 training and test objects x 4 heights (100 train, 12 test grasps,
CySp inputs, H2's 8 motors) with synthetic angles: training cost depends only on the
shapes, so no simulation is needed (the real data set takes a minute or two to teach).

- ``batched``: :func:`handctl.learn.network.sweep`, hidden 1..15 x iterations
  200..5000:200 as one padded run (CySp's default optimizer, Adam, and gd), best of three.
- ``one by one``: every one of the 375 architectures trained from scratch alone to its
  iteration count (the source's two-level loop), with the same hand-written trainer. Too
  slow to run whole, so it is extrapolated: each hidden size is timed alone for 1000
  iterations (cost per iteration is flat in the iteration count) and the total is
  sum over hidden sizes of cost per iteration x (200 + 400 + ... + 5000). A second baseline
  does the same with torch autograd and ``torch.optim`` (the usual way to write it), timed
  on hidden 1, 8 and 15 and interpolated linearly for the others.
- ``per size``: 15 separate runs, one per hidden size, each checkpointed: what batching the
  hidden sizes adds on top of checkpointing.
- ``cv``: the batched sweep with the 28 leave-one-object-out folds (29 folds in all).
- prediction: :meth:`Predictor.predict` (object in, graspability check, angles and
  activity out), :meth:`Predictor.predict_inputs` (inference only), and
  ``MLPRegressor.predict`` on one row of a regressor with 13 hidden units, 3 inputs and 8
  outputs fitted on random data; median of 20 batches of 2000 calls.
- command lines: wall time of ``handctl train`` (13-5000) and ``handctl sweep`` (375
  architectures, no --cv) as subprocesses on a store of these grasps.

Aims: the batched sweep <= 2 s and >= 50x faster than one by one; one prediction < 50 us;
a sweep command <= ~3 train commands.
"""

from __future__ import annotations

import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from handctl.learn import network as nw
from handctl.learn.dataset import DEFAULT_HEIGHTS_IN, dataset_objects
from handctl.learn.features import closing_motors, grasp_arrays
from handctl.learn.model import Scaling
from handctl.learn.predictor import Predictor
from handctl.learn.records import GraspRecord
from handctl.objects import catalog_object
from handctl.profile import HandProfile, load_profile

HIDDEN = list(range(1, 16))
CHECKPOINTS = list(range(200, 5001, 200))


def synthetic_records(profile: HandProfile) -> list[GraspRecord]:
    """The source's objects x heights with smooth made-up angles and height-dependent
    activity (ring from 1.5 in, pinky from 2.5 in), roles as in the catalog."""
    records = []
    closing = set(closing_motors(profile))
    for obj in dataset_objects():
        for h in DEFAULT_HEIGHTS_IN:
            g, lr = obj.g_r(profile), obj.l_r(profile)
            angles, active = {}, []
            for j, m in enumerate(profile.motors):
                off = (m.name == "R" and h < 1.5) or (m.name == "P" and h < 2.5)
                span = m.max_deg - m.rest_deg
                close = span * (0.9 - 0.5 * g + 0.03 * lr + 0.02 * j * (h - 2.0))
                if m.name in closing and off:
                    angles[m.name] = m.rest_deg
                else:
                    angles[m.name] = float(np.clip(m.rest_deg + close, m.min_deg, m.max_deg))
                    if m.name in closing:
                        active.append(m.name)
            records.append(
                GraspRecord.of(
                    profile,
                    obj,
                    h,
                    angles,
                    active,
                    role=obj.role,  # type: ignore[arg-type]
                )
            )
    return records


def _best(f, repeats: int = 3) -> float:  # type: ignore[no-untyped-def]
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        f()
        times.append(time.perf_counter() - t0)
    return min(times)


def _autograd_per_iter(x: np.ndarray, y: np.ndarray, hidden: int, iters: int) -> float:
    import torch

    params = [torch.tensor(w, requires_grad=True) for w in nw.init_weights(3, hidden, 8, 0)]
    opt = torch.optim.Adam(params, lr=nw.LEARNING_RATES["adam"])
    xt, yt = torch.tensor(x), torch.tensor(y)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # as the batched trainer runs tensors this small
    try:
        t0 = time.perf_counter()
        for _ in range(iters):
            opt.zero_grad()
            w1, b1, w2, b2 = params
            loss = ((torch.tanh(xt @ w1 + b1) @ w2 + b2 - yt) ** 2).mean()
            loss.backward()
            opt.step()
        return (time.perf_counter() - t0) / iters
    finally:
        torch.set_num_threads(threads)


def _per_call(f, n: int = 2000, batches: int = 20) -> float:  # type: ignore[no-untyped-def]
    f()
    out = []
    for _ in range(batches):
        t0 = time.perf_counter()
        for _ in range(n):
            f()
        out.append((time.perf_counter() - t0) / n)
    return statistics.median(out)


def _cli(*args: str) -> float:
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "handctl", *args], check=True, capture_output=True)
    return time.perf_counter() - t0


def main() -> dict:
    profile = load_profile("H2")
    records = synthetic_records(profile)
    data = grasp_arrays("CySp", records, profile)
    train, test = data.with_role("train"), data.with_role("test")
    figures: dict = {"train_grasps": len(train), "test_grasps": len(test)}

    # -- the sweep ---------------------------------------------------------------------
    default = nw.default_optimizer("CySp")
    for opt in (default, "gd"):
        secs = _best(
            lambda opt=opt: nw.sweep(
                train, test, profile, hidden=HIDDEN, checkpoints=CHECKPOINTS, optimizer=opt
            )
        )
        figures[f"batched_sweep_{opt}_s"] = round(secs, 3)
    batched = figures[f"batched_sweep_{default}_s"]

    sc = Scaling.fit(train.x, train.y)
    xs, ys = sc.scale_x(train.x)[None], sc.scale_y(train.y)[None]
    rows = np.ones((1, len(train)), bool)
    per_iter = {}
    for h in HIDDEN:
        t = _best(lambda h=h: nw.fit_batched(xs, ys, rows, [h], 1000), repeats=2)
        per_iter[h] = t / 1000
    total_iters = sum(CHECKPOINTS)
    one_by_one = sum(per_iter[h] * total_iters for h in HIDDEN)
    figures["one_by_one_extrapolated_s"] = round(one_by_one, 1)
    figures["speedup_vs_one_by_one"] = round(one_by_one / batched, 1)

    sampled = {h: _autograd_per_iter(xs[0], ys[0], h, 500) for h in (1, 8, 15)}
    autograd = sum(float(np.interp(h, list(sampled), list(sampled.values()))) for h in HIDDEN)
    figures["one_by_one_autograd_extrapolated_s"] = round(autograd * total_iters, 1)
    figures["speedup_vs_autograd_one_by_one"] = round(autograd * total_iters / batched, 1)

    per_size = _best(
        lambda: [nw.fit_batched(xs, ys, rows, [h], 5000, checkpoints=CHECKPOINTS) for h in HIDDEN],
        repeats=1,
    )
    figures["per_size_checkpointed_s"] = round(per_size, 2)
    t0 = time.perf_counter()
    nw.sweep(train, test, profile, hidden=HIDDEN, checkpoints=CHECKPOINTS, cv=True)
    figures["batched_sweep_with_cv_s"] = round(time.perf_counter() - t0, 2)

    # -- one prediction ----------------------------------------------------------------
    model = nw.train_model(train, profile, hidden=13, iterations=5000)
    pred = Predictor(model, profile)
    c22 = catalog_object("C22")
    x_row = pred.inputs(c22, 2.5)
    figures["predict_us"] = round(_per_call(lambda: pred.predict(c22, 2.5)) * 1e6, 2)
    figures["predict_inputs_us"] = round(_per_call(lambda: pred.predict_inputs(x_row)) * 1e6, 2)

    import warnings

    from sklearn.exceptions import ConvergenceWarning
    from sklearn.neural_network import MLPRegressor

    rng = np.random.default_rng(0)
    mlp = MLPRegressor(hidden_layer_sizes=(13,), activation="tanh", max_iter=50, random_state=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        mlp.fit(rng.normal(size=(100, 3)), rng.normal(size=(100, 8)))
    one = np.asarray([x_row])
    figures["sklearn_mlp_predict_us"] = round(_per_call(lambda: mlp.predict(one)) * 1e6, 2)
    # sklearn's time over ours: how many times faster Predictor.predict is (the docs' "ratio").
    figures["predict_speedup_vs_sklearn"] = round(
        figures["sklearn_mlp_predict_us"] / figures["predict_us"], 1
    )

    # -- the commands ----------------------------------------------------------------------
    from handctl.learn.store import GraspStore

    with tempfile.TemporaryDirectory() as tmp:
        db = Path(tmp) / "bench.sqlite"
        with GraspStore(db) as store:
            store.add_many(records)
        hand = ("--hand", "H2", "--db", str(db))
        out = str(Path(tmp) / "m.pt")
        train_cli = min(_cli("train", *hand, "--out", out, "--json") for _ in range(2))
        sweep_cli = min(_cli("sweep", *hand, "--json") for _ in range(2))
    figures["cli_train_s"] = round(train_cli, 2)
    figures["cli_sweep_s"] = round(sweep_cli, 2)
    figures["cli_sweep_over_train"] = round(sweep_cli / train_cli, 2)
    return figures


if __name__ == "__main__":
    for key, value in main().items():
        print(f"{key:<40} {value}")
