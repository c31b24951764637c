"""The grasp network: batched training equals separate training, metrics as the source
defines them, the activation head, model files and the predictor.

The tests marked by the ``h2_grasps`` fixture learn from the source's data set taught on the
simulated H2 (see tests/learn_data.py; taught once per session).
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from handctl.errors import HandctlError
from handctl.learn import metrics as mt
from handctl.learn import network as nw
from handctl.learn.features import GraspArrays, grasp_arrays
from handctl.learn.model import Scaling
from handctl.learn.predictor import Prediction, Predictor
from handctl.learn.records import GraspRecord
from handctl.learn.store import GraspStore
from handctl.objects import catalog_object, resolve_object
from handctl.profile import load_profile
from tests.learn_data import h2_source_store

C22_AD_BOUND_DEG = 6.0
"""Average absolute error allowed on the held-out C22 at every taught height (CySp-13-5000,
default optimizer). Measured 2.6 deg (2026-12-14, Adam); the source's combined networks
were 4 to 11 deg."""


# -- fixtures --------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def h2():
    return load_profile("H2")


@pytest.fixture(scope="module")
def h2_records(tmp_path_factory: pytest.TempPathFactory) -> list[GraspRecord]:
    with GraspStore(h2_source_store(tmp_path_factory), create=False) as store:
        return store.grasps(hand="H2")


@pytest.fixture(scope="module")
def h2_grasps(h2, h2_records) -> GraspArrays:
    """Every stored H2 grasp as CySp arrays (roles train and test)."""
    return grasp_arrays("CySp", h2_records, h2)


@pytest.fixture(scope="module")
def h2_model(h2, h2_grasps: GraspArrays):
    train, test = h2_grasps.with_role("train"), h2_grasps.with_role("test")
    return nw.train_model(train, h2, hidden=13, iterations=5000, seed=0, test=test)


def _toy(n: int = 30, n_out: int = 4, seed: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """Smooth scaled toy data: [n, 3] inputs in [-1, 1], [n, n_out] targets."""
    rng = np.random.default_rng(seed)
    x = rng.uniform(-1, 1, (n, 3))
    w = rng.normal(size=(3, n_out))
    return x, np.tanh(x @ w) + 0.1 * x[:, :1] ** 2


# -- batched training --------------------------------------------------------------------
@pytest.mark.parametrize("optimizer", ["gd", "adam"])
def test_batched_sweep_equals_separate_training(optimizer: str) -> None:
    x, y = _toy()
    rows = np.ones((1, len(x)), bool)
    rows[0, -5:] = False  # five rows only predicted, as test rows are
    checks = [100, 200, 300]
    batch = nw.fit_batched(
        x[None], y[None], rows, list(range(1, 16)), 300, checkpoints=checks, optimizer=optimizer
    )
    for h in (1, 4, 9, 15):
        alone = nw.fit_batched(
            x[None], y[None], rows, [h], 300, checkpoints=checks, optimizer=optimizer
        )
        # float32 training: equal to rounding (outputs span about +-1)
        np.testing.assert_allclose(
            batch.outputs[:, :, h - 1], alone.outputs[:, :, 0], rtol=0, atol=1e-5
        )
        np.testing.assert_allclose(
            batch.weights["W1"][0, h - 1, :, :h], alone.weights["W1"][0, 0], atol=1e-5
        )
        # padded units never move off zero
        assert not batch.weights["W1"][0, h - 1, :, h:].any()
        assert not batch.weights["b1"][0, h - 1, h:].any()
        assert not batch.weights["W2"][0, h - 1, h:, :].any()


@pytest.mark.parametrize("optimizer", ["gd", "adam"])
def test_hand_written_backprop_matches_torch_autograd(optimizer: str) -> None:
    """The batched trainer is the source's gradient descent (or torch's Adam) on the MSE."""
    x, y = _toy(n=25, n_out=3)
    h, iters = 6, 150
    lr = nw.LEARNING_RATES[optimizer]
    ours = nw.fit_batched(x[None], y[None], np.ones((1, 25), bool), [h], iters, optimizer=optimizer)
    params = [torch.tensor(w, requires_grad=True) for w in nw.init_weights(3, h, 3, seed=0)]
    if optimizer == "gd":
        opt = torch.optim.SGD(params, lr=lr)
    else:
        opt = torch.optim.Adam(params, lr=lr, betas=nw.ADAM_BETAS, eps=nw.ADAM_EPS)
    xt, yt = torch.tensor(x), torch.tensor(y)
    for _ in range(iters):
        opt.zero_grad()
        w1, b1, w2, b2 = params
        loss = ((torch.tanh(xt @ w1 + b1) @ w2 + b2 - yt) ** 2).mean()
        loss.backward()
        opt.step()
    with torch.no_grad():
        w1, b1, w2, b2 = params
        ref = (torch.tanh(xt @ w1 + b1) @ w2 + b2).numpy()
    np.testing.assert_allclose(ours.outputs[-1, 0, 0], ref, atol=1e-4)  # float32 vs float64


def test_cross_validation_folds_batch_like_separate_runs() -> None:
    x, y = _toy()
    folds = np.ones((3, len(x)), bool)
    folds[0, :10], folds[1, 10:20], folds[2, 20:] = False, False, False
    xs = np.stack([x, x * 0.5, x + 0.1])
    batch = nw.fit_batched(xs, np.stack([y, y, y]), folds, [3, 7], 200, optimizer="adam")
    for f in range(3):
        alone = nw.fit_batched(xs[f : f + 1], y[None], folds[f : f + 1], [7], 200, optimizer="adam")
        np.testing.assert_allclose(batch.outputs[:, f, 1], alone.outputs[:, 0, 0], atol=1e-5)


def test_training_is_deterministic_for_a_seed() -> None:
    x, y = _toy()
    rows = np.ones((1, len(x)), bool)
    a = nw.fit_batched(x[None], y[None], rows, [5], 100, seed=7)
    b = nw.fit_batched(x[None], y[None], rows, [5], 100, seed=7)
    c = nw.fit_batched(x[None], y[None], rows, [5], 100, seed=8)
    assert np.array_equal(a.outputs, b.outputs)
    assert not np.allclose(a.outputs, c.outputs)


def test_training_does_not_depend_on_the_order_grasps_were_stored(h2, h2_records) -> None:
    # Parallel teaching stores grasps in the order workers finish them; the same grasps in
    # another order must give the same model, bit for bit, or a CI machine trains another.
    import random

    shuffled = list(h2_records)
    random.Random(5).shuffle(shuffled)
    assert [r.id for r in shuffled] != [r.id for r in h2_records]
    models = [
        nw.train_model(grasp_arrays("CySp", recs, h2), h2, hidden=5, iterations=300, seed=0)
        for recs in (h2_records, shuffled)
    ]
    for name, w in models[0].weights.items():
        assert np.array_equal(w, models[1].weights[name]), name


def test_unknown_optimizer_is_one_line() -> None:
    with pytest.raises(HandctlError, match="unknown optimizer 'sgd'; allowed: gd, adam"):
        nw.check_optimizer("sgd")


# -- metrics -----------------------------------------------------------------------------
def test_apd_is_the_sources_equation_3_11() -> None:
    # The source's own example: pinky taught at 0, predicted 0.969 deg -> 100 %.
    assert mt.apd(np.array([[0.969]]), np.array([[0.0]])) == pytest.approx(100.0)
    # Relative to the prediction, not the taught angle.
    assert mt.apd(np.array([[50.0]]), np.array([[40.0]])) == pytest.approx(20.0)
    # Near 0 it blows up; an exact 0 prediction that is wrong is infinite.
    assert mt.apd(np.array([[0.01]]), np.array([[40.0]])) > 1e5
    assert math.isinf(mt.apd(np.array([[0.0]]), np.array([[40.0]])))
    assert mt.apd(np.array([[0.0]]), np.array([[0.0]])) == 0.0


def test_rpd_and_ad_do_not_blow_up() -> None:
    pred, actual = np.array([[0.969, 0.0]]), np.array([[0.0, 40.0]])
    assert mt.rpd(pred, actual, [100.0, 80.0]) == pytest.approx((0.969 + 50.0) / 2)
    assert mt.ad(pred, actual) == pytest.approx((0.969 + 40.0) / 2)
    assert mt.mse(pred, actual) == pytest.approx((0.969**2 + 1600.0) / 2)


def test_metrics_reduce_batches_with_a_mask() -> None:
    pred = np.zeros((2, 3, 4, 2))  # [checkpoints, archs, grasps, motors]
    actual = np.ones((4, 2))
    actual[3] = 100.0
    mask = np.array([True, True, True, False])
    assert mt.ad(pred, actual, mask).shape == (2, 3)
    assert np.allclose(mt.ad(pred, actual, mask), 1.0)


def test_per_motor_error_splits_over_and_undergrasp() -> None:
    pred = np.array([[10.0, 50.0], [20.0, 40.0]])
    actual = np.array([[5.0, 60.0], [25.0, 40.0]])
    err = mt.per_motor_error(pred, actual, ["I", "M"])
    assert err["I"]["over_deg"] == pytest.approx(2.5)
    assert err["I"]["under_deg"] == pytest.approx(2.5)
    assert err["I"]["bias_deg"] == pytest.approx(0.0)
    assert err["M"]["under_deg"] == pytest.approx(5.0)
    assert (err["M"]["n_over"], err["M"]["n_under"]) == (0, 1)


def test_activation_counts() -> None:
    pred = np.array([[True, True, False], [True, False, False]])
    taught = np.array([[True, False, False], [True, True, False]])
    c = mt.activation_counts(pred, taught)
    assert (c["false_activations"], c["taught_inactive"]) == (1, 3)
    assert (c["missed_activations"], c["taught_active"]) == (1, 3)


# -- scaling and features ------------------------------------------------------------------
def test_scaling_round_trip_and_constant_columns() -> None:
    x = np.array([[1.0, 2.0, 3.0], [3.0, 2.0, 5.0]])
    y = np.array([[0.0, 140.0], [80.0, 140.0]])
    sc = Scaling.fit(x, y)
    assert np.allclose(sc.scale_x(x)[:, 0], [-1.0, 1.0])
    assert np.allclose(sc.scale_x(x)[:, 1], 0.0)  # constant: no division by zero
    assert np.allclose(sc.unscale_y(sc.scale_y(y)), y)
    assert Scaling.from_json(sc.to_json()) == sc


def _record(obj_id: str, height: float, profile, role="train") -> GraspRecord:
    obj = catalog_object(obj_id)
    angles = {m.name: m.rest_deg + 10.0 for m in profile.motors}
    return GraspRecord.of(profile, obj, height, angles, profile.motor_names, role=role)


def test_kinds_take_their_shapes_and_inputs(h2) -> None:
    recs = [_record("C22", 2.5, h2), _record("S1", 1.5, h2)]
    cy, sp, both = (grasp_arrays(k, recs, h2) for k in ("Cy", "Sp", "CySp"))
    assert (len(cy), len(sp), len(both)) == (1, 1, 2)
    assert cy.x[0] == pytest.approx([4.00, 2.13, 2.5])  # L_o, D_o in inches, H
    c22 = catalog_object("C22")
    assert both.x[0] == pytest.approx([c22.l_r(h2), c22.g_r(h2), 2.5])
    with pytest.raises(HandctlError, match="unknown network kind 'cyl'"):
        grasp_arrays("cyl", recs, h2)


def test_grasps_of_the_hand_named_in_another_case_are_learnt_from(h2) -> None:
    """The store selects a hand's grasps case-insensitively (a CSV imported with hand 'h2'
    lists, exports and counts as H2's); grasp_arrays dropped them without a word, so train
    used fewer grasps than `dataset list --hand H2` showed."""
    import dataclasses

    recs = [_record("C22", 2.5, h2), _record("S1", 1.5, h2), _record("C9", 1.0, h2)]
    lower = [dataclasses.replace(r, hand="h2") for r in recs]
    upper, mixed = grasp_arrays("CySp", recs, h2), grasp_arrays("CySp", lower, h2)
    assert len(mixed) == len(upper) == 3
    np.testing.assert_array_equal(mixed.x, upper.x)
    assert len(grasp_arrays("CySp", [dataclasses.replace(recs[0], hand="H1")], h2)) == 0


def test_too_small_training_set_is_refused(h2) -> None:
    data = grasp_arrays("CySp", [_record("C22", 2.5, h2)] * 5, h2)
    with pytest.raises(HandctlError, match=r"has 5 grasp.*at least 6"):
        nw.train_model(data, h2, hidden=3, iterations=10)


# -- the network on simulated H2 grasps ------------------------------------------------------
def test_cysp_network_predicts_the_held_out_c22(h2, h2_grasps, h2_model) -> None:
    c22 = h2_grasps.subset([i for i, o in enumerate(h2_grasps.objects) if o == "C22"])
    assert "C22" not in h2_model.train_objects
    assert len(c22) == 4, "C22 should hold at all four heights"
    pred = Predictor(h2_model, h2)
    got = np.array(
        [
            [p.angles[m] for m in h2.motor_names]
            for p in (pred.predict(catalog_object("C22"), h) for h in c22.heights_in)
        ]
    )
    ad = mt.ad(got, c22.y)
    print(f"C22 average absolute error {ad:.2f} deg (bound {C22_AD_BOUND_DEG})")
    assert ad <= C22_AD_BOUND_DEG


def test_activation_head_makes_no_more_false_activations_than_plain_regression(
    h2, h2_grasps, h2_model
) -> None:
    closing = np.array([not h2.motor(m).teach_aim for m in h2_grasps.motors])
    # The source's held-out objects (C22, S1, S6), by the model trained without them.
    test = h2_grasps.with_role("test")
    final, head = nw.final_angles(h2_model, h2, test.x)
    margin = nw.margin_activity(h2, h2_model.predict_angles(test.x), test.motors)
    on_test = (
        mt.activation_counts(head, test.active, closing),
        mt.activation_counts(margin, test.active, closing),
    )
    # Every object held out in turn (the folds batched).
    loo = nw.leave_one_object_out(h2_grasps, h2, hidden=13, iterations=5000)
    on_loo = (
        mt.activation_counts(loo["head_active"], h2_grasps.active, closing),
        mt.activation_counts(loo["margin_active"], h2_grasps.active, closing),
    )
    for where, (h, m) in (("test", on_test), ("leave-one-object-out", on_loo)):
        print(
            f"{where}: false activations head {h['false_activations']}, margin "
            f"{m['false_activations']} of {h['taught_inactive']}; missed head "
            f"{h['missed_activations']}, margin {m['missed_activations']} of {h['taught_active']}"
        )
        assert h["false_activations"] <= m["false_activations"]
    # ...and not by switching fingers off wholesale.
    assert on_loo[0]["missed_activation_rate"] <= 0.05
    # An inactive closing motor is sent to its open angle.
    rest = np.array([h2.motor(m).rest_deg for m in test.motors])
    off = closing & ~head
    assert np.array_equal(final[off], np.broadcast_to(rest, final.shape)[off])


# -- model files -----------------------------------------------------------------------------
def test_model_file_round_trip_is_plain_torch_content(tmp_path: Path, h2, h2_model) -> None:
    path = nw.save_model(h2_model, tmp_path / "m.pt")
    state = torch.load(path, weights_only=True)
    assert state["meta"]["name"] == "H2-CySp-13-5000"
    meta = state["meta"]
    assert meta["profile_digest"] == h2.digest and meta["hand"] == "H2"
    for key in ("kind", "hidden", "iterations", "optimizer", "scaling", "motors",
                "training_sha256", "metrics", "handctl_version"):  # fmt: skip
        assert key in meta
    assert state["format_version"] == 1
    loaded = nw.load_model(path, h2)
    x = np.array([[1.0, 0.6, 2.5], [1.1, 0.7, 3.5]])
    assert np.allclose(loaded.predict_angles(x), h2_model.predict_angles(x))
    assert loaded.metrics["test"]["n"] == h2_model.metrics["test"]["n"]


def test_model_for_another_hand_or_profile_version_is_refused(tmp_path: Path, h2, h2_model) -> None:
    path = nw.save_model(h2_model, tmp_path / "m.pt")
    with pytest.raises(HandctlError, match="trained for hand H2, not H1") as err:
        Predictor.load(path, load_profile("H1"))
    # the model's name once appeared twice ("model N ('m.pt') N was trained ...")
    assert str(err.value).count(h2_model.name) == 1, str(err.value)
    with pytest.raises(HandctlError, match="trained for hand H2, not H1") as err:
        nw.load_model(path, load_profile("H1"))
    assert str(err.value).startswith(f"model {h2_model.name} ('{path}') was trained"), err.value
    assert h2.source_path is not None
    edited = tmp_path / "H2.toml"
    edited.write_text(
        h2.source_path.read_text().replace('description = "', 'description = "edited: ', 1)
    )
    other = load_profile(edited)
    assert other.name == "H2" and other.digest != h2.digest
    with pytest.raises(HandctlError, match="another version of profile H2") as err:
        Predictor.load(path, other)
    assert "\n" not in str(err.value)
    # A hand from a profile file goes by its path: "use --hand G3" named no loadable hand.
    import dataclasses

    custom = dataclasses.replace(h2_model, hand="G3")
    with pytest.raises(HandctlError) as err:
        custom.check_profile(load_profile("H1"))
    assert "use --hand with the profile file of hand 'G3'" in str(err.value), err.value
    with pytest.raises(HandctlError, match="use --hand H2 or train"):
        h2_model.check_profile(load_profile("H1"))


class _Foreign:
    pass


@pytest.mark.parametrize(
    "content, message",
    [
        (b"not a model at all\n", "not a readable handctl model"),
        # cut short, torch said "[Errno 22] Invalid argument", as if the path were wrong
        ("truncated", "not a readable handctl model (truncated or damaged torch file)"),
        ("truncated-tail", "not a readable handctl model (truncated or damaged torch file)"),
        ("foreign-dict", "not a handctl grasp network file"),
        ("foreign-object", "not a readable handctl model"),
        ("bad-shape", "damaged handctl model: W1"),
        ("future", "format version 99"),
        # Each damaged field is named (a bad one said 'bad field invalid literal for int()').
        ("bad-hidden", "damaged handctl model (field 'hidden': invalid literal for int()"),
        ("no-seed", "damaged handctl model (no field 'seed')"),
        ("no-x-min", "damaged handctl model (field 'scaling' has no 'x_min')"),
        ("motors-a-number", "damaged handctl model (field 'motors': int, not a list of names)"),
        ("no-ab1", "damaged handctl model (no field 'weights.ab1')"),
        ("nan-b2", "damaged handctl model: non-finite values in b2"),
        ("no-meta", "damaged handctl model (no field 'meta')"),
        # a bfloat16 tensor (numpy has none) was a TypeError traceback
        ("bf16-W1", "damaged handctl model: W1 is (2, 2), expected (3, 13)"),
        # a complex one loaded, its imaginary part dropped with only a numpy warning
        ("complex-W2", "damaged handctl model (field 'weights.W2': complex numbers"),
        ("inverted-scaling", "damaged handctl model: scaling minima above maxima"),
    ],
)
def test_corrupt_or_foreign_model_file_is_one_line(
    tmp_path: Path, h2, h2_model, content, message
) -> None:
    path = tmp_path / "bad.pt"
    if isinstance(content, bytes):
        path.write_bytes(content)
    elif content == "truncated":
        good = nw.save_model(h2_model, tmp_path / "good.pt").read_bytes()
        path.write_bytes(good[: len(good) // 2])
    elif content == "truncated-tail":
        good = nw.save_model(h2_model, tmp_path / "good.pt").read_bytes()
        path.write_bytes(good[:-10])
    elif content == "foreign-dict":
        torch.save({"state_dict": {"w": torch.zeros(3)}}, path)
    elif content == "foreign-object":
        torch.save(_Foreign(), path)  # a pickled class: weights_only refuses it
    else:
        state = h2_model.to_state()
        state["weights"] = {k: torch.from_numpy(v.copy()) for k, v in state["weights"].items()}
        meta, weights = state["meta"], state["weights"]
        if content == "bad-shape":
            weights["W1"] = torch.zeros(2, 2, dtype=torch.float64)
        elif content == "future":
            state["format_version"] = 99
        elif content == "bad-hidden":
            meta["hidden"] = "x"
        elif content == "no-seed":
            del meta["seed"]
        elif content == "no-x-min":
            del meta["scaling"]["x_min"]
        elif content == "motors-a-number":
            meta["motors"] = 3
        elif content == "no-ab1":
            del weights["ab1"]
        elif content == "nan-b2":
            weights["b2"][0] = float("nan")
        elif content == "bf16-W1":
            weights["W1"] = torch.zeros(2, 2, dtype=torch.bfloat16)
        elif content == "complex-W2":
            weights["W2"] = weights["W2"].to(torch.complex128)
        elif content == "inverted-scaling":
            scaling = meta["scaling"]
            scaling["x_min"], scaling["x_max"] = scaling["x_max"], scaling["x_min"]
        else:
            del state["meta"]
        torch.save(state, path)
    with pytest.raises(HandctlError) as err:
        Predictor.load(path, h2)
    assert message in str(err.value) and "\n" not in str(err.value)
    with pytest.raises(HandctlError, match="does not exist"):
        Predictor.load(tmp_path / "missing.pt", h2)


# -- the predictor ---------------------------------------------------------------------------
def test_predictions_are_clamped_open_when_inactive_and_batched_alike(h2, h2_model) -> None:
    pred = Predictor(h2_model, h2)
    rows = [(catalog_object(o), h) for o in ("C22", "S1", "UC1", "C9") for h in (1.0, 2.5, 3.5)]
    many = pred.predict_many(rows)
    for (obj, h), p in zip(rows, many, strict=True):
        one = pred.predict(obj, h)
        assert isinstance(one, Prediction) and one.source == "H2-CySp-13-5000"
        assert one.active == p.active
        assert one.angles == pytest.approx(p.angles, abs=1e-9)
        assert list(one.angles) == h2.motor_names
        for m in h2.motors:
            assert m.min_deg <= one.angles[m.name] <= m.max_deg
            if not m.teach_aim and m.name not in one.active:
                assert one.angles[m.name] == m.rest_deg
        assert "T2" not in one.active  # aimed, never closed
    margin = Predictor(h2_model, h2, activation="margin").predict(catalog_object("C22"), 1.0)
    assert margin.source == "H2-CySp-13-5000"


def test_a_training_object_at_its_own_sizes_is_not_outside_training(h2, h2_model) -> None:
    """The store rounds lengths to 1e-9 m, so an object given at its own sizes (a custom
    one, the thinnest of the training set) differed from its training rows by a few 1e-9
    of G_r, and the predictor warned it lay outside the range it set."""
    from handctl.learn.store import LENGTH_DIGITS

    pred = Predictor(h2_model, h2)
    sc = h2_model.scaling
    rounding = 0.5 * 10**-LENGTH_DIGITS / h2.D_h_m  # the most the store moves G_r
    at_min = (sc.x_min[0], sc.x_min[1] - rounding, sc.x_min[2])
    at_max = (sc.x_max[0] + 0.5 * 10**-LENGTH_DIGITS / h2.L_h_m, sc.x_max[1], sc.x_max[2])
    assert pred.outside_training(at_min) == {} and pred.outside_training(at_max) == {}
    # a tenth of a millimetre thinner is outside
    beyond = (sc.x_min[0], sc.x_min[1] - 1e-4 / h2.D_h_m, sc.x_min[2])
    assert pred.outside_training(beyond) == {"G_r": (sc.x_min[1], sc.x_max[1])}


def test_predictor_refuses_objects_outside_the_hand(h2, h2_model) -> None:
    pred = Predictor(h2_model, h2)
    wide = resolve_object(shape="cylinder", diameter="4.2in", length="5in")
    with pytest.raises(HandctlError, match="exceeds H2's largest graspable"):
        pred.predict(wide, 2.5)
    with pytest.raises(HandctlError, match="height"):
        pred.predict(catalog_object("C22"), 9.0)
    with pytest.raises(HandctlError, match="exceeds"):
        pred.predict_many([(catalog_object("C22"), 2.5), (wide, 2.5)])


def test_a_cylinder_network_refuses_a_sphere(h2, h2_records) -> None:
    train = grasp_arrays("Cy", h2_records, h2).with_role("train")
    assert set(o[0] for o in train.objects) == {"C"}
    model = nw.train_model(train, h2, hidden=3, iterations=50)
    assert model.inputs == ("L_o_in", "D_o_in", "H_in")
    with pytest.raises(HandctlError, match="Cy network for cylinders; object S1 is a sphere"):
        Predictor(model, h2).predict(catalog_object("S1"), 2.5)


def test_one_prediction_is_fast(h2, h2_model) -> None:
    pred = Predictor(h2_model, h2)
    obj = catalog_object("C22")
    pred.predict(obj, 2.5)
    n = 2000
    t0 = time.perf_counter()
    for _ in range(n):
        pred.predict(obj, 2.5)
    per_call = (time.perf_counter() - t0) / n
    # Aim 50 us (docs/BENCHMARKS.md); a loose bound here, the machine is shared.
    assert per_call < 500e-6
